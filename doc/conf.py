"""Sphinx configuration of the heli_lmi_ros manual (rosdoc2 layout: doc/conf.py beside the pages)."""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))
import tables  # noqa: E402  (doc/tables.py, importable once doc/ is on the path)

project = "heli_lmi_ros"
author = "heli_lmi_ros developers"
extensions = ["sphinx.ext.autodoc", "numpydoc", "myst_parser"]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build"]
numpydoc_show_class_members = False
numpydoc_validation_checks: set[str] = set()
autodoc_mock_imports = tables.ROS_MODULES
myst_enable_extensions = ["dollarmath"]
html_theme = "alabaster"


def setup(app: object) -> None:
    """Generate the parameter and topic tables before the build reads the sources."""
    tables.write(Path(__file__).resolve().parent / "generated")
