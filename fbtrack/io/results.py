"""Result files of a fit: ``trajectory.csv`` (tidy, one row per frame) and ``posterior.nc`` (CF).

``trajectory.csv``: column ``time`` (s since insertion) and, for each of ``x, y, z`` (m),
``vx, vy, vz, speed`` (m/s), ``v_T`` (m/s, terminal velocity) and ``air_speed`` (m/s, axial air
speed at the sample): ``<name>`` (posterior median), ``<name>_lo90``, ``<name>_hi90`` (5 % and
95 % quantiles) and ``<name>_lo95``, ``<name>_hi95`` (2.5 % and 97.5 %). Quantities a motion
model does not estimate (its ``absent``, :mod:`fbtrack.estimate.models`: v_T and air speed of
the kinematic and ballistic models) are NaN columns, so the column set is always the same; which
model a file holds is its ``model`` attribute (and ``fit_summary.json``'s ``model``).

``posterior.nc``: the same numbers as a CF-1.8 discrete-sampling-geometry file,
``featureType = "trajectory"``, incomplete multidimensional representation: dimensions
``trajectory`` (1) and ``obs`` (T); ``time, x, y, z`` are the coordinates; each quantity has
units, a ``long_name`` and ``ancillary_variables`` naming its interval bounds, which are
variables of their own (``x_lo90`` ...) with ``ci_level`` and ``quantile`` attributes (CF has no
confidence-interval convention). Global parameters (fan law, noise scales, ...) go in variables
along a ``parameter`` dimension and, exactly, as JSON in the ``globals_summary`` attribute.

Both files are written atomically (a temporary file in the same folder, then ``os.replace``).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from fbtrack.errors import InputError

#: Per-frame quantities, in column order: (name, units, long name).
QUANTITIES: tuple[tuple[str, str, str], ...] = (
    ("x", "m", "x position in the tunnel frame (to the right as the front camera sees it)"),
    ("y", "m", "y position in the tunnel frame (away from the front camera)"),
    ("z", "m", "height above the screen at the base of the working section"),
    ("vx", "m s-1", "x component of the sample velocity (tunnel frame)"),
    ("vy", "m s-1", "y component of the sample velocity (tunnel frame)"),
    ("vz", "m s-1", "vertical component of the sample velocity (positive up)"),
    ("speed", "m s-1", "magnitude of the sample velocity"),
    ("v_T", "m s-1", "terminal velocity of the sample"),
    ("air_speed", "m s-1", "axial air speed at the sample"),
)
NAMES = tuple(q[0] for q in QUANTITIES)
#: Quantile keys of the input dict -> (CSV/NetCDF suffix, probability, interval level, bound).
QUANTILE_KEYS = {
    "median": ("", 0.5, None, None),
    "lo90": ("_lo90", 0.05, 0.90, "lower"),
    "hi90": ("_hi90", 0.95, 0.90, "upper"),
    "lo95": ("_lo95", 0.025, 0.95, "lower"),
    "hi95": ("_hi95", 0.975, 0.95, "upper"),
}
_AXIS = {"x": "X", "y": "Y", "z": "Z"}


def trajectory_columns() -> list[str]:
    """The column names of ``trajectory.csv``, in order."""
    cols = ["time"]
    for name in NAMES:
        cols += [name + QUANTILE_KEYS[k][0] for k in QUANTILE_KEYS]
    return cols


def _check(out_path: Path, time: np.ndarray,
           quantiles: Mapping[str, Mapping[str, np.ndarray]]) -> dict[str, dict[str, np.ndarray]]:
    t = np.asarray(time, float)
    if t.ndim != 1 or len(t) == 0:
        raise InputError("time must be a non-empty 1-D array", out_path)
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise InputError("time must be finite and strictly increasing (CF trajectory)", out_path)
    unknown = set(quantiles) - set(NAMES)
    if unknown:
        raise InputError(f"unknown quantities {sorted(unknown)} (known: {list(NAMES)})", out_path)
    for need in ("x", "y", "z"):
        if need not in quantiles:
            raise InputError(f"quantiles lack the position component {need!r}", out_path)
    out: dict[str, dict[str, np.ndarray]] = {}
    for name, q in quantiles.items():
        if "median" not in q:
            raise InputError(f"quantiles[{name!r}] lacks 'median'", out_path)
        bad = set(q) - set(QUANTILE_KEYS)
        if bad:
            raise InputError(f"quantiles[{name!r}]: unknown keys {sorted(bad)}", out_path)
        out[name] = {}
        for key, arr in q.items():
            a = np.asarray(arr, float)
            if a.shape != t.shape:
                raise InputError(f"quantiles[{name!r}][{key!r}] has shape {a.shape}, time has "
                                 f"{t.shape}", out_path)
            out[name][key] = a
    return out


def netcdf_engine() -> str:
    """The first NetCDF backend that works here: h5netcdf (needs h5py), netCDF4, else scipy
    (NetCDF-3; enough for this file's content)."""
    import importlib.util

    if importlib.util.find_spec("h5py") and importlib.util.find_spec("h5netcdf"):
        return "h5netcdf"
    if importlib.util.find_spec("netCDF4"):
        return "netcdf4"
    return "scipy"


def _atomic(path: Path, write) -> None:
    """Call ``write(tmp_path)`` then move the temporary file onto ``path``; no partial file is
    left behind on failure."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _attr_value(value: Any) -> Any:
    """A NetCDF-storable attribute value (numbers and strings as they are, the rest as JSON)."""
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, str | int | float | np.integer | np.floating):
        return value
    return json.dumps(value, default=_json_default)


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.integer | np.floating):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def trajectory_frame(time: np.ndarray,
                     quantiles: Mapping[str, Mapping[str, np.ndarray]]) -> pd.DataFrame:
    """The ``trajectory.csv`` table (all columns, NaN for what is not given)."""
    t = np.asarray(time, float)
    data: dict[str, np.ndarray] = {"time": t}
    for name in NAMES:
        q = quantiles.get(name, {})
        for key, (suffix, *_rest) in QUANTILE_KEYS.items():
            data[name + suffix] = np.asarray(q[key], float) if key in q else np.full(len(t),
                                                                                      np.nan)
    return pd.DataFrame(data, columns=trajectory_columns())


def trajectory_dataset(time: np.ndarray, quantiles: Mapping[str, Mapping[str, np.ndarray]],
                       globals_summary: Mapping[str, Any] | None = None,
                       attrs: Mapping[str, Any] | None = None):
    """The CF trajectory :class:`xarray.Dataset` that :func:`write_trajectory` stores."""
    import xarray as xr

    t = np.asarray(time, float)
    meta = {q[0]: q for q in QUANTITIES}
    dims = ("trajectory", "obs")
    coords: dict[str, Any] = {
        "trajectory": ("trajectory", np.array([str((attrs or {}).get("trajectory_id",
                                                                      "sample"))], dtype=object),
                       {"cf_role": "trajectory_id", "long_name": "run identifier"}),
        "time": (dims, t[None, :], {
            "units": "s", "long_name": "time since insertion (hatch closure) on the "
            "synchronised clock", "axis": "T"}),
    }
    data_vars: dict[str, Any] = {}
    for name in NAMES:
        if name not in quantiles:
            continue
        q = quantiles[name]
        _, units, long_name = meta[name]
        bounds = [name + QUANTILE_KEYS[k][0] for k in QUANTILE_KEYS if k != "median" and k in q]
        base = {"units": units, "long_name": f"{long_name} (posterior median)"}
        if name in _AXIS:
            base["axis"] = _AXIS[name]
            if name == "z":
                base["positive"] = "up"
        if bounds:
            base["ancillary_variables"] = " ".join(bounds)
        target = coords if name in _AXIS else data_vars
        target[name] = (dims, q["median"][None, :], base)
        for key, (suffix, prob, level, bound) in QUANTILE_KEYS.items():
            if key == "median" or key not in q:
                continue
            data_vars[name + suffix] = (dims, q[key][None, :], {
                "units": units,
                "long_name": f"{bound} bound of the {level:.0%} central credible interval of "
                             f"the {long_name}",
                "ci_level": level, "quantile": prob,
            })
    global_attrs = {
        "Conventions": "CF-1.8",
        "featureType": "trajectory",
        "title": "fbtrack trajectory posterior",
        "source": "fbtrack",
        "history": f"{datetime.now(UTC).isoformat(timespec='seconds')} written by "
                   "fbtrack.io.results.write_trajectory",
        "coordinate_frame": "tunnel: origin at the centre of the screen at the base of the "
                            "working section, z up along the flow, x to the right as the front "
                            "camera sees it, y away from the front camera",
    }
    for k, v in (attrs or {}).items():
        global_attrs[str(k)] = _attr_value(v)
    if globals_summary:
        global_attrs["globals_summary"] = json.dumps(globals_summary, default=_json_default)
        params, stats = _parameter_table(globals_summary)
        if params:
            coords["parameter"] = ("parameter", np.array(params, dtype=object),
                                   {"long_name": "global parameter name"})
            for stat, values in stats.items():
                data_vars[f"parameter_{stat}"] = ("parameter", values,
                                                  {"long_name": f"{stat} of the global "
                                                                f"parameter posterior"})
    ds = xr.Dataset(data_vars=data_vars, coords=coords, attrs=global_attrs)
    return ds


def _parameter_table(globals_summary: Mapping[str, Any]) -> tuple[list[str],
                                                                   dict[str, np.ndarray]]:
    """Numeric global parameters as (names, {stat: values}) (a bare number is a ``value``)."""
    rows: dict[str, dict[str, float]] = {}
    for name, v in globals_summary.items():
        if isinstance(v, Mapping):
            nums = {str(k): float(x) for k, x in v.items()
                    if isinstance(x, int | float | np.integer | np.floating)
                    and not isinstance(x, bool)}
            if nums:
                rows[str(name)] = nums
        elif isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool):
            rows[str(name)] = {"value": float(v)}
    names = list(rows)
    stat_names = sorted({s for r in rows.values() for s in r})
    stats = {s: np.array([rows[n].get(s, np.nan) for n in names]) for s in stat_names}
    return names, stats


def write_trajectory(out_dir: str | Path, time: np.ndarray,
                     quantiles: Mapping[str, Mapping[str, np.ndarray]],
                     globals_summary: Mapping[str, Any] | None = None,
                     attrs: Mapping[str, Any] | None = None) -> tuple[Path, Path]:
    """Write ``out_dir/trajectory.csv`` and ``out_dir/posterior.nc``, each atomically.

    Parameters
    ----------
    out_dir: folder (created if needed).
    time: (T,) s since insertion, strictly increasing.
    quantiles: ``{name: {"median": (T,), "lo90": (T,), "hi90": (T,), "lo95": (T,),
        "hi95": (T,)}}`` for names among ``x, y, z, vx, vy, vz, speed, v_T, air_speed`` (x, y,
        z and each ``median`` required; missing bounds are NaN in the CSV, absent in NetCDF).
    globals_summary: global parameter posterior summary, e.g. ``{"fan_offset": {"median": ..,
        "lo90": .., "hi90": ..}}`` (any JSON-serialisable mapping).
    attrs: global attributes (e.g. ``experiment``, ``model``, ``trajectory_id``).

    Returns (csv path, nc path).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    csv_path, nc_path = out_dir / "trajectory.csv", out_dir / "posterior.nc"
    q = _check(csv_path, time, quantiles)
    table = trajectory_frame(time, q)
    ds = trajectory_dataset(time, q, globals_summary, attrs)
    _atomic(csv_path, lambda tmp: table.to_csv(tmp, index=False))
    _atomic(nc_path, lambda tmp: ds.to_netcdf(tmp, engine=netcdf_engine()))
    return csv_path, nc_path


def read_trajectory(path: str | Path) -> pd.DataFrame:
    """Read ``trajectory.csv`` or ``posterior.nc`` into the ``trajectory.csv`` table.

    From NetCDF the global attributes land in ``df.attrs`` (``globals_summary`` parsed from
    JSON). Problems raise InputError naming the file.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("trajectory file not found (run 'fbtrack fit' first)", path)
    if path.suffix.lower() == ".nc":
        return _read_nc(path)
    try:
        table = pd.read_csv(path)
    except (OSError, ValueError, pd.errors.ParserError) as exc:
        raise InputError(f"cannot read trajectory CSV: {exc}", path) from None
    for need in ("time", "x", "y", "z"):
        if need not in table:
            raise InputError(f"trajectory CSV lacks column {need!r}", path)
    t = table["time"].to_numpy(float)
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise InputError("trajectory CSV: 'time' must be finite and strictly increasing", path)
    # A writer that left out quantities it does not estimate: add them as NaN columns, so
    # readers can rely on the documented column set (extra columns are kept, after it).
    cols = trajectory_columns()
    for c in cols:
        if c not in table:
            table[c] = np.nan
    return table[cols + [c for c in table.columns if c not in cols]]


def _read_nc(path: Path) -> pd.DataFrame:
    import xarray as xr

    try:
        with xr.open_dataset(path, engine=netcdf_engine(), decode_times=False) as ds:
            ds = ds.load()
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read NetCDF: {exc}", path) from None
    if str(ds.attrs.get("featureType", "")).lower() != "trajectory" or "obs" not in ds.dims:
        raise InputError("not a CF trajectory file (featureType/obs dimension missing)", path)
    data: dict[str, np.ndarray] = {"time": ds["time"].values.reshape(-1)}
    for name in NAMES:
        for suffix, *_rest in QUANTILE_KEYS.values():
            var = name + suffix
            data[var] = (ds[var].values.reshape(-1).astype(float) if var in ds.variables
                         else np.full(len(data["time"]), np.nan))
    table = pd.DataFrame(data, columns=trajectory_columns())
    attrs = dict(ds.attrs)
    if "globals_summary" in attrs:
        attrs["globals_summary"] = json.loads(attrs["globals_summary"])
    table.attrs = attrs
    return table


def quantiles_from_frame(table: pd.DataFrame) -> dict[str, dict[str, np.ndarray]]:
    """The ``quantiles`` mapping of a ``trajectory.csv`` table (inverse of
    :func:`trajectory_frame`; all-NaN quantities are left out)."""
    out: dict[str, dict[str, np.ndarray]] = {}
    for name in NAMES:
        if name not in table or not np.isfinite(table[name].to_numpy(float)).any():
            continue
        out[name] = {key: table[name + suffix].to_numpy(float)
                     for key, (suffix, *_r) in QUANTILE_KEYS.items() if name + suffix in table}
    return out
