"""Exceptions the package raises for bad input and failed synthesis; one-line YAML error text."""

from __future__ import annotations

from pathlib import Path

import yaml


class ConfigError(ValueError):
    """A configuration value is missing, malformed or out of range; the message names it."""


class SynthesisError(RuntimeError):
    """Synthesis did not return usable gains; the message is its one-line reason."""


def yaml_error_line(path: Path, exc: yaml.YAMLError) -> str:
    """One line for a YAML syntax error: ``file:line:column: problem``."""
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    where = f"{path}:{mark.line + 1}:{mark.column + 1}" if mark is not None else str(path)
    return f"{where}: not valid YAML: {' '.join(problem.split())}"
