"""The survey pose's exact tilt likelihood (:func:`fbtrack.calibrate.survey._pose_posterior`)
gives the numbers it gave before its grid was solved as one batch: the same seeds, the same
poses and covariances to 1e-10 (relative to each array's largest entry).

``tests/data/survey_posterior_reference.npz`` holds the outputs of the node-by-node loop
(commit 03a02be, before the batch) on the cases below: the extrinsic Monte Carlo's first draws
(left camera, white corner noise), a nearly face-on top board with the detector's correlated
corner covariance (the grid reaches past face-on), and a two-placement, non-planar target.
Regenerate it only for an intended change of the numbers (``python
tests/test_survey_posterior.py`` writes it). The corner covariance's saddle-polarity term
(2026-12-25, :func:`fbtrack.calibrate.survey.polarity_fraction`) came after the reference and
changes the posterior's input, not the posterior: these cases are computed without it.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np
import pytest

import fbtrack.calibrate.survey as S
from fbtrack.board_spec import BoardSpec
from fbtrack.calibrate import CORNER_ERROR, board_object_points, extrinsics_from_corners
from fbtrack.calibrate.survey import (
    _pose_posterior,
    _rotation_vectors,
    survey_corner_covariance,
)
from fbtrack.geometry.rotation import rodrigues
from fbtrack.models import load_rig, load_tunnel
from fbtrack.synth import boards as B

REFERENCE = Path(__file__).parent / "data" / "survey_posterior_reference.npz"


def _mc_draws(n: int) -> list[tuple[np.ndarray, ...]]:
    """The first ``n`` draws of tests/test_calibrate.py's extrinsic Monte Carlo (seed 21):
    (corners (N, 2) px, R_tb0, t_tb0) with the camera's K and dist."""
    board = BoardSpec()
    cam = load_rig().scaled(0.5)["left"]
    R_tb0, t_tb0 = B.surveyed_board_pose("left", load_tunnel(), board)
    obj = board_object_points(board)
    rng = np.random.default_rng(21)
    sigma, sd_rot, sd_t = 0.15, 4e-4, 1e-3
    out = []
    for _ in range(n):
        R_tb = rodrigues(sd_rot * rng.standard_normal(3)) @ R_tb0
        t_tb = t_tb0 + sd_t * rng.standard_normal(3)
        R_cb, t_cb = B.survey_camera_board_pose(cam, R_tb, t_tb)
        uv = cv2.projectPoints(obj, cv2.Rodrigues(R_cb)[0], t_cb, cam.K, cam.dist)[0]
        out.append((uv.reshape(-1, 2) + sigma * rng.standard_normal((len(obj), 2)), cam.K,
                    cam.dist))
    return out


@contextmanager
def _without_polarity() -> Iterator[None]:
    """The survey covariance without its saddle-polarity term (the reference predates it)."""
    real = S.polarity_fraction
    S.polarity_fraction = lambda res, *args: np.zeros((len(np.asarray(res).reshape(-1, 2)), 2))
    try:
        yield
    finally:
        S.polarity_fraction = real


def _cases() -> dict[str, np.ndarray]:
    """Every number the reference holds, by name (without the polarity term)."""
    with _without_polarity():
        return _cases_now()


def _cases_now() -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    board = BoardSpec()
    R_tb0, t_tb0 = B.surveyed_board_pose("left", load_tunnel(), board)
    for k, (uv, K, dist) in enumerate(_mc_draws(3)):
        r = extrinsics_from_corners(uv, K, dist, board, R_tb0, t_tb0, sd_rot=4e-4, sd_t=1e-3)
        out[f"mc{k}_R"], out[f"mc{k}_t"] = r.R_cam_tunnel, r.t_cam_tunnel
        out[f"mc{k}_pose_cov"] = r.pose_cov
        out[f"mc{k}_info"] = np.array([r.information[key] for key in (
            "tilt_sd_deg", "posterior_over_linearised", "grid_half_width_sd",
            "centre_posterior_over_linearised")])
    # A nearly face-on board seen from above, the detector's correlated corner covariance.
    cam = load_rig().scaled(0.5)["top"]
    flat = BoardSpec(square=0.04)
    R0, t0 = B.surveyed_board_pose("top", load_tunnel(), flat, placement="window")
    obj = board_object_points(flat)
    rng = np.random.default_rng(5)
    for k in range(2):
        R_cb, t_cb = B.survey_camera_board_pose(cam, R0, t0)
        uv = cv2.projectPoints(obj, cv2.Rodrigues(R_cb)[0], t_cb, cam.K, cam.dist)[0]
        uv = uv.reshape(-1, 2) + 0.1 * rng.standard_normal((len(obj), 2))
        r = extrinsics_from_corners(uv, cam.K, cam.dist, flat, R0, t0,
                                    corner_error=CORNER_ERROR["chessboard"])
        assert r.information["tilt_deg"] < 15.0  # the grid reaches past face-on
        out[f"flat{k}_R"], out[f"flat{k}_t"] = r.R_cam_tunnel, r.t_cam_tunnel
        out[f"flat{k}_pose_cov"] = r.pose_cov
        out[f"flat{k}_info"] = np.array([r.information[key] for key in (
            "tilt_sd_deg", "posterior_over_linearised", "grid_half_width_sd",
            "centre_posterior_over_linearised")])
    # Two placements of the board 10 cm and 8 deg apart: a non-planar target.
    cam = load_rig().scaled(0.5)["front"]
    R_a, t_a = B.surveyed_board_pose("front", load_tunnel(), board)
    R_b = rodrigues(np.array([0.0, 0.14, 0.0])) @ R_a
    t_b = t_a + np.array([0.1, 0.0, 0.05])
    obj = board_object_points(board)
    P = np.concatenate([obj @ R_a.T + t_a, obj @ R_b.T + t_b])
    R_ct, t_ct = cam.R_cam_tunnel, cam.t_cam_tunnel
    uv = cv2.projectPoints(P, cv2.Rodrigues(R_ct)[0], t_ct, cam.K, cam.dist)[0].reshape(-1, 2)
    uv = uv + 0.2 * np.random.default_rng(8).standard_normal(uv.shape)
    square = np.full(len(P), 20.0)
    ids = np.r_[np.arange(len(obj)), np.arange(len(obj))]
    photo = np.repeat([0, 1], len(obj))
    cov_uv = survey_corner_covariance(CORNER_ERROR["chessboard"], square, ids, photo, photo)
    cov, post = _pose_posterior(P, uv, R_ct, t_ct, cam.K, np.asarray(cam.dist, float), cov_uv,
                                lambda R_, t_: np.c_[_rotation_vectors(
                                    R_.reshape(-1, 3, 3) @ R_ct.T), t_.reshape(-1, 3) - t_ct])
    assert post["tilt_deg"] is None  # not planar
    out["two_cov"], out["two_mean"] = cov, post["mean"]
    out["two_laplace"] = post["laplace"]
    out["two_info"] = np.array([post["tilt_sd_deg"], post["ratio"], post["grid_sd"]])
    return out


@pytest.fixture(scope="module")
def cases():
    return _cases()


def test_reference_holds_every_case(cases):
    with np.load(REFERENCE) as ref:
        assert sorted(ref.files) == sorted(cases)


@pytest.mark.parametrize("prefix", ["mc0", "mc1", "mc2", "flat0", "flat1", "two"])
def test_same_posterior_as_the_loop(cases, prefix):
    """Every array of a case equals the loop's to 1e-10 of its largest entry (the covariances
    are ~1e-7 m^2, so this is far below any statistical meaning and above rounding)."""
    with np.load(REFERENCE) as ref:
        for key in (k for k in ref.files if k.startswith(prefix + "_")):
            want = ref[key]
            np.testing.assert_allclose(cases[key], want, rtol=1e-10,
                                       atol=1e-10 * float(np.max(np.abs(want))), err_msg=key)


if __name__ == "__main__":
    REFERENCE.parent.mkdir(exist_ok=True)
    np.savez(REFERENCE, **_cases())
    print("wrote", REFERENCE)
