"""The held-out ``plate`` appearance (:mod:`fbtrack.synth.flames_plate`), tested against its own
physical description (docs/twin.md, "plate (HELD OUT)") and the truth, never against the
detector (nothing here runs a detector, tracker or fit: render only): a flat, cupped, notched
plate of bark filling the run's L x W with its centre of mass at the truth's centre; a flame
whose light lies downstream (above) of the body, growing over the first 1-2 s, its tip alone
flickering at 8-15 Hz, partly detached with a gap above the body, with holes in its sheets;
glowing edges hotter and redder than the interior, ash, smoke that veils; short-lived sparks
from the edge; and a camera whose JPEG step (4:2:0) is applied, whose 100 Hz bands have the
stated amplitude on the empty tunnel, with a tint and read and column noise. It renders
through ``fbtrack synth`` with each preset, and the truth and flight do not depend on it."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from appearance_setup import DIMS, body_state, look_renderer

import fbtrack.synth.flames_plate as fp
from fbtrack.errors import InputError
from fbtrack.models import load_rig
from fbtrack.synth.appearance import (
    APPEARANCES,
    HELD_OUT_APPEARANCE,
    AppearanceSettings,
    BodyRenderer,
    appearance_for_preset,
    parse_appearance,
    silhouette_points,
)
from fbtrack.synth.body_shapes import (
    PLATE_INNER,
    PLATE_OUTER,
    PLATE_RIM,
    _mesh_volume_centroid,
    plate_mesh,
)
from fbtrack.synth.mesh_layers import area2

#: The scale of this module's rig (the `setup` fixture, tests/synth/conftest.py).
RIG_SCALE = 0.4
SIZES = (DIMS, np.array([0.1, 0.066, 0.046]), np.array([0.1, 0.04, 0.023]))


def _renderer(setup, cam: str, seed: int = 5, preset: str = "standard", **changes
              ) -> BodyRenderer:
    return look_renderer(setup, "plate", cam, seed, preset, **changes)


def _layers(body: BodyRenderer, state: dict, t: float = 1.5):
    plan = body.plate.plan(state, t, 1.0)
    got = body.plate.render_layers(plan, state, np.zeros(3), None, 4, body.scene.aperture.shape)
    assert got is not None
    return plan, got


def _level(state: dict, R=None, pos=(0.0, 0.0, 1.0)) -> dict:
    return dict(state, R=np.eye(3) if R is None else R, position=np.array(pos, float))


def test_registered_held_out_and_paired():
    """plate was the held-out look (reported on, now tuning: no look is held out); its flame
    and body come only together; each preset gives
    its camera (JPEG quality, ripple, its own noise instead of the twin's; hard the strongest)."""
    assert HELD_OUT_APPEARANCE == "twig" and APPEARANCES["plate"] == ("plate", "plate")
    assert parse_appearance("plate") == ("plate", "plate")
    for bad in ("plate/slab", "twin/plate", "tuft/plate", "plate/tuft", "plate/chunk"):
        with pytest.raises(InputError, match="plate"):
            parse_appearance(bad)
    with pytest.raises(InputError, match="plate"):
        AppearanceSettings(flame_model="plate", body_shape="slab")
    with pytest.raises(InputError, match="plate"):
        AppearanceSettings(flame_model="twin", body_shape="plate")
    with pytest.raises(InputError, match="jpeg_quality"):
        AppearanceSettings(jpeg_quality=101)
    apps = {p: appearance_for_preset(p, "plate") for p in ("easy", "standard", "hard")}
    for preset, app in apps.items():
        base = appearance_for_preset(preset)
        assert (app.flame_model, app.body_shape) == ("plate", "plate")
        assert (app.jpeg_quality, app.led_ripple) == fp.PLATE_CAMERA[preset]
        assert 70 <= app.jpeg_quality <= 85
        assert app.noise_sigma == 0.0 and app.sensor_noise == base.noise_sigma
        assert app.led_flicker_amplitude == 0.0 and app.crf == base.crf - 6
        assert app.encoder_preset == "ultrafast"
    assert (apps["easy"].sensor_noise < apps["standard"].sensor_noise
            < apps["hard"].sensor_noise)
    assert apps["easy"].led_ripple < apps["standard"].led_ripple < apps["hard"].led_ripple
    assert apps["hard"].flame_wobble > apps["standard"].flame_wobble
    assert appearance_for_preset("reference", "plate").flame_model == "twin"
    # No other look has the plate's camera.
    for look in ("twin", "tuft", "lifted", "quill"):
        other = appearance_for_preset("standard", look)
        assert other.jpeg_quality == 0 and other.led_ripple == 0 and other.sensor_noise == 0


def test_synth_cli_renders_and_the_truth_does_not_depend_on_it(tmp_path):
    """``fbtrack synth --appearance plate`` (tiny) and the same run as ``twin``: the flight, the
    frames' truth, the sync truth and every per-camera truth column but the silhouette's box
    (which is the body shape's) are identical; the videos differ; a frame per truth row; u, v
    the body's centre (truth/flight.npz) projected through the true cameras."""
    import av

    from fbtrack.cli import main

    runs = {}
    for look in ("plate", "twin"):
        out = tmp_path / look
        assert main(["synth", str(out), "--preset", "standard", "--seconds", "0.3", "--scale",
                     "0.1", "--seed", "3", "--appearance", look, "-q"]) == 0
        runs[look] = out
    a, b = runs["plate"], runs["twin"]
    fa, fb = np.load(a / "truth" / "flight.npz"), np.load(b / "truth" / "flight.npz")
    assert sorted(fa.files) == sorted(fb.files)
    for key in fa.files:
        np.testing.assert_array_equal(fa[key], fb[key])
    for name in ("frames.csv", "sync.json", "air.json"):
        assert (a / "truth" / name).read_text() == (b / "truth" / name).read_text()
    rig = load_rig(a / "truth" / "rig.toml")
    box = ["xmin", "ymin", "xmax", "ymax", "visible_fraction"]
    for cam in ("front", "left", "top"):
        ta, tb = pd.read_csv(a / "truth" / f"{cam}.csv"), pd.read_csv(b / "truth" / f"{cam}.csv")
        pd.testing.assert_frame_equal(ta.drop(columns=box), tb.drop(columns=box))
        with av.open(str(a / "videos" / f"{cam}.mp4")) as c:
            pa = [f.to_ndarray(format="bgr24") for f in c.decode(video=0)]
        with av.open(str(b / "videos" / f"{cam}.mp4")) as c:
            pb = [f.to_ndarray(format="bgr24") for f in c.decode(video=0)]
        assert len(pa) == len(ta) == len(pb)
        assert np.abs(pa[-1].astype(int) - pb[-1].astype(int)).mean() > 1.0
        seen = ta[ta["visible"]]
        assert len(seen) > 3
        pos = np.stack([np.interp(seen["time"], fa["times"], fa["position"][:, i])
                        for i in range(3)], axis=1)
        np.testing.assert_allclose(rig[cam].project(pos), seen[["u", "v"]].to_numpy(),
                                   atol=1e-3)
    sync = json.loads((a / "truth" / "sync.json").read_text())
    assert set(sync["cameras"]) == {"front", "left", "top"}


def test_plate_geometry():
    """The outline fills L x W exactly and the plate fits in D; 0.1-0.2 L thick; closed,
    outward, nothing folded; the volume centroid (centre of mass) at the origin, turned and
    moved with the body to the truth's centre, while its box centre lies elsewhere (the cup);
    a rough, notched (non-convex) outline; furrows on the outer face only; the cup makes the
    inner face concave (its middle lower than its edge)."""
    rng = np.random.default_rng(4)
    for dims in SIZES:
        m = plate_mesh(dims)
        ext = np.ptp(m.points, axis=0)
        np.testing.assert_allclose(ext[:2], dims[:2], rtol=1e-9)
        assert m.thickness <= ext[2] <= dims[2] + 1e-12
        assert 0.1 * dims[0] - 1e-12 <= m.thickness <= 0.2 * dims[0] + 1e-12
        np.testing.assert_allclose(_mesh_volume_centroid(m.points, m.quads), 0.0, atol=1e-12)
        tri = np.concatenate([m.quads[:, [0, 1, 2]], m.quads[:, [0, 2, 3]]])
        p0, p1, p2 = (m.points[tri[:, k]] for k in range(3))
        assert np.einsum("ij,ij->i", p0, np.cross(p1, p2)).sum() > 0
        for face, sign in ((PLATE_INNER, 1.0), (PLATE_OUTER, -1.0)):
            xy = m.points[m.quads[m.face == face]][..., :2]
            assert np.all(sign * area2(xy) > -1e-15)
        rim = m.face == PLATE_RIM
        assert np.all(np.einsum("ij,ij->i", m.normals[rim, :2], m.centres[rim, :2]) > 0)
        st = body_state(int(rng.integers(100)), 0.0, 0.5, "glowing", dims)
        pts = m.points @ st["R"].T + st["position"]
        np.testing.assert_allclose(_mesh_volume_centroid(pts - st["position"], m.quads)
                                   + st["position"], st["position"], atol=1e-12)
        centre = 0.5 * (m.points.max(axis=0) + m.points.min(axis=0))
        assert np.abs(centre / dims).max() > 0.02
        # Non-convex outline: its hull's area exceeds its own by more than 1 %.
        import cv2

        ring = m.rim[:, :2]
        poly = 0.5 * abs(float(np.sum(ring[:, 0] * np.roll(ring[:, 1], -1)
                                      - np.roll(ring[:, 0], -1) * ring[:, 1])))
        hull = cv2.contourArea(cv2.convexHull(ring.astype(np.float32)))
        assert hull > 1.01 * poly
        assert m.furrow[m.face == PLATE_OUTER].max() > 0.5
        assert np.all(m.furrow[m.face != PLATE_OUTER] == 0)
        inner = m.face == PLATE_INNER
        middle = inner & (m.edge_dist > 0.6 * m.edge_dist.max())
        edge = inner & (m.edge_dist < 0.002)
        assert m.centres[middle, 2].mean() < m.centres[edge, 2].mean()
    np.testing.assert_allclose(plate_mesh(0.7 * DIMS).points, 0.7 * plate_mesh(DIMS).points,
                               atol=1e-12)


@pytest.mark.parametrize("cam", ["front", "left"])
def test_flame_light_lies_downstream_and_the_sheets_attach_at_the_edges(setup, cam):
    """Flaming: over 85 % of the flame's light (the emitted light off the body's pixels) lies
    above (downstream of) the body's projected centre, and its brightest rows well above it;
    the sheets' blue base sits at the edge; the body lies inside the truth's silhouette box."""
    body = _renderer(setup, cam)
    camera = body.camera
    for seed in range(3):
        st = body_state(seed, 0.8, 0.4, "flaming")
        plan, (box, cov, _, emit, _) = _layers(body, st)
        x0, y0 = box[:2]
        lum = emit.sum(axis=2) * (cov < 0.5)
        rows = np.arange(box[1], box[3])[:, None]
        v = camera.project(st["position"][None])[0, 1]
        assert (lum * (rows < v)).sum() > 0.85 * lum.sum()
        k = camera.pixels_per_metre(st["position"])
        peak = np.average(np.arange(box[1], box[3]), weights=lum.max(axis=1))
        assert v - peak > 0.02 * k
        rim = plate_mesh(st["dims"]).rim @ st["R"].T + st["position"]
        blue = plan.flame_pts[plan.flame_rgb[:, 2] > plan.flame_rgb[:, 0]]
        assert len(blue) >= 0.5 * fp.PlateRenderer.N_ANCHORS
        d = np.linalg.norm(blue[:, None, :] - rim[None], axis=-1).min(axis=1)
        assert np.median(d) < 0.003
        sil = camera.project(silhouette_points(st["position"], st["R"], st["dims"], "plate",
                                               camera.centre))
        r_, c_ = np.nonzero(cov > 0.05)
        assert c_.min() + x0 >= sil[:, 0].min() - 1.5 and c_.max() + x0 <= sil[:, 0].max() + 1.5
        assert r_.min() + y0 >= sil[:, 1].min() - 1.5 and r_.max() + y0 <= sil[:, 1].max() + 1.5


def test_flame_grows_detaches_flickers_at_its_tip_and_has_holes(setup):
    """The flame's size grows after ignition (below 0.5 of its full size at 0.1 s, above 0.9
    at 2 s) and falls with the pyrolysis; detached about a third of the time, when a gap of
    3-6 mm above the body holds no flame; with the detachment and sway held, the wake's tip
    moves many times more than its lower part and mostly at 8-15 Hz; the sheets have holes
    (more at a low burning rate) that move."""
    body = _renderer(setup, "front", seed=3)
    pr = body.plate
    st = _level(body_state(4, 0.8, 0.3, "flaming"))
    full = pr.flame_level(st, 5.0)
    assert pr.flame_level(st, 0.1) < 0.5 * full and pr.flame_level(st, 2.0) > 0.9 * full
    assert pr.flame_level(dict(st, glow=0.75), 5.0) < 0.7 * full
    assert pr.flame_level(dict(st, phase="glowing"), 5.0) == 0.0
    det = np.array([fp.detachment(pr.rnd, t)[0] for t in np.arange(0, 300, 0.1)])
    assert 0.2 < (det > 0.5).mean() < 0.45
    saved = pr.rnd
    pr.rnd = replace(saved, slow=np.full_like(saved.slow, 1.0))          # always detached
    plan = pr.plan(st, 3.0, 1.0)
    info = plan.flame
    assert 0.003 <= info["gap"] <= 0.006 + 1e-12
    z = plan.flame_pts[:, 2]
    lit = plan.flame_rgb.sum(axis=1) > 0
    assert not np.any(lit & (z > info["z_top"] + 0.002) & (z < info["z_wake"]))
    # Tip flicker: detachment off, sway and width fixed.
    pr.rnd = replace(saved, slow=np.full_like(saved.slow, 0.5) * [[0.0], [1], [1], [1], [1], [1]])
    times = np.arange(3.0, 5.0, 0.005)
    low, top = [], []
    for t in times:
        p = pr.plan(st, t, 1.0)
        wake = ~p.flame_low & (p.flame_rgb.sum(axis=1) > 0)
        zw = p.flame_pts[wake, 2]
        h = zw.max() - p.flame["z_wake"]
        low.append(zw[zw < p.flame["z_wake"] + 0.3 * h].mean())
        top.append(np.percentile(zw, 98))
    low, top = np.asarray(low), np.asarray(top)
    assert top.std() > 5.0 * low.std()
    x = top - top.mean()
    spec = np.abs(np.fft.rfft(x * np.hanning(len(x)))) ** 2
    freq = np.fft.rfftfreq(len(x), 0.005)
    assert spec[(freq >= 7.5) & (freq <= 15.5)].sum() > 0.6 * spec[freq > 2.0].sum()
    pr.rnd = saved
    u = np.linspace(0, 1, 64, endpoint=False)[:, None]
    tt = np.arange(0, 20, 0.01)[None, :]
    share = {lv: pr.holes(u, tt, lv).mean() for lv in (0.3, 0.9)}
    assert 0.03 < share[0.9] < share[0.3] < 0.3
    flips = np.abs(np.diff(pr.holes(u, tt, 0.5).astype(int), axis=1)).sum(axis=1)
    assert (flips >= 2).mean() > 0.5                      # holes open and close, place by place


def test_glowing_edges_hotter_and_redder_than_the_interior_then_ash(setup):
    """Glowing: the edge's emission (its temperature 900-1100 K by Planck) far above the
    interior's; in the picture the pixels at the silhouette's border are redder (R / G) and
    brighter in R than the interior's; the glow wanders at 0.5-2 Hz by a small amount; the ash
    skin lightens the interior as the char is consumed; near burnout the plate is dim and its
    light is mostly the ash's."""
    import cv2

    body = _renderer(setup, "front", seed=2)
    pr = body.plate
    # Standing on its side, its face towards the front camera.
    st = _level(body_state(3, 0.0, 0.7, "glowing"), R=np.array([[1.0, 0, 0], [0, 0, -1],
                                                                [0, 1, 0]]))
    m = plate_mesh(st["dims"])
    plan, (box, cov, refl, emit, _) = _layers(body, st, 6.0)
    edge, inner = m.edge_dist < 0.0015, m.edge_dist > 0.006
    assert plan.emit[edge, 0].mean() > 30.0 * max(plan.emit[inner, 0].mean(), 0.1)
    assert 900.0 <= fp.glow_temperature(0.0) and fp.glow_temperature(1.0) <= 1100.0
    # The glowing rim (3-6 mm) is sub-pixel here: the border is the outer 1.5 px of what the
    # plate covers by more than 0.3.
    solid = (cov > 0.3).astype(np.uint8)
    dist = cv2.distanceTransform(solid, cv2.DIST_L2, 3)
    border = (solid > 0) & (dist <= 1.5)
    middle = dist >= 0.6 * dist.max()
    assert border.sum() > 10 and middle.sum() > 5
    img = refl + emit                                    # BGR
    red = img[..., 2] / np.maximum(img[..., 1], 1.0)
    assert np.median(red[border]) > 1.5 * np.median(red[middle])
    assert np.median(img[..., 2][border]) > 1.3 * np.median(img[..., 2][middle])
    # The wander: the edge's light over 20 s.
    times = np.arange(0.0, 20.0, 0.05)
    series = np.array([pr.plan(st, t, 1.0).emit[edge, 0].mean() for t in times])
    assert series.std() < 0.4 * series.mean()
    x = series - series.mean()
    spec = np.abs(np.fft.rfft(x * np.hanning(len(x)))) ** 2
    freq = np.fft.rfftfreq(len(x), 0.05)
    assert spec[(freq >= 0.4) & (freq <= 2.2)].sum() > 0.8 * spec[freq > 0.2].sum()
    late = pr.plan(dict(st, glow=0.27), 6.0, 1.0)
    assert late.rgb[inner].mean() > 1.5 * plan.rgb[inner].mean()     # the ash skin
    assert late.emit[edge, 0].mean() < 0.15 * plan.emit[edge, 0].mean()
    ash = pr.plan(dict(st, glow=0.0, phase="burnout"), 6.0, 1.0)
    assert ash.emit.max() == 0.0 and ash.rgb.mean() > late.rgb.mean()


def test_smoke_bluish_while_flaming_and_yellow_brown_veiling_while_glowing(setup):
    """Flaming smoke is thin and bluish-grey; glowing smoke denser and yellow-brown, above the
    body, and where it lies over the body the picture moves towards the smoke's colour."""
    body = _renderer(setup, "left", seed=4)
    pr = body.plate
    fl = pr.plan(_level(body_state(3, 0.8, 0.4, "flaming")), 2.0, 1.0)
    gl_state = _level(body_state(3, 0.0, 0.7, "glowing"))
    gl = pr.plan(gl_state, 6.0, 1.0)
    assert fl.smoke_rgb[2] > fl.smoke_rgb[1] > fl.smoke_rgb[0]          # bluish-grey
    assert fl.smoke_k[2] > fl.smoke_k[0]
    assert gl.smoke_rgb[0] > gl.smoke_rgb[1] > gl.smoke_rgb[2]
    assert gl.smoke_k[2] > gl.smoke_k[1] > gl.smoke_k[0]
    assert gl.smoke_o.sum() > 5.0 * fl.smoke_o.sum()
    _, (box, cov, _, _, tau) = _layers(body, gl_state, 6.0)
    rows = np.nonzero(tau.max(axis=1) > 0.2 * tau.max())[0]
    v = body.camera.project(gl_state["position"][None])[0, 1] - box[1]
    assert np.median(rows) < v
    frame = body.scene.background(1.0).copy()
    clear = frame.copy()
    times = 6.0 + np.linspace(-0.006, 0.006, body.s.blur_samples)
    body.draw(frame, [gl_state] * len(times), times, 1.0, ghosts=False)
    clean = _renderer(setup, "left", seed=4)
    saved = fp._SMOKE
    fp._SMOKE = {k: (0.0, c, e) for k, (_, c, e) in saved.items()}
    try:
        clean.draw(clear, [gl_state] * len(times), times, 1.0, ghosts=False)
    finally:
        fp._SMOKE = saved
    x0, y0, x1, y1 = box
    veiled = (tau > 0.1) & (cov > 0.5)
    assert veiled.sum() > 3
    from fbtrack.synth.scene import led_irradiance

    irr = float(led_irradiance(body.tunnel, gl_state["position"][None])[0]) + 0.03
    smoke = gl.smoke_rgb[::-1] * 255.0 * irr
    a = frame[y0:y1, x0:x1][veiled].astype(float)
    c = clear[y0:y1, x0:x1][veiled].astype(float)
    assert np.mean(np.abs(a - smoke)) < np.mean(np.abs(c - smoke))


def test_camera_jpeg_is_applied_with_4_2_0_chroma(setup):
    """The sensor's JPEG step changes the frame and leaves its 8 x 8 blocks in it (on the empty
    section the steps across the blocks' borders are larger than within them, unlike in the
    same camera's frame without the JPEG); 1-px stripes of equal luma and opposite chroma lose
    their colour through the sensor (4:2:0: the chroma is averaged over 2 x 2 pixels) while a
    4:4:4 JPEG of the same quality keeps it, and 4-px stripes (2 px of the halved chroma) keep
    it through the sensor."""
    import cv2

    body = _renderer(setup, "front")
    bg = body.scene.background(1.0)
    jp = _renderer(setup, "front", led_ripple=0.0)
    raw = _renderer(setup, "front", led_ripple=0.0, jpeg_quality=0)
    a, b = jp.sensor.apply(bg.copy()).astype(float), raw.sensor.apply(bg.copy()).astype(float)
    assert np.abs(a - b).mean() > 0.3

    def blockiness(x: np.ndarray, axis: int) -> float:
        g = np.abs(np.diff(x, axis=axis)).mean(axis=(1 - axis, 2))   # step j | j + 1
        return float(g[7::8][:-1].mean() / np.delete(g, np.arange(7, len(g), 8)).mean())

    for axis in (0, 1):
        assert blockiness(a, axis) > 1.4 and blockiness(b, axis) < 1.15
    # Equal-luma stripes: Y the same, Cr alternating; the sensor on a 64 x 64 picture.
    from types import SimpleNamespace

    h, w = 64, 64
    small = SimpleNamespace(image_size=(w, h), fps=30.0, name="front")
    quiet = replace(appearance_for_preset("standard", "plate"), led_ripple=0.0, sensor_noise=0.0)
    yuv = np.zeros((h, w, 3), np.uint8)
    yuv[..., 0] = 120
    for width in (1, 4):
        stripe = (np.arange(w) // width) % 2 == 0
        yuv[..., 1] = np.where(stripe, 170, 86)[None, :]
        yuv[..., 2] = 128
        img = cv2.cvtColor(yuv, cv2.COLOR_YCrCb2BGR)
        sen = fp.PlateSensor(small, quiet, 5)
        sen.gains = np.ones(3, np.float32)
        out = sen.apply(img.copy())
        cr = cv2.cvtColor(out, cv2.COLOR_BGR2YCrCb)[8:-8, 8:-8, 1].astype(float)
        ref = cv2.cvtColor(fp.jpeg_roundtrip(img, sen.quality, "444"),
                           cv2.COLOR_BGR2YCrCb)[8:-8, 8:-8, 1].astype(float)
        sel = stripe[8:-8]
        contrast = cr[:, sel].mean() - cr[:, ~sel].mean()
        kept = ref[:, sel].mean() - ref[:, ~sel].mean()
        if width == 1:
            assert kept > 40.0 and abs(contrast) < 0.2 * kept
        else:
            assert contrast > 0.5 * kept


def test_bands_tint_and_noise_measured_on_the_empty_tunnel(setup):
    """Frames of the empty section through the camera: the rows' mean over the walls (relative
    to the same camera without the ripple: same noise draws) is a cosine of the stated spatial
    frequency (2.5 bands over the read-out) whose amplitude is the stated one, 2-3 % at the
    standard preset, moving between frames by the ripple's phase over a frame; the tint
    (green or magenta) is the stated gain ratio; the noise (before the JPEG) is mostly read
    noise with column offsets of the stated size."""
    body = _renderer(setup, "front")
    sen = body.sensor
    flat = _renderer(setup, "front", led_ripple=0.0).sensor
    bg = body.scene.background(1.0)
    grey = bg.mean(axis=2)
    h, w = grey.shape
    use = body.scene.aperture & (grey > 60) & (grey < 200)
    cols = use.sum(axis=0) > 0.3 * h
    assert 0.02 <= sen.band <= 0.03
    assert sen.band == pytest.approx(fp.band_amplitude(0.15, 1 / 60, sen.ripple_hz))
    r = np.arange(h)
    omega = 2 * np.pi * sen.ripple_hz * fp.READOUT_S / (h - 1)
    phases = []
    for k in range(4):
        a = sen.apply(bg.copy()).astype(float)
        b = flat.apply(bg.copy()).astype(float)
        ratio = a[:, cols].mean(axis=(1, 2)) / b[:, cols].mean(axis=(1, 2))
        rows = use[:, cols].mean(axis=1) > 0.8
        X = np.stack([np.cos(omega * r), np.sin(omega * r), np.ones(h)], 1)[rows]
        coef, *_ = np.linalg.lstsq(X, ratio[rows], rcond=None)
        amp = float(np.hypot(coef[0], coef[1]))
        assert amp == pytest.approx(sen.band, rel=0.15), (k, amp)
        phases.append(np.arctan2(-coef[1], coef[0]))
    step = np.angle(np.exp(1j * np.diff(phases)))
    want = np.angle(np.exp(1j * 2 * np.pi * sen.ripple_hz / sen.fps))
    np.testing.assert_allclose(step, want, atol=0.1)
    # The tint: green against red and blue.
    b = flat.apply(bg.copy()).astype(float)
    raw = bg.astype(float)
    gr = (b[..., 1][use].mean() / raw[..., 1][use].mean()) / (b[..., 2][use].mean()
                                                             / raw[..., 2][use].mean())
    assert gr == pytest.approx(sen.gains[1] / sen.gains[2], rel=0.01)
    assert 0.02 <= abs(sen.gains[1] - 1.0) <= 0.04
    # The noise before the JPEG: per pixel and per column, against the same camera noiseless.
    noisy = _renderer(setup, "front", led_ripple=0.0, jpeg_quality=0).sensor
    clean = _renderer(setup, "front", led_ripple=0.0, jpeg_quality=0, sensor_noise=0.0).sensor
    sigma = appearance_for_preset("standard", "plate").sensor_noise
    d = noisy.apply(bg.copy()).astype(float) - clean.apply(bg.copy()).astype(float)
    d = d[:, cols]
    u3 = use[:, cols]
    col_sd = ((d.mean(axis=2) * u3).sum(axis=0) / u3.sum(axis=0)).std()
    col_want = np.hypot(fp.COLUMN_FIXED_SHARE, fp.COLUMN_FRAME_SHARE) * sigma
    assert col_sd == pytest.approx(col_want, rel=0.3)
    px_sd = (d - d.mean(axis=0, keepdims=True))[use[:, cols]].std()
    x = raw[:, cols][use[:, cols]].mean()
    want = np.sqrt((fp.READ_SHARE * sigma) ** 2 + x * (fp.PHOTON_SHARE * sigma) ** 2 / 128.0)
    assert px_sd == pytest.approx(want, rel=0.2)
    assert (fp.READ_SHARE * sigma) ** 2 > 0.5 * want**2                 # mostly read noise


def test_sparks_short_lived_from_the_edge_while_flaming(setup):
    """An ember shed while flaming is drawn from the plate's edge for 0.08-0.25 s only; one
    first seen while the plate glows is not drawn."""
    from fbtrack.synth.physics import Ember

    et = np.linspace(0.0, 1.0, 241)
    for phase, drawn in (("flaming", True), ("glowing", False)):
        body = _renderer(setup, "front", seed=6)
        st = _level(body_state(1, 0.8 if drawn else 0.0, 0.5, phase))
        pos = st["position"] + np.outer(et, [0.0, 0.0, 1.0])
        ember = Ember(times=et, positions=pos, brightness=np.ones(241), size=0.002)
        frame = body.scene.background(1.0).copy()
        times = 0.02 + np.linspace(-0.006, 0.006, body.s.blur_samples)
        body.draw(frame, [st] * len(times), times, 1.0, ghosts=False)
        lit = []
        for t in np.arange(0.02, 0.5, 1 / 30):
            frame = np.zeros_like(frame)
            body.plate.draw_embers(frame, [ember], t + np.linspace(-0.008, 0.008, 6))
            lit.append(frame.max())
        flaming, offset, life, _ = body.plate._sparks[0]
        assert flaming == drawn and 0.08 <= life <= 0.25
        if drawn:
            assert max(lit) > 10
            seen = np.nonzero(np.array(lit) > 0)[0]
            assert seen.max() / 30 <= life + 0.04
            start = st["position"] + offset
            rim = plate_mesh(st["dims"]).rim @ st["R"].T + st["position"]
            assert np.linalg.norm(rim - start, axis=1).min() < 1e-9
        else:
            assert max(lit) == 0


def test_seeded_determinism_and_other_looks_untouched(setup):
    """One seed draws the same frame twice (camera included); another seed draws another
    brand; the twin keeps its own renderer and no camera; a burning plate partly or wholly off
    the image (hard preset, with reflections and embers) draws without error."""
    from fbtrack.synth.physics import Ember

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
    assert twin.plate is None and twin.sensor is None
    body = _renderer(setup, "front", preset="hard")
    cam = body.camera
    w, h = cam.image_size
    et = np.linspace(0.0, 1.0, 11)
    for uv in ([-3, h / 2], [w + 2, h / 2], [w / 2, -2], [w / 2, h + 3], [0.3, 0.2]):
        ray = cam.ray(np.array([uv], float))[0]
        p = cam.centre + ray * (2.2 / ray[1])
        st = dict(body_state(1, 0.8, 0.3, "flaming"), position=p)
        ember = Ember(times=et, positions=np.tile(p + [0, 0, 0.05], (11, 1)),
                      brightness=np.ones(11), size=0.002)
        frame = body.scene.background(1.0).copy()
        times = 0.3 + np.linspace(-0.006, 0.006, body.s.blur_samples)
        body.draw(frame, [st] * len(times), times, 1.0)
        body.draw_embers(frame, [ember], times)
        body.finish(frame)
