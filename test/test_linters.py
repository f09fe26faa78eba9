"""The ament_python linters as tests, each skipped cleanly where its tool is absent."""

from __future__ import annotations

import importlib.util
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("args", [["check"], ["format", "--check"]])
def test_ruff(args):
    if importlib.util.find_spec("ruff") is None:
        pytest.skip("ruff is not installed")
    proc = subprocess.run([sys.executable, "-m", "ruff", *args, str(ROOT)], capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_ament_flake8(monkeypatch):
    """The whole package directory, as a Jazzy package's ``main_with_errors(argv=[])`` checks it, with our config.

    test/flake8.cfg tunes the standard Jazzy plugin set (quotes, import order, docstrings, builtins, comprehensions,
    blind except, class newline, deprecated) to ruff's choices.  Without ament_flake8, which only wraps flake8,
    flake8 itself runs with the same configuration and paths.  flake8 resolves the config's per-file-ignores
    patterns (``test/*``) against the working directory, so the check runs from the package root wherever pytest
    was started (started elsewhere, the test/ ignores are lost: 285 more errors).
    """
    if importlib.util.find_spec("flake8") is None:
        pytest.skip("flake8 is not installed")
    monkeypatch.chdir(ROOT)
    argv = ["--config", str(ROOT / "test" / "flake8.cfg"), str(ROOT)]
    try:
        from ament_flake8.main import main_with_errors
    except ImportError:
        proc = subprocess.run([sys.executable, "-m", "flake8", *argv], capture_output=True, text=True, check=False)
        errors = proc.stdout.splitlines()
        assert proc.returncode == 0, f"{len(errors)} flake8 error(s): {errors[:10]} {proc.stderr[-500:]}"
        return
    rc, errors = main_with_errors(argv=argv)
    assert rc == 0, f"{len(errors)} flake8 error(s): {errors[:10]}"


def test_ament_xmllint():
    try:
        import ament_xmllint.main  # noqa: F401
    except ImportError:
        pytest.skip("ament_xmllint is not installed (ROS 2 ament_lint)")
    if shutil.which("xmllint") is None:
        pytest.skip("xmllint executable not found")
    code = "import sys; from ament_xmllint.main import main; sys.exit(main(sys.argv[1:]))"
    proc = subprocess.run(
        [sys.executable, "-c", code, str(ROOT / "package.xml")], capture_output=True, text=True, check=False
    )
    if proc.returncode and "failed to load external entity" in proc.stdout + proc.stderr:
        pytest.skip("the package_format3 schema is not reachable from this machine (no network)")
    assert proc.returncode == 0, proc.stdout + proc.stderr
