"""The MAP (bundle adjustment + smoother) with optimistix, O(T) per iteration.

Gauss-Newton or Levenberg-Marquardt from optimistix, with the normal equations solved by the
block-arrow solver (:class:`.blocksolve.BlockArrowNormal`): this is the iterated Kalman smoother
seen as Gauss-Newton, with the camera and air-mapping globals eliminated by a Schur complement.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from fbtrack.estimate.blocksolve import BlockArrowNormal
from fbtrack.estimate.model import Problem, residuals

jax.config.update("jax_enable_x64", True)

__all__ = ["MapResult", "solve_map"]


class MapResult(NamedTuple):
    """``y`` the MAP pytree, ``ok`` whether optimistix reported success, ``steps`` taken,
    ``cost`` half the sum of squared whitened residuals."""

    y: dict
    ok: bool
    steps: int
    cost: float


def _fn(y, pb):
    return residuals(y, pb)


@eqx.filter_jit
def _solve(y0, pb: Problem, solver: str, rtol: float, atol: float, max_steps: int):
    lin = BlockArrowNormal()
    if solver == "gn":
        opt = optx.GaussNewton(rtol=rtol, atol=atol, linear_solver=lin)
    else:
        opt = optx.LevenbergMarquardt(rtol=rtol, atol=atol, linear_solver=lin)
    sol = optx.least_squares(_fn, opt, y0, args=pb, max_steps=max_steps, throw=False)
    r = residuals(sol.value, pb)
    c = 0.5 * sum(jnp.sum(v * v) for v in jax.tree_util.tree_leaves(r))
    return sol.value, sol.result == optx.RESULTS.successful, sol.stats["num_steps"], c


def solve_map(pb: Problem, y0: dict, solver: str = "auto", rtol: float = 1e-7,
              atol: float = 1e-7, max_steps: int = 200) -> MapResult:
    """Minimise the whitened residuals of ``pb`` from ``y0``; compiled once per shape.

    ``solver``: ``"gn"`` (Gauss-Newton: fewest steps), ``"lm"`` (Levenberg-Marquardt: a trust
    region, robust from poor starts) or ``"auto"`` (Gauss-Newton, then Levenberg-Marquardt from
    the same start if Gauss-Newton does not converge to a finite cost)."""
    if solver == "auto":
        res = solve_map(pb, y0, "gn", rtol, atol, max_steps)
        if res.ok and np.isfinite(res.cost):
            return res
        lm = solve_map(pb, y0, "lm", rtol, atol, max_steps)
        return lm._replace(steps=lm.steps + res.steps)
    y, ok, steps, c = _solve(y0, pb, solver, rtol, atol, max_steps)
    return MapResult(y, bool(ok), int(steps), float(c))
