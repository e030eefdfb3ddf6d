"""The held-out ``quill`` appearance (:mod:`fbtrack.synth.flames_quill`): it renders through
``fbtrack synth`` with its own codec setting and a truth that does not depend on the look, its
quill is a hollow rolled tube whose silhouette is where the truth says, its flame sits
downstream of the body and puffs, its cracks and windward faces glow hotter, its lens spreads
glare in all directions (upstream too) and its camera mosaics, shifts colours at the edges and
white-balances as it says."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from appearance_setup import DIMS, body_state, look_renderer

import fbtrack.synth.flames_quill as fq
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
from fbtrack.synth.body_shapes import quill_surface
from fbtrack.synth.render import truth_columns


def _renderer(setup, cam: str, seed: int = 5, **changes) -> BodyRenderer:
    return look_renderer(setup, "quill", cam, seed, **changes)


def _layers(body: BodyRenderer, state: dict, t: float = 0.3):
    plan = body.quill.plan(state, t, 1.0)
    got = body.quill.render_layers(plan, state, np.zeros(3), None, 4, body.scene.aperture.shape)
    assert got is not None
    return got


def _grid(box):
    x0, y0, x1, y1 = box
    return np.mgrid[y0:y1, x0:x1]


def test_registered_as_the_held_out_appearance():
    assert HELD_OUT_APPEARANCE == "twig"  # quill was reported on once: now tuning
    assert parse_appearance("quill") == ("quill", "quill")
    with pytest.raises(InputError, match="quill"):
        parse_appearance("quill/slab")
    with pytest.raises(InputError, match="quill"):
        parse_appearance("ribbon/quill")
    with pytest.raises(InputError, match="quill"):
        AppearanceSettings(flame_model="twin", body_shape="quill")
    for preset in ("easy", "standard", "hard"):
        app = appearance_for_preset(preset, "quill")
        assert (app.flame_model, app.body_shape) == ("quill", "quill")
        assert app.crf == appearance_for_preset(preset).crf + 2
        assert app.encoder_preset == "ultrafast"
    # The reference sphere keeps its painted look; other looks have no quill machinery.
    assert appearance_for_preset("reference", "quill").flame_model == "twin"


def test_synth_cli_renders_the_appearance(tmp_path):
    """``fbtrack synth --appearance quill`` (hard preset, tiny scene): three videos with a
    frame per truth row, encoded as the look says (x264 ultrafast: no CABAC, no deblocking, at
    its CRF), the truth's columns as always, and its u, v the body's centre (truth/flight.npz)
    projected through the true cameras."""
    import av

    from fbtrack.cli import main

    out = tmp_path / "quill"
    assert main(["synth", str(out), "--preset", "hard", "--seconds", "0.4", "--scale", "0.1",
                 "--seed", "3", "--appearance", "quill", "-q"]) == 0
    rig = load_rig(out / "truth" / "rig.toml")
    flight = np.load(out / "truth" / "flight.npz")
    crf = appearance_for_preset("hard", "quill").crf
    for cam in ("front", "left", "top"):
        truth = pd.read_csv(out / "truth" / f"{cam}.csv")
        assert list(truth.columns) == truth_columns()
        video = out / "videos" / f"{cam}.mp4"
        with av.open(str(video)) as box:
            n = sum(1 for _ in box.decode(video=0))
        assert n == len(truth)
        # x264 writes its settings into the stream (an SEI message).
        sei = video.read_bytes()
        assert b"cabac=0" in sei and b"deblock=0" in sei and f"crf={crf}.0".encode() in sei
        seen = truth[truth["visible"]]
        assert len(seen) > 5
        pos = np.stack([np.interp(seen["time"], flight["times"], flight["position"][:, i])
                        for i in range(3)], axis=1)
        np.testing.assert_allclose(rig[cam].project(pos), seen[["u", "v"]].to_numpy(),
                                   atol=1e-3)


def test_quill_geometry():
    """A hollow tube rolled 250-340 degrees filling its box to 3 %, walls 2-5 mm thick, its area
    centroid at the origin, the same quill for the same proportions, scaled."""
    for dims in (DIMS, np.array([0.1, 0.066, 0.046]), np.array([0.1, 0.04, 0.023])):
        surf = quill_surface(dims)
        ext = np.ptp(surf.shell().reshape(-1, 3), axis=0)
        np.testing.assert_allclose(ext, dims, rtol=0.03)
        assert 0.002 < surf.thickness < 0.005
        # Round the roll: the mid-row's angle about the tube's axis spans 250-340 degrees.
        row = surf.mid[len(surf.s) // 2]
        c = 0.5 * (row.max(axis=0) + row.min(axis=0))
        ang = np.unwrap(np.arctan2((row[:, 2] - c[2]) / dims[2], (row[:, 1] - c[1]) / dims[1]))
        assert np.radians(240) < abs(ang[-1] - ang[0]) < np.radians(350)
        # Hollow: no wall near the axis (inside half the box's cross-section).
        r = np.hypot((surf.mid[..., 1] - c[1]) / dims[1], (surf.mid[..., 2] - c[2]) / dims[2])
        assert r.min() > 0.25
        # Centroid by Monte Carlo over the bilinear patches.
        rng = np.random.default_rng(0)
        m = surf.mid
        i = rng.integers(0, m.shape[0] - 1, 100_000)
        j = rng.integers(0, m.shape[1] - 1, 100_000)
        a, b = rng.uniform(size=(2, 100_000, 1))
        p = ((1 - a) * (1 - b) * m[i, j] + a * (1 - b) * m[i + 1, j] + a * b * m[i + 1, j + 1]
             + (1 - a) * b * m[i, j + 1])
        du = (1 - b) * (m[i + 1, j] - m[i, j]) + b * (m[i + 1, j + 1] - m[i, j + 1])
        dv = (1 - a) * (m[i, j + 1] - m[i, j]) + a * (m[i + 1, j + 1] - m[i + 1, j])
        wgt = np.linalg.norm(np.cross(du, dv), axis=1)
        np.testing.assert_allclose((p * wgt[:, None]).sum(0) / wgt.sum(), 0.0, atol=5e-4)
    np.testing.assert_allclose(quill_surface(0.7 * DIMS).mid, 0.7 * quill_surface(DIMS).mid,
                               atol=1e-12)


@pytest.mark.parametrize("cam", ["front", "left"])
def test_silhouette_against_the_truth(setup, cam):
    """Flame off (burnout): the drawn quill lies in the truth's silhouette box, touching its
    four sides, covers 25-95 % of it (a curled tube, not a box), and its coverage centroid is
    within max(1.5 px, 0.15 sizes) of the truth's projected centre."""
    body = _renderer(setup, cam)
    camera = body.camera
    for seed in range(3):
        st = body_state(seed, 0.0, 0.0, "burnout")
        box, cov, _, _ = _layers(body, st)
        Y, X = _grid(box)
        sil = camera.project(silhouette_points(st["position"], st["R"], st["dims"], "quill",
                                               camera.centre))
        rows, cols = np.nonzero(cov > 0.02)
        cols, rows = cols + box[0], rows + box[1]
        assert cols.min() >= sil[:, 0].min() - 1 and cols.max() <= sil[:, 0].max() + 1
        assert rows.min() >= sil[:, 1].min() - 1 and rows.max() <= sil[:, 1].max() + 1
        assert cols.min() <= sil[:, 0].min() + 1.5 and cols.max() >= sil[:, 0].max() - 1.5
        assert rows.min() <= sil[:, 1].min() + 1.5 and rows.max() >= sil[:, 1].max() - 1.5
        area = np.ptp(sil[:, 0]) * np.ptp(sil[:, 1])
        assert 0.25 * area < cov.sum() < 0.95 * area
        cu, cv = (cov * X).sum() / cov.sum(), (cov * Y).sum() / cov.sum()
        uv = camera.project(st["position"][None])[0]
        size = max(np.ptp(sil[:, 0]), np.ptp(sil[:, 1]))
        assert np.hypot(cu - uv[0], cv - uv[1]) < max(1.5, 0.15 * size)


@pytest.mark.parametrize("cam", ["front", "left"])
def test_flame_sits_downstream(setup, cam):
    """A flaming quill (glow 0: only the flame emits): the flame's light is centred above the
    body's centre (downstream, +z) by more than 2 cm, most of it above."""
    body = _renderer(setup, cam)
    k = body.camera.pixels_per_metre(np.array([0.0, 0.0, 1.0]))
    for seed in range(3):
        st = body_state(seed, 0.9, 0.0, "flaming")
        for t in (0.3, 0.33, 0.37):
            box, _, _, emit = _layers(body, st, t)
            Y, _ = _grid(box)
            lum = emit.sum(axis=2)
            uv = body.camera.project(st["position"][None])[0]
            assert uv[1] - (lum * Y).sum() / lum.sum() > 0.02 * k
            assert lum[Y < uv[1]].sum() > 0.8 * lum.sum()


def test_flame_puffs_at_its_frequency_and_lifts(setup):
    """The flame's luminous height over 2 s (200 Hz sampling) has its spectral peak at the
    brand's puffing frequency (5-15 Hz); at a low burning rate the flame base lifts off the
    body at times (a gap), more than at a high one; flashes come and go."""
    body = _renderer(setup, "front")
    q = body.quill
    st = body_state(4, 0.9, 0.3, "flaming")
    times = np.arange(0.0, 2.0, 0.005)
    top = []
    saved = fq._FLASH_P
    try:
        fq._FLASH_P = {}                  # without the flashes (broadband bursts)
        for t in times:
            plan = q.plan(st, t, 1.0)
            lum = plan.flame_rgb.sum(axis=1)
            top.append(np.average(plan.flame_pts[:, 2], weights=lum))
    finally:
        fq._FLASH_P = saved
    # High-passed (0.25 s running mean removed): the slow changes of length go.
    top = np.asarray(top)
    top = top - np.convolve(top, np.ones(50) / 50, mode="same")
    top = top[50:-50]
    spec = np.abs(np.fft.rfft(top * np.hanning(len(top))))
    freq = np.fft.rfftfreq(len(top), 0.005)
    peak = freq[1:][np.argmax(spec[1:])]
    assert 5.0 <= q.rnd.puff_freq <= 15.0
    assert abs(peak - q.rnd.puff_freq) < 1.0
    # Lift-off: the lowest flame sample relative to the body's top, over 20 s.
    def gaps(fl):
        out = []
        for t in np.arange(0.0, 20.0, 0.1):
            s2 = dict(st, flame=fl)
            plan = q.plan(s2, t, 1.0)
            z_top = plan.quads.reshape(-1, 3)[:, 2].max()
            out.append(plan.flame_pts[:, 2].min() - z_top)
        return np.asarray(out)
    assert gaps(0.25).max() > 0.005 and gaps(0.25).max() > gaps(1.0).max() + 0.004
    levels = [fq.flash_level(q.rnd, t, "flaming") for t in np.arange(0.0, 20.0, 0.01)]
    assert max(levels) > 0.4 and np.mean(np.asarray(levels) < 0.05) > 0.5
    assert fq.flash_level(q.rnd, 1.0, "burnout") == 0.0


def test_cracks_and_windward_faces_glow_hotter(setup):
    """Glowing char: quads with more crack emit more than quads without; faces looking
    upstream (-z, windward) emit more than faces looking downstream; glow is redder (G/R) than
    the flame and its hottest quads read 60-250 in R (physics.md 5.3), unclipped."""
    body = _renderer(setup, "front")
    st = body_state(2, 0.0, 0.7, "glowing")
    plan = body.quill.plan(st, 0.4, 1.0)
    L = st["dims"][0]
    crack = fq._crack_unit((round(st["dims"][1] / L, 6), round(st["dims"][2] / L, 6)),
                           body.quill.rnd.crack_seed)
    r = plan.emit[:, 0]
    outer = body.quill._topology.kind == 0
    assert r[outer & (crack > 0.2)].mean() > 3.0 * r[outer & (crack < 0.02)].mean()
    nz = plan.normals[:, 2]
    plain = outer & (crack < 0.02)
    assert r[plain & (nz < -0.6)].mean() > 1.3 * r[plain & (nz > 0.6)].mean()
    assert 60 < r.max() < 250
    flame = _layers(body, body_state(2, 0.9, 0.0, "flaming"))[3]
    g_r_flame = flame[..., 1].sum() / flame[..., 2].sum()
    assert plan.emit[:, 1].sum() / plan.emit[:, 0].sum() < 0.75 * g_r_flame


def test_glare_spreads_in_all_directions():
    """The glare of a point source: 5.7 % of its light, the same to its left, right, above and
    below; the sensor's blooming spills only light above full well."""
    f_px = 700.0
    img = np.zeros((201, 201, 3), np.float32)
    img[100, 100] = 1000.0
    halo = fq.glare(img, f_px)
    total = sum(share for _, share in fq.GLARE_PSF)
    assert halo[..., 0].sum() == pytest.approx(1000.0 * total, rel=0.03)
    ring = [halo[100, 100 + 8, 0], halo[100, 100 - 8, 0], halo[100 + 8, 100, 0],
            halo[100 - 8, 100, 0]]
    assert min(ring) > 0.9 * max(ring) > 0
    assert fq.glare_reach(f_px) >= 3 * 0.02 * f_px


def test_glare_and_blooming_around_the_brand(setup):
    """A flaming quill drawn onto the background: below the body (upstream, where neither body
    nor flame is) the picture is brighter than without the lens's glare; the direct image
    saturates (a clipped flame core)."""
    body = _renderer(setup, "front")
    st = body_state(1, 1.0, 0.2, "flaming")
    times = 0.3 + np.linspace(-0.006, 0.006, body.s.blur_samples)

    def draw():
        frame = body.scene.background(1.0).copy()
        body.draw(frame, [st] * len(times), times, 1.0, ghosts=False)
        return frame.astype(float)

    with_glare = draw()
    saved = fq.GLARE_PSF, fq.BLOOM_SHARE
    try:
        fq.GLARE_PSF, fq.BLOOM_SHARE = ((0.001, 0.0),), 0.0
        without = draw()
    finally:
        fq.GLARE_PSF, fq.BLOOM_SHARE = saved
    assert with_glare.max() == 255
    sil = body.camera.project(silhouette_points(st["position"], st["R"], st["dims"], "quill",
                                                body.camera.centre))
    u0, u1 = int(sil[:, 0].min()), int(sil[:, 0].max())
    v1 = int(np.ceil(sil[:, 1].max()))
    below = (slice(v1 + 2, v1 + 6), slice(u0, u1 + 1))
    diff = (with_glare[below] - without[below]).sum(axis=2)
    assert diff.min() >= 0 and diff.max() >= 2 and diff.mean() > 0.5


def test_camera_mosaic_aberration_white_balance_gamma(setup):
    """The quill camera: the raw mosaic is RGGB; a flat grey stays flat (the demosaic
    reconstructs it), bluer than it came (a 4800 K preset under 5600 K LEDs: B gain > R gain,
    all gains >= 1) and lifted by its gamma; a white dot near a corner comes out with its red
    displaced outwards from its blue (lateral chromatic aberration); no other look has it."""
    body = _renderer(setup, "front")
    sensor = body.sensor
    w, h = body.camera.image_size
    frame = np.zeros((h, w, 3), np.uint8)
    frame[..., 0], frame[..., 1], frame[..., 2] = 10, 20, 30
    raw = sensor.mosaic(frame)
    assert raw[0, 0] == 30 and raw[0, 1] == 20 and raw[1, 0] == 20 and raw[1, 1] == 10
    g = fq.white_balance_gains()
    assert g.min() == pytest.approx(1.0) and g[2] > g[0]
    grey = sensor.apply(np.full((h, w, 3), 100, np.uint8)).astype(float)
    mid = grey[h // 2 - 5:h // 2 + 5, w // 2 - 5:w // 2 + 5]
    assert np.ptp(mid[..., 1]) == 0
    assert mid[..., 1].mean() == pytest.approx(fq.quill_gamma(100.0), abs=1.0)
    assert mid[..., 0].mean() > mid[..., 2].mean() + 2
    dot = np.zeros((h, w, 3), np.uint8)
    u, v = 8, 8                                      # near the top-left corner
    dot[v - 1:v + 2, u - 1:u + 2] = 255
    out = sensor.apply(dot).astype(float) - fq.quill_gamma(0.0)
    Y, X = np.mgrid[0:h, 0:w]
    sel = (slice(0, 20), slice(0, 20))

    def centroid(c):
        m = np.clip(out[sel][..., c], 0, None)
        return np.array([(m * X[sel]).sum(), (m * Y[sel]).sum()]) / m.sum()

    r_c, b_c = centroid(2), centroid(0)
    cx, cy = body.camera.K[0, 2], body.camera.K[1, 2]
    radial = np.array([u - cx, v - cy]) / np.hypot(u - cx, v - cy)
    want = (fq.QuillSensor.CA_RED - fq.QuillSensor.CA_BLUE) * np.hypot(u - cx, v - cy)
    assert (r_c - b_c) @ radial == pytest.approx(want, rel=0.35)
    twin = BodyRenderer(body.camera, body.tunnel, body.scene, appearance_for_preset("standard"),
                        "slab", 5)
    assert twin.sensor is None and twin.quill is None


def test_sparks_are_beaded_streaks_where_they_fly(setup):
    """A shed spark adds warm light (R > G > B) along its path, none far from it, and its
    streak is beaded: the light along the path varies by more than 2:1."""
    from fbtrack.synth.physics import Ember

    body = _renderer(setup, "left")
    et = np.linspace(0.0, 1.0, 241)
    pos = np.array([0.0, 0.0, 1.1]) + np.outer(et - 0.3, [0.0, 0.0, 6.0])
    ember = Ember(times=et, positions=pos, brightness=np.full(len(et), 0.9), size=0.004)
    frame = np.zeros((body.camera.image_size[1], body.camera.image_size[0], 3), np.uint8)
    body.draw_embers(frame, [ember], 0.3 + np.linspace(-0.006, 0.006, 6))
    rows, cols = np.nonzero(frame.max(axis=2) > 1)
    assert len(rows) > 0
    uv = body.camera.project(np.array([[0.0, 0.0, 1.1]]))[0]
    assert np.hypot(cols - uv[0], rows - uv[1]).max() < 20
    added = frame.reshape(-1, 3).sum(axis=0).astype(float)
    assert added[2] > added[1] > added[0]
    col = int(round(uv[0]))
    profile = frame[:, col - 1:col + 2, 2].astype(float).sum(axis=1)
    lit = profile[profile > 0.05 * profile.max()]
    assert lit.max() > 2.0 * np.percentile(lit, 25)


def test_seeded_determinism(setup):
    """One seed draws the same frame twice; another seed draws another brand."""
    def draw(seed):
        body = _renderer(setup, "left", seed=seed)
        st = body_state(5, 0.7, 0.5, "flaming")
        frame = body.scene.background(1.0).copy()
        times = 0.3 + np.linspace(-0.006, 0.006, body.s.blur_samples)
        body.draw(frame, [st] * len(times), times, 1.0, ghosts=False)
        body.finish(frame)
        return frame.astype(int)

    a, b, c = draw(8), draw(8), draw(9)
    assert np.array_equal(a, b)
    assert np.abs(a - c).max() > 20


def test_a_quill_at_the_image_edge_draws(setup):
    """A burning quill partly or wholly off the image (with its reflections) draws without
    error."""
    body = _renderer(setup, "front")
    cam = body.camera
    w, h = cam.image_size
    for uv in ([-3, h / 2], [w + 2, h / 2], [w / 2, -2], [w / 2, h + 3], [0.3, 0.2],
               [w - 0.6, h - 0.5]):
        ray = cam.ray(np.array([uv], float))[0]
        st = dict(body_state(1, 0.8, 0.3, "flaming"), position=cam.centre + ray * (2.2 / ray[1]))
        frame = body.scene.background(1.0).copy()
        times = 0.3 + np.linspace(-0.006, 0.006, body.s.blur_samples)
        body.draw(frame, [st] * len(times), times, 1.0)
        body.draw_embers(frame, [], times)
        body.finish(frame)
