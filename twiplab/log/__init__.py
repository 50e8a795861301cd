"""Logging: typed records, MCAP writing and reading."""
