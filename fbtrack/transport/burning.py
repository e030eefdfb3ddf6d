"""The twin's burning law in JAX: mass and size of a burning sample against time, by phase.

The same law as :mod:`fbtrack.synth.burning` (physics.md 4.2, "practical two-phase model for
bark"), written with jax.numpy so that it can be differentiated, vmapped and evaluated inside an
ODE's vector field:

* **flaming**, ``t < t_f``: ``m = m0 exp(-t / tau_f)`` (pyrolysis, mass-loss rate ``m / tau_f``);
* **glowing**, ``t_f <= t < t_b``: ``m^p`` falls linearly at ``glow_rate`` (kg^p/s) from
  ``m_char^p``, floored at ``m_ash^p`` (char oxidation, ``dm/dt = -(glow_rate/p) m^(1-p)``);
* **burnout**, ``t >= t_b``: ``m = m_ash``, constant.

Size shrinks self-similarly, ``dims = dims0 (m/m0)^e`` (``e`` = ``shrink_exponent``), so every
area (projected, reference) scales as ``(m/m0)^(2e)`` and every length as ``(m/m0)^e``.

A twin flight's :class:`~fbtrack.synth.burning.BurnSchedule` drops in with
:meth:`BurnLaw.from_schedule`; re-flaming intervals change only the twin's phase labels (its mass
keeps the char law), so they are not represented here.
"""

from __future__ import annotations

import math
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["BurnLaw", "NEVER", "FLAMING", "GLOWING", "BURNOUT", "as_leaf"]

#: A phase change that never happens inside any flight (s). A finite sentinel instead of inf,
#: so that ``clip(t, t_f, t_b) - t_f`` and its gradient stay finite.
NEVER = 1.0e12

#: Integer phase codes returned by :meth:`BurnLaw.phase`.
FLAMING, GLOWING, BURNOUT = 0, 1, 2


def as_leaf(x: Any) -> Any:
    """A model parameter as an array leaf: jax arrays (and tracers) as they are, anything else
    as a float64 numpy array (so that ``eqx.filter_vmap``/``filter_grad`` see it as an array,
    and its precision survives until x64 is enabled at the entry point)."""
    if isinstance(x, jax.Array):
        return x
    return np.asarray(x, dtype=np.float64)


def _finite_time(t: float) -> float:
    return NEVER if not math.isfinite(t) else float(t)


class BurnLaw(eqx.Module):
    """Mass and size of a burning sample against time (the twin's law; module docstring).

    Attributes (scalars; arrays so that they can be varied over an ensemble or differentiated)
    ----------
    m0:
        Mass at insertion (t = 0), kg.
    m_char:
        Mass at flame-out, kg.
    m_ash:
        Residue mass at burnout, kg (> 0).
    t_flame_out:
        Flame-out time, s since insertion (:data:`NEVER` for a body that never leaves flaming).
    t_burnout:
        Burnout time, s (:data:`NEVER` when it does not burn out).
    tau_f:
        Flaming time constant, s (``inf`` for constant mass).
    p:
        Glowing-law exponent, ``3/4 - 3e/2`` in the twin (> 0).
    glow_rate:
        Fall rate of ``m^p`` in glowing, kg^p/s (>= 0).
    shrink_exponent:
        ``e`` in ``dims = dims0 (m/m0)^e``.
    """

    m0: Any = eqx.field(converter=as_leaf)
    m_char: Any = eqx.field(converter=as_leaf)
    m_ash: Any = eqx.field(converter=as_leaf)
    t_flame_out: Any = eqx.field(converter=as_leaf)
    t_burnout: Any = eqx.field(converter=as_leaf)
    tau_f: Any = eqx.field(converter=as_leaf)
    p: Any = eqx.field(converter=as_leaf)
    glow_rate: Any = eqx.field(converter=as_leaf)
    shrink_exponent: Any = eqx.field(converter=as_leaf)

    # -- constructors ------------------------------------------------------------------------
    @classmethod
    def constant(cls, mass: float) -> BurnLaw:
        """A non-burning body of constant ``mass`` (kg) and size."""
        return cls(m0=mass, m_char=mass, m_ash=mass, t_flame_out=NEVER, t_burnout=NEVER,
                   tau_f=np.inf, p=1.0, glow_rate=0.0, shrink_exponent=0.0)

    @classmethod
    def from_phases(cls, m0: Any, m_char: Any, m_ash: Any, t_flame_out: Any, t_burnout: Any,
                    shrink_exponent: Any = 1.0 / 3.0) -> BurnLaw:
        """The law through given phase masses (kg) and times (s), as the twin draws it:
        ``tau_f = t_f / ln(m0/m_char)``, ``p = 3/4 - 3e/2``,
        ``glow_rate = (m_char^p - m_ash^p) / (t_b - t_f)``.

        Differentiable: with jax arrays (or tracers) it computes with jax.numpy, so a loss can
        take gradients through the phase parameters.
        Needs ``m0 > m_char > m_ash > 0``, ``0 < t_f < t_b`` and ``e < 1/2``.
        """
        args = (m0, m_char, m_ash, t_flame_out, t_burnout, shrink_exponent)
        # numpy for plain numbers (float64 whatever the JAX precision), jax.numpy for traced ones.
        xp = jnp if any(isinstance(a, jax.Array) for a in args) else np
        p = 0.75 - 1.5 * xp.asarray(shrink_exponent, dtype=float)
        tau_f = t_flame_out / xp.log(xp.asarray(m0, dtype=float) / m_char)
        glow_rate = (m_char**p - m_ash**p) / (t_burnout - t_flame_out)
        return cls(m0=m0, m_char=m_char, m_ash=m_ash, t_flame_out=t_flame_out,
                   t_burnout=t_burnout, tau_f=tau_f, p=p, glow_rate=glow_rate,
                   shrink_exponent=shrink_exponent)

    @classmethod
    def from_schedule(cls, schedule: Any) -> BurnLaw:
        """The law of a twin flight's :class:`~fbtrack.synth.burning.BurnSchedule` (its drawn
        constants used as they are; ``inf`` times become :data:`NEVER`)."""
        if not schedule.burning:
            law = cls.constant(schedule.m0)
            return eqx.tree_at(lambda b: b.shrink_exponent, law,
                               as_leaf(schedule.shrink_exponent))
        return cls(m0=schedule.m0, m_char=schedule.m_char, m_ash=schedule.m_ash,
                   t_flame_out=_finite_time(schedule.t_flame_out),
                   t_burnout=_finite_time(schedule.t_burnout), tau_f=schedule.tau_f,
                   p=schedule.p, glow_rate=schedule.glow_rate,
                   shrink_exponent=schedule.shrink_exponent)

    # -- evaluation --------------------------------------------------------------------------
    def mass(self, t: Any) -> jax.Array:
        """Mass m(t) (kg), same shape as ``t`` (s since insertion)."""
        t = jnp.asarray(t)
        # Each branch is evaluated at a time clipped into its own phase, so the branch not
        # selected by ``where`` stays finite (no NaN in gradients).
        t_fl = jnp.clip(t, 0.0, self.t_flame_out)
        flaming = self.m0 * jnp.exp(-t_fl / self.tau_f)
        t_gl = jnp.clip(t, self.t_flame_out, self.t_burnout) - self.t_flame_out
        mp = self.m_char**self.p - self.glow_rate * t_gl
        glowing = jnp.maximum(mp, self.m_ash**self.p) ** (1.0 / self.p)
        m = jnp.where(t < self.t_flame_out, flaming, glowing)
        return jnp.where(t >= self.t_burnout, self.m_ash, m)

    def scale(self, t: Any) -> jax.Array:
        """Linear size factor ``(m(t)/m0)^e`` (dimensionless), same shape as ``t``."""
        return (self.mass(t) / self.m0) ** self.shrink_exponent

    def phase(self, t: Any) -> jax.Array:
        """Phase code (:data:`FLAMING` 0, :data:`GLOWING` 1, :data:`BURNOUT` 2) at ``t``."""
        t = jnp.asarray(t)
        return jnp.where(t < self.t_flame_out, FLAMING,
                         jnp.where(t < self.t_burnout, GLOWING, BURNOUT))

    def jump_times(self) -> jax.Array:
        """(2,) times (s) where the mass law changes form (flame-out, burnout): the places an
        adaptive step-size controller should step to."""
        return jnp.stack([jnp.asarray(self.t_flame_out), jnp.asarray(self.t_burnout)])
