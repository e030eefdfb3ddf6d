"""The held-out ``lifted`` appearance (:mod:`fbtrack.synth.flames_lifted`), tested against its own
physical description (docs/twin.md, "lifted (held out)") and the truth, never against the
detector: a thick chunk filling the run's box with its centre of mass at the truth's centre, a
flame standing off downstream by 0.5-2 body thicknesses that puffs at its Strouhal frequency
and goes out in blow-off events, ash that makes the glowing body lighter over time, glow in the
cracks and on the upstream faces, ash flakes carried up as they cool, a lens whose defocus disc
grows away from its focus plane, and a sensor with a filmic shoulder, photon noise and row
banding. It renders through ``fbtrack synth`` with each preset and its own codec setting."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from appearance_setup import DIMS, body_state, look_renderer

import fbtrack.synth.flames_lifted as fl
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
from fbtrack.synth.body_shapes import _mesh_volume_centroid, chunk_mesh
from fbtrack.synth.render import truth_columns

#: The scale of this module's rig (the `setup` fixture, tests/synth/conftest.py; 0.25 elsewhere).
RIG_SCALE = 0.4


def _renderer(setup, cam: str, seed: int = 5, preset: str = "standard") -> BodyRenderer:
    return look_renderer(setup, "lifted", cam, seed, preset)


def _layers(body: BodyRenderer, state: dict, t: float = 0.3):
    plan = body.lifted.plan(state, t, 1.0)
    got = body.lifted.render_layers(plan, state, np.zeros(3), None, 4,
                                    body.scene.aperture.shape)
    assert got is not None
    return plan, got


def _grid(box):
    x0, y0, x1, y1 = box
    return np.mgrid[y0:y1, x0:x1]


def _draw(body: BodyRenderer, state: dict, t: float = 0.3) -> np.ndarray:
    frame = body.scene.background(1.0).copy()
    times = t + np.linspace(-0.006, 0.006, body.s.blur_samples)
    body.draw(frame, [state] * len(times), times, 1.0, ghosts=False)
    body.finish(frame)
    return frame


def test_registered_as_the_held_out_appearance():
    assert HELD_OUT_APPEARANCE == "twig"  # lifted, then tuft and plate, reported on and tuned on
    assert parse_appearance("lifted") == ("lifted", "chunk")
    for bad in ("lifted/slab", "twin/chunk", "quill/chunk"):
        with pytest.raises(InputError, match="chunk"):
            parse_appearance(bad)
    with pytest.raises(InputError, match="lifted"):
        AppearanceSettings(flame_model="lifted", body_shape="slab")
    for preset in ("easy", "standard", "hard"):
        app = appearance_for_preset(preset, "lifted")
        base = appearance_for_preset(preset)
        assert (app.flame_model, app.body_shape) == ("lifted", "chunk")
        assert app.crf == base.crf + 4 and app.encoder_preset == "faster"
        assert app.noise_sigma == pytest.approx(fl.OUTPUT_NOISE_SHARE * base.noise_sigma)
    assert appearance_for_preset("reference", "lifted").flame_model == "twin"


@pytest.mark.parametrize("preset", ["easy", "standard", "hard"])
def test_synth_cli_renders_with_each_preset(tmp_path, preset):
    """``fbtrack synth --appearance lifted`` (tiny): three videos with a frame per truth row,
    x264 at ``faster`` (subme 4) and its CRF, and the truth's u, v the body's centre
    (truth/flight.npz) projected through the true cameras."""
    import av

    from fbtrack.cli import main

    out = tmp_path / preset
    assert main(["synth", str(out), "--preset", preset, "--seconds", "0.3", "--scale", "0.1",
                 "--seed", "3", "--appearance", "lifted", "-q"]) == 0
    rig = load_rig(out / "truth" / "rig.toml")
    flight = np.load(out / "truth" / "flight.npz")
    crf = appearance_for_preset(preset, "lifted").crf
    for cam in ("front", "left", "top"):
        truth = pd.read_csv(out / "truth" / f"{cam}.csv")
        assert list(truth.columns) == truth_columns()
        video = out / "videos" / f"{cam}.mp4"
        with av.open(str(video)) as box:
            n = sum(1 for _ in box.decode(video=0))
        assert n == len(truth)
        sei = video.read_bytes()
        assert b"subme=4" in sei and f"crf={crf}.0".encode() in sei
        seen = truth[truth["visible"]]
        assert len(seen) > 3
        pos = np.stack([np.interp(seen["time"], flight["times"], flight["position"][:, i])
                        for i in range(3)], axis=1)
        np.testing.assert_allclose(rig[cam].project(pos), seen[["u", "v"]].to_numpy(),
                                   atol=1e-3)


def test_chunk_geometry():
    """A closed, outward-wound mesh filling the box exactly, its volume centroid at the origin,
    thick (its volume over half its box's: a rounded box, not a plate or a strip), irregular
    (radii vary by more than a smooth superellipsoid's), the same chunk for the same
    proportions, scaled."""
    for dims in (DIMS, np.array([0.1, 0.066, 0.046]), np.array([0.1, 0.04, 0.023])):
        m = chunk_mesh(dims)
        np.testing.assert_allclose(np.ptp(m.points, axis=0), dims, rtol=1e-9)
        np.testing.assert_allclose(_mesh_volume_centroid(m.points, m.quads), 0.0, atol=1e-9)
        # Closed: every edge is shared by two quads, once in each direction (the cube-sphere
        # grid duplicates the seam vertices, so edges are compared by position).
        key = {tuple(np.round(p, 12)) for p in m.points}
        ids = {k: i for i, k in enumerate(sorted(key))}
        vid = np.array([ids[tuple(np.round(p, 12))] for p in m.points])
        edges = {}
        for q in vid[m.quads]:
            for a, b in zip(q, np.roll(q, -1), strict=True):
                if a != b:
                    edges[(a, b)] = edges.get((a, b), 0) + 1
        assert all(edges.get((b, a), 0) == c for (a, b), c in edges.items())
        tri = np.concatenate([m.quads[:, [0, 1, 2]], m.quads[:, [0, 2, 3]]])
        p = m.points
        vol = np.einsum("ij,ij->i", p[tri[:, 0]], np.cross(p[tri[:, 1]], p[tri[:, 2]])).sum() / 6
        assert 0.5 * np.prod(dims) < vol < np.prod(dims)
        assert np.all(np.einsum("ij,ij->i", m.normals, m.centres) > 0)
    np.testing.assert_allclose(chunk_mesh(0.7 * DIMS).points, 0.7 * chunk_mesh(DIMS).points,
                               atol=1e-12)


@pytest.mark.parametrize("cam", ["front", "left"])
def test_glowing_body_where_the_truth_says(setup, cam):
    """Glowing: the drawn chunk lies in the truth's silhouette box, touching its sides, and
    its pixels' centroid is within max(1.0 px, 0.1 sizes) of the truth's projected centre."""
    body = _renderer(setup, cam)
    camera = body.camera
    for seed in range(3):
        st = body_state(seed, 0.0, 0.6, "glowing")
        _, (box, cov, _, _) = _layers(body, st)
        Y, X = _grid(box)
        sil = camera.project(silhouette_points(st["position"], st["R"], st["dims"], "chunk",
                                               camera.centre))
        rows, cols = np.nonzero(cov > 0.05)
        cols, rows = cols + box[0], rows + box[1]
        assert cols.min() >= sil[:, 0].min() - 1.5 and cols.max() <= sil[:, 0].max() + 1.5
        assert rows.min() >= sil[:, 1].min() - 1.5 and rows.max() <= sil[:, 1].max() + 1.5
        assert cols.min() <= sil[:, 0].min() + 1 and cols.max() >= sil[:, 0].max() - 1
        cu, cv = (cov * X).sum() / cov.sum(), (cov * Y).sum() / cov.sum()
        uv = camera.project(st["position"][None])[0]
        size = max(np.ptp(sil[:, 0]), np.ptp(sil[:, 1]))
        assert np.hypot(cu - uv[0], cv - uv[1]) < max(1.0, 0.1 * size)


@pytest.mark.parametrize("cam", ["front", "left"])
def test_flame_stands_off_downstream_and_is_wider(setup, cam):
    """Flaming: the flame's lowest luminous pixels (R above 10 % of its peak) lie above the
    body's projected top by the stand-off (0.5-2 thicknesses, at most a blur away), and the
    luminous flame is wider than the body; the stand-off itself stays in 0.5-2 thicknesses."""
    body = _renderer(setup, cam)
    k = body.camera.pixels_per_metre(np.array([0.0, 0.0, 1.0]))
    D = DIMS[2]
    rnd = body.lifted.rnd
    lifts = [fl.lift_off_height(rnd, t, lv, D) for t in np.arange(0, 30, 0.05)
             for lv in (0.2, 0.9)]
    assert min(lifts) >= 0.5 * D - 1e-12 and max(lifts) <= 2 * D + 1e-12
    assert np.ptp(lifts) > 0.8 * D                 # it fluctuates
    n = 0
    for seed in range(3):
        st = body_state(seed, 0.9, 0.0, "flaming")
        for t in np.arange(0.3, 3.0, 0.37):
            if fl.blowoff_level(rnd, t) < 1.0:
                continue
            plan, (box, cov, _, emit) = _layers(body, st, t)
            red = emit[..., 2]
            lit = red > 0.1 * red.max()
            rows, cols = np.nonzero(lit)
            v_low = rows.max() + box[1]
            top = body.camera.project(plan.quads.reshape(-1, 3))[:, 1].min()
            gap = top - v_low                          # px, + means above (downstream)
            lift = fl.lift_off_height(rnd, t, 0.9, D)
            assert gap > 0.5 * D * k - 1.5
            assert gap < (lift + 0.02) * k + 1.5
            b_cols = np.nonzero(cov.max(axis=0) > 0.5)[0]
            assert np.ptp(cols) > np.ptp(b_cols)
            n += 1
    assert n >= 6


def test_blowoff_puts_the_flame_out(setup):
    """Blow-off events last 0.1-0.5 s, about 0.5 per second, half of them putting the flame
    out: in the middle of such an event no flame is drawn (emission above the body is nil),
    and just after it re-attaches the flame is back."""
    body = _renderer(setup, "front")
    rnd = body.lifted.rnd
    sel = (rnd.blow_t > 0) & (rnd.blow_t < 1000)
    assert 0.4 < sel.sum() / 1000 < 0.6
    assert rnd.blow_dur.min() >= 0.1 and rnd.blow_dur.max() <= 0.5
    out = np.nonzero(sel & (rnd.blow_depth == 1.0) & (rnd.blow_dur > 0.2))[0][:3]
    assert len(out) == 3
    st = body_state(2, 0.9, 0.0, "flaming")
    for k in out:
        t_mid = rnd.blow_t[k] + 0.5 * rnd.blow_dur[k]
        assert fl.blowoff_level(rnd, t_mid) == 0.0
        plan, (box, _, _, emit) = _layers(body, st, t_mid)
        assert len(plan.flame_pts) == 0 and emit.max() < 1.0
        t_after = rnd.blow_t[k] + rnd.blow_dur[k] + 0.05
        if fl.blowoff_level(rnd, t_after) == 1.0:
            plan, (_, _, _, emit) = _layers(body, st, t_after)
            assert emit[..., 2].max() > 100.0


def test_flame_puffs_at_its_strouhal_frequency(setup):
    """The luminous flame's mean height over 2 s (200 Hz sampling, no blow-offs) peaks in
    its spectrum at St u / d, which lies in 3-8 Hz."""
    body = _renderer(setup, "front")
    lr = body.lifted
    lr.rnd = replace(lr.rnd, blow_depth=np.zeros_like(lr.rnd.blow_depth))
    st = body_state(4, 0.9, 0.0, "flaming")
    f_p = fl.puff_frequency(lr.rnd, st["dims"])
    d = float(np.prod(DIMS)) ** (1 / 3)
    assert f_p == pytest.approx(np.clip(lr.rnd.strouhal * lr.rnd.u_rel / d, 3, 8))
    assert 3.0 <= f_p <= 8.0
    times = np.arange(0.0, 2.0, 0.005)
    top = []
    for t in times:
        plan = lr.plan(st, t, 1.0)
        lum = plan.flame_rgb.sum(axis=1)
        top.append(np.average(plan.flame_pts[:, 2], weights=lum))
    top = np.asarray(top)
    top = top - np.convolve(top, np.ones(50) / 50, mode="same")
    top = top[50:-50]
    spec = np.abs(np.fft.rfft(top * np.hanning(len(top))))
    freq = np.fft.rfftfreq(len(top), 0.005)
    assert abs(freq[1:][np.argmax(spec[1:])] - f_p) < 0.8


def test_glowing_body_grows_lighter_and_glows_in_cracks(setup):
    """The ash: the glowing body's mean grey (drawn, through the camera) is brighter than the
    fresh char's (flaming, flame off) and brighter late in the glowing than early, and late it
    differs from the wall around it by less than half as much as the char does (low contrast).
    Its glow is in the cracks and edges, hotter on the upstream (-z) faces, and dims with the
    glow schedule."""
    body = _renderer(setup, "front")
    base = dict(body_state(1, 0.0, 0.0, "flaming"), position=np.array([0.0, 0.0, 1.0]))

    def grey(state):
        frame = _draw(body, state).astype(float)
        _, (box, cov, _, _) = _layers(body, state)
        x0, y0, x1, y1 = box
        roi = frame[y0:y1, x0:x1].mean(axis=2)
        return roi[cov > 0.95].mean(), roi[cov < 0.01].mean()

    char, wall = grey(dict(base, glow=0.01))
    early, _ = grey(dict(base, phase="glowing", glow=0.75))
    late, _ = grey(dict(base, phase="glowing", glow=0.28))
    assert char < early < late
    assert late > 3.0 * char and abs(late - wall) < 0.5 * abs(char - wall)
    lr = body.lifted
    st = dict(base, phase="glowing", glow=0.6)
    plan = lr.plan(st, 0.3, 1.0)
    mesh = chunk_mesh(DIMS)
    crack = fl._cracks(mesh.dirs, lr.rnd.crack_sites)
    r = plan.emit[:, 0]
    plain = (crack < 0.05) & (mesh.edge < 0.05)
    assert r[crack > 0.5].mean() > 4.0 * r[plain].mean()
    up, down = plan.normals[:, 2] < -0.6, plan.normals[:, 2] > 0.6
    assert r[up & (crack > 0.3)].mean() > 1.2 * r[down & (crack > 0.3)].mean()
    dim = lr.plan(dict(st, glow=0.3), 0.3, 1.0).emit[:, 0].sum()
    assert dim < 0.5 * r.sum()


def test_ash_flakes_rise_and_cool(setup):
    """Glowing: an ash flake leaves the body and is carried up (downstream), its light falling
    as it cools; it is drawn above the body (none while flaming)."""
    body = _renderer(setup, "left")
    lr = body.lifted
    st = body_state(3, 0.0, 0.5, "glowing")
    k = int(np.nonzero(lr.rnd.flake_t > 1.0)[0][0])
    t0 = lr.rnd.flake_t[k]
    zs, powers = [], []
    for age in (0.02, 0.1, 0.2):
        # Only this flake: the events around it removed.
        only = replace(lr.rnd, flake_t=np.array([t0]), flake_u=lr.rnd.flake_u[:, k:k + 1])
        lr.rnd, saved = only, lr.rnd
        try:
            pts, power = lr.flakes(st, t0 + age, 1.0)
        finally:
            lr.rnd = saved
        assert len(pts)
        zs.append(pts[:, 2].mean())
        powers.append(power[:, 0].sum())
    assert zs[0] < zs[1] < zs[2] and zs[2] - st["position"][2] > 0.2
    assert powers[0] > powers[1] > powers[2]
    # Drawn (linear light, before the camera's noise): the glowing brand has light above the
    # body that the same brand while flaming, its flame off, has not (no flakes).
    def above(state):
        bg = body.scene.background(1.0)
        frame = bg.copy()
        times = t0 + 0.05 + np.linspace(-0.006, 0.006, body.s.blur_samples)
        body.draw(frame, [state] * len(times), times, 1.0, ghosts=False)
        full = (0, 0, frame.shape[1], frame.shape[0])
        light = body.sensor.linear(frame, full) - bg
        body.sensor.excess[:], body.sensor.boxes = 0.0, []
        v = int(body.camera.project(state["position"][None])[0][1])
        return float(np.abs(light[:max(v - 12, 0)]).sum())

    assert above(st) > 30.0 and above(dict(st, phase="flaming", flame=0.0)) == 0.0


def test_defocus_grows_away_from_the_focus_plane(setup):
    """The lens: the blur disc is nil at the focus distance and grows either side as
    ``A f_px |1/s_f - 1/s|`` (1.5-2.8 px at full resolution at the far side of the section for
    the side cameras); a point spark drawn at several distances spreads as that disc (its
    light's variance grows by r^2 / 2), measured with a wider aperture (f/0.2)."""
    tunnel, rig, _ = setup
    full = load_rig()
    for cam in ("front", "left"):
        c = full[cam]
        s_f = fl.focus_distance(c)
        assert fl.defocus_diameter_px(c, s_f) == pytest.approx(0.0, abs=1e-12)
        far = float(c.depth(np.array([[0.0, 0.0, 1.0]]))[0]) + tunnel.half_width(1.0)
        assert 1.5 < fl.defocus_diameter_px(c, far) < 2.8
    body = _renderer(setup, "front")
    cam = body.camera
    from fbtrack.synth.physics import Ember

    saved = fl.F_NUMBER
    fl.F_NUMBER = 0.2
    try:
        s_f = fl.focus_distance(cam)
        ray = cam.ray(np.array([[cam.K[0, 2] + 3.0, cam.K[1, 2]]]))[0]
        axis = cam.ray(np.array([[cam.K[0, 2], cam.K[1, 2]]]))[0]
        var, want = [], []
        for s in (s_f, s_f + 0.4, s_f + 0.8, s_f - 0.3):
            p = cam.centre + ray * s / float(ray @ axis)
            et = np.linspace(0.0, 1.0, 11)
            ember = Ember(times=et, positions=np.tile(p, (11, 1)), brightness=np.ones(11),
                          size=0.002)
            frame = np.zeros((cam.image_size[1], cam.image_size[0], 3), np.uint8)
            body.sensor.boxes, body.sensor.excess[:] = [], 0.0
            body.draw_embers(frame, [ember], 0.5 + np.linspace(-0.006, 0.006, 6))
            light = body.sensor.linear(frame, (0, 0, frame.shape[1], frame.shape[0])).sum(2)
            Y, X = np.mgrid[0:frame.shape[0], 0:frame.shape[1]]
            w = light / light.sum()
            mu = (w * X).sum(), (w * Y).sum()
            var.append((w * ((X - mu[0]) ** 2 + (Y - mu[1]) ** 2)).sum())
            want.append(0.5 * (0.5 * fl.defocus_diameter_px(cam, s)) ** 2)
    finally:
        fl.F_NUMBER = saved
    assert want[0] == 0.0 and want[2] > want[1] > 1.0
    assert var[0] < var[1] < var[2] and var[3] > var[0]
    for v, wv in zip(var[1:], want[1:], strict=True):
        assert v - var[0] == pytest.approx(wv, rel=0.25)


def test_sensor_shoulder_photon_noise_and_row_banding(setup):
    """The camera: the filmic curve rolls off (white -> ~200, twice white still below 255,
    full well -> 255); light kept above 255 comes out brighter than 255 linear would but not
    clipped; the noise grows with the signal as photon noise does (after the curve's slope),
    and rows carry a common offset (banding) that columns do not."""
    assert fl.filmic(255.0) == pytest.approx(200.0, abs=3.0)
    assert fl.filmic(510.0) < 250.0 and fl.filmic(fl.FULL_WELL * 255.0) == pytest.approx(255.0)
    x = np.linspace(0, 1500, 301)
    assert np.all(np.diff(fl.filmic(x)[x <= fl.FULL_WELL * 255]) > 0)
    body = _renderer(setup, "front")
    sensor = body.sensor
    w, h = sensor.size
    frame = np.full((h, w, 3), 255, np.uint8)
    sensor.write(frame, (0, 0, 4, 4), np.full((4, 4, 3), 600.0, np.float32))
    out = sensor.apply(frame)
    assert 240 < out[:4, :4].mean() < 254.5 and out[10:, 10:].mean() < 215

    def slope(v):
        return (fl.filmic(v + 2.0) - fl.filmic(v - 2.0)) / 4.0

    stds = {}
    for level in (40.0, 200.0):
        img = sensor.apply(np.full((h, w, 3), int(level), np.uint8)).astype(float)
        stds[level] = img.std() / slope(level)
        rows = img.mean(axis=(1, 2)) / slope(level)
        cols = img.mean(axis=(0, 2)) / slope(level)
        assert rows.std() > 3.0 * cols.std()
    for level, s in stds.items():
        assert s == pytest.approx(np.hypot(sensor.sigma(level), sensor.row_dn), rel=0.2)
    assert stds[200.0] > 1.3 * stds[40.0]


def test_seeded_determinism(setup):
    """One seed draws the same frame twice; another seed draws another brand."""
    def draw(seed):
        body = _renderer(setup, "left", seed=seed)
        return _draw(body, body_state(5, 0.8, 0.5, "flaming")).astype(int)

    a, b, c = draw(8), draw(8), draw(9)
    assert np.array_equal(a, b)
    assert np.abs(a - c).max() > 20


def test_other_looks_have_no_lifted_machinery_and_edges_draw(setup):
    """The twin and the quill keep their renderers and cameras; a burning chunk partly or
    wholly off the image (with reflections) draws without error."""
    tunnel, rig, scenes = setup
    twin = BodyRenderer(rig["front"], tunnel, scenes["front"], appearance_for_preset("standard"),
                        "slab", 5)
    assert twin.lifted is None and twin.sensor is None
    quill = BodyRenderer(rig["front"], tunnel, scenes["front"],
                         appearance_for_preset("standard", "quill"), "slab", 5)
    assert quill.lifted is None and not isinstance(quill.sensor, fl.LiftedSensor)
    body = _renderer(setup, "front", preset="hard")
    cam = body.camera
    w, h = cam.image_size
    for uv in ([-3, h / 2], [w + 2, h / 2], [w / 2, -2], [w / 2, h + 3], [0.3, 0.2]):
        ray = cam.ray(np.array([uv], float))[0]
        st = dict(body_state(1, 0.8, 0.3, "flaming"), position=cam.centre + ray * (2.2 / ray[1]))
        frame = body.scene.background(1.0).copy()
        times = 0.3 + np.linspace(-0.006, 0.006, body.s.blur_samples)
        body.draw(frame, [st] * len(times), times, 1.0)
        body.draw_embers(frame, [], times)
        body.finish(frame)
