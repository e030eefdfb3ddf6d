"""``fbtrack compare EXPERIMENT --model 6dof`` end to end on a tiny experiment: a 1 s flight of the
sample's slab simulated by the 6-DOF model itself (the mass, size and air density are the ones
compare builds; the coefficients 7-25 % off its built-in start; a burning law that flames out
and burns out inside the flight, unlike compare's start law), tilted and spinning, in the tunnel
air of test_compare's fan log. Its detections are made from the truth: the true centre through
the built-in rig's cameras (pinhole, undistorted pixels) with 1 px noise, as
``results/detections.csv`` beside ``results/calibration.json``; the estimator's path is the
truth plus 2 mm noise (``results/trajectory.csv``: the starts' position and the verdict's path
rows). The command fits the detections through the cameras from starts that do not know the
orientation, simulates, judges and writes; the test reads the files back."""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from test_compare import FAN, SAMPLE, SD

import fbtrack.compare as compare_module
from fbtrack.analysis.model_comparison import Z90
from fbtrack.cli import main
from fbtrack.compare import SearchSettings, compare_experiment_model
from fbtrack.errors import InputError
from fbtrack.io.calibration import Calibration, write_calibration
from fbtrack.io.fanlog import FanLog, write_fan_log
from fbtrack.models import load_rig, load_tunnel
from fbtrack.physics import RHO_STANDARD
from fbtrack.transport import BurnLaw, CrossFlow, RigidBody6DOF, initial_state_6dof, simulate
from fbtrack.transport.air import TunnelAir
from fbtrack.transport.dynamics6dof import quaternion_from_rotvec
from fbtrack.transport.integrate import enable_x64

TIMES = np.arange(0.0, 1.0, 1.0 / 30.0)
#: The flight's coefficients; compare starts from bark_slab_6dof's (1.17, 0.45, 0.10, 1.2).
TRUE = {"ca0": 1.30, "cn90": 0.50, "cm1": 0.12, "damping_cd": 1.5}
#: Its burning law: flame-out and burnout inside the flight.
TRUE_BURN = {"t_flame_out": 0.45, "t_burnout": 0.85, "char_fraction": 0.35,
             "ash_fraction": 0.20}
PIXEL_SD = 1.0
#: Starting orientations of the search (x 3 spin axes): few, to keep the test short.
ORIENTATIONS = 3
#: The whole-path fits' LM step limit (SearchSettings.max_steps, 400 by default; the command
#: line does not set it): the built-in guess's two kept starts converge in 48 and 58 steps
#: (the first 60-step piece), the stiff guess's two end in another valley (chi^2 ~840) and
#: spent the other 340 steps there: 20 of the test's 78 CPU s, nothing asserted on them but
#: that they are kept and not the best (their chi^2 840.5 at 120 steps, 836.9 at 400).
MAX_STEPS = 120


def _flight() -> np.ndarray:
    """The slab's path (T, 3) m: compare's held model (sample 10 x 5 x 3 cm, 15 g; its
    start burning law for a flight of TIMES[-1] s; standard air) with TRUE."""
    enable_x64()
    m0, t_end = 0.015, float(TIMES[-1])
    # Not compare's start law (flame-out 0.39 s, burnout 1.39 s, char 0.24, ash 0.05): compare
    # fits the phases (SearchSettings.free_burning), started at the 3-DOF fit's to the path.
    burn = BurnLaw.from_phases(m0, TRUE_BURN["char_fraction"] * m0,
                               TRUE_BURN["ash_fraction"] * m0, TRUE_BURN["t_flame_out"],
                               TRUE_BURN["t_burnout"])
    model = RigidBody6DOF(burn=burn, dims0=(0.10, 0.05, 0.03),
                          aero=CrossFlow(ca0=TRUE["ca0"], cn90=TRUE["cn90"], cm1=TRUE["cm1"]),
                          area_ref0=0.10 * 0.05, length_ref0=0.10,
                          rho=RHO_STANDARD,
                          damping_cd=TRUE["damping_cd"], shape="slab", axis=2)
    air = TunnelAir.from_fan_log(load_tunnel(), FanLog(np.array(FAN[0]), np.array(FAN[1])),
                                 t_end=t_end + 1.0)
    y0 = initial_state_6dof([0.02, -0.01, 0.45], [0.0, 0.0, 0.0],
                            quaternion_from_rotvec([0.3, 0.0, 0.0]), [0.3, 5.6, 0.2])
    return np.asarray(simulate(model, y0, TIMES, air, solver="rk4", dt=0.004).position)


def _detections(path: np.ndarray, cal: Calibration) -> pd.DataFrame:
    """Per camera and frame: the true centre through the camera's pinhole (undistorted px)
    plus PIXEL_SD noise, the detector's columns ``u_sd, v_sd`` stating that sd."""
    rng = np.random.default_rng(12)
    parts = []
    for name, cam in cal.cameras.items():
        pc = path @ np.asarray(cam.R_cam_tunnel).T + np.asarray(cam.t_cam_tunnel)
        uv = pc[:, :2] / pc[:, 2:3] @ np.asarray(cam.K)[:2, :2].T + np.asarray(cam.K)[:2, 2]
        uv = uv + rng.normal(0.0, PIXEL_SD, uv.shape)
        parts.append(pd.DataFrame({"camera": name, "frame": np.arange(len(TIMES)),
                                   "time": TIMES, "u": uv[:, 0], "v": uv[:, 1],
                                   "u_sd": PIXEL_SD, "v_sd": PIXEL_SD}))
    return pd.concat(parts, ignore_index=True)


def _experiment(folder: Path, detections: bool = True) -> Path:
    truth = _flight()
    noisy = truth + np.random.default_rng(11).normal(0.0, SD, (len(TIMES), 3))
    table = pd.DataFrame({"time": TIMES})
    for i, q in enumerate("xyz"):
        table[q] = noisy[:, i]
        table[f"{q}_lo90"], table[f"{q}_hi90"] = noisy[:, i] - Z90 * SD, noisy[:, i] + Z90 * SD
    (folder / "results").mkdir(parents=True)
    table.to_csv(folder / "results" / "trajectory.csv", index=False)
    if detections:
        cal = Calibration.from_rig(load_rig())
        write_calibration(cal, folder / "results" / "calibration.json")
        _detections(truth, cal).to_csv(folder / "results" / "detections.csv", index=False)
    write_fan_log(folder / "fan.csv", *FAN)
    (folder / "sample.toml").write_text(SAMPLE)
    (folder / "experiment.toml").write_text('[models]\nsample = "sample.toml"\n'
                                            '[logs]\nfan = "fan.csv"\n')
    return folder / "experiment.toml"


@pytest.fixture(scope="module")
def experiment(tmp_path_factory) -> Path:
    return _experiment(tmp_path_factory.mktemp("slab"))


def test_6dof_fitted_through_the_cameras_recovers_its_coefficients(experiment: Path, capsys,
                                                                     monkeypatch) -> None:
    # The command's search settings with MAX_STEPS (the command builds them from
    # fbtrack.compare.SearchSettings when it runs).
    monkeypatch.setattr(compare_module, "SearchSettings",
                        functools.partial(SearchSettings, max_steps=MAX_STEPS))
    assert main(["compare", str(experiment), "--model", "6dof",
                 "--orientations", str(ORIENTATIONS)]) == 0
    assert "6dof agrees: " in capsys.readouterr().out
    res = experiment.parent / "results"
    report = json.loads((res / "transport_fit_6dof.json").read_text())
    n_det = 3 * len(TIMES)
    assert report["data"]["fitted"] == "pixels" and report["data"]["detections"] == n_det
    assert report["n_data"] == report["data"]["n_residuals"] == 2 * n_det
    assert report["converged"] and report["verdict"] == "agrees"
    # The burning phases are fitted beside the coefficients (SearchSettings.free_burning; held
    # at compare's start law, this flight's fit ends at chi^2 263 with ca0, cn90, cm1 and
    # damping_cd all outside their intervals).
    assert set(report["coefficients"]) == set(TRUE) | set(TRUE_BURN)
    # The noise's chi^2: 180 pixel residuals, 20 parameters (5-95 % of chi^2_160: 131-190).
    assert 125.0 < report["chi2"] < 205.0, report["chi2"]
    for name, value in TRUE.items():
        c = report["coefficients"][name]
        assert c["lo90"] <= value <= c["hi90"], (name, c)
    # The pixels resolve the face-on drag and the moment: their intervals exclude the start's
    # 1.17 and 0.10 (the path of the same flight resolved ca0 only).
    assert not report["coefficients"]["ca0"]["lo90"] <= 1.17 <= report["coefficients"]["ca0"][
        "hi90"]
    assert not report["coefficients"]["cm1"]["lo90"] <= 0.10 <= report["coefficients"]["cm1"][
        "hi90"]
    search = report["search"]
    assert search["max_steps"] == MAX_STEPS and search["orientations"] == ORIENTATIONS
    # Two coefficient starts (the built-in slab's and the stiff one), each from every
    # orientation x spin start, two kept of each.
    assert search["starts_tried"] == 2 * 3 * ORIENTATIONS and search["kept"] == 4
    chis = [k["chi2"] for k in search["kept_starts"]]
    assert min(chis) == pytest.approx(report["chi2"])
    # The valley rule: the best start is in its own valley.
    best = next(k for k in search["kept_starts"] if k["delta_chi2"] == 0.0)
    assert best["same_valley"]
    params = pd.read_csv(res / "transport_fit_6dof.csv").set_index("name")
    assert params.loc["n_data", "value"] == 2 * n_det
    assert params.loc["cm1", "value"] == pytest.approx(report["coefficients"]["cm1"]["value"])
    summary = pd.read_csv(res / "model_comparison.csv").set_index("quantity")
    pix = summary[summary["scored_on"] == "pixels"]
    assert set(pix.index) == {f"{a}_{c}" for a in "uv" for c in ("front", "left", "top")}
    assert (pix["n"] == len(TIMES)).all()
    # The model's own flight through the cameras: residuals as the 1 px noise (20 parameters
    # fitted to 180 data: sqrt(160/180) = 0.94 on average).
    assert np.all((pix["z_rms"] > 0.7) & (pix["z_rms"] < 1.25)), pix["z_rms"].to_dict()
    path = summary[summary["scored_on"] == "trajectory"]
    assert set(path.index) == {"x", "y", "z"} and np.all(path["z_rms"] < 1.5)
    assert (summary["verdict"] == "agrees").all() and (summary["model"] == "6dof").all()
    assert (res / "model_comparison_verdict.txt").read_text().startswith("6dof agrees: ")
    model_tab = pd.read_csv(res / "model_trajectory_6dof.csv")
    assert len(model_tab) == len(TIMES) and model_tab["tilt_deg"].max() > 5.0


def test_without_detections_the_path_fit_is_named(tmp_path: Path) -> None:
    """No detections or calibration: ``auto`` falls back to the path with a warning naming both
    files (here the 3-frame trajectory then stops the fit, before any compilation);
    ``pixels`` refuses, naming them."""
    exp = _experiment(tmp_path / "nodet", detections=False)
    traj = pd.read_csv(tmp_path / "nodet" / "results" / "trajectory.csv")
    traj.iloc[:2].to_csv(tmp_path / "nodet" / "results" / "trajectory.csv", index=False)
    res = tmp_path / "nodet" / "results"
    with pytest.warns(UserWarning, match="smoothed path") as caught, \
            pytest.raises(InputError, match="too few"):
        compare_experiment_model(exp, "6dof")
    message = str(caught[0].message)
    assert str(res / "detections.csv") in message and str(res / "calibration.json") in message
    with pytest.raises(InputError, match="calibration.json"):
        compare_experiment_model(exp, "6dof", data="pixels")
    with pytest.raises(InputError, match="6-DOF"):
        compare_experiment_model(exp, "3dof", data="pixels")


def test_kept_starts_in_other_valleys_within_a_few_chi2_are_rivals() -> None:
    """The valley rule by hand: a start within 3 sd (log scale) of the best is its valley; one
    beyond it in any coefficient is another valley, a rival (the data do not choose)
    when its chi^2 is within VALLEY_CHI2 of the best, not when it is well above."""
    from fbtrack.compare import VALLEY_CHI2, VALLEY_SD, kept_starts

    best = {"cm1": 0.30, "damping_cd": 10.0}
    sd = {"cm1": 0.02, "damping_cd": 0.05}
    near = (0.30 * np.exp(0.9 * VALLEY_SD * 0.02), 10.0)
    far = (0.11, 18.0)
    kept, rivals = kept_starts(best, sd, 100.0, [100.0, 100.5, 100.0 + VALLEY_CHI2 - 0.1,
                                                 100.0 + VALLEY_CHI2 + 5.0],
                               [tuple(best.values()), near, far, far])
    assert [k["same_valley"] for k in kept] == [True, True, False, False]
    assert [k["delta_chi2"] for k in rivals] == [pytest.approx(VALLEY_CHI2 - 0.1)]
    assert rivals[0]["coefficients"] == {"cm1": 0.11, "damping_cd": 18.0}
    # Just past 3 sd in one coefficient is another valley.
    kept, _ = kept_starts(best, sd, 100.0, [101.0],
                          [(0.30, 10.0 * np.exp(1.01 * VALLEY_SD * 0.05))])
    assert not kept[0]["same_valley"]
