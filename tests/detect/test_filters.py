"""The paper's filtering steps (proximity, iterative centroid, box, ROI) and blob scoring."""

from __future__ import annotations

import numpy as np
import pytest

from fbtrack.detect.filters import (
    Blob,
    blob_score,
    bounding_box,
    disk_mask,
    dynamic_roi,
    find_blobs,
    iterative_centroid,
    mask_points,
    proximity_filter,
    reject_embers,
    sample_size_pixels,
)
from fbtrack.models import load_rig


def test_proximity_keeps_near_points_or_all():
    pts = np.array([[10.0, 10.0], [12.0, 11.0], [100.0, 100.0]])
    kept, near = proximity_filter(pts, np.array([11.0, 10.0]), 5.0)
    assert near and len(kept) == 2
    kept, near = proximity_filter(pts, np.array([300.0, 300.0]), 5.0)
    assert not near and len(kept) == 3   # the paper: none near -> all candidates kept


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_iterative_centroid_removes_distant_points(seed):
    rng = np.random.default_rng(seed)
    centre = np.array([150.0, 80.0])
    body = centre + rng.normal(0, 4.0, (400, 2))
    clutter = rng.uniform([175, 40], [240, 120], (80, 2))   # 17 % embers on one side
    pts = np.vstack([body, clutter])
    start = centre + rng.uniform(-8, 8, 2)
    est, keep = iterative_centroid(pts, start, radius=60.0, min_radius=8.0)
    assert np.hypot(*(est - centre)) < 1.0
    assert keep[:400].mean() > 0.95 and keep[400:].mean() < 0.15
    # The plain mean is pulled by the clutter: the refinement is what matters.
    assert np.hypot(*(pts.mean(axis=0) - centre)) > 5.0


def test_bounding_box_and_mask_points():
    mask = np.zeros((10, 12), bool)
    mask[2:5, 3:9] = True
    pts = mask_points(mask, origin=(100, 200))
    assert bounding_box(pts) == (103.0, 202.0, 108.0, 204.0)
    assert len(pts) == 18


def test_dynamic_roi_is_aligned_and_clipped():
    roi = dynamic_roi(np.array([10.3, 50.0]), 20.0, (200, 100), align=4)
    x0, y0, x1, y1 = roi
    assert x0 == 0 and y0 % 4 == 0 and x1 % 4 == 0 and y1 % 4 == 0
    assert y0 <= 30 and y1 >= 71 and x1 >= 31
    assert dynamic_roi(np.array([500.0, 50.0]), 20.0, (200, 100)) is None
    assert dynamic_roi(np.array([np.nan, 50.0]), 20.0, (200, 100)) is None


def test_find_blobs_groups_fragments_and_counts_pixels():
    mask = np.zeros((40, 60), bool)
    mask[5:10, 5:10] = True      # 25 px
    mask[5:10, 11:13] = True     # 10 px, 1 px gap: joined with join=3
    mask[30:32, 50:52] = True    # 4 px ember far away
    img = np.full((40, 60), 100, np.uint8)
    img[30:32, 50:52] = 250
    blobs = find_blobs(mask, origin=(0, 0), join=3, image=img)
    assert sorted(b.n_pixels for b in blobs) == [4, 35]
    ember = min(blobs, key=lambda b: b.n_pixels)
    assert ember.level == 250 and (ember.u, ember.v) == (50.5, 30.5)
    assert len(find_blobs(mask, join=1)) == 3
    assert len(find_blobs(mask, join=3, min_pixels=5)) == 1


def _blob(u, v, n):
    return Blob(u, v, (u - 1, v - 1, u + 1, v + 1), n, 100.0, np.array([[u, v]] * n, float))


def test_blob_score_prefers_sample_sized_near_blobs():
    pred = np.array([100.0, 100.0])
    sample = _blob(102, 101, 800)
    ember = _blob(101, 100, 10)
    flare = _blob(100, 100, 30000)
    far = _blob(160, 100, 800)
    s = {k: blob_score(b, pred, 40.0, 800) for k, b in
         {"sample": sample, "ember": ember, "flare": flare, "far": far}.items()}
    assert s["sample"] > 0.9
    assert s["sample"] > 3 * max(s["ember"], s["flare"], s["far"])
    main = sample
    kept = reject_embers([sample, ember, _blob(120, 100, 500)], main, 0.15)
    assert [b.n_pixels for b in kept] == [800, 500]


def test_sample_size_pixels_is_focal_over_depth():
    cam = load_rig()["front"]
    p = np.array([0.0, 0.0, 1.05])          # on the optical axis, 2.2 m away
    expected = 0.1 * np.sqrt(cam.K[0, 0] * cam.K[1, 1]) / cam.depth(p[None])[0]
    assert sample_size_pixels(cam, p, 0.1) == pytest.approx(expected)
    assert 55 < expected < 75


def test_nonzero_pixels_matches_numpy_order():
    """OpenCV's findNonZero gives the same pixels in the same (row-major) order as NumPy, for
    bool and uint8 masks and for a strided view (a ROI of a larger mask)."""
    from fbtrack.detect.filters import nonzero_pixels

    rng = np.random.default_rng(5)
    big = rng.random((60, 80)) < 0.2
    for mask in (big, big.astype(np.uint8) * 7, big[5:40, 11:70], np.zeros((4, 5), bool)):
        rows, cols = nonzero_pixels(mask)
        want_r, want_c = np.nonzero(mask)
        assert np.array_equal(rows, want_r) and np.array_equal(cols, want_c)


def test_disk_mask_equals_the_broadcast_distance_test():
    """The row-interval disk is the float64 test ``dx^2 + dy^2 <= r^2`` to the pixel, rounding
    included: random ROIs, centres inside and outside them (pixel centres and half-pixels, where
    the boundary falls exactly on pixels), integer and fractional radii, empty ROIs."""
    rng = np.random.default_rng(3)
    for trial in range(400):
        x0, y0 = (int(v) for v in rng.integers(0, 60, 2))
        roi = (x0, y0, x0 + int(rng.integers(0, 120)), y0 + int(rng.integers(0, 120)))
        centre = rng.uniform(-40, 200, 2)
        if trial % 3 == 0:
            centre = np.round(centre) + 0.5 * rng.integers(0, 2, 2)
        radius = float(rng.uniform(0.0, 90.0))
        if trial % 4 == 0:
            radius = float(np.round(radius))
        dx2 = (np.arange(roi[0], roi[2], dtype=float) - centre[0]) ** 2
        dy2 = (np.arange(roi[1], roi[3], dtype=float) - centre[1]) ** 2
        want = dx2[None, :] + dy2[:, None] <= radius * radius
        got = disk_mask(roi, centre, radius)
        assert got.shape == want.shape and got.dtype == bool
        assert np.array_equal(got, want), (roi, centre, radius)
    # A 5 px disk about a pixel centre: 81 pixels (the Gauss circle count N(5) = 81).
    assert disk_mask((0, 0, 21, 21), np.array([10.0, 10.0]), 5.0).sum() == 81
