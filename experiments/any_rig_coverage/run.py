"""Coverage of g and positions on setups fbtrack was not built around: random rigs, no tunnel.

Per seed: a throw (:func:`fbtrack.estimate.simulate_throw.thrown_flight`, 1 s at 60 fps) in a
frame whose "down" is random (stated to the fit, as a lab states its frame), half of the seeds
with quadratic drag (``v_T`` 15-40 m/s: a ball, whose drag the ballistic model's white-noise
acceleration must absorb), seen by 2-6 cameras with free names (:func:`random_rig`), pixel
noise 0.5-3 px, a calibration whose pose errors are drawn from the covariance it states
(rotation 0.03-0.15 deg, centre 1-5 mm). Fitted with ``fbtrack.estimate.fit(..., tunnel=None)``
and emcee over the model's globals: ``model="ballistic"`` (g) for the throws without drag,
``"still_air_drag"`` (g and the drag coefficient k = g / v_T^2) for those with drag
(``--drag-model ballistic``: the ballistic model for every throw, the first study). Reported: the
fraction of seeds whose 90 % / 95 % g (and k, v_T) interval holds the truth, and of frames whose
90 % / 95 % position intervals hold the truth (per axis), overall and per class (no drag /
drag), with binomial standard errors.

Results are appended per seed to ``--log`` (default ``results.jsonl``; a rerun resumes where it
stopped; ``--reuse FILE`` takes the seeds of an earlier log fitted with the same model); the
summary is written to ``summary.json`` and a figure to ``coverage.png``.

    python experiments/any_rig_coverage/run.py --seeds 200
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from fbtrack.estimate import FitSettings, fit
from fbtrack.estimate.simulate import calibration_about_centres
from fbtrack.estimate.simulate_throw import (
    detections_from_rig,
    random_rig,
    rotated_frame,
    thrown_flight,
)

HERE = Path(__file__).resolve().parent


def one_seed(seed: int, drag_model: str = "still_air_drag") -> dict:
    """Draw, fit and score one setup (see the module docstring)."""
    rng = np.random.default_rng(10_000 + seed)
    drag = bool(seed % 2)
    v_T = float(rng.uniform(15.0, 40.0)) if drag else float("inf")
    n_cams = int(rng.integers(2, 7))
    pixel_sd = float(rng.uniform(0.5, 3.0))
    rot_sd = np.deg2rad(float(rng.uniform(0.03, 0.15)))
    centre_sd = float(rng.uniform(0.001, 0.005))
    throw = thrown_flight(seconds=1.0, fps=60.0, seed=seed, v_T=v_T,
                          speed=float(rng.uniform(3.0, 6.0)))
    cams = random_rig(throw, n_cams, seed=seed)
    throw, cams = rotated_frame(throw, cams, seed=seed)
    cal = calibration_about_centres(cams, rot_sd, centre_sd, seed)
    det = detections_from_rig(throw, cams, pixel_sd=pixel_sd, seed=seed)
    settings = FitSettings(gravity=tuple(throw.down), target_ess=600, min_steps=200,
                           max_seconds=30.0, seed=seed)
    model = drag_model if drag else "ballistic"
    t0 = time.perf_counter()
    res = fit(det, cal, None, model=model, settings=settings, progress=False,
              name=f"seed{seed}")
    seconds = time.perf_counter() - t0
    gl = res.globals.set_index("name")
    g = gl.loc["g"]
    extra = {}
    if "drag_k" in gl.index:  # still-air drag: the coefficient and v_T = sqrt(g / k)
        k, k_true = gl.loc["drag_k"], throw.g / v_T ** 2
        row0 = res.trajectory.iloc[0]
        extra = {"k_true": k_true, "k_median": float(k["median"]),
                 "k_in90": bool(k["q05"] <= k_true <= k["q95"]),
                 "k_in95": bool(k["q025"] <= k_true <= k["q975"]),
                 "v_T_median": float(row0["v_T"]),
                 "v_T_in90": bool(row0["v_T_lo90"] <= v_T <= row0["v_T_hi90"]),
                 "v_T_in95": bool(row0["v_T_lo95"] <= v_T <= row0["v_T_hi95"])}
    tr = res.trajectory
    idx = np.searchsorted(throw.times, tr["time"].to_numpy() - 1e-9)
    truth = throw.position[idx]
    cov = {}
    for k, a in enumerate("xyz"):
        for lev in (90, 95):
            inside = (tr[f"{a}_lo{lev}"] <= truth[:, k]) & (truth[:, k] <= tr[f"{a}_hi{lev}"])
            cov[f"{a}_{lev}"] = float(inside.mean())
    err = tr[["x", "y", "z"]].to_numpy() - truth
    return {"seed": seed, "drag": drag, "model": model, "v_T": v_T, "n_cameras": n_cams,
            "pixel_sd": pixel_sd, "g_true": throw.g, "g_median": float(g["median"]),
            "g_q05": float(g["q05"]), "g_q95": float(g["q95"]), "g_q025": float(g["q025"]),
            "g_q975": float(g["q975"]), "g_in90": bool(g["q05"] <= throw.g <= g["q95"]),
            "g_in95": bool(g["q025"] <= throw.g <= g["q975"]),
            "pos_rms_mm": (1e3 * np.sqrt(np.mean(err ** 2, axis=0))).tolist(),
            "coverage": cov, "noise_assumed": sorted(
                k for k, v in res.map_info["noise"]["status"].items() if v == "assumed"),
            "mcmc_converged": bool(res.diagnostics.get("converged", False)),
            "seconds": seconds, **extra}


def _rate(flags) -> dict:
    a = np.asarray(flags, float)
    p = float(a.mean()) if len(a) else float("nan")
    return {"rate": p, "se": float(np.sqrt(p * (1 - p) / max(len(a), 1))), "n": int(len(a))}


def summarise(rows: list[dict]) -> dict:
    """Coverage overall and per class (no drag / drag)."""
    out = {}
    for label, sel in (("all", rows), ("no_drag", [r for r in rows if not r["drag"]]),
                       ("drag", [r for r in rows if r["drag"]])):
        if not sel:
            continue
        d = {"g_90": _rate([r["g_in90"] for r in sel]), "g_95": _rate([r["g_in95"] for r in sel])}
        for key in ("k_in90", "k_in95", "v_T_in90", "v_T_in95"):
            flags = [r[key] for r in sel if key in r]
            if flags:
                d[key.replace("_in", "_")] = _rate(flags)
        d["models"] = sorted({r.get("model", "ballistic") for r in sel})
        for key in ("x_90", "y_90", "z_90", "x_95", "y_95", "z_95"):
            v = np.array([r["coverage"][key] for r in sel])
            d[f"pos_{key}"] = {"mean": float(v.mean()), "se": float(v.std() / np.sqrt(len(v)))}
        d["pos_rms_mm_median"] = np.median([r["pos_rms_mm"] for r in sel], axis=0).tolist()
        d["g_rel_err_rms"] = float(np.sqrt(np.mean([(r["g_median"] / r["g_true"] - 1) ** 2
                                                    for r in sel])))
        d["mcmc_converged"] = float(np.mean([r["mcmc_converged"] for r in sel]))
        out[label] = d
    return out


def figure(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    z = np.array([(r["g_median"] - r["g_true"]) / max(r["g_q95"] - r["g_q05"], 1e-12) * 3.29
                  for r in rows])
    ax[0].hist(z, bins=30, color="0.4")
    ax[0].set_xlabel("(g median - g true) / (90 % half-width / 1.645)")
    ax[0].set_ylabel("seeds")
    ax[0].set_title("g: normalised errors (a unit normal if calibrated)")
    for a in "xyz":
        v = [r["coverage"][f"{a}_90"] for r in rows]
        ax[1].hist(v, bins=20, range=(0, 1), alpha=0.5, label=a)
    ax[1].axvline(0.9, color="k", lw=1)
    ax[1].set_xlabel("per-seed 90 % position coverage")
    ax[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=200)
    p.add_argument("--first", type=int, default=0)
    p.add_argument("--out", type=Path, default=HERE)
    p.add_argument("--log", default="results.jsonl", help="per-seed results file (in --out)")
    p.add_argument("--drag-model", default="still_air_drag",
                   help="the model fitted to the throws with drag (default still_air_drag)")
    p.add_argument("--reuse", type=Path, default=None,
                   help="an earlier results file: its seeds fitted with the model this run "
                        "would use are taken as they are (the fits are deterministic)")
    a = p.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    log = a.out / a.log
    done = {}
    if log.is_file():
        for line in log.read_text().splitlines():
            r = json.loads(line)
            done[r["seed"]] = r
    if a.reuse is not None:
        for line in a.reuse.read_text().splitlines():
            r = json.loads(line)
            r.setdefault("model", "ballistic")  # logs before the model was recorded
            want = a.drag_model if r["drag"] else "ballistic"
            if r["seed"] not in done and r["model"] == want:
                done[r["seed"]] = r
                with log.open("a") as f:
                    f.write(json.dumps(r) + "\n")
    for seed in range(a.first, a.first + a.seeds):
        if seed in done:
            continue
        r = one_seed(seed, a.drag_model)
        done[seed] = r
        with log.open("a") as f:
            f.write(json.dumps(r) + "\n")
        print(f"seed {seed}: g {r['g_median']:.3f} [{r['g_q05']:.3f}, {r['g_q95']:.3f}] "
              f"true {r['g_true']:.3f}, {r['n_cameras']} cameras, {r['seconds']:.1f} s",
              file=sys.stderr, flush=True)
    rows = [done[s] for s in sorted(done) if a.first <= s < a.first + a.seeds]
    summary = summarise(rows)
    (a.out / "summary.json").write_text(json.dumps(summary, indent=1))
    figure(rows, a.out / "coverage.png")
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
