"""The static scene behind the sample: the first background, its flicker mask, and how it follows
the video.

Beyond the paper, whose detection is the frame difference alone. The tracker compares each frame
with a background of the lit scene (:func:`build_background`: the per-pixel median of lit frames
before insertion) to find the whole body, not only its moving edges, and to see a body that barely
moves; :class:`RunningBackground` keeps that background current (the hatch closing, LED drift)
without learning the sample and measures each frame's LED gain.

Frames are (H, W) ``uint8`` luma planes (:class:`fbtrack.detect.backends.Frame`).
"""

from __future__ import annotations

from collections.abc import Iterator
from functools import lru_cache

import cv2
import numpy as np

from fbtrack.detect.backends import Frame


@lru_cache(maxsize=64)
def _median_network(n: int) -> tuple[tuple[int, int], ...]:
    """The compare-exchange pairs ``(i, j)``, i < j, that bring the median(s) of ``n`` values to
    positions ``(n - 1) // 2`` and ``n // 2``: Batcher's odd-even merge sort for the next power of
    two, with the pairs that touch a position >= n dropped (as if padded with +inf, which never
    moves) and those that cannot reach the median positions pruned."""
    size = 1
    while size < n:
        size *= 2
    pairs = []
    p = 1
    while p < size:
        k = p
        while k >= 1:
            for j in range(k % p, size - k, 2 * k):
                for i in range(min(k, size - j - k)):
                    if (i + j) // (2 * p) == (i + j + k) // (2 * p):
                        pairs.append((i + j, i + j + k))
            k //= 2
        p *= 2
    need = {(n - 1) // 2, n // 2}
    kept = []
    for a, b in reversed([(a, b) for a, b in pairs if b < n]):
        if a in need or b in need:
            kept.append((a, b))
            need |= {a, b}
    return tuple(reversed(kept))


def median_of_frames(frames: list[np.ndarray]) -> np.ndarray:
    """Per-pixel median (H, W) ``uint8`` of ``n`` >= 1 frames (H, W) ``uint8`` (the mean of the
    two middle values, rounded down, for even ``n``), equal to ``np.median(np.stack(frames), 0)``
    so rounded.

    A sorting network of per-pixel min/max over whole planes (OpenCV, vectorised): about 50
    compare-exchanges for 15 frames, several times faster than partitioning the (n, H, W) stack
    along its first, strided, axis. The inputs are overwritten (they are the caller's copies).
    """
    n = len(frames)
    if n == 0:
        raise ValueError("median of no frames")
    planes = list(frames)
    # One spare plane: written in place, a fresh 4 MB array per step would cost more in page
    # faults than the min/max itself.
    spare = np.empty_like(planes[0])
    for a, b in _median_network(n):
        cv2.min(planes[a], planes[b], dst=spare)
        cv2.max(planes[a], planes[b], dst=planes[b])
        planes[a], spare = spare, planes[a]
    k = n // 2
    if n % 2:
        return planes[k].copy()
    return ((planes[k - 1].astype(np.uint16) + planes[k]) // 2).astype(np.uint8)


def build_background(frames: Iterator[Frame], threshold: float, noise_fraction: float
                     ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Static background (H, W) uint8 (per-pixel median of every other frame) and the mask
    (H, W) bool of pixels whose consecutive difference exceeds ``threshold`` (luma levels) in
    more than ``noise_fraction`` of the frames. Returns (None, None) with fewer than 5 frames."""
    keep: list[np.ndarray] = []
    count: np.ndarray | None = None
    over: np.ndarray | None = None
    prev = None
    n = 0
    for i, fr in enumerate(frames):
        if prev is not None:
            if count is None or over is None:
                count = np.zeros(fr.luma.shape, np.uint16)
                over = np.empty_like(fr.luma)
            # In place (no frame-sized temporaries): 1 where |difference| > threshold. OpenCV
            # compares uint8 with the threshold's floor, the same as ``> threshold``.
            cv2.absdiff(fr.luma, prev, dst=over)
            cv2.threshold(over, threshold, 1, cv2.THRESH_BINARY, dst=over)
            count += over
            n += 1
        prev = fr.luma
        if i % 2 == 0:
            keep.append(fr.luma.copy())
    if len(keep) < 3 or n < 4 or count is None:
        return None, None
    background = median_of_frames(keep)
    keep.clear()
    noise = (count > noise_fraction * n).astype(np.uint8)
    noise = cv2.dilate(noise, np.ones((5, 5), np.uint8)) > 0
    return background, noise


class RunningBackground:
    """The static scene as the video goes on: follows changes the pre-insertion frames cannot
    know (the insertion hatch closing, LED dimmer drift, a wall that warms up) without learning
    the sample, and measures each frame's LED gain.

    Beyond the paper. The first estimate is :func:`build_background`'s (lit frames before
    insertion). Every ``every`` frames the background ``B`` becomes the per-pixel median of
    three: ``B``, the frame stored at the previous update and the current frame, both divided by
    their gain. A change must persist over two updates to be learnt, a transient (an ember, a
    flame tongue) never is; pixels in the sample's boxes (grown by a margin) at either frame keep
    their old value, so a sample that barely moves is not absorbed.

    ``gain(frame)`` = robust ratio ``frame / B`` over a fixed grid of mid-grey background pixels:
    the LEDs' mains ripple and dimmer drift scale the lit scene, so the background difference is
    ``|frame - gain * B|`` (:meth:`fbtrack.detect.backends.Backend.background_roi`).

    Parameters
    ----------
    initial: (H, W) uint8 first background.
    every: frames between updates (>= 1).
    grid: spacing (px) of the gain-measurement grid (0: about 100 points across).
    """

    def __init__(self, initial: np.ndarray, every: int = 10, grid: int = 0) -> None:
        self.background = np.ascontiguousarray(initial, dtype=np.uint8)
        self.every = max(1, int(every))
        h, w = self.background.shape
        step = int(grid or max(4, w // 100))
        self._grid = (slice(step // 2, h, step), slice(step // 2, w, step))
        self.stored: np.ndarray | None = None        # normalised frame of the previous update
        self.stored_boxes: list[tuple[int, int, int, int]] = []
        self.last_update = -(10**9)
        # Frame-sized work buffers, reused: allocating whole frames at every update costs
        # more in page faults than the per-pixel work.
        self._spare: np.ndarray | None = None         # free buffer for the next stored frame
        self._scratch: tuple[np.ndarray, np.ndarray] | None = None
        # (the background array, its gain-grid samples as float32, their mid-grey mask)
        self._grid_cache: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def gain(self, frame: Frame) -> float:
        """The frame's LED gain relative to the background (1 when it cannot be measured)."""
        g = frame.cache.get("gain")
        if g is None:
            if self._grid_cache is None or self._grid_cache[0] is not self.background:
                # The background's grid samples change only when it is updated.
                b_all = self.background[self._grid].astype(np.float32)
                self._grid_cache = (self.background, b_all, (b_all >= 32) & (b_all <= 224))
            _, b, mid = self._grid_cache
            f = frame.luma[self._grid].astype(np.float32)
            ok = mid & (f < 250)
            g = 1.0
            if ok.sum() >= 50:
                # Ratio of sums over the pixels near the median ratio: robust to the sample and
                # to local changes, and finer than the median of ratios of integers.
                f, b = f[ok], b[ok]
                r = f / b
                near = np.abs(r - np.median(r)) < 0.15
                g = float(f[near].sum() / b[near].sum()) if near.sum() >= 50 else 1.0
            if not np.isfinite(g) or not 0.25 < g < 4.0:
                g = 1.0
            frame.cache["gain"] = g
        return float(g)

    def due(self, index: int) -> bool:
        return index - self.last_update >= self.every

    def update(self, frame: Frame, boxes: list[tuple[float, float, float, float]]) -> bool:
        """Fold ``frame`` in (if an update is due) keeping the pixels of ``boxes`` (xmin, ymin,
        xmax, ymax px, the sample's regions to exclude, already grown). True when ``B`` changed.
        """
        if not self.due(frame.index):
            return False
        h, w = self.background.shape
        ib = []
        for x0, y0, x1, y1 in boxes:
            a, b = max(int(np.floor(x0)), 0), max(int(np.floor(y0)), 0)
            c, d = min(int(np.ceil(x1)) + 1, w), min(int(np.ceil(y1)) + 1, h)
            if c > a and d > b:
                ib.append((a, b, c, d))
        g = self.gain(frame)
        norm = self._spare
        if norm is None or norm.shape != frame.luma.shape:
            norm = np.empty_like(frame.luma)
        if g != 1.0:
            cv2.convertScaleAbs(frame.luma, dst=norm, alpha=1.0 / g)
        else:
            np.copyto(norm, frame.luma)
        changed = False
        if self.stored is not None:
            old = self.background
            if self._scratch is None or self._scratch[0].shape != old.shape:
                self._scratch = (np.empty_like(old), np.empty_like(old))
            lo, hi = self._scratch
            # median(old, stored, norm) = max(min(old, stored), min(max(old, stored), norm))
            cv2.min(old, self.stored, dst=lo)
            cv2.max(old, self.stored, dst=hi)
            cv2.min(hi, norm, dst=hi)
            new = cv2.max(lo, hi)       # a new array: the backend holds the old background
            for a, b, c, d in ib + self.stored_boxes:
                new[b:d, a:c] = old[b:d, a:c]
            self.background = new
            changed = True
        self._spare = self.stored       # the frame stored before is free now
        self.stored, self.stored_boxes = norm, ib
        self.last_update = frame.index
        return changed

    def forget(self, box: tuple[float, float, float, float], scene: np.ndarray,
               where: np.ndarray) -> None:
        """Put ``scene`` (H, W) uint8, the empty tunnel as lit before insertion, back into the
        background inside ``box`` (xmin, ymin, xmax, ymax px, inclusive), at the pixels of the
        box where ``where`` (H, W) bool is set: a ghost the background
        learnt there (the body that hovered and has gone) vanishes at once instead of over two
        updates, so the body stands out where it went. A new array, as :meth:`update` makes:
        the backend holds the old one."""
        h, w = self.background.shape
        x0, y0, x1, y1 = box
        a, b = max(int(np.floor(x0)), 0), max(int(np.floor(y0)), 0)
        c, d = min(int(np.ceil(x1)) + 1, w), min(int(np.ceil(y1)) + 1, h)
        if c <= a or d <= b:
            return
        new = self.background.copy()
        sel = where[b:d, a:c]
        new[b:d, a:c][sel] = scene[b:d, a:c][sel]
        self.background = new

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The state as arrays (for a resumable chunk)."""
        out = {"background": self.background, "last_update": np.array([self.last_update]),
               "stored_boxes": np.array(self.stored_boxes, np.int64).reshape(-1, 4)}
        if self.stored is not None:
            out["stored"] = self.stored
        return out

    def load_arrays(self, data: dict[str, np.ndarray]) -> None:
        self.background = np.ascontiguousarray(data["background"], dtype=np.uint8)
        self.last_update = int(np.asarray(data["last_update"]).ravel()[0])
        self.stored = np.asarray(data["stored"], np.uint8) if "stored" in data else None
        self.stored_boxes = [tuple(int(x) for x in r) for r in np.asarray(data["stored_boxes"])]
