"""Campaigns on dask.distributed: one task per experiment stage, each keyed by what it reads.

:func:`run_campaign` (``fbtrack batch CAMPAIGN.toml``, :meth:`fbtrack.campaign.Campaign.run`)

1. plans on the client: a stage becomes a task only when it is not up to date by the pipeline's
   rule (:mod:`fbtrack.stages`: its manifest matches the content of everything it reads and its
   settings) or when a stage it reads from is itself a task; so a re-run does only what changed,
   and a campaign that is up to date starts no cluster at all;
2. per experiment chains calibrate -> sync -> detect (one task of an experiment at a time: each
   takes the experiment's lock), then one fit per day (the day's runs fitted together, reference
   runs included; :func:`fbtrack.pipeline.run_fit_together`) once the day's detections are in,
   then each experiment's report;
3. runs the tasks on a ``LocalCluster`` sized to the machine (:func:`plan_cluster`: worker
   processes x 1 thread, numpy/BLAS/XLA threads capped per worker through ``OMP_NUM_THREADS``,
   ``XLA_FLAGS`` etc., JAX's persistent compilation cache shared under the campaign folder), or
   on an existing cluster (``scheduler`` address, or a ``client``);
4. isolates failures: a task never raises; a failed stage is reported with its error and what
   depends on it is skipped, everything else goes on (a day's fit goes on without a run whose
   detections failed, unless that was the day's only reference run and one is required);
5. collects the campaign table (:func:`fbtrack.campaign_table.campaign_table`) and writes it as
   Parquet and CSV, atomically, then the campaign report (:mod:`fbtrack.campaign_report`; a
   report that fails is said, the campaign's outcome stands).

Each task runs the stage through :func:`fbtrack.pipeline.run_stage`, which checks again on the
worker that the stage is not up to date (a task that a killed worker had finished is not redone:
its manifest is on disk) and commits its outputs with their manifest.
"""

from __future__ import annotations

import hashlib
import logging
import os
import platform
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fbtrack.campaign_report import make_campaign_report
from fbtrack.campaign_table import campaign_table
from fbtrack.errors import FbtrackError
from fbtrack.io.atomic import atomic_path, atomic_write_text, ensure_folder
from fbtrack.io.manifest import digest
from fbtrack.stages import (
    STAGES,
    ExperimentState,
    StageOptions,
    fingerprint,
    group_fingerprint,
    stage_status,
)

if TYPE_CHECKING:
    import pandas as pd

    from fbtrack.campaign_file import CampaignFile

log = logging.getLogger(__name__)

__all__ = ["BatchSummary", "ClusterPlan", "TaskResult", "plan_cluster", "plan_campaign",
           "run_campaign", "worker_env", "cpu_tag"]

_GiB = 1 << 30
#: Memory (bytes) a worker is given at least when the cluster is sized to the machine (a fit
#: of a 20 s run with its JAX compilation).
WORKER_MEMORY = 3 * _GiB


# --------------------------------------------------------------------------------------------
# The cluster
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ClusterPlan:
    """A local cluster: ``n_workers`` processes of ``threads_per_worker`` task threads, each
    task's numeric libraries capped at ``inner_threads`` threads; ``memory_limit`` per worker
    (Dask's notation; ``"auto"``: the machine's memory shared out)."""

    n_workers: int
    threads_per_worker: int
    inner_threads: int
    memory_limit: str | int = "auto"


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def plan_cluster(n_workers: int | None = None, threads_per_worker: int | None = None,
                 memory_limit: str | int | None = None, cores: int | None = None,
                 memory: int | None = None) -> ClusterPlan:
    """Size a local cluster to the machine (``cores``, ``memory`` bytes: this one's by
    default): one task thread per worker, as many workers as cores while each gets
    :data:`WORKER_MEMORY`, the cores shared out among the tasks for their inner threads.
    Explicit values win."""
    if cores is None:
        cores = _cores()
    if memory is None:
        import psutil  # a dependency of distributed

        memory = int(psutil.virtual_memory().total)
    threads = max(1, threads_per_worker or 1)
    if n_workers is None:
        n_workers = max(1, min(cores // threads, memory // WORKER_MEMORY))
    n_workers = max(1, int(n_workers))
    inner = max(1, cores // (n_workers * threads))
    return ClusterPlan(n_workers, threads, inner, memory_limit or "auto")


def cpu_tag() -> str:
    """This machine's CPU kind, for the compilation cache's folder: XLA refuses executables
    built for other CPU features, so machines of different kinds keep separate caches."""
    flags = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("flags", "Features")):
                flags = line
                break
    except OSError:  # pragma: no cover - not Linux
        flags = platform.processor()
    return f"{platform.machine() or 'cpu'}-{hashlib.sha256(flags.encode()).hexdigest()[:8]}"


def worker_env(inner_threads: int, cache_dir: Path | None = None) -> dict[str, str]:
    """Environment of a worker process: numpy/BLAS/OpenMP and XLA threads capped at
    ``inner_threads`` (set before the worker imports them), JAX's persistent compilation cache
    at ``cache_dir``, and a non-interactive matplotlib."""
    n = str(max(1, int(inner_threads)))
    env = {k: n for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                          "NUMEXPR_NUM_THREADS", "VECLIB_MAXIMUM_THREADS")}
    eigen = "false" if n == "1" else "true"
    env["XLA_FLAGS"] = f"--xla_cpu_multi_thread_eigen={eigen} intra_op_parallelism_threads={n}"
    env["MPLBACKEND"] = "Agg"
    if cache_dir is not None:
        env["JAX_COMPILATION_CACHE_DIR"] = str(cache_dir)
    return env


@dataclass(frozen=True)
class WorkerConfig:
    """What a task sets up in its worker before the stage runs: the compilation cache's root
    folder (a subfolder per CPU kind, :func:`cpu_tag`) and the inner thread cap (None: leave
    the worker as it was started)."""

    cache_root: str | None = None
    inner_threads: int | None = None


_configured: set[tuple] = set()


def _configure_worker(cfg: WorkerConfig) -> None:
    """Once per worker process: JAX's persistent compilation cache (shared by the campaign's
    workers, so a fit compiled once is loaded by the others) and OpenCV's thread count."""
    key = (cfg.cache_root, cfg.inner_threads)
    if key in _configured:
        return
    if cfg.cache_root is not None:
        import jax

        cache = Path(cfg.cache_root) / cpu_tag()
        cache.mkdir(parents=True, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", str(cache))
    if cfg.inner_threads is not None:
        import cv2

        cv2.setNumThreads(int(cfg.inner_threads))
    _configured.add(key)


# --------------------------------------------------------------------------------------------
# The tasks (run on the workers; they never raise)
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class TaskResult:
    """What became of one planned stage: ``experiments`` (one, or a day's runs for its fit),
    ``stage``, ``action`` (``"ran"``, ``"up to date"``, ``"failed"``, ``"skipped"``),
    ``reason`` (what changed, or the error), ``seconds``, ``detail`` (a failure's traceback)."""

    experiments: tuple[str, ...]
    stage: str
    action: str
    reason: str = ""
    seconds: float = 0.0
    key: str = ""
    detail: str = ""

    @property
    def ok(self) -> bool:
        return self.action in ("ran", "up to date")

    def line(self) -> str:
        who = ", ".join(self.experiments)
        took = f" in {self.seconds:.1f} s" if self.action == "ran" else ""
        why = f": {self.reason}" if self.reason else ""
        return f"{who} {self.stage}: {self.action}{took}{why}"


def _failure(names: tuple[str, ...], stage: str, key: str, exc: BaseException) -> TaskResult:
    text = str(exc) if isinstance(exc, FbtrackError) else f"{type(exc).__name__}: {exc}"
    return TaskResult(names, stage, "failed", text, key=key,
                      detail="".join(traceback.format_exception(exc)))


def _upstream_failure(upstream: tuple[TaskResult, ...]) -> TaskResult | None:
    return next((u for u in upstream if not u.ok), None)


def stage_task(path: str, name: str, stage: str, options: StageOptions, cfg: WorkerConfig,
               key: str, *upstream: TaskResult) -> TaskResult:
    """Run one stage of one experiment (skipped if a stage it follows failed)."""
    bad = _upstream_failure(upstream)
    if bad is not None:
        return TaskResult((name,), stage, "skipped", f"{bad.stage} failed", key=key)
    from fbtrack.pipeline import run_stage

    try:
        _configure_worker(cfg)
        out = run_stage(path, stage, options=options, force=False, progress=False,
                        strict_options=True)
    except Exception as exc:  # isolated: reported, the campaign goes on
        return _failure((name,), stage, key, exc)
    return TaskResult((name,), stage, out.action, out.reason, out.seconds, key)


def fit_group_task(paths: tuple[str, ...], names: tuple[str, ...], references: tuple[str, ...],
                   require_reference: bool, options: StageOptions, cfg: WorkerConfig,
                   key: str, *upstream: TaskResult) -> TaskResult:
    """Fit a day's runs together, without those a stage before the fit failed for (the day's
    fit fails if that leaves no run, or no reference run where one is required)."""
    failed = {n for u in upstream if not u.ok for n in u.experiments}
    keep = [(p, n) for p, n in zip(paths, names, strict=True) if n not in failed]
    if not keep:
        return TaskResult(names, "fit", "skipped", "every run failed before the fit", key=key)
    note = f" (without {', '.join(sorted(failed))}: failed before the fit)" if failed else ""
    if require_reference and references and not any(n in references for _, n in keep):
        return TaskResult(names, "fit", "skipped", "the day's reference run failed before "
                          "the fit" + note, key=key)
    from fbtrack.pipeline import run_fit_together

    try:
        _configure_worker(cfg)
        outs = run_fit_together([p for p, _ in keep], options=options, force=False,
                                progress=False, strict_options=True)
    except Exception as exc:  # isolated: reported, the campaign goes on
        return _failure(tuple(n for _, n in keep), "fit", key, exc)
    action = "ran" if any(o.action == "ran" for o in outs) else "up to date"
    return TaskResult(tuple(n for _, n in keep), "fit", action,
                      (outs[0].reason if outs else "") + note,
                      max((o.seconds for o in outs), default=0.0), key)


# --------------------------------------------------------------------------------------------
# The plan (on the client)
# --------------------------------------------------------------------------------------------

@dataclass
class PlannedTask:
    """One task: its Dask ``key``, the function and arguments, the keys it waits for."""

    key: str
    stage: str
    experiments: tuple[str, ...]
    reason: str
    func: Callable[..., TaskResult]
    args: tuple
    deps: list[str] = field(default_factory=list)


def _key(stage: str, who: str, token: Any) -> str:
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in who)[:60]
    return f"fbtrack-{stage}-{safe}-{digest(token)[:16]}"


def plan_campaign(campaign: CampaignFile, cfg: WorkerConfig | None = None
                  ) -> tuple[list[PlannedTask], list[TaskResult]]:
    """The tasks to run (in dependency order) and the outcomes known already (stages up to
    date, experiments whose file cannot be read)."""
    cfg = cfg or WorkerConfig()
    opts = campaign.options
    tasks: list[PlannedTask] = []
    known: list[TaskResult] = []
    states: dict[str, ExperimentState] = {}
    for run in campaign.runs:
        if run.error is not None:
            known.append(TaskResult((run.name,), "load", "failed", run.error))
            continue
        try:
            states[run.name] = ExperimentState(run.path)
        except FbtrackError as exc:
            known.append(_failure((run.name,), "load", "", exc))
    keys: dict[tuple[str, str], str] = {}   # (experiment, stage) -> key of its task

    def add(stage: str, names: tuple[str, ...], reason: str, func: Callable, args: tuple,
            deps: list[str], token: Any) -> str:
        key = _key(stage, names[0] if len(names) == 1 else "+".join(names), token)
        tasks.append(PlannedTask(key, stage, names, reason, func, args + (key,),
                                 list(dict.fromkeys(deps))))
        for n in names:
            keys[(n, stage)] = key
        return key

    for name, st in states.items():
        previous: str | None = None   # one task of an experiment at a time (its lock)
        for stage in ("calibrate", "sync", "detect"):
            deps = [keys[(name, up)] for up in STAGES[stage].upstream if (name, up) in keys]
            try:
                if deps:
                    reason = "a stage it reads re-runs"
                else:
                    status = stage_status(st, stage, options=opts)
                    if status.done:
                        known.append(TaskResult((name,), stage, "up to date"))
                        continue
                    reason = status.describe()
                token = {"fp": fingerprint(st, stage, opts).value, "deps": deps}
            except FbtrackError as exc:
                known.append(_failure((name,), stage, "", exc))
                break
            previous = add(stage, (name,), reason, stage_task,
                           (str(st.exp.path), name, stage, opts, cfg),
                           deps + ([previous] if previous else []), token)
    refs = {r.name for r in campaign.runs if r.reference}
    for group in campaign.fit_groups():
        failed = {n for k in known if k.action == "failed" for n in k.experiments}
        members = [states[r.name] for r in group if r.name in states and r.name not in failed]
        names = tuple(m.name for m in members)
        day_refs = [r.name for r in group if r.reference]
        if campaign.require_reference and day_refs and not any(n in refs for n in names):
            known.append(TaskResult(tuple(r.name for r in group), "fit", "skipped",
                                    "the day's reference run failed"))
            continue
        if not members:
            continue
        deps = [keys[(n, up)] for n in names for up in ("calibrate", "sync", "detect")
                if (n, up) in keys]
        try:
            fp = group_fingerprint(members, opts)
            if not deps:
                not_done = [f"{m.name}: {s.describe()}" for m in members
                            if not (s := stage_status(m, "fit", expected=fp)).done]
                if not not_done:
                    known.append(TaskResult(names, "fit", "up to date"))
                    continue
                reason = "; ".join(not_done)
            else:
                reason = "a stage it reads re-runs"
        except FbtrackError as exc:
            known.append(_failure(names, "fit", "", exc))
            continue
        day = group[0].day
        add("fit", names, reason, fit_group_task,
            (tuple(str(m.exp.path) for m in members), names,
             tuple(n for n in names if n in refs), campaign.require_reference, opts, cfg),
            deps, {"fp": fp.value, "deps": deps, "day": day})
    for name, st in states.items():
        deps = [keys[(name, up)] for up in ("fit", "detect", "calibrate", "sync")
                if (name, up) in keys]
        try:
            if deps:
                reason = "a stage it reads re-runs"
            else:
                status = stage_status(st, "report", options=opts)
                if status.done:
                    known.append(TaskResult((name,), "report", "up to date"))
                    continue
                reason = status.describe()
            token = {"fp": fingerprint(st, "report", opts).value, "deps": deps}
        except FbtrackError as exc:
            known.append(_failure((name,), "report", "", exc))
            continue
        add("report", (name,), reason, stage_task,
            (str(st.exp.path), name, "report", opts, cfg), deps, token)
    return tasks, known


# --------------------------------------------------------------------------------------------
# Running it
# --------------------------------------------------------------------------------------------

@dataclass
class BatchSummary:
    """A campaign run: every stage's :class:`TaskResult`, ``failed`` (experiment -> what
    failed), the campaign ``table`` and the files it was written to (``tables``), the wall
    time (s), the number of tasks run, the Dask dashboard's address (if a cluster ran) and the
    campaign report's page (``report``; None if it failed)."""

    results: list[TaskResult]
    failed: dict[str, str]
    table: pd.DataFrame
    tables: tuple[Path, ...]
    seconds: float
    n_tasks: int
    dashboard: str | None = None
    report: Path | None = None

    def ran(self, stage: str | None = None) -> list[TaskResult]:
        """The results of tasks that ran a stage (of ``stage``, if given)."""
        return [r for r in self.results if r.action == "ran" and
                (stage is None or r.stage == stage)]


def _failures(results: list[TaskResult]) -> dict[str, str]:
    out: dict[str, str] = {}
    for r in results:
        if r.action == "failed":
            for n in r.experiments:
                out.setdefault(n, f"{r.stage}: {r.reason}")
    for r in results:   # a skip names the failure that caused it (already listed above)
        if r.action == "skipped":
            for n in r.experiments:
                out.setdefault(n, f"{r.stage} skipped: {r.reason}")
    return out


def _say(text: str, bar: Any = None) -> None:
    if bar is not None:
        bar.write(text, file=sys.stderr)
    else:
        print(text, file=sys.stderr)


def _start_client(campaign: CampaignFile, scheduler: str | None, n_workers: int | None,
                  threads_per_worker: int | None, cache_root: Path
                  ) -> tuple[Any, Any, WorkerConfig]:
    """(client, local cluster or None, the tasks' worker config)."""
    from distributed import Client, LocalCluster

    address = scheduler or campaign.dask.scheduler
    if address:
        # An existing cluster: its workers' environment is the cluster's (docs/campaigns.md);
        # the tasks set the shared compilation cache themselves.
        return Client(address), None, WorkerConfig(str(cache_root))
    plan = plan_cluster(n_workers or campaign.dask.n_workers,
                        threads_per_worker or campaign.dask.threads_per_worker,
                        campaign.dask.memory_limit)
    env = worker_env(plan.inner_threads, cache_root / cpu_tag())
    cluster = LocalCluster(n_workers=plan.n_workers, threads_per_worker=plan.threads_per_worker,
                           processes=True, memory_limit=plan.memory_limit, env=env,
                           dashboard_address=campaign.dask.dashboard_address,
                           silence_logs=logging.ERROR)
    _say(f"fbtrack batch: local cluster of {plan.n_workers} worker(s) x "
         f"{plan.threads_per_worker} thread(s), {plan.inner_threads} numeric thread(s) per task")
    return Client(cluster), cluster, WorkerConfig(str(cache_root), plan.inner_threads)


def _execute(client: Any, tasks: list[PlannedTask], progress: bool) -> list[TaskResult]:
    from distributed import as_completed

    futures: dict[str, Any] = {}
    meta: dict[Any, PlannedTask] = {}
    for t in tasks:
        fut = client.submit(t.func, *t.args, *[futures[d] for d in t.deps], key=t.key,
                            pure=False)
        futures[t.key] = fut
        meta[fut] = t
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(tasks), desc="fbtrack batch", unit="task", file=sys.stderr)
    results = []
    try:
        for fut in as_completed(list(futures.values())):
            t = meta[fut]
            try:
                r = fut.result()
            except Exception as exc:  # a worker died (KilledWorker), a task was cancelled
                r = _failure(t.experiments, t.stage, t.key, exc)
            results.append(r)
            if bar is not None:
                bar.update(1)
            if r.action in ("failed", "skipped"):
                _say(f"fbtrack batch: {r.line()}", bar)
    finally:
        if bar is not None:
            bar.close()
        for fut in futures.values():
            fut.release()
    return results


def _write_table(table: pd.DataFrame, paths: tuple[Path, Path]) -> tuple[Path, Path]:
    pq, csv = paths
    with atomic_path(pq) as tmp:
        table.to_parquet(tmp, index=False)
    atomic_write_text(csv, table.to_csv(index=False))
    return pq, csv


def run_campaign(campaign: CampaignFile, scheduler: str | None = None, client: Any = None,
                 n_workers: int | None = None, threads_per_worker: int | None = None,
                 progress: bool = True, dry_run: bool = False,
                 report: bool = True) -> BatchSummary | None:
    """Run a campaign (module docstring); returns its :class:`BatchSummary` (None with
    ``dry_run``, which prints the plan: each task with why it runs). ``report`` False: no
    campaign report at the end (the summary's ``report`` is None; the table is written)."""
    t0 = time.perf_counter()
    ensure_folder(campaign.folder)
    cache_root = campaign.folder / "jax-cache"
    tasks, known = plan_campaign(campaign)
    if dry_run:
        for t in tasks:
            print(f"{', '.join(t.experiments)} {t.stage}: {t.reason}")
        for r in known:
            print(r.line())
        return None
    results = list(known)
    dashboard = None
    if tasks:
        own = client is None
        cluster = None
        if own:
            client, cluster, cfg = _start_client(campaign, scheduler, n_workers,
                                                 threads_per_worker, cache_root)
        else:
            cfg = WorkerConfig(None)   # a caller's client: its workers as they are
        try:
            tasks, _ = plan_campaign(campaign, cfg)
            dashboard = getattr(client, "dashboard_link", None)
            if dashboard:
                _say(f"fbtrack batch: Dask dashboard at {dashboard}")
            _say(f"fbtrack batch: {len(tasks)} task(s) of {len(campaign.runs)} experiment(s)")
            results += _execute(client, tasks, progress)
        finally:
            if own:
                client.close()
                if cluster is not None:
                    cluster.close()
    else:
        _say(f"fbtrack batch: every stage of the {len(campaign.runs)} experiment(s) is up to "
             "date")
    failed = _failures(results)
    table = campaign_table(campaign, failed)
    paths = _write_table(table, campaign.table_paths)
    page = None
    if report:
        try:
            page = make_campaign_report(campaign, table)
            _say(f"fbtrack batch: campaign report {page}")
        except Exception as exc:  # the table is written: a failed report is said, not raised
            _say(f"fbtrack batch: no campaign report ({type(exc).__name__}: {exc})")
    for name, why in failed.items():
        _say(f"fbtrack batch: {name} FAILED ({why})")
    return BatchSummary(results, failed, table, paths, time.perf_counter() - t0, len(tasks),
                        dashboard, page)
