"""Burning: the mass law, v_T(t), phase durations, re-flaming, flame flicker and glow."""

from __future__ import annotations

import numpy as np
import pytest

from fbtrack.models import load_samples, load_tunnel
from fbtrack.synth.burning import (
    BurningSettings,
    ar1,
    draw_schedule,
    flame_intensity,
    glow_intensity,
    mean_projected_area,
    terminal_velocity,
    vertical_projected_area,
)
from fbtrack.synth.physics import preset_settings, quaternion_matrix, simulate_flight

G = 9.81
TUNNEL = load_tunnel()
SAMPLES = list(load_samples().values())


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_mass_follows_the_two_phase_law(seed):
    sample = SAMPLES[seed]
    settings = preset_settings("standard", 40.0).burning
    sch = draw_schedule(sample, settings, 40.0, np.random.default_rng(seed))
    t = np.linspace(0, 40, 40001)
    m = sch.mass(t)
    assert m[0] == pytest.approx(sample.wet_mass)
    # Flame-out leaves 20-30 % of the dry mass as char; burnout a few % as residue.
    assert 0.20 <= sch.m_char / sample.dry_mass <= 0.30
    assert 0.03 <= sch.m_ash / sample.dry_mass <= 0.08
    assert sch.mass(np.array([sch.t_flame_out]))[0] == pytest.approx(sch.m_char, rel=1e-12)
    assert sch.mass(np.array([sch.t_burnout]))[0] == pytest.approx(sch.m_ash, rel=1e-12)
    # Flaming: dm/dt = -m / tau_f, i.e. log m linear with slope -1/tau_f.
    fl = t < sch.t_flame_out - 0.01
    slope = np.polyfit(t[fl], np.log(m[fl]), 1)[0]
    assert slope == pytest.approx(-1 / sch.tau_f, rel=1e-9)
    # Glowing: m^p linear in time (char oxidation dm/dt = -k m^(1-p)), p = 3/4 - 3e/2.
    assert sch.p == pytest.approx(0.75 - 1.5 * settings.shrink_exponent)
    gl = (t > sch.t_flame_out + 0.01) & (t < sch.t_burnout - 0.01)
    coef, res, *_ = np.polyfit(t[gl], m[gl] ** sch.p, 1, full=True)
    assert coef[0] == pytest.approx(-sch.glow_rate, rel=1e-9)
    # The closed forms solve the stated ODEs (finite differences vs the rate laws).
    dm = np.gradient(m, t)
    rate = sch.mass_rate(t)
    inside = fl | gl
    np.testing.assert_allclose(dm[inside][1:-1], rate[inside][1:-1], rtol=1e-5)
    # Burnout: constant.
    assert np.all(m[t >= sch.t_burnout] == sch.m_ash)
    assert np.all(np.diff(m) <= 0)


@pytest.mark.parametrize("seed", [0, 5])
def test_flight_v_T_and_size_follow_the_mass(seed):
    sample = SAMPLES[seed]
    f = simulate_flight(TUNNEL, sample, preset_settings("standard", 20.0), seed=seed)
    b = preset_settings("standard", 20.0).burning
    # Self-similar shrinking dims = dims0 (m/m0)^(1/3) ...
    dims0 = np.array([sample.L, sample.W, sample.D])
    np.testing.assert_allclose(f.dims, dims0 * (f.mass[:, None] / sample.wet_mass) ** (1 / 3),
                               rtol=1e-12)
    # ... and v_T = sqrt(2 g m / (rho C_d S/4)).
    v = np.sqrt(2 * G * f.mass / (f.rho_air * b.cd * mean_projected_area(f.dims)))
    np.testing.assert_allclose(f.v_T, v, rtol=1e-12)
    # v_T varies slowly (well under the hover response, |dv_T/dt| < 0.5 m/s^2) and falls.
    assert np.abs(np.gradient(f.v_T, f.times)).max() < 0.5
    assert f.v_T[-1] < 0.75 * f.v_T[0]
    assert 4.0 < f.v_T[0] < 10.0  # physics.md 6: flat 6.6 m/s, edge-on 8.5 m/s (mid sample)


def test_hard_preset_modulates_v_T_with_the_tumble():
    sample = SAMPLES[2]
    settings = preset_settings("hard", 10.0)
    f = simulate_flight(TUNNEL, sample, settings, seed=4)
    a = settings.burning.tumble_modulation
    smooth = terminal_velocity(f.mass, settings.burning.cd * mean_projected_area(f.dims),
                               f.rho_air)
    R = quaternion_matrix(f.orientation)
    expected = (mean_projected_area(f.dims) / vertical_projected_area(f.dims, R)) ** (a / 2)
    ratio = f.v_T / smooth / expected
    assert np.std(ratio) / np.mean(ratio) < 1e-9  # the same modulation, up to normalisation
    assert np.std(f.v_T / smooth) > 0.02  # and it is visible


def test_projected_areas_of_a_box():
    dims = np.array([0.1, 0.05, 0.03])
    assert mean_projected_area(dims) == pytest.approx(0.5 * (0.005 + 0.003 + 0.0015))
    flat = np.eye(3)  # D along z: the broad face L x W faces the flow
    assert vertical_projected_area(dims, flat) == pytest.approx(0.1 * 0.05)
    edge = np.array([[0, 0, 1.0], [0, 1.0, 0], [-1.0, 0, 0]])  # L along z: end-on
    assert vertical_projected_area(dims, edge) == pytest.approx(0.05 * 0.03)
    # Cauchy: the average over uniformly random orientations is S/4.
    rng = np.random.default_rng(0)
    q = rng.standard_normal((20000, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    mean = vertical_projected_area(np.broadcast_to(dims, (20000, 3)), quaternion_matrix(q)).mean()
    assert mean == pytest.approx(mean_projected_area(dims), rel=0.01)


def test_phase_durations_scale_with_the_run():
    # A 20 s run shows all three phases, with burnout seen for >= 20 % of it.
    for preset in ("easy", "standard", "hard"):
        for seed in range(30):
            b = preset_settings(preset, 20.0).burning
            sch = draw_schedule(SAMPLES[seed % 10], b, 20.0, np.random.default_rng(seed))
            assert 0 < sch.t_flame_out < sch.t_burnout <= 0.8 * 20.0 + 1e-9
            labels = {p for p, a, e in sch.intervals(20.0) if e > a}
            assert labels == {"flaming", "glowing", "burnout"}
    # Long runs have the paper's medians: flaming ~7 s, glowing ~21 s.
    b = preset_settings("standard", 100.0).burning
    rng = np.random.default_rng(1)
    draws = [draw_schedule(SAMPLES[k % 10], b, 100.0, rng) for k in range(400)]
    flaming = np.median([d.t_flame_out for d in draws])
    glowing = np.median([d.t_burnout - d.t_flame_out for d in draws])
    assert flaming == pytest.approx(7.0, rel=0.05)
    assert glowing == pytest.approx(21.0, rel=0.05)


def test_reflaming_probability_and_placement():
    hard = preset_settings("hard", 60.0).burning
    std = preset_settings("standard", 60.0).burning
    rng = np.random.default_rng(7)
    n = 3000
    hard_draws = [draw_schedule(SAMPLES[k % 10], hard, 60.0, rng) for k in range(n)]
    frac = np.mean([len(d.reflame) > 0 for d in hard_draws])
    assert 0.10 < frac < 0.14  # ~12 % (Ellis 2013: 18/146)
    for d in hard_draws:
        for t0, t1 in d.reflame:
            assert d.t_flame_out < t0 < t1 < d.t_burnout
            t = np.linspace(t0 + 1e-3, t1 - 1e-3, 5)
            assert set(d.phase(t)) == {"flaming"}
    assert not any(draw_schedule(SAMPLES[0], std, 60.0, rng).reflame for _ in range(200))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_flame_flickers_at_5_to_11_hz_and_glow_is_steady(seed):
    b = BurningSettings(flaming_duration=20.0, glowing_duration=20.0)
    sch = draw_schedule(SAMPLES[seed * 3], b, 60.0, np.random.default_rng(seed))
    dt = 1 / 240
    t = np.arange(0, 60, dt)
    rng = np.random.default_rng(seed)
    flame = flame_intensity(sch, t, b, rng)
    glow = glow_intensity(sch, t, b, rng)
    assert 0 <= flame.min() and flame.max() <= 1 and 0 <= glow.min() and glow.max() <= 1
    ph = sch.phase(t)
    assert np.all(flame[ph != "flaming"] == 0) and np.all(flame[ph == "flaming"] > 0)
    assert np.all(glow[ph == "burnout"] == 0) and np.all(glow[ph != "burnout"] > 0)

    def band_fraction(x):
        x = x - x.mean()
        power = np.abs(np.fft.rfft(x * np.hanning(len(x)))) ** 2
        freq = np.fft.rfftfreq(len(x), dt)
        peak = freq[1:][np.argmax(power[1:])]
        return peak, power[(freq >= 4.5) & (freq <= 11.5)].sum() / power[freq > 0.2].sum()

    fl = (t > 1) & (t < sch.t_flame_out - 1)
    peak, frac = band_fraction(flame[fl])
    assert 5.0 <= peak <= 11.0 and frac > 0.8
    gl = (t > sch.t_flame_out + 1) & (t < sch.t_burnout - 1)
    _, frac_glow = band_fraction(glow[gl])
    assert frac_glow < 0.01
    # Glow brightens while char forms, then dims towards burnout.
    after_flame_out = (t > sch.t_flame_out) & (t < sch.t_flame_out + 2)
    assert glow[t < 1].mean() < glow[fl].mean() < glow[after_flame_out].mean()
    assert glow[(t > sch.t_burnout - 2) & (t < sch.t_burnout)].mean() < 0.3


def test_non_burning_body():
    b = BurningSettings(burning=False)
    sch = draw_schedule(SAMPLES[0], b, 10.0, np.random.default_rng(0))
    t = np.linspace(0, 10, 100)
    assert np.all(sch.mass(t) == SAMPLES[0].wet_mass)
    assert set(sch.phase(t)) == {"burnout"}
    rng = np.random.default_rng(0)
    assert np.all(flame_intensity(sch, t, b, rng) == 0)
    assert np.all(glow_intensity(sch, t, b, rng) == 0)


def test_ar1_matches_the_recursion():
    rng = np.random.default_rng(3)
    for a in (0.0, 0.3, 0.999, np.exp(-1 / 2400 / 0.5)):
        w = rng.standard_normal((30000, 2))
        x = ar1(w, a)
        ref = np.empty_like(w)
        ref[0] = w[0]
        for k in range(1, len(w)):
            ref[k] = a * ref[k - 1] + np.sqrt(1 - a * a) * w[k]
        np.testing.assert_allclose(x, ref, rtol=1e-9, atol=1e-9)
