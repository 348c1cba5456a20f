"""rths.transfer layer."""
