"""The body's centre under its flame at full-resolution scale (a sample ~50 px long): the flame is
translucent light added to the scene, the body opaque char (:func:`flame_free_centre`)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from fbtrack.detect.filters import (
    body_centre,
    flame_free_centre,
    outline_centre,
    symmetric_completion,
)

UP = np.array([0.0, -1.0])          # image up (the flow) is -v in a side view


def _scene(rng, wall: float, flame: float, size=(50.0, 30.0), tint=(1.0, 1.0, 1.0)):
    """A BGR image (H, W, 3) uint8 of a rotated dark body (``size`` px) centred at (cu, cv)
    under a flame of strength ``flame`` (0: none) rising from its centre (circles shrinking
    upwards, orange-to-white, blurred, added to the scene), on a wall of grey level ``wall``
    with per-channel ``tint``; returns the image, the wall image and the true centre."""
    h, w = 260, 200
    cu, cv = 100.0 + rng.uniform(-0.5, 0.5), 170.0 + rng.uniform(-0.5, 0.5)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    wall_img = np.empty((h, w, 3), np.float32)
    grad = wall * (1.0 + 0.1 * (xx - w / 2) / w)         # an uneven wall
    for c in range(3):
        wall_img[:, :, c] = grad * tint[c]
    img = wall_img.copy()
    ang = rng.uniform(0, np.pi)
    c, s = np.cos(ang), np.sin(ang)
    bu, bv = c * (xx - cu) + s * (yy - cv), -s * (xx - cu) + c * (yy - cv)
    body = (np.abs(bu) <= size[0] / 2) & (np.abs(bv) <= size[1] / 2)
    img[body] = np.array([18.0, 28.0, 40.0])             # char (BGR)
    if flame > 0:
        height, r0 = 1.4 * size[0] * flame, 0.45 * size[0]
        sway = rng.uniform(-0.2, 0.2)
        inten = np.zeros((h, w), np.float32)
        for f in np.linspace(1, 0, 8):                   # the base overwrites the tip
            r = r0 * (1 - 0.85 * f**1.2)
            x0, y0 = cu + sway * height * f**1.5, cv - height * f
            inten[(xx - x0) ** 2 + (yy - y0) ** 2 <= r * r] = flame * (1 - 0.6 * f)
        inten = cv2.GaussianBlur(inten, (0, 0), 4.0)
        img += inten[:, :, None] * np.array([0.45, 1.25, 2.3], np.float32) * 255
    img = np.clip(img + rng.normal(0, 1.5, img.shape), 0, 255).astype(np.uint8)
    wall_luma = cv2.cvtColor(np.clip(wall_img, 0, 255).astype(np.uint8), cv2.COLOR_BGR2GRAY)
    return img, wall_luma, np.array([cu, cv])


def _blob(img, wall_luma, threshold=8):
    """The detector's whole-body pixels: those differing from the background, largest blob."""
    luma = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    diff = (cv2.absdiff(luma, wall_luma) > threshold).astype(np.uint8)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(diff)
    keep = lab == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    rows, cols = np.nonzero(keep)
    return np.column_stack([cols, rows]).astype(float), luma


def _centre(img, wall_luma, colour=True):
    pts, luma = _blob(img, wall_luma)
    return flame_free_centre(pts, (0, 0), luma, wall_luma.astype(np.float32),
                             img[:, :, 0] if colour else None, UP,
                             max_half=0.5 * np.hypot(50, 30) + 2, min_body_pixels=0.5 * 50 * 12)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_flaming_body_on_a_bright_wall_is_found_where_it_hides_the_wall(seed):
    """Full-resolution scale (body 50 x 30 px, flame up to 70 px high, base 45 px across): the
    centroid is pulled ~10 px up the plume and the waist keeps several px of bias; the opaque
    pixels give the centre within 0.5 px typically, 2.5 px at worst (a dimmer wall under a
    strong flame), for any orientation, flame strength and wall tint."""
    rng = np.random.default_rng(seed)
    errs, bias, waist = [], [], []
    for k in range(6):
        tint = (1.0, 1.0, 1.0) if k % 2 else (0.85, 1.0, 1.1)   # a slightly warm wall
        img, wall, truth = _scene(rng, rng.uniform(150, 215), rng.uniform(0.6, 1.0), tint=tint)
        c, how = _centre(img, wall)
        assert how == "opaque"
        errs.append(np.hypot(*(c - truth)))
        pts, _ = _blob(img, wall)
        bias.append(np.hypot(*(pts.mean(axis=0) - truth)))
        waist.append(np.hypot(*(body_centre(pts, UP, max_half=31.0) - truth)))
    assert np.median(bias) > 8.0                      # the premise: the flame biases the blob
    assert np.median(errs) < 0.5 and np.max(errs) < 2.5
    assert np.median(errs) < 0.5 * np.median(waist)   # and beats the blob's waist


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_flaming_body_on_a_dark_wall(seed):
    """On a dark wall the flame's core is brighter than the wall even over the body, so the
    opaque test cannot see the whole body: the body's outline (a step darker than the flame-lit
    wall beside it) gives the centre within 1.5 px; without colour the waist is used, and
    removes most of the bias."""
    rng = np.random.default_rng(seed)
    for _ in range(4):
        img, wall, truth = _scene(rng, rng.uniform(40, 80), rng.uniform(0.7, 1.0))
        pts, _ = _blob(img, wall)
        bias = np.hypot(*(pts.mean(axis=0) - truth))
        c, how = _centre(img, wall)
        assert how == "outline" and np.hypot(*(c - truth)) < 1.5
        c, how = _centre(img, wall, colour=False)
        assert how == "waist" and np.hypot(*(c - truth)) < 0.5 * bias


@pytest.mark.parametrize("wall", [60.0, 190.0])
def test_body_without_a_flame_is_its_centroid(wall):
    """A glowing or burnt-out body (no flame): its centre within 1 px on either wall; without
    colour the bright wall falls back to the same rules."""
    rng = np.random.default_rng(7)
    for _ in range(4):
        img, bg, truth = _scene(rng, wall, 0.0)
        for colour in (True, False):
            c, how = _centre(img, bg, colour=colour)
            assert how in (("opaque", "mean") if colour else ("mean",))
            assert np.hypot(*(c - truth)) < 1.0


# -- a slab under its flame on a dimmer wall: the body's outline ------------------------------
SLAB = np.array([56.0, 34.0, 14.0])          # px: L, W, D of the body (a 10 x 6 x 2.5 cm slab)


def _rotation(rng):
    q = rng.normal(size=4)
    a, b, c, d = q / np.linalg.norm(q)
    return np.array([[a*a + b*b - c*c - d*d, 2*(b*c - a*d), 2*(b*d + a*c)],
                     [2*(b*c + a*d), a*a - b*b + c*c - d*d, 2*(c*d - a*b)],
                     [2*(b*d - a*c), 2*(c*d + a*b), a*a - b*b - c*c + d*d]])


def _slab_scene(rng, wall, flame, lit=(0.6, 1.6), smear=3.0, sigma=(3.0, 8.0)):
    """A BGR image (H, W, 3) uint8 of a randomly turned slab (``SLAB`` px, seen along +z,
    its faces shaded by a random light at ``lit`` times a char albedo) moving up to ``smear`` px
    during the exposure, under a flame (strength ``flame``, base as wide as the body's mean of L
    and W, rising from the body's centre, blurred by a random ``sigma`` px) on a wall of grey
    level ``wall``; the frame goes through 4:2:0 chroma (the video). Returns the image, the wall
    luma and the true centre (the slab's centre at mid-exposure)."""
    h, w, ss = 280, 220, 4
    c_true = np.array([110.0, 180.0]) + rng.uniform(-0.5, 0.5, 2)
    R = _rotation(rng)
    corners = (np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
               * 0.5 * SLAB) @ R.T
    light = rng.normal(size=3)
    light /= np.linalg.norm(light)
    gain = rng.uniform(*lit)
    char = np.array([18.0, 28.0, 40.0])           # BGR
    move = rng.normal(size=2)
    move *= rng.uniform(0, smear) / max(np.linalg.norm(move), 1e-9)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    wall_img = np.repeat((wall * (1.0 + 0.1 * (xx - w / 2) / w))[:, :, None], 3, axis=2)
    img = np.zeros((h, w, 3), np.float32)
    n_sub = 4
    for k in range(n_sub):
        shift = c_true + move * (k / (n_sub - 1) - 0.5)
        alpha = np.zeros((h * ss, w * ss), np.float32)
        col = np.zeros((h * ss, w * ss, 3), np.float32)
        for axis in range(3):
            for sign in (-1.0, 1.0):
                normal = sign * R[:, axis]
                if normal[2] >= 0:                # faces away from the camera (looking +z)
                    continue
                sel = [i for i, p in enumerate(corners) if np.isclose(
                    p @ normal, 0.5 * SLAB[axis])]
                poly = cv2.convexHull(((corners[sel, :2] + shift + 0.5) * ss - 0.5)
                                      .astype(np.float32)).reshape(-1, 2)
                shade = gain * (0.3 + 0.9 * max(float(normal @ light), 0.0))
                cv2.fillConvexPoly(alpha, np.rint(poly * 16).astype(np.int32), 1.0,
                                   cv2.LINE_8, 4)
                cv2.fillConvexPoly(col, np.rint(poly * 16).astype(np.int32),
                                   tuple(float(x) for x in char * shade), cv2.LINE_8, 4)
        a = cv2.resize(np.clip(alpha, 0, 1), (w, h), interpolation=cv2.INTER_AREA)[:, :, None]
        c = cv2.resize(col, (w, h), interpolation=cv2.INTER_AREA)
        img += (wall_img * (1 - a) + c) / n_sub
    if flame > 0:
        height, r0 = 1.4 * SLAB[0] * flame, 0.25 * (SLAB[0] + SLAB[1])
        sway = rng.uniform(-0.2, 0.2)
        inten = np.zeros((h, w), np.float32)
        for f in np.linspace(1, 0, 8):
            r = r0 * (1 - 0.85 * f**1.2)
            x0, y0 = c_true[0] + sway * height * f**1.5, c_true[1] - height * f
            inten[(xx - x0) ** 2 + (yy - y0) ** 2 <= r * r] = flame * (1 - 0.6 * f)
        inten = cv2.GaussianBlur(inten, (0, 0), rng.uniform(*sigma))
        img += inten[:, :, None] * np.array([0.45, 1.25, 2.3], np.float32) * 255
    img = np.clip(img + rng.normal(0, 1.5, img.shape), 0, 255).astype(np.uint8)
    ycc = cv2.cvtColor(img, cv2.COLOR_BGR2YCrCb)
    for ch in (1, 2):                                # 4:2:0: chroma at half resolution
        half = cv2.resize(ycc[:, :, ch], (w // 2, h // 2), interpolation=cv2.INTER_AREA)
        ycc[:, :, ch] = cv2.resize(half, (w, h), interpolation=cv2.INTER_LINEAR)
    img = cv2.cvtColor(ycc, cv2.COLOR_YCrCb2BGR)
    wall_luma = cv2.cvtColor(np.clip(wall_img, 0, 255).astype(np.uint8), cv2.COLOR_BGR2GRAY)
    return img, wall_luma, c_true


def _slab_centre(img, wall_luma):
    pts, luma = _blob(img, wall_luma)
    L, W, D = SLAB
    view = np.sqrt((L * W) ** 2 + (W * D) ** 2 + (L * D) ** 2)
    return flame_free_centre(pts, (0, 0), luma, wall_luma.astype(np.float32), img[:, :, 0], UP,
                             max_half=0.5 * float(np.linalg.norm(SLAB)) + 2,
                             min_body_pixels=0.5 * W * D, max_body_pixels=2.0 * view), pts


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_flaming_slab_on_a_dim_wall_is_found_by_its_outline(seed):
    """A turned slab (two or three faces seen, shaded), smeared by its motion and by 4:2:0
    chroma, under a flame on a mid-grey wall (too dim for the opaque test): the outline gives
    the centre within 0.3 px typically, 1.5 px at worst, where the blob's mean is 8-20 px off
    and its waist 1-7 px."""
    rng = np.random.default_rng(seed)
    errs, waist, bias = [], [], []
    for _ in range(6):
        img, wall, truth = _slab_scene(rng, rng.uniform(55, 95), rng.uniform(0.6, 1.0))
        (c, how), pts = _slab_centre(img, wall)
        assert how == "outline"
        errs.append(np.hypot(*(c - truth)))
        waist.append(np.hypot(*(body_centre(pts, UP, max_half=0.5 * np.linalg.norm(SLAB) + 2)
                                - truth)))
        bias.append(np.hypot(*(pts.mean(axis=0) - truth)))
    assert np.median(bias) > 8.0 and np.median(waist) > 1.5     # the premise
    assert np.median(errs) < 0.3 and np.max(errs) < 1.5


@pytest.mark.parametrize("base", [100, 400])
def test_a_face_lit_to_the_walls_level_falls_back_to_the_waist(base):
    """A face lit as bright as the wall (a slab near the lights) shows no step: the outline
    seen misses it. Such polygons mostly leave out the waist (which lies on the body) and are
    not used, the waist is. Over 36 scenes the result (outline or waist) has a median error
    under 0.6 px against the waist's ~3 px, a 95th percentile no worse than the waist's, and at
    most one outline more than 1.5 px worse than the waist (none beyond 6.5 px)."""
    errs, waist, worse, used = [], [], 0, 0
    for seed in range(6):
        rng = np.random.default_rng(base + seed)
        for _ in range(6):
            img, wall, truth = _slab_scene(rng, rng.uniform(55, 95), rng.uniform(0.6, 1.0),
                                           lit=(1.5, 3.0))
            (c, how), pts = _slab_centre(img, wall)
            w = body_centre(pts, UP, max_half=0.5 * np.linalg.norm(SLAB) + 2)
            e, ew = np.hypot(*(c - truth)), np.hypot(*(w - truth))
            if how == "outline":
                used += 1
                worse += e > ew + 1.5
                assert e < 6.5
            else:
                assert how == "waist" and np.allclose(c, w)
            errs.append(e)
            waist.append(ew)
    assert used >= 20 and worse <= 1
    assert np.median(errs) < 0.6 and np.median(waist) > 2.0
    assert np.percentile(errs, 95) <= np.percentile(waist, 95)


def test_outline_rejects_an_open_or_impossible_outline():
    """Only a nearly closed outline of a body-sized polygon is trusted: raising the required
    cover above 1 or bounding the area below the body's falls back (None)."""
    rng = np.random.default_rng(3)
    img, wall, truth = _slab_scene(rng, 75.0, 0.9)
    pts, _ = _blob(img, wall)
    inside = np.zeros(wall.shape, np.uint8)
    inside[pts[:, 1].astype(int), pts[:, 0].astype(int)] = 1
    step = img[:, :, 0].astype(np.float32) - wall.astype(np.float32)
    start = body_centre(pts, UP, max_half=0.5 * np.linalg.norm(SLAB) + 2)
    c = outline_centre(inside, step, 75.0, start, 100.0, 1e5)
    assert c is not None and np.hypot(*(c - truth)) < 1.0
    assert outline_centre(inside, step, 75.0, start, 100.0, 1e5, min_cover=1.01) is None
    assert outline_centre(inside, step, 75.0, start, 100.0, 200.0) is None
    assert outline_centre(inside, step, 75.0, start + [0.0, 60.0], 100.0, 1e5) is None


def test_symmetric_completion():
    """A centrally symmetric polygon is its own completion (its centre found to 0.2 px); a
    triangle (the hull of an L of two sides of a rectangle) completes with the least area a
    symmetric set holding it can have, twice its own, about a centre that is not unique (the
    rectangle's or the triangle's centroid, say), which is why an outline is trusted only when
    its edges support the completed polygon's boundary."""
    hexagon = np.array([[10.0, 0.0], [30.0, 5.0], [40.0, 20.0], [30.0, 40.0], [10.0, 35.0],
                        [0.0, 20.0]])
    c, poly = symmetric_completion(hexagon)
    assert np.allclose(c, [20.0, 20.0], atol=0.2)
    assert abs(cv2.contourArea(poly.astype(np.float32))
               - cv2.contourArea(hexagon.astype(np.float32))) < 2.0
    tri = np.array([[0.0, 0.0], [40.0, 0.0], [0.0, 20.0]])
    c, poly = symmetric_completion(tri)
    assert abs(cv2.contourArea(poly.astype(np.float32)) - 800.0) < 8.0
    # The centre lies in the medial triangle (the set of least-area centres).
    medial = np.array([[20.0, 0.0], [20.0, 10.0], [0.0, 10.0]], np.float32)
    assert cv2.pointPolygonTest(medial, (float(c[0]), float(c[1])), True) > -0.3
