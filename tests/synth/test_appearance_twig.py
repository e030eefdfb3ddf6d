"""The held-out ``twig`` appearance (:mod:`fbtrack.synth.flames_twig`), tested against its own
physical description (docs/twin.md, "twig (HELD OUT)") and the truth, never against the
detector (nothing here runs a detector, tracker or fit: render only): a tapering, bowed twig
filling the run's box with its centre of mass at the truth's centre; a flame whose light lies
downstream (above) of that centre, a wake flame anchored at the downstream end that blows off
about a fifth of the time, intermittent jets from the cracks; cherry-red char (900-1110 K) with
cracks ~220 K hotter and whiter, an ash cap at the thin end; grey puffs above the body; embers
carried up from the downstream end; and a camera whose temporal filter and sharpening do what
their closed forms say. It renders through ``fbtrack synth``, and the truth does not depend on
it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from appearance_setup import DIMS, body_state, look_renderer

import fbtrack.synth.flames_twig as ft
from fbtrack.errors import InputError
from fbtrack.synth.appearance import (
    APPEARANCES,
    HELD_OUT_APPEARANCE,
    AppearanceSettings,
    BodyRenderer,
    appearance_for_preset,
    parse_appearance,
    silhouette_points,
)
from fbtrack.synth.body_shapes import TWIG_SIDE, _mesh_volume_centroid, twig_mesh

#: The scale of this module's rig (the `setup` fixture, tests/synth/conftest.py).
RIG_SCALE = 0.4
SIZES = (DIMS, np.array([0.1, 0.066, 0.046]), np.array([0.1, 0.04, 0.023]))


def _renderer(setup, cam: str, seed: int = 5, preset: str = "standard", **changes
              ) -> BodyRenderer:
    return look_renderer(setup, "twig", cam, seed, preset, **changes)


def test_registered_held_out_and_paired():
    """twig is the held-out look; its flame and body come only together; each preset gives its
    camera (its own noise instead of the twin's, temporal filter and sharpening growing from
    easy to hard, x264 medium with 0.5 s key-frame intervals)."""
    assert HELD_OUT_APPEARANCE == "twig" and APPEARANCES["twig"] == ("twig", "twig")
    assert parse_appearance("twig") == ("twig", "twig")
    for bad in ("twig/slab", "twin/twig", "plate/twig", "twig/plate"):
        with pytest.raises(InputError, match="twig"):
            parse_appearance(bad)
    with pytest.raises(InputError, match="twig"):
        AppearanceSettings(flame_model="twig", body_shape="slab")
    with pytest.raises(InputError, match="tnr_strength"):
        AppearanceSettings(tnr_strength=1.0)
    apps = {p: appearance_for_preset(p, "twig") for p in ("easy", "standard", "hard")}
    for preset, app in apps.items():
        base = appearance_for_preset(preset)
        assert (app.flame_model, app.body_shape) == ("twig", "twig")
        assert (app.tnr_strength, app.sharpen_amount) == ft.TWIG_CAMERA[preset]
        assert app.noise_sigma == 0.0 and app.sensor_noise == base.noise_sigma
        assert app.crf == base.crf + 1 and app.encoder_preset == "medium"
        assert app.gop_seconds == 0.5
    assert apps["easy"].tnr_strength < apps["standard"].tnr_strength < apps["hard"].tnr_strength
    assert appearance_for_preset("reference", "twig").flame_model == "twin"
    for look in ("twin", "plate", "tuft"):
        other = appearance_for_preset("standard", look)
        assert other.tnr_strength == 0 and other.sharpen_amount == 0


def test_synth_cli_renders_the_look(tmp_path):
    """``fbtrack synth --appearance twig`` (tiny) writes a video per camera with a frame per
    truth row, and the truth's u, v are the flight's centre of mass projected (the truth does
    not depend on the look: its columns are the twin's, checked against a twin run of seed 3 in
    docs/twin.md)."""
    import av

    from fbtrack.cli import main
    from fbtrack.models import load_rig

    out = tmp_path / "twig"
    assert main(["synth", str(out), "--preset", "standard", "--seconds", "0.3", "--scale",
                 "0.1", "--seed", "3", "--appearance", "twig", "-q"]) == 0
    fa = np.load(out / "truth" / "flight.npz")
    rig = load_rig(out / "truth" / "rig.toml")
    for cam in ("front", "top"):
        ta = pd.read_csv(out / "truth" / f"{cam}.csv")
        with av.open(str(out / "videos" / f"{cam}.mp4")) as c:
            n = sum(1 for _ in c.decode(video=0))
        assert n == len(ta)
        seen = ta[ta["visible"]]
        assert len(seen) > 3
        pos = np.stack([np.interp(seen["time"], fa["times"], fa["position"][:, i])
                        for i in range(3)], axis=1)
        np.testing.assert_allclose(rig[cam].project(pos), seen[["u", "v"]].to_numpy(),
                                   atol=1e-3)


def test_twig_geometry():
    """The twig fills L x W x D exactly, its volume centroid (centre of mass) is the origin, the
    mesh is closed and wound outwards (positive volume), the tip end is thinner than the butt,
    and the crack samples lie on the side (within the box, unit normals, both kinds there)."""
    for dims in SIZES:
        m = twig_mesh(dims)
        np.testing.assert_allclose(np.ptp(m.points, axis=0), dims, rtol=1e-12)
        np.testing.assert_allclose(_mesh_volume_centroid(m.points, m.quads), 0.0, atol=1e-12)
        tri = np.concatenate([m.quads[:, [0, 1, 2]], m.quads[:, [0, 2, 3]]])
        a, b, c = (m.points[tri[:, i]] for i in range(3))
        vol = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0
        assert 0.3 * np.pi / 4 * dims.prod() < vol < np.pi / 4 * dims.prod()
        side = m.face == TWIG_SIDE
        r = np.linalg.norm(m.centres[:, 1:] - m.centres[side][:, 1:].mean(0), axis=1)
        assert r[side & (m.s > 0.9)].mean() < 0.9 * r[side & (m.s < 0.1)].mean()
        lo, hi = m.points.min(0), m.points.max(0)
        assert np.all(m.crack_pts >= lo - 1e-9) and np.all(m.crack_pts <= hi + 1e-9)
        np.testing.assert_allclose(np.linalg.norm(m.crack_normals, axis=1), 1.0, atol=1e-9)
        assert m.crack_ring.any() and (~m.crack_ring).any()
        R = np.eye(3)
        pts = silhouette_points(np.zeros(3), R, dims, "twig", np.array([0.0, -2.0, 0.0]))
        np.testing.assert_allclose(pts, m.points)


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_flame_light_lies_downstream_of_the_centre(setup, seed):
    """While flaming (wake attached), the flame's power-weighted height is above the body's true
    centre by more than a quarter of its length; the wake's anchor is the body's downstream end
    (at its highest point); in the front image the emitted light's centroid lies
    above (smaller v) the truth's u, v by more than 2 px."""
    body = _renderer(setup, "front")
    tw = body.twig
    t = float(next(x for x in np.arange(1.0, 30.0, 0.01) if ft.attachment(tw.rnd, x)[0] == 1.0))
    st = body_state(seed, 0.8, 0.5, "flaming")
    plan = tw.plan(st, t, 1.0)
    fl = ~plan.flame_low
    pw = plan.flame_rgb[fl].sum(axis=1)
    z = (plan.flame_pts[fl, 2] * pw).sum() / pw.sum()
    assert z - st["position"][2] > 0.25 * plan.info["H"]
    pts = plan.quads.reshape(-1, 3)
    d = 0.5 * (DIMS[1] + DIMS[2])
    assert plan.info["anchor"][2] == pytest.approx(pts[:, 2].max())
    assert np.linalg.norm(plan.info["anchor"][:2] - pts[np.argmax(pts[:, 2]), :2]) < d
    box, cov, refl, emit, tau = tw.render_layers(plan, st, np.zeros(3), None, 4,
                                                 body.scene.aperture.shape)
    e = emit.sum(axis=2)
    vv = np.arange(box[1], box[3])[:, None] + np.zeros(box[2] - box[0])[None, :]
    v_e = (vv * e).sum() / e.sum()
    v_true = body.camera.project(st["position"][None])[0, 1]
    assert v_e < v_true - 2.0


def test_wake_blows_off_and_jets_are_intermittent(setup):
    """Over 120 s the wake is blown off 0.12-0.32 of the time (stated: a mean attached spell of
    0.9 s, off 0.1-0.4 s: 0.22), in 0.6-1.1 spells per second; the jets alive at a time are a
    Poisson count of mean 14 x 0.45 x 0.155 = 0.98: at least one alive 0.45-0.8 of the time
    (1 - e^-0.98 = 0.62); while blown off (and the pocket gone) the flame lies within 5 cm of
    the body (jets only)."""
    body = _renderer(setup, "front")
    tw = body.twig
    ts = np.arange(0.0, 120.0, 0.01)
    att = np.array([ft.attachment(tw.rnd, t)[0] for t in ts])
    off = att < 0.5
    assert 0.12 < off.mean() < 0.32
    spells = np.count_nonzero(np.diff(off.astype(int)) == 1) / 120.0
    assert 0.6 < spells < 1.1
    st = body_state(2, 0.8, 0.5, "flaming")
    alive = []
    for t in np.arange(0.0, 30.0, 0.05):
        alive.append(tw._flame(twig_mesh(DIMS), st["R"], st["position"],
                               twig_mesh(DIMS).points @ st["R"].T + st["position"], DIMS,
                               st["position"], 0.8, float(t))[2]["jets"] > 0)
    assert 0.45 < np.mean(alive) < 0.8
    t_off = next(t for t in ts if ft.attachment(tw.rnd, t)[0] == 0.0
                 and ft.attachment(tw.rnd, t)[1] > 0.2)
    plan = tw.plan(st, float(t_off), 1.0)
    fl = ~plan.flame_low
    if fl.any():
        assert np.linalg.norm(plan.flame_pts[fl] - st["position"], axis=1).max() < 0.05 + 0.05


def test_glow_cherry_red_with_whiter_cracks_and_an_ash_cap(setup):
    """Glowing: the char's temperature lies in 900-1110 K (900 + 150 g + 60 upstream), hotter on
    the faces looking upstream; the cracks run 220 K (+- the 15 K wander) above the char's
    mean (g); their colour is whiter (G / R larger) than the char's; late in the phase the thin
    tip end (ash cap) reflects more than the butt end."""
    body = _renderer(setup, "front")
    tw = body.twig
    for glow in (0.3, 0.55, 0.8):
        st = body_state(3, 0.0, glow, "glowing")
        plan = tw.plan(st, 5.0, 1.0)
        T = plan.info["T_char"]
        assert T.min() >= 900.0 - 15.0 and T.max() <= 1110.0 + 15.0
        up = plan.info["upstream"]
        assert T[up > 0.7].mean() > T[up < 0.05].mean() + 30.0
        gn = (glow - 0.25) / 0.55
        assert abs(plan.info["T_crack"] - float(ft.char_temperature(gn)) - 220.0) <= 15.0 + 1e-9
    c_char = ft.twig_blackbody_rgb(1000.0)
    c_crack = ft.twig_blackbody_rgb(1220.0)
    assert c_crack[1] / c_crack[0] > 1.25 * c_char[1] / c_char[0]
    st = body_state(3, 0.0, 0.3, "glowing")
    plan = tw.plan(st, 5.0, 1.0)
    m = twig_mesh(DIMS)
    side = m.face == TWIG_SIDE
    refl = plan.rgb.sum(axis=1)
    assert refl[side & (m.s > 0.9)].mean() > 3.0 * refl[side & (m.s < 0.3)].mean()


def test_smoke_puffs_rise_above_the_end_and_widen(setup):
    """The smoke's samples lie above the wake's anchor and widen as they rise (4 mm + 0.25 of
    the rise); flaming and glowing both shed puffs; burnout none."""
    body = _renderer(setup, "front")
    tw = body.twig
    n_seen = 0
    for phase, fl, gl in (("flaming", 0.8, 0.5), ("glowing", 0.0, 0.7)):
        for t in np.arange(1.0, 3.0, 0.1):
            plan = tw.plan(body_state(1, fl, gl, phase), float(t), 1.0)
            if len(plan.smoke_pts):
                n_seen += 1
                rise = plan.smoke_pts[:, 2] - plan.info["anchor"][2]
                assert rise.min() > 0.0
                np.testing.assert_allclose(plan.smoke_sig, 0.004 + 0.25 * (rise - 0.004),
                                           atol=1e-9)
    assert n_seen > 10
    assert len(tw.plan(body_state(1, 0.0, 0.0, "burnout"), 2.0, 1.0).smoke_pts) == 0


def test_camera_temporal_filter_and_sharpening_closed_forms(setup):
    """Without noise: a step of 3 DN (under the motion threshold of 4 DN) decays in the output as
    ``a^k`` (a = 0.7, standard); a step of 40 DN (over twice it) passes at once. With noise and
    no sharpening: on a still grey frame the temporal sd after 40 frames is ``sigma sqrt((1 -
    a) / (1 + a))`` within 12 %. Sharpening a vertical 60 -> 160 step overshoots on the bright
    side by ``amount (100 (1 - Phi(0.5 / sigma)) - coring)`` within 15 %."""
    from math import erf, sqrt

    tunnel, rig, scenes = setup
    cam = rig["front"]
    w, h = cam.image_size
    app = appearance_for_preset("standard", "twig")
    quiet = ft.TwigSensor(cam, replace(app, sensor_noise=0.0, sharpen_amount=0.0), 1)
    for level, step in ((100, 3), (100, 40)):
        quiet.previous = None
        quiet.apply(np.full((h, w, 3), level, np.uint8))
        res = []
        for _ in range(6):
            f = np.full((h, w, 3), level + step, np.uint8)
            quiet.apply(f)
            res.append(float(quiet.previous[h // 2, w // 2, 1]) - (level + step))
        if step == 3:
            np.testing.assert_allclose(res, -3.0 * 0.7 ** np.arange(1, 7), atol=1e-4)
        else:
            assert abs(res[0]) < 1e-4
    noisy = ft.TwigSensor(cam, replace(app, sharpen_amount=0.0), 2)
    stack = []
    for _ in range(40):
        f = np.full((h, w, 3), 128, np.uint8)
        noisy.apply(f)
        stack.append(noisy.previous[::7, ::7, 1].copy())
    sd = float(np.std(np.array(stack[10:]), axis=0).mean())
    a = app.tnr_strength
    want = app.sensor_noise * np.sqrt((1 - a) / (1 + a))
    # The sd over 30 correlated frames reads low by ~ (1 - 1 / n_eff); 12 % holds it.
    assert abs(sd - want) < 0.12 * want
    sharp = ft.TwigSensor(cam, replace(app, sensor_noise=0.0, tnr_strength=0.0), 3)
    f = np.full((h, w, 3), 60, np.uint8)
    f[:, w // 2:] = 160
    sharp.apply(f)
    over = float(f[h // 2, w // 2, 1]) - 160.0
    phi = 0.5 * (1 + erf(0.5 / ft.SHARPEN_SIGMA / sqrt(2)))
    want = app.sharpen_amount * (100 * (1 - phi) - ft.SHARPEN_CORING)
    assert abs(over - want) < 0.15 * want + 0.5
    assert float(f[h // 2, w // 2 - 1, 1]) < 60.0 - 0.5 * want


def test_embers_carried_up_from_the_downstream_end(setup):
    """An ember first seen while glowing is drawn from the twig's downstream end and its light
    rises over the frames faster than its own track (which here stands still)."""
    from fbtrack.synth.physics import Ember

    body = _renderer(setup, "front")
    st = body_state(2, 0.0, 0.6, "glowing")
    p = st["position"]
    et = np.linspace(0.0, 3.0, 31)
    ember = Ember(times=et, positions=np.tile(p + [0.0, 0.0, 0.02], (31, 1)),
                  brightness=np.ones(31), size=0.003)
    vs = []
    for t in (0.05, 0.15, 0.25):
        times = t + np.linspace(-0.006, 0.006, body.s.blur_samples)
        body.draw(body.scene.background(1.0).copy(), [st] * len(times), times, 1.0)
        frame = np.zeros_like(body.scene.background(1.0))
        body.draw_embers(frame, [ember], times)
        e = frame.astype(float).sum(axis=2)
        assert e.sum() > 0
        vs.append((np.arange(e.shape[0])[:, None] * e).sum() / e.sum())
    assert vs[0] > vs[1] > vs[2]


def test_seeded_determinism_and_other_looks_untouched(setup):
    """One seed draws the same frame twice (camera included); another seed another brand; the
    twin keeps its own renderer and no camera; a burning twig off the image draws without
    error."""
    def draw(seed):
        body = _renderer(setup, "left", seed=seed)
        st = body_state(5, 0.8, 0.5, "flaming")
        frame = body.scene.background(1.0).copy()
        times = 1.5 + np.linspace(-0.006, 0.006, body.s.blur_samples)
        body.draw(frame, [st] * len(times), times, 1.0)
        body.finish(frame)
        return frame.astype(int)

    a, b, c = draw(8), draw(8), draw(9)
    assert np.array_equal(a, b)
    assert np.abs(a - c).max() > 20
    tunnel, rig, scenes = setup
    twin = BodyRenderer(rig["front"], tunnel, scenes["front"], appearance_for_preset("standard"),
                        "slab", 5)
    assert twin.twig is None and twin.sensor is None
    body = _renderer(setup, "front", preset="hard")
    cam = body.camera
    w, h = cam.image_size
    for uv in ([-3, h / 2], [w + 2, h / 2], [w / 2, -2]):
        ray = cam.ray(np.array([uv], float))[0]
        p = cam.centre + ray * (2.2 / ray[1])
        st = dict(body_state(1, 0.8, 0.3, "flaming"), position=p)
        frame = body.scene.background(1.0).copy()
        times = 0.3 + np.linspace(-0.006, 0.006, body.s.blur_samples)
        body.draw(frame, [st] * len(times), times, 1.0)
        body.finish(frame)
