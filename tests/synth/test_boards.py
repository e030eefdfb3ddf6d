"""Chequerboard rendering against truth: a brute-force reference image, OpenCV's own detector and
projection, the board frame, the poses and the surveyed poses."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from fbtrack.board_spec import BoardSpec
from fbtrack.calibrate import canonical_corner_order, find_board
from fbtrack.geometry.camera import Camera
from fbtrack.geometry.rotation import rodrigues
from fbtrack.models import load_rig, load_tunnel
from fbtrack.synth import boards as B

BOARD = BoardSpec()


@pytest.fixture(scope="module")
def rig():
    return load_rig().scaled(0.5)


def _truth(cam: Camera, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    uv, _ = cv2.projectPoints(B.board_corners(BOARD), cv2.Rodrigues(R)[0], t, cam.K, cam.dist)
    return uv.reshape(-1, 2)


def test_board_geometry():
    c = B.board_corners(BOARD)
    assert c.shape == (54, 3)
    assert np.allclose(c[0], 0) and np.allclose(c[1], [0.025, 0, 0]) and np.allclose(
        c[9], [0, 0.025, 0])
    x0, x1, y0, y1 = B.paper_bounds(BOARD)
    assert x1 - x0 == pytest.approx(0.297) and y1 - y0 == pytest.approx(0.210)  # A4
    assert np.allclose(B.board_centre(BOARD)[:2], [(x0 + x1) / 2, (y0 + y1) / 2])
    # A board too big for A4 gets a one-square margin.
    big = BoardSpec(12, 9, 0.03)
    bx0, bx1, by0, by1 = B.paper_bounds(big)
    assert bx1 - bx0 == pytest.approx(14 * 0.03) and by1 - by0 == pytest.approx(11 * 0.03)


def test_render_matches_brute_force_supersampling():
    """The analytic box-filtered render equals a 12 x 12 supersampled exact ray trace (through
    OpenCV's inverse distortion) to ~1 DN: edges land where the geometry puts them."""
    K = np.array([[210.0, 0, 81.3], [0, 208.0, 59.6], [0, 0, 1]])
    cam = Camera("test", K, np.array([-0.25, 0.09, 0.001, -0.0008, -0.02]), np.eye(3),
                 np.zeros(3), (160, 120))
    R = rodrigues([0.35, -0.5, 0.3])
    t = np.array([0.0, 0.0, 0.45]) - R @ B.board_centre(BOARD)
    img = B.render_board_image(cam, BOARD, R, t, np.random.default_rng(0), noise=0.0,
                               shot_noise=0.0, blur=0.0, background=0.0, exposure=1.0,
                               lighting=0.0)[:, :, 1].astype(float)
    n = 12
    off = (np.arange(n) + 0.5) / n - 0.5
    w, h = cam.image_size
    uu = (np.arange(w)[:, None] + off[None, :]).ravel()
    vv = (np.arange(h)[:, None] + off[None, :]).ravel()
    U, V = np.meshgrid(uu, vv)
    xy = cv2.undistortPoints(np.stack([U.ravel(), V.ravel()], 1).reshape(-1, 1, 2), K, cam.dist,
                             None, None, None, (3, 40, 1e-13)).reshape(-1, 2)
    d = np.c_[xy, np.ones(len(xy))]
    s = (R[:, 2] @ t) / (d @ R[:, 2])
    P = s[:, None] * d - t
    i = np.floor(P @ R[:, 0] / BOARD.square) + 1
    j = np.floor(P @ R[:, 1] / BOARD.square) + 1
    x0, x1, y0, y1 = B.paper_bounds(BOARD)
    X, Y = P @ R[:, 0], P @ R[:, 1]
    paper = (X >= x0) & (X <= x1) & (Y >= y0) & (Y <= y1)
    inside = (i >= 0) & (i < BOARD.columns) & (j >= 0) & (j < BOARD.rows)
    rho = np.where(inside, np.where((i + j) % 2 == 0, B.WHITE, B.BLACK), B.WHITE) * paper
    rho = rho.reshape(h, n, w, n).mean(axis=(1, 3))
    gu, gv = np.meshgrid(np.linspace(-1, 1, w), np.linspace(-1, 1, h) * (h / w))
    vignette = 1.0 - 0.25 * (gu ** 2 + gv ** 2) / (1.0 + (h / w) ** 2)
    ref = rho * vignette * 255.0 * B.PAPER_BGR[1]
    scale = float((img * ref).sum() / (ref * ref).sum())  # the random overall light level
    assert 0.84 < scale <= 1.0
    diff = img - scale * ref
    assert np.sqrt(np.mean(diff ** 2)) < 0.6
    assert np.abs(diff).max() < 6.0  # < 0.04 px of edge position at this contrast


def test_rendered_corners_found_in_board_order_and_accurate(rig):
    """findChessboardCornersSB finds every rendered board, in the board frame's corner order,
    and the refined corners lie within a few hundredths of a pixel of cv2.projectPoints."""
    cam = rig["front"]
    poses = B.board_poses(cam, BOARD, 6, np.random.default_rng(3))
    rng = np.random.default_rng(4)
    errors = []
    for R, t in poses:
        img = B.render_board_image(cam, BOARD, R, t, rng)
        assert img.shape == (cam.image_size[1], cam.image_size[0], 3) and img.dtype == np.uint8
        gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        ok, sb = cv2.findChessboardCornersSB(gray, BOARD.inner_corners)
        if not ok:  # some boards need the histogram normalisation
            ok, sb = cv2.findChessboardCornersSB(gray, BOARD.inner_corners,
                                                 flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
        assert ok
        truth = _truth(cam, R, t)
        assert np.abs(sb.reshape(-1, 2) - truth).max() < 1.5  # SB's own order is the board's
        corners = find_board(gray, BOARD.inner_corners)
        errors.append(corners - truth)
    e = np.concatenate(errors)
    assert np.sqrt(np.mean(np.sum(e ** 2, axis=1))) < 0.06
    assert np.abs(e.mean(axis=0)).max() < 0.02  # no bias


@pytest.mark.parametrize("roll_deg", [0.0, 90.0, 180.0, 270.0])
def test_corner_order_is_recovered_from_the_colours(rig, roll_deg):
    """Whatever the board's roll in the image, and even if the detector's order is reversed or
    mirrored, the canonical order maps corner k to board corner k."""
    cam = rig["left"]
    R = rodrigues([0.2, -0.15, 0.0]) @ rodrigues([0.0, 0.0, np.deg2rad(roll_deg)])
    t = np.array([0.02, -0.01, 0.55]) - R @ B.board_centre(BOARD)
    img = B.render_board_image(cam, BOARD, R, t, np.random.default_rng(5))
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    truth = _truth(cam, R, t)
    grid = truth.reshape(6, 9, 2)
    for scrambled in (grid, grid[::-1, ::-1], grid[:, ::-1], grid[::-1]):
        c, unambiguous = canonical_corner_order(gray, scrambled.reshape(-1, 2), (9, 6))
        assert unambiguous
        assert np.abs(c - truth).max() < 1e-9


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("name", ["front", "top"])
def test_board_poses_are_varied_and_in_view(rig, name, seed):
    cam = rig[name]
    poses = B.board_poses(cam, BOARD, 15, np.random.default_rng(seed))
    assert len(poses) == 15
    w, h = cam.image_size
    tilts, axis_tilts, depths, pts = [], [], [], []
    for R, t in poses:
        assert B.board_in_view(cam, BOARD, R, t, margin=0.02 * w - 1)
        assert np.allclose(R.T @ R, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)
        centre = R @ B.board_centre(BOARD) + t
        # Tilt from the line of sight (what foreshortens) and from the optical axis.
        tilts.append(np.degrees(np.arccos(R[:, 2] @ centre / np.linalg.norm(centre))))
        axis_tilts.append(np.degrees(np.arccos(abs(R[2, 2]))))
        depths.append(centre[2])
        pts.append(_truth(cam, R, t))
        g = pts[-1].reshape(6, 9, 2)
        assert min(np.linalg.norm(np.diff(g, axis=a), axis=2).min() for a in (0, 1)) >= 8.0
    tilts = np.array(tilts)
    assert tilts[0] < 10 and tilts.max() <= 40.5 and (tilts > 15).sum() >= 12
    assert max(axis_tilts) > 35
    assert max(depths) / min(depths) > 1.4
    # The inner corners reach each corner of the image (within 15 % of its width and height).
    p = np.concatenate(pts)
    for cu, cv_ in ((0, 0), (w, 0), (0, h), (w, h)):
        assert np.any((np.abs(p[:, 0] - cu) < 0.15 * w) & (np.abs(p[:, 1] - cv_) < 0.15 * h))
    # Tilt axes spread round the board plane: normals point in all four quadrants.
    normals = np.array([R[:2, 2] for R, _ in poses[1:]])
    quadrants = {(bool(a > 0), bool(b > 0)) for a, b in normals}
    assert len(quadrants) == 4
    # Deterministic for a seed.
    again = B.board_poses(cam, BOARD, 15, np.random.default_rng(seed))
    assert all(np.array_equal(a[1], b[1]) for a, b in zip(poses, again, strict=True))


@pytest.mark.parametrize("placement", ["jig", "window"])
@pytest.mark.parametrize("name", ["front", "left", "top"])
def test_surveyed_pose_is_inside_the_tunnel_and_seen(name, placement):
    rig, tunnel = load_rig(), load_tunnel()
    cam = rig[name]
    R_tb, t_tb = B.surveyed_board_pose(name, tunnel, BOARD, placement)
    assert np.allclose(R_tb.T @ R_tb, np.eye(3)) and np.linalg.det(R_tb) == pytest.approx(1.0)
    sheet = B.paper_outline(BOARD) @ R_tb.T + t_tb
    assert tunnel.contains(sheet, margin=-1e-9).all()
    # (From points 1 mm behind the sheet, inside the section: the sheet may lie on the window.)
    assert tunnel.visible_from(sheet + 1e-3 * R_tb[:, 2], cam.centre).all()
    R, t = B.survey_camera_board_pose(cam, R_tb, t_tb)
    assert B.board_in_view(cam, BOARD, R, t, margin=2.0)
    if placement == "window" and name != "top":
        # Flat on the window's inner surface.
        n, d = tunnel.face_plane(name)
        assert np.allclose(sheet @ n, d, atol=1e-9)
    if placement == "jig":  # tilted at least 30 deg to the line of sight: a strong geometry
        centre = R @ B.board_centre(BOARD) + t
        cos = abs(R[:, 2] @ centre) / np.linalg.norm(centre)
        assert np.degrees(np.arccos(cos)) > 30


def test_survey_pose_table_round_trip():
    tunnel = load_tunnel()
    R_tb, t_tb = B.surveyed_board_pose("left", tunnel)
    table = B.survey_pose_table(R_tb, t_tb, sd_rot=1e-3, sd_t=2e-3)
    assert np.allclose(rodrigues(table["rvec"]), R_tb) and np.allclose(table["t"], t_tb)
    assert table["sd_rot"] == 1e-3 and table["sd_t"] == 2e-3


def test_write_images(tmp_path):
    cam = replace(load_rig().scaled(0.25)["top"])
    paths = B.write_board_images(tmp_path / "top", cam, BOARD, n=2, seed=3)
    assert [p.name for p in paths] == ["top_board_00.png", "top_board_01.png"]
    for p in paths:
        img = cv2.imread(str(p))
        assert img.shape == (cam.image_size[1], cam.image_size[0], 3)
    again = B.write_board_images(tmp_path / "again", cam, BOARD, n=2, seed=3)
    assert np.array_equal(cv2.imread(str(paths[1])), cv2.imread(str(again[1])))
    tunnel = load_tunnel()
    R_tb, t_tb = B.surveyed_board_pose("top", tunnel)
    s = B.write_survey_image(tmp_path / "survey.jpg", cam, BOARD, R_tb, t_tb, seed=1)
    assert cv2.imread(str(s)).shape[:2] == (cam.image_size[1], cam.image_size[0])
    assert not list(tmp_path.rglob("*.tmp"))
    # A pose out of view is refused rather than rendered as an empty picture.
    with pytest.raises(ValueError, match="not fully in view"):
        B.write_survey_image(tmp_path / "bad.png", cam, BOARD, R_tb, t_tb + [0, 3.0, 0])
