"""The package's layers, checked on its source: imports go down, cores touch no files, rclpy only in the nodes."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "heli_lmi_ros"

#: Bottom to top; a module may import from its own layer and the ones below it.
LAYERS = (
    ("errors", "paths", "topics"),
    ("model",),
    ("core", "scenario_file"),
    ("certify",),
    ("design",),
    ("settings",),
    ("pipeline", "gains_file"),
    ("runtime",),
    ("bag",),
    ("sim",),
    ("analysis",),
    ("figures",),
    ("cli", "nodes", "launching"),
)
RANK = {name: k for k, layer in enumerate(LAYERS) for name in layer}
#: The cores the nodes and runs wrap: no files, no bags, no plots.
CORES = ("core", "runtime")
FILE_IO = {"io", "os", "pathlib", "shutil", "tempfile", "json", "yaml", "mcap", "rosbags", "matplotlib"}
ROS = {"rclpy", "launch", "launch_ros", "launch_testing", "rosidl_runtime_py"}


def _modules() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob("*.py") if p.name != "__init__.py")


def _unit(path: Path) -> str:
    """Return the layer entry a module belongs to: its sub-package, or its own name at the top."""
    parts = path.relative_to(PACKAGE).with_suffix("").parts
    return parts[0]


def _imports(path: Path) -> list[tuple[str, int]]:
    """Return ``(module, line)`` of every import in ``path`` outside ``if TYPE_CHECKING:`` blocks."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    skipped = {
        id(n)
        for block in ast.walk(tree)
        if isinstance(block, ast.If) and isinstance(block.test, ast.Name) and block.test.id == "TYPE_CHECKING"
        for stmt in block.body
        for n in ast.walk(stmt)
    }
    out = []
    for n in ast.walk(tree):
        if id(n) in skipped:
            continue
        if isinstance(n, ast.Import):
            out += [(a.name, n.lineno) for a in n.names]
        elif isinstance(n, ast.ImportFrom) and n.level == 0 and n.module:
            base = [f"{n.module}.{a.name}" for a in n.names] if n.module == "heli_lmi_ros" else [n.module]
            out += [(m, n.lineno) for m in base]
    return out


def test_every_module_has_a_layer():
    assert sorted({_unit(p) for p in _modules()} - set(RANK)) == []


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_go_down_the_layers(path):
    own = RANK[_unit(path)]
    upward = [(m, line) for m, line in _imports(path) if m.startswith("heli_lmi_ros.") and RANK[m.split(".")[1]] > own]
    assert upward == [], f"{path.name} (layer {own}) imports from above it"


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_ros_is_imported_by_the_nodes_and_launch_pieces_only(path):
    ros = [(m, line) for m, line in _imports(path) if m.split(".")[0] in ROS]
    assert ros == [] or _unit(path) in ("nodes", "launching")


@pytest.mark.parametrize(
    "path", [p for p in _modules() if _unit(p) in CORES], ids=lambda p: str(p.relative_to(PACKAGE))
)
def test_cores_touch_no_files(path):
    io = [(m, line) for m, line in _imports(path) if m.split(".")[0] in FILE_IO]
    tree = ast.parse(path.read_text(encoding="utf-8"))
    opens = [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "open"]
    assert (io, opens) == ([], [])


def test_the_layer_checks_see_an_upward_import(tmp_path):
    """The checker itself: an import of a higher layer, or one hidden in a function, is seen; TYPE_CHECKING is not."""
    src = tmp_path / "m.py"
    src.write_text(
        "from typing import TYPE_CHECKING\n"
        "from heli_lmi_ros import pipeline\n"
        "def f():\n    import yaml\n"
        "if TYPE_CHECKING:\n    from heli_lmi_ros.sim.embedded import RunResult\n"
    )
    assert _imports(src) == [("typing", 1), ("heli_lmi_ros.pipeline", 2), ("yaml", 4)]
