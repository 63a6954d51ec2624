"""Errors shared across packages, in a module that imports nothing (no import cycles)."""


class ConfigError(ValueError):
    """A configuration problem, phrased for the person who wrote the file."""
