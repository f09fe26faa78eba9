"""Where the package's shared files (``config/``) live once installed; output directories that appear whole."""

from __future__ import annotations

import os
import shutil
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from heli_lmi_ros.errors import ConfigError

PACKAGE = "heli_lmi_ros"


def share_dir() -> Path:
    """Find the package's share directory: ament index, then ``sys.prefix/share``, then the source tree.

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


def check_new_output(path: Path, what: str, force: bool = False) -> None:
    """Refuse an output path that is a file, or a non-empty directory unless ``force``.

    Raises
    ------
    ConfigError
        One line naming ``what`` (e.g. ``--out``) and the path.
    """
    if path.is_symlink() or (path.exists() and not path.is_dir()):
        raise ConfigError(f"{what} {path}: exists and is not a directory")
    if path.is_dir() and any(path.iterdir()) and not force:
        raise ConfigError(f"{what} {path}: directory exists and is not empty; choose a new one or pass --force")


@contextmanager
def staged_output(path: str | Path, what: str, force: bool = False) -> Iterator[Path]:
    """Yield a directory to write ``path``'s contents into; it becomes ``path`` only if the block succeeds.

    The staging directory sits beside ``path`` (same file system, so the final rename is atomic)
    and is created before the block runs, so an unwritable place is refused before any work.  On
    any exception it is removed with every parent this created, and ``path`` is left as it was.
    With ``force`` an existing non-empty ``path`` is replaced at the end.

    Raises
    ------
    ConfigError
        ``path`` refused (see :func:`check_new_output`) or its place cannot be written (one line).
    """
    path = Path(path)
    check_new_output(path, what, force)
    created = [p for p in (path.parent, *path.parent.parents) if not p.exists()]
    stage = path.parent / f".{path.name}.partial-{os.getpid()}"
    try:
        stage.mkdir(parents=True)
    except OSError as exc:
        _remove_created(created)
        raise ConfigError(f"{what} {path}: cannot create it ({exc.strerror or exc})") from None
    try:
        yield stage
        if path.is_dir():
            old = path.parent / f".{path.name}.replaced-{os.getpid()}"
            path.rename(old)
            stage.rename(path)
            shutil.rmtree(old)
        else:
            stage.rename(path)
    except BaseException as exc:  # noqa: B902  (any failure, Ctrl-C too, removes the stage; re-raised below)
        shutil.rmtree(stage, ignore_errors=True)
        _remove_created(created)
        if isinstance(exc, OSError):
            where = f" {Path(exc.filename).name}" if exc.filename else ""
            raise ConfigError(f"{what} {path}: cannot write{where} ({exc.strerror or exc}); nothing was kept") from None
        raise


def _remove_created(created: list[Path]) -> None:
    for p in created:  # deepest first
        try:
            p.rmdir()
        except OSError:
            return
