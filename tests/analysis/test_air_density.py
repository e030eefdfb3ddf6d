"""The air density's own uncertainty (fbtrack.analysis.air): the partial derivatives against
finite differences, a hand-computed dry-air case, linear propagation against Monte Carlo, the
combined intervals of v_T in standard air and C_d A / m against Monte Carlo and by hand, the
environment log's variation, and the [analyse] keys that override the sensors' accuracy."""

from __future__ import annotations

import math
from datetime import datetime, timedelta

import numpy as np
import pytest

from fbtrack.analysis.air import (
    DEFAULT_HUMIDITY_SD,
    DEFAULT_PRESSURE_SD,
    DEFAULT_TEMPERATURE_SD,
    SensorAccuracy,
    air_density_from_log,
    combined_interval,
    density_partials,
    density_sd,
)
from fbtrack.analysis.settings import AnalyseSettings
from fbtrack.errors import InputError
from fbtrack.io.toa5 import write_toa5
from fbtrack.physics import air_density

Z90 = 1.6448536269514722


def test_defaults_are_the_datasheets_accuracy_as_rectangular_sigmas():
    assert DEFAULT_TEMPERATURE_SD == pytest.approx(0.4 / math.sqrt(3))      # CS215: +-0.4 C
    assert DEFAULT_PRESSURE_SD == pytest.approx(100.0 / math.sqrt(3))       # CS100: +-1.0 hPa
    assert DEFAULT_HUMIDITY_SD == pytest.approx(0.04 / math.sqrt(3))        # CS215: +-4 % RH


@pytest.mark.parametrize("state", [(20.0, 101_325.0, 0.5), (5.0, 94_600.0, 0.1),
                                   (35.0, 88_000.0, 0.9)])
def test_partials_match_finite_differences(state):
    t, p, h = state
    d = density_partials(t, p, h)
    steps = (1e-4, 1e-1, 1e-6)
    for i, step in enumerate(steps):
        hi, lo = list(state), list(state)
        hi[i] += step
        lo[i] -= step
        fd = (air_density(*hi) - air_density(*lo)) / (2 * step)
        assert d[i] == pytest.approx(fd, rel=1e-6)


def test_dry_air_by_hand():
    # rho = p / (R_d T) for dry air, so sd/rho = sqrt((sd_p/p)^2 + (sd_T/T)^2):
    # 100 kPa, 20 C, +-50 Pa, +-0.5 K: rho = 1e5 / (287.05 * 293.15) = 1.188372 kg/m^3,
    # sd/rho = sqrt(5e-4^2 + (0.5/293.15)^2) = 1.77739e-3.
    rho, sd = density_sd(20.0, 100_000.0, 0.0, 0.5, 50.0, 0.0)
    assert rho == pytest.approx(1.188372, rel=1e-6)
    assert sd / rho == pytest.approx(1.77739e-3, rel=1e-5)
    # Humidity's sensitivity at RH = 0 is p_sat (1/R_v - 1/R_d) / T (vapour is lighter).
    d_rh = density_partials(20.0, 100_000.0, 0.0)[2]
    p_sat = 611.21 * math.exp((18.678 - 20 / 234.5) * (20 / 277.14))
    assert d_rh == pytest.approx(p_sat * (1 / 461.5 - 1 / 287.05) / 293.15, rel=1e-12)
    assert d_rh < 0


def test_linear_propagation_agrees_with_monte_carlo():
    rng = np.random.default_rng(7)
    t, p, h = 25.0, 94_600.0, 0.6
    s = (1.5, 400.0, 0.08)               # wider than the sensors, so the curvature shows
    rho, sd = density_sd(t, p, h, *s)
    n = 200_000
    draws = np.column_stack([rng.normal(t, s[0], n), rng.normal(p, s[1], n),
                             np.clip(rng.normal(h, s[2], n), 0, 1)])
    mc = np.array([air_density(*x) for x in draws[:20_000]])
    # 20 000 draws: the sd's own sampling error is 0.5 %; the formula is nearly linear here.
    assert mc.std(ddof=1) == pytest.approx(sd, rel=0.02)
    assert mc.mean() == pytest.approx(rho, rel=2e-4)


def test_combined_interval_by_hand_and_against_monte_carlo():
    v, lo, hi, r = 4.0, 3.8, 4.2, 0.01
    # v_T in standard air, q = v sqrt(rho / rho_std): a = 1, b = 1/2.
    q = v * math.sqrt(1.15 / 1.204)
    qlo, qhi = combined_interval(q, v, lo, hi, r, 1.0, 0.5)
    assert qlo == pytest.approx(q * math.exp(-math.hypot(math.log(4 / 3.8), Z90 * 0.005)))
    assert qhi == pytest.approx(q * math.exp(math.hypot(math.log(4.2 / 4), Z90 * 0.005)))
    # No density uncertainty: the formula applied to v_T's ends (exact).
    assert combined_interval(q, v, lo, hi, 0.0, 1.0, 0.5) == pytest.approx(
        (q * lo / v, q * hi / v))
    # C_d A / m = 2 g / (rho v^2): a = -2, b = -1, the ends swap.
    c = 2 * 9.80665 / (1.15 * v * v)
    clo, chi = combined_interval(c, v, lo, hi, 0.0, -2.0, -1.0)
    assert (clo, chi) == pytest.approx((c * (v / hi) ** 2, c * (v / lo) ** 2))
    assert math.isnan(combined_interval(q, v, float("nan"), hi, r, 1.0, 0.5)[0])

    # Monte Carlo: log-normal v_T (90 % interval ln-symmetric, 3 % sigma) and normal rho (2 %).
    rng = np.random.default_rng(3)
    n = 400_000
    s_v, r = 0.03, 0.02
    vs = v * np.exp(rng.normal(0, s_v, n))
    rhos = 1.15 * (1 + rng.normal(0, r, n))
    vlo, vhi = v * math.exp(-Z90 * s_v), v * math.exp(Z90 * s_v)
    for a, b, qs in ((1.0, 0.5, vs * np.sqrt(rhos / 1.204)),
                     (-2.0, -1.0, 2 * 9.80665 / (rhos * vs ** 2))):
        q0 = float(np.median(qs))
        flo, fhi = combined_interval(q0, v, vlo, vhi, r, a, b)
        mlo, mhi = np.quantile(qs, [0.05, 0.95])
        assert flo == pytest.approx(mlo, rel=2e-3) and fhi == pytest.approx(mhi, rel=2e-3)


def _log(path, temps, rh_pct, p_hpa):
    n = len(temps)
    start = datetime(2026, 3, 2, 10, 0, 0)
    write_toa5(path, [start + timedelta(seconds=1.0 * i) for i in range(n)],
               {"AirT_room": np.asarray(temps, float), "RH_room": np.asarray(rh_pct, float),
                "BP_mbar": np.asarray(p_hpa, float), "AirT_exit": np.asarray(temps) + 3.0},
               {"AirT_room": "Deg C", "RH_room": "%", "BP_mbar": "mbar", "AirT_exit": "Deg C"})
    return path


def test_the_logs_variation_adds_to_the_sensors(tmp_path):
    temps = [19.0, 20.0, 21.0, 20.0]               # sd (ddof 1) = sqrt(2/3) K
    log = _log(tmp_path / "env.dat", temps, [40, 40, 40, 40], [946.0] * 4)
    air = air_density_from_log(log)
    assert air.n_samples == 4 and air.temperature_c == pytest.approx(20.0)
    assert air.temperature_spread_sd == pytest.approx(math.sqrt(2 / 3))
    assert air.pressure_spread_sd == 0.0 and air.humidity_spread_sd == 0.0
    rho, sd = density_sd(20.0, 94_600.0, 0.4, math.hypot(DEFAULT_TEMPERATURE_SD,
                                                          math.sqrt(2 / 3)),
                         DEFAULT_PRESSURE_SD, DEFAULT_HUMIDITY_SD)
    assert air.rho == pytest.approx(rho, rel=1e-12) and air.rho_sd == pytest.approx(sd)
    assert air.rho_lo90 == pytest.approx(rho - Z90 * sd)
    # A steady log: the sensors alone, about 0.1 % of rho (T dominates: 0.23 K of 293 K).
    steady = air_density_from_log(_log(tmp_path / "s.dat", [20.0] * 5, [40] * 5, [946.0] * 5))
    assert 0.0008 < steady.rel_sd < 0.0012
    assert "CS215" in steady.describe()
    # Sensors stated in [analyse]: those are used, and said.
    acc = SensorAccuracy.from_settings(AnalyseSettings.from_table(
        {"air_temperature_sd": 0.05, "air_pressure_sd": 10.0, "air_humidity_sd": 0.01}))
    fine = air_density_from_log(tmp_path / "s.dat", acc)
    assert fine.rho_sd == pytest.approx(density_sd(20.0, 94_600.0, 0.4, 0.05, 10.0, 0.01)[1])
    assert "[analyse]" in fine.source
    assert SensorAccuracy.from_settings(AnalyseSettings()).source == SensorAccuracy().source


def test_unknown_or_bad_analyse_keys_are_errors_naming_them(tmp_path):
    with pytest.raises(InputError, match=r"unknown key 'air_temp_sd'"):
        AnalyseSettings.from_table({"air_temp_sd": 0.1}, tmp_path / "experiment.toml")
    with pytest.raises(InputError, match=r"air_pressure_sd must be >= 0"):
        AnalyseSettings.from_table({"air_pressure_sd": -5.0}, tmp_path / "experiment.toml")
