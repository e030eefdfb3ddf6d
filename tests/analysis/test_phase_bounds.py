"""Bounds on the phase boundaries (fbtrack.analysis.phases.phase_run_bounds): closed forms on
constructed series (one frame interval; a gap of N unseen frames; scores inside the hysteresis
band; flicker merged away; the classifier's resolution) and the twin's per-frame truth of
simulated flights, seen through gaps and ambiguous frames as the detector would leave them."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from fbtrack.analysis.phases import (
    BOUND_COLUMNS,
    bounds_against_truth,
    phase_durations,
    phase_run_bounds,
    phase_runs,
    phase_series_from_detections,
)

FPS = 30.0
DT = 1.0 / FPS
SCORE = {"flaming": (1.0, 0.0), "glowing": (0.0, 0.0), "burnout": (0.0, 1.0)}


def series(labels: list[str], unseen: tuple[int, ...] = (),
           scores: dict[int, tuple[float, float]] | None = None) -> pd.DataFrame:
    """A per-frame series as phase_series_from_detections(evidence=True) gives it: clear
    scores for each label (flaming F = 1, burnout B = 1, glowing both 0), ``unseen`` frames
    with no camera, ``scores``: frame -> (score_flaming, score_burnout) overrides."""
    n = len(labels)
    f = np.array([SCORE[p][0] for p in labels])
    b = np.array([SCORE[p][1] for p in labels])
    for k, (fk, bk) in (scores or {}).items():
        f[k], b[k] = fk, bk
    seen = np.ones(n, int)
    seen[list(unseen)] = 0
    return pd.DataFrame({"time": np.arange(n) * DT, "phase": np.array(labels, dtype=object),
                         "score_flaming": f, "score_glowing": (1 - b) * (1 - f),
                         "score_burnout": b, "n_seen": seen})


def bounded(s: pd.DataFrame, min_duration: float = 0.5, **kw) -> pd.DataFrame:
    runs = phase_runs(s["time"].to_numpy(), s["phase"].to_numpy(object), min_duration)
    return phase_run_bounds(runs, s, **kw)


def test_clear_frames_on_both_sides_bound_a_change_to_one_frame_interval():
    s = series(["flaming"] * 60 + ["glowing"] * 90 + ["burnout"] * 30)
    r = bounded(s, resolution=0.0)
    assert r["phase"].tolist() == ["flaming", "glowing", "burnout"]
    # flaming -> glowing between frame 59 (last flaming) and 60 (first glowing).
    assert r.loc[0, "end_lo"] == pytest.approx(59 * DT) and r.loc[0, "end_hi"] == pytest.approx(
        60 * DT)
    assert (r.loc[1, "start_lo"], r.loc[1, "start_hi"]) == (r.loc[0, "end_lo"],
                                                            r.loc[0, "end_hi"])
    # The record's own ends have no width.
    assert r.loc[0, "start_lo"] == r.loc[0, "start_hi"] == 0.0
    assert r.loc[2, "end_lo"] == r.loc[2, "end_hi"] == pytest.approx(180 * DT)
    # Durations: 90 frames of glowing, +-1 frame at each end.
    assert r.loc[1, "duration"] == pytest.approx(3.0)
    assert r.loc[1, "duration_lo"] == pytest.approx(3.0 - 1 * DT)
    assert r.loc[1, "duration_hi"] == pytest.approx(3.0 + 1 * DT)
    assert r.loc[0, "duration_lo"] == pytest.approx(2.0 - DT)
    assert r.loc[0, "duration_hi"] == pytest.approx(2.0)
    assert (r[["start_unseen", "start_unclear"]].to_numpy() == 0).all()
    d = phase_durations(r)
    assert d["glowing_lo"] == pytest.approx(3.0 - DT) and d["glowing_hi"] == pytest.approx(
        3.0 + DT)
    assert d["burnout_start_lo"] == pytest.approx(149 * DT)
    assert d["burnout_start_hi"] == pytest.approx(150 * DT)
    assert d["glowing"] == pytest.approx(3.0) and d["total"] == pytest.approx(6.0)


@pytest.mark.parametrize("n_gap", [1, 5, 12])
def test_a_gap_of_n_unseen_frames_widens_the_bound_to_n_plus_one_frame_intervals(n_gap):
    # Frames 60-n_gap .. 59 are seen by no camera: the classifier interpolated them (labelled
    # flaming here), so the change is anywhere from frame 59 - n_gap to 60.
    s = series(["flaming"] * 60 + ["glowing"] * 90, unseen=tuple(range(60 - n_gap, 60)))
    r = bounded(s, resolution=0.0)
    lo, hi = r.loc[1, "start_lo"], r.loc[1, "start_hi"]
    assert lo == pytest.approx((59 - n_gap) * DT) and hi == pytest.approx(60 * DT)
    assert hi - lo == pytest.approx((n_gap + 1) / FPS)
    assert r.loc[1, "start_unseen"] == n_gap and r.loc[1, "start_unclear"] == 0
    # The gap on the other side (labelled glowing) widens it the same way.
    s2 = series(["flaming"] * 60 + ["glowing"] * 90, unseen=tuple(range(60, 60 + n_gap)))
    r2 = bounded(s2, resolution=0.0)
    assert r2.loc[1, "start_hi"] - r2.loc[1, "start_lo"] == pytest.approx((n_gap + 1) / FPS)
    # The classifier's resolution adds to each side.
    r3 = bounded(s, resolution=0.1)
    assert r3.loc[1, "start_hi"] - r3.loc[1, "start_lo"] == pytest.approx((n_gap + 1) / FPS
                                                                          + 0.2)
    # The glowing run ends with the record: its duration is as uncertain as its start.
    assert r3.loc[1, "duration_hi"] - r3.loc[1, "duration_lo"] == pytest.approx(
        (n_gap + 1) / FPS + 0.2)


def test_scores_inside_the_hysteresis_band_and_merged_flicker_widen_the_bound():
    labels = ["flaming"] * 60 + ["glowing"] * 90
    # Frames 55-64: the flame score hovers at 0.5 (neither clearly flaming nor glowing).
    s = series(labels, scores={k: (0.5, 0.0) for k in range(55, 65)})
    r = bounded(s, resolution=0.0)
    assert r.loc[1, "start_lo"] == pytest.approx(54 * DT)
    assert r.loc[1, "start_hi"] == pytest.approx(65 * DT)
    assert r.loc[1, "start_unclear"] == 10 and r.loc[1, "start_unseen"] == 0
    # Flicker: glowing frames 50-52 and flaming 63-64, merged away by the minimum duration,
    # bound the change between frame 49 and 65 (each flip is a frame clearly the other phase).
    flick = labels.copy()
    for k in (50, 51, 52):
        flick[k] = "glowing"
    for k in (63, 64):
        flick[k] = "flaming"
    r = bounded(series(flick), resolution=0.0)
    assert r["phase"].tolist() == ["flaming", "glowing"]
    assert r.loc[1, "start"] == pytest.approx(60 * DT)          # nominal: the merged change
    assert r.loc[1, "start_lo"] == pytest.approx(49 * DT)
    assert r.loc[1, "start_hi"] == pytest.approx(65 * DT)


def test_bounds_never_reach_past_the_neighbouring_runs():
    # Nothing clear in a short glowing run: its ends are bounded by the runs around it.
    labels = ["flaming"] * 30 + ["glowing"] * 20 + ["burnout"] * 40
    s = series(labels, unseen=tuple(range(30, 50)))
    r = bounded(s, resolution=0.5)
    assert r.loc[1, "start_lo"] >= r.loc[0, "start"] - 1e-12
    assert r.loc[1, "end_hi"] <= r.loc[2, "end"] + 1e-12
    assert r.loc[1, "duration_lo"] == 0.0
    assert (r["duration_lo"] <= r["duration"] + 1e-12).all()
    assert (r["duration"] <= r["duration_hi"] + 1e-12).all()


def test_evidence_from_a_detections_table():
    t = np.arange(6) * DT
    det = pd.DataFrame({"camera": np.repeat(["top", "front"], 6), "time": np.tile(t, 2),
                        "u": [1, 1, np.nan, np.nan, 1, 1] + [np.nan, 1, np.nan, np.nan, 1, 1],
                        "v": 1.0, "phase": ["flaming"] * 3 + ["glowing"] * 3 + [None] * 6,
                        "score_flaming": np.tile([1, 1, 0.5, 0.2, 0, 0], 2),
                        "score_burnout": 0.0, "score_glowing": 0.0})
    s = phase_series_from_detections(det, evidence=True)
    assert s["n_seen"].tolist() == [1, 2, 0, 0, 2, 2]
    assert s["score_flaming"].tolist() == [1, 1, 0.5, 0.2, 0, 0]
    r = bounded(s, min_duration=0.0, resolution=0.0)
    assert (r.loc[1, "start_lo"], r.loc[1, "start_hi"]) == pytest.approx((1 * DT, 4 * DT))
    assert r.loc[1, "start_unseen"] == 2
    plain = phase_series_from_detections(det)
    assert list(plain.columns) == ["time", "phase"]


def _twin_truth(seed: int, seconds: float = 20.0) -> tuple[np.ndarray, np.ndarray]:
    """(frame times s, true phase per frame) of a simulated twin flight: what
    truth/frames.csv's ``phase`` holds."""
    from fbtrack.models import load_sample, load_tunnel
    from fbtrack.synth.physics import preset_settings, simulate_flight

    flight = simulate_flight(load_tunnel(), load_sample(), preset_settings("standard", seconds),
                             seed=seed)
    t = np.arange(0.0, flight.duration, DT)
    return t, flight.at(t)["phase"].astype(object)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_twins_true_changes_lie_inside_the_bounds(seed):
    """The twin's true phases seen as the detector would leave them: random spells unseen by
    every camera (the label there comes from interpolated evidence, so it switches half way
    through a gap), and a few frames in the hysteresis band at each true change."""
    rng = np.random.default_rng(seed)
    t, truth = _twin_truth(seed)
    n = len(t)
    label = truth.copy()
    f = np.array([SCORE[p][0] for p in truth])
    b = np.array([SCORE[p][1] for p in truth])
    seen = np.ones(n, int)
    changes = np.flatnonzero(truth[1:] != truth[:-1]) + 1
    assert len(changes) >= 2
    for c in changes:
        # A spell of 0-20 unseen frames around the change, the label switched at its middle.
        a = c - int(rng.integers(0, 11))
        z = c + int(rng.integers(0, 11))
        seen[a:z] = 0
        mid = (a + z) // 2
        label[a:mid], label[mid:z] = truth[a - 1], truth[min(z, n - 1)]
        # Two ambiguous frames just outside the gap, on each side.
        for k in (a - 2, a - 1, z, z + 1):
            if 0 <= k < n:
                f[k], b[k] = 0.5, 0.5 if "burnout" in (truth[a - 1], truth[min(z, n - 1)]) \
                    else 0.0
    s = pd.DataFrame({"time": t, "phase": label, "score_flaming": f,
                      "score_burnout": b, "n_seen": seen})
    r = bounded(s, min_duration=0.5, resolution=0.0)
    true_runs = phase_runs(t, truth, 0.5)
    m = bounds_against_truth(r, true_runs)
    assert len(r) == len(true_runs)
    assert m["start_inside"].all() and m["end_inside"].all() and m["duration_inside"].all()
    # Each bound is as wide as its gap and ambiguous frames, plus one frame interval.
    inner = r.iloc[1:]
    width = inner["start_hi"] - inner["start_lo"]
    assert np.allclose(width, (inner["start_unseen"] + inner["start_unclear"] + 1) * DT)
    assert set(BOUND_COLUMNS) <= set(r.columns)
    d = phase_durations(r)
    td = phase_durations(true_runs)
    for p in ("flaming", "glowing", "burnout"):
        assert d[f"{p}_lo"] - 1e-9 <= td[p] <= d[f"{p}_hi"] + 1e-9
