"""The cross-sample science (fbtrack.analysis.cross_sample) on five fake experiments whose
results are written through the pipeline's own writers and analysers (write_trajectory,
phase_runs, terminal_velocity_by_phase, write_toa5), with known phase durations, v_T and
trends: the tables against the truth and against closed forms.

:func:`make_campaign` is also used by tests/test_campaign_report.py.
"""

from __future__ import annotations

import math
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from fbtrack.analysis.air import (
    DEFAULT_HUMIDITY_SD,
    DEFAULT_PRESSURE_SD,
    DEFAULT_TEMPERATURE_SD,
    density_sd,
)
from fbtrack.analysis.cross_sample import (
    RHO_STANDARD,
    bounded_median_interval,
    cross_sample,
    median_interval,
    power_law_fit,
    proportion_interval,
    read_experiment_results,
    trend_comparison,
)
from fbtrack.analysis.phases import phase_runs
from fbtrack.analysis.velocity import ALBINI_SLOPE, terminal_velocity_by_phase
from fbtrack.io.atomic import atomic_write_text
from fbtrack.io.results import write_trajectory
from fbtrack.io.toa5 import write_toa5

DT = 1.0 / 30.0
EPS = 0.05          # m/s: the alternating "noise" on v_T
HALF = 0.2          # m/s: half-width of the per-frame 90 % interval
C_SIGMA = 3.0       # v_T = C_SIGMA * sqrt(surface density): the drag balance's law
SLOPES = {"flaming": 0.0, "glowing": -0.04, "burnout": 0.0}   # m/s^2, dv_T/dt per phase
#: name -> (W m, D m, wet mass kg, phase runs as (phase, frames), environment (C, hPa, %RH)).
#: Frames per run are even: each run's v_T is symmetric about the sample's v_T, so every median
#: is the sample's v_T exactly. "e" re-flames (its v_T has no trend: its phases' runs are split).
SAMPLES = {
    "a": (0.040, 0.030, 0.010, [("flaming", 180), ("glowing", 540), ("burnout", 60)],
          (25.0, 950.0, 40.0)),
    "b": (0.050, 0.025, 0.015, [("flaming", 210), ("glowing", 630), ("burnout", 60)],
          (15.0, 1000.0, 60.0)),
    "c": (0.060, 0.040, 0.020, [("flaming", 240), ("glowing", 720), ("burnout", 90)], None),
    "d": (0.055, 0.035, 0.027, [("flaming", 300), ("glowing", 900), ("burnout", 60)],
          (20.0, 1013.25, 0.0)),
    "e": (0.045, 0.030, 0.012, [("flaming", 150), ("glowing", 60), ("flaming", 30),
                                ("glowing", 480), ("burnout", 60)], None),
}
L = 0.10


def true_vt(name: str) -> float:
    w, _, m, _, _ = SAMPLES[name]
    return C_SIGMA * math.sqrt(m / (L * w))


def hand_density(t_c: float, p_hpa: float, rh_pct: float) -> float:
    """Moist air by hand: p_v = RH p_sat(T) (Buck), rho = (p - p_v)/(R_d T) + p_v/(R_v T)."""
    p_sat = 611.21 * math.exp((18.678 - t_c / 234.5) * (t_c / (257.14 + t_c)))
    p_v = rh_pct / 100.0 * p_sat
    t_k = t_c + 273.15
    return (100.0 * p_hpa - p_v) / (287.05 * t_k) + p_v / (461.5 * t_k)


def _series(name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(time s, phase labels, v_T m/s) per frame."""
    v0 = true_vt(name)
    trend = name != "e"
    times, labels, vts = [], [], []
    k0 = 0
    for phase, n in SAMPLES[name][3]:
        k = np.arange(n)
        t = (k0 + k) * DT
        s = SLOPES[phase] if trend else 0.0
        vts.append(v0 + s * (t - t.mean()) + EPS * (-1.0) ** k)
        times.append(t)
        labels += [phase] * n
        k0 += n
    return np.concatenate(times), np.array(labels, dtype=object), np.concatenate(vts)


def make_experiment(root: Path, name: str, velocity_table: bool = False) -> Path:
    """A fake experiment folder: its experiment and sample files, an environment log (TOA5)
    where SAMPLES gives one, and results/ as the fit and report leave them (sample "c"'s phase
    runs with their bounds, each change 1 frame + 0.1 s, the others' as an older fbtrack left
    them, without)."""
    w, d, m, _, env = SAMPLES[name]
    folder = root / name
    (folder / "logs").mkdir(parents=True)
    (folder / "sample.toml").write_text(
        f'units = {{ length = "m", mass = "kg" }}\nmoisture_content = 0.046\n\n'
        f'[[samples]]\nid = "S{name}"\nL = {L}\nW = {w}\nD = {d}\nwet_mass = {m}\n')
    text = f'[experiment]\nname = "{name}"\n\n[models]\nsample = "sample.toml"\n'
    if env is not None:
        text += '\n[logs]\nenvironment = "logs/environment.dat"\n'
        n = 50
        start = datetime(2026, 3, 2, 10, 0, 0)
        write_toa5(folder / "logs" / "environment.dat",
                   [start + timedelta(seconds=0.2 * i) for i in range(n)],
                   {"AirT_room": np.full(n, env[0]), "RH_room": np.full(n, env[2]),
                    "BP_mbar": np.full(n, env[1]), "AirT_exit": np.full(n, env[0] + 3.0)},
                   {"AirT_room": "Deg C", "RH_room": "%", "BP_mbar": "mbar",
                    "AirT_exit": "Deg C"})
    (folder / "experiment.toml").write_text(text)
    t, labels, v = _series(name)
    res = folder / "results"
    n = len(t)
    speed = np.full(n, 0.55)                      # every frame in the 0.5-0.6 m/s bin
    vz = 0.3 * np.sin(2 * np.pi * t / 5.0)
    zero = np.zeros(n)
    q = {"x": {"median": zero}, "y": {"median": zero}, "z": {"median": 1.0 + zero},
         "vx": {"median": 0.1 * np.cos(t)}, "vy": {"median": zero}, "vz": {"median": vz},
         "speed": {"median": speed},
         "v_T": {"median": v, "lo90": v - HALF, "hi90": v + HALF}}
    write_trajectory(res, t, q)
    runs = phase_runs(t, labels, 0.5)
    if name == "c":     # its report was made by this fbtrack: its runs carry their bounds
        from fbtrack.analysis.phases import phase_run_bounds

        runs = phase_run_bounds(runs, pd.DataFrame({"time": t, "phase": labels}))
    vt = terminal_velocity_by_phase(t, v, labels, v - HALF, v + HALF)
    atomic_write_text(res / "tables" / "phase_runs.csv", runs.to_csv(index=False))
    atomic_write_text(res / "tables" / "vt_by_phase.csv", vt.to_csv(index=False))
    if velocity_table:
        from fbtrack.analysis.velocity import velocity_time_distributions

        traj = pd.DataFrame({"speed": np.where(t < 10.0, 1.25, 0.55),
                             "both": t < 20.0})
        dist = velocity_time_distributions({"estimate": traj, "baseline": traj}, DT,
                                           mask_column="both")
        atomic_write_text(res / "tables" / "velocity_time.csv", dist.to_csv(index=False))
    atomic_write_text(res / "report.html", f"<html>{name}</html>")
    return folder


def make_campaign(root: Path, with_reference: bool = True) -> Path:
    """The five fake experiments (and a reference run "ref", a copy of "a" with a
    [reference] table) under ``root/runs`` and a campaign file listing them."""
    runs = root / "runs"
    for name in SAMPLES:
        make_experiment(runs, name, velocity_table=(name == "b"))
    refs = ""
    if with_reference:
        ref = make_experiment(runs / "refs", "a")
        toml = ref / "experiment.toml"
        toml.write_text(toml.read_text().replace('name = "a"', 'name = "ref"') +
                        "\n[reference]\nv_T = 4.2\nv_T_sd = 0.1\n")
        refs = 'reference = ["runs/refs/a"]\n'
    path = root / "campaign.toml"
    path.write_text('[campaign]\nname = "fake"\nresults = "out"\n\n[[day]]\nname = "d1"\n'
                    f'experiments = ["runs/*"]\n{refs}')
    return path


@pytest.fixture(scope="module")
def cs(tmp_path_factory):
    root = tmp_path_factory.mktemp("xs")
    for name in SAMPLES:
        make_experiment(root, name, velocity_table=(name == "b"))
    results = [read_experiment_results(root / n) for n in SAMPLES]
    return cross_sample(results)


def test_drag_characteristic_and_standard_air_against_hand_calculations(cs):
    drag = cs.drag.set_index(["experiment", "period"])
    for name, (_, _, _, _, env) in SAMPLES.items():
        v = true_vt(name)
        for period in ("flight", "flaming", "glowing", "burnout"):
            r = drag.loc[(name, period)]
            assert r["v_T (m/s)"] == pytest.approx(v, abs=1e-12)
            assert r["v_T_lo90 (m/s)"] == pytest.approx(v - HALF, abs=1e-12)
            assert r["v_T_hi90 (m/s)"] == pytest.approx(v + HALF, abs=1e-12)
            # g / v_T^2 and its interval: the ends swap (it falls as v_T rises).
            g = 9.80665
            assert r["g/v_T^2 (1/m)"] == pytest.approx(g / v ** 2, rel=1e-12)
            assert r["g/v_T^2_lo90 (1/m)"] == pytest.approx(g / (v + HALF) ** 2, rel=1e-12)
            assert r["g/v_T^2_hi90 (1/m)"] == pytest.approx(g / (v - HALF) ** 2, rel=1e-12)
            rho = hand_density(*env) if env is not None else RHO_STANDARD
            assert r["rho_air (kg/m3)"] == pytest.approx(rho, rel=1e-9)
            c = 2 * g / (rho * v ** 2)
            assert r["CdA/m (m2/kg)"] == pytest.approx(c, rel=1e-9)
            if env is None:
                # Standard air assumed: no density uncertainty, v_T's interval alone.
                assert math.isnan(r["rho_air_sd (kg/m3)"])
                assert r["CdA/m_lo90 (m2/kg)"] == pytest.approx(2 * g / (rho * (v + HALF) ** 2),
                                                                rel=1e-9)
                assert r["CdA/m_hi90 (m2/kg)"] == pytest.approx(2 * g / (rho * (v - HALF) ** 2),
                                                                rel=1e-9)
                assert math.isnan(r["v_T_std (m/s)"])
                assert r["density_correction"] == "not applied: no environment log"
                assert r["rho_air_source"].startswith("standard air assumed")
            else:
                # The steady logs' density uncertainty is the sensors' (CS215 / CS100 defaults,
                # fbtrack.analysis.air), combined with v_T's in logs: a = -2, b = -1 for
                # C_d A / m, a = 1, b = 1/2 for v_T in standard air.
                _, sd = density_sd(env[0], 100 * env[1], env[2] / 100, DEFAULT_TEMPERATURE_SD,
                                   DEFAULT_PRESSURE_SD, DEFAULT_HUMIDITY_SD)
                assert r["rho_air_sd (kg/m3)"] == pytest.approx(sd, rel=1e-6)
                assert r["rho_air_hi90 (kg/m3)"] == pytest.approx(rho + 1.644854 * sd, rel=1e-6)
                z = 1.6448536
                up = math.hypot(2 * math.log(v / (v - HALF)), z * sd / rho)
                down = math.hypot(2 * math.log((v + HALF) / v), z * sd / rho)
                assert r["CdA/m_hi90 (m2/kg)"] == pytest.approx(c * math.exp(up), rel=1e-6)
                assert r["CdA/m_lo90 (m2/kg)"] == pytest.approx(c * math.exp(-down), rel=1e-6)
                f = math.sqrt(hand_density(*env) / 1.204)
                assert r["v_T_std (m/s)"] == pytest.approx(v * f, rel=1e-9)
                half = z * 0.5 * sd / rho
                assert r["v_T_std_lo90 (m/s)"] == pytest.approx(
                    v * f * math.exp(-math.hypot(math.log(v / (v - HALF)), half)), rel=1e-6)
                assert r["v_T_std_hi90 (m/s)"] == pytest.approx(
                    v * f * math.exp(math.hypot(math.log((v + HALF) / v), half)), rel=1e-6)
                # A per-mille effect beside v_T's own 5 %: wider, but barely.
                assert 0 < (v - HALF) * f - r["v_T_std_lo90 (m/s)"] < 1e-4
    # Sample a's air (25 C, 950 hPa, 40 %: p_sat 3169 Pa, p_v 1268 Pa) is thinner than
    # standard: 93732 / (287.05 * 298.15) + 1268 / (461.5 * 298.15) = 1.0952 + 0.0092 kg/m^3,
    # so v_T in standard air is lower by sqrt(1.1044 / 1.204) = 0.9578.
    a = drag.loc[("a", "flight")]
    assert a["rho_air (kg/m3)"] == pytest.approx(1.1044, abs=1e-4)
    assert a["v_T_std (m/s)"] / a["v_T (m/s)"] == pytest.approx(0.9578, abs=1e-4)
    # Dry standard air itself: no change.
    assert drag.loc[("d", "flight")]["v_T_std (m/s)"] == pytest.approx(true_vt("d"), rel=2e-4)
    assert any("not applied to c, e" in n for n in cs.notes)


def test_table1_measured_columns_beside_the_samples_own(cs):
    t = cs.samples.set_index("experiment")
    for name, (w, d, m, runs, _) in SAMPLES.items():
        r = t.loc[name]
        assert r["ID"] == f"S{name}"
        assert r["W (cm)"] == pytest.approx(100 * w) and r["D (cm)"] == pytest.approx(100 * d)
        assert r["M_w (g)"] == pytest.approx(1000 * m)
        assert r["M_d (g)"] == pytest.approx(1000 * m / 1.046)
        assert r["AR1 (L/W)"] == pytest.approx(L / w)
        for phase in ("flaming", "glowing", "burnout"):
            frames = sum(n for p, n in runs if p == phase)
            assert r[f"{phase} (s)"] == pytest.approx(frames * DT, abs=1e-9)
        assert r["re-flaming (runs)"] == (1 if name == "e" else 0)
        assert r["v_T flight (m/s)"] == pytest.approx(true_vt(name), abs=1e-12)
        assert r["v_T_hi90 glowing (m/s)"] == pytest.approx(true_vt(name) + HALF, abs=1e-12)
        if name != "e":
            lo, hi = r["dv_T/dt_lo90 glowing (m/s2)"], r["dv_T/dt_hi90 glowing (m/s2)"]
            assert lo < SLOPES["glowing"] < hi
        assert r["CdA/m_lo90 flight (m2/kg)"] < r["CdA/m flight (m2/kg)"] < \
            r["CdA/m_hi90 flight (m2/kg)"]


def test_phase_statistics_across_samples(cs):
    ph = cs.phases.set_index("experiment")
    assert ph.loc["e", "flaming (s)"] == pytest.approx(180 * DT)
    assert ph.loc["e", "flaming runs"] == 2 and ph.loc["e", "re-flaming (runs)"] == 1
    assert ph.loc["b", "glowing start (s)"] == pytest.approx(210 * DT)
    assert ph.loc["c", "burnout start (s)"] == pytest.approx(960 * DT)
    st = cs.phase_stats.set_index(["phase", "quantity"])
    durations = np.array([sum(n for p, n in SAMPLES[s][3] if p == "glowing") * DT
                          for s in SAMPLES])
    g = st.loc[("glowing", "duration")]
    assert g["median"] == pytest.approx(np.median(durations))
    # Five samples: the 90 % distribution-free interval of the median is [min, max], exact
    # coverage 1 - 2/32.
    assert g["median_lo90"] == pytest.approx(durations.min())
    assert g["median_hi90"] == pytest.approx(durations.max())
    assert g["median_coverage"] == pytest.approx(1 - 2 / 32)
    half = stats.t.ppf(0.95, 4) * durations.std(ddof=1) / math.sqrt(5)
    assert g["mean_lo90_nominal"] == pytest.approx(durations.mean() - half)
    # One sample (c) has bounds, 1 frame + 0.1 s below at each end of its glowing run: the
    # mean's interval is widened by their mean over the five samples.
    assert g["mean_lo90"] == pytest.approx(durations.mean() - half - (DT + 0.2) / 5)
    assert g["bounds"] == 1
    re = st.loc[("re-flaming", "fraction of samples")]
    assert re["mean"] == pytest.approx(0.2) and re["re-flaming runs"] == 1
    # Clopper-Pearson for 1 of 5 at 90 %: [1 - 0.95^(1/5), 1 - 0.05^(1/5)] (closed forms of
    # the beta quantiles at k = 1 and k = n - 1 ... here the lower end is 1 - 0.95^(1/5)).
    assert re["mean_lo90"] == pytest.approx(1 - 0.95 ** 0.2, rel=1e-9)
    # Pooled frame times: every glowing frame of every sample.
    assert len(cs.phase_times["glowing"]) == sum(
        n for s in SAMPLES for p, n in SAMPLES[s][3] if p == "glowing")


def test_median_and_proportion_intervals_closed_forms():
    med, lo, hi, cover = median_interval(range(1, 21))
    # n = 20: k = 6 is the largest with 1 - 2 P(B <= k-1) >= 0.9 (P(B <= 5) = 0.0207).
    assert (med, lo, hi) == (10.5, 6.0, 15.0)
    assert cover == pytest.approx(1 - 2 * stats.binom.cdf(5, 20, 0.5))
    assert math.isnan(median_interval([1, 2, 3, 4])[1])      # n < 5: no 90 % interval
    frac, lo, hi = proportion_interval(0, 10)
    assert (frac, lo) == (0.0, 0.0) and hi == pytest.approx(1 - 0.05 ** 0.1)


def test_v_T_against_the_sample_recovers_the_square_root_law(cs):
    fits = cs.size_fits.set_index(["period", "predictor"])
    f = fits.loc[("flight", "surface density (kg/m2)")]
    assert f["n"] == 5 and f["exponent"] == pytest.approx(0.5, abs=1e-9)
    assert f["prefactor"] == pytest.approx(C_SIGMA, rel=1e-9)
    assert f["exponent_lo90"] == pytest.approx(0.5, abs=1e-6)      # exact: no scatter
    assert f["exponent_expected"] == 0.5
    # Against mass alone (the widths differ) the exponent has a real interval; check it
    # against a hand least-squares fit in logs.
    m = np.array([SAMPLES[s][2] for s in SAMPLES])
    v = np.array([true_vt(s) for s in SAMPLES])
    res = stats.linregress(np.log(m), np.log(v))
    q = stats.t.ppf(0.95, 3)
    fm = fits.loc[("flight", "wet mass (kg)")]
    assert fm["exponent"] == pytest.approx(res.slope)
    assert fm["exponent_hi90"] == pytest.approx(res.slope + q * res.stderr)
    assert math.isnan(power_law_fit([1, 2], [1, 2])["exponent"])


def test_trends_per_phase_and_their_comparison(cs):
    tr = cs.trends.set_index(["experiment", "phase"])
    for name in "abcd":
        n = dict((p, k) for p, k in SAMPLES[name][3])["glowing"]
        r = tr.loc[(name, "glowing")]
        # OLS slope of s (t - t_mean) + eps (-1)^k over n (even) frames: s - 6 eps / (dt (n^2-1))
        assert r["dv_T/dt (m/s2)"] == pytest.approx(-0.04 - 6 * EPS / (DT * (n * n - 1)),
                                                    abs=1e-10)
        assert r["dv_T/dt_lo90 (m/s2)"] < -0.04 < r["dv_T/dt_hi90 (m/s2)"]
        assert r["albini (m/s2)"] == pytest.approx(ALBINI_SLOPE)
    cmp = cs.trend_comparison.set_index("phase")
    g = cs.trends[cs.trends["phase"] == "glowing"]
    w = 1 / g["dv_T/dt_se (m/s2)"] ** 2
    mean = float((w * g["dv_T/dt (m/s2)"]).sum() / w.sum())
    assert cmp.loc["glowing", "weighted mean (m/s2)"] == pytest.approx(mean)
    assert cmp.loc["glowing", "weighted mean_hi90 (m/s2)"] == pytest.approx(
        mean + stats.norm.ppf(0.95) / math.sqrt(w.sum()))
    assert cmp.loc["glowing", "n_samples"] == 5


def test_trend_comparison_closed_form():
    t = pd.DataFrame({"experiment": ["p", "q"], "phase": ["glowing", "glowing"],
                      "dv_T/dt (m/s2)": [-0.02, -0.06], "dv_T/dt_se (m/s2)": [0.01, 0.01]})
    c = trend_comparison(t).iloc[0]
    assert c["weighted mean (m/s2)"] == pytest.approx(-0.04)
    assert c["weighted mean_se (m/s2)"] == pytest.approx(0.01 / math.sqrt(2))
    assert c["Q"] == pytest.approx(8.0) and c["dof"] == 1            # (0.02/0.01)^2 * 2
    assert c["p (same trend)"] == pytest.approx(stats.chi2.sf(8.0, 1))


def test_velocity_distributions_and_boxes_across_samples(cs):
    vt = cs.velocity_time
    a = vt[vt["experiment"] == "a"]
    assert set(a["source"]) == {"trajectory (every frame)"}
    frames = sum(n for _, n in SAMPLES["a"][3])
    assert a["visible (s)"].iloc[0] == pytest.approx(frames * DT)
    assert a["flight (s)"].iloc[0] == pytest.approx(frames * DT)
    row = a[np.isclose(a["bin_centre (m/s)"], 0.55)]
    assert row["time (s)"].iloc[0] == pytest.approx(frames * DT)
    assert a["time_smoothed (s)"].sum() == pytest.approx(frames * DT)
    b = vt[vt["experiment"] == "b"]                 # its report's table: both side views
    assert set(b["source"]) == {"report (both side views)"}
    assert b["visible (s)"].iloc[0] == pytest.approx(20.0, abs=DT)
    assert b[np.isclose(b["bin_centre (m/s)"], 1.25)]["time (s)"].iloc[0] == pytest.approx(
        10.0, abs=DT)
    mean = vt[vt["experiment"] == "mean"]
    each = vt[vt["experiment"] != "mean"].groupby("bin_centre (m/s)")["time_smoothed (s)"]
    assert np.allclose(mean["time_smoothed (s)"].to_numpy(), each.mean().to_numpy())
    assert (mean["time_smoothed_lo90 (s)"] <= mean["time_smoothed (s)"] + 1e-12).all()
    box = cs.velocity_box.set_index(["experiment", "component"])
    assert box.loc[("a", "speed"), "median (m/s)"] == pytest.approx(0.55)
    assert box.loc[("a", "vz"), "q3 (m/s)"] > 0 > box.loc[("a", "vz"), "q1 (m/s)"]


def test_bounded_median_interval_closed_form_and_containment():
    x = np.arange(1.0, 21.0)
    med, lo, hi, cover, mmin, mmax = bounded_median_interval(x, x - 0.5, x + 1.0)
    # n = 20: ranks 6 and 15 (as median_interval's), of the lower and the upper bounds.
    assert (med, lo, hi) == (10.5, 5.5, 16.0)
    assert cover == pytest.approx(1 - 2 * stats.binom.cdf(5, 20, 0.5))
    assert (mmin, mmax) == (10.0, 11.5)
    # Whatever the true values inside their bounds, their own interval lies inside this one.
    rng = np.random.default_rng(0)
    for _ in range(200):
        truth = rng.uniform(x - 0.5, x + 1.0)
        _, tlo, thi, _ = median_interval(truth)
        assert lo <= tlo and thi <= hi
    # No bounds (NaN): the nominal interval.
    nan = np.full(20, np.nan)
    assert bounded_median_interval(x, nan, nan)[:3] == median_interval(x)[:3]


def test_phase_bounds_flow_into_the_phase_tables(tmp_path):
    """Five samples whose phase runs carry bounds (each change 1 frame + 0.1 s either side,
    one with a 10-frame gap at its glowing start): the per-sample bounds and the median's
    interval taking them in."""
    from fbtrack.analysis.cross_sample import ExperimentResults, phase_statistics, phase_table
    from fbtrack.analysis.phases import phase_run_bounds

    results = []
    for name in SAMPLES:
        t, labels, _ = _series(name)
        seen = np.ones(len(t), int)
        if name == "b":
            seen[200:210] = 0                    # the last 10 flaming frames unseen
        s = pd.DataFrame({"time": t, "phase": labels, "n_seen": seen})
        runs = phase_run_bounds(phase_runs(t, labels, 0.5), s, resolution=0.1)
        results.append(ExperimentResults(name, sample=None, phase_runs=runs))
    ph = phase_table(results).set_index("experiment")
    a = ph.loc["a"]
    assert a["glowing (s)"] == pytest.approx(540 * DT)
    # glowing: each end in (last frame of the old phase - 0.1 s, first of the new + 0.1 s].
    assert a["glowing_lo (s)"] == pytest.approx(540 * DT - DT - 0.2)
    assert a["glowing_hi (s)"] == pytest.approx(540 * DT + DT + 0.2)
    assert a["glowing start_lo (s)"] == pytest.approx(180 * DT - DT - 0.1)
    assert a["glowing start_hi (s)"] == pytest.approx(180 * DT + 0.1)
    b = ph.loc["b"]
    assert b["glowing start_lo (s)"] == pytest.approx(199 * DT - 0.1)     # the gap: 11 frames
    st = phase_statistics(phase_table(results)).set_index(["phase", "quantity"])
    g = st.loc[("glowing", "start")]
    starts = np.array([ph.loc[n, "glowing start (s)"] for n in SAMPLES])
    lows = np.array([ph.loc[n, "glowing start_lo (s)"] for n in SAMPLES])
    highs = np.array([ph.loc[n, "glowing start_hi (s)"] for n in SAMPLES])
    # Five samples: [min, max] of the nominal values, and of the bounds.
    assert g["median_lo90_nominal"] == pytest.approx(starts.min())
    assert g["median_lo90"] == pytest.approx(lows.min())
    assert g["median_hi90"] == pytest.approx(highs.max())
    assert g["median_min"] == pytest.approx(np.median(lows))
    assert g["bounds"] == 5
    assert g["mean_lo90"] == pytest.approx(g["mean_lo90_nominal"] - np.mean(starts - lows))
