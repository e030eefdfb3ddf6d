"""Integrating a transport model with diffrax: adaptive or fixed step, differentiable.

:func:`simulate` solves one model (:class:`~fbtrack.transport.dynamics3dof.PointMass3DOF` or
:class:`~fbtrack.transport.dynamics6dof.RigidBody6DOF`) from ``y0`` and returns its states at the
requested times as a :class:`TransportResult`. Two modes:

* **adaptive** (``dt=None``): an embedded Runge-Kutta pair (default Tsit5, order 5) with diffrax's
  PID step-size controller at ``rtol``/``atol``, stepping exactly to flame-out and burnout
  (``jump_ts``: the burning law changes form there);
* **fixed step** (``dt`` given, s): constant steps of a method of stated order, ``"rk4"``
  (classical Runge-Kutta, order 4; not in diffrax, defined here), ``"heun"`` (2), ``"midpoint"``
  (2), ``"euler"`` (1), ``"tsit5"`` (5). The convergence test checks each stated order.

States at the save times come from the solver's dense output (Tsit5's own 4th-order interpolant,
third-order Hermite for the others), so save times need not fall on the fixed-step grid; for the
stated order at the save times, make them multiples of ``dt``.

Gradients: reverse mode through diffrax's ``RecursiveCheckpointAdjoint`` (default,
``adjoint="reverse"``) or forward mode (``adjoint="forward"``, for ``jax.jvp``/``jacfwd``, as
optimistix's least-squares solvers use). Float64: enabled on entry (``jax_enable_x64``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, ClassVar

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from fbtrack._jax import enable_x64  # re-exported: every public entry point calls it
from fbtrack.transport.air import StillAir

__all__ = ["RK4", "SOLVERS", "ADAPTIVE", "TransportResult", "simulate", "solver_order",
           "enable_x64"]


_rk4_tableau = diffrax.ButcherTableau(
    a_lower=(np.array([0.5]), np.array([0.0, 0.5]), np.array([0.0, 0.0, 1.0])),
    b_sol=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6]),
    # The midpoint rule (k2 alone) minus RK4: an order-2 estimate, kept only because diffrax's
    # tableau needs one; RK4 is offered for fixed steps only.
    b_error=np.array([1 / 6, 1 / 3 - 1.0, 1 / 3, 1 / 6]),
    c=np.array([0.5, 0.5, 1.0]),
)


class RK4(diffrax.AbstractERK):
    """The classical 4-stage, 4th-order Runge-Kutta method (fixed steps)."""

    tableau: ClassVar[diffrax.ButcherTableau] = _rk4_tableau
    interpolation_cls: ClassVar[Callable[..., diffrax.ThirdOrderHermitePolynomialInterpolation]] \
        = diffrax.ThirdOrderHermitePolynomialInterpolation.from_k

    def order(self, terms: Any) -> int:
        return 4


#: Solver name -> (class, order of its solution).
SOLVERS: dict[str, tuple[type, int]] = {
    "euler": (diffrax.Euler, 1), "heun": (diffrax.Heun, 2), "midpoint": (diffrax.Midpoint, 2),
    "bosh3": (diffrax.Bosh3, 3), "rk4": (RK4, 4), "tsit5": (diffrax.Tsit5, 5),
    "dopri5": (diffrax.Dopri5, 5),
}
#: Solvers with an embedded error estimate fit for adaptive steps.
ADAPTIVE = ("heun", "bosh3", "tsit5", "dopri5")


def solver_order(name: str) -> int:
    """Order of convergence of a solver named in :data:`SOLVERS`."""
    return SOLVERS[name][1]


class TransportResult(eqx.Module):
    """States of one simulated flight at its save times (or of an ensemble: a leading axis N).

    Attributes: ``ts`` (T,) s; ``ys`` (T, 6) for 3-DOF, (T, 13) for 6-DOF (the layouts of
    :mod:`~fbtrack.transport.dynamics3dof` and :mod:`~fbtrack.transport.dynamics6dof`);
    ``mass`` (T,) kg; ``size_scale`` (T,) the linear size factor ``(m/m0)^e``; ``num_steps``
    () solver steps taken; ``kind`` ``"3dof"`` or ``"6dof"``.
    """

    ts: jax.Array
    ys: jax.Array
    mass: jax.Array
    size_scale: jax.Array
    num_steps: jax.Array
    kind: str = eqx.field(static=True)

    @property
    def position(self) -> jax.Array:
        """(T, 3) m, tunnel frame."""
        return self.ys[..., 0:3]

    @property
    def velocity(self) -> jax.Array:
        """(T, 3) m/s, tunnel frame."""
        return self.ys[..., 3:6]

    def _need_6dof(self, what: str) -> None:
        if self.kind != "6dof":
            raise AttributeError(f"a {self.kind} result has no {what} (a point mass has no "
                                 "orientation)")

    @property
    def quaternion(self) -> jax.Array:
        """(T, 4) unit quaternions, scalar first, body -> tunnel (6-DOF only)."""
        self._need_6dof("quaternion")
        q = self.ys[..., 6:10]
        return q / jnp.linalg.norm(q, axis=-1, keepdims=True)

    @property
    def omega(self) -> jax.Array:
        """(T, 3) rad/s, body axes (6-DOF only)."""
        self._need_6dof("omega")
        return self.ys[..., 10:13]


def _solve(model: Any, y0: jax.Array, ts: jax.Array, t0: jax.Array, air: Any, dt: Any,
           rtol: Any, atol: Any, solver: str, max_steps: int, adjoint: str) -> TransportResult:
    term = diffrax.ODETerm(lambda t, y, args: args[0].vector_field(t, y, args[1]))
    solver_obj = SOLVERS[solver][0]()
    if dt is None:
        controller: diffrax.AbstractStepSizeController = diffrax.PIDController(
            rtol=rtol, atol=atol, jump_ts=model.burn.jump_times())
        dt0 = None
    else:
        controller = diffrax.ConstantStepSize()
        dt0 = dt
    adj = diffrax.ForwardMode() if adjoint == "forward" else diffrax.RecursiveCheckpointAdjoint()
    sol = diffrax.diffeqsolve(term, solver_obj, t0=t0, t1=ts[-1], dt0=dt0, y0=y0,
                              args=(model, air), saveat=diffrax.SaveAt(ts=ts),
                              stepsize_controller=controller, max_steps=max_steps,
                              adjoint=adj)
    return TransportResult(ts=sol.ts, ys=sol.ys, mass=model.burn.mass(sol.ts),
                           size_scale=model.burn.scale(sol.ts),
                           num_steps=sol.stats["num_steps"], kind=model.kind)


_solve_jit = eqx.filter_jit(_solve)


def _to_float64(tree: Any) -> Any:
    """Floating array leaves of ``tree`` as float64 (a model built before x64 was on)."""
    def cast(x: Any) -> Any:
        if eqx.is_inexact_array(x) and not isinstance(x, jax.core.Tracer):
            return jnp.asarray(x, dtype=jnp.float64)
        return x
    return jax.tree.map(cast, tree)


def check_options(model: Any, ts: Any, solver: str | None, dt: float | None,
                  max_steps: int | None, t0: Any) -> tuple[str, int]:
    """Validate the solver options; return (solver name, max_steps)."""
    solver = solver or ("tsit5" if dt is None else "rk4")
    if solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r} (known: {', '.join(SOLVERS)})")
    if dt is None and solver not in ADAPTIVE:
        raise ValueError(f"solver {solver!r} has no error estimate for adaptive steps: give dt "
                         f"or use one of {ADAPTIVE}")
    if max_steps is None:
        if dt is None:
            max_steps = 200_000
        else:
            try:
                span = float(np.asarray(ts)[-1]) - float(np.asarray(t0 if t0 is not None
                                                                    else ts[0]))
                step = float(dt)
            except (TypeError, jax.errors.ConcretizationTypeError):
                raise ValueError("with traced save times or dt, give max_steps") from None
            if not step > 0:
                raise ValueError(f"dt must be > 0 s, got {dt!r}")
            max_steps = max(1, math.ceil(span / step * (1 + 1e-9)) + 1)
    return solver, int(max_steps)


def simulate(model: Any, y0: Any, ts: Any, air: Any = None, *, solver: str | None = None,
             dt: float | None = None, rtol: float = 1e-8, atol: float = 1e-10,
             t0: float | None = None, max_steps: int | None = None,
             adjoint: str = "reverse") -> TransportResult:
    """Simulate one flight of ``model`` and return its states at the times ``ts``.

    Parameters
    ----------
    model:
        A :class:`~fbtrack.transport.dynamics3dof.PointMass3DOF` or
        :class:`~fbtrack.transport.dynamics6dof.RigidBody6DOF`.
    y0:
        Initial state at ``t0``: (6,) or (13,) (``initial_state_3dof`` / ``initial_state_6dof``).
    ts:
        (T,) save times, s since insertion, increasing, all >= ``t0``.
    air:
        Air field ``air(t, x) -> u`` (3,) m/s (default: still air).
    solver:
        A name in :data:`SOLVERS`; default ``"tsit5"`` adaptive, ``"rk4"`` with ``dt``.
    dt:
        Fixed step (s); None for adaptive steps at ``rtol``/``atol``.
    t0:
        Start time (s), default ``ts[0]``.
    max_steps:
        Solver step limit (default: enough for the fixed steps; 200 000 adaptive).
    adjoint:
        ``"reverse"`` (``jax.grad``) or ``"forward"`` (``jax.jvp``, ``jacfwd``).
    """
    enable_x64()
    if adjoint not in ("reverse", "forward"):
        raise ValueError(f"adjoint must be 'reverse' or 'forward', got {adjoint!r}")
    solver, max_steps = check_options(model, ts, solver, dt, max_steps, t0)
    model = _to_float64(model)
    air = _to_float64(air if air is not None else StillAir())
    y0 = jnp.asarray(y0, dtype=jnp.float64)
    ts = jnp.asarray(ts, dtype=jnp.float64)
    if y0.shape != (model.n_state,):
        raise ValueError(f"y0 must have shape ({model.n_state},) for a {model.kind} model, got "
                         f"{y0.shape}")
    if ts.ndim != 1 or ts.shape[0] < 1:
        raise ValueError(f"ts must be a 1-D array of save times, got shape {ts.shape}")
    t0_ = ts[0] if t0 is None else jnp.asarray(t0, dtype=jnp.float64)
    dt_ = None if dt is None else jnp.asarray(dt, dtype=jnp.float64)
    return _solve_jit(model, y0, ts, t0_, air, dt_, jnp.asarray(rtol, dtype=jnp.float64),
                      jnp.asarray(atol, dtype=jnp.float64), solver, max_steps, adjoint)
