"""Flames, smoke and sparks of a burning brand in an upward flow, written from physical
descriptions (issue 12), not from what the detector assumes.

Every model works in the tunnel frame (m, s). The air flows up (+z), so everything the brand
gives off (flame gases, soot, smoke, sparks) is carried *downstream*, up: above the body in the
front and left views, towards the top camera in the top view. What differs between the models is
how the light and the smoke are distributed; each returns :class:`Emitters`, a set of 3-D
Gaussian puffs elongated along the flow that :mod:`fbtrack.synth.appearance` projects and
composites (emission is added light; smoke is a lit grey medium that hides what lies behind).

``"splat"``: a bright, flickering envelope flame. A burning brand in a forced flow carries an
    envelope flame wrapped round its upstream half and drawn out downstream into a luminous
    flame body several sample sizes long (here 0.25 m at full flaming, 2.5 sample lengths).
    Soot temperature falls from the core outwards and along the flame, so the core is
    whiter (yellow-white, saturating) and the edges and tip yellow-orange. The flame puffs at
    f ~ 0.5 sqrt(g / D) (5-11 Hz for D = 2-10 cm, physics.md 5.3): its length swings by
    +-30 %, a flamelet detaches from the tip once per cycle and rises, and the tip sways
    sideways.
``"plume"``: a whiter (hotter, better ventilated), shorter flame (0.15 m) and a grey smoke plume:
    unburnt soot and tar leave the flame tip and rise with the flow, spreading at the
    entrainment half-angle (~0.15 rad) and thinning as they dilute; a thinner wisp rises from a
    glowing (smouldering) body. Sparks (burning bark fragments of a few mm) are shed from the
    flame region and carried downstream faster than the brand falls (their v_T is smaller).

Glowing char and the body itself are drawn by :class:`~fbtrack.synth.appearance.BodyRenderer`
for all models.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Emitters", "FlameRandom", "flame_emitters"]

# Colours (RGB, light in units of 255 per unit intensity).
_SPLAT_CORE = np.array([1.0, 0.93, 0.72])
_SPLAT_EDGE = np.array([1.0, 0.52, 0.12])
_PLUME_CORE = np.array([1.0, 1.0, 0.96])
_PLUME_EDGE = np.array([1.0, 0.82, 0.45])
_SPARK = np.array([1.0, 0.72, 0.30]) * 2.5      # incandescent: saturates a sub-pixel spark
_SMOKE_ALBEDO = np.array([0.55, 0.55, 0.57])     # grey smoke scattering the LED light


@dataclass
class Emitters:
    """3-D Gaussian puffs elongated along the flow (+z).

    Attributes
    ----------
    points: (M, 3) centres, tunnel frame, m.
    sig_along, sig_across: (M,) 1-sigma along the flow and across it, m.
    rgb: (M, 3) RGB emitted light (units of 255 at unit intensity) for emitters; the smoke's
        RGB albedo for smoke puffs.
    opacity: (M,) 0 for light; for smoke the puff's peak opacity (0..1).
    """

    points: np.ndarray
    sig_along: np.ndarray
    sig_across: np.ndarray
    rgb: np.ndarray
    opacity: np.ndarray

    @staticmethod
    def empty() -> Emitters:
        z = np.zeros(0)
        return Emitters(np.zeros((0, 3)), z, z, np.zeros((0, 3)), z)

    @staticmethod
    def concat(parts: list[Emitters]) -> Emitters:
        parts = [p for p in parts if len(p.points)]
        if not parts:
            return Emitters.empty()
        return Emitters(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                          ("points", "sig_along", "sig_across", "rgb", "opacity")))


@dataclass(frozen=True)
class FlameRandom:
    """The random details of one brand's flame (fixed by the scene's seed, so every camera sees
    the same flame): puffing frequency (Hz) and phase, sway frequencies (Hz, (2,)) and phases,
    smoke meander frequencies and phases, the seed of the spark stream."""

    puff_freq: float
    puff_phase: float
    sway_freq: np.ndarray
    sway_phase: np.ndarray
    meander_freq: np.ndarray
    meander_phase: np.ndarray
    seed: int

    @staticmethod
    def from_seed(seed: int) -> FlameRandom:
        rng = np.random.default_rng([int(seed), 5151])
        return FlameRandom(float(rng.uniform(5.0, 11.0)), float(rng.uniform(0, 2 * np.pi)),
                           rng.uniform(3.0, 8.0, 2), rng.uniform(0, 2 * np.pi, 2),
                           rng.uniform(0.6, 1.6, 2), rng.uniform(0, 2 * np.pi, 2), int(seed))


def _half_extent_z(R: np.ndarray, dims: np.ndarray) -> float:
    """Half the extent (m) along tunnel z of a box ``dims`` (3,) rotated by ``R`` (3, 3)."""
    return 0.5 * float(np.abs(R[2]) @ dims)


def _flame_body(p: np.ndarray, R: np.ndarray, dims: np.ndarray, fl: float, t: float,
                rnd: FlameRandom, height: float, core: np.ndarray, edge: np.ndarray,
                wobble: float, n: int = 14) -> tuple[Emitters, float, np.ndarray]:
    """The luminous flame of strength ``fl`` (0..1) over the body at ``p`` (3,): an envelope
    from the body's upstream half up to ``height`` (m, at fl = 1) above its centre; returns the
    puffs, the flame's tip height above ``p`` (m) and the tip's sideways offset (3,) m."""
    hz = _half_extent_z(R, dims)
    ph = 2 * np.pi * rnd.puff_freq * t + rnd.puff_phase
    puff = 1.0 + 0.3 * np.sin(ph) + 0.08 * np.sin(2 * ph + 1.0)
    H = max(height * fl * puff, 1.2 * hz)
    base = -0.5 * hz
    f = np.linspace(0.0, 1.0, n)
    z = base + f * (H - base)
    step = (H - base) / (n - 1)
    rb = 0.2 * float(dims[0] + dims[1]) + 0.004           # envelope half-width at the body
    r = rb * (1.0 + 0.25 * np.sin(np.pi * np.clip(1.5 * f, 0, 1))) * (1.0 - 0.8 * f**1.5)
    sway = np.array([np.sin(2 * np.pi * rnd.sway_freq[0] * t + rnd.sway_phase[0]),
                     np.sin(2 * np.pi * rnd.sway_freq[1] * t + rnd.sway_phase[1]), 0.0])
    lateral = wobble * H * f[:, None] ** 1.5 * sway[None, :]
    centres = p + np.outer(z, [0.0, 0.0, 1.0]) + lateral
    # The per-puff intensity is halved: neighbouring puffs (sigma 0.8 of their spacing) overlap
    # to about twice a single one's peak.
    i_edge = 0.5 * fl * (0.5 + 0.7 * np.sin(np.pi * np.clip(1.6 * f, 0, 1))) * (1 - 0.55 * f)
    i_core = 0.5 * fl * 1.5 * np.clip(1.0 - 1.3 * f, 0, 1) * np.clip(4.0 * f + 0.3, 0, 1)
    sa = np.full(n, 0.8 * step)
    parts = [Emitters(centres, sa, r / 1.3, i_edge[:, None] * edge, np.zeros(n)),
             Emitters(centres, sa, 0.45 * r, i_core[:, None] * core, np.zeros(n))]
    # A flamelet detaches from the tip once per puffing cycle and rises, fading.
    c = (ph / (2 * np.pi)) % 1.0
    tip = p + [0.0, 0.0, H * (1.0 + 0.5 * c)] + wobble * H * sway
    r_tip = 0.6 * float(r[-2]) + 0.01
    parts.append(Emitters(tip[None], np.array([1.2 * r_tip]), np.array([r_tip]),
                          (0.35 * fl * (1 - c) * edge)[None], np.zeros(1)))
    return Emitters.concat(parts), H, wobble * H * sway


def _smoke(p: np.ndarray, z0: float, strength: float, width0: float, t: float,
           rnd: FlameRandom, offset: np.ndarray, length: float = 0.4, n: int = 12) -> Emitters:
    """A grey smoke plume of peak opacity ``strength`` starting ``z0`` m above ``p`` (3,),
    ``width0`` m wide there, spreading at ~0.15 rad and thinning over ``length`` m."""
    f = np.linspace(0.0, 1.0, n)
    dz = f * length
    step = length / (n - 1)
    meander = np.array([np.sin(2 * np.pi * rnd.meander_freq[0] * t + rnd.meander_phase[0]),
                        np.sin(2 * np.pi * rnd.meander_freq[1] * t + rnd.meander_phase[1]), 0.0])
    centres = (p + offset + np.outer(z0 + dz, [0.0, 0.0, 1.0])
               + np.outer(0.15 * dz, meander))
    sc = 0.5 * width0 + 0.15 * dz
    op = 0.5 * strength * (1.0 - f) ** 1.3               # overlapping puffs: halved
    return Emitters(centres, np.full(n, 0.8 * step), sc, np.tile(_SMOKE_ALBEDO, (n, 1)), op)


def _sparks(p: np.ndarray, fl: float, glow: float, t: float, rnd: FlameRandom,
            flame_height: float) -> Emitters:
    """Sparks shed while burning (12 /s flaming, 1.5 /s glowing), carried downstream at
    1.5-4 m/s relative to the brand for 0.15-0.5 s, fading; deterministic per 50 ms bin."""
    rate_max, dt_bin, life_max = 12.0, 0.05, 0.5
    rate = 12.0 * fl + 1.5 * glow
    if rate <= 0:
        return Emitters.empty()
    pts, sig, rgb = [], [], []
    for b in range(int(np.floor((t - life_max) / dt_bin)), int(np.floor(t / dt_bin)) + 1):
        rng = np.random.default_rng([rnd.seed, 9173, b + 10**7])
        k = rng.poisson(rate_max * dt_bin)
        for _ in range(k):
            q, tb, life, v_up = rng.uniform(), rng.uniform(b, b + 1) * dt_bin, \
                rng.uniform(0.15, life_max), rng.uniform(1.5, 4.0)
            v_lat = rng.normal(0.0, 0.3, 2)
            z_start = rng.uniform(0.0, max(flame_height, 0.02))
            age = t - tb
            if q >= rate / rate_max or not 0.0 <= age <= life:
                continue
            pts.append(p + [v_lat[0] * age, v_lat[1] * age, z_start + v_up * age])
            sig.append(0.0015)
            rgb.append(_SPARK * (1.0 - age / life))
    if not pts:
        return Emitters.empty()
    s = np.array(sig)
    return Emitters(np.array(pts), s, s, np.array(rgb), np.zeros(len(pts)))


def flame_emitters(model: str, position: np.ndarray, R: np.ndarray, dims: np.ndarray,
                   flame: float, glow: float, t: float, rnd: FlameRandom,
                   wobble: float = 0.2, height_gain: float = 1.0) -> Emitters:
    """The flame, smoke and sparks of ``model`` (``"splat"`` or ``"plume"``) for the body at
    ``position`` (3,) m with rotation ``R`` (3, 3) body -> tunnel and bounding dims (3,) m, flame
    and glow strengths (0..1) at time ``t`` s; ``wobble`` the tip's sway relative to the flame
    height, ``height_gain`` scales the flame's length (a preset's ``flame_height / 0.12``)."""
    p = np.asarray(position, float)
    parts: list[Emitters] = []
    if model == "splat":
        if flame > 1e-3:
            parts.append(_flame_body(p, R, dims, flame, t, rnd, 0.25 * height_gain,
                                     _SPLAT_CORE, _SPLAT_EDGE, wobble)[0])
        return Emitters.concat(parts)
    if model == "plume":
        hz = _half_extent_z(R, dims)
        if flame > 1e-3:
            em, H, off = _flame_body(p, R, dims, flame, t, rnd, 0.15 * height_gain,
                                     _PLUME_CORE, _PLUME_EDGE, 0.6 * wobble, n=10)
            parts.append(em)
            parts.append(_smoke(p, 0.8 * H, 0.45 * flame + 0.1 * glow,
                                0.2 * float(dims[0] + dims[1]), t, rnd, off))
        elif glow > 1e-3:
            parts.append(_smoke(p, hz, 0.2 * glow, 0.1 * float(dims[0] + dims[1]), t, rnd,
                                np.zeros(3), length=0.3))
        parts.append(_sparks(p, flame, glow, t, rnd, 0.15 * height_gain * flame))
        return Emitters.concat(parts)
    raise ValueError(f"no emitters for flame model {model!r}")
