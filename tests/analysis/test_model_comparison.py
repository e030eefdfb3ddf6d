"""Scoring a flight model's trajectory against a fitted flight (closed-form cases)."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fbtrack.analysis.model_comparison import compare_with_model, read_model_trajectory
from fbtrack.cli import main
from fbtrack.compare import compare_model_file
from fbtrack.errors import InputError

Z90 = 1.6448536269514722
SD = {"z": 0.002, "vz": 0.01}


def truth(t):
    return {"z": 1.2 + 0.05 * np.sin(1.3 * t) + 0.01 * t, "vz": 0.065 * np.cos(1.3 * t) + 0.01}


def fitted(seed=0, n=900):
    """A fitted-trajectory table whose medians scatter about the truth by their stated sd."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 30.0
    cols = {"time": t}
    for q, value in truth(t).items():
        med = value + SD[q] * rng.standard_normal(n)
        cols |= {q: med, f"{q}_lo90": med - Z90 * SD[q], f"{q}_hi90": med + Z90 * SD[q]}
    return pd.DataFrame(cols)


def model_table(shift=0.0, bias=0.0):
    tm = np.arange(-60, 1000) / 50.0                 # a model at 50 Hz, its own clock
    v = truth(tm + shift)
    return pd.DataFrame({"time": tm, "z": v["z"] + bias, "vz": v["vz"]})


def test_a_model_equal_to_the_truth_is_inside_90_percent():
    cmp = compare_with_model(fitted(), model_table())
    s = cmp.summary.set_index("quantity")
    assert list(s.index) == ["z", "vz"] and cmp.offset == 0.0
    for q in ("z", "vz"):
        assert 0.86 < s.loc[q, "inside90"] < 0.94
        assert 0.93 < s.loc[q, "z_rms"] < 1.07
        assert abs(s.loc[q, "bias"]) < 0.1 * SD[q]
        assert s.loc[q, "rms"] == pytest.approx(SD[q], rel=0.07)


def test_a_biased_model_is_flagged():
    cmp = compare_with_model(fitted(), model_table(bias=5 * SD["z"]), quantities=["z"])
    s = cmp.summary.set_index("quantity").loc["z"]
    assert s["inside90"] < 0.01 and s["z_rms"] == pytest.approx(np.sqrt(26), rel=0.05)
    assert s["bias"] == pytest.approx(5 * SD["z"], rel=0.03)


def test_time_offset_is_recovered():
    # The model's clock starts 0.37 s after insertion: its t = 0 is the fit's t = 0.37 s.
    cmp = compare_with_model(fitted(1), model_table(shift=0.37), fit_offset=True)
    assert cmp.offset == pytest.approx(0.37, abs=0.01)
    assert cmp.summary.set_index("quantity").loc["z", "z_rms"] < 1.1


def test_bad_input(tmp_path: Path):
    with pytest.raises(InputError, match="cannot compare"):
        compare_with_model(fitted(), model_table()[["time"]].assign(w=1.0))
    with pytest.raises(InputError, match="does not overlap"):
        compare_with_model(fitted(), model_table().assign(time=lambda d: d["time"] + 100))
    bad = tmp_path / "m.csv"
    bad.write_text("t,z\n0,1\n1,2\n")
    with pytest.raises(InputError, match="time"):
        read_model_trajectory(bad)
    bad.write_text("time,q\n0,1\n1,2\n")
    with pytest.raises(InputError, match="none of the columns"):
        read_model_trajectory(bad)
    bad.write_text("time,z\n0,1\n0,2\n")
    with pytest.raises(InputError, match="repeated"):
        read_model_trajectory(bad)


def test_files_and_cli(tmp_path: Path, capsys):
    (tmp_path / "results").mkdir()
    fitted().to_csv(tmp_path / "results" / "trajectory.csv", index=False)
    (tmp_path / "experiment.toml").write_text("")
    model_table(shift=0.2).to_csv(tmp_path / "sixdof.csv", index=False)
    out = compare_model_file(tmp_path / "experiment.toml", tmp_path / "sixdof.csv",
                             offset=0.2)
    summary = pd.read_csv(out)
    assert set(summary["quantity"]) == {"z", "vz"} and (summary["offset_s"] == 0.2).all()
    assert (tmp_path / "results" / "model_comparison.png").stat().st_size > 10_000
    assert main(["compare", str(tmp_path / "results" / "trajectory.csv"), "--model",
                 str(tmp_path / "sixdof.csv"), "--fit-offset", "--out",
                 str(tmp_path / "o")]) == 0
    assert "inside90" in capsys.readouterr().out
    assert main(["compare", str(tmp_path / "experiment.toml"), "--model",
                 str(tmp_path / "nope.csv")]) == 2
