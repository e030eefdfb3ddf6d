"""Ghost reflections in the windows: the predicted positions obey the mirror law, and the tracker
follows the sample, not its reflection."""

from __future__ import annotations

import numpy as np
import pytest
from detect_scenes import centre_errors, make_scene, sample_dims

from fbtrack.detect import CameraTracker, DetectParams, array_frames, make_backend
from fbtrack.detect.background import build_background
from fbtrack.detect.filters import Blob
from fbtrack.detect.occlusion import visibility_map
from fbtrack.detect.reflections import (
    Ghost,
    ghost_curve,
    ghost_positions,
    lift_to_height,
    reject_ghosts,
    reject_mutual_ghosts,
)
from fbtrack.detect.tracker import coarse_factor_for
from fbtrack.models import load_rig, load_tunnel


@pytest.mark.parametrize("point", [[0.2, 0.1, 1.0], [-0.3, -0.25, 0.5], [0.1, -0.2, 1.6]])
def test_ghosts_obey_the_mirror_law(point):
    tunnel = load_tunnel()
    cam = load_rig()["top"]
    p = np.array(point)
    ghosts = ghost_positions(p, tunnel, cam)
    assert {g.face for g in ghosts} <= set(tunnel.window_faces) and ghosts
    c = cam.centre
    for g in ghosts:
        n, off = tunnel.face_plane(g.face)
        # The virtual point is the mirror image: same distance on the other side of the plane.
        assert float(g.point @ n - off) == pytest.approx(-float(p @ n - off))
        # The reflection point on the window lies on the segment from the sample to the mirror
        # image of the camera (angle of incidence = angle of reflection).
        q = c + (off - c @ n) / ((g.point - c) @ n) * (g.point - c)
        c_m = tunnel.mirror(c[None, :], g.face)[0]
        cross = np.cross(q - p, c_m - p)
        assert np.linalg.norm(cross) < 1e-9 * np.linalg.norm(c_m - p) ** 2
        assert tunnel.in_window(q[None, :], g.face)[0]
        assert np.allclose(cam.project(g.point[None, :])[0], g.uv)


def test_lift_to_height_inverts_the_projection():
    cam = load_rig()["top"]
    p = np.array([0.12, -0.08, 0.9])
    assert np.allclose(lift_to_height(cam, cam.project(p[None, :])[0], 0.9), p, atol=1e-6)


def _blob(u, v):
    return Blob(u, v, (u - 1, v - 1, u + 1, v + 1), 100, 100.0, np.array([[u, v]], float))


def test_reject_ghosts_keeps_the_sample_and_merged_ghosts():
    ghosts = [Ghost("front", np.zeros(3), np.array([200.0, 100.0]))]
    pred = np.array([100.0, 100.0])
    kept = reject_ghosts([_blob(101, 100), _blob(198, 101)], ghosts, pred, 40.0, 20.0)
    assert [b.u for b in kept] == [101]
    close = [Ghost("front", np.zeros(3), np.array([110.0, 100.0]))]   # near the wall: merged
    assert len(reject_ghosts([_blob(101, 100), _blob(111, 100)], close, pred, 40.0, 20.0)) == 2


def _track(scene, predictor=None):
    size, small, large = sample_dims()
    frames = list(array_frames(scene.frames))
    bg, noise = build_background(iter(frames[:scene.insertion_frame]), 20, 0.1)
    cam = scene.camera
    f = coarse_factor_for(size * cam.pixels_per_metre(np.array([0, 0, 1.0])))
    backend = make_backend("opencv", 20, 20, f, bg)
    tracker = CameraTracker(cam, scene.tunnel, size, small, large, DetectParams(), backend,
                            visibility_map(cam, scene.tunnel), noise, predictor=predictor)
    import pandas as pd

    rows = [tracker.step(frames[k - 1], frames[k]) for k in range(scene.insertion_frame,
                                                                  len(frames))]
    return pd.DataFrame(rows)


@pytest.mark.parametrize("seed", [3, 4])
def test_top_view_follows_the_sample_not_the_ghost(seed):
    scene = make_scene("top", n_frames=60, seed=seed, ghost=True)
    size_px = sample_dims()[0] * scene.camera.pixels_per_metre(np.array([0, 0, 1.0]))
    rng = np.random.default_rng(seed)
    # With the side views' 3D estimate (truth + 1 cm noise) and without any.
    noisy = scene.positions + rng.normal(0, 0.01, scene.positions.shape)
    for predictor in (None, lambda k: noisy[k]):
        err, merged = centre_errors(_track(scene, predictor), scene.truth)
        assert len(err) >= 0.9 * merged["visible"].sum()
        assert np.median(err) < 1.5
        assert np.all(err < 0.5 * size_px)   # never on a ghost (ghosts are > 1 size away)


@pytest.mark.parametrize("point", [[-0.37, 0.12, 2.3], [-0.30, -0.05, 1.15], [0.1, -0.36, 2.6]])
def test_ghost_curve_holds_the_ghost_of_any_height(point):
    # H61's burnout: the sample high up near the left window, its depth unknown (the side views
    # lost it). The true ghost lies on the pixel's ghost curve within a few px, at heights
    # (2.3, 2.6 m) above the fixed ones the tracker used to try (0.4-2.0 m).
    tunnel = load_tunnel()
    cam = load_rig().scaled(0.5)["top"]
    p = np.array(point)
    uv = cam.project(p[None, :])[0]
    truth = ghost_positions(p, tunnel, cam)
    assert truth
    curve = ghost_curve(uv, tunnel, cam, 0.02)
    for g in truth:
        on = np.array([c.uv for c in curve if c.face == g.face])
        assert np.min(np.hypot(*(on - g.uv).T)) < 4.0


def test_mutual_ghosts_drop_the_reflection_not_the_body():
    tunnel = load_tunnel()
    cam = load_rig().scaled(0.5)["top"]
    for point in ([-0.37, 0.12, 2.3], [-0.33, 0.05, 1.8], [0.05, -0.34, 2.4]):
        p = np.array(point)
        body = cam.project(p[None, :])[0]
        ghost = ghost_positions(p, tunnel, cam)[0].uv
        blobs = [_blob(*ghost), _blob(*body)]
        # No prediction needed (a track sitting between the two): only the body is kept.
        kept = reject_mutual_ghosts(blobs, tunnel, cam, 30.0, 20.0)
        assert [(b.u, b.v) for b in kept] == [tuple(body)]
        # An unrelated blob (60 px across the ghost's direction, off every ghost curve of the
        # body) is kept with it, unless the body lies on its curve; an ember (a tenth of the
        # body's pixels) never rejects the body, a mirror image has about the body's size.
        along = (ghost - body) / np.hypot(*(ghost - body))
        off = body + 60.0 * np.array([along[1], -along[0]])
        curve = np.array([g.uv for g in ghost_curve(body, tunnel, cam, 0.02)])
        assert np.min(np.hypot(*(curve - off).T)) > 30.0
        curve_off = np.array([g.uv for g in ghost_curve(off, tunnel, cam, 0.02)])
        body_on_its_curve = np.min(np.hypot(*(curve_off - body).T)) < 30.0
        kept = reject_mutual_ghosts([_blob(*off), _blob(*body)], tunnel, cam, 30.0, 20.0)
        assert len(kept) == (1 if body_on_its_curve else 2)
        ember = Blob(off[0], off[1], (off[0] - 1, off[1] - 1, off[0] + 1, off[1] + 1), 10,
                     100.0, off[None, :])
        kept = reject_mutual_ghosts([ember, _blob(*body)], tunnel, cam, 30.0, 20.0)
        assert len(kept) == 2
        # The body's ghost, seen with an ember on the body's curve elsewhere: still only the
        # ghost goes.
        assert len(reject_mutual_ghosts([_blob(*ghost), _blob(*body), ember], tunnel, cam,
                                        30.0, 20.0)) == 2
