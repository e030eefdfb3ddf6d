"""The fan log: the operator's changes of the wind-tunnel fan setting during a flight.

Format (docs/formats.md): a CSV file with a header row ``time,fan`` and optionally a third
column ``wallclock``; lines starting with ``#`` are comments::

    time,fan,wallclock
    -4.0,52.0,2026-03-01T10:00:00.000
    3.2,55.5,2026-03-01T10:00:07.200
    9.75,53.0,2026-03-01T10:00:13.750

``time`` is seconds since insertion (hatch closure) on the synchronised clock, ``fan`` the new
setting in % of full fan speed, ``wallclock`` (optional) the same instant on the lab clock in ISO
8601. One row per operator change; the setting holds until the next row. The first row must be
at or before ``t = 0`` so the setting is known for the whole flight.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd

from fbtrack.errors import InputError
from fbtrack.io.atomic import atomic_write_text

__all__ = ["FanChange", "FanLog", "read_fan_log", "write_fan_log"]

#: Highest meaningful fan setting (% of full speed).
MAX_SETTING = 100.0


class FanChange(NamedTuple):
    """One operator change: at ``time`` (s) the setting went from ``before`` to ``after`` (%)."""

    time: float
    before: float
    after: float


@dataclass(frozen=True)
class FanLog:
    """A validated fan log.

    Attributes
    ----------
    times:
        (K,) s since insertion, strictly increasing, ``times[0] <= 0``.
    settings:
        (K,) % of full fan speed, each held from ``times[k]`` until ``times[k + 1]``.
    wallclock:
        (K,) ``datetime64[ns]`` lab-clock instants of the same rows, or ``None``.
    """

    times: np.ndarray
    settings: np.ndarray
    wallclock: np.ndarray | None = None

    def __post_init__(self) -> None:
        times = np.asarray(self.times, dtype=float).reshape(-1)
        settings = np.asarray(self.settings, dtype=float).reshape(-1)
        problem = _check(times, settings)
        if problem is not None:
            raise ValueError(problem[1])
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "settings", settings)
        if self.wallclock is not None:
            stamps = pd.to_datetime(np.asarray(self.wallclock), format="ISO8601")
            wc = np.asarray(stamps, dtype="datetime64[ns]")
            if wc.shape != times.shape:
                raise ValueError(f"wallclock has {wc.size} entries, expected {times.size}")
            object.__setattr__(self, "wallclock", wc)

    @classmethod
    def from_events(cls, events: Sequence[tuple[float, float]]) -> FanLog:
        """A log from ``[(time s, new setting %), ...]`` (e.g. the twin operator's events)."""
        arr = np.asarray(events, dtype=float).reshape(-1, 2)
        return cls(arr[:, 0], arr[:, 1])

    def __len__(self) -> int:
        return int(self.times.size)

    def setting_at(self, t: float | np.ndarray) -> np.ndarray:
        """The setting (%) in force at time(s) ``t`` (s): the last change at or before ``t``.

        Returns an array of ``t``'s shape; NaN where ``t`` is before the first row (unknown).
        """
        t = np.asarray(t, dtype=float)
        idx = np.searchsorted(self.times, t, side="right") - 1
        out = self.settings[np.clip(idx, 0, None)]
        return np.where((idx >= 0) & ~np.isnan(t), out, np.nan)

    def covers(self, t0: float, t1: float) -> bool:
        """Whether the setting is known over ``[t0, t1]`` (s): the log starts at or before
        ``t0``. (The last setting holds until the end of the flight.)"""
        return bool(self.times[0] <= t0 <= t1)

    def changes(self, t0: float = -math.inf, t1: float = math.inf) -> list[FanChange]:
        """The changes with ``t0 < time <= t1`` (s), skipping rows that repeat the setting."""
        out = []
        for k in range(1, len(self)):
            if t0 < self.times[k] <= t1 and self.settings[k] != self.settings[k - 1]:
                out.append(FanChange(float(self.times[k]), float(self.settings[k - 1]),
                                     float(self.settings[k])))
        return out

    def breakpoints(self, t0: float, t1: float) -> np.ndarray:
        """Times (s) in ``(t0, t1)`` where the setting changes: the places an ODE integration
        over ``[t0, t1]`` must stop and restart, shape (M,)."""
        return np.array([c.time for c in self.changes(t0, t1) if c.time < t1], dtype=float)

    @property
    def insertion_wallclock(self) -> np.datetime64 | None:
        """The lab-clock instant of ``t = 0`` (median over rows of ``wallclock - time``), or
        ``None`` without a wallclock column. Aligns the TOA5 environment log to the flight."""
        if self.wallclock is None:
            return None
        offsets = self.wallclock - (self.times * 1e9).astype("timedelta64[ns]")
        base = offsets[0]
        rel = np.median((offsets - base).astype(np.int64))
        return base + np.timedelta64(int(rel), "ns")


def _check(times: np.ndarray, settings: np.ndarray) -> tuple[int, str] | None:
    """The first problem as (row index, message), or None."""
    if times.size == 0:
        return 0, "fan log has no rows"
    if times.shape != settings.shape:
        return 0, f"{times.size} times but {settings.size} settings"
    for k in range(times.size):
        if not math.isfinite(times[k]):
            return k, f"time is {times[k]} (must be a finite number of seconds)"
        if not math.isfinite(settings[k]):
            return k, f"fan setting is {settings[k]} (must be a finite %)"
        if settings[k] < 0 or settings[k] > MAX_SETTING:
            return k, f"fan setting {settings[k]:g} % is outside 0..{MAX_SETTING:g} %"
        if k and times[k] <= times[k - 1]:
            return k, (f"time {times[k]:g} s is not after the previous row's {times[k - 1]:g} s "
                       "(rows must be in increasing time order, one per change)")
    if times[0] > 0:
        return 0, (f"first row is at t = {times[0]:g} s, after insertion; the setting at "
                   "insertion (t = 0) must be logged")
    return None


def write_fan_log(path: str | Path, times: Sequence[float] | np.ndarray,
                  settings: Sequence[float] | np.ndarray,
                  wallclock: Sequence[datetime] | np.ndarray | None = None) -> Path:
    """Write a fan log CSV atomically (validated as :func:`read_fan_log` would). Returns the
    path. ``wallclock`` instants are written as ISO 8601 with milliseconds."""
    log = FanLog(np.asarray(times, float), np.asarray(settings, float),
                 None if wallclock is None else np.asarray(wallclock))
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    if log.wallclock is None:
        w.writerow(["time", "fan"])
        for t, s in zip(log.times, log.settings, strict=True):
            w.writerow([repr(float(t)), repr(float(s))])
    else:
        w.writerow(["time", "fan", "wallclock"])
        stamps = pd.DatetimeIndex(log.wallclock)
        for t, s, c in zip(log.times, log.settings, stamps, strict=True):
            w.writerow([repr(float(t)), repr(float(s)), c.isoformat(timespec="milliseconds")])
    return atomic_write_text(path, buf.getvalue())


def read_fan_log(path: str | Path) -> FanLog:
    """Read and validate a fan log.

    Raises
    ------
    InputError
        Missing file or column, a non-numeric, NaN or infinite value, a negative (or > 100 %)
        setting, times not strictly increasing, a first row after ``t = 0``, or a bad wallclock.
        The message names the file and the line (1-based, counting the header).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("fan log not found", path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read fan log: {exc}", path) from None
    lines = [(i + 1, ln) for i, ln in enumerate(text.splitlines())
             if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise InputError("fan log is empty (expected a header 'time,fan')", path)
    header_line, header = lines[0]
    names = [h.strip().lower() for h in next(csv.reader([header]))]
    missing = [c for c in ("time", "fan") if c not in names]
    if missing:
        raise InputError(f"line {header_line}: missing column(s) {', '.join(missing)} in header "
                         f"{header.strip()!r} (expected 'time,fan' or 'time,fan,wallclock')",
                         path)
    it, ifan = names.index("time"), names.index("fan")
    iwall = names.index("wallclock") if "wallclock" in names else None
    times, settings, walls, line_of = [], [], [], []
    for line, raw in lines[1:]:
        row = next(csv.reader([raw]))
        if len(row) != len(names):
            raise InputError(f"line {line}: {len(row)} fields, header has {len(names)}", path)
        values = []
        for col, label in ((it, "time"), (ifan, "fan")):
            try:
                values.append(float(row[col]))
            except ValueError:
                raise InputError(f"line {line}: {label} {row[col].strip()!r} is not a number",
                                 path) from None
        times.append(values[0])
        settings.append(values[1])
        if iwall is not None:
            try:
                walls.append(pd.Timestamp(row[iwall].strip()))
            except ValueError:
                raise InputError(f"line {line}: wallclock {row[iwall].strip()!r} is not an ISO "
                                 "8601 date-time", path) from None
            if walls[-1] is pd.NaT or walls[-1].tzinfo is not None:
                raise InputError(f"line {line}: wallclock must be a naive ISO 8601 date-time, "
                                 f"got {row[iwall].strip()!r}", path)
        line_of.append(line)
    if not times:
        raise InputError("fan log has a header but no rows", path)
    t_arr, s_arr = np.array(times), np.array(settings)
    problem = _check(t_arr, s_arr)
    if problem is not None:
        k, message = problem
        raise InputError(f"line {line_of[k]}: {message}", path)
    wall = np.array([w.to_datetime64() for w in walls], dtype="datetime64[ns]") if walls else None
    if wall is not None and np.any(np.diff(wall) <= np.timedelta64(0, "ns")):
        k = int(np.flatnonzero(np.diff(wall) <= np.timedelta64(0, "ns"))[0]) + 1
        raise InputError(f"line {line_of[k]}: wallclock is not after the previous row's", path)
    return FanLog(t_arr, s_arr, wall)
