"""The known keys of every TOML file fbtrack reads, as data, and the one check that uses them.

Each file kind (the experiment file, a tunnel, a rig, a sample table) has a schema here: a nested
dict from key to what the key holds. :func:`check_keys` walks a parsed file against its schema
and lists every problem at once -- each unknown table or key with its dotted name and the nearest
known key (``difflib.get_close_matches``), and each value of the wrong form (a :class:`Value`:
not a number, out of its range, not one of its choices, a list of the wrong length) with what
is wrong -- so that a typo and a bad value are reported together, before any work starts. The
loaders (:mod:`fbtrack.config`, :mod:`fbtrack.models`) check what needs more than one key (a
window inside the section, ``side_exit >= side_base``) and keep their own checks of each value.

What a key may hold:

- :class:`Value`: a value of a stated form (:func:`number`, :func:`vector`, :func:`string`,
  :func:`number_or_vector`, :func:`path_or_paths`), checked here.
- :data:`VALUE`: a value (number, string, list, inline table) only the loader checks.
- a ``dict``: a table with exactly these keys; applied to a list of tables (``[[occluders]]``),
  each element is checked.
- :class:`Named`: a table whose keys are names (cameras, ``[videos.<camera>]``), each holding
  the same thing.
- :data:`STAGE`: a stage's settings table (``[sync]``, ``[detect]``, ...), checked by its stage
  (:func:`fbtrack.config.settings_from_table`) and left alone here.

To add a key to a file, add it here and read it in the loader.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fbtrack.errors import InputError

__all__ = ["VALUE", "STAGE", "Named", "Value", "number", "vector", "string", "number_or_vector",
           "path_or_paths", "EXPERIMENT_FILE", "TUNNEL_FILE", "RIG_FILE",
           "SAMPLE_FILE", "BOARD_TABLE", "CAMERA_NAMES", "TWIN_KEYS", "problems", "check_keys"]

#: The camera names every file uses.
CAMERA_NAMES = ("front", "left", "top")


class _Marker:
    def __init__(self, name: str) -> None:
        self.name = name

    def __repr__(self) -> str:
        return self.name


#: A key holding a value (its type and range are the loader's business).
VALUE = _Marker("VALUE")
#: A stage's settings table, validated by the stage that reads it.
STAGE = _Marker("STAGE")


@dataclass(frozen=True)
class Value:
    """A key holding a value of a known form: ``check(value)`` says what is wrong with it (a
    phrase such as ``"must be > 0, got -1"``) or returns None."""

    check: Callable[[Any], str | None]


def _is_number(v: Any) -> bool:
    return not isinstance(v, bool) and isinstance(v, int | float) and math.isfinite(v)


def number(*, positive: bool = False, nonnegative: bool = False, integer: bool = False,
           minimum: float | None = None) -> Value:
    """A finite number (an integer with ``integer``), > 0, >= 0 or >= ``minimum`` if asked."""
    def check(v: Any) -> str | None:
        if integer and not (_is_number(v) and float(v).is_integer()):
            return f"must be an integer, got {v!r}"
        if not _is_number(v):
            return f"must be a finite number, got {v!r}"
        if positive and v <= 0:
            return f"must be > 0, got {v!r}"
        if nonnegative and v < 0:
            return f"must be >= 0, got {v!r}"
        if minimum is not None and v < minimum:
            return f"must be >= {minimum:g}, got {v!r}"
        return None
    return Value(check)


def vector(n: int, *, positive: bool = False) -> Value:
    """A list of ``n`` finite numbers (each > 0 with ``positive``)."""
    def check(v: Any) -> str | None:
        if not (isinstance(v, list) and len(v) == n and all(_is_number(x) for x in v)):
            return f"must be a list of {n} finite numbers, got {v!r}"
        if positive and any(x <= 0 for x in v):
            return f"must be {n} numbers > 0, got {v!r}"
        return None
    return Value(check)


def number_or_vector(n: int) -> Value:
    """A number >= 0 or a list of ``n`` of them (a 1-sigma per axis)."""
    def check(v: Any) -> str | None:
        values = v if isinstance(v, list) else [v]
        if len(values) not in (1, n) or not all(_is_number(x) and x >= 0 for x in values):
            return f"must be a number >= 0 or a list of {n} of them, got {v!r}"
        return None
    return Value(check)


def string(choices: tuple[str, ...] | Callable[[], tuple[str, ...]] | None = None, *,
           what: str = "one of") -> Value:
    """A string, one of ``choices`` if given (a function giving them: read when checked, so
    that this module imports nothing of fbtrack's but its errors); ``what`` names them in the
    message (``"must be a face ('front', ...)"``)."""
    def check(v: Any) -> str | None:
        if not isinstance(v, str):
            return f"must be a string, got {v!r}"
        known = choices() if callable(choices) else choices
        if known is not None and v not in known:
            close = difflib.get_close_matches(v, list(known), n=1, cutoff=0.6)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            listed = ", ".join(map(repr, known))
            return (f"must be one of {listed}, got {v!r}{hint}" if what == "one of" else
                    f"must be {what} ({listed}), got {v!r}{hint}")
        return None
    return Value(check)


def path_or_paths() -> Value:
    """A path string, or a non-empty list of them."""
    def check(v: Any) -> str | None:
        values = v if isinstance(v, list) else [v]
        if not values or not all(isinstance(x, str) for x in values):
            return f"must be a path string or a non-empty list of them, got {v!r}"
        return None
    return Value(check)


def _faces() -> tuple[str, ...]:
    from fbtrack.geometry.tunnel import FACES
    return tuple(FACES)


def _fan_units() -> tuple[str, ...]:
    from fbtrack.io.logclock import FAN_UNITS
    return tuple(FAN_UNITS)


def _clocks() -> tuple[str, ...]:
    from fbtrack.io.logclock import CLOCKS
    return tuple(CLOCKS)


@dataclass(frozen=True)
class Named:
    """A table keyed by names: ``names`` (None: any name) each holding ``each``."""

    each: Any
    names: tuple[str, ...] | None = CAMERA_NAMES
    what: str = "camera names"


#: A calibration board (``[calibration.board]``, ``[calibration.survey_board.<camera>]``):
#: squares, square side (m), pattern and ChArUco's marker side (m) and dictionary.
BOARD_TABLE = {"columns": number(integer=True, minimum=3), "rows": number(integer=True, minimum=3),
               "square": number(positive=True), "pattern": string(("chessboard", "charuco")),
               "marker": number(positive=True), "dictionary": string()}

_POSITIVE = number(positive=True)
_NONNEGATIVE = number(nonnegative=True)
_NUMBER = number()
_VEC3 = vector(3)

#: ``experiment.toml`` (docs/experiment-file.md).
EXPERIMENT_FILE: dict[str, Any] = {
    # the clocks and units are checked by fbtrack.config (their forms need the time zone)
    "experiment": {"name": string(), "insertion_wallclock": VALUE, "lights_off_wallclock": VALUE,
                   "timezone": VALUE,
                   # written by ``fbtrack synth``: what rendered the run
                   "synthetic": {"preset": VALUE, "seed": VALUE}},
    "models": {"tunnel": string(), "rig": string(), "sample": string(), "sample_id": VALUE},
    "videos": Named(string()),
    "calibration": {
        "board": BOARD_TABLE,
        "images": Named(string()),
        "survey": Named(path_or_paths()),  # a path or a list of paths per camera
        "survey_board": Named(BOARD_TABLE),
        "survey_board_pose": Named({"rvec": _VEC3, "t": _VEC3, "sd_rot": number_or_vector(3),
                                    "sd_t": number_or_vector(3)}),
    },
    "logs": {"fan": string(), "fan_clock": VALUE, "fan_unit": VALUE,
             "environment": string(), "environment_clock": VALUE},
    "annotations": Named(string()),
    "truth": {"dir": string()},
    "calibrate": STAGE,
    "sync": STAGE,
    "detect": STAGE,
    "estimate": STAGE,
    "analyse": STAGE,
    "reference": STAGE,
}

#: The twin's scene settings a tunnel file may state (``[twin]``), each the name of a field of
#: :class:`fbtrack.synth.scene.SceneSettings` and what it holds: 1 a number (m, or a fraction
#: of 255 for brightness), 2 or 3 a list of that many numbers (m), ``"face"`` a face name.
TWIN_KEYS: dict[str, int | str] = {
    "room_min": 3, "room_max": 3, "upper_floor": 1, "upper_ceiling": 1,
    "housing_depth": 1, "housing_margin": 1, "mount_width": 1, "flange_width": 1,
    "rim_width": 1, "led_radius": 1, "hatch_face": "face", "hatch_centre": 2, "hatch_size": 2,
    "lab_ambient": 1, "interior_ambient": 1, "led_spill": 1, "window_transmission": 1,
    "screen_pitch": 1, "screen_hole": 1, "psf_sigma": 1,
}

#: A tunnel description (``models/tunnels/*.toml``; docs/own-tunnel.md).
TUNNEL_FILE: dict[str, Any] = {
    "name": VALUE,
    "section": {"length": _POSITIVE, "module_length": _POSITIVE, "side_base": _POSITIVE,
                "side_exit": _POSITIVE, "joints": VALUE},
    "screen": {"z": _NUMBER},
    # one window per module on each of ``faces``, all of one width
    "windows": {"width": _POSITIVE, "height": VALUE, "z_offset_in_module": VALUE,
                "faces": VALUE, "mount": VALUE},
    # windows of any shape: [[window]] on a face, a polygon (across, z) or z + width / margin
    "window": {"name": VALUE, "face": string(_faces, what="a face"), "z": VALUE, "width": _POSITIVE,
               "centre": VALUE, "margin": VALUE, "polygon": VALUE, "mount": VALUE},
    # axis-aligned (min, max) or oriented (centre, half_size, rotation_deg or rvec) boxes
    "occluders": {"name": VALUE, "min": _VEC3, "max": _VEC3, "centre": _VEC3,
                  "half_size": vector(3, positive=True), "rotation_deg": _VEC3, "rvec": _VEC3,
                  "albedo": _VEC3},
    # LED strips: in a corner (corner, z_range) or anywhere (a, b); width in m
    "leds": {"name": VALUE, "corner": vector(2), "z_range": vector(2), "a": _VEC3, "b": _VEC3,
             "width": _POSITIVE},
    "air": {"z_ref": _NUMBER, "fan_gain": _POSITIVE, "fan_gain_sd": _NONNEGATIVE,
            "fan_offset": _NUMBER, "fan_offset_sd": _NONNEGATIVE, "core_factor": _POSITIVE,
            "core_factor_sd": _NONNEGATIVE, "core_slope": _NUMBER,
            "core_slope_sd": _NONNEGATIVE, "flow_lag": _NONNEGATIVE,
            "turbulence_intensity": _NONNEGATIVE},
    # the fan's full speed in the units a fan log may be in (``[logs] fan_unit``)
    "fan": {"full_speed_hz": _POSITIVE, "full_speed_rpm": _POSITIVE,
            "full_speed_m_s": _POSITIVE,
            # what the fan controller logs: the twin writes its fan log so
            "log_unit": string(_fan_units), "log_clock": string(_clocks)},
    # the lab around the tunnel as the twin renders it
    "twin": {k: (string(_faces, what="a face") if kind == "face" else
                 _NUMBER if kind == 1 else vector(int(kind)))
             for k, kind in TWIN_KEYS.items()},
}

#: A camera-rig description (``models/rigs/*.toml``).
RIG_FILE: dict[str, Any] = {
    "name": VALUE,
    "image_size": vector(2, positive=True),
    "fps": _POSITIVE,
    "cameras": Named({"fx": _POSITIVE, "fy": _POSITIVE, "cx": _NUMBER, "cy": _NUMBER,
                      "dist": vector(5), "rvec": _VEC3, "tvec": _VEC3, "position": _VEC3,
                      "look_at": _VEC3, "up": _VEC3, "tilt_deg": _VEC3}),
    # the lab's calibration kit: the hand-held board, each camera's surveyed board and where
    # its jig holds it (what ``fbtrack synth`` photographs and writes into the experiment file)
    "calibration": {"board": BOARD_TABLE, "survey_board": Named(BOARD_TABLE),
                    "survey_jig": Named({"centre": _VEC3})},
}

#: A sample table (``models/samples/*.toml``).
SAMPLE_FILE: dict[str, Any] = {
    "species": VALUE,
    "moisture_content": _NONNEGATIVE,
    "units": {"length": string(("m", "cm", "mm")), "mass": string(("kg", "g"))},
    "samples": {"id": VALUE, "L": _POSITIVE, "W": _POSITIVE, "D": _POSITIVE,
                "wet_mass": _POSITIVE, "moisture_content": _NONNEGATIVE},
}


def _nearest(key: str, known: list[str], prefix: str = "") -> str:
    """``did you mean 'prefix.nearest'?``, or the known keys where none is close."""
    close = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
    if close:
        return f"did you mean '{prefix}{close[0]}'?"
    return f"known: {', '.join(known)}" if known else "no keys are known here"


def problems(data: Mapping[str, Any], schema: Mapping[str, Any], prefix: str = "") -> list[str]:
    """Every unknown table or key of ``data`` against ``schema``, as messages naming the dotted
    key and the nearest known one, and every :class:`Value` of the wrong form, naming the key
    and what is wrong (in the file's order). Empty when all is well."""
    out: list[str] = []
    for key, value in data.items():
        name = f"{prefix}{key}"
        if key not in schema:
            what = "table" if isinstance(value, dict) and not prefix else "key"
            shown = f"[{name}]" if what == "table" else f"'{name}'"
            out.append(f"unknown {what} {shown} ({_nearest(key, list(schema), prefix)})")
            continue
        out += _check_value(value, schema[key], name)
    return out


def _check_value(value: Any, spec: Any, name: str) -> list[str]:
    if spec is VALUE or spec is STAGE:
        return []
    if isinstance(spec, Value):
        wrong = spec.check(value)
        return [] if wrong is None else [f"'{name}' {wrong}"]
    if isinstance(spec, Named):
        if not isinstance(value, dict):
            return [f"'{name}' must be a table of {spec.what.split()[0]}s, got {value!r}"]
        out = []
        for sub, v in value.items():
            if spec.names is not None and sub not in spec.names:
                close = difflib.get_close_matches(sub, list(spec.names), n=1, cutoff=0.6)
                hint = f" (did you mean '{name}.{close[0]}'?)" if close else ""
                out.append(f"{name}.{sub}: {spec.what} must be one of {spec.names}{hint}")
                continue
            out += _check_value(v, spec.each, f"{name}.{sub}")
        return out
    if isinstance(value, list):   # an array of tables, [[name]]
        out = []
        for i, v in enumerate(value):
            out += (problems(v, spec, f"{name}[{i}].") if isinstance(v, dict) else
                    [f"'{name}[{i}]' must be a table, got {v!r}"])
        return out
    if not isinstance(value, dict):
        return [f"'{name}' must be a table, got {value!r}"]
    return problems(value, spec, f"{name}.")


def check_keys(data: Mapping[str, Any], schema: Mapping[str, Any], path: str | Path) -> None:
    """Raise one :class:`InputError` naming the file and listing every unknown key and bad value
    of ``data`` (see :func:`problems`); return quietly when there is none."""
    found = problems(data, schema)
    if found:
        raise InputError(joined(found), path)


def joined(found: list[str]) -> str:
    """Several problems as one line: ``"3 problems: a; b; c"`` (one problem as it is)."""
    return found[0] if len(found) == 1 else f"{len(found)} problems: " + "; ".join(found)
