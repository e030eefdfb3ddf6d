"""Chequerboard photographs rendered through the full camera model (pinhole + OpenCV distortion).

Used by the twin to write each camera's calibration images (intrinsics: ~15 hand-held poses) and
its image of the board at a surveyed pose in the tunnel (extrinsics), which
:mod:`fbtrack.calibrate` then reads exactly as it would read real photographs.

Board frame (``board``)
-----------------------
A :class:`~fbtrack.config.BoardSpec` of ``columns`` x ``rows`` squares of side ``square`` m
(inner corners ``(columns - 1) x (rows - 1)``, OpenCV's pattern size). The origin is the *first
inner corner*, x runs along the columns (the long side, ``columns - 1`` corners per row), y along
the rows, z = 0 on the printed face and +z points *into* the board (away from a camera that sees
the printed face), so that a board held face-on with x to the right of the image has y pointing
down the image, like the camera frame. Inner corner (i, j) is at ``(i * square, j * square, 0)``.
The square diagonally outside corner (0, 0), spanning x, y in [-square, 0], is white; with an
even x odd square count (10 x 7) the board has no 180-degree symmetry, so the corner order can be
recovered unambiguously from the colours (see :func:`fbtrack.calibrate.canonical_corner_order`).
``cv2.findChessboardCornersSB`` returns the corners in exactly this order. The squares
are printed on white paper: a laminated A4 sheet (297 x 210 mm) when the squares fit on it, as in
the paper's set-up, else a white margin of one square all round.

Poses are named by what they map, as everywhere in fbtrack: ``p_cam = R_cam_board @ p_board +
t_cam_board``; ``p_tunnel = R_tunnel_board @ p_board + t_tunnel_board``.

Rendering
---------
Each output pixel's viewing ray comes from the inverse distortion of its centre (computed once per
camera with ``cv2.undistortPoints`` iterated to convergence and cached), and is intersected with
the board plane. The pixel's footprint on the board follows from the analytic Jacobian of that
mapping (inverse distortion Jacobian times the ray-plane homography's); the board's reflectance is
then integrated *exactly* over an axis-aligned box of that footprint (the chequer is separable and
its 1-D integral is a triangle wave), on ``supersample`` x ``supersample`` (default 2 x 2)
sub-pixels. This is area sampling without blur bias: each box is centred on its sub-pixel, so edges
and saddle points stay where the geometry puts them; it agrees with a 12 x 12 supersampled exact
ray trace to ~0.4 DN RMS (tests/synth/test_boards.py). Only the pixels in the
sheet's bounding window are traced. Then: a lighting gradient across the board, lens vignetting,
slight defocus (Gaussian), shot and read noise, 8-bit quantisation, BGR.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from fbtrack.board_spec import BoardSpec
from fbtrack.geometry.camera import Camera
from fbtrack.geometry.rotation import rodrigues, rotation_vector
from fbtrack.geometry.tunnel import Tunnel

#: A4 paper (landscape), m.
A4 = (0.297, 0.210)
#: Reflectance of the white paper and of the black squares (laminated print).
WHITE, BLACK = 0.86, 0.06
#: Colour of white paper under the tunnel's 6000 K LEDs, as B, G, R gains.
PAPER_BGR = (0.95, 1.0, 1.03)

_ROW_CHUNK = 128  # rows rendered at once: bounds the temporaries to ~50 MB at full resolution


# ---------------------------------------------------------------------------------------------
# Board geometry
# ---------------------------------------------------------------------------------------------
def board_corners(board: BoardSpec) -> np.ndarray:
    """Inner corners (N, 3) in the board frame, m, in OpenCV's order (row by row, x fastest).

    N = (columns - 1) * (rows - 1); corner (i, j) is row ``j``, column ``i``.
    """
    nx, ny = board.inner_corners
    i, j = np.meshgrid(np.arange(nx), np.arange(ny))
    return np.stack([i.ravel(), j.ravel(), np.zeros(i.size)], axis=1) * board.square


def paper_bounds(board: BoardSpec) -> tuple[float, float, float, float]:
    """The white sheet's extent (x_min, x_max, y_min, y_max) in the board frame, m.

    A4 (landscape) centred on the squares when they fit with at least a 5 mm margin, otherwise a
    margin of one square.
    """
    sx, sy = board.columns * board.square, board.rows * board.square
    if sx + 0.01 <= A4[0] and sy + 0.01 <= A4[1]:
        mx, my = (A4[0] - sx) / 2, (A4[1] - sy) / 2
    else:
        mx = my = board.square
    return -board.square - mx, sx - board.square + mx, -board.square - my, sy - board.square + my


def board_centre(board: BoardSpec) -> np.ndarray:
    """Centre (3,) of the squares (and of the sheet) in the board frame, m."""
    return np.array([(board.columns - 2) * board.square / 2,
                     (board.rows - 2) * board.square / 2, 0.0])


def paper_outline(board: BoardSpec, per_side: int = 16) -> np.ndarray:
    """Points (4 * per_side, 3) along the edge of the sheet, board frame, m (for in-view tests)."""
    x0, x1, y0, y1 = paper_bounds(board)
    s = np.linspace(0.0, 1.0, per_side, endpoint=False)
    top = np.c_[x0 + s * (x1 - x0), np.full_like(s, y0)]
    right = np.c_[np.full_like(s, x1), y0 + s * (y1 - y0)]
    bottom = np.c_[x1 - s * (x1 - x0), np.full_like(s, y1)]
    left = np.c_[np.full_like(s, x0), y1 - s * (y1 - y0)]
    pts = np.concatenate([top, right, bottom, left])
    return np.c_[pts, np.zeros(len(pts))]


# ---------------------------------------------------------------------------------------------
# Ray grid (inverse distortion), cached per camera model
# ---------------------------------------------------------------------------------------------
_GRID_CACHE: OrderedDict[tuple, tuple[np.ndarray, np.ndarray]] = OrderedDict()
_GRID_CACHE_SIZE = 2


def _undistort_normalised(uv: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Undistorted normalised coordinates (N, 2) of distorted pixels (N, 2), converged to 1e-10 px.

    (OpenCV's default runs only 5 iterations, which leaves ~1e-4 px at the image corners.)
    """
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-12)
    out = cv2.undistortPoints(np.asarray(uv, np.float64).reshape(-1, 1, 2), K, dist, None, None,
                              None, crit)
    return out.reshape(-1, 2)


def ray_grid(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Undistorted normalised coordinates (x, y), each (H, W) float64, of every pixel centre.

    The camera-frame ray of pixel (u, v) is ``(x[v, u], y[v, u], 1)``. Cached for the last two
    camera models (keyed by K, dist and image size), because it costs ~1 s at 2688 x 1520.
    """
    w, h = camera.image_size
    key = (w, h, np.asarray(camera.K, float).tobytes(), np.asarray(camera.dist, float).tobytes())
    if key in _GRID_CACHE:
        _GRID_CACHE.move_to_end(key)
        return _GRID_CACHE[key]
    uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    xy = _undistort_normalised(np.stack([uu.ravel(), vv.ravel()], axis=1), camera.K, camera.dist)
    grid = (xy[:, 0].reshape(h, w).copy(), xy[:, 1].reshape(h, w).copy())
    for a in grid:
        a.setflags(write=False)
    _GRID_CACHE[key] = grid
    while len(_GRID_CACHE) > _GRID_CACHE_SIZE:
        _GRID_CACHE.popitem(last=False)
    return grid


def _distortion_jacobian(x: np.ndarray, y: np.ndarray, dist: np.ndarray) -> tuple[np.ndarray, ...]:
    """d(x_d, y_d)/d(x, y) of OpenCV's (k1, k2, p1, p2, k3) model, 4 arrays like ``x``."""
    k1, k2, p1, p2, k3 = np.asarray(dist, float).reshape(5)
    r2 = x * x + y * y
    rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    drad = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    xy2 = 2.0 * x * y * drad
    a = rad + 2.0 * x * x * drad + 2.0 * p1 * y + 6.0 * p2 * x
    b = xy2 + 2.0 * p1 * x + 2.0 * p2 * y
    d = rad + 2.0 * y * y * drad + 6.0 * p1 * y + 2.0 * p2 * x
    return a, b, b, d


# ---------------------------------------------------------------------------------------------
# Exact box-filtered chequer
# ---------------------------------------------------------------------------------------------
def _tri(s: np.ndarray) -> np.ndarray:
    """Antiderivative of the square wave that is +1 on [2k, 2k+1) and -1 on [2k+1, 2k+2)."""
    return 1.0 - np.abs(np.mod(s, 2.0) - 1.0)


def _box_1d(c: np.ndarray, w: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Over the interval [c - w/2, c + w/2] (units of squares): the fraction inside [0, n], and the
    mean of the square wave restricted to [0, n]."""
    lo = np.clip(c - 0.5 * w, 0.0, n)
    hi = np.clip(c + 0.5 * w, 0.0, n)
    return (hi - lo) / w, (_tri(hi) - _tri(lo)) / w


def _box_inside(c: np.ndarray, w: np.ndarray, a: float, b: float) -> np.ndarray:
    """Fraction of [c - w/2, c + w/2] inside [a, b]."""
    return (np.clip(c + 0.5 * w, a, b) - np.clip(c - 0.5 * w, a, b)) / w


#: Texels per square of a ChArUco board's texture (its squares' edges fall on texel edges).
CHARUCO_TEXELS = 48


def charuco_texture(board: BoardSpec, texels: int = CHARUCO_TEXELS) -> tuple[np.ndarray, int]:
    """A ChArUco board's printed reflectance as a summed-area table ``(rows * texels + 1,
    columns * texels + 1)`` (float64, reflectance x texel^2) and the texels per square.

    The print is OpenCV's own (``CharucoBoard.generateImage``: black first square, a marker in
    every white square), BLACK..WHITE. Texel (row r, column c) covers squares-coordinates
    ``[c, c + 1) / texels`` x ``[r, r + 1) / texels`` in the renderer's units (squares from the
    outer corner of the first square, i.e. OpenCV's board frame / square).
    """
    from fbtrack.calibrate import charuco_board

    cb = charuco_board(board)
    w, h = board.columns * texels, board.rows * texels
    img = cb.generateImage((w, h), marginSize=0, borderBits=1).astype(np.float64) / 255.0
    refl = BLACK + (WHITE - BLACK) * img
    sat = np.zeros((h + 1, w + 1))
    sat[1:, 1:] = refl.cumsum(axis=0).cumsum(axis=1)
    return sat, texels


def _sat_lookup(sat: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The summed-area table at continuous texel coordinates (exact for a piecewise-constant
    texture: bilinear between the table's nodes)."""
    h, w = sat.shape[0] - 1, sat.shape[1] - 1
    u = np.clip(u, 0.0, w)
    v = np.clip(v, 0.0, h)
    i0 = np.minimum(np.floor(u).astype(np.int64), w - 1)
    j0 = np.minimum(np.floor(v).astype(np.int64), h - 1)
    fu, fv = u - i0, v - j0
    return ((1 - fu) * (1 - fv) * sat[j0, i0] + fu * (1 - fv) * sat[j0, i0 + 1]
            + (1 - fu) * fv * sat[j0 + 1, i0] + fu * fv * sat[j0 + 1, i0 + 1])


def _texture_box(texture: tuple[np.ndarray, int], c_x: np.ndarray, c_y: np.ndarray,
                 w_x: np.ndarray, w_y: np.ndarray) -> np.ndarray:
    """Integral of the texture over the box ``[c - w/2, c + w/2]`` (squares) clipped to the
    printed area, divided by the whole box's area: the box's mean reflectance times the fraction
    of it on the print."""
    sat, n = texture
    u0, u1 = (c_x - 0.5 * w_x) * n, (c_x + 0.5 * w_x) * n
    v0, v1 = (c_y - 0.5 * w_y) * n, (c_y + 0.5 * w_y) * n
    total = (_sat_lookup(sat, u1, v1) - _sat_lookup(sat, u0, v1) - _sat_lookup(sat, u1, v0)
             + _sat_lookup(sat, u0, v0))
    return total / (w_x * w_y * n * n)


def _background_image(rng: np.random.Generator, size: tuple[int, int], level: float = 0.35
                      ) -> np.ndarray:
    """A smooth, cluttered-looking background (H, W, 3) float32 in [0, 1] (a lab, a tunnel wall)."""
    w, h = size
    # Grey clutter with a faint tint per blob (colour does not matter to the detector).
    grey = rng.uniform(0.4, 1.6, size=(7, 11, 1)).astype(np.float32)
    tint = rng.uniform(0.9, 1.1, size=(7, 11, 3)).astype(np.float32)
    img = cv2.resize(grey * tint, (w, h), interpolation=cv2.INTER_CUBIC)
    return np.clip(img * level, 0.0, 1.0)


# ---------------------------------------------------------------------------------------------
# Rendering
# ---------------------------------------------------------------------------------------------
def _board_window(camera: Camera, board: BoardSpec, R: np.ndarray, t: np.ndarray
                  ) -> tuple[int, int, int, int]:
    """Pixel window (u0, u1, v0, v1), end-exclusive, that holds the whole sheet: only these pixels
    are traced (a 3-5x saving for a typical photo). The whole image when the sheet is partly behind
    the camera or far outside the picture, where projecting its outline is not trustworthy."""
    w, h = camera.image_size
    outline = paper_outline(board, per_side=32) @ R.T + t
    if np.any(outline[:, 2] <= 1e-3):
        return 0, w, 0, h
    uv, _ = cv2.projectPoints(outline, np.zeros(3), np.zeros(3), camera.K, camera.dist)
    uv = uv.reshape(-1, 2)
    if not np.all(np.isfinite(uv)) or np.any(np.abs(uv - [w / 2, h / 2]) > [w, h]):
        return 0, w, 0, h
    pad = 4  # px: the footprint half-width and the outline's sampling between points
    u0, v0 = np.floor(uv.min(axis=0)).astype(int) - pad
    u1, v1 = np.ceil(uv.max(axis=0)).astype(int) + pad + 1
    return max(u0, 0), min(u1, w), max(v0, 0), min(v1, h)


def render_board_image(
    camera: Camera,
    board: BoardSpec,
    R_cam_board: np.ndarray,
    t_cam_board: np.ndarray,
    rng: np.random.Generator,
    noise: float = 1.5,
    blur: float = 0.6,
    background: float | np.ndarray | None = None,
    *,
    supersample: int = 2,
    exposure: float | None = None,
    lighting: float = 0.35,
    shot_noise: float = 0.05,
) -> np.ndarray:
    """Photograph of a chequerboard at pose (``R_cam_board`` (3, 3), ``t_cam_board`` (3,) m).

    Parameters
    ----------
    camera: the camera (K, dist and image size are used; its tunnel pose is not).
    board: the board's squares (see the module docstring for its frame).
    rng: source of the lighting, background and sensor noise.
    noise: read noise, DN (8-bit) standard deviation.
    shot_noise: shot-noise variance per DN of signal (DN); 0.05 gives ~3 DN on white paper.
    blur: defocus, Gaussian sigma in px (0 for none).
    background: None for a random smooth cluttered background, a float for a uniform grey level
        in [0, 1], or an image (H, W) or (H, W, 3) (uint8 or float in [0, 1]).
    supersample: sub-pixels per side, each integrated exactly over its own footprint (2 halves
        the error of the box approximation where a small square's corner is seen obliquely).
    exposure: white paper under full light maps to ``255 * exposure * WHITE`` DN (random
        in [0.8, 1.05] if None).
    lighting: relative strength of the linear light gradient across the board.

    Returns
    -------
    (H, W, 3) uint8 BGR image at ``camera.image_size``.
    """
    w, h = camera.image_size
    K = np.asarray(camera.K, float)
    fx, fy = K[0, 0], K[1, 1]
    R = np.asarray(R_cam_board, float).reshape(3, 3)
    t = np.asarray(t_cam_board, float).reshape(3)
    r1, r2, nrm = R[:, 0], R[:, 1], R[:, 2]
    c_plane = float(nrm @ t)  # n . t: the plane is n . p = n . t in the camera frame
    sq = board.square
    ncol, nrow = board.columns, board.rows
    px0, px1, py0, py1 = (b / sq + 1.0 for b in paper_bounds(board))  # in squares, origin shifted
    if exposure is None:
        exposure = float(rng.uniform(0.8, 1.05))
    gdir = rng.normal(size=2)
    gdir *= lighting / max(np.linalg.norm(gdir), 1e-12) / max(ncol, nrow)
    light0 = float(rng.uniform(0.85, 1.0))
    centre_sq = board_centre(board)[:2] / sq + 1.0

    if background is None:
        bg = _background_image(rng, (w, h))
    else:
        bg = np.asarray(background)
        if bg.ndim == 0:
            bg = np.full((h, w, 3), float(bg), np.float32)
        else:
            bg = bg.astype(np.float32) / (255.0 if bg.dtype == np.uint8 else 1.0)
            if bg.ndim == 2:
                bg = np.repeat(bg[:, :, None], 3, axis=2)
            if bg.shape[:2] != (h, w):
                raise ValueError(f"background is {bg.shape[1]}x{bg.shape[0]}, expected {w}x{h}")
    # Board brightness (grey, before colour) and its coverage of each pixel.
    radiance = np.zeros((h, w), np.float32)
    coverage = np.zeros((h, w), np.float32)
    xg, yg = ray_grid(camera)
    texture = charuco_texture(board) if board.is_charuco else None
    offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
    n_sub = supersample * supersample
    u0, u1, v0, v1 = _board_window(camera, board, R, t)
    for r0 in range(v0, v1, _ROW_CHUNK):
        r_end = min(r0 + _ROW_CHUNK, v1)
        x = xg[r0:r_end, u0:u1]
        y = yg[r0:r_end, u0:u1]
        denom = nrm[0] * x + nrm[1] * y + nrm[2]  # n . d, d = (x, y, 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = c_plane / denom
        hit = (s > 0) & np.isfinite(s)
        if not hit.any():
            continue
        s = np.where(hit, s, 1.0)
        # Intersection minus t, projected on the board axes: board coordinates in m.
        px, py, pz = s * x - t[0], s * y - t[1], s - t[2]
        X = r1[0] * px + r1[1] * py + r1[2] * pz
        Y = r2[0] * px + r2[1] * py + r2[2] * pz
        # d(X, Y)/d(x, y): dP/dx = s (e_x - d n_x / (n . d)), likewise for y.
        with np.errstate(divide="ignore", invalid="ignore"):
            q = 1.0 / denom
        dPx = [s * (1.0 - x * nrm[0] * q), s * (-y * nrm[0] * q), s * (-nrm[0] * q)]
        dPy = [s * (-x * nrm[1] * q), s * (1.0 - y * nrm[1] * q), s * (-nrm[1] * q)]
        Xx = r1[0] * dPx[0] + r1[1] * dPx[1] + r1[2] * dPx[2]
        Yx = r2[0] * dPx[0] + r2[1] * dPx[1] + r2[2] * dPx[2]
        Xy = r1[0] * dPy[0] + r1[1] * dPy[1] + r1[2] * dPy[2]
        Yy = r2[0] * dPy[0] + r2[1] * dPy[1] + r2[2] * dPy[2]
        # d(x, y)/d(u, v) = J_distortion^-1 diag(1/fx, 1/fy).
        a, b, c, d = _distortion_jacobian(x, y, camera.dist)
        det = a * d - b * c
        xu, xv, yu, yv = d / (det * fx), -b / (det * fy), -c / (det * fx), a / (det * fy)
        # Footprint Jacobian of one pixel, in units of squares.
        Ju = np.stack([(Xx * xu + Xy * yu) / sq, (Yx * xu + Yy * yu) / sq])
        Jv = np.stack([(Xx * xv + Xy * yv) / sq, (Yx * xv + Yy * yv) / sq])
        Xs, Ys = X / sq + 1.0, Y / sq + 1.0
        wx = np.maximum(np.hypot(Ju[0], Jv[0]) / supersample, 1e-6)
        wy = np.maximum(np.hypot(Ju[1], Jv[1]) / supersample, 1e-6)
        acc = np.zeros_like(Xs)
        cov = np.zeros_like(Xs)
        for ou in offsets:
            for ov in offsets:
                cx = Xs + Ju[0] * ou + Jv[0] * ov
                cy = Ys + Ju[1] * ou + Jv[1] * ov
                ix, sx = _box_1d(cx, wx, ncol)
                iy, sy = _box_1d(cy, wy, nrow)
                if texture is not None:  # ChArUco: the printed squares and markers, exactly
                    rho = WHITE * (1.0 - ix * iy) + _texture_box(texture, cx, cy, wx, wy)
                else:
                    # Squares: mid-grey +/- half contrast, (0, 0) white; elsewhere white paper.
                    rho = WHITE + (0.5 * (WHITE + BLACK) - WHITE) * ix * iy \
                        + 0.5 * (WHITE - BLACK) * sx * sy
                paper = _box_inside(cx, wx, px0, px1) * _box_inside(cy, wy, py0, py1)
                light = light0 * (1.0 + gdir[0] * (cx - centre_sq[0])
                                  + gdir[1] * (cy - centre_sq[1]))
                acc += paper * rho * light
                cov += paper
        acc *= np.float64(hit) / n_sub
        cov *= np.float64(hit) / n_sub
        radiance[r0:r_end, u0:u1] = acc
        coverage[r0:r_end, u0:u1] = cov

    # Lens vignetting (cos^4-like falloff, ~25 % at the corners).
    uu, vv = np.meshgrid(np.linspace(-1, 1, w, dtype=np.float32),
                         np.linspace(-1, 1, h, dtype=np.float32) * (h / w))
    vignette = 1.0 - 0.25 * (uu * uu + vv * vv) / (1.0 + (h / w) ** 2)
    img = (radiance[:, :, None] * np.asarray(PAPER_BGR, np.float32)
           + (1.0 - coverage[:, :, None]) * bg)
    img *= (exposure * vignette)[:, :, None] * 255.0
    if blur > 0:
        img = cv2.GaussianBlur(img, (0, 0), sigmaX=blur, sigmaY=blur,
                               borderType=cv2.BORDER_REFLECT)
    # Shot noise (variance proportional to the signal) plus read noise.
    sd = np.sqrt(noise * noise + shot_noise * np.maximum(img, 0.0))
    img = img + sd * rng.standard_normal(img.shape, dtype=np.float32)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


# ---------------------------------------------------------------------------------------------
# Poses
# ---------------------------------------------------------------------------------------------
def _axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = np.asarray(axis, float)
    return rodrigues(axis / np.linalg.norm(axis) * angle)


def board_in_view(camera: Camera, board: BoardSpec, R_cam_board: np.ndarray,
                  t_cam_board: np.ndarray, margin: float = 0.0) -> bool:
    """Whether the whole sheet projects inside the image, at least ``margin`` px from its edges,
    in front of the camera, with its printed face towards it."""
    R = np.asarray(R_cam_board, float)
    t = np.asarray(t_cam_board, float)
    outline = paper_outline(board) @ R.T + t
    if np.any(outline[:, 2] <= 0.05):
        return False
    if float(R[:, 2] @ t) <= 0.0:  # the +z (into the board) axis must point away from the camera
        return False
    uv, _ = cv2.projectPoints(outline, np.zeros(3), np.zeros(3), camera.K, camera.dist)
    w, h = camera.image_size
    uv = uv.reshape(-1, 2)
    return bool(np.all((uv[:, 0] >= margin - 0.5) & (uv[:, 0] <= w - 0.5 - margin)
                       & (uv[:, 1] >= margin - 0.5) & (uv[:, 1] <= h - 0.5 - margin)))


def board_poses(camera: Camera, board: BoardSpec, n: int = 15,
                rng: np.random.Generator | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` varied, well-spread hand-held poses (R_cam_board (3, 3), t_cam_board (3,) m).

    The first pose is nearly face-on in the middle of the image; the next eight go to the four
    image corners and the four edge midpoints (pushed out as far as the sheet stays in view, as a
    careful operator would), the rest to random places. The sheet spans 25-50 % of the image
    width; it is tilted 15-40 deg from facing the camera (from its line of sight, so that the
    foreshortening stays moderate even in the image corners) about axes spread round the board
    plane (golden angle) and rolled up to +-25 deg (+-5 deg in the image corners); every sheet
    is fully in view with a margin of 2 % of the width, and no square is smaller than
    max(8 px, 0.8 % of the width).
    """
    rng = np.random.default_rng() if rng is None else rng
    w, h = camera.image_size
    K = np.asarray(camera.K, float)
    x0, x1, _, _ = paper_bounds(board)
    sheet_w = x1 - x0
    margin = 0.02 * w
    local_centre = board_centre(board)
    anchors = [(0.0, 0.0), (-0.62, -0.6), (0.62, -0.6), (-0.62, 0.6), (0.62, 0.6),
               (-0.65, 0.0), (0.65, 0.0), (0.0, -0.6), (0.0, 0.6)]
    golden = np.pi * (3.0 - np.sqrt(5.0))

    def pose(target: np.ndarray, frac: float, tilt: float, phi: float, roll: float
             ) -> tuple[np.ndarray, np.ndarray]:
        uv = np.array([(0.5 + 0.5 * target[0]) * w - 0.5, (0.5 + 0.5 * target[1]) * h - 0.5])
        ray = np.r_[_undistort_normalised(uv[None], K, camera.dist)[0], 1.0]
        # Face the line of sight, then tilt: the tilt is what the camera sees (foreshortening).
        zb = ray / np.linalg.norm(ray)
        xb = np.array([1.0, 0.0, 0.0]) - zb * zb[0]
        xb /= np.linalg.norm(xb)
        face = np.stack([xb, np.cross(zb, xb), zb], axis=1)
        R = face @ _axis_rotation([np.cos(phi), np.sin(phi), 0.0], tilt) @ _axis_rotation(
            [0.0, 0.0, 1.0], roll)
        centre = ray * (K[0, 0] * sheet_w / (frac * w))
        return R, centre - R @ local_centre

    min_square = max(8.0, 0.008 * w)  # px: smaller squares defeat the detector

    def problem(R: np.ndarray, t: np.ndarray) -> str:
        """'' if the pose is usable, else 'view' (not fully in view) or 'small' (squares)."""
        if not board_in_view(camera, board, R, t, margin=margin):
            return "view"
        uv, _ = cv2.projectPoints(board_corners(board), cv2.Rodrigues(R)[0], t, K, camera.dist)
        nx, ny = board.inner_corners
        g = uv.reshape(ny, nx, 2)
        smallest = min(np.linalg.norm(np.diff(g, axis=1), axis=2).min(),
                       np.linalg.norm(np.diff(g, axis=0), axis=2).min())
        return "" if smallest >= min_square else "small"

    poses: list[tuple[np.ndarray, np.ndarray]] = []
    for k in range(n):
        anchored = 0 < k < len(anchors)
        if k < len(anchors):
            target = np.array(anchors[k]) + rng.uniform(-0.05, 0.05, 2)
        else:
            target = rng.uniform(-0.6, 0.6, 2)
        corner = abs(target[0]) > 0.4 and abs(target[1]) > 0.4
        frac = rng.uniform(0.25, 0.36) if corner else rng.uniform(0.3, 0.5)
        tilt = np.deg2rad(rng.uniform(0.0, 8.0) if k == 0 else rng.uniform(15.0, 40.0))
        phi = k * golden + rng.uniform(-0.3, 0.3)
        # Squared up to the image in its corners, so that the corners get covered.
        roll = np.deg2rad(rng.uniform(-5.0, 5.0) if corner else rng.uniform(-25.0, 25.0))
        for _attempt in range(200):
            R, t = pose(target, frac, tilt, phi, roll)
            why = problem(R, t)
            if not why:
                break
            if why == "view":  # towards the middle and away from the camera until it fits
                target *= 0.96
                frac *= 0.97
            else:  # nearer and less tilted until the squares are big enough
                frac = min(frac * 1.03, 0.6)
            tilt *= 0.98
        else:  # pragma: no cover - only with absurd boards/cameras
            raise ValueError(f"cannot place a {board.columns}x{board.rows} board in view of "
                             f"camera {camera.name!r}")
        if anchored:
            # Then slide it out towards its edge or corner while it stays in view.
            out = np.sign(np.round(np.array(anchors[k]), 1))
            for direction in (out, out * [1, 0], out * [0, 1]):
                if not direction.any():
                    continue
                for _step in range(60):
                    trial = target + 0.01 * direction
                    R2, t2 = pose(trial, frac, tilt, phi, roll)
                    if problem(R2, t2):
                        break
                    target, R, t = trial, R2, t2
        poses.append((R, t))
    return poses


def surveyed_board_pose(camera_name: str, tunnel: Tunnel, board: BoardSpec | None = None,
                        placement: str = "jig", centre: np.ndarray | None = None
                        ) -> tuple[np.ndarray, np.ndarray]:
    """The board's surveyed pose in the tunnel for a camera's extrinsics.

    Returns ``R_tunnel_board`` (3, 3) and ``t_tunnel_board`` (3,) m (the first inner corner).

    ``placement``:
        ``"jig"`` (default): the board on a surveyed jig inside the section, tilted 40 deg and
            25 deg about two axes; front/left: 0.2 m from the axis towards the camera at
            z = 1.05 m; top: on the axis at z = 3.2 m. A tilted board pins the camera's swing
            about the board, which a face-on board leaves poorly determined (see
            ``docs/calibration.md``).
        ``"window"``: front/left: flat against the inside of the camera's window, centred on the
            lower window; top: flat on the screen at the origin. Easy to survey, weak geometry.
    ``centre``: (3,) m, where a ``"jig"`` holds the board's centre instead (another tunnel's
        survey: a rig file's ``[calibration.survey_jig.<camera>]``); the tilts stay.

    The printed face is towards the camera: the board's +z points away from it.
    """
    board = BoardSpec() if board is None else board
    if placement not in ("jig", "window"):
        raise ValueError(f"unknown placement {placement!r} (use 'jig' or 'window')")
    # Board axes (x right, y down the image, z away) for each camera, in the tunnel frame.
    axes = {
        "front": np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]).T,
        "left": np.array([[0, -1.0, 0], [0, 0, -1.0], [1.0, 0, 0]]).T,
        "top": np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]]).T,
    }
    if camera_name not in axes:
        raise ValueError(f"unknown camera {camera_name!r}")
    base = axes[camera_name]
    z_lo, z_hi = tunnel.window_ranges()[0]
    if placement == "window":
        if camera_name == "top":
            R, centre = base, np.zeros(3)
        else:
            face = camera_name
            n_out, _ = tunnel.face_plane(face)
            z_c = 0.5 * (z_lo + z_hi)
            half = float(tunnel.half_width(z_c))
            centre = np.array([0.0, -half, z_c]) if face == "front" else np.array([-half, 0, z_c])
            # Tilt the face-on axes by the wall divergence so the board lies on the inner surface.
            zb = -n_out
            yb = base[:, 1] - zb * float(base[:, 1] @ zb)
            yb /= np.linalg.norm(yb)
            R = np.stack([np.cross(yb, zb), yb, zb], axis=1)
    else:
        # Between the axis and the camera's window (side cameras) or high in the section (top):
        # nearer the camera, the board's squares are bigger in the image.
        if centre is None:
            centre = {"front": np.array([0.02, -0.20, 1.05]),
                      "left": np.array([-0.20, -0.02, 1.05]),
                      "top": np.array([0.03, -0.02, 3.20])}[camera_name]
        centre = np.asarray(centre, float)
        # Yaw about the board's vertical image axis, then pitch about its horizontal one.
        R = base @ _axis_rotation([0.0, 1.0, 0.0], np.deg2rad(40.0)) @ _axis_rotation(
            [1.0, 0.0, 0.0], np.deg2rad(25.0))
    t = centre - R @ board_centre(board)
    return R, t


def survey_pose_table(R_tunnel_board: np.ndarray, t_tunnel_board: np.ndarray,
                      sd_rot: float | None = None, sd_t: float | None = None) -> dict:
    """The experiment file's ``calibration.survey_board_pose.<camera>`` table of a pose:
    ``rvec`` (3, rad) of R_tunnel_board, ``t`` (3, m), optional ``sd_rot`` (rad), ``sd_t`` (m)."""
    out: dict = {"rvec": [float(v) for v in rotation_vector(R_tunnel_board)],
                 "t": [float(v) for v in np.asarray(t_tunnel_board, float)]}
    if sd_rot is not None:
        out["sd_rot"] = float(sd_rot)
    if sd_t is not None:
        out["sd_t"] = float(sd_t)
    return out


# ---------------------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------------------
def _write_image(path: Path, img: np.ndarray) -> Path:
    """Write an image atomically (encode, temporary file, rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ext = path.suffix.lower()
    params: Sequence[int] = ()
    if ext in (".jpg", ".jpeg"):
        params = (cv2.IMWRITE_JPEG_QUALITY, 95)
    elif ext == ".png":
        params = (cv2.IMWRITE_PNG_COMPRESSION, 1)
    ok, buf = cv2.imencode(ext, img, params)
    if not ok:
        raise ValueError(f"cannot encode an image as {ext!r}")
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(buf.tobytes())
    os.replace(tmp, path)
    return path


def write_board_images(out_dir: str | Path, camera: Camera, board: BoardSpec, n: int = 15,
                       seed: int = 0, *, ext: str = ".png", progress: bool = False,
                       **render_kwargs) -> list[Path]:
    """Render ``n`` hand-held board photographs for ``camera`` into ``out_dir``.

    Files are ``<camera>_board_<k>.png`` (k = 00, 01, ...). Blur, exposure and lighting vary from
    photo to photo as they would by hand. Returns the paths in order.
    """
    from tqdm import tqdm

    rng = np.random.default_rng(seed)
    out_dir = Path(out_dir)
    poses = board_poses(camera, board, n, rng)
    paths = []
    for k, (R, t) in enumerate(tqdm(poses, desc=f"boards {camera.name}", disable=not progress,
                                    leave=False)):
        kw = {"blur": float(rng.uniform(0.4, 0.9))}
        kw.update(render_kwargs)
        img = render_board_image(camera, board, R, t, rng, **kw)
        paths.append(_write_image(out_dir / f"{camera.name}_board_{k:02d}{ext}", img))
    return paths


def survey_camera_board_pose(camera: Camera, R_tunnel_board: np.ndarray,
                             t_tunnel_board: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Compose the camera's tunnel pose with the board's: (R_cam_board, t_cam_board)."""
    R = camera.R_cam_tunnel @ np.asarray(R_tunnel_board, float)
    t = camera.R_cam_tunnel @ np.asarray(t_tunnel_board, float) + camera.t_cam_tunnel
    return R, t


def write_survey_image(path: str | Path, camera: Camera, board: BoardSpec,
                       R_tunnel_board: np.ndarray, t_tunnel_board: np.ndarray, seed: int = 0,
                       **render_kwargs) -> Path:
    """Render ``camera``'s photograph of the board at a surveyed tunnel pose to ``path``.

    The background is the dim inside of the working section. Raises ValueError if the sheet is
    not fully in view (a survey pose that does not suit this camera).
    """
    R, t = survey_camera_board_pose(camera, R_tunnel_board, t_tunnel_board)
    if not board_in_view(camera, board, R, t, margin=2.0):
        raise ValueError(f"the surveyed board is not fully in view of camera {camera.name!r}")
    rng = np.random.default_rng(seed)
    w, h = camera.image_size
    kw = {"background": _background_image(rng, (w, h), level=0.18), "blur": 0.5}
    kw.update(render_kwargs)
    img = render_board_image(camera, board, R, t, rng, **kw)
    return _write_image(Path(path), img)
