"""The ``plate`` appearance (HELD OUT of all detector and estimator tuning): a flat, rigid plate of
box or ironbark outer bark burning from its edges in the up-flow, and an MJPEG camera (veiling
glare, the LEDs' 100 Hz ripple as rolling-shutter bands, a cheap white balance's tint, read and
column noise, per-frame JPEG at 4:2:0).

Written after ``tuft`` had been reported on, from physical descriptions of burning platy bark
and of real cameras only (docs/twin.md, "plate (HELD OUT)", gives the numbers and why), never
from what the detector assumes; no detector, tracker or fit has been run on it. Tunnel frame,
m, s, K; the air flows up (+z), so the flame and the smoke are carried *downstream*, up.

- **Body** (:func:`fbtrack.synth.body_shapes.plate_mesh`): a rough, notched, roughly elliptical
  plate 0.1-0.2 L thick, slightly cupped, deep furrows along the grain on its outer face, its
  inner face smoother and lighter; its volume centroid is the truth's centre.
- **Flame**: thin laminar sheets attached along the edges (a blue base where they attach,
  sooty yellow-orange above) converge downstream into a narrow wake flame over the body that
  lifts off by a few mm some of the time; its length grows over the first 1-2 s after
  ignition, then follows the pyrolysis rate down; only its tip flickers (8-15 Hz); the sheets
  break up in holes that are carried up with the flow. Thin bluish-grey smoke above it.
- **Glowing**: the char burns from the edges in: a bright orange-red rim (900-1100 K) round a
  dark char interior under a growing grey-white ash skin, its glow wandering with the local air
  speed (0.5-2 Hz); yellow-brown smoulder smoke rises from the edges and veils the body.
  Burnout: a small, dim, mostly ash-grey plate.
- **Sparks**: few, small, short-lived (0.08-0.25 s), shed from the edges while flaming.
- **Camera** (:class:`PlateSensor`): veiling glare of a cheap lens round the flame (in
  :meth:`PlateRenderer.draw`); the LEDs' 100 Hz ripple sampled row by row by a rolling
  shutter (horizontal bands, a few %); a green or magenta white-balance cast; read noise,
  column noise (fixed and per frame) and a little photon noise; 8-bit saturation; each frame
  JPEG-encoded (quality 70-85, 4:2:0) and decoded before the twin's writer, which stores it
  at a low CRF (:func:`fbtrack.synth.appearance.appearance_for_preset`).

The truth is untouched: ``truth/<camera>.csv`` u, v are the plate's centre of mass projected
(its visible centre differs by the cupping and the irregular outline).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from fbtrack.synth.blur import gaussian_glare
from fbtrack.synth.blur import glare_reach as _glare_reach
from fbtrack.synth.body_shapes import PLATE_INNER, PLATE_OUTER, PLATE_RIM, plate_mesh
from fbtrack.synth.flames_quill import _smoothstep
from fbtrack.synth.flames_ribbon import CHEMILUMINESCENCE_LINES
from fbtrack.synth.flames_soot import ember_samples, exposure_mid, window_weights
from fbtrack.synth.mesh_layers import MeshStyle, mesh_layers, splat, splat_points
from fbtrack.synth.spectral import LAMBDA_NM, SpectralCamera, gaussian_filters

__all__ = [
    "GLARE_PSF",
    "PLATE_CAMERA",
    "PLATE_LUX",
    "READOUT_S",
    "PlateRandom",
    "PlateRenderer",
    "PlateSensor",
    "band_amplitude",
    "flame_growth",
    "glow_temperature",
    "jpeg_roundtrip",
    "plate_blackbody_rgb",
    "plate_camera_response",
    "plate_soot_rgb",
    "veiling_glare",
]

# ---------------------------------------------------------------------------------------------
# Radiometry of the plate look's camera
# ---------------------------------------------------------------------------------------------
#: Illuminance (lux) of the LEDs on a surface at LED irradiance 1 that reads 255 (the exposure)
#: and the LEDs' colour temperature (K; the camera's white balance aims at it).
PLATE_LUX = 80.0
LED_CCT = 5600.0
#: Spectral exponent of the soot's emissivity in the visible (eps ~ lambda^-a): wood soot.
SOOT_ALPHA = 1.25


def plate_camera_response(lambda_nm: np.ndarray = LAMBDA_NM) -> np.ndarray:
    """Relative spectral sensitivities (3, n) (R, G, B) of the plate look's camera (a small
    CMOS sensor's broad dyes): R 595 +- 48 nm, G 535 +- 45 nm, B 468 +- 35 nm, behind an IR
    cut (50 % at 650 nm)."""
    return gaussian_filters(lambda_nm, ((595.0, 48.0), (535.0, 45.0), (468.0, 35.0)),
                            (650.0, 10.0))


_CAMERA = SpectralCamera(plate_camera_response, PLATE_LUX, LED_CCT, SOOT_ALPHA, LAMBDA_NM)


def plate_blackbody_rgb(T: np.ndarray | float) -> np.ndarray:
    """Pixel value (..., 3) RGB of a blackbody at T (...) K through the plate look's camera."""
    return _CAMERA.blackbody_rgb(T)


def plate_soot_rgb(T: np.ndarray | float) -> np.ndarray:
    """Pixel value (..., 3) RGB of soot (emissivity 1 at 550 nm, ~ lambda^-1.25) at T (...) K."""
    return _CAMERA.soot_rgb(T)


@lru_cache(maxsize=1)
def _blue_rgb() -> np.ndarray:
    """Colour (3,) RGB of the flame sheets' blue base (CH* / C2* bands), its largest channel 1."""
    return _CAMERA.bands_rgb(CHEMILUMINESCENCE_LINES)


# ---------------------------------------------------------------------------------------------
# The camera: glare, rolling-shutter bands, tint, noise, JPEG
# ---------------------------------------------------------------------------------------------
#: Per preset: the MJPEG camera's JPEG quality and the LEDs' relative 100 Hz ripple (before the
#: exposure's averaging; see :func:`band_amplitude`).
PLATE_CAMERA: dict[str, tuple[int, float]] = {"easy": (85, 0.06), "standard": (78, 0.15),
                                              "hard": (70, 0.30)}
#: The rolling shutter's read-out time (s: the first row to the last).
READOUT_S = 0.025
#: The mains (Hz) and how far the grid's frequency sits from it in a run (+- Hz, seeded).
MAINS_HZ, MAINS_DEVIATION = 50.0, 0.06
#: Veiling glare of the camera's small lens: (sigma rad, share of the light) of a two-Gaussian
#: halo round every source (4.5 % in all).
GLARE_PSF = ((0.002, 0.03), (0.008, 0.015))
#: The white balance's tint: the green gain off by 2-4 % (+: green, -: magenta), red and blue
#: by half that the other way.
TINT_RANGE = (0.02, 0.04)
#: Shares of the preset's noise (1-sigma DN at mid-grey): read noise, fixed column offsets,
#: per-frame column offsets; photon noise is that share of it at 128 DN; the share of the read
#: noise independent per channel.
READ_SHARE, COLUMN_FIXED_SHARE, COLUMN_FRAME_SHARE, PHOTON_SHARE, CHROMA = 0.85, 0.3, 0.2, 0.35, 0.7


def band_amplitude(ripple: float, exposure: float, freq: float = 2 * MAINS_HZ) -> float:
    """Relative amplitude of the rolling shutter's bands: a ripple of relative amplitude
    ``ripple`` at ``freq`` Hz averaged over each row's ``exposure`` s: ``ripple |sinc(f e)|``
    (0.165 of it at 100 Hz and 1/60 s)."""
    return float(abs(ripple * np.sinc(freq * exposure)))


def veiling_glare(light: np.ndarray, f_px: float) -> np.ndarray:
    """The lens's glare (h, w, 3) float32 of the emitted ``light`` (h, w, 3) float32 (linear,
    unclipped) for a camera of focal length ``f_px``: each Gaussian of :data:`GLARE_PSF` takes
    its share of the light (the wide one on a coarser grid: cheap)."""
    return gaussian_glare(light, f_px, GLARE_PSF, 6)


def glare_reach(f_px: float) -> int:
    """How far (px) the glare reaches (3 sigma of its wide Gaussian)."""
    return _glare_reach(f_px, GLARE_PSF)


def jpeg_roundtrip(frame: np.ndarray, quality: int, subsampling: str = "420") -> np.ndarray:
    """``frame`` (H, W, 3) uint8 BGR JPEG-encoded at ``quality`` (OpenCV's imencode, chroma
    ``"420"`` or ``"444"``) and decoded back: (H, W, 3) uint8."""
    import cv2

    factor = {"420": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420,
              "444": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444}[subsampling]
    ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, int(quality),
                                           cv2.IMWRITE_JPEG_SAMPLING_FACTOR, factor])
    out = cv2.imdecode(buf, cv2.IMREAD_COLOR) if ok else None
    if out is None:
        raise RuntimeError("JPEG round trip failed")
    return out


class PlateSensor:
    """The plate look's camera, applied to each whole frame (H, W, 3) BGR in time order (frame
    k exposed at ``k / fps`` on the camera's clock), before the twin's writer. The brand's
    renderer keeps the light of the pixels it draws linear: the part above 255 in
    :attr:`excess`, and the part the brand emits (flame, glow, glare: not lit by the LEDs, so
    not banded) in :attr:`emitted` (:meth:`linear`, :meth:`store`). :meth:`apply`:

    1. the LEDs' 100 Hz ripple through the rolling shutter: row r of frame k is exposed
       (``exposure`` long) at ``k / fps + (r / (H - 1) - 1/2) READOUT_S``, and its LED-lit
       light scaled by ``1 + ripple sinc(f e) cos(2 pi f t_r + phi)`` (f: twice the run's mains
       frequency, 50 +- 0.06 Hz, the same for every camera of a run; phi the camera's);
    2. the white balance's tint (:attr:`gains`, BGR);
    3. read noise (per pixel, partly shared by the channels), column offsets (fixed and per
       frame) and photon noise (variance ``x / e_per_dn``), from the preset's
       ``sensor_noise``;
    4. 8-bit saturation (0-255) and a JPEG round trip at ``jpeg_quality`` with 4:2:0 chroma.

    Fixed per camera (its name) and seed."""

    PAD = 61

    def __init__(self, camera, settings, seed: int = 0) -> None:
        w, h = camera.image_size
        self.size = (w, h)
        self.fps = float(camera.fps)
        self.exposure = float(settings.exposure)
        self.quality = int(settings.jpeg_quality)
        rng = np.random.default_rng([int(seed), zlib.crc32(camera.name.encode()), 8111])
        grid = np.random.default_rng([int(seed), 8117])
        #: The ripple's frequency (Hz): twice the grid's, shared by the cameras of a run.
        self.ripple_hz = 2.0 * (MAINS_HZ + float(grid.uniform(-MAINS_DEVIATION, MAINS_DEVIATION)))
        self.ripple_phase = float(rng.uniform(0, 2 * np.pi))
        #: The bands' relative amplitude.
        self.band = band_amplitude(float(settings.led_ripple), self.exposure, self.ripple_hz)
        self._band_signed = float(settings.led_ripple) * float(
            np.sinc(self.ripple_hz * self.exposure))
        tint = float(rng.choice([-1.0, 1.0])) * float(rng.uniform(*TINT_RANGE))
        #: The white balance's gains (3,) BGR (green up: a green cast; down: magenta).
        self.gains = np.array([1 - 0.5 * tint, 1 + tint, 1 - 0.5 * tint], np.float32)
        sigma = float(settings.sensor_noise)
        self.read_dn = READ_SHARE * sigma
        self.e_per_dn = 128.0 / max((PHOTON_SHARE * sigma) ** 2, 1e-12)
        self.column_dn = COLUMN_FRAME_SHARE * sigma
        self.noisy = sigma > 0
        self.columns = rng.normal(0.0, COLUMN_FIXED_SHARE * sigma, w).astype(np.float32)
        self.sigma_lut = self.sigma(np.arange(256.0)).astype(np.float32)
        if self.noisy:
            common = rng.standard_normal((h + self.PAD, w + self.PAD, 1), dtype=np.float32)
            own = rng.standard_normal((h + self.PAD, w + self.PAD, 3), dtype=np.float32)
            self.bank = (np.float32(np.sqrt(1 - CHROMA**2)) * common
                         + np.float32(CHROMA) * own).astype(np.float32)
            del common, own
        self._tint_lut: np.ndarray | None = None
        self.rng = rng
        self.excess = np.zeros((h, w, 3), np.float32)
        self.emitted = np.zeros((h, w, 3), np.float32)
        self.boxes: list[tuple[int, int, int, int]] = []
        self.frame_index = 0

    def sigma(self, x: np.ndarray) -> np.ndarray:
        """Read and photon noise (1-sigma DN) at signal x (...) DN (without the columns')."""
        if not self.noisy:
            return np.zeros_like(np.asarray(x, float))
        return np.sqrt(self.read_dn**2 + np.maximum(np.asarray(x, float), 0.0) / self.e_per_dn)

    def band_factor(self, k: int) -> np.ndarray:
        """The LED light's factor (H,) per row of frame k (exposed at ``k / fps``)."""
        h = self.size[1]
        t = k / self.fps + (np.arange(h) / max(h - 1, 1) - 0.5) * READOUT_S
        return 1.0 + self._band_signed * np.cos(
            2 * np.pi * self.ripple_hz * t + self.ripple_phase)

    # -- linear light ----------------------------------------------------------------------------
    def linear(self, frame: np.ndarray, box: tuple[int, int, int, int]
               ) -> tuple[np.ndarray, np.ndarray]:
        """The linear light (h, w, 3) float32 of ``frame`` in ``box`` (x0, y0, x1, y1) and the
        part of it the brand emits (h, w, 3)."""
        x0, y0, x1, y1 = box
        return (frame[y0:y1, x0:x1].astype(np.float32) + self.excess[y0:y1, x0:x1],
                self.emitted[y0:y1, x0:x1].copy())

    def store(self, frame: np.ndarray, box: tuple[int, int, int, int], light: np.ndarray,
              emitted: np.ndarray) -> None:
        """Store linear ``light`` (h, w, 3) into ``box`` of ``frame`` (up to 255 in the frame,
        the rest in :attr:`excess`) with its emitted part ``emitted`` (h, w, 3)."""
        x0, y0, x1, y1 = box
        frame[y0:y1, x0:x1] = np.clip(light + 0.5, 0, 255).astype(np.uint8)
        self.excess[y0:y1, x0:x1] = np.maximum(light - 255.0, 0.0)
        self.emitted[y0:y1, x0:x1] = np.clip(emitted, 0.0, np.maximum(light, 0.0))
        self.boxes.append(box)

    def add_emitted(self, frame: np.ndarray, box: tuple[int, int, int, int],
                    light: np.ndarray) -> None:
        """Add emitted ``light`` (h, w, 3) (sparks, glare) into ``box`` of ``frame``."""
        lin, emit = self.linear(frame, box)
        self.store(frame, box, lin + light, emit + light)

    # -- the whole frame -----------------------------------------------------------------------
    def _banded(self, frame: np.ndarray, band: np.ndarray) -> np.ndarray:
        """``frame`` (H, W, 3) uint8 times the tint (a lookup table) and the rows' ``band``
        (H,): float32 (H, W, 3)."""
        import cv2

        if self._tint_lut is None:
            self._tint_lut = (np.arange(256.0)[:, None] * self.gains[None, :]).astype(
                np.float32).reshape(256, 1, 3)
        out = cv2.LUT(frame, self._tint_lut).astype(np.float32, copy=False)
        out *= band.astype(np.float32)[:, None, None]
        return out

    def apply(self, frame: np.ndarray) -> np.ndarray:
        """Bands, tint, noise, saturation and JPEG on ``frame`` (H, W, 3) uint8 in place (and
        return it); clears the linear buffers."""
        import cv2

        w, h = self.size
        band = self.band_factor(self.frame_index)
        out = self._banded(frame, band)
        if self.boxes:
            b = np.array(self.boxes)
            x0, y0 = int(b[:, 0].min()), int(b[:, 1].min())
            x1, y1 = int(b[:, 2].max()), int(b[:, 3].max())
            lin = frame[y0:y1, x0:x1].astype(np.float32) + self.excess[y0:y1, x0:x1]
            emit = self.emitted[y0:y1, x0:x1]
            # The brand's own light is not the LEDs': it is not banded, only tinted.
            factor = (band[y0:y1, None, None] * self.gains).astype(np.float32)
            out[y0:y1, x0:x1] = (lin - emit) * factor + emit * self.gains
            self.excess[y0:y1, x0:x1] = 0.0
            self.emitted[y0:y1, x0:x1] = 0.0
            self.boxes = []
        if self.noisy:
            dy, dx = self.rng.integers(0, self.PAD + 1, 2)
            sig = cv2.LUT(frame, self.sigma_lut)
            cv2.accumulateProduct(self.bank[dy:dy + h, dx:dx + w], sig, out)
            cols = self.columns + self.rng.normal(0.0, self.column_dn, w).astype(np.float32)
            cv2.add(out, cv2.repeat(np.repeat(cols, 3).reshape(1, w, 3), h, 1), dst=out)
        cv2.threshold(out, 0.0, 0.0, cv2.THRESH_TOZERO, dst=out)
        img = cv2.convertScaleAbs(out)                 # rounds, saturates at 255
        if self.quality > 0:
            img = jpeg_roundtrip(img, self.quality)
        frame[...] = img
        self.frame_index += 1
        return frame


# ---------------------------------------------------------------------------------------------
# Random details of one brand
# ---------------------------------------------------------------------------------------------
_N_KNOTS = 4096
#: Knot spacing (s) of the slow tables and of the flame holes' table; knots round the edge.
_SLOW_DT, _HOLE_DT, _HOLE_AROUND = 0.1, 0.05, 16
#: Sectors round the outline whose glow wanders on its own.
_GLOW_SECTORS = 8


def _table(table: np.ndarray, t: np.ndarray | float, dt: float) -> np.ndarray:
    """Smoothly interpolated values (K, ...) of knot tables (K, n) at times t (...) s (knots
    ``dt`` apart, cyclic)."""
    x = np.asarray(t, float) / dt
    i = np.floor(x).astype(int)
    f = x - i
    f = f * f * (3 - 2 * f)
    n = table.shape[1]
    return (1 - f) * table[:, i % n] + f * table[:, (i + 1) % n]


@dataclass(frozen=True)
class PlateRandom:
    """Random details of one brand's look, fixed by the scene's seed (every camera sees the same
    brand): the flame's growth time (s) after ignition, its tip's two flicker frequencies (Hz,
    8-15) and phases; slow tables (6, n) on [0, 1] at 0.1 s knots (0 detachment, 1 gap size,
    2-3 sway, 4 width, 5 smoke drift); the flame holes' table (16 round the edge, n) at 0.05 s
    knots; the tip's tongue texture (64, 32); the glow's wander per sector round the outline:
    frequencies (2, 8) Hz in 0.5-2 and phases (2, 8); per quad (1024,) texture draws."""

    tau_grow: float
    flick_f: np.ndarray
    flick_phase: np.ndarray
    slow: np.ndarray
    holes: np.ndarray
    tongues: np.ndarray
    glow_f: np.ndarray
    glow_phase: np.ndarray
    texture: np.ndarray

    @staticmethod
    def from_seed(seed: int) -> PlateRandom:
        rng = np.random.default_rng([int(seed), 3313])
        return PlateRandom(
            float(rng.uniform(0.35, 0.6)), rng.uniform(8.0, 15.0, 2), rng.uniform(0, 2 * np.pi, 2),
            rng.uniform(0, 1, (6, _N_KNOTS)), rng.uniform(0, 1, (_HOLE_AROUND, _N_KNOTS)),
            rng.uniform(0, 1, (64, 32)), rng.uniform(0.5, 2.0, (2, _GLOW_SECTORS)),
            rng.uniform(0, 2 * np.pi, (2, _GLOW_SECTORS)), rng.uniform(0, 1, 1024))


def flame_growth(rnd: PlateRandom, t: float) -> float:
    """The flame's growth (0.25..1) at t s after ignition (insertion): ``1 - 0.75 exp(-t /
    tau)``, tau 0.35-0.6 s per brand (95 % of its length after 1.0-1.8 s)."""
    return float(1.0 - 0.75 * np.exp(-max(float(t), 0.0) / rnd.tau_grow))


def detachment(rnd: PlateRandom, t: float) -> tuple[float, float]:
    """How far the wake flame is detached at t s (0: attached, 1: detached; a slow noise,
    detached about a third of the time) and the gap (m) it then leaves above the body (3-6 mm)."""
    v = _table(rnd.slow[:2], t, _SLOW_DT)
    det = float(_smoothstep(0.56, 0.72, v[0]))
    return det, 0.003 + 0.003 * float(v[1])


# ---------------------------------------------------------------------------------------------
# The renderer
# ---------------------------------------------------------------------------------------------
#: Fresh bark: the outer face's grey ridges, its furrows darker (shadowed, less weathered),
#: the inner face's lighter red-brown, the broken edge's fibrous brown (RGB albedos); char;
#: grey-white ash.
_OUTER_ALBEDO = np.array([0.25, 0.22, 0.19])
_FURROW_DARK = 0.6
_INNER_ALBEDO = np.array([0.42, 0.29, 0.19])
_EDGE_ALBEDO = np.array([0.33, 0.23, 0.15])
_CHAR_ALBEDO = np.array([0.04, 0.037, 0.035])
_ASH_ALBEDO = np.array([0.62, 0.61, 0.58])
#: The flame: soot emissivity of the sheets (per m of sheet, seen face-on) and of the wake (per
#: unit of its width); the sheets' temperature (K) and the wake's at its base and tip; the blue
#: base's radiance (8-bit units) and length (m); the sheets' stand-off from the edge (m); the
#: speed (m/s) at which the holes are carried up; the flame's light on the body.
_SHEET_EMISSIVITY = 0.004
_WAKE_EMISSIVITY = 0.03
_T_SHEET, _T_WAKE_BASE, _T_WAKE_TIP = 1480.0, 1500.0, 1230.0
_BLUE_LEVEL, _BLUE_LEN = 22.0, 0.003
_STAND_OFF = 0.0015
_HOLE_SPEED = 2.5
#: The sheets break where the holes' field (smoothly interpolated uniform knots) exceeds this
#: plus 0.1 x the burning rate (more holes at a low rate).
_HOLE_THRESHOLD = 0.72
_FLAME_LIGHT = 2.5
#: Glowing: the glowing rim's width (m, at the start and growing by as much as the char is
#: consumed), its temperatures (K) at the start and the end of the phase, the wander (K).
_RIM_W0, _T_GLOW_HI, _T_GLOW_LO, _T_WANDER = 0.003, 1100.0, 900.0, 10.0


def glow_temperature(g: float) -> float:
    """The glowing edge's temperature (K) at the glow schedule's relative level g (0..1: 1 at
    the start of the phase, 0 at burnout): ``900 + 200 g^0.35`` (1100 K at the start, ~1050 K
    half-way, falling to 900 K only near burnout: the char's surface temperature is set by the
    oxygen supply, which the flow keeps up; the glowing area and the ash take the light away)."""
    return float(_T_GLOW_LO + (_T_GLOW_HI - _T_GLOW_LO) * max(float(g), 0.0) ** 0.35)

#: Smoke: flaming (thin, bluish-grey) and smouldering (denser, yellow-brown): optical depth at
#: the source, scattering colour (RGB: single-scattering albedo x colour), extinction per
#: channel relative to green (RGB), the height (m) it is followed to and its width at the
#: source (m).
_SMOKE = {"flaming": (0.05, np.array([0.74, 0.78, 0.88]), np.array([0.9, 1.0, 1.15])),
          "glowing": (0.55, np.array([0.62, 0.50, 0.34]), np.array([0.75, 1.0, 1.45]))}
_SMOKE_H, _SMOKE_W0 = 0.15, 0.005
_MESH_STYLE = MeshStyle(sig_hi_m=0.003, sig_low_m=0.0015, sample_budget=900)


@dataclass
class _Plan:
    """One frame's geometry in the tunnel frame."""

    quads: np.ndarray        # (Q, 4, 3) corners
    normals: np.ndarray      # (Q, 3) outward
    rgb: np.ndarray          # (Q, 3) reflected light, RGB 8-bit units
    emit: np.ndarray         # (Q, 3) thermal emission, RGB
    flame_pts: np.ndarray    # (M, 3)
    flame_rgb: np.ndarray    # (M, 3) emitted power per sample, RGB (8-bit units x m^2)
    flame_low: np.ndarray    # (M,) bool: in the thin sheets or their blue base (sharper)
    smoke_pts: np.ndarray    # (K, 3)
    smoke_o: np.ndarray      # (K,) optical depth x area per sample, m^2
    smoke_sig: np.ndarray    # (K,) blur of each sample, m
    smoke_rgb: np.ndarray    # (3,) RGB scattering colour (x LED light)
    smoke_k: np.ndarray      # (3,) RGB extinction relative to green
    flame: dict              # the flame's numbers: z_top, z_sheet, z_wake, H, gap, holes


class PlateRenderer:
    """Draws the ``plate`` appearance into frames of one camera (used by
    :class:`~fbtrack.synth.appearance.BodyRenderer` for the ``plate`` flame model); its light
    goes to the camera's :class:`PlateSensor`, linear, with the part it emits."""

    N_ANCHORS, N_SHEET, N_WAKE, N_AROUND, N_SUB = 64, 7, 14, 14, 3

    def __init__(self, body, settings, shape: str, seed: int, sensor: PlateSensor) -> None:
        self.body, self.s, self.shape, self.sensor = body, settings, shape, sensor
        self.camera, self.scene = body.camera, body.scene
        self.rnd = PlateRandom.from_seed(seed)
        self.f_px = float(np.sqrt(self.camera.K[0, 0] * self.camera.K[1, 1]))
        self.seed = int(seed)
        self._last: dict | None = None            # the state last drawn (for the sparks)
        self._sparks: dict[int, tuple[bool, np.ndarray, float, float]] = {}

    # -- the frame's scene ---------------------------------------------------------------------
    def flame_level(self, state: dict, t: float) -> float:
        """The flame's size (0..1) at ``state`` and t s: its growth after ignition
        (:func:`flame_growth`) times the pyrolysis rate (falling by up to 45 % as the char
        layer thickens: the glow schedule's progress through flaming), faded with the flight's
        flame level at flame-out (and up at a re-flaming). The flight's own flicker is not
        passed on: only the tip flickers (:meth:`_flame`)."""
        fl = float(state.get("flame", 0.0)) * self.s.flame_gain
        if str(state.get("phase", "")) != "flaming" or fl <= 1e-3:
            return 0.0
        progress = float(np.clip((float(state.get("glow", 0.2)) - 0.2) / 0.6, 0.0, 1.0))
        fade = float(_smoothstep(0.03, 0.3, fl))
        return flame_growth(self.rnd, t) * (1.0 - 0.45 * progress) * fade

    def plan(self, state: dict, t: float, light: float) -> _Plan:
        """The plate's quads with their light and emission, the flame's and the smoke's
        samples, for the body at ``state`` at time t (LED gain ``light``)."""
        from fbtrack.synth.scene import led_irradiance

        p = np.asarray(state["position"], float)
        R = np.asarray(state["R"], float)
        dims = np.asarray(state["dims"], float)
        mesh = plate_mesh(dims)
        rnd = self.rnd
        glow_raw = float(state.get("glow", 0.0))
        glow = glow_raw * self.s.glow_gain
        phase = str(state.get("phase", "burnout"))
        pts = mesh.points @ R.T + p
        corners = pts[mesh.quads]
        normals = mesh.normals @ R.T
        centres = mesh.centres @ R.T + p
        n_q = len(normals)
        tex = rnd.texture[np.arange(n_q) % len(rnd.texture)]
        d = mesh.edge_dist
        fresh = np.where((mesh.face == PLATE_INNER)[:, None], _INNER_ALBEDO,
                         np.where((mesh.face == PLATE_OUTER)[:, None], _OUTER_ALBEDO,
                                  _EDGE_ALBEDO))
        fresh = fresh * (1.0 - _FURROW_DARK * mesh.furrow)[:, None] * (0.88 + 0.24 * tex)[:, None]
        char = np.zeros(n_q)
        ash = np.zeros(n_q)
        T = np.zeros(n_q)
        eps = np.zeros(n_q)
        level = self.flame_level(state, t)
        if phase == "flaming":
            # Char creeps in from the edges (3 mm, +1.5 mm/s) and over the downstream faces
            # under the flame as the pyrolysis goes on.
            front = 0.003 + 0.0015 * max(t, 0.0)
            progress = float(np.clip((glow_raw - 0.2) / 0.6, 0.0, 1.0))
            char = np.maximum(_smoothstep(front + 0.002, front - 0.002, d),
                              0.9 * progress * np.clip(normals[:, 2], 0.0, 1.0))
            char[mesh.face == PLATE_RIM] = 1.0
            # The charred edge under the sheets glows a little.
            rim = d < 0.002
            T = np.where(rim, 950.0 + 100.0 * glow, 0.0)
            eps = np.where(rim, 0.45 * min(glow, 1.0), 0.0)
        elif phase == "glowing":
            q = float(np.clip((glow_raw - 0.25) / 0.55, 0.0, 1.0)) ** (1.0 / 0.7)
            used = 1.0 - q
            char = np.ones(n_q)
            # The oxidation front works in from the edges: a glowing rim, its width growing as
            # the char is consumed, round dark char under a growing grey-white ash skin.
            width = _RIM_W0 * (1.0 + used)
            prof = np.clip(1.0 - d / width, 0.0, 1.0)
            ash = np.clip((0.15 + 0.7 * used) * (0.7 + 0.6 * tex), 0.0, 0.95) * (1.0 - prof)
            gn = float(np.clip((glow - 0.25) / 0.55, 0.0, 1.0))
            wander = self._glow_wander(mesh.angle, t)
            T = np.where(prof > 0, glow_temperature(gn) - 120.0 * (1.0 - prof)
                         + _T_WANDER * wander, 0.0)
            eps = 0.9 * prof ** 0.7
            # A faint glow of the char through the thin ash (furrow floors: fresh char).
            faint = (prof <= 0) & (tex < 0.08 + 0.3 * mesh.furrow)
            T = np.where(faint, 760.0 + 60.0 * gn, T)
            eps = np.where(faint, 0.5 * (1.0 - ash), eps)
        else:
            char = np.ones(n_q)
            ash = np.clip(0.6 + 0.3 * tex, 0.0, 0.95)
        albedo = ((1 - char)[:, None] * fresh + char[:, None] * (
            (1 - ash)[:, None] * _CHAR_ALBEDO * (0.85 + 0.3 * tex)[:, None]
            + ash[:, None] * _ASH_ALBEDO))
        irr = float(led_irradiance(self.body.tunnel, p[None])[0]) * light + 0.03
        dirs = self.body._led_dirs(p)
        lam = (np.clip(normals @ dirs.T, 0, None).mean(axis=1) if len(dirs)
               else np.full(n_q, 0.5))
        rgb = albedo * (255.0 * irr * (0.3 + 0.9 * lam))[:, None]
        emit = np.zeros_like(rgb)
        hot = T > 0
        if hot.any():
            emit[hot] = eps[hot, None] * plate_blackbody_rgb(T[hot])
        f_pts, f_rgb, low = np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, bool)
        info = {"z_top": float(pts[:, 2].max()), "H": 0.0, "gap": 0.0, "det": 0.0,
                "holes": 0.0, "z_sheet": np.nan, "z_wake": np.nan}
        if level > 1e-3 and self.s.flame_height > 0:
            rim_w = mesh.rim @ R.T + p
            rim_n = mesh.rim_normal @ R.T
            f_pts, f_rgb, low, info = self._flame(rim_w, rim_n, pts, level, t)
            if len(f_pts):
                # The flame above lights the faces that look at it: 1/d^2 from its lower part.
                src = np.array([*rim_w[:, :2].mean(axis=0), info["z_wake"] + 0.3 * info["H"]])
                v = src[None, :] - centres
                dist = np.linalg.norm(v, axis=1)
                cos = np.clip(np.einsum("ij,ij->i", normals, v) / np.maximum(dist, 1e-9), 0, 1)
                ref = 0.02
                fall = (ref / np.maximum(dist, ref)) ** 2
                c = plate_soot_rgb(1450.0)
                rgb = rgb + albedo * (_FLAME_LIGHT * level * cos * fall)[:, None] * (
                    255.0 * c / c[1])
        sm = self._smoke(mesh, pts, R, p, phase, level, glow, d, t, info)
        return _Plan(corners, normals, rgb, emit, f_pts, f_rgb, low, *sm, info)

    def _glow_wander(self, angle: np.ndarray, t: float) -> np.ndarray:
        """The glow's wander (Q,) in [-1, 1] at t s of quads at ``angle`` (Q,) rad round the
        outline: each sector's two sinusoids (0.5-2 Hz: the local air speed's fluctuation),
        interpolated round the outline."""
        rnd = self.rnd
        v = (0.6 * np.sin(2 * np.pi * rnd.glow_f[0] * t + rnd.glow_phase[0])
             + 0.4 * np.sin(2 * np.pi * rnd.glow_f[1] * t + rnd.glow_phase[1]))   # (sectors,)
        x = (np.asarray(angle) % (2 * np.pi)) / (2 * np.pi) * _GLOW_SECTORS
        i = np.floor(x).astype(int)
        f = x - i
        return (1 - f) * v[i % _GLOW_SECTORS] + f * v[(i + 1) % _GLOW_SECTORS]

    def holes(self, u: np.ndarray, t: np.ndarray, level: float) -> np.ndarray:
        """Where the sheets are broken (bool, broadcast shape of u and t): at places u (0..1
        round the outline) and (retarded) times t s; more holes at a low burning rate."""
        u, t = np.broadcast_arrays(np.asarray(u, float) % 1.0, np.asarray(t, float))
        x = u * _HOLE_AROUND
        i = np.floor(x).astype(int)
        f = x - i
        a = _table(self.rnd.holes, t, _HOLE_DT)                # (_HOLE_AROUND, *shape)
        lo = np.take_along_axis(a, (i % _HOLE_AROUND)[None], axis=0)[0]
        hi = np.take_along_axis(a, ((i + 1) % _HOLE_AROUND)[None], axis=0)[0]
        return (1 - f) * lo + f * hi > _HOLE_THRESHOLD + 0.1 * min(level, 1.0)

    def _flame(self, rim: np.ndarray, rim_n: np.ndarray, pts: np.ndarray, level: float,
               t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
        """The flame's samples (M, 3), their emitted power (M, 3) RGB x m^2, whether each is at
        the sheets' blue base, and its numbers, over the exposure (N_SUB times): sheets from
        the edge (``rim`` (B, 3) outline, ``rim_n`` (B, 3) its outward normals) rising and
        converging into a narrow wake over the body (``pts`` its vertices), which starts a gap
        above the body while it is detached; only the wake's tip flickers."""
        rnd, s = self.rnd, self.s
        nb = len(rim)
        sel = np.linspace(0, nb, self.N_ANCHORS, endpoint=False).astype(int)
        e, en = rim[sel], rim_n[sel]
        n_a = len(e)
        u_anchor = sel / nb
        perim = float(np.linalg.norm(np.diff(np.vstack([rim, rim[:1]]), axis=0), axis=1).sum())
        ds = perim / n_a
        z_top = float(pts[:, 2].max())
        cxy = rim[:, :2].mean(axis=0)
        bx = max(0.5 * float(np.ptp(rim[:, 0])), 0.004)
        by = max(0.5 * float(np.ptp(rim[:, 1])), 0.004)
        H = s.flame_height * 1.1 * level
        det, gap = detachment(rnd, t)
        z_sheet = z_top + (1.0 - det) * 0.12 * H
        z_wake = z_sheet + det * gap
        slow = _table(rnd.slow, t, _SLOW_DT)
        widen = s.flame_width * (0.9 + 0.3 * slow[4])
        amp = 0.9 * s.flame_wobble                          # the tip's flicker, relative
        # Each sheet's (and each of the wake's azimuths') sample heights are staggered by a
        # golden-ratio offset per anchor and sub-time, so the levels do not draw lines.
        golden = 0.6180339887
        ang = (np.arange(self.N_AROUND) + 0.5) / self.N_AROUND * 2 * np.pi
        base = e + _STAND_OFF * en
        rise = np.maximum(z_sheet - base[:, 2], 0.001)                       # (n_a,)
        out_p, out_c, out_l = [], [], []
        n_hole = n_tot = 0
        for k in range(self.N_SUB):
            tk = t + s.exposure * ((k + 0.5) / self.N_SUB - 0.5)
            frac_s = (0.5 + golden * np.arange(n_a) + k / self.N_SUB) % 1.0
            zeta_s = (np.arange(self.N_SHEET)[None, :] + frac_s[:, None]) / self.N_SHEET
            col_s = plate_soot_rgb(_T_SHEET - 60.0 * zeta_s)                # (n_a, N_SHEET, 3)
            # Sheets: from the edge up to z_sheet, converging 0.75 of the way to the axis.
            kappa = (0.75 * zeta_s ** 1.5)[..., None]
            xy = base[:, None, :2] * (1 - kappa) + cxy[None, None, :] * kappa
            z = base[:, None, 2] + zeta_s * rise[:, None]
            if k == 0:
                # The holes change little over an exposure: found once per frame.
                hole = self.holes(u_anchor[:, None], tk - (z - base[:, None, 2]) / _HOLE_SPEED,
                                  level)
                broken = self.holes(u_anchor, np.full(n_a, tk), level)
            n_hole += int(hole.sum())
            n_tot += hole.size
            # Each sheet sample's power: emissivity x its area (edge length x height step).
            pw = (_SHEET_EMISSIVITY * level * ds * (rise[:, None] / self.N_SHEET)
                  * (~hole) * (1.0 - 0.3 * zeta_s))
            out_p.append(np.concatenate([xy, z[..., None]], -1).reshape(-1, 3))
            out_c.append((pw[..., None] * col_s).reshape(-1, 3))
            out_l.append(np.ones(pw.size, bool))         # thin sheets: sharp
            # The blue base where the sheets attach (CH*, C2*): a dim line along the edge.
            pwb = (_BLUE_LEVEL * level * ds * _BLUE_LEN * (~broken))[:, None] * _blue_rgb()
            out_p.append(base + np.array([0.0, 0.0, 0.5 * _BLUE_LEN]))
            out_c.append(pwb)
            out_l.append(np.ones(n_a, bool))
            # The wake: narrow (0.35-0.5 of the body's horizontal half-size), its tip flickering
            # (8-15 Hz) and tearing into tongues; the sway grows with height.
            fl_t = (0.65 * np.sin(2 * np.pi * rnd.flick_f[0] * tk + rnd.flick_phase[0])
                    + 0.35 * np.sin(2 * np.pi * rnd.flick_f[1] * tk + rnd.flick_phase[1]))
            Hw = 0.88 * H
            frac_w = (0.5 + golden * np.arange(self.N_AROUND) + k / self.N_SUB) % 1.0
            zeta_w = (np.arange(self.N_WAKE)[:, None] + frac_w[None, :]) / self.N_WAKE
            zw = z_wake + zeta_w * Hw * (1.0 + amp * fl_t * zeta_w ** 2)     # (N_WAKE, N_AROUND)
            col_w = plate_soot_rgb(_T_WAKE_BASE - (_T_WAKE_BASE - _T_WAKE_TIP) * zeta_w ** 1.2)
            prof_w = _smoothstep(0.0, 0.08, zeta_w) * (1.0 - 0.5 * zeta_w ** 2)
            shape = ((0.75 + 0.25 * _smoothstep(0.0, 0.25, zeta_w)) * (1.0 - zeta_w) ** 0.6
                     * (1.0 + 0.5 * zeta_w)) * 0.42 * widen
            zi = (np.arange(self.N_WAKE)[:, None] + int(tk * _HOLE_SPEED / 0.008)) % 64
            tongue = rnd.tongues[zi, (np.arange(self.N_AROUND) * 32 // self.N_AROUND)[None, :]]
            cut = 1.0 - _smoothstep(0.55, 0.9, zeta_w) * (tongue < 0.45)
            sway = (np.array([slow[2], slow[3]]) - 0.5) * 2.0 * s.flame_wobble * 0.5 * Hw
            norm = max(np.sqrt(bx * by) * 0.42 * widen, 1e-3)
            for frac, share in ((0.45, 0.35), (1.0, 0.65)):
                X = (cxy[0] + bx * shape * frac * np.cos(ang)[None, :]
                     + zeta_w ** 1.5 * sway[0])
                Y = (cxy[1] + by * shape * frac * np.sin(ang)[None, :]
                     + zeta_w ** 1.5 * sway[1])
                vol = np.pi * bx * by * shape ** 2 * (Hw / self.N_WAKE) / self.N_AROUND
                pw = _WAKE_EMISSIVITY * level * share * prof_w * cut * vol / norm
                out_p.append(np.stack([X, Y, zw], -1).reshape(-1, 3))
                out_c.append((pw[..., None] * col_w).reshape(-1, 3))
                out_l.append(np.zeros(X.size, bool))
        info = {"z_top": z_top, "z_sheet": z_sheet, "z_wake": z_wake, "H": H, "gap": gap * det,
                "det": det, "holes": n_hole / max(n_tot, 1)}
        return (np.concatenate(out_p), np.concatenate(out_c) / self.N_SUB,
                np.concatenate(out_l), info)

    def _smoke(self, mesh, pts: np.ndarray, R: np.ndarray, p: np.ndarray, phase: str,
               level: float, glow: float, d: np.ndarray, t: float, info: dict
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The smoke's samples (K, 3), their optical depth x area (K,) m^2, blur (K,) m, colour
        (3,) and extinction (3,): flaming, a thin bluish-grey column from the wake's tip;
        glowing, yellow-brown smoke rising from the glowing edge (up to 24 columns), widening
        (5 mm + 0.25 of its height) as it dilutes, its optical depth times width conserved."""
        empty = (np.zeros((0, 3)), np.zeros(0), np.zeros(0), np.ones(3), np.ones(3))
        if phase == "flaming" and level > 1e-3:
            tau0, colour, k = _SMOKE["flaming"]
            cxy = (mesh.rim @ R.T + p)[:, :2].mean(axis=0)
            top = info["z_wake"] + 0.9 * info["H"]
            half = 0.1 * float(np.ptp(pts[:, 0]) + np.ptp(pts[:, 1]))
            src = np.array([[cxy[0] + o, cxy[1], top] for o in np.linspace(-half, half, 5)])
            strength = tau0 * level
        elif phase == "glowing" and glow > 1e-3:
            tau0, colour, k = _SMOKE["glowing"]
            rim = mesh.rim @ R.T + p
            src = rim[np.linspace(0, len(rim), 24, endpoint=False).astype(int)]
            strength = tau0 * glow
        else:
            return empty
        n_z = 12
        zeta = (np.arange(n_z) + 0.5) / n_z
        h = zeta * _SMOKE_H
        wid = _SMOKE_W0 + 0.25 * h
        drift = ((_table(self.rnd.slow[5:6], t, _SLOW_DT)[0] - 0.5)
                 * 0.3 * h)[None, :, None] * np.array([1.0, 0.6])[None, None, :]
        xy = src[:, None, :2] + drift
        z = src[:, None, 2] + h[None, :]
        pos = np.concatenate([xy, z[..., None]], -1)
        spread = float(np.sqrt(np.mean(np.sum((src[:, :2] - src[:, :2].mean(0)) ** 2, 1))))
        front_w = max(2.0 * spread, _SMOKE_W0)
        o = np.full((len(src), n_z), strength * front_w * (_SMOKE_H / n_z) / len(src))
        o *= 1.0 - _smoothstep(0.6, 1.0, zeta)[None, :]
        sig = np.broadcast_to(0.5 * wid, o.shape)
        return pos.reshape(-1, 3), o.reshape(-1), sig.reshape(-1), colour, k

    # -- drawing -------------------------------------------------------------------------------
    def draw(self, frame: np.ndarray, states: list[dict], times: np.ndarray, light: float,
             ghosts: bool = True) -> None:
        """Draw the plate, its glow, flame and smoke (and their reflections, without the lens's
        glare) for the sub-frame ``states`` at ``times`` into ``frame`` (H, W, 3) uint8 BGR, in
        place, with the lens's glare round the direct image."""
        st, t, vel = exposure_mid(states, times)
        self._last = st
        plan = self.plan(st, t, light)
        if ghosts and self.s.ghost_gain > 0:
            for face in self.body.mirrors:
                self._render(frame, plan, st, vel, light, face, self.body.window_masks[face],
                             self.scene.reflectance, self.s.ghost_gain, 2, optics=False)
        self._render(frame, plan, st, vel, light, None, self.scene.aperture, None, 1.0,
                     self.s.supersample, optics=True)

    def render_layers(self, plan: _Plan, state: dict, vel: np.ndarray, face: str | None,
                      ss: int, frame_shape: tuple[int, int], pad_extra: int = 0
                      ) -> tuple[tuple[int, int, int, int], np.ndarray, np.ndarray,
                                 np.ndarray, np.ndarray] | None:
        """The body's coverage (rh, rw), its reflected light and the emitted light (rh, rw, 3)
        BGR and the smoke's optical depth (rh, rw) on a pixel box (x0, y0, x1, y1), the body
        and flame motion-blurred (:func:`~fbtrack.synth.mesh_layers.mesh_layers`, back faces
        culled); None when nothing is seen."""
        import cv2

        cam = self.camera
        mir = self.body._mirror
        quads, fpts, sp = plan.quads, plan.flame_pts, plan.smoke_pts
        normals = plan.normals
        pos = np.asarray(state["position"], float)
        if face is not None:
            quads, fpts, sp, pos = (mir(x, face) for x in (quads, fpts, sp, pos))
            normals = self.body._mirror_vec(normals, face)
        facing = np.einsum("ij,ij->i", normals, cam.centre - quads.mean(axis=1)) > 0
        k_px = cam.pixels_per_metre(pos)
        sig_s = float(plan.smoke_sig.max()) * k_px if len(sp) else 0.0
        # The smoke's samples size the box too (they carry no light here).
        allf = np.concatenate([fpts, sp])
        allc = np.concatenate([plan.flame_rgb, np.zeros((len(sp), 3))])
        allow = np.concatenate([plan.flame_low, np.zeros(len(sp), bool)])
        got = mesh_layers(cam, quads, allf, pos, vel, self.s.exposure, plan.rgb, plan.emit,
                          allc, allow, ss, frame_shape, _MESH_STYLE, facing=facing,
                          pad_extra=int(pad_extra + np.ceil(3 * sig_s)))
        if got is None:
            return None
        box, cov, refl, emit = got
        x0, y0, x1, y1 = box
        rw, rh = x1 - x0, y1 - y0
        tau = np.zeros((rh, rw), np.float32)
        if len(sp):
            uvs = cam.project(sp)
            oks = np.all(np.isfinite(uvs), 1) & (cam.depth(sp) > 0)
            if oks.any():
                sel = np.nonzero(oks)[0]
                sig = plan.smoke_sig[sel] * k_px
                cut = np.median(sig)
                for band in (sig <= cut, sig > cut):
                    if band.any():
                        canvas = splat(uvs[sel[band]] - [x0, y0],
                                       (plan.smoke_o[sel[band]] * k_px * k_px)[:, None], rw, rh)
                        tau += cv2.GaussianBlur(canvas[..., 0], (0, 0),
                                                max(float(sig[band].mean()), 0.6))
        return box, cov, refl, emit, tau

    def _render(self, frame: np.ndarray, plan: _Plan, state: dict, vel: np.ndarray,
                light: float, face: str | None, mask: np.ndarray, weight: np.ndarray | None,
                gain: float, ss: int, optics: bool) -> None:
        from fbtrack.synth.scene import led_irradiance

        pad = glare_reach(self.f_px) if optics else 0
        got = self.render_layers(plan, state, vel, face, ss, frame.shape[:2], pad)
        if got is None:
            return
        box, cov, refl, emit, tau = got
        m3 = window_weights(mask, weight, gain, box)
        if m3 is None:
            return
        lin, em = self.sensor.linear(frame, box)
        keep = 1.0 - m3 * cov[..., None]
        new_emit = m3 * emit
        lin = lin * keep + m3 * refl + new_emit
        em = em * keep + new_emit
        if tau.max() > 0:
            # The smoke: the half of it in front of the body veils it; it scatters the LEDs'
            # light (and its colour's extinction reddens what it veils).
            p = np.asarray(state["position"], float)
            irr = float(led_irradiance(self.body.tunnel, p[None])[0]) * light + 0.03
            tr = np.exp(-(tau * (1.0 - 0.5 * cov))[..., None]
                        * plan.smoke_k[::-1][None, None, :]).astype(np.float32)
            veil = m3 * (1.0 - tr)
            scat = (plan.smoke_rgb[::-1] * 255.0 * irr).astype(np.float32)
            lin = lin * (1.0 - veil) + veil * scat
            em = em * (1.0 - veil)
        if optics:
            halo = veiling_glare(new_emit.astype(np.float32), self.f_px)
            lin = lin + halo
            em = em + halo
        self.sensor.store(frame, box, lin, em)

    # -- sparks --------------------------------------------------------------------------------
    def draw_embers(self, frame: np.ndarray, embers: list, times: np.ndarray) -> None:
        """Draw the sparks alive during the exposure: the flight's embers shed while the plate
        flames (decided when each is first seen), each from a seeded point of its edge (the
        ember's track moved there), small (0.4 of the ember's size), bright (1250-1500 K,
        cooling to 900 K) and short-lived: 0.08-0.25 s after it was shed; 12 samples over the
        exposure (a streak)."""

        if self.s.ember_gain <= 0 or not embers or self._last is None:
            return
        cam = self.camera
        t = float(np.asarray(times, float).mean())
        e = self.s.exposure
        sub = t + e * ((np.arange(12) + 0.5) / 12 - 0.5)
        h, w = frame.shape[:2]
        st = self._last
        for j, ember in enumerate(embers):
            got = ember_samples(ember, sub)
            if got is None:
                continue
            et, _, ts, pos, _ = got
            if j not in self._sparks:
                rng = np.random.default_rng([self.seed, j, 7103])
                mesh = plate_mesh(np.asarray(st["dims"], float))
                i = int(rng.integers(0, len(mesh.rim)))
                R = np.asarray(st["R"], float)
                start = np.asarray(st["position"], float) + R @ mesh.rim[i]
                first = np.array([np.interp(et[0], et, ember.positions[:, c]) for c in range(3)])
                self._sparks[j] = (str(st.get("phase", "")) == "flaming", start - first,
                                   float(rng.uniform(0.08, 0.25)), float(rng.uniform(0, 1)))
            flaming, offset, life, u = self._sparks[j]
            age = ts - et[0]
            alive = age <= life
            if not flaming or not alive.any():
                continue
            age, pts = age[alive], pos[alive] + offset
            T = 900.0 + (350.0 + 250.0 * u) * np.exp(-age / (0.5 * life))
            size = 0.4 * float(ember.size)
            pw = (0.9 * plate_blackbody_rgb(T) * np.pi * (0.5 * size) ** 2 * self.s.ember_gain
                  / len(sub))
            hit = splat_points(cam, pts, pw, (w, h), self.scene.aperture)
            if hit is None:
                continue
            self.sensor.add_emitted(frame, *hit)
