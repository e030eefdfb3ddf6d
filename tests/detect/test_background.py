"""The sorting-network median of frames against NumPy's median."""

from __future__ import annotations

import numpy as np
import pytest

from fbtrack.detect.background import median_of_frames


@pytest.mark.parametrize("n", list(range(1, 22)) + [32, 33])
def test_median_of_frames_equals_numpy(n):
    rng = np.random.default_rng(100 + n)
    frames = [rng.integers(0, 256, (17, 23), dtype=np.uint8) for _ in range(n)]
    # Ties and extremes too: a constant block and saturated pixels.
    for f in frames[: n // 2]:
        f[:4, :4] = 255
    want = np.floor(np.median(np.stack(frames).astype(float), axis=0)).astype(np.uint8)
    got = median_of_frames([f.copy() for f in frames])
    assert got.dtype == np.uint8
    assert np.array_equal(got, want)


def test_median_of_no_frames_is_an_error():
    with pytest.raises(ValueError):
        median_of_frames([])


@pytest.mark.parametrize("threshold", [20.0, 17.176])
def test_noise_mask_counts_differences_over_a_fractional_threshold(threshold):
    """The in-place OpenCV threshold counts exactly the differences ``> threshold`` (also for a
    limited-range threshold that is not a whole grey level)."""
    from fbtrack.detect.backends import array_frames
    from fbtrack.detect.background import build_background

    rng = np.random.default_rng(7)
    imgs = [rng.integers(90, 110, (30, 40), dtype=np.uint8) for _ in range(11)]
    for k in range(0, 11, 2):
        imgs[k][:10, :10] = 130                   # a pixel block flickering by 17-40 levels
    _, noise = build_background(array_frames(imgs), threshold, 0.3)
    over = sum((np.abs(imgs[i + 1].astype(int) - imgs[i]) > threshold).astype(int)
               for i in range(10))
    want = (over > 0.3 * 10).astype(np.uint8)
    import cv2

    want = cv2.dilate(want, np.ones((5, 5), np.uint8)) > 0
    assert want[:10, :10].all()
    assert np.array_equal(noise, want)
