"""The surveyed pose's covariance against truth: the top camera's board flat on the screen.

A flat board seen face-on 5.6 m away (40 mm squares, ~10.7 px at half resolution) pins the
camera's distance but hardly its tilt; the linearised PnP covariance with independent corner
noise (the covariance before issue 13) claims little exactly when the estimate is most tilted.
Ten seeded renders of the twin, each with the board slid and turned a little on the screen (a new
pixel phase, so a new detector bias), calibrated with the true intrinsics: the normalised errors
of the camera centre under the stated covariance must have a chi-square within its bounds, and
the pre-issue-13 least-squares pose with its linearised white-noise covariance must not (so this
test can fail). On these seeds (2026-12-24): sum of the squared Mahalanobis distances 34.6 now,
94.2 before, against chi-square(30) bounds 11.6-59.7 at 0.1 % / 99.9 %; ~9 s.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.stats import chi2

from fbtrack.board_spec import BoardSpec
from fbtrack.calibrate import CORNER_ERROR, board_object_points, extrinsics_from_corners, find_board
from fbtrack.geometry.rotation import rodrigues
from fbtrack.models import load_rig, load_tunnel
from fbtrack.synth import boards as B

N_DRAWS = 10
CAM = load_rig().scaled(0.5)["top"]
DIST = np.asarray(CAM.dist, float)


def linearised_white_pose(corners: np.ndarray, board: BoardSpec, R_tb: np.ndarray,
                           t_tb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The survey pose as before issue 13: least-squares PnP (IPPE, both solutions refined,
    the better kept), its corner covariance ``sigma_res^2 (Jp^T Jp)^-1`` linearised at the
    estimate. Returns the camera centre (3,) m and its covariance (3, 3) m^2."""
    obj = board_object_points(board)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
    _, rvs, tvs, _ = cv2.solvePnPGeneric(obj, corners, CAM.K, DIST, flags=cv2.SOLVEPNP_IPPE)
    best = None
    for rv, tv in zip(rvs, tvs, strict=True):
        rv, tv = cv2.solvePnPRefineLM(obj, corners, CAM.K, DIST, rv.copy(), tv.copy(), crit)
        res = corners - cv2.projectPoints(obj, rv, tv, CAM.K, DIST)[0].reshape(-1, 2)
        if best is None or np.sum(res ** 2) < best[0]:
            best = (float(np.sum(res ** 2)), rv.reshape(3), tv.reshape(3))
    ssr, rv, tv = best
    _, jac = cv2.projectPoints(obj, rv, tv, CAM.K, DIST)
    Jp = jac[:, :6]
    cov = ssr / (2 * len(obj) - 6) * np.linalg.inv(Jp.T @ Jp)

    def centre(x: np.ndarray) -> np.ndarray:
        """Camera centre in the tunnel frame for the board pose x = (rvec, t)."""
        return R_tb @ (-rodrigues(x[:3]).T @ x[3:]) + t_tb

    x0 = np.r_[rv, tv]
    J = np.stack([(centre(x0 + e) - centre(x0 - e)) / 2e-7 for e in 1e-7 * np.eye(6)], 1)
    return centre(x0), J @ cov @ J.T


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
        c_old, C_old = linearised_white_pose(c, board, R_tb, t_tb)
        err_old = c_old - CAM.centre
        m2_old.append(float(err_old @ np.linalg.solve(C_old, err_old)))
        # One flat board is nearly singular, and fbtrack says so.
        assert r.information["nearly_singular"]
        assert any("nearly leaves the pose undetermined" in x for x in r.warnings)
    lo, hi = chi2.ppf([0.001, 0.999], 3 * N_DRAWS)
    assert lo < sum(m2_new) < hi, (sum(m2_new), lo, hi, m2_new)
    # The covariance before issue 13 is too small on the same photos.
    assert sum(m2_old) > hi, (sum(m2_old), m2_old)
