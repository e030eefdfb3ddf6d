"""The JAX burning law equals the twin's (fbtrack.synth.burning), and is safe to differentiate."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fbtrack.models import load_sample
from fbtrack.synth.burning import BurningSettings, draw_schedule, mean_projected_area
from fbtrack.synth.physics import simulate_flight
from fbtrack.synth.presets import preset_settings
from fbtrack.transport import BurnLaw, PointMass3DOF
from fbtrack.transport.burning import BURNOUT, FLAMING, GLOWING
from fbtrack.transport.integrate import enable_x64


@pytest.fixture(autouse=True)
def _x64() -> None:
    enable_x64()


@jax.jit
def _evaluate(law: BurnLaw, t: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    return law.mass(t), law.scale(t), law.phase(t)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_mass_and_size_equal_the_twin_schedule(seed: int) -> None:
    sample = load_sample()
    schedule = draw_schedule(sample, BurningSettings(), 60.0, np.random.default_rng(seed))
    law = BurnLaw.from_schedule(schedule)
    t = np.linspace(0.0, 60.0, 2401)
    mass, scale, phase = (np.asarray(a) for a in _evaluate(law, t))
    np.testing.assert_allclose(mass, schedule.mass(t), rtol=1e-12, atol=0)
    dims = scale[:, None] * np.asarray(schedule.dims0)
    np.testing.assert_allclose(dims, schedule.dims(t), rtol=1e-12)
    # Phases: the codes at the twin's labels.
    codes = {"flaming": FLAMING, "glowing": GLOWING, "burnout": BURNOUT}
    np.testing.assert_array_equal(phase, [codes[p] for p in schedule.phase(t)])


def test_from_phases_reproduces_the_twin_constants() -> None:
    sample = load_sample()
    s = draw_schedule(sample, BurningSettings(), 60.0, np.random.default_rng(5))
    law = BurnLaw.from_phases(s.m0, s.m_char, s.m_ash, s.t_flame_out, s.t_burnout,
                              s.shrink_exponent)
    assert float(law.tau_f) == pytest.approx(s.tau_f, rel=1e-13)
    assert float(law.glow_rate) == pytest.approx(s.glow_rate, rel=1e-12)
    assert float(law.p) == pytest.approx(s.p, rel=1e-15)
    # Continuous at both phase changes: m(t_f) = m_char, m(t_b) = m_ash.
    eps = 1e-9
    assert float(law.mass(s.t_flame_out - eps)) == pytest.approx(s.m_char, rel=1e-8)
    assert float(law.mass(s.t_burnout - eps)) == pytest.approx(s.m_ash, rel=1e-6)


def test_non_burning_is_constant_and_gradients_are_finite_everywhere() -> None:
    law = BurnLaw.constant(0.0027)
    t = jnp.linspace(0.0, 100.0, 11)
    np.testing.assert_array_equal(np.asarray(law.mass(t)), 0.0027)
    np.testing.assert_array_equal(np.asarray(law.scale(t)), 1.0)
    burning = BurnLaw.from_phases(0.015, 0.0036, 0.00075, 7.0, 28.0)

    def total(params: jax.Array, tt: jax.Array) -> jax.Array:
        b = BurnLaw.from_phases(0.015, params[0], params[1], params[2], params[3])
        return b.mass(tt)

    params = jnp.array([0.0036, 0.00075, 7.0, 28.0])
    times = jnp.array([0.0, 3.0, 7.0, 20.0, 28.0, 40.0])
    grads = np.asarray(jax.jit(jax.vmap(jax.grad(total), in_axes=(None, 0)))(params, times))
    assert np.all(np.isfinite(grads))
    # In flaming the mass depends on m_char and t_f only (through tau_f); in burnout only
    # m_ash matters.
    assert grads[1, 0] != 0.0 and grads[1, 2] != 0.0
    np.testing.assert_array_equal(grads[1, [1, 3]], 0.0)
    np.testing.assert_allclose(grads[-1], [0.0, 1.0, 0.0, 0.0], atol=1e-12)
    assert float(burning.mass(100.0)) == pytest.approx(0.00075, rel=1e-12)


def test_3dof_from_a_twin_flight_has_its_mass_and_terminal_velocity() -> None:
    """A twin flight's burning and drag parameters drop into the 3-DOF model: its v_T(t) and
    m(t) are the twin's stored ones at every stored time."""
    from fbtrack.models import load_tunnel

    flight = simulate_flight(load_tunnel(), None, preset_settings("standard", 10.0), seed=3)
    model = PointMass3DOF.from_twin_flight(flight)
    t = flight.times[::24]
    mass, v_T = jax.jit(lambda m, t: (m.burn.mass(t), m.terminal_velocity(t)))(model, t)
    assert flight.burn.t_burnout < t[-1]      # all three phases are compared
    np.testing.assert_allclose(np.asarray(mass), flight.mass[::24], rtol=1e-12)
    np.testing.assert_allclose(np.asarray(v_T), flight.v_T[::24], rtol=1e-9)
    assert float(model.area0) == pytest.approx(float(mean_projected_area(
        np.asarray(flight.burn.dims0))), rel=1e-14)
    assert float(model.cd) == pytest.approx(1.2, rel=1e-9)   # the standard preset's C_d
