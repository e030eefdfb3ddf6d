"""The background difference's hysteresis (:func:`fbtrack.detect.filters.hysteresis`): against
a brute-force labelling, and the tracker on a constructed scene where it matters, a glowing body
at the edge of a perforated screen's dot grid with the compressed video's speckle on the grid
(issue 3, F75's top view: the speckle chained to the body pulled its centre 10-40 px away)."""

from __future__ import annotations

import cv2
import numpy as np
import pandas as pd
import pytest
from detect_scenes import DIMS, _rotation, sample_dims
from scipy import ndimage

from fbtrack.detect import CameraTracker, DetectParams, array_frames, make_backend, visibility_map
from fbtrack.detect.background import build_background
from fbtrack.detect.filters import hysteresis
from fbtrack.detect.occlusion import VISIBLE
from fbtrack.detect.tracker import coarse_factor_for
from fbtrack.models import load_rig, load_tunnel


# -- the filter ------------------------------------------------------------------------------
def _reference(low: np.ndarray, high: np.ndarray, core: int) -> np.ndarray:
    """Brute force: 8-connected regions of ``low`` (scipy) holding a pixel of ``high`` with at
    least ``core`` of its 3 x 3 pixels (zero outside the image) in ``high``."""
    labels, _ = ndimage.label(low, structure=np.ones((3, 3), int))
    padded = np.pad(high & low, 1)
    seed = np.zeros(low.shape, bool)
    for r in range(low.shape[0]):
        for c in range(low.shape[1]):
            seed[r, c] = padded[r + 1, c + 1] and padded[r:r + 3, c:c + 3].sum() >= core
    good = np.unique(labels[seed])
    return np.isin(labels, good[good > 0])


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("core", [1, 3, 5, 9])
def test_hysteresis_equals_brute_force_labelling(seed, core):
    rng = np.random.default_rng(seed)
    level = cv2.GaussianBlur(rng.normal(0, 1, (37, 53)), (0, 0), 1.5)
    low = level > 0.1
    high = level > 0.35
    out = hysteresis(low, high, core)
    assert out.dtype == bool and out.shape == low.shape
    np.testing.assert_array_equal(out, _reference(low, high, core))
    assert low.any() and (out <= low).all()
    assert out.any() or core == 9            # the blurred field has solid high patches


def test_hysteresis_keeps_a_holed_body_and_drops_speckle():
    """A body with holes (the dots it hides are dark as the body) in dense speckle (12 %, half
    of it above the high threshold): every body pixel is kept, hardly any speckle away from it
    (a cluster dense enough to hold a solid core is rare), most of it with any high pixel as
    the seed."""
    rng = np.random.default_rng(3)
    h, w = 120, 160
    yy, xx = np.mgrid[:h, :w]
    body = (abs(xx - 100) < 15) & (abs(yy - 60) < 10)
    body &= ~((xx % 6 < 2) & (yy % 6 < 2))                   # holes of a dot grid
    speckle = rng.random((h, w)) < 0.12
    low = body | speckle
    high = body | (speckle & (rng.random((h, w)) < 0.5))
    out = hysteresis(low, high)
    near = ndimage.binary_dilation(body, np.ones((3, 3), bool))
    far = low & ~near
    assert out[body].all()
    assert out[far].mean() < 0.03, out[far].mean()
    classic = hysteresis(low, high, core=1)                     # any high pixel seeds
    assert classic[far].mean() > 0.5, classic[far].mean()


# -- the tracker on a constructed scene ------------------------------------------------------
def grid_edge_scene(seed: int, n_frames: int = 40, pre_frames: int = 12, scale: float = 0.5):
    """The top view (rig at ``scale``): a dot grid (dark dots on grey) left of a column, a
    bright wall right of it; a dark red glowing slab tumbling down the grid's edge. Sensor noise
    everywhere and, on the grid only, the speckle of a compressed high-contrast texture: 1 % of
    its pixels everywhere and 12 % in a patch beside the body, by 7-12 grey levels (F75's top
    view: robust sigma ~1.1, a few per cent of the grid beyond 6 levels, patches near the body).
    Returns frames, truth (frame, u, v distorted px), the camera, tunnel and 3D positions."""
    rng = np.random.default_rng(seed)
    cam = load_rig().scaled(scale)["top"]
    tunnel = load_tunnel()
    w, h = cam.image_size
    seen = visibility_map(cam, tunnel, step=1).codes == VISIBLE
    # A path down the section (the top view sees it end-on) with a slow sideways drift.
    t = np.arange(n_frames) / cam.fps
    x0, y0 = rng.uniform(-0.1, 0.1, 2)
    pos = np.column_stack([x0 + 0.15 * t * rng.choice([-1, 1]), y0 + 0.2 * t,
                           1.2 - 0.3 * t])
    uv = cam.project(pos)
    edge = int(np.round(np.median(uv[:, 0])))              # the body straddles the grid's edge
    size = DIMS[0] * cam.pixels_per_metre(pos[n_frames // 2])
    pitch = max(4, int(round(0.14 * size)))
    yy, xx = np.mgrid[:h, :w]
    dots = np.hypot(xx % pitch - pitch / 2, yy % pitch - pitch / 2) < 0.3 * pitch
    grid = seen & (xx < edge)
    base = np.where(seen, 200.0, 25.0)
    base[grid] = np.where(dots[grid], 35.0, 110.0)
    base = cv2.GaussianBlur(base, (0, 0), 0.6)
    bg8 = np.clip(np.dstack([base] * 3), 0, 255).astype(np.uint8)
    half = 0.5 * np.array(DIMS)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1)
                        for sz in (-1, 1)]) * half
    rates, rot0 = rng.uniform(-1.5, 1.5, 3), rng.uniform(0, 2 * np.pi, 3)
    side = rng.choice([-1, 1], 2)                          # where the dense speckle patch is

    def finish(img: np.ndarray, centre: np.ndarray | None) -> np.ndarray:
        out = img.astype(np.int16) + np.rint(rng.normal(0, 1.2, (h, w, 1))).astype(np.int16)
        prob = np.where(grid, 0.01, 0.0)
        if centre is not None:
            c = centre + side * 1.1 * size
            prob[(abs(xx - c[0]) < size) & (abs(yy - c[1]) < size) & grid] = 0.12
        hit = rng.random((h, w)) < prob
        amp = rng.uniform(7, 12, hit.sum()) * rng.choice([-1, 1], hit.sum())
        out[hit] += np.rint(amp).astype(np.int16)[:, None]
        return np.clip(out, 0, 255).astype(np.uint8)

    frames = [finish(bg8, None) for _ in range(pre_frames)]
    rows = []
    for i in range(n_frames):
        img = bg8.copy()
        q = cam.project(pos[i][None, :] + corners @ _rotation(t[i], rates, rot0).T)
        cv2.fillConvexPoly(img, cv2.convexHull(np.round(q).astype(np.int32)), (25, 30, 120))
        frames.append(finish(img, uv[i]))
        rows.append({"frame": pre_frames + i, "u": uv[i, 0], "v": uv[i, 1]})
    return frames, pd.DataFrame(rows), cam, tunnel, pos, pre_frames, size


def _run(frames, cam, tunnel, pos, pre, params):
    size, small, large = sample_dims()
    fr = list(array_frames(frames))
    bg, noise = build_background(iter(fr[:pre]), 20, 0.1)
    f = coarse_factor_for(size * cam.pixels_per_metre(np.array([0, 0, 1.0])))
    tracker = CameraTracker(cam, tunnel, size, small, large, params,
                            make_backend("opencv", 20, 20, f, bg), visibility_map(cam, tunnel),
                            noise, predictor=lambda k: pos[k - pre] if k >= pre else None)
    return pd.DataFrame([tracker.step(fr[k - 1], fr[k]) for k in range(pre, len(fr))])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_body_at_the_dot_grid_edge_is_not_pulled_onto_the_speckle(seed):
    frames, truth, cam, tunnel, pos, pre, size = grid_edge_scene(seed)
    errors = {}
    for on in (True, False):
        rows = _run(frames, cam, tunnel, pos, pre, DetectParams(background_hysteresis=on))
        m = rows.merge(truth, on="frame")
        err = np.hypot(m.u_raw - m.u, m.v_raw - m.v).to_numpy(float)
        assert np.isfinite(err).mean() >= 0.95, (on, np.isfinite(err).mean())
        errors[on] = err[np.isfinite(err)]
    new, old = errors[True], errors[False]
    # The bar is median <= 3 px and p95 <= 10 px at 43 px; here the sample is ~20 px.
    assert np.median(new) <= 1.0 and np.percentile(new, 95) <= 0.1 * size, (
        np.median(new), np.percentile(new, 95), size)
    # Without the hysteresis the speckle is chained to the body (the scene shows the defect).
    assert np.percentile(old, 95) > 2 * np.percentile(new, 95) + 2.0, (
        np.percentile(old, 95), np.percentile(new, 95))
