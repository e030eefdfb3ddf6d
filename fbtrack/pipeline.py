"""Running stages so that their results can be trusted after a kill or an edit.

Every way of running a stage of an experiment goes through :func:`run_stage` (``fbtrack
calibrate / sync / detect / fit / report EXP``, ``fbtrack run``, ``fbtrack batch``), which

1. takes the experiment's lock (``results/.lock``; :class:`fbtrack.io.manifest.ExperimentLock`),
2. refuses to read upstream outputs that are not a committed, current set (a stage that was
   killed or failed, or whose inputs changed since it ran), naming what to run,
3. marks the stage as started (``results/manifests/<stage>.pending.json``) and withdraws its
   previous manifest, so a kill from here on leaves a stage that is visibly not done,
4. runs it, then checks that it wrote every output it must, removes its own leftovers of an
   earlier run (e.g. ``chain.npz`` of an MCMC fit after a fit without MCMC), and
5. commits: writes the manifest (:mod:`fbtrack.stages`: the fingerprint of every input and
   setting, the hash of every output) last and atomically.

``fbtrack run`` (:func:`run_experiment`) skips each stage that is up to date by that rule and
runs the others in order; :func:`run_fit_together` fits several experiments as one campaign day.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import socket
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fbtrack.config import Experiment
from fbtrack.errors import FbtrackError, InputError
from fbtrack.io.atomic import atomic_write_text, ensure_folder
from fbtrack.io.manifest import (
    Manifest,
    locked,
    now_iso,
    outputs_record,
    read_manifest,
    write_manifest,
)
from fbtrack.stages import (
    STAGE_NAMES,
    STAGES,
    ExperimentState,
    Fingerprint,
    StageOptions,
    fingerprint,
    group_fingerprint,
    stage_outputs,
    stage_status,
    version,
)

log = logging.getLogger(__name__)

__all__ = ["StageOutcome", "StageError", "run_stage", "run_fit_together", "run_experiment",
           "run_pipeline", "check_upstream"]


class StageError(FbtrackError):
    """A stage finished without writing an output it must write."""


@dataclass(frozen=True)
class StageOutcome:
    """What happened to one stage of one experiment: ``action`` is ``"ran"``, ``"up to
    date"``, ``"failed"`` or ``"skipped"`` (an upstream stage failed); ``reason`` says why it
    ran (what changed) or why it failed; ``result``: what the stage returned (its main output
    path)."""

    experiment: str
    stage: str
    action: str
    reason: str = ""
    seconds: float = 0.0
    result: Any = None

    @property
    def ok(self) -> bool:
        return self.action in ("ran", "up to date")

    def line(self) -> str:
        """One line for the terminal, e.g. ``fit: ran in 3.1 s (logs/fan.csv changed)``."""
        took = f" in {self.seconds:.1f} s" if self.action == "ran" else ""
        why = f" ({self.reason})" if self.reason else ""
        return f"{self.stage}: {self.action}{took}{why}"


def _lock_paths(states: Sequence[ExperimentState]) -> list[Path]:
    return [s.layout.lock for s in states]


def check_upstream(state: ExperimentState, stage: str) -> None:
    """Raise :class:`InputError` if ``stage`` would read upstream outputs that are not a
    committed, current set: a stage that started and never committed (killed or failed), or
    one whose inputs changed since it ran. Missing outputs are left to the stage to report
    (it knows what it needs); outputs no fbtrack stage run made (a calibration from elsewhere)
    are accepted as given."""
    exp = state.exp
    for up in STAGES[stage].upstream:
        st = stage_status(state, up)
        if st.state == "pending":
            raise InputError(
                f"the {up} stage did not finish (it started and was killed or failed), so its "
                f"outputs in {state.layout.root} are not a complete set and {stage} will not "
                f"read them; run 'fbtrack {up} {exp.path}' again, or 'fbtrack run {exp.path}'",
                state.layout.pending(up))
        if st.state == "stale":
            raise InputError(
                f"the {up} outputs are out of date ({'; '.join(st.reasons)}), so {stage} will "
                f"not read them; run 'fbtrack run {exp.path}' to redo what changed (or "
                f"'fbtrack {up} {exp.path}')", state.layout.manifest(up))
        if st.state == "external":
            log.info("%s: %s outputs in %s were not made by an fbtrack stage run; using them "
                     "as given", exp.name, up, state.layout.root)


def _stat_key(path: Path) -> tuple[int, int, int, int]:
    st = path.stat()
    return st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns


def _pending_fingerprint(path: Path) -> str | None:
    try:
        return json.loads(path.read_text(encoding="utf-8")).get("fingerprint")
    except (OSError, ValueError, AttributeError):
        return None


def _execute(states: Sequence[ExperimentState], stage: str, fp: Fingerprint,
             call: Callable[[], Any]) -> tuple[Any, float]:
    """Run ``call`` (the stage, writing into every experiment of ``states``) and commit each
    experiment's outputs with a manifest of ``fp``. Returns (what ``call`` returned, seconds).
    The caller holds the locks."""
    started, t0 = now_iso(), time.perf_counter()
    before: list[dict[str, tuple]] = []
    for s in states:
        lay = s.layout
        ensure_folder(lay.manifests)
        old = read_manifest(lay.manifest(stage))
        previous = old.fingerprint if old is not None else _pending_fingerprint(
            lay.pending(stage))
        atomic_write_text(lay.pending(stage), json.dumps(
            {"stage": stage, "fingerprint": fp.value, "started": started, "pid": os.getpid(),
             "host": socket.gethostname()}, indent=1) + "\n")
        lay.manifest(stage).unlink(missing_ok=True)
        if previous != fp.value:
            # A stage's resume scratch (detect's finished chunks) belongs to one set of inputs:
            # kept to resume the same run after a kill, dropped when anything changed.
            for scratch in lay.stage_files(stage).scratch:
                shutil.rmtree(scratch, ignore_errors=True)
        before.append({rel: _stat_key(p) for rel, p in stage_outputs(s, stage).items()})
    result = call()
    seconds = time.perf_counter() - t0
    commits = []
    for s, old_files in zip(states, before, strict=True):
        files = s.layout.stage_files(stage, tuple(s.exp.cameras))
        now = stage_outputs(s, stage)
        written = {rel: p for rel, p in now.items()
                   if rel not in old_files or _stat_key(p) != old_files[rel]}
        unwritten = [p for p in files.required if s.layout.relative(p) not in written]
        if unwritten:
            names = ", ".join(s.layout.relative(p) for p in unwritten)
            raise StageError(f"{s.exp.path}: the {stage} stage finished without writing "
                             f"{names} in {s.layout.root}; its outputs were not committed")
        commits.append((s, written, [p for rel, p in now.items() if rel not in written]))
    finished = now_iso()
    for s, written, leftovers in commits:
        for p in leftovers:   # an earlier run's file this run did not make
            p.unlink(missing_ok=True)
        manifest = Manifest(stage=stage, fingerprint=fp.value, fbtrack_version=version(),
                            settings=fp.settings, inputs=fp.inputs,
                            outputs=outputs_record(written), group=fp.group, started=started,
                            finished=finished, seconds=round(seconds, 3),
                            host=socket.gethostname(), pid=os.getpid())
        write_manifest(s.layout.manifest(stage), manifest)
        s.layout.pending(stage).unlink(missing_ok=True)
    return result, seconds


def _state(experiment: str | Path | Experiment | ExperimentState) -> ExperimentState:
    return experiment if isinstance(experiment, ExperimentState) else \
        ExperimentState(experiment)


def run_stage(experiment: str | Path | Experiment | ExperimentState, stage: str, *,
              options: StageOptions | None = None, force: bool = True,
              progress: bool = True, strict_options: bool = False) -> StageOutcome:
    """Run one stage of one experiment and commit its outputs (module docstring).

    ``force=False``: skip it when it is up to date: its manifest matches what it would read
    now, run the way it was run (its command's options, the runs it was fitted with), or, with
    ``strict_options``, run alone with ``options`` (a campaign's). Errors of the stage
    propagate, the stage left marked as not done."""
    if stage not in STAGES:
        raise InputError(f"unknown stage {stage!r} (stages: {', '.join(STAGE_NAMES)})")
    state = _state(experiment)
    spec = STAGES[stage]
    options = options or StageOptions()
    with locked(_lock_paths([state])):
        reason = "asked for"
        if not force:
            st = stage_status(state, stage, options=options if strict_options else None)
            if st.done:
                main = state.layout.stage_files(stage).required[0]
                return StageOutcome(state.name, stage, "up to date", result=main)
            reason = st.describe()
        check_upstream(state, stage)
        fp = fingerprint(state, stage, options)
        log.info("%s: %s running (%s)", state.name, stage, reason)
        result, seconds = _execute([state], stage, fp,
                                   lambda: spec.run(state.exp.path, options, progress))
    return StageOutcome(state.name, stage, "ran", reason, seconds, result)


def run_fit_together(experiments: Sequence[str | Path | Experiment | ExperimentState], *,
                     options: StageOptions | None = None, force: bool = True,
                     progress: bool = True, strict_options: bool = False
                     ) -> list[StageOutcome]:
    """Fit several experiments together (one campaign day: the tunnel's air mapping shared,
    reference runs included; :func:`fbtrack.estimate.fit_campaign_experiments`) and commit
    each one's fit; one experiment is fitted alone. ``force=False``: nothing is done when every
    run's fit is up to date for this group."""
    states = [_state(e) for e in experiments]
    if len(states) == 1:
        return [run_stage(states[0], "fit", options=options, force=force, progress=progress,
                          strict_options=strict_options)]
    names = [s.name for s in states]
    if len(set(names)) != len(names):
        raise InputError(f"the campaign's experiments need different names, got {names} "
                         "(set [experiment] name)")
    options = options or StageOptions()
    # The fit is the one stage with a group runner (an invariant of STAGES, not user input).
    run_group = STAGES["fit"].run_group
    assert run_group is not None
    with locked(_lock_paths(states)):
        fp = group_fingerprint(states, options)
        reasons = []
        for s in states:
            st = stage_status(s, "fit", expected=fp)
            if not st.done:
                reasons.append(f"{s.name}: {st.describe()}")
        if not force and not reasons:
            return [StageOutcome(s.name, "fit", "up to date", result=s.layout.trajectory)
                    for s in states]
        reason = "; ".join(reasons) if not force else "asked for"
        for s in states:
            check_upstream(s, "fit")
        log.info("fit of %s together running (%s)", ", ".join(names), reason)
        result, seconds = _execute(states, "fit", fp, lambda: run_group(
            [s.exp.path for s in states], options, progress))
    paths = list(result) if isinstance(result, list | tuple) else [result] * len(states)
    return [StageOutcome(s.name, "fit", "ran", reason, seconds, p)
            for s, p in zip(states, paths, strict=False)]


def run_experiment(experiment: str | Path | Experiment, *, options: StageOptions | None = None,
                   force: bool = False, until: str | None = None, progress: bool = True,
                   on_stage: Callable[[StageOutcome], None] | None = None
                   ) -> list[StageOutcome]:
    """``fbtrack run``: every stage in order, each skipped while it is up to date (unless
    ``force``); ``until`` stops after the named stage; ``on_stage`` is called with each
    outcome as it comes. Holds the experiment's lock throughout."""
    if until is not None and until not in STAGES:
        raise InputError(f"unknown stage {until!r} (stages: {', '.join(STAGE_NAMES)})")
    state = _state(experiment)
    outcomes = []
    with locked(_lock_paths([state])):
        for stage in STAGE_NAMES:
            out = run_stage(state, stage, options=options, force=force, progress=progress)
            outcomes.append(out)
            if on_stage is not None:
                on_stage(out)
            if stage == until:
                break
    return outcomes


def run_pipeline(experiment: str | Path, progress: bool = True, force: bool = False,
                 until: str | None = None) -> Path:
    """Run calibrate, sync, detect, fit and report on an experiment (:func:`run_experiment`);
    returns the last stage's main output (``results/report.html``)."""
    outcomes = run_experiment(experiment, force=force, until=until, progress=progress)
    state = ExperimentState(experiment)
    last = outcomes[-1].stage if outcomes else "report"
    files = state.layout.stage_files(last, tuple(state.exp.cameras))
    return files.required[0]
