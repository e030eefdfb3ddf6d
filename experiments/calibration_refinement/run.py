"""Calibration refinement: cameras 1 deg / 10 mm off (or not) refined jointly with the path.

For each seed the twin draws a standard run; detections are made from its truth. The
calibration is good (0.05 deg / 1 mm off, stating that) except for a *target* camera (each in
turn, then all three together), which states a loose 1 deg / 10 mm uncertainty and is either
really that far off (``perturbed``) or not (``unperturbed``). :func:`fbtrack.estimate.fit`
refines every camera's extrinsics with the calibration's ``pose_cov`` as the prior; the same
fit with ``refine_cameras=False`` shows what the refinement buys for the path.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

from fbtrack.estimate import FitSettings, RunData, fit, fit_campaign
from fbtrack.estimate.poseinfo import centre_covariance, line_of_sight_frame, pose_posterior
from fbtrack.estimate.simulate import (
    calibration_about_centres,
    perturb_cameras,
    pose_covariance,
)
from fbtrack.geometry.camera import Camera
from fbtrack.io.calibration import Calibration
from fbtrack.io.fanlog import FanLog
from fbtrack.models import load_rig, load_tunnel
from fbtrack.synth.detections import detections_from_truth, truth_table
from fbtrack.synth.experiment import draw_run

CAMERAS = ("front", "left", "top")


def angle_deg(a: Camera, b: Camera) -> float:
    """Angle (deg) of the rotation between two cameras' orientations."""
    dR = a.R_cam_tunnel @ b.R_cam_tunnel.T
    return float(np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1))))


def centre_mm(a: Camera, b: Camera) -> float:
    """Distance (mm) between two cameras' centres."""
    return 1000 * float(np.linalg.norm(a.centre - b.centre))


def reprojection_px(a: Camera, b: Camera, points: np.ndarray) -> float:
    """Largest disagreement (px) of two cameras' projections of ``points`` (N, 3)."""
    return float(np.max(np.linalg.norm(a.project(points) - b.project(points), axis=1)))


def centre_stats(after: Camera, true: Camera, cov6: np.ndarray, aim: np.ndarray,
                 prefix: str = "") -> dict[str, float]:
    """Centre error of ``after`` against ``true`` beside its covariance: per tunnel axis and
    along / across the line of sight to ``aim`` (3,), the error (mm), the sd (mm), the z-score,
    and the Mahalanobis distance (chi with 3 dof if the covariance is honest)."""
    P = centre_covariance(after, cov6)
    err = after.centre - true.centre
    F = line_of_sight_frame(true, aim)
    out = {}
    for label, e, var in (("x", err[0], P[0, 0]), ("y", err[1], P[1, 1]), ("z", err[2], P[2, 2]),
                          *((k, F[i] @ err, F[i] @ P @ F[i]) for i, k in
                            enumerate(("los", "across_h", "across_v")))):
        sd = float(np.sqrt(var))
        out |= {f"{prefix}err_{label}_mm": 1000 * float(e), f"{prefix}sd_{label}_mm": 1000 * sd,
                f"{prefix}z_{label}": float(e) / sd}
    out[f"{prefix}mahalanobis"] = float(np.sqrt(err @ np.linalg.solve(P, err)))
    out[f"{prefix}rot_sd_deg"] = float(np.degrees(np.sqrt(np.max(np.linalg.eigvalsh(
        np.asarray(cov6)[:3, :3])))))
    return out


def path_rms(res, det: pd.DataFrame, truth: pd.DataFrame) -> dict[str, float]:
    """Position RMS error per axis (mm) over frames seen by two or more cameras."""
    views = det.assign(seen=np.isfinite(det["u_raw"])).groupby("time")["seen"].sum()
    m = pd.merge_asof(res.trajectory.sort_values("time"), truth, on="time",
                      suffixes=("", "_true"), direction="nearest",
                      tolerance=1e-3).dropna(subset=["x_true"])
    m = m[views.reindex(m["time"].to_numpy(), method="nearest").to_numpy() >= 2]
    return {a: 1000 * float(np.sqrt(np.mean((m[a] - m[f"{a}_true"]) ** 2))) for a in "xyz"}


def one_seed(seed: int, seconds: float, rot_deg: float, shift_m: float, targets: list[str],
             settings: FitSettings, rest_deg: float = 0.02, rest_mm: float = 0.5,
             exact_rest: bool = False, campaign_runs: int = 1, held: bool = True,
             conditions: tuple[str, ...] = ("perturbed", "unperturbed"),
             baseline: bool = True) -> list[dict]:
    """Every (target, condition) of one seed; one row per camera of each fit. The cameras with
    the tight prior are ``rest_deg`` / ``rest_mm`` off the truth (drawn per axis, about their
    centres, and stating it), or exactly true with ``exact_rest`` (still stating it). ``held``:
    also fit the perturbed cases with the calibration held; ``baseline``: also the good
    calibration alone (target ``none``, every camera with its honest tight prior)."""
    tunnel = load_tunnel()
    run = draw_run("standard", seconds, seed, tunnel, load_rig())
    truth_cams = dict(run.rig.cameras)
    rng = np.random.default_rng(seed)
    ins = {c: int(rng.integers(90, 140)) for c in run.rig.names}
    det = detections_from_truth(run.flight, run.rig, tunnel, seconds, seed=seed,
                                insertion_frames=ins)
    truth = truth_table(run.flight, run.rig.fps, seconds)
    fan = FanLog.from_events(run.flight.fan_events)
    visited = truth[["x", "y", "z"]].to_numpy()  # the volume the brand explored
    # More brands of the same day through the same (true) rig: a campaign sharing the cameras.
    extra = []
    for j in range(1, campaign_runs):
        rj = draw_run("standard", seconds, seed + 1000 * j, tunnel, load_rig())
        dj = detections_from_truth(rj.flight, run.rig, tunnel, seconds, seed=seed + 1000 * j,
                                   insertion_frames=ins)
        extra.append((dj, FanLog.from_events(rj.flight.fan_events), f"brand{j}"))
        visited = np.vstack([visited, truth_table(rj.flight, run.rig.fps, seconds)[
            ["x", "y", "z"]].to_numpy()])
    aim = np.median(visited, axis=0)  # where the cameras look at the brands
    if exact_rest:  # the rest of the rig exactly right, still stating its uncertainty
        good = Calibration(truth_cams, {n: pose_covariance(c, np.deg2rad(rest_deg),
                                                           rest_mm / 1000)
                                        for n, c in truth_cams.items()})
    else:
        good = calibration_about_centres(truth_cams, np.deg2rad(rest_deg), rest_mm / 1000, seed)
    no_refine = replace(settings, refine_cameras=False)

    def fit_rows(cal: Calibration, target: str, condition: str, fit_settings: FitSettings,
                 loose: tuple[str, ...]) -> list[dict]:
        t0 = time.perf_counter()
        if extra:
            runs = [RunData(det, cal, fan, "brand0")] + [RunData(d, cal, f, n)
                                                         for d, f, n in extra]
            res = fit_campaign(runs, tunnel, model="drag", mcmc=False, progress=False,
                               settings=replace(fit_settings, share_cameras=True))
        else:
            res = fit(det, cal, tunnel, fan, model="drag", mcmc=False, settings=fit_settings,
                      progress=False)
        secs = time.perf_counter() - t0
        rms = path_rms(res, det, truth)
        rows = []
        for name in truth_cams:
            before, after, true = cal.cameras[name], res.calibration.cameras[name], \
                truth_cams[name]
            move = after.centre - before.centre
            prior_c = centre_covariance(before, cal.pose_cov[name])
            row = {
                "seed": seed, "seconds": seconds, "campaign_runs": campaign_runs,
                "target": target, "condition": condition,
                "refine": fit_settings.refine_cameras, "camera": name,
                "loose_prior": name in loose,
                "angle_before_deg": angle_deg(before, true), "angle_after_deg":
                    angle_deg(after, true),
                "centre_before_mm": centre_mm(before, true), "centre_after_mm":
                    centre_mm(after, true),
                "centre_move_mm": 1000 * float(np.linalg.norm(move)),
                # How far the refinement moved the centre, in the prior's own units.
                "centre_move_prior_mahalanobis": float(np.sqrt(move @ np.linalg.solve(
                    prior_c, move))),
                "prior_sd_max_mm": 1000 * float(np.sqrt(np.max(np.diag(prior_c)))),
                "reproj_before_px": reprojection_px(before, true, visited),
                "reproj_after_px": reprojection_px(after, true, visited),
                **{f"rms_{a}_mm": v for a, v in rms.items()}, "fit_s": secs}
            if fit_settings.refine_cameras:
                row |= centre_stats(after, true, res.calibration.pose_cov[name], aim)
            rows.append(row)
        return rows

    rows = []
    if baseline:
        if held:
            rows += fit_rows(good, "none", "unperturbed", no_refine, ())
        rows += fit_rows(good, "none", "unperturbed", settings, ())
    for target in targets:
        names = tuple(CAMERAS) if target == "all" else (target,)
        for condition in conditions:
            cams = dict(good.cameras)
            if condition == "perturbed":
                bad = perturb_cameras(truth_cams, rot_deg, shift_m, seed=seed, names=names)
                cams |= {n: bad[n] for n in names}
            cov = dict(good.pose_cov)
            cov |= {n: pose_covariance(cams[n], np.deg2rad(rot_deg), shift_m) for n in names}
            cal = Calibration(cams, cov)
            rows += fit_rows(cal, target, condition, settings, names)
            if condition == "perturbed" and held:
                rows += fit_rows(cal, target, condition, no_refine, names)
    return rows


def information_rows(seed: int, configs: list[tuple[float, int]], targets: list[str],
                     rests: list[tuple[float, float]], rot_deg: float = 1.0,
                     shift_m: float = 0.010) -> list[dict]:
    """The information the flights carry on a loose camera's centre (no fits): for each
    (seconds, runs) config, target camera and rest-of-rig accuracy (deg, mm), the posterior sd
    of the centre per tunnel axis and along / across the line of sight, from
    :func:`fbtrack.estimate.poseinfo.pose_posterior` on the true paths and the frames each
    camera detects; ``runs = 0`` rows are the floor (unlimited data: the frame's realisation by
    the rest of the rig)."""
    tunnel = load_tunnel()
    longest = max(s for s, _ in configs)
    most = max(max(n for _, n in configs), 1)
    base = draw_run("standard", longest, seed, tunnel, load_rig())
    cams = dict(base.rig.cameras)
    rng = np.random.default_rng(seed)
    ins = {c: int(rng.integers(90, 140)) for c in base.rig.names}
    flights = [base.flight] + [draw_run("standard", longest, seed + 1000 * j, tunnel,
                                        load_rig()).flight for j in range(1, most)]
    full = []
    for j, fl in enumerate(flights):
        det = detections_from_truth(fl, base.rig, tunnel, longest, seed=seed + 1000 * j,
                                    insertion_frames=ins)
        tr = truth_table(fl, base.rig.fps, longest)
        vis = np.stack([np.isfinite(det[det["camera"] == n].sort_values("frame")["u_raw"]
                                    .to_numpy()) for n in cams], axis=1)
        full.append((tr["time"].to_numpy(), tr[["x", "y", "z"]].to_numpy(), vis))
    rows = []
    for rest_deg, rest_mm in rests:
        for target in targets:
            cov = {n: pose_covariance(c, np.deg2rad(rest_deg), rest_mm / 1000)
                   for n, c in cams.items()}
            cov[target] = pose_covariance(cams[target], np.deg2rad(rot_deg), shift_m)
            k = list(cams).index(target)
            for seconds, n_runs in configs:
                use = full[:max(n_runs, 1)]
                sel = [t <= seconds + 1e-9 for t, _, _ in use]
                paths = [p[m] for (_, p, _), m in zip(use, sel, strict=True)]
                seen = [v[m] for (_, _, v), m in zip(use, sel, strict=True)]
                # Unlimited data: the same frames with a vanishing pixel noise.
                P = pose_posterior(cams, cov, paths, seen, 1.0 if n_runs else 1e-4)
                Pc = centre_covariance(cams[target], P[6 * k:6 * k + 6, 6 * k:6 * k + 6])
                F = line_of_sight_frame(cams[target], np.median(np.vstack(paths), axis=0))
                sd = {f"sd_{a}_mm": 1000 * float(np.sqrt(Pc[i, i])) for i, a in enumerate("xyz")}
                sd |= {f"sd_{a}_mm": 1000 * float(np.sqrt(F[i] @ Pc @ F[i]))
                       for i, a in enumerate(("los", "across_h", "across_v"))}
                rows.append({"seed": seed, "target": target, "rest_deg": rest_deg,
                             "rest_mm": rest_mm, "seconds": seconds, "runs": n_runs,
                             **sd, "sd_max_mm": max(sd[f"sd_{a}_mm"] for a in "xyz"),
                             "rot_sd_deg": float(np.degrees(np.sqrt(np.max(np.linalg.eigvalsh(
                                 P[6 * k:6 * k + 3, 6 * k:6 * k + 3])))))})
    return rows


def summarise(df: pd.DataFrame) -> dict:
    """Pulled-back errors of the loose cameras, the others' change, and the path RMS."""
    out = {}
    ref = df[df["refine"]]
    for (target, condition), g in ref.groupby(["target", "condition"]):
        key = f"{target}/{condition}"
        loose = g[g["loose_prior"]]
        tight = g[~g["loose_prior"]]
        s = {}
        if len(loose):
            s |= {"loose_angle_before_deg_median": float(loose["angle_before_deg"].median()),
                  "loose_angle_after_deg_median": float(loose["angle_after_deg"].median()),
                  "loose_angle_after_deg_max": float(loose["angle_after_deg"].max()),
                  "loose_centre_before_mm_median": float(loose["centre_before_mm"].median()),
                  "loose_centre_after_mm_median": float(loose["centre_after_mm"].median()),
                  "loose_centre_after_mm_max": float(loose["centre_after_mm"].max()),
                  "loose_reproj_before_px_median": float(loose["reproj_before_px"].median()),
                  "loose_reproj_after_px_median": float(loose["reproj_after_px"].median()),
                  "loose_within_0.1deg_2mm": float(((loose["angle_after_deg"] <= 0.1)
                                                    & (loose["centre_after_mm"] <= 2.0)).mean()),
                  "loose_not_worse": float(((loose["angle_after_deg"]
                                             <= loose["angle_before_deg"] + 0.02)
                                            & (loose["centre_after_mm"]
                                               <= loose["centre_before_mm"] + 0.5)).mean())}
        if len(loose) and "mahalanobis" in loose:
            z = loose[[f"z_{a}" for a in "xyz"]].to_numpy().ravel()
            s |= {"loose_sd_max_mm_median": float(loose[[f"sd_{a}_mm" for a in "xyz"]]
                                                  .max(axis=1).median()),
                  "loose_z_rms": float(np.sqrt(np.mean(z ** 2))),
                  "loose_abs_z_max": float(np.max(np.abs(z))),
                  "loose_mahalanobis_median": float(loose["mahalanobis"].median())}
        if len(tight):
            s |= {"tight_move_prior_mahalanobis_max": float(
                tight["centre_move_prior_mahalanobis"].max())}
        if len(tight):
            s |= {"tight_angle_change_deg_max": float((tight["angle_after_deg"]
                                                       - tight["angle_before_deg"]).max()),
                  "tight_centre_change_mm_max": float((tight["centre_after_mm"]
                                                       - tight["centre_before_mm"]).max())}
        per_fit = g.drop_duplicates(["seed"])
        s |= {f"rms_{a}_mm": float(np.sqrt(np.mean(per_fit[f"rms_{a}_mm"] ** 2))) for a in "xyz"}
        nr = df[~df["refine"] & (df["target"] == target) & (df["condition"] == condition)]
        if len(nr):
            nr = nr.drop_duplicates(["seed"])
            s |= {f"no_refine_rms_{a}_mm": float(np.sqrt(np.mean(nr[f"rms_{a}_mm"] ** 2)))
                  for a in "xyz"}
        out[key] = s
    return out


def plot(df: pd.DataFrame, path: Path, title: str) -> None:
    """Loose cameras' angle and centre errors before/after, and the path RMS with/without."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(18, 4.8), constrained_layout=True)
    ax1, ax2, ax4, ax3 = fig.subplots(1, 4)
    loose = df[df["refine"] & df["loose_prior"]]
    groups = list(loose.groupby(["target", "condition"], sort=False))
    for k, ((_target, condition), g) in enumerate(groups):
        color = "C3" if condition == "perturbed" else "C2"
        jitter = np.linspace(-0.15, 0.15, len(g)) if len(g) > 1 else np.zeros(1)
        for ax, col, unit in ((ax1, "angle", "deg"), (ax2, "centre", "mm"),
                              (ax4, "reproj", "px")):
            b, a = g[f"{col}_before_{unit}"], g[f"{col}_after_{unit}"]
            ax.scatter(k + jitter, b, marker="x", color="0.5",
                       label="calibration" if k == 0 else None)
            ax.scatter(k + jitter, a, marker="o", color=color,
                       label=f"refined ({condition})" if k < 2 else None)
    labels = [f"{t}\n{'pert.' if c == 'perturbed' else 'unpert.'}" for (t, c), _ in groups]
    ax1.axhline(0.1, color="k", ls="--", lw=0.8)
    ax2.axhline(2.0, color="k", ls="--", lw=0.8)
    ax1.set(yscale="log", ylabel="rotation error (deg)", xticks=range(len(groups)),
            xticklabels=labels, title="camera with the loose prior: angle")
    ax2.set(yscale="log", ylabel="centre error (mm)", xticks=range(len(groups)),
            xticklabels=labels, title="... and centre")
    ax4.set(yscale="log", ylabel="max reprojection disagreement with truth (px)",
            xticks=range(len(groups)), xticklabels=labels,
            title="... over the volume the brand visited")
    ax1.legend(fontsize=8)
    per_fit = df.drop_duplicates(["seed", "target", "condition", "refine"])
    pert = per_fit[per_fit["condition"] == "perturbed"]
    targets = list(dict.fromkeys(pert["target"]))
    x = np.arange(len(targets))
    for j, (refine, color, label) in enumerate(((False, "C1", "calibration held"),
                                                (True, "C0", "refined"))):
        g = pert[pert["refine"] == refine]
        vals = [np.sqrt(np.mean(g.loc[g["target"] == t, ["rms_x_mm", "rms_y_mm", "rms_z_mm"]]
                                .to_numpy() ** 2)) for t in targets]
        ax3.bar(x + (j - 0.5) * 0.35, vals, 0.35, color=color, label=label)
    base = per_fit[(per_fit["target"] == "none") & per_fit["refine"]]
    ax3.axhline(np.sqrt(np.mean(base[["rms_x_mm", "rms_y_mm", "rms_z_mm"]].to_numpy() ** 2)),
                color="k", ls="--", lw=0.8, label="good calibration, refined")
    ax3.set(xticks=x, xticklabels=[f"{t}\nperturbed" for t in targets], yscale="log",
            ylabel="position RMS error, all axes (mm)", title="the path")
    ax3.legend(fontsize=8)
    fig.suptitle(title)
    fig.savefig(path, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--first-seed", type=int, default=300)
    ap.add_argument("--seconds", type=float, default=20.0, help="length of each flight, s")
    ap.add_argument("--rotation-deg", type=float, default=1.0)
    ap.add_argument("--shift-mm", type=float, default=10.0)
    ap.add_argument("--targets", default="front,left,top,all",
                    help="cameras given the loose prior, in turn ('all': the three together)")
    ap.add_argument("--conditions", default="perturbed,unperturbed",
                    help="loose camera really 1 deg / 10 mm off ('perturbed') or good "
                         "('unperturbed')")
    ap.add_argument("--rest-deg", type=float, default=0.02,
                    help="rotation error sd of the well calibrated cameras (deg per axis)")
    ap.add_argument("--rest-mm", type=float, default=0.5,
                    help="centre error sd of the well calibrated cameras (mm per axis)")
    ap.add_argument("--campaign-runs", type=int, default=1,
                    help="brands of one day fitted together with one refinement per camera "
                         "(share_cameras); 1: the run alone")
    ap.add_argument("--exact-rest", action="store_true",
                    help="the tightly calibrated cameras are exact (isolates the refinement)")
    ap.add_argument("--no-held", action="store_true",
                    help="skip the fits with the calibration held (halves the cost)")
    ap.add_argument("--no-baseline", action="store_true",
                    help="skip the good calibration alone (target 'none')")
    ap.add_argument("--information", action="store_true",
                    help="no fits: the information study (posterior sd of a loose camera's "
                         "centre against flight length, runs and the rest's accuracy)")
    ap.add_argument("--info-configs", default="20x1,60x1,100x1,20x2,20x4,20x8,100x4,100x8,100x0",
                    help="SECONDSxRUNS list for --information (RUNS 0: unlimited data)")
    ap.add_argument("--info-rests", default="0.02/0.5,0.01/0.25,0.005/0.1",
                    help="DEG/MM list of rest-of-rig accuracies for --information")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "output")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    targets = [t.strip() for t in args.targets.split(",") if t.strip()]
    bad = [t for t in targets if t not in (*CAMERAS, "all")]
    if bad:
        ap.error(f"unknown targets {bad}")
    t0 = time.perf_counter()
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    if args.information:
        configs = [(float(a), int(b)) for a, b in
                   (c.split("x") for c in args.info_configs.split(","))]
        rests = [(float(a), float(b)) for a, b in
                 (r.split("/") for r in args.info_rests.split(","))]
        rows = []
        for seed in seeds:
            rows += information_rows(seed, configs, [t for t in targets if t != "all"], rests,
                                     args.rotation_deg, args.shift_mm / 1000)
        df = pd.DataFrame(rows)
        _write_csv(df, args.out / "information.csv")
        summary = {"seeds": args.seeds, "first_seed": args.first_seed,
                   "configs": args.info_configs, "rests": args.info_rests,
                   "information": information_summary(df),
                   "runtime_s": time.perf_counter() - t0}
        _write_json(summary, args.out / "information.json")
        plot_information(df, args.out / "information.png")
        print(json.dumps(summary, indent=1))
        return
    conditions = tuple(c.strip() for c in args.conditions.split(",") if c.strip())
    settings = FitSettings()
    rows = []
    for seed in seeds:
        rows += one_seed(seed, args.seconds, args.rotation_deg, args.shift_mm / 1000, targets,
                         settings, args.rest_deg, args.rest_mm, args.exact_rest,
                         args.campaign_runs, held=not args.no_held, conditions=conditions,
                         baseline=not args.no_baseline)
        print(json.dumps({"seed": seed, "elapsed_s": time.perf_counter() - t0}),
              file=sys.stderr, flush=True)
    df = pd.DataFrame(rows)
    _write_csv(df, args.out / "per_camera.csv")
    summary = {"seeds": args.seeds, "first_seed": args.first_seed, "seconds": args.seconds,
               "rotation_deg": args.rotation_deg, "shift_mm": args.shift_mm,
               "targets": targets, "rest_deg": args.rest_deg, "rest_mm": args.rest_mm,
               "exact_rest": args.exact_rest, "campaign_runs": args.campaign_runs, **summarise(df),
               "runtime_s": time.perf_counter() - t0}
    _write_json(summary, args.out / "summary.json")
    print(json.dumps(summary, indent=1))
    plot(df, args.out / "refinement.png",
         f"Extrinsic refinement: {args.rotation_deg:g} deg / {args.shift_mm:g} mm, "
         f"{args.seeds} seeds x {args.campaign_runs} x {args.seconds:g} s"
         + (", rest of the rig exact" if args.exact_rest
            else f", rest {args.rest_deg:g} deg / {args.rest_mm:g} mm (sd) off"))


def _write_json(obj: dict, path: Path) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1))
    tmp.replace(path)


def _write_csv(df: pd.DataFrame, path: Path) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    df.to_csv(tmp, index=False)
    tmp.replace(path)


def information_summary(df: pd.DataFrame) -> list[dict]:
    """Median and worst (over seeds) of the loose camera's centre sd per config."""
    out = []
    keys = ["rest_deg", "rest_mm", "target", "seconds", "runs"]
    for key, g in df.groupby(keys, sort=False):
        row = dict(zip(keys, key, strict=True))
        for a in ("x", "y", "z", "los", "across_h", "across_v", "max"):
            row[f"sd_{a}_mm_median"] = float(g[f"sd_{a}_mm"].median())
        row["sd_max_mm_worst"] = float(g["sd_max_mm"].max())
        row["rot_sd_deg_worst"] = float(g["rot_sd_deg"].max())
        out.append(row)
    return out


def plot_information(df: pd.DataFrame, path: Path) -> None:
    """Largest per-axis centre sd of the loose camera against the data, per rest accuracy."""
    from matplotlib.figure import Figure

    rests = list(dict.fromkeys(zip(df["rest_deg"], df["rest_mm"], strict=True)))
    fig = Figure(figsize=(6 * len(rests), 4.5), constrained_layout=True)
    axes = np.atleast_1d(fig.subplots(1, len(rests), sharey=True))
    data = df[df["runs"] > 0]
    labels = list(dict.fromkeys(f"{s:g}s x{n}" for s, n in zip(data["seconds"], data["runs"],
                                                                strict=True)))
    for ax, (rd, rm) in zip(axes, rests, strict=True):
        for j, target in enumerate(CAMERAS):
            g = df[(df["rest_deg"] == rd) & (df["rest_mm"] == rm) & (df["target"] == target)]
            if not len(g):
                continue
            med = g[g["runs"] > 0].groupby(["seconds", "runs"], sort=False)["sd_max_mm"]
            ax.plot(range(len(labels)), med.median().to_numpy(), "o-", color=f"C{j}",
                    label=target)
            ax.fill_between(range(len(labels)), med.min().to_numpy(), med.max().to_numpy(),
                            color=f"C{j}", alpha=0.2)
            floor = g[g["runs"] == 0]["sd_max_mm"]
            if len(floor):
                ax.axhline(float(floor.median()), color=f"C{j}", ls=":", lw=1)
        ax.axhline(2.0 / 2.8, color="k", ls="--", lw=0.8)  # 2 mm = the 95 % radius in 3D
        ax.set(xticks=range(len(labels)), yscale="log", title=f"rest of the rig {rd:g} deg / "
               f"{rm:g} mm; dotted: unlimited data", ylabel="loose camera centre: largest "
               "per-axis posterior sd (mm)")
        ax.set_xticklabels(labels, rotation=45)
        ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    main()
