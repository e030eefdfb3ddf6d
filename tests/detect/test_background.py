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
