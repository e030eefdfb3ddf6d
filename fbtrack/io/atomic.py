"""Atomic outputs: a reader never sees a half-written file or folder.

Everything fbtrack writes goes through these helpers: the content is written to a temporary
sibling (same folder, so the final rename is an atomic ``os.replace`` on one file system) and only
renamed onto the target once it is complete. If anything fails the temporary is removed, so a
killed or crashed run leaves either the old output or the new one, never a truncated one.

Temporary names start with ``.``, contain ``.tmp-`` and a random token (so two processes writing
one target never share a temporary), and keep the target's suffix, so that globs such as ``*.csv``
skip them and libraries that pick the format from the suffix still work.

Files and folders are created with the permissions the user's umask allows (``0o666`` / ``0o777``
masked), as ``open`` would: colleagues on a shared machine can read the results when the umask
lets them (``tempfile.mkstemp`` would force ``0o600``).

A folder that cannot be written (read-only, or a file where the folder should be) and a full disk
raise :class:`OutputError` naming the path, with nothing left behind.
"""

from __future__ import annotations

import contextlib
import errno
import os
import secrets
import shutil
from collections.abc import Iterator
from pathlib import Path

from fbtrack.errors import InputError

__all__ = ["OutputError", "atomic_output_dir", "atomic_path", "atomic_write_bytes",
           "atomic_write_text", "ensure_folder", "is_temporary"]

#: What a temporary name holds (see :func:`is_temporary`).
TEMP_TAG = ".tmp-"


class OutputError(InputError, OSError):
    """An output could not be written: a read-only folder, a file where a folder should be, or
    a full disk. An :class:`~fbtrack.errors.InputError` (one clear line on the command line) and
    an ``OSError`` (``errno`` kept) at once."""

    def __init__(self, problem: str, path: str | Path | None = None,
                 code: int | None = None) -> None:
        InputError.__init__(self, problem, path)
        self.errno = code


def _explain(exc: OSError, path: Path) -> OutputError | None:
    """The :class:`OutputError` an ``OSError`` of writing ``path`` means, or None."""
    code = exc.errno
    if code in (errno.ENOSPC, errno.EDQUOT):
        return OutputError("no space left on the device (disk full or quota reached) while "
                           "writing; the previous file, if any, is kept and nothing partial "
                           "was left", path, code)
    if code in (errno.EACCES, errno.EPERM, errno.EROFS):
        return OutputError("cannot write here: permission denied (is the folder read-only?)",
                           path, code)
    if code in (errno.ENOTDIR, errno.EEXIST):
        return OutputError("cannot create the folder: a file of that name is in the way",
                           path, code)
    return None


def ensure_folder(folder: str | Path) -> Path:
    """Create ``folder`` (and its parents) if needed; a file in the way, or a folder that cannot
    be created, is an :class:`OutputError` naming it. Returns the folder."""
    folder = Path(folder)
    for p in (folder, *folder.parents):
        if p.exists():
            if not p.is_dir():
                raise OutputError("is a file, not a folder (move it away: results are written "
                                  f"into {folder})", p, errno.ENOTDIR)
            break
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise (_explain(exc, folder) or exc) from None
    return folder


def is_temporary(path: str | Path) -> bool:
    """Whether ``path`` is the name of one of these helpers' temporaries."""
    name = Path(path).name
    return name.startswith(".") and TEMP_TAG in name


def _temp_name(path: Path, tag: str = "tmp") -> Path:
    """A fresh sibling name of ``path`` that keeps its suffix (libraries such as
    ``cv2.imwrite`` or ``DataFrame.to_parquet`` pick the format from it)."""
    token = secrets.token_hex(6)
    return path.with_name(f".{path.stem}.{tag}-{token}{path.suffix}")


def _create_temp(path: Path) -> tuple[int, Path]:
    """Open a new temporary sibling of ``path`` for writing, exclusively (``O_EXCL``), with the
    umask's permissions. Returns (file descriptor, its path)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0)
    while True:
        tmp = _temp_name(path)
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:  # pragma: no cover - 48 random bits
            continue


def _fsync_dir(folder: Path) -> None:
    # Make the rename itself durable; not all platforms allow opening a folder.
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (parents are created). Returns the path.

    Raises :class:`OutputError` (nothing left behind) where the folder cannot be written or the
    disk is full."""
    path = Path(path)
    ensure_folder(path.parent)
    tmp = None
    try:
        fd, tmp = _create_temp(path)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        if isinstance(exc, OSError) and not isinstance(exc, OutputError):
            err = _explain(exc, path)
            if err is not None:
                raise err from None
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

    A folder that cannot be written, or a full disk, raises :class:`OutputError`.
    """
    path = Path(path)
    ensure_folder(path.parent)
    # Reserve the name (O_EXCL, umask permissions), then free it for the library to create:
    # the random token keeps it unique, and the file the library creates gets the umask too.
    try:
        fd, tmp = _create_temp(path)
    except OSError as exc:
        raise (_explain(exc, path) or exc) from None
    os.close(fd)
    os.unlink(tmp)
    try:
        yield tmp
        if not tmp.is_file():
            raise FileNotFoundError(f"{tmp}: nothing was written to the temporary file for {path}")
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            if tmp.is_dir():
                shutil.rmtree(tmp)
            else:
                tmp.unlink()
        if isinstance(exc, OSError) and not isinstance(exc, OutputError | FileNotFoundError):
            err = _explain(exc, path)
            if err is not None:
                raise err from None
        raise
    _fsync_dir(path.parent)


def _non_empty_dir(path: Path) -> bool:
    return path.is_dir() and any(path.iterdir())


def _make_temp_dir(path: Path) -> Path:
    """A new, empty temporary sibling folder of ``path`` with the umask's permissions."""
    while True:
        tmp = path.with_name(f".{path.name}{TEMP_TAG}{secrets.token_hex(6)}")
        try:
            os.mkdir(tmp, 0o777)
            return tmp
        except FileExistsError:  # pragma: no cover - 48 random bits
            continue
        except OSError as exc:
            raise (_explain(exc, path) or exc) from None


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
    ensure_folder(path.parent)
    tmp = _make_temp_dir(path)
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
