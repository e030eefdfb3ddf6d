"""A body that has shrunk as it burned (:meth:`CameraTracker._background_min_pixels`): where
the other views measured it, the background difference's blob is taken as the body when it is
at least half the body's recent whole extent, even below four times the sample file's minimum
(L100's burnt-out slab seen from above: 60-100 px against a floor of ~117 px, lost on 45 % of
its burnout frames). Without the other views' point the floor stays."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from detect_scenes import sample_dims

from fbtrack.detect import CameraTracker, DetectParams, array_frames, make_backend, visibility_map
from fbtrack.detect.occlusion import VISIBLE
from fbtrack.detect.tracker import TrackState, coarse_factor_for
from fbtrack.models import load_rig, load_tunnel


@pytest.fixture(scope="module")
def still_dark_body():
    """A full-resolution front tracker, a grey background with noise, and two identical frames
    (the body does not move: no frame difference) with a dark disc of ``2.5 * min_pix`` px at
    ``pred``, the image of the section's centre 1 m up (``point``, as the other views would
    measure it)."""
    cam = load_rig()["front"]
    tunnel = load_tunnel()
    size, small, large = sample_dims()
    w, h = cam.image_size
    rng = np.random.default_rng(7)
    bg = np.clip(90 + rng.normal(0, 1.5, (h, w)), 0, 255).astype(np.uint8)
    f = coarse_factor_for(size * cam.pixels_per_metre(np.array([0, 0, 1.0])))
    backend = make_backend("opencv", 20, 20, f, bg)
    vis = visibility_map(cam, tunnel)
    tracker = CameraTracker(cam, tunnel, size, small, large, DetectParams(), backend, vis,
                            np.zeros((h, w), bool))
    point = np.array([0.0, 0.0, 1.0])
    pred = cam.project(point[None, :])[0]
    assert vis.code_at(pred[None, :])[0] == VISIBLE
    min_pix = tracker._sizes(pred, None)[2]
    area = 2.5 * min_pix
    img = bg.copy()
    cv2.circle(img, (int(pred[0]), int(pred[1])), int(round(np.sqrt(area / np.pi))), 40, -1)
    n_body = int((img < 60).sum())
    prev, curr = list(array_frames([img, img]))
    return tracker, prev, curr, pred, point, min_pix, n_body


def test_a_shrunk_body_is_found_by_its_recent_extent(still_dark_body):
    tracker, prev, curr, pred, point, min_pix, n_body = still_dark_body
    assert min_pix < n_body < 4 * min_pix        # below the sample file's floor
    tracker.state = TrackState(mode="track", uv=list(pred), ref=[10.0, 10.0, 1.5 * n_body])
    found, cut = tracker._track(prev, curr, pred, point)
    assert found is not None and not cut
    assert np.hypot(*(found.centre - pred)) < 1.0
    assert found.n_pixels == pytest.approx(n_body, rel=0.1)


def test_without_a_smaller_recent_extent_or_the_other_views_the_floor_stays(still_dark_body):
    tracker, prev, curr, pred, point, min_pix, n_body = still_dark_body
    small = [10.0, 10.0, 1.5 * n_body]
    # No history, a body that was larger, or no measurement by the other views.
    for ref, at in ((None, point), ([30.0, 30.0, 4.0 * n_body], point), (small, None)):
        tracker.state = TrackState(mode="track", uv=list(pred), ref=ref)
        found, _ = tracker._track(prev, curr, pred, at)
        assert found is None
