"""What part of the corner error reaches the surveyed pose? One board pose re-rendered several
times: the photo-to-photo part of the error against the per-pose part, their structure over the
board, and what each does to the camera centre against the corner model's prediction.

For ``--poses`` placements of the top camera's flat board (40 mm squares on the screen, slid and
turned as ``run.py`` does) the survey photo is rendered ``--renders`` times (a new seed each:
sensor noise, lighting, exposure, background) and detected; the error is the detected corners
minus the true projections. Per pose, its mean over the renders is the detector's bias (plus
the noise over the number of renders) and the renders' deviations from it the photo-to-photo
part. Reported:

* the correlation of each part between a corner and its row neighbour, its column neighbour and
  its diagonal neighbour (a chequer of signs, -r / -r / +r, is the saddle-polarity pattern of
  :func:`fbtrack.calibrate.survey.polarity_fraction`), and that fraction per part;
* the centre's error across the line of sight from the linear generalised least-squares step at
  the truth (weighted by the pixel-locked covariance) for each part, against independent errors
  of the same per-corner variance and against the corner model's noise part.

``nice python experiments/survey_pose_mc/rerender.py --scale 0.5 --poses 6 --renders 4``
(about 30 s at half resolution); writes ``output/rerender_<scale>.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np

from fbtrack.board_spec import BoardSpec
from fbtrack.calibrate import CORNER_ERROR, board_object_points
from fbtrack.calibrate.boards import detect_board, read_grey
from fbtrack.calibrate.survey import (
    local_square_px,
    pixel_lock_fraction,
    polarity_fraction,
    survey_corner_covariance,
)
from fbtrack.geometry.rotation import rodrigues
from fbtrack.models import load_rig, load_tunnel
from fbtrack.synth import boards as B


def neighbour_correlation(e: np.ndarray) -> list[list[float]]:
    """Per coordinate, the correlation of errors (R, 6, 9, 2) between a corner and its right,
    lower and lower-right neighbour (each render's board mean removed)."""
    a = e - e.mean(axis=(1, 2), keepdims=True)
    out = []
    for c in range(2):
        v = float(np.mean(a[..., c] ** 2))
        out.append([float(np.mean(a[:, :, 1:, c] * a[:, :, :-1, c]) / v),
                    float(np.mean(a[:, 1:, :, c] * a[:, :-1, :, c]) / v),
                    float(np.mean(a[:, 1:, 1:, c] * a[:, :-1, :-1, c]) / v)])
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scale", type=float, default=0.5)
    p.add_argument("--poses", type=int, default=6)
    p.add_argument("--renders", type=int, default=4)
    p.add_argument("--seed", type=int, default=77)
    p.add_argument("--out", default=str(Path(__file__).parent / "output"))
    args = p.parse_args()
    out = Path(args.out)
    cam = load_rig().scaled(args.scale)["top"]
    board = BoardSpec(square=0.04)
    nx, ny = board.inner_corners
    R0, t0 = B.surveyed_board_pose("top", load_tunnel(), board, placement="window")
    c0 = R0 @ B.board_centre(board) + t0
    obj = board_object_points(board)
    n = len(obj)
    zero = np.zeros(n, int)
    grid = np.c_[np.arange(n) % nx, np.arange(n) // nx]
    model = CORNER_ERROR["chessboard"]
    nf2 = model.noise_fraction ** 2
    rng = np.random.default_rng(args.seed)
    Rc = cam.R_cam_tunnel
    keys = ("bias", "noise", "noise_white", "noise_model")
    centre = {k: [] for k in keys}
    corr: dict[str, list] = {"bias": [], "noise": []}
    pol: dict[str, list] = {"bias": [], "noise": [], "photo": []}
    rms: dict[str, list] = {"total": [], "noise": [], "model": []}
    work = out / "work"
    work.mkdir(parents=True, exist_ok=True)
    for _ in range(args.poses):
        R_tb = R0 @ rodrigues(np.array([0, 0, rng.uniform(-0.1, 0.1)]))
        t_tb = c0 + R0 @ np.r_[rng.uniform(-0.02, 0.02, 2), 0] - R_tb @ B.board_centre(board)
        R, t = B.survey_camera_board_pose(cam, R_tb, t_tb)
        x0 = np.r_[cv2.Rodrigues(R)[0].reshape(3), t]
        proj, jac = cv2.projectPoints(obj, x0[:3], x0[3:], cam.K, cam.dist)
        truth, J = proj.reshape(-1, 2), jac[:, :6]
        es = []
        for _ in range(args.renders):
            path = work / f"rerender_{args.scale}.png"
            B.write_survey_image(path, cam, board, R_tb, t_tb, seed=int(rng.integers(1 << 31)))
            uv, ids = detect_board(read_grey(path), board)
            es.append(uv - truth)
        es = np.array(es)
        mean = es.mean(axis=0)
        dev = (es - mean) * np.sqrt(args.renders / (args.renders - 1))
        sq = local_square_px(truth, np.arange(n), board)
        sd = model.sd(sq)
        phase = np.mod(truth, 1.0)
        lam = pixel_lock_fraction(mean, sd, phase, zero)
        C_l = survey_corner_covariance(model, sq, np.arange(n), zero, zero, phase=phase, lock=lam)
        W = np.linalg.inv(C_l)

        def centre_of(x: np.ndarray, R_tb: np.ndarray = R_tb, t_tb: np.ndarray = t_tb
                      ) -> np.ndarray:
            return R_tb @ (-rodrigues(x[:3]).T @ x[3:]) + t_tb

        Jx = np.stack([(centre_of(x0 + h) - centre_of(x0 - h)) / 2e-7 for h in 1e-7 * np.eye(6)],
                      axis=1)
        G = Rc @ Jx @ np.linalg.solve(J.T @ W @ J, J.T @ W)  # centre error (camera axes) per px
        centre["bias"].append(G @ mean.reshape(-1))
        centre["noise"] += [G @ d.reshape(-1) for d in dev]
        # The same per-corner variance, independent: what the white model makes of it.
        centre["noise_white"].append(np.mean(dev ** 2) * np.sum(G ** 2, axis=1))
        centre["noise_model"].append(nf2 * np.sum(G ** 2 * np.repeat(sd ** 2, 2), axis=1))
        corr["bias"].append(neighbour_correlation(mean.reshape(1, ny, nx, 2)))
        corr["noise"].append(neighbour_correlation(dev.reshape(-1, ny, nx, 2)))
        pol["bias"].append(polarity_fraction(mean, sd, grid, phase, zero)[0])
        pol["noise"] += [polarity_fraction(d, sd, grid, phase, zero)[0] for d in dev]
        pol["photo"] += [polarity_fraction(e, sd, grid, phase, zero)[0] for e in es]
        rms["total"].append(float(np.sqrt(np.mean(es ** 2))))
        rms["noise"].append(float(np.sqrt(np.mean(dev ** 2))))
        rms["model"].append(float(np.sqrt(np.mean(sd ** 2))))
    res = {
        "scale": args.scale, "poses": args.poses, "renders": args.renders, "seed": args.seed,
        "corner_rms_px": {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in rms.items()},
        "neighbour_correlation_right_below_diagonal": {
            k: np.round(np.mean(v, axis=0), 3).tolist() for k, v in corr.items()},
        "polarity_fraction": {k: np.round(np.mean(v, axis=0), 3).tolist() for k, v in pol.items()},
        "centre_error_rms_mm": {
            "bias": (1e3 * np.sqrt(np.mean(np.square(centre["bias"]), axis=0))).tolist(),
            "noise": (1e3 * np.sqrt(np.mean(np.square(centre["noise"]), axis=0))).tolist(),
            "noise_if_independent": (1e3 * np.sqrt(np.mean(centre["noise_white"], axis=0))
                                     ).tolist(),
            "noise_model": (1e3 * np.sqrt(np.mean(centre["noise_model"], axis=0))).tolist()}}
    (out / f"rerender_{args.scale}.json").write_text(json.dumps(res, indent=1))
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
