"""rths.study layer."""
