"""Content fingerprints, stage manifests and the experiment lock (no config here).

* :func:`file_sha256`: the SHA-256 of a file's whole content. Hashing runs at about 1 GB/s, so
  every file is hashed in full (videos included); within one process a file whose size,
  modification time (ns), inode and device are unchanged is not hashed twice (as git's index
  does), except a file modified in the last two seconds, whose time stamp cannot yet tell a
  second edit apart ("racy git").
* :class:`Manifest`: the record a stage writes **last**, atomically, once every output is in
  place (``results/manifests/<stage>.json``): the fingerprint of what it read (each input file's
  hash, its settings, fbtrack's version) and the hash of each output. A stage is done only if its
  manifest exists, matches the current inputs and its outputs still hash as recorded
  (:func:`output_problems`).
* :class:`ExperimentLock`: one run at a time per experiment (``results/.lock``, holding the pid
  and host), with stale-lock detection.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import secrets
import socket
import sys
import threading
import time
from collections.abc import Iterator, Mapping
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from fbtrack.errors import FbtrackError
from fbtrack.io.atomic import OutputError, _explain, atomic_write_text, ensure_folder

__all__ = ["MANIFEST_FORMAT", "LockError", "Manifest", "ExperimentLock", "digest",
           "file_sha256", "read_manifest", "write_manifest", "output_problems", "now_iso"]

#: Version of the manifest file layout.
MANIFEST_FORMAT = 1
_BLOCK = 1 << 20
_RACY_NS = 2_000_000_000
_hash_cache: dict[tuple, str] = {}
_cache_lock = threading.Lock()


def now_iso() -> str:
    """The current UTC time, ISO 8601 to the second."""
    return datetime.now(UTC).replace(microsecond=0).isoformat()


def file_sha256(path: str | Path) -> str:
    """The hex SHA-256 of the file's content (see the module docstring for the cache)."""
    path = Path(path)
    for _ in range(3):
        st = path.stat()
        key = (str(path), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)
        with _cache_lock:
            hit = _hash_cache.get(key)
        if hit is not None:
            return hit
        h = hashlib.sha256()
        with open(path, "rb") as fh:
            while block := fh.read(_BLOCK):
                h.update(block)
        after = path.stat()
        if (after.st_ino, after.st_size, after.st_mtime_ns) != (st.st_ino, st.st_size,
                                                                 st.st_mtime_ns):
            continue  # written while we read it: read again
        value = h.hexdigest()
        if time.time_ns() - st.st_mtime_ns > _RACY_NS:
            with _cache_lock:
                if len(_hash_cache) > 100_000:
                    _hash_cache.clear()
                _hash_cache[key] = value
        return value
    return value


def _json_default(obj: Any) -> Any:
    if isinstance(obj, Path):
        return obj.as_posix()
    if isinstance(obj, set | frozenset | tuple):
        return list(obj)
    return str(obj)  # TOML dates and times, numpy scalars


def canonical_json(obj: Any) -> str:
    """``obj`` as JSON with sorted keys and no spaces (the form that is hashed)."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=_json_default,
                      ensure_ascii=False)


def digest(obj: Any) -> str:
    """The hex SHA-256 of ``obj``'s canonical JSON."""
    return hashlib.sha256(canonical_json(obj).encode("utf-8")).hexdigest()


@dataclass
class Manifest:
    """The committed record of one stage's outputs in one results folder.

    ``inputs``: label (a path relative to the experiment folder, or absolute) -> ``{"role": what
    it is, "sha256": hex or None (missing)}``; ``settings``: the resolved settings the stage ran
    with (JSON-able); ``outputs``: path relative to the results folder -> ``{"sha256", "size"}``;
    ``fingerprint``: the digest of stage, version, settings and input hashes (what decides
    whether the stage is up to date); ``group``: the experiments fitted together, if any.
    """

    stage: str
    fingerprint: str
    fbtrack_version: str
    settings: dict[str, Any]
    inputs: dict[str, dict[str, Any]]
    outputs: dict[str, dict[str, Any]] = field(default_factory=dict)
    group: list[str] | None = None
    started: str = ""
    finished: str = ""
    seconds: float = 0.0
    host: str = ""
    pid: int = 0
    format: int = MANIFEST_FORMAT

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=1, sort_keys=True, default=_json_default) + "\n"


def read_manifest(path: str | Path) -> Manifest | None:
    """The manifest at ``path``, or None if there is none or it cannot be read as one (a
    manifest from another fbtrack layout counts as none: the stage is redone)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        if data.get("format") != MANIFEST_FORMAT:
            return None
        return Manifest(**data)
    except (OSError, ValueError, TypeError, AttributeError):
        return None


def write_manifest(path: str | Path, manifest: Manifest) -> Path:
    """Write ``manifest`` atomically (the stage's commit point)."""
    return atomic_write_text(path, manifest.to_json())


def output_problems(manifest: Manifest, root: Path) -> list[str]:
    """What is wrong with the outputs a manifest records (paths relative to ``root``): a file
    missing or changed since it was written. Empty when all hash as recorded."""
    out = []
    for rel, rec in sorted(manifest.outputs.items()):
        p = root / rel
        if not p.is_file():
            out.append(f"{rel} is missing")
        elif p.stat().st_size != rec.get("size") or file_sha256(p) != rec.get("sha256"):
            out.append(f"{rel} changed since the stage wrote it")
    return out


# --------------------------------------------------------------------------------------------
# The experiment lock
# --------------------------------------------------------------------------------------------

class LockError(FbtrackError):
    """Another fbtrack run holds the experiment's lock."""


#: A held lock's file is touched this often (s) ...
HEARTBEAT_S = 30.0
#: ... and a lock file untouched for this long (s) is stale, whatever host holds it.
STALE_AFTER_S = 600.0

_held: dict[Path, list] = {}   # lock path -> [thread id, depth, ExperimentLock]
_held_lock = threading.Lock()


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True     # someone else's process
    return True


class ExperimentLock:
    """One fbtrack run at a time on one experiment: ``results/.lock``.

    The file is created exclusively (``O_EXCL``) and holds the pid, host, start time and command
    of the run holding it; a thread touches it every :data:`HEARTBEAT_S` s. Re-entrant within
    one thread (a pipeline run holds it while each stage takes it again). A lock is stale, and
    is broken, when its holder ran on this host and its process is gone, or when the file has
    not been touched for :data:`STALE_AFTER_S` s (a holder on another host that died).

    Raises :class:`LockError` naming the holder while another run holds it, and
    :class:`~fbtrack.io.atomic.OutputError` where the results folder cannot be written.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path).absolute()
        self.token = secrets.token_hex(8)
        self._stop = threading.Event()
        self._beat: threading.Thread | None = None

    # -- the file -------------------------------------------------------------------------------
    def _record(self) -> dict[str, Any]:
        return {"pid": os.getpid(), "host": socket.gethostname(), "started": now_iso(),
                "command": " ".join(sys.argv)[:300], "token": self.token}

    def _holder(self) -> dict[str, Any] | None:
        try:
            return json.loads(self.path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None

    def _is_stale(self, holder: dict[str, Any] | None) -> bool:
        try:
            age = time.time() - self.path.stat().st_mtime
        except FileNotFoundError:
            return True
        if holder is None or not isinstance(holder, dict):
            return age > 10.0          # half-written by a run that died creating it
        if age > STALE_AFTER_S:
            return True
        if holder.get("host") == socket.gethostname():
            pid = holder.get("pid")
            if not isinstance(pid, int) or not _pid_alive(pid):
                return True
            if pid == os.getpid():     # this process, but no thread of it holds it
                with _held_lock:
                    return self.path not in _held
        return False

    def _break(self, seen: dict[str, Any] | None) -> None:
        """Remove a stale lock, once, even if several runs find it stale together."""
        breaker = self.path.with_name(self.path.name + ".break")
        try:
            fd = os.open(breaker, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            with contextlib.suppress(OSError):
                if time.time() - breaker.stat().st_mtime > 30.0:
                    breaker.unlink()
            return
        os.close(fd)
        try:
            if self._holder() == seen:
                with contextlib.suppress(FileNotFoundError):
                    self.path.unlink()
        finally:
            with contextlib.suppress(OSError):
                breaker.unlink()

    def _try_create(self) -> bool:
        try:
            fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            return False
        except OSError as exc:
            raise (_explain(exc, self.path.parent) or exc) from None
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(json.dumps(self._record()) + "\n")
        return True

    # -- taking and giving back -----------------------------------------------------------------
    def acquire(self) -> ExperimentLock:
        me = threading.get_ident()
        with _held_lock:
            entry = _held.get(self.path)
            if entry is not None and entry[0] == me:
                entry[1] += 1
                return entry[2]
        ensure_folder(self.path.parent)
        for _ in range(5):
            if self._try_create():
                break
            holder = self._holder()
            if self._is_stale(holder):
                self._break(holder)
                continue
            raise LockError(self._busy_message(holder))
        else:
            raise LockError(self._busy_message(self._holder()))
        with _held_lock:
            _held[self.path] = [me, 1, self]
        self._beat = threading.Thread(target=self._heartbeat, daemon=True,
                                      name=f"fbtrack-lock-{self.path.parent.name}")
        self._beat.start()
        return self

    def _busy_message(self, holder: dict[str, Any] | None) -> str:
        if holder is None:
            return (f"{self.path}: another fbtrack run is starting on this experiment (its lock "
                    "file is being written); try again in a moment")
        where = "" if holder.get("host") == socket.gethostname() else \
            f" on host {holder.get('host')}"
        if holder.get("pid") == os.getpid() and holder.get("host") == socket.gethostname():
            who = "another thread of this process"
        else:
            who = f"another fbtrack run (pid {holder.get('pid')}{where})"
        return (f"{who} holds {self.path} (since {holder.get('started')}: "
                f"{holder.get('command', '?')}); wait for it to finish, or remove the file if "
                "that run is gone")

    def _heartbeat(self) -> None:
        while not self._stop.wait(HEARTBEAT_S):
            with contextlib.suppress(OSError):
                os.utime(self.path)

    def release(self) -> None:
        with _held_lock:
            entry = _held.get(self.path)
            if entry is None:
                return
            entry[1] -= 1
            if entry[1] > 0:
                return
            del _held[self.path]
            owner = entry[2]
        owner._stop.set()
        holder = owner._holder()
        if holder is not None and holder.get("token") == owner.token:
            with contextlib.suppress(OSError):
                owner.path.unlink()

    def __enter__(self) -> ExperimentLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


@contextlib.contextmanager
def locked(paths: list[Path]) -> Iterator[None]:
    """Hold the locks at ``paths`` (duplicates once, taken in sorted order so that two runs
    locking overlapping sets cannot deadlock)."""
    held: list[ExperimentLock] = []
    try:
        for p in sorted({Path(p).absolute() for p in paths}):
            held.append(ExperimentLock(p).acquire())
        yield
    finally:
        for lk in reversed(held):
            lk.release()


def outputs_record(files: Mapping[str, Path]) -> dict[str, dict[str, Any]]:
    """``{relative name: {"sha256", "size"}}`` of existing output files."""
    return {rel: {"sha256": file_sha256(p), "size": p.stat().st_size}
            for rel, p in sorted(files.items())}


__all__ += ["locked", "outputs_record", "canonical_json", "OutputError"]
