"""rths.signals layer."""
