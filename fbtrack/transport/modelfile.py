"""Transport model files (``models/transport/*.toml``): load, validate strictly, build the model.

A file describes one body, how it burns, its aerodynamics, the air and gravity, and an optional
initial state; the unit of every number is in its key's name (``_m``, ``_kg``, ``_s``,
``_m_s``, ...) or, for dimensionless numbers, stated in the docs (docs/transport.md). Unknown
tables and keys are errors, all of a file's at once, each with the nearest known key (the
project's :func:`fbtrack.schema.problems`); a bad value is an error naming the file and the key.

    name = "bark_slab_6dof"
    model = "6dof"                      # "3dof" (point mass) or "6dof" (rigid body)
    [body]      shape = "slab", length_m, width_m, thickness_m | diameter_m, mass_kg
    [burning]   burning = true, flame_out_s, burnout_s, char_fraction, ash_fraction,
                shrink_exponent           (fractions of the initial mass)
    [drag]      cd, area_m2               (3-DOF only; area default S/4 of the body)
    [aero]      coefficients = "crossflow" | "isotropic" | "table", reference_axis,
                cn90, ca0, cm1 | cd | table, reference_area_m2, reference_length_m, damping_cd
                                          (6-DOF only)
    [air]       density_kg_m3 | temperature_c, pressure_pa, humidity
    [gravity]   g_m_s2, direction
    [initial]   position_m, velocity_m_s, quaternion_wxyz, omega_rad_s
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fbtrack.errors import InputError
from fbtrack.models import MODELS_DIR
from fbtrack.physics import GRAVITY, air_density
from fbtrack.schema import VALUE, check_keys
from fbtrack.transport.burning import BurnLaw
from fbtrack.transport.coefficients import CrossFlow, Isotropic, load_table
from fbtrack.transport.dynamics3dof import PointMass3DOF, gravity_vector
from fbtrack.transport.dynamics6dof import RigidBody6DOF
from fbtrack.transport.inertia import SHAPES

__all__ = ["TRANSPORT_FILE", "TransportModelFile", "load_transport_model", "builtin_transport"]

#: The known keys of a transport model file (module docstring).
TRANSPORT_FILE: dict[str, Any] = {
    "name": VALUE, "description": VALUE, "model": VALUE,
    "body": {"shape": VALUE, "length_m": VALUE, "width_m": VALUE, "thickness_m": VALUE,
             "diameter_m": VALUE, "mass_kg": VALUE},
    "burning": {"burning": VALUE, "flame_out_s": VALUE, "burnout_s": VALUE,
                "char_fraction": VALUE, "ash_fraction": VALUE, "shrink_exponent": VALUE},
    "drag": {"cd": VALUE, "area_m2": VALUE},
    "aero": {"coefficients": VALUE, "reference_axis": VALUE, "cn90": VALUE, "ca0": VALUE,
             "cm1": VALUE, "cd": VALUE, "table": VALUE, "reference_area_m2": VALUE,
             "reference_length_m": VALUE, "damping_cd": VALUE},
    "air": {"density_kg_m3": VALUE, "temperature_c": VALUE, "pressure_pa": VALUE,
            "humidity": VALUE},
    "gravity": {"g_m_s2": VALUE, "direction": VALUE},
    "initial": {"position_m": VALUE, "velocity_m_s": VALUE, "quaternion_wxyz": VALUE,
                "omega_rad_s": VALUE},
}

_AXES = {"x": 0, "y": 1, "z": 2}
_LAW_KEYS = {"crossflow": ("cn90", "ca0", "cm1"), "isotropic": ("cd",), "table": ("table",)}
_SHAPE_KEYS = {"slab": ("length_m", "width_m", "thickness_m"),
               "cylinder": ("length_m", "diameter_m"), "sphere": ("diameter_m",)}


@dataclass(frozen=True)
class TransportModelFile:
    """A loaded model file: ``name``, ``path``, ``model`` (a
    :class:`~fbtrack.transport.dynamics3dof.PointMass3DOF` or
    :class:`~fbtrack.transport.dynamics6dof.RigidBody6DOF`), its ``y0`` (the file's
    ``[initial]`` state, (6,) or (13,)), ``dims`` (3,) m the body's initial sides and
    ``description``."""

    name: str
    path: Path
    model: Any
    y0: np.ndarray
    dims: np.ndarray
    description: str


class _Table:
    """Typed access to one table of the file, errors naming the file and the dotted key."""

    def __init__(self, data: dict[str, Any], path: Path, prefix: str) -> None:
        self.data, self.path, self.prefix = data, path, prefix

    def has(self, key: str) -> bool:
        return key in self.data

    def fail(self, key: str, problem: str) -> InputError:
        return InputError(f"'{self.prefix}{key}' {problem}", self.path)

    def number(self, key: str, default: float | None = None, *, low: float | None = None,
               high: float | None = None, low_open: bool = True) -> float:
        if key not in self.data:
            if default is None:
                raise InputError(f"missing key '{self.prefix}{key}'", self.path)
            return float(default)
        value = self.data[key]
        if isinstance(value, bool) or not isinstance(value, int | float) \
                or not math.isfinite(value):
            raise self.fail(key, f"must be a finite number, got {value!r}")
        value = float(value)
        if low is not None and (value <= low if low_open else value < low):
            raise self.fail(key, f"must be {'>' if low_open else '>='} {low:g}, got {value!r}")
        if high is not None and value >= high:
            raise self.fail(key, f"must be < {high:g}, got {value!r}")
        return value

    def vector(self, key: str, n: int, default: tuple[float, ...]) -> np.ndarray:
        if key not in self.data:
            return np.asarray(default, float)
        value = self.data[key]
        ok = isinstance(value, list) and len(value) == n and all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            for v in value)
        if not ok:
            raise self.fail(key, f"must be a list of {n} finite numbers, got {value!r}")
        return np.asarray(value, float)

    def choice(self, key: str, options: tuple[str, ...], default: str | None = None) -> str:
        if key not in self.data:
            if default is None:
                raise InputError(f"missing key '{self.prefix}{key}' (one of {options})",
                                 self.path)
            return default
        value = self.data[key]
        if value not in options:
            raise self.fail(key, f"must be one of {options}, got {value!r}")
        return value

    def only(self, allowed: tuple[str, ...], why: str) -> None:
        for key in self.data:
            if key not in allowed:
                raise self.fail(key, f"does not apply {why} (keys here: {', '.join(allowed)})")


def _table(data: dict[str, Any], key: str, path: Path, required: bool) -> _Table:
    if key not in data:
        if required:
            raise InputError(f"missing table [{key}]", path)
        return _Table({}, path, f"{key}.")
    return _Table(data[key], path, f"{key}.")


def _body(data: dict[str, Any], path: Path) -> tuple[str, np.ndarray, float]:
    body = _table(data, "body", path, True)
    shape = body.choice("shape", SHAPES)
    body.only((*_SHAPE_KEYS[shape], "shape", "mass_kg"), f"to shape = '{shape}'")
    mass = body.number("mass_kg", low=0.0)
    if shape == "slab":
        dims = [body.number(k, low=0.0) for k in _SHAPE_KEYS["slab"]]
    elif shape == "cylinder":
        length, d = body.number("length_m", low=0.0), body.number("diameter_m", low=0.0)
        dims = [length, d, d]
    else:
        d = body.number("diameter_m", low=0.0)
        dims = [d, d, d]
    return shape, np.asarray(dims), mass


def _burn(data: dict[str, Any], path: Path, mass: float) -> BurnLaw:
    t = _table(data, "burning", path, False)
    if not t.data or t.data.get("burning", True) is False:
        if t.data:
            t.only(("burning",), "to a body that does not burn (burning = false)")
        return BurnLaw.constant(mass)
    if not isinstance(t.data.get("burning", True), bool):
        raise t.fail("burning", f"must be true or false, got {t.data['burning']!r}")
    t_f = t.number("flame_out_s", low=0.0)
    t_b = t.number("burnout_s", low=0.0)
    if not t_b > t_f:
        raise t.fail("burnout_s", f"must be after 'burning.flame_out_s' ({t_f:g} s), got "
                     f"{t_b:g}")
    char = t.number("char_fraction", low=0.0, high=1.0)
    ash = t.number("ash_fraction", low=0.0, high=1.0)
    if not ash < char:
        raise t.fail("ash_fraction", f"must be below 'burning.char_fraction' ({char:g}), got "
                     f"{ash:g}")
    e = t.number("shrink_exponent", 1.0 / 3.0, low=0.0, high=0.5, low_open=False)
    return BurnLaw.from_phases(mass, char * mass, ash * mass, t_f, t_b, e)


def _rho(data: dict[str, Any], path: Path) -> float:
    air = _table(data, "air", path, True)
    if air.has("density_kg_m3"):
        air.only(("density_kg_m3",), "with 'air.density_kg_m3' given (density or "
                 "temperature/pressure/humidity, not both)")
        return air.number("density_kg_m3", low=0.0)
    temp = air.number("temperature_c")
    pressure = air.number("pressure_pa", low=0.0)
    rh = air.number("humidity", 0.0, low=0.0, high=1.0 + 1e-12, low_open=False)
    try:
        return air_density(temp, pressure, rh)
    except InputError as exc:
        raise InputError(f"[air]: {exc}", path) from None


def _mean_projected(shape: str, dims: np.ndarray) -> float:
    L, W, D = dims
    if shape == "sphere":
        return math.pi * L * L / 4.0
    if shape == "cylinder":
        return (math.pi * W * L + math.pi * W * W / 2.0) / 4.0   # S/4 of a cylinder
    return 0.5 * (L * W + L * D + W * D)


def load_transport_model(path: str | Path) -> TransportModelFile:
    """Load and validate a transport model file (module docstring); raises
    :class:`~fbtrack.errors.InputError` naming the file and the key on any problem."""
    path = Path(path)
    if not path.is_file():
        raise InputError("transport model file not found", path)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"malformed TOML: {exc}", path) from None
    check_keys(data, TRANSPORT_FILE, path)
    top = _Table(data, path, "")
    kind = top.choice("model", ("3dof", "6dof"))
    name = data.get("name", path.stem)
    description = data.get("description", "")
    if not isinstance(name, str) or not isinstance(description, str):
        raise InputError("'name' and 'description' must be strings", path)
    shape, dims, mass = _body(data, path)
    burn = _burn(data, path, mass)
    rho = _rho(data, path)
    grav = _table(data, "gravity", path, False)
    g = gravity_vector(grav.number("g_m_s2", GRAVITY, low=0.0),
                       grav.vector("direction", 3, (0.0, 0.0, -1.0)))
    if not np.linalg.norm(g) > 0:
        raise grav.fail("direction", "must be a non-zero vector")
    init = _table(data, "initial", path, False)
    pos = init.vector("position_m", 3, (0.0, 0.0, 1.0))
    vel = init.vector("velocity_m_s", 3, (0.0, 0.0, 0.0))

    if kind == "3dof":
        if "aero" in data:
            raise InputError("[aero] is for model = '6dof'; a 3-DOF model takes [drag]", path)
        drag = _table(data, "drag", path, True)
        cd = drag.number("cd", low=0.0)
        area = drag.number("area_m2", _mean_projected(shape, dims), low=0.0)
        init.only(("position_m", "velocity_m_s"), "to a 3-DOF model (no orientation)")
        model: Any = PointMass3DOF(burn=burn, cd=cd, area0=area, rho=rho, gravity=g)
        y0 = np.concatenate([pos, vel])
        return TransportModelFile(name, path, model, y0, dims, description)

    if "drag" in data:
        raise InputError("[drag] is for model = '3dof'; a 6-DOF model takes [aero]", path)
    aero = _table(data, "aero", path, True)
    law = aero.choice("coefficients", tuple(_LAW_KEYS), "crossflow")
    others = [k for other, keys in _LAW_KEYS.items() if other != law for k in keys
              if k not in _LAW_KEYS[law]]
    for key in others:
        if aero.has(key):
            raise aero.fail(key, f"does not apply to coefficients = '{law}' (its keys: "
                            f"{', '.join(_LAW_KEYS[law])})")
    default_axis = "x" if shape == "cylinder" else "z"
    axis = _AXES[aero.choice("reference_axis", tuple(_AXES), default_axis)]
    if shape == "cylinder" and axis != 0:
        raise aero.fail("reference_axis", "must be 'x' for a cylinder (its axis is body x)")
    if law == "crossflow":
        coeffs: Any = CrossFlow(cn90=aero.number("cn90", low=0.0, low_open=False),
                                ca0=aero.number("ca0", low=0.0, low_open=False),
                                cm1=aero.number("cm1", 0.0))
    elif law == "isotropic":
        coeffs = Isotropic(cd=aero.number("cd", low=0.0))
    else:
        table = aero.data.get("table")
        if isinstance(table, str):
            coeffs = load_table((path.parent / table).resolve())
        elif isinstance(table, dict):
            coeffs = load_table(table, path)
        else:
            raise aero.fail("table", "must be a file name (CSV or TOML, relative to this file) "
                            "or a table with alpha_deg, cn, ca, cm")
    L, W, D = dims
    if shape == "sphere":
        area_default, length_default = math.pi * L * L / 4.0, L
    elif shape == "cylinder":
        area_default, length_default = L * W, L
    else:
        # The face normal to the reference axis (a plate's broadside face for axis z).
        others_dims = [d for i, d in enumerate(dims) if i != axis]
        area_default, length_default = float(others_dims[0] * others_dims[1]), float(max(dims))
    area = aero.number("reference_area_m2", area_default, low=0.0)
    length = aero.number("reference_length_m", length_default, low=0.0)
    damping = aero.number("damping_cd", 1.2, low=0.0, low_open=False)
    q = init.vector("quaternion_wxyz", 4, (1.0, 0.0, 0.0, 0.0))
    if not np.linalg.norm(q) > 0:
        raise init.fail("quaternion_wxyz", "must be non-zero")
    om = init.vector("omega_rad_s", 3, (0.0, 0.0, 0.0))
    model = RigidBody6DOF(burn=burn, dims0=dims, aero=coeffs, area_ref0=area,
                          length_ref0=length, rho=rho, damping_cd=damping, gravity=g,
                          shape=shape, axis=axis)
    y0 = np.concatenate([pos, vel, q / np.linalg.norm(q), om])
    return TransportModelFile(name, path, model, y0, dims, description)


def builtin_transport(name: str) -> TransportModelFile:
    """A built-in model file, ``builtin_transport("bark_slab_6dof")`` ->
    ``models/transport/bark_slab_6dof.toml``."""
    path = MODELS_DIR / "transport" / f"{name}.toml"
    if not path.is_file():
        known = sorted(p.stem for p in (MODELS_DIR / "transport").glob("*.toml"))
        raise InputError(f"no built-in transport model {name!r} (known: {', '.join(known)})",
                         path)
    return load_transport_model(path)
