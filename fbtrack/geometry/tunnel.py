"""The working section of a vertical wind tunnel: its shape, its windows, what hides what, and the
air-velocity mapping by continuity.

Frame (docs/conventions.md): origin at the centre of the screen at the base of the working section,
z up along the flow, x to the right as the front camera sees it, y away from the front camera; m.
The section is square, side ``s(z) = s0 + 2 z tan(theta)``; the faces are named by the camera that
looks through them: ``front`` (y = -s/2), ``back`` (y = +s/2), ``left`` (x = -s/2), ``right``
(x = +s/2).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

FACES = ("front", "back", "left", "right")
# (axis index, sign) of each face's outward normal before the wall tilt.
_FACE_AXIS = {"front": (1, -1.0), "back": (1, 1.0), "left": (0, -1.0), "right": (0, 1.0)}


@dataclass(frozen=True)
class AirMapping:
    """Air speed on the axis at height z for fan setting f, by continuity through the section.

    ``u(z, f) = k(z) * U_ref(f) * (s(z_ref) / s(z))**2`` with ``U_ref(f) = fan_gain * f +
    fan_offset`` and ``k(z) = core_factor + core_slope * z``. Each coefficient has a 1-sigma prior
    uncertainty (``*_sd``) that the estimator uses and refines.
    """

    z_ref: float = 0.0
    fan_gain: float = 0.20
    fan_gain_sd: float = 0.004
    fan_offset: float = 0.0
    fan_offset_sd: float = 0.10
    core_factor: float = 1.0
    core_factor_sd: float = 0.02
    core_slope: float = 0.0
    core_slope_sd: float = 0.005
    flow_lag: float = 1.5
    turbulence_intensity: float = 0.004

    def reference_speed(self, fan: np.ndarray | float) -> np.ndarray:
        """U_ref (m/s) at the reference height for fan setting(s) ``fan`` (%)."""
        return self.fan_gain * np.asarray(fan, float) + self.fan_offset

    def fan_for_reference_speed(self, speed: np.ndarray | float) -> np.ndarray:
        """Fan setting (%) that gives reference speed ``speed`` (m/s): the inverse fan law."""
        return (np.asarray(speed, float) - self.fan_offset) / self.fan_gain

    def core_factor_at(self, z: np.ndarray | float) -> np.ndarray:
        """k(z), dimensionless."""
        return self.core_factor + self.core_slope * np.asarray(z, float)

    def coefficients(self) -> dict[str, float]:
        """The four mapping coefficients by name."""
        return {
            "fan_gain": self.fan_gain,
            "fan_offset": self.fan_offset,
            "core_factor": self.core_factor,
            "core_slope": self.core_slope,
        }

    def prior_sd(self) -> dict[str, float]:
        """1-sigma prior uncertainty of each coefficient, by name."""
        return {
            "fan_gain": self.fan_gain_sd,
            "fan_offset": self.fan_offset_sd,
            "core_factor": self.core_factor_sd,
            "core_slope": self.core_slope_sd,
        }


@dataclass(frozen=True)
class Box:
    """An opaque axis-aligned box (tunnel frame, m) that hides what is behind it."""

    name: str
    min: np.ndarray
    max: np.ndarray

    def hit(self, origin: np.ndarray, direction: np.ndarray, t_max: np.ndarray) -> np.ndarray:
        """Whether rays ``origin + t * direction`` (N, 3), 0 < t < t_max (N,), cross the box."""
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / direction
            t1 = (self.min - origin) * inv
            t2 = (self.max - origin) * inv
        t_near = np.nanmax(np.minimum(t1, t2), axis=1)
        t_far = np.nanmin(np.maximum(t1, t2), axis=1)
        return (t_near <= t_far) & (t_far > 0.0) & (t_near < t_max)


@dataclass(frozen=True)
class Tunnel:
    """Geometry of the working section and its air-velocity mapping.

    Attributes (SI): ``length``, ``module_length``, ``side_base`` s0 and ``side_exit``
    (square sides at z = 0 and z = length), window ``window_width`` x ``window_height`` centred on
    each module of each face in ``window_faces`` starting ``window_z_offset`` above the module's
    base, opaque ``occluders``, LED strips, and the ``air`` mapping.
    """

    name: str = "CSIRO Vertical Wind Tunnel"
    length: float = 4.25
    module_length: float = 2.125
    side_base: float = 0.770
    side_exit: float = 1.000
    window_width: float = 0.525
    window_height: float = 1.980
    window_z_offset: float = 0.0725
    window_faces: tuple[str, ...] = ("front", "left")
    occluders: tuple[Box, ...] = ()
    leds: tuple[dict, ...] = ()
    air: AirMapping = field(default_factory=AirMapping)
    source: str | None = None  # the file it was loaded from, if any

    # -- shape -------------------------------------------------------------------------------
    @property
    def tan_theta(self) -> float:
        """Tangent of the wall divergence angle (per wall)."""
        return (self.side_exit - self.side_base) / (2.0 * self.length)

    @property
    def divergence_deg(self) -> float:
        """Wall divergence angle, deg (1.55 for the CSIRO VWT)."""
        return float(np.degrees(np.arctan(self.tan_theta)))

    def side(self, z: np.ndarray | float) -> np.ndarray:
        """Square side s(z), m."""
        return self.side_base + 2.0 * self.tan_theta * np.asarray(z, float)

    def half_width(self, z: np.ndarray | float) -> np.ndarray:
        """Half side s(z)/2, m."""
        return 0.5 * self.side(z)

    def contains(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Whether points (N, 3) lie inside the section, at least ``margin`` m from every wall."""
        p = np.atleast_2d(points)
        h = self.half_width(p[:, 2]) - margin
        return (
            (np.abs(p[:, 0]) <= h)
            & (np.abs(p[:, 1]) <= h)
            & (p[:, 2] >= margin)
            & (p[:, 2] <= self.length - margin)
        )

    def wall_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (N,) to the nearest side wall, m (positive inside)."""
        p = np.atleast_2d(points)
        h = self.half_width(p[:, 2])
        return np.minimum(h - np.abs(p[:, 0]), h - np.abs(p[:, 1])) * np.cos(
            np.arctan(self.tan_theta)
        )

    def face_plane(self, face: str) -> tuple[np.ndarray, float]:
        """Unit outward normal n (3,) and offset d of a face plane ``n . p = d``."""
        axis, sign = _FACE_AXIS[face]
        n = np.zeros(3)
        n[axis] = sign
        n[2] = -self.tan_theta
        norm = float(np.linalg.norm(n))
        return n / norm, 0.5 * self.side_base / norm

    def mirror(self, points: np.ndarray, face: str) -> np.ndarray:
        """Mirror images (N, 3) of points (N, 3) in the inner surface of a face."""
        n, d = self.face_plane(face)
        p = np.atleast_2d(points)
        return p - 2.0 * (p @ n - d)[:, None] * n[None, :]

    def window_ranges(self) -> list[tuple[float, float]]:
        """(z_min, z_max) of the windows of each module, m."""
        n_modules = int(round(self.length / self.module_length))
        return [
            (
                k * self.module_length + self.window_z_offset,
                k * self.module_length + self.window_z_offset + self.window_height,
            )
            for k in range(n_modules)
        ]

    def in_window(self, points: np.ndarray, face: str) -> np.ndarray:
        """Whether points (N, 3) on a face lie inside one of its windows."""
        if face not in self.window_faces:
            return np.zeros(len(np.atleast_2d(points)), bool)
        p = np.atleast_2d(points)
        across = p[:, 0] if face in ("front", "back") else p[:, 1]
        ok_across = np.abs(across) <= 0.5 * self.window_width
        ok_z = np.zeros(len(p), bool)
        for z0, z1 in self.window_ranges():
            ok_z |= (p[:, 2] >= z0) & (p[:, 2] <= z1)
        return ok_across & ok_z

    # -- visibility ----------------------------------------------------------------------------
    def exit_point(self, points: np.ndarray, towards: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where rays from inside points (N, 3) towards a camera centre (3,) leave the section.

        Returns the exit points (N, 3) and the name of the surface crossed (N,): a face name,
        ``"exit"`` (the open top) or ``"screen"`` (the base).
        """
        p = np.atleast_2d(points).astype(float)
        d = np.asarray(towards, float)[None, :] - p
        t_best = np.full(len(p), np.inf)
        where = np.full(len(p), "none", dtype=object)
        for face in FACES:
            n, off = self.face_plane(face)
            rate = d @ n
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (off - p @ n) / rate
            better = (rate > 0) & (t >= 0) & (t < t_best)
            t_best = np.where(better, t, t_best)
            where[better] = face
        for name, z_plane in (("exit", self.length), ("screen", 0.0)):
            rate = d[:, 2] if name == "exit" else -d[:, 2]
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (z_plane - p[:, 2]) / d[:, 2]
            better = (rate > 0) & (t >= 0) & (t < t_best)
            t_best = np.where(better, t, t_best)
            where[better] = name
        return p + t_best[:, None] * d, where

    def visible_from(self, points: np.ndarray, camera_centre: np.ndarray) -> np.ndarray:
        """Whether a camera at ``camera_centre`` (3,) outside the section sees points (N, 3) inside.

        A point is seen when the line of sight leaves the section through a window or the open top,
        and no occluder (beam, ...) lies between the section and the camera. Image bounds are not
        checked here (see :meth:`fbtrack.geometry.Camera.in_image`).
        """
        p = np.atleast_2d(points).astype(float)
        exit_pts, where = self.exit_point(p, camera_centre)
        ok = where == "exit"
        for face in self.window_faces:
            on_face = where == face
            if on_face.any():
                ok[on_face] = self.in_window(exit_pts[on_face], face)
        d = np.asarray(camera_centre, float)[None, :] - p
        for box in self.occluders:
            ok &= ~box.hit(p, d, np.ones(len(p)))
        return ok

    # -- air ----------------------------------------------------------------------------------
    def air_speed(self, z: np.ndarray | float, fan: np.ndarray | float,
                  air: AirMapping | None = None) -> np.ndarray:
        """Steady air speed on the axis u(z, f) (m/s) at height z (m) for fan setting f (%)."""
        air = air or self.air
        z = np.asarray(z, float)
        ratio = (self.side(air.z_ref) / self.side(z)) ** 2
        return air.core_factor_at(z) * air.reference_speed(fan) * ratio

    def fan_for_hover(self, v_T: float, z: float, air: AirMapping | None = None) -> float:
        """Fan setting (%) that holds a brand of terminal velocity ``v_T`` (m/s) at height z (m)."""
        air = air or self.air
        ratio = (self.side(air.z_ref) / self.side(z)) ** 2
        return float(air.fan_for_reference_speed(v_T / (air.core_factor_at(z) * ratio)))

    def hover_height(self, v_T: float, fan: float, air: AirMapping | None = None) -> float:
        """Height (m) where u(z, fan) = v_T (for k(z) constant; solved by Newton otherwise)."""
        air = air or self.air
        z = 1.0
        for _ in range(50):
            f = float(self.air_speed(z, fan, air)) - v_T
            h = 1e-6
            df = (float(self.air_speed(z + h, fan, air)) - float(self.air_speed(z - h, fan, air)))
            z -= f / (df / (2 * h))
        return z
