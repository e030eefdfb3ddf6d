"""``fbtrack compare EXPERIMENT --model 3dof``: the 3-DOF model fitted to a flight, simulated
and judged. The flight is the 3-DOF model's own (8 s in the default tunnel's air under a
stepped fan log, all three burning phases) with 2 mm position noise, written as an
experiment's results/trajectory.csv; the verdict rule is checked on summaries by hand."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fbtrack.analysis.model_comparison import Z90
from fbtrack.cli import main
from fbtrack.compare import compare_experiment_model
from fbtrack.errors import InputError
from fbtrack.io.fanlog import FanLog, write_fan_log
from fbtrack.models import load_tunnel
from fbtrack.physics import RHO_STANDARD
from fbtrack.transport import BurnLaw, PointMass3DOF, simulate
from fbtrack.transport.air import TunnelAir
from fbtrack.transport.compare import verdict
from fbtrack.transport.dynamics3dof import mean_projected_area
from fbtrack.transport.integrate import enable_x64

M0, DIMS = 0.015, (0.10, 0.05, 0.03)
TRUE = {"cd": 1.2, "t_flame_out": 3.0, "t_burnout": 7.0, "char_fraction": 0.3,
        "ash_fraction": 0.08}
FAN = ([0.0, 3.0], [34.0, 31.0])
SD = 0.002
TIMES = np.arange(0.0, 8.0, 1.0 / 30.0)
SAMPLE = ('units = { length = "cm", mass = "g" }\n\n[[samples]]\nid = "s1"\nL = 10.0\n'
          'W = 5.0\nD = 3.0\nwet_mass = 15.0\n')


def _truth() -> tuple[PointMass3DOF, TunnelAir]:
    enable_x64()
    burn = BurnLaw.from_phases(M0, TRUE["char_fraction"] * M0, TRUE["ash_fraction"] * M0,
                               TRUE["t_flame_out"], TRUE["t_burnout"])
    model = PointMass3DOF(burn=burn, cd=TRUE["cd"], area0=float(mean_projected_area(DIMS)),
                          rho=RHO_STANDARD)
    # As compare builds it: the fan log through the tunnel's lag, to 1 s past the last frame.
    air = TunnelAir.from_fan_log(load_tunnel(), FanLog(np.array(FAN[0]), np.array(FAN[1])),
                                 t_end=float(TIMES[-1]) + 1.0)
    return model, air


def _experiment(folder: Path, wobble: float = 0.0, sample: bool = True) -> Path:
    """An experiment folder whose trajectory is the 3-DOF flight plus noise, plus a lateral
    ``wobble`` (m amplitude, 0.5 Hz in x) that no 3-DOF flight in axial air makes."""
    model, air = _truth()
    res = simulate(model, np.array([0.02, -0.01, 0.45, 0.0, 0.0, 0.0]), TIMES, air,
                   solver="rk4", dt=0.005)
    pos = np.asarray(res.position).copy()
    pos[:, 0] += wobble * np.sin(2 * np.pi * 0.5 * TIMES)
    rng = np.random.default_rng(3)
    noisy = pos + rng.normal(0.0, SD, pos.shape)
    table = pd.DataFrame({"time": TIMES})
    for i, q in enumerate("xyz"):
        table[q] = noisy[:, i]
        table[f"{q}_lo90"], table[f"{q}_hi90"] = noisy[:, i] - Z90 * SD, noisy[:, i] + Z90 * SD
    vt = np.asarray(model.terminal_velocity(TIMES)) + rng.normal(0.0, 0.02, len(TIMES))
    table["v_T"], table["v_T_lo90"], table["v_T_hi90"] = vt, vt - Z90 * 0.02, vt + Z90 * 0.02
    (folder / "results").mkdir(parents=True)
    table.to_csv(folder / "results" / "trajectory.csv", index=False)
    write_fan_log(folder / "fan.csv", *FAN)
    (folder / "sample.toml").write_text(SAMPLE)
    models = '[models]\nsample = "sample.toml"\n' if sample else ""
    (folder / "experiment.toml").write_text(f'{models}[logs]\nfan = "fan.csv"\n')
    return folder / "experiment.toml"


def test_verdict_rule() -> None:
    s = pd.DataFrame({"quantity": ["x", "z"], "n": [10, 10], "z_rms": [1.0, 2.0],
                      "inside90": [0.9, 0.5]})
    word, evidence = verdict(s)
    assert word == "agrees" and "x z_rms 1.00 inside90 90 %" in evidence
    word, evidence = verdict(s.assign(z_rms=[1.0, 2.01]))
    assert word == "disagrees" and evidence.endswith("fails on z)")
    assert verdict(s.assign(inside90=[0.49, 0.9]))[0] == "disagrees"
    with pytest.raises(InputError, match="nothing to judge"):
        verdict(s.assign(n=0))



def test_a_pixel_fit_is_judged_on_its_pixels_and_positions_not_the_smoothed_velocities() -> None:
    """A tumbling model that flies the pixels to their noise "misses" the smoother's velocities
    (the twin's slab: v_x z_rms 10-29); fitted to the pixels it is judged on them and the
    positions, the velocity rows shown and named; fitted to the path, the same rows count."""
    from fbtrack.compare import judge_comparison

    path = pd.DataFrame({"quantity": ["x", "y", "z", "vx", "vy", "vz", "speed"], "n": 50,
                         "z_rms": [0.8, 0.3, 0.3, 12.0, 9.0, 3.0, 2.5],
                         "inside90": [0.95, 1.0, 1.0, 0.1, 0.1, 0.4, 0.5]})
    pixels = pd.DataFrame({"quantity": ["u_front", "v_front"], "n": 90, "z_rms": [0.95, 1.0],
                           "inside90": [0.9, 0.88]})
    rows, word, evidence = judge_comparison(path, pixels, "pixels")
    assert word == "agrees", evidence
    assert "shown, not judged: vx, vy, vz, speed" in evidence
    assert rows.set_index("quantity")["judged"].to_dict() == {
        "x": True, "y": True, "z": True, "vx": False, "vy": False, "vz": False, "speed": False,
        "u_front": True, "v_front": True}
    assert set(rows["scored_on"]) == {"trajectory", "pixels"}
    # A position the model misses still fails a pixel fit.
    bad = path.assign(z_rms=[0.8, 0.3, 2.6, 12.0, 9.0, 3.0, 2.5])
    assert judge_comparison(bad, pixels, "pixels")[1] == "disagrees"
    # Fitted to the path (its velocities came from the same smoother as the data), all count.
    rows, word, evidence = judge_comparison(path, None, "path")
    assert word == "disagrees" and evidence.endswith("fails on vx, vy, vz, speed)")
    assert rows["judged"].all() and "not judged" not in evidence

def test_3dof_fitted_to_its_own_flight_agrees(tmp_path: Path, capsys) -> None:
    exp = _experiment(tmp_path / "own")
    assert main(["compare", str(exp), "--model", "3dof"]) == 0
    printed = capsys.readouterr().out
    assert "3dof agrees: " in printed
    res = tmp_path / "own" / "results"
    params = pd.read_csv(res / "transport_fit_3dof.csv").set_index("name")
    for name, value in TRUE.items():  # each fitted value within 3.5 sd of the truth
        row = params.loc[name]
        assert abs(row["value"] - value) < 3.5 * row["sd"], (name, row.to_dict())
    assert params.loc["converged", "value"] == 1.0
    assert params.loc["cd", "lo"] < params.loc["cd", "value"] < params.loc["cd", "hi"]
    summary = pd.read_csv(res / "model_comparison.csv").set_index("quantity")
    assert set(summary.index) == {"x", "y", "z", "v_T"}
    assert (summary["verdict"] == "agrees").all()
    # The model's own flight: positions scatter about it as the noise does.
    assert np.all(np.abs(summary.loc[["x", "y", "z"], "z_rms"] - 1.0) < 0.15)
    assert (res / "model_comparison.png").stat().st_size > 10_000
    assert (res / "model_comparison_verdict.txt").read_text().startswith("3dof agrees: ")
    model_tab = pd.read_csv(res / "model_trajectory_3dof.csv")
    assert len(model_tab) == len(TIMES) and {"vx", "speed", "v_T"} <= set(model_tab.columns)


@pytest.mark.slow
def test_a_lateral_wobble_the_3dof_model_cannot_make_disagrees(tmp_path: Path) -> None:
    """A 1 cm, 0.5 Hz wobble in x (four fits with the restarts: 12 s after the fast test has
    compiled, longer alone; the rule itself is test_verdict_rule's): the axial-air 3-DOF model
    cannot follow it, x fails, y does not."""
    out = compare_experiment_model(_experiment(tmp_path / "wobble", wobble=0.01), "3dof")
    assert out.verdict.startswith("3dof disagrees: ") and "fails on x" in out.verdict
    assert "y" not in out.verdict.split("fails on ")[1]


def test_bad_input(tmp_path: Path) -> None:
    exp = _experiment(tmp_path, sample=False)
    with pytest.raises(InputError, match="sample is missing"):
        compare_experiment_model(exp, "3dof")
    with pytest.raises(InputError, match="needs the experiment file"):
        compare_experiment_model(tmp_path / "results" / "trajectory.csv", "3dof")
    # A file model still works as before (scored, not judged).
    pd.DataFrame({"time": TIMES, "z": 0.5 + 0 * TIMES}).to_csv(tmp_path / "m.csv", index=False)
    out = compare_experiment_model(exp, tmp_path / "m.csv")
    assert out.verdict is None and out.summary.name == "model_comparison.csv"
