"""Step scenarios from YAML files, and the ``scenario`` parameter ('paper', a path, or '')."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from heli_lmi_ros.core.reference import Scenario, paper_scenario, parse_scenario
from heli_lmi_ros.errors import ConfigError, yaml_error_line


def load_scenario(path: str, p: int) -> Scenario:
    """Load a scenario YAML file (see :func:`parse_scenario`)."""
    try:
        with open(path, encoding="utf-8") as fh:
            data = yaml.safe_load(fh)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read scenario ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise ConfigError(yaml_error_line(Path(path), exc)) from None
    return parse_scenario(data, p, path)


def scenario_from(params: Mapping[str, Any], p: int) -> Scenario | None:
    """Read the ``scenario`` parameter: 'paper', a YAML path, or '' (None: no scenario)."""
    if params["scenario"] == "paper":
        return paper_scenario(p, params["duration"])
    return load_scenario(params["scenario"], p) if params["scenario"] else None
