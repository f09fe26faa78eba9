"""Where the package's shared files (``config/``) live once installed."""

from __future__ import annotations

import sys
from pathlib import Path

PACKAGE = "heli_lmi_ros"


def share_dir() -> Path:
    """The package's share directory: ament index, then ``sys.prefix/share``, then the source tree.

    ``colcon build`` and ``pip install .`` both install ``config/`` and ``launch/`` under
    ``<prefix>/share/heli_lmi_ros``; an editable or in-tree run uses the repository itself.
    """
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory(PACKAGE))
    except Exception:  # noqa: BLE001 - ament missing or package not in the index
        pass
    candidates = (Path(sys.prefix) / "share" / PACKAGE, Path(__file__).resolve().parents[1])
    for candidate in candidates:
        if (candidate / "config").is_dir():
            return candidate
    raise FileNotFoundError(f"no share directory with config/ for {PACKAGE} in {[str(c) for c in candidates]}")


def config_file(name: str) -> Path:
    """Path of ``config/<name>`` in the share directory."""
    return share_dir() / "config" / name
