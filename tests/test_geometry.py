"""Camera and tunnel geometry against OpenCV and closed forms."""

import cv2
import numpy as np
import pytest

from fbtrack import load_rig, load_tunnel
from fbtrack.geometry.rotation import rodrigues, rotation_vector


@pytest.fixture(scope="module")
def rig():
    return load_rig()


@pytest.mark.parametrize("name", ["front", "left", "top"])
def test_projection_agrees_with_opencv(rig, name):
    cam = rig[name]
    rng = np.random.default_rng(3)
    pts = np.c_[rng.uniform(-0.35, 0.35, (200, 2)), rng.uniform(0.1, 2.0, 200)]
    ref, _ = cv2.projectPoints(pts, cam.rvec, cam.t_cam_tunnel, cam.K, cam.dist)
    np.testing.assert_allclose(cam.project(pts), ref.reshape(-1, 2), atol=1e-9)


@pytest.mark.parametrize("name", ["front", "left", "top"])
def test_rays_pass_through_the_points(rig, name):
    cam = rig[name]
    rng = np.random.default_rng(4)
    pts = np.c_[rng.uniform(-0.3, 0.3, (50, 2)), rng.uniform(0.2, 1.9, 50)]
    rays = cam.ray(cam.project(pts))
    d = pts - cam.centre
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    np.testing.assert_allclose(rays, d, atol=1e-8)


def test_rotation_vector_round_trip():
    rng = np.random.default_rng(5)
    for _ in range(20):
        r = rng.normal(size=3)
        r *= rng.uniform(0, 3.1) / np.linalg.norm(r)  # angles below pi are unique
        np.testing.assert_allclose(rotation_vector(rodrigues(r)), r, atol=1e-9)


def test_views_match_the_papers_axes(rig):
    """front sees x to the right and z up; left sees z up; top sees x to the right."""
    p0 = np.array([[0.0, 0.0, 1.0]])
    for name, step, axis, sign in [("front", [0.1, 0, 0], 0, 1), ("front", [0, 0, 0.1], 1, -1),
                                   ("left", [0, 0, 0.1], 1, -1), ("top", [0.1, 0, 0], 0, 1),
                                   ("top", [0, 0.1, 0], 1, -1)]:
        du = rig[name].project(p0 + np.array(step)) - rig[name].project(p0)
        assert np.sign(du[0, axis]) == sign, name


def test_window_mounts_hide_the_corners(rig):
    tunnel = load_tunnel()
    front = rig["front"].centre
    # Centre of the section is seen; a corner behind the mount is not; above the beam is not.
    assert tunnel.visible_from(np.array([[0.0, 0.0, 1.0]]), front)[0]
    assert not tunnel.visible_from(np.array([[0.36, -0.30, 1.0]]), front)[0]
    assert not tunnel.visible_from(np.array([[0.0, 0.0, 2.4]]), front)[0]
    # The top camera looks down the open exit and sees the whole section.
    top = rig["top"].centre
    assert tunnel.visible_from(np.array([[0.36, -0.36, 0.5]]), top)[0]


def test_mirror_is_an_involution_and_lies_outside():
    tunnel = load_tunnel()
    p = np.array([[0.1, -0.2, 1.0]])
    for face in ("front", "left"):
        m = tunnel.mirror(p, face)
        assert not tunnel.contains(m)[0]
        np.testing.assert_allclose(tunnel.mirror(m, face), p, atol=1e-12)
