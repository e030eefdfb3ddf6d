"""An externally supplied flight (a fbtrack.transport 6-DOF solution) rendered by the twin: the
slab is drawn where the trajectory says, in the orientation it says."""

from __future__ import annotations

from dataclasses import replace

import av
import numpy as np
import pytest

from fbtrack.errors import InputError
from fbtrack.models import load_rig, load_sample, load_tunnel
from fbtrack.synth.appearance import appearance_for_preset, led_gain
from fbtrack.synth.burning import draw_schedule
from fbtrack.synth.external import flight_from_states
from fbtrack.synth.presets import preset_settings
from fbtrack.synth.render import CameraTiming, SceneEvents, render_camera
from fbtrack.synth.scene import build_scene
from fbtrack.transport import BurnLaw, CrossFlow, RigidBody6DOF, initial_state_6dof
from fbtrack.transport.air import UniformAir
from fbtrack.transport.dynamics6dof import quaternion_from_rotvec
from fbtrack.transport.twin import simulate_on_grid, twin_flight

SCALE = 0.25
FPS = 30.0
SECONDS = 0.5
EVENTS = SceneEvents(lights_off=(-1.0, -0.9), hatch_open=(-0.8, -0.7))


@pytest.fixture(scope="module")
def setup():
    tunnel = load_tunnel()
    settings = preset_settings("standard", SECONDS)
    sample = load_sample()
    # A charred, non-burning slab (phase burnout): its blob is the body alone, no flame.
    schedule = draw_schedule(sample, replace(settings.burning, burning=False), SECONDS,
                             np.random.default_rng(0))
    model = RigidBody6DOF(burn=BurnLaw.from_schedule(schedule),
                          dims0=(sample.L, sample.W, sample.D),
                          aero=CrossFlow(ca0=1.17, cn90=0.45, cm1=0.3),
                          area_ref0=sample.L * sample.W, length_ref0=sample.L, rho=1.12,
                          damping_cd=10.0)
    # Falling sideways through a rising 6 m/s: it moves across the image and tumbles.
    y0 = initial_state_6dof([-0.08, 0.02, 0.9], [0.4, 0.0, 0.0],
                            quaternion_from_rotvec([0.5, 0.2, 0.0]), [0.0, 8.0, 3.0])
    res = simulate_on_grid(model, y0, UniformAir((0.0, 0.0, 6.0)), SECONDS, settings.dt_store)
    flight = twin_flight(res, schedule, settings, tunnel, tunnel.air, [(0.0, 30.0)], seed=3,
                         embers=False)
    return tunnel, settings, schedule, res, flight


def test_flight_holds_the_trajectory(setup):
    _, _, _, res, flight = setup
    np.testing.assert_allclose(flight.position, np.asarray(res.position), atol=1e-12)
    np.testing.assert_allclose(flight.orientation, np.asarray(res.quaternion), atol=1e-12)
    st = flight.at(np.asarray(res.ts)[::7])
    np.testing.assert_allclose(st["position"], np.asarray(res.position)[::7], atol=1e-12)
    q = np.asarray(res.quaternion)[::7]
    np.testing.assert_allclose(np.abs(np.sum(st["orientation"] * q, axis=1)), 1.0, atol=1e-12)
    assert set(flight.phase) == {"burnout"}
    # The trajectory really moves and turns (else the render test below proves little).
    assert np.ptp(flight.position[:, 0]) > 0.05
    assert np.degrees(np.arccos(abs(flight.orientation[0] @ flight.orientation[-1]))) * 2 > 30


def test_bad_grid_is_refused(setup):
    tunnel, settings, schedule, res, _ = setup
    t = np.asarray(res.ts) * 1.01
    with pytest.raises(InputError, match="storage grid"):
        flight_from_states(t, np.asarray(res.position), np.asarray(res.quaternion), schedule,
                           settings, tunnel, tunnel.air, [(0.0, 30.0)])


def test_render_places_the_slab_where_the_trajectory_says(setup, tmp_path):
    tunnel, _, _, res, flight = setup
    cam = load_rig().scaled(SCALE)["front"]
    app = appearance_for_preset("standard")
    timing = CameraTiming(start_time=0.0, n_frames=int(SECONDS * FPS), fps=FPS)
    scene = build_scene(tunnel, cam, seed=3)
    truth = render_camera(flight, tunnel, cam, timing, EVENTS, tmp_path / "front.mp4", app,
                          seed=3, progress=False, scene=scene)
    with av.open(str(tmp_path / "front.mp4")) as c:
        frames = [f.to_ndarray(format="bgr24") for f in c.decode(c.streams.video[0])]
    gains = led_gain(timing.times(), app, EVENTS.lights_off, 3, FPS)
    ts = np.asarray(res.ts)
    checked = 0
    for k in range(0, len(frames), 3):
        row = truth.iloc[k]
        if not row.visible or row.visible_fraction < 0.999:
            continue
        # The truth's centre is the camera's projection of the trajectory's position.
        i = int(np.argmin(np.abs(ts - row.time)))
        assert abs(ts[i] - row.time) < 1e-9
        uv = cam.project(np.asarray(res.position)[i:i + 1])[0]
        np.testing.assert_allclose([row.u, row.v], uv, atol=1e-6)
        # What changed against the noise-free view is a blob centred there.
        bg = scene.background(float(gains[k]), False).astype(int)
        d = np.abs(frames[k].astype(int) - bg).max(axis=2)
        ys, xs = np.nonzero(d > 25)
        near = np.hypot(xs - row.u, ys - row.v) < 30
        assert near.sum() > 20, k
        w = d[ys[near], xs[near]].astype(float)
        cu, cv = np.average(xs[near], weights=w), np.average(ys[near], weights=w)
        size = max(row.xmax - row.xmin, row.ymax - row.ymin)
        assert np.hypot(cu - row.u, cv - row.v) < max(1.5, 0.15 * size), (k, cu, cv, row.u,
                                                                         row.v)
        checked += 1
    assert checked >= 3
