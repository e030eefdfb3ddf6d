"""The failure modes the twin exposed: a background that changes at insertion (the hatch), the
flame biasing the body centre, and occlusion flags for a camera that lost the sample before it
left the view."""

from __future__ import annotations

import cv2
import numpy as np
import pandas as pd
import pytest
from detect_scenes import centre_errors, make_scene, sample_dims

from fbtrack.detect import (
    CameraTracker,
    DetectParams,
    RunningBackground,
    array_frames,
    make_backend,
    visibility_map,
)
from fbtrack.detect import _occlusion_pass as occlusion_pass
from fbtrack.detect.background import build_background
from fbtrack.detect.filters import body_centre
from fbtrack.detect.occlusion import occluded_points
from fbtrack.detect.tracker import coarse_factor_for
from fbtrack.models import load_rig, load_tunnel


def _track(scene, frames, params):
    size, small, large = sample_dims()
    frames = list(array_frames(frames))
    bg, noise = build_background(iter(frames[:scene.insertion_frame]), 20, 0.1)
    cam = scene.camera
    f = coarse_factor_for(size * cam.pixels_per_metre(np.array([0, 0, 1.0])))
    be = make_backend("opencv", 20, 20, f, bg)
    tracker = CameraTracker(cam, scene.tunnel, size, small, large, params, be,
                            visibility_map(cam, scene.tunnel), noise,
                            background=RunningBackground(bg, params.background_every))
    return pd.DataFrame([tracker.step(frames[k - 1], frames[k])
                         for k in range(scene.insertion_frame, len(frames))])


@pytest.mark.parametrize("seed", [0])
def test_hatch_closing_at_insertion_is_not_detected(seed):
    """The pre-insertion frames show the open hatch (a dark square) beside the sample's path;
    it closes at insertion. The static background then differs there for the whole video and
    the box of a sample passing by grabs it (the front view's false detections); the running
    background learns the closed hatch."""
    scene = make_scene("front", n_frames=70, seed=seed, embers=False, flicker=False)
    size = sample_dims()[0] * scene.camera.pixels_per_metre(np.array([0, 0, 1.0]))
    frames = [f.copy() for f in scene.frames]
    # The hatch: a square of the sample's size, beside where the sample is 40 frames on.
    u, v = scene.truth.iloc[40][["u", "v"]]
    # The premise: the sample has moved away from where it was inserted (a change right where
    # it lingers is learnt only once it leaves: a known limit of the running background).
    assert np.hypot(u - scene.truth.iloc[0]["u"], v - scene.truth.iloc[0]["v"]) > 1.5 * size
    x0, y0 = int(u + 0.6 * size), int(v - 0.5 * size)
    for img in frames[:scene.insertion_frame]:
        img[y0:y0 + int(size), x0:x0 + int(size)] = 5
    for every, expect_false in ((0, True), (10, False)):
        rows = _track(scene, frames, DetectParams(flame_correction=False,
                                                  background_every=every))
        err, m = centre_errors(rows, scene.truth)
        false = int(np.sum(err > 0.25 * size))
        if expect_false:
            assert false >= 3           # the bug this test guards against
        else:
            assert false == 0 and len(err) >= 0.85 * m["visible"].sum()


def test_gain_follows_the_leds():
    rng = np.random.default_rng(1)
    bg = np.clip(rng.normal(120, 30, (120, 200)), 0, 255).astype(np.uint8)
    rb = RunningBackground(bg, every=5)
    for g in (0.9, 1.0, 1.07):
        img = cv2.convertScaleAbs(bg, alpha=g)
        img[40:60, 50:90] = 250                      # the sample: ignored
        frame = next(array_frames([img]))
        assert rb.gain(frame) == pytest.approx(g, abs=0.004)


def _flaming_blob(rng, body=(40.0, 22.0), flame_height=55.0, r0=16.0):
    """Pixels (N, 2) of a rotated rectangular body centred at the origin under a plume of
    circles rising from its centre (radius shrinking upwards), as the twin renders a flame, and
    the plume's sway; image up is -v."""
    ang = rng.uniform(0, np.pi)
    yy, xx = np.mgrid[-90:60, -60:60].astype(float)
    c, s = np.cos(ang), np.sin(ang)
    bu, bv = c * xx + s * yy, -s * xx + c * yy
    mask = (np.abs(bu) <= body[0] / 2) & (np.abs(bv) <= body[1] / 2)
    sway = rng.uniform(-0.2, 0.2)
    for f in np.linspace(0, 1, 8):
        r = r0 * (1 - 0.85 * f**1.2)
        cx, cy = sway * flame_height * f**1.5, -flame_height * f
        mask |= (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r
    return np.column_stack([xx[mask], yy[mask]])


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_body_centre_removes_the_flame_bias(seed):
    rng = np.random.default_rng(seed)
    errs, bias = [], []
    for _ in range(10):
        pts = _flaming_blob(rng, r0=rng.uniform(10, 18))
        c = body_centre(pts, np.array([0.0, -1.0]), max_half=0.5 * np.hypot(40, 22) + 2)
        errs.append(np.hypot(*c))
        bias.append(np.hypot(*pts.mean(axis=0)))
    assert np.median(bias) > 8.0                     # the centroid is pulled up the plume
    # Most of the bias goes; a body standing narrow under a wide flame base keeps some of it
    # (the waist then extends up the plume): a known limit, measured here.
    assert np.median(errs) < 0.3 * np.median(bias) and np.max(errs) < 0.8 * np.median(bias)


def test_body_centre_of_a_symmetric_body_is_its_centre():
    rng = np.random.default_rng(5)
    for _ in range(5):
        pts = _flaming_blob(rng, flame_height=0.0, r0=0.0)
        assert np.hypot(*body_centre(pts, np.array([0.0, -1.0]))) < 1.0


def test_occlusion_flags_for_a_view_that_lost_the_sample_first():
    """The front view loses the sample 8 frames before it leaves the image at the top; the left
    view leaves at the same height; only the top view sees it throughout, until it comes back.
    Every frame where the front camera cannot see it must be flagged, from the 3D track through
    the gap; missed frames where it is visible stay unflagged."""
    rig = load_rig().scaled(0.25)
    tunnel = load_tunnel()
    n = 150
    t = np.arange(n) / 30.0
    z = 1.2 + 1.4 * np.sin(np.pi * t / t[-1])          # up out of the side views and back
    path = np.c_[0.05 * np.sin(t), 0.04 * np.cos(t), z]
    tables = {}
    hidden = {}
    for name in ("front", "left", "top"):
        cam = rig[name]
        uv = cam.undistort_pixels(cam.project(path))      # the table's u, v are undistorted
        hid = occluded_points(cam, tunnel, path)
        hidden[name] = hid
        det = np.where(hid[:, None], np.nan, uv)
        tables[name] = pd.DataFrame({"time": t, "u": det[:, 0], "v": det[:, 1],
                                     "occluded": np.zeros(n, bool)})
    f_hid = hidden["front"]
    assert 20 < f_hid.sum() < n - 20
    first = int(np.argmax(f_hid))
    lost = np.zeros(n, bool)
    lost[first - 8:first] = True                          # missed while still visible
    tables["front"].loc[lost, ["u", "v"]] = np.nan
    occlusion_pass(tables, dict(rig.cameras), tunnel, 30.0)
    flag = tables["front"]["occluded"].to_numpy(bool)
    assert flag[f_hid].mean() > 0.95
    assert flag[lost].mean() < 0.5
    assert tables["left"]["occluded"].to_numpy(bool)[hidden["left"]].mean() > 0.95


@pytest.mark.parametrize("n", [12, 13])
def test_background_is_the_per_pixel_median_of_every_other_frame(n):
    """The sorting-network median is exactly the median (odd and even counts)."""
    rng = np.random.default_rng(n)
    imgs = [rng.integers(0, 255, (40, 60), dtype=np.uint8) for _ in range(n)]
    bg, noise = build_background(array_frames(imgs), 20, 0.1)
    assert bg.dtype == np.uint8 and noise.shape == bg.shape
    assert np.array_equal(bg, np.median(np.stack(imgs[::2]), axis=0).astype(np.uint8))
