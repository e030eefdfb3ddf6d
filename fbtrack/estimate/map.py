"""The MAP (bundle adjustment + smoother) with optimistix, O(T) per iteration.

Gauss-Newton or Levenberg-Marquardt from optimistix, with the normal equations solved by the
block-arrow solver (:class:`.blocksolve.BlockArrowNormal`): this is the iterated Kalman smoother
seen as Gauss-Newton, with the camera and air-mapping globals eliminated by a Schur complement.

``"gn"`` is :class:`BlockGaussNewton`, an optimistix least-squares solver that builds the normal
equations from the residuals' structure (:func:`.jacobian.direct_normal`, no probes) and
stops on a T-independent criterion: the Newton decrement per unknown, ``sqrt(g^T H^-1 g / n)``,
i.e. the RMS of the step in units of the Laplace posterior sd (optimistix's default Cauchy test
takes the max over every residual and unknown, so its step count grows with T). The v_T level
and the air mapping trade off along a curved valley where plain Gauss-Newton converges only
linearly (measured rate 0.3 per step at 3000 frames, 0.57 at 6000); a type-II Anderson
extrapolation (depth 1, weighted by diag H) of the last two steps removes that mode, accepted
only when it lowers the cost. It is tried from the second step on once the step is below 10
posterior sd (from a start consistent with the process model, :func:`.data.consistent_start`,
the first step is < 1 sd but the second travels along that valley: with the old threshold of
1 sd the 6000-frame benchmark flight needed 8 steps, now 6 like the 3000-frame one).
``"lm"`` is optimistix's Levenberg-Marquardt with the generic
:class:`.blocksolve.BlockArrowNormal` (a trust region, robust from poor starts).
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from fbtrack._jax import enable_x64
from fbtrack.estimate.blocksolve import BlockArrowNormal, factorize, solve
from fbtrack.estimate.jacobian import direct_normal
from fbtrack.estimate.model import Problem, residuals

__all__ = ["MapResult", "solve_map", "BlockGaussNewton", "GN_TOL"]

#: Default stopping tolerance of :class:`BlockGaussNewton`: RMS step in posterior-sd units.
GN_TOL = 1e-4


class MapResult(NamedTuple):
    """``y`` the MAP pytree, ``ok`` whether optimistix reported success, ``steps`` taken,
    ``cost`` half the sum of squared whitened residuals."""

    y: dict
    ok: bool
    steps: int
    cost: float


def _fn(y, pb):
    return residuals(y, pb)


def _sq(r) -> jnp.ndarray:
    return sum(jnp.sum(v * v) for v in jax.tree_util.tree_leaves(r))


class _GNState(eqx.Module):
    prev_y: dict
    prev_f: dict
    have_prev: jnp.ndarray
    step_rms: jnp.ndarray
    terminate: jnp.ndarray
    result: optx.RESULTS


class BlockGaussNewton(optx.AbstractLeastSquaresSolver):
    """Gauss-Newton on the block-arrow structure of :mod:`.model` (see the module docstring).

    ``tol``: stop when the RMS of the step in posterior-sd units (the Newton decrement per
    unknown) is below it; ``anderson_below``: try the Anderson extrapolation (depth 1, kept
    only where it lowers the cost) once that RMS is below this.
    ``args`` must be the :class:`~.model.Problem` (``fn`` is not differentiated:
    the Jacobian comes from :func:`.jacobian.direct_normal`). A non-positive-definite system or
    a non-finite step ends the solve with ``RESULTS.nonlinear_divergence``."""

    rtol: float = 0.0
    atol: float = 0.0
    norm: object = optx.max_norm
    tol: float | jnp.ndarray = GN_TOL
    anderson_below: float = 10.0

    def init(self, fn, y, args, options, f_struct, aux_struct, tags):
        z = jax.tree_util.tree_map(jnp.zeros_like, y)
        return _GNState(z, z, jnp.array(False), jnp.array(jnp.inf), jnp.array(False),
                        optx.RESULTS.successful)

    def step(self, fn, y, args, options, state, tags):
        pb = args
        r, blocks, bt, bg = direct_normal(y, pb)
        fac = factorize(blocks)
        x, g = solve(fac, bt, bg)
        f = {"traj": -x, "glob": -g}
        n = x.size + g.size
        dec = jnp.sum(x * bt) + jnp.sum(g * bg)  # g^T H^-1 g >= 0
        step_rms = jnp.sqrt(jnp.maximum(dec, 0.0) / n)
        y_gn = jax.tree_util.tree_map(jnp.add, y, f)
        # Anderson type II, depth 1: mix the last two steps, weighted by diag H.
        hd = {"traj": jnp.diagonal(blocks.D, axis1=1, axis2=2), "glob": jnp.diag(blocks.C)}
        dy = jax.tree_util.tree_map(jnp.subtract, y, state.prev_y)
        df = jax.tree_util.tree_map(jnp.subtract, f, state.prev_f)

        def dot(a, b):
            return sum(jnp.sum(h * u * v) for h, u, v in zip(
                jax.tree_util.tree_leaves(hd), jax.tree_util.tree_leaves(a),
                jax.tree_util.tree_leaves(b), strict=True))

        den = dot(df, df)
        gam = jnp.where(den > 0, dot(df, f) / jnp.where(den > 0, den, 1.0), 0.0)
        y_aa = jax.tree_util.tree_map(lambda a, b, c, e: a + b - gam * (c + e), y, f, dy, df)
        c_now = _sq(r)
        c_aa = _sq(residuals(y_aa, pb))
        use_aa = (state.have_prev & (step_rms < self.anderson_below) & jnp.isfinite(c_aa)
                  & (c_aa <= c_now))
        y_new = jax.tree_util.tree_map(lambda a, b: jnp.where(use_aa, a, b), y_aa, y_gn)
        finite = fac.ok & jnp.isfinite(dec) & jnp.all(jnp.isfinite(x)) & jnp.all(
            jnp.isfinite(g))
        y_new = jax.tree_util.tree_map(lambda a, b: jnp.where(finite, a, b), y_new, y)
        result = optx.RESULTS.where(finite, optx.RESULTS.successful,
                                    optx.RESULTS.nonlinear_divergence)
        done = (step_rms < self.tol) | ~finite
        new = _GNState(y, f, jnp.array(True), step_rms, done, result)
        return y_new, new, None

    def terminate(self, fn, y, args, options, state, tags):
        return state.terminate, state.result

    def postprocess(self, fn, y, aux, args, options, state, tags, result):
        return y, aux, {"step_rms": state.step_rms}


@eqx.filter_jit
def _solve_gn(y0, pb: Problem, tol: jnp.ndarray, max_steps: int):
    sol = optx.least_squares(_fn, BlockGaussNewton(tol=tol), y0, args=pb, max_steps=max_steps,
                             throw=False)
    c = 0.5 * _sq(residuals(sol.value, pb))
    return sol.value, sol.result == optx.RESULTS.successful, sol.stats["num_steps"], c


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
              atol: float = 1e-7, max_steps: int = 200, tol: float = GN_TOL) -> MapResult:
    """Minimise the whitened residuals of ``pb`` from ``y0``; compiled once per shape.

    ``solver``: ``"gn"`` (Gauss-Newton: fewest steps), ``"lm"`` (Levenberg-Marquardt: a trust
    region, robust from poor starts) or ``"auto"`` (Gauss-Newton, then Levenberg-Marquardt from
    the same start if Gauss-Newton does not converge to a finite cost). ``tol`` is
    Gauss-Newton's (RMS step in posterior-sd units, :class:`BlockGaussNewton`); ``rtol`` and
    ``atol`` are Levenberg-Marquardt's (optimistix's Cauchy test)."""
    enable_x64()
    if solver == "auto":
        res = solve_map(pb, y0, "gn", rtol, atol, max_steps, tol)
        if res.ok and np.isfinite(res.cost):
            return res
        lm = solve_map(pb, y0, "lm", rtol, atol, max_steps)
        return lm._replace(steps=lm.steps + res.steps)
    if solver == "gn":
        y, ok, steps, c = _solve_gn(y0, pb, jnp.asarray(float(tol)), int(max_steps))
        return MapResult(y, bool(ok), int(steps), float(c))
    y, ok, steps, c = _solve(y0, pb, solver, rtol, atol, max_steps)
    return MapResult(y, bool(ok), int(steps), float(c))
