"""The ``lifted`` appearance (HELD OUT of all detector and estimator tuning, issue 12): a thick
bark or wood chunk under a lifted, intermittent flame, ash-coated glowing char that sheds ash
flakes, and a different camera (depth of field, a filmic tone curve with highlight roll-off,
photon and row-banding noise, another x264 setting).

Written from physical descriptions of burning wood and bark in a strong up-flow and of real
cameras (docs/twin.md, "lifted (held out)", gives the numbers and why), never from what the
detector assumes. Tunnel frame, m, s, K; the air flows up (+z), so the flame, the ash and the
sparks are carried *downstream*, up.

- **Body** (:func:`fbtrack.synth.body_shapes.chunk_mesh`): a rounded, lumpy box with broken
  faces filling the run's L x W x D, drawn as a closed quad mesh (back faces culled); its
  volume centroid is the truth's centre.
- **Flame** (lifted): the stagnation flow past a bluff body strains the flame beyond what it
  can hold at the body, so its base stands off downstream, near the end of the wake's
  recirculation bubble, by a lift-off height of 0.5-2 body thicknesses that wanders (slow
  noise, higher at a low burning rate and around a blow-off). It puffs at
  ``f = St u / d`` (``St`` 0.035-0.06 per brand, ``u`` the air speed past the brand 4.5-7 m/s,
  ``d`` the body's volume-equivalent size; clipped to 3-8 Hz): its length swings by +-30 %, a
  neck travels up at 0.55 u and a pocket of burning gas is shed once a cycle. Local
  blow-offs (0.5 per s, 0.1-0.5 s long) shrink it (half of them) or put it out (the other
  half) until it re-attaches. Its base is a dim blue ring (CH* and C2* chemiluminescence:
  a few DN), then luminous soot (1600 K cooling to 1250 K at the tip, emissivity ~
  lambda^-1.2) in a brush wider than the body (1.1-1.35 x its width) whose tip tears into
  tongues. It lights the body's downstream (upper) faces: a warm rim on dark char with a few
  small glowing spots.
- **Glowing**: a grey-white ash layer (albedo 0.65) spreads over the char (albedo 0.045) as
  it is consumed, so the body grows *lighter* through the phase (low contrast against the
  walls); the glow (820-1090 K) shows only in the ash's cracks and at the edges and corners,
  hotter on the upstream (-z) faces where the flow stagnates, dimming with the glow schedule.
  Ash flakes (1.5 per s, 2-5 mm) detach and are carried up, 1050-1200 K at first, cooling
  in ~0.12 s.
- **Camera** (:class:`LiftedSensor` and :func:`defocus_diameter_px`): a 35 mm-format sensor
  behind an f/1.4 lens, focused 8 % short of the section's axis at 0.9 m: a thin-lens
  defocus disc on the brand (and its sparks and flakes) whose size follows its distance
  from the focus plane; the light is kept linear above the 8-bit white up to the sensor's
  full well (4 x white) and mapped by a filmic curve (the ACES fit of Narkowicz 2015: a toe
  and a soft shoulder, 255 only at full well); photon (Poisson) noise, read noise and
  per-row read-out banding in linear light; x264 ``faster`` at a CRF 4 above the other
  looks' (:func:`fbtrack.synth.appearance.appearance_for_preset`). No lens distortion is
  added: the calibration holds.

Reflections in the side windows are drawn from the mirrored geometry, as for the other looks.
The truth is untouched: ``truth/<camera>.csv`` u, v are the chunk's centre of mass projected.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from fbtrack.synth.body_shapes import chunk_mesh
from fbtrack.synth.flames_quill import _knots, _smoothstep
from fbtrack.synth.flames_ribbon import CHEMILUMINESCENCE_LINES
from fbtrack.synth.flames_soot import ember_samples, exposure_mid, window_weights
from fbtrack.synth.mesh_layers import MeshStyle, mesh_layers, splat
from fbtrack.synth.spectral import SpectralCamera, gaussian_filters

__all__ = [
    "F_NUMBER",
    "FULL_WELL",
    "LIFTED_LUX",
    "OUTPUT_NOISE_SHARE",
    "LiftedRandom",
    "LiftedRenderer",
    "LiftedSensor",
    "blowoff_level",
    "defocus_diameter_px",
    "disc_kernel",
    "filmic",
    "focus_distance",
    "lift_off_height",
    "lifted_blackbody_rgb",
    "lifted_soot_rgb",
    "puff_frequency",
]

# ---------------------------------------------------------------------------------------------
# Radiometry of the lifted look's camera
# ---------------------------------------------------------------------------------------------
_LAMBDA_NM = np.arange(380.0, 801.0, 2.0)
#: Illuminance (lux) of the LEDs on a surface at LED irradiance 1 that reads 255 (the exposure)
#: and the LEDs' colour temperature (K; the camera is white-balanced to it).
LIFTED_LUX = 80.0
LED_CCT = 5600.0
#: Spectral exponent of wood-fire soot's emissivity in the visible (eps ~ lambda^-a).
SOOT_ALPHA = 1.2


def lifted_camera_response(lambda_nm: np.ndarray = _LAMBDA_NM) -> np.ndarray:
    """Relative spectral sensitivities (3, n) (R, G, B): R 610 +- 42 nm, G 535 +- 40 nm,
    B 460 +- 30 nm, behind an IR-cut filter (50 % at 660 nm)."""
    return gaussian_filters(lambda_nm, ((610.0, 42.0), (535.0, 40.0), (460.0, 30.0)), (660.0, 10.0))


#: The lifted look's camera as seen by light (white-balanced to the LEDs).
_CAMERA = SpectralCamera(lifted_camera_response, LIFTED_LUX, LED_CCT, SOOT_ALPHA, _LAMBDA_NM)


def lifted_blackbody_rgb(T: np.ndarray | float) -> np.ndarray:
    """Pixel value (..., 3) RGB of a blackbody at T (...) K through the lifted look's camera."""
    return _CAMERA.blackbody_rgb(T)


def lifted_soot_rgb(T: np.ndarray | float) -> np.ndarray:
    """Pixel value (..., 3) RGB of soot (emissivity 1 at 550 nm, ~ lambda^-1.2) at T (...) K."""
    return _CAMERA.soot_rgb(T)


@lru_cache(maxsize=1)
def _blue_rgb() -> np.ndarray:
    """Colour (3,) RGB of the flame base's CH* / C2* bands, normalised to its largest channel."""
    return _CAMERA.bands_rgb(CHEMILUMINESCENCE_LINES)


# ---------------------------------------------------------------------------------------------
# The lens: depth of field
# ---------------------------------------------------------------------------------------------
#: Sensor width (m: a 35 mm-format sensor read out at the rig's image width) and the lens's
#: f-number; the operator focused on a target on the section's axis at FOCUS_POINT (m), and the
#: focus sits FOCUS_SHORT of that distance (focused by eye at full aperture).
SENSOR_WIDTH_M = 0.036
F_NUMBER = 1.4
FOCUS_POINT = (0.0, 0.0, 0.9)
FOCUS_SHORT = 0.92


def _f_px(camera) -> float:
    return float(np.sqrt(camera.K[0, 0] * camera.K[1, 1]))


def focus_distance(camera) -> float:
    """Distance (m, along the optical axis) of the camera's plane of sharp focus."""
    return FOCUS_SHORT * float(camera.depth(np.asarray(FOCUS_POINT, float)[None])[0])


def defocus_diameter_px(camera, depth: float | np.ndarray) -> np.ndarray:
    """Diameter (px, at the camera's image size) of the thin-lens blur disc of points at
    ``depth`` m along the optical axis: ``A f_px |1/s_f - 1/s|``, A = f / N the aperture's
    diameter (f = f_px x the pixel pitch, SENSOR_WIDTH_M over the image width), s_f the focus
    distance (:func:`focus_distance`; ``s_f >> f``)."""
    f_px = _f_px(camera)
    f_m = f_px * SENSOR_WIDTH_M / float(camera.image_size[0])
    aperture = f_m / F_NUMBER
    s = np.maximum(np.asarray(depth, float), 1e-3)
    return aperture * f_px * np.abs(1.0 / focus_distance(camera) - 1.0 / s)


def disc_kernel(diameter_px: float) -> np.ndarray | None:
    """Normalised kernel (n, n) float32 of a uniform disc of ``diameter_px`` (anti-aliased: its
    coverage of each pixel, 8 x 8 samples); None below 0.5 px (no visible blur)."""
    d = float(diameter_px)
    if d < 0.5:
        return None
    r = 0.5 * d
    n = 2 * int(np.ceil(r)) + 1
    c = 0.5 * (n - 1)
    sub = (np.arange(8 * n) + 0.5) / 8.0 - 0.5
    X, Y = np.meshgrid(sub - c, sub - c)
    inside = (X * X + Y * Y <= r * r).astype(np.float32)
    ker = inside.reshape(n, 8, n, 8).mean(axis=(1, 3))
    return (ker / ker.sum()).astype(np.float32)


# ---------------------------------------------------------------------------------------------
# The sensor: full well, filmic tone curve, photon and read noise, row banding
# ---------------------------------------------------------------------------------------------
#: Full well in units of the 8-bit white (255 DN of linear light): highlights up to it roll off.
FULL_WELL = 4.0
#: Exposure of the filmic curve (scene-linear white 1 -> 0.8 on the ACES fit's input).
TONE_EXPOSURE = 0.8
#: Share of the preset's noise added after the tone curve (by the twin's noise bank); the
#: sensor's photon and read noise are set from it (at the standard preset's 2.5 DN total:
#: 25 e-/DN, read noise 1.2 DN, row banding 0.9 DN).
OUTPUT_NOISE_SHARE = 0.4
_E_PER_DN, _READ_DN, _ROW_DN = 25.0, 1.2, 0.9


def _aces(x: np.ndarray | float) -> np.ndarray:
    return x * (2.51 * x + 0.03) / (x * (2.43 * x + 0.59) + 0.14)


def filmic(x: np.ndarray | float) -> np.ndarray:
    """The camera's tone curve: linear light x (...) in 8-bit units (255 = nominal white) ->
    output DN (...): Narkowicz's ACES fit ``x(2.51x + 0.03) / (x(2.43x + 0.59) + 0.14)`` at
    exposure TONE_EXPOSURE, normalised so that the full well (FULL_WELL x 255) maps to 255 (a
    toe and a soft shoulder: 255 -> ~200, 510 -> ~236); increasing, saturating at full well."""
    t = np.clip(np.asarray(x, float) / 255.0, 0.0, FULL_WELL)
    return 255.0 * _aces(TONE_EXPOSURE * t) / _aces(TONE_EXPOSURE * FULL_WELL)


class LiftedSensor:
    """The lifted look's sensor, applied to each whole frame (H, W, 3) BGR before the twin's
    output noise. The brand's renderer keeps the light above 255 of each pixel it draws in
    :attr:`excess` (linear, per channel); :meth:`apply` adds photon noise (variance x / g, g
    e-/DN) and read noise (Gaussian) from a bank of standard normal noise read at a random
    offset, adds an offset per row (read-out banding: rows of a long random sequence read from
    a random start, new each frame), and maps the
    linear light through :func:`filmic`. Noise strengths follow the preset's ``noise_sigma``
    (see OUTPUT_NOISE_SHARE); fixed per camera (its name) and seed."""

    PAD = 61
    ROW_PAD = 1021

    def __init__(self, camera, settings, seed: int = 0) -> None:
        w, h = camera.image_size
        self.size = (w, h)
        k = float(settings.noise_sigma) / (OUTPUT_NOISE_SHARE * 2.5)
        self.rng = np.random.default_rng([int(seed), zlib.crc32(camera.name.encode()), 3301])
        self.e_per_dn = _E_PER_DN / max(k * k, 1e-12)
        self.read_dn, self.row_dn = _READ_DN * k, _ROW_DN * k
        self.noisy = k > 0
        xs = np.arange(256.0)
        self.sigma_lut = np.clip(np.rint(16.0 * self.sigma(xs)), 0, 255).astype(np.uint8)
        self.lut = np.clip(np.rint(filmic(xs)), 0, 255).astype(np.uint8)
        self.excess = np.zeros((h, w, 3), np.float32)
        self.boxes: list[tuple[int, int, int, int]] = []
        if self.noisy:
            # Standard normal noise x 32, split into its positive and negative parts (uint8:
            # saturating OpenCV arithmetic, as the twin's noise bank does).
            bank = np.rint(32.0 * self.rng.standard_normal((h + self.PAD, w + self.PAD, 3),
                                                           dtype=np.float32))
            self.pos = np.clip(bank, 0, 255).astype(np.uint8)
            self.neg = np.clip(-bank, 0, 255).astype(np.uint8)
            # Row offsets (DN) of a long random sequence, as whole rows of the picture: each
            # frame reads them from a random start (new banding each frame, cheap to add).
            rows = np.rint(self.rng.normal(0.0, self.row_dn, h + self.ROW_PAD))
            self.row_values = rows
            full = np.broadcast_to(rows[:, None, None], (h + self.ROW_PAD, w, 3))
            self.row_pos = np.clip(full, 0, 255).astype(np.uint8)
            self.row_neg = np.clip(-full, 0, 255).astype(np.uint8)

    def sigma(self, x: np.ndarray) -> np.ndarray:
        """Noise (1-sigma DN, linear) at linear signal x (...) DN: photon and read noise."""
        if not self.noisy:
            return np.zeros_like(np.asarray(x, float))
        return np.sqrt(self.read_dn**2 + np.maximum(np.asarray(x, float), 0.0) / self.e_per_dn)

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

    def apply(self, frame: np.ndarray) -> np.ndarray:
        """Apply noise, banding and the tone curve to ``frame`` (H, W, 3) uint8 in place (and
        return it); clears :attr:`excess`."""
        import cv2

        w, h = self.size
        lin = [(b, self.linear(frame, b)) for b in self.boxes]
        if self.noisy:
            dy, dx = self.rng.integers(0, self.PAD + 1, 2)
            pos, neg = self.pos[dy:dy + h, dx:dx + w], self.neg[dy:dy + h, dx:dx + w]
            r0 = int(self.rng.integers(0, self.ROW_PAD + 1))
            rows = self.row_values[r0:r0 + h]
            sig = cv2.LUT(frame, self.sigma_lut)
            up = cv2.multiply(pos, sig, scale=1.0 / (32.0 * 16.0))
            down = cv2.multiply(neg, sig, scale=1.0 / (32.0 * 16.0))
            cv2.add(up, self.row_pos[r0:r0 + h], dst=up)
            cv2.add(down, self.row_neg[r0:r0 + h], dst=down)
            cv2.add(frame, up, dst=frame)
            cv2.subtract(frame, down, dst=frame)
        cv2.LUT(frame, self.lut, dst=frame)
        # The pixels with light above 255: the same noise, in floats, through the curve.
        for (x0, y0, x1, y1), x in lin:
            if self.noisy:
                nz = (pos[y0:y1, x0:x1].astype(np.float32)
                      - neg[y0:y1, x0:x1].astype(np.float32)) / 32.0
                x = x + nz * self.sigma(x).astype(np.float32) + rows[y0:y1, None, None]
            frame[y0:y1, x0:x1] = np.clip(np.rint(filmic(x)), 0, 255).astype(np.uint8)
            self.excess[y0:y1, x0:x1] = 0.0
        self.boxes = []
        return frame


# ---------------------------------------------------------------------------------------------
# Random details of one brand
# ---------------------------------------------------------------------------------------------
_N_KNOTS = 4096
#: Blow-off events per second while flaming (a Poisson process) and the share that put the
#: flame out (the rest shrink it); ash flakes per second while glowing; the tables' span (s).
_BLOW_RATE, _BLOW_OUT_SHARE, _FLAKE_RATE, _SPAN = 0.5, 0.5, 1.5, 2000.0
#: Ramps (s) of a blow-off: the flame goes in 25 ms and re-attaches over 60 ms.
_BLOW_RAMP_IN, _BLOW_RAMP_OUT = 0.025, 0.06


@dataclass(frozen=True)
class LiftedRandom:
    """Random details of one brand's look, fixed by the scene's seed (every camera sees the same
    brand): the air speed past it (m/s), its puffing Strouhal number and phase; slow noise
    tables (6, _N_KNOTS) on [0, 1] at knots 0.1 s apart (0 lift-off, 1 length, 2-3 lean, 4
    width); the tip's tongue texture (64, 32); blow-off events: times (s since insertion),
    durations (s), depths (1: out); ash-flake events: times and uniform draws (5, n); per unit
    direction on the body, a smooth patch field (bump centres (K, 3) and amplitudes (K,)),
    the crack network's sites (S, 3), and the glowing spots' draws (CHUNK quads,)."""

    u_rel: float
    strouhal: float
    puff_phase: float
    slow: np.ndarray
    tongues: np.ndarray
    blow_t: np.ndarray
    blow_dur: np.ndarray
    blow_depth: np.ndarray
    flake_t: np.ndarray
    flake_u: np.ndarray
    patch_c: np.ndarray
    patch_a: np.ndarray
    crack_sites: np.ndarray
    spots: np.ndarray
    ball: np.ndarray

    @staticmethod
    def from_seed(seed: int) -> LiftedRandom:
        from fbtrack.synth.body_shapes import CHUNK_N

        rng = np.random.default_rng([int(seed), 1913])
        n_b = int(_BLOW_RATE * _SPAN)
        blow_t = np.cumsum(rng.exponential(1.0 / _BLOW_RATE, n_b)) - 5.0
        depth = np.where(rng.uniform(0, 1, n_b) < _BLOW_OUT_SHARE, 1.0,
                         rng.uniform(0.6, 0.85, n_b))
        n_f = int(_FLAKE_RATE * _SPAN)
        flake_t = np.cumsum(rng.exponential(1.0 / _FLAKE_RATE, n_f)) - 5.0

        def sphere(n: int) -> np.ndarray:
            v = rng.normal(size=(n, 3))
            return v / np.linalg.norm(v, axis=1, keepdims=True)

        ball = rng.normal(size=(120, 3))
        ball *= (rng.uniform(0, 1, 120) ** (1 / 3) / np.linalg.norm(ball, axis=1))[:, None]
        return LiftedRandom(
            float(rng.uniform(4.5, 7.0)), float(rng.uniform(0.035, 0.06)),
            float(rng.uniform(0, 2 * np.pi)), rng.uniform(0, 1, (6, _N_KNOTS)),
            rng.uniform(0, 1, (64, 32)), blow_t, rng.uniform(0.1, 0.5, n_b), depth,
            flake_t, rng.uniform(0, 1, (5, n_f)), sphere(14), rng.uniform(-1, 1, 14),
            sphere(40), rng.uniform(0, 1, 6 * CHUNK_N * CHUNK_N), ball)


def puff_frequency(rnd: LiftedRandom, dims: np.ndarray) -> float:
    """The flame's puffing frequency (Hz): ``St u / d`` with d the volume-equivalent size of
    the body of box ``dims`` (3,) m, clipped to 3-8 Hz."""
    d = float(np.prod(np.asarray(dims, float))) ** (1.0 / 3.0)
    return float(np.clip(rnd.strouhal * rnd.u_rel / max(d, 1e-3), 3.0, 8.0))


def blowoff_level(rnd: LiftedRandom, t: float) -> float:
    """What is left of the flame (0..1) at time t s: 1 outside blow-off events; inside one,
    ``1 - depth`` (0: out), with a 25 ms fall and a 60 ms re-attachment."""
    i0, i1 = np.searchsorted(rnd.blow_t, [t - 0.6, t + 1e-9])
    worst = 0.0
    for k in range(i0, i1):
        t0, dur = rnd.blow_t[k], rnd.blow_dur[k]
        a = t - t0
        if a < 0 or a > dur:
            continue
        w = min(a / _BLOW_RAMP_IN, 1.0, (dur - a) / _BLOW_RAMP_OUT)
        worst = max(worst, float(rnd.blow_depth[k]) * float(np.clip(w, 0.0, 1.0)))
    return 1.0 - worst


def lift_off_height(rnd: LiftedRandom, t: float, level: float, thickness: float) -> float:
    """The flame base's stand-off (m) above the body's top at time t s, burning rate ``level``
    (0..1), for a body ``thickness`` m thick: 0.5-2 thicknesses, wandering with a slow noise,
    higher at a low burning rate and around a blow-off."""
    slow = float(_knots(rnd.slow[:1], t)[0])
    m = blowoff_level(rnd, t)
    x = 0.55 * slow + 0.45 * (1.0 - min(level, 1.0)) + 0.5 * (1.0 - m)
    return thickness * float(np.clip(0.5 + 1.5 * x, 0.5, 2.0))


# ---------------------------------------------------------------------------------------------
# The renderer
# ---------------------------------------------------------------------------------------------
_CHAR_ALBEDO = np.array([0.045, 0.041, 0.038])
_ASH_ALBEDO = np.array([0.66, 0.65, 0.62])      # grey-white wood ash (RGB)
#: Soot emissivity of the flame's volume per unit of its width; the blue base's radiance
#: (8-bit units, face-on); the blue zone's length (m); the flame's light on the body; the
#: convective speed of the puffs as a share of the air speed.
_SOOT_EMISSIVITY = 0.03
_BLUE_LEVEL = 18.0
_BLUE_LEN = 0.004
_FLAME_LIGHT = 3.0
_CONVECT = 0.55
_MESH_STYLE = MeshStyle(sig_hi_m=0.006, sig_low_m=0.002, sample_budget=900)


@dataclass
class _Plan:
    """One frame's geometry in the tunnel frame."""

    quads: np.ndarray        # (Q, 4, 3) corners
    normals: np.ndarray      # (Q, 3) outward
    rgb: np.ndarray          # (Q, 3) reflected light, RGB 8-bit units
    emit: np.ndarray         # (Q, 3) thermal emission, RGB
    flame_pts: np.ndarray    # (M, 3)
    flame_rgb: np.ndarray    # (M, 3) emitted power per sample, RGB (8-bit units x m^2)
    flame_low: np.ndarray    # (M,) bool: the blue base (sharper)


def _field(dirs: np.ndarray, centres: np.ndarray, amps: np.ndarray, width: float) -> np.ndarray:
    """A smooth field (Q,) on [0, 1] over unit directions (Q, 3): a sum of Gaussian bumps."""
    f = (amps[None, :] * np.exp(-(1.0 - dirs @ centres.T) / width)).sum(axis=1)
    return (f - f.min()) / max(float(np.ptp(f)), 1e-9)


def _cracks(dirs: np.ndarray, sites: np.ndarray, half_width: float = 0.035) -> np.ndarray:
    """Share (Q,) of each quad crossed by the ash's crack network: borders of the Voronoi
    cells of ``sites`` on the unit sphere (half-width in radians, quads ~0.2 rad across)."""
    ang = np.arccos(np.clip(dirs @ sites.T, -1.0, 1.0))
    ang.sort(axis=1)
    gap = 0.5 * (ang[:, 1] - ang[:, 0])
    return np.clip(1.0 - gap / (half_width + 0.1), 0.0, 1.0) ** 2


class LiftedRenderer:
    """Draws the ``lifted`` appearance into frames of one camera (used by
    :class:`~fbtrack.synth.appearance.BodyRenderer` for the ``lifted`` flame model); light
    above 255 goes to the camera's :class:`LiftedSensor`."""

    N_LEVELS, N_AROUND, N_SUB = 16, 24, 3

    def __init__(self, body, settings, shape: str, seed: int, sensor: LiftedSensor) -> None:
        self.body, self.s, self.shape, self.sensor = body, settings, shape, sensor
        self.camera, self.scene = body.camera, body.scene
        self.rnd = LiftedRandom.from_seed(seed)
        self.f_px = _f_px(self.camera)

    # -- the frame's scene ---------------------------------------------------------------------
    def plan(self, state: dict, t: float, light: float) -> _Plan:
        """The chunk's quads with their light and emission, and the flame's samples, for the
        body at ``state`` at time t (LED gain ``light``)."""
        from fbtrack.synth.scene import led_irradiance

        p = np.asarray(state["position"], float)
        R = np.asarray(state["R"], float)
        dims = np.asarray(state["dims"], float)
        mesh = chunk_mesh(dims)
        rnd = self.rnd
        fl = float(state.get("flame", 0.0)) * self.s.flame_gain
        glow_raw = float(state.get("glow", 0.0))
        glow = glow_raw * self.s.glow_gain
        phase = str(state.get("phase", "burnout"))
        pts = mesh.points @ R.T + p
        corners = pts[mesh.quads]                                      # (Q, 4, 3)
        normals = mesh.normals @ R.T
        centres = mesh.centres @ R.T + p
        n_q = len(normals)
        patch = _field(mesh.dirs, rnd.patch_c, rnd.patch_a, 0.15)
        crack = _cracks(mesh.dirs, rnd.crack_sites)
        edge = mesh.edge
        if phase == "glowing":
            # Ash spreads over the char as it is consumed (the glow schedule falls 0.8 ->
            # 0.25), not over the cracks and less over the edges, where the char burns.
            used = float(np.clip((0.8 - glow_raw) / 0.55, 0.0, 1.0))
            ash = (_smoothstep(patch - 0.2, patch + 0.2, 0.25 + 0.9 * used)
                   * (1.0 - crack) * (1.0 - 0.4 * edge) * (0.6 + 0.35 * used))
        elif phase == "burnout":
            ash = (0.55 + 0.35 * patch) * (1.0 - 0.5 * crack)
        else:
            ash = np.zeros(n_q)
        albedo = ((1 - ash)[:, None] * _CHAR_ALBEDO * (0.85 + 0.3 * patch)[:, None]
                  + ash[:, None] * _ASH_ALBEDO)
        irr = float(led_irradiance(self.body.tunnel, p[None])[0]) * light + 0.03
        dirs = self.body._led_dirs(p)
        lam = (np.clip(normals @ dirs.T, 0, None).mean(axis=1) if len(dirs)
               else np.full(n_q, 0.5))
        rgb = albedo * (255.0 * irr * (0.3 + 0.9 * lam))[:, None]
        emit = np.zeros_like(rgb)
        if phase == "glowing" and glow > 1e-3:
            # Oxygen reaches the char through the ash's cracks and at the edges; the upstream
            # faces (looking down, -z) face the stagnation flow and run hotter.
            upstream = np.clip(-normals[:, 2], 0.0, 1.0)
            T = 820.0 + 180.0 * glow + 90.0 * glow * upstream + 20.0 * (patch - 0.5)
            seen = np.clip(crack + 0.6 * edge * (1.0 - ash), 0.0, 1.0)
            emit = (0.9 * seen)[:, None] * lifted_blackbody_rgb(T)
            emit += (0.9 * 0.1 * (1 - ash) * (1 - seen))[:, None] * lifted_blackbody_rgb(T - 120)
        elif phase == "flaming" and glow > 1e-3:
            # Small glowing spots on the char under the flame (5 % of the surface).
            spot = (rnd.spots[:n_q] < 0.05).astype(float)
            T = 900.0 + 150.0 * rnd.spots[:n_q] / 0.05
            emit = (0.9 * 0.6 * glow * spot)[:, None] * lifted_blackbody_rgb(T)
        f_pts = np.zeros((0, 3))
        f_rgb = np.zeros((0, 3))
        low = np.zeros(0, bool)
        if phase == "flaming" and fl > 1e-3 and self.s.flame_height > 0:
            f_pts, f_rgb, low, source, strength = self._flame(pts, p, dims, fl, t)
            if len(f_pts):
                # The flame above lights the faces that look at it: a warm rim downstream.
                v = source[None, :] - centres
                dist = np.linalg.norm(v, axis=1)
                cos = np.clip(np.einsum("ij,ij->i", normals, v) / np.maximum(dist, 1e-9), 0, 1)
                # Irradiance falls as 1/d^2 from the flame; 1 at the body's top.
                ref = max(float(source[2] - pts[:, 2].max()), 1e-3)
                fall = (ref / np.maximum(dist, ref)) ** 2
                c = lifted_soot_rgb(1500.0)
                rgb = rgb + albedo * (_FLAME_LIGHT * strength * cos * fall)[:, None] * (
                    255.0 * c / c[1])
        return _Plan(corners, normals, rgb, emit, f_pts, f_rgb, low)

    def _flame(self, pts: np.ndarray, p: np.ndarray, dims: np.ndarray, fl: float, t: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
        """The lifted flame's samples (M, 3), their emitted power (M, 3) RGB x m^2, whether
        each is in the blue base, the point (3,) its light seems to come from and its
        strength (0..1), over the exposure (N_SUB gas times: the puffs smear)."""
        rnd, s = self.rnd, self.s
        empty = (np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, bool), p, 0.0)
        level = min(fl, 1.0)
        m = blowoff_level(rnd, t)
        if level * m < 0.02:
            return empty
        z_top = float(pts[:, 2].max())
        bx = max(0.5 * float(np.ptp(pts[:, 0])), 0.004)
        by = max(0.5 * float(np.ptp(pts[:, 1])), 0.004)
        cx = 0.5 * (pts[:, 0].max() + pts[:, 0].min())
        cy = 0.5 * (pts[:, 1].max() + pts[:, 1].min())
        thick = float(dims[2])
        slow = _knots(rnd.slow, t)
        f_p = puff_frequency(rnd, dims)
        u_c = _CONVECT * rnd.u_rel
        lift = lift_off_height(rnd, t, level, thick)
        n_z, n_a = self.N_LEVELS, self.N_AROUND
        zeta = (np.arange(n_z) + 0.5) / n_z
        ang = (np.arange(n_a) + 0.5) / n_a * 2 * np.pi
        widen = s.flame_width * (1.1 + 0.25 * slow[4]) * np.sqrt(m)
        lean = (np.array([slow[2], slow[3]]) - 0.5) * 2.0
        out_p, out_c, out_l = [], [], []
        H_mean = 0.0
        for k in range(self.N_SUB):
            tk = t + s.exposure * ((k + 0.5) / self.N_SUB - 0.5)
            ph = 2 * np.pi * f_p * tk + rnd.puff_phase
            h = float(np.clip(lift * (1.0 + 0.15 * np.sin(ph + 0.8)), 0.5 * thick, 2.0 * thick))
            H = (s.flame_height * (0.45 + 0.75 * level) * m ** 0.7 * (0.85 + 0.3 * slow[1])
                 * (1.0 + 0.3 * np.sin(ph)))
            H_mean += H / self.N_SUB
            z0 = z_top + h
            # The brush: narrow where the wake's shear layers meet (the base), widest a quarter
            # of the way up (1.1-1.35 x the body), closing to the tip; a neck travels up.
            neck = 1.0 + 0.2 * np.sin(ph - 2 * np.pi * zeta * H * f_p / u_c)
            shape = ((0.55 + 0.45 * _smoothstep(0.0, 0.3, zeta)) * (1.0 - zeta) ** 0.75
                     * (1.0 + 1.2 * zeta) * neck)
            zi = (np.arange(n_z)[:, None] + int(tk * u_c / 0.01)) % 64
            tongue = rnd.tongues[zi, (np.arange(n_a) * 32 // n_a)[None, :]]
            cut = 1.0 - _smoothstep(0.55, 0.9, zeta)[:, None] * (tongue < 0.45)
            sway = s.flame_wobble * 0.6 * H * zeta ** 1.5 * np.sin(ph + 1.3)
            T = 1600.0 - 350.0 * zeta ** 1.2
            prof = _smoothstep(0.0, 0.15, zeta) * (1.0 - 0.6 * zeta ** 2)
            Z = z0 + _BLUE_LEN + zeta * H
            for frac_r, share in ((0.35, 0.12), (0.7, 0.33), (1.0, 0.55)):
                rx = bx * widen * shape[:, None] * frac_r * np.ones((1, n_a))
                ry = by * widen * shape[:, None] * frac_r * np.ones((1, n_a))
                X = cx + rx * np.cos(ang)[None, :] + (sway * lean[0])[:, None]
                Y = cy + ry * np.sin(ang)[None, :] + (sway * lean[1])[:, None]
                vol = (np.pi * bx * by * widen ** 2 * shape[:, None] ** 2 * (H / n_z) / n_a
                       * np.ones((1, n_a)))
                pw = (_SOOT_EMISSIVITY * level * m * share * prof[:, None] * cut * vol
                      / max(np.sqrt(bx * by) * widen, 1e-3))[..., None] * lifted_soot_rgb(
                          T)[:, None, :]
                out_p.append(np.stack([X, Y, np.broadcast_to(Z[:, None], X.shape)], -1)
                             .reshape(-1, 3))
                out_c.append(pw.reshape(-1, 3))
                out_l.append(np.zeros(X.size, bool))
            # The blue base: a dim ring where the lifted flame's leading edge burns.
            rb = 0.55 * widen
            Xb = cx + bx * rb * np.cos(ang)
            Yb = cy + by * rb * np.sin(ang)
            area = 2 * np.pi * np.sqrt(bx * by) * rb * _BLUE_LEN / n_a
            pwb = (_BLUE_LEVEL * level * m * area) * _blue_rgb()
            out_p.append(np.stack([Xb, Yb, np.full(n_a, z0 + 0.5 * _BLUE_LEN)], -1))
            out_c.append(np.tile(pwb, (n_a, 1)))
            out_l.append(np.ones(n_a, bool))
            # The shed pocket: pinched off at the tip once a cycle, carried up, burning out.
            age = ((ph / (2 * np.pi)) % 1.0) / f_p
            if age < 0.06:
                zc = z0 + _BLUE_LEN + 1.05 * H + u_c * age
                rp = 0.5 * np.sqrt(bx * by) * widen * (1.0 + age / 0.04)
                nb = len(rnd.ball)
                blob = np.array([cx, cy, zc]) + rp * rnd.ball * [1.0, 1.0, 1.5]
                pwp = (_SOOT_EMISSIVITY * level * m * np.exp(-age / 0.03) * 0.5
                       * np.pi * rp * rp / nb) * lifted_soot_rgb(1400.0 - 2500.0 * age)
                out_p.append(blob)
                out_c.append(np.tile(pwp, (nb, 1)))
                out_l.append(np.zeros(nb, bool))
        f_pts = np.concatenate(out_p)
        f_rgb = np.concatenate(out_c) / self.N_SUB
        source = np.array([cx, cy, z_top + lift + _BLUE_LEN + 0.3 * H_mean])
        strength = level * m * min(H_mean / max(s.flame_height, 1e-3), 1.5)
        return f_pts, f_rgb, np.concatenate(out_l), source, strength

    # -- drawing -------------------------------------------------------------------------------
    def draw(self, frame: np.ndarray, states: list[dict], times: np.ndarray, light: float,
             ghosts: bool = True) -> None:
        """Draw the chunk, its glow and flame (and their reflections), then the ash flakes it
        sheds, for the sub-frame ``states`` at ``times`` into ``frame`` (H, W, 3) uint8 BGR, in
        place, defocused by the lens."""
        st, t, vel = exposure_mid(states, times)
        plan = self.plan(st, t, light)
        if ghosts and self.s.ghost_gain > 0:
            for face in self.body.mirrors:
                self._render(frame, plan, st, vel, face, self.body.window_masks[face],
                             self.scene.reflectance, self.s.ghost_gain, 2)
        self._render(frame, plan, st, vel, None, self.scene.aperture, None, 1.0,
                     self.s.supersample)
        if str(st.get("phase", "")) == "glowing":
            self._draw_flakes(frame, st, t, light)

    def render_layers(self, plan: _Plan, state: dict, vel: np.ndarray, face: str | None,
                      ss: int, frame_shape: tuple[int, int], defocus: bool = True
                      ) -> tuple[tuple[int, int, int, int], np.ndarray, np.ndarray,
                                 np.ndarray] | None:
        """The body's coverage (rh, rw), its reflected light and the emitted light (rh, rw, 3)
        BGR on a pixel box (x0, y0, x1, y1), motion-blurred
        (:func:`~fbtrack.synth.mesh_layers.mesh_layers`, back faces culled) and, with
        ``defocus``, blurred by the lens's defocus disc at the body's distance; None when
        nothing is seen."""
        import cv2

        mir = self.body._mirror
        quads = mir(plan.quads, face) if face is not None else plan.quads
        fpts = mir(plan.flame_pts, face) if face is not None else plan.flame_pts
        normals = self.body._mirror_vec(plan.normals, face) if face is not None else plan.normals
        facing = np.einsum("ij,ij->i", normals, self.camera.centre - quads.mean(axis=1)) > 0
        pos = np.asarray(state["position"], float)
        pos = mir(pos, face) if face is not None else pos
        ker = None
        if defocus:
            ker = disc_kernel(float(defocus_diameter_px(self.camera, self.camera.depth(
                pos[None])[0])))
        pad = 0 if ker is None else ker.shape[0] // 2 + 1
        got = mesh_layers(self.camera, quads, fpts, pos, vel, self.s.exposure, plan.rgb,
                          plan.emit, plan.flame_rgb, plan.flame_low, ss, frame_shape,
                          _MESH_STYLE, facing=facing, pad_extra=pad)
        if got is None or ker is None:
            return got
        box, cov, refl, emit = got
        blur = [cv2.filter2D(np.ascontiguousarray(x), -1, ker, borderType=cv2.BORDER_CONSTANT)
                for x in (cov, refl, emit)]
        return box, blur[0], blur[1], blur[2]

    def _render(self, frame: np.ndarray, plan: _Plan, state: dict, vel: np.ndarray,
                face: str | None, mask: np.ndarray, weight: np.ndarray | None, gain: float,
                ss: int) -> None:
        got = self.render_layers(plan, state, vel, face, ss, frame.shape[:2])
        if got is None:
            return
        box, cov, refl, emit = got
        m3 = window_weights(mask, weight, gain, box)
        if m3 is None:
            return
        out = self.sensor.linear(frame, box) * (1 - m3 * cov[..., None]) + m3 * (refl + emit)
        self.sensor.write(frame, box, out)

    # -- particles: ash flakes and sparks ------------------------------------------------------
    def _particles(self, frame: np.ndarray, pts: np.ndarray, power: np.ndarray) -> None:
        """Add the light of point samples (S, 3) tunnel frame with power (S, 3) RGB (8-bit
        units x m^2 at the body) to ``frame``, splatted, defocused at their distance and
        softened by 0.6 px, where the camera sees into the section."""
        import cv2

        cam = self.camera
        uv = cam.project(pts)
        dep = cam.depth(pts)
        ok = np.all(np.isfinite(uv), axis=1) & (dep > 0)
        if not ok.any():
            return
        mean = pts[ok].mean(axis=0)
        k_px = cam.pixels_per_metre(mean)
        ker = disc_kernel(float(defocus_diameter_px(cam, cam.depth(mean[None])[0])))
        reach = 3 + (0 if ker is None else ker.shape[0] // 2)
        h, w = frame.shape[:2]
        uvk = uv[ok]
        x0, y0 = max(0, int(uvk[:, 0].min()) - reach), max(0, int(uvk[:, 1].min()) - reach)
        x1 = min(w, int(uvk[:, 0].max()) + reach + 1)
        y1 = min(h, int(uvk[:, 1].max()) + reach + 1)
        if x1 <= x0 or y1 <= y0:
            return
        canvas = splat(uvk - [x0, y0], power[ok][:, ::-1] * k_px * k_px, x1 - x0, y1 - y0)
        canvas = cv2.GaussianBlur(canvas, (0, 0), 0.6)
        if ker is not None:
            canvas = cv2.filter2D(canvas, -1, ker, borderType=cv2.BORDER_CONSTANT)
        canvas *= self.scene.aperture[y0:y1, x0:x1, None]
        box = (x0, y0, x1, y1)
        self.sensor.write(frame, box, self.sensor.linear(frame, box) + canvas)

    def flakes(self, state: dict, t: float, light: float) -> tuple[np.ndarray, np.ndarray]:
        """The ash flakes in flight over the exposure at time t: samples (S, 3) and their
        power (S, 3) RGB x m^2 (light they emit as they cool, and LED light they reflect).
        A flake leaves a random point of the body (its position in the body frame, turned
        with the body now), at first with the body, and is carried up towards the air's
        speed relative to the brand (4-5.5 m/s, in ~60 ms: ash's small v_T) with a small
        sideways drift; 1050-1200 K at first (fresh char under the ash, in the open air),
        cooling in ~0.12 s; 2-5 mm across."""
        from fbtrack.synth.scene import led_irradiance

        rnd = self.rnd
        e = self.s.exposure
        sub = t + e * ((np.arange(12) + 0.5) / 12 - 0.5)
        i0, i1 = np.searchsorted(rnd.flake_t, [t - 0.4, t + e])
        if i1 <= i0 or self.s.ember_gain <= 0:
            return np.zeros((0, 3)), np.zeros((0, 3))
        p = np.asarray(state["position"], float)
        R = np.asarray(state["R"], float)
        mesh = chunk_mesh(np.asarray(state["dims"], float))
        irr = float(led_irradiance(self.body.tunnel, p[None])[0]) * light + 0.03
        out_p, out_c = [], []
        for k in range(i0, i1):
            u = rnd.flake_u[:, k]
            tau = sub - rnd.flake_t[k]
            tau = tau[(tau >= 0) & (tau <= 0.35)]
            if len(tau) == 0:
                continue
            q = int(u[0] * len(mesh.centres)) % len(mesh.centres)
            start = p + R @ (mesh.centres[q] + 0.001 * mesh.normals[q])
            dv = 4.0 + 1.5 * u[1]
            ta = 0.06
            rise = dv * (tau - ta * (1 - np.exp(-tau / ta)))
            side = 0.2 + 0.3 * u[2]
            ang = 2 * np.pi * u[3]
            drift = side * tau
            pos = start + np.stack([drift * np.cos(ang), drift * np.sin(ang), rise], 1)
            T = 650.0 + (1050.0 + 150.0 * u[4] - 650.0) * np.exp(-tau / 0.12)
            size = 0.002 + 0.003 * u[2]
            pw = (0.9 * lifted_blackbody_rgb(T) + 0.5 * _ASH_ALBEDO * 255.0 * irr) * size * size
            out_p.append(pos)
            out_c.append(pw * self.s.ember_gain / len(sub))
        if not out_p:
            return np.zeros((0, 3)), np.zeros((0, 3))
        return np.concatenate(out_p), np.concatenate(out_c)

    def _draw_flakes(self, frame: np.ndarray, state: dict, t: float, light: float) -> None:
        pts, power = self.flakes(state, t, light)
        if len(pts):
            self._particles(frame, pts, power)

    def draw_embers(self, frame: np.ndarray, embers: list, times: np.ndarray) -> None:
        """Draw the embers alive during the exposure: glowing char bits (the ember's size
        across), 950-1150 K cooling as they fade, 12 samples over the exposure, defocused."""
        if self.s.ember_gain <= 0 or not embers:
            return
        t = float(np.asarray(times, float).mean())
        e = self.s.exposure
        sub = t + e * ((np.arange(12) + 0.5) / 12 - 0.5)
        for ember in embers:
            got = ember_samples(ember, sub)
            if got is None:
                continue
            et, alive, ts, pos, b = got
            size = float(ember.size)
            T = 950.0 + 200.0 * np.clip(b, 0, 1)
            pw = (0.9 * lifted_blackbody_rgb(T) * size * size * self.s.ember_gain
                  / len(sub))
            self._particles(frame, pos, np.tile(pw, (len(pos), 1)))
