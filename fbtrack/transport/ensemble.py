"""Ensembles of flights: one transport model with parameters and initial states varied per member,
solved in one ``jax.vmap``-ed diffrax solve.

An ensemble model is an ordinary model whose array leaves carry a leading member axis N: build
it with :func:`vary` (one model, some parameters given per member) or :func:`stack` (a list of
models of one structure). :func:`simulate_ensemble` takes it and initial states (N, n) (or one
state (n,) for every member) and returns a :class:`~fbtrack.transport.integrate.TransportResult`
whose arrays have the leading axis N. :func:`member` takes one member back out (to run it
alone, e.g. to time a Python loop against the vmap).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp

from fbtrack.transport.dynamics3dof import UniformAir
from fbtrack.transport.integrate import (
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


def simulate_ensemble(models: Any, y0: Any, ts: Any, air: Any = None, *,
                      solver: str | None = None, dt: float | None = None, rtol: float = 1e-8,
                      atol: float = 1e-10, t0: float | None = None, max_steps: int | None = None,
                      adjoint: str = "reverse") -> TransportResult:
    """Simulate every member of an ensemble model in one vmapped solve.

    ``models``: an ensemble (:func:`vary`, :func:`stack`) of N members; ``y0``: (N, n) initial
    states or one (n,) for all; ``ts`` (T,) save times (s) shared by all; ``air`` one air field
    for all. The other options are those of :func:`~fbtrack.transport.integrate.simulate`; with
    adaptive steps every member takes its own steps (the batch runs until the slowest ends).
    Returns a result with arrays (N, T, ...).
    """
    enable_x64()
    n = ensemble_size(models)
    solver, max_steps = check_options(models, ts, solver, dt, max_steps, t0)
    models = _to_float64(models)
    air = _to_float64(air if air is not None else UniformAir())
    y0 = jnp.asarray(y0, dtype=jnp.float64)
    if y0.ndim == 1:
        y0 = jnp.broadcast_to(y0, (n, y0.shape[0]))
    if y0.shape != (n, models.n_state):
        raise ValueError(f"y0 must have shape ({n}, {models.n_state}) or ({models.n_state},), "
                         f"got {y0.shape}")
    ts = jnp.asarray(ts, dtype=jnp.float64)
    t0_ = ts[0] if t0 is None else jnp.asarray(t0, dtype=jnp.float64)
    dt_ = None if dt is None else jnp.asarray(dt, dtype=jnp.float64)
    return _vmapped(models, y0, ts, t0_, air, dt_, jnp.asarray(rtol, dtype=jnp.float64),
                    jnp.asarray(atol, dtype=jnp.float64), solver, max_steps, adjoint)
