"""Reading videos frame by frame with their container timestamps (PyAV).

Network-camera exports may drop or duplicate frames, so fbtrack never assumes ``index / fps``:
:class:`VideoReader` reads each frame's presentation timestamp, and :func:`frame_timing_report`
flags gaps and duplicates.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fbtrack.errors import InputError


@dataclass(frozen=True)
class VideoInfo:
    """What the container says about a video: ``frame_count``, nominal ``fps``, ``size`` (w, h)."""

    path: Path
    frame_count: int
    fps: float
    size: tuple[int, int]


class VideoReader:
    """Sequential reader of one video, yielding BGR ``uint8`` frames (H, W, 3).

    Errors (missing, unreadable or truncated file) raise :class:`InputError` naming the file.
    """

    def __init__(self, path: str | Path) -> None:
        import av

        self.path = Path(path)
        if not self.path.is_file():
            raise InputError("video file not found", self.path)
        try:
            self._container = av.open(str(self.path))
        except Exception as exc:  # PyAV raises several error types for bad files
            raise InputError(f"cannot open video: {exc}", self.path) from None
        if not self._container.streams.video:
            self._container.close()
            raise InputError("file has no video stream", self.path)
        stream = self._container.streams.video[0]
        self._stream = stream
        rate = stream.average_rate or stream.guessed_rate
        fps = float(rate) if rate else 0.0
        frames = int(stream.frames or 0)
        if frames == 0 and stream.duration is not None and stream.time_base is not None:
            frames = int(round(float(stream.duration * stream.time_base) * fps))
        self.info = VideoInfo(self.path, frames, fps,
                              (int(stream.codec_context.width), int(stream.codec_context.height)))

    def __enter__(self) -> VideoReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._container.close()

    def frames(self, start: int = 0, stop: int | None = None,
               gray: bool = False) -> Iterator[tuple[int, float, np.ndarray]]:
        """Yield ``(index, timestamp_s, image)`` for frames ``start <= index < stop``.

        ``image`` is BGR (H, W, 3) ``uint8``, or (H, W) grey if ``gray``. Seeking is by decoding
        from the start (exact for every codec); ``start`` frames are decoded and skipped.
        """
        import av

        fmt = "gray" if gray else "bgr24"
        index = -1
        self._container.seek(0)
        try:
            for frame in self._container.decode(self._stream):
                index += 1
                if index < start:
                    continue
                if stop is not None and index >= stop:
                    break
                ts = float(frame.pts * frame.time_base) if frame.pts is not None else index / (
                    self.info.fps or 1.0)
                yield index, ts, frame.to_ndarray(format=fmt)
        except av.error.FFmpegError as exc:
            raise InputError(f"video is corrupt or truncated after frame {index}: {exc}",
                             self.path) from None

    def timestamps(self) -> np.ndarray:
        """Presentation timestamps (N,) in s of every frame, read from the packets (no decoding)."""
        pts = []
        self._container.seek(0)
        tb = self._stream.time_base
        for packet in self._container.demux(self._stream):
            if packet.pts is not None and packet.size > 0:
                pts.append(float(packet.pts * tb))
        return np.sort(np.asarray(pts, float))


def read_info(path: str | Path) -> VideoInfo:
    """Container metadata of a video (opens and closes it)."""
    with VideoReader(path) as reader:
        return reader.info


@dataclass(frozen=True)
class FrameTiming:
    """Frame-timing check of one video: indices after which frames were dropped or duplicated."""

    dropped_after: np.ndarray   # frame indices followed by a gap > 1.5 frame periods
    duplicated: np.ndarray      # frame indices whose timestamp repeats the previous one
    period: float               # median frame period, s


def frame_timing_report(timestamps: np.ndarray, fps: float) -> FrameTiming:
    """Flag dropped and duplicated frames from timestamps (N,) s against the nominal ``fps``."""
    ts = np.asarray(timestamps, float)
    d = np.diff(ts)
    period = float(np.median(d)) if len(d) else 1.0 / fps
    nominal = 1.0 / fps
    return FrameTiming(
        dropped_after=np.nonzero(d > 1.5 * nominal)[0],
        duplicated=np.nonzero(d < 0.25 * nominal)[0] + 1,
        period=period,
    )
