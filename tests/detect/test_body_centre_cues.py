"""The inferred body cues' along-flow bias, learnt per run (fbtrack.detect.cue_calibration)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from fbtrack.detect.cue_calibration import calibrate_cues
from fbtrack.detect.filters import pull_room

FPS = 30.0
SCALE = {"front": 300.0, "left": 280.0}        # px per m along the flow at the body


def _tables(bias_m: dict[str, float], seed: int = 0, n: int = 240, direct_every: int = 3,
            noise_px: float = 0.8, phase: str = "flaming") -> tuple[dict, dict]:
    """Two side views of a body rising and swaying (z(t) m), image up = -v. Every
    ``direct_every``-th frame is seen directly ("opaque", unbiased); the others by the cues
    of ``bias_m`` in turn, each pulled downstream by its bias (m). Returns the tables and the
    true v (px) per camera."""
    rng = np.random.default_rng(seed)
    frames = np.arange(n)
    t = frames / FPS
    z = 0.9 + 0.05 * np.sin(2 * np.pi * 0.4 * t) + 0.02 * t
    cues = list(bias_m)
    out, truth = {}, {}
    for cam, k in SCALE.items():
        v_true = 1000.0 - k * z
        label = np.where(frames % direct_every == 0, "opaque",
                         np.array(cues)[(frames // direct_every) % len(cues)])
        pull = np.array([bias_m.get(c, 0.0) for c in label]) * k
        v = v_true - pull + noise_px * rng.standard_normal(n)
        sd = np.where(label == "opaque", 1.0, 2.0)
        out[cam] = pd.DataFrame({
            "camera": cam, "frame": frames, "u_raw": 500.0, "v_raw": v, "centre_cue": label,
            "flow_u": 0.0, "flow_v": -1.0, "cue_scale": k, "sd_along": sd, "sd_across": sd,
            "u_sd": sd, "v_sd": sd, "cue_room": 10.0, "phase": phase})
        truth[cam] = v_true
    return out, truth


def test_a_pull_is_learnt_and_removed():
    tables, truth = _tables({"waist": 0.02, "outline": 0.0})
    out, rep = calibrate_cues(tables, FPS)
    by = {(b.camera, b.cue): b for b in rep}
    w, o = by[("front", "waist")], by[("front", "outline")]
    # 20 mm at 300 px/m: 6 px downstream, recovered within 3 standard errors and 0.5 px.
    assert w.determined and w.shifted
    assert abs(w.bias_px - 6.0) < max(3 * w.se_px, 0.5)
    assert w.se_px < 0.5
    # The unbiased cue is not moved (no pull shown).
    assert o.determined and not o.shifted and abs(o.bias_px) < 3 * o.se_px
    for cam in SCALE:
        err = out[cam]["v_raw"].to_numpy() - truth[cam]
        waist = out[cam]["centre_cue"].to_numpy() == "waist"
        before = tables[cam]["v_raw"].to_numpy() - truth[cam]
        assert abs(np.mean(before[waist])) > 5.0 * SCALE[cam] / 300.0
        assert abs(np.mean(err[waist])) < 0.5
        # Stated sds never lowered, the direct rows never moved.
        assert np.all(out[cam]["sd_along"].to_numpy() >= tables[cam]["sd_along"].to_numpy())
        opaque = ~waist & (out[cam]["centre_cue"].to_numpy() == "opaque")
        assert np.array_equal(out[cam]["v_raw"].to_numpy()[opaque],
                              tables[cam]["v_raw"].to_numpy()[opaque])
        assert np.all(out[cam]["pull_sd"].to_numpy() == 0.0)


def test_without_the_body_seen_the_pull_is_not_determined_and_stated_as_systematic():
    tables, _ = _tables({"waist": 0.02}, direct_every=1000)   # only frame 0 is direct
    out, rep = calibrate_cues(tables, FPS)
    assert rep and not any(b.determined for b in rep)
    for cam in SCALE:
        waist = out[cam]["centre_cue"].to_numpy() == "waist"
        # Neither moved nor loosened: half the 10 px room is stated as the pull's 1-sigma.
        assert np.allclose(out[cam]["pull_sd"].to_numpy()[waist], 5.0)
        assert np.allclose(out[cam]["pull_sd"].to_numpy()[~waist], 0.0)
        assert np.array_equal(out[cam]["sd_along"], tables[cam]["sd_along"])
        assert np.array_equal(out[cam]["v_raw"], tables[cam]["v_raw"])


def test_a_cue_seen_only_where_the_body_is_not_is_not_learnt_through_another_cue():
    """The front view never sees the body itself (no opaque rows) and places it by "mean"
    (pulled 12 mm) and "edge"; the left view sees it directly and has a single "edge" row.
    Each camera has its own path, so "mean" is tied to the body only through that one row (the
    lifted look's seed 902, where the chain gave -12 +- 1.9 px and moved the front's centres
    the wrong way): neither cue is learnt, both are stated as systematic, nothing moves."""
    tables, _ = _tables({"mean": 0.012, "edge": 0.0})
    front = tables["front"]
    front.loc[front["centre_cue"] == "opaque", "centre_cue"] = "edge"
    left = tables["left"]
    cues = left["centre_cue"].to_numpy(object)
    first_edge = int(np.nonzero(cues == "edge")[0][0])
    cues[(cues != "opaque")] = "opaque"
    cues[first_edge] = "edge"
    left["centre_cue"] = cues
    out, rep = calibrate_cues(tables, FPS)
    by = {(b.camera, b.cue): b for b in rep}
    assert not by[("front", "mean")].determined and not by[("front", "edge")].determined
    for cam in SCALE:
        assert np.array_equal(out[cam]["v_raw"], tables[cam]["v_raw"])
    mean = out["front"]["centre_cue"].to_numpy() == "mean"
    assert np.allclose(out["front"]["pull_sd"].to_numpy()[mean], 5.0)
    # With the body seen in the front view too, the same pull is learnt and removed.
    again, _ = _tables({"mean": 0.012, "edge": 0.0})
    _, rep2 = calibrate_cues(again, FPS)
    m2 = {(b.camera, b.cue): b for b in rep2}[("front", "mean")]
    assert m2.determined and m2.shifted and abs(m2.bias_px - 3.6) < max(3 * m2.se_px, 0.5)


def test_other_phases_and_cues_are_left_alone():
    tables, _ = _tables({"waist": 0.02}, phase="glowing")
    out, rep = calibrate_cues(tables, FPS)
    assert rep == []
    for cam in SCALE:
        pd.testing.assert_frame_equal(out[cam], tables[cam])


def test_each_plume_phase_is_learnt_on_its_own():
    """A flame pulls the waist 20 mm while flaming; the smoulder's smoke pulls the edge 30 mm
    while glowing. One pass per phase (as the detect stage runs them) learns each apart, and
    the second pass keeps the first one's ``pull_sd`` (flaming's edge rows: no direct rows in
    the left view, so its pull is stated)."""
    from fbtrack.detect.cue_calibration import PLUME_PHASES
    fl, truth_f = _tables({"waist": 0.02}, seed=4, n=120)
    gl, truth_g = _tables({"edge": 0.03}, seed=5, n=120, phase="glowing")
    tables = {}
    for cam in SCALE:
        g = gl[cam].assign(frame=gl[cam]["frame"] + 120)
        tables[cam] = pd.concat([fl[cam], g], ignore_index=True)
    # The left view's flaming rows: edge only, so the edge bias cannot be tied there.
    left = tables["left"]
    fl_left = (left["phase"] == "flaming").to_numpy()
    left.loc[fl_left, "centre_cue"] = "edge"
    assert PLUME_PHASES[:2] == ("flaming", "glowing")
    reports = {}
    for phase in PLUME_PHASES:
        tables, rep = calibrate_cues(tables, FPS, phase=phase)
        reports[phase] = {(b.camera, b.cue): b for b in rep}
    w = reports["flaming"][("front", "waist")]
    e = reports["glowing"][("front", "edge")]
    assert w.shifted and abs(w.bias_px - 6.0) < max(3 * w.se_px, 0.5)
    assert e.shifted and abs(e.bias_px - 9.0) < max(3 * e.se_px, 0.5)
    assert ("front", "waist") not in reports["glowing"]
    assert not reports["flaming"][("left", "edge")].determined
    pull = tables["left"]["pull_sd"].to_numpy()
    # Half the 10 px room, kept through the glowing pass; the glowing rows' own pass set 0.
    assert np.allclose(pull[fl_left], 5.0) and np.allclose(pull[~fl_left], 0.0)
    err = tables["front"]["v_raw"].to_numpy() - np.r_[truth_f["front"], truth_g["front"]]
    glow_edge = ((tables["front"]["phase"] == "glowing")
                 & (tables["front"]["centre_cue"] == "edge")).to_numpy()
    assert abs(np.mean(err[glow_edge])) < 0.5


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_learnt_bias_is_calibrated(seed):
    """The bias's stated standard error holds the truth (3 sigma) over seeds."""
    tables, _ = _tables({"waist": 0.015, "edge": 0.03}, seed=seed, noise_px=1.5)
    _, rep = calibrate_cues(tables, FPS)
    by = {(b.camera, b.cue): b for b in rep}
    for cue, b_m in (("waist", 0.015), ("edge", 0.03)):
        b = by[("front", cue)]
        assert abs(b.bias_px - b_m * SCALE["front"]) < 3 * b.se_px


def test_pull_room():
    pts = np.array([[0.0, y] for y in np.linspace(100.0, 60.0, 41)])   # image up = -v
    up = np.array([0.0, -300.0])
    # Upstream edge at v = 99.6 (1 % quantile) -> s_lo = -99.6 m*px; centre at v = 80 lies
    # 19.6 px downstream of it, less 0.01 m * 300 px/m.
    assert pull_room(np.array([0.0, 80.0]), pts, up, 0.01) == pytest.approx(19.6 - 3.0, abs=0.05)
    assert pull_room(np.array([0.0, 99.0]), pts, up, 0.01) == 0.0


def test_a_systematic_sd_widens_intervals_in_quadrature():
    from fbtrack.estimate.quantities import widen_systematic

    t = pd.DataFrame({"z": [1.0, 1.0], "z_lo90": [0.99, 0.98], "z_hi90": [1.02, 1.03],
                      "z_lo95": [0.985, 0.97], "z_hi95": [1.03, 1.04], "x": [0.0, 0.0],
                      "x_lo90": [-0.01, -0.01], "x_hi90": [0.01, 0.01], "x_lo95": [-0.02, -0.02],
                      "x_hi95": [0.02, 0.02]})
    sd = np.array([[0.0, 0.0, 0.006], [0.0, 0.0, 0.0]])
    out = widen_systematic(t, sd)
    q90, q95 = 1.6448536, 1.9599640
    assert out.z_lo90[0] == pytest.approx(1.0 - np.hypot(0.01, q90 * 0.006))
    assert out.z_hi90[0] == pytest.approx(1.0 + np.hypot(0.02, q90 * 0.006))
    assert out.z_hi95[0] == pytest.approx(1.0 + np.hypot(0.03, q95 * 0.006))
    # No systematic term: unchanged (frame 1, and the x axis).
    assert out.z_lo90[1] == pytest.approx(0.98) and out.z_hi95[1] == pytest.approx(1.04)
    pd.testing.assert_series_equal(out.x_lo90, t.x_lo90)



def test_the_stage_names_every_cue_whose_pull_it_could_not_learn():
    """Whatever the cue's row count, a stated ``pull_sd`` comes with a warning naming the video
    and the cue (never silently wider)."""
    import warnings

    from fbtrack.detect.stage import _calibrated_cues
    from fbtrack.models import load_rig

    tables, _ = _tables({"waist": 0.02}, direct_every=1000, n=8)     # 7 waist rows a camera
    df = pd.concat(list(tables.values()), ignore_index=True)
    for col in ("xmin", "ymin", "xmax", "ymax"):
        df[col] = df["u_raw"] if col.startswith("x") else df["v_raw"]
    cams = load_rig().cameras
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        out = _calibrated_cues(df, cams, FPS, {c: f"/data/{c}.mp4" for c in SCALE})
    text = [str(w.message) for w in got]
    for cam in SCALE:
        assert any(f"/data/{cam}.mp4" in t and "'waist'" in t for t in text), text
    assert np.allclose(out.loc[out.centre_cue == "waist", "pull_sd"], 5.0)
    assert np.isfinite(out["u"]).all()         # undistorted again
