"""A body cut by a window mount (:meth:`CameraTracker._partial`): where the centre sits nearer
the cut than half the body's usual extent, the body reaches behind the mount; if it reaches
past the visible edge the frame is occluded, even when a halo on the open side keeps the box as
wide as the whole body (F75's front view, frame 389: the centre hidden, the halo seen)."""

from __future__ import annotations

import numpy as np
import pytest
from detect_scenes import sample_dims

from fbtrack.detect import CameraTracker, DetectParams, make_backend, visibility_map
from fbtrack.detect.occlusion import HIDDEN, VISIBLE
from fbtrack.detect.tracker import TrackState, coarse_factor_for
from fbtrack.models import load_rig, load_tunnel


@pytest.fixture(scope="module")
def tracker_at_edge():
    """A front-camera tracker (quarter scale) and a mount edge: the last visible column ``u``
    of a row ``v`` whose next column is hidden."""
    cam = load_rig().scaled(0.25)["front"]
    tunnel = load_tunnel()
    size, small, large = sample_dims()
    f = coarse_factor_for(size * cam.pixels_per_metre(np.array([0, 0, 1.0])))
    w, h = cam.image_size
    backend = make_backend("opencv", 20, 20, f, np.zeros((h, w), np.uint8))
    vis = visibility_map(cam, tunnel)
    tracker = CameraTracker(cam, tunnel, size, small, large, DetectParams(), backend, vis,
                            np.zeros((h, w), bool))
    fine = visibility_map(cam, tunnel, step=1).codes
    v = h // 2
    row = fine[v]
    edges = np.nonzero((row[:-1] == VISIBLE) & (row[1:] == HIDDEN))[0]
    # An edge with a wide visible stretch before it and a hidden one after (a mount, not noise).
    for u in edges:
        if (row[u - 40:u + 1] == VISIBLE).all() and (row[u + 1:u + 30] == HIDDEN).all():
            return tracker, float(u), float(v)
    raise AssertionError("no mount edge on the middle row")


def _cut(tracker, u_edge, v, centre_u, ref_width=28.0):
    tracker.state = TrackState(ref=[ref_width, 20.0, 300.0])
    box = (u_edge - ref_width, v - 10.0, u_edge, v + 10.0)      # as wide as the whole body
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(box[0], box[2], 200), rng.uniform(box[1], box[3], 200)]
    return tracker._partial(np.array([centre_u, v]), box, pts, 0.8)


def test_a_centre_near_the_cut_with_a_halo_beside_it_is_occluded(tracker_at_edge):
    tracker, u_edge, v = tracker_at_edge
    # The box is the body's width, so the extent says nothing is missing; but the centre is
    # 6 px from the cut while the body's half-width is 14 px: 8 px of it lie behind the mount.
    found, cut = _cut(tracker, u_edge, v, u_edge - 6.0)
    assert found is None and cut


def test_a_centre_half_a_body_from_the_cut_is_a_detection(tracker_at_edge):
    tracker, u_edge, v = tracker_at_edge
    found, cut = _cut(tracker, u_edge, v, u_edge - 16.0)
    assert found is not None and not cut
    assert found.partial and found.centre[0] == pytest.approx(u_edge - 16.0)
