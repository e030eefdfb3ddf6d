"""The transport's JAX quaternions and the twin's numpy ones are one convention (scalar first,
body -> tunnel, Hamilton product): they agree to round-off on random rotations."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from fbtrack._jax import enable_x64
from fbtrack.synth import physics as twin
from fbtrack.transport import dynamics6dof as tr


def test_the_transport_and_twin_quaternions_agree():
    enable_x64()
    rng = np.random.default_rng(7)
    rv = rng.normal(size=(20, 3)) * rng.uniform(0.0, 3.0, (20, 1))
    rv[0] = 0.0                                     # the small-angle series
    rv[1] = [1e-9, -2e-9, 0.5e-9]
    q_np = twin.quaternion_from_rotvec(rv)
    q_jx = np.stack([np.asarray(tr.quaternion_from_rotvec(r)) for r in rv])
    np.testing.assert_allclose(q_jx, q_np, rtol=0, atol=1e-15)
    a, b = q_np[:10], q_np[10:]
    np.testing.assert_allclose(np.asarray(tr.quaternion_multiply(jnp.asarray(a), jnp.asarray(b))),
                               twin.quaternion_multiply(a, b), rtol=0, atol=1e-15)
    R_np = twin.quaternion_matrix(q_np)
    np.testing.assert_allclose(np.asarray(tr.quaternion_matrix(jnp.asarray(q_np))), R_np,
                               rtol=0, atol=1e-14)
    # Against a closed form: a quarter turn about z takes body x onto tunnel y.
    quarter = twin.quaternion_from_rotvec(np.array([0.0, 0.0, np.pi / 2]))
    np.testing.assert_allclose(R_np[0] @ R_np[0].T, np.eye(3), atol=1e-14)
    np.testing.assert_allclose(twin.quaternion_matrix(quarter) @ [1.0, 0, 0], [0, 1.0, 0],
                               atol=1e-15)
