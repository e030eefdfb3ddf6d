"""The detector on rendered twin runs, against the truth and against human-like annotations.

For each preset and seed: ``fbtrack synth`` renders a short run, ``fbtrack calibrate``,
``sync`` and ``detect`` process it as an experimenter would, and (unless ``--no-fit``)
``fbtrack fit --no-mcmc`` fits it. The detections are compared per camera with the twin's truth
and with the CVAT annotations the twin writes (:mod:`fbtrack.analysis.validation`); the
paper-style validation turns the annotations into 3D with the paper's reconstruction
(:func:`fbtrack.baseline.reconstruct_baseline`) and compares that with the true 3D path.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

from fbtrack.analysis.validation import (
    compare_detections,
    match_detections,
    reference_from_tracks,
    reference_from_truth,
    sample_size_from_reference,
)
from fbtrack.baseline import baseline_errors, reconstruct_baseline
from fbtrack.io.annotations import BoxTrack, read_cvat_video_xml
from fbtrack.io.calibration import read_calibration
from fbtrack.io.tables import read_table

CAMERAS = ("front", "left", "top")


def fbtrack(*args: str) -> float:
    """Run one ``fbtrack`` command quietly; its wall time (s). A failure raises with its stderr."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "fbtrack", *args, "-q"], capture_output=True,
                          text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"fbtrack {' '.join(args)} failed: {proc.stderr.strip()[-800:]}")
    return time.perf_counter() - t0


def process(folder: Path, preset: str, seed: int, seconds: float, scale: float, fit: bool,
            redo: bool) -> dict[str, float]:
    """Render (unless present) and run the pipeline stages whose outputs are missing; seconds
    per stage."""
    exp = folder / "experiment.toml"
    res = folder / "results"
    timings: dict[str, float] = {}
    if redo or not exp.is_file():
        timings["synth"] = fbtrack("synth", str(folder), "--preset", preset, "--seconds",
                                   f"{seconds:g}", "--scale", f"{scale:g}", "--seed", str(seed),
                                   "--overwrite")
    stages = [("calibrate", res / "calibration.json"), ("sync", res / "sync.json"),
              ("detect", res / "detections.parquet")]
    if fit:
        stages.append(("fit", res / "trajectory.csv"))
    for stage, output in stages:
        if redo or not output.is_file() or "synth" in timings:
            extra = ["--no-mcmc"] if stage == "fit" else []
            timings[stage] = fbtrack(stage, str(exp), *extra)
    return timings


def between_box_keyframes(track: BoxTrack) -> BoxTrack:
    """The track with in-between frames kept only between two box keyframes.

    Before an ``outside`` keyframe CVAT holds the earlier box (its ``TrackManager``), so those
    frames say where the sample was up to ten frames earlier; here they are marked outside.
    (The reader interpolates them towards the outside keyframe's meaningless (0, 0) box
    instead, which is reported; either way they are not annotations.)
    """
    outside = track.outside.copy()
    keys = np.flatnonzero(track.keyframe)
    for a, b in zip(keys[:-1], keys[1:], strict=True):
        if track.outside[b]:
            outside[a + 1:b] = True
    last = keys[-1] if keys.size else -1
    outside[last + 1:] = True  # the last box held to the end of the video
    return replace(track, outside=outside)


def annotation_reference(folder: Path, keyframes_only: bool) -> pd.DataFrame:
    """The annotated boxes' centres per camera and frame (visible entries only: a CVAT
    ``outside`` keyframe also just closes a labelled stretch, so it does not say the sample was
    out of view)."""
    tracks = []
    for cam in CAMERAS:
        path = folder / "annotations" / f"{cam}.xml"
        if path.is_file():
            tracks += [between_box_keyframes(t) for t in read_cvat_video_xml(path, camera=cam)]
    ref = reference_from_tracks(tracks)
    if keyframes_only:
        ref = ref[ref["keyframe"].astype(bool)]
    return ref[ref["visible"].astype(bool)].reset_index(drop=True)


def views_per_time(det: pd.DataFrame) -> pd.Series:
    """Number of cameras with a detection, per (rounded) time."""
    seen = det.assign(seen=np.isfinite(det["u_raw"].to_numpy(float)),
                      key=np.round(det["time"].to_numpy(float), 6))
    return seen.groupby("key")["seen"].sum()


def rms_mm(err: pd.DataFrame) -> dict[str, float]:
    """x, y, z RMS (mm) from :func:`fbtrack.baseline.baseline_errors`."""
    e = err.set_index("quantity") if "quantity" in err.columns else err
    return {a: 1000 * float(e.loc[a, "rms"]) for a in "xyz"}


def evaluate(folder: Path, keyframes_only: bool, fit: bool) -> tuple[dict, pd.DataFrame]:
    """Every comparison of one processed run: scalar results and the matched 2D errors."""
    det = read_table(folder / "results" / "detections.parquet")
    det = det.drop_duplicates(["camera", "frame"])
    truth_ref = reference_from_truth(folder / "truth")
    t_max = float(det["time"].max())
    truth_ref = truth_ref[(truth_ref["time"] >= -1e-9) & (truth_ref["time"] <= t_max + 1e-6)]
    sizes = sample_size_from_reference(_truth_boxes(folder))
    out: dict = {"sample_size_px": sizes}
    vs_truth = compare_detections(det, truth_ref, sizes)
    # No detection may be reported in a frame the detector itself flagged occluded.
    occl = det["occluded"].astype(bool) & np.isfinite(det["u_raw"].to_numpy(float))
    out["detections_in_occluded_frames"] = int(occl.sum())
    ann = annotation_reference(folder, keyframes_only)
    vs_ann = compare_detections(det, ann, sizes)
    # The annotators' own accuracy: annotations taken as detections, scored against the truth
    # on the annotated frames.
    ann_det = ann.rename(columns={"u": "u_raw", "v": "v_raw"})[["camera", "frame", "u_raw",
                                                                 "v_raw"]]
    truth_on_ann = truth_ref.merge(ann[["camera", "frame"]], on=["camera", "frame"])
    ann_vs_truth = compare_detections(ann_det, truth_on_ann, sizes)
    for name, table in (("vs_truth", vs_truth), ("vs_annotations", vs_ann),
                        ("annotations_vs_truth", ann_vs_truth)):
        out[name] = {cam: {k: float(v) for k, v in row.items()} for cam, row in
                     table[["error_median_px", "error_p95_px", "miss_rate", "false_rate",
                            "false_per_visible", "n_reference"]].iterrows()}
    m_truth = match_detections(det, truth_ref, sizes).assign(reference="truth")
    m_ann = match_detections(det, ann, sizes).assign(reference="annotations")
    matched = pd.concat([m_truth, m_ann], ignore_index=True)

    # Paper-style validation in 3D: annotations -> the paper's reconstruction -> vs truth.
    cams = dict(read_calibration(folder / "results" / "calibration.json").cameras)
    frames = pd.read_csv(folder / "truth" / "frames.csv")
    times = det[["camera", "frame", "time"]]
    # In 3D, the dense track CVAT exports (keyframes plus its interpolation), as the paper
    # used its annotated frames: keyframes alone rarely coincide in two views of a short run.
    dense = annotation_reference(folder, keyframes_only=False)
    ann_t = dense.merge(times, on=["camera", "frame"], how="inner")
    ann_t = ann_t.rename(columns={"u": "u_raw", "v": "v_raw"})
    base_ann = reconstruct_baseline(ann_t[["camera", "frame", "time", "u_raw", "v_raw"]], cams)
    base_det = reconstruct_baseline(det, cams)
    err = {"annotations_baseline": rms_mm(baseline_errors(base_ann, frames))}
    # The detector through the same reconstruction, on the annotated scene frames and on all.
    on_ann = base_det[np.isin(np.round(base_det["time"], 6),
                              np.round(base_ann.dropna(subset=["x"])["time"], 6))]
    err["detections_baseline_annotated_frames"] = rms_mm(baseline_errors(on_ann, frames))
    err["detections_baseline"] = rms_mm(baseline_errors(base_det, frames))
    err["n_annotated_3d_frames"] = int(base_ann["x"].notna().sum())
    if fit and (folder / "results" / "trajectory.csv").is_file():
        traj = pd.read_csv(folder / "results" / "trajectory.csv")
        views = views_per_time(det)
        n = views.reindex(np.round(traj["time"].to_numpy(), 6), method="nearest").to_numpy()
        seen2 = traj[n >= 2]
        err["detections_fit"] = rms_mm(baseline_errors(seen2, frames))
        err["n_fit_frames"] = len(seen2)
    out["position_rms_mm"] = err
    return out, matched


def _truth_boxes(folder: Path) -> pd.DataFrame:
    """Truth rows with their boxes (for the sample size in px per camera)."""
    parts = []
    for cam in CAMERAS:
        path = folder / "truth" / f"{cam}.csv"
        if path.is_file():
            df = pd.read_csv(path, usecols=["frame", "visible", "xmin", "ymin", "xmax", "ymax"])
            parts.append(df.assign(camera=cam, visible=df["visible"].astype(bool)))
    return pd.concat(parts, ignore_index=True)


def summarise(results: list[dict], matched: pd.DataFrame) -> dict:
    """Per preset: pooled 2D errors per camera (truth, annotations) and 3D RMS over runs."""
    out = {}
    for preset in dict.fromkeys(r["preset"] for r in results):
        runs = [r for r in results if r["preset"] == preset and "error" not in r]
        if not runs:
            continue
        s: dict = {"runs": len(runs)}
        for ref in ("truth", "annotations"):
            m = matched[(matched["preset"] == preset) & (matched["reference"] == ref)]
            per = {}
            for cam, g in [*m.groupby("camera"), ("all", m)]:
                ok = g.loc[g["correct"], "error_px"].to_numpy(float)
                n_vis, n_det = int(g["visible"].sum()), int(g["detected"].sum())
                per[cam] = {
                    "error_median_px": float(np.median(ok)) if ok.size else float("nan"),
                    "error_p95_px": float(np.percentile(ok, 95)) if ok.size else float("nan"),
                    "miss_rate": float(g["missed"].sum() / n_vis) if n_vis else float("nan"),
                    "false_rate": float(g["false"].sum() / n_det) if n_det else float("nan"),
                    "false_per_visible": float(g["false"].sum() / n_vis) if n_vis else
                    float("nan"),
                    "n_visible": n_vis}
            s[f"vs_{ref}"] = per
        s["annotations_vs_truth_median_px"] = {
            cam: float(np.nanmedian([r["annotations_vs_truth"].get(cam, {}).get(
                "error_median_px", np.nan) for r in runs])) for cam in (*CAMERAS, "all")}
        keys = [k for k in runs[0]["position_rms_mm"] if isinstance(
            runs[0]["position_rms_mm"][k], dict)]
        s["position_rms_mm"] = {
            k: {a: float(np.sqrt(np.mean([r["position_rms_mm"][k][a] ** 2 for r in runs
                                          if k in r["position_rms_mm"]]))) for a in "xyz"}
            for k in keys}
        s["detections_in_occluded_frames"] = int(sum(r["detections_in_occluded_frames"]
                                                     for r in runs))
        out[preset] = s
    return out


def plot(summary: dict, matched: pd.DataFrame, path: Path, title: str) -> None:
    """Centre-error distributions per camera, miss / false rates, and the 3D validation."""
    from matplotlib.figure import Figure

    presets = [p for p in summary if isinstance(summary[p], dict) and "vs_truth" in summary[p]]
    fig = Figure(figsize=(14, 9), constrained_layout=True)
    (ax1, ax2), (ax3, ax4) = fig.subplots(2, 2)
    for i, preset in enumerate(presets):
        for j, cam in enumerate(CAMERAS):
            for ref, ls in (("truth", "-"), ("annotations", ":")):
                g = matched[(matched["preset"] == preset) & (matched["camera"] == cam)
                            & (matched["reference"] == ref) & matched["correct"]]
                e = np.sort(g["error_px"].to_numpy(float))
                if e.size:
                    ax = ax1 if i == 0 else ax2
                    ax.plot(e, np.arange(1, e.size + 1) / e.size, ls=ls, color=f"C{j}",
                            label=f"{cam} vs {ref}")
        ax = ax1 if i == 0 else ax2
        ax.set(xscale="log", xlabel="centre error (px, distorted image)",
               ylabel="fraction of correct detections", title=f"{preset}: centre error CDF")
        ax.axvline(3, color="k", lw=0.6, ls="--")
        ax.axvline(10, color="k", lw=0.6, ls="--")
        ax.legend(fontsize=7)
        if i == 1:
            break
    x = np.arange(len(CAMERAS))
    w = 0.8 / max(1, 2 * len(presets))
    for i, preset in enumerate(presets):
        vt = summary[preset]["vs_truth"]
        ax3.bar(x + (2 * i) * w, [100 * vt[c]["miss_rate"] for c in CAMERAS], w,
                color=f"C{i}", label=f"{preset}: missed")
        ax3.bar(x + (2 * i + 1) * w, [100 * vt[c]["false_per_visible"] for c in CAMERAS], w,
                color=f"C{i}", alpha=0.45, hatch="//", label=f"{preset}: false")
    ax3.set(xticks=x + w * (len(presets) - 0.5), xticklabels=CAMERAS,
            ylabel="% of visible frames (vs truth)", title="misses and false detections")
    ax3.legend(fontsize=8)
    kinds = [("annotations_baseline", "annotations, paper's reconstruction"),
             ("detections_baseline_annotated_frames", "detector, paper's reconstruction"),
             ("detections_fit", "detector, fbtrack smoother")]
    x = np.arange(3)
    w = 0.8 / (len(kinds) * max(1, len(presets)))
    k = 0
    for i, preset in enumerate(presets):
        pr = summary[preset]["position_rms_mm"]
        for j, (key, label) in enumerate(kinds):
            if key in pr:
                ax4.bar(x + k * w, [pr[key][a] for a in "xyz"], w, color=f"C{j}",
                        alpha=1.0 if i == 0 else 0.5, label=f"{preset}: {label}")
            k += 1
    for val, a in zip((23, 12, 36), range(3), strict=True):
        ax4.plot([a - 0.05, a + 0.85], [val, val], color="k", ls="--", lw=0.8,
                 label="paper's reported error" if a == 0 else None)
    ax4.set(xticks=x + 0.4 - w / 2, xticklabels=["x", "y", "z"], ylabel="3D RMS error (mm)",
            title="paper-style validation: 3D position against the truth")
    ax4.legend(fontsize=7)
    fig.suptitle(title)
    fig.savefig(path, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--presets", default="standard,hard")
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--scale", type=float, default=0.5)
    ap.add_argument("--no-fit", action="store_true", help="skip the smoother")
    ap.add_argument("--interpolated", action="store_true",
                    help="score against CVAT's interpolated boxes too, not only keyframes")
    ap.add_argument("--redo", action="store_true", help="re-render and re-run every stage")
    ap.add_argument("--runs-dir", type=Path, default=None,
                    help="where the rendered runs live (default OUT/runs; reused if present)")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "output")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    runs_dir = args.runs_dir or args.out / "runs"
    presets = [p.strip() for p in args.presets.split(",") if p.strip()]
    t0 = time.perf_counter()
    results, matched = [], []
    for preset in presets:
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            folder = runs_dir / f"{preset}_{seed}"
            row: dict = {"preset": preset, "seed": seed, "folder": str(folder)}
            try:
                row["timings_s"] = process(folder, preset, seed, args.seconds, args.scale,
                                           not args.no_fit, args.redo)
                res, m = evaluate(folder, not args.interpolated, not args.no_fit)
                row |= res
                matched.append(m.assign(preset=preset, seed=seed))
            except Exception as exc:  # a failed stage is a result of the study: keep going
                row["error"] = f"{type(exc).__name__}: {exc}"
            results.append(row)
            brief = {"preset": preset, "seed": seed, **{k: row[k] for k in ("timings_s",
                     "error") if k in row}}
            if "vs_truth" in row:
                brief["vs_truth_all"] = row["vs_truth"]["all"]
                brief["position_rms_mm"] = row["position_rms_mm"]
            print(json.dumps(brief), file=sys.stderr, flush=True)
    matched_df = pd.concat(matched, ignore_index=True) if matched else pd.DataFrame()
    summary = {"presets": presets, "seeds": args.seeds, "first_seed": args.first_seed,
               "seconds": args.seconds, "scale": args.scale,
               "annotations": "interpolated + keyframes" if args.interpolated else "keyframes",
               **(summarise(results, matched_df) if len(matched_df) else {}),
               "failed_runs": [{k: r[k] for k in ("preset", "seed", "error")} for r in results
                               if "error" in r],
               "runtime_s": time.perf_counter() - t0}
    (args.out / "per_run.json").write_text(json.dumps(results, indent=1, default=float))
    tmp = args.out / "summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=1, default=float))
    tmp.replace(args.out / "summary.json")
    print(json.dumps(summary, indent=1, default=float))
    if len(matched_df):
        plot(summary, matched_df, args.out / "validation.png",
             f"Detector on rendered twin runs ({args.seeds} seeds x {args.seconds:g} s, "
             f"scale {args.scale:g})")


if __name__ == "__main__":
    main()
