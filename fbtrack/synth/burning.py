"""Burning of the twin's bark sample: phases, mass loss, shrinking size, v_T(t), flame and glow.

The model (physics.md 4.2, "practical two-phase model for bark"):

* **Flaming**, ``0 <= t < t_f``: pyrolysis, ``dm/dt = -m / tau_f`` from the wet mass ``m0`` at
  insertion down to the char mass ``m_c = c * m_dry`` at flame-out (``c`` = 20-30 %), so
  ``tau_f = t_f / ln(m0 / m_c)``.
* **Glowing**, ``t_f <= t < t_b``: char oxidation, ``dm/dt = -k A_s u_rel^(1/2)``. With the body
  shrinking self-similarly, ``dims = dims0 (m/m0)^e`` (``e`` = ``shrink_exponent``), the surface
  ``A_s ~ m^(2e)`` and the relative air speed of a hovering brand ``u_rel ~ v_T ~ m^(1/2-e)``, so
  ``dm/dt = -k' m^(1-p)`` with ``p = 3/4 - 3e/2``: ``m^p`` falls linearly in time from ``m_c^p`` at
  ``t_f`` to the ash mass ``m_a^p`` at burnout ``t_b`` (``m_a`` = a few % of ``m_dry``).
* **Burnout**, ``t >= t_b``: no visible combustion; the extinguished residue keeps flying with
  constant mass and size.
* **Re-flaming** (hard preset, probability ~12 %, Ellis 2013: 18/146 samples): one short flaming
  interval inside the glowing phase; the mass keeps following the char law.

Terminal velocity: ``v_T(t) = sqrt(2 g m(t) / (rho_a C_d A_p(t)))`` with the orientation-averaged
projected area of the box ``A_p = S/4`` (Cauchy's formula for convex bodies, ``S = 2(LW+LD+WD)``),
so v_T varies slowly; an optional tumble-dependent modulation uses the instantaneous vertical
projection of the box instead (hard preset).

Flame intensity (0..1) flickers at 5-11 Hz (``f ~ 0.5 sqrt(g/L)``, physics.md 5.3); glow
intensity (0..1) brightens as char forms and dims as it oxidises; both are 0 in burnout.

Phase durations follow the paper (flaming median ~7 s, glowing median ~21 s) but are capped at
fractions of the run (see :func:`fbtrack.synth.presets.preset_settings`) so that short runs still
show all three phases.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fbtrack.models import Sample

G = 9.81

FLAMING, GLOWING, BURNOUT = "flaming", "glowing", "burnout"
PHASES = (FLAMING, GLOWING, BURNOUT)


@dataclass(frozen=True)
class BurningSettings:
    """How the sample burns (all durations in s, fractions dimensionless).

    Attributes
    ----------
    burning:
        False for a non-burning body (the reference sphere): phase ``burnout`` throughout,
        constant mass, flame = glow = 0.
    flaming_duration:
        Median time from insertion to flame-out, s.
    glowing_duration:
        Median duration of the glowing phase (flame-out to burnout), s.
    duration_jitter:
        1-sigma log-normal scatter of each phase duration between flights.
    max_burning_fraction:
        Flame-out plus glowing never exceeds this fraction of the run, so that burnout is seen.
    char_fraction:
        (lo, hi) uniform range of the mass at flame-out as a fraction of the dry mass.
    ash_fraction:
        (lo, hi) uniform range of the residue mass at burnout as a fraction of the dry mass.
    shrink_exponent:
        ``e`` in ``dims = dims0 (m/m0)^e`` (1/3 = constant density; lower = char keeps shape).
    cd:
        Orientation-averaged drag coefficient on the mean projected area ``S/4``.
    tumble_modulation:
        Exponent ``a`` of the tumble-dependent modulation ``v_T ~ (S/4 / A_z(q))^(a/2)``, with
        ``A_z(q)`` the box's projection on the horizontal plane (0 = orientation-averaged only).
    reflame_probability:
        Probability that one re-flaming interval occurs during glowing.
    reflame_duration:
        (lo, hi) uniform range of the re-flaming interval, s.
    flicker_band:
        (lo, hi) flame-flicker frequency band, Hz.
    flicker_depth:
        Relative amplitude of the flame flicker.
    glow_fluctuation:
        Relative 1-sigma amplitude of the slow (~1 s) fluctuation of the glow.
    """

    burning: bool = True
    flaming_duration: float = 7.0
    glowing_duration: float = 21.0
    duration_jitter: float = 0.15
    max_burning_fraction: float = 0.8
    char_fraction: tuple[float, float] = (0.20, 0.30)
    ash_fraction: tuple[float, float] = (0.03, 0.08)
    shrink_exponent: float = 1.0 / 3.0
    cd: float = 1.2
    tumble_modulation: float = 0.0
    reflame_probability: float = 0.0
    reflame_duration: tuple[float, float] = (1.0, 3.0)
    flicker_band: tuple[float, float] = (5.0, 11.0)
    flicker_depth: float = 0.25
    glow_fluctuation: float = 0.04


@dataclass(frozen=True)
class BurnSchedule:
    """One flight's drawn burning history (the constants of the mass law).

    ``t_flame_out`` and ``t_burnout`` in s since insertion (``inf`` when not burning); masses in
    kg; ``tau_f`` the flaming time constant (s); ``glow_rate`` the fall rate of ``m^p`` (kg^p/s);
    ``p`` the glowing-law exponent; ``reflame`` the (start, end) re-flaming intervals (s);
    ``dims0`` the initial (L, W, D) (m); ``flicker_freqs`` (Hz) and phases of the flame flicker.
    """

    burning: bool
    m0: float
    m_dry: float
    m_char: float
    m_ash: float
    t_flame_out: float
    t_burnout: float
    tau_f: float
    p: float
    glow_rate: float
    shrink_exponent: float
    dims0: tuple[float, float, float]
    reflame: tuple[tuple[float, float], ...]
    flicker_freqs: tuple[float, ...]
    flicker_phases: tuple[float, ...]

    def mass(self, t: np.ndarray) -> np.ndarray:
        """Mass m(t) (kg) at times t (M,) s."""
        t = np.asarray(t, float)
        if not self.burning:
            return np.full(t.shape, self.m0)
        flaming = self.m0 * np.exp(-np.clip(t, 0.0, None) / self.tau_f)
        mp = self.m_char**self.p - self.glow_rate * (t - self.t_flame_out)
        glowing = np.clip(mp, self.m_ash**self.p, None) ** (1.0 / self.p)
        m = np.where(t < self.t_flame_out, flaming, glowing)
        return np.where(t >= self.t_burnout, self.m_ash, m)

    def mass_rate(self, t: np.ndarray) -> np.ndarray:
        """dm/dt (kg/s) at times t (M,) s, from the closed-form laws."""
        t = np.asarray(t, float)
        if not self.burning:
            return np.zeros(t.shape)
        m = self.mass(t)
        flaming = -m / self.tau_f
        glowing = -self.glow_rate / self.p * m ** (1.0 - self.p)
        rate = np.where(t < self.t_flame_out, flaming, glowing)
        return np.where(t >= self.t_burnout, 0.0, rate)

    def dims(self, t: np.ndarray) -> np.ndarray:
        """Current body size (L, W, D) (M, 3) m: ``dims0 (m/m0)^e``."""
        scale = (self.mass(t) / self.m0) ** self.shrink_exponent
        return scale[:, None] * np.asarray(self.dims0)[None, :]

    def phase(self, t: np.ndarray) -> np.ndarray:
        """Phase label (M,) (``flaming``/``glowing``/``burnout``) at times t."""
        t = np.asarray(t, float)
        if not self.burning:
            return np.full(t.shape, BURNOUT, dtype="<U8")
        out = np.where(t < self.t_flame_out, FLAMING,
                       np.where(t < self.t_burnout, GLOWING, BURNOUT)).astype("<U8")
        for t0, t1 in self.reflame:
            out[(t >= t0) & (t < t1)] = FLAMING
        return out

    def intervals(self, duration: float) -> list[tuple[str, float, float]]:
        """The phases as (label, start, end) segments covering [0, duration], in time order."""
        if not self.burning:
            return [(BURNOUT, 0.0, duration)]
        cuts = [(FLAMING, 0.0, self.t_flame_out)]
        t = self.t_flame_out
        for t0, t1 in self.reflame:
            cuts += [(GLOWING, t, t0), (FLAMING, t0, t1)]
            t = t1
        cuts += [(GLOWING, t, self.t_burnout), (BURNOUT, self.t_burnout, np.inf)]
        return [(p, min(a, duration), min(b, duration)) for p, a, b in cuts if a < duration]


def draw_schedule(sample: Sample, settings: BurningSettings, duration: float,
                  rng: np.random.Generator) -> BurnSchedule:
    """Draw one flight's burning history for ``sample`` over a run of ``duration`` s."""
    dims0 = (sample.L, sample.W, sample.D)
    m0, m_dry = sample.wet_mass, sample.dry_mass
    if not settings.burning:
        return BurnSchedule(False, m0, m_dry, m0, m0, np.inf, np.inf, np.inf, 1.0, 0.0,
                            settings.shrink_exponent, dims0, (), (), ())
    jit = settings.duration_jitter
    t_f = settings.flaming_duration * float(np.exp(jit * rng.standard_normal()))
    t_g = settings.glowing_duration * float(np.exp(jit * rng.standard_normal()))
    budget = settings.max_burning_fraction * duration
    if t_f + t_g > budget:
        # Keep the drawn flaming:glowing ratio but end burning inside the run.
        factor = budget / (t_f + t_g)
        t_f, t_g = t_f * factor, t_g * factor
    t_b = t_f + t_g
    m_char = float(rng.uniform(*settings.char_fraction)) * m_dry
    m_ash = float(rng.uniform(*settings.ash_fraction)) * m_dry
    tau_f = t_f / np.log(m0 / m_char)
    p = 0.75 - 1.5 * settings.shrink_exponent
    if p <= 0.0:
        raise ValueError("shrink_exponent must be < 0.5 (glowing-law exponent p > 0)")
    glow_rate = (m_char**p - m_ash**p) / t_g
    reflame: tuple[tuple[float, float], ...] = ()
    if rng.uniform() < settings.reflame_probability:
        length = float(rng.uniform(*settings.reflame_duration))
        length = min(length, 0.4 * t_g)
        start = float(rng.uniform(t_f + 0.2 * t_g, t_b - 0.2 * t_g - length))
        reflame = ((start, start + length),)
    # Flame flicker: the puffing frequency of a pool-like flame ~0.5 sqrt(g / size), kept in band.
    lo, hi = settings.flicker_band
    f1 = float(np.clip(0.5 * np.sqrt(G / max(dims0)), lo, hi) * rng.uniform(0.95, 1.1))
    f1 = min(f1, hi)
    f2 = float(rng.uniform(f1, hi))
    phases = tuple(float(x) for x in rng.uniform(0, 2 * np.pi, 2))
    return BurnSchedule(True, m0, m_dry, m_char, m_ash, t_f, t_b, float(tau_f), p,
                        float(glow_rate), settings.shrink_exponent, dims0, reflame, (f1, f2),
                        phases)


# ---------------------------------------------------------------------------------------------
# Drag area and terminal velocity
# ---------------------------------------------------------------------------------------------
def mean_projected_area(dims: np.ndarray) -> np.ndarray:
    """Orientation-averaged projected area S/4 (m^2) of boxes with sides dims (..., 3) m."""
    d = np.asarray(dims, float)
    L, W, D = d[..., 0], d[..., 1], d[..., 2]
    return 0.5 * (L * W + L * D + W * D)


def vertical_projected_area(dims: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Area (m^2) of boxes dims (..., 3) with orientations R (..., 3, 3) (body -> tunnel)
    projected on the horizontal plane: ``sum_i |R[2, i]| * (face area normal to body axis i)``."""
    d = np.asarray(dims, float)
    faces = np.stack([d[..., 1] * d[..., 2], d[..., 0] * d[..., 2], d[..., 0] * d[..., 1]], -1)
    return np.sum(np.abs(R[..., 2, :]) * faces, axis=-1)


def terminal_velocity(mass: np.ndarray, cd_area: np.ndarray, rho_air: float,
                      g: float = G) -> np.ndarray:
    """v_T = sqrt(2 g m / (rho C_d A)) (m/s) for mass (kg) and drag area C_d A (m^2)."""
    return np.sqrt(2.0 * g * np.asarray(mass, float) / (rho_air * np.asarray(cd_area, float)))


# ---------------------------------------------------------------------------------------------
# Flame and glow
# ---------------------------------------------------------------------------------------------
def flame_intensity(schedule: BurnSchedule, t: np.ndarray, settings: BurningSettings,
                    rng: np.random.Generator) -> np.ndarray:
    """Flame intensity (M,) 0..1 at uniformly spaced times t, incl. the 5-11 Hz flicker.

    The mean level follows the pyrolysis rate (high at insertion, ~0.55 before flame-out), fades
    over the last 0.4 s of a flaming interval, and is exactly 0 outside flaming. The flicker is
    two sinusoids in ``flicker_band`` with slowly wandering phases (line width ~0.1 Hz).
    """
    t = np.asarray(t, float)
    if not schedule.burning:
        return np.zeros(t.shape)
    dt = float(t[1] - t[0]) if len(t) > 1 else 1.0
    wander = np.cumsum(rng.standard_normal((2, len(t))), axis=1) * 0.6 * np.sqrt(dt)
    flick = np.zeros(t.shape)
    for k, (f, ph, amp) in enumerate(zip(schedule.flicker_freqs, schedule.flicker_phases,
                                         (1.0, 0.5), strict=True)):
        flick += amp * np.sin(2 * np.pi * f * t + ph + wander[k])
    flick /= 1.5
    fade = 0.4
    base = 0.5 + 0.3 * np.exp(-np.clip(t, 0, None) / schedule.tau_f)
    base *= np.clip((schedule.t_flame_out - t) / fade, 0.0, 1.0) ** 0.5 * 0.8 + 0.2
    base = np.where(t < schedule.t_flame_out, base, 0.0)
    for t0, t1 in schedule.reflame:
        ramp = np.clip(np.minimum(t - t0, t1 - t) / fade, 0.0, 1.0) ** 0.5 * 0.8 + 0.2
        base = np.where((t >= t0) & (t < t1), 0.45 * ramp, base)
    flame = base * (1.0 + settings.flicker_depth * flick)
    return np.where(base > 0, np.clip(flame, 0.01, 1.0), 0.0)


def glow_intensity(schedule: BurnSchedule, t: np.ndarray, settings: BurningSettings,
                   rng: np.random.Generator) -> np.ndarray:
    """Glow intensity (M,) 0..1 of the char at uniformly spaced times t.

    Rises from 0.2 to 0.8 as char forms during flaming, then dims with the char left
    (``0.25 + 0.55 q^0.7``, ``q`` the fraction of oxidisable char remaining), with a slow (~1 s)
    fluctuation and no flicker (no power in 4-12 Hz); exactly 0 in burnout. The floor keeps the
    last glow visible: burnout is the moment visible combustion ends (the paper's definition),
    so a label of "glowing" must have a glow a camera can see.
    """
    t = np.asarray(t, float)
    if not schedule.burning:
        return np.zeros(t.shape)
    m = schedule.mass(t)
    tiny = 1e-30  # a path held in one phase has m0 == m_char
    progress = np.clip((schedule.m0 - m) / max(schedule.m0 - schedule.m_char, tiny), 0.0, 1.0)
    q = np.clip((m - schedule.m_ash) / max(schedule.m_char - schedule.m_ash, tiny), 0.0, 1.0)
    glow = np.where(t < schedule.t_flame_out, 0.2 + 0.6 * progress, 0.25 + 0.55 * q**0.7)
    # Slow fluctuation: two cascaded AR(1) stages (0.5 s each), so that its spectrum falls as
    # f^-4 and leaves the 4-12 Hz flicker band to flames only; scaled to unit variance.
    dt = float(t[1] - t[0]) if len(t) > 1 else 1.0
    a = np.exp(-dt / 0.5)
    noise = ar1(ar1(rng.standard_normal(len(t)), a), a) / np.sqrt((1 + a * a) / (1 - a * a))
    glow = glow * (1.0 + settings.glow_fluctuation * noise)
    return np.where(t >= schedule.t_burnout, 0.0, np.clip(glow, 0.0, 1.0))


def ar1(white: np.ndarray, a: float) -> np.ndarray:
    """Stationary unit-variance AR(1) series along axis 0 of ``white`` (M, ...):
    ``x_0 = w_0``, ``x_k = a x_{k-1} + sqrt(1 - a^2) w_k``.

    Exact and vectorised without scipy.signal (whose import costs ~2 s): in blocks short enough
    that ``a^-B`` stays below e^20, ``x_i = a^i (x_0 + c sum_j a^-j w_j)`` by cumulative sums.
    """
    white = np.asarray(white, float)
    out = np.empty_like(white)
    if len(white) == 0:
        return out
    c = np.sqrt(max(1.0 - a * a, 0.0))
    out[0] = white[0]
    if a <= 0.0:
        out[1:] = c * white[1:]
        return out
    block = max(1, int(20.0 / max(-np.log(a), 1e-300)))
    block = min(block, len(white))
    powers = a ** np.arange(1, block + 1, dtype=float)
    shape = (-1,) + (1,) * (white.ndim - 1)
    k = 1
    state = out[0]
    while k < len(white):
        n = min(block, len(white) - k)
        p = powers[:n].reshape(shape)
        acc = np.cumsum(white[k:k + n] / p, axis=0)
        out[k:k + n] = p * (state + c * acc)
        state = out[k + n - 1]
        k += n
    return out
