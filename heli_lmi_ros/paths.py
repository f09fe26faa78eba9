"""Where the package's shared files (``config/``) live once installed; outputs that appear whole or not at all."""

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


def check_new_file(path: Path, what: str, force: bool = False) -> None:
    """Refuse an output file path that is a directory or a symbolic link, or an existing file unless ``force``.

    Raises
    ------
    ConfigError
        One line naming ``what`` (e.g. ``--out``) and the path.
    """
    if path.is_symlink():
        raise ConfigError(f"{what} {path}: exists and is a symbolic link")
    if path.is_dir():
        raise ConfigError(f"{what} {path}: exists and is a directory")
    if path.exists() and not force:
        raise ConfigError(f"{what} {path}: file exists; choose a new name or pass --force")


def write_new_file(path: str | Path, text: str, what: str, force: bool = False) -> Path:
    """Write ``text`` to ``path`` so that the file appears whole or not at all (the file's :func:`staged_output`).

    The text goes to a temporary file beside ``path`` (same file system), is flushed to disk and then
    linked (new file) or renamed (``force``) onto ``path``; missing parents are created, and removed
    again on failure.  Without ``force`` an existing ``path`` is refused, also one created meanwhile.

    Raises
    ------
    ConfigError
        ``path`` refused (see :func:`check_new_file`) or not writable (one line; nothing is left behind).
    """
    path = Path(path)
    check_new_file(path, what, force)
    created = [p for p in (path.parent, *path.parent.parents) if not p.exists()]
    tmp = path.parent / f".{path.name}.partial-{os.getpid()}"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        if force:
            os.replace(tmp, path)
        else:
            try:
                os.link(tmp, path)  # unlike a rename, fails if the path appeared since the check
            except FileExistsError:
                raise ConfigError(f"{what} {path}: file exists; choose a new name or pass --force") from None
            tmp.unlink()
        _fsync_dir(path.parent)
    except BaseException as exc:  # noqa: B902  (any failure, Ctrl-C too, removes the temporary file; re-raised)
        tmp.unlink(missing_ok=True)
        _remove_created(created)
        if isinstance(exc, OSError):
            raise ConfigError(f"{what} {path}: cannot write ({exc.strerror or exc}); nothing was kept") from None
        raise
    return path


def _fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _remove_created(created: list[Path]) -> None:
    for p in created:  # deepest first
        try:
            p.rmdir()
        except OSError:
            return
