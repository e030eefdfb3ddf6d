"""The paper's first two steps: absolute difference of consecutive frames and a binary threshold.

Frames here are 8-bit single-channel images (H, W) ``uint8``: the grey level the paper thresholds,
or the luma plane of the decoded video (Y of YUV 4:2:0), which fbtrack reads directly because it
costs nothing to get. Limited-range ("TV", MPEG) luma spans 16..235 where full-range grey spans
0..255, so a grey threshold ``T`` is converted with :func:`luma_threshold` and the mask is the same
one the paper's grey frames would give (grey = (Y - 16) * 255 / 219).

All functions work on whole frames or on a region of interest (ROI) alike; the tracker passes ROI
views so the per-frame cost does not grow with the image size. The coarse (block-averaged) masks
are for the global search (initialisation, re-acquisition) and are exact in float32 arithmetic,
so the OpenCV and kornia backends give identical results.
"""

from __future__ import annotations

import cv2
import numpy as np

#: Luma span of limited-range (MPEG / TV) video: Y = 16 + 219 * grey / 255.
LIMITED_RANGE_SPAN = 219.0 / 255.0


def luma_threshold(threshold: float, limited_range: bool) -> float:
    """Threshold on luma levels equivalent to ``threshold`` on 8-bit full-range grey levels.

    Parameters
    ----------
    threshold: grey-level threshold (0..255) as the paper states it (default 20).
    limited_range: whether the frames are limited-range luma (16..235).
    """
    return float(threshold) * (LIMITED_RANGE_SPAN if limited_range else 1.0)


def frame_difference(prev: np.ndarray, curr: np.ndarray) -> np.ndarray:
    """Absolute difference ``|curr - prev|`` (H, W) ``uint8`` of two frames (H, W) ``uint8``."""
    return cv2.absdiff(curr, prev)


def threshold_mask(diff: np.ndarray, threshold: float) -> np.ndarray:
    """Binary mask (H, W) bool of the pixels of interest: ``diff > threshold``."""
    return diff > threshold


def difference_mask(prev: np.ndarray, curr: np.ndarray, threshold: float) -> np.ndarray:
    """Pixels of interest (H, W) bool: ``|curr - prev| > threshold`` (both (H, W) ``uint8``)."""
    return threshold_mask(frame_difference(prev, curr), threshold)


def background_mask(curr: np.ndarray, background: np.ndarray, threshold: float) -> np.ndarray:
    """Pixels (H, W) bool that differ from a static background by more than ``threshold``.

    Not a step of the paper: the tracker uses it to find the whole body (not only its moving
    edges) around the frame-difference detection, which removes the half-a-frame lag of a
    consecutive-difference centroid.
    """
    return cv2.absdiff(curr, background) > threshold


def block_mean(image: np.ndarray, factor: int, work: dict | None = None) -> np.ndarray:
    """Mean over ``factor`` x ``factor`` blocks, (H // f, W // f) float32.

    The image is cropped to a multiple of ``factor``. For uint8 input the result is exact (a sum
    of at most 255 * f^2 in steps of 1 / f^2 with f a power of two fits float32's mantissa).
    ``work``: a dict the caller keeps between calls (one thread's), in which the intermediate
    sums are kept: a fresh frame-sized array per call costs more in page faults than the adds.
    """
    h, w = image.shape[:2]
    f = int(factor)
    hc, wc = (h // f) * f, (w // f) * f
    if image.dtype == np.uint8 and f > 1:
        # Exact integer block sums by strided adds: the f rows of each block row into uint16
        # (at most 255 f), then the f columns of each block into uint32. Each pass reads the
        # image once, in order (about twice as fast as an integral image, which writes a
        # (H + 1, W + 1) int32 array and reads it back strided).
        rows = image[:hc, :wc].reshape(hc // f, f, wc)
        acc = _work_array(work, "rows", (hc // f, wc), np.uint16)
        np.add(rows[:, 0, :], rows[:, 1, :], out=acc, dtype=np.uint16)
        for i in range(2, f):
            acc += rows[:, i, :]
        cols = acc.reshape(hc // f, wc // f, f)
        sums = _work_array(work, "blocks", (hc // f, wc // f), np.uint32)
        np.add(cols[:, :, 0], cols[:, :, 1], out=sums, dtype=np.uint32)
        for i in range(2, f):
            sums += cols[:, :, i]
        return np.multiply(sums, np.float32(1.0 / (f * f)), dtype=np.float32)
    img = np.ascontiguousarray(image[:hc, :wc], dtype=np.float32)
    return cv2.resize(img, (wc // f, hc // f), interpolation=cv2.INTER_AREA)


def _work_array(work: dict | None, key: str, shape: tuple[int, int], dtype: type) -> np.ndarray:
    """``work[key]`` if it has this shape and dtype, else a new array (kept there)."""
    if work is None:
        return np.empty(shape, dtype)
    a = work.get(key)
    if a is None or a.shape != shape or a.dtype != dtype:
        a = work[key] = np.empty(shape, dtype)
    return a


def coarse_difference_mask(prev: np.ndarray, curr: np.ndarray, factor: int,
                           threshold: float) -> np.ndarray:
    """Pixels of interest of the block-averaged frames, (H // f, W // f) bool.

    Averaging before differencing suppresses single-pixel noise and tiny embers, so the global
    search sees the sample (tens of pixels across) as a compact blob.
    """
    return np.abs(block_mean(curr, factor) - block_mean(prev, factor)) > threshold
