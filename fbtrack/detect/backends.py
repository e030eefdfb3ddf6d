"""Frame sources and the two image-processing backends of the detector.

Frames are streamed (memory independent of the video length) as :class:`Frame` objects holding the
8-bit luma plane (H, W) ``uint8`` and a way to get colour for a small region. From a video, the
luma is the decoder's Y plane, used as it is (no conversion, no copy), and colour is converted
only for the region asked for (YUV 4:2:0 -> BGR with OpenCV), so decoding dominates the cost.

Backends compute the pixel-wise steps (frame difference and threshold, difference from the
background, the coarse block-averaged difference for the global search):

- ``opencv`` (default, CPU): on demand, on the region of interest only.
- ``kornia`` (torch; a GPU when there is one): eagerly on whole frames in batches of
  ``batch_size``, on the device; the tracker then reads crops. Integer-exact operations only, so
  both give identical masks and therefore identical detections.

The difference to the background is computed on the region of interest on the CPU by both
backends: the background is a running estimate the tracker updates as the video goes
(:class:`fbtrack.detect.background.RunningBackground`), compared at each frame's LED gain.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from fbtrack.detect.difference import block_mean
from fbtrack.errors import InputError

Roi = tuple[int, int, int, int]  # x0, y0, x1, y1 (exclusive), px


@dataclass
class Frame:
    """One decoded frame.

    ``index``: frame index in the video; ``pts``: container timestamp (s); ``luma``: (H, W) uint8;
    ``colour``: callable giving the BGR crop (h, w, 3) uint8 of a ROI; ``cache``: per-backend
    precomputed masks.
    """

    index: int
    pts: float
    luma: np.ndarray
    colour: Callable[[Roi], np.ndarray]
    cache: dict[str, Any] = field(default_factory=dict)

    def bgr(self, roi: Roi) -> np.ndarray:
        """BGR crop (h, w, 3) uint8 of ``roi`` = (x0, y0, x1, y1)."""
        return self.colour(roi)


# ---------------------------------------------------------------------------------------------
# Frame sources
# ---------------------------------------------------------------------------------------------
def _plane_array(plane: Any, width: int, height: int) -> np.ndarray:
    """A zero-copy (height, width) uint8 view of a PyAV plane (line padding removed)."""
    buf = np.frombuffer(plane, np.uint8)
    return buf.reshape(-1, plane.line_size)[:height, :width]


def _yuv420_colour(frame: Any, y: np.ndarray) -> Callable[[Roi], np.ndarray]:
    w, h = frame.width, frame.height
    u_plane = _plane_array(frame.planes[1], (w + 1) // 2, (h + 1) // 2)
    v_plane = _plane_array(frame.planes[2], (w + 1) // 2, (h + 1) // 2)
    if frame.format.name.startswith("yuvj"):
        # OpenCV's I420 conversion assumes limited range: let swscale convert full-range frames.
        cache: list[np.ndarray] = []

        def full(roi: Roi) -> np.ndarray:
            if not cache:
                cache.append(frame.to_ndarray(format="bgr24"))
            return cache[0][roi[1]:roi[3], roi[0]:roi[2]]

        return full

    def colour(roi: Roi) -> np.ndarray:
        x0, y0, x1, y1 = roi
        # I420 needs even origin and a height divisible by 4 (the chroma rows pack by 4).
        x0, y0 = x0 - x0 % 2, y0 - y0 % 4
        x1 = min(x1 + (x1 - x0) % 2, w - w % 2)
        y1 = min(y1 + (-(y1 - y0)) % 4, h - h % 4)
        if x1 - x0 < 2 or y1 - y0 < 4:
            return np.zeros((max(roi[3] - roi[1], 0), max(roi[2] - roi[0], 0), 3), np.uint8)
        hh, ww = y1 - y0, x1 - x0
        yy = y[y0:y1, x0:x1]
        uu = u_plane[y0 // 2:y1 // 2, x0 // 2:x1 // 2]
        vv = v_plane[y0 // 2:y1 // 2, x0 // 2:x1 // 2]
        i420 = np.concatenate([yy.ravel(), uu.ravel(), vv.ravel()]).reshape(hh * 3 // 2, ww)
        bgr = cv2.cvtColor(i420, cv2.COLOR_YUV2BGR_I420)
        oy, ox = roi[1] - y0, roi[0] - x0
        return bgr[oy:oy + roi[3] - roi[1], ox:ox + roi[2] - roi[0]]

    return colour


@dataclass(frozen=True)
class VideoMeta:
    """What the detector needs to know about a video: ``n_frames`` (from the packets), ``fps``,
    ``size`` (w, h), per-frame ``pts`` (N,) s and whether luma is limited range."""

    path: Path
    n_frames: int
    fps: float
    size: tuple[int, int]
    pts: np.ndarray
    limited_range: bool


def probe_video(path: str | Path) -> VideoMeta:
    """Open a video, read its packet timestamps (no decoding) and its format.

    Missing, unreadable, corrupt or empty files raise :class:`InputError` naming the file.
    """
    import av

    path = Path(path)
    if not path.is_file():
        raise InputError("video file not found", path)
    try:
        container = av.open(str(path))
    except Exception as exc:  # PyAV raises several error types for bad files
        raise InputError(f"cannot open video: {exc}", path) from None
    try:
        if not container.streams.video:
            raise InputError("file has no video stream", path)
        stream = container.streams.video[0]
        tb = stream.time_base
        pts = []
        try:
            for packet in container.demux(stream):
                if packet.pts is not None and packet.size > 0:
                    pts.append(float(packet.pts * tb))
        except av.error.FFmpegError as exc:
            raise InputError(f"video is corrupt: {exc}", path) from None
        if not pts:
            raise InputError("video has no frames", path)
        cc = stream.codec_context
        rate = stream.average_rate or stream.guessed_rate
        pix = str(cc.pix_fmt or "")
        limited = not (pix.startswith("yuvj") or int(getattr(cc, "color_range", 0) or 0) == 2)
        return VideoMeta(path, len(pts), float(rate) if rate else 0.0,
                         (int(cc.width), int(cc.height)), np.sort(np.asarray(pts)), limited)
    finally:
        container.close()


def prefetched(frames: Iterator[Frame], depth: int) -> Iterator[Frame]:
    """The same frames, decoded ahead by a background thread into a queue of ``depth`` frames.

    PyAV releases the GIL while it decodes, so the decoder works on the next frames while the
    tracker (Python, NumPy, OpenCV) works on this one: with a core to spare, detection then
    costs little more than decoding. Errors of the source are raised here, in order; closing
    this generator stops the thread. ``depth`` < 1: no thread.
    """
    if depth < 1:
        yield from frames
        return
    import queue
    import threading

    q: queue.Queue = queue.Queue(maxsize=int(depth))
    stop = threading.Event()
    end = object()

    def run() -> None:
        try:
            for fr in frames:
                while not stop.is_set():
                    try:
                        q.put(fr, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    break
        except BaseException as exc:           # handed to the consumer, raised there
            q.put(exc)
            return
        finally:
            close = getattr(frames, "close", None)
            if close is not None and stop.is_set():
                close()
        q.put(end)

    worker = threading.Thread(target=run, name="fbtrack-decode", daemon=True)
    worker.start()
    try:
        while True:
            item = q.get()
            if item is end:
                break
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        while worker.is_alive():               # unblock a producer waiting on a full queue
            try:
                q.get_nowait()
            except queue.Empty:
                worker.join(timeout=0.05)
        worker.join()


def video_frames(path: str | Path, start: int = 0, stop: int | None = None,
                 threads: int = 0, pts: np.ndarray | None = None) -> Iterator[Frame]:
    """Stream frames ``start <= index < stop`` of a video as :class:`Frame` (luma = Y plane).

    Without ``pts``, frames before ``start`` are decoded and dropped (exact for every codec).
    With ``pts`` (N,) s, the sorted presentation times of every frame
    (:attr:`VideoMeta.pts`), the reader seeks to the key frame at or before ``start`` and
    numbers the frames by their timestamps, so a late start costs at most one group of
    pictures of decoding; if the timestamps do not match, it falls back to decoding from the
    first frame. ``threads`` is the decoder's thread count (0: FFmpeg's choice). Decoding
    errors raise :class:`InputError`.
    """
    if pts is not None and start > 0 and len(pts) > start:
        pts = np.asarray(pts, float)
        end = len(pts) if stop is None else min(stop, len(pts))
        last = start - 1
        for frame in _seek_frames(Path(path), start, stop, threads, pts):
            last = frame.index
            yield frame
        if last + 1 >= end:
            return
        start = last + 1         # the timestamps stopped matching: decode the rest from 0
    yield from _decode_frames(Path(path), start, stop, threads)


def _open_stream(path: Path, threads: int) -> tuple[Any, Any]:
    import av

    try:
        container = av.open(str(path))
    except Exception as exc:
        raise InputError(f"cannot open video: {exc}", path) from None
    stream = container.streams.video[0]
    stream.thread_type = "AUTO"
    if threads:
        stream.codec_context.thread_count = int(threads)
    return container, stream


def _to_frame(frame: Any, index: int) -> Frame:
    ts = float(frame.pts * frame.time_base) if frame.pts is not None else float("nan")
    fmt = frame.format.name
    if fmt in ("yuv420p", "yuvj420p"):
        y = _plane_array(frame.planes[0], frame.width, frame.height)
        return Frame(index, ts, y, _yuv420_colour(frame, y))
    bgr = frame.to_ndarray(format="bgr24")     # uncommon formats: convert once (slower)
    return Frame(index, ts, cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY), _array_colour(bgr))


def _seek_frames(path: Path, start: int, stop: int | None, threads: int,
                 pts: np.ndarray) -> Iterator[Frame]:
    """Frames ``start <= index < stop`` after seeking to the key frame before ``start``; yields
    nothing when a decoded timestamp is not one of ``pts`` (the caller then decodes from 0)."""
    import av

    container, stream = _open_stream(path, threads)
    half = 0.5 * float(np.min(np.diff(pts))) if len(pts) > 1 else 1e-3
    try:
        tb = stream.time_base
        container.seek(int(np.floor(pts[start] / float(tb))), stream=stream, backward=True,
                       any_frame=False)
        first = True
        for frame in container.decode(stream):
            if frame.pts is None:
                return
            t = float(frame.pts * frame.time_base)
            index = int(np.searchsorted(pts, t - half))
            if index >= len(pts) or abs(pts[index] - t) > half or (first and index > start):
                return                   # not numbered by the timestamps: decode from 0
            first = False
            if index < start:
                continue
            if stop is not None and index >= stop:
                break
            yield _to_frame(frame, index)
    except av.error.FFmpegError as exc:
        raise InputError(f"video is corrupt or truncated near frame {start}: {exc}",
                         path) from None
    finally:
        container.close()


def _decode_frames(path: Path, start: int, stop: int | None, threads: int) -> Iterator[Frame]:
    import av

    container, stream = _open_stream(path, threads)
    index = -1
    try:
        for frame in container.decode(stream):
            index += 1
            if index < start:
                continue
            if stop is not None and index >= stop:
                break
            yield _to_frame(frame, index)
    except av.error.FFmpegError as exc:
        raise InputError(f"video is corrupt or truncated after frame {index}: {exc}",
                         path) from None
    finally:
        container.close()


def _array_colour(bgr: np.ndarray) -> Callable[[Roi], np.ndarray]:
    def colour(roi: Roi) -> np.ndarray:
        x0, y0, x1, y1 = roi
        return bgr[y0:y1, x0:x1]

    return colour


def array_frames(images: Iterable[np.ndarray], start: int = 0,
                 fps: float = 30.0) -> Iterator[Frame]:
    """Frames from BGR images (H, W, 3) uint8 (tests, in-memory scenes); luma = full-range grey."""
    for k, img in enumerate(images):
        grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
        bgr = img if img.ndim == 3 else cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        yield Frame(start + k, (start + k) / fps, grey, _array_colour(bgr))


#: Block rows and columns (r0, r1, c0, c1) of the coarse grid, end-exclusive.
Cells = tuple[int, int, int, int]


def _coarse_shape(image: np.ndarray, factor: int) -> tuple[int, int]:
    return image.shape[0] // factor, image.shape[1] // factor


def _cell_crop(image: np.ndarray, factor: int, cells: Cells | None) -> np.ndarray:
    """The pixels (view) of ``image`` under ``cells`` (the whole image for None)."""
    if cells is None:
        return image
    r0, r1, c0, c1 = cells
    return image[r0 * factor:r1 * factor, c0 * factor:c1 * factor]


def _embed(part: np.ndarray, cells: Cells | None, shape: tuple[int, int]) -> np.ndarray:
    """A coarse mask of ``cells`` placed in an all-False mask of the whole grid ``shape``."""
    if cells is None:
        return part
    full = np.zeros(shape, bool)
    r0, r1, c0, c1 = cells
    full[r0:r1, c0:c1] = part
    return full


def _dilated(mask: np.ndarray) -> np.ndarray:
    """``mask`` (h, w) bool dilated by a 3 x 3 square (joins a sample's fragments)."""
    return cv2.dilate(mask.view(np.uint8), _SQUARE3).view(bool)


_SQUARE3 = np.ones((3, 3), np.uint8)


# ---------------------------------------------------------------------------------------------
# Backends
# ---------------------------------------------------------------------------------------------
class Backend:
    """Pixel-wise steps for the tracker. ``threshold`` and ``background_threshold`` are in the
    frames' luma levels; ``coarse_factor`` is the block size of the global search (power of two).
    """

    name = "base"

    def __init__(self, threshold: float, background_threshold: float, coarse_factor: int,
                 background: np.ndarray | None = None, luma_scale: float = 1.0) -> None:
        self.threshold = float(threshold)
        self.background_threshold = float(background_threshold)
        self.coarse_factor = int(coarse_factor)
        self.background = background
        #: Luma levels per 8-bit grey level of the frames (1, or 219 / 255 for limited range):
        #: converts grey-level settings the tracker derives (noise-adaptive thresholds).
        self.luma_scale = float(luma_scale)
        self._bg_means: tuple[Cells | None, np.ndarray] | None = None  # (cells, block means)
        self._work: dict = {}           # block_mean's reused sums (the tracker thread's)

    def set_background(self, background: np.ndarray | None) -> None:
        """Replace the background (H, W) uint8 (the running estimate moved on)."""
        self.background = background
        self._bg_means = None

    def stream(self, frames: Iterator[Frame]) -> Iterator[Frame]:
        """Pass frames through (a batched backend precomputes here)."""
        yield from frames

    def coarse_background(self, curr: Frame, gain: float = 1.0, cells: Cells | None = None
                          ) -> tuple[np.ndarray, np.ndarray] | None:
        """Block means of ``curr`` differing from ``gain`` times the background's by more than
        the background threshold, (H // f, W // f) bool, and its 3 x 3 dilation; None without a
        background. Computed the same way (on the CPU) by every backend: the global search needs
        it rarely. ``cells``: see :meth:`coarse_diff`.
        """
        if self.background is None:
            return None
        if self._bg_means is None or self._bg_means[0] != cells:
            self._bg_means = (cells, block_mean(_cell_crop(self.background, self.coarse_factor,
                                                           cells), self.coarse_factor))
        means = self._coarse_means(curr, cells)
        mask = np.abs(means - np.float32(gain) * self._bg_means[1]) > self.background_threshold
        shape = _coarse_shape(curr.luma, self.coarse_factor)
        return _embed(mask, cells, shape), _embed(_dilated(mask), cells, shape)

    def _coarse_means(self, frame: Frame, cells: Cells | None) -> np.ndarray:
        """Block means of ``frame`` on ``cells`` (cached on the frame: the global search asks
        for a frame's again as the previous frame of the next)."""
        key = ("coarse_mean", cells)
        means = frame.cache.get(key)
        if means is None:
            f = self.coarse_factor
            means = frame.cache[key] = block_mean(_cell_crop(frame.luma, f, cells), f,
                                                  self._work)
        return means

    def diff_roi(self, prev: Frame, curr: Frame, roi: Roi) -> np.ndarray:
        """``|curr - prev| > threshold`` on ``roi``, (h, w) bool."""
        raise NotImplementedError

    def background_difference(self, curr: Frame, roi: Roi, gain: float = 1.0
                              ) -> np.ndarray | None:
        """``|curr - gain * background|`` on ``roi``, (h, w) uint8 (gain 1) or float32 luma
        levels, or None without a background. ``gain``: the frame's LED gain relative to the
        background (:meth:`fbtrack.detect.background.RunningBackground.gain`), so flicker and
        dimmer drift of the lit walls do not show up as differences."""
        if self.background is None:
            return None
        x0, y0, x1, y1 = roi
        c = curr.luma[y0:y1, x0:x1]
        b = self.background[y0:y1, x0:x1]
        if gain == 1.0:
            return cv2.absdiff(c, b)
        return cv2.absdiff(c.astype(np.float32), b.astype(np.float32) * np.float32(gain))

    def background_roi(self, curr: Frame, roi: Roi, gain: float = 1.0,
                       threshold: float | None = None) -> np.ndarray | None:
        """``|curr - gain * background| > threshold`` on ``roi`` (h, w) bool, or None without a
        background; ``threshold`` (luma levels) defaults to ``background_threshold``
        (:meth:`background_difference`)."""
        diff = self.background_difference(curr, roi, gain)
        if diff is None:
            return None
        return diff > (self.background_threshold if threshold is None else float(threshold))

    def coarse_diff(self, prev: Frame, curr: Frame, cells: Cells | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
        """Difference of the block means > threshold, (H // f, W // f) bool, and the same mask
        dilated by a 3 x 3 square (to join the sample's fragments into one blob).

        ``cells`` = (r0, r1, c0, c1): the block rows and columns the caller will read, grown by
        one block on every side (so the dilation there is exact); outside them the masks may
        be False. None: the whole frame."""
        raise NotImplementedError


class OpenCVBackend(Backend):
    """The CPU default: OpenCV on the region of interest, on demand."""

    name = "opencv"

    def diff_roi(self, prev: Frame, curr: Frame, roi: Roi) -> np.ndarray:
        x0, y0, x1, y1 = roi
        return cv2.absdiff(curr.luma[y0:y1, x0:x1], prev.luma[y0:y1, x0:x1]) > self.threshold

    def coarse_diff(self, prev: Frame, curr: Frame, cells: Cells | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
        # Only the blocks the search reads (a side view sees the section through ~1/8 of its
        # image): the block means are the search's main cost, a pass over whole frames.
        a = self._coarse_means(curr, cells)
        b = self._coarse_means(prev, cells)
        # OpenCV's absdiff and a dilation of the mask's bytes in place of NumPy temporaries:
        # the same values (a - b is exact: multiples of 1 / f^2 below 256).
        mask = cv2.absdiff(a, b) > self.threshold
        shape = _coarse_shape(curr.luma, self.coarse_factor)
        return _embed(mask, cells, shape), _embed(_dilated(mask), cells, shape)


class KorniaBackend(Backend):
    """Torch/kornia on whole frames in batches (CUDA when available, else CPU).

    Frame differences and block means are computed for ``batch_size`` frames at a time on the
    device; the tracker reads ROI crops of the resulting masks. The background difference (a
    running background, small ROIs) is the base class's CPU one.
    """

    name = "kornia"

    def __init__(self, threshold: float, background_threshold: float, coarse_factor: int,
                 background: np.ndarray | None = None, batch_size: int = 16,
                 device: str | None = None, luma_scale: float = 1.0) -> None:
        super().__init__(threshold, background_threshold, coarse_factor, background, luma_scale)
        try:
            import kornia  # noqa: F401  (imported to fail early with a clear message)
            import torch
        except ImportError:
            raise InputError("backend 'kornia' needs torch and kornia "
                             "(pip install torch kornia)") from None
        self._torch = torch
        self.device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
        self.batch_size = max(1, int(batch_size))
        self._last: Any = None

    def stream(self, frames: Iterator[Frame]) -> Iterator[Frame]:
        batch: list[Frame] = []
        for frame in frames:
            batch.append(frame)
            if len(batch) == self.batch_size:
                self._compute(batch)
                yield from batch
                batch = []
        if batch:
            self._compute(batch)
            yield from batch

    def _compute(self, batch: list[Frame]) -> None:
        import kornia
        import torch.nn.functional as F

        torch = self._torch
        stack = np.stack([f.luma for f in batch])
        cur = torch.from_numpy(stack).to(self.device).to(torch.int16)  # (B, H, W)
        prev = torch.cat([self._last[None] if self._last is not None else cur[:1], cur[:-1]])
        diff = (cur - prev).abs() > self.threshold
        f = self.coarse_factor
        h, w = cur.shape[1:]
        hc, wc = (h // f) * f, (w // f) * f
        means = F.avg_pool2d(cur[:, None, :hc, :wc].to(torch.float32), f)[:, 0]
        # Block means of the frame before the batch, for the first coarse difference.
        first_prev = (F.avg_pool2d(self._last[None, None, :hc, :wc].to(torch.float32), f)[0]
                      if self._last is not None else means[:1])
        prev_means = torch.cat([first_prev, means[:-1]])
        coarse = (means - prev_means).abs() > self.threshold
        # kornia's grey morphology on the coarse masks: a 3x3 closing joins the sample's
        # fragments for the global search (the OpenCV path does the same in find_blobs).
        kernel = torch.ones(3, 3, device=self.device)
        coarse_joined = kornia.morphology.dilation(coarse[:, None].to(torch.float32),
                                                   kernel)[:, 0] > 0.5
        for i, frame in enumerate(batch):
            frame.cache["k_diff"] = diff[i]
            frame.cache["k_prev_index"] = batch[i - 1].index if i else (
                self._last_index if self._last is not None else None)
            frame.cache["k_coarse"] = coarse[i]
            frame.cache["k_coarse_joined"] = coarse_joined[i]
        self._last = cur[-1]
        self._last_index = batch[-1].index

    def diff_roi(self, prev: Frame, curr: Frame, roi: Roi) -> np.ndarray:
        x0, y0, x1, y1 = roi
        if "k_diff" not in curr.cache or curr.cache.get("k_prev_index") != prev.index:
            return cv2.absdiff(curr.luma[y0:y1, x0:x1], prev.luma[y0:y1, x0:x1]) > self.threshold
        return curr.cache["k_diff"][y0:y1, x0:x1].cpu().numpy()

    def coarse_diff(self, prev: Frame, curr: Frame, cells: Cells | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
        # The whole frame (computed in the batch on the device); ``cells`` is only a hint.
        if "k_coarse" not in curr.cache or curr.cache.get("k_prev_index") != prev.index:
            f = self.coarse_factor
            mask = np.abs(block_mean(curr.luma, f) - block_mean(prev.luma, f)) > self.threshold
            return mask, _dilated(mask)
        return (curr.cache["k_coarse"].cpu().numpy(),
                curr.cache["k_coarse_joined"].cpu().numpy())


BACKENDS = ("opencv", "kornia")


def make_backend(name: str, threshold: float, background_threshold: float, coarse_factor: int,
                 background: np.ndarray | None = None, batch_size: int = 16,
                 luma_scale: float = 1.0) -> Backend:
    """The backend called ``name`` (``opencv`` or ``kornia``); thresholds in luma levels,
    ``luma_scale`` luma levels per grey level (:attr:`Backend.luma_scale`)."""
    if name == "opencv":
        return OpenCVBackend(threshold, background_threshold, coarse_factor, background,
                             luma_scale)
    if name == "kornia":
        return KorniaBackend(threshold, background_threshold, coarse_factor, background,
                             batch_size=batch_size, luma_scale=luma_scale)
    raise InputError(f"unknown detection backend {name!r} (choose from {BACKENDS})")
