"""Camera calibration from chequerboard photographs (``fbtrack calibrate``).

Intrinsics (per camera): corners by ``cv2.findChessboardCornersSB`` (refined by
``cv2.cornerSubPix``), ``cv2.calibrateCameraExtended`` with the 5-term OpenCV distortion
(k1, k2, p1, p2, k3), automatic rejection of outlier photographs (the worst view whose RMS is far
above the median is dropped and the fit repeated, the reason recorded), the full 9 x 9 covariance
of (fx, fy, cx, cy, k1, k2, p1, p2, k3) from the calibration Jacobian (its diagonal agrees with
OpenCV's standard deviations), warnings when the boards cover too little of the image or show too
few orientations, and which distortion terms are poorly determined.

Extrinsics (per camera): the board at a surveyed pose in the tunnel, ``cv2.solvePnP`` (IPPE then
Levenberg-Marquardt) composed with the surveyed pose, and the pose covariance from the corner
detector's measured error at the photo's square size (:data:`CORNER_ERROR`) through the exact
likelihood over the board's tilt (a nearly face-on board's tilt/depth coupling), plus the
propagated intrinsics and survey uncertainty, in the convention of :mod:`fbtrack.io.calibration`
(``R = Exp(d_omega) @ R0``, ``t = t0 + d_t``).

Frames and names follow ``docs/conventions.md``; the board frame is documented in
:mod:`fbtrack.synth.boards` and ``docs/calibration.md``.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from fbtrack.board_spec import BoardSpec
from fbtrack.config import load_experiment
from fbtrack.errors import InputError
from fbtrack.geometry.camera import Camera
from fbtrack.geometry.rotation import rodrigues, rotation_vector

#: Names of the intrinsic parameters, in the order of :attr:`IntrinsicResult.cov`.
INTRINSIC_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
DIST_NAMES = ("k1", "k2", "p1", "p2", "k3")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")
MIN_VIEWS = 3

_CAL_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-14)


# ---------------------------------------------------------------------------------------------
# Corner detection
# ---------------------------------------------------------------------------------------------
def object_points(pattern: tuple[int, int], square: float) -> np.ndarray:
    """Board-frame inner corners (N, 3), m, in OpenCV's order (row by row, x fastest)."""
    nx, ny = pattern
    i, j = np.meshgrid(np.arange(nx), np.arange(ny))
    return np.stack([i.ravel(), j.ravel(), np.zeros(i.size)], axis=1) * float(square)


def _mean_grey(gray: np.ndarray, uv: np.ndarray, radius: int) -> float:
    h, w = gray.shape
    u, v = int(round(uv[0])), int(round(uv[1]))
    if not (0 <= u < w and 0 <= v < h):
        return float("nan")
    patch = gray[max(v - radius, 0):v + radius + 1, max(u - radius, 0):u + radius + 1]
    return float(patch.mean())


def canonical_corner_order(gray: np.ndarray, corners: np.ndarray,
                           pattern: tuple[int, int]) -> tuple[np.ndarray, bool]:
    """Reorder detected corners (N, 2) to the board frame of :mod:`fbtrack.synth.boards`.

    Two rules fix the order: the board frame is right-handed as seen on its printed face (image
    cross product of the x and y grid directions positive), and the square diagonally outside
    corner 0 is white. Returns the corners and whether the order is unambiguous (a pattern with
    ``nx + ny`` even is 180-degree symmetric and only the first rule applies).
    """
    nx, ny = pattern
    grid = np.asarray(corners, float).reshape(ny, nx, 2)

    def handed(g: np.ndarray) -> float:
        a = g[0, -1] - g[0, 0]
        b = g[-1, 0] - g[0, 0]
        return float(a[0] * b[1] - a[1] * b[0])

    if handed(grid) < 0:
        grid = grid[:, ::-1]  # mirror the columns: the other handedness
    if (nx + ny) % 2 == 0:
        return grid.reshape(-1, 2), False
    step = 0.5 * float(np.linalg.norm(grid[0, 1] - grid[0, 0]) + np.linalg.norm(
        grid[1, 0] - grid[0, 0]))
    radius = max(1, int(step / 6))

    def outside(g: np.ndarray) -> np.ndarray:
        return g[0, 0] + 0.5 * ((g[0, 0] - g[0, 1]) + (g[0, 0] - g[1, 0]))

    here = _mean_grey(gray, outside(grid), radius)
    there = _mean_grey(gray, outside(grid[::-1, ::-1]), radius)
    if np.isfinite(here) and np.isfinite(there) and there > here:
        grid = grid[::-1, ::-1]
    return grid.reshape(-1, 2), True


def _detect_sb(gray: np.ndarray, pattern: tuple[int, int]) -> np.ndarray | None:
    """SB corners (N, 2) at about pixel accuracy, trying the cheap searches first.

    On a half-size copy of a large image (> 2000 px wide) first: 5x faster than at full size and,
    after ``cornerSubPix`` at full size, exactly as accurate (measured on the twin's boards). Then
    at full size: plain, with histogram normalisation, exhaustive, and exhaustive with
    ``CALIB_CB_ACCURACY``. Neither normalisation nor ``CALIB_CB_ACCURACY`` is the default: each
    misses boards that plain SB finds, and ACCURACY is 5x slower and less accurate than
    ``cornerSubPix`` refinement on the twin's boards.
    """
    norm, exh = cv2.CALIB_CB_NORMALIZE_IMAGE, cv2.CALIB_CB_EXHAUSTIVE
    if max(gray.shape) > 2000:
        small = cv2.resize(gray, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
        for flags in (0, norm):
            ok, c = cv2.findChessboardCornersSB(small, pattern, flags=flags)
            if ok and c is not None:
                return (c.reshape(-1, 2).astype(np.float64) + 0.5) * 2.0 - 0.5
    for flags in (0, norm, exh, exh | norm | cv2.CALIB_CB_ACCURACY):
        ok, c = cv2.findChessboardCornersSB(gray, pattern, flags=flags)
        if ok and c is not None:
            return c.reshape(-1, 2).astype(np.float64)
    return None


def find_board(gray: np.ndarray, pattern: tuple[int, int], *,
               refine: bool = True) -> np.ndarray | None:
    """Inner corners (N, 2) of a chequerboard in a grey image (distorted px), or None.

    ``findChessboardCornersSB`` (see :func:`_detect_sb`), put in the board frame's order
    (:func:`canonical_corner_order`), then refined with ``cornerSubPix`` over a window of a third
    of a square (on the twin's boards: 0.03 px RMS against truth, vs 0.05-0.1 px for SB alone).
    """
    c = _detect_sb(gray, pattern)
    if c is None:
        return None
    c, _ = canonical_corner_order(gray, c, pattern)
    if refine:
        nx, ny = pattern
        g = c.reshape(ny, nx, 2)
        step = min(np.linalg.norm(np.diff(g, axis=1), axis=2).min(),
                   np.linalg.norm(np.diff(g, axis=0), axis=2).min())
        c = _refine(gray, c, step)
    return c


#: Fewest ChArUco corners a photograph must show to be used (a pose needs several, spread out).
MIN_CHARUCO_CORNERS = 8
_CHARUCO_CACHE: dict[BoardSpec, Any] = {}


def board_object_points(board: BoardSpec, ids: np.ndarray | None = None) -> np.ndarray:
    """Board-frame inner corners (N, 3), m: all of them in OpenCV's order, or those ``ids``
    (indices into that order: a ChArUco corner's id is its index)."""
    obj = object_points(board.inner_corners, board.square)
    return obj if ids is None else obj[np.asarray(ids, int).reshape(-1)]


def charuco_board(board: BoardSpec) -> Any:
    """The ``cv2.aruco.CharucoBoard`` of a ChArUco :class:`BoardSpec` (cached).

    OpenCV's board frame has its origin at the outer corner of the first (black) square, x along
    the columns, y along the rows (down the printed sheet), so fbtrack's board frame (origin at
    the first inner corner, see :mod:`fbtrack.synth.boards`) is OpenCV's shifted by one square:
    ChArUco corner id ``k`` is fbtrack's inner corner ``k``.
    """
    if board in _CHARUCO_CACHE:
        return _CHARUCO_CACHE[board]
    if not board.is_charuco:
        raise ValueError(f"not a charuco board: {board}")
    code = getattr(cv2.aruco, str(board.dictionary), None)
    if code is None:
        raise InputError(f"{board.dictionary!r} is not an OpenCV aruco dictionary")
    dictionary = cv2.aruco.getPredefinedDictionary(code)
    n_markers = (board.columns * board.rows) // 2
    if n_markers > dictionary.bytesList.shape[0]:
        raise InputError(f"a {board.columns}x{board.rows} charuco board needs {n_markers} "
                         f"markers but {board.dictionary} has {dictionary.bytesList.shape[0]}")
    cb = cv2.aruco.CharucoBoard((board.columns, board.rows), float(board.square),
                                float(board.marker), dictionary)
    _CHARUCO_CACHE[board] = cb
    return cb


def _refine(gray: np.ndarray, c: np.ndarray, step: float) -> np.ndarray:
    """``cornerSubPix`` over a window of a third of a square (``step`` px), keeping the input
    corner where the refinement left its window (a glare spot, a crease)."""
    half = int(np.clip(step / 3.0, 2, 10))
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 60, 1e-4)
    refined = cv2.cornerSubPix(gray, c.astype(np.float32).reshape(-1, 1, 2), (half, half),
                               (-1, -1), crit).reshape(-1, 2).astype(np.float64)
    moved = np.linalg.norm(refined - c, axis=1) > half
    refined[moved] = c[moved]
    return refined


def _detect_charuco(gray: np.ndarray, board: BoardSpec) -> tuple[np.ndarray, np.ndarray] | None:
    """ChArUco corners (M, 2) px and their ids (M,) by ``cv2.aruco.CharucoDetector`` (which
    refines them itself, with a window that keeps clear of the markers; markers down to a
    perimeter of 1 % of the image's larger side are looked for: a chessboard-style
    ``cornerSubPix`` over a third of a square reaches the markers' edges and is 5-10x worse on
    the twin's boards, 0.4-0.8 px against 0.06-0.1 px RMS); None when fewer than
    :data:`MIN_CHARUCO_CORNERS` corners are found."""
    params = cv2.aruco.DetectorParameters()
    # Small markers (a survey board metres away): OpenCV's default minimum marker perimeter,
    # 3 % of the image's larger side, drops markers under ~10 px at half resolution.
    params.minMarkerPerimeterRate = 0.01
    detector = cv2.aruco.CharucoDetector(charuco_board(board), detectorParams=params)
    corners, ids, _, _ = detector.detectBoard(gray)
    if corners is None or ids is None or len(ids) < MIN_CHARUCO_CORNERS:
        return None
    c = corners.reshape(-1, 2).astype(np.float64)
    ids = ids.reshape(-1).astype(int)
    order = np.argsort(ids)
    return c[order], ids[order]


def detect_board(gray: np.ndarray, board: BoardSpec, *, refine: bool = True
                 ) -> tuple[np.ndarray, np.ndarray] | None:
    """A board's corners (M, 2) (distorted px) and their ids (M,) (indices into
    :func:`board_object_points`), or None if it is not found.

    A chessboard is found whole (ids ``0 .. N-1``, :func:`find_board`; ``refine``: its
    ``cornerSubPix``); a ChArUco board may be partly hidden (:func:`_detect_charuco`, refined by
    OpenCV's detector whatever ``refine``).
    """
    if board.is_charuco:
        return _detect_charuco(gray, board)
    c = find_board(gray, board.inner_corners, refine=refine)
    return None if c is None else (c, np.arange(len(c)))


def _read_grey(path: Path) -> np.ndarray:
    if not path.is_file():
        raise InputError("image not found", path)
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise InputError("cannot read image (not an image file, or corrupt)", path)
    return img


def _suggest_pattern(gray: np.ndarray, pattern: tuple[int, int]) -> tuple[int, int] | None:
    """The inner-corner count the board in this image really has, among the usual mistakes."""
    nx, ny = pattern
    candidates = [(nx - 1, ny - 1), (nx + 1, ny + 1), (nx - 1, ny), (nx, ny - 1), (nx + 1, ny),
                  (nx, ny + 1), (nx - 2, ny - 2)]
    small = gray
    scale = 1600.0 / max(gray.shape)
    if scale < 1.0:  # a quick look is enough to name the size
        small = cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    for cand in candidates:
        if min(cand) < 2 or cand == (ny, nx):
            continue
        ok, _ = cv2.findChessboardCornersSB(small, cand, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
        if ok:
            return cand
    return None


def _wrong_pattern_message(pattern: tuple[int, int], hint: tuple[int, int] | None,
                           which: str) -> str:
    tip = (f"the first image shows a {hint[0]}x{hint[1]} board: use --board {hint[0]}x"
           f"{hint[1]} (or calibration.board columns = {hint[0] + 1}, rows = {hint[1] + 1})"
           if hint is not None else
           "check the board size: --board counts INNER corners (10 x 7 squares -> 9x6)")
    any_of = "any of the first 3" if which == "first 3" else f"any of the {which}"
    return (f"chessboard with {pattern[0]}x{pattern[1]} inner corners not found in {any_of} "
            f"images; {tip}")


# ---------------------------------------------------------------------------------------------
# Results
# ---------------------------------------------------------------------------------------------
@dataclass
class BoardView:
    """One board photograph: where its corners were found and how well the model explains them.

    ``corners`` (N, 2) distorted px or None if no board was found, ``ids`` (N,) their indices
    into :func:`board_object_points` (all of them for a chessboard, those seen of a ChArUco);
    ``residuals`` (N, 2) detected minus reprojected, px; ``rvec``/``tvec`` the board pose in the
    camera frame (rad, m); ``rms`` the RMS reprojection distance, px; ``used`` False when
    rejected, with ``reason``.
    """

    path: Path
    corners: np.ndarray | None
    used: bool = False
    reason: str | None = None
    rms: float = float("nan")
    residuals: np.ndarray | None = None
    rvec: np.ndarray | None = None
    tvec: np.ndarray | None = None
    ids: np.ndarray | None = None

    @property
    def found(self) -> bool:
        return self.corners is not None


@dataclass
class IntrinsicResult:
    """Intrinsic calibration of one camera.

    Attributes
    ----------
    K: (3, 3) px. dist: (5,) (k1, k2, p1, p2, k3). rms: overall RMS reprojection distance, px.
    image_size: (width, height) px. pattern: inner corners (nx, ny). square: m.
    sd: 1-sigma of each of :data:`INTRINSIC_NAMES` (OpenCV's ``stdDeviationsIntrinsics``).
    cov: (9, 9) covariance of (fx, fy, cx, cy, k1, k2, p1, p2, k3) from the Jacobian.
    sigma_px: corner noise estimated from the residuals (per coordinate), px.
    views: every photograph, used or not. warnings: human-readable problems.
    distortion: per distortion term, its value, sd, relative sd, effect and 1-sigma effect at the
        farthest image corner (px), and whether it is poorly determined; plus ``joint_sd_px``.
    coverage: fraction of the image covered by the used boards.
    board: the board photographed (pattern, squares, ChArUco's markers).
    """

    K: np.ndarray
    dist: np.ndarray
    rms: float
    image_size: tuple[int, int]
    pattern: tuple[int, int]
    square: float
    sd: dict[str, float]
    cov: np.ndarray
    sigma_px: float
    views: list[BoardView]
    warnings: list[str] = field(default_factory=list)
    distortion: dict[str, Any] = field(default_factory=dict)
    coverage: float = float("nan")
    board: BoardSpec | None = None

    @property
    def used_views(self) -> list[BoardView]:
        return [v for v in self.views if v.used]

    @property
    def rejected(self) -> list[dict[str, str]]:
        """Photographs not used, with the reason."""
        return [{"image": str(v.path), "reason": str(v.reason)} for v in self.views if not v.used]

    @property
    def per_image(self) -> list[dict[str, Any]]:
        """Per photograph: its RMS reprojection error (px; NaN if no board) and whether used."""
        return [{"image": str(v.path), "rms": _finite_or_none(v.rms), "used": v.used,
                 "found": v.found} for v in self.views]

    def camera(self, name: str, R_cam_tunnel: np.ndarray | None = None,
               t_cam_tunnel: np.ndarray | None = None, fps: float = 30.0) -> Camera:
        """A :class:`Camera` with these intrinsics (identity pose unless given)."""
        return Camera(name, self.K.copy(), self.dist.copy(),
                      np.eye(3) if R_cam_tunnel is None else np.asarray(R_cam_tunnel, float),
                      np.zeros(3) if t_cam_tunnel is None else np.asarray(t_cam_tunnel, float),
                      tuple(self.image_size), fps)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (the ``--images`` output and the calibration file's diagnostics)."""
        return {
            "image_size": list(self.image_size),
            "pattern": list(self.pattern),
            "square": self.square,
            "board": self.board.describe() if self.board is not None else None,
            "K": self.K.tolist(),
            "dist": self.dist.tolist(),
            "rms": self.rms,
            "sigma_px": self.sigma_px,
            "intrinsics_sd": dict(self.sd),
            "intrinsics_cov": self.cov.tolist(),
            "intrinsics_cov_names": list(INTRINSIC_NAMES),
            "coverage": self.coverage,
            "distortion": self.distortion,
            "per_image": self.per_image,
            "rejected": self.rejected,
            "warnings": list(self.warnings),
        }


def _finite_or_none(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


# ---------------------------------------------------------------------------------------------
# Intrinsics
# ---------------------------------------------------------------------------------------------
def _residuals(obj: np.ndarray, img: np.ndarray, rvec: np.ndarray, tvec: np.ndarray,
               K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    return img - proj.reshape(-1, 2)


def intrinsics_covariance(obj: np.ndarray, views: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
                          K: np.ndarray, dist: np.ndarray) -> tuple[np.ndarray, float]:
    """Covariance (9, 9) of (fx, fy, cx, cy, k1, k2, p1, p2, k3) and the corner noise sigma (px).

    ``views``: per view (corners (N, 2), rvec (3,), tvec (3,)), optionally with a fourth item, the
    view's own board points (N, 3) (a partly seen ChArUco board; else ``obj``). Gauss-Newton
    covariance
    ``sigma^2 (J^T J)^-1`` of the joint fit, with the 6 pose parameters of each view eliminated by
    the Schur complement; ``sigma^2 = sum(r^2) / (2 N_total - n_parameters)``.
    """
    S = np.zeros((9, 9))
    ssr, n_obs = 0.0, 0
    for view in views:
        img, rvec, tvec = view[:3]
        pts = view[3] if len(view) > 3 else obj
        proj, jac = cv2.projectPoints(pts, rvec, tvec, K, dist)
        r = img - proj.reshape(-1, 2)
        ssr += float(np.sum(r * r))
        n_obs += r.size
        Jp, Ji = jac[:, :6], jac[:, 6:15]
        A, B, C = Ji.T @ Ji, Ji.T @ Jp, Jp.T @ Jp
        S += A - B @ np.linalg.solve(C, B.T)
    dof = n_obs - 9 - 6 * len(views)
    sigma2 = ssr / max(dof, 1)
    return sigma2 * np.linalg.inv(S), float(np.sqrt(sigma2))


def _coverage(views: list[BoardView], image_size: tuple[int, int], cells: int = 64
              ) -> tuple[float, list[str]]:
    """Fraction of the image inside the boards' corner hulls, and the image corners no board
    reaches (within 15 % of the width and height)."""
    w, h = image_size
    gh = max(1, int(round(cells * h / w)))
    mask = np.zeros((gh, cells), np.uint8)
    pts_all = []
    for v in views:
        hull = cv2.convexHull((v.corners * [cells / w, gh / h]).astype(np.float32))
        cv2.fillConvexPoly(mask, np.round(hull).astype(np.int32).reshape(-1, 2), 1)
        pts_all.append(v.corners)
    pts = np.concatenate(pts_all)
    missing = []
    for name, (cu, cv_) in {"top-left": (0, 0), "top-right": (w, 0), "bottom-left": (0, h),
                            "bottom-right": (w, h)}.items():
        near = (np.abs(pts[:, 0] - cu) < 0.15 * w) & (np.abs(pts[:, 1] - cv_) < 0.15 * h)
        if not near.any():
            missing.append(name)
    return float(mask.mean()), missing


def _orientations(views: list[BoardView]) -> tuple[int, int, float]:
    """Number of views tilted > 15 deg, number of distinct orientations (normals > 10 deg apart),
    and the spread of the tilt axes (deg, 0 when all tilts are about one axis)."""
    normals = np.array([rodrigues(v.rvec)[:, 2] for v in views])
    tilts = np.degrees(np.arccos(np.clip(np.abs(normals[:, 2]), 0.0, 1.0)))
    clusters: list[np.ndarray] = []
    for n in normals:
        if all(np.degrees(np.arccos(np.clip(n @ c, -1.0, 1.0))) > 10.0 for c in clusters):
            clusters.append(n)
    tilted = tilts > 15.0
    spread = 0.0
    if tilted.sum() >= 2:
        # Tilt axis direction (mod 180 deg): doubled angles so that opposite axes coincide.
        ang = 2.0 * np.arctan2(normals[tilted, 1], normals[tilted, 0])
        resultant = np.hypot(np.cos(ang).mean(), np.sin(ang).mean())
        spread = float(np.degrees(np.sqrt(max(-2.0 * np.log(max(resultant, 1e-12)), 0.0))) / 2)
    return int(tilted.sum()), len(clusters), spread


def _distortion_report(K: np.ndarray, dist: np.ndarray, cov: np.ndarray,
                       image_size: tuple[int, int]) -> tuple[dict[str, Any], list[str]]:
    """Each distortion term's value, sd and pixel effect at the image corner farthest from the
    principal point. A term is poorly determined when its sd exceeds half its value while that
    sd alone moves the image corner by more than 0.2 px (consider fixing it); the joint 1-sigma
    of all five at the corner is ``joint_sd_px``, warned about above 0.5 px."""
    w, h = image_size
    corners = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], float)
    far = corners[np.argmax(np.linalg.norm(corners - K[:2, 2], axis=1))]
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    xn = cv2.undistortPoints(far.reshape(1, 1, 2), K, dist, None, None, None, crit).reshape(2)
    _, jac = cv2.projectPoints(np.array([[xn[0], xn[1], 1.0]]), np.zeros(3), np.zeros(3), K,
                               dist)
    Jd = jac[:, 10:15]  # d(u, v)/d(k1, k2, p1, p2, k3) at the far corner
    cov_d = cov[4:9, 4:9]
    report: dict[str, Any] = {"corner_px": far.tolist()}
    warnings = []
    for k, name in enumerate(DIST_NAMES):
        value = float(dist[k])
        sd = float(np.sqrt(max(cov_d[k, k], 0.0)))
        effect = float(np.linalg.norm(Jd[:, k]) * abs(value))
        effect_sd = float(np.linalg.norm(Jd[:, k]) * sd)
        rel = sd / abs(value) if value != 0 else float("inf")
        poor = rel > 0.5 and effect_sd > 0.2
        report[name] = {"value": value, "sd": sd, "rel_sd": _finite_or_none(rel),
                        "corner_effect_px": effect, "corner_sd_px": effect_sd,
                        "poorly_determined": bool(poor)}
        if poor:
            warnings.append(
                f"distortion term {name} is poorly determined: {value:+.4g} +- {sd:.2g} "
                f"(1 sigma moves the image corner by {effect_sd:.2f} px on its own; consider "
                "fixing it)")
    joint = Jd @ cov_d @ Jd.T
    report["joint_sd_px"] = float(np.sqrt(max(np.linalg.eigvalsh(joint).max(), 0.0)))
    if report["joint_sd_px"] > 0.5:
        warnings.append(
            f"the lens distortion at the image corner is known only to "
            f"{report['joint_sd_px']:.2f} px (1 sigma): add boards nearer the corners")
    return report, warnings


def calibrate_intrinsics(images: list[Path] | list[str], pattern: tuple[int, int] = (9, 6),
                         square: float = 0.025, image_size: tuple[int, int] | None = None, *,
                         refine: bool = True, reject_factor: float = 3.0,
                         reject_floor_px: float = 0.3, progress: bool = False,
                         label: str = "", board: BoardSpec | None = None) -> IntrinsicResult:
    """Intrinsics of one camera from photographs of a chequerboard (or a ChArUco board).

    Parameters
    ----------
    images: the photographs (any format OpenCV reads); all must have the same size.
    pattern: inner corners (per row, per column), e.g. (9, 6) for a 10 x 7-square board.
    square: square side, m.
    image_size: (width, height) px the images must have (default: that of the first one).
    refine: refine SB's corners with ``cornerSubPix``.
    reject_factor, reject_floor_px: a view is rejected when its RMS exceeds
        ``max(reject_factor * median RMS, reject_floor_px)``; the worst is dropped and the fit
        repeated until none exceeds it (at least 3 views are kept).
    progress: a progress bar on stderr. label: its name (the camera).
    board: the board (a ChArUco board included); given, it replaces ``pattern`` and ``square``.

    Raises InputError (naming the file or folder) for missing or unreadable images, images of
    different sizes, a board not found in any image (with the pattern tried and a suggestion), or
    found in fewer than 3.
    """
    from tqdm import tqdm

    paths = [Path(p) for p in images]
    if not paths:
        raise InputError("no board images given")
    if board is None:
        pattern = (int(pattern[0]), int(pattern[1]))
        board = BoardSpec(pattern[0] + 1, pattern[1] + 1, float(square))
    pattern, square = board.inner_corners, board.square
    if min(pattern) < 2 or square <= 0:
        raise InputError(f"invalid board: pattern {pattern} inner corners, square {square} m")
    folder = paths[0].parent if len({p.parent for p in paths}) == 1 else Path(
        os.path.commonpath([str(p) for p in paths]))
    views: list[BoardView] = []
    first_gray = None
    size = tuple(image_size) if image_size is not None else None
    for p in tqdm(paths, desc=f"corners {label}".strip(), disable=not progress, leave=False):
        gray = _read_grey(p)
        this = (gray.shape[1], gray.shape[0])
        if size is None:
            size = this
        elif this != size:
            raise InputError(f"image is {this[0]}x{this[1]} px but the calibration expects "
                             f"{size[0]}x{size[1]} px (all board photos must come from one "
                             "camera at one resolution)", p)
        if first_gray is None:
            first_gray = gray
        found_board = detect_board(gray, board, refine=refine)
        corners, ids = found_board if found_board is not None else (None, None)
        views.append(BoardView(p, corners, ids=ids, reason=None if corners is not None else
                               f"no {pattern[0]}x{pattern[1]} {board.pattern} found"))
        if (len(views) == 3 and not any(v.found for v in views) and len(paths) > 3
                and not board.is_charuco):
            # Three misses in a row: if the first photo shows another board size, say so now
            # rather than after searching every photo exhaustively.
            hint = _suggest_pattern(first_gray, pattern)
            if hint is not None:
                raise InputError(_wrong_pattern_message(pattern, hint, "first 3"), folder)
    found = [v for v in views if v.found]
    if not found and board.is_charuco:
        raise InputError(f"{board.describe()} not found in any of the {len(views)} images "
                         "(check the board's columns x rows, its dictionary and marker size)",
                         folder)
    if not found:
        hint = _suggest_pattern(first_gray, pattern)
        raise InputError(_wrong_pattern_message(pattern, hint, f"{len(views)}"), folder)
    if len(found) < MIN_VIEWS:
        raise InputError(f"board found in only {len(found)} of {len(views)} images (need at "
                         f"least {MIN_VIEWS}); take more photos with the whole board in view",
                         folder)

    obj = object_points(pattern, square).astype(np.float64)
    active = list(found)
    while True:
        rms, K, dist, rvecs, tvecs, std_i, _, _ = cv2.calibrateCameraExtended(
            [obj[v.ids].astype(np.float32) for v in active],
            [v.corners.astype(np.float32).reshape(-1, 1, 2) for v in active],
            size, None, None, flags=0, criteria=_CAL_CRITERIA)
        dist = np.asarray(dist, float).reshape(-1)[:5]
        for v, rv, tv in zip(active, rvecs, tvecs, strict=True):
            v.rvec, v.tvec = np.asarray(rv, float).reshape(3), np.asarray(tv, float).reshape(3)
            v.residuals = _residuals(obj[v.ids], v.corners, v.rvec, v.tvec, K, dist)
            v.rms = float(np.sqrt(np.mean(np.sum(v.residuals ** 2, axis=1))))
        rms_all = np.array([v.rms for v in active])
        median = float(np.median(rms_all))
        limit = max(reject_factor * median, reject_floor_px)
        worst = int(np.argmax(rms_all))
        if rms_all[worst] > limit and len(active) > MIN_VIEWS:
            bad = active.pop(worst)
            bad.reason = (f"reprojection RMS {bad.rms:.2f} px > {limit:.2f} px "
                          f"({reject_factor:g} x median {median:.2f} px)")
            bad.used = False
            continue
        break
    for v in active:
        v.used, v.reason = True, None
    # Views rejected earlier: report their RMS under the final model.
    for v in found:
        if not v.used:
            ok, rv, tv = cv2.solvePnP(obj[v.ids], v.corners, K, dist)
            if ok:
                v.rvec, v.tvec = rv.reshape(3), tv.reshape(3)
                v.residuals = _residuals(obj[v.ids], v.corners, v.rvec, v.tvec, K, dist)
                v.rms = float(np.sqrt(np.mean(np.sum(v.residuals ** 2, axis=1))))

    K = np.asarray(K, float)
    cov, sigma = intrinsics_covariance(obj, [(v.corners, v.rvec, v.tvec, obj[v.ids])
                                             for v in active], K, dist)
    std_i = np.asarray(std_i, float).reshape(-1)
    sd = {name: float(std_i[k]) for k, name in enumerate(INTRINSIC_NAMES)}

    warnings: list[str] = []
    n_rej = sum(1 for v in found if not v.used)
    if n_rej:
        warnings.append(f"{n_rej} outlier image(s) rejected (see 'rejected')")
    n_missing = len(views) - len(found)
    if n_missing:
        warnings.append(f"no board found in {n_missing} of {len(views)} images")
    coverage, uncovered = _coverage(active, size)
    if coverage < 0.5:
        warnings.append(f"the boards cover only {100 * coverage:.0f} % of the image: distortion "
                        "towards the edges is extrapolated; add photos near the edges")
    if uncovered:
        warnings.append("no board near the " + ", ".join(uncovered) + " corner(s) of the image; "
                        "distortion there is extrapolated")
    n_tilted, n_orient, spread = _orientations(active)
    if n_tilted < 3 or n_orient < 3:
        warnings.append(f"too few board orientations ({n_tilted} views tilted > 15 deg, "
                        f"{n_orient} distinct): focal length and principal point are poorly "
                        "separated; tilt the board up to ~40 deg about different axes")
    elif spread < 15.0:
        warnings.append(f"all tilts are about nearly one axis (spread {spread:.0f} deg): tilt "
                        "the board about different axes")
    distortion, dist_warn = _distortion_report(K, dist, cov, size)
    warnings += dist_warn
    if rms > 1.0:
        warnings.append(f"overall RMS {rms:.2f} px is high for a chequerboard: check focus, "
                        "motion blur and board flatness")
    return IntrinsicResult(K=K, dist=dist, rms=float(rms), image_size=(int(size[0]), int(size[1])),
                           pattern=pattern, square=float(square), sd=sd, cov=cov, sigma_px=sigma,
                           views=views, warnings=warnings, distortion=distortion,
                           coverage=coverage, board=board)


# ---------------------------------------------------------------------------------------------
# Extrinsics
# ---------------------------------------------------------------------------------------------
@dataclass
class ExtrinsicResult:
    """A camera's pose in the tunnel from one photograph of the board at a surveyed pose.

    ``R_cam_tunnel`` (3, 3), ``t_cam_tunnel`` (3,) m; ``pose_cov`` (6, 6) covariance of
    (d_omega (rad, camera frame), d_t (m)) with ``R = Exp(d_omega) @ R0``, ``t = t0 + d_t``, the
    sum of ``pose_cov_parts`` (``corners``: PnP from the corner noise; ``intrinsics``: the
    intrinsics' uncertainty; ``survey``: the board's survey). ``R_cam_board``/``t_cam_board``: the
    pose (the likelihood's mean, see :func:`extrinsics_from_corners`); ``corners``,
    ``residuals`` (N, 2) px (of the least-squares fit) and their ``ids``; ``rms`` px;
    ``sigma_px`` the corners' RMS 1-sigma used; ``information`` how the corners' part was made
    and whether the placement is nearly singular (:func:`_information`).

    From several survey photos (:func:`extrinsics_from_images`): the joint fit, ``photos`` each
    photo's own result, ``spread`` how far apart they are (see there); ``R_cam_board``,
    ``t_cam_board``, ``corners``, ``residuals`` and ``image`` are then the first photo's.
    """

    R_cam_tunnel: np.ndarray
    t_cam_tunnel: np.ndarray
    pose_cov: np.ndarray
    R_cam_board: np.ndarray
    t_cam_board: np.ndarray
    corners: np.ndarray
    residuals: np.ndarray
    rms: float
    sigma_px: float
    image: Path
    image_size: tuple[int, int]
    pose_cov_parts: dict[str, np.ndarray] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    ids: np.ndarray | None = None
    photos: list[ExtrinsicResult] = field(default_factory=list)
    spread: dict[str, Any] = field(default_factory=dict)
    information: dict[str, Any] = field(default_factory=dict)

    @property
    def centre(self) -> np.ndarray:
        """Camera centre in the tunnel frame (3,), m."""
        return -self.R_cam_tunnel.T @ self.t_cam_tunnel

    @property
    def centre_cov(self) -> np.ndarray:
        """Covariance (3, 3) of the camera centre, m^2 (first order in the pose perturbation)."""
        R0, t0 = self.R_cam_tunnel, self.t_cam_tunnel
        tx = np.array([[0, -t0[2], t0[1]], [t0[2], 0, -t0[0]], [-t0[1], t0[0], 0]])
        J = np.hstack([-R0.T @ tx, -R0.T])
        return J @ self.pose_cov @ J.T

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (``survey`` in the calibration file)."""
        out = {
            "image": str(self.image),
            "rms": self.rms,
            "sigma_px": self.sigma_px,
            "n_corners": int(len(self.corners)),
            "R_cam_board": self.R_cam_board.tolist(),
            "t_cam_board": self.t_cam_board.tolist(),
            "centre_sd": np.sqrt(np.diag(self.centre_cov)).tolist(),
            "rotation_sd_deg": np.degrees(np.sqrt(np.diag(self.pose_cov)[:3])).tolist(),
            "pose_cov_parts": {k: v.tolist() for k, v in self.pose_cov_parts.items()},
            "warnings": list(self.warnings),
            "n_photos": max(1, len(self.photos)),
            "information": dict(self.information),
        }
        if self.photos:
            out["photos"] = [{"image": str(p.image), "rms": p.rms, "n_corners": len(p.corners),
                              "centre": p.centre.tolist(),
                              "centre_sd": np.sqrt(np.diag(p.centre_cov)).tolist()}
                             for p in self.photos]
            out["spread"] = dict(self.spread)
        return out


def _compose(rvec_cb: np.ndarray, t_cb: np.ndarray, R_tb: np.ndarray,
             t_tb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R_cam_tunnel, t_cam_tunnel) from the board's pose in the camera and in the tunnel."""
    R = rodrigues(rvec_cb) @ R_tb.T
    return R, np.asarray(t_cb, float) - R @ t_tb


def _as3(value: float | np.ndarray, label: str) -> np.ndarray:
    try:
        arr = np.asarray(value, float)
    except (TypeError, ValueError):
        raise InputError(f"{label} must be a number or 3 numbers, got {value!r}") from None
    arr = np.full(3, float(arr)) if arr.ndim == 0 else arr.reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise InputError(f"{label} must be a non-negative number or 3 of them, got {value!r}")
    return arr


# ---------------------------------------------------------------------------------------------
# The surveyed pose's covariance: the corner detector's error, and the planar target's geometry
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CornerErrorModel:
    """The corner detector's error as it is at a given square size (px), per image coordinate.

    A detected corner k is off its true position by ``e_k = b_k + n_k`` (px, per coordinate u
    and v alike, u and v independent):

    * ``sd(s) = floor_px + small_px * s ** -small_power`` is the total 1-sigma at a square of
      ``s`` px (the local square size round the corner in the photo);
    * a part ``common(s) = min(0.5, common_rho * (common_ref_px / s) ** common_power)`` of its
      variance is common to every corner of the board (one shift of the whole board), the rest
      is per corner;
    * a part ``noise_fraction ** 2`` of the variance is sensor noise, new in every photo; the
      rest is the detector's **bias** (``cornerSubPix`` on a few pixels of a blurred, sampled
      saddle: a function of the corner's sub-pixel phase and local perspective), the same in
      every photo of the board at one pose, so several photos at one pose average only the noise.

    How the constants were measured (``experiments/survey_pose_mc``, ``run.py --corners``):
    boards of :mod:`fbtrack.synth.boards` rendered through the twin's front camera at half
    (1344 x 760) and full (2688 x 1520) resolution, 200 + 120 poses with squares of 6-64 px
    (log-uniform), tilted 0-45 deg, anywhere in the middle 60 % of the image, defocus 0.4-0.9 px,
    the twin's read and shot noise, on the dim section background; corners by :func:`find_board`
    (``findChessboardCornersSB`` + ``cornerSubPix``) against the true projections. RMS error per
    coordinate in bands of square size (half / full resolution): 6-9 px 0.071 / 0.067,
    9-14 px 0.044 / 0.043, 14-22 px 0.033 / 0.033, 22-35 px 0.028 / 0.027, 35-65 px
    0.025 / 0.022 (``sd`` gives 0.073, 0.047, 0.034, 0.027, 0.024: the error depends on the
    square in pixels, not on the resolution). The board's mean error per photo is 0.020 px RMS
    at 6-9 px where independent corners would give 0.009 (a common part of ~7 % of the
    variance), 0.011 at 9-14 px (~5 %), 0.006 at 14-22 px (~2 %); the correlation of two
    distinct corners does not fall with their distance over the board (1-10 squares), so it is
    one common shift, not a field of neighbouring corners. Photos re-rendered at one pose (top
    camera, flat board on the screen, 6.7 and 10.7 px squares) differ by 0.026 and 0.017 px RMS
    where the total error is 0.066 and 0.054 px: sensor noise is ~12 % of the variance, the bias
    ~88 %. A photo whose residuals are larger than this model predicts (a real lens, a worse
    print) scales the model up (see :func:`survey_corner_covariance`), never down.

    ChArUco corners (``cv2.aruco.CharucoDetector``) were not measured by this study; their RMS
    on the twin's boards is 0.06-0.1 px against the chessboard's 0.03-0.04 px
    (``docs/calibration.md``), so their model is the chessboard's doubled.
    """

    floor_px: float = 0.022
    small_px: float = 1.5
    small_power: float = 1.7
    common_rho: float = 0.07
    common_ref_px: float = 7.5
    common_power: float = 1.5
    noise_fraction: float = 0.35

    def sd(self, square_px: np.ndarray | float) -> np.ndarray:
        """Total 1-sigma per coordinate (px) at squares of ``square_px`` px (any shape)."""
        s = np.maximum(np.asarray(square_px, float), 1.0)
        return self.floor_px + self.small_px * s ** -self.small_power

    def common(self, square_px: float) -> float:
        """Fraction of the variance common to every corner of a board of ``square_px`` px."""
        s = max(float(square_px), 1.0)
        return float(min(0.5, self.common_rho * (self.common_ref_px / s) ** self.common_power))

    def scaled(self, factor: float) -> CornerErrorModel:
        """The same model with every sd multiplied by ``factor``."""
        return CornerErrorModel(self.floor_px * factor, self.small_px * factor, self.small_power,
                                self.common_rho, self.common_ref_px, self.common_power,
                                self.noise_fraction)


#: The corner detector's error per board pattern (see :class:`CornerErrorModel` for how it was
#: measured): the one place the survey covariance takes it from.
CORNER_ERROR: dict[str, CornerErrorModel] = {
    "chessboard": CornerErrorModel(),
    "charuco": CornerErrorModel().scaled(2.0),
}


def local_square_px(corners: np.ndarray, ids: np.ndarray, board: BoardSpec) -> np.ndarray:
    """Each detected corner's local square size (N,), px: the mean distance to its detected grid
    neighbours (``corners`` (N, 2) px, ``ids`` (N,) into :func:`board_object_points`)."""
    nx, _ = board.inner_corners
    ids = np.asarray(ids, int).reshape(-1)
    where = {int(k): n for n, k in enumerate(ids)}
    out = np.full(len(ids), np.nan)
    for n, k in enumerate(ids):
        i = k % nx
        d = [np.linalg.norm(corners[n] - corners[where[m]])
             for m, ok in ((k - 1, i > 0), (k + 1, i < nx - 1), (k - nx, True), (k + nx, True))
             if ok and m in where]
        if d:
            out[n] = float(np.mean(d))
    fill = np.nanmedian(out) if np.any(np.isfinite(out)) else 10.0
    return np.where(np.isfinite(out), out, fill)


def survey_corner_covariance(model: CornerErrorModel, square_px: np.ndarray, ids: np.ndarray,
                             photo: np.ndarray, pose_group: np.ndarray) -> np.ndarray:
    """Covariance (2N, 2N) px^2 of N detected corners' errors, in the order of a flattened
    (N, 2) residual array (u0, v0, u1, v1, ...), by :class:`CornerErrorModel`.

    ``square_px`` (N,) each corner's local square (px), ``ids`` (N,) its board corner,
    ``photo`` (N,) which photo it is from, ``pose_group`` (N,) which board pose that photo
    shows: the bias is shared by the same corner in photos of one pose (and its common part by
    every corner of one pose), the noise by nothing.
    """
    sd = model.sd(square_px)
    ids, photo, group = (np.asarray(a).reshape(-1) for a in (ids, photo, pose_group))
    same_group = group[:, None] == group[None, :]
    same_corner = same_group & (ids[:, None] == ids[None, :])
    same_photo_corner = same_corner & (photo[:, None] == photo[None, :])
    rho = np.zeros(len(sd))
    for g in np.unique(group):
        rho[group == g] = model.common(float(np.median(square_px[group == g])))
    nf2 = model.noise_fraction ** 2
    corr = (nf2 * same_photo_corner
            + (1.0 - nf2) * ((1.0 - rho[:, None]) * same_corner + rho[:, None] * same_group))
    C = corr * sd[:, None] * sd[None, :]
    return np.kron(C, np.eye(2))


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


@dataclass
class _Perturbed:
    """The PnP pose moved by p = (tau1, tau2, psi, d (3,)): ``Q = Exp(tau1 e1 + tau2 e2) @
    Exp(psi e3)`` about the target's centroid ``m`` (camera frame), ``e3`` the line of sight to
    it; ``R' = Q R``, ``t' = Q (t - m) + m + d``."""

    R: np.ndarray
    t: np.ndarray
    m: np.ndarray
    E: np.ndarray  # (3, 3): e1, e2, e3 as columns

    def pose(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        Q = rodrigues(self.E[:, :2] @ p[:2]) @ rodrigues(self.E[:, 2] * p[2])
        return Q @ self.R, Q @ (self.t - self.m) + self.m + p[3:6]


def _pose_posterior(P: np.ndarray, uv: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray,
                    dist: np.ndarray, cov_uv: np.ndarray, convention: Any
                    ) -> tuple[np.ndarray, dict[str, Any]]:
    """Covariance (6, 6) of the PnP pose about its estimate (R (3, 3), t (3,): target frame to
    camera) from the corners' likelihood, without the small-tilt shortcut of one linearisation.

    ``P`` (N, 3) the target's points (m), ``uv`` (N, 2) their detections (distorted px),
    ``cov_uv`` (2N, 2N) the detections' covariance (:func:`survey_corner_covariance`),
    ``convention(R', t')`` the 6-vector (d_omega rad, d_t m) of a pose ``(R', t')`` of the same
    kind as (R, t) in the calibration file's convention, relative to the estimate.

    A planar board's tilt about the two axes across the line of sight is what one photo pins
    worst: the image of a nearly face-on board changes only to second order with its tilt
    (foreshortening ``cos(tilt)``), so the Jacobian at the estimate claims an information that
    grows with the estimate's own tilt error, and the two planar (IPPE) solutions merge. So
    the likelihood is evaluated exactly on a grid of that tilt (rotations ``tau`` about axes
    across the line of sight through the target's centroid, out to where it has fallen by
    ``exp(-7)`` and past the face-on pose when the board is within 15 deg of face-on), the four
    other pose parameters (the roll about the line of sight, the translation) profiled by
    Gauss-Newton at each node with their conditional covariance, and the pose's covariance is
    that of the mixture, ``sum_g w_g (A C_g A^T + (mu_g - mu_0)(mu_g - mu_0)^T)``,
    ``w_g ~ exp(-chi2_g / 2) sqrt(det C_g)``, about the estimate ``mu_0``. On a well-tilted
    board this equals the linearised covariance.

    Returns the covariance and a dict: ``mean`` (6,) the likelihood's mean pose (the same
    convention) and ``cov_about_mean`` (6, 6) the covariance about it, ``laplace`` (6, 6) the
    linearised covariance at the estimate, ``tilt_deg`` the board's angle from face-on (planar
    targets, else None), ``tilt_sd_deg`` the posterior sd of the tilt (largest axis),
    ``grid_sd`` the grid's half width in linearised sd, ``ratio`` the largest sd ratio
    posterior / linearised.
    """
    P = np.asarray(P, float)
    Xc = P @ R.T + t
    m = Xc.mean(axis=0)
    e3 = m / np.linalg.norm(m)
    e1 = np.cross([0.0, 1.0, 0.0], e3)
    e1 /= np.linalg.norm(e1)
    E = np.stack([e1, np.cross(e3, e1), e3], axis=1)
    pert = _Perturbed(R, t, m, E)
    Wh = np.linalg.inv(np.linalg.cholesky(cov_uv))  # whitening: Wh cov_uv Wh^T = I
    zeros = np.zeros(3)
    # Cross products with the fixed axes as matrix products (np.cross is slow on small arrays
    # and this runs for every grid node): cross(w, v) for rows v is v @ skew(w).T.
    skew_T = [np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]]).T
              for w in E.T]

    def whitened(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Whitened residuals (2N,) and Jacobian (2N, 6) in p at p."""
        R_, t_ = pert.pose(p)
        X = P @ R_.T + t_
        proj, jac = cv2.projectPoints(X, zeros, zeros, K, dist)
        r = (uv - proj.reshape(-1, 2)).reshape(-1)
        JX = jac[:, 3:6]  # d(u, v)_k / d X_k
        JX3 = JX.reshape(-1, 2, 3)
        tau_rot = rodrigues(E[:, :2] @ p[:2])
        cols = np.zeros((len(r), 6))
        rel = (X - (m + p[3:6]))  # Q (Xc - m)
        for a in range(2):
            # d X / d tau_a ~ (E_a x) Q (Xc - m): left rotation about the centroid.
            cols[:, a] = np.einsum("kij,kj->ki", JX3, rel @ skew_T[a]).reshape(-1)
        # d X / d psi = tau_rot (e3 x (Exp(psi e3)(Xc - m))) = Q' ... exact for the right factor.
        inner = (Xc - m) @ rodrigues(E[:, 2] * p[2]).T
        dX = (inner @ skew_T[2]) @ tau_rot.T
        cols[:, 2] = np.einsum("kij,kj->ki", JX3, dX).reshape(-1)
        cols[:, 3:6] = JX
        return Wh @ r, -(Wh @ cols)

    def profile(tau: np.ndarray, p4: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """chi2, the profiled (psi, d) and their conditional covariance (4, 4) at tilt tau."""
        p = np.r_[tau, p4]
        for _ in range(8):
            r, J = whitened(p)
            J4 = J[:, 2:]
            step = np.linalg.lstsq(J4, -r, rcond=None)[0]
            p[2:] += step
            if np.max(np.abs(step[1:])) < 1e-9 and abs(step[0]) < 1e-9:
                break
        r, J = whitened(p)
        J4 = J[:, 2:]
        return float(r @ r), p[2:].copy(), np.linalg.inv(J4.T @ J4)

    r0, J0 = whitened(np.zeros(6))
    info = J0.T @ J0
    cov_p = np.linalg.inv(info)
    A6 = _numeric_jacobian(lambda p: convention(*pert.pose(p)), np.zeros(6), h=1e-7)
    laplace = A6 @ cov_p @ A6.T
    # The grid: tau = L (a, b), L the linearised tilt covariance's Cholesky factor.
    L = np.linalg.cholesky(cov_p[:2, :2])
    planar = bool(np.linalg.svd(Xc - m, compute_uv=False)[-1] < 1e-6 * len(P) ** 0.5)
    tilt_deg = None
    reach = 0.0
    if planar:
        normal = np.linalg.svd(Xc - m)[2][-1]
        cosang = abs(float(normal @ e3))
        tilt_deg = float(np.degrees(np.arccos(min(cosang, 1.0))))
        if tilt_deg < 15.0:
            # Reach past the face-on pose: the tilt that turns the normal onto the line of sight.
            n_ = normal if normal @ e3 > 0 else -normal
            axis = np.cross(n_, e3)
            tau_face = (E[:, :2].T @ axis) / max(np.linalg.norm(axis), 1e-12) * np.radians(
                tilt_deg)
            reach = 2.0 * float(np.linalg.norm(np.linalg.solve(L, tau_face)))
    half = max(4.0, reach)
    n_side = 15
    best_chi2 = float(r0 @ r0)
    for _ in range(5):
        a = np.linspace(-half, half, n_side)
        # Row by row, alternating direction, each node starting from its neighbour's profile.
        nodes = [(x, y) for i, x in enumerate(a) for y in (a if i % 2 == 0 else a[::-1])]
        chi2s, means, covs, dets = [], [], [], []
        p4 = np.zeros(4)
        for x, y in nodes:
            tau = L @ np.array([x, y])
            c2, p4, C4 = profile(tau, p4)
            chi2s.append(c2)
            means.append(convention(*pert.pose(np.r_[tau, p4])))
            covs.append(C4)
            dets.append(np.linalg.slogdet(C4)[1])
        chi2s = np.array(chi2s)
        logw = -0.5 * (chi2s - min(chi2s.min(), best_chi2)) + 0.5 * np.array(dets)
        w = np.exp(logw - logw.max())
        w /= w.sum()
        edge = np.array([abs(x) == half or abs(y) == half for x, y in nodes])
        if w[edge].max() < 1e-3 * w.max():
            break
        half *= 2.0
    means = np.array(means)
    A4 = A6[:, 2:]
    cov = np.zeros((6, 6))
    for wg, mu, C4 in zip(w, means, covs, strict=True):
        cov += wg * (A4 @ C4 @ A4.T + np.outer(mu, mu))
    # The grid's spacing: a node stands for a cell, whose spread in tau adds spacing^2 / 12.
    h = 2 * half / (n_side - 1)
    At = A6[:, :2] @ L
    cov += (h ** 2 / 12.0) * At @ At.T
    cov = 0.5 * (cov + cov.T)
    sd_post = np.sqrt(np.diag(cov))
    sd_lin = np.sqrt(np.diag(laplace))
    tau_w = np.array([L @ np.array(nd) for nd in nodes])
    tau_cov = (tau_w * w[:, None]).T @ tau_w - np.outer(w @ tau_w, w @ tau_w)
    mean = w @ means
    diag = {"laplace": laplace, "tilt_deg": tilt_deg, "grid_sd": float(half), "mean": mean,
            "cov_about_mean": cov - np.outer(mean, mean),
            "tilt_sd_deg": float(np.degrees(np.sqrt(max(np.linalg.eigvalsh(tau_cov).max(),
                                                          0.0)))),
            "ratio": float(np.max(sd_post / np.maximum(sd_lin, 1e-300)))}
    return cov, diag


def _corner_cov(corners: np.ndarray, ids: np.ndarray, board: BoardSpec,
                model: CornerErrorModel | None, res: np.ndarray, Jp: np.ndarray,
                N_inv: np.ndarray, photo: np.ndarray, group: np.ndarray,
                sigma_floor: float) -> tuple[np.ndarray, dict[str, Any]]:
    """The detections' covariance (2N, 2N) px^2 for a PnP with residuals ``res`` (N, 2) px and
    Jacobian ``Jp`` (2N, 6) (``N_inv`` = (Jp^T Jp)^-1), and what it is made of: see
    :func:`extrinsics_from_corners`. ``photo``, ``group`` (N,): as in
    :func:`survey_corner_covariance`; ``corners`` (N, 2) px and ``ids`` (N,) give the local
    square sizes (per photo)."""
    n = len(res)
    ssr = float(np.sum(res * res))
    sigma_res = float(np.sqrt(ssr / max(2 * n - 6, 1)))
    if model is None:
        sigma = max(sigma_res, float(sigma_floor))
        return sigma ** 2 * np.eye(2 * n), {"model": None, "sigma_px": sigma, "scale": 1.0}
    square = np.empty(n)
    for p in np.unique(photo):
        sel = photo == p
        square[sel] = local_square_px(corners[sel], ids[sel], board)
    cov = survey_corner_covariance(model, square, ids, photo, group)
    H_trace = np.trace(N_inv @ (Jp.T @ cov @ Jp))
    expected = float(np.trace(cov) - H_trace)
    sd_rms = float(np.sqrt(np.trace(cov) / (2 * n)))
    scale = max(1.0, float(np.sqrt(ssr / max(expected, 1e-300))), float(sigma_floor) / sd_rms)
    cov = scale ** 2 * cov
    return cov, {"model": "CornerErrorModel", "square_px": float(np.median(square)),
                 "square_px_range": [float(square.min()), float(square.max())],
                 "model_sd_px": sd_rms, "common_fraction": model.common(np.median(square)),
                 "scale": scale, "sigma_px": scale * sd_rms, "residual_sigma_px": sigma_res}


#: A survey placement is called nearly singular when the posterior centre sd exceeds this
#: fraction of the camera's distance from the board, or the exact likelihood's covariance
#: exceeds the linearised one by :data:`DEGENERATE_SD_RATIO` (the pose is then not Gaussian).
DEGENERATE_CENTRE_FRACTION = 0.01
DEGENERATE_SD_RATIO = 1.5


def _centre_jacobian(R0: np.ndarray, t0: np.ndarray) -> np.ndarray:
    """d(camera centre)/d(d_omega, d_t) (3, 6) in the calibration file's convention."""
    return np.hstack([-R0.T @ _skew(t0), -R0.T])


def _information(post: dict[str, Any], corner_info: dict[str, Any], pose_cov: np.ndarray,
                 R0: np.ndarray, t0: np.ndarray, R_tb: np.ndarray | None,
                 t_tb: np.ndarray | None, obj: np.ndarray | None) -> dict[str, Any]:
    """The survey pose's diagnostics (JSON-ready) and its ``warnings`` (popped by the caller)."""
    Jc = _centre_jacobian(R0, t0)
    centre = -R0.T @ t0
    sd_post = np.sqrt(np.linalg.eigvalsh(Jc @ pose_cov @ Jc.T).clip(0))
    sd_lin = np.sqrt(np.linalg.eigvalsh(Jc @ post["laplace"] @ Jc.T).clip(0))
    if R_tb is not None and obj is not None:
        target = R_tb @ obj.mean(axis=0) + t_tb
    else:
        target = centre + R0.T @ np.array([0.0, 0.0, 1.0])
    distance = float(np.linalg.norm(centre - target))
    out = {"corner_error": corner_info, "tilt_deg": post["tilt_deg"],
           "tilt_sd_deg": post["tilt_sd_deg"], "posterior_over_linearised": post["ratio"],
           "grid_half_width_sd": post["grid_sd"], "distance_m": distance,
           "centre_sd_max_m": float(sd_post.max()),
           "linearised_centre_sd_max_m": float(sd_lin.max()),
           "nearly_singular": bool(sd_post.max() > DEGENERATE_CENTRE_FRACTION * distance
                                   or post["ratio"] > DEGENERATE_SD_RATIO)}
    out["warnings"] = []
    if out["nearly_singular"]:
        tilt = ("" if post["tilt_deg"] is None else
                f"the board is {post['tilt_deg']:.0f} deg from face-on and ")
        out["warnings"].append(
            f"the survey placement nearly leaves the pose undetermined: {tilt}its tilt is "
            f"pinned only to {post['tilt_sd_deg']:.2f} deg, so the camera centre is known to "
            f"{1e3 * sd_post.max():.0f} mm (1 sigma, worst direction) at {distance:.1f} m "
            f"(the linearised estimate said {1e3 * sd_lin.max():.0f} mm); tilt the board "
            "30-45 deg to the line of sight, bring it nearer, or add a second placement")
    return out


def extrinsics_from_corners(corners: np.ndarray, K: np.ndarray, dist: np.ndarray,
                            board: BoardSpec, R_tunnel_board: np.ndarray,
                            t_tunnel_board: np.ndarray, *, intrinsics_cov: np.ndarray | None = None,
                            sigma_floor: float = 0.0, sd_rot: float | np.ndarray = 0.0,
                            sd_t: float | np.ndarray = 0.0, image: Path | None = None,
                            image_size: tuple[int, int] = (0, 0),
                            ids: np.ndarray | None = None,
                            corner_error: CornerErrorModel | None = None) -> ExtrinsicResult:
    """A camera's tunnel pose from the detected corners (N, 2) (distorted px, board-frame order) of
    a board at a surveyed pose, with its covariance.

    The corners' error: with ``corner_error`` (what :func:`extrinsics_from_image` passes: the
    detector's :data:`CORNER_ERROR` for the board's pattern), :func:`survey_corner_covariance`
    at each corner's local square size in px, scaled up by ``k = max(1, sqrt(SSR / E[SSR]),
    sigma_floor / model rms)`` where the residuals are larger than the model predicts
    (``E[SSR] = tr((I - H) cov)``, H the PnP's hat matrix); without it (corners known to carry
    independent noise only), sigma from the PnP residuals (``sum r^2 / (2N - 6)``), at least
    ``sigma_floor`` px. The corners' part of the covariance is then the exact likelihood's over
    the board's tilt, not one linearisation (:func:`_pose_posterior`: a nearly face-on board's
    tilt and the camera's swing about it are poorly pinned, and the linearised covariance at
    the estimate is too small exactly when the estimate is most tilted), and the pose reported
    is that likelihood's mean, the corners' covariance the one about it (on a well-tilted board
    both are the least-squares fit's and its linearised covariance); where it exceeds the
    linearised one by more than 1.5x, or the centre's sd exceeds 1 % of the distance, a warning
    says that one placement nearly leaves the pose undetermined. ``information`` in the result
    has the diagnostics. ``intrinsics_cov``
    (9, 9) of (fx, fy, cx, cy, k1, k2, p1, p2, k3) is propagated through the PnP sensitivity
    ``-(Jp^T Jp)^-1 Jp^T Ji``. ``sd_rot`` (rad; scalar or per tunnel axis) and ``sd_t`` (m) are
    the survey's 1-sigma, as ``R_tunnel_board = Exp(delta) @ R0`` (delta in the tunnel frame),
    ``t_tunnel_board = t0 + delta_t``. ``ids`` (N,): which board corners ``corners`` are (default
    all, in order; a partly seen ChArUco board gives its own).
    """
    corners = np.asarray(corners, float).reshape(-1, 2)
    pattern = board.inner_corners
    obj = board_object_points(board, ids)
    if len(corners) != len(obj):
        raise ValueError(f"{len(corners)} corners for a {pattern[0]}x{pattern[1]} pattern")
    K, dist = np.asarray(K, float), np.asarray(dist, float).reshape(-1)
    warnings = []
    if sum(pattern) % 2 == 0 and not board.is_charuco:
        warnings.append(f"a {pattern[0]}x{pattern[1]} pattern is 180-degree symmetric: the "
                        "corner order, hence the pose, may be flipped; use an odd x even pattern")
    ok, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, corners, K, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok or len(rvecs) == 0:
        raise InputError("solvePnP failed on the survey board", image)
    best = None
    for rv, tv in zip(rvecs, tvecs, strict=True):
        rv, tv = cv2.solvePnPRefineLM(obj, corners, K, dist, rv.copy(), tv.copy(),
                                      (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100,
                                       1e-14))
        r = _residuals(obj, corners, rv, tv, K, dist)
        ssr = float(np.sum(r * r))
        if best is None or ssr < best[0]:
            best = (ssr, rv.reshape(3), tv.reshape(3), r)
    ssr, rvec_cb, t_cb, res = best
    n = len(obj)
    rms = float(np.sqrt(ssr / n))
    if rms > 1.0:
        warnings.append(f"survey board reprojection RMS {rms:.2f} px is high")
    ids_arr = np.arange(len(obj)) if ids is None else np.asarray(ids, int).reshape(-1)

    _, jac = cv2.projectPoints(obj, rvec_cb, t_cb, K, dist)
    Jp, Ji = jac[:, :6], jac[:, 6:15]
    N_inv = np.linalg.inv(Jp.T @ Jp)
    cov_uv, corner_info = _corner_cov(corners, ids_arr, board, corner_error, res, Jp, N_inv,
                                      np.zeros(n, int), np.zeros(n, int), sigma_floor)
    sigma = corner_info["sigma_px"]
    cov_pnp_i = np.zeros((6, 6))
    if intrinsics_cov is not None:
        S = -N_inv @ Jp.T @ Ji
        cov_pnp_i = S @ np.asarray(intrinsics_cov, float) @ S.T

    R_tb = np.asarray(R_tunnel_board, float).reshape(3, 3)
    t_tb = np.asarray(t_tunnel_board, float).reshape(3)
    R0, t0 = _compose(rvec_cb, t_cb, R_tb, t_tb)

    def delta(x: np.ndarray) -> np.ndarray:
        """(d_omega, d_t) of the composed pose for perturbations x = (rvec_cb, t_cb, survey)."""
        R, t = _compose(x[:3], x[3:6], rodrigues(x[6:9]) @ R_tb, t_tb + x[9:12])
        return np.r_[rotation_vector(R @ R0.T), t - t0]

    def convention(R_cb: np.ndarray, t_cb_: np.ndarray) -> np.ndarray:
        """(d_omega, d_t) of the camera's tunnel pose for a board pose (R_cb, t_cb_)."""
        R = R_cb @ R_tb.T
        return np.r_[rotation_vector(R @ R0.T), t_cb_ - R @ t_tb - t0]

    J = _numeric_jacobian(delta, np.r_[rvec_cb, t_cb, np.zeros(6)])
    A, B = J[:, :6], J[:, 6:]
    _, post = _pose_posterior(obj, corners, rodrigues(rvec_cb), t_cb, K, dist, cov_uv,
                              convention)
    # The pose reported is the likelihood's mean (on a nearly face-on board the least-squares
    # estimate is biased away from face-on), its covariance the one about that mean.
    cov_corners = post["cov_about_mean"]
    R0, t0 = rodrigues(post["mean"][:3]) @ R0, t0 + post["mean"][3:]
    R_cb_mean = R0 @ R_tb
    t_cb_mean = t0 + R0 @ t_tb
    cov_survey = np.diag(np.r_[_as3(sd_rot, "sd_rot") ** 2, _as3(sd_t, "sd_t") ** 2])
    parts = {"corners": cov_corners, "intrinsics": A @ cov_pnp_i @ A.T,
             "survey": B @ cov_survey @ B.T}
    pose_cov = parts["corners"] + parts["intrinsics"] + parts["survey"]
    pose_cov = 0.5 * (pose_cov + pose_cov.T)
    information = _information(post, corner_info, pose_cov, R0, t0, R_tb, t_tb, obj)
    warnings += information.pop("warnings")
    return ExtrinsicResult(R_cam_tunnel=R0, t_cam_tunnel=t0, pose_cov=pose_cov,
                           R_cam_board=R_cb_mean, t_cam_board=t_cb_mean, corners=corners,
                           residuals=res, rms=rms, sigma_px=sigma,
                           image=Path(image) if image is not None else Path(""),
                           image_size=tuple(image_size), pose_cov_parts=parts,
                           warnings=warnings, ids=ids_arr, information=information)


def extrinsics_from_image(image: str | Path, camera_intrinsics: IntrinsicResult | Camera,
                          board: BoardSpec, R_tunnel_board: np.ndarray,
                          t_tunnel_board: np.ndarray, *, sd_rot: float | np.ndarray = 0.0,
                          sd_t: float | np.ndarray = 0.0, refine: bool = True
                          ) -> ExtrinsicResult:
    """Everything :func:`calibrate_extrinsics` computes, with its diagnostics: the corners of the
    board in ``image``, then :func:`extrinsics_from_corners`."""
    image = Path(image)
    gray = _read_grey(image)
    size = (gray.shape[1], gray.shape[0])
    K, dist, cov_i, sigma_floor, expected = _intrinsics_of(camera_intrinsics)
    if size != expected:
        raise InputError(f"survey image is {size[0]}x{size[1]} px but the camera's intrinsics "
                         f"are for {expected[0]}x{expected[1]} px", image)
    pattern = board.inner_corners
    found = detect_board(gray, board, refine=refine)
    if found is None:
        what = (board.describe() if board.is_charuco else
                f"chessboard with {pattern[0]}x{pattern[1]} inner corners")
        raise InputError(f"{what} not found in the survey image (check calibration.board or "
                         "calibration.survey_board, and the photo)", image)
    corners, ids = found
    return extrinsics_from_corners(corners, K, dist, board, R_tunnel_board, t_tunnel_board,
                                   intrinsics_cov=cov_i, sigma_floor=sigma_floor, sd_rot=sd_rot,
                                   sd_t=sd_t, image=image, image_size=size, ids=ids,
                                   corner_error=CORNER_ERROR[board.pattern])


def _intrinsics_of(camera_intrinsics: IntrinsicResult | Camera) -> tuple[Any, ...]:
    """K (3, 3) px, dist (5,), intrinsics covariance (9, 9) or None, corner sigma floor px,
    image size (w, h) px."""
    if isinstance(camera_intrinsics, IntrinsicResult):
        return (camera_intrinsics.K, camera_intrinsics.dist, camera_intrinsics.cov,
                camera_intrinsics.sigma_px, tuple(camera_intrinsics.image_size))
    return (np.asarray(camera_intrinsics.K, float), np.asarray(camera_intrinsics.dist, float),
            None, 0.0, tuple(camera_intrinsics.image_size))


#: Chi-square of 6 degrees of freedom at 99.9 %: a survey photo whose own pose lies farther than
#: this (squared Mahalanobis distance, under its corner-noise covariance plus, for a board moved
#: between photos, its survey covariance) from the joint fit disagrees with the others by more
#: than the stated uncertainty allows.
SPREAD_CHI2_LIMIT = 22.46


def _numeric_jacobian(f: Any, x0: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central-difference Jacobian of ``f`` at ``x0``."""
    cols = []
    for k in range(len(x0)):
        e = np.zeros(len(x0))
        e[k] = h
        cols.append((f(x0 + e) - f(x0 - e)) / (2 * h))
    return np.stack(cols, axis=1)


def extrinsics_from_images(images: list[str | Path], camera_intrinsics: IntrinsicResult | Camera,
                           board: BoardSpec, poses: list[tuple[Any, Any, Any, Any]], *,
                           refine: bool = True, label: str = "") -> ExtrinsicResult:
    """A camera's tunnel pose from one or several survey photos, fitted jointly.

    Parameters
    ----------
    images: the survey photos (all from this camera, at its calibration size).
    camera_intrinsics: as for :func:`calibrate_extrinsics`.
    board: the surveyed board (chessboard or ChArUco).
    poses: per photo ``(R_tunnel_board (3, 3), t_tunnel_board (3,) m, sd_rot rad, sd_t m)``, or
        one such pose shared by every photo (the board left where it was surveyed while the
        photos were taken).
    label: the camera's name, for the warnings.

    Returns
    -------
    One photo: :func:`extrinsics_from_image`'s result. Several: one PnP over every photo's
    corners, each photo's board at its surveyed pose in the tunnel frame (a non-planar target
    when the poses differ); ``pose_cov`` as in :func:`extrinsics_from_corners` (corner noise from
    the joint residuals, the intrinsics through the PnP sensitivity, each distinct survey pose's
    ``sd_rot``/``sd_t`` through its own sensitivity). ``photos`` holds each photo's own result and
    ``spread`` how far apart they are: per photo the distance of its own camera centre from the
    photos' mean (m), its rotation from their mean (deg) and the squared Mahalanobis distance of
    that 6-vector pose difference under the difference's covariance (from each photo's corner
    covariance, plus its survey covariance when each photo has its own pose: a shared survey
    error moves every photo alike), against :data:`SPREAD_CHI2_LIMIT`, with a warning per photo
    beyond it; ``pairwise_max_centre_m`` (m) and the joint fit's RMS ``joint_rms_px``. Photos
    that disagree pull the joint fit far (two boards a few cm apart make a short lever), so
    read the spread before the joint pose.
    """
    images = [Path(p) for p in images]
    if not images:
        raise InputError("no survey photos given")
    if len(poses) not in (1, len(images)):
        raise ValueError(f"{len(poses)} survey poses for {len(images)} photos")
    shared = len(poses) == 1
    per_photo = list(poses) * len(images) if shared else list(poses)
    photos = [extrinsics_from_image(img, camera_intrinsics, board, R, t, sd_rot=a, sd_t=b,
                                    refine=refine)
              for img, (R, t, a, b) in zip(images, per_photo, strict=True)]
    if len(photos) == 1:
        return photos[0]
    K, dist, cov_i, sigma_floor, _ = _intrinsics_of(camera_intrinsics)
    pts, uv, groups = [], [], []
    for k, (ph, (R_tb, t_tb, _, _)) in enumerate(zip(photos, per_photo, strict=True)):
        obj = board_object_points(board, ph.ids)
        pts.append(obj @ np.asarray(R_tb, float).T + np.asarray(t_tb, float))
        uv.append(ph.corners)
        groups.append(np.full(len(obj), 0 if shared else k))
    P, Q, group = np.concatenate(pts), np.concatenate(uv), np.concatenate(groups)
    rv0 = cv2.Rodrigues(photos[0].R_cam_tunnel)[0]
    tv0 = photos[0].t_cam_tunnel.reshape(3, 1).copy()
    rv, tv = cv2.solvePnPRefineLM(P, Q, K, dist, rv0, tv0,
                                  (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14))
    rv, tv = rv.reshape(3), tv.reshape(3)
    res = _residuals(P, Q, rv, tv, K, dist)
    n = len(P)
    ssr = float(np.sum(res * res))
    rms = float(np.sqrt(ssr / n))
    _, jac = cv2.projectPoints(P, rv, tv, K, dist)
    Jp, Ji = jac[:, :6], jac[:, 6:15]
    N_inv = np.linalg.inv(Jp.T @ Jp)
    photo_of = np.concatenate([np.full(len(ph.corners), k) for k, ph in enumerate(photos)])
    ids_all = np.concatenate([ph.ids for ph in photos])
    # The detector's bias is the same in photos of one pose: only their noise averages.
    cov_uv, corner_info = _corner_cov(Q, ids_all, board, CORNER_ERROR[board.pattern], res, Jp,
                                      N_inv, photo_of, group, sigma_floor)
    sigma = corner_info["sigma_px"]
    cov_in = np.zeros((6, 6))
    if cov_i is not None:
        S = -N_inv @ Jp.T @ Ji
        cov_in = S @ np.asarray(cov_i, float) @ S.T
    cov_s = np.zeros((6, 6))
    for g in np.unique(group):
        R_tb, t_tb, sd_rot, sd_t = per_photo[int(g)]
        t_tb = np.asarray(t_tb, float)
        sel = group == g

        def project(delta: np.ndarray, sel: np.ndarray = sel, t_tb: np.ndarray = t_tb
                    ) -> np.ndarray:
            """All projections with group ``sel``'s board moved by ``delta`` (tunnel frame)."""
            moved = P.copy()
            moved[sel] = (P[sel] - t_tb) @ rodrigues(delta[:3]).T + t_tb + delta[3:]
            return cv2.projectPoints(moved, rv, tv, K, dist)[0].reshape(-1)

        Jg = _numeric_jacobian(project, np.zeros(6))
        Sg = -N_inv @ Jp.T @ Jg
        cov_s += Sg @ np.diag(np.r_[_as3(sd_rot, "sd_rot") ** 2,
                                    _as3(sd_t, "sd_t") ** 2]) @ Sg.T
    R0, t0 = rodrigues(rv), tv

    def convention(x: np.ndarray) -> np.ndarray:
        """(d_omega, d_t) of the pose with PnP parameters x = (rvec, t)."""
        return np.r_[rotation_vector(rodrigues(x[:3]) @ R0.T), x[3:] - t0]

    A = _numeric_jacobian(convention, np.r_[rv, tv])
    _, post = _pose_posterior(P, Q, R0, t0, K, dist, cov_uv, lambda R_, t_: np.r_[
        rotation_vector(R_ @ R0.T), t_ - t0])
    cov_c = post["cov_about_mean"]
    R0, t0 = rodrigues(post["mean"][:3]) @ R0, t0 + post["mean"][3:]
    parts = {"corners": cov_c, "intrinsics": A @ cov_in @ A.T,
             "survey": A @ cov_s @ A.T}
    pose_cov = parts["corners"] + parts["intrinsics"] + parts["survey"]
    pose_cov = 0.5 * (pose_cov + pose_cov.T)
    information = _information(post, corner_info, pose_cov, R0, t0, np.eye(3), np.zeros(3), P)
    who = f"camera {label!r}: " if label else ""
    warnings = [w for ph in photos[1:] for w in ph.warnings
                if not w.startswith("the survey placement")] + photos[0].warnings
    warnings = [w for w in warnings if not w.startswith("the survey placement")]
    warnings += [who + w for w in information.pop("warnings")]
    # Each photo's own pose against the mean of all photos' poses (rotations averaged as
    # rotation vectors about the first photo's), with the covariance of that difference for
    # independent photos: (1 - 2/n) C_k + sum(C_j) / n^2.
    n_ph = len(photos)
    R_ref = photos[0].R_cam_tunnel
    mean_rv = np.mean([rotation_vector(ph.R_cam_tunnel @ R_ref.T) for ph in photos], axis=0)
    R_mean = rodrigues(mean_rv) @ R_ref
    t_mean = np.mean([ph.t_cam_tunnel for ph in photos], axis=0)
    c_mean = np.mean([ph.centre for ph in photos], axis=0)
    # Photos of one pose share the detector's bias: only its noise part differs between them.
    nf2 = CORNER_ERROR[board.pattern].noise_fraction ** 2 if shared else 1.0
    covs = [nf2 * ph.pose_cov_parts["corners"] + (0 if shared else ph.pose_cov_parts["survey"])
            for ph in photos]
    total = np.sum(covs, axis=0)
    spread: dict[str, Any] = {"shared_pose": shared, "chi2_limit": SPREAD_CHI2_LIMIT,
                              "centre_m": [], "rotation_deg": [], "mahalanobis2": [],
                              "joint_rms_px": rms}
    for ph, C in zip(photos, covs, strict=True):
        d = np.r_[rotation_vector(ph.R_cam_tunnel @ R_mean.T), ph.t_cam_tunnel - t_mean]
        C_d = (1.0 - 2.0 / n_ph) * C + total / n_ph ** 2
        m2 = float(d @ np.linalg.solve(C_d + 1e-24 * np.eye(6), d))
        dc = float(np.linalg.norm(ph.centre - c_mean))
        drot = float(np.degrees(np.linalg.norm(d[:3])))
        spread["centre_m"].append(dc)
        spread["rotation_deg"].append(drot)
        spread["mahalanobis2"].append(m2)
        if m2 > SPREAD_CHI2_LIMIT:
            warnings.append(
                f"{who}survey photo {ph.image.name} puts the camera {1e3 * dc:.0f} mm and "
                f"{drot:.2f} deg from the mean of the {n_ph} photos' poses: "
                f"{np.sqrt(m2):.1f} sigma where the stated covariance allows "
                f"{np.sqrt(SPREAD_CHI2_LIMIT):.1f} (check that photo and its surveyed pose; "
                f"the joint fit's RMS is {rms:.2f} px)")
    centres = np.array([ph.centre for ph in photos])
    spread["pairwise_max_centre_m"] = float(max(
        np.linalg.norm(a - b) for a in centres for b in centres))
    spread["max_centre_m"] = max(spread["centre_m"])
    spread["max_rotation_deg"] = max(spread["rotation_deg"])
    spread["n_beyond_limit"] = int(sum(m > SPREAD_CHI2_LIMIT for m in spread["mahalanobis2"]))
    first = photos[0]
    return ExtrinsicResult(R_cam_tunnel=R0, t_cam_tunnel=t0, pose_cov=pose_cov,
                           R_cam_board=first.R_cam_board, t_cam_board=first.t_cam_board,
                           corners=first.corners, residuals=res[:len(first.corners)], rms=rms,
                           sigma_px=sigma, image=first.image, image_size=first.image_size,
                           pose_cov_parts=parts, warnings=warnings, ids=first.ids,
                           photos=photos, spread=spread, information=information)


def calibrate_extrinsics(image: str | Path, camera_intrinsics: IntrinsicResult | Camera,
                         board: BoardSpec, R_tunnel_board: np.ndarray,
                         t_tunnel_board: np.ndarray, *, sd_rot: float | np.ndarray = 0.0,
                         sd_t: float | np.ndarray = 0.0
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A camera's pose in the tunnel from its photograph of the board at a surveyed pose.

    Parameters
    ----------
    image: the photograph. camera_intrinsics: the camera's intrinsics (an IntrinsicResult also
        propagates their uncertainty into the pose; a Camera's are taken as exact).
    board: the board's squares. R_tunnel_board (3, 3), t_tunnel_board (3,) m: its surveyed pose
        (board frame: origin at the first inner corner, see :mod:`fbtrack.synth.boards`).
    sd_rot (rad), sd_t (m): 1-sigma survey uncertainty, scalar or per tunnel axis.

    Returns
    -------
    R_cam_tunnel (3, 3), t_cam_tunnel (3,) m, pose_cov (6, 6) of (d_omega rad, d_t m) in the
    convention of :mod:`fbtrack.io.calibration`.
    """
    r = extrinsics_from_image(image, camera_intrinsics, board, R_tunnel_board, t_tunnel_board,
                              sd_rot=sd_rot, sd_t=sd_t)
    return r.R_cam_tunnel, r.t_cam_tunnel, r.pose_cov


# ---------------------------------------------------------------------------------------------
# Experiment and folder commands
# ---------------------------------------------------------------------------------------------
def _survey_pose(table: Any, cam: str, path: Path,
                 key: str | None = None) -> tuple[np.ndarray, np.ndarray, Any, Any]:
    key = key or f"calibration.survey_board_pose.{cam}"
    if not isinstance(table, dict):
        raise InputError(f"{key} must be a table with 'rvec' and 't'", path)
    out = []
    for name in ("rvec", "t"):
        if name not in table:
            raise InputError(f"{key}.{name} is missing (rvec: 3 numbers in rad, t: 3 in m)", path)
        try:
            arr = np.asarray(table[name], float).reshape(3)
        except (TypeError, ValueError):
            raise InputError(f"{key}.{name} must be 3 numbers, got {table[name]!r}",
                             path) from None
        if not np.all(np.isfinite(arr)):
            raise InputError(f"{key}.{name} must be finite, got {table[name]!r}", path)
        out.append(arr)
    sds = []
    for name in ("sd_rot", "sd_t"):
        value = table.get(name, 0.0)
        try:
            sds.append(_as3(value, f"{key}.{name}"))
        except InputError as exc:
            raise InputError(exc.problem, path) from None
    return rodrigues(out[0]), out[1], sds[0], sds[1]


def _survey_poses(value: Any, cam: str, n_photos: int, path: Path) -> list[tuple[Any, ...]]:
    """``calibration.survey_board_pose.<cam>``: one table (every photo's board at that pose) or a
    list of tables, one per survey photo."""
    key = f"calibration.survey_board_pose.{cam}"
    if isinstance(value, list):
        if len(value) != n_photos:
            raise InputError(f"{key} lists {len(value)} poses but calibration.survey.{cam} has "
                             f"{n_photos} photo(s) (give one pose per photo, or one table for "
                             "all)", path)
        return [_survey_pose(v, cam, path, f"{key}[{k}]") for k, v in enumerate(value)]
    return [_survey_pose(value, cam, path)]


@dataclass(frozen=True)
class RigTolerance:
    """How far a calibrated camera may sit from the rig file's nominal camera.

    Beyond a ``*_warn`` value the calibration warns, naming the camera and the likely cause;
    beyond a ``*_error`` value it stops with an :class:`InputError` (``[calibrate] rig_check =
    "warn"`` accepts it knowingly; ``rig_tolerance`` multiplies every value). The defaults allow
    a rig file measured with a tape and set up by eye: the twin's cameras sit 5 mm / 0.5 deg
    (1 sigma) from their nominal description, while the mistakes this catches move a camera by
    0.2-2 m or halve its focal length.

    Attributes
    ----------
    centre_warn_m, centre_error_m: camera centre distance from the nominal position, m.
    rotation_warn_deg, rotation_error_deg: angle of the rotation between the calibrated and the
        nominal camera frames, deg.
    focal_warn, focal_error: relative difference of fx or fy from the nominal lens's (after
        scaling the rig's intrinsics to the calibration photos' size), dimensionless.
    square_ratio_min: a survey-board scale ratio (see :func:`check_rig`) nearer 1 than this is
        not called a wrong square size, dimensionless.
    """

    centre_warn_m: float = 0.10
    centre_error_m: float = 0.50
    rotation_warn_deg: float = 3.0
    rotation_error_deg: float = 15.0
    focal_warn: float = 0.10
    focal_error: float = 0.30
    square_ratio_min: float = 0.02

    def scaled(self, factor: float) -> RigTolerance:
        """Every tolerance times ``factor`` (``[calibrate] rig_tolerance``)."""
        return RigTolerance(*(getattr(self, f) * factor for f in (
            "centre_warn_m", "centre_error_m", "rotation_warn_deg", "rotation_error_deg",
            "focal_warn", "focal_error")), self.square_ratio_min)


#: The default tolerances of the rig check.
RIG_TOLERANCE = RigTolerance()


class CalibrationWarning(UserWarning):
    """A calibration result to look at (also written to ``warnings`` in calibration.json)."""


@dataclass
class SurveyedCamera:
    """What the rig check needs of one calibrated camera: its intrinsics, its joint survey fit,
    the surveyed board and its pose(s) ``(R_tunnel_board, t_tunnel_board, sd_rot, sd_t)``."""

    name: str
    intrinsics: IntrinsicResult
    extrinsics: ExtrinsicResult
    board: BoardSpec
    poses: list[tuple[Any, ...]]


@dataclass
class RigCheck:
    """One camera against the rig file: ``level`` ``"ok"``, ``"warn"`` or ``"error"``;
    ``message`` (naming the camera and the likely cause; empty when ok); ``cause`` a short key
    (``"focal"``, ``"square"``, ``"swapped"``, ``"pose"``); ``numbers``: the offsets (m, deg,
    ratios) written to calibration.json as ``rig_check``."""

    camera: str
    level: str
    message: str = ""
    cause: str = ""
    numbers: dict[str, Any] = field(default_factory=dict)


def _nominal_at(cam: Camera, size: tuple[int, int]) -> Camera:
    """The rig's camera with its intrinsics scaled to the calibration photos' ``size``."""
    w, h = cam.image_size
    if (w, h) == tuple(size):
        return cam
    from dataclasses import replace

    K = cam.K.copy()
    sx, sy = size[0] / w, size[1] / h
    K[0, 0] *= sx
    K[1, 1] *= sy
    K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return replace(cam, K=K, image_size=tuple(size))


def _angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    return float(np.degrees(np.linalg.norm(rotation_vector(R_a @ R_b.T))))


def check_rig(cameras: dict[str, SurveyedCamera], rig: Any,
              tolerance: RigTolerance = RIG_TOLERANCE, rig_label: str = "the rig file"
              ) -> dict[str, RigCheck]:
    """Compare every calibrated camera with the rig file's nominal camera.

    Per camera: the centre distance (m) and the rotation angle (deg) from the nominal pose, and
    fx, fy against the nominal lens (scaled to the photos' size). Beyond ``tolerance``'s warn
    values the likely cause is named, tried in this order:

    1. ``focal``: fx or fy far from the nominal lens -- the board photos of another camera (named
       when its nominal fx matches), or another lens or zoom;
    2. ``square``: a wrong survey square size. PnP scales the camera's distance from the board by
       stated / true square, so the centre in the board frame ``c_b`` is rescaled by the ratio
       ``k`` that brings ``R_tunnel_board k c_b + t_tunnel_board`` nearest the nominal centre;
       when that lands within the warn distance, the square ``k * square`` is named;
    3. ``swapped``: the survey photo composed with another camera's surveyed pose (its board's
       square, its focal length) lands near that camera's nominal centre -- swapped survey
       photos -- or near this camera's -- this camera's survey pose is that camera's;
       2 and 3 are weighed by how near each brings the camera to its nominal centre, the
       fitted ratio of 2 charged a quarter of ``centre_warn_m``;
    4. ``pose``: otherwise a wrong surveyed pose (or rig file): the board pose that would put
       the camera at its nominal pose is given, with its distance from the surveyed one.

    ``rig``: a :class:`fbtrack.models.Rig`; cameras it lacks are skipped (level ok, a note).
    Returns a :class:`RigCheck` per camera.
    """
    tol = tolerance
    out: dict[str, RigCheck] = {}
    nominal = {}
    for name, sc in cameras.items():
        if name in rig.cameras:
            nominal[name] = _nominal_at(rig[name], sc.intrinsics.image_size)
    for name, sc in cameras.items():
        if name not in nominal:
            out[name] = RigCheck(name, "ok", numbers={"note": f"camera not in {rig_label}"})
            continue
        nom, ext, intr = nominal[name], sc.extrinsics, sc.intrinsics
        dc = float(np.linalg.norm(ext.centre - nom.centre))
        drot = _angle_deg(ext.R_cam_tunnel, nom.R_cam_tunnel)
        fx_r = float(intr.K[0, 0] / nom.K[0, 0])
        fy_r = float(intr.K[1, 1] / nom.K[1, 1])
        df = max(abs(fx_r - 1.0), abs(fy_r - 1.0))
        numbers: dict[str, Any] = {
            "centre_offset_m": dc, "rotation_offset_deg": drot, "fx_ratio": fx_r,
            "fy_ratio": fy_r, "nominal_centre": nom.centre.tolist(),
            "nominal_fx": float(nom.K[0, 0]), "tolerance": {
                k: getattr(tol, k) for k in ("centre_warn_m", "centre_error_m",
                                             "rotation_warn_deg", "rotation_error_deg",
                                             "focal_warn", "focal_error")}}
        err = dc > tol.centre_error_m or drot > tol.rotation_error_deg or df > tol.focal_error
        warn = dc > tol.centre_warn_m or drot > tol.rotation_warn_deg or df > tol.focal_warn
        if not warn:
            out[name] = RigCheck(name, "ok", numbers=numbers)
            continue
        what = (f"camera {name!r} is {1e3 * dc:.0f} mm and {drot:.1f} deg from its nominal pose "
                f"in {rig_label}, fx {intr.K[0, 0]:.0f} px vs nominal {nom.K[0, 0]:.0f} px "
                f"(x{fx_r:.2f})")
        cause, why = "", ""
        # The first survey photo's board pose in the camera, and its surveyed pose.
        first = ext.photos[0] if ext.photos else ext
        R_cb, t_cb = first.R_cam_board, first.t_cam_board
        R_tb, t_tb = (np.asarray(sc.poses[0][0], float), np.asarray(sc.poses[0][1], float))
        c_b = -R_cb.T @ t_cb  # camera centre in the board frame, m
        if df > tol.focal_warn:
            cause = "focal"
            match = [o for o, n in nominal.items() if o != name
                     and abs(intr.K[0, 0] / n.K[0, 0] - 1.0) < tol.focal_warn]
            why = ("another camera's board photos? " + (
                f"fx matches camera {match[0]!r}'s nominal {nominal[match[0]].K[0, 0]:.0f} px; "
                if match else "") + f"check calibration.images.{name} (or the lens and zoom, "
                "or the rig file's fx)")
        if not cause:
            # Candidate explanations, each with how near it brings the camera to the nominal
            # position (m); the nearest under the warn distance is named. The square ratio is
            # fitted (one free number), the others are not: it is charged a quarter of the warn
            # distance, so that a swap that fits as well wins (front and left look alike).
            candidates: list[tuple[float, str, str, dict[str, Any]]] = []
            v = R_tb @ c_b
            k = float(v @ (nom.centre - t_tb) / max(float(v @ v), 1e-12))
            rest = float(np.linalg.norm(k * v + t_tb - nom.centre))
            numbers["square_ratio"] = k
            numbers["centre_offset_after_square_ratio_m"] = rest
            if abs(k - 1.0) > tol.square_ratio_min and rest < min(tol.centre_warn_m, 0.5 * dc):
                candidates.append((rest + 0.25 * tol.centre_warn_m, "square", (
                    f"a wrong survey square size? the camera is {1.0 / k:.3f} x as far from "
                    f"the board as {rig_label} implies; a square of "
                    f"{1e3 * k * sc.board.square:.1f} mm instead of "
                    f"{1e3 * sc.board.square:.1f} mm (ratio {k:.3f}) would bring it within "
                    f"{1e3 * rest:.0f} mm of its nominal position: check "
                    f"calibration.survey_board.{name}.square"), {}))
            for other, osc in cameras.items():
                if other == name or other not in nominal:
                    continue
                scale = osc.board.square / sc.board.square * (
                    osc.intrinsics.K[0, 0] / intr.K[0, 0])
                R_to, t_to = (np.asarray(osc.poses[0][0], float),
                              np.asarray(osc.poses[0][1], float))
                d_other = float(np.linalg.norm(R_to @ (scale * c_b) + t_to
                                               - nominal[other].centre))
                if d_other < tol.centre_warn_m:
                    candidates.append((d_other, "swapped", (
                        f"swapped survey photos? with camera {other!r}'s surveyed board pose "
                        f"this photo puts the camera {1e3 * d_other:.0f} mm from {other!r}'s "
                        f"nominal position: check calibration.survey.{name} and "
                        f"calibration.survey.{other}"), {"swapped_with": other}))
                d_own = float(np.linalg.norm(R_to @ c_b + t_to - nom.centre))
                if d_own < tol.centre_warn_m:
                    candidates.append((d_own, "pose", (
                        f"a wrong survey pose? with camera {other!r}'s surveyed board pose the "
                        f"camera lands {1e3 * d_own:.0f} mm from its nominal position: check "
                        f"calibration.survey_board_pose.{name}"), {"pose_of": other}))
            if candidates:
                _, cause, why, extra = min(candidates, key=lambda c: c[0])
                numbers.update(extra)
        if not cause:
            cause = "pose"
            # The board pose that puts the camera at its nominal pose: T_tb = T_tc_nom T_cb.
            R_tb_n = nom.R_cam_tunnel.T @ R_cb
            t_tb_n = nom.R_cam_tunnel.T @ (t_cb - nom.t_cam_tunnel)
            dt = float(np.linalg.norm(t_tb_n - t_tb))
            dr = _angle_deg(R_tb_n, R_tb)
            numbers["implied_board_t"] = t_tb_n.tolist()
            numbers["implied_board_rvec"] = rotation_vector(R_tb_n).tolist()
            numbers["implied_board_offset_m"] = dt
            numbers["implied_board_rotation_deg"] = dr
            why = (f"a wrong survey pose? for the camera to sit at its nominal pose the board "
                   f"(first inner corner) would be at t = [{t_tb_n[0]:.3f}, {t_tb_n[1]:.3f}, "
                   f"{t_tb_n[2]:.3f}] m, {1e3 * dt:.0f} mm and {dr:.1f} deg from "
                   f"calibration.survey_board_pose.{name} (or {rig_label} is wrong)")
        level = "error" if err else "warn"
        out[name] = RigCheck(name, level, f"{what}: {why}", cause, numbers)
    return out


def rescaled_camera(camera: Camera, size: tuple[int, int], what: str = "the video") -> Camera:
    """The camera with its intrinsics rescaled to an image ``size`` (w, h) px, pixel centres kept
    (``u' + 0.5 = (u + 0.5) * w' / w``).

    Only a pure rescale is allowed: a size of another aspect ratio (a crop, or a sensor mode that
    drops rows) moves the principal point by an unknown amount, so it raises an
    :class:`InputError` naming the camera and both sizes. Sizes agree in aspect when each is
    within 1 px of the other scaled by the width's ratio (or the height's).
    """
    w, h = camera.image_size
    W, H = int(size[0]), int(size[1])
    if (w, h) == (W, H):
        return camera
    if abs(H - h * W / w) > 1.0 and abs(W - w * H / h) > 1.0:
        raise InputError(
            f"camera {camera.name!r}: {what} is {W}x{H} px but its calibration photos are "
            f"{w}x{h} px, another aspect ratio ({W / H:.3f} vs {w / h:.3f}): a cropped image "
            "cannot be mapped onto the calibration; calibrate the camera at the video's size "
            "(or record the video at the photos' size)")
    from dataclasses import replace

    K = camera.K.copy()
    sx, sy = W / w, H / h
    K[0, 0] *= sx
    K[1, 1] *= sy
    K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return replace(camera, K=K, image_size=(W, H))


def _video_size(path: Path) -> tuple[int, int] | None:
    """A video's frame size (w, h) px from its stream header, or None if it cannot be read (the
    video's own stage reports that)."""
    try:
        import av

        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            return int(stream.codec_context.width), int(stream.codec_context.height)
    except Exception:  # noqa: BLE001 - any unreadable video is the detector's to report
        return None


def _image_size(path: Path) -> tuple[int, int]:
    gray = _read_grey(path)
    return gray.shape[1], gray.shape[0]


#: ``[calibrate]`` settings and their kinds (see :func:`calibrate_experiment`).
CALIBRATE_SETTINGS = {"reject_factor": float, "reject_floor_px": float, "refine_corners": bool,
                      "rig_tolerance": float, "rig_check": str}
#: ``[calibrate] rig_check`` values: stop at an error (default), only warn, or skip the check.
RIG_CHECK_MODES = ("error", "warn", "off")


def _settings(section: dict[str, Any], path: Path) -> dict[str, Any]:
    allowed = CALIBRATE_SETTINGS
    out = {}
    for key, value in section.items():
        if key not in allowed:
            raise InputError(f"calibrate.{key}: unknown setting (known: {', '.join(allowed)})",
                             path)
        kind = allowed[key]
        if kind is float and (isinstance(value, bool) or not isinstance(value, int | float)
                              or not value > 0 or not np.isfinite(value)):
            raise InputError(f"calibrate.{key} must be a positive number, got {value!r}", path)
        if kind is bool and not isinstance(value, bool):
            raise InputError(f"calibrate.{key} must be true or false, got {value!r}", path)
        if key == "rig_check" and value not in RIG_CHECK_MODES:
            raise InputError(f"calibrate.rig_check must be one of {RIG_CHECK_MODES}, got "
                             f"{value!r}", path)
        out[key] = kind(value)
    return out


def _write_json(path: Path, data: dict[str, Any]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)
    return path


def _rig_is_given(exp: Any) -> bool:
    """Whether the experiment names a rig file (else the built-in CSIRO rig is the nominal)."""
    from fbtrack.models import read_toml

    models = read_toml(exp.path).get("models", {})
    return isinstance(models, dict) and "rig" in models


def calibrate_experiment(experiment_path: str | Path, progress: bool = True) -> Path:
    """Calibrate every camera of an experiment; write ``results/calibration.json`` and a picture
    per camera ``results/calibration_<camera>.png``. Returns the calibration file's path.

    Reads ``calibration.board`` (the hand-held intrinsics board), ``calibration.images.<camera>``
    (its photos), ``calibration.survey_board.<camera>`` (the camera's surveyed board, default
    ``calibration.board``), ``calibration.survey.<camera>`` (one photo, or a list, of that board
    at its surveyed pose), ``calibration.survey_board_pose.<camera>`` (``rvec`` rad and ``t`` m of
    R_tunnel_board / t_tunnel_board, optional ``sd_rot`` rad and ``sd_t`` m; one table for every
    photo or a list, one per photo) and the optional ``[calibrate]`` settings ``reject_factor``,
    ``reject_floor_px``, ``refine_corners``, ``rig_tolerance`` (a factor on
    :data:`RIG_TOLERANCE`), ``rig_check`` (``"error"``, ``"warn"``, ``"off"``).

    Every camera is then compared with the rig file (:func:`check_rig`): warnings go to
    ``warnings`` and ``rig_check`` in the file and to stderr (:class:`CalibrationWarning`); a
    camera far off stops the command with an :class:`InputError` listing every such camera
    (unless ``rig_check = "warn"``). A video (``[videos]``) of another aspect ratio than its
    camera's calibration photos is an error (:func:`rescaled_camera`). Nothing is written unless
    every camera calibrates and passes.
    """
    import warnings as _warnings

    from fbtrack.io.calibration import Calibration, write_calibration
    from fbtrack.plots.calibration import plot_calibration

    exp = load_experiment(experiment_path)
    settings = _settings(exp.section("calibrate"), exp.path)
    refine = settings.pop("refine_corners", True)
    tolerance = RIG_TOLERANCE.scaled(settings.pop("rig_tolerance", 1.0))
    rig_mode = settings.pop("rig_check", "error")
    cams = exp.cameras
    photos = getattr(exp, "survey_photos", None) or {
        c: [p] for c, p in exp.survey_images.items()}
    poses: dict[str, list[tuple[Any, ...]]] = {}
    # Check every input before the slow work, so a typo fails in a second, not after a camera.
    for cam in cams:
        if cam not in exp.board_images:
            raise InputError(f"calibration.images.{cam} is missing: no board photos for camera "
                             f"{cam!r}", exp.path)
        if not exp.board_images[cam]:
            raise InputError(f"calibration.images.{cam} matches no files", exp.path)
        if cam not in photos:
            raise InputError(f"calibration.survey.{cam} is missing: no photo of the board at its "
                             f"surveyed pose for camera {cam!r}", exp.path)
        for p in photos[cam]:
            if not p.is_file():
                raise InputError(f"survey image for camera {cam!r} not found", p)
        if cam not in exp.survey_board_pose:
            raise InputError(f"calibration.survey_board_pose.{cam} is missing (rvec, t of the "
                             "surveyed board)", exp.path)
        poses[cam] = _survey_poses(exp.survey_board_pose[cam], cam, len(photos[cam]), exp.path)
        if exp.survey_board(cam).is_charuco:
            try:
                charuco_board(exp.survey_board(cam))
            except InputError as exc:
                raise InputError(f"calibration.survey_board.{cam}: {exc.problem}",
                                 exp.path) from None
    if exp.board.is_charuco:
        try:
            charuco_board(exp.board)
        except InputError as exc:
            raise InputError(f"calibration.board: {exc.problem}", exp.path) from None
    for cam in cams:
        video = exp.videos.get(cam)
        size = _video_size(video) if video is not None and video.is_file() else None
        if size is not None:
            first = exp.board_images[cam][0]
            photo_size = _image_size(first)
            probe = Camera(cam, np.eye(3), np.zeros(5), np.eye(3), np.zeros(3), photo_size)
            try:
                rescaled_camera(probe, size, what=f"the video {video.name}")
            except InputError as exc:
                raise InputError(exc.problem, video) from None

    cameras, covs, sds, diags, results, surveyed = {}, {}, {}, {}, {}, {}
    for cam in cams:
        intr = calibrate_intrinsics(exp.board_images[cam], board=exp.board, refine=refine,
                                    progress=progress, label=cam, **settings)
        ext = extrinsics_from_images(photos[cam], intr, exp.survey_board(cam), poses[cam],
                                     refine=refine, label=cam)
        fps = exp.rig[cam].fps if cam in exp.rig.cameras else exp.rig.fps
        cameras[cam] = intr.camera(cam, ext.R_cam_tunnel, ext.t_cam_tunnel, fps)
        covs[cam] = ext.pose_cov
        sds[cam] = dict(intr.sd)
        d = intr.to_dict()
        for key in ("K", "dist", "image_size", "intrinsics_sd"):
            d.pop(key)
        d["warnings"] = intr.warnings + ext.warnings
        d["survey"] = ext.to_dict()
        d["survey"]["board"] = exp.survey_board(cam).describe()
        diags[cam] = d
        results[cam] = (intr, ext)
        surveyed[cam] = SurveyedCamera(cam, intr, ext, exp.survey_board(cam), poses[cam])
    stderr_lines = [w for cam in cams for w in results[cam][1].warnings
                    if "survey photo" in w]
    if rig_mode != "off":
        label = ("the rig file" if _rig_is_given(exp) else
                 "the built-in CSIRO rig (no models.rig given)")
        checks = check_rig(surveyed, exp.rig, tolerance, label)
        errors = [c.message for c in checks.values() if c.level == "error"]
        if errors and rig_mode == "error":
            raise InputError("calibration far from the rig description (set [calibrate] "
                             "rig_check = \"warn\" to accept it, or rig_tolerance to widen the "
                             "tolerances): " + "; ".join(errors), exp.path)
        for cam, check in checks.items():
            diags[cam]["rig_check"] = {"level": check.level, "cause": check.cause,
                                       **check.numbers}
            if check.level != "ok":
                diags[cam]["warnings"].append(check.message)
                stderr_lines.append(check.message)
    out = write_calibration(Calibration(cameras, covs, sds, diags),
                            exp.results_dir / "calibration.json")
    for line in stderr_lines:
        _warnings.warn(line, CalibrationWarning, stacklevel=2)
    for cam, (intr, ext) in results.items():
        plot_calibration(intr, exp.results_dir / f"calibration_{cam}.png", extrinsics=ext,
                         title=f"{exp.name}: camera {cam}",
                         extra_warnings=[w for w in diags[cam]["warnings"]
                                         if w not in intr.warnings + ext.warnings])
    return out


def _list_images(images_dir: Path) -> list[Path]:
    if not images_dir.exists():
        raise InputError("image folder not found", images_dir)
    if not images_dir.is_dir():
        raise InputError("not a folder (give the folder of board photos)", images_dir)
    paths = sorted(p for p in images_dir.iterdir()
                   if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    if not paths:
        raise InputError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in the folder", images_dir)
    return paths


def calibrate_folder(images_dir: str | Path, pattern: tuple[int, int] = (9, 6),
                     square: float = 0.025, out: str | Path | None = None, *,
                     plot: bool = True, progress: bool = False) -> Path:
    """Calibrate one camera from a folder of board photos (``fbtrack calibrate --images DIR``).

    Writes ``out`` (default ``<DIR>/calibration.json``): ``K`` (3x3), ``dist`` (k1, k2, p1, p2,
    k3), ``rms`` (px), ``image_size``, ``per_image`` errors, ``rejected`` images with reasons,
    ``intrinsics_sd``, ``intrinsics_cov``, ``distortion`` and ``warnings``; and, with ``plot``, a
    picture beside it (same name, ``.png``). Returns the JSON's path.
    """
    images_dir = Path(images_dir)
    paths = _list_images(images_dir)
    result = calibrate_intrinsics(paths, pattern=pattern, square=square, progress=progress)
    out = Path(out) if out is not None else images_dir / "calibration.json"
    data = {"format": "fbtrack-intrinsics", "version": 1, **result.to_dict()}
    _write_json(out, data)
    if plot:
        from fbtrack.plots.calibration import plot_calibration

        plot_calibration(result, out.with_suffix(".png"), title=f"{images_dir.name}")
    return out
