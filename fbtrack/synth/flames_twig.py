"""The ``twig`` appearance (HELD OUT of all detector and estimator tuning): a charred length of
eucalypt twig tumbling in the up-flow, and a surveillance-style camera whose image processor
denoises in time and sharpens.

Written after ``plate`` had been reported on, from physical descriptions of burning wood
cylinders and of real cameras' image processors only (docs/twin.md, "twig (HELD OUT)", gives
the numbers and why), never from what the detector assumes; no detector, tracker or fit has
been run on it. Tunnel frame, m, s, K; the air flows up (+z), so the flames, the smoke and the
shed embers are carried *downstream*, up.

- **Body** (:func:`fbtrack.synth.body_shapes.twig_mesh`): a solid, slightly oval, tapering,
  bowed wooden cylinder with bark ridges and knots, a sawn butt and a broken tip; its volume
  centroid is the truth's centre.
- **Flame**: intermittent **pyrolysis jets** issuing from the char's cracks (each a short
  flamelet bent downstream by the cross-flow, 60-250 ms long) and a **wake flame anchored at
  the body's downstream end** (its highest part), whose length wanders with the wake's
  turbulence and which **blows off** now and then (carried away downstream as a burning pocket)
  and re-attaches; soot colours by Planck's law (emissivity ~ lambda^-1.0).
- **Glowing**: cherry-red char (900-1110 K, hottest facing upstream) checked by transverse and
  longitudinal cracks that glow white-yellow (~220 K hotter: fresh char and cavity emission);
  an ash-grey cap growing from the thin tip end, which is consumed first.
- **Smoke**: dense grey-white puffs (neutral extinction) shed from the downstream end and
  carried up at the near wake's convective speed, widening as they dilute.
- **Embers**: char fragments shed from the downstream end in both burning phases, carried up
  faster than the brand, cooling.
- **Camera** (:class:`TwigSensor`): read and photon noise in the sensor, then the image
  processor's **motion-adaptive temporal noise reduction** (a recursive filter that averages
  still pixels over frames and lets moving ones through: trails where the difference is
  marginal) and **unsharp-mask sharpening** of the luma (halos at edges, cored), then 8 bits;
  x264 ``medium`` with a key frame every 0.5 s
  (:func:`fbtrack.synth.appearance.appearance_for_preset`).

The truth is untouched: ``truth/<camera>.csv`` u, v are the twig's centre of mass projected.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from fbtrack.synth.body_shapes import TWIG_BUTT, TWIG_SIDE, TWIG_TIP, twig_mesh
from fbtrack.synth.flames_quill import _smoothstep
from fbtrack.synth.flames_soot import ember_samples, exposure_mid, window_weights
from fbtrack.synth.mesh_layers import MeshStyle, mesh_layers, splat, splat_points
from fbtrack.synth.spectral import LAMBDA_NM, SpectralCamera, gaussian_filters

__all__ = [
    "TWIG_CAMERA",
    "TwigRandom",
    "TwigRenderer",
    "TwigSensor",
    "attachment",
    "char_temperature",
    "twig_blackbody_rgb",
    "twig_camera_response",
    "twig_soot_rgb",
]

# ---------------------------------------------------------------------------------------------
# Radiometry of the twig look's camera
# ---------------------------------------------------------------------------------------------
#: Illuminance (lux) that reads 255 on white at LED irradiance 1, the LEDs' colour temperature
#: (K; white balance) and soot's spectral exponent (eps ~ lambda^-a) for this look.
TWIG_LUX, LED_CCT, SOOT_ALPHA = 70.0, 5600.0, 1.0


def twig_camera_response(lambda_nm: np.ndarray = LAMBDA_NM) -> np.ndarray:
    """Relative spectral sensitivities (3, n) (R, G, B): R 610 +- 42 nm, G 545 +- 40 nm,
    B 460 +- 30 nm, behind an IR cut (50 % at 660 nm)."""
    return gaussian_filters(lambda_nm, ((610.0, 42.0), (545.0, 40.0), (460.0, 30.0)),
                            (660.0, 10.0))


_CAMERA = SpectralCamera(twig_camera_response, TWIG_LUX, LED_CCT, SOOT_ALPHA, LAMBDA_NM)


def twig_blackbody_rgb(T: np.ndarray | float) -> np.ndarray:
    """Pixel value (..., 3) RGB of a blackbody at T (...) K through this look's camera."""
    return _CAMERA.blackbody_rgb(T)


def twig_soot_rgb(T: np.ndarray | float) -> np.ndarray:
    """Pixel value (..., 3) RGB of soot (emissivity 1 at 550 nm, ~ lambda^-1) at T (...) K."""
    return _CAMERA.soot_rgb(T)


# ---------------------------------------------------------------------------------------------
# The camera: sensor noise, temporal noise reduction, sharpening
# ---------------------------------------------------------------------------------------------
#: Per preset: the temporal filter's strength (the share of the previous output a still pixel
#: keeps) and the sharpening's amount (``AppearanceSettings.tnr_strength``, ``sharpen_amount``).
TWIG_CAMERA: dict[str, tuple[float, float]] = {"easy": (0.6, 0.4), "standard": (0.7, 0.6),
                                               "hard": (0.8, 0.8)}
#: The temporal filter's motion thresholds (DN of luma difference): full filtering below
#: ``TNR_FLOOR + TNR_PER_SIGMA sigma``, none above twice that (a linear ramp between).
TNR_FLOOR, TNR_PER_SIGMA = 4.0, 2.0
#: The sharpening's Gaussian (sigma px) and coring (DN of luma detail ignored).
SHARPEN_SIGMA, SHARPEN_CORING = 1.0, 1.0
#: Shares of the preset's noise (1-sigma DN at 128 DN): read noise, photon noise; the share
#: independent per channel.
READ_SHARE, PHOTON_SHARE, CHROMA = 0.8, 0.6, 0.5
_LUMA_BGR = np.array([0.114, 0.587, 0.299], np.float32)


class TwigSensor:
    """The twig look's camera, applied to each whole frame (H, W, 3) BGR uint8 in time order,
    before the twin's writer (:meth:`apply`):

    1. read noise and photon noise (variance ``x / e_per_dn``) from the preset's
       ``sensor_noise`` (1-sigma DN at 128 DN; partly shared by the channels);
    2. temporal noise reduction: ``out_k = a out_{k-1} + (1 - a) in_k`` per pixel, with
       ``a = strength`` where the luma differs from the last output by less than
       ``thr = TNR_FLOOR + TNR_PER_SIGMA sigma``, falling linearly to 0 at ``2 thr`` (moving
       things pass; marginal differences leave trails); still noise falls by
       ``sqrt((1 - a) / (1 + a))``;
    3. unsharp-mask sharpening of the luma: ``+ amount core(Y - G_sigma * Y)`` added to every
       channel (``core`` drops the first ``SHARPEN_CORING`` DN of detail);
    4. 8-bit rounding and saturation.

    Fixed per camera (its name) and seed."""

    PAD = 61

    def __init__(self, camera, settings, seed: int = 0) -> None:
        w, h = camera.image_size
        self.size = (w, h)
        self.strength = float(settings.tnr_strength)
        self.amount = float(settings.sharpen_amount)
        sigma = float(settings.sensor_noise)
        self.sigma_dn = sigma
        self.read_dn = READ_SHARE * sigma
        self.e_per_dn = 128.0 / max((PHOTON_SHARE * sigma) ** 2, 1e-12)
        self.thr = TNR_FLOOR + TNR_PER_SIGMA * sigma
        self.rng = np.random.default_rng([int(seed), zlib.crc32(camera.name.encode()), 9127])
        self.noisy = sigma > 0
        if self.noisy:
            lut = np.sqrt(self.read_dn**2 + np.arange(256.0) / self.e_per_dn)
            self.sigma_lut = lut.astype(np.float32)
            common = self.rng.standard_normal((h + self.PAD, w + self.PAD, 1), dtype=np.float32)
            own = self.rng.standard_normal((h + self.PAD, w + self.PAD, 3), dtype=np.float32)
            self.bank = (np.float32(np.sqrt(1 - CHROMA**2)) * common
                         + np.float32(CHROMA) * own).astype(np.float32)
            del common, own
        self.previous: np.ndarray | None = None
        self.frame_index = 0

    def weight(self, diff: np.ndarray) -> np.ndarray:
        """The temporal filter's weight of the previous output (...) at luma differences
        ``diff`` (...) DN."""
        x = np.abs(np.asarray(diff, np.float32)) / np.float32(self.thr)
        return (np.float32(self.strength) * np.clip(2.0 - x, 0.0, 1.0)).astype(np.float32)

    def denoise(self, x: np.ndarray) -> np.ndarray:
        """One step of the temporal filter on the noisy frame ``x`` (H, W, 3) float32: the
        filtered frame (also kept for the next step)."""
        import cv2

        if self.previous is None or self.strength <= 0:
            out = x.copy()
        else:
            d = x - self.previous
            lum = cv2.transform(d, _LUMA_BGR.reshape(1, 3))
            a = self.weight(lum)[..., None]
            out = x + a * (self.previous - x)
        self.previous = out
        return out

    def sharpen(self, x: np.ndarray) -> np.ndarray:
        """Unsharp masking of the luma of ``x`` (H, W, 3) float32 (returned, new)."""
        import cv2

        if self.amount <= 0:
            return x
        y = cv2.transform(x, _LUMA_BGR.reshape(1, 3))
        detail = y - cv2.GaussianBlur(y, (0, 0), SHARPEN_SIGMA)
        detail = np.sign(detail) * np.maximum(np.abs(detail) - SHARPEN_CORING, 0.0)
        return x + (self.amount * detail)[..., None]

    def apply(self, frame: np.ndarray) -> np.ndarray:
        """Noise, temporal filter, sharpening and 8 bits on ``frame`` (H, W, 3) uint8 in place
        (and return it)."""
        import cv2

        w, h = self.size
        x = frame.astype(np.float32)
        if self.noisy:
            dy, dx = self.rng.integers(0, self.PAD + 1, 2)
            sig = cv2.LUT(frame, self.sigma_lut)
            x += self.bank[dy:dy + h, dx:dx + w] * sig
        x = self.sharpen(self.denoise(x))
        frame[...] = np.clip(x + 0.5, 0, 255).astype(np.uint8)
        self.frame_index += 1
        return frame


# ---------------------------------------------------------------------------------------------
# Random details of one brand
# ---------------------------------------------------------------------------------------------
#: How long (s) the brand's event tables run (longer runs wrap round).
_T_TABLE = 240.0
#: Knot spacing (s) of the slow table and of the wake's turbulence.
_SLOW_DT, _TURB_DT = 0.3, 0.04
_N_SLOW = int(_T_TABLE / _SLOW_DT) + 2
_N_TURB = int(_T_TABLE / _TURB_DT) + 2
#: Pyrolysis jets: sites (on the cracks), bursts per second per site while flaming, duration
#: (s) range.
N_JET_SITES, JET_RATE, JET_LIFE = 14, 0.45, (0.06, 0.25)
#: Wake flame blow-off: mean attached time (s), blown-off time range (s), the fade on blowing
#: off and the re-attachment (s).
ATTACHED_MEAN, BLOWN_OFF, FADE_OFF, FADE_ON = 0.9, (0.1, 0.4), 0.025, 0.06
#: Smoke puffs released per second (flaming, glowing) and how long one is followed (s).
PUFF_RATE, PUFF_LIFE = {"flaming": 8.0, "glowing": 5.0}, 0.15


def _poisson_times(rng: np.random.Generator, rate: float, t_end: float) -> np.ndarray:
    """Event times (n,) s of a Poisson process of ``rate`` /s on [0, t_end)."""
    n = int(rng.poisson(rate * t_end))
    return np.sort(rng.uniform(0.0, t_end, n))


@dataclass(frozen=True)
class TwigRandom:
    """Random details of one brand's look, fixed by the scene's seed (every camera sees the same
    brand): the jets' sites (14,) (0..1: where along the crack samples), each site's burst
    starts (n,) s and durations (n,) s; the wake's switching times (alternately blown off and
    re-attached, (2 n,) s from an attached start); its turbulence table (_N_TURB,) in
    [-1, 1]; a slow table (4, _N_SLOW) on [0, 1] (0 width, 1-2 sway, 3 glow wander); per
    phase the smoke puffs' release times (n,) s, strengths (n,) and sideways places (n,) in
    [-1, 1]; the jets' penetration and length draws per site (2, 14); the flame's growth
    time (s)."""

    jet_site_u: np.ndarray
    jet_starts: tuple[np.ndarray, ...]
    jet_lives: tuple[np.ndarray, ...]
    jet_shape: np.ndarray
    switches: np.ndarray
    turb: np.ndarray
    slow: np.ndarray
    puffs: dict
    tau_grow: float

    @staticmethod
    def from_seed(seed: int) -> TwigRandom:
        rng = np.random.default_rng([int(seed), 5521])
        starts, lives = [], []
        for _ in range(N_JET_SITES):
            st = _poisson_times(rng, JET_RATE, _T_TABLE)
            starts.append(st)
            lives.append(rng.uniform(*JET_LIFE, len(st)))
        sw, t = [], 0.0
        while t < _T_TABLE:
            t += float(rng.exponential(ATTACHED_MEAN))
            sw.append(t)                                      # blows off
            t += float(rng.uniform(*BLOWN_OFF))
            sw.append(t)                                      # re-attaches
        # The wake's turbulence: knots every 0.04 s (its power up to ~12 Hz), smoothed a little.
        turb = rng.uniform(-1.0, 1.0, _N_TURB)
        turb = 0.5 * turb + 0.25 * (np.roll(turb, 1) + np.roll(turb, -1))
        puffs = {}
        for ph, rate in PUFF_RATE.items():
            times = _poisson_times(rng, rate, _T_TABLE)
            puffs[ph] = (times, rng.uniform(0.5, 1.5, len(times)), rng.uniform(-1, 1, len(times)))
        return TwigRandom(rng.uniform(0, 1, N_JET_SITES), tuple(starts), tuple(lives),
                          rng.uniform(0, 1, (2, N_JET_SITES)), np.asarray(sw),
                          turb / max(float(np.abs(turb).max()), 1e-9),
                          rng.uniform(0, 1, (4, _N_SLOW)), puffs, float(rng.uniform(0.3, 0.5)))


def _knots(table: np.ndarray, t: float, dt: float) -> np.ndarray:
    """Smoothly interpolated values (...) of a knot table (..., n) at t s (knots dt apart)."""
    n = table.shape[-1]
    x = (float(t) % (dt * (n - 1))) / dt
    i = int(np.floor(x))
    f = x - i
    f = f * f * (3 - 2 * f)
    return (1 - f) * table[..., i] + f * table[..., min(i + 1, n - 1)]


def attachment(rnd: TwigRandom, t: float) -> tuple[float, float]:
    """The wake flame's attachment at t s (0: blown off, 1: attached; it fades out over
    ``FADE_OFF`` s after blowing off and back over ``FADE_ON`` s after re-attaching) and the time
    (s) since it last blew off (inf before the first)."""
    t = float(t) % _T_TABLE
    sw = rnd.switches
    k = int(np.searchsorted(sw, t, side="right"))      # switches passed
    if k == 0:
        return 1.0, np.inf
    since = t - float(sw[k - 1])
    if k % 2 == 1:                                     # blown off since sw[k - 1]
        return float(1.0 - _smoothstep(0.0, FADE_OFF, since)), since
    off_since = t - float(sw[k - 2])
    return float(_smoothstep(0.0, FADE_ON, since)), off_since


def char_temperature(g: float, upstream: np.ndarray | float = 0.0) -> np.ndarray:
    """The glowing char's surface temperature (K) at the glow schedule's relative level g (0..1:
    1 at flame-out, 0 at burnout) on faces whose normal points upstream by ``upstream`` (0..1,
    ``-n_z``): ``900 + 150 g + 60 upstream`` (cherry red; the stagnation side, where the
    oxygen's mass transfer peaks, runs hotter)."""
    return 900.0 + 150.0 * float(np.clip(g, 0.0, 1.0)) + 60.0 * np.clip(upstream, 0.0, 1.0)


# ---------------------------------------------------------------------------------------------
# The renderer
# ---------------------------------------------------------------------------------------------
#: Fresh bark (grey-brown), the sawn butt's pale wood, the broken tip's fibres; char; ash.
_BARK_ALBEDO = np.array([0.30, 0.25, 0.20])
_WOOD_ALBEDO = np.array([0.55, 0.42, 0.28])
_FIBRE_ALBEDO = np.array([0.45, 0.35, 0.24])
_CHAR_ALBEDO = np.array([0.035, 0.033, 0.031])
_ASH_ALBEDO = np.array([0.50, 0.49, 0.47])
#: The cracks: hotter than the char round them (K), their emissivity (cavities) and open width
#: (m).
_CRACK_DT, _CRACK_EPS, _CRACK_W = 220.0, 0.95, 0.0003
#: The wake flame: soot emissivity per unit of its width, temperatures (K) at its base and tip,
#: the speed (m/s) a blown-off pocket is carried up at and how fast it burns out (s).
_WAKE_EMISSIVITY, _T_WAKE_BASE, _T_WAKE_TIP = 0.035, 1450.0, 1180.0
_POCKET_SPEED, _POCKET_TAU = 2.5, 0.03
#: The jets: emissivity per unit width, temperature (K) at the crack and at the tip.
_JET_EMISSIVITY, _T_JET_BASE, _T_JET_TIP = 0.05, 1600.0, 1300.0
_FLAME_LIGHT = 2.0
#: Smoke: optical depth at the source (flaming x level, glowing x glow), scattering colour
#: (RGB: albedo x colour; grey-white), extinction (neutral: particles larger than the
#: wavelength), the near wake's convective speed (m/s), the puff's size at release (m).
_SMOKE_TAU = {"flaming": 0.5, "glowing": 0.9}
_SMOKE_RGB, _SMOKE_K = np.array([0.80, 0.80, 0.78]), np.ones(3)
_PUFF_SPEED, _PUFF_SIG0 = 2.2, 0.004
_MESH_STYLE = MeshStyle(sig_hi_m=0.0025, sig_low_m=0.0007, sample_budget=900)


@dataclass
class _Plan:
    """One frame's geometry in the tunnel frame."""

    quads: np.ndarray        # (Q, 4, 3) corners
    normals: np.ndarray      # (Q, 3) outward
    rgb: np.ndarray          # (Q, 3) reflected light, RGB 8-bit units
    emit: np.ndarray         # (Q, 3) thermal emission, RGB
    flame_pts: np.ndarray    # (M, 3) flame and crack samples
    flame_rgb: np.ndarray    # (M, 3) emitted power per sample, RGB (8-bit units x m^2)
    flame_low: np.ndarray    # (M,) bool: a crack sample (sharp)
    flame_nrm: np.ndarray    # (M, 3) the surface's normal at a crack sample (0 for flames)
    smoke_pts: np.ndarray    # (K, 3)
    smoke_o: np.ndarray      # (K,) optical depth x area per sample, m^2
    smoke_sig: np.ndarray    # (K,) blur of each sample, m
    info: dict               # the flame's numbers: anchor, H, attached, jets, T_char, T_crack


class TwigRenderer:
    """Draws the ``twig`` appearance into frames of one camera (used by
    :class:`~fbtrack.synth.appearance.BodyRenderer` for the ``twig`` flame model)."""

    N_WAKE, N_AROUND, N_JET, N_SUB = 12, 10, 10, 3

    def __init__(self, body, settings, shape: str, seed: int) -> None:
        self.body, self.s, self.shape = body, settings, shape
        self.camera, self.scene = body.camera, body.scene
        self.rnd = TwigRandom.from_seed(seed)
        self.f_px = float(np.sqrt(self.camera.K[0, 0] * self.camera.K[1, 1]))
        self.seed = int(seed)
        self._last: dict | None = None
        self._sparks: dict[int, tuple[bool, np.ndarray, float, float, float]] = {}

    # -- the frame's scene ---------------------------------------------------------------------
    def flame_level(self, state: dict, t: float) -> float:
        """The flame's size (0..1): growing over the first second after ignition (insertion),
        following the pyrolysis rate down (by up to 40 % through flaming), faded with the
        flight's flame level at flame-out and re-flaming (its flicker is not passed on)."""
        fl = float(state.get("flame", 0.0)) * self.s.flame_gain
        if str(state.get("phase", "")) != "flaming" or fl <= 1e-3:
            return 0.0
        progress = float(np.clip((float(state.get("glow", 0.2)) - 0.2) / 0.6, 0.0, 1.0))
        grow = 1.0 - 0.7 * np.exp(-max(float(t), 0.0) / self.rnd.tau_grow)
        return float(grow * (1.0 - 0.4 * progress) * _smoothstep(0.03, 0.3, fl))

    @staticmethod
    def anchor(pts: np.ndarray, dims: np.ndarray) -> np.ndarray:
        """The wake flame's anchor (3,): the body's downstream end, at the height of its
        highest vertex (of ``pts`` (P, 3)) and, across the flow, at the soft maximum of the
        vertices' height (weights ``exp((z - z_max) / (0.15 d))``, d the mean of W and D), so it
        moves smoothly as the twig turns."""
        d = 0.5 * float(dims[1] + dims[2])
        z_max = float(pts[:, 2].max())
        w = np.exp((pts[:, 2] - z_max) / (0.15 * d))
        xy = (w[:, None] * pts[:, :2]).sum(axis=0) / w.sum()
        return np.array([xy[0], xy[1], z_max])

    def plan(self, state: dict, t: float, light: float) -> _Plan:
        """The twig's quads with their light and emission, the flame's, cracks' and smoke's
        samples for the body at ``state`` at t s (LED gain ``light``)."""
        from fbtrack.synth.scene import led_irradiance

        p = np.asarray(state["position"], float)
        R = np.asarray(state["R"], float)
        dims = np.asarray(state["dims"], float)
        mesh = twig_mesh(dims)
        rnd = self.rnd
        glow_raw = float(state.get("glow", 0.0))
        glow = glow_raw * self.s.glow_gain
        phase = str(state.get("phase", "burnout"))
        pts = mesh.points @ R.T + p
        corners = pts[mesh.quads]
        normals = mesh.normals @ R.T
        centres = mesh.centres @ R.T + p
        n_q = len(normals)
        tex = np.sin(12.9898 * np.arange(n_q) + 78.233) * 43758.5453 % 1.0
        side = mesh.face == TWIG_SIDE
        ridge = 0.85 + 0.3 * (0.5 + 0.5 * np.cos(7.0 * mesh.phi + 3.0 * mesh.s))
        fresh = np.where((mesh.face == TWIG_BUTT)[:, None], _WOOD_ALBEDO,
                         np.where((mesh.face == TWIG_TIP)[:, None], _FIBRE_ALBEDO,
                                  _BARK_ALBEDO * (ridge * (1.0 - 0.3 * mesh.knot))[:, None]))
        level = self.flame_level(state, t)
        upstream = np.clip(-normals[:, 2], 0.0, 1.0)
        T = np.zeros(n_q)
        eps = np.zeros(n_q)
        ash = np.zeros(n_q)
        crack_T, crack_eps = 0.0, 0.0
        info_reach = 0.0
        if phase == "flaming":
            # The bark chars from the ends and in patches, more as the pyrolysis goes on.
            progress = float(np.clip((glow_raw - 0.2) / 0.6, 0.0, 1.0))
            share = float(np.clip(0.35 + 0.15 * max(t, 0.0) + 0.5 * progress, 0.0, 1.0))
            end = np.minimum(mesh.s, 1.0 - mesh.s)
            char = np.where(side, ((tex + 2.0 * end) < 1.6 * share).astype(float), 1.0)
            T = np.where(char > 0, 850.0 + 100.0 * min(glow, 1.0), 0.0)
            eps = 0.3 * char
            crack_T, crack_eps = 1100.0 + 150.0 * min(glow, 1.0), share
        elif phase == "glowing" and glow > 1e-3:
            gn = float(np.clip((glow - 0.25) / 0.55, 0.0, 1.0))
            used = 1.0 - gn
            char = np.ones(n_q)
            wander = 15.0 * (2.0 * float(_knots(rnd.slow[3], t, _SLOW_DT)) - 1.0)
            T = char_temperature(gn, upstream) + wander
            eps = np.full(n_q, 0.9)
            # The ash cap: the thin tip end is consumed first and keeps its ash (a dim grey).
            reach = 0.15 + 0.35 * used
            cover = _smoothstep(1.0 - reach - 0.05, 1.0 - reach + 0.05, mesh.s)
            ash = np.clip(cover * (0.75 + 0.2 * used) * (0.85 + 0.3 * tex), 0.0, 0.95)
            crack_T, crack_eps = float(char_temperature(gn)) + _CRACK_DT + wander, 1.0
            info_reach = reach
        else:
            char = np.ones(n_q) if phase != "flaming" else np.zeros(n_q)
            ash = np.where(phase == "burnout", np.clip(0.6 + 0.3 * tex, 0.0, 0.95), 0.0)
        albedo = ((1 - char)[:, None] * fresh + char[:, None] * (
            (1 - ash)[:, None] * _CHAR_ALBEDO + ash[:, None] * _ASH_ALBEDO))
        irr = float(led_irradiance(self.body.tunnel, p[None])[0]) * light + 0.03
        dirs = self.body._led_dirs(p)
        lam = (np.clip(normals @ dirs.T, 0, None).mean(axis=1) if len(dirs)
               else np.full(n_q, 0.5))
        rgb = albedo * (255.0 * irr * (0.3 + 0.9 * lam))[:, None]
        emit = np.zeros_like(rgb)
        hot = (T > 0) & (eps > 0)
        if hot.any():
            # Ash insulates: the glow under it is dim.
            emit[hot] = ((eps * (1.0 - 0.85 * ash))[hot, None] * twig_blackbody_rgb(T[hot]))
        anchor = self.anchor(pts, dims)
        info = {"anchor": anchor, "H": 0.0, "attached": 0.0, "jets": 0, "T_char": T,
                "T_crack": crack_T, "upstream": upstream}
        f_pts, f_rgb, f_low, f_nrm = [], [], [], []
        if crack_T > 0 and crack_eps > 0:
            c_pts = mesh.crack_pts @ R.T + p
            c_nrm = mesh.crack_normals @ R.T
            s_c = (mesh.crack_pts[:, 0] - mesh.points[:, 0].min()) / dims[0]
            # Under the ash cap the cracks show, dimmed by half (the ash's own cracks).
            under = 1.0 - 0.5 * _smoothstep(1.0 - info_reach - 0.05, 1.0 - info_reach + 0.05,
                                            s_c) * (info_reach > 0)
            up_c = np.clip(-c_nrm[:, 2], 0.0, 1.0)
            pw = (_CRACK_EPS * crack_eps * _CRACK_W * mesh.crack_step * under)[:, None] * (
                twig_blackbody_rgb(crack_T + 60.0 * up_c))
            f_pts.append(c_pts)
            f_rgb.append(pw)
            f_low.append(np.ones(len(c_pts), bool))
            f_nrm.append(c_nrm)
        if level > 1e-3 and self.s.flame_height > 0:
            fp, fc, info2 = self._flame(mesh, R, p, pts, dims, anchor, level, t)
            info.update(info2)
            if len(fp):
                f_pts.append(fp)
                f_rgb.append(fc)
                f_low.append(np.zeros(len(fp), bool))
                f_nrm.append(np.zeros((len(fp), 3)))
                # The wake flame lights the faces that look at it: 1/d^2 from its lower part.
                src = anchor + [0.0, 0.0, 0.3 * info["H"]]
                v = src[None, :] - centres
                dist = np.linalg.norm(v, axis=1)
                cos = np.clip(np.einsum("ij,ij->i", normals, v) / np.maximum(dist, 1e-9), 0, 1)
                fall = (0.02 / np.maximum(dist, 0.02)) ** 2
                c = twig_soot_rgb(1400.0)
                rgb = rgb + albedo * (_FLAME_LIGHT * level * info["attached"] * cos
                                      * fall)[:, None] * (255.0 * c / c[1])
        if f_pts:
            fpa, fca = np.concatenate(f_pts), np.concatenate(f_rgb)
            fla, fna = np.concatenate(f_low), np.concatenate(f_nrm)
        else:
            fpa, fca, fla, fna = (np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, bool),
                                  np.zeros((0, 3)))
        sp, so, ss = self._smoke(anchor, phase, level, glow, t, dims)
        return _Plan(corners, normals, rgb, emit, fpa, fca, fla, fna, sp, so, ss, info)

    def _flame(self, mesh, R: np.ndarray, p: np.ndarray, pts: np.ndarray, dims: np.ndarray,
               anchor: np.ndarray, level: float, t: float
               ) -> tuple[np.ndarray, np.ndarray, dict]:
        """The flame's samples (M, 3) and their emitted power (M, 3) RGB x m^2 over the
        exposure (N_SUB times): the wake flame above the downstream end (absent while blown
        off; a pocket carried up and burning out just after) and the jets alive."""
        rnd, s = self.rnd, self.s
        d = 0.5 * float(dims[1] + dims[2])
        out_p, out_c = [], []
        golden = 0.6180339887
        ang = (np.arange(self.N_AROUND) + 0.5) / self.N_AROUND * 2 * np.pi
        n_jets = 0
        att_mid = 0.0
        H_mid = 0.0
        sites = mesh.crack_pts[(rnd.jet_site_u * len(mesh.crack_pts)).astype(int)]
        site_n = mesh.crack_normals[(rnd.jet_site_u * len(mesh.crack_pts)).astype(int)]
        sites_w, site_nw = sites @ R.T + p, site_n @ R.T
        for k in range(self.N_SUB):
            tk = t + s.exposure * ((k + 0.5) / self.N_SUB - 0.5)
            att, since = attachment(rnd, tk)
            turb = float(_knots(rnd.turb, tk, _TURB_DT))
            slow = _knots(rnd.slow, tk, _SLOW_DT)
            H = s.flame_height * (0.5 + 0.7 * level) * (1.0 + 0.25 * s.flame_wobble / 0.2
                                                        * 0.5 * turb)
            if k == self.N_SUB // 2:
                att_mid, H_mid = att, H
            b = 0.5 * d * s.flame_width * (0.8 + 0.3 * slow[0])
            sway = (slow[1:3] - 0.5) * 2.0 * s.flame_wobble * 0.5 * H
            frac = (0.5 + golden * np.arange(self.N_AROUND) + k / self.N_SUB) % 1.0
            zeta = (np.arange(self.N_WAKE)[:, None] + frac[None, :]) / self.N_WAKE
            prof = (0.6 + 0.4 * _smoothstep(0.0, 0.2, zeta)) * (1.0 - zeta) ** 0.7
            col = twig_soot_rgb(_T_WAKE_BASE - (_T_WAKE_BASE - _T_WAKE_TIP) * zeta ** 1.1)
            # Attached: from the anchor; just blown off: a pocket carried up, burning out.
            parts = [(anchor[2], att)]
            if np.isfinite(since) and since < 4 * _POCKET_TAU + FADE_OFF:
                parts.append((anchor[2] + _POCKET_SPEED * since,
                              (1.0 - att) * np.exp(-since / _POCKET_TAU)))
            for z0, wgt in parts:
                if wgt < 1e-3:
                    continue
                for rf, share in ((0.45, 0.4), (1.0, 0.6)):
                    X = anchor[0] + b * prof * rf * np.cos(ang)[None, :] + zeta ** 1.5 * sway[0]
                    Y = anchor[1] + b * prof * rf * np.sin(ang)[None, :] + zeta ** 1.5 * sway[1]
                    Z = z0 + zeta * H
                    vol = np.pi * (b * prof) ** 2 * (H / self.N_WAKE) / self.N_AROUND
                    pw = _WAKE_EMISSIVITY * level * wgt * share * vol / max(b, 1e-3)
                    out_p.append(np.stack([X, Y, Z], -1).reshape(-1, 3))
                    out_c.append((pw[..., None] * col).reshape(-1, 3))
            # The jets: a flamelet from each crack bursting now, along its normal, bent up.
            zj = (np.arange(self.N_JET) + 0.5) / self.N_JET
            for j in range(N_JET_SITES):
                st, lv = rnd.jet_starts[j], rnd.jet_lives[j]
                tt = float(tk) % _T_TABLE
                i = int(np.searchsorted(st, tt, side="right")) - 1
                if i < 0 or tt - st[i] > lv[i]:
                    continue
                age = tt - st[i]
                env = float(_smoothstep(0.0, 0.015, age) * (1.0 - _smoothstep(0.6, 1.0,
                                                                              age / lv[i])))
                if env <= 1e-3:
                    continue
                n_jets += 1
                pen = 0.004 + 0.006 * rnd.jet_shape[0, j]
                lj = (0.015 + 0.02 * rnd.jet_shape[1, j]) * (0.6 + 0.4 * level)
                q = (sites_w[j][None, :] + np.outer(pen * (1 - np.exp(-3 * zj)), site_nw[j])
                     + np.outer(lj * zj ** 1.3, [0.0, 0.0, 1.0]))
                wj = 0.002 + 0.003 * zj
                pw = _JET_EMISSIVITY * level * env * wj * (lj / self.N_JET) * (1.0 - zj) ** 0.5
                out_p.append(q)
                out_c.append(pw[:, None] * twig_soot_rgb(_T_JET_BASE
                                                         - (_T_JET_BASE - _T_JET_TIP) * zj))
        info = {"H": H_mid, "attached": att_mid, "jets": n_jets / self.N_SUB}
        if not out_p:
            return np.zeros((0, 3)), np.zeros((0, 3)), info
        return np.concatenate(out_p), np.concatenate(out_c) / self.N_SUB, info

    def _smoke(self, anchor: np.ndarray, phase: str, level: float, glow: float, t: float,
               dims: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The smoke puffs' samples (K, 3), their optical depth x area (K,) m^2 and blur (K,) m:
        puffs released from the downstream end (Poisson, ``PUFF_RATE`` per phase), carried up
        at the near wake's convective speed, widening (4 mm + 0.25 of the rise) as they dilute,
        their optical depth times area conserved, smeared over the exposure."""
        empty = np.zeros((0, 3)), np.zeros(0), np.zeros(0)
        if phase == "flaming" and level > 1e-3:
            strength = _SMOKE_TAU["flaming"] * level
        elif phase == "glowing" and glow > 1e-3:
            strength = _SMOKE_TAU["glowing"] * min(glow, 1.0)
        else:
            return empty
        times, amp, side = self.rnd.puffs[phase]
        tt = float(t) % _T_TABLE
        sel = (times <= tt) & (times > tt - PUFF_LIFE)
        if not sel.any():
            return empty
        age = tt - times[sel]
        d = 0.5 * float(dims[1] + dims[2])
        e = self.s.exposure
        pos, o, sig = [], [], []
        for dt in (-e / 3, 0.0, e / 3):
            a = np.clip(age + dt, 0.0, None)
            rise = _PUFF_SPEED * a
            sg = _PUFF_SIG0 + 0.25 * rise
            xy = anchor[:2][None, :] + np.outer(side[sel] * 0.3 * d, [1.0, 0.6])
            pos.append(np.column_stack([xy, anchor[2] + 0.004 + rise]))
            fade = 1.0 - _smoothstep(0.6, 1.0, a / PUFF_LIFE)
            o.append(strength * amp[sel] * np.pi * _PUFF_SIG0 ** 2 * 4.0 * fade / 3.0)
            sig.append(sg)
        return np.concatenate(pos), np.concatenate(o), np.concatenate(sig)

    # -- drawing -------------------------------------------------------------------------------
    def draw(self, frame: np.ndarray, states: list[dict], times: np.ndarray, light: float,
             ghosts: bool = True) -> None:
        """Draw the twig, its glow, cracks, flames and smoke (and their reflections) for the
        sub-frame ``states`` at ``times`` into ``frame`` (H, W, 3) uint8 BGR, in place."""
        st, t, vel = exposure_mid(states, times)
        self._last = st
        plan = self.plan(st, t, light)
        if ghosts and self.s.ghost_gain > 0:
            for face in self.body.mirrors:
                self._render(frame, plan, st, vel, light, face, self.body.window_masks[face],
                             self.scene.reflectance, self.s.ghost_gain, 2)
        self._render(frame, plan, st, vel, light, None, self.scene.aperture, None, 1.0,
                     self.s.supersample)

    def render_layers(self, plan: _Plan, state: dict, vel: np.ndarray, face: str | None,
                      ss: int, frame_shape: tuple[int, int]
                      ) -> tuple[tuple[int, int, int, int], np.ndarray, np.ndarray,
                                 np.ndarray, np.ndarray] | None:
        """The body's coverage (rh, rw), its reflected and emitted light (rh, rw, 3) BGR and the
        smoke's optical depth (rh, rw) on a pixel box (x0, y0, x1, y1), motion-blurred; crack
        samples on faces turned away from the camera are dropped; None when nothing is seen."""
        import cv2

        cam = self.camera
        mir = self.body._mirror
        quads, fpts, sp, normals = plan.quads, plan.flame_pts, plan.smoke_pts, plan.normals
        fn = plan.flame_nrm
        pos = np.asarray(state["position"], float)
        if face is not None:
            quads, fpts, sp, pos = (mir(x, face) for x in (quads, fpts, sp, pos))
            normals = self.body._mirror_vec(normals, face)
            fn = self.body._mirror_vec(fn, face)
        facing = np.einsum("ij,ij->i", normals, cam.centre - quads.mean(axis=1)) > 0
        seen = ~plan.flame_low | (np.einsum("ij,ij->i", fn, cam.centre - fpts) > 0)
        fpts, frgb, flow = fpts[seen], plan.flame_rgb[seen], plan.flame_low[seen]
        k_px = cam.pixels_per_metre(pos)
        sig_s = float(plan.smoke_sig.max()) * k_px if len(sp) else 0.0
        allf = np.concatenate([fpts, sp])
        allc = np.concatenate([frgb, np.zeros((len(sp), 3))])
        allow = np.concatenate([flow, np.zeros(len(sp), bool)])
        got = mesh_layers(cam, quads, allf, pos, vel, self.s.exposure, plan.rgb, plan.emit,
                          allc, allow, ss, frame_shape, _MESH_STYLE, facing=facing,
                          pad_extra=int(np.ceil(3 * sig_s)))
        if got is None:
            return None
        box, cov, refl, emit = got
        x0, y0, x1, y1 = box
        rw, rh = x1 - x0, y1 - y0
        tau = np.zeros((rh, rw), np.float32)
        if len(sp):
            uvs = cam.project(sp)
            oks = np.all(np.isfinite(uvs), 1) & (cam.depth(sp) > 0)
            for i in np.nonzero(oks)[0]:
                sg = max(float(plan.smoke_sig[i]) * k_px, 0.6)
                canvas = splat(uvs[i:i + 1] - [x0, y0],
                               np.array([[plan.smoke_o[i] * k_px * k_px]]), rw, rh)
                tau += cv2.GaussianBlur(canvas[..., 0], (0, 0), sg)
        return box, cov, refl, emit, tau

    def _render(self, frame: np.ndarray, plan: _Plan, state: dict, vel: np.ndarray,
                light: float, face: str | None, mask: np.ndarray, weight: np.ndarray | None,
                gain: float, ss: int) -> None:
        from fbtrack.synth.scene import led_irradiance

        got = self.render_layers(plan, state, vel, face, ss, frame.shape[:2])
        if got is None:
            return
        box, cov, refl, emit, tau = got
        m3 = window_weights(mask, weight, gain, box)
        if m3 is None:
            return
        x0, y0, x1, y1 = box
        lin = frame[y0:y1, x0:x1].astype(np.float32)
        lin = lin * (1.0 - m3 * cov[..., None]) + m3 * (refl + emit)
        if tau.max() > 0:
            # The puffs scatter the LEDs' light and veil what lies behind them (the half of
            # a puff in front of the body veils it).
            p = np.asarray(state["position"], float)
            irr = float(led_irradiance(self.body.tunnel, p[None])[0]) * light + 0.03
            tr = np.exp(-(tau * (1.0 - 0.5 * cov))[..., None] * _SMOKE_K[::-1][None, None, :])
            veil = m3 * (1.0 - tr.astype(np.float32))
            lin = lin * (1.0 - veil) + veil * (_SMOKE_RGB[::-1] * 255.0 * irr).astype(np.float32)
        frame[y0:y1, x0:x1] = np.clip(lin + 0.5, 0, 255).astype(np.uint8)

    # -- embers --------------------------------------------------------------------------------
    def draw_embers(self, frame: np.ndarray, embers: list, times: np.ndarray) -> None:
        """Draw the embers alive during the exposure: the flight's embers first seen while the
        twig burns (flaming or glowing), each shed from its downstream end (the ember's track
        moved there) and carried up 1.5-3.5 m/s faster than its track (a char fragment's own
        v_T is small), 0.5 of the ember's size, 1200-1350 K cooling to 950 K (0.25 s), for
        0.3-0.8 s; 8 samples over the exposure (a streak)."""

        if self.s.ember_gain <= 0 or not embers or self._last is None:
            return
        cam = self.camera
        t = float(np.asarray(times, float).mean())
        e = self.s.exposure
        sub = t + e * ((np.arange(8) + 0.5) / 8 - 0.5)
        h, w = frame.shape[:2]
        st = self._last
        for j, ember in enumerate(embers):
            got = ember_samples(ember, sub)
            if got is None:
                continue
            et, _, ts, pos, _ = got
            if j not in self._sparks:
                rng = np.random.default_rng([self.seed, j, 7211])
                dims = np.asarray(st["dims"], float)
                R = np.asarray(st["R"], float)
                pts = twig_mesh(dims).points @ R.T + np.asarray(st["position"], float)
                start = self.anchor(pts, dims)
                first = np.array([np.interp(et[0], et, ember.positions[:, c]) for c in range(3)])
                burning = str(st.get("phase", "")) in ("flaming", "glowing")
                self._sparks[j] = (burning, start - first, float(rng.uniform(0.3, 0.8)),
                                   float(rng.uniform(1.5, 3.5)), float(rng.uniform(0, 1)))
            burning, offset, life, rise, u = self._sparks[j]
            age = ts - et[0]
            alive = age <= life
            if not burning or not alive.any():
                continue
            age = age[alive]
            pts = pos[alive] + offset + np.outer(rise * age, [0.0, 0.0, 1.0])
            T = 950.0 + (250.0 + 150.0 * u) * np.exp(-age / 0.25)
            size = 0.5 * float(ember.size)
            pw = (0.9 * twig_blackbody_rgb(T) * np.pi * (0.5 * size) ** 2 * self.s.ember_gain
                  / len(sub))
            hit = splat_points(cam, pts, pw, (w, h), self.scene.aperture)
            if hit is None:
                continue
            (bx0, by0, bx1, by1), canvas = hit
            roi = frame[by0:by1, bx0:bx1].astype(np.float32) + canvas
            frame[by0:by1, bx0:bx1] = np.clip(roi + 0.5, 0, 255).astype(np.uint8)
