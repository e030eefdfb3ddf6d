"""End to end on a held-out appearance (issue 12's must-show): rendered twin video, the real
detector, the Laplace fit, scored against the truth during flaming and during glowing apart.

Question: with the brand drawn in an appearance the detector was not tuned on (the held-out
``plume``) beside the twin's own (``twin``), what are the 3D position bias and RMS per axis, the
90 % coverage of x, y, z, v_x, v_y, v_z, each during flaming and during glowing, and each side
view's 2D median error against the body's centre?

Method: per appearance and seed, ``fbtrack synth OUT --preset standard --seconds 8 --scale 0.5
--seed S --appearance A``; the oracle calibration and sync from ``truth/``
(:func:`fbtrack.synth.experiment.write_oracle_inputs`, as ``experiments/detector_validation/
fullres.py``); ``fbtrack detect``; :func:`fbtrack.estimate.fit_experiment` with ``mcmc=False``
(Laplace intervals). 3D: the trajectory against ``truth/frames.csv`` (nearest time within 2 ms)
on frames that two or more cameras see, counted ``true`` as ``experiments/estimator_end_to_end``
does (a detection counts as a view only where that camera's truth has the brand in view); the
phase of a frame is the truth's (``truth/frames.csv`` ``phase``). 2D: per camera, every detection
in a frame where the truth has the body's centre in view (``truth/<camera>.csv`` ``u, v``,
``visible``), its distance from the truth; the median over all of them (``median_px``), the
median over those within one sample size (the truth box's median side) (``median_near_px``),
the count farther (``far``: another blob tracked) and of visible frames without a detection
(``missed``), per phase of ``truth/<camera>.csv``.

Run: ``python experiments/appearance_end_to_end/run.py [--appearances twin plume] [--seeds 901
902 903 904 905] [--work /tmp/appearance_end_to_end] [--results DIR]``. Renders live under
``--work``; every stage is skipped where its output exists (render: ``experiment.toml``; detect:
``results/detections.csv``; fit: ``results/trajectory.csv``; score: the run's line in
``results.jsonl``), so an interrupted run resumes. Writes one JSON line per run to
``DIR/results.jsonl`` (default: beside this script), the pooled summary to ``DIR/summary.json``
and prints a markdown table (held-out appearance last).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

HERE = Path(__file__).resolve().parent
CAMERAS = ("front", "left", "top")
SIDES = ("front", "left")
PHASES = ("flaming", "glowing")
AXES = ("x", "y", "z")
COVERED = ("x", "y", "z", "vx", "vy", "vz")
#: The held-out appearance of a run (``--held-out``; reported last and marked). ``plume`` was the
#: first report's (seeds 901-905); it has since been tuned on (``tuning/``), so it is not
#: held out any more.
HELD_OUT: str | None = None
# issue 12's must-show targets
TARGET_2D_PX = 3.0
TARGET_Z_BIAS_MM = 3.0
TARGET_RMS_MM = 6.0
TARGET_COVER = (0.80, 0.98)


def fbtrack_cli() -> list[str]:
    exe = Path(sys.executable).with_name("fbtrack")
    return [str(exe)] if exe.is_file() else ["fbtrack"]


def render(folder: Path, appearance: str, seed: int, seconds: float,
           cache: Path | None = None, preset: str = "standard") -> float:
    """Render the run into ``folder`` (skipped where it exists); with ``cache``, render once
    into ``cache/<folder name>`` and copy that (without results) into ``folder``, so runs of
    two detector versions share one rendering."""
    if (folder / "experiment.toml").is_file() and (folder / "truth" / "frames.csv").is_file():
        return 0.0
    if cache is not None:
        t_r = render(cache / folder.name, appearance, seed, seconds, preset=preset)
        shutil.copytree(cache / folder.name, folder, dirs_exist_ok=True,
                        ignore=shutil.ignore_patterns("results"))
        return t_r
    t = time.perf_counter()
    subprocess.run(fbtrack_cli() + ["synth", str(folder), "--preset", preset,
                                    "--seconds", str(seconds), "--scale", "0.5",
                                    "--seed", str(seed), "--appearance", appearance,
                                    "--overwrite", "-q"], check=True)
    return time.perf_counter() - t


def detect(folder: Path, pose_sd: tuple[float, float] | None = None,
           pose_error_seed: int | None = None) -> float:
    from fbtrack.synth.experiment import write_oracle_inputs

    if (folder / "results" / "detections.csv").is_file():
        return 0.0
    write_oracle_inputs(folder, pose_sd, pose_error_seed)
    shutil.rmtree(folder / "results" / ".detect_chunks", ignore_errors=True)
    t = time.perf_counter()
    subprocess.run(fbtrack_cli() + ["detect", str(folder / "experiment.toml"), "-q"],
                   check=True)
    return time.perf_counter() - t


def oracle_pose_sd(folder: Path, pose_sd: tuple[float, float] | None,
                   pose_error_seed: int | None = None) -> None:
    """Rewrite the oracle calibration where it states another pose sd than ``pose_sd``
    (rad, m; None: the survey-like default) and drop the fit made with it (the detections do
    not use the stated sd)."""
    from fbtrack.io.calibration import Calibration
    from fbtrack.synth.experiment import write_oracle_inputs

    want = Calibration.from_rig.__defaults__ if pose_sd is None else pose_sd
    cams = json.loads((folder / "results" / "calibration.json").read_text())["cameras"]
    cov = np.asarray(next(iter(cams.values()))["pose_cov"])
    if np.allclose(np.sqrt(np.diag(cov))[[0, 3]], want, rtol=1e-6, atol=0):
        return
    write_oracle_inputs(folder, pose_sd, pose_error_seed)
    (folder / "results" / "trajectory.csv").unlink(missing_ok=True)


def fit(folder: Path, error_model: str = "white") -> float:
    from fbtrack.estimate import fit_experiment

    out = folder / "results" / "trajectory.csv"
    if out.is_file() and out.stat().st_mtime >= (folder / "results" /
                                                 "detections.csv").stat().st_mtime:
        return 0.0
    t = time.perf_counter()
    fit_experiment(folder / "experiment.toml", mcmc=False, progress=False,
                   **({} if error_model == "white" else {"error_model": error_model}))
    return time.perf_counter() - t


def true_views(det: pd.DataFrame, folder: Path) -> pd.Series:
    """Cameras per time with a detection where that camera's truth has the brand in view (times
    rounded to 1 us: the cameras' time stamps of one instant differ in the last bits)."""
    good = det[np.isfinite(det["u_raw"])]
    keep = []
    for cam, sub in good.groupby("camera"):
        vis = pd.read_csv(folder / "truth" / f"{cam}.csv").set_index("frame")["visible"]
        ok = vis.reindex(sub["frame"]).fillna(False).astype(bool).to_numpy()
        keep.append(sub[ok])
    good = pd.concat(keep)
    return good.groupby(good["time"].round(6))["camera"].nunique()


def scored_frames(folder: Path, det: pd.DataFrame) -> pd.DataFrame:
    """The trajectory merged with the truth, with ``views``: the ``true`` view count."""
    tab = pd.read_csv(folder / "results" / "trajectory.csv")
    truth = pd.read_csv(folder / "truth" / "frames.csv")
    m = pd.merge_asof(tab.sort_values("time"), truth.sort_values("time"), on="time",
                      suffixes=("", "_true"), direction="nearest", tolerance=2e-3)
    m = m.dropna(subset=["x", "x_true"])
    views = true_views(det, folder)
    n = views.reindex(m["time"].to_numpy(), method="nearest", tolerance=2e-3).fillna(0)
    return m.assign(views=n.to_numpy())


def stats_3d(m: pd.DataFrame) -> dict:
    out: dict = {"frames": int(len(m))}
    if not len(m):
        return out
    for q in AXES:
        err = (m[q] - m[f"{q}_true"]).to_numpy(float) * 1000.0
        out[f"{q}_bias_mm"] = round(float(err.mean()), 2)
        out[f"{q}_rms_mm"] = round(float(np.sqrt(np.mean(err ** 2))), 2)
    for q in COVERED:
        inside = (m[f"{q}_lo90"] <= m[f"{q}_true"]) & (m[f"{q}_true"] <= m[f"{q}_hi90"])
        out[f"{q}_cover90"] = round(float(inside.mean()), 3)
    return out


def phase_stats(m: pd.DataFrame) -> dict:
    return {"all": stats_3d(m), **{p: stats_3d(m[m.phase == p]) for p in PHASES}}


def errors_2d(folder: Path, det: pd.DataFrame) -> pd.DataFrame:
    """One row per detection in a frame where the truth has the body's centre in view, and one
    (err NaN) per such frame without a detection: camera, phase, err (px), far (> 1 size)."""
    rows = []
    for cam in CAMERAS:
        tr = pd.read_csv(folder / "truth" / f"{cam}.csv")
        size = float(np.nanmedian(np.maximum(tr.xmax - tr.xmin, tr.ymax - tr.ymin)))
        d = det[(det.camera == cam) & np.isfinite(det.u_raw)][["frame", "u_raw", "v_raw"]]
        d = d.drop_duplicates("frame")
        m = tr[tr.visible.astype(bool)].merge(d, on="frame", how="left")
        err = np.hypot(m.u_raw - m.u, m.v_raw - m.v).to_numpy(float)
        rows.append(pd.DataFrame({"camera": cam, "phase": m.phase.to_numpy(), "err": err,
                                  "far": err > size, "size_px": size}))
    return pd.concat(rows, ignore_index=True)


def stats_2d(e: pd.DataFrame) -> dict:
    found = e[np.isfinite(e.err)]
    near = found[~found.far]
    return {"visible": int(len(e)), "detected": int(len(found)), "far": int(found.far.sum()),
            "missed": int(len(e) - len(found)),
            "median_px": round(float(found.err.median()), 2) if len(found) else None,
            "median_near_px": round(float(near.err.median()), 2) if len(near) else None,
            "p95_near_px": round(float(np.percentile(near.err, 95)), 2) if len(near) else None}


def score(folder: Path, appearance: str, seed: int) -> tuple[dict, pd.DataFrame, pd.DataFrame]:
    det = pd.read_csv(folder / "results" / "detections.csv")
    m = scored_frames(folder, det)
    e = errors_2d(folder, det)
    row: dict = {"appearance": appearance, "seed": seed, "held_out": appearance == HELD_OUT,
                 "truth_phase_frames": {p: int(k) for p, k in pd.read_csv(
                     folder / "truth" / "frames.csv").phase.value_counts().items()},
                 "3d": phase_stats(m[m.views >= 2]),
                 "3d_any_view": phase_stats(m[m.views >= 1]), "2d": {}}
    for cam in CAMERAS:
        ec = e[e.camera == cam]
        row["2d"][cam] = {"all": stats_2d(ec), **{p: stats_2d(ec[ec.phase == p])
                                                   for p in PHASES}}
    keep = ["time", "phase", "views"] + [f"{q}{s}" for q in COVERED for s in ("", "_lo90", "_hi90",
                                                                      "_true")]
    return row, m[keep].assign(seed=seed), e.assign(seed=seed)


def summarise(appearance: str, frames: list[pd.DataFrame], errs: list[pd.DataFrame]) -> dict:
    """Pooled over seeds: every scored frame and every 2D error of the appearance's runs."""
    m = pd.concat(frames, ignore_index=True)
    e = pd.concat(errs, ignore_index=True)
    out: dict = {"appearance": appearance, "held_out": appearance == HELD_OUT,
                 "seeds": sorted(int(s) for s in m.seed.unique()),
                 "3d": phase_stats(m[m.views >= 2]),
                 "3d_any_view": phase_stats(m[m.views >= 1]), "2d": {}}
    for cam in CAMERAS:
        ec = e[e.camera == cam]
        out["2d"][cam] = {"all": stats_2d(ec), **{p: stats_2d(ec[ec.phase == p])
                                                   for p in PHASES}}
    return out


def fmt(v) -> str:
    return "-" if v is None or (isinstance(v, float) and not np.isfinite(v)) else f"{v}"


def table(summary: list[dict], key: str = "3d") -> str:
    views = ">= 2 views" if key == "3d" else ">= 1 view"
    head = (f"| appearance | phase | frames {views} | bias x / y / z mm | RMS x / y / z mm | "
            "90 % cover x / y / z | 90 % cover vx / vy / vz | 2D median front / left px "
            "(within 1 size) | far / missed front, left |")
    lines = [head, "|" + "---|" * 9]
    for s in summary:
        name = f"**{s['appearance']} (held out)**" if s["held_out"] else s["appearance"]
        for p in (*PHASES, "all"):
            a = s[key][p]
            g = {c: s["2d"][c][p] for c in SIDES}
            trip = lambda k, a=a: " / ".join(fmt(a.get(f"{q}{k}")) for q in AXES)  # noqa: E731
            vel = " / ".join(fmt(a.get(f"v{q}_cover90")) for q in AXES)
            med = " / ".join(f"{fmt(g[c]['median_px'])} ({fmt(g[c]['median_near_px'])})"
                             for c in SIDES)
            fm = ", ".join(f"{g[c]['far']}/{g[c]['missed']} of {g[c]['visible']}" for c in SIDES)
            lines.append(f"| {name} | {p} | {a['frames']} | {trip('_bias_mm')} | "
                         f"{trip('_rms_mm')} | {trip('_cover90')} | {vel} | {med} | {fm} |")
    return "\n".join(lines)


def checks(s: dict) -> dict:
    """Issue 12's must-show targets, per phase: True met, False missed, None no frames."""
    out = {}
    for p in PHASES:
        a = s["3d"][p]
        c: dict = {}
        for cam in SIDES:
            med = s["2d"][cam][p]["median_px"]
            c[f"2d_{cam}"] = None if med is None else med <= TARGET_2D_PX
        if a["frames"]:
            c["z_bias"] = abs(a["z_bias_mm"]) <= TARGET_Z_BIAS_MM
            c["rms"] = all(a[f"{q}_rms_mm"] <= TARGET_RMS_MM for q in AXES)
            c["cover"] = all(TARGET_COVER[0] <= a[f"{q}_cover90"] <= TARGET_COVER[1]
                             for q in COVERED)
        out[p] = c
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--appearances", nargs="+", default=["twin", "plume"])
    ap.add_argument("--held-out", default=None,
                    help="the appearance held out of all tuning: reported last and marked")
    ap.add_argument("--seeds", type=int, nargs="+", default=[901, 902, 903, 904, 905])
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--work", type=Path, default=Path("/tmp/appearance_end_to_end"))
    ap.add_argument("--results", type=Path, default=HERE)
    ap.add_argument("--render-cache", type=Path, default=None,
                    help="render each run once here and copy it into --work (two detector "
                         "versions on one rendering)")
    ap.add_argument("--preset", default="standard", help="the twin's preset (standard, hard)")
    ap.add_argument("--error-model", default="white", choices=("white", "ar1"),
                    help="the fit's pixel-error model ([estimate] error_model)")
    ap.add_argument("--oracle-pose-sd", type=float, nargs=2, default=None,
                    metavar=("DEG", "M"),
                    help="the pose 1-sigma (rotation deg, translation m) the oracle calibration "
                         "states for its exact poses; default: the survey-like 0.2 deg and "
                         "5 mm of Calibration.from_rig, which the intervals then carry although "
                         "the poses are exact (reports up to 2026-12-25 used it)")
    ap.add_argument("--oracle-pose-draw", action="store_true",
                    help="the oracle calibration's poses off by a draw (seeded by the run's "
                         "seed) from the covariance it states, as a survey's are, instead of "
                         "exact (write_oracle_inputs(pose_error_seed)); use a --work folder of "
                         "its own")
    a = ap.parse_args()
    pose_sd = None if a.oracle_pose_sd is None else (np.deg2rad(a.oracle_pose_sd[0]),
                                                     a.oracle_pose_sd[1])
    global HELD_OUT
    HELD_OUT = a.held_out
    warnings.filterwarnings("ignore")
    apps = [x for x in a.appearances if x != HELD_OUT] + \
        [x for x in a.appearances if x == HELD_OUT]          # held out last
    a.work.mkdir(parents=True, exist_ok=True)
    a.results.mkdir(parents=True, exist_ok=True)
    jsonl = a.results / "results.jsonl"
    done = {}
    if jsonl.is_file():
        for line in jsonl.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                done[(r["appearance"], r["seed"], r.get("seconds", a.seconds))] = r
    summary = []
    for app in apps:
        frames, errs = [], []
        for seed in a.seeds:
            tag = "" if a.preset == "standard" else f"_{a.preset}"
            folder = a.work / f"{app}{tag}_s{seed}"
            t_r = render(folder, app, seed, a.seconds, a.render_cache, a.preset)
            draw = seed if a.oracle_pose_draw else None
            t_d = detect(folder, pose_sd, draw)
            oracle_pose_sd(folder, pose_sd, draw)
            t_f = fit(folder, a.error_model)
            row, m, e = score(folder, app, seed)
            frames.append(m)
            errs.append(e)
            if (app, seed, a.seconds) not in done:
                row = {**row, "seconds": a.seconds, "preset": a.preset, "scale": 0.5,
                       "error_model": a.error_model, "oracle_pose_sd": a.oracle_pose_sd,
                       "oracle_pose_draw": a.oracle_pose_draw,
                       "wall_s": {"render": round(t_r, 1), "detect": round(t_d, 1),
                                  "fit": round(t_f, 1)}}
                with jsonl.open("a") as f:
                    f.write(json.dumps(row) + "\n")
                done[(app, seed, a.seconds)] = row
                print(json.dumps(row), flush=True)
        s = summarise(app, frames, errs)
        s["targets_met"] = checks(s)
        summary.append(s)
    result = {"preset": a.preset, "scale": 0.5, "error_model": a.error_model,
              "oracle_pose_sd": a.oracle_pose_sd, "oracle_pose_draw": a.oracle_pose_draw,
              "seconds": a.seconds, "seeds": a.seeds,
              "scoring": "true views >= 2; phase from truth/frames.csv", "held_out": HELD_OUT,
              "targets": {"side_2d_median_px": TARGET_2D_PX, "abs_z_bias_mm": TARGET_Z_BIAS_MM,
                          "rms_mm_per_axis": TARGET_RMS_MM, "cover90": TARGET_COVER},
              "appearances": summary}
    (a.results / "summary.json").write_text(json.dumps(result, indent=1) + "\n")
    print(table(summary))
    print("\nThe same on every fitted frame (one true view or more; glowing is mostly the top "
          "camera's alone):\n")
    print(table(summary, "3d_any_view"))


if __name__ == "__main__":
    main()
