"""The held-out ``ribbon`` appearance (issue 12, :mod:`fbtrack.synth.flames_ribbon`): it renders
through ``fbtrack synth``, its strip's silhouette is where the truth says, its flame rises
downstream with a bluer base, its glow is redder than the flame and travels along the strip,
its flame goes out in places as the burning rate falls, and its camera does what it says."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from appearance_setup import DIMS, body_state, look_renderer

import fbtrack.synth.flames_ribbon as fr
from fbtrack.errors import InputError
from fbtrack.models import load_rig
from fbtrack.synth.appearance import (
    HELD_OUT_APPEARANCE,
    AppearanceSettings,
    BodyRenderer,
    appearance_for_preset,
    parse_appearance,
    silhouette_points,
)
from fbtrack.synth.body_shapes import strip_surface
from fbtrack.synth.render import truth_columns


def _renderer(setup, cam: str, seed: int = 5, **changes) -> BodyRenderer:
    return look_renderer(setup, "ribbon", cam, seed, **changes)


def _layers(body: BodyRenderer, state: dict, t: float = 0.3, ss: int = 4):
    """Pixel box, coverage, reflected and emitted light (BGR) of the brand, no motion."""
    plan = body.ribbon.plan(state, t, 1.0)
    got = body.ribbon.render_layers(plan, state, np.zeros(3), None, ss,
                                    body.scene.aperture.shape)
    assert got is not None
    return got


def _grid(box):
    x0, y0, x1, y1 = box
    return np.mgrid[y0:y1, x0:x1]


def test_registered_as_the_held_out_appearance():
    assert HELD_OUT_APPEARANCE == "twig"  # ribbon (then quill, lifted, tuft, plate) reported on
    assert parse_appearance("ribbon") == ("ribbon", "strip")
    with pytest.raises(InputError, match="strip"):
        parse_appearance("ribbon/slab")
    with pytest.raises(InputError, match="strip"):
        parse_appearance("plume/strip")
    with pytest.raises(InputError, match="strip"):
        AppearanceSettings(flame_model="twin", body_shape="strip")
    std, hard = appearance_for_preset("standard", "ribbon"), appearance_for_preset("hard", "ribbon")
    assert (std.flame_model, std.body_shape) == ("ribbon", "strip")
    assert std.crf == appearance_for_preset("standard").crf + 3
    assert hard.crf == appearance_for_preset("hard").crf + 3
    assert std.encoder_preset == "superfast" != appearance_for_preset("standard").encoder_preset
    # The reference sphere keeps its painted look.
    assert appearance_for_preset("reference", "ribbon").flame_model == "twin"


def test_synth_cli_renders_the_appearance(tmp_path):
    """``fbtrack synth --appearance ribbon`` (hard preset, tiny scene): three videos with a
    frame per truth row, the truth's columns as always, and its u, v the body's centre
    (truth/flight.npz) projected through the true cameras: the truth does not depend on the
    look."""
    import av

    from fbtrack.cli import main

    out = tmp_path / "ribbon"
    assert main(["synth", str(out), "--preset", "hard", "--seconds", "0.4", "--scale", "0.1",
                 "--seed", "3", "--appearance", "ribbon", "-q"]) == 0
    rig = load_rig(out / "truth" / "rig.toml")
    flight = np.load(out / "truth" / "flight.npz")
    for cam in ("front", "left", "top"):
        truth = pd.read_csv(out / "truth" / f"{cam}.csv")
        assert list(truth.columns) == truth_columns()
        with av.open(str(out / "videos" / f"{cam}.mp4")) as box:
            n = sum(1 for _ in box.decode(video=0))
        assert n == len(truth)
        seen = truth[truth["visible"]]
        assert len(seen) > 5
        pos = np.stack([np.interp(seen["time"], flight["times"], flight["position"][:, i])
                        for i in range(3)], axis=1)
        np.testing.assert_allclose(rig[cam].project(pos), seen[["u", "v"]].to_numpy(),
                                   atol=1e-3)


def test_strip_geometry():
    """A long thin strip (aspect 4-8) filling its box to a few %, its area centroid (the centre
    of mass) at the origin, the same strip for the same proportions, scaled."""
    for dims in (DIMS, np.array([0.1, 0.066, 0.046]), np.array([0.1, 0.04, 0.023])):
        surf = strip_surface(dims)
        ext = np.ptp(surf.shell().reshape(-1, 3), axis=0)
        np.testing.assert_allclose(ext, dims, rtol=0.06)
        width = np.linalg.norm(surf.mid[:, -1] - surf.mid[:, 0], axis=1).max()
        length = np.linalg.norm(np.diff(surf.mid[:, surf.mid.shape[1] // 2], axis=0),
                                axis=1).sum()
        assert 4.0 <= length / width <= 9.0
        assert 0.001 < surf.thickness < 0.005
        # Centroid by Monte Carlo over the bilinear patches (independent of the triangles).
        rng = np.random.default_rng(0)
        m = surf.mid
        i = rng.integers(0, m.shape[0] - 1, 200_000)
        j = rng.integers(0, m.shape[1] - 1, 200_000)
        a, b = rng.uniform(size=(2, 200_000, 1))
        p = ((1 - a) * (1 - b) * m[i, j] + a * (1 - b) * m[i + 1, j] + a * b * m[i + 1, j + 1]
             + (1 - a) * b * m[i, j + 1])
        du = (1 - b) * (m[i + 1, j] - m[i, j]) + b * (m[i + 1, j + 1] - m[i, j + 1])
        dv = (1 - a) * (m[i, j + 1] - m[i, j]) + a * (m[i + 1, j + 1] - m[i + 1, j])
        wgt = np.linalg.norm(np.cross(du, dv), axis=1)
        np.testing.assert_allclose((p * wgt[:, None]).sum(0) / wgt.sum(), 0.0, atol=4e-4)
    np.testing.assert_allclose(strip_surface(0.7 * DIMS).mid, 0.7 * strip_surface(DIMS).mid,
                               atol=1e-12)


def _union_coverage(points: np.ndarray, tris: np.ndarray, box, n: int = 6) -> np.ndarray:
    """Coverage (rows, cols) of the union of projected triangles (T, 3, 2) on the pixel box,
    sampled n x n per pixel by barycentric sign tests (independent of the renderer's fill)."""
    x0, y0, x1, y1 = box
    sub = (np.arange(n) + 0.5) / n - 0.5
    xs = (np.arange(x0, x1)[:, None] + sub[None, :]).ravel()
    ys = (np.arange(y0, y1)[:, None] + sub[None, :]).ravel()
    X, Y = np.meshgrid(xs, ys)
    P = np.stack([X.ravel(), Y.ravel()], axis=1)
    inside = np.zeros(len(P), bool)
    for k in range(0, len(tris), 64):
        t = points[tris[k:k + 64]]                                       # (t, 3, 2)
        a, b, c = t[:, 0, None], t[:, 1, None], t[:, 2, None]

        def cross(o, q):
            return (q[..., 0] - o[..., 0]) * (P[None, :, 1] - o[..., 1]) - \
                (q[..., 1] - o[..., 1]) * (P[None, :, 0] - o[..., 0])

        d1, d2, d3 = cross(a, b), cross(b, c), cross(c, a)
        neg = (d1 < 0) | (d2 < 0) | (d3 < 0)
        pos = (d1 > 0) | (d2 > 0) | (d3 > 0)
        inside |= np.any(~(neg & pos), axis=0)
    return inside.reshape(len(ys), len(xs)).reshape(y1 - y0, n, x1 - x0, n).mean(axis=(1, 3))


@pytest.mark.parametrize("cam", ["front", "left"])
def test_strip_silhouette_against_the_truth(setup, cam):
    """Flame off (burnout): the drawn strip's coverage equals an independent rasterisation of
    its shell (centroid within 0.2 px), lies in the truth's silhouette box touching its four
    sides, and its centroid is within max(1.5 px, 0.15 sizes) of the truth's projected centre
    (a curved strip's silhouette centroid is not its 3-D centroid's projection)."""
    from fbtrack.synth.flames_ribbon import _shell_topology

    body = _renderer(setup, cam)
    camera = body.camera
    for seed in range(2):
        st = body_state(seed, 0.0, 0.0, "burnout")
        box, cov, _, _ = _layers(body, st)
        # The pixels the strip touches, and one more all round.
        r, c = np.nonzero(cov > 0)
        sub = (slice(max(r.min() - 1, 0), r.max() + 2), slice(max(c.min() - 1, 0), c.max() + 2))
        cov = cov[sub]
        box = (box[0] + sub[1].start, box[1] + sub[0].start, box[0] + sub[1].start
               + cov.shape[1], box[1] + sub[0].start + cov.shape[0])
        Y, X = _grid(box)
        cu, cv = (cov * X).sum() / cov.sum(), (cov * Y).sum() / cov.sum()
        # Independent: the union of the shell's triangles, projected.
        surf = strip_surface(st["dims"])
        shell = surf.shell().reshape(-1, 3) @ st["R"].T + st["position"]
        topo = _shell_topology(len(surf.s), len(surf.w))
        tris = np.concatenate([topo.corners[:, [0, 1, 2]], topo.corners[:, [0, 2, 3]]])
        want = _union_coverage(camera.project(shell), tris, box)
        wu, wv = (want * X).sum() / want.sum(), (want * Y).sum() / want.sum()
        assert np.hypot(cu - wu, cv - wv) < 0.2
        assert cov.sum() == pytest.approx(want.sum(), rel=0.12)
        sil = camera.project(silhouette_points(st["position"], st["R"], st["dims"], "strip",
                                               camera.centre))
        rows, cols = np.nonzero(cov > 0.02)
        cols, rows = cols + box[0], rows + box[1]
        assert cols.min() >= sil[:, 0].min() - 1 and cols.max() <= sil[:, 0].max() + 1
        assert rows.min() >= sil[:, 1].min() - 1 and rows.max() <= sil[:, 1].max() + 1
        assert cols.min() <= sil[:, 0].min() + 1.5 and cols.max() >= sil[:, 0].max() - 1.5
        assert rows.min() <= sil[:, 1].min() + 1.5 and rows.max() >= sil[:, 1].max() - 1.5
        uv = camera.project(st["position"][None])[0]
        size = max(np.ptp(sil[:, 0]), np.ptp(sil[:, 1]))
        assert np.hypot(cu - uv[0], cv - uv[1]) < max(1.5, 0.15 * size)


@pytest.mark.parametrize("cam", ["front", "left"])
def test_flame_rises_downstream_with_a_bluer_base(setup, cam):
    """A flaming strip (glow 0: only the flame emits): the flame's light is centred above the
    body's centre (downstream, +z), most of it above; its lowest rows are bluer (B/R) than its
    highest; its samples' colour too (the blue base, then soot cooling up the flame)."""
    body = _renderer(setup, cam)
    k = body.camera.pixels_per_metre(np.array([0.0, 0.0, 1.0]))
    for seed in range(3):
        st = body_state(seed, 0.9, 0.0, "flaming")
        box, cov, _, emit = _layers(body, st)
        Y, _ = _grid(box)
        lum = emit.sum(axis=2)
        uv = body.camera.project(st["position"][None])[0]
        v_flame = (lum * Y).sum() / lum.sum()
        assert uv[1] - v_flame > 0.02 * k
        assert lum[Y < uv[1]].sum() > 0.7 * lum.sum()
        row_sum = lum.sum(axis=1)
        lit = np.nonzero(row_sum > 0.01 * row_sum.max())[0]
        n = max(2, len(lit) // 5)
        b_r = emit[..., 0].sum(axis=1) / np.maximum(emit[..., 2].sum(axis=1), 1e-9)
        low, high = lit[-n:], lit[:n]
        assert np.median(b_r[low]) > 1.3 * np.median(b_r[high])
    plan = body.ribbon.plan(body_state(1, 0.9, 0.0, "flaming"), 0.3, 1.0)
    rgb = plan.flame_rgb
    ratio = rgb[:, 2] / rgb[:, 0]
    base = ratio.reshape(-1, body.ribbon.N_FLAME)[:, 0]
    tip = ratio.reshape(-1, body.ribbon.N_FLAME)[:, -3]
    assert np.all(base > 5 * tip)
    assert np.all(fr.chemiluminescence_rgb()[2] > fr.chemiluminescence_rgb()[[0, 1]])


def test_glow_is_redder_than_flame_and_travels(setup):
    """Glowing char's emitted light has a lower G/R than a flame's; the glow's centroid moves
    from the ignited end of the strip towards the other as the char is consumed."""
    body = _renderer(setup, "front")
    flame = _layers(body, body_state(2, 0.9, 0.0, "flaming"))[3]
    g_r_flame = flame[..., 1].sum() / flame[..., 2].sum()
    cam = body.camera
    st = body_state(2, 0.0, 0.75, "glowing")
    surf = strip_surface(st["dims"])
    ends = cam.project(surf.mid[[0, -1], surf.mid.shape[1] // 2] @ st["R"].T + st["position"])
    along = []
    for g in (0.78, 0.6, 0.45, 0.33):
        box, _, _, emit = _layers(body, dict(st, glow=g))
        assert emit[..., 1].sum() / emit[..., 2].sum() < 0.5 * g_r_flame
        Y, X = _grid(box)
        r = emit[..., 2]
        c = np.array([(r * X).sum(), (r * Y).sum()]) / r.sum()
        d = ends[1] - ends[0]
        along.append(float((c - ends[0]) @ d / (d @ d)))
    assert np.all(np.diff(along) > 0.03), along
    assert along[0] < 0.35 and along[-1] > 0.6
    # The hottest glowing char reads R 60-250 (physics.md 5.3: glowing V 60-200), unclipped.
    emit = body.ribbon.plan(dict(st, glow=0.7), 0.3, 1.0).emit
    assert 60 < emit[:, 0].max() < 250


def test_flame_goes_out_in_places_as_the_burning_rate_falls(setup):
    """Partial extinction: over 3 s the share of the strip's edge anchors with a flame varies
    in time and is smaller at a low burning rate; a re-flaming strip after it has glowed burns
    at its smouldering front."""
    body = _renderer(setup, "front")
    ribbon = body.ribbon
    n = ribbon.N_FLAME
    times = np.arange(0.0, 3.0, 0.05)

    def share(fl):
        st = body_state(3, fl, 0.0, "flaming")
        return np.array([len(ribbon.plan(st, t, 1.0).flame_pts) / n for t in times])

    high, low = share(0.9), share(0.25)
    assert low.mean() < 0.8 * high.mean()
    assert low.std() > 0.5 and low.min() < 0.7 * low.max()
    assert fr.front_positions(0.5, "flaming") == (pytest.approx(-0.4 + 1.4 * 0.5), -1.2)
    pyro, smoulder = fr.front_positions(0.5, "flaming", reflaming=True)
    assert pyro == 1.0 and -1.0 < smoulder < 1.0


def test_camera_tone_vignetting_and_fixed_pattern(setup):
    """The ribbon camera: an increasing tone curve with lifted shadows; on a flat grey frame
    the corners are darker than the centre (vignetting), the same pixels differ by the fixed
    pattern on every frame, hot pixels stand out; other looks have no such processing."""
    y = fr.tone_curve(np.arange(256.0))
    assert np.all(np.diff(y) > 0) and y[255] == pytest.approx(255.0)
    assert y[50] > 60.0 and y[0] == pytest.approx(5.0)
    body = _renderer(setup, "front")
    w, h = body.camera.image_size
    a = body.sensor.apply(np.full((h, w, 3), 120, np.uint8)).astype(float)
    b = body.sensor.apply(np.full((h, w, 3), 120, np.uint8)).astype(float)
    assert np.array_equal(a, b)
    centre = a[h // 2 - 10:h // 2 + 10, w // 2 - 10:w // 2 + 10].mean()
    corner = a[:20, :20].mean()
    assert corner < centre - 4
    r, c, k = body.sensor.hot_pixels[0]
    assert a[r, c, k] > a[r - 2:r + 3, c + 3:c + 6, k].mean() + 25
    assert np.abs(np.diff(a[h // 2, w // 2 - 40:w // 2 + 40, 1])).max() >= 1
    twin = BodyRenderer(body.camera, body.tunnel, body.scene, appearance_for_preset("standard"),
                        "slab", 5)
    frame = np.full((h, w, 3), 120, np.uint8)
    twin.finish(frame)
    assert twin.sensor is None and np.all(frame == 120)


def test_embers_are_glowing_fibres_where_they_fly(setup):
    """A shed fibre adds warm light where it is, and nowhere far from it."""
    from fbtrack.synth.physics import Ember

    body = _renderer(setup, "left")
    et = np.linspace(0.0, 1.0, 241)
    pos = np.array([0.0, 0.0, 1.1]) + np.outer(et, [0.0, 0.0, 2.0])
    ember = Ember(times=et, positions=pos, brightness=np.full(len(et), 0.9), size=0.004)
    frame = np.zeros((body.camera.image_size[1], body.camera.image_size[0], 3), np.uint8)
    body.draw_embers(frame, [ember], 0.3 + np.linspace(-0.006, 0.006, 6))
    rows, cols = np.nonzero(frame.max(axis=2) > 0)
    assert len(rows) > 0
    uv = body.camera.project(np.array([[0.0, 0.0, 1.1 + 0.6]]))[0]
    assert np.hypot(cols - uv[0], rows - uv[1]).max() < 8
    added = frame.reshape(-1, 3).sum(axis=0).astype(float)
    assert added[2] > added[1] > added[0]              # BGR: red > green > blue


def test_seeded_determinism(setup):
    """One seed draws the same frame twice; another seed draws another flame."""
    def draw(seed):
        body = _renderer(setup, "left", seed=seed)
        st = body_state(5, 0.7, 0.5, "flaming")
        frame = body.scene.background(1.0).copy()
        times = 0.3 + np.linspace(-0.006, 0.006, body.s.blur_samples)
        body.draw(frame, [st] * len(times), times, 1.0, ghosts=False)
        return frame.astype(int)

    a, b, c = draw(8), draw(8), draw(9)
    assert np.array_equal(a, b)
    assert np.abs(a - c).max() > 20


def test_a_strip_at_the_image_edge_draws(setup):
    """A burning strip partly or wholly off the image (with its reflections) draws without
    error and changes no pixel outside the frame's aperture."""
    body = _renderer(setup, "front")
    cam = body.camera
    w, h = cam.image_size
    for uv in ([-3, h / 2], [w + 2, h / 2], [w / 2, -2], [w / 2, h + 3], [0.3, 0.2],
               [w - 0.6, h - 0.5]):
        ray = cam.ray(np.array([uv], float))[0]
        st = dict(body_state(1, 0.8, 0.3, "flaming"), position=cam.centre + ray * (2.2 / ray[1]))
        bg = body.scene.background(1.0)
        frame = bg.copy()
        times = 0.3 + np.linspace(-0.006, 0.006, body.s.blur_samples)
        body.draw(frame, [st] * len(times), times, 1.0)
        dark = ~body.scene.aperture & (body.scene.window_face < 0)
        assert np.array_equal(frame[dark], bg[dark])
