"""Why is a survey placement's stated ellipsoid too large (or small)? The stated covariance of
the camera centre split into its parts against the Monte Carlo scatter, per camera axis.

Per draw (the same draws as ``run.py``: board jittered, true pose off by the survey sd, rendered
by the twin, intrinsics drawn from their stated covariance), the survey photo's corners are
detected once and fitted three ways:

* ``corners``: true intrinsics, the board's true pose, no survey or intrinsics sd: the error of
  the centre is the corners' alone, against the stated ``corners`` part;
* ``full``: as ``run.py`` (drawn intrinsics, the surveyed pose, every part);
* ``lin``: the linear generalised least-squares step at the true pose with the true corner
  errors (detected minus the true projections), under the corner model's covariance at its
  stated scale: what the corners' error does to the pose without any nonlinearity, against
  the linear covariance at the truth.

Errors and covariances are rotated into the true camera's frame (x, y across the line of sight,
z along it). Also the corners' error itself: its RMS against the model's sd, the scale the
residuals asked for, and the part of the corner error that lies in the span of the PnP
Jacobian (what moves the pose) against the model's prediction for that part.

``nice python experiments/survey_pose_mc/decompose.py --case top:flat --scale 0.5 --draws 30
--seed 2000``; writes ``output/decompose_<case>_<scale>_<seed><tag>.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from run import CASES, JITTER_ROT, JITTER_T, SD_ROT, SD_T, stated_intrinsics  # noqa: E402

from fbtrack.board_spec import BoardSpec  # noqa: E402
from fbtrack.calibrate import CORNER_ERROR, board_object_points, extrinsics_from_corners  # noqa: E402
from fbtrack.calibrate.boards import detect_board, read_grey  # noqa: E402
from fbtrack.calibrate.survey import (  # noqa: E402
    local_square_px,
    pixel_lock_fraction,
    survey_corner_covariance,
)
from fbtrack.geometry.rotation import rodrigues  # noqa: E402
from fbtrack.models import load_rig, load_tunnel  # noqa: E402
from fbtrack.synth import boards as B  # noqa: E402


def without_polarity() -> None:
    """``--variant nopolarity``: the survey covariance without its saddle-polarity term (the
    model before 2026-12-25)."""
    from fbtrack.calibrate import survey as S
    S.polarity_fraction = lambda res, *a: np.zeros((len(np.asarray(res).reshape(-1, 2)), 2))


def variant_corner_cov(mode: str):
    """A stand-in for :func:`fbtrack.calibrate.survey._corner_cov` for a what-if (``--variant``):
    ``lock`` puts the pixel-locked term into the covariance (the scale as shipped, from every
    residual); ``lock_noscale`` also skips the residuals' scale-up (a diagnostic)."""
    from fbtrack.calibrate import survey as S
    shipped = S._corner_cov

    def corner_cov(corners, ids, board, model, res, Jp, N_inv, photo, group, sigma_floor):
        cov0, info = shipped(corners, ids, board, model, res, Jp, N_inv, photo, group,
                             sigma_floor)
        if model is None:
            return cov0, info
        n = len(res)
        square = np.empty(n)
        for p in np.unique(photo):
            sel = photo == p
            square[sel] = local_square_px(corners[sel], ids[sel], board)
        phase = np.mod(np.asarray(corners, float), 1.0)
        lock = pixel_lock_fraction(res, model.sd(square), phase, group)
        cov = survey_corner_covariance(model, square, ids, photo, group, phase=phase, lock=lock)
        ssr = float(np.sum(res * res))
        expected = float(np.trace(cov) - np.trace(N_inv @ (Jp.T @ cov @ Jp)))
        sd_rms = float(np.sqrt(np.trace(cov) / (2 * n)))
        scale = max(1.0, float(sigma_floor) / sd_rms)
        if mode == "lock":
            scale = max(scale, float(np.sqrt(ssr / max(expected, 1e-300))))
        info = dict(info, scale=scale, sigma_px=scale * sd_rms)
        return scale ** 2 * cov, info

    S._corner_cov = corner_cov


def centre_of(x: np.ndarray, R_tb: np.ndarray, t_tb: np.ndarray) -> np.ndarray:
    """Camera centre in the tunnel (3,) m for the board's camera-frame pose x = (rvec, t)."""
    return R_tb @ (-rodrigues(x[:3]).T @ x[3:]) + t_tb


def one_draw(cam, intr, board, R_nom, t_nom, rng, path: Path) -> dict:
    c0 = R_nom @ B.board_centre(board) + t_nom
    R_s = R_nom @ rodrigues(np.array([0.0, 0.0, rng.uniform(-JITTER_ROT, JITTER_ROT)]))
    t_s = c0 + R_nom @ np.r_[rng.uniform(-JITTER_T, JITTER_T, 2), 0.0] - R_s @ B.board_centre(
        board)
    R_true = rodrigues(SD_ROT * rng.standard_normal(3)) @ R_s
    t_true = t_s + SD_T * rng.standard_normal(3)
    B.write_survey_image(path, cam, board, R_true, t_true, seed=int(rng.integers(1 << 31)))
    d = rng.multivariate_normal(np.zeros(9), intr.cov)
    K = intr.K.copy()
    K[0, 0], K[1, 1], K[0, 2], K[1, 2] = cam.K[0, 0] + d[0], cam.K[1, 1] + d[1], \
        cam.K[0, 2] + d[2], cam.K[1, 2] + d[3]
    dist_true = np.asarray(cam.dist, float).reshape(-1)
    found = detect_board(read_grey(path), board)
    if found is None:
        return {}
    uv, ids = found
    Rc = cam.R_cam_tunnel  # tunnel -> camera axes

    def cam_frame(e: np.ndarray) -> list:
        return (Rc @ e).tolist()

    def cam_cov(C: np.ndarray) -> list:
        return (Rc @ C @ Rc.T).tolist()

    model = CORNER_ERROR[board.pattern]
    r_c = extrinsics_from_corners(uv, cam.K, dist_true, board, R_true, t_true, ids=ids,
                                  corner_error=model)
    r_f = extrinsics_from_corners(uv, K, dist_true + d[4:9], board, R_s, t_s, ids=ids,
                                  corner_error=model, intrinsics_cov=intr.cov,
                                  sigma_floor=intr.sigma_px, sd_rot=SD_ROT, sd_t=SD_T)
    out = {"corners": {"err": cam_frame(r_c.centre - cam.centre), "cov": cam_cov(r_c.centre_cov),
                       "scale": r_c.information["corner_error"]["scale"],
                       "tilt_deg": r_c.information["tilt_deg"]},
           "full": {"err": cam_frame(r_f.centre - cam.centre), "cov": cam_cov(r_f.centre_cov),
                    "scale": r_f.information["corner_error"]["scale"]}}
    Jc = np.hstack([-r_f.R_cam_tunnel.T @ _skew(r_f.t_cam_tunnel), -r_f.R_cam_tunnel.T])
    out["full"]["parts"] = {k: cam_cov(Jc @ v @ Jc.T) for k, v in r_f.pose_cov_parts.items()}
    # The linear GLS step at the truth with the true corner errors.
    obj = board_object_points(board, ids)
    R_cb = cam.R_cam_tunnel @ R_true
    t_cb = cam.R_cam_tunnel @ t_true + cam.t_cam_tunnel
    x0 = np.r_[cv2.Rodrigues(R_cb)[0].reshape(3), t_cb]
    proj, jac = cv2.projectPoints(obj, x0[:3], x0[3:], cam.K, dist_true)
    e = (uv - proj.reshape(-1, 2))
    J = jac[:, :6]
    n = len(obj)
    sq = local_square_px(uv, ids, board)
    cov = survey_corner_covariance(model, sq, ids, np.zeros(n, int), np.zeros(n, int))
    W = np.linalg.inv(cov)
    N = J.T @ W @ J
    dx = np.linalg.solve(N, J.T @ W @ e.reshape(-1))
    Jx = np.stack([(centre_of(x0 + h, R_true, t_true) - centre_of(x0 - h, R_true, t_true)) / 2e-7
                   for h in 1e-7 * np.eye(6)], 1)
    C_lin = Jx @ np.linalg.inv(N) @ Jx.T
    # Unweighted hat: the part of the corner error that moves the pose, and its model prediction.
    H = J @ np.linalg.solve(J.T @ J, J.T)
    e_fl = e.reshape(-1)
    out["lin"] = {"err": cam_frame(Jx @ dx), "cov": cam_cov(C_lin),
                  "cov_scaled": cam_cov(r_c.information["corner_error"]["scale"] ** 2 * C_lin)}
    # The same estimator's error covariance were the corners' error pixel-locked (the locked
    # fraction from the fit's residuals, or from the true errors): the sandwich
    # G C_lock G^T, G = Jx (J^T W J)^-1 J^T W.
    phase = np.mod(uv, 1.0)
    G = Jx @ np.linalg.solve(N, J.T @ W)
    for key, src in (("lock", r_c.residuals), ("lock_oracle", e)):
        lam = pixel_lock_fraction(src, model.sd(sq), phase, np.zeros(n, int))
        C_l = survey_corner_covariance(model, sq, ids, np.zeros(n, int), np.zeros(n, int),
                                       phase=phase, lock=lam)
        out["lin"][key] = {"cov": cam_cov(G @ C_l @ G.T), "lam": lam.mean(axis=0).tolist()}
        if key == "lock":
            # The efficient (lock-weighted) linear step at the truth, and its covariance split:
            # the estimator's error from the locked term alone and from the rest alone.
            W_l = np.linalg.inv(C_l)
            G_l = Jx @ np.linalg.solve(J.T @ W_l @ J, J.T @ W_l)
            L_only = C_l - cov_rest_of(model, sq, ids, n, lam)
            out["lin_gls_lock"] = {"err": cam_frame(G_l @ e.reshape(-1)),
                                   "cov": cam_cov(G_l @ C_l @ G_l.T),
                                   "cov_locked": cam_cov(G_l @ L_only @ G_l.T),
                                   "cov_rest": cam_cov(G_l @ (C_l - L_only) @ G_l.T)}
    out["corner_error"] = {
        "rms_px": float(np.sqrt(np.mean(e ** 2))), "model_sd_px": float(np.sqrt(np.mean(
            model.sd(sq) ** 2))), "mean_px": e.mean(axis=0).tolist(),
        "in_span_ms": float(e_fl @ H @ e_fl), "in_span_model": float(np.trace(H @ cov)),
        "residual_ms": float(e_fl @ e_fl - e_fl @ H @ e_fl),
        "residual_model": float(np.trace(cov) - np.trace(H @ cov)),
        "square_px": float(np.median(sq))}
    return out


def cov_rest_of(model, sq, ids, n, lam) -> np.ndarray:
    """The corner covariance (2n, 2n) with the locked fraction ``lam`` (n, 2) taken out of the
    per-corner bias but not put back as the locked term (what remains beside it)."""
    full = survey_corner_covariance(model, sq, ids, np.zeros(n, int), np.zeros(n, int),
                                    phase=np.zeros((n, 2)), lock=lam)
    # With all phases equal the locked term is lam sd_i sd_j for every pair: take it out.
    sd = model.sd(sq)
    own = (1.0 - model.noise_fraction ** 2) * (1.0 - model.common(float(np.median(sq))))
    for c in range(2):
        lc = np.clip(lam[:, c], 0.0, own)
        full[c::2, c::2] -= np.sqrt(lc[:, None] * lc[None, :]) * sd[:, None] * sd[None, :]
    return full


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def summarise(rows: list[dict]) -> dict:
    """Per fit: the empirical sd of the centre error per camera axis against the RMS stated sd,
    the coverage of the 90 % ellipsoid; per part of the full fit its RMS sd per axis."""
    out = {}
    for fit in ("corners", "full", "lin"):
        e = np.array([r[fit]["err"] for r in rows])
        C = np.array([r[fit]["cov"] for r in rows])
        m2 = np.array([x @ np.linalg.solve(c, x) for x, c in zip(e, C, strict=True)])
        out[fit] = {"emp_sd_mm": (1e3 * np.sqrt(np.mean(e ** 2, axis=0))).tolist(),
                    "stated_sd_mm": (1e3 * np.sqrt(np.mean(C[:, [0, 1, 2], [0, 1, 2]], axis=0))
                                     ).tolist(),
                    "coverage90": float(np.mean(m2 < 6.2514)), "median_m2": float(np.median(m2)),
                    "mean_m2": float(np.mean(m2))}
    out["full_parts_sd_mm"] = {k: (1e3 * np.sqrt(np.mean(
        [np.diag(r["full"]["parts"][k]) for r in rows], axis=0))).tolist()
        for k in rows[0]["full"]["parts"]}
    d = np.array([np.subtract(r["full"]["err"], r["corners"]["err"]) for r in rows])
    out["full_minus_corners_emp_sd_mm"] = (1e3 * np.sqrt(np.mean(d ** 2, axis=0))).tolist()
    ce = [r["corner_error"] for r in rows]
    out["corner_error"] = {k: float(np.mean([c[k] for c in ce])) for k in (
        "rms_px", "model_sd_px", "in_span_ms", "in_span_model", "residual_ms", "residual_model",
        "square_px")}
    out["corner_error"]["rms_px"] = float(np.sqrt(np.mean([c["rms_px"] ** 2 for c in ce])))
    out["scale_median"] = float(np.median([r["corners"]["scale"] for r in rows]))
    out["n"] = len(rows)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--case", default="top:flat")
    p.add_argument("--scale", type=float, default=0.5)
    p.add_argument("--draws", type=int, default=30)
    p.add_argument("--seed", type=int, default=2000)
    p.add_argument("--out", default=str(Path(__file__).parent / "output"))
    p.add_argument("--tag", default="")
    p.add_argument("--variant", choices=("shipped", "lock", "lock_noscale", "nopolarity"),
                   default="shipped")
    args = p.parse_args()
    out = Path(args.out)
    if args.variant == "nopolarity":
        without_polarity()
        args.tag = f"_{args.variant}{args.tag}"
    elif args.variant != "shipped":
        variant_corner_cov(args.variant)
        args.tag = f"_{args.variant}{args.tag}"
    name, placement, square = CASES[args.case]
    cam = load_rig().scaled(args.scale)[name]
    work = out / "work" / f"decompose_{args.case.replace(':', '_')}_{args.scale}_{args.seed}"
    intr = stated_intrinsics(cam, args.scale, work, 100 + list(CASES).index(args.case))
    board = BoardSpec(square=square)
    R_nom, t_nom = B.surveyed_board_pose(name, load_tunnel(), board, placement=placement)
    rng = np.random.default_rng(args.seed)
    rows, t0 = [], time.time()
    tag = f"{args.case.replace(':', '_')}_{args.scale}_{args.seed}{args.tag}"
    for _ in range(args.draws):
        row = one_draw(cam, intr, board, R_nom, t_nom, rng, work / "survey.png")
        if row:
            rows.append(row)
    res = {"case": args.case, "scale": args.scale, "seed": args.seed, "variant": args.variant,
           "seconds": time.time() - t0, "summary": summarise(rows), "draws": rows}
    (out / f"decompose_{tag}.json").write_text(json.dumps(res, indent=1))
    print(json.dumps(res["summary"], indent=1))


if __name__ == "__main__":
    main()
