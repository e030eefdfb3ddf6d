"""Fourth pass: ``fbtrack compare EXP --model 6dof`` (the detections through the cameras, the
orientation-blind search over a growing horizon) with the burning phases fitted beside the
coefficients (started at the 3-DOF fit's), on a rendered seed of ``run.py --third``; scored
against the truth: the coefficients (``run.TRUE``) and the burning law's phases, and the chi^2
of the truth itself (its model, true air, true state) on the same pixel residuals.

    python experiments/transport_6dof_twin/fourth.py --seeds 2 1 3 >> fourth.jsonl
    python experiments/transport_6dof_twin/fourth.py --table fourth.jsonl
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))


def truth_chi2(folder: Path, seed: int, pixels) -> tuple[float, dict]:
    """chi^2 of the truth (its model, air and state at the data's first time) on ``pixels``,
    and the truth's burning phases."""
    from run import render

    from fbtrack.transport import simulate
    from fbtrack.transport.fit6dof import burn_values

    truth = render(folder, seed, 5.0)
    res = truth["result"]
    ts, ys = np.asarray(res.ts), np.asarray(res.ys)
    k0 = int(np.argmin(np.abs(ts - pixels.times[0])))
    # The truth's save time nearest the data's first may round a hair after it.
    pos = simulate(truth["model"], ys[k0], pixels.times, truth["air"], solver="rk4",
                   dt=0.004, t0=min(float(ts[k0]), float(pixels.times[0]))).position
    z = pixels.whitened_residuals(np.asarray(pos))
    return float(np.sum(z * z)), burn_values(truth["model"])


#: The coefficient starts (factors on the built-in slab's cm1 0.10, damping_cd 1.2).
GUESS_FACTORS = ((), (("cm1", 3.0), ("damping_cd", 10.0)))


def fourth(seed: int, work: Path, stride: int, n_orientations: int, n_guesses: int = 2,
           out_name: str = "compare_6dof_burn", defaults: bool = False,
           reuse: bool = False) -> dict:
    import pandas as pd
    from run import TRUE

    from fbtrack.compare import SearchSettings, compare_transport_model
    from fbtrack.io.calibration import read_calibration
    from fbtrack.transport.fit6dof import PixelData

    folder = work / f"s{seed}"
    exp = folder / "experiment.toml"
    t = time.perf_counter()
    # defaults: compare's own SearchSettings (whatever they are now), else the ones named here.
    search = (SearchSettings(n_orientations=n_orientations) if defaults else
              SearchSettings(n_orientations=n_orientations, free_burning=True,
                             guess_factors=GUESS_FACTORS[:n_guesses]))
    wall = None     # reuse: compare's report already there (its time not recorded here)
    if not (reuse and (folder / out_name / "transport_fit_6dof.json").is_file()):
        compare_transport_model(exp, "6dof", out_dir=folder / out_name, stride=stride,
                                search=search)
        wall = time.perf_counter() - t
    rep = json.loads((folder / out_name / "transport_fit_6dof.json").read_text())
    verdict_file = folder / out_name / "model_comparison_verdict.txt"
    res = folder / "results"
    traj = pd.read_csv(res / "trajectory.csv")
    traj = traj[traj["time"] >= 0.0].reset_index(drop=True)
    pix = PixelData.from_detections(pd.read_csv(res / "detections.csv"),
                                    read_calibration(res / "calibration.json"),
                                    t_min=float(traj["time"].iloc[0]), path=traj,
                                    stride=stride, stated_sd=True)
    chi2_truth, burn_true = truth_chi2(folder, seed, pix)
    truth = TRUE | burn_true
    out = {"seed": seed, "stride": stride, "n_orientations": n_orientations,
           "n_guesses": n_guesses, "fit_s": wall,
           "chi2": rep["chi2"], "n_data": rep["n_data"], "chi2_truth": chi2_truth,
           "converged": rep["converged"], "verdict_6dof": rep["verdict"],
           "verdict_line": verdict_file.read_text().strip() if verdict_file.is_file() else None,
           "kept_coefficients": [k["coefficients"] for k in rep["search"]["kept_starts"]],
           "kept_chi2": [k["chi2"] for k in rep["search"]["kept_starts"]],
           "warnings": rep["warnings"]}
    for name, c in rep["coefficients"].items():
        out[name] = {"est": c["value"], "lo90": c["lo90"], "hi90": c["hi90"],
                     "true": truth[name], "in90": bool(c["lo90"] <= truth[name] <= c["hi90"])}
    return out


def table(rows: list[dict]) -> str:
    names = ("ca0", "cn90", "cm1", "damping_cd", "t_flame_out", "t_burnout", "char_fraction",
             "ash_fraction")
    lines = ["| seed | " + " | ".join(names) + " | inside (coef.) | chi2 / n (truth's) |",
             "|---" * (len(names) + 3) + "|"]
    for r in rows:
        cells = [f"{r[n]['est']:.3g} [{r[n]['lo90']:.3g}, {r[n]['hi90']:.3g}] ({r[n]['true']:.3g})"
                 + ("" if r[n]["in90"] else " **out**") for n in names if n in r]
        inside = sum(r[n]["in90"] for n in names[:4])
        lines.append(f"| {r['seed']} | " + " | ".join(cells) + f" | {inside}/4 | "
                     f"{r['chi2']:.0f} / {r['n_data']} ({r['chi2_truth']:.0f}) |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[2, 1, 3])
    p.add_argument("--stride", type=int, default=3)
    p.add_argument("--orientations", type=int, default=12)
    p.add_argument("--guesses", type=int, default=2, help="coefficient starts (1 or 2)")
    p.add_argument("--work", type=Path, default=Path("/tmp/transport_6dof_twin3"))
    p.add_argument("--out-name", default="compare_6dof_burn", help="compare's folder per seed")
    p.add_argument("--defaults", action="store_true", help="compare's default SearchSettings")
    p.add_argument("--reuse", action="store_true", help="score an existing report, no fit")
    p.add_argument("--table", default=None, help="fourth-pass JSONL -> markdown table, and stop")
    a = p.parse_args(argv)
    warnings.filterwarnings("ignore")
    if a.table:
        print(table([json.loads(line) for line in open(a.table) if line.strip()]))
        return 0
    for seed in a.seeds:
        print(json.dumps(fourth(seed, a.work, a.stride, a.orientations, a.guesses, a.out_name,
                                a.defaults, a.reuse)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
