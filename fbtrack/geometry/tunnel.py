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


def ray_box_entry(origin: np.ndarray, d: np.ndarray, lo: np.ndarray,
                  hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Entry distance (N,) of rays ``origin + t d`` (origin (3,) or (N, 3), d (N, 3)) from
    outside into the axis-aligned box [lo, hi] (3,) (inf where missed) and the axis (N,) of the
    entered side."""
    o = np.broadcast_to(origin, d.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo[None, :] - o) / d
        t2 = (hi[None, :] - o) / d
    tmin = np.where(np.isnan(t1), -np.inf, np.minimum(t1, t2))
    tmax = np.where(np.isnan(t1), np.inf, np.maximum(t1, t2))
    axis = np.argmax(tmin, axis=1)
    t_near = tmin[np.arange(len(d)), axis]
    t_far = tmax.min(axis=1)
    hit = (t_near <= t_far) & (t_near > 1e-9)
    return np.where(hit, t_near, np.inf), axis


def _slab_hit(origin: np.ndarray, direction: np.ndarray, t_max: np.ndarray, lo: np.ndarray,
              hi: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / direction
        t1 = (lo - origin) * inv
        t2 = (hi - origin) * inv
    t_near = np.nanmax(np.minimum(t1, t2), axis=1)
    t_far = np.nanmin(np.maximum(t1, t2), axis=1)
    return (t_near <= t_far) & (t_far > 0.0) & (t_near < t_max)


@dataclass(frozen=True)
class Box:
    """An opaque axis-aligned box (tunnel frame, m) that hides what is behind it.

    ``min``, ``max`` (3,): opposite corners, m. ``albedo`` (3,) RGB reflectance 0..1 as the twin
    paints it (None: painted steel).
    """

    name: str
    min: np.ndarray
    max: np.ndarray
    albedo: tuple[float, float, float] | None = None

    def hit(self, origin: np.ndarray, direction: np.ndarray, t_max: np.ndarray) -> np.ndarray:
        """Whether rays ``origin + t * direction`` (N, 3), 0 < t < t_max (N,), cross the box."""
        return _slab_hit(origin, direction, t_max, self.min, self.max)

    def entry(self, origin: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Entry distance (N,) of rays ``origin + t d`` (origin (3,), d (N, 3)) from outside
        (inf where missed), in units of ``|d|``."""
        return ray_box_entry(origin, d, np.asarray(self.min, float),
                             np.asarray(self.max, float))[0]

    def corners(self) -> np.ndarray:
        """The eight corners (8, 3), m."""
        lo, hi = np.asarray(self.min, float), np.asarray(self.max, float)
        return np.array([[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]]
                         for i in (0, 1) for j in (0, 1) for k in (0, 1)])


def rotation_from_degrees(angles_deg: np.ndarray) -> np.ndarray:
    """``R`` (3, 3) of a rotation by ``angles_deg`` = (a, b, c) deg about the tunnel's fixed x,
    then y, then z axes: ``R = Rz(c) @ Ry(b) @ Rx(a)`` (a box's axes in the tunnel frame are
    its columns)."""
    a, b, c = np.deg2rad(np.asarray(angles_deg, float).reshape(3))
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    return rz @ ry @ rx


@dataclass(frozen=True)
class OrientedBox:
    """An opaque box of any orientation (tunnel frame, m): a beam, a window mount that follows
    a diverging wall, a camera stand.

    ``centre`` (3,) m; ``half_size`` (3,) m, half its edge lengths along its own axes;
    ``R`` (3, 3) ``R_tunnel_box``, whose columns are the box's axes in the tunnel frame (a point
    ``p_box`` of the box frame is at ``centre + R @ p_box``); ``albedo`` as :class:`Box`.
    """

    name: str
    centre: np.ndarray
    half_size: np.ndarray
    R: np.ndarray
    albedo: tuple[float, float, float] | None = None

    def _local(self, origin: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        R = np.asarray(self.R, float)
        return (np.asarray(origin, float) - self.centre) @ R, np.asarray(d, float) @ R

    def hit(self, origin: np.ndarray, direction: np.ndarray, t_max: np.ndarray) -> np.ndarray:
        """Whether rays ``origin + t * direction`` (N, 3), 0 < t < t_max (N,), cross the box."""
        o, d = self._local(origin, direction)
        h = np.asarray(self.half_size, float)
        return _slab_hit(o, d, t_max, -h, h)

    def entry(self, origin: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Entry distance (N,) of rays ``origin + t d`` (origin (3,), d (N, 3)) from outside
        (inf where missed), in units of ``|d|`` (the rotation keeps lengths)."""
        o, dl = self._local(origin, d)
        h = np.asarray(self.half_size, float)
        return ray_box_entry(o, dl, -h, h)[0]

    def corners(self) -> np.ndarray:
        """The eight corners (8, 3), m."""
        s = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
        return self.centre + (s * self.half_size) @ np.asarray(self.R, float).T


@dataclass(frozen=True)
class Window:
    """A window in one face: a convex polygon in the face's coordinates ``(across, z)``.

    ``across`` is x on the ``front``/``back`` faces and y on ``left``/``right``, z the height
    (m); the face being tilted by the divergence, ``(across, z)`` names one point of it.
    ``polygon`` (K, 2): vertices, counter-clockwise in (across, z), m. ``mount``:
    width (m) of the dark frame the twin draws around it (None: the twin's default).
    Build one with :meth:`rectangle`, :meth:`following_walls` or from vertices.
    """

    name: str
    face: str
    polygon: np.ndarray
    mount: float | None = None

    def __post_init__(self) -> None:
        poly = np.asarray(self.polygon, float)
        if poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 3:
            raise ValueError("a window polygon needs at least 3 (across, z) vertices")
        if self.face not in FACES:
            raise ValueError(f"unknown face {self.face!r} (one of {FACES})")
        cross = _edge_cross(poly)
        if np.all(cross <= 0):
            poly = poly[::-1].copy()
            cross = _edge_cross(poly)
        if not np.all(cross > 0):
            raise ValueError("a window polygon must be convex with distinct vertices")
        object.__setattr__(self, "polygon", poly)

    @classmethod
    def rectangle(cls, name: str, face: str, across: tuple[float, float],
                  z: tuple[float, float], mount: float | None = None) -> Window:
        """A window of constant width: ``across`` = (min, max), ``z`` = (min, max), m."""
        a0, a1 = across
        z0, z1 = z
        return cls(name, face, np.array([[a0, z0], [a1, z0], [a1, z1], [a0, z1]], float), mount)

    @classmethod
    def following_walls(cls, name: str, face: str, tunnel: Tunnel, z: tuple[float, float],
                        margin: float, mount: float | None = None) -> Window:
        """A window from ``z`` = (min, max) m whose edges stay ``margin`` m in from both edges of
        its face at every height: its width ``s(z) - 2 margin`` grows with the walls."""
        z0, z1 = z
        h0, h1 = float(tunnel.half_width(z0)) - margin, float(tunnel.half_width(z1)) - margin
        if h0 <= 0 or h1 <= 0:
            raise ValueError(f"margin {margin} m leaves no window")
        return cls(name, face, np.array([[-h0, z0], [h0, z0], [h1, z1], [-h1, z1]], float), mount)

    @property
    def z_range(self) -> tuple[float, float]:
        """(z_min, z_max) of the window, m."""
        return float(self.polygon[:, 1].min()), float(self.polygon[:, 1].max())

    def _half_planes(self) -> tuple[np.ndarray, np.ndarray]:
        """Outward unit normals (K, 2) and offsets (K,) of the edges: inside is ``n . q <= c``."""
        p = self.polygon
        e = np.roll(p, -1, axis=0) - p
        n = np.c_[e[:, 1], -e[:, 0]] / np.hypot(e[:, 0], e[:, 1])[:, None]
        return n, n[:, 0] * p[:, 0] + n[:, 1] * p[:, 1]

    def contains(self, across: np.ndarray, z: np.ndarray, grow: float = 0.0) -> np.ndarray:
        """Whether face points (N,), (N,) lie inside the polygon grown by ``grow`` m (each edge
        moved out by ``grow``: a rectangle grows into a rectangle)."""
        n, c = self._half_planes()
        a, zz = np.asarray(across, float), np.asarray(z, float)
        ok = np.ones(np.broadcast(a, zz).shape, bool)
        for k in range(len(c)):
            ok &= n[k, 0] * a + n[k, 1] * zz <= c[k] + grow
        return ok


def _edge_cross(poly: np.ndarray) -> np.ndarray:
    e = np.roll(poly, -1, axis=0) - poly
    f = np.roll(e, -1, axis=0)
    return e[:, 0] * f[:, 1] - e[:, 1] * f[:, 0]


@dataclass(frozen=True)
class LedStrip:
    """A strip of LEDs: a straight segment of light with a width.

    Either in a corner of the section (``corner`` = signs (sx, sy) of its x and y, ``z_range`` =
    (z0, z1) m; its ends follow the diverging walls, set in from them by what the caller asks),
    or anywhere: ends ``a``, ``b`` (3,) m in the tunnel frame. ``width`` (m): the strip's width,
    drawn by the twin as a line of radius ``width / 2`` (None: the twin's default).
    """

    name: str
    corner: tuple[float, float] | None = None
    z_range: tuple[float, float] | None = None
    a: np.ndarray | None = None
    b: np.ndarray | None = None
    width: float | None = None

    @classmethod
    def from_table(cls, table: dict) -> LedStrip:
        """A strip from a tunnel-file ``[[leds]]`` table (corner form, or ``a``, ``b``)."""
        if "a" in table or "b" in table:
            return cls(str(table.get("name", "LED strip")), a=np.asarray(table["a"], float),
                       b=np.asarray(table["b"], float), width=table.get("width"))
        sx, sy = (float(c) for c in table.get("corner", (1, 1)))
        z0, z1 = (float(z) for z in table.get("z_range", (0.0, 2.125)))
        return cls(str(table.get("name", "LED strip")), corner=(sx, sy), z_range=(z0, z1),
                   width=table.get("width"))

    def ends(self, tunnel: Tunnel, inset: float) -> tuple[np.ndarray, np.ndarray]:
        """End points (3,), (3,) m; a corner strip is set ``inset`` m in from both walls."""
        if self.corner is None:
            return np.asarray(self.a, float), np.asarray(self.b, float)
        sx, sy = self.corner
        out = []
        for z in self.z_range:
            h = float(tunnel.half_width(z)) - inset
            out.append(np.array([sx * h, sy * h, z]))
        return out[0], out[1]


@dataclass(frozen=True)
class Tunnel:
    """Geometry of the working section and its air-velocity mapping.

    Attributes (SI): ``length``, ``module_length``, ``side_base`` s0 and ``side_exit``
    (square sides at z = 0 and z = length), the windows, opaque ``occluders`` (:class:`Box`,
    :class:`OrientedBox`), the LED strips, the ``air`` mapping and the twin's ``scene`` settings.

    Windows: ``windows`` (a tuple of :class:`Window`, any shape on any face), or, where it is
    None, the module-repeated form: a ``window_width`` x ``window_height`` rectangle centred on
    each module of each face in ``window_faces``, ``window_z_offset`` above the module's base
    (:meth:`panes` gives the windows either way). ``window_faces`` always names the faces that
    have windows.

    LEDs: ``led_strips`` (:class:`LedStrip`, anywhere); ``leds`` keeps the corner-form tables
    as read (``corner``, ``z_range``) for code that reads those; :meth:`strips` gives every strip.

    ``joints``: heights (m) of the flanges between modules (None: every ``module_length``).
    ``scene``: overrides of :class:`fbtrack.synth.scene.SceneSettings` (the lab around the
    tunnel, the hatch, mount and flange widths ...) from the tunnel file's ``[twin]`` table.
    ``fan_log``: what the fan controller logs, ``{"unit": "Hz", "clock": "lights_off"}`` from
    ``[fan] log_unit`` / ``log_clock`` (empty: % of full speed on the insertion clock).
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
    occluders: tuple[Box | OrientedBox, ...] = ()
    leds: tuple[dict, ...] = ()
    air: AirMapping = field(default_factory=AirMapping)
    source: str | None = None  # the file it was loaded from, if any
    windows: tuple[Window, ...] | None = None
    led_strips: tuple[LedStrip, ...] | None = None
    joints: tuple[float, ...] | None = None
    scene: dict = field(default_factory=dict)
    fan_log: dict = field(default_factory=dict)

    # -- parts ---------------------------------------------------------------------------------
    def panes(self, face: str | None = None) -> tuple[Window, ...]:
        """The windows (of one face, or all), each a :class:`Window`."""
        if self.windows is not None:
            wins = self.windows
        else:
            half = 0.5 * self.window_width
            wins = tuple(Window.rectangle(f"{f} window {k + 1}", f, (-half, half), (z0, z1))
                         for f in self.window_faces
                         for k, (z0, z1) in enumerate(self._module_window_ranges()))
        return wins if face is None else tuple(w for w in wins if w.face == face)

    def strips(self) -> tuple[LedStrip, ...]:
        """Every LED strip (:class:`LedStrip`)."""
        if self.led_strips is not None:
            return self.led_strips
        return tuple(LedStrip.from_table(t) for t in self.leds)

    def joint_heights(self) -> tuple[float, ...]:
        """Heights (m) of the flanges between modules, inside (0, length)."""
        if self.joints is not None:
            return tuple(self.joints)
        n = int(round(self.length / self.module_length))
        return tuple(k * self.module_length for k in range(1, n))

    def nearest_led_points(self, p: np.ndarray) -> np.ndarray:
        """Nearest point (K, 3) of each of the K LED strips to a point p (3,), m (the strips'
        own lines, on the walls for corner strips)."""
        p = np.asarray(p, float)
        out = []
        for strip in self.strips():
            a, b = strip.ends(self, 0.0)
            e = b - a
            s = float(np.clip((p - a) @ e / max(float(e @ e), 1e-18), 0.0, 1.0))
            out.append(a + s * e)
        return np.array(out) if out else np.zeros((0, 3))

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

    def _module_window_ranges(self) -> list[tuple[float, float]]:
        n_modules = int(round(self.length / self.module_length))
        return [
            (
                k * self.module_length + self.window_z_offset,
                k * self.module_length + self.window_z_offset + self.window_height,
            )
            for k in range(n_modules)
        ]

    def window_ranges(self, face: str | None = None) -> list[tuple[float, float]]:
        """(z_min, z_max) of the windows (of one face, or all), m, lowest first, each once."""
        if self.windows is None and face is None:
            return self._module_window_ranges()
        return sorted({w.z_range for w in self.panes(face)})

    def across(self, points: np.ndarray, face: str) -> np.ndarray:
        """The across-face coordinate (N,) of points (N, 3): x on front/back, y on left/right."""
        p = np.atleast_2d(points)
        return p[:, 0] if face in ("front", "back") else p[:, 1]

    def in_window(self, points: np.ndarray, face: str, grow: float = 0.0) -> np.ndarray:
        """Whether points (N, 3) on a face lie inside one of its windows (grown by ``grow`` m:
        the window and its mount)."""
        p = np.atleast_2d(points)
        ok = np.zeros(len(p), bool)
        if face not in self.window_faces:
            return ok
        across = self.across(p, face)
        for win in self.panes(face):
            ok |= win.contains(across, p[:, 2], grow)
        return ok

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
