"""Synchronising the three cameras: lights-off dark frames, offsets, insertion, frame times.

The paper's method (Appendix 1): the working-section LEDs are switched off for a short spell
before insertion; the first dark frame of every video gives each camera's frame offset, which
is confirmed at the first lit frame when the LEDs come back on. The videos are then trimmed to
the insertion: the first frame after the hatch closes, on which the sample appears in every
view, the same scene frame in all views.

Pipeline of :func:`sync_experiment` (one decode pass per camera, over a bounded window):

1. :class:`VideoScanner` decodes the start of a video cheaply (PyAV ``thread_type="AUTO"``, the
   luma plane only, no colour conversion) and keeps a small area-averaged grey thumbnail and
   the mean brightness of every frame; packet timestamps of the whole video come from the
   container (demux, no decoding), and the tail is decoded to catch truncated files.
2. :func:`find_dark_event` finds the longest run of frames darker than a threshold placed
   half-way between the lit level (median brightness) and the dark level: relative to the
   video's own levels, never an absolute number, so ambient light and exposure do not matter.
3. :func:`estimate_offsets` turns the events into per-camera offsets to the reference camera,
   from lights-off (frame indices) and from lights-on, and in container time; the residual
   disagreement is reported (frames and sub-frame).
4. :func:`find_insertion` finds, per camera, the first frame after lights-on where a compact
   bright region new to the background appears and persists; :func:`consensus_insertion`
   maps the candidates onto the reference clock and takes the earliest one confirmed by
   another view, so that the insertion is the same scene frame in all views.
5. Manual overrides from the experiment file's ``[sync]`` table replace any of these steps.

All frame indices are per camera, counted in presentation order from 0. Times are seconds; the
synchronised clock has t = 0 at the insertion frame (:meth:`SyncResult.frame_to_time`).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from fbtrack.config import settings_from_table
from fbtrack.errors import InputError
from fbtrack.io.atomic import atomic_write_text
from fbtrack.io.video import VideoReader, frame_timing_report

__all__ = [
    "CameraSync",
    "DarkEvent",
    "SyncOffsets",
    "SyncParams",
    "SyncResult",
    "VideoScanner",
    "consensus_insertion",
    "dark_event_from_brightness",
    "lights_signal",
    "estimate_offsets",
    "find_dark_event",
    "find_insertion",
    "load_sync",
    "sync_experiment",
    "timestamp_segments",
    "write_sync",
]

log = logging.getLogger(__name__)

SYNC_FORMAT_VERSION = 1


# --------------------------------------------------------------------------------------------
# Settings
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SyncParams:
    """Settings of the synchronisation, from the experiment file's ``[sync]`` table.

    Attributes
    ----------
    reference:
        Camera the offsets are relative to (default: the first of front, left, top present).
    dark_search_seconds:
        How far into each video (s, from its first frame) the lights-off event is searched.
    insertion_search_seconds:
        How long after lights-on (s) the sample's first appearance is searched.
    min_dark_frames:
        Shortest dark spell accepted (frames); shorter dips (exposure glitches) are ignored.
    min_drop:
        The dark level must be at least this fraction below the lit level (0.35: the dark
        frames are at most 65 % as bright as the lit ones), else there is no dark event.
    thumb_width:
        Width (px) of the area-averaged grey thumbnails the scan keeps per frame.
    background_frames:
        Lit frames before lights-off whose median is the insertion background.
    persist_frames:
        Consecutive frames the new bright region must be present in to count as the sample.
    min_contrast:
        Least brightness (grey levels, 0-255) of the new region above the gain-corrected
        background; the actual threshold is the larger of this and ``noise_sigmas`` times
        the thumbnail's robust noise level.
    noise_sigmas:
        See ``min_contrast``.
    max_region_fraction:
        Largest area of the new region as a fraction of the image (compactness); a larger
        change (hatch, a person, exposure jump) is not the sample.
    max_region_extent:
        Largest width and height of the new region as a fraction of the image's.
    length_tolerance_seconds:
        Largest difference (s) between the cameras' recorded durations after insertion.
    fps_tolerance:
        Largest relative difference between a camera's frame period and the others'.
    insertion_frame:
        Manual insertion frame per camera (index in that camera's video).
    offset_frames:
        Manual frame offset per camera relative to the reference camera (positive: the event
        happens that many frames later in this camera's video than in the reference's).
    """

    reference: str | None = None
    dark_search_seconds: float = 60.0
    insertion_search_seconds: float = 30.0
    min_dark_frames: int = 3
    min_drop: float = 0.35
    thumb_width: int = 192
    background_frames: int = 15
    persist_frames: int = 5
    min_contrast: float = 20.0
    noise_sigmas: float = 6.0
    max_region_fraction: float = 0.05
    max_region_extent: float = 0.3
    length_tolerance_seconds: float = 1.0
    fps_tolerance: float = 0.01
    insertion_frame: dict[str, int] = field(default_factory=dict)
    offset_frames: dict[str, int] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, table: Mapping[str, Any], path: str | Path | None = None,
                  cameras: tuple[str, ...] | None = None) -> SyncParams:
        """Validate a ``[sync]`` table; unknown keys and bad values raise :class:`InputError`."""
        def per_camera(key: str) -> Callable[[Any], dict[str, int]]:
            def convert(value: Any) -> dict[str, int]:
                if not isinstance(value, dict):
                    raise ValueError(f"must be a table of camera = frame, e.g. {key}.front = 120")
                out = {}
                for cam, v in value.items():
                    if cameras is not None and cam not in cameras:
                        raise ValueError(f"{cam}: no video for camera '{cam}' (cameras: "
                                         f"{', '.join(cameras)})")
                    if isinstance(v, bool) or not isinstance(v, int):
                        raise ValueError(f"{cam} must be an integer frame, got {v!r}")
                    if key == "insertion_frame" and v < 0:
                        raise ValueError(f"{cam} must be >= 0, got {v}")
                    out[cam] = int(v)
                return out
            return convert

        def reference(value: Any) -> str:
            if not isinstance(value, str) or (cameras is not None and value not in cameras):
                raise ValueError(f"must be one of {cameras}, got {value!r}")
            return value

        # Every number is a length, a count or a fraction: > 0, except the two contrast floors.
        numeric = [f.name for f in fields(cls) if f.name not in (
            "reference", "insertion_frame", "offset_frames", "min_contrast", "noise_sigmas")]
        kwargs = settings_from_table(
            cls, table, "sync", path, positive=numeric,
            custom={"insertion_frame": per_camera("insertion_frame"),
                    "offset_frames": per_camera("offset_frames"), "reference": reference})
        return cls(**kwargs)

    def override_lines(self) -> list[str]:
        """The manual overrides in effect, as ``key = value`` lines for the report."""
        lines = [f"insertion_frame.{c} = {v}" for c, v in sorted(self.insertion_frame.items())]
        lines += [f"offset_frames.{c} = {v}" for c, v in sorted(self.offset_frames.items())]
        return lines


# --------------------------------------------------------------------------------------------
# Scanning a video cheaply
# --------------------------------------------------------------------------------------------

def _time_base(stream: Any, path: Path) -> Fraction:
    """The video stream's time base (s per pts tick); a stream without one has no timestamps."""
    tb = stream.time_base
    if tb is None:
        raise InputError("video stream has no time base: its frame timestamps cannot be read",
                         path)
    return tb


def _read_packets(path: Path) -> tuple[np.ndarray, np.ndarray, int, float]:
    """Demux a video without decoding: the container timestamps (N,) s of every frame in
    presentation order, the indices of frames whose packet repeats the previous one byte for
    byte (a recorder duplicating a frame), the frame count the header claims (0 if unknown)
    and the container's nominal rate (0 if unknown)."""
    import hashlib

    import av

    with VideoReader(path) as reader:   # open errors (missing, not a video) come from here
        header_frames = reader.info.frame_count
        fps = reader.info.fps
    pts: list[float] = []
    digests: list[bytes] = []
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            tb = _time_base(stream, path)
            for packet in container.demux(stream):
                if packet.pts is None or packet.size == 0:
                    continue
                pts.append(float(packet.pts * tb))
                digests.append(hashlib.blake2b(bytes(packet), digest_size=16).digest())
    except av.error.FFmpegError as exc:
        raise InputError(f"video is unreadable (demuxing failed): {exc}", path) from None
    order = np.argsort(np.asarray(pts, float), kind="stable")
    ts = np.asarray(pts, float)[order]
    dig = [digests[i] for i in order]
    repeated = np.array([k for k in range(1, len(dig)) if dig[k] == dig[k - 1]], int)
    return ts, repeated, header_frames, fps


class VideoScanner:
    """Lazily decodes a video in order, keeping per frame a grey thumbnail and its brightness.

    Only the luma plane is read (no colour conversion), decoding uses PyAV's frame threads,
    and each frame is area-averaged to ``thumb_width`` px wide, so a scan costs little more
    than the decode itself. Memory is ``n_scanned * thumb size``; :meth:`release_before`
    frees thumbnails no longer needed.

    Attributes
    ----------
    path: the video file.
    timestamps: (N,) s, container timestamps of every frame (from packets).
    brightness: (n,) mean grey level (0-255) of each scanned frame.
    tiles: (n, 64) mean grey levels of each scanned frame's 8 x 8 tiles.
    repeated: frame indices whose packet repeats the previous one byte for byte.
    """

    def __init__(self, path: str | Path, thumb_width: int = 192, progress: bool = False,
                 label: str | None = None) -> None:
        import av

        self.path = Path(path)
        (self.timestamps, self.repeated, self.header_frames,
         self.container_fps) = _read_packets(self.path)
        if len(self.timestamps) == 0:
            raise InputError("video has no frames", self.path)
        if self.header_frames and len(self.timestamps) < self.header_frames:
            raise InputError(f"video is truncated: the header lists {self.header_frames} frames "
                             f"but only {len(self.timestamps)} are in the file", self.path)
        self.thumb_width = int(thumb_width)
        self._container = av.open(str(self.path))
        self._stream = self._container.streams.video[0]
        self._stream.thread_type = "AUTO"   # frame + slice threads: the cheapest full decode
        self._decoder = self._container.decode(self._stream)
        self._brightness: list[float] = []
        self._tiles: list[np.ndarray] = []
        self._thumbs: list[np.ndarray | None] = []
        self.done = False
        self._bar = None
        if progress:
            from tqdm import tqdm

            self._bar = tqdm(total=None, desc=f"sync {label or self.path.name}", unit="frame",
                             leave=False, disable=not progress)

    # -- context manager ---------------------------------------------------------------------
    def __enter__(self) -> VideoScanner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        self._container.close()

    # -- state -------------------------------------------------------------------------------
    @property
    def n_frames(self) -> int:
        """Frames in the video (packets counted, the tail verified by decoding)."""
        return len(self.timestamps)

    @property
    def n_scanned(self) -> int:
        return len(self._brightness)

    @property
    def brightness(self) -> np.ndarray:
        return np.asarray(self._brightness, float)

    @property
    def tiles(self) -> np.ndarray:
        """(n, 64) mean grey level of each frame's 8 x 8 tiles: the lights-off search uses the
        tiles the LEDs light (a window may be a small part of the view)."""
        return np.asarray(self._tiles, np.float32).reshape(len(self._tiles), -1)

    @property
    def period(self) -> float:
        """Median frame period (s) from the container timestamps."""
        d = np.diff(self.timestamps)
        d = d[d > 0]
        if len(d):
            return float(np.median(d))
        return 1.0 / self.container_fps if self.container_fps else 1.0 / 30.0

    @property
    def fps(self) -> float:
        return 1.0 / self.period

    def thumb(self, index: int) -> np.ndarray:
        """Thumbnail (h, w) ``uint8`` of a scanned frame."""
        t = self._thumbs[index]
        if t is None:
            raise IndexError(f"thumbnail {index} was released")
        return t

    def release_before(self, index: int) -> None:
        """Free the thumbnails of frames < ``index`` (their brightness is kept)."""
        for i in range(min(index, len(self._thumbs))):
            self._thumbs[i] = None

    # -- decoding ----------------------------------------------------------------------------
    def _luma(self, frame: Any) -> np.ndarray:
        fmt = frame.format.name
        if fmt.startswith(("yuv", "yuvj", "nv12", "nv21", "gray")) and "p10" not in fmt \
                and "p12" not in fmt:
            plane = frame.planes[0]
            arr = np.frombuffer(plane, np.uint8).reshape(plane.height, plane.line_size)
            return arr[:, : plane.width]
        return frame.to_ndarray(format="gray")

    def extend_to(self, n: int) -> int:
        """Decode until ``n`` frames are scanned or the video ends; returns ``n_scanned``."""
        import av
        import cv2

        n = min(n, self.n_frames)
        while not self.done and self.n_scanned < n:
            try:
                frame = next(self._decoder)
            except StopIteration:
                self.done = True
                break
            except av.error.FFmpegError as exc:
                raise InputError(f"video is corrupt or truncated after frame "
                                 f"{self.n_scanned - 1}: {exc}", self.path) from None
            y = self._luma(frame)
            h, w = y.shape
            tw = min(self.thumb_width, w)
            th = max(1, int(round(h * tw / w)))
            thumb = y.copy() if tw == w else cv2.resize(y, (tw, th), interpolation=cv2.INTER_AREA)
            self._thumbs.append(thumb)
            self._brightness.append(float(thumb.mean()))
            self._tiles.append(cv2.resize(thumb, (8, 8), interpolation=cv2.INTER_AREA)
                               .astype(np.float32).ravel())
            if self._bar is not None:
                self._bar.update(1)
        if self.done and self.n_scanned < self.n_frames:
            raise InputError(f"video is truncated: only {self.n_scanned} of {self.n_frames} "
                             "frames could be decoded", self.path)
        return self.n_scanned

    def check_tail(self) -> None:
        """Decode the last group of pictures to check the file is complete (cheap: one seek)."""
        import av

        last = self.timestamps[-1]
        start = self.timestamps[max(0, self.n_frames - 90)]
        tb = _time_base(self._stream, self.path)
        seen = 0
        got_last = False
        try:
            with av.open(str(self.path)) as c:
                s = c.streams.video[0]
                c.seek(int(start / tb), backward=True, any_frame=False, stream=s)
                for frame in c.decode(s):
                    seen += 1
                    if frame.pts is not None and abs(float(frame.pts * tb) - last) < 1e-6:
                        got_last = True
        except av.error.FFmpegError as exc:
            raise InputError(f"video is corrupt or truncated near its end: {exc}",
                             self.path) from None
        if not got_last:
            raise InputError(f"video is truncated: its last frame (t = {last:.3f} s) cannot be "
                             f"decoded ({seen} frames decoded near the end)", self.path)


# --------------------------------------------------------------------------------------------
# Dark event
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class DarkEvent:
    """The lights-off spell in one video.

    ``first_dark`` is the first frame darker than ``threshold`` (None when the video starts
    dark, i.e. lights-off was not recorded), ``first_lit`` the first frame lit again (None when
    the search window ends dark). ``off_subframe`` / ``on_subframe`` estimate the switching
    instants in fractional frames from the brightness of the transition frames (a frame lit
    for a fraction of its exposure has an intermediate brightness). ``pts_dark`` / ``pts_lit``
    are the container timestamps (s) of ``first_dark`` / ``first_lit``.
    """

    path: Path | None
    first_dark: int | None
    first_lit: int | None
    off_subframe: float | None
    on_subframe: float | None
    pts_dark: float | None
    pts_lit: float | None
    lit_level: float
    dark_level: float
    threshold: float
    searched_frames: int
    searched_seconds: float

    @property
    def dark_frames(self) -> int | None:
        """Length of the dark spell in frames (None if an edge was not observed)."""
        if self.first_dark is None or self.first_lit is None:
            return None
        return self.first_lit - self.first_dark


@dataclass(frozen=True)
class _Levels:
    first_dark: int | None
    first_lit: int | None
    off_subframe: float | None
    on_subframe: float | None
    lit: float
    dark: float
    threshold: float


def lights_signal(tiles: np.ndarray, min_dark_frames: int = 3) -> np.ndarray:
    """Brightness (n,) of the tiles the working-section LEDs light, from tile means (n, m).

    A tile's response is its median level minus its ``min_dark_frames``-th lowest level (a dark
    spell lasts at least that long, so single dark glitches do not count); the tiles
    responding at least half as strongly as the strongest are averaged. The sample, bright, only
    raises levels and does not select tiles; where the window is a small part of the view, the
    unlit lab around it no longer dilutes the drop.
    """
    x = np.asarray(tiles, float)
    if x.ndim == 1:
        return x
    n = x.shape[0]
    if n <= min_dark_frames:
        return x.mean(axis=1)
    k = min(n - 1, max(0, min_dark_frames - 1))
    low = np.partition(x, k, axis=0)[k]
    response = np.median(x, axis=0) - low
    top = float(response.max())
    if top <= 0:
        return x.mean(axis=1)
    return x[:, response >= 0.5 * top].mean(axis=1)


def dark_event_from_brightness(brightness: np.ndarray, min_dark_frames: int = 3,
                               min_drop: float = 0.35) -> _Levels | None:
    """Find the lights-off spell in a brightness series; None if there is none.

    ``brightness`` is (n,) grey levels, or (n, m) tile levels reduced by :func:`lights_signal`.
    The lit level is the median brightness, the dark level the median of the frames below the
    mid-point between the lit level and the minimum; frames below half-way between the two
    levels are dark, and the longest dark run of at least ``min_dark_frames`` is the event.
    The drop must be at least ``min_drop`` of the lit level and ten times the lit frames'
    frame-to-frame jitter (LED flicker, noise). The thresholds are relative to the video's own
    levels: no absolute brightness is assumed.
    """
    b = lights_signal(brightness, min_dark_frames)
    n = len(b)
    if n < min_dark_frames + 1:
        return None
    lit = float(np.median(b))
    lo = float(b.min())
    if lit <= 0 or lo > (1.0 - min_drop) * lit:
        return None
    dark = float(np.median(b[b < 0.5 * (lit + lo)]))
    threshold = 0.5 * (lit + dark)
    is_dark = b < threshold
    lit_b = b[~is_dark]
    jitter = (1.4826 * float(np.median(np.abs(np.diff(lit_b) - np.median(np.diff(lit_b)))))
              if len(lit_b) > 3 else 0.0)
    if lit - dark < 10.0 * jitter:
        return None
    # runs of dark frames
    edges = np.diff(np.concatenate([[0], is_dark.astype(np.int8), [0]]))
    starts = np.nonzero(edges == 1)[0]
    stops = np.nonzero(edges == -1)[0]
    lengths = stops - starts
    ok = lengths >= min_dark_frames
    if not ok.any():
        return None
    best = int(np.argmax(np.where(ok, lengths, -1)))   # longest; the first if tied
    start, stop = int(starts[best]), int(stops[best])
    span = max(lit - dark, 1e-9)
    lit_frac = np.clip((b - dark) / span, 0.0, 1.0)   # fraction of the exposure lit
    first_dark = start if start > 0 else None
    first_lit = stop if stop < n else None
    off_sub = on_sub = None
    if first_dark is not None:
        lo_i, hi_i = max(0, start - 2), min(n, start + 2)
        off_sub = float(lo_i + lit_frac[lo_i:hi_i].sum())
    if first_lit is not None:
        lo_i, hi_i = max(0, stop - 2), min(n, stop + 2)
        on_sub = float(lo_i + (1.0 - lit_frac[lo_i:hi_i]).sum())
    return _Levels(first_dark, first_lit, off_sub, on_sub, lit, dark, threshold)


def _scan_for_dark_event(scanner: VideoScanner, params: SyncParams,
                         chunk_seconds: float = 10.0) -> DarkEvent | None:
    """Scan in chunks until a complete dark spell (followed by a second of lit frames) is
    found, or ``params.dark_search_seconds`` are searched; decoding stops early, so a spell
    near the start of a long video costs only that part of the video."""
    period = scanner.period
    n_search = max(params.min_dark_frames + 2,
                   int(np.ceil(params.dark_search_seconds / period)))
    chunk = max(params.min_dark_frames + 2, int(np.ceil(chunk_seconds / period)))
    settle = int(np.ceil(1.0 / period))   # lit frames after the spell before accepting it
    n = 0
    levels = None
    while True:
        n = scanner.extend_to(min(n + chunk, n_search))
        levels = dark_event_from_brightness(scanner.tiles, params.min_dark_frames,
                                            params.min_drop)
        complete = (levels is not None and levels.first_lit is not None
                    and n - levels.first_lit >= settle)
        at_end = n >= min(n_search, scanner.n_frames) or scanner.done
        if complete or at_end:
            break
    # A spell still dark at the end of the window: read on until the lights come back.
    while (levels is not None and levels.first_lit is None and not scanner.done
           and scanner.n_scanned < min(scanner.n_frames, 2 * n_search)):
        scanner.extend_to(scanner.n_scanned + chunk)
        levels = dark_event_from_brightness(scanner.tiles, params.min_dark_frames,
                                            params.min_drop)
    n = scanner.n_scanned
    searched_seconds = float(scanner.timestamps[n - 1] - scanner.timestamps[0]) if n else 0.0
    if levels is None:
        return None
    ts = scanner.timestamps
    return DarkEvent(
        path=scanner.path,
        first_dark=levels.first_dark,
        first_lit=levels.first_lit,
        off_subframe=levels.off_subframe,
        on_subframe=levels.on_subframe,
        pts_dark=float(ts[levels.first_dark]) if levels.first_dark is not None else None,
        pts_lit=float(ts[levels.first_lit]) if levels.first_lit is not None else None,
        lit_level=levels.lit,
        dark_level=levels.dark,
        threshold=levels.threshold,
        searched_frames=n,
        searched_seconds=searched_seconds,
    )


def _no_dark_event_error(scanner: VideoScanner, cam: str | None) -> InputError:
    n = scanner.n_scanned
    b = lights_signal(scanner.tiles) if n else np.zeros(0)
    secs = float(scanner.timestamps[n - 1] - scanner.timestamps[0]) if n else 0.0
    levels = (f"brightness of the most responsive tiles {b.min():.1f}-{b.max():.1f} "
              f"(median {np.median(b):.1f})" if n else "no frames")
    key = cam or "<camera>"
    return InputError(
        f"no lights-off dark event found in frames 0-{max(n - 1, 0)} (0-{secs:.1f} s; "
        f"{levels}); set [sync] dark_search_seconds to search further, or give "
        f"[sync] offset_frames.{key} or insertion_frame.{key} in the experiment file",
        scanner.path)


def find_dark_event(video: str | Path | VideoScanner, search_seconds: float | None = None,
                    *, min_dark_frames: int = 3, min_drop: float = 0.35, thumb_width: int = 192,
                    progress: bool = False) -> DarkEvent:
    """Find the lights-off spell in the first ``search_seconds`` (default 60 s) of a video.

    ``video`` is a path or an open :class:`VideoScanner` (which then keeps its thumbnails for
    the insertion search). Raises :class:`InputError` naming the file, the frames and seconds
    searched, and the ``[sync]`` overrides, when there is no dark event.
    """
    params = SyncParams(dark_search_seconds=60.0 if search_seconds is None else search_seconds,
                        min_dark_frames=min_dark_frames, min_drop=min_drop,
                        thumb_width=thumb_width)
    if isinstance(video, VideoScanner):
        event = _scan_for_dark_event(video, params)
        if event is None:
            raise _no_dark_event_error(video, None)
        return event
    with VideoScanner(video, thumb_width=thumb_width, progress=progress) as scanner:
        event = _scan_for_dark_event(scanner, params)
        if event is None:
            raise _no_dark_event_error(scanner, None)
        return event


# --------------------------------------------------------------------------------------------
# Offsets
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SyncOffsets:
    """Per-camera offsets to the reference camera.

    ``offset_frames[c]`` is from lights-off (``first_dark_c - first_dark_ref``; from lights-on
    where lights-off was not recorded), ``offset_frames_lit[c]`` from lights-on;
    ``offset_seconds[c]`` / ``offset_seconds_lit[c]`` the same in container time
    (``pts_c - pts_ref`` of the event frames), which dropped frames do not disturb.
    ``residual_frames`` is the largest |lights-on - lights-off| offset difference in frames,
    ``residual_subframe`` the same from the sub-frame switching estimates, and
    ``residual_seconds`` in container time.
    """

    reference: str
    offset_frames: dict[str, int]
    offset_frames_lit: dict[str, int | None]
    offset_seconds: dict[str, float | None]
    offset_seconds_lit: dict[str, float | None]
    residual_frames: int
    residual_subframe: float | None
    residual_seconds: float | None


def estimate_offsets(events: Mapping[str, DarkEvent], reference: str | None = None
                     ) -> SyncOffsets:
    """Offsets of every camera to ``reference`` (default: the first camera) from dark events.

    Lights-off gives the offset; lights-on confirms it, and the disagreement is the residual.
    Raises :class:`InputError` if the reference has neither edge, or a camera shares no
    observed edge with the reference.
    """
    if not events:
        raise InputError("no dark events to synchronise")
    ref = reference if reference is not None else next(iter(events))
    if ref not in events:
        raise InputError(f"reference camera '{ref}' has no dark event")
    r = events[ref]
    off: dict[str, int] = {}
    on: dict[str, int | None] = {}
    off_s: dict[str, float | None] = {}
    on_s: dict[str, float | None] = {}
    residual = 0
    sub_res: list[float] = []
    t_res: list[float] = []
    for cam, e in events.items():
        o_off = (e.first_dark - r.first_dark
                 if e.first_dark is not None and r.first_dark is not None else None)
        o_on = (e.first_lit - r.first_lit
                if e.first_lit is not None and r.first_lit is not None else None)
        o_first = o_off if o_off is not None else o_on
        if o_first is None:
            raise InputError(f"camera '{cam}' and the reference '{ref}' share no observed "
                             "lights-off or lights-on frame", e.path)
        off[cam] = int(o_first)
        on[cam] = o_on
        t_off = (e.pts_dark - r.pts_dark
                 if e.pts_dark is not None and r.pts_dark is not None else None)
        t_on = (e.pts_lit - r.pts_lit
                if e.pts_lit is not None and r.pts_lit is not None else None)
        off_s[cam] = t_off
        on_s[cam] = t_on
        if o_off is not None and o_on is not None:
            residual = max(residual, abs(o_on - o_off))
        if (e.off_subframe is not None and e.on_subframe is not None
                and r.off_subframe is not None and r.on_subframe is not None):
            sub_res.append(abs((e.on_subframe - r.on_subframe)
                               - (e.off_subframe - r.off_subframe)))
        if t_off is not None and t_on is not None:
            t_res.append(abs(t_on - t_off))
    return SyncOffsets(
        reference=ref,
        offset_frames=off,
        offset_frames_lit=on,
        offset_seconds=off_s,
        offset_seconds_lit=on_s,
        residual_frames=int(residual),
        residual_subframe=float(max(sub_res)) if sub_res else None,
        residual_seconds=float(max(t_res)) if t_res else None,
    )


# --------------------------------------------------------------------------------------------
# Insertion
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class _Region:
    present: bool
    centroid: tuple[float, float]
    area: int


def _new_bright_region(thumb: np.ndarray, bg: np.ndarray, valid: np.ndarray,
                       params: SyncParams) -> _Region:
    """The largest compact region of ``thumb`` brighter than the gain-corrected background."""
    import cv2

    x = thumb.astype(np.float32)
    bv = bg[valid]
    # The LEDs flicker and may come back at a slightly different level: a global gain.
    med_bg = float(np.median(bv)) if bv.size else 0.0
    gain = float(np.median(x[valid])) / med_bg if med_bg > 5.0 else 1.0
    r = x - gain * bg
    r[~valid] = 0.0
    rv = r[valid]
    sigma = 1.4826 * float(np.median(np.abs(rv - np.median(rv)))) if rv.size else 0.0
    thr = max(params.min_contrast, params.noise_sigmas * sigma)
    mask = (r > thr).astype(np.uint8)
    if not mask.any():
        return _Region(False, (np.nan, np.nan), 0)
    n, labels, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
    # The component with the most excess brightness is the candidate.
    energy = np.bincount(labels.ravel(), weights=np.maximum(r, 0).ravel(), minlength=n)
    energy[0] = -1.0
    k = int(np.argmax(energy))
    area = int(stats[k, cv2.CC_STAT_AREA])
    w, h = int(stats[k, cv2.CC_STAT_WIDTH]), int(stats[k, cv2.CC_STAT_HEIGHT])
    H, W = mask.shape
    # Compact: a hatch opening, a person or an exposure jump changes a large area at once.
    total = int(mask.sum())
    compact = (area <= params.max_region_fraction * H * W
               and w <= max(2, params.max_region_extent * W)
               and h <= max(2, params.max_region_extent * H)
               and total <= 3 * area + 4)
    return _Region(bool(compact), (float(cents[k, 0]), float(cents[k, 1])), area)


def find_insertion(scanner: VideoScanner, event: DarkEvent | None, params: SyncParams,
                   start: int | None = None) -> int | None:
    """First frame (>= lights-on) where a compact bright region new to the background appears
    and stays for ``params.persist_frames`` frames, moving at most a fifth of the image per
    frame: the sample in view after the hatch closes. None if not found in the window.

    The background is the median of lit frames before lights-off (else the first lit frames),
    corrected per frame by a global gain (LED flicker); saturated or unsteady background pixels
    (LED strips, flicker) are ignored.
    """
    if start is None:
        if event is None or event.first_lit is None:
            return None
        start = event.first_lit
    period = scanner.period
    stop = start + int(np.ceil(params.insertion_search_seconds / period))
    if event is not None and event.first_dark is not None and event.first_dark >= 3:
        hi = event.first_dark - 1          # skip the frame before dark (may be partly lit)
        lo = max(0, hi - params.background_frames)
        idx = list(range(lo, hi))
    else:
        scanner.extend_to(start + 3)
        idx = list(range(start, min(start + 3, scanner.n_scanned)))
    try:
        stack = np.stack([scanner.thumb(i).astype(np.float32) for i in idx])
    except (IndexError, ValueError):
        return None
    bg = np.median(stack, axis=0)
    spread = stack.std(axis=0) if len(idx) > 2 else np.zeros_like(bg)
    valid = (bg < 235.0) & (spread <= max(6.0, 4.0 * float(np.median(spread))))
    H, W = bg.shape
    max_jump = 0.2 * float(np.hypot(H, W))
    run_start, run_len, last = None, 0, None
    for k in range(start, stop + params.persist_frames):
        # Decode only as far as needed: the scan ends a few frames after the insertion.
        if scanner.extend_to(k + 1) <= k:
            break
        reg = _new_bright_region(scanner.thumb(k), bg, valid, params)
        if reg.present and (last is None or np.hypot(reg.centroid[0] - last[0],
                                                     reg.centroid[1] - last[1]) <= max_jump):
            if run_start is None:
                run_start = k
            run_len += 1
            last = reg.centroid
            if run_len >= params.persist_frames:
                return run_start
        elif reg.present:     # a jump: restart the run here
            run_start, run_len, last = k, 1, reg.centroid
        else:
            run_start, run_len, last = None, 0, None
        if run_start is None and k >= stop:
            break
    return None


def _nearest_frame(timestamps: np.ndarray, t: float) -> int:
    i = int(np.searchsorted(timestamps, t))
    if i <= 0:
        return 0
    if i >= len(timestamps):
        return len(timestamps) - 1
    return i if timestamps[i] - t < t - timestamps[i - 1] else i - 1


def consensus_insertion(candidates: Mapping[str, int | None],
                        timestamps: Mapping[str, np.ndarray],
                        clock_offsets: Mapping[str, float], reference: str,
                        tolerance_frames: int = 1) -> tuple[dict[str, int], dict[str, int]]:
    """The insertion as the same scene frame in all views.

    Each camera's candidate frame is mapped onto the reference clock (``pts - clock_offset``);
    the earliest candidate confirmed by another camera within ``tolerance_frames`` wins (a
    lone false early detection is outvoted; a view where the sample is hidden at insertion
    finds it late and is ignored). With a single candidate it is used as it is. Returns the
    insertion frame per camera and each camera's disagreement (its own candidate minus the
    consensus, frames; absent where there was no candidate). Raises :class:`InputError` if no
    camera has a candidate.
    """
    ref_ts = timestamps[reference]
    mapped: dict[str, int] = {}
    for cam, k in candidates.items():
        if k is None:
            continue
        t_ref = float(timestamps[cam][k]) - clock_offsets[cam]
        mapped[cam] = _nearest_frame(ref_ts, t_ref)
    if not mapped:
        raise InputError("the sample's first appearance after lights-on was not found in any "
                         "view; give [sync] insertion_frame.<camera> in the experiment file")
    order = sorted(mapped.items(), key=lambda kv: kv[1])
    chosen = order[0][1]
    if len(order) > 1:
        for cam, k in order:
            if any(abs(k - k2) <= tolerance_frames for c2, k2 in order if c2 != cam):
                chosen = k
                break
        else:
            log.warning("insertion candidates disagree in every view: %s; using the earliest",
                        mapped)
    t0 = float(ref_ts[chosen])
    frames = {cam: _nearest_frame(timestamps[cam], t0 + clock_offsets[cam])
              for cam in timestamps}
    frames[reference] = chosen
    disagreement = {cam: int(mapped[cam] - chosen) for cam in mapped}
    return frames, disagreement


# --------------------------------------------------------------------------------------------
# Results
# --------------------------------------------------------------------------------------------

def timestamp_segments(timestamps: np.ndarray, period: float,
                       tol: float = 1e-4) -> list[tuple[int, float]]:
    """Compress timestamps (N,) s into breakpoints ``[(frame, pts), ...]``: between
    breakpoints frames are exactly ``period`` apart (within ``tol`` s), so gaps (dropped frames)
    and repeats start new segments. :meth:`CameraSync.timestamp` inverts it."""
    ts = np.asarray(timestamps, float)
    segs: list[tuple[int, float]] = []
    f0, t0 = 0, 0.0
    for k, t in enumerate(ts):
        if not segs or abs(t - (t0 + (k - f0) * period)) > tol:
            f0, t0 = k, float(t)
            segs.append((k, float(t)))
    return segs


@dataclass(frozen=True)
class CameraSync:
    """Synchronisation of one camera (fields as in ``sync.json``)."""

    name: str
    video: str
    n_frames: int
    fps: float
    offset_frames: int
    offset_frames_lit: int | None
    insertion_frame: int
    dark_first: int | None
    lit_first: int | None
    insertion_detected: int | None
    dropped_after: list[int]
    duplicated: list[int]
    repeated_packets: list[int]
    period: float
    segments: list[tuple[int, float]]
    levels: dict[str, float] = field(default_factory=dict)

    def timestamp(self, frame: int | np.ndarray) -> float | np.ndarray:
        """Container timestamp (s) of frame index/indices, rebuilt from the segments."""
        f = np.asarray(frame)
        starts = np.array([s[0] for s in self.segments])
        pts0 = np.array([s[1] for s in self.segments])
        i = np.clip(np.searchsorted(starts, f, side="right") - 1, 0, len(starts) - 1)
        t = pts0[i] + (f - starts[i]) * self.period
        return float(t) if np.ndim(t) == 0 else t

    def frame_to_time(self, frame: int | np.ndarray) -> float | np.ndarray:
        """Seconds since insertion of frame index/indices of this camera (container time, so
        dropped frames keep their true spacing)."""
        return self.timestamp(frame) - self.timestamp(self.insertion_frame)

    def time_to_frame(self, time: float | np.ndarray) -> int | np.ndarray:
        """Nearest frame index to a time since insertion (s)."""
        ts = np.asarray(self.timestamp(np.arange(self.n_frames)), float)
        target = np.asarray(time, float) + self.timestamp(self.insertion_frame)
        idx = np.clip(np.searchsorted(ts, target), 1, len(ts) - 1)
        left = ts[idx - 1]
        idx = np.where(target - left < ts[idx] - target, idx - 1, idx)
        return int(idx) if np.ndim(idx) == 0 else idx


@dataclass(frozen=True)
class SyncResult:
    """The contents of ``results/sync.json``: per-camera synchronisation and diagnostics."""

    reference: str
    fps: float
    cameras: dict[str, CameraSync]
    residual_frames: int
    residual_subframe: float | None
    insertion_spread_frames: int
    overrides: list[str]
    path: Path | None = None

    def frame_to_time(self, cam: str, frame_index: int | np.ndarray) -> float | np.ndarray:
        """Seconds since insertion (the synchronised clock) of a frame of camera ``cam``."""
        return self._cam(cam).frame_to_time(frame_index)

    def time_to_frame(self, cam: str, time: float | np.ndarray) -> int | np.ndarray:
        """Nearest frame of camera ``cam`` to a time since insertion (s)."""
        return self._cam(cam).time_to_frame(time)

    def insertion_frame(self, cam: str) -> int:
        return self._cam(cam).insertion_frame

    def _cam(self, cam: str) -> CameraSync:
        if cam not in self.cameras:
            raise InputError(f"no camera '{cam}' in the synchronisation (have "
                             f"{', '.join(self.cameras)})", self.path)
        return self.cameras[cam]

    def to_dict(self) -> dict[str, Any]:
        cams = {}
        for name, c in self.cameras.items():
            cams[name] = {
                "video": c.video,
                "dark_first": c.dark_first,
                "lit_first": c.lit_first,
                "offset_frames": c.offset_frames,
                "offset_frames_lit": c.offset_frames_lit,
                "insertion_frame": c.insertion_frame,
                "insertion_detected": c.insertion_detected,
                "n_frames": c.n_frames,
                "fps": c.fps,
                "dropped_after": c.dropped_after,
                "duplicated": c.duplicated,
                "repeated_packets": c.repeated_packets,
                "timestamps": {"period": c.period,
                               "segments": [[f, t] for f, t in c.segments]},
                "levels": c.levels,
            }
        return {
            "format": "fbtrack-sync",
            "version": SYNC_FORMAT_VERSION,
            "reference": self.reference,
            "fps": self.fps,
            "cameras": cams,
            "residual_frames": self.residual_frames,
            "residual_subframe": self.residual_subframe,
            "insertion_spread_frames": self.insertion_spread_frames,
            "overrides": self.overrides,
        }


def write_sync(result: SyncResult, path: str | Path) -> Path:
    """Write ``sync.json`` atomically (temporary file in the same folder, then rename)."""
    # io/atomic: a unique temporary with the umask's permissions (mkstemp's are 0600).
    return atomic_write_text(path, json.dumps(result.to_dict(), indent=1) + "\n")


def load_sync(path: str | Path) -> SyncResult:
    """Read a ``sync.json`` written by :func:`sync_experiment` (or an experiment folder's
    ``results/sync.json``); malformed files raise :class:`InputError` naming the file."""
    path = Path(path)
    if path.is_dir():
        path = path / "results" / "sync.json"
    if not path.is_file():
        raise InputError("sync file not found (run `fbtrack sync` first)", path)
    try:
        data = json.loads(path.read_text())
        cams = {}
        for name, c in data["cameras"].items():
            ts = c["timestamps"]
            cams[name] = CameraSync(
                name=name,
                video=str(c.get("video", "")),
                n_frames=int(c["n_frames"]),
                fps=float(c["fps"]),
                offset_frames=int(c["offset_frames"]),
                offset_frames_lit=c.get("offset_frames_lit"),
                insertion_frame=int(c["insertion_frame"]),
                dark_first=c.get("dark_first"),
                lit_first=c.get("lit_first"),
                insertion_detected=c.get("insertion_detected"),
                dropped_after=[int(v) for v in c.get("dropped_after", [])],
                duplicated=[int(v) for v in c.get("duplicated", [])],
                repeated_packets=[int(v) for v in c.get("repeated_packets", [])],
                period=float(ts["period"]),
                segments=[(int(f), float(t)) for f, t in ts["segments"]],
                levels=dict(c.get("levels", {})),
            )
        return SyncResult(
            reference=str(data["reference"]),
            fps=float(data["fps"]),
            cameras=cams,
            residual_frames=int(data.get("residual_frames", 0)),
            residual_subframe=data.get("residual_subframe"),
            insertion_spread_frames=int(data.get("insertion_spread_frames", 0)),
            overrides=list(data.get("overrides", [])),
            path=path,
        )
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise InputError(f"malformed sync file: {type(exc).__name__}: {exc}", path) from None


# --------------------------------------------------------------------------------------------
# The stage
# --------------------------------------------------------------------------------------------

def _default_reference(cameras: tuple[str, ...]) -> str:
    for name in ("front", "left", "top"):
        if name in cameras:
            return name
    return cameras[0]


def synchronise(videos: Mapping[str, str | Path], params: SyncParams | None = None,
                progress: bool = False) -> SyncResult:
    """Synchronise a set of videos ``{camera: path}`` (see the module docstring).

    Raises :class:`InputError` for a missing, unreadable or truncated video, no dark event
    (without an override), no insertion found, or frame rates / lengths that disagree.
    """
    params = params or SyncParams()
    cams = tuple(videos)
    if not cams:
        raise InputError("no videos to synchronise")
    ref = params.reference or _default_reference(cams)
    scanners: dict[str, VideoScanner] = {}
    try:
        for cam in cams:
            scanners[cam] = VideoScanner(videos[cam], params.thumb_width, progress, cam)
        # Frame rates must agree before any offset means anything.
        periods = {c: s.period for c, s in scanners.items()}
        p_med = float(np.median(list(periods.values())))
        for c, p in periods.items():
            if abs(p / p_med - 1.0) > params.fps_tolerance:
                raise InputError(f"frame rate {1 / p:.3f} fps disagrees with the other cameras "
                                 f"({1 / p_med:.3f} fps)", scanners[c].path)
        for s in scanners.values():
            s.check_tail()

        events: dict[str, DarkEvent] = {}
        for cam, s in scanners.items():
            ev = _scan_for_dark_event(s, params)
            if ev is None or (ev.first_dark is None and ev.first_lit is None):
                if cam in params.offset_frames or cam in params.insertion_frame:
                    continue
                raise _no_dark_event_error(s, cam)
            events[cam] = ev

        # Clock offsets (s) of each camera to the reference: from lights-on (the edge nearest
        # to the insertion), else lights-off, else the manual frame offset.
        offsets = None
        if ref in events and len(events) > 0:
            offsets = estimate_offsets(events, ref)
        elif params.offset_frames or params.insertion_frame:
            offsets = None
        else:
            raise _no_dark_event_error(scanners[ref], ref)
        clock: dict[str, float] = {}
        off_frames: dict[str, int] = {}
        for cam, s in scanners.items():
            if cam in params.offset_frames:
                k = params.offset_frames[cam]
                off_frames[cam] = k
                r_ts = scanners[ref].timestamps
                # Event at reference frame j is at frame j + k here.
                j = max(0, -k)
                clock[cam] = float(s.timestamps[j + k] - r_ts[j])
            elif offsets is not None and cam in offsets.offset_frames:
                off_frames[cam] = offsets.offset_frames[cam]
                t = offsets.offset_seconds_lit[cam]
                if t is None:
                    t = offsets.offset_seconds[cam]
                # A scanned event times every edge frame it finds, so the shared edge that
                # gave the frame offset also gives a time offset.
                assert t is not None
                clock[cam] = float(t)
        clock[ref] = 0.0
        off_frames.setdefault(ref, 0)

        # Insertion: detected per camera, agreed on the reference clock.
        detected: dict[str, int | None] = {}
        for cam, s in scanners.items():
            ev = events.get(cam)
            if ev is not None and ev.first_lit is not None:
                s.release_before(max(0, (ev.first_dark or 0) - params.background_frames - 2))
            detected[cam] = (find_insertion(s, ev, params)
                             if cam in clock and cam not in params.insertion_frame else None)
        manual = dict(params.insertion_frame)
        for cam, k in manual.items():
            if k >= scanners[cam].n_frames:
                raise InputError(f"[sync] insertion_frame.{cam} = {k} is beyond the video's "
                                 f"{scanners[cam].n_frames} frames", scanners[cam].path)
        ts = {c: s.timestamps for c, s in scanners.items()}
        known = [c for c in cams if c in clock]
        anchors = [c for c in ([ref] + list(cams)) if c in manual and c in clock]
        insertion: dict[str, int] = {}
        disagreement: dict[str, int] = {}
        if anchors:
            # A manual insertion frame fixes the moment; the offsets carry it to the others.
            a = anchors[0]
            t0 = float(ts[a][manual[a]]) - clock[a]
            insertion = {c: _nearest_frame(ts[c], t0 + clock[c]) for c in known}
        elif [c for c in known if c not in manual]:
            auto = [c for c in known if c not in manual]
            insertion, disagreement = consensus_insertion(
                {c: detected[c] for c in auto}, {c: ts[c] for c in auto},
                {c: clock[c] for c in auto}, auto[0] if ref not in auto else ref)
        # Timing irregularities between lights-on and a camera's own detection (a duplicate
        # with a regular timestamp shifts its content against its clock): there, the camera's
        # own detection is trusted if it is within that many frames of the mapped one.
        timing = {c: frame_timing_report(s.timestamps, s.fps) for c, s in scanners.items()}
        irregular = {c: np.unique(np.concatenate([timing[c].dropped_after + 1,
                                                  timing[c].duplicated,
                                                  scanners[c].repeated]))
                     for c in cams}
        for c in known:
            d = detected.get(c)
            if d is None or c in manual or c not in insertion:
                continue
            ev = events.get(c)
            lo = ev.first_lit if ev is not None and ev.first_lit is not None else 0
            n_irr = int(((irregular[c] > lo) & (irregular[c] <= max(d, insertion[c]))).sum())
            if n_irr and abs(d - insertion[c]) <= n_irr:
                insertion[c] = d
        insertion.update(manual)
        if not anchors:
            disagreement = {}
        for c in known:   # cams are a mapping's keys: each c once
            d = detected.get(c)
            if d is not None and c not in disagreement:
                disagreement[c] = int(d - insertion[c])
        missing = [c for c in cams if c not in insertion]
        if missing:
            raise InputError(f"no offset for camera(s) {', '.join(missing)}: give [sync] "
                             f"offset_frames.<camera> or insertion_frame.<camera>",
                             scanners[missing[0]].path)
        for c in cams:
            if c not in off_frames:   # manual insertion only: offset from the insertion frames
                off_frames[c] = insertion[c] - insertion[ref]

        # Recorded durations after insertion must agree (a shorter video is an error).
        after = {c: float(ts[c][-1] - ts[c][insertion[c]]) for c in cams}
        longest = max(after.values())
        for c in cams:
            if longest - after[c] > params.length_tolerance_seconds:
                other = max(after, key=lambda k: after[k])
                raise InputError(
                    f"video is shorter than the others: it ends {after[c]:.2f} s after the "
                    f"insertion (frame {insertion[c]}), {longest - after[c]:.2f} s before "
                    f"'{other}' ({longest:.2f} s); frame counts disagree beyond what the offsets "
                    f"explain (tolerance [sync] length_tolerance_seconds = "
                    f"{params.length_tolerance_seconds})", scanners[c].path)

        cam_results: dict[str, CameraSync] = {}
        for c in cams:
            s = scanners[c]
            rep = [int(i) for i in s.repeated]
            dup = sorted(set(int(i) for i in timing[c].duplicated) | set(rep))
            ev = events.get(c)
            levels = ({"lit": ev.lit_level, "dark": ev.dark_level, "threshold": ev.threshold,
                       "off_subframe": ev.off_subframe, "on_subframe": ev.on_subframe}
                      if ev is not None else {})
            cam_results[c] = CameraSync(
                name=c,
                video=str(s.path),
                n_frames=s.n_frames,
                fps=round(s.fps, 6),
                offset_frames=int(off_frames[c]),
                offset_frames_lit=(offsets.offset_frames_lit.get(c)
                                   if offsets is not None else None),
                insertion_frame=int(insertion[c]),
                dark_first=ev.first_dark if ev is not None else None,
                lit_first=ev.first_lit if ev is not None else None,
                insertion_detected=detected.get(c),
                dropped_after=[int(i) for i in timing[c].dropped_after],
                duplicated=dup,
                repeated_packets=rep,
                period=s.period,
                segments=timestamp_segments(s.timestamps, s.period),
                levels={k: v for k, v in levels.items() if v is not None},
            )
            if timing[c].dropped_after.size or dup:
                log.warning("%s: dropped frames after %s, duplicated frames %s", s.path,
                            [int(i) for i in timing[c].dropped_after], dup)
        spread = max((abs(v) for v in disagreement.values()), default=0)
        residual = offsets.residual_frames if offsets is not None else 0
        if residual > 0:
            log.warning("lights-on offsets disagree with lights-off offsets by up to %d "
                        "frame(s)", residual)
        return SyncResult(
            reference=ref,
            fps=round(float(1.0 / p_med), 6),
            cameras=cam_results,
            residual_frames=int(residual),
            residual_subframe=offsets.residual_subframe if offsets is not None else None,
            insertion_spread_frames=int(spread),
            overrides=params.override_lines(),
        )
    finally:
        for s in scanners.values():
            s.close()


def sync_experiment(experiment_path: str | Path, progress: bool = True) -> Path:
    """Synchronise an experiment's videos and write ``results/sync.json`` (atomically).

    Settings and manual overrides come from the experiment file's ``[sync]`` table (see
    :class:`SyncParams`). Returns the path of the written file.
    """
    from fbtrack.config import load_experiment

    exp = load_experiment(experiment_path)
    if not exp.videos:
        raise InputError("the experiment lists no [videos]", exp.path)
    for cam, path in exp.videos.items():
        if not path.is_file():
            raise InputError(f"video for camera '{cam}' not found", path)
    params = SyncParams.from_dict(exp.section("sync"), exp.path, tuple(exp.videos))
    result = synchronise(exp.videos, params, progress=progress)
    return write_sync(result, exp.results_dir / "sync.json")
