"""Fits of any rig, without a tunnel or videos: free camera names, every model through `fbtrack
fit`, gravity along any stated direction, tables from other trackers, noise scales that the data
cannot determine said to be assumed. Truth from :mod:`fbtrack.estimate.simulate_throw`."""

import json

import numpy as np
import pandas as pd
import pytest

from fbtrack.cli import main
from fbtrack.errors import InputError
from fbtrack.estimate import FitSettings, fit
from fbtrack.estimate.detections import normalise_detections
from fbtrack.estimate.simulate import calibration_about_centres
from fbtrack.estimate.simulate_throw import (
    detections_from_rig,
    random_rig,
    rotated_frame,
    thrown_flight,
)
from fbtrack.io.calibration import write_calibration

# Many small fits, compile-bound: XLA's passes off (tests/conftest.py).
pytestmark = pytest.mark.xla_fast_compile

NAMES = ["cam_A", "east", "north-west", "overhead"]


def _scene(seed=0, n=4, **kw):
    throw = thrown_flight(seconds=1.0, fps=60.0, seed=seed, **kw)
    cams = random_rig(throw, n, seed=seed, names=NAMES[:n])
    cal = calibration_about_centres(cams, np.deg2rad(0.05), 0.002, seed)
    det = detections_from_rig(throw, cams, pixel_sd=1.0, seed=seed)
    return throw, cams, cal, det


def _write(tmp_path, cal, det):
    write_calibration(cal, tmp_path / "calibration.json")
    det.to_csv(tmp_path / "detections.csv", index=False)
    return str(tmp_path / "detections.csv"), str(tmp_path / "calibration.json")


def _rms(traj: pd.DataFrame, throw) -> np.ndarray:
    idx = np.searchsorted(throw.times, traj["time"].to_numpy() - 1e-9)
    err = traj[["x", "y", "z"]].to_numpy() - throw.position[idx]
    return np.sqrt(np.mean(err ** 2, axis=0))


@pytest.mark.parametrize("model", ["kinematic", "ballistic"])
def test_every_model_fits_any_rig_through_the_command_line(tmp_path, capsys, model):
    """No tunnel: the throw leaves the built-in tunnel's section (below its screen, beyond its
    walls), whose walls once pulled such a path onto z = 0; here nothing pulls it."""
    throw, _, cal, det = _scene(seed=3)
    assert throw.position[:, 2].min() < -0.1 or np.abs(throw.position[:, :2]).max() > 0.6
    d, c = _write(tmp_path, cal, det)
    # Ballistic with Laplace intervals: emcee on its g is checked (with fewer steps) in
    # test_gravity_along_a_stated_direction; this test is the command line's path. The
    # kinematic model has nothing to sample, so it asks for emcee (and is told so).
    no_mcmc = ["--no-mcmc"] if model == "ballistic" else []
    assert main(["fit", "--detections", d, "--calibration", c, "--model", model, "--out",
                 str(tmp_path / model), "--quiet", *no_mcmc]) == 0
    err = capsys.readouterr().err
    traj = pd.read_csv(tmp_path / model / "trajectory.csv")
    assert np.all(_rms(traj, throw) < 0.004), _rms(traj, throw)
    summary = json.loads((tmp_path / model / "fit_summary.json").read_text())
    assert summary["model"] == model
    assert summary["gravity"] == [0.0, 0.0, -1.0]
    assert traj["v_T"].isna().all() and traj["air_speed"].isna().all()  # neither model has them
    if not summary["globals"].get("g"):  # kinematic: no physical globals, Laplace intervals
        assert any("no physical globals to sample" in n for n in summary["notes"])
    assert "gravity along [0.0, 0.0, -1.0]" in err
    assert set(summary["noise_status"]) >= {f"pixel_sigma_{n}" for n in NAMES}
    assert main(["report", str(tmp_path / model)]) == 0
    page = (tmp_path / model / "report.html").read_text()
    assert "pixel_sigma_north-west" in page and page.count("<img") == 3
    if model == "ballistic":
        assert "g = " in page
        g = summary["globals"]["g"]     # Laplace: MAP and sd; the 95 % interval from them
        assert abs(g["map"] - throw.g) <= 1.96 * g["sd"], g
        assert 2 * 1.96 * g["sd"] < 0.5
        assert "fbtrack fit: g = " in err


def test_drag_needs_a_tunnel(tmp_path, capsys):
    _, _, cal, det = _scene(seed=3)
    d, c = _write(tmp_path, cal, det)
    assert main(["fit", "--detections", d, "--calibration", c, "--quiet"]) == 2
    assert "needs a tunnel" in capsys.readouterr().err


def test_gravity_along_a_stated_direction(tmp_path):
    """A lab whose frame's -z is not down: with the direction stated, g is recovered; read as
    -z (the default), the same data give a g that misses it."""
    throw, cams, _, _ = _scene(seed=5)
    throw, cams = rotated_frame(throw, cams, seed=5)
    cal = calibration_about_centres(cams, np.deg2rad(0.05), 0.002, 5)
    det = detections_from_rig(throw, cams, pixel_sd=1.0, seed=5)
    # At most 400 steps (16 walkers, g alone): a chain of the same length on a fast or a busy
    # machine (the 10 s limit ran 800 steps on the busy 2-core one).
    st = FitSettings(gravity=tuple(throw.down), target_ess=300, min_steps=100, max_seconds=10,
                     max_steps_mcmc=400)
    res = fit(det, cal, None, model="ballistic", settings=st, progress=False)
    g = res.globals.set_index("name").loc["g"]
    assert g["q025"] <= throw.g <= g["q975"], g
    assert res.mcmc.acceptance > 0.2  # emcee moved (no NaN densities)
    assert res.map_info["gravity"] == pytest.approx(list(throw.down))
    wrong = fit(det, cal, None, model="ballistic", mcmc=False, progress=False,
                settings=FitSettings())
    gw = wrong.globals.set_index("name").loc["g"]
    assert abs(gw["map"] - throw.g) > 5 * gw["sd"]


def test_drag_model_refuses_gravity_off_the_flow(tunnel):
    _, _, cal, det = _scene(seed=3)
    with pytest.raises(InputError, match="gravity must be along -z"):
        fit(det, cal, tunnel, 50.0, model="drag", progress=False,
            settings=FitSettings(gravity=(0.0, -1.0, 0.0), air_level="joint"))


def test_seven_detections_of_a_camera_give_an_assumed_sigma():
    """A camera with 7 detections cannot estimate its pixel sigma: the summary says it was
    assumed (at the largest estimated sigma, not 1 px stated as fitted)."""
    throw, _, cal, det = _scene(seed=4)
    few = det["camera"] == "overhead"
    keep = det[few & det["u_raw"].notna()].index[:7]
    det = det[~few | det.index.isin(keep)]
    det.loc[det["camera"] == "east", ["u_raw", "v_raw"]] += np.random.default_rng(0).normal(
        0, 2.0, (int((det["camera"] == "east").sum()), 2))  # a noisier camera: 2.2 px
    res = fit(det, cal, None, model="kinematic", mcmc=False, progress=False)
    status = res.map_info["noise"]["status"]
    assert status["pixel_sigma_overhead"] == "assumed"
    assert all(status[f"pixel_sigma_{n}"] == "estimated" for n in ("cam_A", "east",
                                                                      "north-west"))
    sig = res.runs[0].sigma
    assert sig["east"] > 1.8
    # Assumed at the largest sigma EM estimated (the others move a little after that).
    assert sig["overhead"] == pytest.approx(max(sig[n] for n in ("cam_A", "east",
                                                                  "north-west")), rel=0.1)
    assert any("overhead" in n and "assumed" in n for n in res.notes)


def test_noise_scales_reach_one_optimum_from_far_starts():
    """The EM stopped where it started when a scale was weakly informed; with the probes, starts
    1000x apart reach the same process-noise density and marginal likelihood."""
    # Four cameras, as the other ballistic fits of this file (one compilation for them all; it
    # was 3 cameras, seed 8). Seed 10 is a case EM alone gets wrong: with the probes off
    # (noise.PROBE_GAIN = 1e9) the two starts end 760 nats apart, q ratio 0.62; the 4-camera
    # seeds 9, 11, 12 agree without them, so they would not guard the probes.
    seed = 10
    throw = thrown_flight(seconds=1.0, fps=60.0, seed=seed, v_T=6.0)  # drag: not ballistic
    cams = random_rig(throw, 4, seed=seed)
    cal = calibration_about_centres(cams, np.deg2rad(0.05), 0.002, seed)
    det = detections_from_rig(throw, cams, pixel_sd=1.0, seed=seed)
    out = []
    for q0 in (1e-4, 1e-1):
        res = fit(det, cal, None, model="ballistic", mcmc=False, progress=False,
                  settings=FitSettings(q_ballistic=q0))
        out.append((res.map_info["noise"]["log_marginal"], res.q["q_z"],
                    res.map_info["noise"]["converged"]))
    (l1, q1, c1), (l2, q2, c2) = out
    assert abs(l1 - l2) < 1.0, out
    assert 0.2 < q1 / q2 < 5.0, out
    assert c1 and c2


# --- tables from other trackers ------------------------------------------------------------

def test_undistorted_u_v_alone_are_distorted_with_the_camera_model():
    _, cams, cal, det = _scene(seed=3)
    und = det.copy()
    for name in cams:
        sel = (und["camera"] == name) & und["u_raw"].notna()
        q = cal.cameras[name].undistort_pixels(und.loc[sel, ["u_raw", "v_raw"]].to_numpy())
        und.loc[sel, "u"], und.loc[sel, "v"] = q[:, 0], q[:, 1]
    und = und.drop(columns=["u_raw", "v_raw"])
    out, notes = normalise_detections(und, cal, "other.csv")
    ok = det["u_raw"].notna()
    np.testing.assert_allclose(out.loc[ok, ["u_raw", "v_raw"]], det.loc[ok, ["u_raw", "v_raw"]],
                               atol=1e-6)
    assert any("undistorted" in n for n in notes)


def test_times_in_another_unit_are_named_or_converted():
    _, _, cal, det = _scene(seed=3)
    ms = det.assign(time=det["time"] * 1000.0)
    with pytest.raises(InputError, match=r"other\.csv.*look like ms.*--time-unit ms"):
        normalise_detections(ms, cal, "other.csv")
    out, _ = normalise_detections(ms, cal, "other.csv", time_unit="ms")
    np.testing.assert_allclose(out["time"], det["time"], rtol=1e-12)
    frames = det.drop(columns="time")
    out, _ = normalise_detections(frames, cal, "other.csv")
    np.testing.assert_allclose(out["time"], det["time"], rtol=1e-9)


def test_several_candidates_per_camera_and_frame(tmp_path, capsys):
    """A multi-object tracker's table: an error naming the rows by default; kept on purpose by
    quality or by nearness to the camera's track."""
    throw, _, cal, det = _scene(seed=3)
    det = det.assign(quality=1.0)
    rng = np.random.default_rng(1)
    ghosts = det[det["u_raw"].notna()].sample(20, random_state=1).copy()
    ghosts[["u_raw", "v_raw"]] += rng.uniform(80, 200, (20, 2))
    ghosts["quality"] = 0.5
    both = pd.concat([det, ghosts]).sort_values(["camera", "frame"]).reset_index(drop=True)
    with pytest.raises(InputError, match=r"mot\.csv.*20 camera-frames have several candidate"
                                         r".*CSV lines"):
        normalise_detections(both, cal, "mot.csv")
    for rule in ("quality", "nearest"):
        out, notes = normalise_detections(both, cal, "mot.csv", duplicates=rule)
        assert len(out) == len(det)
        merged = out.merge(det, on=["camera", "frame"], suffixes=("", "_true"))
        ok = merged["u_raw_true"].notna()
        np.testing.assert_allclose(merged.loc[ok, "u_raw"], merged.loc[ok, "u_raw_true"])
        assert any("several candidates" in n for n in notes)
    d, c = _write(tmp_path, cal, both)
    assert main(["fit", "--detections", d, "--calibration", c, "--model", "kinematic",
                 "--no-mcmc", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "detections.csv" in err and "--duplicates" in err


def test_a_missing_calibration_is_an_error_not_the_rig(tmp_path):
    from fbtrack.estimate import fit_experiment

    exp = tmp_path / "experiment.toml"
    exp.write_text('[experiment]\nname = "x"\n')
    (tmp_path / "results").mkdir()
    _, _, _, det = _scene(seed=3)
    det.to_csv(tmp_path / "results" / "detections.csv", index=False)
    with pytest.raises(InputError, match="no calibration: run 'fbtrack calibrate'"):
        fit_experiment(exp, model="kinematic", mcmc=False, progress=False)


def test_a_camera_that_follows_something_else_is_named():
    """A detector that follows a wrong blob in one camera for a third of the run: the fit says
    which camera disagrees with the others."""
    from fbtrack.estimate.fitting import disagreeing_cameras

    _, _, cal, det = _scene(seed=3)
    det = det.copy()
    east = det.index[(det["camera"] == "east") & det["u_raw"].notna()]
    wrong = east[: len(east) // 3]
    det.loc[wrong, "v_raw"] += 250.0  # smoke haze below the body
    res = fit(det, cal, None, model="kinematic", mcmc=False, progress=False)
    notes = [n for n in res.runs[0].notes if n.startswith("camera ") and "disagree" in n]
    assert len(notes) == 1 and notes[0].startswith("camera east:"), res.runs[0].notes
    # The positions are widened by its spread about the path (a few mm: the wrong third is
    # set aside by the robust loss, the median residual is the right blob's).
    assert any(n.startswith("the cameras disagree (east)") for n in res.runs[0].notes)
    clean = res.runs[0].residuals.assign(outlier=False)
    assert disagreeing_cameras(clean) == []
