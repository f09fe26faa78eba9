"""Model files the tests derive from the packaged one."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from heli_lmi_ros.paths import config_file

#: Every control derivative: zeroing them leaves (A_a, B2) unstabilisable.
CONTROL_KEYS = ("Alon", "Blat", "Zcol", "Ncol", "Nped")


def no_controls() -> dict[str, Any]:
    """The default model's mapping with every control derivative set to 0."""
    data = yaml.safe_load(config_file("raptor90se_hover.yaml").read_text())
    for key in CONTROL_KEYS:
        data["parameters"][key]["value"] = 0.0
    return data


def write_no_controls(directory: Path) -> Path:
    """Write :func:`no_controls` to ``directory/no_controls.yaml`` and return the path."""
    path = Path(directory) / "no_controls.yaml"
    path.write_text(yaml.safe_dump(no_controls()))
    return path
