"""A camera's intrinsics from photographs of a chequerboard (or a ChArUco board).

Corners by :func:`fbtrack.calibrate.boards.detect_board`, ``cv2.calibrateCameraExtended`` with
the 5-term OpenCV distortion (k1, k2, p1, p2, k3), automatic rejection of outlier photographs (the
worst view whose RMS is far above the median is dropped and the fit repeated, the reason
recorded), the full 9 x 9 covariance of (fx, fy, cx, cy, k1, k2, p1, p2, k3) from the calibration
Jacobian (its diagonal agrees with OpenCV's standard deviations), warnings when the boards cover
too little of the image or show too few orientations, and which distortion terms are poorly
determined. Pixels are px, lengths m (``docs/conventions.md``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from fbtrack.board_spec import BoardSpec
from fbtrack.calibrate.boards import detect_board, object_points, read_grey
from fbtrack.errors import InputError
from fbtrack.geometry.camera import Camera
from fbtrack.geometry.rotation import rodrigues

#: Names of the intrinsic parameters, in the order of :attr:`IntrinsicResult.cov`.
INTRINSIC_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
DIST_NAMES = ("k1", "k2", "p1", "p2", "k3")
MIN_VIEWS = 3

_CAL_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-14)


# ---------------------------------------------------------------------------------------------
# Finding the board's size
# ---------------------------------------------------------------------------------------------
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
# The result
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
# The fit and its diagnostics
# ---------------------------------------------------------------------------------------------
def reprojection_residuals(obj: np.ndarray, img: np.ndarray, rvec: np.ndarray, tvec: np.ndarray,
               K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Detected minus reprojected corners (N, 2) px of board points ``obj`` (N, 3) m at the pose
    ``rvec`` (rad), ``tvec`` (m) through ``K`` (3, 3) px and ``dist`` (5,)."""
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
        gray = read_grey(p)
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
            v.residuals = reprojection_residuals(obj[v.ids], v.corners, v.rvec, v.tvec, K, dist)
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
                v.residuals = reprojection_residuals(obj[v.ids], v.corners, v.rvec, v.tvec, K, dist)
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
