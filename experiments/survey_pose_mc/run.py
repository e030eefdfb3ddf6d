"""Monte Carlo of the surveyed camera pose: does the stated 90 % ellipsoid hold the true centre?

For each camera of the built-in rig, at half and full resolution, and for each survey placement
(the jig, and the top camera's board flat on the screen), many survey photographs are rendered by
the twin (:mod:`fbtrack.synth.boards`) and calibrated by :func:`fbtrack.calibrate.
extrinsics_from_image`, with the board's true pose and the intrinsics drawn from their stated
uncertainties. The squared Mahalanobis distance of the calibrated camera centre from the true one
under the stated centre covariance is compared with chi-square(3) at 90 % (6.25). ``--corners``
instead measures the corner detector's error against the true corners (the constants of
:class:`fbtrack.calibrate.CornerErrorModel`).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from fbtrack.board_spec import BoardSpec
from fbtrack.calibrate import (
    calibrate_intrinsics,
    extrinsics_from_image,
    object_points,
)
from fbtrack.calibrate.boards import detect_board
from fbtrack.geometry.rotation import rodrigues
from fbtrack.models import load_rig, load_tunnel
from fbtrack.synth import boards as B

CHI2_3_90 = 6.2514
#: The survey's stated 1-sigma (rad, m): a good surveyor with a total station.
SD_ROT, SD_T = 5e-4, 5e-4
#: Where on its jig / on the screen the board lands in each draw (m, rad): a lab does not put it
#: at one pixel phase every time, so each draw's detector bias is a new one.
JITTER_T, JITTER_ROT = 0.02, 0.1
CASES = {"front:jig": ("front", "jig", 0.025), "left:jig": ("left", "jig", 0.025),
         "top:jig": ("top", "jig", 0.025), "top:flat": ("top", "window", 0.040)}


def stated_intrinsics(cam, scale: float, out: Path, seed: int):
    """The camera's intrinsics calibrated from 15 rendered hand-held board photos (their
    covariance is what the draws take as stated)."""
    paths = B.write_board_images(out / f"boards_{cam.name}_{scale}", cam, BoardSpec(), 15, seed,
                                 progress=False)
    return calibrate_intrinsics(paths, BoardSpec().inner_corners, BoardSpec().square)


def one_draw(cam, intr, board: BoardSpec, R_nom: np.ndarray, t_nom: np.ndarray,
             rng: np.random.Generator, path: Path) -> dict:
    """Render, calibrate, compare one survey photo (the board jittered, then surveyed)."""
    c0 = R_nom @ B.board_centre(board) + t_nom
    R_s = R_nom @ rodrigues(np.array([0.0, 0.0, rng.uniform(-JITTER_ROT, JITTER_ROT)]))
    t_s = c0 + R_nom @ np.r_[rng.uniform(-JITTER_T, JITTER_T, 2), 0.0] - R_s @ B.board_centre(
        board)
    # The truth: the surveyed pose is off by a draw of its stated sd.
    R_true = rodrigues(SD_ROT * rng.standard_normal(3)) @ R_s
    t_true = t_s + SD_T * rng.standard_normal(3)
    B.write_survey_image(path, cam, board, R_true, t_true, seed=int(rng.integers(1 << 31)))
    # The intrinsics used are off by a draw of their stated covariance.
    d = rng.multivariate_normal(np.zeros(9), intr.cov)
    K = intr.K.copy()
    K[0, 0], K[1, 1], K[0, 2], K[1, 2] = cam.K[0, 0] + d[0], cam.K[1, 1] + d[1], \
        cam.K[0, 2] + d[2], cam.K[1, 2] + d[3]
    drawn = replace(intr, K=K, dist=np.asarray(cam.dist, float).reshape(-1) + d[4:9])
    r = extrinsics_from_image(path, drawn, board, R_s, t_s, sd_rot=SD_ROT, sd_t=SD_T)
    err = r.centre - cam.centre
    C = r.centre_cov
    return {"err_m": err.tolist(), "centre_sd_m": np.sqrt(np.diag(C)).tolist(),
            "m2": float(err @ np.linalg.solve(C, err)),
            "nearly_singular": r.information["nearly_singular"],
            "square_px": r.information["corner_error"]["square_px"],
            "scale": r.information["corner_error"]["scale"],
            "polarity": r.information["corner_error"]["polarity"],
            "err_cam_m": (cam.R_cam_tunnel @ err).tolist(),
            "centre_sd_cam_m": np.sqrt(np.diag(cam.R_cam_tunnel @ C @ cam.R_cam_tunnel.T)).tolist()}


def coverage(rows: list[dict]) -> dict:
    """Fraction of draws inside the 90 % ellipsoid, its binomial sd, and summaries."""
    inside = np.array([r["m2"] < CHI2_3_90 for r in rows])
    n, p = len(inside), float(inside.mean())
    err = np.linalg.norm([r["err_m"] for r in rows], axis=1)
    sd = np.array([r["centre_sd_m"] for r in rows])
    return {"n": n, "coverage": p, "coverage_sd": float(np.sqrt(max(p * (1 - p), 0.25 / n) / n)),
            "median_m2": float(np.median([r["m2"] for r in rows])),
            "error_rms_m": float(np.sqrt(np.mean(err ** 2))),
            "stated_sd_rms_m": np.sqrt(np.mean(sd ** 2, axis=0)).tolist(),
            "square_px": float(np.median([r["square_px"] for r in rows])),
            "nearly_singular": float(np.mean([r["nearly_singular"] for r in rows])),
            # Per camera axis (x, y across the line of sight, z along it): the RMS error, the RMS
            # stated sd, and the RMS of their ratio per draw.
            "error_rms_cam_m": np.sqrt(np.mean(np.square([r["err_cam_m"] for r in rows]),
                                               axis=0)).tolist(),
            "stated_sd_rms_cam_m": np.sqrt(np.mean(np.square([r["centre_sd_cam_m"] for r in rows]),
                                                   axis=0)).tolist(),
            "z_rms_cam": np.sqrt(np.mean(np.square(np.divide(
                [r["err_cam_m"] for r in rows], [r["centre_sd_cam_m"] for r in rows])),
                axis=0)).tolist(),
            "m2_q99": float(np.quantile([r["m2"] for r in rows], 0.99))}


def run_coverage(args) -> dict:
    out = Path(args.out)
    tunnel = load_tunnel()
    results = {}
    for scale in args.scales:
        rig = load_rig().scaled(scale)
        intr = {}
        for k, case in enumerate(args.cases):
            name, placement, square = CASES[case]
            cam = rig[name]
            if name not in intr:
                intr[name] = stated_intrinsics(cam, scale, out / "work", 100 + k)
            board = BoardSpec(square=square)
            R_nom, t_nom = B.surveyed_board_pose(name, tunnel, board, placement=placement)
            rng = np.random.default_rng(args.seed + 1000 * k + int(10 * scale))
            rows, t0 = [], time.time()
            for _ in range(args.draws):
                rows.append(one_draw(cam, intr[name], board, R_nom, t_nom, rng,
                                     out / "work" / f"survey_{case.replace(':', '_')}_{scale}.png"))
            key = f"{case}@{scale}"
            results[key] = coverage(rows) | {"seconds": time.time() - t0, "draws": rows}
            s = results[key]
            print(f"{key}: coverage {s['coverage']:.3f} +- {s['coverage_sd']:.3f} (n={s['n']}), "
                  f"median m2 {s['median_m2']:.2f}, square {s['square_px']:.1f} px, error rms "
                  f"{1e3 * s['error_rms_m']:.1f} mm, error / stated sd per camera axis "
                  f"{np.round(s['z_rms_cam'], 2).tolist()}, {s['seconds']:.0f} s", flush=True)
    return results


#: The ChArUco board of the corner study: OpenCV's layout, markers 3/4 of a square.
CHARUCO = BoardSpec(10, 7, 0.025, "charuco", 0.01875, "DICT_4X4_50")


def fit_corner_model(rows: list[dict], power: float | None = None) -> dict:
    """``sd(s) = floor + small * s ** -power`` (px) fitted to each photo's mean square corner
    error against its median square ``s`` (px) by maximum likelihood, each photo's mean square
    a scaled chi-square about ``sd(s)^2`` (minimising ``sum(log sd^2 + rms^2 / sd^2)``: a model
    of the RMS, as the band RMS are), from 0.022 / 1.5 / 1.7;
    ``power`` fixed where given (the three constants trade off against each other), and the
    RMS per band of square size, measured and fitted."""
    from scipy.optimize import minimize
    s = np.array([r["square_px"] for r in rows])
    ms = np.array([r["rms_px"] for r in rows]) ** 2

    def sd(p: np.ndarray, s: np.ndarray) -> np.ndarray:
        return np.exp(p[0]) + np.exp(p[1]) * s ** -(p[2] if power is None else power)

    x0 = np.log([0.022, 1.5]).tolist() + ([1.7] if power is None else [])
    fit = minimize(lambda p: float(np.sum(2 * np.log(sd(p, s)) + ms / sd(p, s) ** 2)), x0,
                   method="Nelder-Mead", options={"xatol": 1e-6, "fatol": 1e-9, "maxiter": 4000})
    out = {"floor_px": float(np.exp(fit.x[0])), "small_px": float(np.exp(fit.x[1])),
           "small_power": float(fit.x[2]) if power is None else power,
           "relative_ms_scatter": float(np.std(ms / sd(fit.x, s) ** 2 - 1.0)), "n": len(rows),
           "bands": []}
    for lo, hi in BANDS:
        sel = (s >= lo) & (s < hi)
        if sel.any():
            out["bands"].append([lo, hi, int(sel.sum()), float(np.sqrt(ms[sel].mean())),
                                 float(np.sqrt(np.mean(sd(fit.x, s[sel]) ** 2)))])
    return out


#: Bands of square size (px) the corner study reports.
BANDS = ((6, 9), (9, 14), (14, 22), (22, 35), (35, 65))


def run_corners(args) -> dict:
    """Corner error against truth: squares 6-64 px, tilts 0-45 deg, defocus 0.4-0.9 px;
    chessboard (``findChessboardCornersSB`` + ``cornerSubPix``) or, with ``--pattern charuco``,
    :data:`CHARUCO` (``CharucoDetector``, whatever part of the board it finds)."""
    board = CHARUCO if args.pattern == "charuco" else BoardSpec()
    obj = object_points(board.inner_corners, board.square)
    out: dict = {}
    for scale in args.scales:
        cam = load_rig().scaled(scale)["front"]
        rng = np.random.default_rng(args.seed + int(10 * scale))
        w, h = cam.image_size
        rows, missed = [], 0
        while len(rows) < args.draws:
            s = float(np.exp(rng.uniform(np.log(6), np.log(64))))
            tilt, phi = np.deg2rad(rng.uniform(0, 45)), rng.uniform(0, 2 * np.pi)
            R = rodrigues(np.array([0, 0, rng.uniform(-0.3, 0.3)])) @ rodrigues(
                tilt * np.array([np.cos(phi), np.sin(phi), 0]))
            uv = np.array([rng.uniform(0.2, 0.8) * w, rng.uniform(0.2, 0.8) * h])
            t = np.linalg.solve(cam.K, np.r_[uv, 1.0]) * cam.K[0, 0] * board.square / s \
                - R @ B.board_centre(board)
            if not B.board_in_view(cam, board, R, t, margin=2.0):
                continue
            img = B.render_board_image(cam, board, R, t, rng, blur=float(rng.uniform(0.4, 0.9)),
                                       background=B._background_image(rng, (w, h), level=0.18))
            found = detect_board(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), board)
            if found is None:
                missed += 1
                continue
            c, ids = found
            truth = cv2.projectPoints(obj, cv2.Rodrigues(R)[0], t, cam.K, cam.dist)[0]
            truth = truth.reshape(-1, 2)
            e = c - truth[ids]
            ny, nx = board.inner_corners[1], board.inner_corners[0]
            sq = float(np.median(np.linalg.norm(np.diff(truth.reshape(ny, nx, 2), axis=1),
                                                axis=2)))
            rows.append({"square_px": sq, "rms_px": float(np.sqrt(np.mean(e ** 2))),
                         "mean_px": e.mean(axis=0).tolist(), "n_corners": int(len(ids))})
        out[str(scale)] = rows
        out[f"fit@{scale}"] = fit_corner_model(rows)
        out[f"fit17@{scale}"] = fit_corner_model(rows, power=1.7)
        out[f"missed@{scale}"] = missed
        print(f"scale {scale}: {len(rows)} photos ({missed} not found), fit "
              f"{out[f'fit@{scale}']}, with power 1.7 {out[f'fit17@{scale}']}")
        for lo, hi in BANDS:
            sel = [r for r in rows if lo <= r["square_px"] < hi]
            if sel:
                print(f"scale {scale} squares {lo}-{hi} px: rms "
                      f"{np.sqrt(np.mean([r['rms_px'] ** 2 for r in sel])):.3f} px, board mean "
                      f"{np.sqrt(np.mean([np.square(r['mean_px']) for r in sel])):.4f} px "
                      f"(n={len(sel)})")
    every = [r for k, v in out.items() if not k.startswith(("fit", "missed")) for r in v]
    out["fit"] = fit_corner_model(every)
    out["fit17"] = fit_corner_model(every, power=1.7)
    print(f"both resolutions: fit {out['fit']}, with power 1.7 {out['fit17']}")
    return out


def figure(results: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    keys = list(results)
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    cov = [results[k]["coverage"] for k in keys]
    sd = [results[k]["coverage_sd"] for k in keys]
    ax[0].errorbar(range(len(keys)), cov, yerr=sd, fmt="o", capsize=3)
    ax[0].axhspan(0.85, 0.95, color="g", alpha=0.15, label="target 85-95 %")
    ax[0].axhline(0.9, color="g", lw=0.8)
    ax[0].set_xticks(range(len(keys)), keys, rotation=30, ha="right")
    ax[0].set_ylim(0.5, 1.02)
    ax[0].set_ylabel("stated 90 % ellipsoid holds the true centre")
    ax[0].legend()
    q = np.linspace(0, 1, 200)[1:-1]
    from scipy.stats import chi2
    for k in keys:
        m2 = np.sort([r["m2"] for r in results[k]["draws"]])
        ax[1].plot(chi2.ppf((np.arange(len(m2)) + 0.5) / len(m2), 3), m2, ".", ms=3, label=k)
    ax[1].plot(chi2.ppf(q, 3), chi2.ppf(q, 3), "k-", lw=0.8)
    ax[1].set_xlabel("chi-square(3) quantile")
    ax[1].set_ylabel("squared Mahalanobis distance of the centre")
    ax[1].set_yscale("log")
    ax[1].set_xscale("log")
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--draws", type=int, default=100)
    p.add_argument("--scales", type=lambda s: [float(x) for x in s.split(",")],
                   default=[0.5, 1.0])
    p.add_argument("--cases", type=lambda s: s.split(","), default=list(CASES))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--corners", action="store_true", help="measure the corner error instead")
    p.add_argument("--pattern", choices=("chessboard", "charuco"), default="chessboard",
                   help="the corner study's board")
    p.add_argument("--out", default=str(Path(__file__).parent / "output"))
    p.add_argument("--tag", default="")
    args = p.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.corners:
        res = run_corners(args)
        name = "corners" if args.pattern == "chessboard" else "corners_charuco"
        (out / f"{name}{args.tag}.json").write_text(json.dumps(res, indent=1))
        return
    res = run_coverage(args)
    (out / f"coverage{args.tag}.json").write_text(json.dumps(res, indent=1))
    figure(res, out / f"coverage{args.tag}.png")


if __name__ == "__main__":
    main()
