"""JAX's float64 switch, turned on by the entry points that need it, never on import.

The estimator and the transport models compute in float64: the Gauss-Newton normal matrices,
their Cholesky factors and log determinants lose the posterior's small eigenvalues in float32,
and the ODE fits' gradients their last digits. ``jax_enable_x64`` is a process-wide flag, so
importing :mod:`fbtrack` or any of its modules leaves it as it is (a user's notebook keeps its
own JAX); each public function that runs JAX numerics (``fbtrack.estimate.fit``,
``fit_campaign``, ``fit_experiment``, the MAP / Laplace / emcee / noise functions, the
transport simulators and fits) calls :func:`enable_x64` first, before any array is made or any
function traced, so that nothing is compiled in float32 first.
"""

from __future__ import annotations

__all__ = ["enable_x64"]


def enable_x64() -> None:
    """Switch JAX to float64 (``jax_enable_x64``), once; later calls do nothing.

    Call it at the start of a public entry point, before any ``jnp`` array is created: an
    array made while the flag was off stays float32, and a function traced then is compiled
    for float32 inputs."""
    import jax

    if not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)
