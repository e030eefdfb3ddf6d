"""Calibration against the twin's truth and against OpenCV: intrinsics from rendered boards,
extrinsics from the surveyed board, their covariances checked by Monte Carlo, outlier rejection,
the experiment and folder commands, and the errors a user can meet."""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from fbtrack.board_spec import BoardSpec
from fbtrack.calibrate import (
    INTRINSIC_NAMES,
    calibrate_experiment,
    calibrate_extrinsics,
    calibrate_folder,
    calibrate_intrinsics,
    extrinsics_from_corners,
    extrinsics_from_image,
    intrinsics_covariance,
    object_points,
)
from fbtrack.errors import InputError
from fbtrack.geometry.rotation import rodrigues, rotation_vector
from fbtrack.io.calibration import read_calibration
from fbtrack.models import load_rig, load_tunnel
from fbtrack.synth import boards as B

BOARD = BoardSpec()
SEEDS = {"front": 11, "left": 12, "top": 13}  # a different seed per camera


def rotation_error_deg(R_est: np.ndarray, R_true: np.ndarray) -> float:
    return float(np.degrees(np.linalg.norm(rotation_vector(R_est @ R_true.T))))


# Each photo's board is detected once in this module (tests/conftest.py), however many
# calibrations read it.
pytestmark = pytest.mark.usefixtures("board_detection_once")


@pytest.fixture(scope="module")
def rig():
    return load_rig().scaled(0.5)


@pytest.fixture(scope="module")
def twin(tmp_path_factory, rig, board_detection_once):
    """Half-resolution board photos (15 per camera), survey photos and intrinsic results."""
    root = tmp_path_factory.mktemp("calib")
    tunnel = load_tunnel()
    out = {"root": root, "tunnel": tunnel, "paths": {}, "intr": {}, "survey": {}, "pose": {}}
    for name, seed in SEEDS.items():
        cam = rig[name]
        paths = B.write_board_images(root / name, cam, BOARD, 15, seed)
        out["paths"][name] = paths
        out["intr"][name] = calibrate_intrinsics(paths, BOARD.inner_corners, BOARD.square)
        R_tb, t_tb = B.surveyed_board_pose(name, tunnel, BOARD)
        out["pose"][name] = (R_tb, t_tb)
        out["survey"][name] = B.write_survey_image(root / "survey" / f"{name}.png", cam, BOARD,
                                                   R_tb, t_tb, seed + 100)
    return out


# ---------------------------------------------------------------------------------------------
# Intrinsics
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["front", "left", "top"])
def test_intrinsics_recover_the_rig(twin, rig, name):
    cam, r = rig[name], twin["intr"][name]
    K, Kt = r.K, cam.K
    assert r.image_size == cam.image_size
    assert abs(K[0, 0] / Kt[0, 0] - 1) < 0.003 and abs(K[1, 1] / Kt[1, 1] - 1) < 0.003
    assert abs(K[0, 2] - Kt[0, 2]) < 3.0 and abs(K[1, 2] - Kt[1, 2]) < 3.0
    assert abs(r.dist[0] - cam.dist[0]) < 0.02
    assert r.rms < 0.3
    assert len(r.used_views) == 15 and not r.rejected
    # The stated uncertainty is honest: focal lengths within 5 sigma of the truth.
    assert abs(K[0, 0] - Kt[0, 0]) < 5 * r.sd["fx"] and abs(K[1, 1] - Kt[1, 1]) < 5 * r.sd["fy"]
    # The twin's boards reach the corners and show many orientations: no coverage warning.
    assert not any("cover" in w or "orientations" in w for w in r.warnings)
    assert r.coverage > 0.45


def test_covariance_diagonal_equals_opencv(twin):
    r = twin["intr"]["front"]
    mine = np.sqrt(np.diag(r.cov))
    opencv = np.array([r.sd[n] for n in INTRINSIC_NAMES])
    assert np.allclose(mine, opencv, rtol=2e-3)
    assert np.all(np.linalg.eigvalsh(r.cov) > 0)


def test_intrinsic_covariance_by_monte_carlo(rig):
    """Corners with known Gaussian noise: the spread of 40 calibrations matches the predicted sd."""
    cam = rig["front"]
    poses = B.board_poses(cam, BOARD, 15, np.random.default_rng(2))
    obj = object_points(BOARD.inner_corners, BOARD.square)
    clean = [cv2.projectPoints(obj, cv2.Rodrigues(R)[0], t, cam.K, cam.dist)[0].reshape(-1, 2)
             for R, t in poses]
    rng = np.random.default_rng(9)
    sigma = 0.1
    params, predicted = [], []
    for _ in range(40):
        noisy = [c + sigma * rng.standard_normal(c.shape) for c in clean]
        _, K, dist, rvecs, tvecs = cv2.calibrateCamera(
            [obj.astype(np.float32)] * len(noisy),
            [n.astype(np.float32).reshape(-1, 1, 2) for n in noisy], cam.image_size, None, None)
        dist = dist.reshape(-1)[:5]
        cov, s = intrinsics_covariance(obj, [(n, rv.reshape(3), tv.reshape(3)) for n, rv, tv
                                             in zip(noisy, rvecs, tvecs, strict=True)], K, dist)
        assert 0.8 * sigma < s < 1.2 * sigma
        params.append(np.r_[K[0, 0], K[1, 1], K[0, 2], K[1, 2], dist])
        predicted.append(np.sqrt(np.diag(cov)))
    ratio = np.std(params, axis=0, ddof=1) / np.mean(predicted, axis=0)
    # 40 samples: the sd of an sd estimate is ~11 %; allow 3 of those.
    assert np.all((ratio > 0.66) & (ratio < 1.34)), ratio


def test_distortion_report(twin):
    r = twin["intr"]["top"]
    d = r.distortion
    for name in ("k1", "k2", "p1", "p2", "k3"):
        assert set(d[name]) >= {"value", "sd", "corner_effect_px", "corner_sd_px",
                                "poorly_determined"}
    # k1 is well determined; its effect at the image corner is many pixels.
    assert not d["k1"]["poorly_determined"] and d["k1"]["corner_effect_px"] > 5
    assert d["joint_sd_px"] > 0
    for name in ("k1", "k2", "p1", "p2", "k3"):
        if d[name]["poorly_determined"]:
            assert any(f"term {name}" in w for w in r.warnings)


def test_outlier_image_is_rejected_with_its_reason(twin, rig, tmp_path):
    """A photo taken after the zoom was touched (other focal length and distortion) is dropped;
    the calibration from the rest is unharmed."""
    cam = rig["front"]
    K = cam.K.copy()
    K[0, 0] *= 1.08
    K[1, 1] *= 1.08
    zoomed = cam.__class__("front", K, np.array([-0.3, 0.1, 0.0, 0.0, 0.0]), cam.R_cam_tunnel,
                           cam.t_cam_tunnel, cam.image_size)
    bad = B.write_board_images(tmp_path, zoomed, BOARD, 1, seed=77)[0]
    r = calibrate_intrinsics(twin["paths"]["front"] + [bad])
    assert [x["image"] for x in r.rejected] == [str(bad)]
    assert "RMS" in r.rejected[0]["reason"] and "median" in r.rejected[0]["reason"]
    assert any("rejected" in w for w in r.warnings)
    assert abs(r.K[0, 0] / cam.K[0, 0] - 1) < 0.003 and r.rms < 0.3
    per = {x["image"]: x for x in r.per_image}
    assert per[str(bad)]["used"] is False and per[str(bad)]["rms"] > 0.3


def test_few_orientations_and_poor_coverage_are_warned(twin):
    """Three photos of nearly the same, central board: the user is told why it is weak."""
    cam = load_rig().scaled(0.5)["left"]
    paths = []
    for k in range(4):
        R = rodrigues([0.02 * k, 0.0, 0.01 * k])
        t = np.array([0.0, 0.0, 0.9]) - R @ B.board_centre(BOARD)
        img = B.render_board_image(cam, BOARD, R, t, np.random.default_rng(k))
        p = twin["root"] / "weak" / f"w{k}.png"
        p.parent.mkdir(exist_ok=True)
        cv2.imwrite(str(p), img)
        paths.append(p)
    r = calibrate_intrinsics(paths)
    text = " ".join(r.warnings)
    assert "orientations" in text and "cover only" in text and "corner(s)" in text


# ---------------------------------------------------------------------------------------------
# Extrinsics
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["front", "left", "top"])
def test_extrinsics_recover_the_camera_pose(twin, rig, name):
    cam = rig[name]
    R_tb, t_tb = twin["pose"][name]
    r = extrinsics_from_image(twin["survey"][name], twin["intr"][name], BOARD, R_tb, t_tb)
    err = r.centre - cam.centre
    assert np.linalg.norm(err) < 0.005
    assert rotation_error_deg(r.R_cam_tunnel, cam.R_cam_tunnel) < 0.2
    assert r.rms < 0.3
    # The predicted uncertainty is of the size of the error (not 10x smaller or larger).
    sd = np.sqrt(np.diag(r.centre_cov))
    assert np.all(sd < 0.005) and np.linalg.norm(err) < 4 * np.linalg.norm(sd)
    # The public function returns the same pose.
    R, t, cov = calibrate_extrinsics(twin["survey"][name], twin["intr"][name], BOARD, R_tb, t_tb)
    assert np.allclose(R, r.R_cam_tunnel) and np.allclose(t, r.t_cam_tunnel)
    assert cov.shape == (6, 6) and np.all(np.linalg.eigvalsh(cov) > 0)


def test_extrinsics_at_full_resolution(tmp_path):
    """One full-resolution survey photo (true intrinsics): the centre to ~1 mm."""
    cam = load_rig()["front"]
    R_tb, t_tb = B.surveyed_board_pose("front", load_tunnel(), BOARD)
    path = B.write_survey_image(tmp_path / "front.png", cam, BOARD, R_tb, t_tb, seed=5)
    R, t, cov = calibrate_extrinsics(path, cam, BOARD, R_tb, t_tb)
    assert np.linalg.norm(-R.T @ t - cam.centre) < 0.003
    assert rotation_error_deg(R, cam.R_cam_tunnel) < 0.1


def test_extrinsic_covariance_by_monte_carlo(rig):
    """Corner noise and survey error drawn from their stated distributions: the scatter of the
    recovered pose, in the calibration file's convention (R = Exp(d_omega) R_true,
    t = t_true + d_t), matches the predicted pose_cov."""
    cam = rig["left"]
    tunnel = load_tunnel()
    R_tb0, t_tb0 = B.surveyed_board_pose("left", tunnel, BOARD)
    obj = object_points(BOARD.inner_corners, BOARD.square)
    rng = np.random.default_rng(21)
    sigma, sd_rot, sd_t = 0.15, 4e-4, 1e-3
    errs, covs = [], []
    for _ in range(300):
        # The board really is at a slightly different pose than surveyed.
        R_tb = rodrigues(sd_rot * rng.standard_normal(3)) @ R_tb0
        t_tb = t_tb0 + sd_t * rng.standard_normal(3)
        R_cb, t_cb = B.survey_camera_board_pose(cam, R_tb, t_tb)
        uv = cv2.projectPoints(obj, cv2.Rodrigues(R_cb)[0], t_cb, cam.K, cam.dist)[0]
        uv = uv.reshape(-1, 2) + sigma * rng.standard_normal((len(obj), 2))
        r = extrinsics_from_corners(uv, cam.K, cam.dist, BOARD, R_tb0, t_tb0, sd_rot=sd_rot,
                                    sd_t=sd_t)
        errs.append(np.r_[rotation_vector(r.R_cam_tunnel @ cam.R_cam_tunnel.T),
                          r.t_cam_tunnel - cam.t_cam_tunnel])
        covs.append(r.pose_cov)
    errs = np.array(errs)
    pred = np.mean(covs, axis=0)
    ratio = np.std(errs, axis=0, ddof=1) / np.sqrt(np.diag(pred))
    assert np.all((ratio > 0.85) & (ratio < 1.15)), ratio
    assert np.all(np.abs(errs.mean(axis=0)) < 4 * np.sqrt(np.diag(pred) / len(errs)))
    # Correlations too: whitened by the prediction, the errors have unit covariance.
    L = np.linalg.cholesky(np.linalg.inv(pred))
    white = errs @ L
    assert np.allclose(np.cov(white.T), np.eye(6), atol=0.2)


# ---------------------------------------------------------------------------------------------
# Commands and errors
# ---------------------------------------------------------------------------------------------
def _write_experiment(folder, twin, drop_pose: str | None = None) -> None:
    lines = ["[experiment]", 'name = "calibration test"', "", "[calibration]",
             "board = { columns = 10, rows = 7, square = 0.025 }", "", "[calibration.images]"]
    # Globs are relative to the experiment file's folder.
    lines += [f'{c} = "{Path(os.path.relpath(twin["root"] / c, folder)).as_posix()}/*.png"'
              for c in SEEDS]
    lines += ["", "[calibration.survey]"]
    lines += [f'{c} = "{twin["survey"][c].as_posix()}"' for c in SEEDS]
    for c in SEEDS:
        if c == drop_pose:
            continue
        tab = B.survey_pose_table(*twin["pose"][c], sd_rot=2e-4, sd_t=5e-4)
        lines += ["", f"[calibration.survey_board_pose.{c}]", f"rvec = {tab['rvec']}",
                  f"t = {tab['t']}", f"sd_rot = {tab['sd_rot']}", f"sd_t = {tab['sd_t']}"]
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "experiment.toml").write_text("\n".join(lines) + "\n")


def test_calibrate_experiment(twin, rig, tmp_path):
    _write_experiment(tmp_path / "exp", twin)
    out = calibrate_experiment(tmp_path / "exp" / "experiment.toml", progress=False)
    assert out == tmp_path / "exp" / "results" / "calibration.json"
    cal = read_calibration(out)
    for name in SEEDS:
        cam = cal.cameras[name]
        assert np.linalg.norm(cam.centre - rig[name].centre) < 0.005
        assert rotation_error_deg(cam.R_cam_tunnel, rig[name].R_cam_tunnel) < 0.2
        assert np.allclose(cam.K, twin["intr"][name].K)
        assert cal.intrinsics_sd[name]["fx"] == pytest.approx(twin["intr"][name].sd["fx"])
        # The survey's stated uncertainty is part of the pose covariance.
        assert np.all(np.linalg.eigvalsh(cal.pose_cov[name]) > 0)
        assert np.sqrt(cal.pose_cov[name][3, 3]) > 5e-4
        assert (out.parent / f"calibration_{name}.png").stat().st_size > 10_000
    raw = json.loads(out.read_text())["cameras"]["front"]
    assert raw["rms"] < 0.3 and len(raw["per_image"]) == 15 and "survey" in raw
    assert np.array(raw["intrinsics_cov"]).shape == (9, 9)
    assert not list(out.parent.glob("*.tmp*"))


def test_experiment_errors_name_the_file_and_key(twin, tmp_path):
    _write_experiment(tmp_path / "e1", twin, drop_pose="left")
    with pytest.raises(InputError, match="survey_board_pose.left is missing") as err:
        calibrate_experiment(tmp_path / "e1", progress=False)
    assert err.value.path.name == "experiment.toml"
    assert not (tmp_path / "e1" / "results").exists()  # nothing half-written
    _write_experiment(tmp_path / "e2", twin)
    text = (tmp_path / "e2" / "experiment.toml").read_text()
    missing = tmp_path / "nowhere" / "top.png"
    (tmp_path / "e2" / "experiment.toml").write_text(
        text.replace(twin["survey"]["top"].as_posix(), missing.as_posix()))
    with pytest.raises(InputError, match="survey image for camera 'top' not found") as err:
        calibrate_experiment(tmp_path / "e2", progress=False)
    assert err.value.path == missing


def test_calibrate_folder_writes_the_documented_json(twin, tmp_path):
    out = calibrate_folder(twin["root"] / "top", pattern=(9, 6), square=0.025,
                           out=tmp_path / "top.json")
    data = json.loads(out.read_text())
    assert np.array(data["K"]).shape == (3, 3) and len(data["dist"]) == 5
    assert data["image_size"] == list(twin["intr"]["top"].image_size)
    assert data["rms"] == pytest.approx(twin["intr"]["top"].rms)
    assert len(data["per_image"]) == 15 and data["rejected"] == []
    assert all(set(p) >= {"image", "rms", "used"} for p in data["per_image"])
    assert out.with_suffix(".png").is_file()
    assert not list(tmp_path.glob("*.tmp"))


def test_wrong_board_size_is_named_with_a_suggestion(twin):
    paths = twin["paths"]["front"]
    with pytest.raises(InputError) as err:
        calibrate_intrinsics(paths[:2], pattern=(10, 7))
    msg = str(err.value)
    assert "10x7 inner corners not found in any of the 2 images" in msg
    assert "--board 9x6" in msg
    assert err.value.path == paths[0].parent
    # With many photos the user is told after the first three, not after searching them all.
    with pytest.raises(InputError, match="not found in any of the first 3 images.*--board 9x6"):
        calibrate_intrinsics(paths, pattern=(10, 7))


def test_input_errors(twin, tmp_path):
    with pytest.raises(InputError, match="image folder not found"):
        calibrate_folder(tmp_path / "missing", out=tmp_path / "x.json")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no images"):
        calibrate_folder(tmp_path / "empty", out=tmp_path / "x.json")
    junk = tmp_path / "junk" / "a.png"
    junk.parent.mkdir()
    junk.write_bytes(b"not a png")
    with pytest.raises(InputError, match="cannot read image") as err:
        calibrate_folder(junk.parent, out=tmp_path / "x.json")
    assert err.value.path == junk
    # Boards in only 2 of 4 photos.
    few = tmp_path / "few"
    few.mkdir()
    for k, p in enumerate(twin["paths"]["left"][:2]):
        (few / f"b{k}.png").write_bytes(p.read_bytes())
    for k in range(2):
        cv2.imwrite(str(few / f"z{k}.png"), np.full((760, 1344, 3), 90, np.uint8))
    with pytest.raises(InputError, match="found in only 2 of 4 images"):
        calibrate_folder(few, out=tmp_path / "x.json")
    # Images of different sizes.
    mixed = [twin["paths"]["left"][0], twin["paths"]["left"][1]]
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), cv2.resize(cv2.imread(str(mixed[1])), (672, 380)))
    with pytest.raises(InputError, match="672x380 px but the calibration expects 1344x760"):
        calibrate_intrinsics([mixed[0], small])
    assert not (tmp_path / "x.json").exists()
