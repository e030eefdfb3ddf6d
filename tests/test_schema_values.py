"""Strict files: a misspelt key and a bad value are one error listing every problem.

Each TOML kind fbtrack reads (experiment, tunnel, rig, sample) is given a file with both an
unknown key and values of the wrong form; the one InputError must name the file, every key, the
nearest known key for the typo and what is wrong with each value, and nothing may be written
(the folder holds only the file afterwards).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from fbtrack.config import load_experiment
from fbtrack.errors import InputError
from fbtrack.models import builtin_model, load_rig, load_samples, load_tunnel
from fbtrack.schema import (
    BOARD_TABLE,
    RIG_FILE,
    number,
    number_or_vector,
    path_or_paths,
    problems,
    string,
    vector,
)


def _error(load, path: Path) -> InputError:
    with pytest.raises(InputError) as info:
        load(path)
    assert info.value.path == path
    assert sorted(p.name for p in path.parent.iterdir()) == [path.name]  # nothing written
    return info.value


def _count(problem: str) -> int:
    m = re.match(r"(\d+) problems: ", problem)
    return int(m.group(1)) if m else 1


def test_experiment_file_lists_typo_and_bad_values_at_once(tmp_path):
    path = tmp_path / "experiment.toml"
    path.write_text(
        '[experiment]\nnmae = "run 1"\n'
        '[calibration.board]\nsquare = -0.025\ncolumns = 9.5\npattern = "chesboard"\n'
        '[calibration.survey_board_pose.top]\nrvec = [0, 0]\nt = [0, 0, 5]\nsd_t = -1\n'
        '[logs]\nfan = 3\nfan_clock = "lightsoff"\n')
    err = _error(load_experiment, path)
    text = err.problem
    assert _count(text) == 8, text
    assert "unknown key 'experiment.nmae' (did you mean 'experiment.name'?)" in text
    assert "'calibration.board.square' must be > 0, got -0.025" in text
    assert "'calibration.board.columns' must be an integer, got 9.5" in text
    assert "'calibration.board.pattern' must be one of 'chessboard', 'charuco'" in text
    assert "did you mean 'chessboard'?" in text
    assert "'calibration.survey_board_pose.top.rvec' must be a list of 3 finite numbers" in text
    assert "'calibration.survey_board_pose.top.sd_t' must be a number >= 0" in text
    assert "'logs.fan' must be a string, got 3" in text
    assert "logs.fan_clock must be one of" in text


def test_experiment_survey_poses_as_a_list_are_checked_each(tmp_path):
    path = tmp_path / "experiment.toml"
    path.write_text('[[calibration.survey_board_pose.front]]\nrvec = [0, 0, 0]\nt = [0, 0, 1]\n'
                    '[[calibration.survey_board_pose.front]]\nrvec = [0, 0, "x"]\nt = [0, 0, 1]\n'
                    'sdrot = 0.001\n')
    text = _error(load_experiment, path).problem
    assert _count(text) == 2, text
    assert "'calibration.survey_board_pose.front[1].rvec' must be a list of 3" in text
    assert "did you mean 'calibration.survey_board_pose.front[1].sd_rot'?" in text


def test_tunnel_file_lists_typo_and_bad_values_at_once(tmp_path):
    text = builtin_model("tunnels/csiro_vwt.toml").read_text()
    text = text.replace("side_base = 0.770", "side_bsae = 0.770\nside_base = -0.770", 1)
    text = text.replace("z_range = [0.05, 2.10]", "z_range = [0.05]", 1)
    assert "side_bsae" in text and "z_range = [0.05]\n" in text
    path = tmp_path / "tunnel.toml"
    path.write_text(text)
    msg = _error(load_tunnel, path).problem
    assert _count(msg) == 3, msg
    assert "unknown key 'section.side_bsae' (did you mean 'section.side_base'?)" in msg
    assert "'section.side_base' must be > 0, got -0.77" in msg
    assert "'leds[0].z_range' must be a list of 2 finite numbers, got [0.05]" in msg


def test_rig_file_lists_typo_and_bad_values_at_once(tmp_path):
    text = builtin_model("rigs/csiro_vwt_rig.toml").read_text()
    text = text.replace("fps = 30.0", "fps = 0\nfsp = 30.0", 1)
    text = text.replace("fx = 1402.0", "fx = \"1402\"", 1)
    path = tmp_path / "rig.toml"
    path.write_text(text)
    msg = _error(load_rig, path).problem
    assert _count(msg) == 3, msg
    assert "'fps' must be > 0, got 0" in msg
    assert "unknown key 'fsp' (did you mean 'fps'?)" in msg
    assert "'cameras.front.fx' must be a finite number, got '1402'" in msg


def test_sample_file_lists_typo_and_bad_values_at_once(tmp_path):
    text = builtin_model("samples/messmate_table1.toml").read_text()
    text = text.replace('units = { length = "cm", mass = "g" }',
                        'units = { length = "inch", mass = "g" }', 1)
    text = text.replace("wet_mass = 13.2", "wetmass = 13.2\nwet_mass = -1", 1)
    path = tmp_path / "samples.toml"
    path.write_text(text)
    msg = _error(load_samples, path).problem
    assert _count(msg) == 3, msg
    assert "'units.length' must be one of 'm', 'cm', 'mm', got 'inch'" in msg
    assert "unknown key 'samples[0].wetmass' (did you mean 'samples[0].wet_mass'?)" in msg
    assert "'samples[0].wet_mass' must be > 0, got -1" in msg


def test_the_built_in_files_have_no_problem():
    for loader in (load_tunnel, load_rig, load_samples):
        loader()   # raises on any problem
    assert problems({"board": {"columns": 10, "rows": 7.0, "square": 0.025}},
                    RIG_FILE["calibration"]) == []


@pytest.mark.parametrize("spec, good, bad", [
    (number(), [0, -1.5, 3], [True, "1", float("nan"), None]),
    (number(positive=True), [1e-9, 2], [0, -1]),
    (number(nonnegative=True), [0, 2.5], [-1e-9]),
    (number(integer=True, minimum=3), [3, 10, 7.0], [2, 7.5, False]),
    (vector(3), [[0, 1, 2], [0.5, -1, 1e3]], [[0, 1], [0, 1, "2"], (0, 1, 2), 1.0]),
    (vector(2, positive=True), [[1, 2]], [[0, 2]]),
    (number_or_vector(3), [0.001, [0, 0.1, 0.2]], [-1, [0.1, 0.2], ["a", 0, 0]]),
    (string(), ["x"], [1, None]),
    (string(("a", "b")), ["a"], ["c", 1]),
    (path_or_paths(), ["a.png", ["a.png", "b.png"]], [[], 3, ["a.png", 3]]),
])
def test_value_forms(spec, good, bad):
    for v in good:
        assert spec.check(v) is None, v
    for v in bad:
        assert isinstance(spec.check(v), str), v


def test_board_table_checks_each_key():
    found = problems({"columns": 2, "rows": 7, "square": 0, "marker": -1, "dictionary": 5,
                      "patern": "charuco"}, BOARD_TABLE, "calibration.board.")
    assert len(found) == 5, found
    assert any("did you mean 'calibration.board.pattern'?" in f for f in found)
