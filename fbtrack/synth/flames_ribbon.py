"""The ``ribbon`` appearance (HELD OUT of all detector and estimator tuning, issue 12): a long,
thin, twisted stringybark strip with laminar edge flames, a smouldering front that travels
along it, fibres shed as sparks, and a different camera (sensor response and codec).

Written from physical descriptions of burning eucalypt ribbon/stringybark (physics.md
sections 4-6; Hall et al. 2015, Ellis 2013; laminar diffusion-flame structure from the
combustion literature), not from what the detector assumes. Tunnel frame, m, s, K; the air
flows up (+z), so flame gases and sparks go *downstream*, up.

- **Body** (:func:`fbtrack.synth.body_shapes.strip_surface`): a strip 4-8 times longer than
  wide, 2-4 mm thick, twisted 90-180 degrees end to end, S-curved and bowed, cupped across
  its width and frayed at its ends; drawn as a closed shell of small quads (both faces, edges
  and ends), back faces culled, far to near. Fibrous: the albedo and the char's temperature
  vary in stripes along the grain (across the width, not along the length).
- **Flame**: a laminar-ish diffusion flame anchored along the strip's burning edges (both long
  edges and the torn end), standing off a few mm and trailing downstream (+z) with the air.
  Its base is the blue reaction zone (CH* 431 nm and C2* Swan-band chemiluminescence, a few mm
  before soot forms); above it luminous soot at 1550 K cooling to ~1330 K at the tip
  (Planck's law, soot emissivity ~ 1/lambda), so yellow-white low, orange at the tip. Flame
  length follows the burning rate (the state's flame level; Burke-Schumann: a laminar flame's
  length scales with its fuel flow). The edges are split into segments that go out and
  re-light intermittently (more of them out as the burning rate falls: partial extinction),
  with the flame base lifting off before a segment goes out. The burning zone travels along
  the strip with the pyrolysis front; a re-flaming interval (the burning law's ``reflame``)
  relights the edges at the smouldering front.
- **Glowing**: char at 800-1100 K, hottest in a smouldering front that travels along the
  strip as the char is consumed (from the ignited end), brighter at the thin edges and along
  fibre cracks; grey-white ash behind the front (little emission), black char ahead of it.
- **Embers**: the flight's shed embers (:attr:`Flight.embers`) drawn as glowing fibres (thin,
  a few mm long, tumbling), incandescent at 900-1200 K and cooling as they fade, smeared over
  the exposure.
- **Camera** (:class:`RibbonSensor`): another sensor and lens: its own colour filters (a
  weaker IR cut: redder glow), white-balanced to 5000 K, a tone curve (lifted shadows, soft
  shoulder, a black pedestal), residual vignetting (cos^4 of the field angle, 60 %
  corrected), fixed-pattern noise (per-pixel gain and offset, column offsets) and a few hot
  pixels; a global shutter (motion blur as a line kernel along the body's image motion); x264
  at another preset and quality (see :func:`fbtrack.synth.appearance.appearance_for_preset`).

Reflections in the side windows are drawn from the mirrored geometry, as for the other looks.
The truth is untouched: ``truth/<camera>.csv`` u, v are the strip's centroid projected.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from fbtrack.synth.body_shapes import strip_surface
from fbtrack.synth.flames_soot import ember_samples, exposure_mid, window_weights
from fbtrack.synth.mesh_layers import MeshStyle, mesh_layers, splat
from fbtrack.synth.spectral import SpectralCamera

__all__ = [
    "RIBBON_LUX",
    "RibbonRandom",
    "RibbonRenderer",
    "RibbonSensor",
    "chemiluminescence_rgb",
    "front_positions",
    "ribbon_blackbody_rgb",
    "ribbon_camera_response",
    "ribbon_soot_rgb",
    "tone_curve",
]

# ---------------------------------------------------------------------------------------------
# Radiometry of the ribbon's camera
# ---------------------------------------------------------------------------------------------
_LAMBDA_NM = np.arange(380.0, 801.0, 2.0)
#: Illuminance (lux) of the LEDs on a surface at LED irradiance 1 that reads 255 (the
#: exposure), and the white balance (K).
RIBBON_LUX = 75.0
RIBBON_WB = 5000.0
#: The strip's drawing: the flame's blur 4 mm far from the body, 1.5 mm at its base (laminar
#: sheets), a supersampled box of at most 1200 samples a side.
_MESH_STYLE = MeshStyle(sig_hi_m=0.004, sig_low_m=0.0015, sample_budget=1200)


def ribbon_camera_response(lambda_nm: np.ndarray = _LAMBDA_NM) -> np.ndarray:
    """Relative spectral sensitivities (3, n) (R, G, B) of the ribbon's camera: colour filters
    R 600 +- 45 nm with a long-pass shoulder, G 530 +- 42 nm, B 462 +- 26 nm, behind a weak
    IR-cut filter (50 % at 690 nm: more deep red reaches R than in the soot look's camera)."""
    lam = np.asarray(lambda_nm, float)
    ir_cut = 1.0 / (1.0 + np.exp((lam - 690.0) / 14.0))
    r = np.exp(-0.5 * ((lam - 600.0) / 45.0) ** 2) + 0.8 / (1.0 + np.exp(-(lam - 620.0) / 15.0))
    g = np.exp(-0.5 * ((lam - 530.0) / 42.0) ** 2)
    b = np.exp(-0.5 * ((lam - 462.0) / 26.0) ** 2)
    return np.stack([r, g, b]) * ir_cut


#: The ribbon's camera as seen by light (white-balanced to RIBBON_WB: a white surface lit by
#: the LEDs at irradiance 1 reads 255 in every channel); soot emissivity ~ 1/lambda (Rayleigh
#: absorption of small aggregates), relative to 550 nm.
_CAMERA = SpectralCamera(ribbon_camera_response, RIBBON_LUX, RIBBON_WB, 1.0, _LAMBDA_NM)


def ribbon_blackbody_rgb(T: np.ndarray | float) -> np.ndarray:
    """Pixel value (..., 3) RGB of a blackbody at T (...) K through the ribbon's camera."""
    return _CAMERA.blackbody_rgb(T)


def ribbon_soot_rgb(T: np.ndarray | float) -> np.ndarray:
    """Pixel value (..., 3) RGB of soot (emissivity ~ 1/lambda, 1 at 550 nm) at T (...) K."""
    return _CAMERA.soot_rgb(T)


#: Chemiluminescence of a hydrocarbon flame's reaction zone: (centre nm, FWHM nm, relative
#: peak): CH* A-X at 431 nm, C2* Swan bands (dv = +1, 0, -1) at 474, 516, 564 nm.
CHEMILUMINESCENCE_LINES = ((431.4, 4.0, 0.8), (473.7, 4.0, 0.35), (516.5, 4.0, 1.0),
                           (563.5, 4.0, 0.25))


@lru_cache(maxsize=1)
def chemiluminescence_rgb() -> np.ndarray:
    """Colour (3,) RGB of the blue flame base's emission bands through the ribbon's camera,
    normalised to its largest channel (blue)."""
    return _CAMERA.bands_rgb(CHEMILUMINESCENCE_LINES)


# ---------------------------------------------------------------------------------------------
# The camera: tone curve, vignetting, fixed-pattern noise, hot pixels
# ---------------------------------------------------------------------------------------------
def tone_curve(x: np.ndarray, gamma: float = 0.9, knee: float = 1.5,
               pedestal: float = 5.0) -> np.ndarray:
    """The ribbon camera's tone curve: 8-bit values x (...) -> ``pedestal + (255 - pedestal)
    f(x / 255)`` with ``f(y) = (1 + knee) y^gamma / (y^gamma + knee)`` (lifted shadows, a soft
    shoulder; f(0) = 0, f(1) = 1, increasing)."""
    y = np.clip(np.asarray(x, float) / 255.0, 0.0, 1.0) ** gamma
    return pedestal + (255.0 - pedestal) * (1.0 + knee) * y / (y + knee)


class RibbonSensor:
    """The ribbon camera's sensor and processing, applied to each whole frame (H, W, 3) BGR
    before the twin's temporal noise: ``LUT(frame * gain + offset)``.

    ``gain`` (H, W, 3): residual vignetting (``cos^4`` of the field angle, 60 % corrected by the
    camera's lens shading) times a per-pixel gain (PRNU, 1 % 1-sigma); ``offset``: per-pixel
    dark offsets (DSNU, 0.7 DN) plus per-column offsets (0.8 DN), and a few hot pixels (about
    25 per megapixel, 40-220 DN in one colour, spilling a quarter into their 4 neighbours as
    the demosaic does); the LUT is :func:`tone_curve`. Fixed per camera (its name and the
    seed).
    """

    VIGNETTE_RESIDUAL = 0.4
    HOT_PER_MPX = 25.0

    def __init__(self, camera, seed: int = 0) -> None:
        import cv2

        w, h = camera.image_size
        rng = np.random.default_rng([int(seed), zlib.crc32(camera.name.encode()), 5150])
        # Field angle on a coarse grid (rays are not cheap at full resolution), then resized.
        gw, gh = max(2, w // 16), max(2, h // 16)
        uu, vv = np.meshgrid(np.linspace(0, w - 1, gw), np.linspace(0, h - 1, gh))
        rays = camera.ray(np.stack([uu.ravel(), vv.ravel()], axis=1))
        axis = camera.ray(np.array([[camera.K[0, 2], camera.K[1, 2]]]))[0]
        cos = np.clip(rays @ axis / np.linalg.norm(rays, axis=1), 0.05, 1.0).reshape(gh, gw)
        vig = cv2.resize((cos**4) ** self.VIGNETTE_RESIDUAL, (w, h),
                         interpolation=cv2.INTER_LINEAR).astype(np.float32)
        gain = vig[..., None] * (1.0 + 0.01 * rng.standard_normal((h, w, 3)))
        self.gain = np.clip(np.rint(255.0 * gain), 0, 255).astype(np.uint8)
        off = 0.7 * rng.standard_normal((h, w, 3)) + 0.8 * rng.standard_normal((1, w, 1))
        n_hot = max(3, int(round(self.HOT_PER_MPX * w * h / 1e6)))
        rows, cols = rng.integers(1, h - 1, n_hot), rng.integers(1, w - 1, n_hot)
        chans = rng.integers(0, 3, n_hot)
        level = rng.uniform(40.0, 220.0, n_hot)
        for r, c, k, lv in zip(rows, cols, chans, level, strict=True):
            off[r, c, k] += lv
            for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                off[r + dr, c + dc, k] += 0.25 * lv
        self.hot_pixels = np.stack([rows, cols, chans], axis=1)
        off = np.rint(off)
        self.pos = np.clip(off, 0, 255).astype(np.uint8)
        self.neg = np.clip(-off, 0, 255).astype(np.uint8)
        self.lut = np.clip(np.rint(tone_curve(np.arange(256.0))), 0, 255).astype(np.uint8)

    def apply(self, frame: np.ndarray) -> np.ndarray:
        """Apply gain, offsets and the tone curve to ``frame`` (H, W, 3) uint8 in place."""
        import cv2

        cv2.multiply(frame, self.gain, dst=frame, scale=1.0 / 255.0)
        cv2.add(frame, self.pos, dst=frame)
        cv2.subtract(frame, self.neg, dst=frame)
        cv2.LUT(frame, self.lut, dst=frame)
        return frame


# ---------------------------------------------------------------------------------------------
# Random details of one brand
# ---------------------------------------------------------------------------------------------
#: Flame segments per long edge (each goes out and re-lights on its own), and the time step
#: (s) and length of the tables of their slow noises.
N_SEGMENTS = 6
_KNOT_DT = 0.12
_N_KNOTS = 4096


@dataclass(frozen=True)
class RibbonRandom:
    """Random details of one brand's look (fixed by the scene's seed, so that every camera sees
    the same brand): the edge segments' extinction noise (2 N_SEGMENTS + 1, _N_KNOTS) and flame
    length noise (same shape), uniform on [0, 1] at knots _KNOT_DT apart; the flame's sway
    frequency (Hz) and phases; the fibres' stripes across the width (n_w,) and along the grain
    (n_l,), uniform on [0, 1]."""

    extinction: np.ndarray
    length: np.ndarray
    sway_freq: float
    sway_phase: np.ndarray
    fibre_w: np.ndarray
    fibre_s: np.ndarray
    tear: np.ndarray

    @staticmethod
    def from_seed(seed: int, n_l: int, n_w: int) -> RibbonRandom:
        rng = np.random.default_rng([int(seed), 6061])
        k = 2 * N_SEGMENTS + 1
        return RibbonRandom(rng.uniform(0, 1, (k, _N_KNOTS)), rng.uniform(0, 1, (k, _N_KNOTS)),
                            float(rng.uniform(8.0, 12.0)), rng.uniform(0, 2 * np.pi, k),
                            rng.uniform(0, 1, n_w), rng.uniform(0, 1, n_l),
                            rng.uniform(0, 1, 512))


def _knots(table: np.ndarray, t: float) -> np.ndarray:
    """Smoothly interpolated value (K,) of knot tables (K, n) at time t s."""
    x = t / _KNOT_DT
    i = int(np.floor(x))
    f = x - i
    f = f * f * (3 - 2 * f)
    n = table.shape[1]
    return (1 - f) * table[:, i % n] + f * table[:, (i + 1) % n]


def _smoothstep(e0: float | np.ndarray, e1: float | np.ndarray, x: np.ndarray) -> np.ndarray:
    s = np.clip((np.asarray(x, float) - e0) / (np.asarray(e1, float) - e0), 0.0, 1.0)
    return s * s * (3 - 2 * s)


def front_positions(glow: float, phase: str, reflaming: bool = False) -> tuple[float, float]:
    """Where along the strip (s in [-1, 1], ignited at s = -1) the burning is: (pyrolysis
    front, smouldering front); ``reflaming``: a flaming state after the brand has glowed (the
    burning law's re-flaming interval).

    The burning law's glow level tracks the char (:func:`fbtrack.synth.burning.glow_intensity`:
    ``0.2 + 0.6 progress`` while flaming, ``0.25 + 0.55 q^0.7`` while glowing, q the char left),
    so the fronts follow it: the pyrolysis front runs from -0.4 (the operator lit the end
    before insertion) to the far end at flame-out; the smouldering front from the ignited end
    to the far end as the char burns away (-1.2: nothing smoulders yet).
    """
    g = float(glow)
    if phase == "burnout":
        return 1.0, 1.2
    if phase == "flaming" and not reflaming:
        p = float(np.clip((g - 0.2) / 0.6, 0.0, 1.0))
        return -0.4 + 1.4 * p, -1.2
    q = float(np.clip((g - 0.25) / 0.55, 0.0, 1.0)) ** (1 / 0.7)
    return 1.0, -1.15 + 2.3 * (1.0 - q)


# ---------------------------------------------------------------------------------------------
# The renderer
# ---------------------------------------------------------------------------------------------
_BARK_ALBEDO = np.array([0.30, 0.20, 0.12])     # fibrous stringybark, reddish brown (RGB)
_CHAR_ALBEDO = np.array([0.05, 0.045, 0.04])
_ASH_ALBEDO = np.array([0.62, 0.61, 0.58])      # grey-white
#: Blue-zone radiance (8-bit units, face-on) at full flame, and the soot's emissivity scale.
_BLUE_LEVEL = 140.0
_SOOT_EMISSIVITY = 0.012


@dataclass
class _Plan:
    """One frame's geometry in the tunnel frame (or mirrored)."""

    quads: np.ndarray        # (Q, 4, 3) corners
    normals: np.ndarray      # (Q, 3) outward
    rgb: np.ndarray          # (Q, 3) reflected light, RGB 8-bit units
    emit: np.ndarray         # (Q, 3) thermal emission, RGB
    flame_pts: np.ndarray    # (M, 3)
    flame_rgb: np.ndarray    # (M, 3) emitted power per sample, RGB (8-bit units x m^2)
    flame_low: np.ndarray    # (M,) bool: the base part (sharper)


class RibbonRenderer:
    """Draws the ``ribbon`` appearance into frames of one camera (used by
    :class:`~fbtrack.synth.appearance.BodyRenderer` for the ``ribbon`` flame model)."""

    N_FLAME = 22            # samples along each flamelet

    def __init__(self, body, settings, shape: str, seed: int) -> None:
        from fbtrack.synth.body_shapes import STRIP_N_LENGTH, STRIP_N_WIDTH

        self.body, self.s, self.shape = body, settings, shape
        self.camera, self.scene = body.camera, body.scene
        self.rnd = RibbonRandom.from_seed(seed, STRIP_N_LENGTH, STRIP_N_WIDTH)
        self._topology = _shell_topology(STRIP_N_LENGTH, STRIP_N_WIDTH)
        # Whether the brand has glowed yet: a flaming state after that is a re-flaming (frames
        # are drawn in time order, as render_camera does).
        self.glowed = False

    # -- the frame's scene ---------------------------------------------------------------------
    def plan(self, state: dict, t: float, light: float) -> _Plan:
        """The strip's quads with their light and emission, and the flame's samples, for the
        body at ``state`` at time t (LED gain ``light``)."""
        from fbtrack.synth.scene import led_irradiance

        p = np.asarray(state["position"], float)
        R = np.asarray(state["R"], float)
        dims = np.asarray(state["dims"], float)
        surf = strip_surface(dims)
        fl = float(state.get("flame", 0.0)) * self.s.flame_gain
        glow = float(state.get("glow", 0.0)) * self.s.glow_gain
        phase = str(state.get("phase", "burnout"))
        if phase == "glowing":
            self.glowed = True
        pyro, smoulder = front_positions(float(state.get("glow", 0.0)), phase,
                                         phase == "flaming" and self.glowed)
        topo = self._topology
        shell = surf.shell().reshape(-1, 3)
        corners = shell[topo.corners] @ R.T + p                       # (Q, 4, 3)
        normals = _quad_normals(surf, topo) @ R.T
        s_q, w_q = surf.s[topo.i], surf.w[topo.j]
        # Combustion state of each quad: 0 bark, 1 char, ash fraction; char temperature.
        edge = np.exp(-(1.0 - np.abs(w_q)) / 0.18) * (topo.kind != 1) + (topo.kind >= 2)
        edge = np.clip(edge, 0, 1)
        fib = self.rnd.fibre_w[topo.j] * 0.7 + 0.3 * self.rnd.fibre_s[topo.i]
        if phase == "burnout":
            char = np.ones(len(s_q))
            ash = _smoothstep(0.45, 0.3, fib) * 0.6 + 0.25
        else:
            # Char spreads behind the pyrolysis front (faster along the thin edges) and
            # everywhere once flaming is over; ash behind the smouldering front.
            char_front = pyro + 0.25 * edge
            char = _smoothstep(char_front + 0.15, char_front - 0.15, s_q)
            if smoulder > -1.19:                 # glowing, or re-flaming after it
                char = np.ones(len(s_q))
            ash = _smoothstep(smoulder - 0.1, smoulder - 0.45, s_q) * (0.5 + 0.5 * fib)
        albedo = ((1 - char)[:, None] * _BARK_ALBEDO * (0.75 + 0.5 * fib)[:, None]
                  + char[:, None] * _CHAR_ALBEDO)
        albedo = (1 - ash)[:, None] * albedo + ash[:, None] * _ASH_ALBEDO
        irr = float(led_irradiance(self.body.tunnel, p[None])[0]) * light + 0.03
        dirs = self.body._led_dirs(p)
        lam = (np.clip(normals @ dirs.T, 0, None).mean(axis=1) if len(dirs)
               else np.full(len(s_q), 0.5))
        rgb = albedo * (255.0 * irr * (0.3 + 0.9 * lam))[:, None]
        emit = np.zeros_like(rgb)
        if phase != "burnout" and glow > 1e-3:
            # The smouldering front: a band of hot char; ahead of it char barely glows, behind
            # it the ash hides and cools what is left. Thin edges and cracks run hotter.
            band = np.exp(-0.5 * ((s_q - smoulder) / 0.18) ** 2)
            behind_pyro = _smoothstep(pyro + 0.1, pyro - 0.4, s_q)
            T = (740.0 + 60.0 * glow + 200.0 * band * (0.6 + 0.4 * glow)
                 + 50.0 * edge * (0.4 + 0.6 * glow) + 40.0 * (fib - 0.5))
            if phase == "flaming":
                T = T + 60.0 * behind_pyro * edge
            T = T - 140.0 * ash
            eps = 0.9 * char * (1 - 0.75 * ash)
            emit = eps[:, None] * ribbon_blackbody_rgb(T)
        pts = np.zeros((0, 3))
        prgb = np.zeros((0, 3))
        low = np.zeros(0, bool)
        if fl > 1e-3 and self.s.flame_height > 0:
            pts, prgb, low = self._flame(surf, p, R, fl, pyro, smoulder, phase, t)
            # The flame lights the strip's faces near it (soot at ~1350 K).
            near = np.exp(-0.5 * ((s_q - _zone_centre(pyro, smoulder, phase)) / 0.6) ** 2)
            up = np.clip(0.4 + 0.6 * normals[:, 2], 0, 1)
            c = ribbon_soot_rgb(1350.0)
            rgb = rgb + albedo * (1.8 * fl * near * up)[:, None] * (255.0 * c / c[1])
        return _Plan(corners, normals, rgb, emit, pts, prgb, low)

    def _flame(self, surf, p: np.ndarray, R: np.ndarray, fl: float, pyro: float,
               smoulder: float, phase: str, t: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Flame samples (M, 3) tunnel frame, their emitted power (M, 3) RGB x m^2 and whether
        each is in the flame's base part."""
        rnd = self.rnd
        n_l, n_w = len(surf.s), len(surf.w)
        # Anchors: the two long edges, and the ignited end while the burning zone reaches it.
        mids = [surf.mid[:, 0], surf.mid[:, -1], surf.mid[0, :]]
        outs = [-surf.across[:, 0], surf.across[:, -1], -surf.along[0, :]]
        svals = [surf.s, surf.s, np.full(n_w, surf.s[0])]
        seg = [np.minimum((np.arange(n_l) * N_SEGMENTS) // n_l, N_SEGMENTS - 1),
               N_SEGMENTS + np.minimum((np.arange(n_l) * N_SEGMENTS) // n_l, N_SEGMENTS - 1),
               np.full(n_w, 2 * N_SEGMENTS)]
        anchor = np.concatenate(mids) @ R.T + p
        out = np.concatenate(outs) @ R.T
        s_a = np.concatenate(svals)
        segs = np.concatenate(seg)
        # The burning zone: behind the pyrolysis front (or round the smouldering front when a
        # glowing brand re-flames), fading at its ends.
        c = _zone_centre(pyro, smoulder, phase)
        half = 0.55 if phase == "flaming" and smoulder <= -1.19 else 0.35
        zone = _smoothstep(c - half - 0.35, c - half, s_a) * _smoothstep(c + half + 0.2,
                                                                         c + half, s_a)
        # Intermittent partial extinction: each segment is out while its slow noise is below a
        # threshold that rises as the burning rate falls; the base lifts off before it goes.
        noise = _knots(rnd.extinction, t)[segs]
        thr = 0.62 - 0.55 * min(fl, 1.0)
        on = _smoothstep(thr - 0.06, thr + 0.12, noise)
        lift = 0.008 * (1.0 - on) * (on > 0.02)
        length_noise = _knots(rnd.length, t)[segs]
        L0 = self.s.flame_height * (0.35 + 0.65 * min(fl, 1.0))
        L = L0 * zone * on * (0.7 + 0.6 * length_noise)
        keep = L > 0.004
        if not keep.any():
            return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, bool)
        anchor, out, L, lift, segs, zone = (anchor[keep], out[keep], L[keep], lift[keep],
                                            segs[keep], zone[keep])
        # Outward, horizontal: the flame stands off the edge and leans out a little.
        out_h = out.copy()
        out_h[:, 2] = 0.0
        out_h /= np.maximum(np.linalg.norm(out_h, axis=1, keepdims=True), 1e-9)
        n = self.N_FLAME
        u = (np.arange(n) + 0.5) / n                                    # 0 base .. 1 tip
        h = lift[:, None] + u[None, :] * L[:, None]                     # (A, n) height m
        # Laminar sway: a wave convected up at ~2.5 m/s, growing towards the tip.
        ph = (2 * np.pi * rnd.sway_freq * t - 2 * np.pi * h / 0.1
              + rnd.sway_phase[segs][:, None])
        sway = 0.06 * h * (h / np.maximum(L[:, None], 1e-3)) ** 0.5 * np.sin(ph)
        standoff = 0.002 + 0.08 * h
        side = np.cross(np.array([0.0, 0.0, 1.0]), out_h)
        pts = (anchor[:, None, :] + out_h[:, None, :] * standoff[..., None]
               + side[:, None, :] * sway[..., None]
               + np.array([0.0, 0.0, 1.0]) * h[..., None])
        # The blue reaction zone over the first ~4 mm; soot forms above it, peaks at mid
        # height and burns out towards the tip, cooling from 1550 K to ~1330 K.
        hb = h - lift[:, None]
        blue = np.exp(-hb / 0.004)
        soot = _smoothstep(0.003, 0.02, hb) * (1 - _smoothstep(0.55, 1.0, u))[None, :]
        # The tip tears into tongues: a convected pattern cuts it off in places.
        tear_idx = ((h - 2.5 * t) / 0.012).astype(int) % len(rnd.tear)
        tongues = 1 - u[None, :] ** 2 * (rnd.tear[tear_idx] < 0.4)
        T = 1550.0 - 220.0 * u[None, :] ** 1.2
        ds = L[:, None] / n                                             # m per sample
        spacing = 0.0025                                                # anchors ~2.5 mm apart
        area = ds * spacing * np.ones_like(h)
        strength = (0.5 + 0.5 * min(fl, 1.0)) * zone[:, None] ** 0.5
        p_soot = (_SOOT_EMISSIVITY * strength * soot * tongues)[..., None] * ribbon_soot_rgb(T)
        p_blue = (_BLUE_LEVEL * strength * blue)[..., None] * chemiluminescence_rgb()
        power = (p_soot + p_blue) * area[..., None]
        low = np.broadcast_to(u[None, :] < 0.3, h.shape)
        return pts.reshape(-1, 3), power.reshape(-1, 3), low.reshape(-1)

    # -- drawing -------------------------------------------------------------------------------
    def draw(self, frame: np.ndarray, states: list[dict], times: np.ndarray, light: float,
             ghosts: bool = True) -> None:
        """Draw the strip, its glow and flame (and their reflections) for the sub-frame
        ``states`` at ``times`` into ``frame`` (H, W, 3) uint8 BGR, in place."""
        st, t, vel = exposure_mid(states, times)
        plan = self.plan(st, t, light)
        if ghosts and self.s.ghost_gain > 0:
            for face in self.body.mirrors:
                self._render(frame, plan, st, vel, face, self.body.window_masks[face],
                             self.scene.reflectance, self.s.ghost_gain, 2)
        self._render(frame, plan, st, vel, None, self.scene.aperture, None, 1.0,
                     self.s.supersample)

    def render_layers(self, plan: _Plan, state: dict, vel: np.ndarray, face: str | None,
                      ss: int, frame_shape: tuple[int, int]
                      ) -> tuple[tuple[int, int, int, int], np.ndarray, np.ndarray,
                                 np.ndarray] | None:
        """The body's coverage (rh, rw), its reflected light and the emitted light (rh, rw, 3)
        BGR on a pixel box (x0, y0, x1, y1), motion-blurred; None when nothing is seen
        (:func:`~fbtrack.synth.mesh_layers.mesh_layers`). No back-face culling: every quad is
        drawn, far to near (painter's), since the quads' normals are the mid-surface's and a
        nearly edge-on quad of the twisted shell can still show a sliver of the silhouette."""
        mir = self.body._mirror
        quads = mir(plan.quads, face) if face is not None else plan.quads
        fpts = mir(plan.flame_pts, face) if face is not None else plan.flame_pts
        pos = mir(np.asarray(state["position"], float), face) if face is not None else \
            np.asarray(state["position"], float)
        return mesh_layers(self.camera, quads, fpts, pos, vel, self.s.exposure, plan.rgb,
                           plan.emit, plan.flame_rgb, plan.flame_low, ss, frame_shape,
                           _MESH_STYLE)

    def _render(self, frame: np.ndarray, plan: _Plan, state: dict, vel: np.ndarray,
                face: str | None, mask: np.ndarray, weight: np.ndarray | None, gain: float,
                ss: int) -> None:
        got = self.render_layers(plan, state, vel, face, ss, frame.shape[:2])
        if got is None:
            return
        (x0, y0, x1, y1), cov, refl, emit = got
        m3 = window_weights(mask, weight, gain, (x0, y0, x1, y1))
        if m3 is None:
            return
        roi = frame[y0:y1, x0:x1].astype(np.float32)
        out = roi * (1 - m3 * cov[..., None]) + m3 * (refl + emit)
        frame[y0:y1, x0:x1] = np.clip(out + 0.5, 0, 255).astype(np.uint8)

    # -- embers --------------------------------------------------------------------------------
    def draw_embers(self, frame: np.ndarray, embers: list, times: np.ndarray) -> None:
        """Draw the embers alive during the exposure as glowing fibres: a fibre 1.5-3 times the
        ember's size long and 0.6 mm thick, tumbling at 15-40 rad/s, at 900-1200 K cooling as it
        fades, smeared over the exposure (energy conserved)."""
        import cv2

        if self.s.ember_gain <= 0 or not embers:
            return
        cam = self.camera
        times = np.asarray(times, float)
        t = float(times.mean())
        e = self.s.exposure
        h, w = frame.shape[:2]
        sub = t + e * (np.arange(8) + 0.5) / 8 - 0.5 * e
        along = np.linspace(-0.5, 0.5, 7)
        for n_e, ember in enumerate(embers):
            got = ember_samples(ember, sub)
            if got is None:
                continue
            et, alive, ts, pos, b = got
            r = np.random.default_rng([n_e, 77])
            length = float(ember.size) * r.uniform(1.5, 3.0)
            axis0 = r.normal(size=3)
            spin = r.normal(size=3)
            spin = spin / np.linalg.norm(spin) * r.uniform(15, 40)
            pts = []
            for tt, pp in zip(ts, pos, strict=True):
                ang = spin * (tt - et[0])
                ax = _rotate(axis0 / np.linalg.norm(axis0), ang)
                pts.append(pp + np.outer(along * length, ax))
            pts = np.concatenate(pts)
            uv = cam.project(pts)
            okp = np.all(np.isfinite(uv), axis=1)
            if not okp.any():
                continue
            T = 900.0 + 300.0 * np.clip(b, 0, 1)
            k_px = cam.pixels_per_metre(pos.mean(axis=0))
            # Power: radiance x the fibre's projected area, spread over the samples drawn;
            # its share of the exposure it was alive.
            energy = (0.9 * ribbon_blackbody_rgb(T) * length * 0.0006 * k_px * k_px
                      * self.s.ember_gain * alive.mean())[::-1]
            per = energy / okp.sum()
            uvk = uv[okp]
            x0, y0 = max(0, int(uvk[:, 0].min()) - 4), max(0, int(uvk[:, 1].min()) - 4)
            x1, y1 = min(w, int(uvk[:, 0].max()) + 5), min(h, int(uvk[:, 1].max()) + 5)
            if x1 <= x0 or y1 <= y0:
                continue
            canvas = splat(uvk - [x0, y0], np.tile(per, (len(uvk), 1)), x1 - x0, y1 - y0)
            canvas = cv2.GaussianBlur(canvas, (0, 0), 0.6)
            canvas *= self.scene.aperture[y0:y1, x0:x1, None]
            roi = frame[y0:y1, x0:x1].astype(np.float32) + canvas
            frame[y0:y1, x0:x1] = np.clip(roi + 0.5, 0, 255).astype(np.uint8)


def _zone_centre(pyro: float, smoulder: float, phase: str) -> float:
    """Centre (s) of the flaming zone: behind the pyrolysis front during the first flaming, at
    the smouldering front when a glowing brand re-flames."""
    if phase == "flaming" and smoulder > -1.19:
        return smoulder
    return pyro - 0.5


@dataclass(frozen=True)
class _Topology:
    corners: np.ndarray     # (Q, 4) indices into the shell's points (2 * n_l * n_w)
    i: np.ndarray           # (Q,) index along the length of the quad's first corner
    j: np.ndarray           # (Q,) index across the width
    kind: np.ndarray        # (Q,) 0 upper face, 1 lower face, 2 long edge, 3 end


@lru_cache(maxsize=4)
def _shell_topology(n_l: int, n_w: int) -> _Topology:
    """The quads of the strip's closed shell: both faces, both long edges, both ends."""
    def v(side: int, i, j):
        return side * n_l * n_w + np.asarray(i) * n_w + np.asarray(j)

    quads, ii, jj, kind = [], [], [], []
    I, J = np.meshgrid(np.arange(n_l - 1), np.arange(n_w - 1), indexing="ij")
    I, J = I.ravel(), J.ravel()
    for side in (0, 1):
        quads.append(np.stack([v(side, I, J), v(side, I + 1, J), v(side, I + 1, J + 1),
                               v(side, I, J + 1)], axis=1))
        ii.append(I)
        jj.append(J)
        kind.append(np.full(len(I), side))
    Il = np.arange(n_l - 1)
    for j in (0, n_w - 1):
        quads.append(np.stack([v(0, Il, j), v(0, Il + 1, j), v(1, Il + 1, j), v(1, Il, j)], 1))
        ii.append(Il)
        jj.append(np.full(len(Il), j))
        kind.append(np.full(len(Il), 2))
    Jw = np.arange(n_w - 1)
    for i in (0, n_l - 1):
        quads.append(np.stack([v(0, i, Jw), v(0, i, Jw + 1), v(1, i, Jw + 1), v(1, i, Jw)], 1))
        ii.append(np.full(len(Jw), i))
        jj.append(Jw)
        kind.append(np.full(len(Jw), 3))
    return _Topology(np.concatenate(quads), np.concatenate(ii), np.concatenate(jj),
                     np.concatenate(kind))


def _quad_normals(surf, topo: _Topology) -> np.ndarray:
    """Outward normals (Q, 3) in the body frame of the shell's quads."""
    i, j = topo.i, topo.j
    n_l, n_w = len(surf.s), len(surf.w)
    ic, jc = np.minimum(i + 1, n_l - 1), np.minimum(j + 1, n_w - 1)
    nrm = 0.25 * (surf.normal[i, j] + surf.normal[ic, j] + surf.normal[ic, jc]
                  + surf.normal[i, jc])
    out = np.where((topo.kind == 1)[:, None], -nrm, nrm)
    edge = topo.kind == 2
    sgn = np.where(j == 0, -1.0, 1.0)[:, None]
    out = np.where(edge[:, None], sgn * 0.5 * (surf.across[i, j] + surf.across[ic, j]), out)
    end = topo.kind == 3
    sgn = np.where(i == 0, -1.0, 1.0)[:, None]
    out = np.where(end[:, None], sgn * 0.5 * (surf.along[i, j] + surf.along[i, jc]), out)
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)


def _rotate(v: np.ndarray, rotvec: np.ndarray) -> np.ndarray:
    """Rotate v (3,) by the rotation vector ``rotvec`` (3,) rad (Rodrigues)."""
    th = float(np.linalg.norm(rotvec))
    if th < 1e-12:
        return v
    k = rotvec / th
    return v * np.cos(th) + np.cross(k, v) * np.sin(th) + k * (k @ v) * (1 - np.cos(th))
