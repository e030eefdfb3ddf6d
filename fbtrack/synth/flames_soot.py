"""The ``soot`` appearance (HELD OUT of all detector tuning, issue 12): a sooty flame and its
smoke as continuous, ray-marched volumes, a torn bark flake with patchy glowing char, embers
that streak as they cool, and the camera's rolling shutter and auto-exposure.

Written from physical descriptions (``/work/shared/notes/physics.md`` sections 4-6; the README of
``experiments/appearance_holdout2`` gives each element's source), not from the detector.
Everything is in the tunnel frame (m, s, K); the air flows up (+z), so flame gases, soot and
embers go *downstream*, up.

- **Colour from Planck's law.** Every emitter (flame soot, char, embers) has a temperature; its
  pixel value is Planck's spectral radiance integrated against a plausible camera's channel
  sensitivities (Gaussian colour filters behind an IR-cut filter), white-balanced to the
  tunnel's LEDs (a 5600 K source), with the exposure fixed by the LED illuminance on a white
  surface (:data:`LED_LUX`): a white surface at LED irradiance 1 reads 255. No RGB triple is
  picked by hand; colours follow from T (orange at 1000 K, clipped white at 1500 K).
- **Flame.** A volume of emitting and absorbing soot (absorption ~ 1/lambda): a thin luminous
  sheath round the body's sides that thickens into the wake above it (optically thick there:
  it hides the body's downstream part), puffing at 5-11 Hz, with turbulent structure carried
  up with the gas (smeared along the flow by the exposure). Soot temperature 1000-1550 K,
  hottest low in the flame, cooling towards the tip.
- **Smoke.** Soot that leaves the flame tip unburnt: a narrow, dense, dark column spreading
  slowly as a co-flowing wake (not a free plume), meandering as the wake flaps. Mostly
  absorbing (single-scattering albedo 0.25; a glowing body's faint wisp 0.75), lit from the
  side by the tunnel's two corner LED strips, each shadowed by the column itself (closed form
  for a Gaussian column), with forward scattering: one side is brighter.
- **Body.** A torn bark flake: a plate bowed along its length with an irregular outline (its
  proportions fix the outline, so the truth's silhouette knows it), ray-traced as a signed
  distance field (so the flame and smoke in front of it and behind it composite correctly).
  Lit by the LEDs (Lambert) and by its own flame from above.
- **Glowing char.** Surface temperature 800-1000 K rising with the glow level, hotter in a
  crack network along the grain and at thin edges, with an ash layer that spreads as char
  burns: grey (lit), cooler and hardly emitting. Drifts slowly (no flicker).
- **Embers.** The flight's shed embers (:attr:`Flight.embers`), each a sub-pixel incandescent
  particle at 850-1200 K cooling as it fades, drawn as its motion streak over the exposure
  (energy conserved: a streak is as bright in total as the particle held still).
- **Camera.** Motion blur as a line kernel along the body's image motion over the exposure (in
  place of the twin's sub-frame averaging); a rolling shutter (rows read out over
  :data:`READOUT_TIME`, so each row sees the scene at its own time); centre-weighted
  auto-exposure that follows the picture's brightness with a lag (the whole frame darkens
  while a bright flame is in the metering window); a lower-quality x264 setting (the
  appearance's ``crf``, see :func:`fbtrack.synth.appearance.appearance_for_preset`).

Reflections in the side windows are rendered by ray-marching the mirrored rays through the same
scene, at a coarser ray spacing. The truth is untouched: ``truth/<camera>.csv`` u, v are the
body's centre projected at the frame's exposure centre (the centre row's time).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from fbtrack.synth.blur import line_kernel
from fbtrack.synth.spectral import SpectralCamera, photopic, planck

__all__ = [
    "LED_LUX",
    "READOUT_TIME",
    "SootRandom",
    "SootRenderer",
    "blackbody_rgb",
    "camera_response",
    "ember_samples",
    "exposure_mid",
    "flake_outline",
    "flake_points",
    "flake_sdf",
    "photopic",
    "planck",
    "soot_channel_factors",
    "window_weights",
]

# ---------------------------------------------------------------------------------------------
# Radiometry: Planck's law through a camera
# ---------------------------------------------------------------------------------------------
_LAMBDA_NM = np.arange(380.0, 801.0, 2.0)
#: The tunnel's LEDs: illuminance (lux) on a surface at LED irradiance 1 (the axis at mid-strip),
#: and their white-balance colour temperature (K). The section is filmed dimly lit, so that
#: glowing char shows (physics.md 5.3: glowing V 60-200): at 60 lux a white wall reads 255 and a
#: 1000 K blackbody R ~ 140 (a 1000 K blackbody is ~2.6 cd/m^2, a white wall at 60 lux 19).
LED_LUX = 60.0
LED_CCT = 5600.0
#: Rolling-shutter readout: the first row is exposed this long (s) before the last.
READOUT_TIME = 0.012


def camera_response(lambda_nm: np.ndarray = _LAMBDA_NM) -> np.ndarray:
    """Relative spectral sensitivities (3, n) (R, G, B) of a colour CMOS camera: Gaussian-like
    colour filters (R a long-pass edge at 585 nm, G 535 +- 38 nm, B 460 +- 30 nm) behind an
    IR-cut filter (50 % at 655 nm)."""
    lam = np.asarray(lambda_nm, float)
    ir_cut = 1.0 / (1.0 + np.exp((lam - 655.0) / 9.0))
    r = 1.0 / (1.0 + np.exp(-(lam - 585.0) / 12.0))
    g = np.exp(-0.5 * ((lam - 535.0) / 38.0) ** 2)
    b = np.exp(-0.5 * ((lam - 460.0) / 30.0) ** 2)
    return np.stack([r, g, b]) * ir_cut


#: The twin's camera as seen by light (white-balanced to the LEDs); its colour table spans
#: 300-6000 K (the LEDs' own colour temperature included).
_CAMERA = SpectralCamera(camera_response, LED_LUX, LED_CCT, lambda_nm=_LAMBDA_NM,
                         temps=np.arange(300.0, 6001.0, 5.0))


def _white_reference() -> np.ndarray:
    """Camera signal (3,) of a white Lambertian surface at LED irradiance 1 (reads 255)."""
    return _CAMERA.white


def blackbody_rgb(T: np.ndarray | float) -> np.ndarray:
    """Pixel value (..., 3) RGB (8-bit units, unclipped, white-balanced to the LEDs) of a
    blackbody at T (...) K at the twin's exposure. Emitters multiply it by their emissivity."""
    return _CAMERA.blackbody_rgb(T)


def exposure_mid(states: list[dict], times: np.ndarray) -> tuple[dict, float, np.ndarray]:
    """The exposure-centre state of sub-frame ``states`` at ``times`` (s): the middle state with
    its position moved to the mean time, that time, and the body's velocity (3,) m/s over the
    exposure (zero for one state)."""
    times = np.asarray(times, float)
    t = float(times.mean())
    st = dict(states[len(states) // 2])
    pos = np.array([s["position"] for s in states], float)
    if len(states) >= 2 and times[-1] > times[0]:
        vel = (pos[-1] - pos[0]) / (times[-1] - times[0])
        st["position"] = pos[0] + vel * (t - times[0])
    else:
        vel = np.zeros(3)
    return st, t, vel


def window_weights(mask: np.ndarray, weight: np.ndarray | None, gain: float,
                   box: tuple[int, int, int, int]) -> np.ndarray | None:
    """Compositing weights (h, w, 1) float32 of the pixel box ``(x0, y0, x1, y1)``: ``mask``
    (H, W) (where the camera sees the section, or a window) times ``gain`` times ``weight``
    (H, W; a window's reflectance) where given; None where they are all zero."""
    x0, y0, x1, y1 = box
    m = mask[y0:y1, x0:x1].astype(np.float32) * np.float32(gain)
    if weight is not None:
        m = m * weight[y0:y1, x0:x1]
    if not np.any(m):
        return None
    return m[..., None]


def ember_samples(ember, sub: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float] | None:
    """An ember's samples within the exposure's sub-frame times ``sub`` (k,) s: its track's
    times (n,) s, which samples are alive (k,) bool, their times (a,), positions (a, 3) m and the
    ember's mean brightness; None when it is not alive then or is dark."""
    et = np.asarray(ember.times, float)
    if len(et) < 2 or sub[-1] < et[0] or sub[0] > et[-1]:
        return None
    alive = (sub >= et[0]) & (sub <= et[-1])
    ts = sub[alive]
    pos = np.stack([np.interp(ts, et, ember.positions[:, i]) for i in range(3)], 1)
    b = float(np.interp(ts.mean(), et, ember.brightness))
    if b <= 0:
        return None
    return et, alive, ts, pos, b


def soot_channel_factors() -> np.ndarray:
    """Soot absorption (3,) in the R, G, B channels relative to 550 nm (absorption ~ 1/lambda,
    at each channel's mean wavelength)."""
    resp = camera_response()
    lam_c = (resp * _LAMBDA_NM).sum(axis=1) / resp.sum(axis=1)
    return 550.0 / lam_c


# ---------------------------------------------------------------------------------------------
# The flake body
# ---------------------------------------------------------------------------------------------
def _proportion_seed(dims: np.ndarray) -> int:
    """A seed from a body's proportions (W / L, D / L), constant as it shrinks self-similarly,
    so that the renderer and the truth's silhouette draw the same outline."""
    L, W, D = (float(x) for x in dims)
    key = f"{W / L:.6f}:{D / L:.6f}".encode()
    return zlib.crc32(key)


def _flake_thickness(dims: np.ndarray) -> tuple[float, float]:
    """(thickness, bow sagitta) m of a flake in its bounding box: thickness 0.4 D (>= 3 mm), the
    rest of D is the bow along the length."""
    D = float(dims[2])
    t = min(max(0.4 * D, 0.003), D)
    return t, max(D - t, 0.0)


@lru_cache(maxsize=64)
def _outline_unit(seed: int, n: int = 96) -> tuple[np.ndarray, float, float]:
    """Unit outline (n, 2) (u along L, w along W) of a torn flake, spanning 2 x 2 with its area
    centroid at the origin, the area-mean of u^2 (for the bow's zero) and the largest u^2."""
    rng = np.random.default_rng([seed, 4711])
    th = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    r = np.ones(n)
    for k in range(2, 16):
        # Torn edges: a falling spectrum of notches and lobes.
        r += rng.normal(0.0, 0.10 / k**0.9) * np.cos(k * th + rng.uniform(0, 2 * np.pi))
    # A squarer end than an ellipse (bark breaks across the grain).
    c, s = np.cos(th), np.sin(th)
    sq = (np.abs(c) ** 3 + np.abs(s) ** 3) ** (-1.0 / 3.0)
    pts = np.stack([r * sq * c, r * sq * s], axis=1)
    # Centre on the area centroid (the centre of mass), then scale to span 2 x 2.
    x, y = pts[:, 0], pts[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cr = x * y1 - x1 * y
    area = 0.5 * cr.sum()
    cx, cy = ((x + x1) * cr).sum() / (6 * area), ((y + y1) * cr).sum() / (6 * area)
    pts = (pts - [cx, cy]) / (0.5 * np.ptp(pts, axis=0))
    x, y = pts[:, 0], pts[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cr = x * y1 - x1 * y
    # Area mean of u^2 over the polygon (Green's theorem).
    u2 = ((x * x + x * x1 + x1 * x1) * cr).sum() / 12.0 / (0.5 * cr.sum())
    return pts, float(u2), float((pts[:, 0] ** 2).max())


def flake_outline(dims: np.ndarray) -> np.ndarray:
    """The flake's outline (n, 2) in body (x, y), m: spans L x W, its area centroid at 0."""
    pts, _, _ = _outline_unit(_proportion_seed(dims))
    return pts * [0.5 * float(dims[0]), 0.5 * float(dims[1])]


def _bow(x: np.ndarray, dims: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mid-surface height z (m) of the bowed flake at body x (m), and its slope dz/dx."""
    _, u2, u2_max = _outline_unit(_proportion_seed(dims))
    _, sag = _flake_thickness(dims)
    half = 0.5 * float(dims[0])
    u = x / half
    # Zero mean over the flake's area (its centre of mass at the origin), sag from end to middle.
    return sag * (u * u - u2) / u2_max, 2 * sag * u / half / u2_max


def flake_points(position: np.ndarray, R: np.ndarray, dims: np.ndarray) -> np.ndarray:
    """3-D points (2 n, 3) in the tunnel frame on the flake's rim (its upper and lower
    outline): the convex hull of their projections is the flake's silhouette's hull."""
    xy = flake_outline(dims)
    t, _ = _flake_thickness(dims)
    z, _ = _bow(xy[:, 0], dims)
    top = np.c_[xy, z + 0.5 * t]
    bot = np.c_[xy, z - 0.5 * t]
    return np.asarray(position, float) + np.concatenate([top, bot]) @ np.asarray(R).T


class _OutlineField:
    """Signed distance (m, negative inside) to a flake's outline on a grid in body (x, y), for
    one set of proportions; scaled with the body as it shrinks self-similarly."""

    def __init__(self, dims: np.ndarray, n: int = 200) -> None:
        import cv2

        self.L0 = float(dims[0])
        xy = flake_outline(dims)
        pad = 0.15 * self.L0
        self.h = (self.L0 + 2 * pad) / n
        self.x0 = -0.5 * self.L0 - pad
        self.y0 = -0.5 * float(dims[1]) - pad
        nx, ny = n, int(np.ceil((float(dims[1]) + 2 * pad) / self.h))
        poly = np.rint(((xy - [self.x0, self.y0]) / self.h - 0.5) * 16).astype(np.int32)
        mask = np.zeros((ny, nx), np.uint8)
        cv2.fillPoly(mask, [poly], 1, cv2.LINE_8, 4)
        outside = cv2.distanceTransform(1 - mask, cv2.DIST_L2, 5)
        inside = cv2.distanceTransform(mask, cv2.DIST_L2, 5)
        self.grid = ((outside - inside + np.where(mask > 0, 0.5, -0.5)) * self.h).astype(
            np.float32)
        self.shape = (ny, nx)

    def __call__(self, x: np.ndarray, y: np.ndarray, scale: float) -> np.ndarray:
        """Signed distance (N,) m at body (x, y) (N,) m of the body shrunk by ``scale``."""
        from scipy.ndimage import map_coordinates

        xs, ys = x / scale, y / scale
        ci = (xs - self.x0) / self.h - 0.5
        ri = (ys - self.y0) / self.h - 0.5
        ny, nx = self.shape
        cc, rc = np.clip(ci, 0, nx - 1), np.clip(ri, 0, ny - 1)
        d = map_coordinates(self.grid, [rc, cc], order=1, mode="nearest")
        # Beyond the grid: add the distance to it.
        extra = np.hypot((ci - cc) * self.h, (ri - rc) * self.h)
        return (d + extra) * scale


def flake_sdf(q: np.ndarray, dims: np.ndarray, field: _OutlineField | None = None
              ) -> np.ndarray:
    """Signed distance (N,) m (a lower bound outside, negative inside) of body-frame points
    q (N, 3) to the flake of bounding box ``dims``."""
    field = field or _OutlineField(dims)
    t, _ = _flake_thickness(dims)
    z, slope = _bow(q[:, 0], dims)
    d_plate = (np.abs(q[:, 2] - z) - 0.5 * t) / np.sqrt(1.0 + slope * slope)
    d_out = field(q[:, 0], q[:, 1], float(dims[0]) / field.L0)
    return np.maximum(d_plate, d_out)


def _box_sdf(q: np.ndarray, half: np.ndarray) -> np.ndarray:
    a = np.abs(q) - half
    return np.linalg.norm(np.maximum(a, 0.0), axis=-1) + np.minimum(a.max(axis=-1), 0.0)


def _body_sdf(q: np.ndarray, dims: np.ndarray, shape: str, field: _OutlineField | None
              ) -> np.ndarray:
    """Signed distance (N,) of body-frame points q (N, 3) to a body of ``shape``."""
    if shape == "flake":
        return flake_sdf(q, dims, field)
    if shape == "cylinder":
        r = 0.25 * float(dims[1] + dims[2])
        a = np.stack([np.abs(q[:, 0]) - 0.5 * float(dims[0]),
                      np.hypot(q[:, 1], q[:, 2]) - r], axis=1)
        return np.linalg.norm(np.maximum(a, 0.0), axis=1) + np.minimum(a.max(axis=1), 0.0)
    if shape == "bark":
        from fbtrack.synth.body_shapes import bark_facets

        c, rots, fd = bark_facets(dims)
        return np.min([_box_sdf((q - c[j]) @ rots[j], 0.5 * fd) for j in range(len(c))], axis=0)
    return _box_sdf(q, 0.5 * np.asarray(dims, float))


# ---------------------------------------------------------------------------------------------
# Random details of one brand
# ---------------------------------------------------------------------------------------------
def _smooth_noise(rng: np.random.Generator, shape: tuple[int, ...], sigma: float) -> np.ndarray:
    """Tileable smooth noise of ``shape``, rank-normalised to uniform on [0, 1]."""
    from scipy.ndimage import gaussian_filter

    a = gaussian_filter(rng.standard_normal(shape), sigma, mode="wrap")
    ranks = np.argsort(np.argsort(a, axis=None)).reshape(shape)
    return ((ranks + 0.5) / a.size).astype(np.float32)


def _cracks(rng: np.random.Generator, shape: tuple[int, int], n_sites: int = 30,
            width: float = 0.035) -> np.ndarray:
    """A crack network (rows w along W, cols u along L) in [0, 1]: Voronoi cell edges of sites
    with cells stretched along the grain (u), as char shrinks and splits along the fibres."""
    ny, nx = shape
    u = np.linspace(-1, 1, nx)[None, :]
    w = np.linspace(-1, 1, ny)[:, None]
    sites = rng.uniform(-1.1, 1.1, (n_sites, 2))
    d = np.sort(np.stack([np.hypot((u - a) * 0.45, w - b) for a, b in sites]), axis=0)
    return np.exp(-(((d[1] - d[0]) / width) ** 2)).astype(np.float32)


@dataclass(frozen=True)
class SootRandom:
    """The random details of one brand's look (fixed by the scene's seed, so every camera sees
    the same brand): a 3-D turbulence texture (32^3, uniform on [0, 1], tileable), the flame's
    puffing frequency (Hz) and phase, the smoke's flapping frequencies (Hz) and phases, and the
    char's surface maps (2 sides x (cracks, ash, hot spots), each (48, 96) over the body's
    (y, x) box)."""

    turbulence: np.ndarray
    puff_freq: float
    puff_phase: float
    flap_freq: np.ndarray
    flap_phase: np.ndarray
    surface: np.ndarray

    @staticmethod
    def from_seed(seed: int) -> SootRandom:
        rng = np.random.default_rng([int(seed), 8088])
        turb = _smooth_noise(rng, (32, 32, 32), 1.6)
        maps = []
        for _ in range(2):
            maps.append(np.stack([_cracks(rng, (48, 96)), _smooth_noise(rng, (48, 96), 4.0),
                                  _smooth_noise(rng, (48, 96), 6.0)]))
        return SootRandom(turb, float(rng.uniform(5.0, 11.0)), float(rng.uniform(0, 2 * np.pi)),
                          rng.uniform(0.8, 2.0, 2), rng.uniform(0, 2 * np.pi, 2),
                          np.stack(maps))


def _turb(tex: np.ndarray, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Trilinear, wrapping lookup of the turbulence texture at texel coordinates (N,)."""
    from scipy.ndimage import map_coordinates

    return map_coordinates(tex, [x, y, z], order=1, mode="grid-wrap")


# ---------------------------------------------------------------------------------------------
# The scene of one frame: the body's state and its flame and smoke
# ---------------------------------------------------------------------------------------------
_SMOKE_ALBEDO_FLAMING = 0.25     # fresh soot aggregates: mostly absorbing
_SMOKE_ALBEDO_GLOWING = 0.75     # a smouldering wisp: tar droplets, whiter
_HG_G = 0.4                      # forward scattering of soot aggregates (Henyey-Greenstein)
_CHAR_ALBEDO = np.array([0.055, 0.048, 0.042])
_ASH_ALBEDO = np.array([0.56, 0.55, 0.53])
_BARK_ALBEDO = np.array([0.24, 0.15, 0.09])
_SOOT_W = soot_channel_factors()


@dataclass
class _Frame:
    """Everything the rays of one frame need (tunnel frame, m, s, K)."""

    p: np.ndarray            # body centre (3,)
    R: np.ndarray            # body -> tunnel (3, 3)
    dims: np.ndarray         # (3,)
    t: float
    fl: float                # flame strength 0..1
    glow: float              # glow strength 0..1 (times the preset's gain)
    phase: str
    irr: float               # LED irradiance at the body (with this frame's gain)
    led_dirs: np.ndarray     # (K, 3) unit, body -> each LED strip
    h_b: float               # half extent of the body along z
    r_b: float               # mean horizontal half extent
    a_xy: np.ndarray         # (2,) the flame's semi-axes along x, y at the body (stand-off in)
    L_f: float               # flame tip above the centre (0: no flame)
    tau_flame: float
    smoke_z0: float          # smoke column starts this far above the centre
    smoke_len: float
    smoke_sig0: float
    tau_smoke: float
    smoke_albedo: float
    box_lo: np.ndarray       # the volume's box (3,), tunnel frame
    box_hi: np.ndarray


def _frame_scene(state: dict, t: float, settings, rnd: SootRandom, irr: float,
                 led_dirs: np.ndarray) -> _Frame:
    """The flame and smoke geometry of the body at ``state`` (its mid-exposure state)."""
    p = np.asarray(state["position"], float)
    R = np.asarray(state["R"], float)
    dims = np.asarray(state["dims"], float)
    ext = np.abs(R) @ dims                         # box extents along tunnel x, y, z
    h_b, r_b = 0.5 * float(ext[2]), 0.25 * float(ext[0] + ext[1])
    fl = float(state.get("flame", 0.0)) * settings.flame_gain
    glow = float(state.get("glow", 0.0)) * settings.glow_gain
    phase = str(state.get("phase", "burnout"))
    L_f = tau_f = 0.0
    if fl > 1e-3 and settings.flame_height > 0:
        # Flame length ~ (fuel release rate)^(2/3), puffing at 5-11 Hz (physics.md 5.3).
        ph = 2 * np.pi * rnd.puff_freq * t + rnd.puff_phase
        puff = 1.0 + 0.22 * np.sin(ph) + 0.07 * np.sin(2 * ph + 0.7)
        L_f = max(0.25 * (settings.flame_height / 0.12) * fl ** (2 / 3) * puff, 1.6 * h_b)
        tau_f = 2.5 * np.sqrt(fl)                  # across the wake at its densest
    if L_f > 0:
        z0, length, sig0, tau_s, alb = 0.6 * L_f, 0.35, 0.35 * r_b + 0.004, 1.5 * fl, \
            _SMOKE_ALBEDO_FLAMING
    elif glow > 1e-3:
        z0, length, sig0, tau_s, alb = h_b, 0.15, 0.3 * r_b + 0.003, 0.07 * glow, \
            _SMOKE_ALBEDO_GLOWING
    else:
        z0 = length = sig0 = tau_s = 0.0
        alb = _SMOKE_ALBEDO_GLOWING
    top = max(L_f, z0 + length, h_b) + 0.01
    sig_top = np.sqrt(sig0**2 + _WAKE_SPREAD * length) if length > 0 else 0.0
    half = max(1.45 * (r_b + 0.004), 3.0 * sig_top + 0.12 * length, r_b) + 0.01
    lo = p + [-half, -half, -h_b - 0.012]
    hi = p + [half, half, top]
    a_xy = 0.5 * ext[:2] + 0.004                    # flame stand-off ~4 mm
    return _Frame(p, R, dims, t, fl, glow, phase, irr, led_dirs, h_b, r_b, a_xy, L_f, tau_f, z0,
                  length, sig0, tau_s, alb, lo, hi)


#: The smoke column spreads as a co-flowing wake, sigma^2 = sigma0^2 + 2 K dz / U, with the
#: wake's eddy diffusivity K ~ 2e-3 m^2/s in a U ~ 6 m/s stream: 2 K / U (m).
_WAKE_SPREAD = 7e-4


def _smoothstep(e0: float | np.ndarray, e1: float | np.ndarray, x: np.ndarray) -> np.ndarray:
    s = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return s * s * (3 - 2 * s)


def _flame_field(X: np.ndarray, fr: _Frame, rnd: SootRandom) -> tuple[np.ndarray, np.ndarray]:
    """Soot absorption at 550 nm (N,) 1/m and soot temperature (N,) K at points X (N, 3)."""
    n = len(X)
    kappa = np.zeros(n, np.float32)
    temp = np.full(n, 1000.0, np.float32)
    if fr.L_f <= 0 or n == 0:
        return kappa, temp
    zeta = X[:, 2] - fr.p[2]
    h, L = fr.h_b, fr.L_f
    # The flame's axis leans with the puffing and sways at its tip.
    ph = 2 * np.pi * rnd.puff_freq * fr.t + rnd.puff_phase
    lean = 0.15 * L * np.clip(zeta / L, 0, None) ** 1.5
    dx = X[:, 0] - (fr.p[0] + lean * np.sin(ph + rnd.flap_phase[0]))
    dy = X[:, 1] - (fr.p[1] + lean * np.cos(0.8 * ph + rnd.flap_phase[1]))
    # The envelope follows the body's horizontal cross-section (semi-axes a_xy), rounding off
    # towards the tip: rho = 1 on it at the body's height.
    up = np.clip((zeta - h) / (L - h), 0, 1)                 # 0 at the body's top, 1 at the tip
    am = float(np.sqrt(fr.a_xy[0] * fr.a_xy[1]))
    ax = fr.a_xy[0] + (am - fr.a_xy[0]) * up
    ay = fr.a_xy[1] + (am - fr.a_xy[1]) * up
    rho = np.hypot(dx / ax, dy / ay)
    # Envelope: hugging the body's lower half, widening a little up its sides, then a
    # tapering tongue to the tip.
    below = np.sqrt(np.clip(1 - (np.minimum(zeta, 0) / (h + 0.004)) ** 2, 0, 1))
    sides = 1.0 + 0.1 * np.clip(zeta / h, 0, 1)
    tip = 1.1 * np.clip(1 - up, 0, 1) ** 0.75
    env = np.where(zeta < 0, below, np.where(zeta < h, sides, tip))
    inside = (rho < 1.7 * env) & (zeta > -h - 0.004) & (zeta < L)
    idx = np.nonzero(inside)[0]
    if len(idx) == 0:
        return kappa, temp
    Xi, zi, ri, ei, ui = X[idx], zeta[idx], rho[idx], env[idx], up[idx]
    # Turbulence carried up at ~3 m/s relative to the body: eddies 12 mm across, and flame
    # tongues and necks coherent across the flame (60 mm) but 25 mm along it (the exposure
    # smears both along the flow).
    w = 3.0
    zt = zi - w * fr.t
    n1 = _turb(rnd.turbulence, Xi[:, 0] / 0.012, Xi[:, 1] / 0.012, zt / 0.03)
    n2 = _turb(rnd.turbulence, Xi[:, 1] / 0.012 + 16, Xi[:, 0] / 0.012 + 7, zt / 0.03)
    n3 = _turb(rnd.turbulence, Xi[:, 0] / 0.06 + 9, Xi[:, 1] / 0.06 + 21, zt / 0.025 + 5)
    ragged = 1.0 + (0.25 + 0.35 * ui) * (n1 - 0.5) + (0.2 + 0.9 * ui) * (n3 - 0.5)
    en = ei * np.maximum(ragged, 0.15)
    # Soot sits in a sheath round the body's sides and fills the wake above it.
    shrink = fr.r_b / (fr.r_b + 0.004)
    r_in = np.where(np.abs(zi) < h, shrink * np.sqrt(np.clip(1 - (zi / h) ** 2, 0, 1)), 0.0)
    band = _smoothstep(r_in, r_in + 0.08, ri) * (1 - _smoothstep(0.6 * en, en, ri))
    z_pk = h + 0.2 * (L - h)
    grow = np.clip((zi + h) / (z_pk + h), 0, 1) ** 1.5
    burn = 1.0 - 0.75 * np.clip((zi - z_pk) / (L - z_pk), 0, 1)
    # Towards the tip the flame breaks into tongues with gaps between them (intermittency).
    tongues = 1.0 - ui * (1.0 - _smoothstep(0.3, 0.55, n3))
    k0 = fr.tau_flame / (2 * am)
    kappa[idx] = k0 * grow * burn * band * tongues * (0.35 + 1.3 * n2)
    # Soot temperature: 1500 K low in the flame, falling to ~1000 K at the tip.
    xi = (zi + h) / (L + h)
    theta = np.clip(1 - np.clip(xi - 0.4, 0, None) / 0.6, 0, 1)
    core = 1 - np.clip(ri / np.maximum(en, 1e-4), 0, 1) ** 2
    temp[idx] = np.clip(1000 + 520 * theta * (0.55 + 0.45 * core) + 80 * (n1 - 0.5), 950, 1550)
    return kappa, temp


def _smoke_axis(zeta: np.ndarray, fr: _Frame, rnd: SootRandom) -> tuple[np.ndarray, np.ndarray]:
    """The smoke column's axis (x, y) (N,) at heights zeta above the centre: the wake flaps
    sideways in waves travelling up the column."""
    dz = np.clip(zeta - fr.smoke_z0, 0, None)
    amp = 0.12 * dz
    k = 2 * np.pi / 0.25
    ax = fr.p[0] + amp * np.sin(2 * np.pi * rnd.flap_freq[0] * fr.t - k * dz + rnd.flap_phase[0])
    ay = fr.p[1] + amp * np.sin(2 * np.pi * rnd.flap_freq[1] * fr.t - k * dz + rnd.flap_phase[1])
    return ax, ay


def _smoke_field(X: np.ndarray, fr: _Frame, rnd: SootRandom
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Smoke absorption at 550 nm (N,) 1/m at points X (N, 3), and for its lighting: the column's
    axial absorption (N,) 1/m, its sigma (N,) m and the points' offsets (N, 2) from its axis."""
    n = len(X)
    zeta = X[:, 2] - fr.p[2]
    dz = zeta - fr.smoke_z0
    sig = np.sqrt(fr.smoke_sig0**2 + _WAKE_SPREAD * np.clip(dz, 0, None)).astype(np.float32)
    if fr.tau_smoke <= 0:
        z = np.zeros(n, np.float32)
        return z, z, sig, np.zeros((n, 2), np.float32)
    ax, ay = _smoke_axis(zeta, fr, rnd)
    off = np.stack([X[:, 0] - ax, X[:, 1] - ay], axis=1)
    # Mass flux conserved in a co-flow: axial density ~ 1 / sigma^2; it builds up over the
    # flame's upper part and fades (dilution into the stream) over its last 40 %.
    k0 = fr.tau_smoke / (fr.smoke_sig0 * np.sqrt(2 * np.pi))
    ramp = _smoothstep(-0.25 * max(fr.L_f, 0.02), 0.02, dz)
    fade = 1 - _smoothstep(0.6 * fr.smoke_len, fr.smoke_len, dz)
    axial = k0 * (fr.smoke_sig0 / sig) ** 2 * ramp * fade
    rr2 = (off * off).sum(axis=1)
    kappa = axial * np.exp(-0.5 * rr2 / (sig * sig))
    idx = np.nonzero(kappa > 1e-3 * k0)[0]
    if len(idx):
        ell, ell_z, w = 0.02, 0.05, 4.0
        Xi = X[idx]
        nz = _turb(rnd.turbulence, Xi[:, 0] / ell + 5, Xi[:, 1] / ell + 11,
                   (zeta[idx] - w * fr.t) / ell_z + 3)
        kappa[idx] *= 0.3 + 1.4 * nz
    return kappa.astype(np.float32), axial.astype(np.float32), sig, off.astype(np.float32)


def _smoke_light(d: np.ndarray, axial: np.ndarray, sig: np.ndarray, off: np.ndarray,
                 fr: _Frame) -> np.ndarray:
    """Single-scattered LED light (N,) (8-bit units per unit albedo) at smoke points seen along
    ray directions d (N, 3): each strip's light, shadowed by the column on its way in (the
    closed-form optical depth of a Gaussian column along a horizontal path), Henyey-Greenstein
    phase."""
    from scipy.special import erfc

    if len(fr.led_dirs) == 0:
        return np.zeros(len(d), np.float32)
    total = np.zeros(len(d), np.float32)
    g = _HG_G
    for l3 in fr.led_dirs:
        lh = np.array([l3[0], l3[1]])
        lh = lh / max(float(np.linalg.norm(lh)), 1e-9)
        along = off @ lh
        perp = off[:, 0] * lh[1] - off[:, 1] * lh[0]
        tau = (axial * sig * np.sqrt(np.pi / 2) * np.exp(-0.5 * (perp / sig) ** 2)
               * erfc(along / (sig * np.sqrt(2))))
        cos = d @ l3           # scattering angle between the LED's light and the camera ray
        hg = (1 - g * g) / (1 + g * g - 2 * g * cos) ** 1.5
        total += hg * np.exp(-tau)
    # A white Lambertian surface at irradiance E reads 255 E; a medium's single scattering
    # of the same light is E / (4 pi) per steradian of phase (x pi for the same units).
    return (255.0 * fr.irr * 0.25 * total / len(fr.led_dirs)).astype(np.float32)


# ---------------------------------------------------------------------------------------------
# Rays
# ---------------------------------------------------------------------------------------------
def _ray_box(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """Entry and exit distances (N,) of rays o + s d (N, 3) through an axis-aligned box (exit <
    entry: a miss)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / np.where(np.abs(d) < 1e-12, 1e-12, d)
    t0, t1 = (lo - o) * inv, (hi - o) * inv
    s0 = np.maximum(np.minimum(t0, t1).max(axis=1), 0.0)
    s1 = np.maximum(t0, t1).min(axis=1)
    return s0, s1


class _BodyTracer:
    """Sphere-traces rays against the body's signed distance field and shades the hits."""

    def __init__(self, shape: str, rnd: SootRandom) -> None:
        self.shape, self.rnd = shape, rnd
        self._field: _OutlineField | None = None
        self._field_key: tuple | None = None

    def field(self, dims: np.ndarray) -> _OutlineField | None:
        if self.shape != "flake":
            return None
        key = (round(float(dims[1] / dims[0]), 4), round(float(dims[2] / dims[0]), 4))
        if self._field is None or key != self._field_key:
            self._field, self._field_key = _OutlineField(dims), key
        return self._field

    def sdf(self, X: np.ndarray, fr: _Frame) -> np.ndarray:
        q = (X - fr.p) @ fr.R
        return _body_sdf(q, fr.dims, self.shape, self.field(fr.dims))

    def trace(self, o: np.ndarray, d: np.ndarray, fr: _Frame, iters: int = 28
              ) -> tuple[np.ndarray, np.ndarray]:
        """Hit distance (N,) (inf: miss) and the hit points (N, 3) of rays o + s d."""
        rad = 0.5 * float(np.linalg.norm(fr.dims)) + 0.002
        oc = o - fr.p
        b = np.einsum("ij,ij->i", oc, d)
        disc = b * b - (np.einsum("ij,ij->i", oc, oc) - rad * rad)
        s = np.full(len(o), np.inf)
        hit = np.zeros(len(o), bool)
        live = np.nonzero(disc > 0)[0]
        if len(live) == 0:
            return s, np.zeros_like(o)
        sq = np.sqrt(disc[live])
        cur, end = np.maximum(-b[live] - sq, 0.0), -b[live] + sq
        oo, dd = o[live], d[live]
        act = np.arange(len(live))
        for _ in range(iters):
            X = oo[act] + cur[act, None] * dd[act]
            dist = self.sdf(X, fr)
            done = dist < 2e-4
            hit[live[act[done]]] = True
            s[live[act[done]]] = cur[act[done]]
            cur[act] += np.maximum(dist, 2e-4)
            act = act[~done & (cur[act] < end[act])]
            if len(act) == 0:
                break
        pts = o + np.where(hit, s, 0.0)[:, None] * d
        return np.where(hit, s, np.inf), pts

    def shade(self, X: np.ndarray, d: np.ndarray, fr: _Frame, settings) -> np.ndarray:
        """Radiance (N, 3) RGB of body surface points X (N, 3) seen along d (N, 3): LED light
        (Lambert), the flame's light from above, and the char's thermal glow."""
        n = len(X)
        if n == 0:
            return np.zeros((0, 3), np.float32)
        eps = 4e-4
        q = (X - fr.p) @ fr.R
        field = self.field(fr.dims)
        grad = np.zeros((n, 3))
        for k in range(3):
            e = np.zeros(3)
            e[k] = eps
            grad[:, k] = (_body_sdf(q + e, fr.dims, self.shape, field)
                          - _body_sdf(q - e, fr.dims, self.shape, field))
        nb = grad / np.maximum(np.linalg.norm(grad, axis=1, keepdims=True), 1e-12)
        nrm = nb @ fr.R.T                                   # tunnel frame
        flip = np.einsum("ij,ij->i", nrm, d) > 0
        nrm[flip] *= -1                                     # towards the camera
        # Surface maps: the side (upper or lower face, body z) and the box coordinates.
        L, W = float(fr.dims[0]), float(fr.dims[1])
        side = (nb[:, 2] < 0).astype(int)
        col = np.clip((q[:, 0] / L + 0.5) * 95, 0, 95)
        row = np.clip((q[:, 1] / W + 0.5) * 47, 0, 47)
        # Hot spots drift slowly over the char (no flicker: glowing combustion is steady).
        drift = 3.0 * np.sin(0.35 * fr.t + np.array([0.0, 1.3]))
        maps = np.empty((3, n), np.float32)
        from scipy.ndimage import map_coordinates

        for sd in (0, 1):
            m = side == sd
            if not m.any():
                continue
            for j in range(3):
                rr, cc = row[m], col[m]
                if j == 2:
                    rr, cc = np.clip(rr + drift[0], 0, 47), np.clip(cc + drift[1], 0, 95)
                maps[j, m] = map_coordinates(self.rnd.surface[sd, j], [rr, cc], order=1,
                                             mode="nearest")
        crack, ash_n, hot = maps
        edge = np.zeros(n)
        if self.shape == "flake":
            d_out = field(q[:, 0], q[:, 1], L / field.L0)
            edge = np.exp(-np.clip(-d_out, 0, None) / 0.003)
        # Ash spreads as the char burns away: a few % while flaming, most of it near burnout.
        if fr.phase == "flaming":
            ash_frac, char_frac = 0.03, 0.55 + 0.45 * np.clip(fr.glow, 0, 1)
        elif fr.phase == "glowing":
            ash_frac, char_frac = float(np.clip(0.12 + 1.1 * (0.8 - fr.glow), 0.12, 0.75)), 1.0
        else:
            ash_frac, char_frac = 0.8, 1.0
        ash = _smoothstep(ash_frac + 0.06, ash_frac - 0.06, ash_n) * (1 - crack)
        charred = np.clip(char_frac + 0.5 * crack, 0, 1)
        albedo = ((1 - charred)[:, None] * _BARK_ALBEDO + charred[:, None] * _CHAR_ALBEDO)
        albedo = (1 - ash)[:, None] * albedo + ash[:, None] * _ASH_ALBEDO
        lam = (np.clip(nrm @ fr.led_dirs.T, 0, None).mean(axis=1) if len(fr.led_dirs)
               else np.full(n, 0.5))
        light = 255.0 * fr.irr * (0.3 + 0.9 * lam)
        rad = albedo * light[:, None]
        if fr.L_f > 0:
            # The flame above lights the body's upper surfaces (flame light, ~1300 K soot).
            zeta = X[:, 2] - fr.p[2]
            up = np.clip(0.5 + 0.5 * nrm[:, 2], 0, 1)
            near = np.exp(-np.clip(fr.h_b - zeta, 0, None) / (0.6 * fr.h_b + 0.005))
            flame_rgb = blackbody_rgb(1300.0) / blackbody_rgb(1300.0)[1]
            rad += albedo * (fr.fl * 2.5 * 255.0 * up * near)[:, None] * flame_rgb
        if fr.phase != "burnout" and fr.glow > 1e-3:
            # Char at 800-1000 K: hotter in cracks and at thin edges; ash is cooler and hides it.
            T = (830.0 + 220.0 * np.clip(fr.glow, 0, 1) + 60.0 * crack + 45.0 * edge
                 + 40.0 * (hot - 0.5))
            T = T - 110.0 * ash
            eps_s = 0.9 * (1 - 0.8 * ash) * charred
            rad += eps_s[:, None] * blackbody_rgb(T)
        return rad.astype(np.float32)


def _occupied(X: np.ndarray, fr: _Frame) -> np.ndarray:
    """Whether points X (N, 3) can hold flame or smoke (a cheap bound: only these are shaded)."""
    zeta = X[:, 2] - fr.p[2]
    r = np.hypot(X[:, 0] - fr.p[0], X[:, 1] - fr.p[1])
    out = np.zeros(len(X), bool)
    if fr.L_f > 0:
        rb = float(fr.a_xy.max())
        out |= (zeta > -fr.h_b - 0.005) & (zeta < fr.L_f) & (r < 1.9 * rb + 0.15 * fr.L_f)
    if fr.tau_smoke > 0:
        dz = zeta - fr.smoke_z0
        dzp = np.clip(dz, 0, None)
        sig = np.sqrt(fr.smoke_sig0**2 + _WAKE_SPREAD * dzp)
        out |= ((dz > -0.25 * max(fr.L_f, 0.02)) & (dz < fr.smoke_len)
                & (r < 3.5 * sig + 0.12 * dzp + 0.002))
    return out


def _march(o: np.ndarray, d: np.ndarray, s_hit: np.ndarray, fr: _Frame, rnd: SootRandom,
           n_steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Ray-march the flame and smoke along rays o + s d (N, 3), split at the body hit s_hit (N,)
    (inf: none). Returns the light (N, 3) emitted or scattered in front of the body, the light
    behind it, the transmittance (N, 3) up to the body and the whole ray's transmittance.

    Each sample absorbs ``1 - exp(-sigma ds)`` of the light behind it (sigma per channel: soot
    absorbs ~ 1/lambda) and adds that fraction of its source: the soot's Planck radiance at
    its temperature, or the smoke's scattered LED light."""
    n = len(o)
    front = np.zeros((n, 3), np.float32)
    back = np.zeros((n, 3), np.float32)
    t_hit = np.ones((n, 3), np.float32)
    t_all = np.ones((n, 3), np.float32)
    if fr.L_f <= 0 and fr.tau_smoke <= 0:
        return front, back, t_hit, t_all
    s0, s1 = _ray_box(o, d, fr.box_lo, fr.box_hi)
    live = np.nonzero(s1 > s0)[0]
    if len(live) == 0:
        return front, back, t_hit, t_all
    # A coarse pass finds where along each ray flame or smoke can be; the fine samples span
    # only that stretch (plus a coarse step each side).
    n_c = 24
    kc = (np.arange(n_c) + 0.5) / n_c
    sc = s0[live, None] + (s1 - s0)[live, None] * kc[None, :]
    Xc = (o[live, None, :] + sc[..., None] * d[live, None, :]).reshape(-1, 3)
    occ_c = _occupied(Xc, fr).reshape(len(live), n_c)
    keep = occ_c.any(axis=1)
    live, sc, occ_c = live[keep], sc[keep], occ_c[keep]
    if len(live) == 0:
        return front, back, t_hit, t_all
    step_c = ((s1 - s0)[live] / n_c)
    first = np.argmax(occ_c, axis=1)
    last = n_c - 1 - np.argmax(occ_c[:, ::-1], axis=1)
    a = np.maximum(sc[np.arange(len(live)), first] - step_c, s0[live])
    b = np.minimum(sc[np.arange(len(live)), last] + step_c, s1[live])
    k = ((np.arange(n_steps) + 0.5) / n_steps).astype(np.float32)
    s = a[:, None] + (b - a)[:, None] * k[None, :]                 # (m, K)
    X = (o[live, None, :] + s[..., None] * d[live, None, :]).reshape(-1, 3)
    occ = _occupied(X, fr).reshape(len(live), n_steps)
    m = len(live)
    s0, s1 = np.zeros(n), np.zeros(n)
    s0[live], s1[live] = a, b
    idx = np.nonzero(occ.ravel())[0]
    Xi = X[idx]
    kf, T = _flame_field(Xi, fr, rnd)
    ks, axial, sig, off = _smoke_field(Xi, fr, rnd)
    J = np.zeros(len(idx), np.float32)
    lit = np.nonzero(ks > 0)[0]
    if len(lit):
        dd = d[live][idx[lit] // n_steps]
        J[lit] = fr.smoke_albedo * _smoke_light(dd, axial[lit], sig[lit], off[lit], fr)
    ext = kf + ks
    src_i = ks[:, None] * J[:, None] * np.ones(3, np.float32)
    hot = np.nonzero(kf > 0)[0]
    if len(hot):
        src_i[hot] += kf[hot, None] * blackbody_rgb(T[hot]).astype(np.float32)
    # Per channel the spectral factor scales absorption and emission alike: the source is
    # the absorption-weighted mean of the soot's and the smoke's.
    with np.errstate(invalid="ignore", divide="ignore"):
        src_i = np.where(ext[:, None] > 0, src_i / np.maximum(ext, 1e-12)[:, None], 0.0)
    ds = ((s1 - s0)[live] / n_steps).astype(np.float32)
    tau = np.zeros((m * n_steps, 3), np.float32)
    tau[idx] = ext[:, None] * _SOOT_W[None, :].astype(np.float32)
    tau = tau.reshape(m, n_steps, 3) * ds[:, None, None]
    src = np.zeros((m * n_steps, 3), np.float32)
    src[idx] = src_i
    absorb = 1.0 - np.exp(-tau)
    cum = np.exp(-(np.cumsum(tau, axis=1) - tau))                  # transmittance to sample
    light = cum * absorb * src.reshape(m, n_steps, 3)
    # Samples in front of the body (soft over one step, so the split does not alias).
    f = np.clip((s_hit[live, None] - s) / ds[:, None] + 0.5, 0, 1)[..., None]
    front[live] = (light * f).sum(axis=1)
    back[live] = (light * (1 - f)).sum(axis=1)
    t_hit[live] = np.exp(-(tau * f).sum(axis=1))
    t_all[live] = np.exp(-tau.sum(axis=1))
    return front, back, t_hit, t_all


# ---------------------------------------------------------------------------------------------
# The renderer
# ---------------------------------------------------------------------------------------------
class SootRenderer:
    """Draws the ``soot`` appearance into frames of one camera (used by
    :class:`~fbtrack.synth.appearance.BodyRenderer` for the ``soot`` flame model).

    Holds the camera's auto-exposure state: frames must be drawn in time order (as
    :func:`~fbtrack.synth.render.render_camera` does).
    """

    #: Auto-exposure: metering window (fraction of the width and height, centred), response
    #: time constant (s), and the gain's limits.
    AE_WINDOW = 0.2
    AE_TAU = 0.3
    AE_LIMITS = (0.55, 1.1)

    def __init__(self, body, settings, shape: str, seed: int) -> None:
        self.body, self.s = body, settings
        self.camera, self.scene, self.tunnel = body.camera, body.scene, body.tunnel
        self.rnd = SootRandom.from_seed(seed)
        self.tracer = _BodyTracer(shape, self.rnd)
        self.shape = shape
        w, h = self.camera.image_size
        self.size = (w, h)
        aw, ah = int(w * self.AE_WINDOW), int(h * self.AE_WINDOW)
        self.ae_box = ((w - aw) // 2, (h - ah) // 2, (w + aw) // 2, (h + ah) // 2)
        x0, y0, x1, y1 = self.ae_box
        amb = self.scene.ambient[y0:y1, x0:x1].astype(np.float64).mean()
        led = self.scene.led[y0:y1, x0:x1].astype(np.float64).mean()
        self.ae_ref = (amb, led)
        self.ae_gain = 1.0          # the exposure the next frame gets
        self.frame_gain = 1.0       # the exposure of the frame being drawn
        self.ae_time: float | None = None

    # -- rays ----------------------------------------------------------------------------------
    def _rays(self, uv: np.ndarray, vel: np.ndarray, face: str | None
              ) -> tuple[np.ndarray, np.ndarray]:
        """Origins and directions (N, 3) of the rays through distorted pixels uv (N, 2), each
        moved to its row's readout time (rolling shutter: the scene at t + dt is the scene at t
        seen from a camera moved by -vel dt), mirrored in ``face``'s window for a ghost."""
        cam = self.camera
        d = cam.ray(uv)
        h = self.size[1]
        dt = READOUT_TIME * (uv[:, 1] / h - 0.5)
        o = cam.centre[None, :] - dt[:, None] * vel[None, :]
        if face is not None:
            o = self.body._mirror(o, face)
            d = self.body._mirror_vec(d, face)
        return o, d

    def _px_box(self, pts: np.ndarray, pad: float) -> tuple[int, int, int, int] | None:
        uv = self.camera.project(pts)
        uv = uv[np.all(np.isfinite(uv), axis=1)]
        if len(uv) == 0:
            return None
        w, h = self.size
        x0, y0 = max(0, int(np.floor(uv[:, 0].min() - pad))), max(0, int(np.floor(
            uv[:, 1].min() - pad)))
        x1, y1 = min(w, int(np.ceil(uv[:, 0].max() + pad)) + 1), min(h, int(np.ceil(
            uv[:, 1].max() + pad)) + 1)
        if x1 <= x0 or y1 <= y0:
            return None
        return x0, y0, x1, y1

    def _render(self, fr: _Frame, box: tuple[int, int, int, int], vel: np.ndarray,
                face: str | None, block: int, body_ss: int
                ) -> tuple[np.ndarray, np.ndarray]:
        """Light (rh, rw, 3) BGR and background transmittance (rh, rw, 3) BGR on the pixel
        box: ``rendered = background * transmittance + light``."""
        import cv2

        x0, y0, x1, y1 = box
        rw, rh = x1 - x0, y1 - y0
        # The body at body_ss x body_ss rays per pixel, on the pixels its bounding sphere covers.
        rad = 0.5 * float(np.linalg.norm(fr.dims)) + 0.004
        cov = np.zeros((rh, rw), np.float32)
        s_hit = np.full((rh, rw), np.inf, np.float32)
        lb = np.zeros((rh, rw, 3), np.float32)
        centre = self.body._mirror(fr.p, face) if face is not None else fr.p
        k_px = self.camera.pixels_per_metre(centre)
        uvc = self.camera.project(centre[None])[0]
        if np.all(np.isfinite(uvc)):
            r_px = rad * k_px + 2 + abs(READOUT_TIME * float(np.linalg.norm(vel))) * k_px
            bx0, by0 = max(x0, int(uvc[0] - r_px)), max(y0, int(uvc[1] - r_px))
            bx1, by1 = min(x1, int(uvc[0] + r_px) + 1), min(y1, int(uvc[1] + r_px) + 1)
            if bx1 > bx0 and by1 > by0:
                n = body_ss
                sub = (np.arange(n) + 0.5) / n - 0.5
                cols = np.arange(bx0, bx1)[None, :, None, None] + sub[None, None, None, :]
                rows = np.arange(by0, by1)[:, None, None, None] + sub[None, None, :, None]
                U = np.broadcast_to(cols, (by1 - by0, bx1 - bx0, n, n)).ravel()
                V = np.broadcast_to(rows, (by1 - by0, bx1 - bx0, n, n)).ravel()
                o, d = self._rays(np.stack([U, V], axis=1), vel, face)
                sh, X = self.body_trace(o, d, fr)
                hit = np.isfinite(sh)
                col = np.zeros((len(sh), 3), np.float32)
                if hit.any():
                    col[hit] = self.tracer.shade(X[hit], d[hit], fr, self.s)
                shape4 = (by1 - by0, bx1 - bx0, n * n)
                hit4 = hit.reshape(shape4)
                cnt = hit4.sum(axis=2)
                cov[by0 - y0:by1 - y0, bx0 - x0:bx1 - x0] = cnt / (n * n)
                s4 = np.where(hit4, sh.reshape(shape4), 0.0).sum(axis=2)
                s_hit[by0 - y0:by1 - y0, bx0 - x0:bx1 - x0] = np.where(
                    cnt > 0, s4 / np.maximum(cnt, 1), np.inf)
                lb[by0 - y0:by1 - y0, bx0 - x0:bx1 - x0] = (
                    col.reshape(*shape4, 3).sum(axis=2) / np.maximum(cnt, 1)[..., None])
        # The volume on a coarser grid of rays (block x block pixels), split at the body.
        gw, gh = -(-rw // block), -(-rh // block)
        gu = x0 + (np.arange(gw) + 0.5) * block - 0.5
        gv = y0 + (np.arange(gh) + 0.5) * block - 0.5
        UU, VV = np.meshgrid(gu, gv)
        o, d = self._rays(np.stack([UU.ravel(), VV.ravel()], axis=1), vel, face)
        pad_s = np.full((gh * block, gw * block), np.inf, np.float32)
        pad_s[:rh, :rw] = s_hit
        sh_block = pad_s.reshape(gh, block, gw, block).min(axis=(1, 3)).ravel()
        n_steps = 32
        front, back, t_hit, t_all = _march(o, d, sh_block, fr, self.rnd, n_steps)

        def up(a: np.ndarray) -> np.ndarray:
            img = a.reshape(gh, gw, -1).astype(np.float32)
            if block > 1:
                img = cv2.resize(img, (gw * block, gh * block), interpolation=cv2.INTER_LINEAR)
            return img.reshape(gh * block, gw * block, -1)[:rh, :rw]

        F, B, TH, TA = up(front), up(back), up(t_hit), up(t_all)
        c3 = cov[..., None]
        light = F + c3 * TH * lb + (1 - c3) * B
        trans = (1 - c3) * TA
        return np.ascontiguousarray(light[..., ::-1]), np.ascontiguousarray(trans[..., ::-1])

    def body_trace(self, o: np.ndarray, d: np.ndarray, fr: _Frame
                   ) -> tuple[np.ndarray, np.ndarray]:
        """Hit distances (N,) and points (N, 3) of rays against the body."""
        return self.tracer.trace(o, d, fr)

    # -- frames --------------------------------------------------------------------------------

    def frame_scene(self, state: dict, t: float, light: float) -> _Frame:
        from fbtrack.synth.scene import led_irradiance

        p = np.asarray(state["position"], float)
        irr = float(led_irradiance(self.tunnel, p[None])[0]) * light + 0.03
        return _frame_scene(state, t, self.s, self.rnd, irr, self.body._led_dirs(p))

    def _pixel_box(self, fr: _Frame, vel: np.ndarray, face: str | None
                   ) -> tuple[int, int, int, int] | None:
        corners = np.array([[fr.box_lo[0] if i & 1 else fr.box_hi[0],
                             fr.box_lo[1] if i & 2 else fr.box_hi[1],
                             fr.box_lo[2] if i & 4 else fr.box_hi[2]] for i in range(8)])
        if face is not None:
            corners = self.body._mirror(corners, face)
        k_px = self.camera.pixels_per_metre(fr.p)
        blur = float(np.linalg.norm(vel)) * (self.s.exposure + READOUT_TIME) * k_px
        return self._px_box(corners, blur + 3)

    def _motion_blur(self, img: np.ndarray, vel: np.ndarray, fr: _Frame) -> np.ndarray:
        """Average of ``img`` (rh, rw, C) over the exposure: a line kernel along the body's image
        motion."""
        import cv2

        e = self.s.exposure
        a = self.camera.project(np.array([fr.p - 0.5 * e * vel, fr.p + 0.5 * e * vel]))
        if not np.all(np.isfinite(a)):
            return img
        du, dv = a[1] - a[0]
        ker = line_kernel(float(du), float(dv))
        if ker is None:
            return img
        out = cv2.filter2D(img, -1, ker, borderType=cv2.BORDER_REPLICATE)
        return out.reshape(img.shape)

    def _composite(self, frame: np.ndarray, box: tuple[int, int, int, int], light: np.ndarray,
                   trans: np.ndarray, mask: np.ndarray, weight: np.ndarray | None, gain: float
                   ) -> None:
        m3 = window_weights(mask, weight, gain, box)
        if m3 is None:
            return
        x0, y0, x1, y1 = box
        roi = frame[y0:y1, x0:x1].astype(np.float32)
        # The LEDs' reflected light was scaled by the exposure already (the whole frame);
        # the light drawn here is scaled by it now, before the sensor clips.
        out = roi * (1 - m3 * (1 - trans)) + m3 * self.frame_gain * light
        frame[y0:y1, x0:x1] = np.clip(out + 0.5, 0, 255).astype(np.uint8)

    def _update_exposure(self, t: float, light: float, added: float) -> None:
        """Centre-weighted auto-exposure: aims the metering window's mean at its level with the
        LEDs at gain 1 and no brand, following with time constant AE_TAU."""
        amb, led = self.ae_ref
        target = amb + led
        metered = amb + led * light + added
        want = float(np.clip(target / max(metered, 1e-6), *self.AE_LIMITS))
        # Before its first frame with the brand the camera ran at gain 1 (one frame earlier).
        dt = 1.0 / self.camera.fps if self.ae_time is None else max(t - self.ae_time, 0.0)
        self.ae_gain += (1.0 - np.exp(-dt / self.AE_TAU)) * (want - self.ae_gain)
        self.ae_time = t

    def draw(self, frame: np.ndarray, states: list[dict], times: np.ndarray, light: float,
             ghosts: bool = True) -> None:
        """Draw the body, flame, smoke (and their reflections) for the sub-frame ``states`` at
        ``times`` into ``frame`` (H, W, 3) uint8 BGR, in place, and apply the exposure."""
        import cv2

        st, t, vel = exposure_mid(states, times)
        fr = self.frame_scene(st, t, light)
        k_px = self.camera.pixels_per_metre(fr.p)
        # Rays ~5 mm apart for the volume, the body at 3 x 3 rays per pixel.
        block = int(np.clip(round(0.005 * k_px), 1, 6))
        body_ss = 3 if 0.05 * k_px < 60 else 2
        # Exposure of this frame (from the pictures up to the last one), on the whole frame.
        self.frame_gain = self.ae_gain
        if self.frame_gain != 1.0:
            cv2.convertScaleAbs(frame, dst=frame, alpha=float(self.frame_gain))
        rendered = []
        box = self._pixel_box(fr, vel, None)
        if box is not None:
            lt, tr = self._render(fr, box, vel, None, block, body_ss)
            lt, tr = self._motion_blur(lt, vel, fr), self._motion_blur(tr, vel, fr)
            rendered.append((box, lt, tr))
        if ghosts and self.s.ghost_gain > 0:
            for face in self.body.mirrors:
                gbox = self._pixel_box(fr, vel, face)
                if gbox is None:
                    continue
                x0, y0, x1, y1 = gbox
                if not self.body.window_masks[face][y0:y1, x0:x1].any():
                    continue
                lt, tr = self._render(fr, gbox, vel, face, 2 * block, 1)
                self._composite(frame, gbox, self._motion_blur(lt, vel, fr),
                                self._motion_blur(tr, vel, fr), self.body.window_masks[face],
                                self.scene.reflectance, self.s.ghost_gain)
        added = 0.0
        for box, lt, tr in rendered:
            self._composite(frame, box, lt, tr, self.scene.aperture, None, 1.0)
            added += self._metered_excess(box, lt, tr)
        self._update_exposure(t, light, added)

    def _metered_excess(self, box: tuple[int, int, int, int], light: np.ndarray,
                        trans: np.ndarray) -> float:
        """What the brand adds (DN) to the metering window's mean (clipped as recorded)."""
        ax0, ay0, ax1, ay1 = self.ae_box
        x0, y0, x1, y1 = box
        ix0, iy0, ix1, iy1 = max(ax0, x0), max(ay0, y0), min(ax1, x1), min(ay1, y1)
        if ix1 <= ix0 or iy1 <= iy0:
            return 0.0
        sl = (slice(iy0 - y0, iy1 - y0), slice(ix0 - x0, ix1 - x0))
        bg = (self.scene.ambient[iy0:iy1, ix0:ix1].astype(np.float32)
              + self.scene.led[iy0:iy1, ix0:ix1].astype(np.float32))
        seen = np.clip(bg * trans[sl] + light[sl], 0, 255)
        area = (ax1 - ax0) * (ay1 - ay0)
        return float((seen - bg).mean(axis=2).sum() / area)

    # -- embers --------------------------------------------------------------------------------
    def draw_embers(self, frame: np.ndarray, embers: list, times: np.ndarray) -> None:
        """Draw the embers alive during the exposure (sub-frame ``times``) as motion streaks of
        incandescent particles (Planck colour at 850-1200 K, cooling as they fade)."""
        if self.s.ember_gain <= 0 or not embers:
            return
        cam = self.camera
        times = np.asarray(times, float)
        t = float(times.mean())
        e = self.s.exposure
        h = self.size[1]
        aperture = self.scene.aperture
        for ember in embers:
            et = np.asarray(ember.times, float)
            if len(et) < 2 or t + 0.5 * e < et[0] or t - 0.5 * e > et[-1]:
                continue
            ta, tb = max(t - 0.5 * e, et[0]), min(t + 0.5 * e, et[-1])
            tt = np.array([ta, tb])
            pos = np.stack([np.interp(tt, et, ember.positions[:, i]) for i in range(3)], 1)
            uv = cam.project(pos)
            if not np.all(np.isfinite(uv)):
                continue
            # Rolling shutter: each end seen at its row's time.
            vel = (pos[1] - pos[0]) / max(tb - ta, 1e-6)
            for j in range(2):
                dt = READOUT_TIME * (uv[j, 1] / h - 0.5)
                uv[j] = cam.project((pos[j] + vel * dt)[None])[0]
            if not np.all(np.isfinite(uv)):
                continue
            depth = float(cam.depth(pos.mean(axis=0)[None])[0])
            if depth <= 0:
                continue
            b = float(np.interp(0.5 * (ta + tb), et, ember.brightness))
            T = 850.0 + 350.0 * np.clip(b, 0, 1)
            d_px = float(ember.size) * cam.pixels_per_metre(pos.mean(axis=0))
            # Energy over the exposure: the particle's disc times its share of the exposure.
            energy = (0.9 * blackbody_rgb(T) * np.pi * 0.25 * d_px**2 * (tb - ta) / e
                      * self.s.ember_gain)
            self._streak(frame, uv[0], uv[1], max(0.5 * d_px, 0.6), energy[::-1], aperture)

    def _streak(self, frame: np.ndarray, a: np.ndarray, b: np.ndarray, sigma: float,
                energy: np.ndarray, mask: np.ndarray) -> None:
        """Add a segment a -> b (px) of total ``energy`` (3,) BGR DN px^2 blurred by ``sigma``."""
        hgt, wid = frame.shape[:2]
        pad = 3 * sigma + 1
        x0, y0 = max(0, int(np.floor(min(a[0], b[0]) - pad))), max(0, int(np.floor(
            min(a[1], b[1]) - pad)))
        x1, y1 = min(wid, int(np.ceil(max(a[0], b[0]) + pad)) + 1), min(hgt, int(np.ceil(
            max(a[1], b[1]) + pad)) + 1)
        if x1 <= x0 or y1 <= y0:
            return
        yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
        ab = b - a
        ll = float(ab @ ab)
        f = (np.clip(((xx - a[0]) * ab[0] + (yy - a[1]) * ab[1]) / ll, 0, 1) if ll > 1e-9
             else np.zeros_like(xx))
        dx, dy = xx - (a[0] + f * ab[0]), yy - (a[1] + f * ab[1])
        prof = np.exp(-0.5 * (dx * dx + dy * dy) / sigma**2)
        total = float(prof.sum())
        if total <= 0:
            return
        add = (prof / total)[..., None] * energy[None, None, :].astype(np.float32)
        add *= mask[y0:y1, x0:x1, None] * np.float32(self.frame_gain)
        roi = frame[y0:y1, x0:x1].astype(np.float32) + add
        frame[y0:y1, x0:x1] = np.clip(roi + 0.5, 0, 255).astype(np.uint8)
