"""The 6-DOF fit with the burning law free (fit6dof.BURN): a tumbling slab's path depends on its
mass history as strongly as on its coefficients, so a fit that holds a wrong burning law ends far
from the truth (experiments/transport_6dof_twin, fourth pass: compare's built-in bark phases put
the rendered twin's true coefficients and state at chi^2 3e6 instead of 63). Here a 1 s
simulated path of a slab that flames out at 0.6 s: held at a flame-out of 1.5 s the fit cannot
follow it; with the flame-out and char fraction free it recovers them and the moment inside
their 90 % intervals. Also: the rebuilt law is BurnLaw.from_phases', and a prefix stage
integrates only to its end with the same residuals."""

from __future__ import annotations

import numpy as np
import pytest

from fbtrack.transport import BurnLaw, CrossFlow, RigidBody6DOF, initial_state_6dof, simulate
from fbtrack.transport.air import UniformAir
from fbtrack.transport.dynamics6dof import quaternion_from_rotvec
from fbtrack.transport.fit import FlightData
from fbtrack.transport.fit6dof import (
    AERO,
    _residuals,
    _starts,
    burn_values,
    fit_6dof,
    with_parameters,
)
from fbtrack.transport.integrate import enable_x64

TRUE = {"ca0": 1.17, "cn90": 0.45, "cm1": 0.30, "damping_cd": 10.0,
        "t_flame_out": 0.6, "char_fraction": 0.35}
M0, DIMS = 0.0156, (0.10, 0.06, 0.025)
SD = 0.002        # m, position noise per axis
DT = 0.005        # s, RK4 step of the truth and the fit
FREE = AERO + ("t_flame_out", "char_fraction")   # the prefix test's parameters
# The file's time is compiling (the two fits' LM programmes, ~14 s each optimised, against
# ~10 s of fitting): XLA's passes off took it from 39 to ~32 CPU s cold (conftest.py).
pytestmark = pytest.mark.xla_fast_compile


def slab(t_flame_out: float, char: float) -> RigidBody6DOF:
    return RigidBody6DOF(burn=BurnLaw.from_phases(M0, char * M0, 0.1 * M0, t_flame_out, 3.0),
                         dims0=DIMS, aero=CrossFlow(ca0=1.17, cn90=0.45, cm1=0.30),
                         area_ref0=DIMS[0] * DIMS[1], length_ref0=DIMS[0], rho=1.12,
                         damping_cd=10.0)


@pytest.fixture(scope="module")
def case():
    enable_x64()
    truth = slab(TRUE["t_flame_out"], TRUE["char_fraction"])
    air = UniformAir((0.0, 0.0, 6.0))
    y0 = initial_state_6dof([0.05, 0.0, 0.5], [0.0, 0.0, 0.0],
                            quaternion_from_rotvec([0.3, 0.0, 0.0]), [0.0, 6.0, 0.0])
    t = np.arange(0.0, 1.0, 1 / 30)
    path = np.asarray(simulate(truth, y0, t, air, solver="rk4", dt=DT).position)
    data = FlightData.from_sd(t, path + np.random.default_rng(7).normal(0.0, SD, path.shape),
                              SD)
    y_start = np.asarray(y0).copy()
    y_start[0:3] = data.positions[0]
    y_start[10:13] += [0.3, -0.3, 0.2]
    return truth, air, data, y_start


def test_rebuilt_burning_law_is_from_phases():
    enable_x64()
    model = slab(7.0, 0.24)
    assert burn_values(model) == pytest.approx({"t_flame_out": 7.0, "t_burnout": 3.0,
                                                "char_fraction": 0.24, "ash_fraction": 0.1})
    moved = with_parameters(model, {"t_flame_out": 0.6, "char_fraction": 0.35, "cm1": 0.2})
    ref = BurnLaw.from_phases(M0, 0.35 * M0, 0.1 * M0, 0.6, 3.0)
    ts = np.array([0.0, 0.3, 0.6, 1.0, 2.0])
    assert np.allclose(np.asarray(moved.burn.mass(ts)), np.asarray(ref.mass(ts)), rtol=1e-12)
    assert float(moved.aero.cm1) == 0.2 and float(moved.aero.ca0) == pytest.approx(1.17)


def test_a_prefix_stage_integrates_to_its_end_only(case):
    """The residuals with t_stop at a prefix's end equal the whole flight's on that prefix (to
    1e-4 sd, 0.2 um: the fixed-step grid is the same, diffrax's save-time interpolation not
    bit for bit), and differ after it (held at the prefix's end)."""
    import equinox as eqx
    import jax.numpy as jnp

    truth, air, data, y_start = case
    th, pbs = _starts(data, truth, air, [y_start], None, FREE, DT)
    full = np.asarray(_residuals(th[0], pbs[0]))
    stop = float(data.times[10])
    short = eqx.tree_at(lambda p: p.t_stop, pbs[0], jnp.asarray(stop))
    part = np.asarray(_residuals(th[0], short))
    keep = np.repeat(data.times <= stop, 3)
    assert np.max(np.abs(part[:keep.size][keep] - full[:keep.size][keep])) < 1e-4
    assert np.any(np.abs(part[:keep.size][~keep] - full[:keep.size][~keep]) > 1e-3)


def test_a_wrong_burning_law_held_fails_and_freed_is_recovered(case):
    """Started at a flame-out 0.9 s late and 15 % more char (the coefficients at the truth's but
    the moment, free): held there, the fit cannot follow the path (chi^2 ~3900 on 90, cm1 off);
    with the flame-out and char fraction free it recovers both and cm1 inside their 90 %
    intervals (chi^2 49). On this 1 s path the four coefficients and the phases together are
    not resolved (mass and drag trade off), so the coefficients other than cm1 are held."""
    _, air, data, y_start = case
    start = slab(1.5, 0.5)
    free = ("cm1", "t_flame_out", "char_fraction")
    freed = fit_6dof(data, start, air, y0=y_start, dt=DT, free=free, max_steps=100)
    held = fit_6dof(data, start, air, y0=y_start, dt=DT, free=("cm1",), max_steps=30)
    assert bool(freed.converged) and freed.names[:3] == free and freed.n_data == 90
    # The noise's chi^2: 90 data, 15 parameters (chi^2_75 5-95 %: 56-95); held: far above.
    assert 35.0 < float(freed.chi2) < 100.0, float(freed.chi2)
    assert float(held.chi2) > 20.0 * float(freed.chi2), (float(held.chi2), float(freed.chi2))
    for name in free:
        lo, hi = freed.interval(name, 0.90)
        assert lo <= TRUE[name] <= hi, (name, lo, freed.value(name), hi)
    # The flame-out is resolved (+-8 %): its interval excludes the start's 1.5 s by far.
    lo, hi = freed.interval("t_flame_out", 0.90)
    assert 0.5 < lo < hi < 0.75, (lo, hi)
    # The phases' intervals are on their own scales; sd by the delta method.
    i = freed.names.index("t_flame_out")
    assert freed.sd[i] == pytest.approx(np.sqrt(freed.covariance[i, i]))
    assert 0.01 < freed.sd[i] < 0.1
