"""Shared fixtures of the estimator tests: the built-in tunnel and rig, simulated flights.

Flights are 10 s (301 frames, padded to 384) so that the drag fits of every test share one
compilation.
"""

import numpy as np
import pytest

from fbtrack.estimate.simulate import (
    calibration_with_errors,
    detections_from_flight,
    draw_air,
    simulate_flight,
)
from fbtrack.models import load_rig, load_tunnel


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
