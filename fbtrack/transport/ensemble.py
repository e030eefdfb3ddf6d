"""Ensembles of flights: one transport model with parameters and initial states varied per member,
solved in one ``jax.vmap``-ed diffrax solve.

An ensemble model is an ordinary model whose array leaves carry a leading member axis N: build
it with :func:`vary` (one model, some parameters given per member) or :func:`stack` (a list of
models of one structure). :func:`simulate_ensemble` takes it and initial states (N, n) (or one
state (n,) for every member) and returns a :class:`~fbtrack.transport.integrate.TransportResult`
whose arrays have the leading axis N. :func:`member` takes one member back out (to run it
alone, e.g. to time a Python loop against the vmap).

Two ways to batch (``batch=``):

* ``"state"`` (default with fixed steps): one diffrax solve of the stacked state (N, n) whose
  vector field is the members' vector fields under ``jax.vmap``. With fixed steps this is the
  same arithmetic as N separate solves and about 2x faster than ``"solver"``: a vmapped solver
  loop with a batched loop condition selects over its whole carry (the save buffer included)
  at every step. With adaptive steps all members share one step size, controlled by the worst
  member's error (a max over members of each member's RMS error).
* ``"solver"`` (default with adaptive steps): ``jax.vmap`` of the whole solve, each member
  taking its own steps; the batch runs until the slowest member ends.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp

from fbtrack.transport.air import StillAir
from fbtrack.transport.integrate import (
    SOLVERS,
    TransportResult,
    _solve,
    _to_float64,
    check_options,
    enable_x64,
)

__all__ = ["vary", "stack", "member", "ensemble_size", "simulate_ensemble"]


def _broadcast(model: Any, n: int) -> Any:
    return jax.tree.map(
        lambda x: jnp.broadcast_to(x, (n, *jnp.shape(x))) if eqx.is_array(x) else x, model)


def vary(model: Any, where: Callable[[Any], Any], values: Any) -> Any:
    """An ensemble of ``model`` with the leaf (or tuple of leaves) picked by ``where`` set per
    member to ``values`` (an array (N, ...) or a tuple of them, one per leaf), every other
    array leaf repeated N times.

    Example: ``vary(m, lambda m: (m.aero.cn90, m.rho), (cn90s, rhos))``.
    """
    enable_x64()
    model = _to_float64(model)
    if isinstance(values, tuple):
        values = tuple(jnp.asarray(v, dtype=jnp.float64) for v in values)
        sizes = {int(v.shape[0]) for v in values}
        if len(sizes) != 1:
            raise ValueError(f"every varied leaf needs the same number of members, got {sizes}")
        n = sizes.pop()
    else:
        values = jnp.asarray(values, dtype=jnp.float64)
        n = int(values.shape[0])
    return eqx.tree_at(where, _broadcast(model, n), values)


def stack(models: Sequence[Any]) -> Any:
    """An ensemble from models of one structure (same static fields), member i = ``models[i]``."""
    enable_x64()
    models = [_to_float64(m) for m in models]
    arrays = [eqx.filter(m, eqx.is_array) for m in models]
    static = eqx.filter(models[0], eqx.is_array, inverse=True)
    stacked = jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *arrays)
    return eqx.combine(stacked, static)


def ensemble_size(models: Any) -> int:
    """Number of members N of an ensemble model (the leading axis of its array leaves)."""
    leaves = [x for x in jax.tree.leaves(eqx.filter(models, eqx.is_array)) if jnp.ndim(x) > 0]
    if not leaves:
        raise ValueError("not an ensemble: no array leaf has a member axis")
    return int(jnp.shape(leaves[0])[0])


def member(models: Any, i: int) -> Any:
    """Member ``i`` of an ensemble model, as a single model."""
    return jax.tree.map(lambda x: x[i] if eqx.is_array(x) else x, models)


_vmapped = eqx.filter_jit(eqx.filter_vmap(
    _solve, in_axes=(0, 0, None, None, None, None, None, None, None, None, None)))


def _member_max_rms(y: jax.Array) -> jax.Array:
    """Error norm of a stacked state (N, n): the worst member's RMS."""
    return jnp.max(jnp.sqrt(jnp.mean(y * y, axis=-1)))


def _solve_stacked(models: Any, y0: jax.Array, ts: jax.Array, t0: jax.Array, air: Any,
                   dt: Any, rtol: Any, atol: Any, solver: str, max_steps: int,
                   adjoint: str) -> TransportResult:
    def field(t: Any, y: jax.Array, args: Any) -> jax.Array:
        ms, a = args
        return jax.vmap(lambda m, yy: m.vector_field(t, yy, a))(ms, y)

    if dt is None:
        jumps = jax.vmap(lambda m: m.burn.jump_times())(models).reshape(-1)
        controller: diffrax.AbstractStepSizeController = diffrax.PIDController(
            rtol=rtol, atol=atol, norm=_member_max_rms, jump_ts=jumps)
    else:
        controller = diffrax.ConstantStepSize()
    adj = diffrax.ForwardMode() if adjoint == "forward" else diffrax.RecursiveCheckpointAdjoint()
    sol = diffrax.diffeqsolve(diffrax.ODETerm(field), SOLVERS[solver][0](), t0=t0, t1=ts[-1],
                              dt0=dt, y0=y0, args=(models, air), saveat=diffrax.SaveAt(ts=ts),
                              stepsize_controller=controller, max_steps=max_steps, adjoint=adj)
    n = y0.shape[0]
    mass = jax.vmap(lambda m: m.burn.mass(sol.ts))(models)
    scale = jax.vmap(lambda m: m.burn.scale(sol.ts))(models)
    return TransportResult(ts=jnp.broadcast_to(sol.ts, (n, *sol.ts.shape)),
                           ys=jnp.swapaxes(sol.ys, 0, 1), mass=mass, size_scale=scale,
                           num_steps=jnp.full((n,), sol.stats["num_steps"]),
                           kind=models.kind)


_stacked = eqx.filter_jit(_solve_stacked)


def simulate_ensemble(models: Any, y0: Any, ts: Any, air: Any = None, *,
                      solver: str | None = None, dt: float | None = None, rtol: float = 1e-8,
                      atol: float = 1e-10, t0: float | None = None, max_steps: int | None = None,
                      adjoint: str = "reverse", batch: str | None = None) -> TransportResult:
    """Simulate every member of an ensemble model in one vmapped solve.

    ``models``: an ensemble (:func:`vary`, :func:`stack`) of N members; ``y0``: (N, n) initial
    states or one (n,) for all; ``ts`` (T,) save times (s) shared by all; ``air`` one air field
    for all; ``batch``: ``"state"`` or ``"solver"`` (module docstring; default ``"state"`` with
    ``dt``, ``"solver"`` without). The other options are those of
    :func:`~fbtrack.transport.integrate.simulate`. Returns a result with arrays (N, T, ...).
    """
    enable_x64()
    n = ensemble_size(models)
    solver, max_steps = check_options(models, ts, solver, dt, max_steps, t0)
    batch = batch or ("state" if dt is not None else "solver")
    if batch not in ("state", "solver"):
        raise ValueError(f"batch must be 'state' or 'solver', got {batch!r}")
    models = _to_float64(models)
    air = _to_float64(air if air is not None else StillAir())
    y0 = jnp.asarray(y0, dtype=jnp.float64)
    if y0.ndim == 1:
        y0 = jnp.broadcast_to(y0, (n, y0.shape[0]))
    if y0.shape != (n, models.n_state):
        raise ValueError(f"y0 must have shape ({n}, {models.n_state}) or ({models.n_state},), "
                         f"got {y0.shape}")
    ts = jnp.asarray(ts, dtype=jnp.float64)
    t0_ = ts[0] if t0 is None else jnp.asarray(t0, dtype=jnp.float64)
    dt_ = None if dt is None else jnp.asarray(dt, dtype=jnp.float64)
    fn = _stacked if batch == "state" else _vmapped
    return fn(models, y0, ts, t0_, air, dt_, jnp.asarray(rtol, dtype=jnp.float64),
              jnp.asarray(atol, dtype=jnp.float64), solver, max_steps, adjoint)
