"""One camera calibrated on its own (another lab's route, no experiment file): `fbtrack
calibrate --images DIR --survey PHOTO --survey-pose POSE.toml --camera NAME` writes a calibration
file that `fbtrack fit --calibration A.json B.json` reads, merged; an intrinsics-only file is
refused with the command that adds the pose. On the twin's rendered boards (half resolution)."""

from __future__ import annotations

import numpy as np
import pytest

from fbtrack.board_spec import BoardSpec
from fbtrack.cli import main
from fbtrack.errors import InputError
from fbtrack.io.calibration import read_calibration, read_calibrations
from fbtrack.models import load_rig, load_tunnel
from fbtrack.synth import boards as B

HAND = BoardSpec()                          # 25 mm squares, 10 x 7: inner corners 9x6
SURVEY = BoardSpec(10, 7, 0.040)            # the surveyed board: 40 mm squares


@pytest.fixture(scope="module")
def one_camera(tmp_path_factory):
    root = tmp_path_factory.mktemp("onecam")
    cam = load_rig().scaled(0.5)["front"]
    B.write_board_images(root / "hand", cam, HAND, 8, 41)
    R_tb, t_tb = B.surveyed_board_pose("front", load_tunnel(), SURVEY)
    photo = B.write_survey_image(root / "survey.png", cam, SURVEY, R_tb, t_tb, 141)
    tab = B.survey_pose_table(R_tb, t_tb, sd_rot=2e-4, sd_t=5e-4)
    (root / "pose.toml").write_text(f"rvec = {tab['rvec']}\nt = {tab['t']}\n"
                                    f"sd_rot = {tab['sd_rot']}\nsd_t = {tab['sd_t']}\n")
    return root, cam, photo


def test_one_camera_gives_a_calibration_file_fit_reads(one_camera, tmp_path, capsys):
    root, cam, photo = one_camera
    out = tmp_path / "east.json"
    assert main(["calibrate", "--images", str(root / "hand"), "--board", "9x6", "--square",
                 "25mm", "--survey", str(photo), "--survey-pose", str(root / "pose.toml"),
                 "--survey-square", "40mm", "--camera", "east", "--out", str(out), "-q"]) == 0
    cal = read_calibration(out)
    got = cal.cameras["east"]
    assert np.linalg.norm(got.centre - cam.centre) < 0.02           # m
    assert abs(got.K[0, 0] / cam.K[0, 0] - 1) < 0.01
    sd_centre = np.sqrt(np.diag(cal.pose_cov["east"])[3:]).max()
    assert 0 < sd_centre < 0.05
    # Two one-camera files merge; a camera in both is an error naming it.
    other = tmp_path / "west.json"
    other.write_text(out.read_text().replace('"east"', '"west"'))
    both = read_calibrations([out, other])
    assert set(both.names) == {"east", "west"}
    with pytest.raises(InputError, match="'east' is in two calibration files"):
        read_calibrations([out, out])


def test_an_intrinsics_file_is_refused_with_the_command_that_adds_the_pose(one_camera,
                                                                            tmp_path):
    root, _, _ = one_camera
    out = tmp_path / "intr.json"
    assert main(["calibrate", "--images", str(root / "hand"), "--board", "9x6", "--square",
                 "25mm", "--out", str(out), "-q"]) == 0
    with pytest.raises(InputError, match="intrinsics file.*--survey PHOTO --survey-pose"):
        read_calibration(out)


def test_survey_without_its_pose_is_a_clear_error(one_camera, capsys):
    root, _, photo = one_camera
    assert main(["calibrate", "--images", str(root / "hand"), "--survey", str(photo),
                 "--out", "x.json", "-q"]) == 2
    assert "--survey-pose" in capsys.readouterr().err
