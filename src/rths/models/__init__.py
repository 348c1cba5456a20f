"""rths.models layer."""
