"""Boards per purpose and per camera, several survey photos, the rig check and the video-size
check, on the twin's rendered boards at half resolution.

Each input mistake a lab can make is caught, with a message naming the camera and the likely
cause: a wrong survey square size, swapped survey photos, another camera's board photos, a wrong
survey pose, and a video of another aspect ratio than its calibration photos.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from fbtrack.board_spec import BoardSpec
from fbtrack.calibrate import (
    RIG_TOLERANCE,
    CalibrationWarning,
    calibrate_experiment,
    calibrate_intrinsics,
    extrinsics_from_images,
    rescaled_camera,
)
from fbtrack.config import load_experiment
from fbtrack.detect import camera_at_size
from fbtrack.errors import InputError
from fbtrack.geometry.rotation import rotation_vector
from fbtrack.io.calibration import read_calibration
from fbtrack.models import load_rig, load_tunnel
from fbtrack.synth import boards as B

HAND = BoardSpec()                                   # 25 mm squares, by hand
SURVEY = {"front": BoardSpec(10, 7, 0.040), "left": BoardSpec(10, 7, 0.040),
          "top": BoardSpec(10, 7, 0.045)}            # the surveyed boards: other squares
SEEDS = {"front": 31, "left": 32, "top": 33}
N_PHOTOS = 8


# Each photo's board is detected once in this module (tests/conftest.py), however many
# calibrations read it.
pytestmark = pytest.mark.usefixtures("board_detection_once")


@pytest.fixture(scope="module")
def rig():
    return load_rig().scaled(0.5)


@pytest.fixture(scope="module")
def twin(tmp_path_factory, rig, board_detection_once):
    """Eight hand-held photos per camera (25 mm squares) and each camera's survey photo of its
    own board (40 mm front/left, 45 mm top) at the twin's jig pose; front also a second photo of
    the board moved 5 cm and turned (its own surveyed pose)."""
    root = tmp_path_factory.mktemp("rigcheck")
    tunnel = load_tunnel()
    out = {"root": root, "images": {}, "survey": {}, "pose": {}}
    for name, seed in SEEDS.items():
        cam = rig[name]
        B.write_board_images(root / name, cam, HAND, N_PHOTOS, seed)
        out["images"][name] = f"{(root / name).as_posix()}/*.png"
        R_tb, t_tb = B.surveyed_board_pose(name, tunnel, SURVEY[name])
        out["pose"][name] = [(R_tb, t_tb)]
        out["survey"][name] = [B.write_survey_image(root / "survey" / f"{name}.png", cam,
                                                    SURVEY[name], R_tb, t_tb, seed + 100)]
    R_tb, t_tb = out["pose"]["front"][0]
    from fbtrack.geometry.rotation import rodrigues

    R2 = rodrigues([0.0, 0.0, 0.15]) @ R_tb
    t2 = t_tb + np.array([0.05, 0.0, 0.03])
    out["pose2"] = (R2, t2)
    out["survey2"] = B.write_survey_image(root / "survey" / "front_2.png", rig["front"],
                                          SURVEY["front"], R2, t2, 207)
    return out


def _pose_lines(cam: str, R, t, shift=(0.0, 0.0, 0.0), array: bool = False) -> list[str]:
    tab = B.survey_pose_table(R, np.asarray(t) + np.asarray(shift), sd_rot=2e-4, sd_t=5e-4)
    head = f"[[calibration.survey_board_pose.{cam}]]" if array else \
        f"[calibration.survey_board_pose.{cam}]"
    return ["", head, f"rvec = {tab['rvec']}", f"t = {tab['t']}", f"sd_rot = {tab['sd_rot']}",
            f"sd_t = {tab['sd_t']}"]


def write_experiment(folder: Path, tw: dict, *, survey_square: dict | None = None,
                     images_from: dict | None = None, survey_from: dict | None = None,
                     pose_shift: dict | None = None, two_front_photos: bool = False,
                     front_pose2_shift=(0.0, 0.0, 0.0), rig_check: str | None = None,
                     videos: dict | None = None) -> Path:
    """An experiment file over the twin's photos, with the mistakes asked for: the survey
    square stated for a camera, another camera's board photos or survey photo, a shifted
    survey pose (m)."""
    survey_square = survey_square or {}
    images_from, survey_from = images_from or {}, survey_from or {}
    pose_shift = pose_shift or {}
    lines = ["[experiment]", 'name = "rig check"', ""]
    if videos:
        lines += ["[videos]"] + [f'{c} = "{p.as_posix()}"' for c, p in videos.items()] + [""]
    lines += ["[calibration]", "board = { columns = 10, rows = 7, square = 0.025 }", "",
              "[calibration.images]"]
    lines += [f'{c} = "{tw["images"][images_from.get(c, c)]}"' for c in SEEDS]
    lines += ["", "[calibration.survey]"]
    for c in SEEDS:
        paths = list(tw["survey"][survey_from.get(c, c)])
        if c == "front" and two_front_photos:
            paths.append(tw["survey2"])
        lines.append(f"{c} = {json.dumps([p.as_posix() for p in paths])}")
    for c in SEEDS:
        b = SURVEY[c]
        lines += ["", f"[calibration.survey_board.{c}]", f"columns = {b.columns}",
                  f"rows = {b.rows}", f"square = {survey_square.get(c, b.square)}"]
    for c in SEEDS:
        R, t = tw["pose"][c][0]
        if c == "front" and two_front_photos:
            lines += _pose_lines(c, R, t, pose_shift.get(c, (0, 0, 0)), array=True)
            lines += _pose_lines(c, *tw["pose2"], shift=front_pose2_shift, array=True)
        else:
            lines += _pose_lines(c, R, t, pose_shift.get(c, (0, 0, 0)))
    if rig_check:
        lines += ["", "[calibrate]", f'rig_check = "{rig_check}"']
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "experiment.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def _raw(out: Path) -> dict:
    return json.loads(out.read_text())["cameras"]


# ---------------------------------------------------------------------------------------------
# What works
# ---------------------------------------------------------------------------------------------
def test_boards_per_camera_and_two_survey_photos(twin, rig, tmp_path):
    """Each camera's own survey board (40/45 mm, not the 25 mm hand board), front from two
    photos at two surveyed poses fitted jointly: every camera within 5 mm of the truth, the rig
    check silent, the two photos' spread reported and small."""
    exp_path = write_experiment(tmp_path / "ok", twin, two_front_photos=True)
    exp = load_experiment(exp_path)
    assert exp.survey_board("top").square == 0.045 and exp.board.square == 0.025
    assert len(exp.survey_photos["front"]) == 2 and len(exp.survey_photos["left"]) == 1
    out = calibrate_experiment(exp_path, progress=False)
    cal, raw = read_calibration(out), _raw(out)
    for c in SEEDS:
        assert np.linalg.norm(cal.cameras[c].centre - rig[c].centre) < 0.005, c
        assert raw[c]["rig_check"]["level"] == "ok"
        assert raw[c]["rig_check"]["centre_offset_m"] < 0.005
        assert not any("nominal" in w for w in raw[c]["warnings"])
    spread = raw["front"]["survey"]["spread"]
    assert raw["front"]["survey"]["n_photos"] == 2
    assert spread["shared_pose"] is False and spread["n_beyond_limit"] == 0
    assert spread["max_centre_m"] < 0.005
    assert "45 mm" in raw["top"]["survey"]["board"]


def test_survey_photo_spread_beyond_the_covariance_is_warned(twin, rig):
    """The second photo's surveyed pose is 30 mm off: both photos are reported many sigma from
    their mean (the stated sd_t is 0.5 mm)."""
    intr = calibrate_intrinsics(sorted(Path(twin["root"] / "front").glob("*.png")), board=HAND)
    (R1, t1), (R2, t2) = twin["pose"]["front"][0], twin["pose2"]
    good = extrinsics_from_images([twin["survey"]["front"][0], twin["survey2"]], intr,
                                  SURVEY["front"], [(R1, t1, 2e-4, 5e-4), (R2, t2, 2e-4, 5e-4)],
                                  label="front")
    assert good.spread["n_beyond_limit"] == 0
    assert np.linalg.norm(good.centre - rig["front"].centre) < 0.005
    bad = extrinsics_from_images([twin["survey"]["front"][0], twin["survey2"]], intr,
                                 SURVEY["front"], [(R1, t1, 2e-4, 5e-4),
                                                   (R2, t2 + [0.03, 0, 0], 2e-4, 5e-4)],
                                 label="front")
    assert bad.spread["n_beyond_limit"] == 2
    # The two photos' own centres are the 30 mm apart the wrong pose puts between them.
    assert bad.spread["pairwise_max_centre_m"] == pytest.approx(0.030, abs=0.004)
    assert bad.spread["max_centre_m"] == pytest.approx(0.015, abs=0.002)
    assert bad.spread["joint_rms_px"] > 1.0 > good.spread["joint_rms_px"]
    assert any("camera 'front'" in w and "front_2.png" in w and "sigma" in w
               for w in bad.warnings)
    # The same photo twice at one shared pose: the spread is the corner noise only.
    same = extrinsics_from_images([twin["survey"]["front"][0]] * 2, intr, SURVEY["front"],
                                  [(R1, t1, 2e-4, 5e-4)])
    assert same.spread["shared_pose"] and same.spread["max_centre_m"] < 1e-6


# ---------------------------------------------------------------------------------------------
# Mistakes, each caught and named
# ---------------------------------------------------------------------------------------------
def test_wrong_survey_square_size_is_an_error_naming_the_ratio(twin, tmp_path):
    """Front's 40 mm survey board stated as 25 mm (the hand-held board's): the camera would sit
    0.6 x as far from its board; the error names the camera and the square that fits."""
    exp_path = write_experiment(tmp_path / "sq", twin, survey_square={"front": 0.025})
    with pytest.raises(InputError) as err:
        calibrate_experiment(exp_path, progress=False)
    msg = str(err.value)
    assert "camera 'front'" in msg and "wrong survey square size" in msg
    assert "camera 'left'" not in msg and "camera 'top'" not in msg
    ratio = float(re.search(r"\(ratio ([0-9.]+)\)", msg).group(1))
    assert ratio == pytest.approx(0.040 / 0.025, rel=0.01)
    square = float(re.search(r"a square of ([0-9.]+) mm", msg).group(1))
    assert square == pytest.approx(40.0, abs=0.4)
    assert not (tmp_path / "sq" / "results").exists()
    # Accepted knowingly: written, with the warning in the file.
    exp_path = write_experiment(tmp_path / "sq2", twin, survey_square={"front": 0.025},
                                rig_check="warn")
    with pytest.warns(CalibrationWarning, match="camera 'front'.*wrong survey square size"):
        out = calibrate_experiment(exp_path, progress=False)
    check = _raw(out)["front"]["rig_check"]
    assert check["level"] == "error" and check["cause"] == "square"
    assert check["square_ratio"] == pytest.approx(1.6, rel=0.01)
    assert check["centre_offset_m"] > RIG_TOLERANCE.centre_error_m


def test_swapped_survey_photos_are_named(twin, tmp_path):
    """Front's and left's survey photos swapped: each camera lands 0.25 m from its nominal pose
    (a warning, not yet an error), and each warning points at the other camera."""
    exp_path = write_experiment(tmp_path / "sw", twin,
                                survey_from={"front": "left", "left": "front"})
    with pytest.warns(CalibrationWarning) as record:
        out = calibrate_experiment(exp_path, progress=False)
    texts = [str(w.message) for w in record]
    assert any("camera 'front'" in t and "swapped survey photos" in t and "'left'" in t
               for t in texts)
    assert any("camera 'left'" in t and "swapped survey photos" in t and "'front'" in t
               for t in texts)
    raw = _raw(out)
    for cam, other in (("front", "left"), ("left", "front")):
        check = raw[cam]["rig_check"]
        assert check["cause"] == "swapped" and check["swapped_with"] == other
        assert check["level"] == "warn"
        assert check["centre_offset_m"] == pytest.approx(0.25, abs=0.02)
        assert check["centre_offset_m"] > RIG_TOLERANCE.centre_warn_m
        assert any("swapped" in w for w in raw[cam]["warnings"])
    assert raw["top"]["rig_check"]["level"] == "ok"


def test_another_cameras_board_photos_are_named(twin, rig, tmp_path):
    """The top camera's board photos replaced by the front camera's: fx comes out at front's
    (x0.47 of top's nominal); the error says so and names both cameras."""
    exp_path = write_experiment(tmp_path / "bp", twin, images_from={"top": "front"})
    with pytest.raises(InputError) as err:
        calibrate_experiment(exp_path, progress=False)
    msg = str(err.value)
    assert "camera 'top'" in msg and "another camera's board photos" in msg
    assert "matches camera 'front'" in msg
    fx_ratio = float(re.search(r"camera 'top'[^:]*\(x([0-9.]+)\)", msg).group(1))
    assert fx_ratio == pytest.approx(rig["front"].K[0, 0] / rig["top"].K[0, 0], abs=0.01)


def test_wrong_survey_pose_is_warned_with_the_pose_that_fits(twin, rig, tmp_path):
    """Front's surveyed t written 15 cm off in x: a warning (not an error) naming the camera, and
    the board pose that would put it at its nominal pose, 150 mm from the stated one."""
    exp_path = write_experiment(tmp_path / "po", twin, pose_shift={"front": (0.15, 0.0, 0.0)})
    with pytest.warns(CalibrationWarning, match="camera 'front'.*wrong survey pose"):
        out = calibrate_experiment(exp_path, progress=False)
    check = _raw(out)["front"]["rig_check"]
    assert check["level"] == "warn" and check["cause"] == "pose"
    assert check["centre_offset_m"] == pytest.approx(0.15, abs=0.01)
    assert check["implied_board_offset_m"] == pytest.approx(0.15, abs=0.01)
    tab = B.survey_pose_table(*twin["pose"]["front"][0])
    assert np.allclose(check["implied_board_t"], tab["t"], atol=0.01)
    assert np.linalg.norm(read_calibration(out).cameras["front"].centre
                          - rig["front"].centre) == pytest.approx(0.15, abs=0.01)


def _write_video(path: Path, size: tuple[int, int], n: int = 2) -> Path:
    import av

    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as container:
        stream = container.add_stream("mpeg4", rate=30)
        stream.width, stream.height = size
        stream.pix_fmt = "yuv420p"
        for _ in range(n):
            frame = av.VideoFrame.from_ndarray(np.full((size[1], size[0], 3), 60, np.uint8),
                                               format="rgb24")
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return path


def test_video_of_another_aspect_than_its_photos_is_an_error(twin, rig, tmp_path):
    """A top video cropped to 1344 x 700 (photos 1344 x 760): an error naming the camera and both
    sizes, before any calibration; a video at half the photos' size is a pure rescale."""
    videos = {"front": _write_video(tmp_path / "v" / "front.mp4", (672, 380)),
              "left": _write_video(tmp_path / "v" / "left.mp4", (1344, 760)),
              "top": _write_video(tmp_path / "v" / "top.mp4", (1344, 700))}
    exp_path = write_experiment(tmp_path / "vid", twin, videos=videos)
    with pytest.raises(InputError) as err:
        calibrate_experiment(exp_path, progress=False)
    msg = str(err.value)
    assert "camera 'top'" in msg and "1344x700" in msg and "1344x760" in msg
    assert err.value.path == videos["top"]
    # The detector's rescale refuses the crop as well, and keeps a pure rescale.
    with pytest.raises(InputError, match="camera 'top'.*1344x700 px.*1344x760 px"):
        camera_at_size(rig["top"], (1344, 700))
    half = camera_at_size(rig["front"], (672, 380))
    assert half.K[0, 0] == pytest.approx(rig["front"].K[0, 0] / 2)
    assert half.K[0, 2] == pytest.approx((rig["front"].K[0, 2] + 0.5) / 2 - 0.5)
    assert rescaled_camera(load_rig()["left"], (1344, 760)).image_size == (1344, 760)
    with pytest.raises(InputError, match="camera 'left'"):
        rescaled_camera(load_rig()["left"], (1920, 1080))


# ---------------------------------------------------------------------------------------------
# ChArUco
# ---------------------------------------------------------------------------------------------
def test_charuco_intrinsics_and_survey(rig, tmp_path):
    """A ChArUco board (4x4 markers, 50 mm squares) by hand at half resolution and at the
    surveyed jig pose at full resolution (at half, its 10 px markers are too small to decode
    there), through OpenCV's own detector: fx within 0.5 %, the camera centre within 5 mm and
    the pose within 0.2 deg."""
    board = BoardSpec(10, 7, 0.050, "charuco", 0.037, "DICT_4X4_50")
    cam = rig["left"]
    paths = B.write_board_images(tmp_path / "ch", cam, board, 8, seed=41)
    intr = calibrate_intrinsics(paths, board=board)
    assert abs(intr.K[0, 0] / cam.K[0, 0] - 1) < 0.005
    assert abs(intr.K[1, 1] / cam.K[1, 1] - 1) < 0.005
    assert intr.rms < 0.3 and "charuco" in intr.to_dict()["board"]
    full = load_rig()["front"]
    R_tb, t_tb = B.surveyed_board_pose("front", load_tunnel(), board)
    photo = B.write_survey_image(tmp_path / "front_survey.png", full, board, R_tb, t_tb, 9)
    ext = extrinsics_from_images([photo], full, board, [(R_tb, t_tb, 0.0, 0.0)])
    assert len(ext.ids) >= 40
    assert np.linalg.norm(ext.centre - full.centre) < 0.005
    err = np.degrees(np.linalg.norm(rotation_vector(ext.R_cam_tunnel @ full.R_cam_tunnel.T)))
    assert err < 0.2


def test_board_tables_and_survey_lists_are_checked(tmp_path):
    """The [calibration] board tables: per-camera survey boards inherit what they lack from
    [calibration.board]; ChArUco needs its marker and a real dictionary; a pose list must match
    the photo list; each error names the key."""
    def load(text: str):
        (tmp_path / "experiment.toml").write_text('[experiment]\nname = "x"\n' + text)
        return load_experiment(tmp_path / "experiment.toml")

    exp = load('[calibration.board]\ncolumns = 8\nrows = 6\nsquare = 0.03\n'
               '[calibration.survey_board.top]\nsquare = 0.045\n'
               '[calibration.survey_board.left]\npattern = "charuco"\nmarker = 0.03\n'
               'square = 0.04\ndictionary = "DICT_5X5_100"\n'
               '[calibration.survey]\nfront = ["a.png", "b.png"]\ntop = "c.png"\n')
    assert exp.survey_board("top") == BoardSpec(8, 6, 0.045)
    assert exp.survey_board("front") == exp.board == BoardSpec(8, 6, 0.03)
    assert exp.survey_board("left").is_charuco and exp.survey_board("left").marker == 0.03
    assert [p.name for p in exp.survey_photos["front"]] == ["a.png", "b.png"]
    assert exp.survey_images["front"].name == "a.png"
    assert exp.survey_photos["top"][0].name == "c.png"
    for text, match in [
        ('[calibration.survey_board.top]\npattern = "charuco"\nsquare = 0.04\n',
         r"survey_board.top.*needs 'marker'"),
        ('[calibration.board]\npattern = "charuco"\nmarker = 0.02\ndictionary = "DICT_9X9_1"\n',
         r"calibration.board.dictionary.*not an OpenCV aruco dictionary"),
        ('[calibration.board]\npattern = "charuco"\nmarker = 0.03\ndictionary = "DICT_4X4_50"\n',
         r"calibration.board.marker.*smaller than the square"),
        ('[calibration.survey_board.side]\nsquare = 0.04\n', r"survey_board.side: camera names"),
        ('[calibration.board]\npattern = "circles"\n', r"calibration.board.pattern"),
    ]:
        with pytest.raises(InputError, match=match):
            load(text)
