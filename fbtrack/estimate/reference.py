"""The known terminal velocity of a reference run, from its experiment file's ``[reference]``.

A reference run flies a non-burning body whose v_T is known independently, so that a campaign
fitted with it pins the tunnel's air speed (``docs/estimation.md``, "What the data can and cannot
identify"). The table states it one of two ways::

    [reference]                 # v_T given directly
    v_T = 9.12                  # m/s
    v_T_sd = 0.09               # m/s, 1 sigma

    [reference]                 # a sphere: v_T from its mass, diameter and the standard C_d(Re)
    sphere_mass = 0.0027        # kg
    sphere_diameter = 0.040     # m
    v_T_rel_sd = 0.01           # 1 sigma as a fraction of v_T (C_d(Re) scatter, weighing)
    # air_temperature = 20.0    # deg C  } the air's state; default: the means of the
    # air_pressure = 94600.0    # Pa     } experiment's environment log ([logs] environment)
    # air_humidity = 0.5        # 0..1   }

For the sphere, the air density is that of moist air at the stated state
(:func:`fbtrack.physics.air_density`) and v_T the root of the drag balance with the
standard sphere C_d(Re) (:func:`fbtrack.physics.reference_sphere_v_T`, physics.md 2.1).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from fbtrack.errors import InputError

__all__ = ["REFERENCE_KEYS", "air_state_from_log", "known_v_T_from_table"]

#: Every key the ``[reference]`` table may hold.
REFERENCE_KEYS = ("v_T", "v_T_sd", "sphere_mass", "sphere_diameter", "v_T_rel_sd",
                  "air_temperature", "air_pressure", "air_humidity")

_PRESSURE_UNITS = {"pa": 1.0, "hpa": 100.0, "mbar": 100.0, "kpa": 1000.0}


def _number(table: Mapping[str, Any], key: str, path: Path | None) -> float | None:
    if key not in table:
        return None
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(
            float(value)) or float(value) <= 0:
        raise InputError(f"[reference] {key} must be a number > 0, got {value!r}", path)
    return float(value)


def _pick(columns: list[str], units: Mapping[str, str], want: set[str]) -> str | None:
    """The column whose unit is one of ``want`` (lower case), a ``room`` one first: the room
    sensors read the air the tunnel draws in."""
    found = [c for c in columns if str(units.get(c, "")).strip().lower() in want]
    room = [c for c in found if "room" in c.lower()]
    return (room or found or [None])[0]


def air_state_from_log(log: str | Path) -> tuple[float, float, float]:
    """Mean air temperature (deg C), pressure (Pa) and relative humidity (0..1) of a TOA5
    environment log, from the columns whose units say so (``Deg C``; ``Pa``/``hPa``/``mbar``/
    ``kPa``; ``%``), preferring ``room`` sensors. NAN samples are skipped."""
    from fbtrack.io.toa5 import read_toa5

    log = Path(log)
    data = read_toa5(log)
    cols = list(data.data.columns)
    t_col = _pick(cols, data.units, {"deg c", "degc", "c"})
    p_col = _pick(cols, data.units, set(_PRESSURE_UNITS))
    h_col = _pick(cols, data.units, {"%"})
    missing = [n for n, c in (("temperature (Deg C)", t_col), ("pressure (hPa, mbar, kPa or "
                                                                "Pa)", p_col),
                              ("humidity (%)", h_col)) if c is None]
    if missing:
        raise InputError(f"environment log has no {', '.join(missing)} column (columns: "
                         f"{cols}); give air_temperature, air_pressure and air_humidity in "
                         "[reference]", log)

    def mean(col: str) -> float:
        v = np.asarray(data.data[col], float)
        v = v[np.isfinite(v)]
        if not len(v):
            raise InputError(f"environment log column {col!r} has no finite sample", log)
        return float(v.mean())

    pressure = mean(p_col) * _PRESSURE_UNITS[str(data.units[p_col]).strip().lower()]
    return mean(t_col), pressure, mean(h_col) / 100.0


def known_v_T_from_table(table: Mapping[str, Any], environment_log: str | Path | None = None,
                         path: str | Path | None = None) -> tuple[float, float]:
    """(v_T, 1-sigma) in m/s stated by a ``[reference]`` table (see the module docstring).
    ``environment_log``: the experiment's TOA5 log, for the sphere's air state when the table
    does not give it. ``path``: the experiment file, named in errors."""
    from fbtrack.physics import air_density, reference_sphere_v_T

    path = Path(path) if path is not None else None
    unknown = sorted(set(table) - set(REFERENCE_KEYS))
    if unknown:
        raise InputError(f"[reference] unknown key(s) {unknown} (known: {list(REFERENCE_KEYS)})",
                         path)
    direct = "v_T" in table or "v_T_sd" in table
    sphere = "sphere_mass" in table or "sphere_diameter" in table
    if direct == sphere:
        raise InputError("[reference] needs either v_T and v_T_sd, or sphere_mass and "
                         "sphere_diameter (not both)", path)
    if direct:
        v, sd = _number(table, "v_T", path), _number(table, "v_T_sd", path)
        if v is None or sd is None:
            raise InputError("[reference] v_T needs v_T_sd (its 1-sigma, m/s) and vice versa",
                             path)
        return v, sd
    mass, diameter = _number(table, "sphere_mass", path), _number(table, "sphere_diameter", path)
    if mass is None or diameter is None:
        raise InputError("[reference] a sphere needs both sphere_mass (kg) and sphere_diameter "
                         "(m)", path)
    rel = _number(table, "v_T_rel_sd", path)
    rel = 0.01 if rel is None else rel
    state = [table.get(k) for k in ("air_temperature", "air_pressure", "air_humidity")]
    if any(s is None for s in state):
        if environment_log is None:
            raise InputError("[reference] a sphere's v_T needs the air's state: give "
                             "air_temperature, air_pressure and air_humidity, or an "
                             "environment log ([logs] environment)", path)
        logged = air_state_from_log(environment_log)
        state = [logged[i] if s is None else s for i, s in enumerate(state)]
    try:
        rho = air_density(float(state[0]), float(state[1]), float(state[2]))
    except (TypeError, ValueError):
        raise InputError(f"[reference] air state must be numbers, got {state}", path) from None
    v = reference_sphere_v_T(mass, diameter, rho)
    return v, rel * v
