"""rths.rtloop layer."""
