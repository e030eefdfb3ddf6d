"""Campbell Scientific TOA5 files (CR1000 and kin): the environment log of the wind tunnel.

A TOA5 file is comma-separated text with four quoted header lines (docs/formats.md)::

    "TOA5","station","CR1000","serial","os","program","signature","table"
    "TIMESTAMP","RECORD","AirT_C","RH","P_hPa"
    "TS","RN","Deg C","%","hPa"
    "","","Avg","Smp","Smp"
    "2026-03-01 10:00:00",0,21.3,"NAN",1012.4
    "2026-03-01 10:00:00.2",1,21.3,45.1,1012.4

Pitfalls handled here: timestamps in one file mix whole and fractional seconds (``pandas``
``parse_dates`` silently leaves such a column as text, so it is parsed with ``format="ISO8601"``);
``"NAN"`` (quoted) marks a failed measurement and ``"INF"``/``"-INF"`` overflows; integer (LONG)
fields have no NAN and carry -2147483648 instead; ``TIMESTAMP`` and ``RECORD`` are optional
columns. The logger clock is naive local time: no time zone is attached.
"""

from __future__ import annotations

import csv
import io
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import numpy as np
import pandas as pd

from fbtrack.errors import InputError
from fbtrack.io.atomic import atomic_write_text

__all__ = ["LONG_MISSING", "META_KEYS", "Toa5", "read_toa5", "write_toa5"]

log = logging.getLogger(__name__)

#: Names of the eight fields of the first (environment) header line.
META_KEYS = ("format", "station", "model", "serial", "os", "program", "signature", "table")
#: What a CR1000 writes into an integer (LONG) field instead of NAN.
LONG_MISSING = -2147483648
_NAN_TOKENS = {"NAN", "NaN", "nan", ""}
_INF_TOKENS = {"INF": math.inf, "+INF": math.inf, "-INF": -math.inf,
               "inf": math.inf, "-inf": -math.inf}


@dataclass
class Toa5:
    """A TOA5 table.

    Attributes
    ----------
    meta:
        The environment line by :data:`META_KEYS` (``station``, ``model``, ``table``, ...).
    units:
        Unit of each field as the logger program declared it (``TIMESTAMP`` -> ``TS``).
    processing:
        Processing of each field (``Smp``, ``Avg``, ``Min``, ...; empty for TIMESTAMP/RECORD).
    data:
        One row per record. Indexed by ``TIMESTAMP`` (naive ``datetime64``) when the file has that
        column, else by a plain range. Numeric fields are float64 (NaN for NAN and for LONG
        -2147483648) or int64; ``RECORD`` stays a column.
    warnings:
        Anomalies found while reading (RECORD resets, duplicate or backwards timestamps).
    """

    meta: dict[str, str]
    units: dict[str, str]
    processing: dict[str, str]
    data: pd.DataFrame
    warnings: list[str] = field(default_factory=list)

    @property
    def has_timestamps(self) -> bool:
        return isinstance(self.data.index, pd.DatetimeIndex)

    def seconds_since(self, origin: datetime | np.datetime64 | str) -> np.ndarray:
        """Time of each record in seconds after ``origin`` (logger clock), shape (N,)."""
        if not self.has_timestamps:
            raise ValueError("this TOA5 table has no TIMESTAMP column")
        delta = self.data.index - pd.Timestamp(origin)
        return np.asarray(delta.total_seconds(), dtype=float)


def _format_timestamp(ts: pd.Timestamp) -> str:
    """``YYYY-MM-DD HH:MM:SS`` plus a fractional part only when there is one, trailing zeros
    dropped -- as a CR1000 writes sub-second tables (so one file mixes both forms)."""
    text = ts.strftime("%Y-%m-%d %H:%M:%S")
    frac_ns = ts.microsecond * 1000 + ts.nanosecond
    if frac_ns:
        text += "." + f"{frac_ns:09d}".rstrip("0")
    return text


def _format_value(v: object) -> str:
    if isinstance(v, (bool, np.bool_)):
        return str(int(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        f = float(v)
        if math.isnan(f):
            return '"NAN"'
        if math.isinf(f):
            return '"INF"' if f > 0 else '"-INF"'
        return repr(f)
    if v is None:
        return '"NAN"'
    return '"' + str(v).replace('"', '""') + '"'


def _quoted(fields: Sequence[str]) -> str:
    return ",".join('"' + str(f).replace('"', '""') + '"' for f in fields)


def write_toa5(path: str | Path, timestamps: Sequence[datetime] | pd.DatetimeIndex | np.ndarray,
               columns: dict[str, np.ndarray], units: dict[str, str],
               processing: dict[str, str] | None = None, station: str = "CR1000",
               table: str = "Env5Hz", model: str = "CR1000", serial: str = "0",
               os_version: str = "CR1000.Std.32.03", program: str = "CPU:fbtrack_env.CR1",
               signature: str = "0", record_start: int = 0) -> Path:
    """Write a TOA5 file as a CR1000 with ``FileOption`` 8 (header, TIMESTAMP, RECORD) does.

    Parameters
    ----------
    path:
        Output file (written atomically).
    timestamps:
        (N,) naive logger-clock times.
    columns:
        Field name -> (N,) values. Floats are written with full precision, NaN as ``"NAN"``,
        infinities as ``"INF"``/``"-INF"``; integers as integers; anything else as quoted text.
    units, processing:
        Per field; missing entries are written empty (processing defaults to ``Smp``).
    station, table, model, serial, os_version, program, signature:
        The environment header line.
    record_start:
        RECORD number of the first row.

    Returns
    -------
    Path
        ``path``.
    """
    ts = pd.DatetimeIndex(pd.to_datetime(timestamps))
    if ts.tz is not None:
        raise ValueError("TOA5 timestamps are naive logger-clock times; drop the time zone")
    n = len(ts)
    names = list(columns)
    for name in names:
        if name in ("TIMESTAMP", "RECORD"):
            raise ValueError(f"column {name!r} is written by write_toa5 itself")
        if len(np.asarray(columns[name])) != n:
            raise ValueError(f"column {name!r} has {len(np.asarray(columns[name]))} values, "
                             f"expected {n}")
    processing = processing or {}
    env = ["TOA5", station, model, serial, os_version, program, signature, table]
    lines = [
        _quoted(env),
        _quoted(["TIMESTAMP", "RECORD", *names]),
        _quoted(["TS", "RN", *(units.get(c, "") for c in names)]),
        _quoted(["", "", *(processing.get(c, "Smp") for c in names)]),
    ]
    values = [np.asarray(columns[c]) for c in names]
    for i in range(n):
        row = [f'"{_format_timestamp(ts[i])}"', str(record_start + i)]
        row.extend(_format_value(v[i]) for v in values)
        lines.append(",".join(row))
    # Campbell writes CRLF line ends.
    return atomic_write_text(path, "\r\n".join(lines) + "\r\n")


def _decode(raw: bytes) -> str:
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        # Older LoggerNet writes units such as "°C" in the Windows code page.
        return raw.decode("cp1252", errors="replace")


def _to_numeric(col: pd.Series) -> pd.Series | None:
    """The column as numbers if every entry is a number, NAN/empty or +-INF; else None."""
    text = col.astype(str).str.strip()
    is_nan = text.isin(_NAN_TOKENS)
    is_inf = text.isin(tuple(_INF_TOKENS))
    rest = text[~is_nan & ~is_inf]
    num = pd.to_numeric(rest, errors="coerce")
    if num.isna().any():
        return None
    integral = (not is_nan.any() and not is_inf.any()
                and not rest.str.contains(r"[.eE]", regex=True).any())
    if integral:
        out = pd.Series(num.astype("int64"), index=col.index)
        if (out == LONG_MISSING).any():
            # A LONG field's "NAN": turn the sentinel into a real missing value.
            out = out.astype(float).where(out != LONG_MISSING, np.nan)
        return out
    out = pd.Series(np.nan, index=col.index, dtype=float)
    out[rest.index] = num.astype(float)
    out[is_inf] = text[is_inf].map(_INF_TOKENS).astype(float)
    return out


def read_toa5(path: str | Path) -> Toa5:
    """Read a TOA5 file.

    Raises
    ------
    InputError
        Missing file, not a TOA5 file (first header line), header lines of different lengths,
        duplicate field names, a data row with the wrong number of fields, or an unparseable
        timestamp; the message names the file and the line.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("TOA5 file not found", path)
    try:
        text = _decode(path.read_bytes())
    except OSError as exc:
        raise InputError(f"cannot read TOA5 file: {exc}", path) from None
    try:
        rows = list(csv.reader(io.StringIO(text, newline=""), strict=True))
    except csv.Error as exc:
        raise InputError(f"malformed CSV in TOA5 file: {exc}", path) from None
    # Blank lines (e.g. a trailing one) carry nothing.
    numbered = [(i + 1, r) for i, r in enumerate(rows) if r and any(f.strip() for f in r)]
    if len(numbered) < 4:
        raise InputError("not a TOA5 file: fewer than the 4 header lines", path)
    (_, env), (_, names), (_, units), (_, procs) = numbered[:4]
    if env[0] != "TOA5":
        raise InputError(f"not a TOA5 file: first header field is {env[0]!r}, expected 'TOA5'"
                         + (" (TOB1 is binary; convert it with CardConvert)"
                            if env[0].startswith("TOB") else ""), path)
    if len(env) != 8:
        raise InputError(f"line 1: TOA5 environment line has {len(env)} fields, expected 8",
                         path)
    if not (len(names) == len(units) == len(procs)):
        raise InputError(f"header lines 2-4 have {len(names)}, {len(units)} and {len(procs)} "
                         "fields; they must be equal", path)
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise InputError(f"line 2: duplicate field name(s) {', '.join(dupes)}", path)
    data_rows = numbered[4:]
    for line, r in data_rows:
        if r[0] == "TOA5":
            raise InputError(f"line {line}: a second TOA5 header (concatenated files?); "
                             "split the file", path)
        if len(r) != len(names):
            raise InputError(f"line {line}: {len(r)} fields, header declares {len(names)}",
                             path)
    raw = pd.DataFrame([r for _, r in data_rows], columns=names, dtype=object)
    data = pd.DataFrame(index=raw.index)
    for name in names:
        if name == "TIMESTAMP":
            continue
        num = _to_numeric(raw[name]) if len(raw) else pd.Series([], dtype=float)
        data[name] = num if num is not None else raw[name].astype(str)
    warnings: list[str] = []
    if "TIMESTAMP" in names:
        try:
            stamps = pd.to_datetime(raw["TIMESTAMP"].astype(str), format="ISO8601")
        except (ValueError, TypeError):
            bad = _first_bad_timestamp(raw["TIMESTAMP"])
            line = data_rows[bad][0] if bad is not None else "?"
            raise InputError(f"line {line}: cannot parse TIMESTAMP "
                             f"{raw['TIMESTAMP'].iloc[bad] if bad is not None else ''!r}",
                             path) from None
        if stamps.isna().any():
            bad = int(np.flatnonzero(stamps.isna().to_numpy())[0])
            raise InputError(f"line {data_rows[bad][0]}: empty TIMESTAMP", path)
        data.index = pd.DatetimeIndex(stamps, name="TIMESTAMP")
        steps = np.diff(data.index.values).astype("timedelta64[ns]").astype(np.int64)
        if (steps == 0).any():
            warnings.append(f"{int((steps == 0).sum())} duplicate TIMESTAMP(s)")
        if (steps < 0).any():
            warnings.append(f"TIMESTAMP goes backwards {int((steps < 0).sum())} time(s)")
    if "RECORD" in data and len(data) > 1 and data["RECORD"].dtype.kind in "if":
        jumps = np.diff(data["RECORD"].to_numpy(dtype=float))
        if (jumps <= 0).any():
            warnings.append("RECORD is not increasing (table reset or program change)")
    for w in warnings:
        log.warning("%s: %s", path, w)
    return Toa5(dict(zip(META_KEYS, env, strict=True)), dict(zip(names, units, strict=True)),
                dict(zip(names, procs, strict=True)), data, warnings)


def _first_bad_timestamp(col: pd.Series) -> int | None:
    for i, v in enumerate(col):
        try:
            pd.to_datetime(str(v), format="ISO8601")
        except (ValueError, TypeError):
            return i
    return None
