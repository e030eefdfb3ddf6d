"""``still_air_drag``: a thrown or dropped object in still air, gravity and quadratic drag
(g and the drag coefficient k estimated; no tunnel).

Acceleration ``g d - k |v| v`` with d the stated unit vector of gravity (``[estimate] gravity``,
default the frame's -z), plus white-noise acceleration (spin, lift, a drag law that is not quite
quadratic). Globals: g (m/s^2, prior ``FitSettings.g_prior``) and ``drag_k`` = g / v_T^2 (1/m,
prior N(0, 1 1/m): v_T from ~3 m/s up, the prior wide against what a throw measures), so the
terminal velocity is ``v_T = sqrt(g / k)`` (reported per frame, constant; +inf where k <= 0).
The air speed is 0 by the model's definition (still air).

What is identifiable: g from the path's curvature along the stated gravity, k from how the
deceleration grows with the speed squared along the path. A throw whose speed changes by a few
m/s separates them (k to ~1e-3 1/m on 1 s at 60 fps, 2-6 cameras); a short drop from rest, whose
speed stays far below v_T, does not: k's interval then includes 0 and v_T's upper bound is
infinite, and g is the ballistic model's. The gravity direction is stated, not estimated.
"""

from __future__ import annotations

from typing import ClassVar, final

import jax.numpy as jnp
import numpy as np
from scipy.stats import norm

from fbtrack.estimate.models import register
from fbtrack.estimate.models._base import SUFFIXES
from fbtrack.estimate.models._white_noise import AbstractWhiteNoiseModel

__all__ = ["StillAirDrag"]

#: Prior (mean, sd) of the drag coefficient k = g / v_T^2, 1/m.
K_PRIOR = (0.0, 1.0)
#: Speed (m/s) below which |v| is smoothed (|v| = sqrt(v.v + eps^2): differentiable at rest).
_EPS = 1e-6


def _levels() -> dict[str, float]:
    from fbtrack.estimate.quantities import LEVELS

    return LEVELS


@register
@final
class StillAirDrag(AbstractWhiteNoiseModel):
    """Gravity along the stated direction and quadratic drag in still air, plus white-noise
    acceleration ``q`` (3,) m^2/s^3 (see the module docstring)."""

    q: jnp.ndarray

    name: ClassVar[str] = "still_air_drag"
    description: ClassVar[str] = ("a thrown or dropped object in still air: gravity and "
                                  "quadratic drag, g and v_T estimated (any rig)")
    global_names: ClassVar[tuple[str, ...]] = ("g", "drag_k")
    global_units: ClassVar[tuple[str, ...]] = ("m/s^2", "1/m")
    absent: ClassVar[tuple[str, ...]] = ()
    q_setting: ClassVar[str] = "q_ballistic"
    unexplained: ClassVar[str | None] = (
        "lift or spin (a Magnus force), or a drag law that is not quadratic; g and drag_k are "
        "then effective values, and their intervals may miss the true ones")

    @classmethod
    def global_priors(cls, tunnel, settings):
        g_mean, g_sd = settings.g_prior
        return np.array([float(g_mean), K_PRIOR[0]]), np.array([float(g_sd), K_PRIOR[1]])

    def acceleration(self, x, u, theta, consts):
        v = x[3:6]
        speed = jnp.sqrt(jnp.sum(v * v) + _EPS * _EPS)
        return theta[0] * consts[3:6] - theta[1] * speed * v

    def start_acceleration(self, theta0, down):
        return float(theta0[0]) * np.asarray(down, float)  # drag at its prior mean, 0

    def valid(self, theta):
        return (theta[0] > 0) & (theta[1] >= 0)

    # --- reported quantities: v_T = sqrt(g / k) per frame, the air speed 0 -------------------

    @staticmethod
    def _v_T(g, k):
        g, k = np.asarray(g, float), np.asarray(k, float)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(k > 0, np.sqrt(g / np.where(k > 0, k, 1.0)), np.inf)

    def derived(self, x, inputs, theta, consts):
        shape = np.shape(x)[:-1]
        return {"v_T": np.broadcast_to(self._v_T(theta[0], theta[1]), shape).copy(),
                "air_speed": np.zeros(shape)}

    def laplace_derived(self, x, P, cross, P_glob, phys, glob_sd, inputs, theta, consts):
        """v_T = 1 / sqrt(r), r = k / g taken as Gaussian with the delta method's variance
        (g's and k's posterior correlation included): a monotone transform of r's quantiles,
        so a k whose interval reaches 0 gives an infinite upper bound, not a negative one."""
        g, k = float(theta[0]), float(theta[1])
        i = phys.start
        C = np.asarray(P_glob)[i:i + 2, i:i + 2] * np.outer(glob_sd[:2], glob_sd[:2])
        grad = np.array([-k / g ** 2, 1.0 / g])  # d r / d (g, k)
        r, r_sd = k / g, float(np.sqrt(max(grad @ C @ grad, 0.0)))
        n = len(x)
        out = {}
        for suffix, p in _levels().items():
            rq = r + norm.ppf(1.0 - p) * r_sd  # v_T falls as r rises
            out["v_T" + suffix] = np.full(n, float(self._v_T(1.0, rq)))
        out.update({"air_speed" + s: np.zeros(n) for s in SUFFIXES})
        return out

    def widen_derived(self, out, bad, z, z_lo, z_hi, inputs, theta, consts) -> None:
        return None  # v_T does not depend on where the object is; the air is still
