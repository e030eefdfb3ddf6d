"""The known keys of every TOML file fbtrack reads, as data, and the one check that uses them.

Each file kind (the experiment file, a tunnel, a rig, a sample table) has a schema here: a nested
dict from key to what the key holds. :func:`check_keys` walks a parsed file against its schema
and lists every unknown table or key at once, each with its dotted name and the nearest known key
(``difflib.get_close_matches``), so that a typo is reported before any work starts. The values
themselves are checked by the loaders (:mod:`fbtrack.config`, :mod:`fbtrack.models`), which know
their types and units.

What a key may hold:

- :data:`VALUE`: a value (number, string, list, inline table) the loader checks.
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
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fbtrack.errors import InputError

__all__ = ["VALUE", "STAGE", "Named", "EXPERIMENT_FILE", "TUNNEL_FILE", "RIG_FILE",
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
class Named:
    """A table keyed by names: ``names`` (None: any name) each holding ``each``."""

    each: Any
    names: tuple[str, ...] | None = CAMERA_NAMES
    what: str = "camera names"


#: A calibration board (``[calibration.board]``, ``[calibration.survey_board.<camera>]``):
#: squares, square side (m), pattern and ChArUco's marker side (m) and dictionary.
BOARD_TABLE = {"columns": VALUE, "rows": VALUE, "square": VALUE, "pattern": VALUE,
               "marker": VALUE, "dictionary": VALUE}

#: ``experiment.toml`` (docs/experiment-file.md).
EXPERIMENT_FILE: dict[str, Any] = {
    "experiment": {"name": VALUE, "insertion_wallclock": VALUE, "lights_off_wallclock": VALUE,
                   "timezone": VALUE,
                   # written by ``fbtrack synth``: what rendered the run
                   "synthetic": {"preset": VALUE, "seed": VALUE}},
    "models": {"tunnel": VALUE, "rig": VALUE, "sample": VALUE, "sample_id": VALUE},
    "videos": Named(VALUE),
    "calibration": {
        "board": BOARD_TABLE,
        "images": Named(VALUE),
        "survey": Named(VALUE),            # a path or a list of paths per camera
        "survey_board": Named(BOARD_TABLE),
        "survey_board_pose": Named({"rvec": VALUE, "t": VALUE, "sd_rot": VALUE,
                                    "sd_t": VALUE}),
    },
    "logs": {"fan": VALUE, "fan_clock": VALUE, "fan_unit": VALUE,
             "environment": VALUE, "environment_clock": VALUE},
    "annotations": Named(VALUE),
    "truth": {"dir": VALUE},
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
    "section": {"length": VALUE, "module_length": VALUE, "side_base": VALUE, "side_exit": VALUE,
                "joints": VALUE},
    "screen": {"z": VALUE},
    # one window per module on each of ``faces``, all of one width
    "windows": {"width": VALUE, "height": VALUE, "z_offset_in_module": VALUE, "faces": VALUE,
                "mount": VALUE},
    # windows of any shape: [[window]] on a face, a polygon (across, z) or z + width / margin
    "window": {"name": VALUE, "face": VALUE, "z": VALUE, "width": VALUE, "centre": VALUE,
               "margin": VALUE, "polygon": VALUE, "mount": VALUE},
    # axis-aligned (min, max) or oriented (centre, half_size, rotation_deg or rvec) boxes
    "occluders": {"name": VALUE, "min": VALUE, "max": VALUE, "centre": VALUE,
                  "half_size": VALUE, "rotation_deg": VALUE, "rvec": VALUE, "albedo": VALUE},
    # LED strips: in a corner (corner, z_range) or anywhere (a, b); width in m
    "leds": {"name": VALUE, "corner": VALUE, "z_range": VALUE, "a": VALUE, "b": VALUE,
             "width": VALUE},
    "air": {"z_ref": VALUE, "fan_gain": VALUE, "fan_gain_sd": VALUE, "fan_offset": VALUE,
            "fan_offset_sd": VALUE, "core_factor": VALUE, "core_factor_sd": VALUE,
            "core_slope": VALUE, "core_slope_sd": VALUE, "flow_lag": VALUE,
            "turbulence_intensity": VALUE},
    # the fan's full speed in the units a fan log may be in (``[logs] fan_unit``)
    "fan": {"full_speed_hz": VALUE, "full_speed_rpm": VALUE, "full_speed_m_s": VALUE,
            # what the fan controller logs: the twin writes its fan log so
            "log_unit": VALUE, "log_clock": VALUE},
    # the lab around the tunnel as the twin renders it
    "twin": dict.fromkeys(TWIN_KEYS, VALUE),
}

#: A camera-rig description (``models/rigs/*.toml``).
RIG_FILE: dict[str, Any] = {
    "name": VALUE,
    "image_size": VALUE,
    "fps": VALUE,
    "cameras": Named({"fx": VALUE, "fy": VALUE, "cx": VALUE, "cy": VALUE, "dist": VALUE,
                      "rvec": VALUE, "tvec": VALUE, "position": VALUE, "look_at": VALUE,
                      "up": VALUE, "tilt_deg": VALUE}),
    # the lab's calibration kit: the hand-held board, each camera's surveyed board and where
    # its jig holds it (what ``fbtrack synth`` photographs and writes into the experiment file)
    "calibration": {"board": BOARD_TABLE, "survey_board": Named(BOARD_TABLE),
                    "survey_jig": Named({"centre": VALUE})},
}

#: A sample table (``models/samples/*.toml``).
SAMPLE_FILE: dict[str, Any] = {
    "species": VALUE,
    "moisture_content": VALUE,
    "units": {"length": VALUE, "mass": VALUE},
    "samples": {"id": VALUE, "L": VALUE, "W": VALUE, "D": VALUE, "wet_mass": VALUE,
                "moisture_content": VALUE},
}


def _nearest(key: str, known: list[str], prefix: str = "") -> str:
    """``did you mean 'prefix.nearest'?``, or the known keys where none is close."""
    close = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
    if close:
        return f"did you mean '{prefix}{close[0]}'?"
    return f"known: {', '.join(known)}" if known else "no keys are known here"


def problems(data: Mapping[str, Any], schema: Mapping[str, Any], prefix: str = "") -> list[str]:
    """Every unknown table or key of ``data`` against ``schema``, as messages naming the dotted
    key and the nearest known one (in the file's order). Empty when all keys are known."""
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
    """Raise one :class:`InputError` naming the file and listing every unknown key of ``data``
    (see :func:`problems`); return quietly when there is none."""
    found = problems(data, schema)
    if found:
        raise InputError(joined(found), path)


def joined(found: list[str]) -> str:
    """Several problems as one line: ``"3 problems: a; b; c"`` (one problem as it is)."""
    return found[0] if len(found) == 1 else f"{len(found)} problems: " + "; ".join(found)
