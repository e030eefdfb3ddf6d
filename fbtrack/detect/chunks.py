"""The chunked, resumable loop over one camera's video.

:func:`track_camera` steps a :class:`~fbtrack.detect.tracker.CameraTracker` over the frames
``start <= index < stop`` in chunks of ``chunk_frames`` frames; each finished chunk is written
to ``chunk_dir`` as ``chunk_<start>.parquet`` (its rows), ``chunk_<start>.bg.npz`` (the running
background at its end; only the newest is kept) and, last, ``chunk_<start>.json`` (the settings'
fingerprint, the row count and the tracker state): the JSON file's presence marks the chunk as
finished, so a killed run continues from its last finished chunk and gives the same table as an
uninterrupted one.
"""

from __future__ import annotations

import io
import json
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import pandas as pd

from fbtrack.detect.backends import Backend, Frame, prefetched, video_frames
from fbtrack.detect.params import DetectParams
from fbtrack.detect.repeats import ChangeMeter
from fbtrack.detect.tracker import RAW_COLUMNS, CameraTracker, TrackState
from fbtrack.errors import InputError
from fbtrack.io.atomic import atomic_path, atomic_write_bytes, atomic_write_text, ensure_folder

__all__ = ["track_camera"]


class FrameSource(Protocol):
    """An open reader of a camera's frames (:class:`~fbtrack.detect.camera_pass.CameraSetup`'s
    ``stream``): :meth:`tail` gives the frames from the tracking pass's first previous frame on."""

    def tail(self) -> Iterator[Frame]: ...

    def close(self) -> None: ...


def _write_chunk(chunk_dir: Path, start: int, rows: list[dict[str, Any]], state: TrackState,
                 fingerprint: str, arrays: dict[str, np.ndarray] | None = None) -> None:
    """Write one finished chunk: its rows, the running background's ``arrays`` at its end (or
    None) and, last, the state file that marks it finished. Each file is written atomically
    (:mod:`fbtrack.io.atomic`: a unique temporary, renamed; nothing left on a failure), so two
    runs writing one chunk do not collide and a killed run leaves no half-written chunk."""
    df = pd.DataFrame(rows)
    with atomic_path(chunk_dir / f"chunk_{start:07d}.parquet") as tmp:
        df.to_parquet(tmp, index=False)
    if arrays is not None:
        # The running background at the chunk's end; only the newest one is needed to resume.
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        atomic_write_bytes(chunk_dir / f"chunk_{start:07d}.bg.npz", buf.getvalue())
        for old in chunk_dir.glob("chunk_*.bg.npz"):
            if old.name != f"chunk_{start:07d}.bg.npz":
                old.unlink(missing_ok=True)
    # The state file is written last: its presence marks the chunk as finished.
    atomic_write_text(chunk_dir / f"chunk_{start:07d}.json", json.dumps(
        {"fingerprint": fingerprint, "start": start, "n_rows": len(rows),
         "state": state.to_json()}))


def _finished_chunks(chunk_dir: Path, first: int, stop: int, size: int, fingerprint: str
                     ) -> tuple[list[pd.DataFrame], int, TrackState | None, Path | None]:
    """The finished chunks from ``first`` on, the frame to continue from, the saved state and
    the last finished chunk's background arrays file (None if there is no finished chunk)."""
    parts, state = [], None
    start = first
    last: Path | None = None
    while start < stop:
        meta_path = chunk_dir / f"chunk_{start:07d}.json"
        data_path = chunk_dir / f"chunk_{start:07d}.parquet"
        if not (meta_path.is_file() and data_path.is_file()):
            break
        try:
            meta = json.loads(meta_path.read_text())
            part = pd.read_parquet(data_path)
        except (OSError, ValueError):
            break
        if meta.get("fingerprint") != fingerprint or len(part) != meta.get("n_rows"):
            break
        parts.append(part)
        state = TrackState.from_json(meta["state"])
        last = chunk_dir / f"chunk_{start:07d}.bg.npz"
        start = min(start + size, stop)
    return parts, start, state, last


def track_camera(video: str | Path, tracker_factory: Callable[[TrackState | None],
                 CameraTracker], start: int, stop: int, chunk_dir: str | Path,
                 fingerprint: str, params: DetectParams, backend: Backend,
                 progress: bool = True, pts: np.ndarray | None = None,
                 source: FrameSource | None = None) -> pd.DataFrame:
    """Detect in frames ``start <= index < stop`` of ``video``, resumably.

    ``tracker_factory(state)`` builds the camera's tracker (from a saved state when resuming).
    Finished chunks of ``params.chunk_frames`` frames are kept in ``chunk_dir`` (with the
    settings' ``fingerprint``); a later call continues after the last finished chunk.
    Returns the rows (one per frame, :data:`RAW_COLUMNS` + colour features + ``change``, the
    whole-frame change from the frame before, :class:`~fbtrack.detect.repeats.ChangeMeter`,
    NaN for a first frame without one). ``pts``: the
    video's frame timestamps (:attr:`~fbtrack.detect.backends.VideoMeta.pts`), to seek to the
    first frame instead of decoding the frames before it. ``source``: an open reader (with
    ``tail()`` giving frames from ``start - 1`` on, and ``close()``), used instead of opening the
    video when nothing is resumed; closed otherwise.
    """
    from tqdm.auto import tqdm

    chunk_dir = ensure_folder(chunk_dir)
    size = params.chunk_frames
    parts, resume_at, state, arrays = _finished_chunks(chunk_dir, start, stop, size, fingerprint)
    tracker = tracker_factory(state)
    if tracker.running is not None and state is not None:
        try:
            with np.load(arrays) as data:        # type: ignore[arg-type]
                tracker.running.load_arrays(dict(data))
            tracker.backend.set_background(tracker.running.background)
        except (OSError, ValueError, KeyError, TypeError):
            # No saved background: start again from the beginning (same result, slower).
            parts, resume_at = [], start
            tracker = tracker_factory(None)
    name = tracker.camera.name
    bar = tqdm(total=stop - start, initial=resume_at - start, desc=f"detect {name}",
               unit="frame", disable=not progress, leave=False)
    rows: list[dict[str, Any]] = []
    chunk_start = resume_at
    if source is not None and (resume_at != start or resume_at >= stop):
        source.close()                  # resuming later on: seek there instead
        source = None
    if resume_at < stop:
        frames = source.tail() if source is not None else prefetched(
            video_frames(video, max(resume_at - 1, 0), stop, params.threads, pts=pts),
            params.prefetch)
        source = backend.stream(frames)
        prev: Frame | None = None
        last_index = resume_at - 1
        meter = ChangeMeter()     # whole-frame change, for repeated pictures (detect.repeats)
        for frame in source:
            change = meter(frame.luma)
            if frame.index < resume_at:
                prev = frame
                continue
            if prev is None:
                prev = frame  # no frame before the first: the difference is empty
            row = tracker.step(prev, frame)
            row["change"] = change
            rows.append(row)
            prev = frame
            last_index = frame.index
            bar.update(1)
            if frame.index + 1 - chunk_start >= size or frame.index + 1 == stop:
                _write_chunk(chunk_dir, chunk_start, rows, tracker.state, fingerprint,
                             tracker.running.to_arrays() if tracker.running is not None else None)
                parts.append(pd.DataFrame(rows))
                rows = []
                chunk_start = frame.index + 1
        if last_index + 1 < stop:
            raise InputError(f"video ended at frame {last_index + 1}, expected {stop} frames "
                             "(truncated file?)", video)
    bar.close()
    if not parts:
        return pd.DataFrame(columns=list(RAW_COLUMNS))
    return pd.concat(parts, ignore_index=True)
