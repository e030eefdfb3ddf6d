"""The experiment file (``experiment.toml``): the one input every fbtrack command takes.

It ties together the model descriptions, the videos, the calibration images, the logs and the
annotations of one run, plus the per-stage settings and manual overrides. Paths are relative to
the experiment file's folder. The format is documented in ``docs/experiment-file.md``.

Unknown tables and keys are errors, all of them listed at once with the nearest known key
(the known keys are data, in :mod:`fbtrack.schema`). Stage sections (``[sync]``, ``[detect]``,
``[estimate]``, ...) are kept as plain tables here; each stage validates its own settings against
its parameter dataclass.
"""

from __future__ import annotations

import glob
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import MISSING, dataclass, field, fields
from datetime import datetime
from pathlib import Path
from typing import Any

from fbtrack.board_spec import BoardSpec, board_spec
from fbtrack.errors import InputError
from fbtrack.geometry.tunnel import Tunnel
from fbtrack.io.logclock import CLOCKS, FAN_UNITS, parse_timezone, parse_wallclock
from fbtrack.models import (
    CAMERA_NAMES,
    Rig,
    Sample,
    load_fan_full_speed,
    load_rig,
    load_sample,
    load_tunnel,
    read_toml,
)
from fbtrack.schema import EXPERIMENT_FILE, joined
from fbtrack.schema import problems as schema_problems


@dataclass(frozen=True)
class Experiment:
    """A loaded experiment file. Paths are absolute; missing optional files are ``None``."""

    path: Path
    name: str
    tunnel: Tunnel
    rig: Rig
    sample: Sample | None
    videos: dict[str, Path]
    board: BoardSpec
    board_images: dict[str, list[Path]]
    survey_images: dict[str, Path]
    survey_board_pose: dict[str, Any]
    fan_log: Path | None
    environment_log: Path | None
    annotations: dict[str, Path]
    truth_dir: Path | None
    #: ``[logs] fan_clock``, ``fan_unit``, ``environment_clock``: each log's time origin and the
    #: fan setting's unit (:mod:`fbtrack.io.logclock`).
    fan_clock: str = "insertion"
    fan_unit: str = "%"
    environment_clock: str = "wallclock"
    #: ``[experiment] insertion_wallclock`` / ``lights_off_wallclock``: the lab-clock instants of
    #: insertion and lights-off (``datetime``, with a zone where the file or ``timezone`` gave
    #: one), and ``timezone`` as written.
    insertion_wallclock: datetime | None = None
    lights_off_wallclock: datetime | None = None
    timezone: str | None = None
    #: The fan's full speed by unit, from the tunnel file's ``[fan]`` (e.g. ``{"Hz": 50.0}``).
    fan_full_speed: dict[str, float] = field(default_factory=dict)
    sections: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: ``[calibration.survey_board.<camera>]``: a camera's surveyed board, where it is not
    #: ``board`` (see :meth:`survey_board`).
    survey_boards: dict[str, BoardSpec] = field(default_factory=dict)
    #: ``calibration.survey.<camera>``: every survey photo of the camera, in the file's order
    #: (``survey_images`` holds the first).
    survey_photos: dict[str, list[Path]] = field(default_factory=dict)

    def survey_board(self, camera: str) -> BoardSpec:
        """The board camera ``camera`` photographed at its surveyed pose(s)."""
        return self.survey_boards.get(camera, self.board)

    @property
    def folder(self) -> Path:
        return self.path.parent

    @property
    def results_dir(self) -> Path:
        """Where stage outputs go (``results/`` beside the experiment file)."""
        return self.folder / "results"

    def section(self, name: str) -> dict[str, Any]:
        """A stage's settings table (empty if absent)."""
        return dict(self.sections.get(name, {}))

    @property
    def cameras(self) -> tuple[str, ...]:
        return tuple(self.videos) if self.videos else self.rig.names


#: Tables kept as read, checked by the stage that uses them; ``reference``: a reference run's
#: known terminal velocity (:mod:`fbtrack.estimate.reference`).
_STAGE_SECTIONS = ("calibrate", "sync", "detect", "estimate", "analyse", "reference")


def _clock_keys(data: Mapping[str, Any], found: list[str]) -> dict[str, Any]:
    """The clock and unit keys of ``[experiment]`` and ``[logs]`` as Experiment fields; each
    problem is appended to ``found`` (the caller raises them all at once)."""
    exp = data.get("experiment", {})
    logs = data.get("logs", {})
    exp = exp if isinstance(exp, dict) else {}
    logs = logs if isinstance(logs, dict) else {}
    out: dict[str, Any] = {}
    zone = None
    if "timezone" in exp:
        try:
            zone = parse_timezone(exp["timezone"])
            out["timezone"] = str(exp["timezone"]).strip()
        except ValueError as exc:
            found.append(f"experiment.timezone {exc}")
    for key in ("insertion_wallclock", "lights_off_wallclock"):
        if key in exp:
            try:
                out[key] = parse_wallclock(exp[key], zone)
            except ValueError as exc:
                found.append(f"experiment.{key} {exc}")
    for key, default, choices in (("fan_clock", "insertion", CLOCKS),
                                  ("environment_clock", "wallclock", CLOCKS),
                                  ("fan_unit", "%", tuple(FAN_UNITS))):
        value = logs.get(key, default)
        if value not in choices:
            found.append(f"logs.{key} must be one of {', '.join(map(repr, choices))}, got "
                         f"{value!r}")
        out[key] = value
    if out["fan_clock"] == "wallclock" and not ({"insertion_wallclock", "lights_off_wallclock"}
                                                & set(exp)):
        found.append("logs.fan_clock = 'wallclock' needs [experiment] insertion_wallclock (or "
                     "lights_off_wallclock) to tie the log's clock to the videos")
    return out


def _resolve(folder: Path, value: Any, key: str, path: Path) -> Path:
    if not isinstance(value, str):
        raise InputError(f"'{key}' must be a path string, got {value!r}", path)
    p = Path(value)
    return p if p.is_absolute() else (folder / p).resolve()


def load_experiment(path: str | Path) -> Experiment:
    """Load and validate an experiment file; errors name the file and the key."""
    path = Path(path)
    if path.is_dir():
        path = path / "experiment.toml"
    path = path.resolve()
    data = read_toml(path)
    folder = path.parent
    found = schema_problems(data, EXPERIMENT_FILE)
    clocks = _clock_keys(data, found)
    if found:
        raise InputError(joined(found), path)
    exp = data.get("experiment", {})
    if not isinstance(exp, dict):
        raise InputError("[experiment] must be a table", path)
    models = data.get("models", {})
    tunnel = load_tunnel(_resolve(folder, models["tunnel"], "models.tunnel", path)
                         if "tunnel" in models else None)
    rig = load_rig(_resolve(folder, models["rig"], "models.rig", path) if "rig" in models else None)
    fan_full_speed = load_fan_full_speed(tunnel.source)
    unit = clocks["fan_unit"]
    if unit != "%" and unit not in fan_full_speed:
        raise InputError(f"logs.fan_unit = {unit!r}: the tunnel file states no full speed in "
                         f"{unit}; give [fan] {FAN_UNITS[unit]} (the fan's speed at 100 %) in "
                         f"{tunnel.source}", path)
    sample = None
    if "sample" in models:
        sample = load_sample(_resolve(folder, models["sample"], "models.sample", path),
                             str(models.get("sample_id")) if "sample_id" in models else None)

    videos = {}
    for cam, value in data.get("videos", {}).items():
        if cam not in CAMERA_NAMES:
            raise InputError(f"videos.{cam}: camera names must be one of {CAMERA_NAMES}", path)
        videos[cam] = _resolve(folder, value, f"videos.{cam}", path)

    cal = data.get("calibration", {})
    if not isinstance(cal, dict):
        raise InputError("[calibration] must be a table", path)
    board = board_spec(cal.get("board", {}), "calibration.board", path)
    survey_tables = cal.get("survey_board", {})
    if not isinstance(survey_tables, dict):
        raise InputError("calibration.survey_board must be a table of cameras", path)
    survey_boards = {}
    for cam, table in survey_tables.items():
        if cam not in CAMERA_NAMES:
            raise InputError(f"calibration.survey_board.{cam}: camera names must be one of "
                             f"{CAMERA_NAMES}", path)
        survey_boards[cam] = board_spec(table, f"calibration.survey_board.{cam}", path,
                                        default=board)
    board_images: dict[str, list[Path]] = {}
    for cam, pattern in cal.get("images", {}).items():
        if not isinstance(pattern, str):
            raise InputError(f"calibration.images.{cam} must be a glob string", path)
        # Absolute patterns are allowed too (pathlib's glob takes relative ones only).
        full = pattern if Path(pattern).is_absolute() else str(folder / pattern)
        board_images[cam] = sorted(Path(p) for p in glob.glob(full))
    survey_photos: dict[str, list[Path]] = {}
    for cam, v in cal.get("survey", {}).items():
        key = f"calibration.survey.{cam}"
        values = v if isinstance(v, list) else [v]
        if not values:
            raise InputError(f"'{key}' is an empty list (give one photo path or several)", path)
        survey_photos[cam] = [_resolve(folder, x, key, path) for x in values]
    survey_images = {cam: paths[0] for cam, paths in survey_photos.items()}
    survey_pose = dict(cal.get("survey_board_pose", {}))

    logs = data.get("logs", {})
    fan_log = _resolve(folder, logs["fan"], "logs.fan", path) if "fan" in logs else None
    env_log = (_resolve(folder, logs["environment"], "logs.environment", path)
               if "environment" in logs else None)
    annotations = {cam: _resolve(folder, v, f"annotations.{cam}", path)
                   for cam, v in data.get("annotations", {}).items()}
    truth_dir = (_resolve(folder, data["truth"]["dir"], "truth.dir", path)
                 if "truth" in data else None)
    for name in _STAGE_SECTIONS:
        if name in data and not isinstance(data[name], dict):
            raise InputError(f"[{name}] must be a table", path)
    sections = {name: dict(data.get(name, {})) for name in _STAGE_SECTIONS if name in data}
    return Experiment(
        path=path,
        name=str(exp.get("name", folder.name)),
        tunnel=tunnel,
        rig=rig,
        sample=sample,
        videos=videos,
        board=board,
        board_images=board_images,
        survey_images=survey_images,
        survey_board_pose=survey_pose,
        fan_log=fan_log,
        environment_log=env_log,
        annotations=annotations,
        truth_dir=truth_dir,
        sections=sections,
        fan_full_speed=fan_full_speed,
        **clocks,
        survey_boards=survey_boards,
        survey_photos=survey_photos,
    )


# --------------------------------------------------------------------------------------------
# Stage settings tables
# --------------------------------------------------------------------------------------------
def settings_from_table(cls: type, table: Mapping[str, Any] | None, section: str,
                        path: str | Path | None = None, *,
                        custom: Mapping[str, Callable[[Any], Any]] | None = None,
                        positive: Iterable[str] = (),
                        signed: Iterable[str] = ()) -> dict[str, Any]:
    """Check a stage's settings table against its parameter dataclass ``cls``.

    One loop for every stage (``[sync]``, ``[detect]``, ``[detect.phase]``, ``[estimate]``):
    each key must be a field of ``cls``, and its value must have the type of the field's
    default -- ``bool`` a TOML boolean, ``int`` an integer >= 0, ``float`` (or ``None``) a
    finite number >= 0, ``str`` a string, ``tuple`` a list of finite numbers.

    Parameters
    ----------
    cls: a dataclass whose fields all have defaults.
    table: the TOML table (``None``: empty).
    section: its name for messages, e.g. ``"sync"`` gives ``[sync] min_drop must be ...``.
    path: the experiment file, named in errors.
    custom: per-key converters for the fields the generic rules do not cover (camera tables,
        choices); each takes the raw value and returns the converted one, raising ``ValueError``
        or ``TypeError`` with the reason, which becomes ``[section] key: reason``.
    positive: numeric keys that must be > 0 rather than >= 0.
    signed: numeric keys that may be negative.

    Returns
    -------
    The converted keyword arguments for ``cls(**kwargs)`` (only the keys present).

    Raises
    ------
    InputError
        On an unknown key or a value of the wrong type or range, naming the section, the key
        and the file.
    """
    custom = dict(custom or {})
    positive, signed = set(positive), set(signed)
    defaults: dict[str, Any] = {}
    for f in fields(cls):
        if f.default is not MISSING:
            defaults[f.name] = f.default
        elif f.default_factory is not MISSING:
            defaults[f.name] = f.default_factory()
        else:
            defaults[f.name] = None
    out: dict[str, Any] = {}
    for key, value in dict(table or {}).items():
        if key not in defaults:
            raise InputError(f"[{section}] unknown key '{key}' (known: "
                             f"{', '.join(defaults)})", path)
        if key in custom:
            try:
                out[key] = custom[key](value)
            except (TypeError, ValueError) as exc:
                raise InputError(f"[{section}] {key}: {exc}", path) from None
            continue
        out[key] = _check_value(defaults[key], value, f"[{section}] {key}", path,
                                positive=key in positive, signed=key in signed)
    return out


def _check_value(default: Any, value: Any, name: str, path: str | Path | None, *,
                 positive: bool, signed: bool) -> Any:
    """``value`` converted to the type of ``default``, or an InputError naming ``name``."""
    def number(v: Any) -> float:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise InputError(f"{name} must be a finite number, got {v!r}", path)
        if not signed and (v < 0 or (positive and v == 0)):
            raise InputError(f"{name} must be {'> 0' if positive else '>= 0'}, got {v!r}", path)
        return v

    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise InputError(f"{name} must be true or false, got {value!r}", path)
        return value
    if isinstance(default, int):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        if isinstance(value, bool) or not isinstance(value, int):
            raise InputError(f"{name} must be an integer, got {value!r}", path)
        return int(number(value))
    if isinstance(default, str):
        if not isinstance(value, str):
            raise InputError(f"{name} must be a string, got {value!r}", path)
        return value
    if isinstance(default, tuple):
        if not isinstance(value, list | tuple):
            raise InputError(f"{name} must be a list of numbers, got {value!r}", path)
        return tuple(float(number(v)) for v in value)
    if default is None or isinstance(default, float):
        return float(number(value))
    raise InputError(f"{name}: cannot be set from the experiment file", path)
