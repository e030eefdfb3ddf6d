"""The ``tuft`` appearance (HELD OUT of all detector and estimator tuning): a porous clump of
stringybark fibres burning from one end, its flame spreading across the fibres, and a camera
on a vibrating tunnel frame (shake), with a stepping auto-gain, a video knee and another x264
setting.

Written from physical descriptions of burning fibrous eucalypt bark and of real tunnel cameras
(docs/twin.md, "tuft (HELD OUT)", gives the numbers and why), never from what the detector
assumes. Tunnel frame, m, s, K; the air flows up (+z), so the flame and the smoke are carried
*downstream*, up.

- **Body** (:func:`fbtrack.synth.body_shapes.tuft_fibres`): 100-130 fibre strands in 3-5
  sub-bundles bound at a root and splitting towards a frayed end, interwoven, with loose
  fibres protruding; drawn as thin lines (see-through gaps). The centre of mass of the
  fibres' seeded densities is the truth's centre; the silhouette's centre is elsewhere.
- **Flame** (spreading, one-sided): the tuft is ignited at one end (the frayed end for 3 of 4
  brands) and the flame front spreads across the fibres to the other end in 1-3 s
  (:func:`burning_band`); fibres burn through 2-4 s after they ignite, so the flame sits on a
  band of the tuft, off its centre of mass, and turns with it. Each alight fibre anchors a
  flamelet (a tongue, 6-12 Hz flicker); the tongues trail downstream and merge into a brush.
  Partial extinction: fibres in the band go out and re-light (more of them out at a low
  burning rate). Burnt-through fibres glow as thin red lines. Soot colours from Planck's law
  (1500 K at the base, 1230 K at the tip, emissivity ~ lambda^-1.3).
- **Glowing**: a smouldering front travels from the ignited end along the tuft as the char is
  consumed: glowing fibres at the front (850-1100 K), grey-white ash behind it, black char
  ahead; grey-white smoke rises from the front, veiling the glowing char and scattering the
  LEDs' light (its optical depth times its width is conserved as it widens).
- **Camera** (:class:`TuftSensor`): each camera shakes on the tunnel frame (two structural
  modes at 20-60 Hz, 0.3-1.0 px peak at full resolution, and a 0.2-1.5 Hz sway of 0.3-1.0 px,
  per camera), the picture moved and blurred by the shake's path over each exposure; an
  auto-gain that meters the picture (centre-weighted) and steps its gain by 0.3 dB when the
  level leaves a +-2 % band (at most one step per 0.3 s, within +-1.8 dB); a video knee
  (linear to 85 % of white, slope 0.2 above); x264 ``fast`` with 2 s key-frame intervals at a
  CRF 5 above the other looks' (:func:`fbtrack.synth.appearance.appearance_for_preset`).

The truth is the nominal camera's: ``truth/<camera>.csv`` u, v are the tuft's centre of mass
projected through the camera at rest; the shake moves the picture, not the truth
(:meth:`TuftSensor.shake_path` gives each frame's displacement).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from fbtrack.synth.body_shapes import TUFT_SEGMENTS, tuft_fibres
from fbtrack.synth.flames_quill import _knots, _smoothstep
from fbtrack.synth.flames_soot import ember_samples, exposure_mid, window_weights
from fbtrack.synth.mesh_layers import motion_blur, padded_roi, splat, splat_points
from fbtrack.synth.spectral import LAMBDA_NM, SpectralCamera, gaussian_filters

__all__ = [
    "AGC_DEADBAND",
    "GAIN_LIMIT_DB",
    "GAIN_STEP_DB",
    "JITTER_BAND",
    "JITTER_PX",
    "SWAY_BAND",
    "SWAY_PX",
    "TUFT_LUX",
    "TuftRandom",
    "TuftRenderer",
    "TuftSensor",
    "burning_band",
    "knee",
    "shake_kernel",
    "smoulder_front",
    "tuft_blackbody_rgb",
    "tuft_camera_response",
    "tuft_soot_rgb",
]

# ---------------------------------------------------------------------------------------------
# Radiometry of the tuft look's camera
# ---------------------------------------------------------------------------------------------
#: Illuminance (lux) of the LEDs on a surface at LED irradiance 1 that reads 255 (the exposure)
#: and the LEDs' colour temperature (K; the camera is white-balanced to it).
TUFT_LUX = 75.0
LED_CCT = 5600.0
#: Spectral exponent of the soot's emissivity in the visible (eps ~ lambda^-a): fine cellulosic
#: fuel's soot, between the 1.2 and 1.39 of the other looks.
SOOT_ALPHA = 1.3


def tuft_camera_response(lambda_nm: np.ndarray = LAMBDA_NM) -> np.ndarray:
    """Relative spectral sensitivities (3, n) (R, G, B) of the tuft's camera: R 600 +- 45 nm,
    G 530 +- 42 nm, B 465 +- 32 nm, behind an IR-cut filter (50 % at 670 nm)."""
    return gaussian_filters(lambda_nm, ((600.0, 45.0), (530.0, 42.0), (465.0, 32.0)), (670.0, 12.0))


_CAMERA = SpectralCamera(tuft_camera_response, TUFT_LUX, LED_CCT, SOOT_ALPHA, LAMBDA_NM)


def tuft_blackbody_rgb(T: np.ndarray | float) -> np.ndarray:
    """Pixel value (..., 3) RGB of a blackbody at T (...) K through the tuft look's camera."""
    return _CAMERA.blackbody_rgb(T)


def tuft_soot_rgb(T: np.ndarray | float) -> np.ndarray:
    """Pixel value (..., 3) RGB of soot (emissivity 1 at 550 nm, ~ lambda^-1.3) at T (...) K."""
    return _CAMERA.soot_rgb(T)


# ---------------------------------------------------------------------------------------------
# The camera: shake, stepping auto-gain, knee
# ---------------------------------------------------------------------------------------------
#: The image width (px) the shake's amplitudes refer to (the rig's full resolution).
FULL_WIDTH = 2688
#: Jitter: two structural modes of the camera's mount per camera, frequencies (Hz) in
#: JITTER_BAND, their summed peak amplitude (px at full resolution) drawn in JITTER_PX.
JITTER_BAND = (20.0, 60.0)
JITTER_PX = (0.3, 1.0)
#: Sway: a slow wander of each camera (three sinusoids per image axis, frequencies in
#: SWAY_BAND Hz), its peak per axis (px at full resolution) drawn in SWAY_PX.
SWAY_BAND = (0.2, 1.5)
SWAY_PX = (0.3, 1.0)
#: Samples of the shake's path over an exposure.
SHAKE_SUB = 8
#: Auto-gain: its gain step (dB), its limits (+- dB about the gain it started at), the metered
#: level's band about its target (relative), the metering's time constant (s), the least time
#: between steps (s), and the centre-weighted metering's Gaussian (sigma, fraction of the
#: image's width and height).
GAIN_STEP_DB = 0.3
GAIN_LIMIT_DB = 1.8
AGC_DEADBAND = 0.02
AGC_TAU = 0.15
AGC_MIN_INTERVAL = 0.3
METER_SIGMA = 0.25
#: The video knee: linear up to KNEE_POINT x 255, then slope KNEE_SLOPE, clipped at 255
#: (reached at 1.6 x white).
KNEE_POINT = 0.85
KNEE_SLOPE = 0.2


def knee(x: np.ndarray | float) -> np.ndarray:
    """The camera's output curve: linear light x (...) in 8-bit units -> DN (...): ``x`` up to
    the knee (KNEE_POINT x 255 = 216.75), then ``knee + KNEE_SLOPE (x - knee)``, clipped to
    [0, 255] (increasing; 255 from 1.6 x white)."""
    x = np.asarray(x, float)
    k = KNEE_POINT * 255.0
    return np.clip(np.where(x <= k, x, k + KNEE_SLOPE * (x - k)), 0.0, 255.0)


def shake_kernel(path: np.ndarray) -> np.ndarray:
    """Normalised kernel (n, n) float32 that moves and blurs a picture as the camera's shake
    ``path`` (m, 2) px (the image's displacement (du, dv) at m instants of the exposure) does:
    for OpenCV's ``filter2D`` (a correlation), each instant's weight sits at ``centre - d``,
    spread bilinearly, so the output at u is the mean of the input at ``u - d``."""
    path = np.asarray(path, float)
    r = int(np.ceil(np.abs(path).max())) + 1
    n = 2 * r + 1
    ker = np.zeros((n, n), np.float32)
    for du, dv in path:
        x, y = r - du, r - dv
        ix, iy = int(np.floor(x)), int(np.floor(y))
        fx, fy = x - ix, y - iy
        for jx, wx in ((ix, 1 - fx), (ix + 1, fx)):
            for jy, wy in ((iy, 1 - fy), (iy + 1, fy)):
                ker[jy, jx] += wx * wy
    return ker / ker.sum()


@dataclass(frozen=True)
class ShakeModes:
    """One camera's shake, fixed by the seed and the camera's name: jitter modes' frequencies
    (2,) Hz, phases (2,), directions (2, 2) unit (image u, v) and peak amplitudes (2,) px at
    this image size, with slow amplitude envelopes (2, n) on [0.7, 1] at 0.25 s knots; the
    sway's frequencies (2, 3) Hz, phases (2, 3) and amplitudes (2, 3) px per image axis."""

    jitter_f: np.ndarray
    jitter_phase: np.ndarray
    jitter_dir: np.ndarray
    jitter_amp: np.ndarray
    envelope: np.ndarray
    sway_f: np.ndarray
    sway_phase: np.ndarray
    sway_amp: np.ndarray

    @staticmethod
    def draw(seed: int, name: str, scale: float) -> ShakeModes:
        rng = np.random.default_rng([int(seed), zlib.crc32(name.encode()), 5171])
        total = float(rng.uniform(*JITTER_PX)) * scale
        share = float(rng.uniform(0.5, 0.8))
        ang = rng.uniform(0, np.pi, 2)
        sway = float(rng.uniform(*SWAY_PX)) * scale
        w = rng.uniform(0.2, 1.0, (2, 3))
        return ShakeModes(
            rng.uniform(*JITTER_BAND, 2), rng.uniform(0, 2 * np.pi, 2),
            np.stack([np.cos(ang), np.sin(ang)], 1), total * np.array([share, 1 - share]),
            rng.uniform(0.7, 1.0, (2, 4096)), rng.uniform(*SWAY_BAND, (2, 3)),
            rng.uniform(0, 2 * np.pi, (2, 3)), sway * w / w.sum(axis=1, keepdims=True))

    def displacement(self, t: np.ndarray) -> np.ndarray:
        """The picture's displacement (n, 2) px (du, dv) at camera times t (n,) s."""
        t = np.asarray(t, float)
        x = t / 0.25
        i = np.floor(x).astype(int)
        f = x - i
        n = self.envelope.shape[1]
        env = (1 - f) * self.envelope[:, i % n] + f * self.envelope[:, (i + 1) % n]   # (2, n)
        jit = (self.jitter_amp[:, None] * env
               * np.sin(2 * np.pi * self.jitter_f[:, None] * t + self.jitter_phase[:, None]))
        d = jit.T @ self.jitter_dir
        sway = (self.sway_amp[..., None] * np.sin(
            2 * np.pi * self.sway_f[..., None] * t + self.sway_phase[..., None])).sum(axis=1)
        return d + sway.T


class TuftSensor:
    """The tuft look's camera, applied to each whole frame (H, W, 3) BGR in time order, before
    the twin's sensor noise: the shake (:meth:`shake_path`, :func:`shake_kernel`), the
    auto-gain (:attr:`gain_db`, stepping as :meth:`_agc` decides from the metered level) and
    the knee (:func:`knee`). The brand's renderer keeps the light above 255 of the pixels it
    draws in :attr:`excess` (linear, per channel). Frame k of the camera is exposed at
    ``k / fps`` on its own clock (its sequence of calls); the shake is fixed per camera (its
    name) and seed, and scales with the image (amplitudes in px at full resolution)."""

    def __init__(self, camera, settings, seed: int = 0) -> None:
        w, h = camera.image_size
        self.size = (w, h)
        self.fps = float(camera.fps)
        self.exposure = float(settings.exposure)
        self.modes = ShakeModes.draw(seed, camera.name, w / FULL_WIDTH)
        self.excess = np.zeros((h, w, 3), np.float32)
        self.boxes: list[tuple[int, int, int, int]] = []
        uu, vv = np.arange(w) - 0.5 * (w - 1), np.arange(h) - 0.5 * (h - 1)
        self.wx = np.exp(-0.5 * (uu / (METER_SIGMA * w)) ** 2).astype(np.float32)
        self.wy = np.exp(-0.5 * (vv / (METER_SIGMA * h)) ** 2).astype(np.float32)
        self.frame_index = 0
        self.gain_db = 0.0
        self.target: float | None = None
        self.level: float | None = None
        self.last_step = -10**9
        #: The gain (dB) each frame so far was taken at.
        self.gain_log: list[float] = []
        self._luts: dict[int, np.ndarray] = {}

    # -- linear light above 255 ----------------------------------------------------------------
    def linear(self, frame: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
        """The linear light (h, w, 3) float32 of ``frame`` in ``box`` (x0, y0, x1, y1)."""
        x0, y0, x1, y1 = box
        return frame[y0:y1, x0:x1].astype(np.float32) + self.excess[y0:y1, x0:x1]

    def write(self, frame: np.ndarray, box: tuple[int, int, int, int],
              light: np.ndarray) -> None:
        """Store linear ``light`` (h, w, 3) into ``box`` of ``frame``: up to 255 in the frame,
        the rest in :attr:`excess`."""
        x0, y0, x1, y1 = box
        frame[y0:y1, x0:x1] = np.clip(light + 0.5, 0, 255).astype(np.uint8)
        self.excess[y0:y1, x0:x1] = np.maximum(light - 255.0, 0.0)
        self.boxes.append(box)

    # -- the shake -----------------------------------------------------------------------------
    def shake_path(self, k: int) -> np.ndarray:
        """The picture's displacement (SHAKE_SUB, 2) px (du, dv) over the exposure of frame k
        (exposed at ``k / fps`` on the camera's clock)."""
        t = k / self.fps + self.exposure * ((np.arange(SHAKE_SUB) + 0.5) / SHAKE_SUB - 0.5)
        return self.modes.displacement(t)

    # -- the auto-gain -------------------------------------------------------------------------
    def meter(self, frame: np.ndarray) -> float:
        """The centre-weighted mean luma (8-bit units, linear light incl. :attr:`excess`) of
        ``frame`` (H, W, 3) BGR."""
        import cv2

        grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY).astype(np.float32)
        total = float(self.wy @ grey @ self.wx)
        luma = np.array([0.114, 0.587, 0.299], np.float32)
        for x0, y0, x1, y1 in self.boxes:
            total += float(self.wy[y0:y1] @ (self.excess[y0:y1, x0:x1] @ luma) @ self.wx[x0:x1])
        return total / float(self.wy.sum() * self.wx.sum())

    def _agc(self, level: float) -> None:
        """Update the auto-gain from this frame's metered ``level`` (before the gain): the
        output level, smoothed (AGC_TAU), against the target (the first lit frame's level);
        outside +-AGC_DEADBAND, a step of GAIN_STEP_DB towards it, for the next frame, at most
        one per AGC_MIN_INTERVAL and within +-GAIN_LIMIT_DB."""
        k = self.frame_index
        y = level * 10.0 ** (self.gain_db / 20.0)
        if self.target is None:
            if y > 1.0:
                self.target, self.level = y, y
            return
        a = 1.0 - np.exp(-1.0 / (self.fps * AGC_TAU))
        self.level += a * (y - self.level)
        if k - self.last_step < AGC_MIN_INTERVAL * self.fps:
            return
        err = self.level / self.target - 1.0
        step = 0.0
        if err > AGC_DEADBAND and self.gain_db > -GAIN_LIMIT_DB + 1e-9:
            step = -GAIN_STEP_DB
        elif err < -AGC_DEADBAND and self.gain_db < GAIN_LIMIT_DB - 1e-9:
            step = GAIN_STEP_DB
        if step:
            self.gain_db = round(self.gain_db + step, 6)
            self.level *= 10.0 ** (step / 20.0)
            self.last_step = k

    def _lut(self) -> np.ndarray:
        key = int(round(self.gain_db / GAIN_STEP_DB))
        if key not in self._luts:
            g = 10.0 ** (self.gain_db / 20.0)
            self._luts[key] = np.rint(knee(g * np.arange(256.0))).astype(np.uint8)
        return self._luts[key]

    def apply(self, frame: np.ndarray) -> np.ndarray:
        """Shake, gain and knee ``frame`` (H, W, 3) uint8 in place (and return it), then meter
        it for the next frame's gain; clears :attr:`excess`."""
        import cv2

        w, h = self.size
        level = self.meter(frame)
        ker = shake_kernel(self.shake_path(self.frame_index))
        r = ker.shape[0] // 2
        union = None
        if self.boxes:
            b = np.array(self.boxes)
            union = (max(int(b[:, 0].min()) - r, 0), max(int(b[:, 1].min()) - r, 0),
                     min(int(b[:, 2].max()) + r, w), min(int(b[:, 3].max()) + r, h))
        frame[...] = cv2.filter2D(frame, -1, ker, borderType=cv2.BORDER_REPLICATE)
        lin = None
        if union is not None:
            x0, y0, x1, y1 = union
            ex = cv2.filter2D(np.ascontiguousarray(self.excess[y0:y1, x0:x1]), -1, ker,
                              borderType=cv2.BORDER_CONSTANT)
            lin = frame[y0:y1, x0:x1].astype(np.float32) + ex
            self.excess[y0:y1, x0:x1] = 0.0
        self.gain_log.append(self.gain_db)
        g = 10.0 ** (self.gain_db / 20.0)
        cv2.LUT(frame, self._lut(), dst=frame)
        if lin is not None:
            x0, y0, x1, y1 = union
            frame[y0:y1, x0:x1] = np.rint(knee(g * lin)).astype(np.uint8)
        self.boxes = []
        self._agc(level)
        self.frame_index += 1
        return frame


# ---------------------------------------------------------------------------------------------
# Random details of one brand
# ---------------------------------------------------------------------------------------------
_N_KNOTS = 4096
#: Most fibres a tuft has (its random tables' length).
_F_MAX = 200
#: The share of the tuft alight at insertion (the end the operator lit), and the share of the
#: brands lit at their frayed end.
_IGNITED_SHARE, _FRAYED_SHARE = 0.12, 0.75


@dataclass(frozen=True)
class TuftRandom:
    """Random details of one brand's look, fixed by the scene's seed (every camera sees the same
    brand): whether it was lit at its frayed end, the flame's spread time (s) over the tuft, a
    fibre's burn-through time (s), the burning band's least width (share of the tuft); per
    fibre (_F_MAX,): an extinction threshold, flicker frequencies (Hz) and phases of its
    flamelet, a tongue-length draw, a colour mix and brightness; slow noise (_F_MAX, n) on
    [0, 1] at 0.1 s knots (each fibre's flame going out and re-lighting); per segment
    (_F_MAX, S) draws (glowing spots); the brush's sway (2, n) on [0, 1]."""

    frayed: bool
    t_spread: float
    t_burn: float
    band_min: float
    lit_u: np.ndarray
    flick_f: np.ndarray
    flick_phase: np.ndarray
    tongue: np.ndarray
    mix: np.ndarray
    tone: np.ndarray
    lit_slow: np.ndarray
    seg_u: np.ndarray
    sway: np.ndarray

    @staticmethod
    def from_seed(seed: int) -> TuftRandom:
        rng = np.random.default_rng([int(seed), 2029])
        return TuftRandom(
            bool(rng.uniform() < _FRAYED_SHARE), float(rng.uniform(1.0, 3.0)),
            float(rng.uniform(2.0, 4.0)), float(rng.uniform(0.3, 0.4)),
            rng.uniform(0, 1, _F_MAX), rng.uniform(6.0, 12.0, (2, _F_MAX)),
            rng.uniform(0, 2 * np.pi, (2, _F_MAX)), rng.uniform(0.8, 1.2, _F_MAX),
            rng.uniform(0, 1, _F_MAX), rng.uniform(0.8, 1.2, _F_MAX),
            rng.uniform(0, 1, (_F_MAX, _N_KNOTS)), rng.uniform(0, 1, (_F_MAX, TUFT_SEGMENTS)),
            rng.uniform(0, 1, (2, _N_KNOTS)))


def burning_band(rnd: TuftRandom, t: float) -> tuple[float, float]:
    """The burning band (s_b, s_f) at time t s since insertion, in the tuft's coordinate s along
    its length from the ignited end (0) to the other (1): the front s_f spreads from the
    ignited share (0.12) to 1 in ``t_spread``; fibres burn through ``t_burn`` after the front
    passed them, so the burnt-out edge s_b follows, but the last ``band_min`` of the tuft
    burns on until flame-out."""
    t = max(float(t), 0.0)
    rate = (1.0 - _IGNITED_SHARE) / rnd.t_spread
    s_f = min(1.0, _IGNITED_SHARE + rate * t)
    s_b = 0.0 if t < rnd.t_burn else _IGNITED_SHARE + rate * (t - rnd.t_burn)
    return float(np.clip(min(s_b, 1.0 - rnd.band_min), 0.0, 1.0)), s_f


def smoulder_front(glow: float) -> float:
    """Where the glowing phase's smouldering front is (s, 0 at the ignited end) at glow level
    ``glow`` (the schedule's ``0.25 + 0.55 q^0.7``, q the char left): the share consumed,
    ``1 - q``."""
    q = np.clip((float(glow) - 0.25) / 0.55, 0.0, 1.0) ** (1.0 / 0.7)
    return float(1.0 - q)


# ---------------------------------------------------------------------------------------------
# The renderer
# ---------------------------------------------------------------------------------------------
#: Fresh stringybark fibres: weathered grey-brown outer fibres and red-brown inner ones (RGB);
#: black char; grey-white ash.
_FRESH_GREY = np.array([0.27, 0.23, 0.19])
_FRESH_RED = np.array([0.36, 0.21, 0.12])
_CHAR_ALBEDO = np.array([0.045, 0.041, 0.038])
_ASH_ALBEDO = np.array([0.62, 0.61, 0.58])
#: Soot emissivity of the flame brush (per unit of its width); its base and tip temperatures
#: (K); its light on the fibres; a flamelet's width (m) at its base.
_SOOT_EMISSIVITY = 0.035
_T_BASE, _T_TIP = 1500.0, 1230.0
_FLAME_LIGHT = 2.5
_FLAMELET_W = 0.006
#: Smoke: optical depth at its source (times the glow), its width there (m), the height (m) it
#: is followed to, its single-scattering albedo.
_SMOKE_TAU, _SMOKE_W0, _SMOKE_H, _SMOKE_ALBEDO = 0.5, 0.006, 0.15, 0.85
#: Half-width (share of the tuft) of the smouldering front.
_FRONT_HALF = 0.12


@dataclass
class _Plan:
    """One frame's geometry in the tunnel frame."""

    a: np.ndarray            # (n, 3) segment starts
    b: np.ndarray            # (n, 3) segment ends
    radius: np.ndarray       # (n,) drawn radius, m
    rgb: np.ndarray          # (n, 3) reflected plus emitted light, RGB 8-bit units
    flame_pts: np.ndarray    # (M, 3)
    flame_rgb: np.ndarray    # (M, 3) emitted power per sample, RGB (8-bit units x m^2)
    smoke_pts: np.ndarray    # (K, 3)
    smoke_o: np.ndarray      # (K,) optical depth x area per sample, m^2
    smoke_sig: np.ndarray    # (K,) blur of each sample, m
    base: np.ndarray         # (3,) the flame base's centroid (the alight fibres'); NaN if none


class TuftRenderer:
    """Draws the ``tuft`` appearance into frames of one camera (used by
    :class:`~fbtrack.synth.appearance.BodyRenderer` for the ``tuft`` flame model); light above
    255 goes to the camera's :class:`TuftSensor`."""

    N_LEVELS, N_SUB, MAX_ANCHORS = 10, 3, 90

    def __init__(self, body, settings, shape: str, seed: int, sensor: TuftSensor) -> None:
        self.body, self.s, self.shape, self.sensor = body, settings, shape, sensor
        self.camera, self.scene = body.camera, body.scene
        self.rnd = TuftRandom.from_seed(seed)

    # -- where it burns ------------------------------------------------------------------------
    def fibre_s(self, dims: np.ndarray) -> np.ndarray:
        """Each segment's place s (F, S) along the tuft from its ignited end (0) to the other
        (1) (by its midpoint's body x)."""
        fib = tuft_fibres(dims)
        x = 0.5 * (fib.points[:, 1:, 0] + fib.points[:, :-1, 0])
        lo, hi = fib.points[..., 0].min(), fib.points[..., 0].max()
        # The frayed end is at -root / 2 of body x.
        lit_end = -fib.root if self.rnd.frayed else fib.root
        s = (x - lo) / (hi - lo)
        return 1.0 - s if lit_end > 0 else s

    def alight(self, dims: np.ndarray, t: float, level: float) -> np.ndarray:
        """Which segments (F, S) bool carry a flame at time t s at burning rate ``level``
        (0..1): those in the burning band whose fibre has not gone out (partial extinction:
        a fibre is out while its threshold plus a slow wander exceeds 0.35 + 0.6 level)."""
        s = self.fibre_s(dims)
        s_b, s_f = burning_band(self.rnd, t)
        n_f = s.shape[0]
        wander = _knots(self.rnd.lit_slow[:n_f], t) - 0.5
        lit = self.rnd.lit_u[:n_f] + 0.35 * wander < 0.35 + 0.6 * min(level, 1.0)
        return (s >= s_b) & (s <= s_f) & lit[:, None]

    def plan(self, state: dict, t: float, light: float) -> _Plan:
        """The fibres' segments with their light and emission, the flame's and the smoke's
        samples, for the body at ``state`` at time t (LED gain ``light``)."""
        from fbtrack.synth.scene import led_irradiance

        p = np.asarray(state["position"], float)
        R = np.asarray(state["R"], float)
        dims = np.asarray(state["dims"], float)
        fib = tuft_fibres(dims)
        rnd, s = self.rnd, self.s
        n_f = len(fib.radius)
        fl = float(state.get("flame", 0.0)) * s.flame_gain
        glow = float(state.get("glow", 0.0)) * s.glow_gain
        phase = str(state.get("phase", "burnout"))
        pts = fib.points @ R.T + p                                  # (F, S + 1, 3)
        a, b = pts[:, :-1], pts[:, 1:]
        mid = 0.5 * (a + b)
        tang = b - a
        tang /= np.maximum(np.linalg.norm(tang, axis=-1, keepdims=True), 1e-12)
        sc = self.fibre_s(dims)                                     # (F, S)
        radius = np.broadcast_to(fib.radius[:, None], sc.shape).copy()
        mix = rnd.mix[:n_f, None, None]
        fresh = ((1 - mix) * _FRESH_GREY + mix * _FRESH_RED) * rnd.tone[:n_f, None, None]
        fresh = np.broadcast_to(fresh, sc.shape + (3,))
        char_w = np.zeros(sc.shape)       # share of char in each segment's albedo
        ash_w = np.zeros(sc.shape)
        T = np.zeros(sc.shape)            # glowing temperature (K), 0: none
        eps = np.zeros(sc.shape)          # its emissivity x the share of the segment seen
        u_seg = rnd.seg_u[:n_f]
        alight = np.zeros(sc.shape, bool)
        smoke_src = np.zeros(sc.shape, bool)
        if phase == "flaming":
            s_b, s_f = burning_band(rnd, t)
            # Char forms where the flame has passed: fresh ahead of the front, charring in the
            # band, black behind it.
            char_w = _smoothstep(0.0, 0.12, s_f - sc)
            alight = self.alight(dims, t, fl) if fl > 1e-3 else alight
            # Burnt-through fibres glow as thin lines (thinner: the char shrinks).
            burnt = sc < s_b
            T = np.where(burnt, 880.0 + 180.0 * glow * (0.8 + 0.4 * u_seg), 0.0)
            eps = np.where(burnt, 0.9, 0.0)
            radius = np.where(burnt, 0.6 * radius, radius)
            # Char under the flame: a few glowing spots.
            spot = ~burnt & (sc <= s_f) & (u_seg < 0.08)
            T = np.where(spot, 950.0 + 1500.0 * u_seg, T)
            eps = np.where(spot, 0.5 * glow, eps)
        elif phase == "glowing":
            s_g = smoulder_front(state.get("glow", 0.0))
            d = sc - s_g
            near = np.abs(d) < _FRONT_HALF
            behind = d <= -_FRONT_HALF
            char_w = np.ones(sc.shape)
            ash_w = np.where(behind, 0.85, np.where(near, _smoothstep(
                _FRONT_HALF, -_FRONT_HALF, d) * 0.5, 0.0))
            prof = np.clip(1.0 - np.abs(d) / _FRONT_HALF, 0.0, 1.0) ** 0.5
            T = np.where(near, 850.0 + 250.0 * glow * prof * (0.85 + 0.3 * u_seg), 0.0)
            eps = np.where(near, 0.9, 0.0)
            # Ahead of the front the char glows only in rare spots; behind, the ash is thin.
            spot = (d >= _FRONT_HALF) & (u_seg < 0.04)
            T = np.where(spot, 800.0 + 100.0 * glow, T)
            eps = np.where(spot, 0.4, eps)
            radius = np.where(behind, 0.7 * radius, radius)
            smoke_src = near & (u_seg < 0.5)
        else:
            char_w = np.ones(sc.shape)
            ash_w = 0.45 + 0.4 * u_seg
            radius = 0.75 * radius
        albedo = ((1 - char_w)[..., None] * fresh + char_w[..., None] * (
            (1 - ash_w)[..., None] * _CHAR_ALBEDO + ash_w[..., None] * _ASH_ALBEDO))
        irr = float(led_irradiance(self.body.tunnel, p[None])[0]) * light + 0.03
        dirs = self.body._led_dirs(p)
        if len(dirs):
            # A thin fibre scatters the part of the light across its axis.
            cross = np.sqrt(np.clip(1.0 - (tang @ dirs.T) ** 2, 0.0, 1.0)).mean(axis=-1)
        else:
            cross = np.full(sc.shape, 0.7)
        rgb = albedo * (255.0 * irr * (0.3 + 0.75 * cross))[..., None]
        hot = T > 0
        if hot.any():
            rgb[hot] += eps[hot][:, None] * tuft_blackbody_rgb(T[hot])
        f_pts, f_rgb = np.zeros((0, 3)), np.zeros((0, 3))
        base = np.full(3, np.nan)
        if alight.any() and s.flame_height > 0:
            f_pts, f_rgb, base, strength = self._flame(mid, alight, fl, t)
            if len(f_pts):
                # The flame lights the fibres near it (1/d^2 from its lower part).
                src = base + np.array([0.0, 0.0, 0.25 * s.flame_height])
                dist = np.linalg.norm(mid - src, axis=-1)
                ref = 0.02
                fall = (ref / np.maximum(dist, ref)) ** 2
                c = tuft_soot_rgb(1450.0)
                rgb += albedo * (_FLAME_LIGHT * strength * fall)[..., None] * (255.0 * c / c[1])
        sm_p, sm_o, sm_s = self._smoke(mid, smoke_src, glow, t)
        return _Plan(a.reshape(-1, 3), b.reshape(-1, 3), radius.reshape(-1),
                     rgb.reshape(-1, 3), f_pts, f_rgb, sm_p, sm_o, sm_s, base)

    def _flame(self, mid: np.ndarray, alight: np.ndarray, level: float, t: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """The flame's samples (M, 3), their emitted power (M, 3) RGB x m^2, its base's
        centroid (3,) and strength (0..1), over the exposure (N_SUB times): each alight fibre
        (up to MAX_ANCHORS of them, spread over the band) anchors a flamelet at its alight
        segments' centroid, its tongue rising along +z and flickering at its own 6-12 Hz; the
        tongues lean in towards the brush's axis as they rise (they merge)."""
        rnd, s = self.rnd, self.s
        fi, si = np.nonzero(alight)
        anchors = np.zeros((0, 3))
        ids = np.zeros(0, int)
        if len(fi):
            uniq = np.unique(fi)
            sums = np.zeros((alight.shape[0], 3))
            np.add.at(sums, fi, mid[fi, si])
            cnt = np.bincount(fi, minlength=alight.shape[0])
            anchors = sums[uniq] / cnt[uniq, None]
            ids = uniq
        base = np.average(mid[fi, si], axis=0) if len(fi) else np.full(3, np.nan)
        if len(anchors) == 0:
            return np.zeros((0, 3)), np.zeros((0, 3)), base, 0.0
        if len(anchors) > self.MAX_ANCHORS:
            keep = np.linspace(0, len(anchors) - 1, self.MAX_ANCHORS).round().astype(int)
            anchors, ids = anchors[keep], ids[keep]
        share = len(fi) / alight.size
        lv = min(level, 1.0)
        # Heskestad-like: the flame's length grows with its heat release, ~ (burning share)^0.4.
        H = s.flame_height * (0.35 + 0.75 * lv) * float(np.clip((share / 0.5) ** 0.4, 0.4, 1.3))
        cx, cy = base[0], base[1]
        spread = np.sqrt(np.mean((anchors[:, 0] - cx) ** 2 + (anchors[:, 1] - cy) ** 2))
        width = max(2.0 * spread, _FLAMELET_W)
        n_z, n_a = self.N_LEVELS, len(anchors)
        zeta = (np.arange(n_z) + 0.5) / n_z
        T = _T_BASE - (_T_BASE - _T_TIP) * zeta ** 1.2
        col = tuft_soot_rgb(T)                                          # (n_z, 3)
        prof = _smoothstep(0.0, 0.12, zeta) * (1.0 - zeta ** 2)
        out_p, out_c = [], []
        for k in range(self.N_SUB):
            tk = t + s.exposure * ((k + 0.5) / self.N_SUB - 0.5)
            ff = rnd.flick_f[:, ids]
            ph = rnd.flick_phase[:, ids]
            flick = (0.3 * np.sin(2 * np.pi * ff[0] * tk + ph[0])
                     + 0.15 * np.sin(2 * np.pi * ff[1] * tk + ph[1]))
            h_i = H * rnd.tongue[ids] * (0.6 + flick)                     # (n_a,)
            sway = (_knots(rnd.sway, tk) - 0.5) * s.flame_wobble * H
            lean = 0.6 * zeta[None, :, None]
            xy = (anchors[:, None, :2] * (1 - lean) + np.array([cx, cy])[None, None, :] * lean
                  + (zeta[None, :, None] ** 1.5) * sway[None, None, :])
            z = anchors[:, None, 2] + zeta[None, :] * h_i[:, None]
            out_p.append(np.concatenate([xy, z[..., None]], axis=-1).reshape(-1, 3))
            # Each level's power: the brush's radiance over its width and the level's height,
            # shared by the tongues.
            pw = _SOOT_EMISSIVITY * lv * prof[None, :] * width * h_i[:, None] / n_z / n_a
            out_c.append((pw[..., None] * col[None, :, :]).reshape(-1, 3))
        f_pts = np.concatenate(out_p)
        f_rgb = np.concatenate(out_c) / self.N_SUB
        return f_pts, f_rgb, base, lv * min(H / max(s.flame_height, 1e-3), 1.5)

    def _smoke(self, mid: np.ndarray, src: np.ndarray, glow: float, t: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The smoke's samples (K, 3), their optical depth x area (K,) m^2 and blur (K,) m: a
        column from each smouldering segment (up to 60) rising along +z to _SMOKE_H, widening
        (4 mm + 0.25 of its height) as it dilutes, its optical depth times width conserved."""
        empty = np.zeros((0, 3)), np.zeros(0), np.zeros(0)
        fi, si = np.nonzero(src)
        if len(fi) == 0 or glow <= 1e-3:
            return empty
        pts = mid[fi, si]
        if len(pts) > 60:
            pts = pts[np.linspace(0, len(pts) - 1, 60).round().astype(int)]
        n_z = 12
        zeta = (np.arange(n_z) + 0.5) / n_z
        h = zeta * _SMOKE_H
        wid = _SMOKE_W0 + 0.25 * h
        # It puffs and drifts: a slow sideways wander growing with height.
        drift = (_knots(self.rnd.sway, t + 7.0) - 0.5)[None, None, :] * 0.3 * h[None, :, None]
        xy = pts[:, None, :2] + drift
        z = pts[:, None, 2] + h[None, :]
        p = np.concatenate([xy, np.broadcast_to(z[..., None], xy.shape[:2] + (1,))], -1)
        # The front's smoke, tau0 x its width at the source, shared by the columns; each
        # sample carries tau x width x its height step (conserved as it widens).
        spread = float(np.sqrt(np.mean(np.sum((pts[:, :2] - pts[:, :2].mean(0)) ** 2, 1))))
        front_w = max(2.0 * spread, _SMOKE_W0)
        o = np.full((len(pts), n_z), _SMOKE_TAU * glow * front_w * (_SMOKE_H / n_z) / len(pts))
        o *= 1.0 - _smoothstep(0.6, 1.0, zeta)[None, :]
        return p.reshape(-1, 3), o.reshape(-1), np.broadcast_to(0.5 * wid, o.shape).reshape(-1)

    # -- drawing -------------------------------------------------------------------------------
    def draw(self, frame: np.ndarray, states: list[dict], times: np.ndarray, light: float,
             ghosts: bool = True) -> None:
        """Draw the tuft, its flame and smoke (and their reflections) for the sub-frame
        ``states`` at ``times`` into ``frame`` (H, W, 3) uint8 BGR, in place."""
        st, t, vel = exposure_mid(states, times)
        plan = self.plan(st, t, light)
        if ghosts and self.s.ghost_gain > 0:
            for face in self.body.mirrors:
                self._render(frame, plan, st, vel, light, face, self.body.window_masks[face],
                             self.scene.reflectance, self.s.ghost_gain, 2)
        self._render(frame, plan, st, vel, light, None, self.scene.aperture, None, 1.0,
                     max(6, self.s.supersample))

    def render_layers(self, plan: _Plan, state: dict, vel: np.ndarray, face: str | None,
                      ss: int, frame_shape: tuple[int, int]
                      ) -> tuple[tuple[int, int, int, int], np.ndarray, np.ndarray,
                                 np.ndarray, np.ndarray] | None:
        """The fibres' coverage (rh, rw), their light (rh, rw, 3) BGR, the flame's light
        (rh, rw, 3) BGR and the smoke's optical depth (rh, rw) on a pixel box (x0, y0, x1, y1),
        motion-blurred over the exposure; None when nothing is seen. Fibres are drawn far to
        near as lines of their projected width on a supersampled box (``ss``)."""
        import cv2

        cam = self.camera
        mir = self.body._mirror
        A, B = plan.a, plan.b
        fp, sp = plan.flame_pts, plan.smoke_pts
        pos = np.asarray(state["position"], float)
        if face is not None:
            A, B, fp, sp, pos = (mir(x, face) for x in (A, B, fp, sp, pos))
        n = len(A)
        allp = np.concatenate([A, B, fp, sp])
        uv = cam.project(allp)
        dep = cam.depth(allp)
        uva, uvb = uv[:n], uv[n:2 * n]
        uvf, uvs = uv[2 * n:2 * n + len(fp)], uv[2 * n + len(fp):]
        da, db = dep[:n], dep[n:2 * n]
        ok = (np.all(np.isfinite(uva), 1) & np.all(np.isfinite(uvb), 1) & (da > 0) & (db > 0))
        okf = np.all(np.isfinite(uvf), 1) & (dep[2 * n:2 * n + len(fp)] > 0)
        oks = np.all(np.isfinite(uvs), 1) & (dep[2 * n + len(fp):] > 0)
        k_px = cam.pixels_per_metre(pos)
        m = cam.project(np.array([pos - 0.5 * self.s.exposure * vel,
                                  pos + 0.5 * self.s.exposure * vel]))
        motion = m[1] - m[0] if np.all(np.isfinite(m)) else np.zeros(2)
        sig_f = max(0.004 * k_px, 0.6)
        sig_s = float(plan.smoke_sig.max()) * k_px if len(sp) else 0.0
        pad = int(np.ceil(3 * max(sig_f, sig_s) + np.abs(motion).max())) + 3
        pts = np.concatenate([uva[ok], uvb[ok], uvf[okf], uvs[oks]])
        if len(pts) == 0:
            return None
        roi = padded_roi(pts, pad, frame_shape)
        if roi is None:
            return None
        x0, y0, x1, y1 = roi
        rw, rh = x1 - x0, y1 - y0
        fib = np.zeros((rh, rw, 4), np.float32)
        if ok.any():
            fib = self._fibres(uva[ok], uvb[ok], 0.5 * (da + db)[ok], plan.radius[ok],
                               plan.rgb[ok], k_px, (x0, y0, x1, y1), ss)
        emit = np.zeros((rh, rw, 3), np.float32)
        if okf.any():
            canvas = splat(uvf[okf] - [x0, y0], plan.flame_rgb[okf][:, ::-1] * k_px * k_px,
                           rw, rh)
            emit = cv2.GaussianBlur(canvas, (0, 0), sig_f)
        tau = np.zeros((rh, rw, 1), np.float32)
        if oks.any():
            sel = np.nonzero(oks)[0]
            sig = plan.smoke_sig[sel] * k_px
            # Two blur widths: the lower (narrow) and upper (wide) halves of the columns.
            cut = np.median(sig)
            for band in (sig <= cut, sig > cut):
                if band.any():
                    canvas = splat(uvs[sel[band]] - [x0, y0],
                                   (plan.smoke_o[sel[band]] * k_px * k_px)[:, None], rw, rh)
                    tau += cv2.GaussianBlur(canvas, (0, 0), max(float(sig[band].mean()),
                                                                0.6))[..., None]
        layers = np.concatenate([fib, emit, tau], axis=2)
        layers = motion_blur(layers, motion)
        return ((x0, y0, x1, y1), layers[..., 3], layers[..., 0:3], layers[..., 4:7],
                layers[..., 7])

    def _fibres(self, uva: np.ndarray, uvb: np.ndarray, depth: np.ndarray, radius: np.ndarray,
                rgb: np.ndarray, k_px: float, box: tuple[int, int, int, int], ss: int
                ) -> np.ndarray:
        """Fibre segments (n) as lines, far to near (each covering those behind it), on the
        box: light (BGR) and coverage, (rh, rw, 4) float32."""
        import cv2

        x0, y0, x1, y1 = box
        rw, rh = x1 - x0, y1 - y0
        bss = int(max(2, min(ss, 1400 // max(rw, rh, 1))))
        canvas = np.zeros((rh * bss, rw * bss, 4), np.float32)
        shift = 4
        off = np.array([x0 - 0.5, y0 - 0.5])
        fa = np.rint(((uva - off) * bss - 0.5) * (1 << shift)).astype(np.int64)
        fb = np.rint(((uvb - off) * bss - 0.5) * (1 << shift)).astype(np.int64)
        thick = np.maximum(1, np.rint(2.0 * radius * k_px * bss)).astype(int)
        order = np.argsort(-depth, kind="stable")
        col = np.concatenate([rgb[:, ::-1], np.ones((len(rgb), 1))], axis=1)
        for i in order:
            cv2.line(canvas, (int(fa[i, 0]), int(fa[i, 1])), (int(fb[i, 0]), int(fb[i, 1])),
                     tuple(float(c) for c in col[i]), int(thick[i]), cv2.LINE_8, shift)
        out = cv2.resize(canvas, (rw, rh), interpolation=cv2.INTER_AREA)
        return np.concatenate([out[..., :3], out[..., 3:]], axis=2)

    def _render(self, frame: np.ndarray, plan: _Plan, state: dict, vel: np.ndarray,
                light: float, face: str | None, mask: np.ndarray, weight: np.ndarray | None,
                gain: float, ss: int) -> None:
        from fbtrack.synth.scene import led_irradiance

        got = self.render_layers(plan, state, vel, face, ss, frame.shape[:2])
        if got is None:
            return
        box, cov, col, emit, tau = got
        m3 = window_weights(mask, weight, gain, box)
        if m3 is None:
            return
        cov3 = cov[..., None]
        out = self.sensor.linear(frame, box) * (1 - m3 * cov3) + m3 * col
        # The flame burns among the fibres: those in front hide half of it.
        out += m3 * emit * (1.0 - 0.5 * cov3)
        if tau.max() > 0:
            p = np.asarray(state["position"], float)
            irr = float(led_irradiance(self.body.tunnel, p[None])[0]) * light + 0.03
            smoke_rgb = np.array([1.0, 0.98, 0.96], np.float32) * (
                _SMOKE_ALBEDO * 255.0 * irr)
            veil = m3 * (1.0 - np.exp(-tau * (1.0 - 0.5 * cov)))[..., None]
            out = out * (1.0 - veil) + veil * smoke_rgb
        self.sensor.write(frame, box, out)

    # -- embers --------------------------------------------------------------------------------
    def draw_embers(self, frame: np.ndarray, embers: list, times: np.ndarray) -> None:
        """Draw the embers alive during the exposure: glowing fibre fragments (3-4 x the
        ember's size long, 0.6 mm thick) tumbling end over end (40-120 rad/s), 950-1150 K
        cooling as they fade, 12 samples over the exposure."""

        if self.s.ember_gain <= 0 or not embers:
            return
        cam = self.camera
        t = float(np.asarray(times, float).mean())
        e = self.s.exposure
        sub = t + e * ((np.arange(12) + 0.5) / 12 - 0.5)
        h, w = frame.shape[:2]
        along = np.linspace(-0.5, 0.5, 7)
        for j, ember in enumerate(embers):
            got = ember_samples(ember, sub)
            if got is None:
                continue
            _, _, ts, pos, bright = got
            rng = np.random.default_rng([j, 77])
            spin, ph = rng.uniform(40.0, 120.0), rng.uniform(0, 2 * np.pi)
            ax = rng.normal(size=3)
            ax /= np.linalg.norm(ax)
            perp = np.cross(ax, [0.0, 0.0, 1.0] if abs(ax[2]) < 0.9 else [1.0, 0.0, 0.0])
            perp /= np.linalg.norm(perp)
            length = float(ember.size) * rng.uniform(3.0, 4.0)
            ang = spin * ts + ph
            d = np.cos(ang)[:, None] * ax + np.sin(ang)[:, None] * perp
            samples = (pos[:, None, :] + length * along[None, :, None] * d[:, None, :])
            samples = samples.reshape(-1, 3)
            T = 950.0 + 200.0 * np.clip(bright, 0, 1)
            pw = (0.9 * tuft_blackbody_rgb(T) * 0.0006 * length / len(along) * self.s.ember_gain
                  / len(sub))
            hit = splat_points(cam, samples, pw, (w, h), self.scene.aperture)
            if hit is None:
                continue
            box, canvas = hit
            self.sensor.write(frame, box, self.sensor.linear(frame, box) + canvas)
