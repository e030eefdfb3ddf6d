"""Fitting the 3-DOF model's drag and burning parameters to a measured path (self-consistent
data: the 3-DOF model's own flight in a diverging up-flow, with Gaussian position noise)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fbtrack.transport import BurnLaw, PointMass3DOF, simulate
from fbtrack.transport.fit import PARAMETERS, FlightData, fit_3dof
from fbtrack.transport.integrate import enable_x64

M0 = 0.015
AREA = 0.5 * (0.10 * 0.05 + 0.10 * 0.03 + 0.05 * 0.03)    # S/4 of the 10 x 5 x 3 cm box
TRUE = {"cd": 1.2, "t_flame_out": 7.0, "t_burnout": 28.0, "char_fraction": 0.24,
        "ash_fraction": 0.05}
Y0 = np.array([0.01, -0.02, 0.5, 0.05, 0.0, 0.0])
SD = np.array([0.005, 0.005, 0.010])                       # m, per axis
TIMES = np.arange(0.0, 36.0, 1.0 / 30.0)


class Diverging(eqx.Module):
    """A tunnel-like up-flow falling with height, u_z = u0 / (1 + z/4)^2: a brand hovers where
    u_z = v_T, and rises as it burns and v_T falls."""

    u0: jax.Array

    def __call__(self, t, x):
        return jnp.array([0.0, 0.0, self.u0 / (1.0 + 0.25 * x[2]) ** 2])


@pytest.fixture(autouse=True)
def _x64() -> None:
    enable_x64()


def _model(p: dict[str, float]) -> PointMass3DOF:
    burn = BurnLaw.from_phases(M0, p["char_fraction"] * M0, p["ash_fraction"] * M0,
                               p["t_flame_out"], p["t_burnout"])
    return PointMass3DOF(burn=burn, cd=p["cd"], area0=AREA, rho=1.12)


@pytest.fixture(scope="module")
def flight():
    enable_x64()
    true = _model(TRUE)
    air = Diverging(jnp.asarray(float(true.terminal_velocity(0.0)) * 1.25**2))
    path = simulate(true, Y0, TIMES, air, solver="rk4", dt=0.005)
    return true, air, np.asarray(path.position)


def _fit(flight, seed: int, start=None, **tolerances):
    """The fit of seed ``seed``'s noisy path, from the far default start or from ``start`` (a
    fit whose values and initial state it starts at); ``tolerances``: fit_3dof's rtol, atol."""
    true, air, path = flight
    noisy = path + np.random.default_rng(seed).normal(0.0, 1.0, path.shape) * SD
    guess = {"cd": 1.0, "t_flame_out": 5.0, "t_burnout": 20.0, "char_fraction": 0.3,
             "ash_fraction": 0.08}
    y0 = None
    if start is not None:
        guess = {n: start.value(n) for n in PARAMETERS}
        y0 = np.asarray(start.y0)
    return fit_3dof(FlightData.from_sd(TIMES, noisy, SD), _model(guess), air, y0=y0,
                    **tolerances)


@pytest.fixture(scope="module")
def fit0(flight):
    """Seed 0 fitted from the far start: checked below, and the start of the 20 seeds."""
    return _fit(flight, seed=0)


def test_fit_recovers_drag_and_burning_with_calibrated_laplace_errors(flight, fit0) -> None:
    true, _, _ = flight
    fit = fit0
    assert bool(fit.converged)
    # chi^2 per datum ~ 1 (3K = 3240 residuals, 11 parameters): the model fits to the noise.
    dof = fit.n_data - len(fit.names)
    assert abs(float(fit.chi2) - dof) < 4 * np.sqrt(2 * dof)
    truth = np.array([TRUE[n] for n in PARAMETERS] + list(Y0))
    z = (np.asarray(fit.values) - truth) / np.asarray(fit.sd)
    assert np.all(np.abs(z) < 3.5), dict(zip(fit.names, np.round(z, 2), strict=True))
    # The errors are small where the data resolve the flight: C_d to 0.2 %, the phase times to
    # a fraction of a second.
    assert fit.sd[0] < 0.002 * TRUE["cd"] and fit.sd[1] < 0.1 and fit.sd[2] < 0.1
    lo, hi = fit.interval("t_burnout", 0.90)
    assert lo < fit.value("t_burnout") < hi
    # The fitted v_T(t) with its delta-method band contains the true one.
    t = jnp.array([0.0, 5.0, 10.0, 20.0, 30.0])
    v, v_sd = fit.terminal_velocity(t)
    v_true = np.asarray(true.terminal_velocity(t))
    assert np.all(np.abs(np.asarray(v) - v_true) < 3.5 * np.asarray(v_sd))
    assert np.all(np.asarray(v_sd) < 0.01)


@pytest.mark.slow
def test_laplace_intervals_cover_the_truth_over_20_seeds(flight, fit0) -> None:
    """90 % Laplace intervals of the five drag and burning parameters cover the truth on
    85-95 % of 20 seeds x 5 parameters (independent noise; the model is the data's own).

    Each seed starts at seed 0's fit, not at the far guess: the same optimum (the far start's
    convergence is the test above's), in a few Levenberg-Marquardt steps instead of many.
    And to LM tolerances of 1e-4, not the default 1e-8: the optimum is the same (every
    parameter of the 20 seeds within 2e-7 of its sd of the default's, the coverage 0.87 both
    ways) in 93 LM steps instead of 234. From 1e-8 to 1e-5 most seeds end in a tail of
    rejected steps at the optimum (the loss moves at rounding, 1e-12, and the tolerance is
    tested on accepted steps only), 5-26 steps a seed at ~0.2 CPU s each; at 1e-4 they stop
    in 4-6 (one 11). The price is one more compilation of the LM loop (~8 s)."""
    hits = []
    for seed in range(1, 21):
        fit = _fit(flight, seed, start=fit0, rtol=1e-4, atol=1e-4)
        assert bool(fit.converged), seed
        for name in PARAMETERS:
            lo, hi = fit.interval(name, 0.90)
            hits.append(lo <= TRUE[name] <= hi)
    rate = float(np.mean(hits))
    assert 0.85 <= rate <= 0.95, rate
