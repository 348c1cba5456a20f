"""rths.cli layer."""
