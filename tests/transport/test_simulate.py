"""Integrated flights against closed forms, conservation laws, each other, and finite differences.

JIT compiles dominate the time here, so every test uses one of four compiled solves: an
ensemble of three 3-DOF members and one 6-DOF body, both with RK4 fixed steps (11 save times,
``MAX_STEPS``), the 6-DOF body with adaptive Tsit5 (41 save times), and one reverse-mode gradient.
The 6-DOF body is always a slab with its cross-flow reference axis along its length (body x):
asymmetric inertia for the torque-free tests, a rod-like axis for the broadside test.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fbtrack.physics import GRAVITY
from fbtrack.transport import (
    BurnLaw,
    CrossFlow,
    PointMass3DOF,
    RigidBody6DOF,
    angular_momentum,
    energy,
    initial_state_6dof,
    member,
    simulate,
    simulate_ensemble,
    vary,
)
from fbtrack.transport.dynamics3dof import UniformAir
from fbtrack.transport.dynamics6dof import quaternion_from_rotvec
from fbtrack.transport.integrate import enable_x64, solver_order

MAX_STEPS = 10_001               # shared by every fixed-step solve: one compile per model kind
# Compiling is most of the file's time (~21 of 31 CPU s cold): XLA's passes off took it to ~25
# (conftest.py, xla_fast_compile; every tolerance here holds as it did).
pytestmark = pytest.mark.xla_fast_compile
DIMS = (0.10, 0.05, 0.03)        # L, W, D (m)
RHO = 1.12
CN90, CA0, CM1 = 1.1, 0.25, -0.06
AIR = (0.0, 0.7, 6.0)            # lateral (y) and vertical air; no x: stays across body x


@pytest.fixture(autouse=True)
def _x64() -> None:
    enable_x64()


def _burn() -> BurnLaw:
    # All three phases inside 10 s.
    return BurnLaw.from_phases(0.015, 0.0036, 0.00075, 3.0, 8.0)


def _body(cn90: float = CN90, rho: float = RHO, burn: BurnLaw | None = None) -> RigidBody6DOF:
    L, W, _ = DIMS
    return RigidBody6DOF(burn=burn if burn is not None else _burn(), dims0=DIMS,
                         aero=CrossFlow(cn90=cn90, ca0=CA0, cm1=CM1), area_ref0=L * W,
                         length_ref0=L, rho=rho, damping_cd=1.2, shape="slab", axis=0)


def _fixed(model, y0, t1: float, dt: float):
    return simulate(model, y0, np.linspace(0.0, t1, 11), UniformAir(AIR), solver="rk4", dt=dt,
                    max_steps=MAX_STEPS)


def _tumbling_state(vy: float = 0.3) -> jax.Array:
    q = quaternion_from_rotvec(jnp.array([0.4, -0.7, 0.2]))
    return initial_state_6dof([0.0, 0.0, 1.0], [0.2, vy, -1.0], q, [1.5, -4.0, 2.5])


def _points(cds, masses=(0.015, 0.015, 0.015), burn: BurnLaw | None = None,
            area: float = 0.0045) -> PointMass3DOF:
    """An ensemble of three 3-DOF members with drag coefficients ``cds`` and masses."""
    base = PointMass3DOF(burn=burn if burn is not None else BurnLaw.constant(0.015), cd=1.0,
                         area0=area, rho=RHO)
    if burn is not None:
        return vary(base, lambda m: m.cd, np.asarray(cds, float))
    return vary(base, lambda m: (m.cd, m.burn.m0, m.burn.m_char, m.burn.m_ash),
                tuple(np.asarray(v, float) for v in (cds, masses, masses, masses)))


def _ensemble(points: PointMass3DOF, y0: np.ndarray, air: tuple = AIR):
    return simulate_ensemble(points, y0, np.linspace(0.0, 10.0, 11), UniformAir(air),
                             solver="rk4", dt=1e-3, max_steps=MAX_STEPS)


def test_terminal_velocity_and_fall_match_the_closed_form_for_each_member() -> None:
    """Still air, constant mass: v(t) = v_T tanh(g t/v_T), z(t) = z0 - v_T^2/g ln cosh(g t/v_T)
    with v_T = sqrt(2 m g/(rho C_d A)), for each member of a vmapped ensemble (different C_d,
    mass and start height); RK4 at 1 ms is exact to ~1e-12 here. (The other batch mode,
    ``"solver"``, is checked bit for bit against this one by the benchmark; a test of its own
    would cost one more compile.)"""
    cds, masses, area = np.array([0.8, 1.2, 1.6]), np.array([0.015, 0.009, 0.027]), 0.0045
    points = _points(cds, masses)
    z0 = np.array([2.0, 0.5, 1.0])
    y0 = np.zeros((3, 6))
    y0[:, 2] = z0
    res = _ensemble(points, y0, air=(0.0, 0.0, 0.0))
    assert res.ys.shape == (3, 11, 6) and res.mass.shape == (3, 11)
    v_T = np.sqrt(2 * masses * GRAVITY / (RHO * cds * area))
    np.testing.assert_allclose(np.asarray(jax.vmap(lambda m: m.terminal_velocity(0.0))(points)),
                               v_T, rtol=1e-14)
    t = np.asarray(res.ts[0])[None, :]
    vt = v_T[:, None]
    np.testing.assert_allclose(np.asarray(res.velocity[..., 2]), -vt * np.tanh(GRAVITY * t / vt),
                               rtol=0, atol=1e-10)
    z = z0[:, None] - vt**2 / GRAVITY * np.log(np.cosh(GRAVITY * t / vt))
    np.testing.assert_allclose(np.asarray(res.position[..., 2]), z, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(np.asarray(res.position[..., :2]), 0.0)
    np.testing.assert_allclose(np.asarray(-res.velocity[:, -1, 2]), v_T, rtol=1e-9)
    assert float(member(points, 2).cd) == 1.6


def test_broadside_6dof_without_spin_equals_the_3dof_model() -> None:
    """A body with its reference axis across the relative wind (alpha = 90 deg) and no spin
    feels C_N(90) A_ref of drag and no moment: it flies as the 3-DOF point mass with
    C_d A = C_N90 A_ref, burning and shrinking included. Same RK4 steps: equal to round-off
    (tolerance 1e-9 m, 1e-10 m/s over 10 s and 10 000 steps), for three starts."""
    y0 = np.array([[0.0, 0.01, 0.8, 0.0, -0.4, 1.5], [0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
                   [0.0, -0.2, 1.5, 0.0, 1.0, -2.0]])
    three = _ensemble(_points([CN90] * 3, burn=_burn(), area=DIMS[0] * DIMS[1]), y0)
    body = _body()
    for i in range(3):
        six = _fixed(body, initial_state_6dof(y0[i, :3], y0[i, 3:]), 10.0, 1e-3)
        np.testing.assert_allclose(np.asarray(six.position), np.asarray(three.position[i]),
                                   atol=1e-9)
        np.testing.assert_allclose(np.asarray(six.velocity), np.asarray(three.velocity[i]),
                                   atol=1e-10)
        np.testing.assert_array_equal(np.asarray(six.omega), 0.0)
        np.testing.assert_allclose(np.asarray(six.quaternion), np.tile([1.0, 0, 0, 0], (11, 1)),
                                   atol=1e-15)
    # It really moved: a burning brand rising in the 6 m/s flow, blown along y.
    assert float(six.mass[-1]) == pytest.approx(0.00075)
    assert float(jnp.ptp(six.position[:, 1])) > 1.0


def test_rk4_converges_at_order_4() -> None:
    """Successive differences of a tumbling flight at dt = 5, 2.5, 1.25, 0.625 ms fall by
    2^4 = 16 per halving (within 20 %): the order the solver states. The flight is made smooth
    (no axial force, no damping): ``|w_a| w_a`` and ``|omega| omega`` are only C^1 where a
    component crosses zero, which caps any method's observed order on a tumbling body (the
    full model gives ratios scattered over 10-19)."""
    body = eqx.tree_at(lambda b: (b.aero.ca0, b.damping_cd), _body(),
                       (np.asarray(0.0), np.asarray(0.0)))
    y0 = _tumbling_state()
    runs = [np.asarray(_fixed(body, y0, 1.0, dt).ys) for dt in (5e-3, 2.5e-3, 1.25e-3, 6.25e-4)]
    keep = np.r_[0:6, 10:13]                       # position, velocity, omega
    diffs = [np.max(np.abs(a[:, keep] - b[:, keep]))
             for a, b in zip(runs[:-1], runs[1:], strict=True)]
    ratios = np.array(diffs[:-1]) / np.array(diffs[1:])
    assert solver_order("rk4") == 4
    assert np.all((ratios > 16 / 1.2) & (ratios < 16 * 1.2)), ratios
    assert diffs[-1] < 1e-7                         # and the finest step is accurate


def test_gradients_match_central_finite_differences() -> None:
    """d/d(C_N90) and d/d(v0_y) of a tumbling flight's final position and spin, by jax.grad
    through diffrax (reverse mode), equal central differences of the same solver (rel 1e-6)."""
    weights = jnp.array([0.3, 1.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.01, 0.02, 0.01])

    def loss(cn90: jax.Array, vy: jax.Array) -> jax.Array:
        res = _fixed(_body(cn90=cn90), _tumbling_state(vy), 2.0, 0.01)
        return jnp.dot(weights, res.ys[-1])

    grads = jax.grad(loss, argnums=(0, 1))(jnp.asarray(CN90), jnp.asarray(0.3))
    for i, (x0, h) in enumerate(((CN90, 1e-6), (0.3, 1e-6))):
        args = [CN90, 0.3]
        up, down = list(args), list(args)
        up[i], down[i] = x0 + h, x0 - h
        fd = (float(loss(*map(jnp.asarray, up))) - float(loss(*map(jnp.asarray, down)))) / (2 * h)
        assert float(grads[i]) == pytest.approx(fd, rel=1e-6), (i, float(grads[i]), fd)
        assert abs(fd) > 1e-3                        # a real dependence, not a zero


def test_adaptive_tsit5_agrees_with_fine_rk4_through_the_phase_changes() -> None:
    body, y0 = _body(), _tumbling_state()
    adaptive = simulate(body, y0, np.linspace(0.0, 10.0, 41), UniformAir(AIR), rtol=1e-10,
                        atol=1e-12)
    fine = _fixed(body, y0, 10.0, 1e-3)
    # RK4 straddles the kinks of m(t) at flame-out and burnout (~1e-7 there); Tsit5 steps to them.
    np.testing.assert_allclose(np.asarray(adaptive.ys[::4, :6]), np.asarray(fine.ys[:, :6]),
                               atol=5e-7)
    # It adapted: more steps where the body tumbles fast than where it does not.
    assert 100 < int(adaptive.num_steps) < 50_000


def test_torque_free_flight_conserves_energy_and_angular_momentum() -> None:
    """Aerodynamics off (rho = 0), constant mass, an asymmetric slab tumbling about all axes:
    kinetic + potential energy and the tunnel-frame spin angular momentum R I omega are
    constant (Tsit5 at rtol 1e-10: to 1e-9 relative), the centroid follows the parabola.
    With the twin's mass loss instead, omega(t) and the path are unchanged (self-similar
    shrinking scales I by a constant factor, which leaves Euler's equations as they are)."""
    ts = np.linspace(0.0, 8.0, 41)
    y0 = _tumbling_state()
    opts = dict(rtol=1e-10, atol=1e-12)
    body = _body(rho=0.0, burn=BurnLaw.constant(0.015))
    res = simulate(body, y0, ts, UniformAir(AIR), **opts)
    e = np.asarray(energy(body, ts, res.ys))
    h = np.asarray(angular_momentum(body, ts, res.ys))
    assert np.max(np.abs(e - e[0])) < 1e-9 * abs(e[0])
    assert np.max(np.linalg.norm(h - h[0], axis=1)) < 1e-9 * np.linalg.norm(h[0])
    t = ts[:, None]
    parabola = np.asarray(y0[:3]) + np.asarray(y0[3:6]) * t + 0.5 * np.array(
        [0.0, 0.0, -GRAVITY]) * t**2
    np.testing.assert_allclose(np.asarray(res.position), parabola, atol=1e-8)
    burning = simulate(_body(rho=0.0), y0, ts, UniformAir(AIR), **opts)
    assert float(burning.mass[-1]) < 0.1 * 0.015
    np.testing.assert_allclose(np.asarray(burning.omega), np.asarray(res.omega), atol=1e-7)
    np.testing.assert_allclose(np.asarray(burning.position), parabola, atol=1e-8)


def test_spin_about_the_intermediate_axis_is_unstable_at_the_euler_rate() -> None:
    """Euler's equations linearised about a spin Omega about the intermediate axis (body y of
    the slab: I_x < I_y < I_z) grow a perturbation as exp(lambda t),
    lambda = Omega sqrt((I_y - I_x)(I_z - I_y) / (I_x I_z)); the body then flips (omega_y ->
    -Omega). About the major axis z the same perturbation stays small."""
    ts = np.linspace(0.0, 8.0, 41)
    omega, eps = 5.0, 1e-6
    body = _body(rho=0.0, burn=BurnLaw.constant(0.015))
    inertia = np.asarray(body.inertia(0.0))
    ix, iy, iz = inertia
    assert ix < iy < iz
    lam = omega * np.sqrt((iy - ix) * (iz - iy) / (ix * iz))
    mid = simulate(body, initial_state_6dof([0, 0, 1.0], omega=[eps, omega, eps]), ts,
                   UniformAir(AIR), rtol=1e-10, atol=1e-14)
    wx = np.abs(np.asarray(mid.omega[:, 0]))
    i1, i2 = np.searchsorted(ts, 1.6), np.searchsorted(ts, 3.2)
    rate = np.log(wx[i2] / wx[i1]) / (ts[i2] - ts[i1])
    assert rate == pytest.approx(lam, rel=0.02)
    assert float(jnp.min(mid.omega[:, 1])) < -0.95 * omega          # the flip
    major = simulate(body, initial_state_6dof([0, 0, 1.0], omega=[eps, eps, omega]), ts,
                     UniformAir(AIR), rtol=1e-10, atol=1e-14)
    assert float(jnp.max(jnp.abs(major.omega[:, :2]))) < 10 * eps
