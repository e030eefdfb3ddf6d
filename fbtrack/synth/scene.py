"""The static part of each synthetic camera view: what every pixel sees when no firebrand is there.

One ray per pixel (distorted pixel -> :meth:`Camera.ray`, so lens distortion is exactly the
camera's) is traced through a simple model of the laboratory:

- the lab: a lower room (floor, walls, the underside of the floor above) and an upper room seen by
  the top camera, with procedural panels, cabinets and doors;
- the tunnel: the working section's outer faces (painted metal), the acrylic windows and their
  dark mounts, the flange between the modules, the housing below the screen, the rim of the exit;
- the opaque occluders of the tunnel model (the steel beam of the floor above);
- through a window or the open exit, the interior: inner walls (with the hatch), the perforated
  screen, the LED strips in two corners (a bright line plus glare), and the side windows seen
  from inside (the lab behind them plus the Fresnel reflection of the interior).

Light is split in two components so that the render can switch and modulate the LEDs per frame:
``ambient`` (dim lab lighting, what remains with the LEDs off) and ``led`` (what the working-section
LEDs add at gain 1). Both are 8-bit BGR images of the camera's size.

The **aperture mask** marks the pixels whose line of sight enters the working section through a
window or the open exit without meeting an occluder first. Because the section is convex, every
point inside it on such a ray is seen at that pixel, and no point inside is seen anywhere else:
the mask is the exact per-pixel form of :meth:`Tunnel.visible_from`.

``window_face`` marks the pixels whose in-section ray ends on a side window (from inside): this is
where reflections of the firebrand (ghosts) appear, with the per-pixel Fresnel ``reflectance``.

Units: m, tunnel frame (see ``docs/conventions.md``); images (H, W[, 3]), pixel (u, v) = (col, row).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fbtrack.geometry.camera import Camera
from fbtrack.geometry.tunnel import FACES, Tunnel, ray_box_entry

__all__ = [
    "SURFACES",
    "CameraScene",
    "SceneSettings",
    "aperture_mask",
    "build_scene",
    "led_irradiance",
    "scene_settings",
]

#: Labels of what a pixel sees (``CameraScene.surface``).
SURFACES = {
    "lab": 0, "tunnel": 1, "mount": 2, "beam": 3, "wall": 4, "screen": 5, "led": 6,
    "window": 7, "hatch": 8, "exit": 9, "housing": 10, "rim": 11,
}
_PLANES = (*FACES, "screen", "exit")
_ACRYLIC_INDEX = 1.49


@dataclass(frozen=True)
class SceneSettings:
    """Geometry and brightness of the laboratory model (SI; brightness as a fraction of 255).

    The hatch (insertion door) is a modelling choice of the twin: a square door in the ``back``
    face of the lower module, seen by the front camera through its window.
    """

    room_min: tuple[float, float, float] = (-4.0, -3.5, -1.8)   # lower room, m
    room_max: tuple[float, float, float] = (4.5, 4.5, 2.4)      # z max = underside of the slab
    upper_floor: float = 2.6            # m, floor of the room above (seen by the top camera)
    upper_ceiling: float = 7.5          # m
    housing_depth: float = 1.8          # m, the tunnel below the screen reaches z = -depth
    housing_margin: float = 0.06        # m, the housing is wider than the section base
    mount_width: float = 0.045          # m, dark band around each window
    flange_width: float = 0.05          # m, half width of the joint band between the modules
    rim_width: float = 0.08             # m, flange around the exit
    led_radius: float = 0.008           # m, LED strip half thickness
    hatch_face: str = "back"
    hatch_centre: tuple[float, float] = (0.0, 0.95)    # (across, z), m
    hatch_size: tuple[float, float] = (0.30, 0.30)     # (across, z), m
    lab_ambient: float = 0.10           # lab lighting (dim: the cameras expose for the LEDs)
    interior_ambient: float = 0.02      # lab light reaching the inside of the section
    led_spill: float = 0.35             # LED light leaking out of the windows onto the lab
    window_transmission: float = 0.85
    screen_pitch: float = 0.012         # m, hole pitch of the perforated screen
    screen_hole: float = 0.0045         # m, hole radius
    psf_sigma: float = 0.6              # px, optical blur of the background
    chunk: int = 1 << 17                # rays traced per batch (bounds memory at full res)


@dataclass(frozen=True)
class CameraScene:
    """The static view of one camera.

    Attributes
    ----------
    camera: the camera (at render scale).
    ambient: (H, W, 3) uint8 BGR, the view with the LEDs off (lab lighting only).
    led: (H, W, 3) uint8 BGR, light the LEDs add at gain 1 (the lit view is ambient + gain * led).
    aperture: (H, W) bool, pixels that see into the working section (window or exit, unoccluded).
    surface: (H, W) uint8, what each pixel sees (values of :data:`SURFACES`).
    window_face: (H, W) int8, index into ``FACES`` of the side window a pixel's in-section ray
        meets from inside (where reflections appear), -1 elsewhere.
    reflectance: (H, W) float32, Fresnel reflectance of that window for the pixel's ray (0
        elsewhere).
    hatch_box: (row0, row1, col0, col1) of the pixels that see the hatch (empty if none).
    hatch_mask: (row1-row0, col1-col0) bool, hatch pixels within the box.
    hatch_ambient, hatch_led: (row1-row0, col1-col0, 3) uint8, those pixels with the hatch open.
    """

    camera: Camera
    ambient: np.ndarray
    led: np.ndarray
    aperture: np.ndarray
    surface: np.ndarray
    window_face: np.ndarray
    reflectance: np.ndarray
    hatch_box: tuple[int, int, int, int]
    hatch_mask: np.ndarray
    hatch_ambient: np.ndarray
    hatch_led: np.ndarray
    settings: SceneSettings = field(default_factory=SceneSettings)

    def background(self, led_gain: float, hatch_open: bool = False,
                   out: np.ndarray | None = None) -> np.ndarray:
        """The noise-free view (H, W, 3) uint8 for an LED gain (0 = off) and hatch state."""
        import cv2

        if out is None:
            out = np.empty_like(self.ambient)
        if led_gain <= 0.0:
            np.copyto(out, self.ambient)
        else:
            cv2.addWeighted(self.ambient, 1.0, self.led, float(led_gain), 0.0, dst=out)
        r0, r1, c0, c1 = self.hatch_box
        if hatch_open and r1 > r0 and c1 > c0:
            roi = out[r0:r1, c0:c1]
            if led_gain <= 0.0:
                lit = self.hatch_ambient
            else:
                lit = cv2.addWeighted(self.hatch_ambient, 1.0, self.hatch_led, float(led_gain), 0.0)
            np.copyto(roi, lit, where=self.hatch_mask[:, :, None])
        return out


# ---------------------------------------------------------------------------------------------
# Procedural textures
# ---------------------------------------------------------------------------------------------
def _hash01(ix: np.ndarray, iy: np.ndarray, salt: int) -> np.ndarray:
    """Deterministic pseudo-random numbers in [0, 1) of integer lattice points."""
    h = (ix.astype(np.int64) * 374761393 + iy.astype(np.int64) * 668265263
         + np.int64(salt) * 1013904223) & 0xFFFFFFFF
    h = ((h ^ (h >> 13)) * 1274126177) & 0xFFFFFFFF
    h = h ^ (h >> 16)
    return h.astype(np.float64) / 4294967296.0


def _value_noise(a: np.ndarray, b: np.ndarray, cell: float, salt: int) -> np.ndarray:
    """Smooth noise in [0, 1) of surface coordinates (a, b) (m) with feature size ``cell`` m."""
    x, y = a / cell, b / cell
    ix, iy = np.floor(x), np.floor(y)
    fx, fy = x - ix, y - iy
    fx, fy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
    v00, v10 = _hash01(ix, iy, salt), _hash01(ix + 1, iy, salt)
    v01, v11 = _hash01(ix, iy + 1, salt), _hash01(ix + 1, iy + 1, salt)
    return (v00 * (1 - fx) + v10 * fx) * (1 - fy) + (v01 * (1 - fx) + v11 * fx) * fy


def _band(x: np.ndarray, centre: float, half: float, footprint: np.ndarray) -> np.ndarray:
    """Anti-aliased indicator (0..1) of |x - centre| < half for pixels of footprint m."""
    return np.clip((half - np.abs(x - centre)) / np.maximum(footprint, 1e-6) + 0.5, 0.0, 1.0)


# ---------------------------------------------------------------------------------------------
# Geometry helpers (vectorised over rays)
# ---------------------------------------------------------------------------------------------
def _section_planes(tunnel: Tunnel) -> tuple[np.ndarray, np.ndarray]:
    """Inside half-spaces ``n . p <= d`` of the working section: normals (6, 3), offsets (6,)."""
    normals, offsets = [], []
    for face in FACES:
        n, d = tunnel.face_plane(face)
        normals.append(n)
        offsets.append(d)
    normals += [np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, 1.0])]
    offsets += [0.0, tunnel.length]
    return np.array(normals), np.array(offsets)


def _convex_interval(origin: np.ndarray, d: np.ndarray, normals: np.ndarray,
                     offsets: np.ndarray) -> tuple[np.ndarray, ...]:
    """Parameter interval [t_in, t_out] of rays ``origin + t d`` inside a convex polytope.

    ``origin`` (3,) or (N, 3), ``d`` (N, 3). Returns t_in, t_out (N,) and the indices of the
    entering and leaving planes (N,) (-1 if none). The ray misses when ``t_in >= t_out``.
    """
    o = np.broadcast_to(origin, d.shape)
    den = d @ normals.T                              # (N, P)
    num = offsets[None, :] - o @ normals.T           # (N, P): >= 0 where origin is inside
    with np.errstate(divide="ignore", invalid="ignore"):
        t = num / den
    entering = den < 0
    leaving = den > 0
    t_enter = np.where(entering, t, -np.inf)
    t_leave = np.where(leaving, t, np.inf)
    # Parallel to a plane and outside it: never inside.
    never = (~entering & ~leaving & (num < 0)).any(axis=1)
    i_in = np.argmax(t_enter, axis=1)
    i_out = np.argmin(t_leave, axis=1)
    rows = np.arange(len(d))
    t_in = t_enter[rows, i_in]
    t_out = t_leave[rows, i_out]
    t_in = np.where(never, np.inf, t_in)
    i_in = np.where(np.isfinite(t_in), i_in, -1)
    return t_in, t_out, i_in, i_out


def _box_entry(origin: np.ndarray, d: np.ndarray, lo: np.ndarray,
               hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Entry distance (N,) of rays from outside into an axis-aligned box (inf if missed) and
    the axis (N,) of the entered side (:func:`fbtrack.geometry.tunnel.ray_box_entry`)."""
    return ray_box_entry(origin, d, lo, hi)


def _box_exit(origin: np.ndarray, d: np.ndarray, lo: np.ndarray,
              hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exit distance (N,) of rays from inside an axis-aligned box and the wall index (N,):
    ``2 * axis + (1 if the max side else 0)``."""
    o = np.broadcast_to(origin, d.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(d > 0, (hi[None, :] - o) / d, (lo[None, :] - o) / d)
    t = np.where(np.isfinite(t) & (t > 0), t, np.inf)
    axis = np.argmin(t, axis=1)
    rows = np.arange(len(d))
    side = (d[rows, axis] > 0).astype(int)
    return t[rows, axis], 2 * axis + side


def _segment_ray_distance(o: np.ndarray, d: np.ndarray, t0: np.ndarray, t1: np.ndarray,
                          a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Closest distance (N,) between ray pieces ``o + t d``, t in [t0, t1] (N,), and segment a-b."""
    o = np.broadcast_to(o, d.shape)
    e = b - a
    ee = float(e @ e)
    w = o - a[None, :]
    dd = np.einsum("ij,ij->i", d, d)
    de = d @ e
    dw = np.einsum("ij,ij->i", d, w)
    ew = w @ e
    den = dd * ee - de * de
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(den > 1e-12, (de * ew - ee * dw) / den, t0)
    t = np.clip(t, t0, t1)
    s = np.clip((ew + t * de) / ee, 0.0, 1.0)
    # Re-project once so that the clipped pair is the closest one.
    t = np.clip((s * de - dw) / dd, t0, t1)
    diff = o + t[:, None] * d - (a[None, :] + s[:, None] * e[None, :])
    return np.linalg.norm(diff, axis=1)


def _led_segments(tunnel: Tunnel, inset: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """End points of the LED strips (tunnel frame, m), corner strips ``inset`` m in from both
    walls."""
    return [strip.ends(tunnel, inset) for strip in tunnel.strips()]


def _led_strips_drawn(tunnel: Tunnel, default_radius: float
                      ) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """(a, b, radius) of each LED strip as the twin draws it: radius ``width / 2`` where the
    tunnel file gives a width, else ``default_radius`` m; corner strips 1.2 radii in from the
    walls."""
    out = []
    for strip in tunnel.strips():
        r = default_radius if strip.width is None else 0.5 * float(strip.width)
        a, b = strip.ends(tunnel, r * 1.2)
        out.append((a, b, r))
    return out


def scene_settings(tunnel: Tunnel) -> SceneSettings:
    """The twin's scene settings for a tunnel: the defaults with the tunnel file's ``[twin]``
    overrides (``Tunnel.scene``)."""
    if not tunnel.scene:
        return SceneSettings()
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in tunnel.scene.items()}
    return SceneSettings(**values)


def led_irradiance(tunnel: Tunnel, points: np.ndarray) -> np.ndarray:
    """Relative irradiance (N,) from the LED strips at points (N, 3), 1 on the axis at mid-strip.

    Each strip is a uniform line source; a point at distance rho from its line, with the strip
    spanning [a, b] along it, receives ``(atan(b / rho) - atan(a / rho)) / rho``. Capped at 3.
    """
    p = np.atleast_2d(np.asarray(points, float))
    segments = _led_segments(tunnel, 0.01)
    if not segments:
        return np.zeros(len(p))

    def raw(q: np.ndarray) -> np.ndarray:
        total = np.zeros(len(q))
        for a, b in segments:
            e = b - a
            length = float(np.linalg.norm(e))
            e = e / length
            along = (q - a) @ e
            rho = np.linalg.norm(q - a - along[:, None] * e, axis=1)
            rho = np.maximum(rho, 0.02)
            total += (np.arctan((length - along) / rho) + np.arctan(along / rho)) / rho
        return total

    z_mid = np.mean([0.5 * (a[2] + b[2]) for a, b in segments])
    ref = raw(np.array([[0.0, 0.0, z_mid]]))[0]
    return np.minimum(raw(p) / ref, 3.0)


# ---------------------------------------------------------------------------------------------
# The tracer
# ---------------------------------------------------------------------------------------------
class _Tracer:
    """Traces rays of one camera through the lab model and shades them (albedo x light)."""

    def __init__(self, tunnel: Tunnel, camera: Camera, settings: SceneSettings, seed: int) -> None:
        self.tunnel, self.camera, self.s, self.seed = tunnel, camera, settings, seed
        self.normals, self.offsets = _section_planes(tunnel)
        self.origin = camera.centre
        self.f_px = float(np.sqrt(camera.K[0, 0] * camera.K[1, 1]))
        self.leds = _led_strips_drawn(tunnel, settings.led_radius)
        rng = np.random.default_rng(seed + 7919)
        # Cabinets, doors and posters on the six walls of each room: (wall, a0, a1, b0, b1, rgb).
        self.objects = []
        for wall in range(6):
            for _ in range(rng.integers(3, 8)):
                a0, b0 = rng.uniform(-4, 4), rng.uniform(-1.8, 2.0)
                self.objects.append((wall, a0, a0 + rng.uniform(0.3, 1.6), b0,
                                     b0 + rng.uniform(0.3, 1.8), rng.uniform(0.1, 0.8, 3)))
        self.wall_colour = rng.uniform(0.45, 0.7, (6, 3)) * np.array([1.0, 0.97, 0.9])

    # -- geometry only -------------------------------------------------------------------------
    def section(self, d: np.ndarray) -> dict[str, np.ndarray]:
        """Nearest hits of camera rays d (N, 3): which surface, where, and the section interval."""
        o = self.origin
        t_in, t_out, i_in, i_out = _convex_interval(o, d, self.normals, self.offsets)
        enters = (t_in < t_out) & (t_in > 0)
        t_sec = np.where(enters, t_in, np.inf)
        # Occluders (beam ...) and the housing below the screen hide what lies behind them.
        t_occ = np.full(len(d), np.inf)
        occ_id = np.full(len(d), -1, np.int16)
        for j, box in enumerate(self.tunnel.occluders):
            t_b = box.entry(o, d)
            occ_id = np.where(t_b < t_occ, j, occ_id)
            t_occ = np.minimum(t_occ, t_b)
        h0 = 0.5 * self.tunnel.side_base + self.s.housing_margin
        t_house, house_axis = _box_entry(o, d, np.array([-h0, -h0, -self.s.housing_depth]),
                                         np.array([h0, h0, 0.0]))
        # The exit rim: a ring in the plane z = length around the opening.
        with np.errstate(divide="ignore", invalid="ignore"):
            t_rim = (self.tunnel.length - o[2]) / d[:, 2]
        q = o + t_rim[:, None] * d
        half_exit = 0.5 * self.tunnel.side_exit
        cheb = np.maximum(np.abs(q[:, 0]), np.abs(q[:, 1]))
        on_rim = (t_rim > 0) & (cheb > half_exit) & (cheb <= half_exit + self.s.rim_width)
        t_rim = np.where(on_rim, t_rim, np.inf)
        # Nothing beyond the room's walls, floor or the slab between the floors is seen.
        t_lab = self.room_exit(np.broadcast_to(o, d.shape), d)[0]
        t_occ = np.where(t_occ < t_lab, t_occ, np.inf)
        t_house = np.where(t_house < t_lab, t_house, np.inf)
        t_min = np.minimum.reduce([t_sec, t_occ, t_house, t_rim])
        kind = np.full(len(d), -1, np.int8)          # -1: the lab
        kind[np.isfinite(t_min) & (t_min == t_sec)] = 0   # enters the section (face or exit)
        kind[np.isfinite(t_min) & (t_min == t_occ)] = 1   # occluder
        kind[np.isfinite(t_min) & (t_min == t_house)] = 2
        kind[np.isfinite(t_min) & (t_min == t_rim)] = 3
        entry = o + np.where(np.isfinite(t_min), t_min, 0.0)[:, None] * d
        aperture = np.zeros(len(d), bool)
        face_entry = np.zeros(len(d), bool)
        sec = kind == 0
        exit_plane = _PLANES.index("exit")
        aperture[sec & (i_in == exit_plane)] = True
        for k, face in enumerate(FACES):
            m = sec & (i_in == k)
            if m.any():
                face_entry[m] = True
                aperture[m] = self.tunnel.in_window(entry[m], face)
        return {"t_in": t_in, "t_out": t_out, "i_in": i_in, "i_out": i_out, "kind": kind,
                "entry": entry, "aperture": aperture, "face_entry": face_entry,
                "t_min": t_min, "house_axis": house_axis, "occluder": occ_id}

    def mounts(self, across: np.ndarray, z: np.ndarray, face: str) -> np.ndarray:
        """Whether face points (N,), (N,) (m) lie within a window's mount: the window grown by
        its ``mount`` width (the tunnel file's, else ``SceneSettings.mount_width``)."""
        near = np.zeros(np.shape(across), bool)
        for win in self.tunnel.panes(face):
            grow = self.s.mount_width if win.mount is None else float(win.mount)
            near |= win.contains(across, z, grow)
        return near

    # -- shading -------------------------------------------------------------------------------
    def footprint(self, distance: np.ndarray) -> np.ndarray:
        """Size of one pixel (m) at a distance along the ray."""
        return distance / self.f_px

    def room_exit(self, p: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance (N,) from points p (N, 3) along d (N, 3) to the walls of the room they are
        in (the lower room, or the one above the slab), and the wall index (N,)."""
        lo, hi = np.array(self.s.room_min), np.array(self.s.room_max)
        upper = p[:, 2] > 0.5 * (self.s.room_max[2] + self.s.upper_floor)
        lo_u = np.array([lo[0], lo[1], self.s.upper_floor])
        hi_u = np.array([hi[0], hi[1], self.s.upper_ceiling])
        t = np.empty(len(p))
        wall = np.empty(len(p), int)
        for sel, (a, b) in ((~upper, (lo, hi)), (upper, (lo_u, hi_u))):
            if sel.any():
                t[sel], wall[sel] = _box_exit(p[sel], d[sel], a, b)
        return t, wall

    def lab(self, p: np.ndarray, d: np.ndarray, dist: np.ndarray) -> tuple[np.ndarray, ...]:
        """Shade rays leaving from points p (N, 3) along d into the lab: (ambient, led) RGB."""
        t, wall = self.room_exit(p, d)
        q = p + t[:, None] * d
        fp = self.footprint(dist + t)
        axis = wall // 2
        # 2-D coordinates on each wall: the two axes other than its normal.
        a = np.where(axis == 0, q[:, 1], q[:, 0])
        b = np.where(axis == 2, q[:, 1], q[:, 2])
        rgb = self.wall_colour[wall].copy()
        noise = _value_noise(a, b, 0.35, self.seed + 11)
        rgb *= (0.8 + 0.35 * noise)[:, None]
        for w, a0, a1, b0, b1, col in self.objects:
            m = (wall == w) & (a >= a0) & (a <= a1) & (b >= b0) & (b <= b1)
            rgb[m] = col * (0.85 + 0.3 * noise[m, None])
        # Panel seams every 1.2 m and a skirting board along the floors.
        seam = _band(np.mod(a, 1.2), 0.6, 0.01, fp)
        vertical_wall = axis < 2
        rgb *= (1.0 - 0.5 * seam * vertical_wall)[:, None]
        skirting = vertical_wall & (np.abs(q[:, 2] - self.s.room_min[2]) < 0.15)
        rgb[skirting] *= 0.4
        floor = wall == 4
        grit = _value_noise(a[floor], b[floor], 0.12, self.seed + 5)
        rgb[floor] = np.array([0.42, 0.42, 0.40]) * (0.7 + 0.5 * grit)[:, None]
        ambient = rgb * self.s.lab_ambient
        led = rgb * self.spill(q)[:, None]
        return ambient, led

    def spill(self, q: np.ndarray) -> np.ndarray:
        """LED light leaking out of the section onto lab points q (N, 3) (relative irradiance)."""
        z_c = np.clip(q[:, 2], 0.0, self.tunnel.length)
        r = np.hypot(q[:, 0], q[:, 1]) + 0.5 * np.abs(q[:, 2] - z_c)
        return self.s.led_spill * np.exp(-np.maximum(r - 0.4, 0.0) / 1.3)

    def interior(self, p: np.ndarray, d: np.ndarray, plane: np.ndarray, dist: np.ndarray,
                 bounce: bool) -> dict[str, np.ndarray]:
        """Shade the inside surface points p (N, 3) reached along d, on section plane ``plane``.

        Returns ambient and led RGB (N, 3), the surface label (N,), and for side-window hits the
        window face index and reflectance (N,).
        """
        n_rays = len(p)
        ambient = np.zeros((n_rays, 3))
        led = np.zeros((n_rays, 3))
        label = np.full(n_rays, SURFACES["wall"], np.uint8)
        win_face = np.full(n_rays, -1, np.int8)
        refl = np.zeros(n_rays)
        hatch = np.zeros(n_rays, bool)
        fp = self.footprint(dist)
        irr = led_irradiance(self.tunnel, p)
        tun = self.tunnel
        for k, face in enumerate(FACES):
            m = plane == k
            if not m.any():
                continue
            q = p[m]
            across = q[:, 0] if face in ("front", "back") else q[:, 1]
            rgb = np.tile(np.array([0.28, 0.29, 0.30]), (len(q), 1))
            rgb *= (0.92 + 0.16 * _value_noise(across, q[:, 2], 0.08, self.seed + 31 + k))[:, None]
            # Module joints and window mounts seen from inside.
            for z_joint in tun.joint_heights():
                joint = _band(q[:, 2], z_joint, 0.006, fp[m])
                rgb *= (1.0 - 0.6 * joint)[:, None]
            in_win = tun.in_window(q, face)
            if face in tun.window_faces:
                mount = self.mounts(across, q[:, 2], face) & ~in_win
                rgb[mount] = 0.05
            amb_k = rgb * self.s.interior_ambient
            led_k = rgb * irr[m, None]
            lab_k = label[m]
            if face == self.s.hatch_face:
                (ca, cz), (wa, wz) = self.s.hatch_centre, self.s.hatch_size
                in_h = (np.abs(across - ca) <= 0.5 * wa) & (np.abs(q[:, 2] - cz) <= 0.5 * wz)
                edge = in_h & ((np.abs(np.abs(across - ca) - 0.5 * wa) < 0.006)
                               | (np.abs(np.abs(q[:, 2] - cz) - 0.5 * wz) < 0.006))
                led_k[edge] *= 0.3
                lab_k[in_h] = SURFACES["hatch"]
                hatch[np.nonzero(m)[0][in_h]] = True
            if in_win.any():
                lab_k[in_win] = SURFACES["window"]
                idx = np.nonzero(m)[0][in_win]
                n_face = self.normals[k]
                cos_i = np.abs(d[idx] @ n_face) / np.linalg.norm(d[idx], axis=1)
                r0 = ((_ACRYLIC_INDEX - 1) / (_ACRYLIC_INDEX + 1)) ** 2
                fresnel = r0 + (1 - r0) * (1 - cos_i) ** 5
                trans = (1 - fresnel) * self.s.window_transmission
                la, ll = self.lab(p[idx], d[idx], dist[idx])
                amb_k[in_win] = la * trans[:, None]
                led_k[in_win] = ll * trans[:, None]
                if bounce:
                    # One bounce: the interior seen in the window (the static part of ghosts).
                    dr = d[idx] - 2 * (d[idx] @ n_face)[:, None] * n_face[None, :]
                    _, t2, _, j2 = _convex_interval(p[idx] + 1e-6 * dr, dr, self.normals,
                                                    self.offsets)
                    q2 = p[idx] + t2[:, None] * dr
                    sub = self.interior(q2, dr, j2, dist[idx] + t2, bounce=False)
                    amb_k[in_win] += sub["ambient"] * fresnel[:, None]
                    led_k[in_win] += sub["led"] * fresnel[:, None]
                win_face[idx] = k
                refl[idx] = fresnel
            ambient[m], led[m], label[m] = amb_k, led_k, lab_k
        m = plane == _PLANES.index("screen")
        if m.any():
            q = p[m]
            cell = self.s.screen_pitch
            gx = np.mod(q[:, 0], cell) - 0.5 * cell
            gy = np.mod(q[:, 1], cell) - 0.5 * cell
            hole = np.clip((self.s.screen_hole - np.hypot(gx, gy)) / np.maximum(fp[m], 1e-6) + 0.5,
                           0.0, 1.0)
            frac = np.pi * self.s.screen_hole**2 / cell**2
            # Below ~3 px per hole the pattern would alias: show its mean instead.
            fine = np.clip((cell / np.maximum(fp[m], 1e-9) - 2.0) / 2.0, 0.0, 1.0)
            hole = fine * hole + (1 - fine) * frac
            grey = 0.30 * (1 - hole) + 0.03 * hole
            rgb = grey[:, None] * np.array([1.0, 1.0, 0.97])
            ambient[m] = rgb * self.s.interior_ambient
            led[m] = rgb * irr[m, None]
            label[m] = SURFACES["screen"]
        m = plane == _PLANES.index("exit")
        if m.any():
            la, ll = self.lab(p[m], d[m], dist[m])
            ambient[m], led[m] = la, ll
            label[m] = SURFACES["exit"]
        return {"ambient": ambient, "led": led, "label": label, "win_face": win_face,
                "refl": refl, "hatch": hatch}

    def exterior(self, q: np.ndarray, d: np.ndarray, plane: np.ndarray,
                 dist: np.ndarray) -> tuple[np.ndarray, ...]:
        """Shade the tunnel's outer faces at points q (N, 3): (ambient, led, label)."""
        tun = self.tunnel
        fp = self.footprint(dist)
        rgb = np.tile(np.array([0.50, 0.54, 0.60]), (len(q), 1))
        label = np.full(len(q), SURFACES["tunnel"], np.uint8)
        for k, face in enumerate(FACES):
            m = plane == k
            if not m.any():
                continue
            across = q[m, 0] if face in ("front", "back") else q[m, 1]
            rgb[m] *= (0.9 + 0.2 * _value_noise(across, q[m, 2], 0.2, self.seed + 41 + k))[:, None]
            for z_joint in tun.joint_heights():
                joint = _band(q[m, 2], z_joint, self.s.flange_width, fp[m])
                rgb[m] *= (1.0 - 0.45 * joint)[:, None]
            if face in tun.window_faces:
                near = self.mounts(across, q[m, 2], face)
                idx = np.nonzero(m)[0][near]
                rgb[idx] = np.array([0.05, 0.05, 0.06])
                label[idx] = SURFACES["mount"]
        ambient = rgb * self.s.lab_ambient
        led = rgb * (0.3 * self.spill(q))[:, None]
        return ambient, led, label

    def shade(self, d: np.ndarray, bounce: bool = True) -> dict[str, np.ndarray]:
        """Trace and shade camera rays d (N, 3) (unit, tunnel frame)."""
        g = self.section(d)
        n_rays = len(d)
        ambient = np.zeros((n_rays, 3))
        led = np.zeros((n_rays, 3))
        label = np.full(n_rays, SURFACES["lab"], np.uint8)
        win_face = np.full(n_rays, -1, np.int8)
        refl = np.zeros(n_rays)
        hatch = np.zeros(n_rays, bool)
        o = self.origin
        kind, entry, t_min = g["kind"], g["entry"], g["t_min"]
        # The lab.
        m = kind == -1
        if m.any():
            a, b = self.lab(np.broadcast_to(o, (int(m.sum()), 3)).copy(), d[m], np.zeros(m.sum()))
            ambient[m], led[m] = a, b
        # Occluders: painted steel.
        m = kind == 1
        if m.any():
            q = entry[m]
            paint = np.tile(np.array([0.22, 0.24, 0.27]), (len(q), 1))
            which = g["occluder"][m]
            for j, box in enumerate(self.tunnel.occluders):
                if box.albedo is not None:
                    paint[which == j] = np.asarray(box.albedo, float)
            steel = paint * (
                0.8 + 0.4 * _value_noise(q[:, 0] + q[:, 1], q[:, 2], 0.15, self.seed + 3))[:, None]
            ambient[m] = steel * self.s.lab_ambient * 1.5
            led[m] = steel * self.spill(q)[:, None]
            label[m] = SURFACES["beam"]
        m = kind == 2
        if m.any():
            q = entry[m]
            rgb = np.array([0.32, 0.35, 0.40]) * (
                0.85 + 0.3 * _value_noise(q[:, 0] + q[:, 1], q[:, 2], 0.25, self.seed + 4))[:, None]
            ambient[m] = rgb * self.s.lab_ambient
            led[m] = rgb * (0.5 * self.spill(q))[:, None]
            label[m] = SURFACES["housing"]
        m = kind == 3
        if m.any():
            ambient[m] = 0.1 * self.s.lab_ambient
            led[m] = 0.1 * self.spill(entry[m])[:, None]
            label[m] = SURFACES["rim"]
        # The outside of the section's faces (not through a window).
        m = (kind == 0) & g["face_entry"] & ~g["aperture"]
        if m.any():
            a, b, lab = self.exterior(entry[m], d[m], g["i_in"][m], t_min[m])
            ambient[m], led[m], label[m] = a, b, lab
        # Through a window or the exit: the interior.
        m = g["aperture"]
        if m.any():
            t_out = g["t_out"][m]
            q = o + t_out[:, None] * d[m]
            sub = self.interior(q, d[m], g["i_out"][m], t_out, bounce)
            ambient[m], led[m], label[m] = sub["ambient"], sub["led"], sub["label"]
            win_face[m], refl[m], hatch[m] = sub["win_face"], sub["refl"], sub["hatch"]
            # LED strips: the strip itself and the glare around it.
            dm = d[m]
            t_in = g["t_in"][m]
            glare = np.zeros(len(dm))
            strip = np.zeros(len(dm), bool)
            for a, b, radius in self.leds:
                dist = _segment_ray_distance(o, dm, t_in, t_out, a, b)
                strip |= dist < radius
                glare += 0.5 * np.exp(-dist / 0.015) + 0.12 * np.exp(-dist / 0.08)
            led[m] += glare[:, None] * np.array([1.0, 0.98, 0.95])
            idx = np.nonzero(m)[0][strip]
            led[idx] = 6.0
            ambient[idx] = 0.3 * self.s.interior_ambient
            label[idx] = SURFACES["led"]
            win_face[idx] = -1
            refl[idx] = 0.0
        return {"ambient": ambient, "led": led, "label": label, "aperture": g["aperture"],
                "win_face": win_face, "refl": refl, "hatch": hatch}


class _RayGrid:
    """Unit tunnel-frame rays of a camera's pixel centres, from an exact undistortion on a grid.

    ``cv2.undistortPoints`` (iterated to convergence) is exact but slow for millions of pixels;
    the undistorted normalised coordinates are smooth in the pixel position, so they are computed
    exactly every ``step`` px and interpolated bilinearly in float64 in between (error about
    step^2 |d2x/du2| / 8, below 0.01 px for these lenses; tested against :meth:`Camera.ray`).
    """

    def __init__(self, camera: Camera, step: int = 8) -> None:
        import cv2

        w, h = camera.image_size
        self.camera, self.step = camera, step
        self.gu = np.arange(0, w + step, step, dtype=float)
        self.gv = np.arange(0, h + step, step, dtype=float)
        uu, vv = np.meshgrid(self.gu, self.gv)
        pts = np.c_[uu.ravel(), vv.ravel()].reshape(-1, 1, 2)
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
        xn = cv2.undistortPoints(pts, camera.K, camera.dist, R=None, P=None,
                                 criteria=criteria).reshape(-1, 2)
        self.grid = xn.reshape(len(self.gv), len(self.gu), 2)

    def normalised(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Undistorted normalised coordinates (N, 2) of distorted pixels (N,), (N,)."""
        fu, fv = u / self.step, v / self.step
        iu = np.clip(np.floor(fu).astype(int), 0, len(self.gu) - 2)
        iv = np.clip(np.floor(fv).astype(int), 0, len(self.gv) - 2)
        a, b = (fu - iu)[:, None], (fv - iv)[:, None]
        g = self.grid
        return ((1 - a) * (1 - b) * g[iv, iu] + a * (1 - b) * g[iv, iu + 1]
                + (1 - a) * b * g[iv + 1, iu] + a * b * g[iv + 1, iu + 1])

    def rays(self, rows: slice) -> np.ndarray:
        """Unit tunnel-frame rays (N, 3) of the pixel centres of image rows ``rows``."""
        w, _ = self.camera.image_size
        u, v = np.meshgrid(np.arange(w, dtype=float),
                           np.arange(rows.start, rows.stop, dtype=float))
        xn = self.normalised(u.ravel(), v.ravel())
        d = np.c_[xn, np.ones(len(xn))] @ self.camera.R_cam_tunnel
        return d / np.linalg.norm(d, axis=1, keepdims=True)


def _row_chunks(camera: Camera, chunk: int) -> list[slice]:
    w, h = camera.image_size
    step = max(1, chunk // w)
    return [slice(r, min(h, r + step)) for r in range(0, h, step)]


def aperture_mask(tunnel: Tunnel, camera: Camera, settings: SceneSettings | None = None
                  ) -> np.ndarray:
    """(H, W) bool: pixels whose line of sight enters the working section through a window or
    the open exit, with no occluder in front (geometry only, no shading)."""
    s = settings or scene_settings(tunnel)
    tracer = _Tracer(tunnel, camera, s, 0)
    grid = _RayGrid(camera)
    w, h = camera.image_size
    out = np.zeros((h, w), bool)
    for rows in _row_chunks(camera, s.chunk):
        out[rows] = tracer.section(grid.rays(rows))["aperture"].reshape(-1, w)
    return out


def _to_u8(rgb: np.ndarray) -> np.ndarray:
    """RGB light (..., 3) in units of 255 -> 8-bit BGR (saturating, as the sensor does)."""
    return np.clip(np.rint(rgb[..., ::-1] * 255.0), 0, 255).astype(np.uint8)


def build_scene(tunnel: Tunnel, camera: Camera, *, seed: int = 0,
                settings: SceneSettings | None = None, progress: bool = False) -> CameraScene:
    """Trace the static view of ``camera`` (at render scale) in the lab around ``tunnel``.

    Deterministic for a given ``seed`` (which only changes the lab's procedural clutter). Takes
    about a second per megapixel; memory is bounded by ``settings.chunk`` rays at a time.
    """
    from tqdm import tqdm

    s = settings or scene_settings(tunnel)
    tracer = _Tracer(tunnel, camera, s, seed)
    w, h = camera.image_size
    # Ambient light in 8 bits from the start (memory at full resolution); the LED light keeps
    # its range above white (float16) until the optical blur, so that thin, very bright strips
    # stay saturated after it, as behind a real lens.
    ambient = np.zeros((h, w, 3), np.uint8)
    led = np.zeros((h, w, 3), np.float16)
    surface = np.zeros((h, w), np.uint8)
    aperture = np.zeros((h, w), bool)
    window_face = np.full((h, w), -1, np.int8)
    reflectance = np.zeros((h, w), np.float32)
    hatch = np.zeros((h, w), bool)
    hatch_px: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (flat index, ambient, led)
    chunks = _row_chunks(camera, s.chunk)
    grid = _RayGrid(camera)
    for rows in tqdm(chunks, desc=f"scene {camera.name}", disable=not progress, leave=False):
        d = grid.rays(rows)
        r = tracer.shade(d)
        n_rows = rows.stop - rows.start
        ambient[rows] = _to_u8(r["ambient"]).reshape(n_rows, w, 3)
        led[rows] = np.minimum(r["led"][:, ::-1] * 255.0, 6.0e4).reshape(n_rows, w, 3)
        surface[rows] = r["label"].reshape(n_rows, w)
        aperture[rows] = r["aperture"].reshape(n_rows, w)
        window_face[rows] = r["win_face"].reshape(n_rows, w)
        reflectance[rows] = r["refl"].reshape(n_rows, w)
        hm = r["hatch"]
        hatch[rows] = hm.reshape(n_rows, w)
        if hm.any():
            # With the hatch open these rays go on through the opening into the lab.
            idx = np.nonzero(hm)[0]
            g = tracer.section(d[idx])
            q = camera.centre + g["t_out"][:, None] * d[idx]
            la, ll = tracer.lab(q, d[idx], g["t_out"])
            hatch_px.append((rows.start * w + idx, la, ll))
    led32 = led.astype(np.float32)
    del led
    if s.psf_sigma > 0:
        import cv2

        ambient = cv2.GaussianBlur(ambient, (0, 0), s.psf_sigma)
        led32 = cv2.GaussianBlur(led32, (0, 0), s.psf_sigma)
    led = np.clip(np.rint(led32), 0, 255).astype(np.uint8)
    del led32
    if hatch.any():
        rr, cc = np.nonzero(hatch)
        box = (int(rr.min()), int(rr.max()) + 1, int(cc.min()), int(cc.max()) + 1)
        r0, r1, c0, c1 = box
        hm = hatch[r0:r1, c0:c1]
        flat = np.concatenate([f for f, _, _ in hatch_px])
        pr, pc = flat // w - r0, flat % w - c0
        ha_f = np.zeros((r1 - r0, c1 - c0, 3))
        hl_f = np.zeros((r1 - r0, c1 - c0, 3))
        ha_f[pr, pc] = np.concatenate([a for _, a, _ in hatch_px])
        hl_f[pr, pc] = np.concatenate([b for _, _, b in hatch_px])
        ha, hl = _to_u8(ha_f), _to_u8(hl_f)
    else:
        box = (0, 0, 0, 0)
        hm = np.zeros((0, 0), bool)
        ha = hl = np.zeros((0, 0, 3), np.uint8)
    return CameraScene(camera=camera, ambient=ambient, led=led, aperture=aperture, surface=surface,
                       window_face=window_face, reflectance=reflectance, hatch_box=box,
                       hatch_mask=hm, hatch_ambient=ha, hatch_led=hl, settings=s)
