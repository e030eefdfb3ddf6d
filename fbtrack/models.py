"""Loading the model descriptions a user edits (``models/``, TOML): tunnel, camera rig, samples.

Every loader validates what it reads and raises :class:`fbtrack.errors.InputError` naming the file
and the key on any problem; unknown tables and keys are errors, all of a file's listed at once with
the nearest known key (the known keys are in :mod:`fbtrack.schema`). Units in the files are SI
unless the file says otherwise (the sample table is in cm and g, as measured, and converted here;
a fan log's unit is converted with the tunnel's ``[fan]`` full speed).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fbtrack.errors import InputError
from fbtrack.geometry.camera import Camera
from fbtrack.geometry.rotation import look_at_rotation, rotation_from_tilt
from fbtrack.geometry.tunnel import AirMapping, Box, Tunnel
from fbtrack.schema import CAMERA_NAMES, RIG_FILE, SAMPLE_FILE, TUNNEL_FILE, check_keys

#: Folder of the built-in model descriptions (the repository's ``models/``).
MODELS_DIR = Path(__file__).resolve().parent.parent / "models"


def builtin_model(relative: str) -> Path:
    """Path of a built-in model file, e.g. ``builtin_model("tunnels/csiro_vwt.toml")``."""
    path = MODELS_DIR / relative
    if not path.is_file():
        raise InputError("built-in model file not found (is fbtrack installed with -e?)", path)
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
    windows = r.table("windows")
    air = r.table("air")
    if side_exit < side_base:
        raise InputError("section.side_exit must be >= section.side_base (a diverging section)",
                         path)
    faces = tuple(windows.data.get("faces", ["front", "left"]))
    for face in faces:
        if face not in ("front", "back", "left", "right"):
            raise InputError(f"windows.faces: unknown face {face!r}", path)
    occluders = []
    for i, box in enumerate(r.data.get("occluders", [])):
        b = _Reader(box, path, f"occluders[{i}].")
        lo, hi = b.vector("min", 3), b.vector("max", 3)
        if np.any(hi <= lo):
            raise InputError(f"occluders[{i}]: every 'max' must exceed 'min'", path)
        occluders.append(Box(b.string("name", f"occluder {i}"), lo, hi))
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
    return Tunnel(
        name=r.string("name", "tunnel"),
        length=length,
        module_length=section.number("module_length", length / 2, positive=True),
        side_base=side_base,
        side_exit=side_exit,
        window_width=windows.number("width", positive=True),
        window_height=windows.number("height", positive=True),
        window_z_offset=windows.number("z_offset_in_module", 0.0, nonnegative=True),
        window_faces=faces,
        occluders=tuple(occluders),
        leds=tuple(r.data.get("leds", [])),
        air=mapping,
        source=str(path),
    )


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
class Rig:
    """The cameras of an experiment, by name (``front``, ``left``, ``top``)."""

    name: str
    cameras: dict[str, Camera]
    image_size: tuple[int, int]
    fps: float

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
        return Rig(self.name, cams, size, self.fps)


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
        from fbtrack.geometry.rotation import rodrigues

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
    return Rig(r.string("name", "rig"), cameras, image_size, fps)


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
