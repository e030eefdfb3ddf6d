"""Tidy tables on disk: CSV (for MATLAB ``readtable`` and spreadsheets) plus Parquet beside it.

Every stage table (detections, trajectory, residuals, ...) is one pandas DataFrame with one row
per observation and documented columns (docs/formats.md). :func:`write_table` writes the CSV and,
by default, a ``.parquet`` twin with the same stem, both atomically; :func:`read_table` reads
either by suffix.

CSV conventions: comma separated, a header row, ``.`` decimal point, floats written with full
precision (they read back bit-identical), missing values as empty fields (read back as NaN),
booleans as ``True``/``False``, no index column. Parquet additionally keeps the exact dtypes and
``DataFrame.attrs`` (e.g. units).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import pandas as pd

from fbtrack.errors import InputError
from fbtrack.io.atomic import atomic_path, atomic_write_text

__all__ = ["read_table", "write_table"]

_CSV = (".csv",)
_PARQUET = (".parquet", ".pq")


def _plain(df: pd.DataFrame) -> pd.DataFrame:
    """The frame with a meaningful (named) index turned into columns, so nothing is lost."""
    if isinstance(df.index, pd.RangeIndex) and df.index.name is None:
        return df
    if df.index.name is None and not isinstance(df.index, pd.MultiIndex):
        return df.reset_index(drop=True)
    return df.reset_index()


def write_table(df: pd.DataFrame, path_csv: str | Path, parquet: bool = True) -> Path:
    """Write ``df`` as CSV at ``path_csv`` (and as Parquet beside it), atomically.

    Parameters
    ----------
    df:
        The table. A named index becomes a column; an unnamed one is dropped.
    path_csv:
        The CSV file to write; it must end in ``.csv``. Parent folders are created.
    parquet:
        Also write ``path_csv.with_suffix(".parquet")``.

    Returns
    -------
    Path
        ``path_csv``.
    """
    path_csv = Path(path_csv)
    if path_csv.suffix.lower() != ".csv":
        raise ValueError(f"{path_csv}: write_table needs a .csv path")
    plain = _plain(df)
    # float_format=None writes repr-precision floats, so the CSV round trip is exact.
    atomic_write_text(path_csv, plain.to_csv(index=False, lineterminator="\n"))
    if parquet:
        with atomic_path(path_csv.with_suffix(".parquet")) as tmp:
            plain.to_parquet(tmp, index=False)
    return path_csv


def read_table(path: str | Path, columns: Iterable[str] | None = None) -> pd.DataFrame:
    """Read a table written by :func:`write_table` (or any tidy CSV/Parquet file).

    Parameters
    ----------
    path:
        A ``.csv``, ``.parquet`` or ``.pq`` file.
    columns:
        Columns that must be present; a missing one raises :class:`InputError` naming it.

    Raises
    ------
    InputError
        The file is missing, has another suffix, cannot be parsed, or lacks a required column.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in _CSV + _PARQUET:
        raise InputError(f"unknown table format {path.suffix!r} (expected .csv or .parquet)", path)
    if not path.is_file():
        raise InputError("table file not found", path)
    try:
        if suffix in _CSV:
            df = pd.read_csv(path)
        else:
            df = pd.read_parquet(path)
    except pd.errors.EmptyDataError:
        raise InputError("table file is empty (no header row)", path) from None
    except Exception as exc:  # pandas/pyarrow raise many parser error types
        raise InputError(f"cannot parse table: {exc}".splitlines()[0], path) from None
    if columns is not None:
        missing = [c for c in columns if c not in df.columns]
        if missing:
            raise InputError(f"missing column(s) {', '.join(missing)}; found "
                             f"{', '.join(map(str, df.columns))}", path)
    return df
