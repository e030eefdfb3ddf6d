"""Is the stated corners' covariance the spread of the estimate when the corners follow the model?

Known truth, no rendering: the top camera's flat board (40 mm squares on the screen, face-on,
5.6 m away) at its surveyed pose; its corners are the true projections plus errors drawn from
the corner model's covariance (:func:`fbtrack.calibrate.survey.survey_corner_covariance`, with a
pixel-locked fraction ``--lock`` of the variance, 0 for the independent-corner model). Each draw
is fitted as ``extrinsics_from_corners`` fits it (least-squares PnP, then the exact likelihood
over the tilt, :func:`fbtrack.calibrate.survey._pose_posterior`, whose mean is the estimate)
under that same, known covariance. Reported per camera axis (x, y across the line of sight, z
along it): the RMS error of the estimate about the truth, its mean, and the RMS stated sd (the
likelihood's covariance about its mean).

``nice python experiments/survey_pose_mc/estimator.py --scale 0.5 --draws 40 --lock 0.84``
(about 15 s).
"""

from __future__ import annotations

import argparse
import json

import cv2
import numpy as np

from fbtrack.board_spec import BoardSpec
from fbtrack.calibrate import CORNER_ERROR, board_object_points
from fbtrack.calibrate.survey import (
    _pose_posterior,
    _rotation_vectors,
    _skew,
    local_square_px,
    survey_corner_covariance,
)
from fbtrack.geometry.rotation import rodrigues
from fbtrack.models import load_rig, load_tunnel
from fbtrack.synth import boards as B


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scale", type=float, default=0.5)
    p.add_argument("--draws", type=int, default=40)
    p.add_argument("--lock", type=float, default=0.84)
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args()
    cam = load_rig().scaled(args.scale)["top"]
    board = BoardSpec(square=0.04)
    R_tb, t_tb = B.surveyed_board_pose("top", load_tunnel(), board, placement="window")
    obj = board_object_points(board)
    n = len(obj)
    R, t = B.survey_camera_board_pose(cam, R_tb, t_tb)
    K, dist = cam.K, np.asarray(cam.dist, float)
    truth = cv2.projectPoints(obj, cv2.Rodrigues(R)[0], t, K, dist)[0].reshape(-1, 2)
    zero = np.zeros(n, int)
    sq = local_square_px(truth, np.arange(n), board)
    C = survey_corner_covariance(CORNER_ERROR["chessboard"], sq, np.arange(n), zero, zero,
                                 phase=np.mod(truth, 1.0), lock=np.full((n, 2), args.lock))
    L = np.linalg.cholesky(C)
    rng = np.random.default_rng(args.seed)
    c_true = -R.T @ t
    err, stated = [], []
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
    for _ in range(args.draws):
        uv = truth + (L @ rng.standard_normal(2 * n)).reshape(-1, 2)
        _, rvs, tvs, _ = cv2.solvePnPGeneric(obj, uv, K, dist, flags=cv2.SOLVEPNP_IPPE)
        best = None
        for rv, tv in zip(rvs, tvs, strict=True):
            rv, tv = cv2.solvePnPRefineLM(obj, uv, K, dist, rv.copy(), tv.copy(), crit)
            r = uv - cv2.projectPoints(obj, rv, tv, K, dist)[0].reshape(-1, 2)
            if best is None or np.sum(r ** 2) < best[0]:
                best = (float(np.sum(r ** 2)), rv.reshape(3), tv.reshape(3))
        R0, t0 = rodrigues(best[1]), best[2]
        _, post = _pose_posterior(obj, uv, R0, t0, K, dist, C, lambda R_, t_, R0=R0, t0=t0: np.c_[
            _rotation_vectors(R_.reshape(-1, 3, 3) @ R0.T), t_.reshape(-1, 3) - t0])
        Rm, tm = rodrigues(post["mean"][:3]) @ R0, t0 + post["mean"][3:]
        Jc = np.hstack([-Rm.T @ _skew(tm), -Rm.T])  # board frame: the centre is -R^T t
        err.append(R @ (-Rm.T @ tm - c_true))
        stated.append(np.diag(R @ Jc @ post["cov_about_mean"] @ Jc.T @ R.T))
    err = np.array(err)
    res = {"scale": args.scale, "lock": args.lock, "draws": args.draws, "seed": args.seed,
           "error_rms_mm": (1e3 * np.sqrt(np.mean(err ** 2, axis=0))).round(2).tolist(),
           "error_mean_mm": (1e3 * err.mean(axis=0)).round(2).tolist(),
           "stated_sd_rms_mm": (1e3 * np.sqrt(np.mean(stated, axis=0))).round(2).tolist()}
    print(json.dumps(res))


if __name__ == "__main__":
    main()
