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
from fbtrack.estimate.simulate import perturb_cameras, pose_covariance
from fbtrack.geometry.camera import Camera
from fbtrack.geometry.rotation import rodrigues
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


def path_rms(res, det: pd.DataFrame, truth: pd.DataFrame) -> dict[str, float]:
    """Position RMS error per axis (mm) over frames seen by two or more cameras."""
    views = det.assign(seen=np.isfinite(det["u_raw"])).groupby("time")["seen"].sum()
    m = pd.merge_asof(res.trajectory.sort_values("time"), truth, on="time",
                      suffixes=("", "_true"), direction="nearest",
                      tolerance=1e-3).dropna(subset=["x_true"])
    m = m[views.reindex(m["time"].to_numpy(), method="nearest").to_numpy() >= 2]
    return {a: 1000 * float(np.sqrt(np.mean((m[a] - m[f"{a}_true"]) ** 2))) for a in "xyz"}


def calibration_about_centres(cameras: dict[str, Camera], rotation_sd: float, centre_sd: float,
                              seed: int) -> Calibration:
    """A calibration whose cameras err from the true ``cameras`` the way a chequerboard
    calibration does: each turned about its own centre by a draw of ``rotation_sd`` rad per axis
    and its centre moved by a draw of ``centre_sd`` m per axis, stating exactly that covariance
    (:func:`pose_covariance`, in the estimator's ``R = Exp(dw) R0, t = t0 + dt`` convention)."""
    rng = np.random.default_rng(seed + 32452843)
    cams, covs = {}, {}
    for name, cam in cameras.items():
        w = rng.normal(0, rotation_sd, 3)
        dc = rng.normal(0, centre_sd, 3)
        R0 = rodrigues(-w) @ cam.R_cam_tunnel          # truth = Exp(w) R0
        centre0 = cam.centre - dc
        cams[name] = cam.with_pose(R0, -R0 @ centre0)
        covs[name] = pose_covariance(cams[name], rotation_sd, centre_sd)
    return Calibration(cams, covs)


def one_seed(seed: int, seconds: float, rot_deg: float, shift_m: float, targets: list[str],
             settings: FitSettings, rest_deg: float = 0.02, rest_mm: float = 0.5,
             exact_rest: bool = False, campaign_runs: int = 1) -> list[dict]:
    """Every (target, condition) of one seed; one row per camera of each fit. The cameras with
    the tight prior are ``rest_deg`` / ``rest_mm`` off the truth (drawn per axis, about their
    centres, and stating it), or exactly true with ``exact_rest`` (still stating it)."""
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
            rows.append({
                "seed": seed, "target": target, "condition": condition,
                "refine": fit_settings.refine_cameras, "camera": name,
                "loose_prior": name in loose,
                "angle_before_deg": angle_deg(before, true), "angle_after_deg":
                    angle_deg(after, true),
                "centre_before_mm": centre_mm(before, true), "centre_after_mm":
                    centre_mm(after, true),
                "reproj_before_px": reprojection_px(before, true, visited),
                "reproj_after_px": reprojection_px(after, true, visited),
                **{f"rms_{a}_mm": v for a, v in rms.items()}, "fit_s": secs})
        return rows

    rows = fit_rows(good, "none", "unperturbed", no_refine, ())
    rows += fit_rows(good, "none", "unperturbed", settings, ())
    for target in targets:
        names = tuple(CAMERAS) if target == "all" else (target,)
        for condition in ("perturbed", "unperturbed"):
            cams = dict(good.cameras)
            if condition == "perturbed":
                bad = perturb_cameras(truth_cams, rot_deg, shift_m, seed=seed, names=names)
                cams |= {n: bad[n] for n in names}
            cov = dict(good.pose_cov)
            cov |= {n: pose_covariance(cams[n], np.deg2rad(rot_deg), shift_m) for n in names}
            cal = Calibration(cams, cov)
            rows += fit_rows(cal, target, condition, settings, names)
            if condition == "perturbed":
                rows += fit_rows(cal, target, condition, no_refine, names)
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
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--rotation-deg", type=float, default=1.0)
    ap.add_argument("--shift-mm", type=float, default=10.0)
    ap.add_argument("--targets", default="front,left,top,all",
                    help="cameras given the loose prior, in turn ('all': the three together)")
    ap.add_argument("--rest-deg", type=float, default=0.02,
                    help="rotation error sd of the well calibrated cameras (deg per axis)")
    ap.add_argument("--rest-mm", type=float, default=0.5,
                    help="centre error sd of the well calibrated cameras (mm per axis)")
    ap.add_argument("--campaign-runs", type=int, default=1,
                    help="brands of one day fitted together with one refinement per camera "
                         "(share_cameras); 1: the run alone")
    ap.add_argument("--exact-rest", action="store_true",
                    help="the tightly calibrated cameras are exact (isolates the refinement)")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "output")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    targets = [t.strip() for t in args.targets.split(",") if t.strip()]
    bad = [t for t in targets if t not in (*CAMERAS, "all")]
    if bad:
        ap.error(f"unknown targets {bad}")
    settings = FitSettings()
    rows = []
    t0 = time.perf_counter()
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        rows += one_seed(seed, args.seconds, args.rotation_deg, args.shift_mm / 1000, targets,
                         settings, args.rest_deg, args.rest_mm, args.exact_rest,
                         args.campaign_runs)
        print(json.dumps({"seed": seed, "elapsed_s": time.perf_counter() - t0}),
              file=sys.stderr, flush=True)
    df = pd.DataFrame(rows)
    df.to_csv(args.out / "per_camera.csv", index=False)
    summary = {"seeds": args.seeds, "first_seed": args.first_seed, "seconds": args.seconds,
               "rotation_deg": args.rotation_deg, "shift_mm": args.shift_mm,
               "targets": targets, "rest_deg": args.rest_deg, "rest_mm": args.rest_mm,
               "exact_rest": args.exact_rest, "campaign_runs": args.campaign_runs, **summarise(df),
               "runtime_s": time.perf_counter() - t0}
    tmp = args.out / "summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=1))
    tmp.replace(args.out / "summary.json")
    print(json.dumps(summary, indent=1))
    plot(df, args.out / "refinement.png",
         f"Extrinsic refinement: {args.rotation_deg:g} deg / {args.shift_mm:g} mm, "
         f"{args.seeds} seeds x {args.seconds:g} s"
         + (", rest of the rig exact" if args.exact_rest
            else f", rest {args.rest_deg:g} deg / {args.rest_mm:g} mm (sd) off"))


if __name__ == "__main__":
    main()
