"""The twin's flight physics against closed-form theory (physics.md 2.1-2.3)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import least_squares

from fbtrack.errors import InputError
from fbtrack.models import load_sample, load_samples, load_tunnel
from fbtrack.synth.burning import BurningSettings
from fbtrack.synth.operator import OperatorSettings
from fbtrack.synth.physics import (
    air_density,
    flight_from_path,
    preset_settings,
    quaternion_matrix,
    reference_sphere_v_T,
    simulate_flight,
    sphere_drag_coefficient,
)
from fbtrack.synth.presets import REFERENCE_SPHERE_DIAMETER, REFERENCE_SPHERE_MASS

G = 9.81
TUNNEL = load_tunnel()
SAMPLE = load_sample()


def calm(seconds: float, v_T: float, z0: float, fan: float, **kw):
    """A flight with nothing but the vertical drag law: fixed v_T, fixed fan, no forcing."""
    base = preset_settings("standard", seconds)
    return replace(
        base, v_T0=v_T, insert_height=(z0, z0), insert_offset=(0.0, 0.0), insert_speed_sd=0.0,
        lateral_force_sd=0.0, lift_gain=0.0, ember_rate_flaming=0.0, ember_rate_glowing=0.0,
        burning=BurningSettings(burning=False),
        operator=OperatorSettings(enabled=False, fixed_fan=fan), **kw)


def still_air(**kw):
    return replace(TUNNEL.air, turbulence_intensity=0.0, **kw)


# ---------------------------------------------------------------------------------------------
# Hovering and its linear response
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("v_T", [3.0, 5.5, 8.0])
def test_hovers_where_air_speed_equals_v_T(v_T):
    # The true air differs from the prior (gain +3 %, a core-factor slope): the body must settle
    # where the TRUE u(z) = v_T.
    air = still_air(fan_gain=TUNNEL.air.fan_gain * 1.03, core_slope=-0.01)
    z_eq = 1.2
    fan = TUNNEL.fan_for_hover(v_T, z_eq, air)
    f = simulate_flight(TUNNEL, SAMPLE, calm(25.0, v_T, 0.4, fan), air=air, seed=3)
    assert abs(f.position[-1, 2] - z_eq) < 1e-4
    assert abs(f.velocity[-1, 2]) < 1e-4
    assert f.air_speed[-1] == pytest.approx(v_T, rel=1e-5)
    np.testing.assert_allclose(f.v_T, v_T, rtol=1e-12)
    # No lateral forcing: the body stays on the axis.
    assert np.abs(f.position[:, :2]).max() < 1e-12


def _linear_response(t, delta, omega, zeta):
    """delta z(t) of delta z'' + 2 zeta omega delta z' + omega^2 delta z = 0, dz(0)=delta,
    dz'(0)=0."""
    if zeta < 1:
        wd = omega * math.sqrt(1 - zeta**2)
        return delta * np.exp(-zeta * omega * t) * (np.cos(wd * t)
                                                    + zeta / math.sqrt(1 - zeta**2)
                                                    * np.sin(wd * t))
    r = math.sqrt(zeta**2 - 1)
    r1, r2 = -omega * (zeta - r), -omega * (zeta + r)
    return delta * (r2 * np.exp(r1 * t) - r1 * np.exp(r2 * t)) / (r2 - r1)


@pytest.mark.parametrize(("v_T", "z_eq"), [(8.0, 0.5), (8.0, 1.8), (6.0, 1.0), (4.0, 1.5)])
def test_small_displacement_matches_linearised_theory(v_T, z_eq):
    air = still_air()
    fan = TUNNEL.fan_for_hover(v_T, z_eq, air)
    delta = 0.004
    f = simulate_flight(TUNNEL, SAMPLE, calm(6.0, v_T, z_eq + delta, fan), air=air, seed=0)
    s = float(TUNNEL.side(z_eq))
    omega_theory = math.sqrt(8 * G * TUNNEL.tan_theta / s)
    zeta_theory = G / (v_T * omega_theory)
    dz = f.position[:, 2] - z_eq

    def resid(p):
        return _linear_response(f.times, delta, p[0], p[1]) - dz

    fit = least_squares(resid, [omega_theory * 1.2, zeta_theory * 0.8 + 0.05])
    omega_fit, zeta_fit = fit.x
    # physics.md 2.3 asks for a few %; the simulation agrees to < 0.1 % at this amplitude.
    assert omega_fit == pytest.approx(omega_theory, rel=0.005)
    assert zeta_fit == pytest.approx(zeta_theory, rel=0.005)
    # ... and the theory curve itself describes the flight to 1 % of the displacement.
    err = np.abs(_linear_response(f.times, delta, omega_theory, zeta_theory) - dz).max()
    assert err < 0.01 * delta


def test_free_fall_with_air_off_gives_g():
    v_T, z0 = 6.0, 4.0
    air = still_air(fan_offset=0.0)
    f = simulate_flight(TUNNEL, SAMPLE, calm(0.8, v_T, z0, 0.0), air=air, seed=1)
    assert f.acceleration[0, 2] == pytest.approx(-G, rel=1e-12)
    assert np.all(f.air_speed == 0.0)

    # Quadratic-drag fall from rest: z = z0 - v_T^2/g ln cosh(g t / v_T).
    def z_of(g):
        return z0 - v_T**2 / g * np.log(np.cosh(g * f.times / v_T))

    np.testing.assert_allclose(f.position[:, 2], z_of(G), atol=1e-9)
    np.testing.assert_allclose(f.velocity[:, 2], -v_T * np.tanh(G * f.times / v_T), atol=1e-9)
    g_fit = least_squares(lambda p: z_of(p[0]) - f.position[:, 2], [9.0]).x[0]
    assert g_fit == pytest.approx(G, rel=1e-7)


def test_rk4_step_has_converged():
    # Flaming (v_T falling) under a fixed fan, no random forcing: 1/1200 s vs 1/4800 s steps.
    base = calm(3.0, 6.0, 0.5, TUNNEL.fan_for_hover(5.3, 1.5))
    s5 = replace(base, v_T0=None, burning=BurningSettings(
        flaming_duration=2.5, glowing_duration=10.0, max_burning_fraction=10.0))
    a = simulate_flight(TUNNEL, SAMPLE, s5, air=still_air(), seed=2)
    b = simulate_flight(TUNNEL, SAMPLE, replace(s5, substeps=20), air=still_air(), seed=2)
    assert a.wall_hits == [] and b.wall_hits == []
    np.testing.assert_array_equal(a.v_T, b.v_T)
    assert a.v_T[-1] < 0.85 * a.v_T[0]
    assert np.abs(a.position - b.position).max() < 1e-9
    assert np.abs(a.velocity - b.velocity).max() < 1e-8
    assert np.ptp(a.position[:, 2]) > 0.3  # it did move


# ---------------------------------------------------------------------------------------------
# Presets: inside the section, consistent truth, determinism
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("preset", ["standard", "hard"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lateral_motion_stays_inside_the_section(preset, seed):
    sample = list(load_samples().values())[seed * 3]
    f = simulate_flight(TUNNEL, sample, preset_settings(preset, 20.0), seed=seed)
    R = quaternion_matrix(f.orientation)
    ext = 0.5 * np.einsum("nij,nj->ni", np.abs(R), f.dims)
    half = 0.5 * TUNNEL.side(f.position[:, 2])
    assert np.all(np.abs(f.position[:, 0]) + ext[:, 0] <= half + 1e-12)
    assert np.all(np.abs(f.position[:, 1]) + ext[:, 1] <= half + 1e-12)
    assert np.all(f.position[:, 2] - ext[:, 2] >= -1e-12)
    assert np.all(TUNNEL.contains(f.position))
    for e in f.embers:
        assert np.all(TUNNEL.contains(e.positions))
    # It does move laterally (the forcing is on) ...
    assert np.ptp(f.position[:, 0]) > 0.05 and np.ptp(f.position[:, 1]) > 0.05
    # ... and the stored velocity is the derivative of the stored position.
    v_fd = np.gradient(f.position, f.times, axis=0)
    assert np.median(np.abs(v_fd - f.velocity)[5:-5]) < 1e-3


def test_hard_preset_touches_walls_and_standard_rarely():
    hard = [len(simulate_flight(TUNNEL, SAMPLE, preset_settings("hard", 20.0), seed=s).wall_hits)
            for s in range(3)]
    std = [len(simulate_flight(TUNNEL, SAMPLE, preset_settings("standard", 20.0),
                               seed=s).wall_hits) for s in range(3)]
    assert sum(hard) > 0
    assert sum(std) <= sum(hard)


@pytest.mark.parametrize("seed", [0, 4])
def test_stored_truth_is_consistent(seed):
    air = replace(TUNNEL.air, fan_gain=0.205, flow_lag=2.0)
    f = simulate_flight(TUNNEL, SAMPLE, preset_settings("standard", 12.0), air=air, seed=seed)
    n = len(f.times)
    assert f.times[0] == 0.0 and f.dt == pytest.approx(1 / 240)
    assert f.times[-1] == pytest.approx(12.0)
    for name in ("position", "velocity", "acceleration", "dims"):
        assert getattr(f, name).shape == (n, 3)
    assert f.orientation.shape == (n, 4)
    np.testing.assert_allclose(np.linalg.norm(f.orientation, axis=1), 1.0, atol=1e-12)
    # Acceleration = the vertical drag law with the stored air speed and v_T.
    w = f.air_speed - f.velocity[:, 2]
    np.testing.assert_allclose(f.acceleration[:, 2], G * (w * np.abs(w) / f.v_T**2 - 1),
                               atol=1e-9)
    # Air speed = true mapping at the lagged fan (turbulence < a few x 0.4 %).
    steady = TUNNEL.air_speed(f.position[:, 2], f.fan_effective, air)
    rel = f.air_speed / steady - 1
    assert np.abs(rel).max() < 5 * air.turbulence_intensity
    assert 0.3 * air.turbulence_intensity < rel.std() < 2 * air.turbulence_intensity
    # Fan: the logged step function, first event at 0.
    assert f.fan_events[0][0] == 0.0
    assert f.fan[0] == f.fan_events[0][1]
    assert set(np.unique(f.fan)) <= {e[1] for e in f.fan_events}


def test_same_seed_same_flight_and_different_seeds_differ():
    s = preset_settings("hard", 6.0)
    a = simulate_flight(TUNNEL, SAMPLE, s, seed=11)
    b = simulate_flight(TUNNEL, SAMPLE, s, seed=11)
    c = simulate_flight(TUNNEL, SAMPLE, s, seed=12)
    np.testing.assert_array_equal(a.position, b.position)
    np.testing.assert_array_equal(a.flame, b.flame)
    assert a.fan_events == b.fan_events and len(a.embers) == len(b.embers)
    assert np.abs(a.position - c.position).max() > 1e-3


def test_insertion_near_the_bottom_off_centre():
    for seed in range(5):
        f = simulate_flight(TUNNEL, SAMPLE, preset_settings("standard", 1.0), seed=seed)
        assert 0.3 <= f.position[0, 2] <= 0.5
        assert 0.05 <= np.hypot(*f.position[0, :2]) <= 0.15


def test_flight_at_interpolates():
    f = simulate_flight(TUNNEL, SAMPLE, preset_settings("standard", 4.0), seed=5)
    k = np.array([0, 17, 400, len(f.times) - 1])
    got = f.at(f.times[k])
    np.testing.assert_allclose(got["position"], f.position[k], atol=1e-12)
    np.testing.assert_allclose(got["orientation"], f.orientation[k], atol=1e-12)
    assert list(got["phase"]) == list(f.phase[k])
    mid = 0.5 * (f.times[100] + f.times[101])
    g = f.at(np.array([mid]))
    np.testing.assert_allclose(g["velocity"][0], 0.5 * (f.velocity[100] + f.velocity[101]))
    assert np.linalg.norm(g["orientation"][0]) == pytest.approx(1.0)
    # Fan holds the logged value; outside the flight the ends are held.
    events = f.fan_events
    if len(events) > 1:
        t1, f1 = events[1]
        assert f.at(np.array([t1 - 1e-6]))["fan"][0] == events[0][1]
        assert f.at(np.array([t1 + 1e-6]))["fan"][0] == f1
    np.testing.assert_allclose(f.at(np.array([-1.0]))["position"][0], f.position[0])


# ---------------------------------------------------------------------------------------------
# The reference sphere and the air
# ---------------------------------------------------------------------------------------------
def test_reference_sphere_v_T_matches_closed_forms():
    rho = 1.12
    # Newton regime (Re > 1000): C_d = 0.44.
    d, m = REFERENCE_SPHERE_DIAMETER, REFERENCE_SPHERE_MASS
    v = reference_sphere_v_T(m, d, rho)
    assert v == pytest.approx(math.sqrt(2 * m * G / (rho * 0.44 * math.pi * d**2 / 4)), rel=1e-9)
    assert 8.5 < v < 10.0  # a table-tennis ball falls at ~9 m/s
    assert rho * v * d / 1.81e-5 > 1000
    # Stokes regime (Re < 1): v = m g / (3 pi mu d).
    d2 = 20e-6
    m2 = 1000 * math.pi * d2**3 / 6
    v2 = reference_sphere_v_T(m2, d2, rho)
    assert v2 == pytest.approx(m2 * G / (3 * math.pi * 1.81e-5 * d2), rel=1e-9)
    # Intermediate regime: the drag balance holds.
    d3, m3 = 2e-3, 1e-6
    v3 = reference_sphere_v_T(m3, d3, rho)
    re3 = rho * v3 * d3 / 1.81e-5
    assert 1 < re3 < 1000
    cd = float(sphere_drag_coefficient(re3))
    assert 0.5 * rho * cd * math.pi * d3**2 / 4 * v3**2 == pytest.approx(m3 * G, rel=1e-9)
    with pytest.raises(InputError):
        reference_sphere_v_T(-1.0, d, rho)


def test_reference_preset_is_a_non_burning_sphere():
    st = preset_settings("reference", 8.0)
    f = simulate_flight(TUNNEL, None, st, seed=0)
    v = reference_sphere_v_T(REFERENCE_SPHERE_MASS, REFERENCE_SPHERE_DIAMETER, f.rho_air)
    assert f.shape == "sphere"
    # The ball's true drag is off the correlation by its draw: constant over the flight, within
    # 4 sigma (2 % on C_d, 1 % on v_T) of the correlation's v_T.
    assert np.ptp(f.v_T) == 0 and abs(f.v_T[0] / v - 1) < 0.04
    exact = replace(st, sphere_drag_sd=0.0)
    np.testing.assert_allclose(simulate_flight(TUNNEL, None, exact, seed=0).v_T, v, rtol=1e-12)
    np.testing.assert_allclose(f.mass, REFERENCE_SPHERE_MASS)
    np.testing.assert_allclose(f.dims, REFERENCE_SPHERE_DIAMETER)
    assert set(f.phase) == {"burnout"}
    assert np.all(f.flame == 0) and np.all(f.glow == 0) and f.embers == []
    # The operator's first setting is close to the hover fan for v (within its error).
    assert f.fan_events[0][1] == pytest.approx(TUNNEL.fan_for_hover(v, 0.8), rel=0.15)


def test_reference_sphere_drag_draws_have_the_stated_spread():
    """Where C_d is constant (Re > 1000) v_T goes as C_d^-1/2: a 2 % C_d sd is 1 % on v_T; the
    draws are the seed's (the same seed, the same ball) and leave the path's streams alone."""
    st = preset_settings("reference", 0.5)
    rho = simulate_flight(TUNNEL, None, st, seed=0).rho_air
    v = reference_sphere_v_T(REFERENCE_SPHERE_MASS, REFERENCE_SPHERE_DIAMETER, rho)
    rel = np.array([simulate_flight(TUNNEL, None, st, seed=s).v_T[0] / v - 1
                    for s in range(60)])
    assert 0.007 < rel.std() < 0.0135 and abs(rel.mean()) < 0.004
    again = simulate_flight(TUNNEL, None, st, seed=7)
    assert again.v_T[0] / v - 1 == rel[7]
    # The drag draw has a stream of its own: without it the path is the same to the bit.
    a = simulate_flight(TUNNEL, None, replace(st, v_T0=9.0), seed=3)
    b = simulate_flight(TUNNEL, None, replace(st, v_T0=9.0, sphere_drag_sd=0.0), seed=3)
    np.testing.assert_array_equal(a.position, b.position)
    # C_d x 1.0404 is v_T / 1.02 exactly, the closed form where C_d is 0.44.
    assert reference_sphere_v_T(REFERENCE_SPHERE_MASS, REFERENCE_SPHERE_DIAMETER, rho,
                                drag_factor=1.0404) == pytest.approx(v / 1.02, rel=1e-9)
    with pytest.raises(InputError):
        simulate_flight(TUNNEL, None, replace(st, sphere_drag_sd=-0.1), seed=0)


def test_air_density():
    for tc, rho in [(10, 1.164), (20, 1.124), (30, 1.087)]:
        assert air_density(tc, 94_600, rh=0.0) == pytest.approx(rho, abs=6e-4)
    # Humid air is lighter.
    assert air_density(25, 94_600, 1.0) < air_density(25, 94_600, 0.0) - 0.005
    for bad in [(20, 94_600, 1.5), (20, -1.0, 0.5), (float("nan"), 94_600, 0.5), (200, 94_600, 0)]:
        with pytest.raises(InputError):
            air_density(*bad)


# ---------------------------------------------------------------------------------------------
# A given path
# ---------------------------------------------------------------------------------------------
def test_flight_from_path_differentiates_an_analytic_path():
    t = np.arange(0, 6.0 + 1e-9, 1 / 30)
    om = 1.3
    pos = np.stack([0.05 * t, -0.01 * t**2, 1.0 + 0.2 * np.sin(om * t)], axis=1)
    f = flight_from_path(t, pos, SAMPLE, phase="flaming", seed=0)
    tt = f.times
    inner = (tt > 0.5) & (tt < 5.5)
    true_v = np.stack([0.05 + 0 * tt, -0.02 * tt, 0.2 * om * np.cos(om * tt)], axis=1)
    true_a = np.stack([0 * tt, -0.02 + 0 * tt, -0.2 * om**2 * np.sin(om * tt)], axis=1)
    assert np.abs(f.velocity - true_v)[inner].max() < 1e-4
    assert np.abs(f.acceleration - true_a)[inner].max() < 1e-3
    assert set(f.phase) == {"flaming"} and f.flame.max() > 0 and f.fan_events[0][0] == 0.0
    np.testing.assert_array_equal(f.mass, SAMPLE.wet_mass)
    # phase=None: the burning schedule of the settings (all three phases, mass falling).
    g = flight_from_path(t, pos, SAMPLE, phase=None, seed=0)
    assert [p for p, _, _ in g.phase_intervals()] == ["flaming", "glowing", "burnout"]
    assert g.mass[-1] < 0.1 * g.mass[0]
    np.testing.assert_array_equal(g.position, f.position)
    # v_T is the one the drag law needs on this path.
    w = f.air_speed - f.velocity[:, 2]
    np.testing.assert_allclose(G * (w * np.abs(w) / f.v_T**2 - 1), f.acceleration[:, 2],
                               atol=1e-9)


def test_flight_from_path_recovers_v_T_of_a_simulated_flight():
    v_T = 5.0
    air = still_air()
    fan = TUNNEL.fan_for_hover(v_T, 1.0, air)
    sim = simulate_flight(TUNNEL, SAMPLE, calm(8.0, v_T, 0.4, fan), air=air, seed=0)
    k = np.arange(0, len(sim.times), 8)  # 30 fps
    f = flight_from_path(sim.times[k], sim.position[k], SAMPLE, phase="glowing", fan=fan,
                         air=air)
    inner = (f.times > 0.5) & (f.times < 7.5)
    np.testing.assert_allclose(f.v_T[inner], v_T, rtol=5e-3)
    assert set(f.phase) == {"glowing"} and np.all(f.flame == 0) and f.glow.min() > 0


def test_flight_from_path_rejects_bad_paths():
    t = np.linspace(0, 2, 20)
    ok = np.stack([0 * t, 0 * t, 1 + 0.1 * t], axis=1)
    flight_from_path(t, ok)
    bad_cases = [
        (t[:4], ok[:4]),
        (t, ok[:, :2]),
        (t[::-1], ok),
        (t, np.where(np.arange(20)[:, None] == 3, np.nan, ok)),
        (t + 1.0, ok),
        (t, ok + np.array([1.0, 0, 0])),
    ]
    for tt, pp in bad_cases:
        with pytest.raises(InputError):
            flight_from_path(tt, pp)
    with pytest.raises(InputError):
        flight_from_path(t, ok, phase="smouldering")


def test_presets_reject_bad_input():
    for bad in ("", "Standard", "medium", None, 3):
        with pytest.raises(InputError, match="easy, standard, hard, reference"):
            preset_settings(bad, 20.0)
    for secs in (0.0, -5.0, float("nan"), float("inf"), "twenty"):
        with pytest.raises(InputError, match="seconds"):
            preset_settings("standard", secs)
    st = preset_settings("easy", 3.0)
    assert st.duration == 3.0 and st.preset == "easy" and st.dt_sim == pytest.approx(1 / 1200)
    with pytest.raises(InputError, match="shape"):
        simulate_flight(TUNNEL, SAMPLE, replace(st, shape="cube"))
    with pytest.raises(InputError, match="v_T0"):
        simulate_flight(TUNNEL, SAMPLE, replace(st, v_T0=-1.0))
