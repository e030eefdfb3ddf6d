"""Shared fixtures of the estimator tests: the built-in tunnel and rig, simulated flights.

Flights are 10 s (301 frames, padded to 384) so that the drag fits of every test share one
compilation.
"""

import numpy as np
import pytest

from fbtrack._jax import enable_x64
from fbtrack.estimate.simulate import (
    calibration_with_errors,
    detections_from_flight,
    draw_air,
    simulate_flight,
)
from fbtrack.models import load_rig, load_tunnel

# The public fits switch JAX to float64 themselves; these tests also call the internals
# (residuals, Jacobians, the block solver) directly, so float64 is on before any of them runs.
enable_x64()

@pytest.fixture(scope="session")
def tunnel():
    return load_tunnel()


@pytest.fixture(scope="session")
def rig():
    return load_rig()


def make_case(tunnel, rig, seed, honest=True, seconds=10.0):
    """Truth, detections and calibration of one flight. ``honest``: the true air mapping and
    the calibration errors are drawn from the priors the estimator is given."""
    air = draw_air(tunnel.air, seed) if honest else tunnel.air
    flight = simulate_flight(tunnel, seconds=seconds, seed=seed, air=air)
    det = detections_from_flight(flight, rig.cameras, seed=seed, tunnel=tunnel)
    cal = calibration_with_errors(rig.cameras, np.deg2rad(0.05), 0.001, seed if honest else -1)
    return flight, det, cal


def assert_structured_matches(lj, lj2, blocks, blocks2):
    """The structured Jacobian's parts and normal blocks equal the direct ones (relative 1e-10
    of each part's largest entry)."""
    import jax.numpy as jnp

    for p1, p2 in zip(lj.parts, lj2.parts, strict=True):
        for a, b in zip(p1, p2, strict=True):
            np.testing.assert_allclose(b, a, rtol=1e-10, atol=1e-10 * float(jnp.max(jnp.abs(a))))
    for a, b in zip(blocks, blocks2, strict=True):
        np.testing.assert_allclose(b, a, rtol=1e-10, atol=1e-12 * float(jnp.max(jnp.abs(a))))
