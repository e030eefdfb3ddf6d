"""The JAX camera agrees with cv2.projectPoints and the numpy camera."""

import cv2
import jax.numpy as jnp
import numpy as np
import pytest

from fbtrack.estimate.camera_jax import project, project_cameras, refine_pose, so3_exp
from fbtrack.geometry.rotation import rodrigues


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_projection_matches_opencv(rig, seed):
    rng = np.random.default_rng(seed)
    pts = np.c_[rng.uniform(-0.4, 0.4, 200), rng.uniform(-0.4, 0.4, 200),
                rng.uniform(0.2, 2.0, 200)]
    for cam in rig.cameras.values():
        ref, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), cam.rvec, cam.t_cam_tunnel, cam.K,
                                   cam.dist)
        got = np.asarray(project(jnp.asarray(pts), jnp.asarray(cam.K), jnp.asarray(cam.dist),
                                 jnp.asarray(cam.R_cam_tunnel), jnp.asarray(cam.t_cam_tunnel)))
        assert np.max(np.abs(got - ref.reshape(-1, 2))) < 1e-9
        np.testing.assert_allclose(got, cam.project(pts), atol=1e-9)


def test_project_cameras_stacks(rig):
    cams = list(rig.cameras.values())
    pts = np.array([[0.0, 0.0, 1.0], [0.1, -0.2, 1.5]])
    out = np.asarray(project_cameras(
        jnp.asarray(pts), jnp.asarray([c.K for c in cams]), jnp.asarray([c.dist for c in cams]),
        jnp.asarray([c.R_cam_tunnel for c in cams]), jnp.asarray([c.t_cam_tunnel for c in cams])))
    for i, c in enumerate(cams):
        np.testing.assert_allclose(out[:, i], c.project(pts), atol=1e-9)


def test_so3_exp_and_refinement():
    rng = np.random.default_rng(4)
    for w in [rng.normal(size=3), 1e-9 * rng.normal(size=3), np.zeros(3)]:
        np.testing.assert_allclose(np.asarray(so3_exp(jnp.asarray(w))), rodrigues(w),
                                   atol=1e-14)
    R0, t0 = rodrigues(rng.normal(size=3)), rng.normal(size=3)
    d = rng.normal(size=6) * 1e-2
    R, t = refine_pose(jnp.asarray(R0), jnp.asarray(t0), jnp.asarray(d))
    np.testing.assert_allclose(np.asarray(R), rodrigues(d[:3]) @ R0, atol=1e-14)
    np.testing.assert_allclose(np.asarray(t), t0 + d[3:], atol=1e-15)
