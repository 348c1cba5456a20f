"""rths.analysis layer."""
