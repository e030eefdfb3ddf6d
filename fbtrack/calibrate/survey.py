"""A camera's pose in the tunnel from photographs of a board at a surveyed pose.

``cv2.solvePnP`` (IPPE then Levenberg-Marquardt) composed with the surveyed pose, and the pose
covariance from the corner detector's measured error at the photo's square size
(:data:`CORNER_ERROR`, :class:`CornerErrorModel`) through the exact likelihood over the board's
tilt (a nearly face-on board's tilt/depth coupling, :func:`_pose_posterior`), plus the propagated
intrinsics and survey uncertainty, in the convention of :mod:`fbtrack.io.calibration`
(``R = Exp(d_omega) @ R0``, ``t = t0 + d_t``); several photos are fitted jointly
(:func:`extrinsics_from_images`). Also the surveyed pose as written in a file
(:func:`survey_pose_from_table`). Frames and names follow ``docs/conventions.md``; the board
frame is documented in :mod:`fbtrack.synth.boards` and ``docs/calibration.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from fbtrack.board_spec import BoardSpec
from fbtrack.calibrate.boards import board_object_points, detect_board, read_grey
from fbtrack.calibrate.intrinsics import IntrinsicResult, reprojection_residuals
from fbtrack.errors import InputError
from fbtrack.geometry.camera import Camera
from fbtrack.geometry.rotation import rodrigues, rotation_vector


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
    print) scales the model up (by the chi-square of its generalised least-squares residuals per
    degree of freedom, see :func:`extrinsics_from_corners`), never down.

    ChArUco corners (``cv2.aruco.CharucoDetector``, :data:`CHARUCO_ERROR`) were measured the
    same way (``run.py --corners --pattern charuco``: 60 + 60 photos of a 10 x 7 board, markers
    3/4 of a square, ``DICT_4X4_50``): below ~14 px squares the markers are mostly not found
    (65 of 125 and 45 of 105 tries missed); RMS per coordinate 14-22 px 0.202 / 0.208 (half /
    full resolution), 22-35 px 0.068 / 0.053, 35-65 px 0.044 / 0.042 (board mean 0.06, 0.01,
    0.009 px), steeper than the chessboard's: maximum likelihood on the photos' mean squares
    gives ``0.035 + 2.1e4 s^-4.07`` (bands 0.23, 0.071, 0.040; with the chessboard's power 1.7
    the best fit misses them, 0.17, 0.087, 0.042). The old rule, the chessboard's doubled,
    claimed 0.066 px at 14-22 px: 3x too small.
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
#: ChArUco's corners by ``cv2.aruco.CharucoDetector`` (measured: see :class:`CornerErrorModel`).
#: Its noise part measured apart (``experiments/survey_pose_mc/README.md``: 4 poses x 5 re-renders
#: at 18, 28 and 45 px squares, front camera at half resolution): the re-renders' scatter about
#: each corner's mean is 0.40 +- 0.09, 0.43 +- 0.03 and 0.38 +- 0.09 of the variance (the
#: chessboard's 0.12), so sqrt(0.4). Its common part (from the photos' board mean) is 0.02 +-
#: 0.02 and 0.004 +- 0.004 of the variance at 14-22 and 22-35 px (the chessboard's model: 0.020,
#: 0.010) and 0.021 +- 0.005 at 35-65 px (model 0.004): one shift of the board, which the PnP
#: absorbs in a rotation; the chessboard's is kept.
CHARUCO_ERROR = CornerErrorModel(floor_px=0.035, small_px=2.1e4, small_power=4.07,
                                 noise_fraction=0.63)
CORNER_ERROR: dict[str, CornerErrorModel] = {
    "chessboard": CornerErrorModel(),
    "charuco": CHARUCO_ERROR,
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
                             photo: np.ndarray, pose_group: np.ndarray,
                             phase: np.ndarray | None = None,
                             lock: np.ndarray | None = None, grid: np.ndarray | None = None,
                             polarity: np.ndarray | None = None) -> np.ndarray:
    """Covariance (2N, 2N) px^2 of N detected corners' errors, in the order of a flattened
    (N, 2) residual array (u0, v0, u1, v1, ...), by :class:`CornerErrorModel`.

    ``square_px`` (N,) each corner's local square (px), ``ids`` (N,) its board corner,
    ``photo`` (N,) which photo it is from, ``pose_group`` (N,) which board pose that photo
    shows: the bias is shared by the same corner in photos of one pose (and its common part by
    every corner of one pose), the noise by nothing.

    ``phase`` (N, 2) each corner's sub-pixel phase (its u, v modulo 1 px) and ``lock`` (N, 2)
    the fraction of its variance per coordinate that is **pixel-locked**
    (:func:`pixel_lock_fraction`): that part of the bias is one function of the corner's own
    sub-pixel phase for every corner of one pose, ``a_c cos(2 pi phi_c) + b_c sin(2 pi phi_c)``
    per coordinate c, so two corners' locked errors have the covariance
    ``lock sd_i sd_j cos(2 pi (phi_i - phi_j))``. It is taken out of the per-corner bias (at
    most all of it); without ``phase`` there is none.

    ``grid`` (N, 2) each corner's column and row (i, j) on the board and ``polarity`` (N, 2) the
    fraction of its variance per coordinate that follows the corner's **saddle polarity**
    ``s = (-1)^(i + j)`` (:func:`polarity_fraction`): adjacent corners of a chessboard are mirror
    images of each other, so a smooth change over the photo (its lighting gradient, its
    exposure) moves them in opposite directions, ``s_k (a + b x_k + c y_k) / |phi_k|`` per
    coordinate (``phi = (1, x, y)``, ``x, y`` the board position standardised; the division
    keeps each corner's variance), new in every photo: the covariance
    ``polarity sd_i sd_j s_i s_j phi_i . phi_j / (|phi_i| |phi_j|)``. Such a
    field is nearly orthogonal to the smooth fields a pose moves, so it hardly reaches the pose
    where independent errors of its size would. It is taken out of the sensor noise first (at
    most half of it: the other half stays independent), then out of the per-corner bias (at
    most all of what the locked term leaves); without ``grid`` there is none.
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
    own = (1.0 - nf2) * (1.0 - rho)  # the per-corner bias's share of the variance
    out = np.zeros((2 * len(sd), 2 * len(sd)))
    with_pol = grid is not None and polarity is not None
    if with_pol:
        ij = np.asarray(grid, float).reshape(-1, 2)
        sign = np.where(np.sum(ij, axis=1) % 2 == 0, 1.0, -1.0)
        phi = np.ones((len(sd), 3))
        for g in np.unique(photo):
            sel = photo == g
            z = ij[sel] - ij[sel].mean(axis=0)
            phi[sel, 1:] = z / np.maximum(z.std(axis=0), 1e-12)
        u = sign[:, None] * phi / np.linalg.norm(phi, axis=1, keepdims=True)
        kern = (u @ u.T) * (photo[:, None] == photo[None, :])
    for c in range(2):
        lam = (np.zeros(len(sd)) if phase is None or lock is None
               else np.clip(np.asarray(lock, float)[:, c], 0.0, own))
        # Half the sensor noise stays independent whatever the residuals say (it is, per pixel;
        # on the twin 72 % of the photo-to-photo part was), so the covariance stays definite.
        pol = (np.clip(np.asarray(polarity, float)[:, c], 0.0, 0.5 * nf2 + own - lam)
               if with_pol else np.zeros(len(sd)))
        pol_noise = np.minimum(pol, 0.5 * nf2)  # out of the noise first, then out of the bias
        corr = ((nf2 - pol_noise) * same_photo_corner + (1.0 - nf2) * rho[:, None] * same_group
                + (own - lam - (pol - pol_noise))[:, None] * same_corner)
        if with_pol:
            corr = corr + np.sqrt(pol[:, None] * pol[None, :]) * kern
        if phase is not None and lock is not None:
            ph = 2.0 * np.pi * np.asarray(phase, float)[:, c]
            corr = corr + (np.sqrt(lam[:, None] * lam[None, :]) * same_group
                           * np.cos(ph[:, None] - ph[None, :]))
        out[c::2, c::2] = corr * sd[:, None] * sd[None, :]
    return out


def pixel_lock_fraction(residuals: np.ndarray, sd: np.ndarray, phase: np.ndarray,
                        group: np.ndarray, min_corners: int = 12) -> np.ndarray:
    """Each corner's pixel-locked fraction of its error variance per coordinate (N, 2), as its
    pose's residuals show it.

    ``cornerSubPix`` on a few pixels of a sampled, blurred saddle is biased by a periodic
    function of the corner's sub-pixel phase ("pixel locking"): on the twin's face-on board
    (10.7 px squares) the first harmonic of a coordinate's own phase explains 84 % of its error
    variance (the second adds 1.5 %); on the top camera's jig (tilted 40 deg) 68 % of v's and
    12 % of u's. A pose fit hardly absorbs such a rough pattern, so it stays in the residuals:
    per pose group and coordinate the normalised residuals ``z = r / sd`` (``residuals``
    (N, 2) px, ``sd`` (N,) px the model's 1-sigma) are regressed on ``(1, cos 2 pi phi,
    sin 2 pi phi)`` (``phase`` (N, 2), px modulo 1); the locked fraction is the first harmonic's
    variance ``(a^2 + b^2) / 2`` less what independent errors would put there by chance
    (``2 var(z) / n``), over ``var(z)``, in [0, 1]. A group of fewer than ``min_corners`` corners
    gets 0 (independent errors, the safe side).
    """
    res = np.asarray(residuals, float).reshape(-1, 2)
    sd = np.asarray(sd, float).reshape(-1)
    ph = 2.0 * np.pi * np.asarray(phase, float).reshape(-1, 2)
    group = np.asarray(group).reshape(-1)
    out = np.zeros((len(res), 2))
    for g in np.unique(group):
        sel = group == g
        n = int(sel.sum())
        if n < min_corners:
            continue
        for c in range(2):
            z = res[sel, c] / sd[sel]
            X = np.c_[np.ones(n), np.cos(ph[sel, c]), np.sin(ph[sel, c])]
            coef = np.linalg.lstsq(X, z, rcond=None)[0]
            var = float(np.mean((z - z.mean()) ** 2))
            if var <= 0:
                continue
            locked = 0.5 * float(coef[1] ** 2 + coef[2] ** 2) - 2.0 * var / n
            out[sel, c] = float(np.clip(locked / var, 0.0, 1.0))
    return out


def polarity_fraction(residuals: np.ndarray, sd: np.ndarray, grid: np.ndarray,
                      phase: np.ndarray, photo: np.ndarray, min_corners: int = 12) -> np.ndarray:
    """Each corner's fraction of its error variance per coordinate (N, 2) that follows its saddle
    polarity ``s = (-1)^(i + j)`` over the board, as the photo's residuals show it (the term of
    :func:`survey_corner_covariance`).

    On the twin's flat board (top camera, 10.7 px squares) the error's photo-to-photo part is
    correlated -0.25 between a corner and its row or column neighbour and +0.2-0.3 with its
    diagonal one: a chequer of signs over the board. Per photo and coordinate the normalised
    residuals ``z = r / sd`` (``residuals`` (N, 2) px, ``sd`` (N,) px) are regressed on
    ``(1, cos 2 pi phi, sin 2 pi phi, s (1, x, y) / |(1, x, y)|)`` (``phase`` (N, 2) px modulo
    1, as :func:`pixel_lock_fraction`; ``grid`` (N, 2) the corners' (i, j), ``x, y``
    standardised):
    the fraction is the polarity terms' share of ``var(z)`` less what independent errors would
    put there by chance (``3 v / n``, ``v`` the variance the regression leaves), in [0, 1];
    a photo of fewer than ``min_corners`` corners gets 0.
    """
    res = np.asarray(residuals, float).reshape(-1, 2)
    sd = np.asarray(sd, float).reshape(-1)
    ij = np.asarray(grid, float).reshape(-1, 2)
    ph = 2.0 * np.pi * np.asarray(phase, float).reshape(-1, 2)
    photo = np.asarray(photo).reshape(-1)
    sign = np.where(np.sum(ij, axis=1) % 2 == 0, 1.0, -1.0)
    out = np.zeros((len(res), 2))
    for g in np.unique(photo):
        sel = photo == g
        n = int(sel.sum())
        if n < min_corners:
            continue
        xy = ij[sel] - ij[sel].mean(axis=0)
        xy = xy / np.maximum(xy.std(axis=0), 1e-12)
        S = np.c_[np.ones(n), xy]
        S = sign[sel, None] * S / np.linalg.norm(S, axis=1, keepdims=True)
        for c in range(2):
            z = res[sel, c] / sd[sel]
            X = np.c_[np.ones(n), np.cos(ph[sel, c]), np.sin(ph[sel, c]), S]
            coef = np.linalg.lstsq(X, z, rcond=None)[0]
            var = float(np.mean((z - z.mean()) ** 2))
            if var <= 0:
                continue
            rest = float(np.sum((z - X @ coef) ** 2)) / max(n - X.shape[1], 1)
            part = float(np.mean((S @ coef[3:]) ** 2)) - 3.0 * rest / n
            out[sel, c] = float(np.clip(part / var, 0.0, 1.0))
    return out


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


#: Gauss-Newton steps at most per grid node of :func:`_pose_posterior`'s profile.
_PROFILE_STEPS = 8


def _skew_many(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices (G, 3, 3) of vectors (G, 3)."""
    k = np.zeros(v.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return k


def _rodrigues_many(rvec: np.ndarray) -> np.ndarray:
    """:func:`~fbtrack.geometry.rotation.rodrigues` of rotation vectors (G, 3) rad: (G, 3, 3)."""
    theta = np.linalg.norm(rvec, axis=-1)
    small = theta < 1e-12
    k = _skew_many(rvec / np.where(small, 1.0, theta)[:, None])
    s = np.where(small, 1.0, np.sin(theta))[:, None, None]
    c = np.where(small, 0.0, 1.0 - np.cos(theta))[:, None, None]
    return np.eye(3) + s * k + c * (k @ k)


def _rotation_vectors(R: np.ndarray) -> np.ndarray:
    """:func:`~fbtrack.geometry.rotation.rotation_vector` of rotations (G, 3, 3): (G, 3) rad."""
    cos_theta = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(cos_theta)
    w = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]],
                 axis=1)
    small = theta < 1e-9
    out = np.where(small[:, None], w / 2.0, w * theta[:, None] / np.where(
        small, 1.0, 2.0 * np.sin(theta))[:, None])
    for g in np.flatnonzero(np.pi - theta < 1e-6):  # near 180 deg: the scalar function's axis
        out[g] = rotation_vector(R[g])
    return out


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

    def poses(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`pose` of perturbations (G, 6): R' (G, 3, 3), t' (G, 3), and the two factors
        of Q, ``Exp(tau1 e1 + tau2 e2)`` and ``Exp(psi e3)`` (G, 3, 3)."""
        tau_rot = _rodrigues_many(p[:, :2] @ self.E[:, :2].T)
        psi_rot = _rodrigues_many(p[:, 2:3] * self.E[:, 2])
        Q = tau_rot @ psi_rot
        return Q @ self.R, Q @ (self.t - self.m) + self.m + p[:, 3:6], tau_rot, psi_rot


def _pose_posterior(P: np.ndarray, uv: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray,
                    dist: np.ndarray, cov_uv: np.ndarray, convention: Any
                    ) -> tuple[np.ndarray, dict[str, Any]]:
    """Covariance (6, 6) of the PnP pose about its estimate (R (3, 3), t (3,): target frame to
    camera) from the corners' likelihood, without the small-tilt shortcut of one linearisation.

    ``P`` (N, 3) the target's points (m), ``uv`` (N, 2) their detections (distorted px),
    ``cov_uv`` (2N, 2N) the detections' covariance (:func:`survey_corner_covariance`),
    ``convention(R', t')`` the 6-vectors (d_omega rad, d_t m) (G, 6) of poses ``(R', t')``
    (G, 3, 3), (G, 3) (or one pose, (3, 3), (3,)) of the same kind as (R, t) in the
    calibration file's convention, relative to the estimate.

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

    def whitened(p: np.ndarray, tilt: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Whitened residuals (G, 2N) and Jacobians (G, 2N, 6) in p at perturbations p (G, 6)
        (every grid node at once: one projection of all their points); the tilt's two columns
        only with ``tilt`` (zero otherwise: the profile holds the tilt fixed)."""
        G = len(p)
        R_, t_, tau_rot, psi_rot = pert.poses(p)
        X = P @ R_.transpose(0, 2, 1) + t_[:, None, :]  # (G, N, 3)
        proj, jac = cv2.projectPoints(X.reshape(-1, 3), zeros, zeros, K, dist)
        r = (uv - proj.reshape(G, -1, 2)).reshape(G, -1)
        JX = jac[:, 3:6]  # d(u, v)_k / d X_k
        JX3 = JX.reshape(G, -1, 2, 3)
        cols = np.zeros(r.shape + (6,))
        rel = X - (m + p[:, 3:6])[:, None, :]  # Q (Xc - m)
        for a in range(2 if tilt else 0):
            # d X / d tau_a ~ (E_a x) Q (Xc - m): left rotation about the centroid.
            cols[:, :, a] = np.einsum("gkij,gkj->gki", JX3, rel @ skew_T[a]).reshape(G, -1)
        # d X / d psi = tau_rot (e3 x (Exp(psi e3)(Xc - m))) = Q' ... exact for the right factor.
        inner = (Xc - m) @ psi_rot.transpose(0, 2, 1)
        dX = (inner @ skew_T[2]) @ tau_rot.transpose(0, 2, 1)
        cols[:, :, 2] = np.einsum("gkij,gkj->gki", JX3, dX).reshape(G, -1)
        cols[:, :, 3:6] = JX.reshape(G, -1, 3)
        # One product for every node (a stack of small products runs BLAS once per node).
        Wcols = (Wh @ cols.transpose(1, 0, 2).reshape(len(Wh), -1)).reshape(len(Wh), G, 6)
        return r @ Wh.T, -Wcols.transpose(1, 0, 2)

    def profile(tau: np.ndarray, p4: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """chi2 (G,), the profiled (psi, d) (G, 4) and their conditional covariance (G, 4, 4)
        at tilts tau (G, 2), by Gauss-Newton from p4 (G, 4), each node until its step is below
        1e-9 (rad, m)."""
        p = np.c_[tau, p4]
        active = np.arange(len(p))
        for _ in range(_PROFILE_STEPS):
            r, J = whitened(p[active])
            # The least-squares step by QR, node by node in one call (lstsq's, to rounding).
            q, rr = np.linalg.qr(J[:, :, 2:])
            step = np.linalg.solve(rr, -np.einsum("gki,gk->gi", q, r)[..., None])[..., 0]
            p[active, 2:] += step
            moving = (np.max(np.abs(step[:, 1:]), axis=1) >= 1e-9) | (np.abs(step[:, 0]) >= 1e-9)
            active = active[moving]
            if not len(active):
                break
        r, J = whitened(p)
        J4 = J[:, :, 2:]
        return np.sum(r * r, axis=1), p[:, 2:].copy(), np.linalg.inv(
            J4.transpose(0, 2, 1) @ J4)

    r0, J0 = (a[0] for a in whitened(np.zeros((1, 6)), tilt=True))
    info = J0.T @ J0
    cov_p = np.linalg.inv(info)
    A6 = _numeric_jacobian(lambda p: convention(*pert.pose(p))[0], np.zeros(6), h=1e-7)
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
    # The linearised profile: (psi, d) = start + slope @ tau.
    start = np.linalg.lstsq(J0[:, 2:], -r0, rcond=None)[0]
    slope = np.linalg.lstsq(J0[:, 2:], -J0[:, :2], rcond=None)[0]
    n_side = 15
    best_chi2 = float(r0 @ r0)
    for _ in range(5):
        a = np.linspace(-half, half, n_side)
        nodes = [(x, y) for x in a for y in a]
        taus = np.array(nodes) @ L.T
        # All nodes at once, each from the linearised profile at its tilt (the conditional
        # mean of (psi, d) given tau at the estimate); Gauss-Newton reaches the optimum it
        # reached node by node from a neighbour's (tests/test_survey_posterior.py: to 1e-10).
        chi2s, p4s, covs = profile(taus, start + taus @ slope.T)
        means = convention(*pert.poses(np.c_[taus, p4s])[:2])
        dets = np.linalg.slogdet(covs)[1]
        logw = -0.5 * (chi2s - min(chi2s.min(), best_chi2)) + 0.5 * dets
        w = np.exp(logw - logw.max())
        w /= w.sum()
        edge = np.array([abs(x) == half or abs(y) == half for x, y in nodes])
        if w[edge].max() < 1e-3 * w.max():
            break
        half *= 2.0
    A4 = A6[:, 2:]
    cov = A4 @ np.einsum("g,gij->ij", w, covs) @ A4.T + (w[:, None] * means).T @ means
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
    # The detector's pixel locking (issue 13): most of a face-on board's corner error is a
    # periodic function of each corner's sub-pixel phase, measured from the photo's own
    # residuals and given its covariance; on a regular grid it averages out of the smooth
    # fields that pin the pose (on the top camera's flat board this covariance reproduced the
    # white-weighted fit's error to 2 %, and weighting by it halved that error).
    phase = np.mod(np.asarray(corners, float), 1.0)
    lock = pixel_lock_fraction(res, model.sd(square), phase, group)
    nx = board.inner_corners[0]
    grid = np.c_[np.asarray(ids, int) % nx, np.asarray(ids, int) // nx]
    pol = polarity_fraction(res, model.sd(square), grid, phase, photo)
    cov = survey_corner_covariance(model, square, ids, photo, group, phase=phase, lock=lock,
                                   grid=grid, polarity=pol)
    # The residuals scale the model up by its maximum-likelihood scale: the chi-square of the
    # generalised least-squares residuals per degree of freedom. The unweighted ratio
    # SSR / E[SSR] is decided by the largest-variance part of the error, the locked pattern,
    # whose amplitude varies from board to board (a face-on, square-on board locks harder than
    # the model's random boards) but hardly reaches the pose; it scaled the rest with it.
    r = np.asarray(res, float).reshape(-1)
    chol = np.linalg.cholesky(cov)
    Jw = np.linalg.solve(chol, Jp)
    rw = np.linalg.solve(chol, r)
    rw = rw - Jw @ np.linalg.lstsq(Jw, rw, rcond=None)[0]
    chi2_dof = float(rw @ rw) / max(2 * n - Jp.shape[1], 1)
    sd_rms = float(np.sqrt(np.trace(cov) / (2 * n)))
    scale = max(1.0, float(np.sqrt(chi2_dof)), float(sigma_floor) / sd_rms)
    cov = scale ** 2 * cov
    return cov, {"model": "CornerErrorModel", "square_px": float(np.median(square)),
                 "square_px_range": [float(square.min()), float(square.max())],
                 "model_sd_px": sd_rms, "common_fraction": model.common(np.median(square)),
                 "scale": scale, "chi2_dof": chi2_dof, "sigma_px": scale * sd_rms,
                 "residual_sigma_px": sigma_res,
                 "pixel_lock": np.round(lock.mean(axis=0), 4).tolist(),
                 "polarity": np.round(pol.mean(axis=0), 4).tolist()}


#: A survey placement is called nearly singular when the posterior centre sd exceeds this
#: fraction of the camera's distance from the board, or the exact likelihood's centre sd (the
#: corners' part) exceeds the linearised one by :data:`DEGENERATE_SD_RATIO` (the pose is then
#: not Gaussian).
DEGENERATE_CENTRE_FRACTION = 0.005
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
    # The exact likelihood against one linearisation, for the camera centre (what the warning
    # is about): a pose parameter of tiny sd that the tilt likelihood widens (a roll on a
    # 46 deg jig whose centre sd moved 4 %) is no degeneracy.
    sd_corners = np.sqrt(np.linalg.eigvalsh(Jc @ post["cov_about_mean"] @ Jc.T).clip(0))
    centre_ratio = float(sd_corners.max() / max(sd_lin.max(), 1e-300))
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
           "centre_posterior_over_linearised": centre_ratio,
           "nearly_singular": bool(sd_post.max() > DEGENERATE_CENTRE_FRACTION * distance
                                   or centre_ratio > DEGENERATE_SD_RATIO)}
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
    at each corner's local square size in px with the pixel-locked part measured from the
    photo's residuals (:func:`pixel_lock_fraction`), scaled up by ``k = max(1, sqrt(chi2 /
    (2N - 6)), sigma_floor / model rms)`` where the residuals are larger than the model
    predicts (``chi2`` of the generalised least-squares residuals under that covariance: its
    maximum-likelihood scale); without it (corners known to carry
    independent noise only), sigma from the PnP residuals (``sum r^2 / (2N - 6)``), at least
    ``sigma_floor`` px. The corners' part of the covariance is then the exact likelihood's over
    the board's tilt, not one linearisation (:func:`_pose_posterior`: a nearly face-on board's
    tilt and the camera's swing about it are poorly pinned, and the linearised covariance at
    the estimate is too small exactly when the estimate is most tilted), and the pose reported
    is that likelihood's mean, the corners' covariance the one about it (on a well-tilted board
    both are the least-squares fit's and its linearised covariance); where it exceeds the
    linearised one by more than 1.5x, or the centre's sd exceeds 0.5 % of the distance, a warning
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
        r = reprojection_residuals(obj, corners, rv, tv, K, dist)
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
        """(d_omega, d_t) (G, 6) of the camera's tunnel pose for board poses R_cb (G, 3, 3),
        t_cb_ (G, 3) (or one: (3, 3), (3,))."""
        R = R_cb.reshape(-1, 3, 3) @ R_tb.T
        return np.c_[_rotation_vectors(R @ R0.T), t_cb_.reshape(-1, 3) - R @ t_tb - t0]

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
    gray = read_grey(image)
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
    res = reprojection_residuals(P, Q, rv, tv, K, dist)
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
    _, post = _pose_posterior(P, Q, R0, t0, K, dist, cov_uv, lambda R_, t_: np.c_[
        _rotation_vectors(R_.reshape(-1, 3, 3) @ R0.T), t_.reshape(-1, 3) - t0])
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
# The surveyed pose as written in a file
# ---------------------------------------------------------------------------------------------
def survey_pose_from_table(table: Any, cam: str, path: Path,
                           key: str | None = None) -> tuple[np.ndarray, np.ndarray, Any, Any]:
    """A surveyed board pose from its table (``rvec`` rad, ``t`` m of ``R_tunnel_board``,
    ``t_tunnel_board``; optional ``sd_rot`` rad, ``sd_t`` m, scalar or per axis) as
    ``(R_tunnel_board (3, 3), t_tunnel_board (3,), sd_rot (3,), sd_t (3,))``; InputError naming
    ``key`` (default ``calibration.survey_board_pose.<cam>``) and ``path``."""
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


def survey_poses_from_table(value: Any, cam: str, n_photos: int, path: Path
                            ) -> list[tuple[Any, ...]]:
    """``calibration.survey_board_pose.<cam>``: one table (every photo's board at that pose) or a
    list of tables, one per survey photo."""
    key = f"calibration.survey_board_pose.{cam}"
    if isinstance(value, list):
        if len(value) != n_photos:
            raise InputError(f"{key} lists {len(value)} poses but calibration.survey.{cam} has "
                             f"{n_photos} photo(s) (give one pose per photo, or one table for "
                             "all)", path)
        return [survey_pose_from_table(v, cam, path, f"{key}[{k}]") for k, v in enumerate(value)]
    return [survey_pose_from_table(value, cam, path)]
