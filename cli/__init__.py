"""The `autorl` command line."""
