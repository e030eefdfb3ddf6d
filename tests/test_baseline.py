"""The paper's baseline on exact detections: its geometric error is the method's own, zero on
the central planes' intersection (the tunnel axis) and non-zero off-centre, equal to the
closed-form perspective intersection of each view's ray with its central plane."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from fbtrack.baseline import (
    baseline_errors,
    exact_detections,
    finite_difference_velocity,
    pixels_to_plane,
    reconstruct_baseline,
)
from fbtrack.errors import InputError
from fbtrack.models import load_rig


@pytest.fixture(scope="module")
def rig():
    return load_rig()


def _plane_hit(centre: np.ndarray, p: np.ndarray, axis: int, value: float) -> np.ndarray:
    """Closed form: where the line from a camera centre through p meets p[axis] = value."""
    s = (value - centre[axis]) / (p[:, axis] - centre[axis])
    return centre + s[:, None] * (p - centre)


def _points(seed: int, n: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.c_[rng.uniform(-0.3, 0.3, n), rng.uniform(-0.3, 0.3, n), rng.uniform(0.2, 2.0, n)]


def test_pixels_to_plane_inverts_projection_on_the_plane(rig):
    cam = rig["front"]
    p = np.c_[np.linspace(-0.3, 0.3, 7), np.zeros(7), np.linspace(0.3, 1.9, 7)]
    det = exact_detections(np.arange(7) / 30, p, {"front": cam})
    hit = pixels_to_plane(cam, det[["u", "v"]].to_numpy(), axis=1, value=0.0)
    np.testing.assert_allclose(hit, p, atol=1e-9)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_baseline_matches_closed_form_perspective_error(rig, seed):
    n = 200
    p = _points(seed, n)
    t = np.arange(n) / 30.0
    b = reconstruct_baseline(exact_detections(t, p, rig.cameras), rig.cameras,
                             top_reference_z=1.0)
    cf, cl = rig["front"].centre, rig["left"].centre
    front = _plane_hit(cf, p, 1, 0.0)
    left = _plane_hit(cl, p, 0, 0.0)
    np.testing.assert_allclose(b["x_front"], front[:, 0], atol=1e-9)
    np.testing.assert_allclose(b["z_front"], front[:, 2], atol=1e-9)
    np.testing.assert_allclose(b["y_left"], left[:, 1], atol=1e-9)
    np.testing.assert_allclose(b["z_left"], left[:, 2], atol=1e-9)
    top = _plane_hit(rig["top"].centre, p, 2, 1.0)
    np.testing.assert_allclose(b["x_top"], top[:, 0], atol=1e-9)
    # The paper's combination: x from the front, y from the left, z averaged.
    np.testing.assert_allclose(b["x"], front[:, 0], atol=1e-9)
    np.testing.assert_allclose(b["y"], left[:, 1], atol=1e-9)
    np.testing.assert_allclose(b["z"], 0.5 * (front[:, 2] + left[:, 2]), atol=1e-9)
    assert (b["views"] == "front+left").all()
    # Off-centre points carry a paper-sized error (the paper: +-23, 12, 36 mm).
    err = baseline_errors(b, pd.DataFrame({"time": t, "x": p[:, 0], "y": p[:, 1],
                                           "z": p[:, 2]})).set_index("quantity")
    for q in ("x", "y", "z"):
        assert 3e-3 < err.loc[q, "rms"] < 0.06, (q, err.loc[q, "rms"])
    assert err.loc["z", "rms"] > err.loc["y", "rms"]


def test_baseline_is_exact_on_the_tunnel_axis(rig):
    # On x = y = 0 every side view's central plane holds the point: no perspective error.
    z = np.linspace(0.2, 2.0, 40)
    p = np.c_[np.zeros_like(z), np.zeros_like(z), z]
    t = np.arange(len(z)) / 30.0
    b = reconstruct_baseline(exact_detections(t, p, rig.cameras), rig.cameras)
    np.testing.assert_allclose(b[["x", "y", "z"]].to_numpy(), p, atol=1e-9)
    # ... and constant vertical velocity comes back exactly from central differences.
    np.testing.assert_allclose(b["vz"], np.gradient(z, t), atol=1e-7)
    # One point off the axis in x only: the front view is still exact in x, the left view's z
    # is not (the point is off its central plane), so z errs.
    q = np.array([[0.25, 0.0, 0.5]])
    bq = reconstruct_baseline(exact_detections([0.0], q, rig.cameras), rig.cameras)
    assert abs(bq["x"].iloc[0] - 0.25) < 1e-9
    assert abs(bq["y"].iloc[0]) < 1e-9
    assert abs(bq["z"].iloc[0] - 0.5) > 5e-3


def test_raw_pixels_are_undistorted_when_u_v_missing(rig):
    p = _points(3, 30)
    t = np.arange(30) / 30.0
    det = exact_detections(t, p, rig.cameras)
    ref = reconstruct_baseline(det, rig.cameras)
    raw_only = det.assign(u=np.nan, v=np.nan)
    b = reconstruct_baseline(raw_only, rig.cameras)
    np.testing.assert_allclose(b[["x", "y", "z"]], ref[["x", "y", "z"]], atol=1e-6)


def test_single_view_fallback_and_top_only_exclusion(rig):
    n = 9
    p = _points(4, n)
    t = np.arange(n) / 30.0
    vis = {"front": np.array([1, 1, 1, 0, 0, 0, 0, 1, 1], bool),
           "left": np.array([1, 1, 1, 1, 1, 0, 0, 0, 0], bool),
           "top": np.array([1, 1, 1, 1, 1, 1, 0, 1, 1], bool)}
    b = reconstruct_baseline(exact_detections(t, p, rig.cameras, vis), rig.cameras)
    assert list(b["views"]) == ["front+left"] * 3 + ["left+top"] * 2 + ["top", ""] + [
        "front+top"] * 2
    # left+top: x from the top, y averaged, z from the left.
    r = b.iloc[3]
    assert r["x"] == pytest.approx(r["x_top"])
    assert r["y"] == pytest.approx(0.5 * (r["y_left"] + r["y_top"]))
    assert r["z"] == pytest.approx(r["z_left"])
    # front+top: x averaged, y from the top, z from the front.
    r = b.iloc[7]
    assert r["x"] == pytest.approx(0.5 * (r["x_front"] + r["x_top"]))
    assert r["y"] == pytest.approx(r["y_top"]) and r["z"] == pytest.approx(r["z_front"])
    # Top-only (and unseen) frames have no 3D point; occluded rows count as no detection.
    assert b.loc[5:6, ["x", "y", "z"]].isna().all().all()
    assert list(b["segment"]) == [0, 0, 0, -1, -1, -1, -1, -1, -1]
    # Finite differences never bridge the excluded frames: one-sided at run ends.
    v = b[["vx", "vy", "vz"]].to_numpy()
    np.testing.assert_allclose(v[4], (b.loc[4, ["x", "y", "z"]].to_numpy(float)
                                      - b.loc[3, ["x", "y", "z"]].to_numpy(float)) * 30.0)
    assert np.isnan(v[5:7]).all()


def test_finite_difference_velocity_central_and_one_sided():
    t = np.arange(6) / 10.0
    p = np.c_[t**2, 2 * t, np.zeros(6)]
    p[3] = np.nan
    v = finite_difference_velocity(t, p)
    assert v[1, 0] == pytest.approx((p[2, 0] - p[0, 0]) / 0.2)
    assert v[0, 1] == pytest.approx(2.0) and v[2, 1] == pytest.approx(2.0)
    assert np.isnan(v[3]).all()
    assert v[4, 0] == pytest.approx((p[5, 0] - p[4, 0]) / 0.1)


def test_bad_detections_raise_input_error(rig):
    with pytest.raises(InputError, match="lacks columns"):
        reconstruct_baseline(pd.DataFrame({"camera": ["front"]}), rig.cameras)
    with pytest.raises(InputError, match="u, v"):
        reconstruct_baseline(pd.DataFrame({"camera": ["front"], "time": [0.0]}), rig.cameras)
    det = exact_detections([0.0], np.array([[0.0, 0.0, 1.0]]), rig.cameras)
    with pytest.raises(InputError, match="no such camera"):
        reconstruct_baseline(det, {"front": rig["front"]})
