"""The held-out ``soot`` appearance (issue 12, :mod:`fbtrack.synth.flames_soot`): it renders
through ``fbtrack synth``, its colours follow Planck's law at the emitters' temperatures, its
smoke dims what lies behind it and is lit from one side, its flake body lies in the truth's box,
its camera effects (rolling shutter, auto-exposure) do what they say, and it is seeded."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from appearance_setup import DIMS, body_state, look_renderer

import fbtrack.synth.flames_soot as fs
from fbtrack.errors import InputError
from fbtrack.models import load_rig
from fbtrack.synth.appearance import (
    HELD_OUT_APPEARANCE,
    BodyRenderer,
    appearance_for_preset,
    parse_appearance,
    silhouette_points,
)
from fbtrack.synth.render import truth_columns


def _renderer(setup, cam: str, seed: int = 5, **changes) -> BodyRenderer:
    return look_renderer(setup, "soot", cam, seed, **changes)


def _draw(body: BodyRenderer, state: dict, light: float = 1.0, t: float = 0.3,
          frame: np.ndarray | None = None, velocity=(0.0, 0.0, 0.0)) -> np.ndarray:
    n = body.s.blur_samples
    times = t + np.linspace(-0.006, 0.006, n)
    states = [dict(state, position=state["position"] + np.asarray(velocity) * (tt - t))
              for tt in times]
    if frame is None:
        frame = body.scene.background(light).copy()
    body.draw(frame, states, times, light, ghosts=False)
    return frame


def test_registered_as_the_held_out_appearance():
    assert HELD_OUT_APPEARANCE == "twig"  # soot, ribbon, quill, lifted, tuft, plate: tuning
    assert parse_appearance("soot") == ("soot", "flake")
    assert parse_appearance("soot/slab") == ("soot", "slab")
    with pytest.raises(InputError, match="flake"):
        parse_appearance("plume/flake")
    app = appearance_for_preset("standard", "soot")
    assert app.crf == appearance_for_preset("standard", "plume").crf + 6
    # The reference sphere keeps its painted look.
    assert appearance_for_preset("reference", "soot").flame_model == "twin"


def test_synth_cli_renders_the_appearance(tmp_path):
    """``fbtrack synth --appearance soot`` on a tiny scene: three videos with a frame per truth
    row, the truth's columns as always, and its u, v the body's centre (truth/flight.npz)
    projected through the true cameras (truth/rig.toml): the truth does not depend on the
    look."""
    import av

    from fbtrack.cli import main

    out = tmp_path / "soot"
    assert main(["synth", str(out), "--preset", "standard", "--seconds", "0.4", "--scale",
                 "0.1", "--seed", "3", "--appearance", "soot", "-q"]) == 0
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


def _planck_rgb(T: float) -> np.ndarray:
    """Planck's law through the module's camera response, integrated here independently
    (1 nm steps, Simpson), relative to the white reference's channels."""
    from scipy.integrate import simpson

    lam = np.arange(380.0, 801.0, 1.0)
    h, c, k = 6.62607015e-34, 2.99792458e8, 1.380649e-23
    L = lam * 1e-9
    B = 2 * h * c**2 / L**5 / np.expm1(h * c / (L * k * T))
    resp = fs.camera_response(lam)
    return simpson(resp * B, x=L, axis=1)


def test_blackbody_colours_follow_plancks_law():
    """The channel values are Planck's law through the camera (an independent integration
    gives the same channel ratios within 1 %); at 800-1550 K R > G > B, and hotter is whiter."""
    ratios_prev = None
    for T in (800.0, 950.0, 1100.0, 1300.0, 1500.0):
        rgb = fs.blackbody_rgb(T)
        ref = _planck_rgb(T) / fs._white_reference()
        np.testing.assert_allclose(rgb / rgb[0], ref / ref[0], rtol=0.01)
        assert rgb[0] > rgb[1] > rgb[2] > 0
        ratios = rgb[1:] / rgb[0]
        if ratios_prev is not None:
            assert np.all(ratios > ratios_prev)
        ratios_prev = ratios
    # White balance to the LEDs: a blackbody at their colour temperature is grey.
    grey = fs.blackbody_rgb(fs.LED_CCT)
    np.testing.assert_allclose(grey / grey[1], 1.0, rtol=2e-3)
    # Draper point (~798 K): a blackbody there is barely visible at the twin's exposure, and
    # 1000 K reads R ~ 140 (the exposure's calibration, LED_LUX).
    assert fs.blackbody_rgb(798.0)[0] < 1.0
    assert 100 < fs.blackbody_rgb(1000.0)[0] < 180


def test_flame_pixels_have_the_colour_of_their_temperature(setup, monkeypatch):
    """An isothermal, optically thin soot flame at 1250 K drawn on a black frame: its pixels'
    G/R and B/R are Planck's at 1250 K times soot's spectral absorption (~1/lambda); the real
    flame's unsaturated pixels lie between Planck's at 950 K and at 1550 K."""
    real = fs._flame_field

    def isothermal(X, fr, rnd):
        kappa, _ = real(X, fr, rnd)
        return (kappa * 5e-3).astype(np.float32), np.full(len(X), 1250.0, np.float32)

    black = np.zeros((*setup[2]["front"].aperture.shape, 3), np.uint8)
    st = body_state(1, 0.8, 0.0, "flaming")
    monkeypatch.setattr(fs, "_flame_field", isothermal)
    body = _renderer(setup, "front", ember_gain=0.0)
    frame = _draw(body, st, light=0.0, frame=black.copy()).astype(float)
    # The body (lit only by the flame, glow 0) must not count: take pixels above it.
    uv = body.camera.project(st["position"][None])[0]
    k = body.camera.pixels_per_metre(st["position"])
    rows = np.arange(frame.shape[0])[:, None] < uv[1] - 0.07 * k
    sel = rows & (frame[..., 2] > 60) & (frame[..., 2] < 250)
    assert sel.sum() > 20
    bgr = frame[sel]
    want = fs.blackbody_rgb(1250.0) * fs.soot_channel_factors()
    g_r, b_r = bgr[:, 1].sum() / bgr[:, 2].sum(), bgr[:, 0].sum() / bgr[:, 2].sum()
    assert g_r == pytest.approx(want[1] / want[0], rel=0.04)
    assert b_r == pytest.approx(want[2] / want[0], rel=0.25, abs=0.004)   # B is a few DN
    # The real temperature field: unsaturated flame pixels between the 950 K and 1550 K loci.
    monkeypatch.setattr(fs, "_flame_field", real)
    body = _renderer(setup, "front", ember_gain=0.0)
    frame = _draw(body, st, light=0.0, frame=black.copy()).astype(float)
    sel = rows & (frame.max(axis=2) < 250) & (frame[..., 2] > 40)
    assert sel.sum() > 10
    bgr = frame[sel]
    lo = fs.blackbody_rgb(950.0) * fs.soot_channel_factors()
    hi = fs.blackbody_rgb(1550.0) * fs.soot_channel_factors()
    g_r = (bgr[:, 1] + 0.5) / bgr[:, 2]
    assert np.all(bgr[:, 2] >= bgr[:, 1]) and np.all(bgr[:, 1] >= bgr[:, 0])
    assert np.all(g_r > 0.9 * lo[1] / lo[0]) and np.all(g_r < 1.1 * hi[1] / hi[0] + 0.02)


def test_smoke_dims_what_is_behind_it(setup, monkeypatch):
    """Above the flame tip the smoke column darkens the lit wall (with and without smoke on one
    frame); without smoke the wall there is untouched."""
    st = body_state(2, 0.9, 0.3, "flaming")
    real = fs._frame_scene

    def no_smoke(*args, **kwargs):
        fr = real(*args, **kwargs)
        fr.tau_smoke = 0.0
        return fr

    with_smoke = _draw(_renderer(setup, "left", ember_gain=0.0), st).astype(float)
    monkeypatch.setattr(fs, "_frame_scene", no_smoke)
    body = _renderer(setup, "left", ember_gain=0.0)
    without = _draw(body, st).astype(float)
    bg = body.scene.background(1.0).astype(float)
    fr = real(st, 0.3, body.s, body.soot.rnd, 1.0, body._led_dirs(st["position"]))
    cam = body.camera
    top = st["position"] + [0.0, 0.0, fr.L_f + 0.03]
    up = st["position"] + [0.0, 0.0, fr.L_f + 0.15]
    (u0, v0), (_, v1) = cam.project(np.array([top, up]))
    k = cam.pixels_per_metre(top)
    win = (slice(int(v1), int(v0)), slice(int(u0 - 0.05 * k), int(u0 + 0.05 * k) + 1))
    lum_with = with_smoke[win].mean(axis=2)
    lum_without = without[win].mean(axis=2)
    assert np.abs(lum_without - bg[win].mean(axis=2)).max() <= 1.0
    # The column's darkest pixel in each row is at least 25 % darker than the wall, and no
    # pixel gets brighter than the wall by more than the LEDs' single scattering allows.
    ratio = lum_with / np.maximum(lum_without, 1.0)
    assert np.median(ratio.min(axis=1)) < 0.75
    assert (lum_with - lum_without).max() < 10.0


def test_smoke_lit_from_one_side_with_its_own_shadow():
    """The closed-form optical depth through the Gaussian column equals the numerical integral
    along the LED's path; the side towards a forward-scattering LED is brighter."""
    from scipy.integrate import quad

    fr = fs._Frame(p=np.zeros(3), R=np.eye(3), dims=DIMS, t=0.0, fl=1.0, glow=0.0,
                   phase="flaming", irr=1.0,
                   led_dirs=np.array([[np.sqrt(0.5), np.sqrt(0.5), 0.0]]), h_b=0.02, r_b=0.03,
                   a_xy=np.array([0.03, 0.03]), L_f=0.1, tau_flame=2.0, smoke_z0=0.06,
                   smoke_len=0.35, smoke_sig0=0.015, tau_smoke=1.5, smoke_albedo=0.25,
                   box_lo=-np.ones(3), box_hi=np.ones(3))
    sig, axial = 0.015, 60.0
    lh = np.array([np.sqrt(0.5), np.sqrt(0.5)])
    for off in ([0.0, 0.0], [0.01, -0.004], [-0.02, 0.01]):
        off = np.array(off)
        numeric = quad(lambda s, off=off: axial * np.exp(-0.5 * np.sum((off + s * lh) ** 2)
                                                         / sig**2), 0, 1.0)[0]
        # The light's transmittance: the function's value without the phase function.
        d = np.array([[0.0, 1.0, 0.0]])
        got = fs._smoke_light(d, np.array([axial]), np.array([sig]), off[None], fr)[0]
        cos = float(d[0] @ fr.led_dirs[0])
        g = fs._HG_G
        hg = (1 - g * g) / (1 + g * g - 2 * g * cos) ** 1.5
        assert got == pytest.approx(255.0 * 0.25 * hg * np.exp(-numeric), rel=1e-4)
    # The LED at (+x, +y): the column's +x side is lit, the -x side in its shadow.
    d = np.array([[0.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
    lit, shadowed = fs._smoke_light(d, np.full(2, axial), np.full(2, sig),
                                    np.array([[0.015, 0.0], [-0.015, 0.0]]), fr)
    assert lit > 2 * shadowed


@pytest.mark.parametrize("phase,flame,glow", [("glowing", 0.0, 0.7), ("burnout", 0.0, 0.0),
                                              ("flaming", 0.6, 0.4)])
def test_flake_lies_in_the_truth_box(setup, phase, flame, glow):
    """The flake changes the picture only inside the truth's silhouette box (while flaming:
    only below the body's top does the body count, the flame rises above it), close to all
    four of its sides, and its pixels centre near the projected centre."""
    for seed in range(3):
        st = body_state(seed, flame, glow, phase)
        body = _renderer(setup, "front", ember_gain=0.0)
        assert body.soot.shape == "flake"
        frame = _draw(body, st).astype(float)
        bg = body.scene.background(1.0).astype(float)
        cam = body.camera
        sil = cam.project(silhouette_points(st["position"], st["R"], st["dims"], "flake",
                                            cam.centre))
        changed = np.abs(frame - bg).max(axis=2) > 10
        rows, cols = np.nonzero(changed)
        assert len(rows) > 10
        if phase == "flaming":
            # Light from the flame reaches below the body's box only by blur (<= 3 px).
            assert rows.max() <= sil[:, 1].max() + 3
            continue
        assert cols.min() >= sil[:, 0].min() - 1.5 and cols.max() <= sil[:, 0].max() + 1.5
        assert rows.min() >= sil[:, 1].min() - 1.5 and rows.max() <= sil[:, 1].max() + 1.5
        # Tight: the body reaches each side of its box within 2.5 px.
        assert cols.min() <= sil[:, 0].min() + 2.5 and cols.max() >= sil[:, 0].max() - 2.5
        assert rows.min() <= sil[:, 1].min() + 2.5 and rows.max() >= sil[:, 1].max() - 2.5
        uv = cam.project(st["position"][None])[0]
        size = max(np.ptp(sil[:, 0]), np.ptp(sil[:, 1]))
        assert np.hypot(cols.mean() - uv[0], rows.mean() - uv[1]) < 0.25 * size


def test_flake_geometry():
    """The flake's outline spans L x W; its rim points lie on its surface (signed distance 0);
    its volume's centroid is the body's centre; its proportions fix it."""
    dims = np.array([0.1, 0.06, 0.025])
    xy = fs.flake_outline(dims)
    assert np.ptp(xy[:, 0]) == pytest.approx(0.1) and np.ptp(xy[:, 1]) == pytest.approx(0.06)
    pts = fs.flake_points(np.zeros(3), np.eye(3), dims)
    assert np.ptp(pts[:, 2]) <= dims[2] + 1e-9
    field = fs._OutlineField(dims)
    d = fs.flake_sdf(pts, dims, field)
    assert np.abs(d).max() < 0.0015
    # Its centre of mass (the truth's centre) is the origin: the mean of points inside it.
    g = [np.linspace(-0.6 * x, 0.6 * x, n) for x, n in zip(dims, (80, 50, 40), strict=True)]
    grid = np.stack(np.meshgrid(*g, indexing="ij"), axis=-1).reshape(-1, 3)
    inside = grid[fs.flake_sdf(grid, dims, field) < 0]
    assert len(inside) > 1000
    np.testing.assert_allclose(inside.mean(axis=0), 0.0, atol=6e-4)
    # Shrunk self-similarly, the same outline, scaled.
    np.testing.assert_allclose(fs.flake_outline(0.7 * dims), 0.7 * xy, atol=1e-12)
    # Other proportions, another torn outline.
    other = fs.flake_outline(np.array([0.1, 0.05, 0.025])) / [0.05, 0.025]
    assert np.abs(other - xy / [0.05, 0.03]).max() > 0.05


def test_rolling_shutter_and_motion_blur(setup):
    """A body moving at v is drawn where it is at its rows' readout time: its centroid moves by
    v times READOUT_TIME times (row / height - 1/2) (half the difference between moving at +v
    and at -v, which blur equally); blur along the motion widens it."""
    st = body_state(4, 0.0, 0.7, "glowing")
    st["position"] = np.array([0.0, 0.0, 0.55])       # well below the image centre row
    vel = np.array([1.5, 0.0, 0.0])
    still = _draw(_renderer(setup, "front", ember_gain=0.0), st).astype(float)
    plus = _draw(_renderer(setup, "front", ember_gain=0.0), st, velocity=vel).astype(float)
    minus = _draw(_renderer(setup, "front", ember_gain=0.0), st, velocity=-vel).astype(float)
    body = _renderer(setup, "front")
    bg = body.scene.background(1.0).astype(float)
    cam = body.camera

    def centroid(frame):
        w = np.abs(frame - bg).max(axis=2)
        w = np.where(w > 3, w, 0)
        r, c = np.nonzero(w)
        return np.array([np.average(c, weights=w[r, c]), np.average(r, weights=w[r, c])])

    uv = cam.project(st["position"][None])[0]
    dt = fs.READOUT_TIME * (uv[1] / cam.image_size[1] - 0.5)
    want = cam.project((st["position"] + vel * dt)[None])[0] - uv
    got = 0.5 * (centroid(plus) - centroid(minus))
    assert want[0] > 0.4
    assert got[0] == pytest.approx(want[0], abs=0.12)
    assert abs(got[1]) < 0.1
    # Motion blur: the moving body is wider along its motion (|v| e = 25 mm = 4 px here).
    w_still = np.ptp(np.nonzero(np.abs(still - bg).max(axis=2) > 10)[1])
    w_moving = np.ptp(np.nonzero(np.abs(plus - bg).max(axis=2) > 10)[1])
    assert w_moving >= w_still + 2


def test_auto_exposure_follows_a_bright_flame(setup):
    """With a bright flame in the metering window, the exposure falls frame by frame towards
    the level that holds the window's mean (within its limits), and the whole frame darkens."""
    body = _renderer(setup, "front", ember_gain=0.0)
    cam = body.camera
    w, h = cam.image_size
    st = body_state(3, 1.0, 0.5, "flaming")
    # Put the brand at the image centre (inside the metering window).
    ray = cam.ray(np.array([[0.5 * w, 0.55 * h]]))[0]
    st["position"] = cam.centre + ray * (0.0 - cam.centre[1]) / ray[1]
    gains = []
    for k in range(8):
        frame = _draw(body, st, t=0.3 + k / 30)
        gains.append(body.soot.ae_gain)
    lo, hi = body.soot.AE_LIMITS
    assert np.all(np.array(gains) < 1.0) and np.all(np.array(gains) >= lo)
    assert gains[-1] < gains[0] - 0.01
    # The last frame was exposed at the gain set after the one before it: the wall away from
    # the brand is the background scaled by it.
    bg = body.scene.background(1.0).astype(float)
    far = (slice(5, 40), slice(5, 40))
    np.testing.assert_allclose(frame[far].astype(float), bg[far] * gains[-2], atol=1.0)


def test_seeded_determinism(setup):
    """One seed draws the same frame twice; another seed draws another flame and char."""
    st = body_state(5, 0.7, 0.5, "flaming")
    a = _draw(_renderer(setup, "left", seed=8), st)
    b = _draw(_renderer(setup, "left", seed=8), st)
    c = _draw(_renderer(setup, "left", seed=9), st)
    assert np.array_equal(a, b)
    assert np.abs(a.astype(int) - c.astype(int)).max() > 20
