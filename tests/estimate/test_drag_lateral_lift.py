"""``drag_lateral_lift``: the tunnel's air field with its lateral part, and the 3-D drag law with a
lift, against closed forms (continuity, the vertical drag law it extends)."""

import jax
import jax.numpy as jnp
import numpy as np

from fbtrack.estimate.dynamics import G0, air_speed
from fbtrack.estimate.models import get_model
from fbtrack.estimate.models.drag_lateral_lift import air_velocity


def _air(tunnel):
    a = tunnel.air
    coef = jnp.array([a.fan_gain, a.fan_offset, a.core_factor, a.core_slope])
    consts = jnp.array([tunnel.side_base, 2 * tunnel.tan_theta, a.z_ref, 0.0, 0.0, -1.0])
    return coef, consts


def _model(name):
    z = jnp.zeros
    return get_model(name)(q=z(3), qw=z(3), tau=z(3), qs=z((1, 2)), F=z((1, 3, 3, 3)),
                           Linv=z((1, 3, 3, 3)))


def test_the_air_field_is_the_mapping_on_the_axis_and_divergence_free(tunnel):
    coef, consts = _air(tunnel)
    rng = np.random.default_rng(0)
    for p in rng.uniform([-0.1, -0.1, 0.3], [0.1, 0.1, 2.0], (5, 3)):
        p = jnp.asarray(p)
        u = air_velocity(p, 30.0, coef, consts)
        assert float(u[2]) == float(air_speed(p[2], 30.0, coef, consts))
        J = jax.jacfwd(lambda q: air_velocity(q, 30.0, coef, consts))(p)
        assert abs(float(jnp.trace(J))) < 1e-12  # continuity: incompressible
        # Lateral: -(r/2) du/dz, outwards where the section widens and the air slows.
        dudz = jax.grad(lambda z: air_speed(z, 30.0, coef, consts))(p[2])
        np.testing.assert_allclose(u[:2], -0.5 * p[:2] * dudz, rtol=1e-12)
    assert float(dudz) < 0


def test_the_law_is_drag_on_the_relative_air_plus_a_lift_across_it(tunnel):
    coef, consts = _air(tunnel)
    drag, lift = _model("drag"), _model("drag_lateral_lift")
    vt, fan = 5.0, jnp.array([30.0])
    on_axis = jnp.array([0.0, 0.0, 1.1, 0.0, 0.0, 0.3, np.log(vt), 0, 0, 0, 0])
    th = jnp.append(coef, 0.0)
    # On the axis, moving along it, without lift: the drag model's vertical law exactly.
    np.testing.assert_allclose(lift.acceleration(on_axis, fan, th, consts),
                               drag.acceleration(on_axis, fan, coef, consts), atol=1e-12)
    # Off the axis, moving sideways: quadratic drag on w = u_air - v, |w| its full size.
    x = on_axis.at[0].set(0.05).at[3].set(0.4)
    w = air_velocity(x[:3], 30.0, coef, consts) - x[3:6]
    k = G0 / vt ** 2
    want = k * jnp.linalg.norm(w) * w - jnp.array([0.0, 0.0, G0])
    np.testing.assert_allclose(lift.acceleration(x, fan, th, consts), want, rtol=1e-12)
    # The lift (c_L = 0.5) is perpendicular to w and lies in the plane of w and the body's glide
    # across the flow; c_L > 0 pushes along the lateral motion (less lateral damping), and
    # c_L = 1 cancels the drag of that motion, never the air's lateral part.
    glide = jnp.array([x[3], x[4], 0.0])
    extra = lift.acceleration(x, fan, th.at[4].set(0.5), consts) - lift.acceleration(
        x, fan, th, consts)
    assert abs(float(extra @ w)) < 1e-12 * float(jnp.linalg.norm(extra) * jnp.linalg.norm(w))
    assert abs(float(jnp.linalg.det(jnp.stack([extra, w, glide])))) < 1e-12
    assert float(extra[0]) * float(x[3]) > 0
    still = x.at[3].set(0.0)  # no glide: no lift, whatever c_L (the lateral air still drags)
    np.testing.assert_allclose(lift.acceleration(still, fan, th.at[4].set(0.5), consts),
                               lift.acceleration(still, fan, th, consts), atol=1e-15)
