"""Spotting outputs: closed forms of the fall height and travel distance, interval coverage on a
seeded simulation, the linear-decay verdicts, and a results folder end to end."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from fbtrack.analysis.spotting import (
    VERDICTS,
    VtDraws,
    burnout_limited_distance,
    burnout_time,
    draws_from_gaussian,
    draws_from_quantiles,
    linear_decay,
    spotting_analysis,
    spotting_from_results,
    spotting_table,
    travel_distance,
    viable_fall_height,
    write_spotting,
)
from fbtrack.analysis.velocity import ALBINI_SLOPE
from fbtrack.errors import InputError
from fbtrack.io.results import trajectory_frame
from fbtrack.plots.spotting import plot_spotting
from fbtrack.transport.air import KARMAN, LogProfile

FPS = 30.0


def _grid(t_end: float, fps: float = FPS) -> np.ndarray:
    return np.arange(0.0, t_end + 0.5 / fps, 1.0 / fps)


def test_constant_vt_fall_height():
    t = _grid(20.0)
    v = np.full((3, len(t)), 5.0)
    H = viable_fall_height(t, v, 17.31)  # burnout between frames
    expect = np.where(t < 17.31, 5.0 * (17.31 - t), 0.0)
    np.testing.assert_allclose(H, np.broadcast_to(expect, H.shape), rtol=1e-12, atol=1e-12)


def test_linear_vt_fall_height_exact():
    t = _grid(30.0)
    v0, a, tb = 6.0, -0.041, 27.123
    H = viable_fall_height(t, v0 + a * t, tb)
    expect = v0 * (tb - t) + 0.5 * a * (tb ** 2 - t ** 2)
    np.testing.assert_allclose(H[t < tb], expect[t < tb], rtol=1e-11)
    assert np.all(H[t >= tb] == 0.0)
    with pytest.raises(ValueError, match="outside"):
        viable_fall_height(t, v0 + a * t, 31.0)


def test_uniform_wind_constant_vt_distance():
    t = _grid(25.0)
    U, v, tb = 7.0, 4.0, 20.0
    h = np.array([10.0, 40.0, 79.0, 100.0])
    out = travel_distance(t, np.full(len(t), v), tb, h, U)
    np.testing.assert_allclose(out["distance"][0], U * np.minimum(h / v, tb), rtol=1e-12)
    np.testing.assert_allclose(out["flight_time"][0], np.minimum(h / v, tb), rtol=1e-12)
    np.testing.assert_array_equal(out["lands_burning"][0], [True, True, True, False])
    assert out["final_height"][0, 3] == pytest.approx(100.0 - v * tb)
    late = travel_distance(t, np.full(len(t), v), tb, h, U, release_time=5.1)
    np.testing.assert_allclose(late["distance"][0], U * np.minimum(h / v, tb - 5.1), rtol=1e-12)
    lim = burnout_limited_distance(t, np.full(len(t), v), tb, U, release_time=5.1)
    assert lim["release_height"][0] == pytest.approx(v * (tb - 5.1), rel=1e-12)
    assert lim["distance"][0] == pytest.approx(U * (tb - 5.1), rel=1e-12)
    with pytest.raises(ValueError, match="above the landing"):
        travel_distance(t, np.full(len(t), v), tb, [0.0], U)


def test_log_wind_constant_vt_closed_form():
    prof = LogProfile(friction_velocity=0.6, roughness_length=0.1)
    t = _grid(60.0)
    v, h = 3.0, 50.0

    def integral(z):  # int_{z0}^{z} (u*/kappa) ln(z/z0) dz
        return 0.6 / KARMAN * (z * math.log(z / 0.1) - z + 0.1)

    out = travel_distance(t, np.full(len(t), v), 59.0, [h], prof)
    assert out["distance"][0, 0] == pytest.approx(integral(h) / v, rel=1e-3)
    lim = burnout_limited_distance(t, np.full(len(t), v), 30.0, prof)
    assert lim["distance"][0] == pytest.approx(integral(v * 30.0) / v, rel=1e-3)


def test_linear_vt_landing_time():
    t = _grid(40.0)
    v0, a, h = 6.0, -0.1, 100.0
    out = travel_distance(t, v0 + a * t, 39.0, [h], 5.0)
    t_land = (v0 - math.sqrt(v0 ** 2 + 2 * a * h)) / -a  # v0 t + a t^2 / 2 = h
    assert out["flight_time"][0, 0] == pytest.approx(t_land, abs=1e-4)
    assert out["distance"][0, 0] == pytest.approx(5.0 * t_land, abs=5e-4)


def _posterior(rng, truth, t, sd_common, sd_local, tau):
    """A calibrated per-frame posterior of a flight: median = truth x errors, bounds from the
    total per-frame sd (flat prior: truth | data has the errors' distribution)."""
    rho = np.exp(-np.diff(t) / tau)
    e = np.empty(len(t))
    e[0] = rng.standard_normal()
    for k in range(1, len(t)):
        e[k] = rho[k - 1] * e[k - 1] + math.sqrt(1 - rho[k - 1] ** 2) * rng.standard_normal()
    med = truth * np.exp(sd_common * rng.standard_normal() + sd_local * e)
    sd = np.sqrt(sd_common ** 2 + sd_local ** 2)
    return med, med * np.exp(-1.645 * sd), med * np.exp(1.645 * sd)


def test_intervals_cover_truth_in_a_seeded_simulation():
    rng = np.random.default_rng(2024)
    t = _grid(20.0, fps=5.0)
    truth = 6.0 * np.sqrt(1.0 - t / 40.0)
    tb, sd_c, tau = 18.0, 0.03, 1.0
    sd_l = 0.01 + 0.03 * t / 20.0
    H_true = viable_fall_height(t, truth, tb)[0]
    prof = LogProfile.from_reference(8.0, 10.0, 0.1)
    D_true = travel_distance(t, truth, tb, [60.0], prof)["distance"][0, 0]
    hits = {"default": [], "exact": [], "independent": []}
    d_hits = []
    for seed in range(200):
        med, lo, hi = _posterior(rng, truth, t, sd_c, sd_l, tau)
        for name, kw in (("default", {}), ("exact", {"common_sd": sd_c}),
                         ("independent", {"common_sd": 0.0, "correlation_time": 0.0})):
            d = draws_from_quantiles(t, med, lo, hi, n_draws=200, seed=seed, **kw)
            H = viable_fall_height(t, d.samples, tb)[:, 0]
            hits[name].append(np.quantile(H, 0.05) <= H_true <= np.quantile(H, 0.95))
            if name == "default":
                D = travel_distance(t, d.samples, tb, [60.0], prof)["distance"][:, 0]
                d_hits.append(np.quantile(D, 0.05) <= D_true <= np.quantile(D, 0.95))
    cover = {k: float(np.mean(v)) for k, v in hits.items()}
    assert 0.85 <= cover["exact"] <= 0.95, cover
    assert 0.88 <= cover["default"] <= 0.99, cover  # common part over-attributed: wider
    assert cover["independent"] < 0.75, cover  # ignoring the correlation: too narrow
    assert 0.85 <= np.mean(d_hits) <= 0.99


def test_draws_reproduce_frame_quantiles():
    t = _grid(10.0)
    med = 5.0 - 0.05 * t
    lo, hi = med / (1.02 + 0.004 * t), med * (1.02 + 0.004 * t)  # widening with time
    d = draws_from_quantiles(t, med, lo, hi, n_draws=4000, seed=1)
    q = np.quantile(d.samples, [0.05, 0.5, 0.95], axis=0)
    np.testing.assert_allclose(q[1], med, rtol=0.005)
    np.testing.assert_allclose(q[0], lo, rtol=0.005)
    np.testing.assert_allclose(q[2], hi, rtol=0.005)
    g = draws_from_gaussian(t, med, 0.01 * np.eye(len(t)), n_draws=4000, seed=1)
    assert np.std(g.samples[:, 5]) == pytest.approx(0.1, rel=0.05)
    with pytest.raises(ValueError, match="common_sd"):
        draws_from_quantiles(t, med, lo, hi, common_sd=0.5)


def _ar_noise(rng, n, tau_frames, sd):
    rho = math.exp(-1.0 / tau_frames)
    e = np.empty(n)
    e[0] = rng.standard_normal()
    for k in range(1, n):
        e[k] = rho * e[k - 1] + math.sqrt(1 - rho ** 2) * rng.standard_normal()
    return sd * e


@pytest.mark.parametrize(("shape", "verdict"), [
    ("albini", VERDICTS[0]), ("steep", VERDICTS[1]), ("shallow", VERDICTS[2]),
    ("exponential", VERDICTS[3])])
def test_decay_verdicts(shape, verdict):
    rng = np.random.default_rng(5)
    t = _grid(30.0)
    truth = {"albini": 6.0 + ALBINI_SLOPE * t, "steep": 6.0 - 0.10 * t,
             "shallow": 6.0 - 0.01 * t, "exponential": 6.0 * np.exp(-t / 15.0)}[shape]
    med = truth + _ar_noise(rng, len(t), 20.0, 0.03)
    d = draws_from_quantiles(t, med, med * 0.97, med * 1.03, n_draws=300, seed=3)
    out = linear_decay(t, d.median, d.samples)
    assert out["verdict"] == verdict, out
    if shape != "exponential":  # the interval holds the true slope
        assert out["slope_lo90"] <= (truth[-1] - truth[0]) / 30.0 <= out["slope_hi90"]


def test_decay_exact_line_and_short_stretch():
    t = _grid(25.0)
    v = 5.0 + ALBINI_SLOPE * t  # exactly the Albini line, no noise
    out = linear_decay(t, v, v[None, :] * np.exp(0.02 * np.linspace(-2, 2, 50))[:, None])
    assert out["verdict"] == "consistent with linear decay"
    assert out["slope"] == pytest.approx(ALBINI_SLOPE, rel=1e-10)
    assert out["v0"] == pytest.approx(5.0, rel=1e-12)
    short = linear_decay(t[:60], v[:60])
    assert short["verdict"] == "too short to judge" and math.isnan(short["slope"])


def test_slope_interval_coverage():
    """Over seeded noisy Albini lines the slope's 90 % interval covers the truth about as
    often as it says (it adds the line's misfit to the draws' spread: at least 90 %)."""
    t = _grid(20.0, fps=10.0)
    hits = []
    for seed in range(100):
        rng = np.random.default_rng(100 + seed)
        med = 6.0 + ALBINI_SLOPE * t + _ar_noise(rng, len(t), 10.0, 0.04)
        sd = np.full(len(t), 0.04 / 6.0)
        d = VtDraws(t, med * np.exp(sd * np.random.default_rng(seed).standard_normal(
            (200, len(t)))), med)
        out = linear_decay(t, med, d.samples, seed=seed)
        hits.append(out["slope_lo90"] <= ALBINI_SLOPE <= out["slope_hi90"])
    assert 0.85 <= np.mean(hits) <= 1.0


def test_burnout_time_from_phases():
    t = _grid(10.0)
    ph = np.where(t < 2, "flaming", np.where(t < 8, "glowing", "burnout")).astype(object)
    assert burnout_time(t, ph) == (pytest.approx(8.0, abs=1 / FPS), True)
    ph2 = ph.copy()
    ph2[(t >= 4) & (t < 5)] = "burnout"  # a burnout run the brand glows on after
    assert burnout_time(t, ph2)[0] == pytest.approx(8.0, abs=1 / FPS)
    ph3 = np.where(t < 2, "flaming", "glowing").astype(object)
    assert burnout_time(t, ph3) == (pytest.approx(10.0), False)


def _results_dir(folder, with_phases=True):
    t = _grid(30.0)
    v = 6.0 + ALBINI_SLOPE * t
    zeros = np.zeros(len(t))
    q = {n: {"median": zeros + 1.0} for n in ("x", "y", "z")}
    q["v_T"] = {"median": v, "lo90": v * 0.97, "hi90": v * 1.03, "lo95": v * 0.96,
                "hi95": v * 1.04}
    trajectory_frame(t, q).to_csv(folder / "trajectory.csv", index=False)  # no NetCDF: fast
    (folder / "fit_summary.json").write_text('{"model": "drag", "globals": {}}')
    det = pd.DataFrame({"camera": "top", "time": t, "u": 1.0})
    if with_phases:
        det["phase"] = np.where(t < 5, "flaming", np.where(t < 25, "glowing", "burnout"))
    det.to_csv(folder / "detections.csv", index=False)
    return t, v


def test_results_folder_end_to_end(tmp_path):
    _results_dir(tmp_path)
    prof = LogProfile.from_reference(10.0, 10.0, 0.1)
    res = spotting_from_results(tmp_path, wind=prof, release_heights=[20.0, 80.0, 150.0],
                                n_draws=200)
    tab = res.table.set_index("quantity")
    assert res.burnout_observed and res.t_burnout == pytest.approx(25.0, abs=1 / FPS)
    tb = res.t_burnout
    H_true = 6.0 * tb + 0.5 * ALBINI_SLOPE * tb ** 2  # from the first frame, t = 0
    h = tab.loc["viable fall height"]
    assert h["lo90"] < H_true < h["hi90"] and h["value"] == pytest.approx(H_true, rel=0.01)
    slopes = res.decay.set_index("phase")
    assert slopes.loc["glowing", "verdict"] == "consistent with linear decay"
    assert slopes.loc["glowing", "slope"] == pytest.approx(ALBINI_SLOPE, rel=1e-6)
    assert slopes.loc["flaming", "verdict"] in VERDICTS
    assert list(res.distance["release_height"]) == [20.0, 80.0, 150.0]
    assert res.distance["p_lands_burning"].iloc[0] == 1.0
    assert res.distance["p_lands_burning"].iloc[-1] == 0.0  # 150 m > H = 137 m
    paths = write_spotting(res, tmp_path / "tables")
    assert sorted(p.name for p in paths.values()) == [
        "spotting.csv", "spotting_decay.csv", "spotting_distance.csv",
        "spotting_viable_height.csv"]
    back = pd.read_csv(paths["spotting"])
    assert back.shape == res.table.shape
    png = plot_spotting(res, tmp_path / "spotting.png")
    assert png.is_file() and png.stat().st_size > 10_000
    pd.testing.assert_frame_equal(spotting_table(tmp_path, wind=prof, release_heights=[20.0],
                                                 n_draws=200).iloc[:4], res.table.iloc[:4])


def test_results_folder_without_phases_and_bad_input(tmp_path):
    _results_dir(tmp_path, with_phases=False)
    res = spotting_from_results(tmp_path, n_draws=100)
    assert not res.burnout_observed and res.t_burnout == pytest.approx(30.0)
    assert "lower bound" in str(res.table.iloc[1]["note"])
    assert list(res.decay["phase"]) == ["burning"]
    with pytest.raises(InputError, match="not found"):
        spotting_from_results(tmp_path / "nope")
    t = _grid(5.0)
    (tmp_path / "kin").mkdir()
    trajectory_frame(t, {n: {"median": np.zeros(len(t))} for n in ("x", "y", "z")}).to_csv(
        tmp_path / "kin" / "trajectory.csv", index=False)
    with pytest.raises(InputError, match="v_T"):
        spotting_from_results(tmp_path / "kin")


def test_analysis_with_given_draws():
    t = _grid(12.0)
    rng = np.random.default_rng(0)
    s = 5.0 * np.exp(0.02 * rng.standard_normal((50, 1))) * np.ones(len(t))
    res = spotting_analysis(VtDraws(t, s), t_burnout=10.0, wind=4.0, release_heights=[10.0])
    assert res.viable_height["H"].iloc[0] == pytest.approx(50.0, rel=0.03)
    assert res.distance["distance"].iloc[0] == pytest.approx(4.0 * 10.0 / 5.0, rel=0.03)
