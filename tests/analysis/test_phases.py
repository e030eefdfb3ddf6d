"""Phase durations, transitions and re-flaming on constructed series with known answers; velocity
statistics and v_T per phase on closed-form cases."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from fbtrack.analysis.phases import (
    phase_duration_statistics,
    phase_durations,
    phase_runs,
    phase_series_from_detections,
    phase_summary,
    phase_time_statistics,
    phase_transitions,
)
from fbtrack.analysis.sample_table import (
    measured_columns,
    sample_table,
    to_markdown,
    write_sample_table,
)
from fbtrack.analysis.velocity import (
    ALBINI_SLOPE,
    box_stats,
    terminal_velocity_by_phase,
    velocity_statistics,
    velocity_time_distribution,
    velocity_time_distributions,
)

FPS = 30.0


def _series(spec: list[tuple[str | None, float]], fps: float = FPS):
    labels: list = []
    for phase, seconds in spec:
        labels += [phase] * int(round(seconds * fps))
    return np.arange(len(labels)) / fps, np.array(labels, dtype=object)


def test_durations_transitions_and_reflaming_known_answer():
    # flaming 7 s, glowing 8 s, re-flame 2 s, glowing 13 s, burnout 5 s.
    t, p = _series([("flaming", 7), ("glowing", 8), ("flaming", 2), ("glowing", 13),
                    ("burnout", 5)])
    runs = phase_runs(t, p, min_duration=0.5)
    assert runs["phase"].tolist() == ["flaming", "glowing", "flaming", "glowing", "burnout"]
    np.testing.assert_allclose(runs["duration"], [7, 8, 2, 13, 5], atol=1e-9)
    np.testing.assert_allclose(runs["start"], [0, 7, 15, 17, 30], atol=1e-9)
    assert runs["occurrence"].tolist() == [1, 1, 2, 2, 1]
    d = phase_durations(runs)
    assert d["flaming"] == pytest.approx(9.0)
    assert d["glowing"] == pytest.approx(21.0)
    assert d["burnout"] == pytest.approx(5.0)
    assert d["n_reflaming"] == 1 and d["n_flaming_runs"] == 2
    assert d["glowing_start"] == pytest.approx(7.0) and d["burnout_start"] == pytest.approx(30.0)
    assert d["total"] == pytest.approx(35.0)
    tr = phase_transitions(runs)
    assert tr["reflaming"].tolist() == [False, True, False, False]
    np.testing.assert_allclose(tr["time"], [7, 15, 17, 30], atol=1e-9)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_minimum_duration_merges_flicker(seed):
    rng = np.random.default_rng(seed)
    t, p = _series([("flaming", 6), ("glowing", 20), ("burnout", 4)])
    # Flicker: isolated 1-4 frame blips of another label inside each phase, away from the
    # true transitions (> 0.5 s), plus a few unknown frames.
    n = len(p)
    noisy = p.copy()
    for start in rng.choice(np.arange(30, n - 30), size=12, replace=False):
        if np.any(np.abs(start - np.array([180, 780])) < 20):
            continue
        noisy[start : start + rng.integers(1, 5)] = rng.choice(["flaming", "glowing",
                                                                "burnout"])
    noisy[rng.choice(n, size=10, replace=False)] = None
    runs = phase_runs(t, noisy, min_duration=0.5)
    assert runs["phase"].tolist() == ["flaming", "glowing", "burnout"]
    np.testing.assert_allclose(runs["duration"], [6, 20, 4], atol=0.2)
    # Without the merge the blips show up as extra runs.
    assert len(phase_runs(t, noisy, 0.0)) > 3


def test_summary_and_statistics_across_runs():
    series = {}
    flaming = [5.0, 7.0, 9.0, 12.0]
    for i, f in enumerate(flaming):
        series[f"s{i}"] = _series([("flaming", f), ("glowing", 20), ("burnout", 5)])
    summary = phase_summary(series)
    np.testing.assert_allclose(summary["flaming"], flaming, atol=1e-9)
    stats = phase_duration_statistics(summary).set_index("phase")
    assert stats.loc["flaming", "median"] == pytest.approx(8.0)
    assert stats.loc["glowing", "iqr"] == pytest.approx(0.0)
    # The same as a long table.
    long = pd.concat([pd.DataFrame({"run": k, "time": t, "phase": p})
                      for k, (t, p) in series.items()])
    pd.testing.assert_frame_equal(phase_summary(long), summary)
    ts = phase_time_statistics(series).set_index("phase")
    assert ts.loc["burnout", "whisker_lo"] >= 25.0 - 1e-9
    assert ts.loc["flaming", "whisker_lo"] == pytest.approx(0.0)


def test_phase_series_prefers_top_view():
    t = np.arange(4) / FPS
    det = pd.DataFrame({
        "camera": ["top"] * 3 + ["front"] * 4 + ["left"] * 4,
        "time": np.r_[t[:3], t, t],
        "phase": ["flaming", "flaming", "glowing"] + ["glowing"] * 4 + ["glowing"] * 3
        + ["burnout"],
    })
    s = phase_series_from_detections(det)
    assert s["phase"].tolist() == ["flaming", "flaming", "glowing", "glowing"]


def test_box_stats_matches_matplotlib_convention():
    import matplotlib.cbook as cbook

    rng = np.random.default_rng(5)
    x = np.r_[rng.normal(0, 1, 200), 8.0, -7.5]
    s = box_stats(x)
    ref = cbook.boxplot_stats(x)[0]
    for a, b in (("median", "med"), ("q1", "q1"), ("q3", "q3"), ("whisker_lo", "whislo"),
                 ("whisker_hi", "whishi")):
        assert s[a] == pytest.approx(ref[b])
    np.testing.assert_allclose(s["outliers"], np.sort(ref["fliers"]))
    table = pd.DataFrame({"vx": x, "vy": x * 2, "vz": x, "speed": np.abs(x)})
    vs = velocity_statistics(table).set_index("component")
    assert vs.loc["vy", "iqr"] == pytest.approx(2 * s["iqr"])


def test_velocity_time_distribution_counts_time():
    speed = np.r_[np.full(30, 0.25), np.full(60, 0.75), np.full(15, 2.05)]
    mask = np.ones(len(speed), bool)
    mask[:10] = False
    d = velocity_time_distribution(speed, 1 / FPS, mask=mask)
    assert d["time"].sum() == pytest.approx(95 / FPS)
    assert d.loc[d["bin_centre"].sub(0.25).abs().idxmin(), "time"] == pytest.approx(20 / FPS)
    assert d.loc[d["bin_centre"].sub(0.75).abs().idxmin(), "time"] == pytest.approx(2.0)
    assert d["time_smoothed"].sum() == pytest.approx(d["time"].sum())
    many = velocity_time_distributions({"a": pd.DataFrame({"speed": speed}),
                                        "b": pd.DataFrame({"speed": speed * 2})}, 1 / FPS)
    mean = many[many["run"] == "mean"]
    assert mean["time"].sum() == pytest.approx(len(speed) / FPS)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_terminal_velocity_by_phase_recovers_slopes(seed):
    rng = np.random.default_rng(seed)
    t = np.arange(0, 40, 1 / FPS)
    phase = np.where(t < 8, "flaming", np.where(t < 34, "glowing", "burnout")).astype(object)
    # Flaming: Albini's law; glowing: twice as fast; burnout: constant.
    v = np.where(t < 8, 5.0 + ALBINI_SLOPE * t,
                 np.where(t < 34, 5.0 + ALBINI_SLOPE * 8 - 0.082 * (t - 8), 2.5))
    noisy = v + rng.normal(0, 0.02, len(t))
    r = terminal_velocity_by_phase(t, noisy, phase, noisy - 0.05, noisy + 0.05)
    r = r.set_index("phase")
    assert r.loc["flaming", "slope"] == pytest.approx(ALBINI_SLOPE, abs=4 * r.loc[
        "flaming", "slope_se"])
    assert abs(r.loc["flaming", "slope_z"]) < 4
    assert r.loc["glowing", "slope"] == pytest.approx(-0.082, abs=0.003)
    assert r.loc["glowing", "slope_z"] < -10
    assert r.loc["burnout", "v_T_median"] == pytest.approx(2.5, abs=0.01)
    assert r.loc["burnout", "v_T_lo90"] == pytest.approx(2.45, abs=0.01)
    assert r.loc["glowing", "duration"] == pytest.approx(26.0, abs=0.05)


def test_sample_table_with_measured_columns(tmp_path):
    t, p = _series([("flaming", 7), ("glowing", 21), ("burnout", 5)])
    d = phase_durations(phase_runs(t, p))
    vt = terminal_velocity_by_phase(t, 5 - 0.04 * t, p)
    table = sample_table(measured={"06": measured_columns(d, vt)})
    assert len(table) == 10
    row = table.set_index("ID").loc["06"]
    assert row["flaming (s)"] == pytest.approx(7.0) and row["burnout (s)"] == pytest.approx(5.0)
    assert row["dv_T/dt glowing (m/s2)"] == pytest.approx(-0.04)
    assert row["L (cm)"] == pytest.approx(10.0)
    assert np.isnan(table.set_index("ID").loc["01", "flaming (s)"])
    md = to_markdown(table)
    assert md.count("\n") == 12 and "| 06 |" in md
    csv, mdp = write_sample_table(table, tmp_path / "t" / "sample_table.csv")
    back = pd.read_csv(csv, dtype={"ID": str})
    assert back.loc[back["ID"] == "06", "glowing (s)"].item() == pytest.approx(21.0)
    assert mdp.read_text() == md
