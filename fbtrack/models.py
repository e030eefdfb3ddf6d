"""Loading the model descriptions a user edits (``models/``, TOML): tunnel, camera rig, samples.

Every loader validates what it reads and raises :class:`fbtrack.errors.InputError` naming the file
and the key on any problem; unknown tables and keys are errors, all of a file's listed at once with
the nearest known key (the known keys are in :mod:`fbtrack.schema`). Units in the files are SI
unless the file says otherwise (the sample table is in cm and g, as measured, and converted here;
a fan log's unit is converted with the tunnel's ``[fan]`` full speed).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from fbtrack.board_spec import BoardSpec, board_spec
from fbtrack.errors import InputError
from fbtrack.geometry.camera import Camera
from fbtrack.geometry.rotation import look_at_rotation, rodrigues, rotation_from_tilt
from fbtrack.geometry.tunnel import (
    FACES,
    AirMapping,
    Box,
    LedStrip,
    OrientedBox,
    Tunnel,
    Window,
    rotation_from_degrees,
)
from fbtrack.schema import (
    CAMERA_NAMES,
    RIG_FILE,
    SAMPLE_FILE,
    TUNNEL_FILE,
    TWIN_KEYS,
    check_keys,
)


def _models_dir() -> Path:
    """Where the built-in model files are: the package ``fbtrack._models``, which is the
    repository's top-level ``models/`` folder (pyproject's ``package-dir``), shipped in the wheel
    as package data and mapped onto the checkout by an editable install."""
    from importlib.resources import files

    try:
        root = files("fbtrack._models")
    except ModuleNotFoundError:
        # An editable install made before models/ became a package: its import hook does not
        # know fbtrack._models, but the checkout's folder is right beside the package.
        checkout = Path(__file__).resolve().parent.parent
        if (checkout / "pyproject.toml").is_file() and (checkout / "models").is_dir():
            return checkout / "models"
        raise
    # Installed as plain files (a wheel, or a checkout): a real folder, so paths can be handed
    # to open() and shown to the user.
    return Path(str(root))


#: Folder of the built-in model descriptions (``tunnels/``, ``rigs/``, ``samples/``): the
#: repository's ``models/``, or its copy inside an installed fbtrack (``fbtrack/_models``).
MODELS_DIR = _models_dir()


def builtin_model(relative: str) -> Path:
    """Path of a built-in model file, e.g. ``builtin_model("tunnels/csiro_vwt.toml")``."""
    path = MODELS_DIR / relative
    if not path.is_file():
        raise InputError(f"built-in model file not found in {MODELS_DIR} (fbtrack installed "
                         "without its package data? reinstall it)", path)
    return path


def read_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file; a missing or malformed file raises InputError naming it."""
    path = Path(path)
    if not path.is_file():
        raise InputError("file not found", path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"malformed TOML: {exc}", path) from None
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror}", path) from None


class _Reader:
    """Typed access to a TOML table with errors that name the file and the key."""

    def __init__(self, data: dict[str, Any], path: Path, prefix: str = "") -> None:
        self.data, self.path, self.prefix = data, path, prefix

    def _key(self, key: str) -> str:
        return f"{self.prefix}{key}"

    def table(self, key: str, required: bool = True) -> _Reader:
        value = self.data.get(key, None)
        if value is None:
            if required:
                raise InputError(f"missing table [{self._key(key)}]", self.path)
            value = {}
        if not isinstance(value, dict):
            raise InputError(f"'{self._key(key)}' must be a table", self.path)
        return _Reader(value, self.path, f"{self._key(key)}.")

    def number(self, key: str, default: float | None = None, *, positive: bool = False,
               nonnegative: bool = False) -> float:
        if key not in self.data:
            if default is None:
                raise InputError(f"missing key '{self._key(key)}'", self.path)
            return float(default)
        value = self.data[key]
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise InputError(f"'{self._key(key)}' must be a number, got {value!r}", self.path)
        value = float(value)
        if not np.isfinite(value):
            raise InputError(f"'{self._key(key)}' must be finite, got {value!r}", self.path)
        if positive and value <= 0:
            raise InputError(f"'{self._key(key)}' must be > 0, got {value!r}", self.path)
        if nonnegative and value < 0:
            raise InputError(f"'{self._key(key)}' must be >= 0, got {value!r}", self.path)
        return value

    def vector(self, key: str, n: int, default: list[float] | None = None) -> np.ndarray:
        if key not in self.data:
            if default is None:
                raise InputError(f"missing key '{self._key(key)}'", self.path)
            return np.asarray(default, float)
        value = self.data[key]
        try:
            arr = np.asarray(value, float)
        except (TypeError, ValueError):
            raise InputError(f"'{self._key(key)}' must be a list of {n} numbers",
                             self.path) from None
        if arr.shape != (n,) or not np.all(np.isfinite(arr)):
            raise InputError(
                f"'{self._key(key)}' must be a list of {n} finite numbers, got {value!r}", self.path
            )
        return arr

    def string(self, key: str, default: str | None = None) -> str:
        if key not in self.data:
            if default is None:
                raise InputError(f"missing key '{self._key(key)}'", self.path)
            return default
        value = self.data[key]
        if not isinstance(value, str):
            raise InputError(f"'{self._key(key)}' must be a string, got {value!r}", self.path)
        return value


# ---------------------------------------------------------------------------------------------
# Tunnel
# ---------------------------------------------------------------------------------------------
def load_tunnel(path: str | Path | None = None) -> Tunnel:
    """Load a tunnel description (default: the built-in CSIRO VWT)."""
    path = Path(path) if path is not None else builtin_model("tunnels/csiro_vwt.toml")
    r = _Reader(read_toml(path), path)
    check_keys(r.data, TUNNEL_FILE, path)
    if r.table("screen", required=False).number("z", 0.0) != 0.0:
        raise InputError("screen.z must be 0: the tunnel frame's origin is on the screen "
                         "(docs/conventions.md)", path)
    load_fan_full_speed(path)
    section = r.table("section")
    length = section.number("length", positive=True)
    side_base = section.number("side_base", positive=True)
    side_exit = section.number("side_exit", positive=True)
    air = r.table("air")
    if side_exit < side_base:
        raise InputError("section.side_exit must be >= section.side_base (a diverging section)",
                         path)
    module_length = section.number("module_length", length / 2, positive=True)
    shape = Tunnel(length=length, module_length=module_length, side_base=side_base,
                   side_exit=side_exit)
    legacy, faces, panes = _windows(r, path, shape)
    occluders = tuple(_occluder(_Reader(box, path, f"occluders[{i}]."), i, path)
                      for i, box in enumerate(_table_list(r, "occluders", path)))
    strips, corner_tables = [], []
    for i, led in enumerate(_table_list(r, "leds", path)):
        strip = _led_strip(_Reader(led, path, f"leds[{i}]."), i, path, shape)
        strips.append(strip)
        if strip.corner is not None:
            corner_tables.append(led)
    mapping = AirMapping(
        z_ref=air.number("z_ref", 0.0),
        fan_gain=air.number("fan_gain", positive=True),
        fan_gain_sd=air.number("fan_gain_sd", nonnegative=True),
        fan_offset=air.number("fan_offset", 0.0),
        fan_offset_sd=air.number("fan_offset_sd", nonnegative=True),
        core_factor=air.number("core_factor", 1.0, positive=True),
        core_factor_sd=air.number("core_factor_sd", 0.02, nonnegative=True),
        core_slope=air.number("core_slope", 0.0),
        core_slope_sd=air.number("core_slope_sd", 0.005, nonnegative=True),
        flow_lag=air.number("flow_lag", 1.5, nonnegative=True),
        turbulence_intensity=air.number("turbulence_intensity", 0.004, nonnegative=True),
    )
    joints = None
    if "joints" in section.data:
        raw = section.data["joints"]
        if not isinstance(raw, list):
            raise InputError("'section.joints' must be a list of heights (m)", path)
        joints = tuple(float(v) for v in section.vector("joints", len(raw)))
        if any(not 0.0 < z < length for z in joints):
            raise InputError(f"'section.joints' must lie inside (0, {length}) m, got "
                             f"{list(joints)}", path)
    return Tunnel(
        name=r.string("name", "tunnel"),
        length=length,
        module_length=module_length,
        side_base=side_base,
        side_exit=side_exit,
        window_width=legacy.get("width", 0.0),
        window_height=legacy.get("height", 0.0),
        window_z_offset=legacy.get("z_offset", 0.0),
        window_faces=faces,
        occluders=occluders,
        leds=tuple(corner_tables),
        air=mapping,
        source=str(path),
        windows=panes,
        led_strips=tuple(strips),
        joints=joints,
        scene=_twin_table(r, path),
        fan_log=_fan_log_convention(r, path),
    )


def _table_list(r: _Reader, key: str, path: Path) -> list[dict]:
    """An array of tables (``[[key]]``), empty when absent."""
    value = r.data.get(key, [])
    if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
        raise InputError(f"'{key}' must be an array of tables ([[{key}]])", path)
    return value


def _windows(r: _Reader, path: Path, shape: Tunnel
             ) -> tuple[dict[str, float], tuple[str, ...], tuple[Window, ...] | None]:
    """The windows of a tunnel file: the module-repeated ``[windows]`` table (its width, height
    and offset), the faces with windows, and the windows as :class:`Window` (None where the
    file has only ``[windows]``: the tunnel then derives them)."""
    legacy: dict[str, float] = {}
    faces: list[str] = []
    panes: list[Window] = []
    mount_default = None
    if "windows" in r.data:
        w = r.table("windows")
        legacy = {"width": w.number("width", positive=True),
                  "height": w.number("height", positive=True),
                  "z_offset": w.number("z_offset_in_module", 0.0, nonnegative=True)}
        raw = w.data.get("faces", ["front", "left"])
        if not isinstance(raw, list) or not all(isinstance(f, str) for f in raw):
            raise InputError("'windows.faces' must be a list of face names", path)
        for face in raw:
            if face not in FACES:
                raise InputError(f"windows.faces: unknown face {face!r}", path)
        faces = list(raw)
        if "mount" in w.data:
            mount_default = w.number("mount", nonnegative=True)
        module = replace(shape, window_width=legacy["width"], window_height=legacy["height"],
                         window_z_offset=legacy["z_offset"], window_faces=tuple(faces))
        panes = [replace(p, mount=mount_default) for p in module.panes()]
    extra = _table_list(r, "window", path)
    if not legacy and not extra:
        raise InputError("missing table [windows] (or [[window]] tables): a tunnel needs "
                         "windows", path)
    for i, table in enumerate(extra):
        win = _window(_Reader(table, path, f"window[{i}]."), i, path, shape)
        panes.append(win)
        if win.face not in faces:
            faces.append(win.face)
    if not extra and mount_default is None:
        return legacy, tuple(faces), None
    return legacy, tuple(faces), tuple(panes)


def _window(w: _Reader, i: int, path: Path, shape: Tunnel) -> Window:
    """One ``[[window]]`` table: ``face``; ``polygon`` = [[across, z], ...] (m), or ``z`` =
    [z_min, z_max] (m) with ``width`` (m, centred on ``centre``, default 0) or ``margin`` (m in
    from both edges of the face at every height: the width follows the diverging walls);
    optional ``mount`` (m) and ``name``."""
    where = f"window[{i}]"
    face = w.string("face")
    if face not in FACES:
        raise InputError(f"{where}.face: unknown face {face!r} (one of {FACES})", path)
    name = w.string("name", f"{face} window {i + 1}")
    mount = w.number("mount", nonnegative=True) if "mount" in w.data else None
    forms = [k for k in ("polygon", "width", "margin") if k in w.data]
    if len(forms) != 1:
        raise InputError(f"{where}: give exactly one of 'polygon', 'width' or 'margin', got "
                         f"{forms or 'none'}", path)
    try:
        if forms[0] == "polygon":
            if "z" in w.data or "centre" in w.data:
                raise InputError(f"{where}: 'z' and 'centre' are for 'width' / 'margin' "
                                 "windows; a polygon gives its own vertices", path)
            try:
                poly = np.asarray(w.data["polygon"], float)
            except (TypeError, ValueError):
                poly = np.zeros((0,))
            if poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 3 or not np.all(
                    np.isfinite(poly)):
                raise InputError(f"'{where}.polygon' must be a list of >= 3 [across, z] pairs "
                                 "(m)", path)
            win = Window(name, face, poly, mount)
        else:
            z0, z1 = w.vector("z", 2)
            if not z1 > z0:
                raise InputError(f"'{where}.z' must be [z_min, z_max] with z_max > z_min", path)
            if forms[0] == "width":
                half = 0.5 * w.number("width", positive=True)
                c = w.number("centre", 0.0)
                win = Window.rectangle(name, face, (c - half, c + half), (z0, z1), mount)
            else:
                if "centre" in w.data:
                    raise InputError(f"{where}: 'centre' is for 'width' windows", path)
                win = Window.following_walls(name, face, shape, (z0, z1),
                                             w.number("margin", nonnegative=True), mount)
    except ValueError as exc:
        raise InputError(f"{where}: {exc}", path) from None
    poly = win.polygon
    if poly[:, 1].min() < -1e-9 or poly[:, 1].max() > shape.length + 1e-9:
        raise InputError(f"{where}: z must lie within the section, 0 to {shape.length} m", path)
    over = np.abs(poly[:, 0]) - shape.half_width(poly[:, 1])
    if over.max() > 1e-6:
        k = int(np.argmax(over))
        raise InputError(f"{where}: vertex (across {poly[k, 0]:.4f} m, z {poly[k, 1]:.4f} m) "
                         f"is {1e3 * over[k]:.1f} mm beyond the edge of the {face} face", path)
    return win


def _occluder(b: _Reader, i: int, path: Path) -> Box | OrientedBox:
    """One ``[[occluders]]`` table: ``min``, ``max`` (an axis-aligned box, m), or ``centre``,
    ``half_size`` (m) and optional ``rotation_deg`` (about tunnel x, then y, then z, deg) or
    ``rvec`` (rad): an oriented box; optional ``albedo`` (RGB 0..1) and ``name``."""
    where = f"occluders[{i}]"
    name = b.string("name", f"occluder {i}")
    albedo: tuple[float, float, float] | None = None
    if "albedo" in b.data:
        rgb = b.vector("albedo", 3)
        albedo = (float(rgb[0]), float(rgb[1]), float(rgb[2]))
        if min(albedo) < 0 or max(albedo) > 1:
            raise InputError(f"'{where}.albedo' must be three reflectances in 0..1", path)
    aligned = [k for k in ("min", "max") if k in b.data]
    oriented = [k for k in ("centre", "half_size", "rotation_deg", "rvec") if k in b.data]
    if aligned and oriented:
        raise InputError(f"{where}: give 'min'/'max' (an axis-aligned box) or 'centre'/"
                         f"'half_size' (an oriented box), not both", path)
    if not oriented:
        lo, hi = b.vector("min", 3), b.vector("max", 3)
        if np.any(hi <= lo):
            raise InputError(f"{where}: every 'max' must exceed 'min'", path)
        return Box(name, lo, hi, albedo)
    centre, half = b.vector("centre", 3), b.vector("half_size", 3)
    if np.any(half <= 0):
        raise InputError(f"'{where}.half_size' must be three positive half-lengths (m)", path)
    if "rotation_deg" in b.data and "rvec" in b.data:
        raise InputError(f"{where}: give 'rotation_deg' or 'rvec', not both", path)
    if "rvec" in b.data:
        R = rodrigues(b.vector("rvec", 3))
    else:
        R = rotation_from_degrees(b.vector("rotation_deg", 3, [0.0, 0.0, 0.0]))
    return OrientedBox(name, centre, half, R, albedo)


def _led_strip(led: _Reader, i: int, path: Path, shape: Tunnel) -> LedStrip:
    """One ``[[leds]]`` table: ``corner`` = [sx, sy] (signs) and ``z_range`` (m), or ends ``a``,
    ``b`` (3,) m anywhere; optional ``width`` (m) and ``name``."""
    where = f"leds[{i}]"
    width = led.number("width", positive=True) if "width" in led.data else None
    name = led.string("name", f"LED strip {i + 1}")
    free = [k for k in ("a", "b") if k in led.data]
    corner = [k for k in ("corner", "z_range") if k in led.data]
    if free and corner:
        raise InputError(f"{where}: give 'corner'/'z_range' (a corner strip) or 'a'/'b' (a "
                         "strip anywhere), not both", path)
    if free:
        a, b = led.vector("a", 3), led.vector("b", 3)
        if np.linalg.norm(b - a) <= 0:
            raise InputError(f"{where}: 'a' and 'b' must differ", path)
        return LedStrip(name, a=a, b=b, width=width)
    c = led.vector("corner", 2, [1.0, 1.0])
    if not np.all(np.isin(c, (-1.0, 1.0))):
        raise InputError(f"'{where}.corner' must be the signs of x and y, e.g. [-1, 1]", path)
    z = led.vector("z_range", 2, [0.0, shape.module_length])
    if not (0.0 <= z[0] < z[1] <= shape.length):
        raise InputError(f"'{where}.z_range' must be [z0, z1] within 0 to {shape.length} m",
                         path)
    return LedStrip(name, corner=(float(c[0]), float(c[1])), z_range=(float(z[0]), float(z[1])),
                    width=width)


def _twin_table(r: _Reader, path: Path) -> dict[str, Any]:
    """The ``[twin]`` table: overrides of the twin's scene settings (``TWIN_KEYS``)."""
    t = r.table("twin", required=False)
    out: dict[str, Any] = {}
    for key, kind in TWIN_KEYS.items():
        if key not in t.data:
            continue
        if kind == "face":
            face = t.string(key)
            if face not in FACES:
                raise InputError(f"'twin.{key}' must be a face {FACES}, got {face!r}", path)
            out[key] = face
        elif kind == 1:
            out[key] = t.number(key)
        else:
            out[key] = tuple(float(v) for v in t.vector(key, int(kind)))
    return out


def _fan_log_convention(r: _Reader, path: Path) -> dict[str, str]:
    """``[fan] log_unit`` and ``log_clock``: what the tunnel's fan controller logs (the unit and
    the clock ``fbtrack synth`` writes the twin's fan log in); empty where not stated."""
    from fbtrack.io.logclock import CLOCKS, FAN_UNITS

    fan = r.table("fan", required=False)
    out = {}
    if "log_unit" in fan.data:
        unit = fan.string("log_unit")
        if unit not in FAN_UNITS:
            raise InputError(f"'fan.log_unit' must be one of {tuple(FAN_UNITS)}, got {unit!r}",
                             path)
        out["unit"] = unit
    if "log_clock" in fan.data:
        clock = fan.string("log_clock")
        if clock not in CLOCKS:
            raise InputError(f"'fan.log_clock' must be one of {tuple(CLOCKS)}, got {clock!r}",
                             path)
        out["clock"] = clock
    return out


def load_fan_full_speed(path: str | Path | None = None) -> dict[str, float]:
    """The fan's full speed (100 %) in each unit the tunnel file states, e.g. ``{"Hz": 50.0}``.

    From the optional ``[fan]`` table: ``full_speed_hz`` (motor frequency, Hz), ``full_speed_rpm``
    (rev/min), ``full_speed_m_s`` (the controller's air-speed reading at full fan, m/s), each > 0.
    A fan log in one of these units is converted to % of full speed, the unit of the tunnel's fan
    law (``[air] fan_gain`` is m/s per %), by ``100 * value / full_speed``.
    """
    from fbtrack.io.logclock import FAN_UNITS

    path = Path(path) if path is not None else builtin_model("tunnels/csiro_vwt.toml")
    fan = _Reader(read_toml(path), path).table("fan", required=False)
    return {unit: fan.number(key, positive=True) for unit, key in FAN_UNITS.items()
            if key is not None and key in fan.data}


# ---------------------------------------------------------------------------------------------
# Rig
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CalibrationKit:
    """A lab's calibration boards, from a rig file's optional ``[calibration]`` table: what
    ``fbtrack synth`` photographs and writes into the experiment file it makes (a real
    experiment file states its own boards, docs/experiment-file.md).

    ``board``: the hand-held (intrinsics) board (None: the twin's 10 x 7 of 25 mm);
    ``survey_boards``: per camera, the board photographed at its surveyed pose (default
    ``board``); ``survey_jig``: per camera, the centre (3,) m in the tunnel frame where the
    survey jig holds that board (default: the twin's CSIRO placements,
    :func:`fbtrack.synth.boards.surveyed_board_pose`). Boards are
    :class:`fbtrack.board_spec.BoardSpec`.
    """

    board: BoardSpec | None = None
    survey_boards: dict[str, BoardSpec] = field(default_factory=dict)
    survey_jig: dict[str, np.ndarray] = field(default_factory=dict)

    def intrinsics_board(self) -> BoardSpec:
        """The hand-held board (a BoardSpec)."""
        return self.board if self.board is not None else BoardSpec(10, 7, 0.025)

    def survey_board(self, camera: str) -> BoardSpec:
        """The board ``camera`` photographs at its surveyed pose (a BoardSpec)."""
        return self.survey_boards.get(camera, self.intrinsics_board())


@dataclass(frozen=True)
class Rig:
    """The cameras of an experiment, by name (``front``, ``left``, ``top``), and the lab's
    calibration boards (``calibration``, a :class:`CalibrationKit`)."""

    name: str
    cameras: dict[str, Camera]
    image_size: tuple[int, int]
    fps: float
    calibration: CalibrationKit = field(default_factory=CalibrationKit)
    source: str | None = None  # the file it was loaded from, if any

    def __getitem__(self, name: str) -> Camera:
        return self.cameras[name]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.cameras)

    def scaled(self, scale: float) -> Rig:
        """The same rig with images resized by ``scale`` (intrinsics scaled, pixel centres kept)."""
        from dataclasses import replace

        w, h = self.image_size
        size = (int(round(w * scale)), int(round(h * scale)))
        cams = {}
        for name, cam in self.cameras.items():
            K = cam.K.copy()
            K[0, 0] *= size[0] / w
            K[1, 1] *= size[1] / h
            # Pixel-centre convention: u' + 0.5 = (u + 0.5) * scale.
            K[0, 2] = (K[0, 2] + 0.5) * size[0] / w - 0.5
            K[1, 2] = (K[1, 2] + 0.5) * size[1] / h - 0.5
            cams[name] = replace(cam, K=K, image_size=size)
        return replace(self, cameras=cams, image_size=size)


def camera_from_table(name: str, cam: _Reader, image_size: tuple[int, int], fps: float) -> Camera:
    """Build a Camera from a rig-file table (look-at form or explicit ``rvec``/``tvec``)."""
    K = np.array(
        [
            [cam.number("fx", positive=True), 0.0, cam.number("cx")],
            [0.0, cam.number("fy", positive=True), cam.number("cy")],
            [0.0, 0.0, 1.0],
        ]
    )
    dist = cam.vector("dist", 5, [0.0] * 5)
    if "rvec" in cam.data:
        R = rodrigues(cam.vector("rvec", 3))
        t = cam.vector("tvec", 3)
    else:
        position = cam.vector("position", 3)
        try:
            R0 = look_at_rotation(position, cam.vector("look_at", 3), cam.vector("up", 3))
        except ValueError as exc:
            raise InputError(f"cameras.{name}: {exc}", cam.path) from None
        R = rotation_from_tilt(cam.vector("tilt_deg", 3, [0.0, 0.0, 0.0])) @ R0
        t = -R @ position
        # The design placement as written, for the nominal rig the twin writes.
        extras = {"design": {k: [float(v) for v in cam.vector(k, 3)]
                             for k in ("position", "look_at", "up")}}
        return Camera(name=name, K=K, dist=dist, R_cam_tunnel=R, t_cam_tunnel=t,
                      image_size=image_size, fps=fps, extras=extras)
    return Camera(name=name, K=K, dist=dist, R_cam_tunnel=R, t_cam_tunnel=t,
                  image_size=image_size, fps=fps)


def load_rig(path: str | Path | None = None) -> Rig:
    """Load a camera-rig description (default: the built-in CSIRO VWT rig)."""
    path = Path(path) if path is not None else builtin_model("rigs/csiro_vwt_rig.toml")
    r = _Reader(read_toml(path), path)
    check_keys(r.data, RIG_FILE, path)
    size_vec = r.vector("image_size", 2)
    if np.any(size_vec <= 0) or np.any(size_vec != np.round(size_vec)):
        raise InputError("'image_size' must be two positive integers (width, height)", path)
    image_size = (int(size_vec[0]), int(size_vec[1]))
    fps = r.number("fps", positive=True)
    tables = r.table("cameras")
    cameras = {}
    for name in tables.data:
        if name not in CAMERA_NAMES:
            raise InputError(f"cameras.{name}: camera names must be one of {CAMERA_NAMES}", path)
        cameras[name] = camera_from_table(name, tables.table(name), image_size, fps)
    if not cameras:
        raise InputError("no [cameras.<name>] tables", path)
    return Rig(r.string("name", "rig"), cameras, image_size, fps,
               _calibration_kit(r, path, tuple(cameras)), str(path))


def _calibration_kit(r: _Reader, path: Path, cameras: tuple[str, ...]) -> CalibrationKit:
    """A rig file's ``[calibration]``: ``board``, ``[calibration.survey_board.<cam>]`` (keys
    left out come from ``board``) and ``[calibration.survey_jig.<cam>] centre`` (m)."""
    kit = r.table("calibration", required=False)
    board = (board_spec(kit.data["board"], "calibration.board", path)
             if "board" in kit.data else None)
    boards, jig = {}, {}
    for name, table in kit.table("survey_board", required=False).data.items():
        boards[name] = board_spec(table, f"calibration.survey_board.{name}", path, board)
    jigs = kit.table("survey_jig", required=False)
    for name in jigs.data:
        if name not in cameras:
            raise InputError(f"calibration.survey_jig.{name}: the rig has no camera {name!r}",
                             path)
        jig[name] = jigs.table(name).vector("centre", 3)
    for name in boards:
        if name not in cameras:
            raise InputError(f"calibration.survey_board.{name}: the rig has no camera "
                             f"{name!r}", path)
    return CalibrationKit(board, boards, jig)


# ---------------------------------------------------------------------------------------------
# Samples
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Sample:
    """One bark sample with the paper's Table 1 columns; derived columns are properties.

    Stored in SI: ``L, W, D`` (m), ``wet_mass`` (kg), ``moisture_content`` (dry basis, fraction).
    """

    id: str
    L: float
    W: float
    D: float
    wet_mass: float
    moisture_content: float

    @property
    def aspect_ratios(self) -> tuple[float, float, float]:
        """(L/W, L/D, W/D)."""
        return self.L / self.W, self.L / self.D, self.W / self.D

    @property
    def face_areas(self) -> tuple[float, float, float]:
        """(A1 = L W, A2 = L D, A3 = W D), m^2."""
        return self.L * self.W, self.L * self.D, self.W * self.D

    @property
    def volume(self) -> float:
        """Envelope volume L W D, m^3."""
        return self.L * self.W * self.D

    @property
    def surface_to_volume(self) -> float:
        """SA/V of the rectangular envelope, 1/m."""
        return 2.0 * sum(self.face_areas) / self.volume

    @property
    def dry_mass(self) -> float:
        """M_d = M_w / (1 + MC), kg."""
        return self.wet_mass / (1.0 + self.moisture_content)

    @property
    def density(self) -> float:
        """Dry envelope density M_d / V, kg/m^3."""
        return self.dry_mass / self.volume

    @property
    def size(self) -> float:
        """Characteristic size (the longest dimension), m."""
        return max(self.L, self.W, self.D)

    def table_row(self) -> dict[str, float | str]:
        """The Table 1 row in the paper's units (cm, cm^2, cm^3, 1/cm, g, kg/m^3)."""
        ar1, ar2, ar3 = self.aspect_ratios
        a1, a2, a3 = self.face_areas
        return {
            "ID": self.id, "L (cm)": self.L * 100, "W (cm)": self.W * 100, "D (cm)": self.D * 100,
            "AR1 (L/W)": ar1, "AR2 (L/D)": ar2, "AR3 (W/D)": ar3,
            "A1 (cm2)": a1 * 1e4, "A2 (cm2)": a2 * 1e4, "A3 (cm2)": a3 * 1e4,
            "V (cm3)": self.volume * 1e6, "SA/V (1/cm)": self.surface_to_volume / 100,
            "M_w (g)": self.wet_mass * 1e3, "M_d (g)": self.dry_mass * 1e3,
            "rho (kg/m3)": self.density,
        }


_LENGTH_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
_MASS_UNITS = {"kg": 1.0, "g": 0.001}


def load_samples(path: str | Path | None = None) -> dict[str, Sample]:
    """Load a sample table (default: the paper's Table 1), keyed by sample id."""
    path = Path(path) if path is not None else builtin_model("samples/messmate_table1.toml")
    r = _Reader(read_toml(path), path)
    check_keys(r.data, SAMPLE_FILE, path)
    units = r.data.get("units", {"length": "m", "mass": "kg"})
    try:
        lu = _LENGTH_UNITS[units.get("length", "m")]
        mu = _MASS_UNITS[units.get("mass", "kg")]
    except (KeyError, AttributeError):
        raise InputError(f"units: unknown units {units!r} (length m/cm/mm, mass kg/g)",
                         path) from None
    mc_default = r.number("moisture_content", 0.0, nonnegative=True)
    rows = r.data.get("samples", [])
    if not isinstance(rows, list) or not rows:
        raise InputError("no [[samples]] entries", path)
    samples = {}
    for i, row in enumerate(rows):
        s = _Reader(row, path, f"samples[{i}].")
        sid = str(row.get("id", i + 1))
        if sid in samples:
            raise InputError(f"samples[{i}]: duplicate id {sid!r}", path)
        samples[sid] = Sample(
            id=sid,
            L=s.number("L", positive=True) * lu,
            W=s.number("W", positive=True) * lu,
            D=s.number("D", positive=True) * lu,
            wet_mass=s.number("wet_mass", positive=True) * mu,
            moisture_content=s.number("moisture_content", mc_default, nonnegative=True),
        )
    return samples


def load_sample(path: str | Path | None = None, sample_id: str | None = None) -> Sample:
    """One sample of a table (the first if ``sample_id`` is None)."""
    samples = load_samples(path)
    if sample_id is None:
        return next(iter(samples.values()))
    if sample_id not in samples:
        raise InputError(f"no sample with id {sample_id!r} (have {sorted(samples)})",
                         path or builtin_model("samples/messmate_table1.toml"))
    return samples[sample_id]
