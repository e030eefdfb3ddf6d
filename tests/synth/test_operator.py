"""The fan operator: initial setting, reactions, the log, the flow lag."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fbtrack.models import load_samples, load_tunnel
from fbtrack.synth.operator import FanOperator, OperatorSettings, effective_fan, fan_setting
from fbtrack.synth.physics import preset_settings, simulate_flight

TUNNEL = load_tunnel()
SAMPLES = list(load_samples().values())


def test_effective_fan_is_the_first_order_lag_of_the_log():
    events = [(0.0, 30.0), (1.7, 28.5), (3.1, 31.0), (3.4, 25.0), (8.0, 26.5)]
    lag = 1.5
    t = np.linspace(-1.0, 12.0, 2601)
    got = effective_fan(events, t, lag)

    def rhs(tt, f):
        return (fan_setting(events, np.array([tt]))[0] - f) / lag

    # Integrate piecewise between the events so the solver never straddles a step.
    ref = np.empty_like(t)
    ref[t < 0] = 30.0
    f0 = 30.0
    cuts = [e[0] for e in events] + [12.0]
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        sel = (t >= a) & (t <= b)
        sol = solve_ivp(rhs, (a, b + 1e-12), [f0], t_eval=t[sel] if sel.any() else None,
                        rtol=1e-11, atol=1e-11, first_step=1e-4)
        if sel.any():
            ref[sel] = sol.y[0]
        f0 = float(solve_ivp(rhs, (a, b), [f0], rtol=1e-11, atol=1e-11).y[0, -1])
    np.testing.assert_allclose(got, ref, atol=1e-7)
    # Continuous, and no lag = the steps.
    assert np.abs(np.diff(got)).max() < 0.05
    np.testing.assert_array_equal(effective_fan(events, t, 0.0), fan_setting(events, t))
    assert fan_setting(events, np.array([1.7 - 1e-9, 1.7]))[1] == 28.5


def test_initial_setting_uses_the_operators_belief():
    v_T0 = 6.0
    op = FanOperator(TUNNEL, OperatorSettings(initial_error=0.0, resolution=1e-9),
                     np.random.default_rng(0))
    assert op.initial_setting(v_T0) == pytest.approx(TUNNEL.fan_for_hover(v_T0, 0.8), abs=1e-6)
    assert op.events == [(0.0, op.setting)]
    fixed = FanOperator(TUNNEL, OperatorSettings(fixed_fan=12.3), np.random.default_rng(0))
    assert fixed.initial_setting(v_T0) == 12.3
    # The error is ~initial_error (1 sigma) over many operators, and the setting has 0.1 % steps.
    err = []
    for seed in range(400):
        op = FanOperator(TUNNEL, OperatorSettings(initial_error=0.05), np.random.default_rng(seed))
        fan = op.initial_setting(v_T0)
        assert abs(fan * 10 - round(fan * 10)) < 1e-6
        err.append(fan / TUNNEL.fan_for_hover(v_T0, 0.8) - 1)
    assert np.std(err) == pytest.approx(0.05, rel=0.15)
    assert abs(np.mean(err)) < 0.01


def test_operator_reacts_with_delay_in_steps():
    s = OperatorSettings()
    op = FanOperator(TUNNEL, s, np.random.default_rng(1), time_quantum=1 / 1200)
    start = op.initial_setting(6.0)
    # Inside the band: nothing.
    assert op.observe(3.0, s.z_target, 0.0) is None
    # Too high: lower the fan, after the reaction delay, by a quantised step in [0.5, 3] %.
    when, new = op.observe(3.25, 1.8, 0.2)
    assert s.reaction_delay - s.delay_jitter - 1e-9 <= when - 3.25
    assert when - 3.25 <= s.reaction_delay + s.delay_jitter + 1e-9
    assert abs(when * 1200 - round(when * 1200)) < 1e-6
    step = start - new
    assert s.step_min <= step <= s.step_max
    assert abs(step / s.step_quantum - round(step / s.step_quantum)) < 1e-9
    # Nothing new while the change is pending or within the minimum interval after it.
    assert op.observe(3.5, 2.0, 0.3) is None
    assert op.observe(when + s.min_interval[0] - 0.1 - s.reaction_delay, 2.0, 0.3) is None
    # Too low, later: raise it.
    t2 = when + s.min_interval[1] + 0.25
    when2, new2 = op.observe(t2, 0.2, -0.2)
    assert new2 > new
    assert [e[1] for e in op.events] == [start, new, new2]
    # Disabled: never acts.
    off = FanOperator(TUNNEL, OperatorSettings(enabled=False), np.random.default_rng(0))
    off.initial_setting(6.0)
    assert off.observe(5.0, 3.0, 1.0) is None


@pytest.mark.parametrize("preset", ["easy", "standard", "hard"])
def test_simulated_log_is_a_plausible_operator(preset):
    settings = preset_settings(preset, 30.0)
    s = settings.operator
    in_view = []
    for seed in range(3):
        f = simulate_flight(TUNNEL, SAMPLES[seed * 4], settings, seed=seed)
        times = np.array([e[0] for e in f.fan_events])
        fans = np.array([e[1] for e in f.fan_events])
        assert times[0] == 0.0 and np.all(np.diff(times[1:]) >= s.min_interval[0] - 1e-9)
        assert times[1] >= s.reaction_delay - s.delay_jitter - 1e-9
        steps = np.abs(np.diff(fans))
        assert np.all((steps >= s.step_min - 1e-9) & (steps <= s.step_max + 1e-9))
        assert np.allclose(steps / s.step_quantum, np.round(steps / s.step_quantum))
        assert len(f.fan_events) >= 3  # the burning brand needs trimming
        # The first setting is near the sample's hover fan (operator's error, few %).
        hover = TUNNEL.fan_for_hover(f.v_T[0], s.z_target)
        assert fans[0] == pytest.approx(hover, rel=4 * s.initial_error)
        # The stored fan is the log's step function.
        np.testing.assert_array_equal(f.fan, fan_setting(f.fan_events, f.times))
        z = f.position[:, 2]
        in_view.append(np.mean(z < 2.05))
    # Kept in the lower 2 m (front/left windows of module 1) most of the time (hard: a large
    # initial error can send the brand to the top for a while).
    if preset == "hard":
        assert np.mean(in_view) > 0.6
    else:
        assert min(in_view) > 0.8


def test_burning_brand_is_trimmed_down():
    # v_T falls as it burns, so the operator lowers the fan overall.
    for seed in range(3):
        f = simulate_flight(TUNNEL, SAMPLES[seed], preset_settings("standard", 30.0), seed=seed)
        assert f.fan_events[-1][1] < f.fan_events[0][1] - 5.0


def test_flow_lag_delays_the_air():
    # A fan step reaches the air through the lag: the stored air speed follows effective_fan.
    air = replace(TUNNEL.air, flow_lag=2.5, turbulence_intensity=0.0)
    f = simulate_flight(TUNNEL, SAMPLES[0], preset_settings("standard", 15.0), air=air, seed=2)
    assert len(f.fan_events) > 1
    np.testing.assert_allclose(f.fan_effective, effective_fan(f.fan_events, f.times, 2.5))
    np.testing.assert_allclose(f.air_speed, TUNNEL.air_speed(f.position[:, 2], f.fan_effective,
                                                             air), rtol=1e-12)
    t1, f1 = f.fan_events[1]
    k = np.searchsorted(f.times, t1 + 2.5)
    f_prev = f.fan_effective[np.searchsorted(f.times, t1) - 1]
    # One lag after a step, ~63 % of the way there.
    frac = (f.fan_effective[k] - f_prev) / (f1 - f_prev)
    assert frac == pytest.approx(1 - np.exp(-1), abs=0.05)
