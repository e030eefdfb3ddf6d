"""``fbtrack compare EXPERIMENT --model 6dof`` end to end on a tiny experiment: a 1 s flight of
the sample's slab simulated by the 6-DOF model itself (the held mass, size, burning law and air
density are the ones compare builds; the coefficients 7-25 % off its built-in start), tilted and
spinning as one of compare's starts guesses, in the tunnel air of test_compare's fan log, with
2 mm position noise, written as results/trajectory.csv. The command fits, simulates, judges and
writes; the test reads the files back."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from test_compare import FAN, SAMPLE, SD

from fbtrack.analysis.model_comparison import Z90
from fbtrack.cli import main
from fbtrack.io.fanlog import FanLog, write_fan_log
from fbtrack.models import load_tunnel
from fbtrack.physics import RHO_STANDARD
from fbtrack.transport import BurnLaw, CrossFlow, RigidBody6DOF, initial_state_6dof, simulate
from fbtrack.transport.air import TunnelAir
from fbtrack.transport.dynamics6dof import quaternion_from_rotvec
from fbtrack.transport.integrate import enable_x64

TIMES = np.arange(0.0, 1.0, 1.0 / 30.0)
#: The flight's coefficients; compare starts from bark_slab_6dof's (1.17, 0.45, 0.10, 1.2).
TRUE = {"ca0": 1.30, "cn90": 0.50, "cm1": 0.12, "damping_cd": 1.5}


def _flight() -> np.ndarray:
    """The slab's path (T, 3) m: compare's held model (sample 10 x 5 x 3 cm, 15 g; its
    start burning law for a flight of TIMES[-1] s; standard air) with TRUE."""
    enable_x64()
    m0, t_end = 0.015, float(TIMES[-1])
    t_f = min(7.0, 0.4 * t_end)       # compare._start_model's phases for a short flight
    burn = BurnLaw.from_phases(m0, 0.24 * m0, 0.05 * m0, t_f, max(min(28.0, 0.9 * t_end),
                                                                  t_f + 1.0))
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


@pytest.fixture(scope="module")
def experiment(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("slab")
    noisy = _flight() + np.random.default_rng(11).normal(0.0, SD, (len(TIMES), 3))
    table = pd.DataFrame({"time": TIMES})
    for i, q in enumerate("xyz"):
        table[q] = noisy[:, i]
        table[f"{q}_lo90"], table[f"{q}_hi90"] = noisy[:, i] - Z90 * SD, noisy[:, i] + Z90 * SD
    (folder / "results").mkdir()
    table.to_csv(folder / "results" / "trajectory.csv", index=False)
    write_fan_log(folder / "fan.csv", *FAN)
    (folder / "sample.toml").write_text(SAMPLE)
    (folder / "experiment.toml").write_text('[models]\nsample = "sample.toml"\n'
                                            '[logs]\nfan = "fan.csv"\n')
    return folder / "experiment.toml"


def test_6dof_fitted_to_its_own_flight_agrees(experiment: Path, capsys) -> None:
    assert main(["compare", str(experiment), "--model", "6dof"]) == 0
    assert "6dof agrees: " in capsys.readouterr().out
    res = experiment.parent / "results"
    params = pd.read_csv(res / "transport_fit_6dof.csv").set_index("name")
    assert params.loc["converged", "value"] == 1.0
    assert params.loc["n_data", "value"] == 3 * len(TIMES)
    # The noise's chi^2: 90 data, 16 parameters (5-95 % of chi^2_74: 55-95).
    assert 50.0 < params.loc["chi2", "value"] < 100.0
    for name, value in TRUE.items():
        row = params.loc[name]
        assert row["lo"] <= value <= row["hi"], (name, row.to_dict())
    # The path resolves the face-on drag: its interval excludes the start's 1.17.
    assert not params.loc["ca0", "lo"] <= 1.17 <= params.loc["ca0", "hi"]
    summary = pd.read_csv(res / "model_comparison.csv").set_index("quantity")
    assert set(summary.index) == {"x", "y", "z"}
    assert (summary["verdict"] == "agrees").all() and (summary["model"] == "6dof").all()
    # The model's own flight: positions scatter about the fit as the noise does.
    # (16 parameters fitted to 90 data: a residual RMS below 1, sqrt(74/90) = 0.91 on average.)
    assert np.all((summary["z_rms"] > 0.45) & (summary["z_rms"] < 1.3)), summary["z_rms"].to_dict()
    assert (res / "model_comparison_verdict.txt").read_text().startswith("6dof agrees: ")
    model_tab = pd.read_csv(res / "model_trajectory_6dof.csv")
    assert len(model_tab) == len(TIMES) and model_tab["tilt_deg"].max() > 5.0
