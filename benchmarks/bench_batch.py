"""Benchmark of a twin campaign under ``fbtrack batch`` (prints JSON): its wall time on 1 and on
2 Dask workers, their ratio, and the scheduler's overhead per task, in one run.

    python benchmarks/bench_batch.py [--days 3] [--brands 3] [--seconds 12] [--scale 0.5]
                                     [--workers 1 2] [--work /tmp/fbtrack_bench_batch]

The campaign (issue 15's must-show): ``--days`` days, each of ``--brands`` burning brands
(``fbtrack synth --preset standard``) and one reference ball (``--preset reference``) sharing
the day's air mapping (``--air-seed``), ``--seconds`` s at image scale ``--scale``; 3 x (3 + 1)
= 12 experiments by default. The videos are rendered once (under ``WORK/runs``, reused by later
calls); each worker count then runs the whole campaign from scratch (calibrate, sync, detect,
one fit per day with its reference run, the campaign table and page) on a fresh copy of the
rendered runs, through :func:`fbtrack.batch.run_campaign` on its own ``LocalCluster``
(``n_workers`` workers, the threads per worker :func:`fbtrack.batch.plan_cluster` gives).

Reported per worker count: the wall time (s), the tasks run, their summed task time, the
campaign table's rows (every experiment must be there), the failed experiments (none expected),
the load average before and after; and ``speedup`` = wall(1 worker) / wall(2 workers). The
scheduler's overhead per task is measured apart on the same cluster shape: ``--noop`` trivial
tasks (default 400) submitted and gathered, wall / tasks (Dask's own figure of merit), and, for
the campaign itself, (wall x workers - summed task time) / tasks: the time a worker was not
running a stage, per task (scheduling, transfers, waiting on a day's fit, the table and page).

Timings are wall-clock on whatever machine runs it; a shared machine's load average is in the
JSON: the ratio is meaningful only where the machine was otherwise idle.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path


def _fbtrack() -> list[str]:
    exe = Path(sys.executable).with_name("fbtrack")
    return [str(exe)] if exe.is_file() else [sys.executable, "-m", "fbtrack"]


def render_runs(runs: Path, days: int, brands: int, seconds: float, scale: float
                ) -> dict[str, dict[str, list[str]]]:
    """Render (where missing) the campaign's experiments; returns day -> {brands, reference}
    folder names under ``runs``. Brand seeds 4000 + 10 day + i, reference 5000 + day, air
    seed 4000 + day (one air mapping per day)."""
    plan: dict[str, dict[str, list[str]]] = {}
    for d in range(1, days + 1):
        names = {"brands": [f"d{d}_brand{i}" for i in range(1, brands + 1)],
                 "reference": [f"d{d}_ref"]}
        jobs = [(n, "standard", 4000 + 10 * d + i)
                for i, n in enumerate(names["brands"], start=1)]
        jobs.append((names["reference"][0], "reference", 5000 + d))
        for name, preset, seed in jobs:
            out = runs / name
            done = out / ".rendered"             # written after a render that finished
            if done.is_file():
                continue
            shutil.rmtree(out, ignore_errors=True)
            # Rendered in place: the experiment's name is its folder's.
            subprocess.run([*_fbtrack(), "synth", str(out), "--preset", preset, "--seconds",
                            str(seconds), "--scale", str(scale), "--seed", str(seed),
                            "--air-seed", str(4000 + d), "-q"], check=True,
                           stdout=subprocess.DEVNULL)   # stdout is the benchmark's JSON
            done.write_text("ok\n")
        plan[f"day{d}"] = names
    return plan


def write_campaign(folder: Path, plan: dict[str, dict[str, list[str]]]) -> Path:
    """The campaign file: one ``[[day]]`` per day, its brands and its reference run."""
    lines = ["[campaign]", 'name = "bench-batch"', 'results = "campaign"', 'fit = "day"',
             "mcmc = false", ""]
    for day, names in plan.items():
        exps = ", ".join(f'"runs/{n}"' for n in names["brands"])
        refs = ", ".join(f'"runs/{n}"' for n in names["reference"])
        lines += ["[[day]]", f'name = "{day}"', f"experiments = [{exps}]",
                  f"reference = [{refs}]", ""]
    path = folder / "campaign.toml"
    path.write_text("\n".join(lines))
    return path


def noop_overhead(n_workers: int, n_tasks: int) -> dict[str, float]:
    """Wall time per trivial task on a LocalCluster of ``n_workers`` (the batch's shape)."""
    from dask.distributed import Client, LocalCluster

    from fbtrack.batch import plan_cluster

    plan = plan_cluster(n_workers)
    with LocalCluster(n_workers=plan.n_workers, threads_per_worker=plan.threads_per_worker,
                      processes=True, dashboard_address=None) as cluster, Client(cluster) as c:
        c.gather(c.map(int, range(8), pure=False))          # workers warm
        t0 = time.perf_counter()
        c.gather(c.map(int, range(n_tasks), pure=False))
        wall = time.perf_counter() - t0
    return {"tasks": n_tasks, "wall_s": round(wall, 3),
            "per_task_ms": round(1e3 * wall / n_tasks, 3)}


def run_once(work: Path, plan: dict, n_workers: int) -> dict[str, object]:
    """The whole campaign from scratch on ``n_workers`` workers."""
    from fbtrack.batch import run_campaign
    from fbtrack.campaign_file import CampaignFile

    folder = work / f"workers{n_workers}"
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    shutil.copytree(work / "runs", folder / "runs",
                    ignore=shutil.ignore_patterns("results"))
    campaign = CampaignFile.load(write_campaign(folder, plan))
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    summary = run_campaign(campaign, n_workers=n_workers, progress=False)
    wall = time.perf_counter() - t0
    assert summary is not None
    ran = summary.ran()
    busy = sum(r.seconds for r in ran)
    per_stage: dict[str, float] = {}
    for r in ran:
        per_stage[r.stage] = round(per_stage.get(r.stage, 0.0) + r.seconds, 1)
    rows = len(summary.table)
    return {"workers": n_workers, "wall_s": round(wall, 1), "tasks_run": len(ran),
            "task_seconds": round(busy, 1), "task_seconds_by_stage": per_stage,
            "idle_per_task_s": round((wall * n_workers - busy) / max(len(ran), 1), 2),
            "table_rows": rows, "experiments": len(campaign.runs),
            "every_experiment_in_table": rows == len(campaign.runs),
            "failed": summary.failed,
            "load_before": [round(x, 2) for x in load0],
            "load_after": [round(x, 2) for x in os.getloadavg()]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--days", type=int, default=3)
    ap.add_argument("--brands", type=int, default=3, help="burning brands per day")
    ap.add_argument("--seconds", type=float, default=12.0)
    ap.add_argument("--scale", type=float, default=0.5)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--noop", type=int, default=400, help="trivial tasks for the overhead")
    ap.add_argument("--work", type=Path, default=Path("/tmp/fbtrack_bench_batch"))
    a = ap.parse_args()
    a.work.mkdir(parents=True, exist_ok=True)
    (a.work / "runs").mkdir(exist_ok=True)
    t0 = time.perf_counter()
    plan = render_runs(a.work / "runs", a.days, a.brands, a.seconds, a.scale)
    render_s = time.perf_counter() - t0
    runs = [run_once(a.work, plan, n) for n in a.workers]
    out: dict[str, object] = {
        "benchmark": "fbtrack batch campaign",
        "experiments": sum(len(v["brands"]) + len(v["reference"]) for v in plan.values()),
        "days": a.days, "brands_per_day": a.brands, "seconds": a.seconds, "scale": a.scale,
        "render_s": round(render_s, 1), "runs": runs,
        "scheduler_overhead": {str(n): noop_overhead(n, a.noop) for n in a.workers},
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                    "platform": platform.platform()}}
    walls = {r["workers"]: r["wall_s"] for r in runs}
    if 1 in walls and 2 in walls:
        out["speedup"] = round(float(walls[1]) / float(walls[2]), 2)  # type: ignore[arg-type]
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
