"""The twin's renderer, checked on decoded videos against the truth and OpenCV's projection."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from fractions import Fraction

import av
import cv2
import numpy as np
import pytest

from fbtrack.errors import InputError
from fbtrack.models import load_rig, load_tunnel
from fbtrack.synth.appearance import (
    AppearanceSettings,
    NoiseBank,
    _Layer,
    appearance_for_preset,
    composite_layers,
    in_interval,
    led_gain,
)
from fbtrack.synth.render import CameraTiming, SceneEvents, render_camera, truth_columns
from fbtrack.synth.scene import build_scene
from fbtrack.synth.videoio import VideoWriter

SCALE = 0.25
FPS = 30.0
START = -0.6                      # s: frames from before the lights-off spell
DURATION = 1.6                    # s of flight
EVENTS = SceneEvents(lights_off=(-0.5, -0.3), hatch_open=(-0.2, 0.0))
N_FRAMES = int(round((DURATION - START) * FPS)) + 1


# ---------------------------------------------------------------------------------------------
# A small deterministic flight with the physics module's interface
# ---------------------------------------------------------------------------------------------
@dataclass
class FakeEmber:
    times: np.ndarray
    positions: np.ndarray
    brightness: np.ndarray
    size: float = 0.008


def _blend(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    x = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * x)


@dataclass
class FakeFlight:
    """Flaming at the axis, then glowing while it moves into the front-right corner (hidden from
    the front camera behind the window mount, seen by the left one), burnout there, and back."""

    seed: int = 0
    duration: float = DURATION
    shape: str = "slab"
    dims0: tuple[float, float, float] = (0.10, 0.05, 0.03)
    corner: tuple[float, float, float] = (0.355, -0.25, 1.0)
    t_flame_out: float = 0.5
    t_burnout: float = 1.2
    embers: list = field(default_factory=list)

    def __post_init__(self) -> None:
        rng = np.random.default_rng(self.seed)
        self.axis = rng.normal(size=3)
        self.axis /= np.linalg.norm(self.axis)
        self.spin = rng.uniform(3.0, 6.0)
        self.start = np.array([0.0, 0.0, 1.0]) + rng.uniform(-0.03, 0.03, 3)
        self.times = np.arange(0.0, self.duration + 1e-9, 1 / 240)
        if not self.embers and self.shape == "slab":
            et = np.arange(0.2, 0.8, 1 / 240)
            pos = self.start + np.outer(et - 0.2, [0.05, 0.0, 0.9]) + [0.0, 0.0, 0.12]
            self.embers = [FakeEmber(et, pos, np.ones(len(et)))]
        st = self.at(self.times)
        self.position, self.phase = st["position"], st["phase"]

    def at(self, t: np.ndarray) -> dict:
        t = np.clip(np.atleast_1d(np.asarray(t, float)), 0.0, self.duration)
        go = _blend(t, 0.5, 0.9)[:, None]
        back = _blend(t, 1.3, 1.6)[:, None]
        pos = self.start + (go - back) * (np.asarray(self.corner) - self.start)
        ang = self.spin * t
        q = np.c_[np.cos(ang / 2), np.sin(ang / 2)[:, None] * self.axis]
        dims = np.tile(self.dims0, (len(t), 1))
        phase = np.where(t < self.t_flame_out, "flaming",
                         np.where(t < self.t_burnout, "glowing", "burnout")).astype(object)
        flame = np.where(t < self.t_flame_out, 0.85 + 0.15 * np.sin(2 * np.pi * 7 * t), 0.0)
        glow = np.where(t < self.t_burnout, 0.8, 0.0)
        return {"position": pos, "orientation": q, "dims": dims, "phase": phase,
                "flame": flame, "glow": glow}


# ---------------------------------------------------------------------------------------------
# Rendering once per seed
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tunnel():
    return load_tunnel()


@pytest.fixture(scope="module")
def rig():
    return load_rig().scaled(SCALE)


def _decode(path) -> tuple[np.ndarray, list[Fraction], dict]:
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        info = {"codec": s.codec_context.name, "pix_fmt": s.codec_context.pix_fmt,
                "size": (s.codec_context.width, s.codec_context.height)}
        frames, pts = [], []
        for fr in c.decode(s):
            frames.append(fr.to_ndarray(format="bgr24"))
            pts.append(fr.pts * fr.time_base)
    return np.array(frames), pts, info


@pytest.fixture(scope="module", params=[0, 1, 2])
def run(request, tunnel, rig, tmp_path_factory):
    """Render the three cameras for one seed; decode the videos; keep the noise-free views."""
    seed = request.param
    flight = FakeFlight(seed=seed)
    app = appearance_for_preset("standard")
    timing = CameraTiming(start_time=START, n_frames=N_FRAMES, fps=FPS)
    out = tmp_path_factory.mktemp(f"render{seed}")
    cams = {}
    for name in rig.names:
        scene = build_scene(tunnel, rig[name], seed=seed)
        truth = render_camera(flight, tunnel, rig[name], timing, EVENTS, out / f"{name}.mp4", app,
                              seed=seed, progress=False, scene=scene)
        frames, pts, info = _decode(out / f"{name}.mp4")
        gains = led_gain(timing.times(), app, EVENTS.lights_off, seed, FPS)
        cams[name] = {"truth": truth, "frames": frames, "pts": pts, "info": info,
                      "scene": scene, "gains": gains, "camera": rig[name]}
    return {"seed": seed, "flight": flight, "cams": cams, "timing": timing}


def _bg(cam: dict, k: int) -> np.ndarray:
    """The noise-free view of frame k (same LED gain and hatch state as the render)."""
    hatch = bool(cam["truth"]["hatch_open"].iloc[k])
    return cam["scene"].background(float(cam["gains"][k]), hatch)


def _diff(cam: dict, k: int) -> np.ndarray:
    """|decoded - noise-free background| (H, W), max over channels, for frame k."""
    return np.abs(cam["frames"][k].astype(int) - _bg(cam, k).astype(int)).max(axis=2)


# ---------------------------------------------------------------------------------------------
# Tests on the rendered runs
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["front", "left", "top"])
def test_video_has_every_frame_at_exact_pts(run, name):
    cam = run["cams"][name]
    assert len(cam["frames"]) == N_FRAMES
    assert cam["pts"] == [Fraction(k) / Fraction(30) for k in range(N_FRAMES)]
    assert cam["info"]["size"] == cam["camera"].image_size
    assert cam["info"]["codec"] == "h264" and cam["info"]["pix_fmt"] == "yuv420p"
    truth = cam["truth"]
    assert list(truth.columns) == truth_columns()
    np.testing.assert_array_equal(truth["frame"], np.arange(N_FRAMES))
    np.testing.assert_allclose(truth["time"], START + np.arange(N_FRAMES) / FPS, atol=1e-12)


@pytest.mark.parametrize("name", ["front", "left", "top"])
def test_truth_centre_is_opencv_projection_inside_the_blob_and_box(run, name):
    cam = run["cams"][name]
    truth, camera = cam["truth"], cam["camera"]
    vis = truth[truth["visible"]]
    assert len(vis) > 10
    assert (truth.loc[truth["visible"], "time"] >= 0).all()
    assert not truth.loc[truth["time"] < 0, "visible"].any()
    p = run["flight"].at(vis["time"].to_numpy())["position"]
    uv_cv, _ = cv2.projectPoints(p, camera.rvec, camera.t_cam_tunnel, camera.K, camera.dist)
    np.testing.assert_allclose(vis[["u", "v"]].to_numpy(), uv_cv.reshape(-1, 2), atol=1e-6)
    assert ((vis.u >= vis.xmin) & (vis.u <= vis.xmax)
            & (vis.v >= vis.ymin) & (vis.v <= vis.ymax)).all()
    full = vis[vis["visible_fraction"] > 0.999]
    assert len(full) > 5
    n_region = 0
    for k, row in full.iterrows():
        d = _diff(cam, k)
        c, r = int(round(row.u)), int(round(row.v))
        # The body (dark char, glowing or flaming) differs from the background at its centre.
        assert d[r - 1:r + 2, c - 1:c + 2].mean() > 8, (name, k)
        contrast = d[r - 1:r + 2, c - 1:c + 2].mean()
        if row.phase == "burnout" and contrast > 20:
            # Without flame or glow, what changed (by half the centre's change, isolated noise
            # pixels removed) lies in the box (plus blur and coding ringing), and fills it.
            # (Coding error on textured background reaches ~7: hence contrast > 20.)
            thr = 0.5 * contrast
            changed = cv2.medianBlur(np.clip(d, 0, 255).astype(np.uint8), 3) > thr
            # Margin: motion blur (< 1 px here), 4:2:0 chroma (2 px) and coding ringing.
            x0, x1 = int(np.floor(row.xmin)) - 3, int(np.ceil(row.xmax)) + 4
            y0, y1 = int(np.floor(row.ymin)) - 3, int(np.ceil(row.ymax)) + 4
            near = changed[max(0, y0 - 15):y1 + 15, max(0, x0 - 15):x1 + 15].sum()
            in_box = changed[max(0, y0):y1, max(0, x0):x1].sum()
            assert in_box >= 0.97 * near
            area = (row.xmax - row.xmin) * (row.ymax - row.ymin)
            assert in_box >= 0.3 * area
            n_region += 1
    assert n_region >= 2


def test_occluded_body_is_not_drawn(run):
    """Behind the window mount (front view) nothing of the body reaches the image, while the
    left camera sees it at the same times."""
    front, left = run["cams"]["front"], run["cams"]["left"]
    t = front["truth"]
    hidden = t[(t["time"] >= 0) & (t["visible_fraction"] == 0) & (t["phase"] != "flaming")]
    assert len(hidden) >= 5
    assert not hidden["visible"].any()
    assert left["truth"].loc[hidden.index, "visible"].all()
    for k in hidden.index:
        d = _diff(front, k)
        # Only sensor noise and coding error remain anywhere in the frame.
        assert np.percentile(d, 99.9) < 16 and d.mean() < 3, k
        # The body is there, though: its projection falls on the window mount.
        p = run["flight"].at(np.array([t.loc[k, "time"]]))["position"]
        u, v = front["camera"].project(p)[0]
        assert front["camera"].in_image(np.array([[u, v]]))[0]
        assert not front["scene"].aperture[int(round(v)), int(round(u))]


def test_ghost_appears_at_the_mirror_image_in_the_top_view(run, tunnel):
    top = run["cams"]["top"]
    t, camera = top["truth"], top["camera"]
    n_seen = 0
    for face in ("front", "left"):
        g = t[t[f"ghost_{face}_u"].notna()]
        assert len(g) > 5, face
        p = run["flight"].at(g["time"].to_numpy())["position"]
        mirrored = tunnel.mirror(p, face)
        uv_cv, _ = cv2.projectPoints(mirrored, camera.rvec, camera.t_cam_tunnel, camera.K,
                                     camera.dist)
        np.testing.assert_allclose(g[[f"ghost_{face}_u", f"ghost_{face}_v"]].to_numpy(),
                                   uv_cv.reshape(-1, 2), atol=1e-6)
        # Reflections are far from the body: they would fool a naive detector.
        dist = np.hypot(g[f"ghost_{face}_u"] - g["u"], g[f"ghost_{face}_v"] - g["v"])
        assert (dist[g["visible"]] > 15).all()
        for k, row in g[g["phase"] == "flaming"].iterrows():
            d = _diff(top, k)
            c, r = int(round(row[f"ghost_{face}_u"])), int(round(row[f"ghost_{face}_v"]))
            assert d[r - 1:r + 2, c - 1:c + 2].mean() > 15, (face, k)
            n_seen += 1
    assert n_seen > 10
    # The side cameras look through windows at walls without windows: no reflections there.
    for name in ("front", "left"):
        tt = run["cams"][name]["truth"]
        assert tt["ghost_front_u"].isna().all() and tt["ghost_left_u"].isna().all()


def test_lights_off_frames_are_dark_and_switch_on_frame_boundaries(run):
    times = run["timing"].times()
    k_off = int(np.argmax(times >= EVENTS.lights_off[0] - 1e-9))
    k_on = int(np.argmax(times >= EVENTS.lights_off[1] - 1e-9))
    for name, cam in run["cams"].items():
        lights = cam["truth"]["lights_on"].to_numpy()
        expected = np.ones(N_FRAMES, bool)
        expected[k_off:k_on] = False
        np.testing.assert_array_equal(lights, expected)
        means = cam["frames"].reshape(N_FRAMES, -1).mean(axis=1)
        dark, lit = means[~lights], means[lights & (times < 0)]
        assert dark.max() < 20, name
        assert dark.max() < lit.min() - 5, name
        # The first dark and the first lit frame are whole frames: no half-lit transition.
        assert abs(means[k_off] - means[k_off + 1]) < 1.0
        assert abs(means[k_on] - means[k_on + 1]) < 2.5


def test_hatch_is_open_until_insertion(run):
    front = run["cams"]["front"]
    t = front["truth"]
    assert t.loc[t["hatch_open"], "time"].between(-0.2 - 1e-9, 0.0).all()
    assert t["hatch_open"].sum() == 6
    r0, r1, c0, c1 = front["scene"].hatch_box
    m = front["scene"].hatch_mask
    k_open = int(np.argmax(t["hatch_open"].to_numpy()))
    k_closed = k_open - 1
    a = front["frames"][k_open][r0:r1, c0:c1][m].astype(float)
    b = front["frames"][k_closed][r0:r1, c0:c1][m].astype(float)
    assert np.abs(a - b).mean() > 20


def test_embers_are_drawn_where_they_fly(run):
    cam = run["cams"]["left"]
    ember = run["flight"].embers[0]
    t = cam["truth"]
    n = 0
    for k, row in t[(t["time"] > 0.3) & (t["time"] < 0.7)].iterrows():
        p = np.array([np.interp(row.time, ember.times, ember.positions[:, i]) for i in range(3)])
        u, v = cam["camera"].project(p[None])[0]
        c, r = int(round(u)), int(round(v))
        if not cam["scene"].aperture[r, c] or np.hypot(u - row.u, v - row.v) < 12:
            continue
        assert _diff(cam, k)[r - 1:r + 2, c - 1:c + 2].max() > 25, k  # noise: ~2-3
        n += 1
    assert n >= 3


# ---------------------------------------------------------------------------------------------
# The reference sphere: silhouette and centroid against the projection
# ---------------------------------------------------------------------------------------------
def test_reference_sphere_blob_matches_projection(tunnel):
    cam = load_rig().scaled(0.5)["front"]
    flight = FakeFlight(seed=4, shape="sphere", dims0=(0.05, 0.05, 0.05), embers=[],
                        corner=(0.02, 0.0, 1.0))
    app = replace(appearance_for_preset("reference"), noise_sigma=1.0)
    timing = CameraTiming(start_time=0.0, n_frames=6, fps=FPS)
    scene = build_scene(tunnel, cam, seed=4)
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        truth = render_camera(flight, tunnel, cam, timing, EVENTS, Path(tmp) / "s.mp4", app,
                              seed=4, progress=False, scene=scene)
        frames, _, _ = _decode(Path(tmp) / "s.mp4")
    assert truth["visible"].all()
    gains = led_gain(timing.times(), app, EVENTS.lights_off, 4, FPS)
    for k, row in truth.iterrows():
        bg = scene.background(float(gains[k])).astype(float)
        d = np.abs(frames[k].astype(float) - bg).max(axis=2)
        c0, r0 = int(row.u) - 30, int(row.v) - 30
        patch = d[r0:r0 + 61, c0:c0 + 61]
        level = 0.5 * patch.max()
        mask = patch > level
        rr, cc = np.nonzero(mask)
        w = patch[mask]
        cu, cv_ = c0 + (cc * w).sum() / w.sum(), r0 + (rr * w).sum() / w.sum()
        assert np.hypot(cu - row.u, cv_ - row.v) < 0.35
        r_px = 0.25 * ((row.xmax - row.xmin) + (row.ymax - row.ymin))
        assert mask.sum() == pytest.approx(np.pi * r_px**2, rel=0.12)


# ---------------------------------------------------------------------------------------------
# Components
# ---------------------------------------------------------------------------------------------
def test_composite_conserves_area_and_blur_spreads_it():
    """A square of 10.5 px side covers 110.25 px whatever its sub-pixel position; moving it
    keeps the covered area and widens the footprint by the displacement."""
    h, w = 60, 80
    mask = np.ones((h, w), bool)
    rng = np.random.default_rng(3)
    for _ in range(5):
        c = rng.uniform(25, 35, 2)
        sq = c + 5.25 * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]])
        frame = np.zeros((h, w, 3), np.uint8)
        composite_layers(frame, [_Layer([(sq, np.array([200.0, 200.0, 200.0]))], [], [])], mask,
                         None, 1.0, 4, 0.5)
        assert frame[:, :, 0].astype(float).sum() / 200.0 == pytest.approx(110.25, rel=0.01)
        layers = [_Layer([(sq + [dx, 0.0], np.array([200.0] * 3))], [], [])
                  for dx in np.linspace(0, 8, 6)]
        frame = np.zeros((h, w, 3), np.uint8)
        composite_layers(frame, layers, mask, None, 1.0, 4, 0.5)
        assert frame[:, :, 0].astype(float).sum() / 200.0 == pytest.approx(110.25, rel=0.02)
        cols = np.nonzero(frame[:, :, 0].max(axis=0) > 0)[0]
        assert cols.max() - cols.min() + 1 == pytest.approx(10.5 + 8 + 1, abs=1.5)
    # Coverage is centred on the polygon: no half-pixel convention error.
    errs = []
    for _ in range(20):
        c, ang = rng.uniform(20, 40, 2), rng.uniform(0, np.pi)
        rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
        rect = c + np.array([[-6.0, -3], [6, -3], [6, 3], [-6, 3]]) @ rot.T
        frame = np.zeros((h, w, 3), np.uint8)
        composite_layers(frame, [_Layer([(rect, np.array([250.0] * 3))], [], [])], mask, None,
                         1.0, 4, 0.5)
        a = frame[:, :, 0].astype(float)
        yy, xx = np.mgrid[:h, :w]
        errs.append([(a * xx).sum() / a.sum() - c[0], (a * yy).sum() / a.sum() - c[1]])
    errs = np.array(errs)
    assert np.abs(errs.mean(axis=0)).max() < 0.02 and np.abs(errs).max() < 0.15
    # Light outside the mask does not reach the image.
    frame = np.zeros((h, w, 3), np.uint8)
    half = np.zeros((h, w), bool)
    half[:, :30] = True
    sq = np.array([[20.0, 20], [40, 20], [40, 40], [20, 40]])
    composite_layers(frame, [_Layer([(sq, np.array([200.0] * 3))], [], [])], half, None, 1.0, 4,
                     0.5)
    assert frame[:, 30:].max() == 0 and frame[:, :30].max() == 200


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noise_bank_statistics(seed):
    bank = NoiseBank((320, 200), sigma=3.0, chroma=0.5, seed=seed)
    frames = []
    for _ in range(4):
        f = np.full((200, 320, 3), 100, np.uint8)
        frames.append(bank.apply(f).astype(float) - 100)
    n = np.array(frames)
    assert abs(n.mean()) < 0.05
    assert n.std() == pytest.approx(3.0, rel=0.05)
    # Frames differ (random offsets into the bank), channels are partly correlated.
    assert np.abs(n[0] - n[1]).mean() > 2
    r = np.corrcoef(n[..., 0].ravel(), n[..., 1].ravel())[0, 1]
    assert 0.6 < r < 0.9                       # 1 - chroma**2 = 0.75


def test_led_gain_whole_frames_and_flicker_bound():
    s = AppearanceSettings(led_flicker_amplitude=0.1, led_drift_amplitude=0.0)
    t = -2.0 + np.arange(120) / FPS
    g = led_gain(t, s, (-1.5, -1.0), seed=2, fps=FPS)
    dark = in_interval(t, (-1.5, -1.0), FPS)
    assert dark.sum() == 15 and (g[dark] == 0).all()
    assert t[dark][0] == pytest.approx(-1.5) and t[~dark & (t > -1.5)][0] == pytest.approx(-1.0)
    bound = 0.1 * abs(np.sinc(100.0 / 60.0))
    assert np.abs(g[~dark] - 1).max() <= bound + 1e-12
    assert np.abs(g[~dark] - 1).max() > 0.5 * bound
    # 100 Hz ripple at 30 fps: a 3-frame pattern.
    lit = g[~dark][:30]
    np.testing.assert_allclose(lit[3:], lit[:-3], atol=1e-9)


def test_video_writer_fallback_odd_size_and_abort(tmp_path):
    frames = [np.full((48, 64, 3), v, np.uint8) for v in (10, 120, 240)]
    with VideoWriter(tmp_path / "m.mp4", (64, 48), 30.0, codec="mpeg4") as w:
        for f in frames:
            w.write(f)
    dec, pts, info = _decode(tmp_path / "m.mp4")
    assert info["codec"] == "mpeg4" and len(dec) == 3
    assert pts == [Fraction(k, 30) for k in range(3)]
    assert np.abs(dec.astype(int).mean(axis=(1, 2, 3)) - [10, 120, 240]).max() < 3
    with VideoWriter(tmp_path / "odd.mp4", (65, 49), 30.0) as w:
        w.write(np.full((49, 65, 3), 90, np.uint8))
    dec, _, info = _decode(tmp_path / "odd.mp4")
    assert info["size"] == (65, 49) and abs(dec.mean() - 90) < 2
    with pytest.raises(RuntimeError), VideoWriter(tmp_path / "x.mp4", (64, 48)) as w:
        w.write(frames[0])
        raise RuntimeError("boom")
    assert not list(tmp_path.glob("*x*"))
    with pytest.raises(ValueError):
        VideoWriter(tmp_path / "y.mp4", (64, 48)).write(np.zeros((10, 10, 3), np.uint8))


def test_bad_settings_raise_input_error(tunnel, rig, tmp_path):
    with pytest.raises(InputError, match="unknown preset"):
        appearance_for_preset("blinding")
    with pytest.raises(InputError, match="noise_sigma"):
        AppearanceSettings(noise_sigma=-1.0)
    with pytest.raises(InputError, match="bad timing"):
        render_camera(FakeFlight(), tunnel, rig["front"], CameraTiming(-1.0, 0), EVENTS,
                      tmp_path / "b.mp4", appearance_for_preset("easy"), progress=False)
    assert not list(tmp_path.iterdir())
    with pytest.raises(InputError, match="lights_off"):
        render_camera(FakeFlight(), tunnel, rig["front"], CameraTiming(-1.0, 3),
                      SceneEvents((-0.2, -0.5), (-0.1, 0.0)), tmp_path / "a.mp4",
                      appearance_for_preset("easy"), progress=False)


def test_real_physics_flight_renders(tunnel, rig, tmp_path):
    from fbtrack.models import load_sample
    from fbtrack.synth import physics, presets

    flight = physics.simulate_flight(tunnel, load_sample(),
                                     presets.preset_settings("standard", 1.0), seed=5)
    cam = rig["left"]
    timing = CameraTiming(start_time=-0.1, n_frames=34, fps=FPS)
    scene = build_scene(tunnel, cam, seed=5)
    app = appearance_for_preset("standard")
    truth = render_camera(flight, tunnel, cam, timing, EVENTS, tmp_path / "l.mp4", app,
                          seed=5, progress=False, scene=scene)
    frames, _, _ = _decode(tmp_path / "l.mp4")
    assert len(frames) == 34
    vis = truth[truth["visible"]]
    p = flight.at(vis["time"].to_numpy())["position"]
    uv_cv, _ = cv2.projectPoints(p, cam.rvec, cam.t_cam_tunnel, cam.K, cam.dist)
    np.testing.assert_allclose(vis[["u", "v"]].to_numpy(), uv_cv.reshape(-1, 2), atol=1e-6)
    gains = led_gain(timing.times(), app, EVENTS.lights_off, 5, FPS)
    for k, row in vis[vis["visible_fraction"] > 0.999].iterrows():
        bg = scene.background(float(gains[k]))
        d = np.abs(frames[k].astype(int) - bg.astype(int)).max(axis=2)
        c, r = int(round(row.u)), int(round(row.v))
        assert d[r - 1:r + 2, c - 1:c + 2].mean() > 8


def test_the_body_is_drawn_on_a_last_frame_a_few_ulps_past_the_flight(tunnel, rig, tmp_path):
    """-1.2 s + 66 / 30 fps is 1.0000000000000002 s: the frame is the flight's end (1 s), not
    after it; the body vanished from it before (S61's top view: a frame-difference detection of
    the vanished body in a frame the truth said had none)."""
    from fbtrack.models import load_sample
    from fbtrack.synth import physics, presets

    flight = physics.simulate_flight(tunnel, load_sample(),
                                     presets.preset_settings("standard", 1.0), seed=5)
    timing = CameraTiming(start_time=-1.2, n_frames=67, fps=FPS)
    assert timing.times()[-1] > flight.times[-1]          # the premise: a few ulps past
    truth = render_camera(flight, tunnel, rig["top"], timing, EVENTS, tmp_path / "t.mp4",
                          appearance_for_preset("standard"), seed=5, progress=False)
    last = truth.iloc[-1]
    assert last["phase"] != "" and bool(last["visible"])
