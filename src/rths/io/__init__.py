"""rths.io layer."""
