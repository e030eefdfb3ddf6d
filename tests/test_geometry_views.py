"""Several views of one rig (:mod:`fbtrack.geometry.views`): the camera at another image size
and linear triangulation, against closed forms and the calibration's own rescale."""

import numpy as np
import pytest

from fbtrack import load_rig
from fbtrack.calibrate import rescaled_camera
from fbtrack.errors import InputError
from fbtrack.geometry.views import camera_at_size, triangulate


@pytest.fixture(scope="module")
def rig():
    return load_rig()


@pytest.mark.parametrize("size", [(672, 380), (1344, 760), (1000, 566), (336, 190)])
def test_camera_at_size_is_the_calibrations_rescale(rig, size):
    for name in ("front", "left", "top"):
        cam = camera_at_size(rig[name], size)
        ref = rescaled_camera(rig[name], size)
        assert cam.image_size == size
        np.testing.assert_array_equal(cam.K, ref.K)
        # Pixel centres kept: the image's far corner maps onto the far corner.
        w, h = rig[name].image_size
        sx = size[0] / w
        assert cam.K[0, 2] == pytest.approx((rig[name].K[0, 2] + 0.5) * sx - 0.5, abs=1e-12)


def test_camera_at_size_refuses_a_crop(rig):
    with pytest.raises(InputError, match="camera 'front': the video is 1344x700 px"):
        camera_at_size(rig["front"], (1344, 700))
    assert camera_at_size(rig["left"], rig["left"].image_size) is rig["left"]


def test_triangulate_recovers_points_seen_by_two_or_more_views(rig):
    rng = np.random.default_rng(7)
    X = np.c_[rng.uniform(-0.2, 0.2, (20, 2)), rng.uniform(0.3, 1.5, 20)]
    cams = [rig[c] for c in ("front", "left", "top")]
    uv = [c.K @ (c.R_cam_tunnel @ X.T + c.t_cam_tunnel[:, None]) for c in cams]
    uv = [(q[:2] / q[2]).T for q in uv]          # undistorted pixels (pinhole)
    np.testing.assert_allclose(triangulate(cams, uv), X, atol=1e-9)
    # Unseen in two views of three: NaN; seen by the other two: still exact.
    uv[0][:5] = np.nan
    uv[1][:3] = np.nan
    out = triangulate(cams, uv)
    assert np.isnan(out[:3]).all()
    np.testing.assert_allclose(out[3:], X[3:], atol=1e-9)


def test_roles_come_from_the_pose_not_the_name(rig):
    """The CSIRO rig's top camera looks along the flow, front and left across it; renamed and
    listed top first, the order is still the side views first."""
    from fbtrack.geometry.views import looks_along_flow, side_views_first

    assert looks_along_flow(rig["top"])
    assert not looks_along_flow(rig["front"]) and not looks_along_flow(rig["left"])
    renamed = {"cam_c": rig["top"], "cam_a": rig["front"], "cam_b": rig["left"]}
    assert side_views_first(renamed) == ["cam_a", "cam_b", "cam_c"]
    # A camera looking along +y, its axis raised by a from the horizontal: a side view below
    # 45 deg, a view along the flow above.
    for a_deg in (0.0, 40.0, 44.0, 46.0, 60.0, 90.0):
        a = np.deg2rad(a_deg)
        zc = np.array([0.0, np.cos(a), np.sin(a)])  # the optical axis in the tunnel frame
        xc = np.array([1.0, 0.0, 0.0])
        R = np.stack([xc, np.cross(zc, xc), zc])  # rows: the camera's axes
        cam = rig["front"].with_pose(R, rig["front"].t_cam_tunnel)
        assert looks_along_flow(cam) == (a_deg > 45.0), a_deg
