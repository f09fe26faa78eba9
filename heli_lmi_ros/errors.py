"""Exceptions the package raises for bad input and failed synthesis."""


class ConfigError(ValueError):
    """A configuration value is missing, malformed or out of range; the message names it."""


class SynthesisError(RuntimeError):
    """Synthesis did not return usable gains; the message is its one-line reason."""
