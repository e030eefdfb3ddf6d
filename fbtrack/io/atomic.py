"""Atomic outputs: a reader never sees a half-written file or folder.

Everything fbtrack writes goes through these helpers: the content is written to a temporary
sibling (same folder, so the final rename is an atomic ``os.replace`` on one file system) and only
renamed onto the target once it is complete. If anything fails the temporary is removed, so a
killed or crashed run leaves either the old output or the new one, never a truncated one.

Temporary names start with ``.`` and contain ``.tmp`` so that globs such as ``*.csv`` skip them.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from fbtrack.errors import InputError

__all__ = ["atomic_output_dir", "atomic_path", "atomic_write_bytes", "atomic_write_text"]


def _temp_name(path: Path, tag: str = "tmp") -> Path:
    """A fresh, unused sibling name of ``path`` that keeps its suffix (libraries such as
    ``cv2.imwrite`` or ``DataFrame.to_parquet`` pick the format from it)."""
    token = secrets.token_hex(4)
    return path.with_name(f".{path.stem}.{tag}-{token}{path.suffix}")


def _fsync_dir(folder: Path) -> None:
    # Make the rename itself durable; not all platforms allow opening a folder.
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (parents are created). Returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)
    return path


def atomic_write_text(path: str | Path, text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically, encoded as ``encoding`` with ``\\n`` line ends.
    Returns the path."""
    return atomic_write_bytes(path, text.encode(encoding))


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path to write with any library; it replaces ``path`` on success.

    The temporary is a sibling with the same suffix that does not exist yet. If the block raises,
    or leaves no file behind, the temporary is deleted and ``path`` is untouched::

        with atomic_path("results/trajectory.nc") as tmp:
            dataset.to_netcdf(tmp)
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_name(path)
    try:
        yield tmp
        if not tmp.is_file():
            raise FileNotFoundError(f"{tmp}: nothing was written to the temporary file for {path}")
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            if tmp.is_dir():
                shutil.rmtree(tmp)
            else:
                tmp.unlink()
        raise
    _fsync_dir(path.parent)


def _non_empty_dir(path: Path) -> bool:
    return path.is_dir() and any(path.iterdir())


@contextlib.contextmanager
def atomic_output_dir(path: str | Path, overwrite: bool = False) -> Iterator[Path]:
    """A temporary sibling folder that becomes ``path`` when the block succeeds.

    Parameters
    ----------
    path:
        The output folder to create.
    overwrite:
        If ``False`` (default) an existing non-empty ``path`` is an error (raised before anything
        is written, and checked again before the final rename). If ``True`` the old folder is
        replaced as a whole, and only once the new one is complete.

    Raises
    ------
    InputError
        ``path`` is a file, or a non-empty folder and ``overwrite`` is ``False``.

    On any exception inside the block the temporary folder is removed, so no partial output
    folder is ever left behind.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError("output folder path is an existing file", path)
    if _non_empty_dir(path) and not overwrite:
        raise InputError("output folder exists and is not empty (choose another folder, or "
                         "remove it, or ask for overwrite)", path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}.tmp-"))
    try:
        yield tmp
        old = None
        if path.exists():
            if _non_empty_dir(path):
                if not overwrite:
                    raise InputError("output folder appeared while writing it and is not "
                                     "empty; the new output was discarded", path)
                old = path.with_name(f".{path.name}.old-{secrets.token_hex(4)}")
                os.replace(path, old)
            else:
                path.rmdir()
        try:
            os.replace(tmp, path)
        except BaseException:
            if old is not None:  # put the previous output back
                os.replace(old, path)
            raise
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    _fsync_dir(path.parent)
