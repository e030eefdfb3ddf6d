"""Frames a camera repeated: the previous picture again, re-encoded with a regular timestamp.

A recorder that loses a frame in the camera may fill the slot with the previous picture and
encode it again: the container's timestamps stay regular and the packet's bytes are new, so
neither repeated timestamps (:func:`fbtrack.io.video.frame_timing_report`) nor identical packets
(:mod:`fbtrack.sync`) reveal it. The picture does: every real frame carries fresh sensor noise,
a repeated one carries none.

The statistic (:class:`ChangeMeter`, :func:`change_statistic`): the mean absolute luma
difference between consecutive frames over a sparse grid (every ``step``-th pixel of every
``step``-th row, the step chosen for ~16,000 points at any image size, :func:`grid_step`), in
8-bit luma levels. Its floor is what changes
in a still scene from one real frame to the next: the fresh sensor noise where the codec keeps it
(~ 2 sigma / sqrt(pi) for sigma levels per frame), or, where the codec has smoothed the noise
away (the twin's x264 at crf 20 keeps it in key frames only: ~1 level at a key frame, 0.02-0.3
between), the codec's partial refresh of it, plus LED flicker and anything moving. A repeated
picture encoded again as an inter frame is coded as "no change" nearly everywhere: its
statistic is 0-0.005 levels (the re-encoding's small refinement of a picture the encoder
already holds).

The rule (:func:`flag_repeats`): the local floor of frame ``k`` is the smaller of the medians
of the statistic over the ``window`` frames before ``k`` and over the ``window`` frames after
it (each side needs half its frames measured), so that a step in the floor (lights going off
or on, a change of LED gain or of the codec's regime) is not read as a dip; frame ``k`` is
flagged when its statistic is below ``ratio`` times that floor, default 0.1 (an order of
magnitude: a frame with no fresh content; on 27 twin videos without repeats, 9,747 frames after
insertion at 1344 x 760 and 2688 x 1520, the lowest real frame sat at 0.18 of its floor, 0.1 %
of them below 0.30, and 0.14 in a lights-off spell; 36 repeats sat at 0.002-0.073), and the
floor is measurable (``min_floor``, 0.005 levels, ~80 one-level steps over the grid: a video
with no measurable change between real frames cannot show a repeat, and none is flagged).
Dark frames have a lower floor but so do their neighbours; a hovering sample or the hatch
changes a few grid points, and raises the statistic if anything.

Not found: a repeat that the encoder codes as a key frame (one frame in ``gop``, 1 in 30 in the
twin): it is coded afresh like every key frame, and where the codec keeps no noise between key
frames (the twin) its change is that of any key frame.

Cost: one strided copy of ~16,000 bytes and one L1 norm per frame: ~10 us with the frame in
cache, 20-70 us on a frame just decoded at 2688 x 1520 (memory bound; < 1 % of the detector's
~10 ms per frame there).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pandas as pd

__all__ = ["GRID_POINTS", "ChangeMeter", "change_statistic", "flag_repeats", "grid_step",
           "mark_repeats", "scan_video"]

log = logging.getLogger(__name__)

#: Detection columns a repeated frame loses (its picture is the previous frame's).
_DETECTION_VALUES = {"u_raw": np.nan, "v_raw": np.nan, "xmin": np.nan, "ymin": np.nan,
                     "xmax": np.nan, "ymax": np.nan, "n_pixels": 0, "quality": 0.0}

#: About how many grid points the change statistic reads per frame, whatever the image size.
GRID_POINTS = 16_000


def grid_step(width: int, height: int, points: int = GRID_POINTS) -> int:
    """The grid step (px) that reads about ``points`` pixels of a ``width`` x ``height`` image:
    16 at 2688 x 1520, 8 at 1344 x 760, 4 at 640 x 368 (a fixed number of points gives the
    statistic the same power at every resolution; fewer points let a frame whose few changes
    miss the grid look like a repeat)."""
    return max(1, int(round(np.sqrt(width * height / max(int(points), 1)))))


def _grid(luma: np.ndarray, step: int) -> np.ndarray:
    # Offset by half a step: away from the image border, where encoders pad and smear.
    h = step // 2
    return np.ascontiguousarray(luma[h::step, h::step])


def change_statistic(prev_luma: np.ndarray, luma: np.ndarray, step: int | None = None
                     ) -> float:
    """Mean absolute difference (8-bit luma levels) between two luma planes (H, W) ``uint8``
    over the grid of every ``step``-th pixel (default :func:`grid_step`); NaN when the sizes
    differ."""
    import cv2

    step = step or grid_step(luma.shape[1], luma.shape[0])
    a, b = _grid(prev_luma, step), _grid(luma, step)
    if a.shape != b.shape or a.size == 0:
        return float("nan")
    return float(cv2.norm(a, b, cv2.NORM_L1)) / a.size


class ChangeMeter:
    """The change statistic of a stream of frames: call it with each luma plane (H, W)
    ``uint8`` in order; it returns the statistic against the previous call's frame (NaN for
    the first frame, or when the size changes). ``step``: the grid step (px), default
    :func:`grid_step` of the first frame's size. Keeps only the previous frame's grid."""

    def __init__(self, step: int | None = None) -> None:
        self.step = int(step) if step else None
        self._prev: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the previous frame (the next call returns NaN)."""
        self._prev = None

    def __call__(self, luma: np.ndarray) -> float:
        import cv2

        if self.step is None:
            self.step = grid_step(luma.shape[1], luma.shape[0])
        g = _grid(luma, self.step)
        prev, self._prev = self._prev, g
        if prev is None or prev.shape != g.shape or g.size == 0:
            return float("nan")
        return float(cv2.norm(prev, g, cv2.NORM_L1)) / g.size


def _side_medians(s: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    """Medians of ``s`` (N,) over the ``window`` values before and after each index (NaN where
    fewer than half of them are finite)."""
    from numpy.lib.stride_tricks import sliding_window_view

    n, w = len(s), int(window)
    pad = np.full(w, np.nan)
    padded = np.r_[pad, s, pad]
    # windows[i] = padded[i : i + w]; index k's "before" window starts at padded index k.
    windows = sliding_window_view(padded, w)
    before, after = windows[:n], windows[w + 1:w + 1 + n]
    out = []
    for side in (before, after):
        ok = np.isfinite(side).sum(axis=1) >= max(1, (w + 1) // 2)
        med = np.full(n, np.nan)
        if ok.any():
            med[ok] = np.nanmedian(side[ok], axis=1)
        out.append(med)
    return out[0], out[1]


def flag_repeats(change: Iterable[float], window: int = 8, ratio: float = 0.1,
                 min_floor: float = 0.005) -> np.ndarray:
    """Which frames are repeats of their predecessor, from the change statistic (N,) of
    consecutive frames (levels; NaN where unknown, never flagged). Returns (N,) bool.

    Frame ``k`` is flagged when ``change[k] < ratio * floor[k]`` and ``floor[k] >= min_floor``,
    where ``floor[k]`` is the smaller of the medians of ``change`` over the ``window`` frames
    before and the ``window`` frames after ``k`` (a side with fewer than half its frames
    measured is left out; with neither side, nothing is flagged). See the module docstring for
    why.
    """
    s = np.asarray(list(change) if not isinstance(change, np.ndarray) else change, float)
    if s.ndim != 1:
        raise ValueError(f"change must be one-dimensional, got shape {s.shape}")
    if len(s) == 0:
        return np.zeros(0, bool)
    before, after = _side_medians(s, window)
    floor = np.fmin(before, after)          # NaN only where both sides are unknown
    with np.errstate(invalid="ignore"):
        return np.isfinite(s) & np.isfinite(floor) & (floor >= min_floor) & (s < ratio * floor)


def mark_repeats(rows: pd.DataFrame, source: str | Path | None = None,
                 context: np.ndarray | None = None, **rule: float) -> pd.DataFrame:
    """One camera's detector rows (``frame``, ``change`` and the raw detection columns) with a
    ``repeated`` column (:func:`flag_repeats` over ``change`` in frame order, ``rule``: its
    keywords) and, on the repeated rows, the detection removed: ``u_raw .. ymax`` and colour
    features NaN, ``n_pixels`` 0, ``quality`` 0.

    ``context``: the change (N0,) of the frames just before the first row, in order (the
    background window before the insertion), so that the first rows' "before" side is
    measured too. Without it their floor is the frames after alone, and right after the
    insertion those hold the sample's first fast motion: a quiet frame there looked like a
    repeat (F77's front view, frame 118, at 0.09 of that floor). Context frames are never
    flagged.

    Why removed rather than kept for the estimator to skip: the picture is the previous
    frame's, so the row measures nothing at its own time; every reader of the table (the
    estimator, the paper's reconstruction, the top view's reflection predictor and the
    cross-view refill in :mod:`fbtrack.detect`, another tool) then treats it as a frame without
    a detection, while ``repeated`` says why. Logs a warning naming ``source`` and the frames.
    Rows without a ``change`` column are all ``repeated = False``.
    """
    out = rows.copy()
    out["repeated"] = False
    if "change" not in out.columns or not len(out):
        return out
    order = np.argsort(out["frame"].to_numpy(np.int64), kind="stable")
    flags = np.zeros(len(out), bool)
    pre = np.zeros(0) if context is None else np.asarray(context, float).ravel()
    series = np.r_[pre, out["change"].to_numpy(float)[order]]
    flags[order] = flag_repeats(series, **rule)[len(pre):]
    if not flags.any():
        return out
    out["repeated"] = flags
    for col, value in _DETECTION_VALUES.items():
        if col in out.columns:
            out.loc[flags, col] = value
    for col in out.columns:
        if col.startswith("feat_"):
            out.loc[flags, col] = np.nan
    frames = out.loc[flags, "frame"].astype(int).tolist()
    log.warning("%s: %d frame(s) repeat the previous picture (re-encoded with regular "
                "timestamps: a frame lost in the camera); no detection is taken from them: "
                "frames %s", source or "video", len(frames), frames)
    return out


def scan_video(path: str | Path, start: int = 0, stop: int | None = None,
               step: int | None = None, threads: int = 0, **rule: float) -> pd.DataFrame:
    """Decode frames ``start <= index < stop`` of a video and return one row per frame:
    ``frame``, ``pts`` (s), ``change`` (levels, NaN for the first), ``mean_luma`` (levels, over
    the grid) and ``repeated`` (:func:`flag_repeats` with ``rule``'s keywords). For checks of
    recordings outside the detector (the detector measures the same while it tracks)."""
    from fbtrack.detect.backends import video_frames

    meter = ChangeMeter(step)
    rows: dict[str, list] = {"frame": [], "pts": [], "change": [], "mean_luma": []}
    for fr in video_frames(path, start, stop, threads):
        rows["frame"].append(fr.index)
        rows["pts"].append(fr.pts)
        rows["change"].append(meter(fr.luma))
        rows["mean_luma"].append(float(meter._prev.mean()) if meter._prev is not None
                                 else float("nan"))
    out = pd.DataFrame(rows)
    out["repeated"] = flag_repeats(out["change"].to_numpy(float), **rule)
    return out
