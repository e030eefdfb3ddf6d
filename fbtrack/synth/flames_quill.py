"""The ``quill`` appearance (HELD OUT of all detector and estimator tuning): a curled bark quill
(a partly rolled hollow tube of bark) with a wake-stabilised, puffing flame, alligator-cracked
glowing char, spinning char platelets as sparks, and a different camera (lens glare, sensor
blooming, lateral chromatic aberration, a Bayer mosaic and demosaic, its own white balance and
gamma, and another x264 setting).

Written from physical descriptions of burning bark and of real cameras (physics.md sections
4-6; bluff-body flame stabilisation and wood-char combustion from the combustion literature;
lens and sensor behaviour from imaging practice), never from what the detector assumes.
Tunnel frame, m, s, K; the air flows up (+z), so flame gases and sparks go *downstream*, up.

- **Body** (:func:`fbtrack.synth.body_shapes.quill_surface`): bark rolled 250-340 degrees into
  a hollow, slightly spiral, elliptical tube along body x, tapering, its axis bowed, its lips
  and ends torn; 2.5-4.5 mm thick. Outer face grey-tan, inner face (the former inner bark)
  salmon-brown; both char, then ash. Drawn as a closed shell of quads (outer and inner faces,
  lips, ends), back faces culled, far to near: the inside shows through the slit and the ends.
- **Flame** (wake-stabilised): at the brand's Reynolds number (~2e4) a flame cannot hold on the
  windward face (the stagnation flow blows it off); it sits in the recirculation zone behind
  the body, i.e. *above* it, filling a bubble about as wide as the body, and trails downstream
  as a wake flame. The heat release damps the Karman shedding, and the wake flame *puffs*
  instead (5-15 Hz, random per brand, random phase): the flame lengthens and pinches off a
  pocket of burning gas that is carried up at the wake's speed and burns out within ~40 ms
  (smeared along the flow by the exposure). Sometimes the flame wraps the body's sides (a
  boundary-layer flame after separation); at a low burning rate it lifts off the body (a gap
  below its base). Transient flashes: pockets of pyrolysis gas released as the char cracks
  (Poisson, about one per second while flaming, rarely while glowing, 40-150 ms) lengthen and
  brighten it. Soot colours from Planck's law at 1650 K (base) cooling to 1250 K (tip) and the
  Hottel-Broughton soot emissivity ~ lambda^-1.39, through this camera's own channels.
- **Glowing**: char at 700-850 K in cells of an "alligator" crack network (cells elongated
  along the grain, ~12 x 7 mm); the cracks, where oxygen reaches fresh char and the crack
  walls radiate as cavities, run ~250-300 K hotter; the windward (upstream-facing) faces are hotter
  (mass transfer peaks at the front stagnation point) and the leeward faces flicker with the
  wake at a few Hz; the quill's inner face is hotter again (it sees its own glowing surface).
  Ash greys the cells as the char is consumed.
- **Sparks**: the flight's shed embers drawn as small flat char platelets spinning at
  120-400 rad/s: a platelet's projected area (and so its light) beats at twice its spin
  rate, so its streak over the exposure is beaded; 950-1150 K, cooling as it fades.
- **Camera** (:class:`QuillSensor`, and the glare in :meth:`QuillRenderer.draw`): veiling glare
  of the lens (a three-Gaussian halo, 5.7 % of the light spread over up to ~2 degrees, in all
  directions: below the brand too) and charge blooming of the sensor (the light above full
  well spills into neighbouring pixels) computed from the brand's *unclipped* light; lateral
  chromatic aberration (red magnified 0.09 %, blue shrunk 0.12 % about the principal point:
  coloured fringes growing towards the image edges); a Bayer RGGB colour-filter mosaic,
  demosaiced by OpenCV's edge-aware conversion; raw white-balance gains of a 4800 K preset
  under the 5600 K LEDs (a slight blue cast; gains >= 1, so clipped highlights stay white); a
  gamma of 0.75 with a black level; x264 at ``ultrafast`` (no deblocking filter, no CABAC:
  blockier) at a CRF 2 higher than the other looks' (see
  :func:`fbtrack.synth.appearance.appearance_for_preset`).

Reflections in the side windows are drawn from the mirrored geometry, as for the other looks.
The truth is untouched: ``truth/<camera>.csv`` u, v are the quill's centroid projected.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from fbtrack.synth.blur import gaussian_glare
from fbtrack.synth.blur import glare_reach as _glare_reach
from fbtrack.synth.body_shapes import QUILL_N_LENGTH, QUILL_N_ROLL, quill_surface
from fbtrack.synth.flames_ribbon import _quad_normals, _shell_topology
from fbtrack.synth.flames_soot import ember_samples, exposure_mid, window_weights
from fbtrack.synth.mesh_layers import MeshStyle, mesh_layers, splat
from fbtrack.synth.spectral import SpectralCamera, lambertian_white

__all__ = [
    "GLARE_PSF",
    "QUILL_LUX",
    "QuillRandom",
    "QuillRenderer",
    "QuillSensor",
    "crack_fraction",
    "flash_level",
    "glare",
    "quill_blackbody_rgb",
    "quill_camera_response",
    "quill_gamma",
    "quill_soot_rgb",
    "white_balance_gains",
]

# ---------------------------------------------------------------------------------------------
# Radiometry of the quill's camera
# ---------------------------------------------------------------------------------------------
_LAMBDA_NM = np.arange(380.0, 801.0, 2.0)
#: Illuminance (lux) of the LEDs on a surface at LED irradiance 1 that reads 255 (the
#: exposure); the LEDs' colour temperature (K; the scene's background is neutral for it) and
#: the white-balance preset the camera was left at (K).
QUILL_LUX = 70.0
LED_CCT = 5600.0
QUILL_WB_CCT = 4800.0
#: The quill's drawing: the flame's blur 5 mm far from the body, 2 mm at its base, a
#: supersampled box of at most 1000 samples a side.
_MESH_STYLE = MeshStyle(sig_hi_m=0.005, sig_low_m=0.002, sample_budget=1000)
#: Hottel-Broughton exponent of soot's spectral emissivity in the visible (eps ~ lambda^-a).
SOOT_ALPHA = 1.39


def quill_camera_response(lambda_nm: np.ndarray = _LAMBDA_NM) -> np.ndarray:
    """Relative spectral sensitivities (3, n) (R, G, B) of the quill's camera: colour filters
    R 605 +- 40 nm with a small blue leak (5 % at 450 nm, as real red dyes have), G 540 +- 45
    nm, B 455 +- 28 nm, behind an IR-cut filter (50 % at 648 nm, steep)."""
    lam = np.asarray(lambda_nm, float)
    ir_cut = 1.0 / (1.0 + np.exp((lam - 648.0) / 8.0))
    r = np.exp(-0.5 * ((lam - 605.0) / 40.0) ** 2) + 0.05 * np.exp(-0.5 * ((lam - 450) / 25) ** 2)
    g = np.exp(-0.5 * ((lam - 540.0) / 45.0) ** 2)
    b = np.exp(-0.5 * ((lam - 455.0) / 28.0) ** 2)
    return np.stack([r, g, b]) * ir_cut


#: The quill's camera as seen by light (exposed and white-balanced for the LEDs).
_CAMERA = SpectralCamera(quill_camera_response, QUILL_LUX, LED_CCT, SOOT_ALPHA, _LAMBDA_NM)


@lru_cache(maxsize=1)
def white_balance_gains() -> np.ndarray:
    """Extra raw gains (3,) RGB of the camera's white balance (a 4800 K preset) on a picture
    that is neutral for the 5600 K LEDs: ``white(LED) / white(preset)`` per channel, scaled so
    that the smallest gain is 1 (as raw multipliers are: a clipped pixel stays white)."""
    preset = lambertian_white(quill_camera_response, QUILL_LUX, QUILL_WB_CCT, _LAMBDA_NM)
    g = _CAMERA.white / preset
    g = g / g[1]
    return g / g.min()


def quill_blackbody_rgb(T: np.ndarray | float) -> np.ndarray:
    """Pixel value (..., 3) RGB of a blackbody at T (...) K through the quill's camera."""
    return _CAMERA.blackbody_rgb(T)


def quill_soot_rgb(T: np.ndarray | float) -> np.ndarray:
    """Pixel value (..., 3) RGB of soot (emissivity 1 at 550 nm, ~ lambda^-1.39) at T K."""
    return _CAMERA.soot_rgb(T)


# ---------------------------------------------------------------------------------------------
# The lens and the sensor
# ---------------------------------------------------------------------------------------------
#: Veiling glare of the lens: (sigma rad, fraction of the light) of a three-Gaussian halo.
GLARE_PSF = ((0.0012, 0.030), (0.005, 0.015), (0.02, 0.012))
#: Sensor blooming: share of the charge above full well that spills, and its reach (px).
BLOOM_SHARE, BLOOM_SIGMA = 0.3, 1.0


def glare(light: np.ndarray, f_px: float) -> np.ndarray:
    """The lens's veiling-glare halo (h, w, 3) of light (h, w, 3) float32 (unclipped) for a
    camera of focal length ``f_px``: the sum over :data:`GLARE_PSF` of each Gaussian's share of
    the light, spread isotropically (wide Gaussians on a coarser grid: cheap)."""
    return gaussian_glare(light, f_px, GLARE_PSF, 8)


def glare_reach(f_px: float) -> int:
    """How far (px) the glare halo reaches (3 sigma of its widest Gaussian)."""
    return _glare_reach(f_px, GLARE_PSF)


def quill_gamma(x: np.ndarray, gamma: float = 0.75, black: float = 4.0) -> np.ndarray:
    """The camera's output curve: 8-bit values x (...) -> ``black + (255 - black)
    (x / 255)^gamma`` (a power law with a black level; increasing, 255 -> 255)."""
    y = np.clip(np.asarray(x, float) / 255.0, 0.0, 1.0)
    return black + (255.0 - black) * y**gamma


class QuillSensor:
    """The quill camera's lens and sensor, applied to each whole frame (H, W, 3) BGR before the
    twin's temporal noise: lateral chromatic aberration (R and B resampled about the principal
    point, magnified by ``1 + CA_RED`` and ``1 + CA_BLUE``), raw white-balance gains
    (:func:`white_balance_gains`, saturating at 255), a Bayer RGGB mosaic (R at even rows and
    columns, B at odd ones), OpenCV's edge-aware demosaic, and :func:`quill_gamma`."""

    CA_RED, CA_BLUE = 0.0009, -0.0012
    BAYER = "RGGB"

    def __init__(self, camera, seed: int = 0) -> None:
        import cv2

        w, h = camera.image_size
        cx, cy = float(camera.K[0, 2]), float(camera.K[1, 2])
        uu, vv = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
        self.maps = []
        for mag in (self.CA_RED, self.CA_BLUE):
            # A channel magnified by (1 + mag) shows at pixel u what lies at c + (u - c)/(1+mag).
            mx = (cx + (uu - cx) / (1.0 + mag)).astype(np.float32)
            my = (cy + (vv - cy) / (1.0 + mag)).astype(np.float32)
            self.maps.append(cv2.convertMaps(mx, my, cv2.CV_16SC2))
        gr, _, gb = white_balance_gains()
        self.gain_r, self.gain_b = float(gr), float(gb)
        self.lut = np.clip(np.rint(quill_gamma(np.arange(256.0))), 0, 255).astype(np.uint8)
        self.raw = np.empty((h, w), np.uint8)
        self.seed = int(seed)
        self.code = cv2.COLOR_BayerBG2BGR_EA        # OpenCV's name for this RGGB layout

    def mosaic(self, frame: np.ndarray) -> np.ndarray:
        """The raw Bayer picture (H, W) uint8 of a BGR frame (H, W, 3): RGGB."""
        raw = self.raw
        raw[0::2, 0::2] = frame[0::2, 0::2, 2]
        raw[0::2, 1::2] = frame[0::2, 1::2, 1]
        raw[1::2, 0::2] = frame[1::2, 0::2, 1]
        raw[1::2, 1::2] = frame[1::2, 1::2, 0]
        return raw

    def apply(self, frame: np.ndarray) -> np.ndarray:
        """Apply the camera to ``frame`` (H, W, 3) uint8 BGR in place (and return it)."""
        import cv2

        b, g, r = cv2.split(frame)
        r = cv2.remap(r, *self.maps[0], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        b = cv2.remap(b, *self.maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        r = cv2.multiply(r, 1.0, scale=self.gain_r)
        b = cv2.multiply(b, 1.0, scale=self.gain_b)
        merged = cv2.merge([b, g, r])
        rgb = cv2.cvtColor(self.mosaic(merged), self.code)
        cv2.LUT(rgb, self.lut, dst=frame)
        return frame


# ---------------------------------------------------------------------------------------------
# Random details of one brand
# ---------------------------------------------------------------------------------------------
_KNOT_DT = 0.1
_N_KNOTS = 4096
#: Flash events drawn per second of the table (a Poisson process), and the table's length (s).
_FLASH_RATE, _FLASH_SPAN = 1.0, 2000.0
#: Share of the flash events that happen while flaming and while glowing.
_FLASH_P = {"flaming": 0.9, "glowing": 0.12}


@dataclass(frozen=True)
class QuillRandom:
    """Random details of one brand's look, fixed by the scene's seed (every camera sees the
    same brand): the puffing frequency (Hz) and phase; slow noise tables (K, _N_KNOTS) on
    [0, 1] at knots _KNOT_DT apart (0 flame length, 1 side wrapping, 2 lift-off, 3 wrap
    direction, 4-11 the leeward glow's flicker per eighth of the length); the flame's wrinkle
    texture (64, 32); flash events: times (s since insertion), durations (s), strengths and
    uniform draws; a smooth patch field (QUILL_N_LENGTH, QUILL_N_ROLL) on [0, 1] (where the
    char and ash come first), fibre stripes round the roll (QUILL_N_ROLL,) on [0, 1], points
    (150, 3) uniform in the unit ball (a shed puff's soot), and the crack network's seed."""

    puff_freq: float
    puff_phase: float
    slow: np.ndarray
    wrinkle: np.ndarray
    flash_t: np.ndarray
    flash_dur: np.ndarray
    flash_gain: np.ndarray
    flash_u: np.ndarray
    patches: np.ndarray
    fibres: np.ndarray
    ball: np.ndarray
    crack_seed: int

    @staticmethod
    def from_seed(seed: int) -> QuillRandom:
        rng = np.random.default_rng([int(seed), 8191])
        n_fl = int(_FLASH_RATE * _FLASH_SPAN)
        flash_t = np.cumsum(rng.exponential(1.0 / _FLASH_RATE, n_fl)) - 10.0
        import cv2

        coarse = rng.uniform(0, 1, (5, 7)).astype(np.float32)
        patches = cv2.resize(coarse, (QUILL_N_ROLL, QUILL_N_LENGTH),
                             interpolation=cv2.INTER_CUBIC).astype(float)
        patches = (patches - patches.min()) / max(float(np.ptp(patches)), 1e-9)
        ball = rng.normal(size=(150, 3))
        ball *= (rng.uniform(0, 1, 150) ** (1 / 3) / np.linalg.norm(ball, axis=1))[:, None]
        return QuillRandom(float(rng.uniform(5.0, 15.0)), float(rng.uniform(0, 2 * np.pi)),
                           rng.uniform(0, 1, (12, _N_KNOTS)), rng.uniform(0, 1, (64, 32)),
                           flash_t, rng.uniform(0.04, 0.15, n_fl), rng.uniform(0.5, 1.0, n_fl),
                           rng.uniform(0, 1, n_fl), patches, rng.uniform(0, 1, QUILL_N_ROLL),
                           ball, int(rng.integers(0, 2**31)))


def _knots(table: np.ndarray, t: float) -> np.ndarray:
    """Smoothly interpolated values (K,) of knot tables (K, n) at time t s."""
    x = t / _KNOT_DT
    i = int(np.floor(x))
    f = x - i
    f = f * f * (3 - 2 * f)
    n = table.shape[1]
    return (1 - f) * table[:, i % n] + f * table[:, (i + 1) % n]


def _smoothstep(e0: float, e1: float, x: np.ndarray | float) -> np.ndarray:
    s = np.clip((np.asarray(x, float) - e0) / (e1 - e0), 0.0, 1.0)
    return s * s * (3 - 2 * s)


def flash_level(rnd: QuillRandom, t: float, phase: str) -> float:
    """Strength (0..~1) of the transient flashes at time t s in combustion ``phase``: the sum of
    the events' Gaussian pulses (width their duration), each kept with the phase's share."""
    p = _FLASH_P.get(phase, 0.0)
    if p <= 0:
        return 0.0
    i0, i1 = np.searchsorted(rnd.flash_t, [t - 0.5, t + 0.5])
    sel = slice(i0, i1)
    keep = rnd.flash_u[sel] < p
    d = (t - rnd.flash_t[sel]) / (0.5 * rnd.flash_dur[sel])
    return float(np.sum(keep * rnd.flash_gain[sel] * np.exp(-0.5 * d * d)))


@lru_cache(maxsize=16)
def _crack_unit(ratios: tuple[float, float], seed: int) -> np.ndarray:
    """Crack fraction (Q,) of each quad of the unit quill's shell (see :func:`crack_fraction`)."""
    surf = quill_surface(np.array([1.0, ratios[0], ratios[1]]))
    return crack_fraction(surf, seed)


def crack_fraction(surf, seed: int, cell: tuple[float, float] = (0.12, 0.07),
                   half_width: float = 0.005) -> np.ndarray:
    """Share (Q,) of each quad of the shell of ``surf`` (a quill of length ~1) covered by the
    char's crack network: Voronoi cells of random sites in the unrolled surface (cells
    ``cell`` long along the grain and across it, in units of the length), cracks of
    ``half_width`` along the cells' borders. Outer and inner faces crack alike; the lips and
    ends are cracked (0.5)."""
    topo = _shell_topology(len(surf.s), len(surf.w))
    mid = surf.mid
    # Unrolled coordinates: along the axis, and the arc length round the roll (mid row).
    xs = mid[:, :, 0]
    row = mid[len(surf.s) // 2]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(row, axis=0), axis=1))])
    ys = np.broadcast_to(arc[None, :], xs.shape)
    i, j = topo.i, topo.j
    ic, jc = np.minimum(i + 1, len(surf.s) - 1), np.minimum(j + 1, len(surf.w) - 1)
    qx = 0.25 * (xs[i, j] + xs[ic, j] + xs[ic, jc] + xs[i, jc])
    qy = 0.25 * (ys[i, j] + ys[ic, j] + ys[ic, jc] + ys[i, jc])
    size = np.sqrt(np.abs(xs[ic, j] - xs[i, j]) * np.abs(ys[i, jc] - ys[i, j])) + 1e-6
    rng = np.random.default_rng([seed, 404])
    x0, x1, y1 = float(xs.min()), float(xs.max()), float(arc[-1])
    n = max(4, int((x1 - x0) * y1 / (cell[0] * cell[1])))
    sites = np.stack([rng.uniform(x0, x1, n), rng.uniform(0.0, y1, n)], axis=1)
    # Cells elongated along the grain: distances with the along-axis coordinate shrunk.
    aniso = cell[1] / cell[0]
    d = np.hypot((qx[:, None] - sites[None, :, 0]) * aniso, qy[:, None] - sites[None, :, 1])
    d.sort(axis=1)
    gap = 0.5 * (d[:, 1] - d[:, 0])                 # distance to the cells' border (approx.)
    lo = np.maximum(gap - half_width, -0.5 * size)
    hi = np.minimum(gap + half_width, 0.5 * size)
    frac = np.clip((hi - lo) / size, 0.0, 1.0)
    return np.where(topo.kind >= 2, 0.5, frac)


# ---------------------------------------------------------------------------------------------
# The renderer
# ---------------------------------------------------------------------------------------------
_OUTER_ALBEDO = np.array([0.40, 0.35, 0.29])    # weathered outer bark, grey-tan (RGB)
_INNER_ALBEDO = np.array([0.52, 0.30, 0.19])    # inner bark, salmon-brown
_CHAR_ALBEDO = np.array([0.045, 0.040, 0.036])
_ASH_ALBEDO = np.array([0.60, 0.59, 0.57])
#: Soot emissivity of the flame's volume per unit of its width (a column through its middle has
#: about twice this: ~0.2, for soot volume fractions ~1e-6 over ~3 cm, kappa ~ 7 f_v / lambda),
#: and the wake's gas speed relative to the body (m/s; about 0.6 of a typical terminal velocity
#: of 5 m/s).
_SOOT_EMISSIVITY = 0.1
_WAKE_SPEED = 3.0


@dataclass
class _Plan:
    """One frame's geometry in the tunnel frame."""

    quads: np.ndarray        # (Q, 4, 3) corners
    normals: np.ndarray      # (Q, 3) outward
    rgb: np.ndarray          # (Q, 3) reflected light, RGB 8-bit units
    emit: np.ndarray         # (Q, 3) thermal emission, RGB
    flame_pts: np.ndarray    # (M, 3)
    flame_rgb: np.ndarray    # (M, 3) emitted power per sample, RGB (8-bit units x m^2)
    flame_low: np.ndarray    # (M,) bool: near the body (sharper)


class QuillRenderer:
    """Draws the ``quill`` appearance into frames of one camera (used by
    :class:`~fbtrack.synth.appearance.BodyRenderer` for the ``quill`` flame model)."""

    N_LEVELS, N_AROUND, N_SUB = 16, 28, 3

    def __init__(self, body, settings, shape: str, seed: int) -> None:
        self.body, self.s, self.shape = body, settings, shape
        self.camera, self.scene = body.camera, body.scene
        self.rnd = QuillRandom.from_seed(seed)
        self._topology = _shell_topology(QUILL_N_LENGTH, QUILL_N_ROLL)
        self.f_px = float(np.sqrt(self.camera.K[0, 0] * self.camera.K[1, 1]))

    # -- the frame's scene ---------------------------------------------------------------------
    def plan(self, state: dict, t: float, light: float) -> _Plan:
        """The quill's quads with their light and emission, and the flame's samples, for the
        body at ``state`` at time t (LED gain ``light``)."""
        from fbtrack.synth.scene import led_irradiance

        p = np.asarray(state["position"], float)
        R = np.asarray(state["R"], float)
        dims = np.asarray(state["dims"], float)
        surf = quill_surface(dims)
        rnd = self.rnd
        fl = float(state.get("flame", 0.0)) * self.s.flame_gain
        glow_raw = float(state.get("glow", 0.0))
        glow = glow_raw * self.s.glow_gain
        phase = str(state.get("phase", "burnout"))
        topo = self._topology
        shell = surf.shell().reshape(-1, 3)
        corners = shell[topo.corners] @ R.T + p                       # (Q, 4, 3)
        normals = _quad_normals(surf, topo) @ R.T
        n_q = len(normals)
        inner = topo.kind == 1
        L = float(dims[0])
        crack = _crack_unit((round(dims[1] / L, 6), round(dims[2] / L, 6)), rnd.crack_seed)
        noise = rnd.patches[topo.i, topo.j]
        fibre = rnd.fibres[topo.j]
        edge = ((topo.kind >= 2) | (topo.j == 0) | (topo.j == QUILL_N_ROLL - 2)
                | (topo.i == 0) | (topo.i == QUILL_N_LENGTH - 2)).astype(float)
        # Charring: thin lips and torn ends first, spreading as the burning goes on (the
        # burning law's glow rises 0.2 -> 0.8 over the flaming); all char once glowing.
        if phase == "flaming":
            progress = float(np.clip((glow_raw - 0.2) / 0.6, 0.0, 1.0))
            thr = 0.75 * noise + 0.25 * (1.0 - edge)
            char = _smoothstep(thr - 0.1, thr + 0.1, 0.15 + 1.1 * progress)
            ash = np.zeros(n_q)
        elif phase == "glowing":
            char = np.ones(n_q)
            used = float(np.clip((0.8 - glow_raw) / 0.55, 0.0, 1.0))
            ash = _smoothstep(noise - 0.15, noise + 0.15, used) * (1 - crack) * 0.8
        else:
            char = np.ones(n_q)
            ash = 0.35 + 0.5 * noise
        # Fibrous bark: stripes along the grain (constant along the length).
        bark = (np.where(inner[:, None], _INNER_ALBEDO, _OUTER_ALBEDO)
                * (0.85 + 0.3 * fibre)[:, None])
        albedo = (1 - char)[:, None] * bark + char[:, None] * _CHAR_ALBEDO
        albedo = (1 - ash)[:, None] * albedo + ash[:, None] * _ASH_ALBEDO
        irr = float(led_irradiance(self.body.tunnel, p[None])[0]) * light + 0.03
        dirs = self.body._led_dirs(p)
        lam = (np.clip(normals @ dirs.T, 0, None).mean(axis=1) if len(dirs)
               else np.full(n_q, 0.5))
        # The inside of the tube is shaded by its own walls.
        lam = np.where(inner, 0.35 * lam, lam)
        rgb = albedo * (255.0 * irr * (0.3 + 0.9 * lam))[:, None]
        emit = np.zeros_like(rgb)
        if phase != "burnout" and glow > 1e-3:
            windward = np.clip(-normals[:, 2], 0.0, 1.0)
            region = np.minimum(topo.i * 8 // (QUILL_N_LENGTH - 1), 7)
            flick = _knots(rnd.slow[4:12], t * 8.0)[region] - 0.5      # ~3 Hz wake flicker
            level = glow if phase == "glowing" else 0.6 * glow * np.clip(char, 0, 1)
            T_cell = (700.0 + 80.0 * level + 70.0 * level * windward
                      + 35.0 * level * flick * (1.0 - windward) + 40.0 * level * inner
                      + 30.0 * (noise - 0.5))
            T_crack = T_cell + 225.0 + 50.0 * level
            eps_cell = 0.88 * char * (1.0 - 0.85 * ash)
            eps_crack = 0.98 * char
            emit = ((1 - crack)[:, None] * eps_cell[:, None] * quill_blackbody_rgb(T_cell)
                    + crack[:, None] * eps_crack[:, None] * quill_blackbody_rgb(T_crack))
        pts = np.zeros((0, 3))
        prgb = np.zeros((0, 3))
        low = np.zeros(0, bool)
        flash = flash_level(rnd, t, phase)
        if self.s.flame_height > 0 and (fl > 1e-3 or flash > 0.05):
            pts, prgb, low = self._flame(corners, p, fl, flash, phase, t)
            if len(pts):
                # The flame above lights the faces that look up at it (soot at ~1500 K).
                level = min(fl, 1.0) + 0.5 * flash
                up = np.clip(0.3 + 0.7 * normals[:, 2], 0, 1) * np.where(inner, 0.5, 1.0)
                c = quill_soot_rgb(1500.0)
                rgb = rgb + albedo * (1.6 * level * up)[:, None] * (255.0 * c / c[1])
        return _Plan(corners, normals, rgb, emit, pts, prgb, low)

    def _flame(self, corners: np.ndarray, p: np.ndarray, fl: float, flash: float, phase: str,
               t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The wake flame's samples (M, 3), their emitted power (M, 3) RGB x m^2 and whether
        each is near the body, over the exposure (N_SUB gas times: the puffs smear)."""
        rnd, s = self.rnd, self.s
        pts_all = corners.reshape(-1, 3)
        z_top, z_min = float(pts_all[:, 2].max()), float(pts_all[:, 2].min())
        bx = max(0.5 * float(np.ptp(pts_all[:, 0])), 0.004)
        by = max(0.5 * float(np.ptp(pts_all[:, 1])), 0.004)
        cx = 0.5 * (pts_all[:, 0].max() + pts_all[:, 0].min())
        cy = 0.5 * (pts_all[:, 1].max() + pts_all[:, 1].min())
        if phase == "flaming":
            level = min(fl, 1.0) * (1.0 + 0.6 * flash)
        else:                              # a brief flash on a glowing brand
            level = 0.35 * min(flash, 1.0)
        if level < 1e-3:
            return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, bool)
        slow = _knots(rnd.slow[:4], t)
        f_p = rnd.puff_freq
        e = s.exposure
        out_p, out_c, out_l = [], [], []
        n_z, n_a = self.N_LEVELS, self.N_AROUND
        zeta = (np.arange(n_z) + 0.5) / n_z
        ang = (np.arange(n_a) + 0.5) / n_a * 2 * np.pi
        # The flame holds in the recirculation zone behind (above) the body: its base about
        # half-way up the body's top part, lifted off at a low burning rate.
        z0 = p[2] + 0.3 * (z_top - p[2])
        lift = s.flame_height * 0.25 * float(_smoothstep(0.5, 0.85, slow[2] + 0.6 * (0.5 - fl)))
        if phase != "flaming":
            lift = 0.0
        H0 = s.flame_height * (0.3 + 0.7 * level) * (0.8 + 0.4 * slow[0])
        wrap = float(_smoothstep(0.55, 0.8, slow[1])) * min(fl, 1.0) * (lift < 0.004)
        wrap_dir = 2 * np.pi * slow[3] * 3.0
        for k in range(self.N_SUB):
            tk = t + e * ((k + 0.5) / self.N_SUB - 0.5)
            ph = 2 * np.pi * f_p * tk + rnd.puff_phase
            H = H0 * (1.0 + 0.3 * np.sin(ph))
            # Envelope: a bubble about the body's width that closes at the tip, necking as the
            # puff forms (a wave carried up at the wake speed).
            lam = _WAKE_SPEED / f_p
            neck = 1.0 + 0.25 * np.sin(ph - 2 * np.pi * zeta * H / lam)
            shape = ((1.0 - zeta) ** 0.7 * (1.0 + 0.5 * zeta) * neck
                     * (0.6 + 0.4 * _smoothstep(0.0, 0.3, zeta)))
            if lift > 0:
                shape = shape * (0.6 + 0.4 * _smoothstep(0.0, 0.3, zeta))
            zi = (np.arange(n_z)[:, None] + int(tk * _WAKE_SPEED / 0.008)) % 64
            wr = 1.0 + 0.3 * (rnd.wrinkle[zi, (np.arange(n_a) * 32 // n_a)[None, :]] - 0.5)
            sway = 0.12 * H * zeta ** 1.5 * np.sin(ph + 1.3)
            T = 1650.0 + 80.0 * flash - 400.0 * zeta ** 1.3
            prof = _smoothstep(0.0, 0.25, zeta) * (1.0 - 0.7 * zeta ** 2)
            # The recirculating wake is sooty throughout: a filled volume (three shells, each
            # sample weighted by the volume it stands for), not a hollow flame sheet.
            for frac_r, share in ((0.35, 0.12), (0.7, 0.33), (1.0, 0.55)):
                rx = bx * shape[:, None] * wr * frac_r
                ry = by * shape[:, None] * wr * frac_r
                X = cx + rx * np.cos(ang)[None, :] + sway[:, None]
                Y = cy + ry * np.sin(ang)[None, :]
                Z = np.broadcast_to((z0 + lift + zeta * H)[:, None], X.shape)
                vol = np.pi * (bx * shape[:, None]) * (by * shape[:, None]) * (H / n_z) / n_a
                pw = (_SOOT_EMISSIVITY * level * share * prof[:, None] * vol
                      / max(np.sqrt(bx * by), 1e-3))[..., None] * quill_soot_rgb(T)[:, None, :]
                out_p.append(np.stack([X, Y, Z], axis=-1).reshape(-1, 3))
                out_c.append(np.broadcast_to(pw, X.shape + (3,)).reshape(-1, 3))
                out_l.append(np.broadcast_to((zeta < 0.3)[:, None], X.shape).reshape(-1))
            # The shed puff: released at the tip once a cycle, carried up, burning out.
            age = ((ph / (2 * np.pi)) % 1.0) / f_p
            if phase == "flaming" and age < 0.06:
                zc = z0 + lift + H0 * 1.1 + _WAKE_SPEED * age
                rp = 0.5 * np.sqrt(bx * by) * (1.0 + age / 0.04)
                m = len(rnd.ball)
                blob = np.array([cx, cy, zc]) + rp * rnd.ball * [1.0, 1.0, 1.6]
                Tb = 1450.0 - 3000.0 * age
                pwb = (_SOOT_EMISSIVITY * level * np.exp(-age / 0.03) * 0.6
                       * (np.pi * rp * rp) / m) * quill_soot_rgb(Tb)
                out_p.append(blob)
                out_c.append(np.tile(pwb, (m, 1)))
                out_l.append(np.zeros(m, bool))
            # The flame sometimes wraps the body's sides (after separation), on one side.
            if wrap > 0.02:
                zw = np.linspace(z_min + 0.35 * (z_top - z_min), z0 + lift, 6)
                aw = wrap_dir + np.linspace(-1.2, 1.2, 12)
                Xw = cx + (bx + 0.004) * np.cos(aw)[None, :] + 0 * zw[:, None]
                Yw = cy + (by + 0.004) * np.sin(aw)[None, :] + 0 * zw[:, None]
                Zw = np.broadcast_to(zw[:, None], Xw.shape)
                aw_area = (2.4 * np.sqrt(bx * by) / 12) * (z0 - z_min) / 6
                pww = (_SOOT_EMISSIVITY * 0.5 * wrap * aw_area) * quill_soot_rgb(1550.0)
                out_p.append(np.stack([Xw, Yw, Zw], axis=-1).reshape(-1, 3))
                out_c.append(np.tile(pww, (Xw.size, 1)))
                out_l.append(np.ones(Xw.size, bool))
        pts = np.concatenate(out_p)
        pw = np.concatenate(out_c) / self.N_SUB
        return pts, pw, np.concatenate(out_l)

    # -- drawing -------------------------------------------------------------------------------
    def draw(self, frame: np.ndarray, states: list[dict], times: np.ndarray, light: float,
             ghosts: bool = True) -> None:
        """Draw the quill, its glow and flame (and their reflections) for the sub-frame
        ``states`` at ``times`` into ``frame`` (H, W, 3) uint8 BGR, in place, with the lens's
        glare and the sensor's blooming around the direct image."""
        st, t, vel = exposure_mid(states, times)
        plan = self.plan(st, t, light)
        if ghosts and self.s.ghost_gain > 0:
            for face in self.body.mirrors:
                self._render(frame, plan, st, vel, face, self.body.window_masks[face],
                             self.scene.reflectance, self.s.ghost_gain, 2, optics=False)
        self._render(frame, plan, st, vel, None, self.scene.aperture, None, 1.0,
                     self.s.supersample, optics=True)

    def render_layers(self, plan: _Plan, state: dict, vel: np.ndarray, face: str | None,
                      ss: int, frame_shape: tuple[int, int], pad_extra: int = 0
                      ) -> tuple[tuple[int, int, int, int], np.ndarray, np.ndarray,
                                 np.ndarray] | None:
        """The body's coverage (rh, rw), its reflected light and the emitted light (rh, rw, 3)
        BGR on a pixel box (x0, y0, x1, y1) (``pad_extra`` px more all round), motion-blurred;
        None when nothing is seen (:func:`~fbtrack.synth.mesh_layers.mesh_layers`). A closed
        shell: the quads facing away are hidden behind the others (culled)."""
        mir = self.body._mirror
        quads = mir(plan.quads, face) if face is not None else plan.quads
        fpts = mir(plan.flame_pts, face) if face is not None else plan.flame_pts
        normals = self.body._mirror_vec(plan.normals, face) if face is not None else plan.normals
        facing = np.einsum("ij,ij->i", normals, self.camera.centre - quads.mean(axis=1)) > 0
        pos = mir(np.asarray(state["position"], float), face) if face is not None else \
            np.asarray(state["position"], float)
        return mesh_layers(self.camera, quads, fpts, pos, vel, self.s.exposure, plan.rgb,
                           plan.emit, plan.flame_rgb, plan.flame_low, ss, frame_shape,
                           _MESH_STYLE, facing=facing, pad_extra=pad_extra)

    def _render(self, frame: np.ndarray, plan: _Plan, state: dict, vel: np.ndarray,
                face: str | None, mask: np.ndarray, weight: np.ndarray | None, gain: float,
                ss: int, optics: bool) -> None:
        pad = glare_reach(self.f_px) if optics else 0
        got = self.render_layers(plan, state, vel, face, ss, frame.shape[:2], pad)
        if got is None:
            return
        (x0, y0, x1, y1), cov, refl, emit = got
        m3 = window_weights(mask, weight, gain, (x0, y0, x1, y1))
        if m3 is None:
            return
        roi = frame[y0:y1, x0:x1].astype(np.float32)
        out = roi * (1 - m3 * cov[..., None]) + m3 * (refl + emit)
        if optics:
            out = out + self._optics(m3 * emit, out)
        frame[y0:y1, x0:x1] = np.clip(out + 0.5, 0, 255).astype(np.uint8)

    def _optics(self, light: np.ndarray, image: np.ndarray) -> np.ndarray:
        """Glare of the lens from the brand's emitted ``light`` (h, w, 3) and blooming of the
        sensor from the unclipped ``image`` (h, w, 3): the light they add (h, w, 3)."""
        import cv2

        add = glare(light.astype(np.float32), self.f_px)
        excess = np.maximum(image - 255.0, 0.0).astype(np.float32)
        if excess.any():
            spill = cv2.GaussianBlur(excess, (0, 0), BLOOM_SIGMA)
            add += BLOOM_SHARE * spill
        return add

    # -- sparks --------------------------------------------------------------------------------
    def draw_embers(self, frame: np.ndarray, embers: list, times: np.ndarray) -> None:
        """Draw the embers alive during the exposure as spinning char platelets (side the
        ember's size, 0.5 mm thick): 16 samples over the exposure, each weighted by the
        platelet's projected area (``0.15 + 0.85 |cos(w t + phi)|``, w 120-400 rad/s), so that
        the streak is beaded; 950-1150 K cooling as it fades; with the lens's glare."""
        import cv2

        if self.s.ember_gain <= 0 or not embers:
            return
        cam = self.camera
        t = float(np.asarray(times, float).mean())
        e = self.s.exposure
        h, w = frame.shape[:2]
        sub = t + e * (np.arange(16) + 0.5) / 16 - 0.5 * e
        reach = glare_reach(self.f_px)
        for n_e, ember in enumerate(embers):
            got = ember_samples(ember, sub)
            if got is None:
                continue
            et, alive, ts, pos, b = got
            r = np.random.default_rng([n_e, zlib.crc32(b"quill-spark")])
            omega, phi0 = r.uniform(120.0, 400.0), r.uniform(0, 2 * np.pi)
            beat = 0.15 + 0.85 * np.abs(np.cos(omega * (ts - et[0]) + phi0))
            uv = cam.project(pos)
            okp = np.all(np.isfinite(uv), axis=1)
            if not okp.any():
                continue
            T = 950.0 + 200.0 * np.clip(b, 0, 1)
            k_px = cam.pixels_per_metre(pos.mean(axis=0))
            size = float(ember.size)
            energy = (0.9 * quill_blackbody_rgb(T) * size * size * k_px * k_px
                      * self.s.ember_gain * alive.mean())[::-1]
            wts = beat[okp] / beat[okp].sum()
            uvk = uv[okp]
            pad = 3 + reach // 3
            x0, y0 = max(0, int(uvk[:, 0].min()) - pad), max(0, int(uvk[:, 1].min()) - pad)
            x1, y1 = min(w, int(uvk[:, 0].max()) + pad + 1), min(h, int(uvk[:, 1].max()) + pad + 1)
            if x1 <= x0 or y1 <= y0:
                continue
            canvas = splat(uvk - [x0, y0], wts[:, None] * energy[None, :], x1 - x0, y1 - y0)
            canvas = cv2.GaussianBlur(canvas, (0, 0), 0.6)
            canvas *= self.scene.aperture[y0:y1, x0:x1, None]
            canvas = canvas + glare(canvas, self.f_px)
            roi = frame[y0:y1, x0:x1].astype(np.float32) + canvas
            frame[y0:y1, x0:x1] = np.clip(roi + 0.5, 0, 255).astype(np.uint8)
