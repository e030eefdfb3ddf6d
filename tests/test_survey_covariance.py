"""The surveyed pose's covariance against truth: the top camera's board flat on the screen.

A flat board seen face-on 5.6 m away (40 mm squares, ~10.7 px at half resolution) pins the
camera's distance but hardly its tilt; the linearised PnP covariance with independent corner
noise (the covariance before issue 13) claims little exactly when the estimate is most tilted.
Ten seeded renders of the twin, each with the board slid and turned a little on the screen (a new
pixel phase, so a new detector bias), calibrated with the true intrinsics: the normalised errors
of the camera centre under the stated covariance must have a chi-square within its bounds, and
the linearised white-noise covariance must not (so this test can fail).
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.stats import chi2

from fbtrack.calibrate import CORNER_ERROR, board_object_points, extrinsics_from_corners, find_board
from fbtrack.config import BoardSpec
from fbtrack.geometry.rotation import rodrigues
from fbtrack.models import load_rig, load_tunnel
from fbtrack.synth import boards as B

N_DRAWS = 10
CAM = load_rig().scaled(0.5)["top"]
DIST = np.asarray(CAM.dist, float)


def linearised_white_centre_cov(r, board: BoardSpec, R_tb: np.ndarray) -> np.ndarray:
    """The pre-issue-13 corner part: sigma_res^2 (Jp^T Jp)^-1 at the estimate, to the centre."""
    obj = board_object_points(board)
    rv, tv = cv2.Rodrigues(r.R_cam_board)[0].reshape(3), r.t_cam_board
    _, jac = cv2.projectPoints(obj, rv, tv, CAM.K, DIST)
    Jp = jac[:, :6]
    sigma2 = float(np.sum(r.residuals ** 2)) / (2 * len(obj) - 6)
    cov = sigma2 * np.linalg.inv(Jp.T @ Jp)

    def centre_b(x: np.ndarray) -> np.ndarray:
        return -rodrigues(x[:3]).T @ x[3:]

    x0 = np.r_[rv, tv]
    J = np.stack([(centre_b(x0 + e) - centre_b(x0 - e)) / 2e-7 for e in 1e-7 * np.eye(6)], 1)
    return R_tb @ J @ cov @ J.T @ R_tb.T


def test_flat_top_board_centre_covariance_is_honest():
    board = BoardSpec(square=0.04)
    R0, t0 = B.surveyed_board_pose("top", load_tunnel(), board, placement="window")
    c0 = R0 @ B.board_centre(board) + t0
    obj = board_object_points(board)
    rng = np.random.default_rng(5)
    w, h = CAM.image_size
    m2_new, m2_old = [], []
    for _ in range(N_DRAWS):
        R_tb = R0 @ rodrigues(np.array([0, 0, rng.uniform(-0.1, 0.1)]))
        t_tb = c0 + R0 @ np.r_[rng.uniform(-0.02, 0.02, 2), 0] - R_tb @ B.board_centre(board)
        R, t = B.survey_camera_board_pose(CAM, R_tb, t_tb)
        img = B.render_board_image(CAM, board, R, t, rng, blur=0.5,
                                   background=B._background_image(rng, (w, h), level=0.18))
        c = find_board(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), board.inner_corners)
        assert c is not None and len(c) == len(obj)
        r = extrinsics_from_corners(c, CAM.K, CAM.dist, board, R_tb, t_tb,
                                    corner_error=CORNER_ERROR["chessboard"])
        err = r.centre - CAM.centre
        m2_new.append(float(err @ np.linalg.solve(r.centre_cov, err)))
        C_old = linearised_white_centre_cov(r, board, R_tb)
        m2_old.append(float(err @ np.linalg.solve(C_old, err)))
        # One flat board is nearly singular, and fbtrack says so.
        assert r.information["nearly_singular"]
        assert any("nearly leaves the pose undetermined" in x for x in r.warnings)
    lo, hi = chi2.ppf([0.001, 0.999], 3 * N_DRAWS)
    assert lo < sum(m2_new) < hi, (sum(m2_new), lo, hi, m2_new)
    # The covariance before issue 13 is too small on the same photos.
    assert sum(m2_old) > hi, (sum(m2_old), m2_old)
