"""Where a camera cannot see the section: the visibility map against the tunnel's own geometry."""

from __future__ import annotations

import numpy as np
import pytest

from fbtrack.detect.occlusion import (
    HIDDEN,
    OUTSIDE,
    VISIBLE,
    occluded_points,
    ray_midpoints,
    section_segments,
    visibility_map,
)
from fbtrack.models import load_rig, load_tunnel


@pytest.fixture(scope="module")
def rig():
    return load_rig().scaled(0.25)


@pytest.fixture(scope="module")
def tunnel():
    return load_tunnel()


def test_section_segment_of_the_axis(tunnel):
    # Straight down the axis from above: inside between z = length and z = 0.
    t_in, t_out = section_segments(tunnel, np.array([0.0, 0.0, 6.0]), np.array([[0, 0, -1.0]]))
    assert t_in[0] == pytest.approx(6.0 - tunnel.length)
    assert t_out[0] == pytest.approx(6.0)
    # Horizontally through the middle at z = 1: the section's side at that height.
    t_in, t_out = section_segments(tunnel, np.array([0.0, -3.0, 1.0]), np.array([[0, 1.0, 0]]))
    assert t_out[0] - t_in[0] == pytest.approx(float(tunnel.side(1.0)), rel=1e-9)
    # A ray that misses.
    t_in, t_out = section_segments(tunnel, np.array([2.0, -3.0, 1.0]), np.array([[0, 1.0, 0]]))
    assert t_out[0] <= t_in[0]


@pytest.mark.parametrize("name", ["front", "left", "top"])
def test_map_agrees_with_visible_from(rig, tunnel, name):
    """For random interior points, the map's code at the projection says what visible_from says
    (disagreement only within a cell of a boundary)."""
    cam = rig[name]
    vis = visibility_map(cam, tunnel)
    rng = np.random.default_rng(7)
    z = rng.uniform(0.02, 3.0, 4000)
    h = tunnel.half_width(z) - 0.01
    p = np.c_[rng.uniform(-1, 1, 4000) * h, rng.uniform(-1, 1, 4000) * h, z]
    uv = cam.project(p)
    inside = cam.in_image(uv, margin=2 * vis.step)
    truth = tunnel.visible_from(p[inside], cam.centre)
    codes = vis.code_at(uv[inside])
    assert np.all(codes != OUTSIDE) or name == "top"
    agree = (codes == VISIBLE) == truth
    assert agree.mean() > 0.985
    # Where they disagree the point is next to a boundary of the map.
    for q in uv[inside][~agree][:20]:
        around = vis.code_at(q[None, :] + np.array([[dx, dy] for dx in (-2, 0, 2)
                                                     for dy in (-2, 0, 2)]) * vis.step)
        assert len(set(around.tolist())) > 1


def test_side_views_hide_the_beam_and_mounts(rig, tunnel):
    front = rig["front"]
    vis = visibility_map(front, tunnel)
    assert (vis.codes == HIDDEN).any() and (vis.codes == VISIBLE).any()
    # Behind the window mount (|x| beyond half the window width) and behind the beam.
    corner = np.array([[0.34, 0.0, 1.0]])
    high = np.array([[0.0, 0.0, 2.15]])       # the sight line crosses the beam
    mid = np.array([[0.0, 0.0, 1.0]])
    assert vis.code_at(front.project(corner))[0] == HIDDEN
    assert vis.code_at(front.project(high))[0] == HIDDEN
    assert vis.code_at(front.project(mid))[0] == VISIBLE
    assert occluded_points(front, tunnel, np.vstack([corner, high, mid])).tolist() == [
        True, True, False]


def test_box_visible_and_image_edge(rig, tunnel):
    cam = rig["front"]
    vis = visibility_map(cam, tunnel)
    c = cam.project(np.array([[0.0, 0.0, 1.0]]))[0]
    assert vis.box_visible((c[0] - 5, c[1] - 5, c[0] + 5, c[1] + 5))
    # The window's vertical edge on the front face: a box across it is cut by the mount.
    edge = cam.project(np.array([[0.5 * tunnel.window_width, -tunnel.half_width(1.0), 1.0]]))[0]
    assert not vis.box_visible((edge[0] - 8, edge[1] - 5, edge[0] + 8, edge[1] + 5))
    assert not vis.box_visible((-3, 10, 10, 20))           # cut by the image edge
    w, h = cam.image_size
    assert occluded_points(cam, tunnel, np.array([[0.0, 0.0, 9.0]]))[0]  # beyond the image


def test_code_at_one_pixel_equals_the_batch(rig, tunnel):
    """The one-pixel path gives each pixel's code from the batch path: inside, on cell edges,
    off every side of the image, NaN."""
    vis = visibility_map(rig["left"], tunnel)
    w, h = vis.image_size
    rng = np.random.default_rng(2)
    uv = np.vstack([rng.uniform([-50, -50], [w + 50, h + 50], (300, 2)),
                    (np.indices((5, 5)).reshape(2, -1).T * vis.step - 0.5),
                    [[np.nan, 10.0], [10.0, np.inf], [-0.5, -0.5], [w - 0.5, h - 0.5]]])
    batch = vis.code_at(uv)
    single = np.array([vis.code_at(p)[0] for p in uv])
    assert np.array_equal(single, batch)
    assert {OUTSIDE, VISIBLE} <= set(batch.tolist())
    assert batch[-4] == OUTSIDE and batch[-3] == OUTSIDE and batch[-1] == OUTSIDE


def test_ray_midpoints_give_the_scale_within_a_few_percent(rig, tunnel):
    cam = rig["front"]
    p = np.array([[0.05, 0.1, 1.1]])
    mid = ray_midpoints(cam, tunnel, cam.project(p))[0]
    assert tunnel.contains(mid[None, :])[0]
    assert abs(cam.pixels_per_metre(mid) / cam.pixels_per_metre(p[0]) - 1) < 0.1
