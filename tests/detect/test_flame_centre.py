"""The body's centre under its flame at full-resolution scale (a sample ~50 px long): the flame is
translucent light added to the scene, the body opaque char (:func:`flame_free_centre`)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from fbtrack.detect.filters import body_centre, flame_free_centre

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
def test_flaming_body_on_a_dark_wall_uses_the_waist(seed):
    """On a dark wall the flame's core is brighter than the wall even over the body, so the
    opaque test cannot see the whole body: the waist is used, and removes most of the bias."""
    rng = np.random.default_rng(seed)
    for _ in range(4):
        img, wall, truth = _scene(rng, rng.uniform(40, 80), rng.uniform(0.7, 1.0))
        c, how = _centre(img, wall)
        assert how == "waist"
        pts, _ = _blob(img, wall)
        assert np.hypot(*(c - truth)) < 0.5 * np.hypot(*(pts.mean(axis=0) - truth))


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
