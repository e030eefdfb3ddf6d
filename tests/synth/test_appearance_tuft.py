"""The held-out ``tuft`` appearance (:mod:`fbtrack.synth.flames_tuft`), tested against its own
physical description (docs/twin.md, "tuft (HELD OUT)") and the truth, never against the
detector: a porous clump of stringybark fibres filling the run's box with the centre of mass of
its fibres' seeded densities at the truth's centre (not at its silhouette's centre), a flame
spreading from the ignited end whose base sits off that centre by the stated share of the
length and turns with the tuft, trailing downstream and flickering, partial extinction,
burnt-through fibres glowing as thin lines, a smouldering front with smoke that veils the char,
and a camera that shakes (measured from rendered frames of a static scene), steps its gain and
has a knee. It renders through ``fbtrack synth`` with its own codec setting."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from appearance_setup import DIMS, body_state, look_renderer

import fbtrack.synth.flames_tuft as ft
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
from fbtrack.synth.body_shapes import tuft_fibres
from fbtrack.synth.render import truth_columns

#: The scale of this module's rig (the `setup` fixture, tests/synth/conftest.py).
RIG_SCALE = 0.4
SIZES = (DIMS, np.array([0.1, 0.066, 0.046]), np.array([0.1, 0.04, 0.023]))


def _renderer(setup, cam: str, seed: int = 5, preset: str = "standard") -> BodyRenderer:
    return look_renderer(setup, "tuft", cam, seed, preset)


def _layers(body: BodyRenderer, state: dict, t: float = 0.3):
    plan = body.tuft.plan(state, t, 1.0)
    got = body.tuft.render_layers(plan, state, np.zeros(3), None, 6, body.scene.aperture.shape)
    assert got is not None
    return plan, got


def _level(state: dict, R=None, pos=(0.0, 0.0, 1.0)) -> dict:
    return dict(state, R=np.eye(3) if R is None else R, position=np.array(pos, float))


class _Shift:
    """Least-squares (Lucas-Kanade) shift d (du, dv) px of grey pictures against ``ref``
    (``img(u) ~ ref(u - d)``, small d), over the whole picture but an 8 px border."""

    def __init__(self, ref: np.ndarray) -> None:
        import cv2

        self.a = cv2.GaussianBlur(ref, (0, 0), 1.0)
        gx = (cv2.Sobel(self.a, cv2.CV_32F, 1, 0, ksize=3) / 8)[8:-8, 8:-8].ravel()
        gy = (cv2.Sobel(self.a, cv2.CV_32F, 0, 1, ksize=3) / 8)[8:-8, 8:-8].ravel()
        self.g = np.stack([gx, gy]).astype(float)
        self.A_inv = np.linalg.inv(self.g @ self.g.T)

    def __call__(self, img: np.ndarray) -> np.ndarray:
        import cv2

        dt = (cv2.GaussianBlur(img, (0, 0), 1.0) - self.a)[8:-8, 8:-8].ravel().astype(float)
        return -self.A_inv @ (self.g @ dt)


def test_registered_and_no_longer_held_out():
    # Reported on once (commit 4015845), then the estimator changed on seeing it: tuning.
    assert HELD_OUT_APPEARANCE == "twig"  # plate, the look written after it, reported on too
    assert parse_appearance("tuft") == ("tuft", "tuft")
    for bad in ("tuft/slab", "twin/tuft", "lifted/tuft"):
        with pytest.raises(InputError, match="tuft"):
            parse_appearance(bad)
    with pytest.raises(InputError, match="tuft"):
        AppearanceSettings(flame_model="tuft", body_shape="slab")
    others = {appearance_for_preset("standard", a).encoder_preset
              for a in ("twin", "soot", "ribbon", "quill", "lifted")}
    for preset in ("easy", "standard", "hard"):
        app = appearance_for_preset(preset, "tuft")
        base = appearance_for_preset(preset)
        assert (app.flame_model, app.body_shape) == ("tuft", "tuft")
        assert app.crf == base.crf + 5 and app.encoder_preset == "fast"
        assert app.gop_seconds == 2.0 and base.gop_seconds == 0.0
        assert app.encoder_preset not in others
    assert appearance_for_preset("reference", "tuft").flame_model == "twin"


def test_synth_cli_renders(tmp_path):
    """``fbtrack synth --appearance tuft`` (tiny): three videos with a frame per truth row,
    x264 ``fast`` (subme 6) at its CRF with a key frame every 60 frames (2 s), and the truth's
    u, v the body's centre (truth/flight.npz) projected through the true cameras."""
    import av

    from fbtrack.cli import main

    out = tmp_path / "run"
    assert main(["synth", str(out), "--preset", "standard", "--seconds", "0.3", "--scale",
                 "0.1", "--seed", "3", "--appearance", "tuft", "-q"]) == 0
    rig = load_rig(out / "truth" / "rig.toml")
    flight = np.load(out / "truth" / "flight.npz")
    crf = appearance_for_preset("standard", "tuft").crf
    for cam in ("front", "left", "top"):
        truth = pd.read_csv(out / "truth" / f"{cam}.csv")
        assert list(truth.columns) == truth_columns()
        video = out / "videos" / f"{cam}.mp4"
        with av.open(str(video)) as box:
            frames = list(box.decode(video=0))
        assert len(frames) == len(truth)
        assert [k for k, f in enumerate(frames) if f.key_frame] == list(range(0, len(truth), 60))
        sei = video.read_bytes()
        assert b"subme=6" in sei and f"crf={crf}.0".encode() in sei and b"keyint=60" in sei
        seen = truth[truth["visible"]]
        assert len(seen) > 3
        pos = np.stack([np.interp(seen["time"], flight["times"], flight["position"][:, i])
                        for i in range(3)], axis=1)
        np.testing.assert_allclose(rig[cam].project(pos), seen[["u", "v"]].to_numpy(),
                                   atol=1e-3)


def test_tuft_geometry():
    """Fibre centrelines filling the box exactly; the centre of mass of the fibres' seeded
    densities at the origin (so, turned and moved with the body, at the truth's centre, to
    1e-9), away from the box's (silhouette's) centre; loose fibres protruding from the clump;
    the same tuft for the same proportions, scaled."""
    rng = np.random.default_rng(2)
    for dims in SIZES:
        f = tuft_fibres(dims)
        np.testing.assert_allclose(np.ptp(f.points, axis=(0, 1)), dims, rtol=1e-9)
        np.testing.assert_allclose(f.centre_of_mass(), 0.0, atol=1e-12)
        st = body_state(int(rng.integers(100)), 0.0, 0.5, "glowing", dims)
        pts = st["position"] + f.points @ st["R"].T
        mass = f.segment_mass()
        mid = 0.5 * (pts[:, 1:] + pts[:, :-1])
        com = (mass[..., None] * mid).sum(axis=(0, 1)) / mass.sum()
        np.testing.assert_allclose(com, st["position"], atol=1e-9)
        lo, hi = f.points.min(axis=(0, 1)), f.points.max(axis=(0, 1))
        assert np.abs(0.5 * (lo + hi) / dims).max() > 0.03
        assert 100 <= len(f.radius) <= 130 and 22 <= f.loose.sum() <= 33
        main = f.points[~f.loose]
        out = ((f.points[f.loose] < main.min(axis=(0, 1)) - 1e-9)
               | (f.points[f.loose] > main.max(axis=(0, 1)) + 1e-9)).any(axis=-1)
        assert out.any()
    np.testing.assert_allclose(tuft_fibres(0.7 * DIMS).points, 0.7 * tuft_fibres(DIMS).points,
                               atol=1e-12)


@pytest.mark.parametrize("cam", ["front", "left"])
def test_drawn_tuft_is_porous_and_where_the_truth_says(setup, cam):
    """Glowing: the drawn tuft lies in the truth's silhouette box, touching its sides, and is
    porous and irregular: its coverage fills less than 0.85 of the convex hull of its pixels,
    and some pixels inside it are nearly see-through (coverage under 0.3)."""
    import cv2

    body = _renderer(setup, cam)
    camera = body.camera
    for seed in range(3):
        st = body_state(seed, 0.0, 0.6, "glowing")
        _, (box, cov, _, _, _) = _layers(body, st)
        sil = camera.project(silhouette_points(st["position"], st["R"], st["dims"], "tuft",
                                               camera.centre))
        rows, cols = np.nonzero(cov > 0.05)
        cols, rows = cols + box[0], rows + box[1]
        assert cols.min() >= sil[:, 0].min() - 1.5 and cols.max() <= sil[:, 0].max() + 1.5
        assert rows.min() >= sil[:, 1].min() - 1.5 and rows.max() <= sil[:, 1].max() + 1.5
        assert cols.min() <= sil[:, 0].min() + 1.5 and cols.max() >= sil[:, 0].max() - 1.5
        hull = cv2.convexHull(np.stack([cols, rows], 1).astype(np.int32))
        mask = np.zeros(body.scene.aperture.shape, np.uint8)
        cv2.fillConvexPoly(mask, hull, 1)
        inside = mask[box[1]:box[3], box[0]:box[2]] > 0
        assert cov[inside].sum() < 0.85 * inside.sum()
        assert (cov[inside] < 0.3).mean() > 0.05


def test_flame_spreads_and_its_base_sits_off_the_centre_of_mass(setup):
    """The band: lit at the ignited end (the first 0.12) at insertion, spreading to the other
    end in t_spread (1-3 s); burnt out from the ignited end t_burn (2-4 s) behind the front,
    down to the last band_min (0.3-0.4). The flame's base (the alight fibres' centroid) lies
    0.35-0.5 L from the centre of mass at insertion, towards the ignited end, and 0.2-0.35 L
    on the other side once the band has narrowed; it turns and moves with the tuft."""
    for seed in range(6):
        body = _renderer(setup, "front", seed=seed)
        rnd = body.tuft.rnd
        assert 1.0 <= rnd.t_spread <= 3.0 and 2.0 <= rnd.t_burn <= 4.0
        assert 0.3 <= rnd.band_min <= 0.4
        assert ft.burning_band(rnd, 0.0) == (0.0, pytest.approx(0.12))
        assert ft.burning_band(rnd, rnd.t_spread)[1] == pytest.approx(1.0)
        late = rnd.t_spread + rnd.t_burn + 0.5
        assert ft.burning_band(rnd, late) == (pytest.approx(1.0 - rnd.band_min), 1.0)
        for dims in SIZES:
            st = _level(body_state(1, 0.8, 0.4, "flaming", dims), pos=(0.0, 0.0, 0.0))
            early = body.tuft.plan(st, 0.0, 1.0).base[0] / dims[0]
            after = body.tuft.plan(st, late, 1.0).base[0] / dims[0]
            assert 0.35 <= abs(early) <= 0.5, (seed, early)
            assert 0.2 <= abs(after) <= 0.35, (seed, after)
            assert np.sign(early) == -np.sign(after)
    body = _renderer(setup, "front", seed=2)
    st0 = _level(body_state(1, 0.8, 0.4, "flaming"), pos=(0.0, 0.0, 0.0))
    b0 = body.tuft.plan(st0, 0.5, 1.0).base
    for k in range(3):
        st = body_state(10 + k, 0.8, 0.4, "flaming")
        np.testing.assert_allclose(body.tuft.plan(st, 0.5, 1.0).base,
                                   st["position"] + st["R"] @ b0, atol=1e-9)


@pytest.mark.parametrize("cam", ["front", "left"])
def test_flame_trails_downstream_from_its_base(setup, cam):
    """Flaming: every flame sample lies above (downstream of) the lowest alight fibre, the
    luminous flame (R above 10 % of its peak) rises above the body's top in the picture, and
    its lowest luminous rows are centred on the base's projection (off the truth's centre)."""
    body = _renderer(setup, cam, seed=2)
    camera = body.camera
    k = camera.pixels_per_metre(np.array([0.0, 0.0, 1.0]))
    for t in (0.05, 1.0):
        st = _level(body_state(1, 0.9, 0.4, "flaming"))
        plan, (box, cov, _, emit, _) = _layers(body, st, t)
        alight = body.tuft.alight(st["dims"], t, 0.9)
        pts = tuft_fibres(st["dims"]).points
        z_low = (0.5 * (pts[:, 1:, 2] + pts[:, :-1, 2]))[alight].min() + 1.0
        assert plan.flame_pts[:, 2].min() >= z_low - 1e-9
        red = emit[..., 2]
        rows, cols = np.nonzero(red > 0.1 * red.max())
        top = camera.project(plan.a)[:, 1].min()
        assert rows.min() + box[1] < top - 0.02 * k          # >= 2 cm above the body's top
        low = rows > np.percentile(rows, 85)
        u_base = camera.project(plan.base[None])[0, 0]
        u_com = camera.project(st["position"][None])[0, 0]
        got = (red[rows[low], cols[low]] * (cols[low] + box[0])).sum() / red[rows[low],
                                                                              cols[low]].sum()
        if cam == "front" and t < 0.1:                       # the tuft's x along the image u
            assert abs(u_base - u_com) > 0.3 * DIMS[0] * k
        assert abs(got - u_base) < max(0.1 * DIMS[0] * k, 1.5)


def test_flame_flickers_and_goes_out_in_parts(setup):
    """The flame's luminous height over 2 s (200 Hz, fibres kept alight) has most of its
    fluctuation (above 2 Hz) in the tongues' 6-12 Hz band; partial extinction: fewer of the
    band's fibres are alight at a low burning rate, and fibres go out and re-light over time."""
    body = _renderer(setup, "front", seed=3)
    tr = body.tuft
    st = _level(body_state(4, 0.8, 0.3, "flaming"))
    # The tongues alone: the band settled (after t_spread + t_burn), no fibre going out.
    saved = tr.rnd
    tr.rnd = replace(saved, lit_slow=np.full_like(saved.lit_slow, 0.5))
    t0 = saved.t_spread + saved.t_burn + 0.1
    times = np.arange(t0, t0 + 2.0, 0.005)
    top = []
    for t in times:
        plan = tr.plan(st, t, 1.0)
        lum = plan.flame_rgb.sum(axis=1)
        top.append(np.average(plan.flame_pts[:, 2], weights=lum))
    top = np.asarray(top) - np.mean(top)
    spec = np.abs(np.fft.rfft(top * np.hanning(len(top)))) ** 2
    freq = np.fft.rfftfreq(len(top), 0.005)
    band = (freq >= 5.5) & (freq <= 12.5)
    assert spec[band].sum() > 0.6 * spec[freq > 2.0].sum()
    tr.rnd = saved
    s = tr.fibre_s(st["dims"])
    s_b, s_f = ft.burning_band(tr.rnd, 2.5)
    in_band = (s >= s_b) & (s <= s_f)
    share = {lv: tr.alight(st["dims"], 2.5, lv).sum() / in_band.sum() for lv in (0.2, 0.5, 0.9)}
    assert share[0.2] < share[0.5] < share[0.9] < 1.0 and share[0.2] > 0.1
    states = np.array([tr.alight(st["dims"], t, 0.5).any(axis=1) for t in np.arange(2, 12, 0.1)])
    flips = np.abs(np.diff(states.astype(int), axis=0)).sum(axis=0)
    assert (flips >= 2).sum() >= 5                       # out and re-lit, fibre by fibre


def test_burnt_fibres_glow_as_thin_lines(setup):
    """Flaming, after the first fibres burnt through: the fibres behind the band glow
    (red-orange: R over 3 x G) and are drawn at 0.6 of their radius. Before the front reaches
    them the fibres are fresh: no emission, several times lighter than the char behind the
    front."""
    body = _renderer(setup, "front", seed=1)
    tr = body.tuft
    st = _level(body_state(2, 0.0, 0.6, "flaming"))   # flame level 0: no flame light
    f = tuft_fibres(st["dims"])
    s = tr.fibre_s(st["dims"]).reshape(-1)
    r0 = np.repeat(f.radius, s.size // len(f.radius))
    t = tr.rnd.t_burn + 0.2
    plan = tr.plan(st, t, 0.0)                   # LEDs off: emission and 3 % ambient light
    burnt = s < ft.burning_band(tr.rnd, t)[0]
    assert burnt.sum() > 20
    glow = plan.rgb[burnt]
    assert np.median(glow[:, 0]) > 3.0 * np.median(glow[:, 1]) and np.median(glow[:, 0]) > 30
    np.testing.assert_allclose(plan.radius[burnt], 0.6 * r0[burnt])
    t = 0.4 * tr.rnd.t_spread
    s_b, s_f = ft.burning_band(tr.rnd, t)
    ahead, charred = s > s_f, (s >= s_b) & (s < s_f - 0.15)
    assert ahead.sum() > 20 and charred.sum() > 20
    assert tr.plan(st, t, 0.0).rgb[ahead].max() < 5.0
    lit = tr.plan(st, t, 1.0).rgb
    assert np.median(lit[ahead]) > 3.0 * np.median(lit[charred])


def test_smouldering_front_ash_and_smoke(setup):
    """Glowing: the front moves from the ignited end (glow 0.8) to the other (glow 0.25);
    the glow is at the front, grey-white ash behind it (lighter than the char ahead); smoke
    rises from the front (above it) and veils what is behind it: where it lies over the body
    the composite moves towards the smoke's colour."""
    assert ft.smoulder_front(0.8) == pytest.approx(0.0)
    assert ft.smoulder_front(0.25) == pytest.approx(1.0)
    assert ft.smoulder_front(0.6) < ft.smoulder_front(0.4)
    body = _renderer(setup, "left", seed=4)
    tr = body.tuft
    st = _level(body_state(3, 0.0, 0.6, "glowing"))
    plan, (box, cov, col, _, tau) = _layers(body, st)
    s = tr.fibre_s(st["dims"]).reshape(-1)
    front = ft.smoulder_front(0.6)
    dark = tr.plan(st, 0.3, 0.0).rgb[:, 0]
    near = np.abs(s - front) < 0.05
    assert dark[near].mean() > 10.0 * dark[np.abs(s - front) > 0.2].mean()
    behind, ahead = s < front - 0.15, s > front + 0.15
    assert plan.rgb[behind].mean() > 3.0 * plan.rgb[ahead & (dark < 1)].mean()
    assert len(plan.smoke_pts) and tau.max() > 0.05
    pts = tuft_fibres(st["dims"]).points
    mid_z = (0.5 * (pts[:, 1:, 2] + pts[:, :-1, 2])).reshape(-1) + 1.0
    assert plan.smoke_pts[:, 2].min() >= mid_z[np.abs(s - front) < ft._FRONT_HALF].min() - 1e-9
    rows = np.nonzero(tau.max(axis=1) > 0.2 * tau.max())[0]
    v_com = body.camera.project(st["position"][None])[0, 1] - box[1]
    assert np.median(rows) < v_com                            # the smoke is above
    frame = body.scene.background(1.0).copy()
    clear = frame.copy()
    times = 0.3 + np.linspace(-0.006, 0.006, body.s.blur_samples)
    body.draw(frame, [st] * len(times), times, 1.0, ghosts=False)
    saved = ft._SMOKE_TAU
    ft._SMOKE_TAU = 0.0
    try:
        body.tuft.draw(clear, [st] * len(times), times, 1.0, ghosts=False)
    finally:
        ft._SMOKE_TAU = saved
    x0, y0, x1, y1 = box
    veiled = (tau > 0.1) & (cov > 0.5)
    assert veiled.sum() > 3
    a = frame[y0:y1, x0:x1][veiled].astype(float)
    b = clear[y0:y1, x0:x1][veiled].astype(float)
    from fbtrack.synth.scene import led_irradiance

    irr = float(led_irradiance(body.tunnel, st["position"][None])[0]) + 0.03
    smoke = ft._SMOKE_ALBEDO * 255.0 * irr
    assert np.mean(np.abs(a - smoke)) < np.mean(np.abs(b - smoke))


def test_shake_measured_from_frames_of_a_static_scene(setup):
    """A static scene (the empty section) through the camera: each frame's picture is moved by
    the mean of the shake's path over its exposure (measured to 0.05 px); over 2 s it moves by
    at most the stated peak (jitter 0.3-1.0 px plus sway 0.3-1.0 px per axis at full
    resolution, times the image's scale) and by more than 0.1 of it; the jitter's modes lie in
    20-60 Hz; the cameras shake differently; the auto-gain holds (a still picture)."""
    import cv2

    tunnel, rig, scenes = setup
    paths = {}
    for cam in ("front", "left"):
        body = _renderer(setup, cam)
        sen = body.sensor
        scale = sen.size[0] / ft.FULL_WIDTH
        modes = sen.modes
        assert np.all((modes.jitter_f >= 20.0) & (modes.jitter_f <= 60.0))
        assert 0.3 * scale - 1e-12 <= modes.jitter_amp.sum() <= 1.0 * scale + 1e-12
        assert np.all((modes.sway_amp.sum(axis=1) >= 0.3 * scale - 1e-12)
                      & (modes.sway_amp.sum(axis=1) <= 1.0 * scale + 1e-12))
        peak = (1.0 + np.sqrt(2.0)) * scale
        dense = np.linalg.norm(modes.displacement(np.arange(0.0, 20.0, 0.0005)), axis=1)
        assert 0.3 * scale <= dense.max() <= peak
        spec = np.abs(np.fft.rfft(modes.displacement(np.arange(0, 4, 0.0005))[:, 0])) ** 2
        freq = np.fft.rfftfreq(8000, 0.0005)
        f_top = freq[2 + np.argmax(spec[2:] * (freq[2:] > 10))]
        assert 20.0 <= f_top <= 60.0
        bg = body.scene.background(1.0)
        shift = _Shift(cv2.LUT(bg, sen._lut()).astype(np.float32).mean(axis=2))
        got, want = [], []
        for k in range(60):
            got.append(shift(sen.apply(bg.copy()).astype(np.float32).mean(axis=2)))
            want.append(sen.shake_path(k).mean(axis=0))
        got, want = np.array(got), np.array(want)
        assert np.abs(got - want).max() < 0.05
        amp = np.linalg.norm(got, axis=1).max()
        assert 0.1 * peak < amp < peak + 0.05
        assert set(sen.gain_log) == {0.0}
        paths[cam] = want
    assert np.abs(paths["front"] - paths["left"]).max() > 0.05


def test_shake_kernel_moves_and_blurs():
    """The kernel of a still camera is the identity; of a displacement d it moves the picture
    by d (its centroid sits at -d from the centre, for filter2D's correlation); of a path it
    is the path's spread, normalised."""
    k0 = ft.shake_kernel(np.zeros((8, 2)))
    assert k0.shape == (3, 3) and k0[1, 1] == pytest.approx(1.0)
    path = np.array([[0.4, -0.2], [0.9, 0.1], [-0.3, 0.6]])
    k = ft.shake_kernel(path)
    r = k.shape[0] // 2
    Y, X = np.mgrid[0:k.shape[0], 0:k.shape[1]]
    assert k.sum() == pytest.approx(1.0)
    assert (k * X).sum() - r == pytest.approx(-path[:, 0].mean(), abs=1e-6)
    assert (k * Y).sum() - r == pytest.approx(-path[:, 1].mean(), abs=1e-6)


def test_auto_gain_steps(setup):
    """A bright region (4 x white) appearing in the metered centre makes the gain step down,
    0.3 dB at a time, at least 0.3 s apart, until the level is back within +-2 % of its
    target; the picture's level steps with it by 10^(-0.3/20); when the region goes, the gain
    steps back up to where it was; in the dark it climbs to +1.8 dB and stops."""
    body = _renderer(setup, "front")
    sen = body.sensor
    sen.modes = replace(sen.modes, jitter_amp=np.zeros(2), sway_amp=np.zeros((2, 3)))
    w, h = sen.size
    bg = body.scene.background(1.0)
    box = (w // 2 - 40, h // 2 - 40, w // 2 + 40, h // 2 + 40)
    grey = bg.mean(axis=2)
    plain = (grey > 30) & (grey < 170)
    plain[box[1]:box[3], box[0]:box[2]] = False
    levels = []
    for k in range(150):
        frame = bg.copy()
        if 20 <= k < 80:
            sen.write(frame, box, np.full((80, 80, 3), 4 * 255.0, np.float32))
        out = sen.apply(frame)
        levels.append(out[plain].astype(float).mean())
    g = np.array(sen.gain_log)
    steps = np.nonzero(np.diff(g))[0] + 1
    assert len(steps) >= 4
    np.testing.assert_allclose(np.abs(np.diff(g)[steps - 1]), ft.GAIN_STEP_DB)
    assert np.all(np.diff(steps) >= ft.AGC_MIN_INTERVAL * 30 - 1e-9)
    assert g[:20].max() == 0.0 and g[20:80].min() < 0.0 and g[-1] == 0.0
    down = [s for s in steps if 20 < s < 80]
    assert len(down) >= 2 and np.all(np.diff(g)[np.array(down) - 1] < 0)
    for s in down:
        assert levels[s] / levels[s - 1] == pytest.approx(10 ** (-0.3 / 20), rel=0.01)
    dark = np.zeros_like(bg)
    for _ in range(80):
        sen.apply(dark.copy())
    assert sen.gain_log[-1] == pytest.approx(ft.GAIN_LIMIT_DB)
    assert max(sen.gain_log) == pytest.approx(ft.GAIN_LIMIT_DB)


def test_knee():
    """Linear to 85 % of white, slope 0.2 above, 255 from 1.6 x white."""
    assert ft.knee(100.0) == pytest.approx(100.0)
    assert ft.knee(216.75) == pytest.approx(216.75)
    assert ft.knee(255.0) == pytest.approx(216.75 + 0.2 * 38.25)
    assert ft.knee(1.6 * 255.0) == pytest.approx(255.0) and ft.knee(2000.0) == 255.0
    x = np.linspace(0, 400, 401)
    assert np.all(np.diff(ft.knee(x)) > 0)


def test_seeded_determinism(setup):
    """One seed draws the same frame twice; another seed draws another brand."""
    def draw(seed):
        body = _renderer(setup, "left", seed=seed)
        st = body_state(5, 0.8, 0.5, "flaming")
        frame = body.scene.background(1.0).copy()
        times = 0.5 + np.linspace(-0.006, 0.006, body.s.blur_samples)
        body.draw(frame, [st] * len(times), times, 1.0)
        body.finish(frame)
        return frame.astype(int)

    a, b, c = draw(8), draw(8), draw(9)
    assert np.array_equal(a, b)
    assert np.abs(a - c).max() > 20


def test_other_looks_have_no_tuft_machinery_and_edges_draw(setup):
    """The twin and lifted keep their renderers and cameras; a burning tuft partly or wholly
    off the image (with reflections and embers) draws without error."""
    from fbtrack.synth.physics import Ember

    tunnel, rig, scenes = setup
    twin = BodyRenderer(rig["front"], tunnel, scenes["front"], appearance_for_preset("standard"),
                        "slab", 5)
    assert twin.tuft is None and twin.sensor is None
    lifted = BodyRenderer(rig["front"], tunnel, scenes["front"],
                          appearance_for_preset("standard", "lifted"), "slab", 5)
    assert lifted.tuft is None and not isinstance(lifted.sensor, ft.TuftSensor)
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
