"""rths.report layer."""
