"""rths.lab layer."""
