"""Logs on any declared clock: from a log's own time origin and unit to the fit's.

Every time inside fbtrack is seconds since insertion on the synchronised video clock
(docs/conventions.md). A lab's logs may count from elsewhere; the experiment file says from
where (docs/experiment-file.md, ``[logs]``):

- ``"insertion"``: the log's ``time`` is already s since insertion (the default of the fan log).
- ``"lights_off"``: its ``time`` is s since lights-off. Lights-off on the video clock is in
  ``results/sync.json`` (the first dark frame, to a fraction of a frame), so ``fbtrack sync``
  must have run; without it, ``[experiment] lights_off_wallclock`` and ``insertion_wallclock``
  together give it.
- ``"wallclock"``: its rows carry lab-clock instants (the fan log's ``wallclock`` column, the
  TOA5 ``TIMESTAMP``). ``[experiment] insertion_wallclock`` ties them to the videos, or
  ``lights_off_wallclock`` plus the synchronisation's lights-off. Instants without a time zone
  are in ``[experiment] timezone`` where it is given; where nothing states a zone, log and
  experiment file must both be naive (one lab clock).

The fan log's setting may be in ``%`` of full speed (the tunnel's fan law's unit), ``Hz``,
``rpm`` or ``m/s``; the last three are converted with the tunnel file's ``[fan] full_speed_hz``,
``full_speed_rpm`` or ``full_speed_m_s`` (:func:`fbtrack.models.load_fan_full_speed`).

A log converted here must cover the run on its clock: its first row at or before insertion,
and (a log on the lights-off or wall clock) its last row at or after the run's last detection;
otherwise an :class:`~fbtrack.errors.InputError` names the file and the gap in seconds. (A log
on the insertion clock keeps its old meaning: the operator's changes, the last setting holding
to the end of the flight.)
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, date, datetime, timedelta, timezone, tzinfo
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from fbtrack.errors import InputError
from fbtrack.io.fanlog import MAX_SETTING, FanLog, read_fan_log, read_fan_rows

__all__ = ["CLOCKS", "FAN_UNITS", "ClockTies", "parse_timezone", "parse_wallclock",
           "clock_to_insertion", "fan_log_since_insertion"]

#: The time origins a log may declare (``[logs] fan_clock``, ``environment_clock``).
CLOCKS = ("insertion", "lights_off", "wallclock")
#: Units a fan log may be in (``[logs] fan_unit``) and the tunnel file's ``[fan]`` key that
#: gives the fan's full speed in that unit (None: % of full speed itself).
FAN_UNITS = {"%": None, "Hz": "full_speed_hz", "rpm": "full_speed_rpm", "m/s": "full_speed_m_s"}

_OFFSET = re.compile(r"^(?:UTC|GMT)?([+-])(\d{1,2}):?(\d{2})?$")


def parse_timezone(text: str) -> tzinfo:
    """A time zone from an IANA name (``"Australia/Melbourne"``), ``"UTC"`` or a fixed offset
    (``"+10:00"``, ``"UTC-05:30"``). Raises ValueError with the reason."""
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f"must be a time-zone name or offset, got {text!r}")
    t = text.strip()
    if t.upper() in ("UTC", "Z", "GMT"):
        return UTC
    m = _OFFSET.match(t)
    if m:
        sign = -1 if m.group(1) == "-" else 1
        hours, minutes = int(m.group(2)), int(m.group(3) or 0)
        if hours > 14 or minutes >= 60:
            raise ValueError(f"offset {text!r} is out of range")
        return timezone(sign * timedelta(hours=hours, minutes=minutes))
    from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

    try:
        return ZoneInfo(t)
    except (ZoneInfoNotFoundError, ValueError):
        raise ValueError(f"unknown time zone {text!r} (an IANA name such as "
                         "'Australia/Melbourne', 'UTC' or an offset such as '+10:00')") from None


def parse_wallclock(value: Any, zone: tzinfo | None = None) -> datetime:
    """An ISO 8601 date-time (a TOML string or date-time). Without its own zone it is taken in
    ``zone`` (if given) and stays naive otherwise. Raises ValueError with the reason."""
    if isinstance(value, datetime):
        stamp = value
    elif isinstance(value, date):
        raise ValueError(f"needs a time of day, got the date {value.isoformat()}")
    elif isinstance(value, str):
        try:
            stamp = datetime.fromisoformat(value.strip())
        except ValueError:
            raise ValueError(f"is not an ISO 8601 date-time: {value!r}") from None
    else:
        raise ValueError(f"must be an ISO 8601 date-time string, got {value!r}")
    if stamp.tzinfo is None and zone is not None:
        stamp = stamp.replace(tzinfo=zone)
    return stamp


@dataclass(frozen=True)
class ClockTies:
    """What ties the lab's clocks to the synchronised clock (s since insertion).

    Attributes
    ----------
    lights_off:
        Lights-off in s since insertion (negative), from ``sync.json``, or None.
    insertion_wallclock, lights_off_wallclock:
        The lab-clock instants of insertion and lights-off (``[experiment]``), or None.
    timezone:
        The zone of naive lab-clock instants (``[experiment] timezone``), or None.
    source:
        The experiment file, named in errors.
    sync_path:
        Where the synchronisation is (or would be), named in errors.
    """

    lights_off: float | None = None
    insertion_wallclock: datetime | None = None
    lights_off_wallclock: datetime | None = None
    timezone: tzinfo | None = None
    source: Path | None = None
    sync_path: Path | None = None

    def lights_off_time(self, what: str) -> float:
        """Lights-off in s since insertion: the synchronisation's, else the difference of the
        two wall-clock instants; an InputError saying what to run or give otherwise."""
        if self.lights_off is not None:
            return self.lights_off
        if self.insertion_wallclock is not None and self.lights_off_wallclock is not None:
            return _seconds_between(self.lights_off_wallclock, self.insertion_wallclock,
                                    "[experiment] lights_off_wallclock", self.source)
        where = self.sync_path or "results/sync.json"
        raise InputError(f"{what} needs lights-off on the video clock, but {where} does not "
                         "exist: run 'fbtrack sync' on this experiment first (or give "
                         "[experiment] lights_off_wallclock and insertion_wallclock)", self.source)


def _seconds_between(a: datetime | pd.Timestamp, b: datetime | pd.Timestamp, what: str,
                     path: Path | None) -> float:
    """(a - b) in s; an InputError where one has a time zone and the other not."""
    a, b = pd.Timestamp(a), pd.Timestamp(b)
    if (a.tzinfo is None) != (b.tzinfo is None):
        raise InputError(f"{what}: one of the instants compared has a time zone and the other "
                         "not; give [experiment] timezone (e.g. \"Australia/Melbourne\" or "
                         "\"+10:00\")", path)
    return float((a - b) / pd.Timedelta(seconds=1))


def clock_to_insertion(clock: str, ties: ClockTies, *, times: np.ndarray | None = None,
                       wallclock: Sequence[Any] | pd.DatetimeIndex | None = None,
                       what: str = "the log", path: Path | None = None) -> np.ndarray:
    """Times of a log's rows in s since insertion, shape (K,).

    ``clock``: one of :data:`CLOCKS`; ``times`` (K,) s on that clock (insertion, lights-off);
    ``wallclock`` (K,) lab-clock instants (the wall clock); ``what``, ``path``: the key and the
    file named in errors (``path`` is the log).
    """
    if clock not in CLOCKS:
        raise InputError(f"{what}: unknown clock {clock!r} (one of {CLOCKS})", ties.source)
    if clock in ("insertion", "lights_off"):
        if times is None:
            raise InputError(f"{what} is on the {clock} clock but has no time column", path)
        t = np.asarray(times, float)
        return t if clock == "insertion" else t + ties.lights_off_time(what)
    if wallclock is None:
        raise InputError(f"{what} is on the wall clock but has no wallclock column (ISO 8601 "
                         "instants)", path)
    stamps = pd.DatetimeIndex(wallclock)
    if stamps.tz is None and ties.timezone is not None:
        stamps = stamps.tz_localize(ties.timezone, ambiguous="raise", nonexistent="raise")
    if ties.insertion_wallclock is not None:
        anchor, base = ties.insertion_wallclock, 0.0
        label = "[experiment] insertion_wallclock"
    elif ties.lights_off_wallclock is not None:
        anchor, base = ties.lights_off_wallclock, ties.lights_off_time(what)
        label = "[experiment] lights_off_wallclock"
    else:
        raise InputError(f"{what} is on the wall clock: give [experiment] insertion_wallclock "
                         "(or lights_off_wallclock) to tie it to the videos", ties.source)
    anchor = pd.Timestamp(anchor)
    if (stamps.tz is None) != (anchor.tzinfo is None):
        raise InputError(f"{what}: its instants {'have' if stamps.tz else 'have no'} time zone "
                         f"but {label} {'has none' if stamps.tz else 'has one'}; give "
                         "[experiment] timezone (e.g. \"Australia/Melbourne\" or \"+10:00\")",
                         ties.source)
    return base + np.asarray((stamps - anchor) / pd.Timedelta(seconds=1), float)


def _coverage(t: np.ndarray, path: Path, *, start: float, end: float | None,
              what: str) -> None:
    """InputError where ``t`` (s since insertion) starts after ``start`` or ends before
    ``end``, naming the file and the gap (s)."""
    if t[0] > start:
        raise InputError(f"{what} starts {t[0] - start:.3f} s after "
                         f"{'insertion' if start == 0 else 'the run'} (first row at "
                         f"t = {t[0]:.3f} s since insertion): the setting at insertion is "
                         "unknown; is its clock right?", path)
    if end is not None and t[-1] < end:
        raise InputError(f"{what} ends {end - t[-1]:.3f} s before the run's last detection "
                         f"(last row at t = {t[-1]:.3f} s since insertion, last detection at "
                         f"t = {end:.3f} s): log to the end of the run; is its clock right?",
                         path)


def fan_log_since_insertion(path: str | Path, clock: str = "insertion", unit: str = "%", *,
                            ties: ClockTies | None = None,
                            full_speed: dict[str, float] | None = None,
                            run: tuple[float, float] | None = None) -> FanLog:
    """A fan log on any declared clock and unit as a :class:`FanLog` in s since insertion and
    % of full speed.

    Parameters
    ----------
    path: the fan log CSV (docs/formats.md).
    clock: its time origin, one of :data:`CLOCKS`.
    unit: its setting's unit, one of :data:`FAN_UNITS`.
    ties: what ties the clocks (:func:`experiment_ties`); needed off the insertion clock.
    full_speed: the fan's full speed by unit (:func:`fbtrack.models.load_fan_full_speed`);
        needed for a unit other than %.
    run: (first, last) detection time of the run, s since insertion; the log must cover it.

    Raises
    ------
    InputError
        A bad row, an unknown clock or unit, a unit the tunnel cannot convert, a clock that
        cannot be tied to the videos, a setting above full speed, or a log that does not cover
        the run; each names the file (and the line, or the gap in s).
    """
    path = Path(path)
    if unit not in FAN_UNITS:
        raise InputError(f"logs.fan_unit: unknown unit {unit!r} (one of "
                         f"{', '.join(FAN_UNITS)})", ties.source if ties else None)
    if clock not in CLOCKS:
        raise InputError(f"logs.fan_clock: unknown clock {clock!r} (one of {', '.join(CLOCKS)})",
                         ties.source if ties else None)
    start = min(0.0, run[0]) if run is not None else 0.0
    if clock == "insertion" and unit == "%":
        log = read_fan_log(path)        # the default form, its checks as they always were
        _coverage(log.times, path, start=start, end=None, what="fan log")
        return log
    rows = read_fan_rows(path, require_time=clock != "wallclock")
    full = None
    if unit != "%":
        full = (full_speed or {}).get(unit)
        if full is None:
            raise InputError(f"fan log is in {unit} (logs.fan_unit) but the tunnel file states "
                             f"no full speed in {unit}: give [fan] {FAN_UNITS[unit]} (the "
                             "fan's speed at 100 %) in the tunnel file",
                             ties.source if ties else path)
    rows.check(unit=unit, max_setting=MAX_SETTING if full is None else None,
               first_at_insertion=False)
    t = clock_to_insertion(clock, ties or ClockTies(), times=rows.times,
                           wallclock=rows.wallclock, what=f"fan log (logs.fan_clock = "
                           f"{clock!r})", path=path)
    settings = rows.values if full is None else 100.0 * rows.values / full
    over = np.flatnonzero(settings > MAX_SETTING)
    if over.size:
        k = int(over[0])
        raise InputError(f"line {rows.lines[k]}: fan setting {rows.values[k]:g} {unit} is "
                         f"{settings[k]:.1f} % of the tunnel's full speed ({full:g} {unit}), "
                         "above 100 %", path)
    _coverage(t, path, start=start,
              end=run[1] if run is not None and clock != "insertion" else None, what="fan log")
    return FanLog(t, settings)
