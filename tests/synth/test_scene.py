"""The static camera views of the twin: rays, aperture mask, surfaces, lights and hatch."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fbtrack.geometry.tunnel import FACES
from fbtrack.models import load_rig, load_tunnel
from fbtrack.synth.scene import (
    SURFACES,
    _RayGrid,
    aperture_mask,
    build_scene,
    led_irradiance,
)

SCALE = 0.25


@pytest.fixture(scope="module")
def tunnel():
    return load_tunnel()


@pytest.fixture(scope="module")
def rig():
    return load_rig().scaled(SCALE)


@pytest.fixture(scope="module")
def scenes(tunnel, rig):
    return {name: build_scene(tunnel, rig[name], seed=3) for name in rig.names}


@pytest.mark.parametrize("name", ["front", "left", "top"])
def test_ray_grid_reprojects_onto_its_pixels(name):
    """The interpolated per-pixel rays land back on their pixels through Camera.project."""
    cam = load_rig()[name]                      # full resolution: the strongest distortion
    grid = _RayGrid(cam)
    rng = np.random.default_rng(7)
    w, h = cam.image_size
    uv = np.c_[rng.uniform(-0.5, w - 0.5, 4000), rng.uniform(-0.5, h - 0.5, 4000)]
    xn = grid.normalised(uv[:, 0], uv[:, 1])
    d = np.c_[xn, np.ones(len(xn))] @ cam.R_cam_tunnel
    back = cam.project(cam.centre + 2.0 * d / np.linalg.norm(d, axis=1, keepdims=True))
    assert np.abs(back - uv).max() < 0.01
    exact = cam.ray(uv)
    cosang = np.sum(exact * d / np.linalg.norm(d, axis=1, keepdims=True), axis=1)
    assert np.degrees(np.arccos(np.clip(cosang, -1, 1))).max() < 1e-4


def _interior_points(tunnel, n, seed):
    rng = np.random.default_rng(seed)
    z = rng.uniform(0.05, tunnel.length - 0.05, n)
    h = tunnel.half_width(z) - 0.01
    return np.c_[rng.uniform(-1, 1, n) * h, rng.uniform(-1, 1, n) * h, z]


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("name", ["front", "left", "top"])
def test_aperture_mask_is_visible_from_per_pixel(tunnel, rig, name, seed):
    """Inside points are seen exactly where the mask says (away from the mask's edges)."""
    cam = rig[name]
    mask = aperture_mask(tunnel, cam)
    p = _interior_points(tunnel, 6000, seed)
    uv = cam.project(p)
    inside = cam.in_image(uv, margin=1.0)
    p, uv = p[inside], uv[inside]
    col, row = np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int)
    # Only pixels whose 3 x 3 neighbourhood agrees: a point and its pixel centre differ < 0.5 px.
    pad = np.pad(mask, 1, mode="edge")
    nb = np.stack([pad[row + 1 + dr, col + 1 + dc] for dr in (-1, 0, 1) for dc in (-1, 0, 1)])
    clear = nb.all(axis=0) | (~nb).all(axis=0)
    seen = tunnel.visible_from(p, cam.centre)
    assert clear.mean() > 0.8
    np.testing.assert_array_equal(mask[row, col][clear], seen[clear])
    assert seen[clear].sum() > 100
    if name != "top":
        assert (~seen[clear]).sum() > 100      # window mounts and the beam hide a lot
        # Some points are hidden by the beam alone (they exit through a window).
        no_beam = replace(tunnel, occluders=())
        by_beam = no_beam.visible_from(p, cam.centre) & ~seen
        assert by_beam.sum() > 10
        assert not mask[row[by_beam & clear], col[by_beam & clear]].any()


def test_surfaces_where_they_belong(scenes, tunnel):
    front, top = scenes["front"], scenes["top"]
    h = front.surface.shape[0]
    beam = front.surface == SURFACES["beam"]
    # Across the window the beam hides the top of the side view (the paper's ~100 mm), and
    # nothing below it.
    cols = front.aperture.any(axis=0)
    rows = np.nonzero(beam[:, cols].any(axis=1))[0]
    assert len(rows) and rows.min() == 0 and rows.max() < 0.15 * h
    win_rows = np.nonzero(front.aperture.any(axis=1))[0]
    assert win_rows.min() == rows.max() + 1 or win_rows.min() > rows.max()
    for label in ("lab", "tunnel", "mount", "wall", "screen", "hatch"):
        assert (front.surface == SURFACES[label]).any(), label
    # What the aperture shows is the inside of the section, never the lab or the outer faces.
    inside = {SURFACES[k] for k in ("wall", "screen", "led", "window", "hatch", "exit")}
    assert np.isin(front.surface[front.aperture], list(inside)).all()
    assert not np.isin(front.surface[~front.aperture], list(inside)).any()
    # The top camera sees the side windows from inside, at grazing incidence: strong reflections.
    for face in ("front", "left"):
        win = top.window_face == FACES.index(face)
        assert win.sum() > 1000
        r = top.reflectance[win]
        assert 0.04 < r.min() and r.max() < 1.0 and np.median(r) > 0.1
    assert (top.window_face == -1).sum() > 0
    assert top.aperture.mean() > 0.5
    assert (top.reflectance[top.window_face == -1] == 0).all()


def test_lights_off_is_dark_and_lit_interior_is_bright(scenes):
    for name, sc in scenes.items():
        off, on = sc.background(0.0), sc.background(1.0)
        assert off.mean() < 20, name
        inner = sc.aperture
        assert on[inner].mean() > 2 * off[inner].mean() + 10, name
        assert on.mean() > off.mean() + 5, name
        # The LED strips (where seen) are saturated when on.
        led = sc.surface == SURFACES["led"]
        if led.any():
            assert np.median(on[led]) > 240


def test_hatch_changes_only_the_hatch(scenes):
    sc = scenes["front"]
    closed, open_ = sc.background(1.0, False), sc.background(1.0, True)
    diff = np.abs(closed.astype(int) - open_.astype(int)).max(axis=2)
    r0, r1, c0, c1 = sc.hatch_box
    assert r1 > r0 and c1 > c0
    outside = np.ones_like(diff, bool)
    outside[r0:r1, c0:c1] = False
    assert diff[outside].max() == 0
    assert diff[r0:r1, c0:c1][sc.hatch_mask].mean() > 30
    assert sc.aperture[r0:r1, c0:c1][sc.hatch_mask].all()


def test_led_irradiance(tunnel):
    seg = tunnel.leds[0]
    z_mid = 0.5 * sum(seg["z_range"])
    axis = led_irradiance(tunnel, np.array([[0.0, 0.0, z_mid]]))[0]
    assert axis == pytest.approx(1.0)
    h = float(tunnel.half_width(z_mid))
    sx, sy = seg["corner"]
    near = led_irradiance(tunnel, np.array([[sx * 0.8 * h, sy * 0.8 * h, z_mid]]))[0]
    high = led_irradiance(tunnel, np.array([[0.0, 0.0, 3.8]]))[0]
    assert near > 1.5 and high < 0.5
    # The two strips sit in opposite corners: the section is symmetric under (x, y) -> (-x, -y).
    p = _interior_points(tunnel, 50, 4)
    np.testing.assert_allclose(led_irradiance(tunnel, p),
                               led_irradiance(tunnel, p * [-1, -1, 1]), rtol=1e-9)


def test_scene_is_deterministic_and_seed_changes_only_the_lab(tunnel, rig):
    cam = rig["left"]
    a, b = build_scene(tunnel, cam, seed=5), build_scene(tunnel, cam, seed=5)
    c = build_scene(tunnel, cam, seed=6)
    np.testing.assert_array_equal(a.led, b.led)
    np.testing.assert_array_equal(a.ambient, b.ambient)
    np.testing.assert_array_equal(a.aperture, c.aperture)
    lab = a.surface == SURFACES["lab"]
    assert np.abs(a.ambient[lab].astype(int) - c.ambient[lab].astype(int)).mean() > 0.5
