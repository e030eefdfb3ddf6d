"""Decoding in a separate process, the frames handed over in shared memory.

Why a process and not a thread: PyAV holds the GIL for part of each frame (the Python side of the
decode loop, the frame objects) and the tracker holds it for its own Python work, so a decode
thread and the tracker keep waiting for each other. A decoder process has its own interpreter:
with a core to spare, detection then costs little more than the decoding itself.

One decoder process (:class:`DecodeServer`, running :func:`_serve`) serves
every stream of a run in turn, so it starts once (about half a second, overlapped with the
caller's own setup). It is a plain subprocess, not :mod:`multiprocessing`: a spawned child would
re-import the user's script (``__main__``), and a forked one would inherit JAX's and the tracker's
threads. For each stream the worker decodes with :func:`fbtrack.detect.backends.video_frames` (the
same seeking, numbering and errors) and copies each frame's three 4:2:0 planes into one of a
ring of slots of a memory-mapped file in ``/dev/shm``; :func:`process_frames` wraps a slot as a
:class:`~fbtrack.detect.backends.Frame` without copying and gives it back ``hold`` frames later.
Messages are JSON lines over the pipes.

Where there is no ``/dev/shm`` (not Linux), or for pixel formats other than limited-range
``yuv420p`` (full-range ``yuvj420p``, RGB), :func:`open_frames` uses the decode thread of
:func:`~fbtrack.detect.backends.prefetched` instead.
"""

from __future__ import annotations

import atexit
import json
import mmap
import os
import select
import subprocess
import sys
import uuid
from collections import deque
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from fbtrack.detect.backends import Frame, i420_colour, prefetched, video_frames
from fbtrack.errors import InputError

#: Where the frame rings live (a RAM file system; without it, frames are decoded by a thread).
SHM_DIR = Path("/dev/shm")
#: Seconds the consumer waits for a message before checking that the worker is still alive.
POLL_S = 1.0
#: The decoders a caller can ask for.
DECODERS = ("process", "thread")


def _plane_shapes(width: int, height: int) -> tuple[tuple[int, int], ...]:
    """(rows, cols) of the Y, U and V planes of a 4:2:0 frame."""
    c = ((height + 1) // 2, (width + 1) // 2)
    return (height, width), c, c


def slot_bytes(width: int, height: int) -> int:
    """Bytes of one frame slot (the three planes, uint8)."""
    return sum(r * c for r, c in _plane_shapes(width, height))


def _slot_views(buf: Any, n_slots: int, width: int, height: int
                ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(Y, U, V) uint8 views of each slot of the mapped ring ``buf``."""
    shapes = _plane_shapes(width, height)
    size = slot_bytes(width, height)
    out = []
    for k in range(n_slots):
        off = k * size
        planes = []
        for r, c in shapes:
            planes.append(np.ndarray((r, c), np.uint8, buffer=buf, offset=off))
            off += r * c
        out.append((planes[0], planes[1], planes[2]))
    return out


class _Lines:
    """JSON messages, one per line, over a pipe's file descriptor: non-blocking reads with a
    timeout (``select``), so either side can notice the other has gone."""

    def __init__(self, read_fd: int, write_fd: int) -> None:
        self.read_fd, self.write_fd = read_fd, write_fd
        self._buf = b""
        self._lines: deque[bytes] = deque()

    def send(self, msg: dict[str, Any]) -> None:
        data = (json.dumps(msg) + "\n").encode()
        while data:
            data = data[os.write(self.write_fd, data):]

    def receive(self, timeout: float | None) -> dict[str, Any] | None:
        """The next message, or None after ``timeout`` s without one (None: wait). Raises
        EOFError when the other side has closed the pipe."""
        while not self._lines:
            ready, _, _ = select.select([self.read_fd], [], [], timeout)
            if not ready:
                return None
            chunk = os.read(self.read_fd, 1 << 16)
            if not chunk:
                raise EOFError("pipe closed")
            *done, self._buf = (self._buf + chunk).split(b"\n")
            self._lines.extend(done)
        return json.loads(self._lines.popleft())


# -- the worker (child process) -----------------------------------------------------------------
def _decode_stream(cmd: dict[str, Any], io: _Lines) -> None:
    """Decode one stream into the ring named by ``cmd``; report frames, then one final message
    (``end``, ``stopped``, ``format`` or ``error``) carrying the stream's id."""
    sid = cmd["id"]
    width, height, n_slots = int(cmd["width"]), int(cmd["height"]), int(cmd["slots"])
    with open(cmd["ring"], "r+b") as fh:
        ring = mmap.mmap(fh.fileno(), n_slots * slot_bytes(width, height))
    views = _slot_views(ring, n_slots, width, height)
    free = set(range(n_slots))
    pts = np.asarray(cmd["pts"], float) if cmd.get("pts") is not None else None
    final: dict[str, Any] = {"id": sid, "kind": "end"}
    try:
        for fr in video_frames(cmd["path"], int(cmd["start"]), cmd["stop"], int(cmd["threads"]),
                               pts=pts):
            if fr.chroma is None or fr.luma.shape != (height, width):
                final = {"id": sid, "kind": "format", "index": fr.index}
                break
            stopped = False
            while True:        # take what the consumer says; wait only when no slot is free
                msg = io.receive(None if not free else 0.0)
                if msg is None:
                    break
                if msg.get("free") is not None:
                    free.add(int(msg["free"]))
                elif msg.get("stop"):
                    stopped = True
                    break
            if stopped:
                final = {"id": sid, "kind": "stopped"}
                break
            slot = free.pop()
            y, u, v = views[slot]
            np.copyto(y, fr.luma)
            np.copyto(u, fr.chroma[0])
            np.copyto(v, fr.chroma[1])
            io.send({"id": sid, "kind": "frame", "slot": slot, "index": fr.index,
                     "pts": fr.pts})
    except InputError as exc:
        final = {"id": sid, "kind": "error", "problem": exc.problem,
                 "path": str(exc.path) if exc.path is not None else cmd["path"]}
    except Exception as exc:      # reported rather than lost with the process
        final = {"id": sid, "kind": "error", "problem": f"the decoder failed: {exc!r}",
                 "path": cmd["path"]}
    finally:
        del views       # the map is unmapped with its last view
    if final["kind"] != "stopped":
        # The consumer may still send frees (and a stop) for this stream: take them until it
        # acknowledges the end, so they are not read as the next stream's.
        io.send(final)
        while True:               # frees and a late stop are dropped here
            msg = io.receive(None)
            if msg is not None and msg.get("done") == sid:
                return
    else:
        io.send(final)


def _serve() -> None:
    """The worker's main loop: one ``open`` command after another, until ``quit`` or EOF."""
    proto_out = os.dup(1)
    os.dup2(2, 1)                  # anything printed goes to stderr, not into the protocol
    io = _Lines(0, proto_out)
    io.send({"kind": "ready"})
    while True:
        try:
            cmd = io.receive(None)
        except EOFError:
            return
        if cmd is None or cmd.get("cmd") == "quit":
            return
        if cmd.get("cmd") == "open":
            try:
                _decode_stream(cmd, io)
            except EOFError:
                return


# -- the consumer ---------------------------------------------------------------------------------
def _make_ring(path: Path, size: int) -> tuple[Path, mmap.mmap] | None:
    """A file of ``size`` bytes in the RAM file system, its pages reserved (a container's small
    ``/dev/shm`` must fail here, not with SIGBUS at the first write), mapped; None if there is
    no room."""
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o600)
    except OSError:
        return None
    try:
        os.posix_fallocate(fd, 0, size)
        return path, mmap.mmap(fd, size)
    except OSError:
        path.unlink(missing_ok=True)
        return None
    finally:
        os.close(fd)


class DecodeServer:
    """One decoder process serving streams one at a time (:meth:`frames`)."""

    def __init__(self) -> None:
        env = dict(os.environ)
        # The child must import this same fbtrack (a checkout, not only an installed copy).
        root = str(Path(__file__).resolve().parents[2])
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH")
                                    else "")
        self.proc = subprocess.Popen(
            [sys.executable, "-c", "from fbtrack.detect.decode_process import _serve; _serve()"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.io = _Lines(self.proc.stdout.fileno(), self.proc.stdin.fileno())
        self._ready = False
        self.busy = False

    def alive(self) -> bool:
        return self.proc.poll() is None

    def _receive(self, path: str | Path) -> dict[str, Any]:
        while True:
            try:
                msg = self.io.receive(POLL_S)
            except EOFError:
                msg = None
                self.proc.wait(timeout=5)
            if msg is not None:
                return msg
            if not self.alive():
                raise InputError("the decoder process ended without a result (killed, or out "
                                 "of memory?)", path)

    def frames(self, path: str | Path, start: int, stop: int | None, threads: int,
               pts: np.ndarray | None, size: tuple[int, int], depth: int, hold: int
               ) -> Iterator[Frame]:
        """See :func:`process_frames`."""
        if not self._ready:
            if self._receive(path).get("kind") != "ready":
                raise InputError("the decoder process did not start", path)
            self._ready = True
        width, height = int(size[0]), int(size[1])
        n_slots = int(depth) + int(hold) + 1
        sid = uuid.uuid4().hex
        made = _make_ring(SHM_DIR / f"fbtrack-{os.getpid()}-{sid}",
                          n_slots * slot_bytes(width, height))
        if made is None:            # no room in /dev/shm: decode in a thread instead
            yield from prefetched(video_frames(path, start, stop, threads, pts=pts), depth)
            return
        ring_path, ring = made
        views: list | None = _slot_views(ring, n_slots, width, height)
        held: deque[int] = deque()
        final: dict[str, Any] | None = None
        self.busy = True
        try:
            self.io.send({"cmd": "open", "id": sid, "path": str(path), "start": int(start),
                          "stop": None if stop is None else int(stop), "threads": int(threads),
                          "pts": None if pts is None else np.asarray(pts, float).tolist(),
                          "ring": str(ring_path), "slots": n_slots, "width": width,
                          "height": height})
            while True:
                msg = self._receive(path)
                if msg.get("id") != sid:
                    continue
                if msg["kind"] != "frame":
                    final = msg
                    break
                held.append(int(msg["slot"]))
                while len(held) > hold:
                    self.io.send({"free": held.popleft()})
                y, u, v = views[int(msg["slot"])]
                yield Frame(int(msg["index"]), float(msg["pts"]), y, i420_colour(y, u, v),
                            chroma=(u, v))
        finally:
            try:
                self._finish(sid, final, path)
            except (InputError, OSError, EOFError):
                self.proc.kill()        # a worker out of step is not reused
            self.busy = False
            # Not ring.close(): the caller may still hold the last frames (NumPy views keep the
            # map alive, not its buffer export), so the mapping goes with the last of them.
            views = ring = None
            held.clear()
            ring_path.unlink(missing_ok=True)
        if final["kind"] == "error":
            raise InputError(final["problem"], final["path"])
        if final["kind"] == "format":
            yield from prefetched(video_frames(path, int(final["index"]), stop, threads,
                                               pts=pts), depth)

    def _finish(self, sid: str, final: dict[str, Any] | None, path: str | Path) -> None:
        """End stream ``sid`` in step with the worker: stop it if the consumer closed early,
        and acknowledge its final message (the worker then waits for the next command)."""
        if not self.alive():
            return
        if final is None:                # closed early: stop the worker's stream
            self.io.send({"stop": True})
            while True:
                msg = self._receive(path)
                if msg.get("id") == sid and msg.get("kind") != "frame":
                    final = msg
                    break
        if final.get("kind") != "stopped":
            self.io.send({"done": sid})

    def close(self) -> None:
        if self.alive():
            try:
                self.io.send({"cmd": "quit"})
                self.proc.wait(timeout=5)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait()


_server: DecodeServer | None = None


def decode_server() -> DecodeServer:
    """The process's decoder server, started on first use (and again if it died)."""
    global _server
    if _server is None or not _server.alive():
        _server = DecodeServer()
        atexit.register(_server.close)
    return _server


def start_decoder() -> None:
    """Start the decoder process now (it takes about half a second), so that it is ready when
    the first stream is opened; a no-op where frames are decoded by a thread."""
    if SHM_DIR.is_dir():
        decode_server()


def process_frames(path: str | Path, start: int, stop: int | None, threads: int,
                   pts: np.ndarray | None, size: tuple[int, int], depth: int = 4,
                   hold: int = 2) -> Iterator[Frame]:
    """The frames ``start <= index < stop`` of a video, as
    :func:`~fbtrack.detect.backends.video_frames` gives them, decoded ``depth`` frames ahead by
    the decoder process.

    Parameters
    ----------
    size: (width, height) px of the video's frames.
    depth: frames decoded ahead.
    hold: frames the consumer keeps using after taking them (the tracker: the previous and the
        current one, 2). A frame's pixels live in a shared slot that is reused once ``hold``
        newer frames have been taken: copy what must outlive that.

    Decoding errors raise :class:`InputError` here, naming the file. Closing the generator
    stops the stream.
    """
    server = decode_server()
    if server.busy:             # a stream is open already (nested readers): use a thread
        yield from prefetched(video_frames(path, start, stop, threads, pts=pts), depth)
        return
    yield from server.frames(path, start, stop, threads, pts, size, depth, hold)


def open_frames(path: str | Path, start: int, stop: int | None, threads: int,
                pts: np.ndarray | None, size: tuple[int, int], depth: int,
                decoder: str = "process", hold: int = 2) -> Iterator[Frame]:
    """Frames decoded ahead of the caller: by the decoder process (``decoder="process"``, where
    ``/dev/shm`` exists), else by a thread (:func:`~fbtrack.detect.backends.prefetched`);
    ``depth`` < 1: in the caller's thread. ``hold``: see :func:`process_frames`."""
    if decoder not in DECODERS:
        raise InputError(f"unknown decoder {decoder!r} (known: {', '.join(DECODERS)})")
    if depth < 1:
        return video_frames(path, start, stop, threads, pts=pts)
    if decoder == "process" and SHM_DIR.is_dir():
        return process_frames(path, start, stop, threads, pts, size, depth, hold)
    return prefetched(video_frames(path, start, stop, threads, pts=pts), depth)
