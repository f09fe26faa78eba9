"""Exceptions the package raises for bad input and failed synthesis."""


class ConfigError(ValueError):
    """A configuration value is missing, malformed or out of range; the message names it."""


class SynthesisError(RuntimeError):
    """Synthesis did not return usable gains; ``result`` carries the diagnostic."""

    def __init__(self, message: str, result: object | None = None) -> None:
        super().__init__(message)
        self.result = result
