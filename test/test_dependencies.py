"""Every import is declared (pip: setup.py, ROS: package.xml), and CI runs the README's test command.

A module the package or its tests import that no declaration provides works on the machine that has it
installed by hand and fails on a fresh one (the README's quick start, a rosdep install).
"""

from __future__ import annotations

import ast
import functools
import importlib.metadata
import importlib.util
import re
import shlex
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# The distributions of the imports named otherwise, for a machine that lacks them (colcon on a ROS install)
DISTRIBUTION_OF = {"yaml": "pyyaml", "mcap_ros2": "mcap-ros2-support", "distributed": "dask"}  # dask[distributed]


def _canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _setup_keywords() -> dict[str, object]:
    """The literal keyword arguments of the setup() call in setup.py."""
    tree = ast.parse((ROOT / "setup.py").read_text(encoding="utf-8"))
    call = next(n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "setup")
    out = {}
    for kw in call.keywords:
        try:
            out[kw.arg] = ast.literal_eval(kw.value)
        except ValueError:  # computed arguments (packages, data_files) carry no requirements
            continue
    return out


def _requirement_names(requirements: list[str]) -> set[str]:
    """The distributions the requirements name, and those their extras (``dask[distributed]``) bring."""
    names = set()
    for r in requirements:
        name, extras = re.match(r"([A-Za-z0-9._-]+)(?:\[([^]]*)\])?", r).groups()
        names.add(_canonical(name))
        for extra in (extras or "").split(","):
            if not extra.strip():
                continue
            try:
                brought = importlib.metadata.requires(name) or []
            except importlib.metadata.PackageNotFoundError:  # not installed: the extra's members are unknown
                continue
            names |= {
                _canonical(re.match(r"[A-Za-z0-9._-]+", b).group(0))
                for b in brought
                if f"extra == '{extra.strip()}'" in b.replace('"', "'")
            }
    return names


def _package_xml(*tags: str) -> set[str]:
    root = ET.parse(ROOT / "package.xml").getroot()
    return {e.text.strip() for tag in tags for e in root.iter(tag)}


@functools.cache
def _imports(folder: Path) -> dict[str, Path]:
    """Top-level absolute imports of every .py file under ``folder``: {module: first file importing it}."""
    found: dict[str, Path] = {}
    for path in sorted(folder.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            elif isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "importorskip":
                names = [node.args[0].value]
            else:
                continue
            for name in names:
                found.setdefault(name.split(".")[0], path)
    return found


@functools.cache
def _providers() -> dict[str, list[str]]:
    return importlib.metadata.packages_distributions()


def _undeclared(folder: str, pip: set[str], ros: set[str], local: set[str]) -> list[str]:
    """The imports of ``folder`` that neither a pip requirement nor a package.xml dependency provides."""
    providers = _providers()
    missing = []
    for module, path in _imports(ROOT / folder).items():
        if module in sys.stdlib_module_names or module in local or module in ros:
            continue
        # installed: the distributions that provide it; not installed: its own name must be declared
        dists = {_canonical(d) for d in providers.get(module, [])}
        if importlib.util.find_spec(module) is None or not dists:
            dists = {_canonical(DISTRIBUTION_OF.get(module, module))}
        if not dists & (pip | {_canonical(r) for r in ros}):
            missing.append(f"{module} (imported by {path.relative_to(ROOT)}; provided by {sorted(dists)})")
    return missing


def test_the_package_imports_only_what_it_declares() -> None:
    kw = _setup_keywords()
    pip = _requirement_names(kw["install_requires"]) | _requirement_names(kw["extras_require"]["distributed"])
    ros = _package_xml("depend", "exec_depend", "build_depend")
    assert _undeclared("heli_lmi_ros", pip, ros, {"heli_lmi_ros"}) == []


def _undeclared_by_tests(left_out: str = "") -> list[str]:
    """:func:`_undeclared` for test/, against the test extra and package.xml less the dependency ``left_out``."""
    kw = _setup_keywords()
    test_extra = [r for r in kw["extras_require"]["test"] if _requirement_names([r]) != {left_out}]
    pip = _requirement_names(kw["install_requires"]) | _requirement_names(test_extra)
    ros = _package_xml("depend", "exec_depend", "build_depend", "test_depend") - {left_out}
    local = {p.stem for p in (ROOT / "test").glob("*.py")} | {"heli_lmi_ros"}
    return _undeclared("test", pip, ros, local)


def test_the_tests_import_only_what_the_test_extra_and_package_xml_declare() -> None:
    assert _undeclared_by_tests() == []


@pytest.mark.parametrize("dep", ["hypothesis", "control", "mcap-ros2-support", "builtin_interfaces"])
def test_a_dependency_left_out_is_named(dep: str) -> None:
    missing = _undeclared_by_tests(left_out=dep)
    assert len(missing) == 1 and dep in missing[0], missing


def _readme_test_command() -> str:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    lines = [ln for ln in readme.splitlines() if 'pip install ".[test]"' in ln and "pytest" in ln]
    assert len(lines) == 1, lines  # the quick start's second command
    return lines[0].split("&&")[-1].strip()


def test_ci_runs_the_readmes_test_command_and_installs_what_it_needs() -> None:
    command = _readme_test_command()
    ci = [ln.strip() for ln in (ROOT / ".ci" / "run").read_text(encoding="utf-8").splitlines()]
    assert ci[-1] == command
    # options of pytest plugins need the plugin: -n is pytest-xdist's
    if "-n" in shlex.split(command):
        assert "pytest-xdist" in _requirement_names(_setup_keywords()["extras_require"]["test"])
