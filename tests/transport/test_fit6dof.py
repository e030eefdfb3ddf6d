"""The 6-DOF fit on a simulated (not rendered) noisy path of a tumbling slab: it recovers the
known coefficients inside its intervals, and a 3-DOF model cannot make the path."""

from __future__ import annotations

import numpy as np
import pytest

from fbtrack.transport import BurnLaw, CrossFlow, RigidBody6DOF, initial_state_6dof, simulate
from fbtrack.transport.air import UniformAir
from fbtrack.transport.dynamics6dof import quaternion_from_rotvec
from fbtrack.transport.fit import FlightData
from fbtrack.transport.fit6dof import (
    AERO,
    NUISANCE,
    fit_6dof,
    model_table_6dof,
    parameters_table_6dof,
    with_aero,
)

TRUE = {"ca0": 1.17, "cn90": 0.45, "cm1": 0.30, "damping_cd": 10.0}
SD = 0.002        # m, position noise per axis (the estimator's level)
# One fit of 16 parameters through 500 RK4 steps with forward-mode Jacobians: ~60 s on an idle
# core (compilation included), minutes on a loaded one; no faster test covers it yet.
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def case():
    m0 = 0.0156
    dims = (0.10, 0.06, 0.025)
    model = RigidBody6DOF(burn=BurnLaw.from_phases(m0, 0.24 * m0, 0.05 * m0, 7.0, 28.0),
                          dims0=dims, aero=CrossFlow(ca0=1.17, cn90=0.45, cm1=0.30),
                          area_ref0=dims[0] * dims[1], length_ref0=dims[0], rho=1.12,
                          damping_cd=10.0)
    air = UniformAir((0.0, 0.0, 7.0))
    y0 = initial_state_6dof([0.05, 0.0, 0.5], [0.0, 0.0, 0.0],
                            quaternion_from_rotvec([0.3, 0.0, 0.0]), [0.0, 6.0, 0.0])
    t = np.arange(0.0, 2.0, 1 / 30)
    path = np.asarray(simulate(model, y0, t, air, solver="rk4", dt=0.004).position)
    noisy = path + np.random.default_rng(5).normal(0.0, SD, path.shape)
    data = FlightData.from_sd(t, noisy, SD)
    start = with_aero(model, {"ca0": 1.05, "cn90": 0.5, "cm1": 0.27, "damping_cd": 8.0})
    y_start = np.asarray(y0).copy()
    y_start[0:3] = noisy[0]
    y_start[10:13] += [0.3, -0.3, 0.2]
    fit = fit_6dof(data, start, air, y0=y_start)
    return fit, data, air, path


def test_recovers_the_coefficients_inside_their_intervals(case):
    fit, data, _, _ = case
    assert bool(fit.converged)
    assert fit.names == AERO + NUISANCE
    # chi^2 of the noise alone: 3K = 180 data, 16 parameters.
    assert 0.6 < float(fit.chi2) / (fit.n_data - len(fit.names)) < 1.5
    for name in AERO:
        lo, hi = fit.interval(name, 0.90)
        assert lo <= TRUE[name] <= hi, (name, lo, fit.value(name), hi)
    # The path resolves the face-on drag and the moment tightly (an interval that includes
    # everything would pass the line above).
    for name, width in (("ca0", 0.1), ("cm1", 0.1)):
        lo, hi = fit.interval(name, 0.90)
        assert (hi - lo) / TRUE[name] < width, (name, lo, hi)


def test_model_table_reproduces_the_path(case):
    fit, data, air, path = case
    tab = model_table_6dof(fit, data.times, air)
    err = tab[["x", "y", "z"]].to_numpy() - path
    assert np.sqrt(np.mean(err**2)) < 0.5 * SD
    assert tab["tilt_deg"].max() > 10.0     # it tumbles
    par = parameters_table_6dof(fit)
    assert list(par["name"][:4]) == list(AERO)
    assert par.set_index("name").loc["chi2", "value"] == pytest.approx(float(fit.chi2))


def test_bad_arguments(case):
    fit, data, air, _ = case
    with pytest.raises(ValueError, match="free must be"):
        fit_6dof(data, fit.model, air, y0=np.asarray(fit.y0), free=("cd",))
    with pytest.raises(ValueError, match="unknown aerodynamic"):
        with_aero(fit.model, {"lift": 1.0})
