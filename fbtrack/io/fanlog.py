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

__all__ = ["FanChange", "FanLog", "FanRows", "read_fan_log", "read_fan_rows",
           "write_fan_log"]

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


def _check(times: np.ndarray | None, settings: np.ndarray, *, unit: str = "%",
           max_setting: float | None = MAX_SETTING,
           first_at_insertion: bool = True) -> tuple[int, str] | None:
    """The first problem as (row index, message), or None.

    ``times`` None: a log without a time column (checked by its wallclock instead);
    ``max_setting`` None: no upper bound (a unit other than %); ``first_at_insertion``: the
    first row must be at or before t = 0 (times since insertion)."""
    if settings.size == 0:
        return 0, "fan log has no rows"
    if times is not None and times.shape != settings.shape:
        return 0, f"{times.size} times but {settings.size} settings"
    for k in range(settings.size):
        if times is not None and not math.isfinite(times[k]):
            return k, f"time is {times[k]} (must be a finite number of seconds)"
        if not math.isfinite(settings[k]):
            return k, f"fan setting is {settings[k]} (must be a finite {unit})"
        if settings[k] < 0 or (max_setting is not None and settings[k] > max_setting):
            return k, (f"fan setting {settings[k]:g} {unit} is outside 0..{max_setting:g} {unit}"
                       if max_setting is not None else
                       f"fan setting {settings[k]:g} {unit} is negative")
        if times is not None and k and times[k] <= times[k - 1]:
            return k, (f"time {times[k]:g} s is not after the previous row's {times[k - 1]:g} s "
                       "(rows must be in increasing time order, one per change)")
    if first_at_insertion and times is not None and times[0] > 0:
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


@dataclass(frozen=True)
class FanRows:
    """A fan log's rows as written: on the log's own clock and in its own unit.

    Attributes
    ----------
    path:
        The file.
    times:
        (K,) s on the log's clock (its ``time`` column), or None where the file has none.
    values:
        (K,) the settings in the log's unit.
    wallclock:
        (K,) lab-clock instants (``wallclock`` column) as a ``pandas.DatetimeIndex``, naive or
        in UTC where the file gave time zones, or None.
    lines:
        (K,) 1-based line of each row in the file (counting the header and comments).
    """

    path: Path
    times: np.ndarray | None
    values: np.ndarray
    wallclock: pd.DatetimeIndex | None
    lines: np.ndarray

    def check(self, unit: str = "%", max_setting: float | None = MAX_SETTING,
              first_at_insertion: bool = False) -> None:
        """Raise InputError naming the file and the line of the first bad row (non-finite,
        negative or above ``max_setting`` setting, times or wallclock not increasing)."""
        problem = _check(self.times, self.values, unit=unit, max_setting=max_setting,
                         first_at_insertion=first_at_insertion)
        if problem is not None:
            k, message = problem
            raise InputError(f"line {self.lines[k]}: {message}", self.path)
        if self.wallclock is not None:
            bad = np.flatnonzero(np.diff(self.wallclock.asi8) <= 0)
            if bad.size:
                raise InputError(f"line {self.lines[bad[0] + 1]}: wallclock is not after the "
                                 "previous row's", self.path)


def read_fan_rows(path: str | Path, require_time: bool = True) -> FanRows:
    """Read a fan log's rows without interpreting its clock or unit (see :class:`FanRows`).

    The header must name ``fan`` and ``time`` (``time`` may be left out where
    ``require_time`` is False, i.e. a log on the wall clock with a ``wallclock`` column);
    wallclock instants are ISO 8601, all with a time zone or all without.

    Raises
    ------
    InputError
        Missing file or column, a wrong number of fields, a value that is not a number, an
        unreadable wallclock. The message names the file and the line (1-based).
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
    missing = [c for c in ("time", "fan") if c not in names and (require_time or c != "time")]
    if missing:
        raise InputError(f"line {header_line}: missing column(s) {', '.join(missing)} in header "
                         f"{header.strip()!r} (expected 'time,fan' or 'time,fan,wallclock')",
                         path)
    it = names.index("time") if "time" in names else None
    ifan = names.index("fan")
    iwall = names.index("wallclock") if "wallclock" in names else None
    times, settings, walls, line_of = [], [], [], []
    for line, raw in lines[1:]:
        row = next(csv.reader([raw]))
        if len(row) != len(names):
            raise InputError(f"line {line}: {len(row)} fields, header has {len(names)}", path)
        for col, label, out in ((it, "time", times), (ifan, "fan", settings)):
            if col is None:
                continue
            try:
                out.append(float(row[col]))
            except ValueError:
                raise InputError(f"line {line}: {label} {row[col].strip()!r} is not a number",
                                 path) from None
        if iwall is not None:
            try:
                stamp = pd.Timestamp(row[iwall].strip())
            except ValueError:
                stamp = pd.NaT
            if stamp is pd.NaT:
                raise InputError(f"line {line}: wallclock {row[iwall].strip()!r} is not an ISO "
                                 "8601 date-time", path)
            if walls and (stamp.tzinfo is None) != (walls[0].tzinfo is None):
                raise InputError(f"line {line}: wallclock {row[iwall].strip()!r}: give every "
                                 "row a time zone or none", path)
            walls.append(stamp)
        line_of.append(line)
    if not line_of:
        raise InputError("fan log has a header but no rows", path)
    wall = None
    if walls:
        wall = pd.DatetimeIndex([w.tz_convert("UTC") if w.tzinfo is not None else w
                                 for w in walls])
    return FanRows(path, np.array(times) if it is not None else None, np.array(settings), wall,
                   np.array(line_of))


def read_fan_log(path: str | Path) -> FanLog:
    """Read and validate a fan log in the default form: ``time`` in s since insertion, ``fan``
    in % of full speed (``[logs] fan_clock = "insertion"``, ``fan_unit = "%"``; other clocks
    and units: :func:`fbtrack.io.logclock.fan_log_since_insertion`).

    Raises
    ------
    InputError
        Missing file or column, a non-numeric, NaN or infinite value, a negative (or > 100 %)
        setting, times not strictly increasing, a first row after ``t = 0``, or a bad wallclock
        (one with a time zone included: the wallclock column of this form is the lab's naive
        clock). The message names the file and the line (1-based, counting the header).
    """
    rows = read_fan_rows(path)
    if rows.wallclock is not None and rows.wallclock.tz is not None:
        raise InputError(f"line {rows.lines[0]}: wallclock must be a naive ISO 8601 date-time "
                         "here (a log with time zones: [logs] fan_clock = \"wallclock\")",
                         rows.path)
    rows.check(first_at_insertion=True)
    wall = (np.asarray(rows.wallclock, dtype="datetime64[ns]") if rows.wallclock is not None
            else None)
    return FanLog(rows.times, rows.values, wall)
