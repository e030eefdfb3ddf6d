"""An experiment's logs on the fit's clock: the clock ties its file and its synchronisation give
(:class:`~fbtrack.io.logclock.ClockTies`), its fan log and its environment log's instants in s
since insertion. The conversions themselves are :mod:`fbtrack.io.logclock`'s; this module reads
the experiment file's ``[experiment]`` and ``[logs]`` and ``results/sync.json`` for them."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from fbtrack.config import Experiment
from fbtrack.errors import InputError
from fbtrack.io.fanlog import FanLog
from fbtrack.io.logclock import (
    ClockTies,
    clock_to_insertion,
    fan_log_since_insertion,
    parse_timezone,
)
from fbtrack.sync import SyncResult, load_sync

__all__ = ["lights_off_since_insertion", "experiment_ties", "experiment_fan_log",
           "environment_seconds"]


def lights_off_since_insertion(sync: SyncResult) -> float | None:
    """Lights-off in s since insertion on the synchronised clock, from a synchronisation: the
    reference camera's first dark frame (to the fraction of a frame of ``off_subframe``), else
    the first camera that saw it; None where no camera recorded lights-off."""
    order = [sync.reference] + [c for c in sync.cameras if c != sync.reference]
    for name in order:
        cam = sync.cameras.get(name)
        if cam is None or cam.dark_first is None:
            continue
        off = cam.levels.get("off_subframe")
        off = float(cam.dark_first) if off is None else float(off)
        k = int(np.floor(off))
        return float(cam.timestamp(k) + (off - k) * cam.period - cam.timestamp(cam.insertion_frame))
    return None


def experiment_ties(exp: Experiment, need_lights_off: bool = True) -> ClockTies:
    """The clock ties of an experiment: its ``[experiment]`` instants and, where
    ``need_lights_off`` and ``results/sync.json`` exists, the synchronisation's lights-off."""
    sync_path = exp.results_dir / "sync.json"
    lights_off = None
    if need_lights_off and sync_path.is_file():
        lights_off = lights_off_since_insertion(load_sync(sync_path))
        if lights_off is None and not (exp.insertion_wallclock and exp.lights_off_wallclock):
            raise InputError("no camera recorded lights-off, so a log on the lights-off clock "
                             "cannot be placed: give [experiment] lights_off_wallclock and "
                             "insertion_wallclock", sync_path)
    zone = parse_timezone(exp.timezone) if exp.timezone else None
    return ClockTies(lights_off, exp.insertion_wallclock, exp.lights_off_wallclock, zone,
                     exp.path, sync_path)


def experiment_fan_log(exp: Experiment, detections: pd.DataFrame | None = None
                       ) -> FanLog | None:
    """An experiment's fan log (``[logs] fan``, ``fan_clock``, ``fan_unit``) in s since
    insertion and % of full speed, checked to cover the run: the ``time`` (s since insertion) of
    the rows of ``detections`` with a detection (finite ``u``, ``v`` where the table has them).
    ``detections`` None: only the log's start is checked. None without a fan log."""
    if exp.fan_log is None:
        return None
    ties = None
    if exp.fan_clock != "insertion":
        ties = experiment_ties(exp, need_lights_off=exp.fan_clock == "lights_off" or
                               exp.insertion_wallclock is None)
    run = None
    if detections is not None and "time" in detections.columns:
        seen = np.ones(len(detections), bool)
        for col in ("u", "v"):
            if col in detections.columns:
                seen &= np.isfinite(detections[col].to_numpy(float))
        t = detections["time"].to_numpy(float)[seen]
        t = t[np.isfinite(t)]
        if t.size:
            run = (float(t.min()), float(t.max()))
    return fan_log_since_insertion(exp.fan_log, exp.fan_clock, exp.fan_unit,
                                   ties=ties or ClockTies(source=exp.path),
                                   full_speed=exp.fan_full_speed, run=run)


def environment_seconds(exp: Experiment, stamps: pd.DatetimeIndex | Sequence[Any]
                        ) -> np.ndarray:
    """The environment log's record instants (TOA5 ``TIMESTAMP``) in s since insertion on its
    declared clock (``[logs] environment_clock``): ``"wallclock"`` (the default) ties them with
    ``[experiment] insertion_wallclock`` / ``lights_off_wallclock``; ``"insertion"`` or
    ``"lights_off"``: the logger's clock was started at that event, so the time since its first
    record is the time since the event. Shape (N,)."""
    stamps = pd.DatetimeIndex(stamps)
    clock = exp.environment_clock
    path = exp.environment_log
    if clock == "wallclock":
        ties = experiment_ties(exp, need_lights_off=exp.insertion_wallclock is None)
        return clock_to_insertion(clock, ties, wallclock=stamps,
                                  what="environment log (logs.environment_clock = 'wallclock')",
                                  path=path)
    elapsed = np.asarray((stamps - stamps[0]) / pd.Timedelta(seconds=1), float)
    ties = experiment_ties(exp, need_lights_off=clock == "lights_off")
    return clock_to_insertion(clock, ties, times=elapsed,
                              what=f"environment log (logs.environment_clock = {clock!r})",
                              path=path)
