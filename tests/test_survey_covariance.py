"""The surveyed pose's covariance against truth: the top camera's board flat on the screen.

A flat board seen face-on 5.6 m away (40 mm squares, ~10.7 px at half resolution) pins the
camera's distance but hardly its tilt; the linearised PnP covariance with independent corner
noise (the covariance before issue 13) claims little exactly when the estimate is most tilted.
Ten seeded renders of the twin, each with the board slid and turned a little on the screen (a new
pixel phase, so a new detector bias), calibrated with the true intrinsics: the normalised errors
of the camera centre under the stated covariance must have a chi-square within its bounds, and
the pre-issue-13 least-squares pose with its linearised white-noise covariance must not (so this
test can fail). On these seeds: sum of the squared Mahalanobis distances 29.9 now (2026-12-25:
with the saddle-polarity term; 20.9 with the pixel-locked covariance and the residuals'
maximum-likelihood scale alone, 34.6 with the white per-corner model), 94.2 before, against
chi-square(30) bounds 11.6-59.7 at 0.1 % / 99.9 %; ~5 s.

The pixel locking itself (:func:`fbtrack.calibrate.survey.pixel_lock_fraction`, the locked term
of :func:`fbtrack.calibrate.survey.survey_corner_covariance`) against synthetic errors of a known
locked fraction; the saddle-polarity term (:func:`fbtrack.calibrate.survey.polarity_fraction`)
likewise, and the stated sd across the line of sight against the estimates' spread on corner
errors of a known make (the flat board's conservatism, issue 13).
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.stats import chi2

from fbtrack.board_spec import BoardSpec
from fbtrack.calibrate import CORNER_ERROR, board_object_points, extrinsics_from_corners, find_board
from fbtrack.calibrate.survey import (
    pixel_lock_fraction,
    polarity_fraction,
    survey_corner_covariance,
)
from fbtrack.geometry.rotation import rodrigues
from fbtrack.models import load_rig, load_tunnel
from fbtrack.synth import boards as B

N_DRAWS = 10
CAM = load_rig().scaled(0.5)["top"]
DIST = np.asarray(CAM.dist, float)


def linearised_white_pose(corners: np.ndarray, board: BoardSpec, R_tb: np.ndarray,
                           t_tb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The survey pose as before issue 13: least-squares PnP (IPPE, both solutions refined,
    the better kept), its corner covariance ``sigma_res^2 (Jp^T Jp)^-1`` linearised at the
    estimate. Returns the camera centre (3,) m and its covariance (3, 3) m^2."""
    obj = board_object_points(board)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
    _, rvs, tvs, _ = cv2.solvePnPGeneric(obj, corners, CAM.K, DIST, flags=cv2.SOLVEPNP_IPPE)
    best = None
    for rv, tv in zip(rvs, tvs, strict=True):
        rv, tv = cv2.solvePnPRefineLM(obj, corners, CAM.K, DIST, rv.copy(), tv.copy(), crit)
        res = corners - cv2.projectPoints(obj, rv, tv, CAM.K, DIST)[0].reshape(-1, 2)
        if best is None or np.sum(res ** 2) < best[0]:
            best = (float(np.sum(res ** 2)), rv.reshape(3), tv.reshape(3))
    ssr, rv, tv = best
    _, jac = cv2.projectPoints(obj, rv, tv, CAM.K, DIST)
    Jp = jac[:, :6]
    cov = ssr / (2 * len(obj) - 6) * np.linalg.inv(Jp.T @ Jp)

    def centre(x: np.ndarray) -> np.ndarray:
        """Camera centre in the tunnel frame for the board pose x = (rvec, t)."""
        return R_tb @ (-rodrigues(x[:3]).T @ x[3:]) + t_tb

    x0 = np.r_[rv, tv]
    J = np.stack([(centre(x0 + e) - centre(x0 - e)) / 2e-7 for e in 1e-7 * np.eye(6)], 1)
    return centre(x0), J @ cov @ J.T


def test_flat_top_board_centre_covariance_is_honest():
    board = BoardSpec(square=0.04)
    R0, t0 = B.surveyed_board_pose("top", load_tunnel(), board, placement="window")
    c0 = R0 @ B.board_centre(board) + t0
    obj = board_object_points(board)
    rng = np.random.default_rng(5)
    w, h = CAM.image_size
    m2_new, m2_old = [], []
    for _ in range(N_DRAWS):
        R_tb = R0 @ rodrigues(np.array([0, 0, rng.uniform(-0.1, 0.1)]))
        t_tb = c0 + R0 @ np.r_[rng.uniform(-0.02, 0.02, 2), 0] - R_tb @ B.board_centre(board)
        R, t = B.survey_camera_board_pose(CAM, R_tb, t_tb)
        img = B.render_board_image(CAM, board, R, t, rng, blur=0.5,
                                   background=B._background_image(rng, (w, h), level=0.18))
        c = find_board(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), board.inner_corners)
        assert c is not None and len(c) == len(obj)
        r = extrinsics_from_corners(c, CAM.K, CAM.dist, board, R_tb, t_tb,
                                    corner_error=CORNER_ERROR["chessboard"])
        err = r.centre - CAM.centre
        m2_new.append(float(err @ np.linalg.solve(r.centre_cov, err)))
        c_old, C_old = linearised_white_pose(c, board, R_tb, t_tb)
        err_old = c_old - CAM.centre
        m2_old.append(float(err_old @ np.linalg.solve(C_old, err_old)))
        # One flat board is nearly singular, and fbtrack says so.
        assert r.information["nearly_singular"]
        assert any("nearly leaves the pose undetermined" in x for x in r.warnings)
    lo, hi = chi2.ppf([0.001, 0.999], 3 * N_DRAWS)
    assert lo < sum(m2_new) < hi, (sum(m2_new), lo, hi, m2_new)
    # The covariance before issue 13 is too small on the same photos.
    assert sum(m2_old) > hi, (sum(m2_old), m2_old)


def _grid_phases(n: int, step: float, rng: np.random.Generator, turn: float = 0.0
                 ) -> np.ndarray:
    """Sub-pixel phases (n, 2) of a face-on 9-column grid of ``step`` px squares turned by
    ``turn`` rad in the image, at a random offset."""
    k = np.arange(n)
    x, y = k % 9 - 4.0, k // 9 - 2.5
    c, s = np.cos(turn), np.sin(turn)
    uv = step * np.c_[c * x - s * y, s * x + c * y] + rng.uniform(0, 1, 2)
    return np.mod(uv, 1.0)


def test_pixel_lock_fraction_recovers_a_known_fraction():
    rng = np.random.default_rng(3)
    n, sd = 54, np.full(54, 0.05)
    est = {0.0: [], 0.5: [], 0.85: []}
    for lam in est:
        for _ in range(200):
            ph = _grid_phases(n, 10.7, rng)
            amp = np.sqrt(2 * lam) * 0.05   # a cos(.) of amplitude A has variance A^2 / 2
            shift = rng.uniform(0, 2 * np.pi, 2)
            locked = amp * np.cos(2 * np.pi * ph + shift)
            res = locked + np.sqrt(1 - lam) * 0.05 * rng.standard_normal((n, 2))
            est[lam].append(pixel_lock_fraction(res, sd, ph, np.zeros(n, int))[0])
    for lam, e in est.items():
        mean = np.mean(e, axis=0)
        assert np.all(np.abs(mean - lam) < 0.05), (lam, mean)
    # Independent errors: no locking claimed, on average within chance.
    assert np.mean(est[0.0]) < 0.03
    # Too few corners: the safe side (independent errors).
    small = pixel_lock_fraction(res[:8], sd[:8], ph[:8], np.zeros(8, int))
    assert np.all(small == 0.0)


def test_locked_covariance_keeps_each_corners_variance_and_cancels_on_smooth_fields():
    rng = np.random.default_rng(4)
    n = 54
    ph = _grid_phases(n, 10.7, rng)
    model = CORNER_ERROR["chessboard"]
    square, ids, zeros = np.full(n, 10.7), np.arange(n), np.zeros(n, int)
    white = survey_corner_covariance(model, square, ids, zeros, zeros)
    lock = np.full((n, 2), 0.8)
    locked = survey_corner_covariance(model, square, ids, zeros, zeros, phase=ph, lock=lock)
    assert np.allclose(np.diag(locked), np.diag(white))       # same total per corner
    assert np.all(np.linalg.eigvalsh(locked) > 0)
    # Two corners at one phase share their locked error; half a period apart it is opposite.
    i, j = 0, 1
    ph2 = ph.copy()
    ph2[j] = ph2[i]
    same = survey_corner_covariance(model, square, ids, zeros, zeros, phase=ph2, lock=lock)
    ph2[j] = np.mod(ph2[i] + 0.5, 1.0)
    opposite = survey_corner_covariance(model, square, ids, zeros, zeros, phase=ph2, lock=lock)
    common = white[0, 2]
    assert np.isclose(same[0, 2] - common, 0.8 * white[0, 0], rtol=1e-9)
    assert np.isclose(opposite[0, 2] - common, -0.8 * white[0, 0], rtol=1e-9)
    # The covariance is that of sampled errors: one a cos + b sin of each coordinate's phase
    # for the whole board (a, b ~ N(0, lock sd^2)), plus the rest of the white model.
    sd = model.sd(10.7)
    ab = rng.standard_normal((4000, 2, 2)) * np.sqrt(0.8) * sd
    locked_err = (ab[:, None, :, 0] * np.cos(2 * np.pi * ph)[None]
                  + ab[:, None, :, 1] * np.sin(2 * np.pi * ph)[None]).reshape(4000, -1)
    rest = white - 0.8 * sd ** 2 * np.eye(2 * n)
    e = locked_err + rng.multivariate_normal(np.zeros(2 * n), rest, 4000)
    k = np.arange(n)
    x = (k % 9 - 4.0) / 4.0
    f = np.zeros(2 * n)
    f[0::2] = x ** 2 - np.mean(x ** 2)
    f[1::2] = x * (k // 9 - 2.5) / 2.5
    assert abs(np.var(e @ f) / (f @ locked @ f) - 1) < 0.1, (np.var(e @ f), f @ locked @ f)
    # A smooth field over the board (x^2 in u, x y in v: the keystone that pins a face-on
    # board's tilt) sees what the phases make of the locked error: on a grid turned 0.05 rad
    # they sweep the period and it averages out (a quarter of independent errors' variance);
    # turned 0.1 rad, 10.7 px squares shift 1.07 px a row, every column's corners are nearly
    # at one phase and it adds up (1.8x).
    ratios = []
    for turn in (0.05, 0.1):
        ph_t = _grid_phases(n, 10.7, np.random.default_rng(4), turn)
        L = survey_corner_covariance(model, square, ids, zeros, zeros, phase=ph_t, lock=lock)
        ratios.append((f @ L @ f) / (f @ white @ f))
    assert ratios[0] < 0.4 and ratios[1] > 1.3, ratios
    # The lock is taken out of the per-corner bias, never out of the sensor noise.
    over = survey_corner_covariance(model, square, ids, zeros, zeros, phase=ph,
                                    lock=np.ones((n, 2)))
    own = (1 - model.noise_fraction ** 2) * (1 - model.common(10.7))
    expect = survey_corner_covariance(model, square, ids, zeros, zeros, phase=ph,
                                      lock=np.full((n, 2), own))
    assert np.allclose(over, expect)


def _scale_of(corners: np.ndarray, obj: np.ndarray, board: BoardSpec) -> tuple[float, float]:
    """The corner model's scale as the survey fit sets it (:func:`fbtrack.calibrate.survey.
    _corner_cov` on the least-squares PnP's residuals), and the unweighted residuals' RMS over
    the model's sd."""
    from fbtrack.calibrate.survey import _corner_cov
    _, rv, tv = cv2.solvePnP(obj, corners, CAM.K, DIST)
    rv, tv = cv2.solvePnPRefineLM(obj, corners, CAM.K, DIST, rv, tv)
    proj, jac = cv2.projectPoints(obj, rv, tv, CAM.K, DIST)
    res, Jp = corners - proj.reshape(-1, 2), jac[:, :6]
    n = len(obj)
    model = CORNER_ERROR["chessboard"]
    _, info = _corner_cov(corners, np.arange(n), board, model, res, Jp,
                          np.linalg.inv(Jp.T @ Jp), np.zeros(n, int), np.zeros(n, int), 0.0)
    return info["scale"], float(np.sqrt(np.sum(res ** 2) / (2 * n - 6)) / info["model_sd_px"])


def test_residual_scale_is_the_likelihoods_not_the_locked_patterns():
    """The corner model is scaled up by the chi-square per degree of freedom of the generalised
    least-squares residuals (its maximum-likelihood scale): corners twice as noisy as the model
    everywhere ask for ~2x; a locked pattern 1.5x the model's variance over the rest at the
    model's level (a face-on, square-on board locking harder than the model's boards) asks for
    ~1x, where the unweighted residuals said ~1.3x and scaled the rest with them (seed 8:
    2.05, 1.12 and 1.31)."""
    board = BoardSpec(square=0.04)
    R_tb, t_tb = B.surveyed_board_pose("top", load_tunnel(), board, placement="window")
    obj = board_object_points(board)
    R, t = B.survey_camera_board_pose(CAM, R_tb, t_tb)
    truth = cv2.projectPoints(obj, cv2.Rodrigues(R)[0], t, CAM.K, DIST)[0].reshape(-1, 2)
    model = CORNER_ERROR["chessboard"]
    sd = float(model.sd(10.7))
    own = (1 - model.noise_fraction ** 2) * (1 - model.common(10.7))
    rng = np.random.default_rng(8)
    n = len(obj)
    white, locked, ratio = [], [], []
    for _ in range(5):
        white.append(_scale_of(truth + 2.0 * sd * rng.standard_normal((n, 2)), obj, board)[0])
        # The locked error a function of the corner's detected phase (a fixed point: its
        # slope 2 pi amp ~ 0.5 < 1), so that the model's phases are the pattern's.
        amp = np.sqrt(2 * 1.5) * sd
        shift = rng.uniform(0, 2 * np.pi, 2)
        rest = truth + np.sqrt(1 - own) * sd * rng.standard_normal((n, 2))
        c = rest.copy()
        for _ in range(40):
            c = rest + amp * np.cos(2 * np.pi * np.mod(c, 1.0) + shift)
        k, q = _scale_of(c, obj, board)
        locked.append(k)
        ratio.append(q)
    assert 1.7 < np.mean(white) < 2.3, white
    assert np.mean(locked) < 1.2, locked
    assert np.mean(ratio) > 1.25, ratio    # what the unweighted residuals would have asked


def _polarity_field(n: int, rng: np.random.Generator, exact: bool = False) -> np.ndarray:
    """A saddle-polarity field (n, 2) of unit variance per corner on the 9-column grid:
    ``s_k phi_k . (a, b, c) / |phi_k|`` per coordinate, ``s = (-1)^(i + j)``, ``phi = (1, x,
    y)`` (x, y standardised), (a, b, c) ~ N(0, 1); ``exact``: each coordinate's field scaled to
    a mean square of exactly 1 (a known share of the variance in every draw)."""
    k = np.arange(n)
    i, j = k % 9, k // 9
    s = np.where((i + j) % 2 == 0, 1.0, -1.0)
    phi = np.c_[np.ones(n), (i - i.mean()) / i.std(), (j - j.mean()) / j.std()]
    u = s[:, None] * phi / np.linalg.norm(phi, axis=1, keepdims=True)
    f = u @ rng.standard_normal((3, 2))
    return f / np.sqrt(np.mean(f ** 2, axis=0)) if exact else f


def test_polarity_fraction_recovers_a_known_fraction():
    """Residuals with a known share of saddle-polarity error, beside a locked part of half the
    variance: the mean estimate is within 0.04 of it; independent errors get ~0."""
    rng = np.random.default_rng(11)
    n, sd = 54, np.full(54, 0.05)
    grid = np.c_[np.arange(n) % 9, np.arange(n) // 9]
    for frac in (0.0, 0.15, 0.4):
        est = []
        for _ in range(200):
            ph = _grid_phases(n, 10.7, rng)
            locked = np.sqrt(2 * 0.5) * np.cos(2 * np.pi * ph + rng.uniform(0, 2 * np.pi, 2))
            white = np.sqrt(0.5 - frac) * rng.standard_normal((n, 2))
            res = 0.05 * (locked + np.sqrt(frac) * _polarity_field(n, rng, True) + white)
            est.append(polarity_fraction(res, sd, grid, ph, np.zeros(n, int))[0])
        mean = np.mean(est, axis=0)
        assert np.all(np.abs(mean - frac) < 0.04), (frac, mean)
    assert np.all(polarity_fraction(res[:8], sd[:8], grid[:8], ph[:8], np.zeros(8, int)) == 0)


def test_polarity_term_keeps_each_corners_variance_and_stays_out_of_smooth_fields():
    rng = np.random.default_rng(12)
    n = 54
    ph = _grid_phases(n, 10.7, rng)
    model = CORNER_ERROR["chessboard"]
    square, ids, zeros = np.full(n, 10.7), np.arange(n), np.zeros(n, int)
    grid = np.c_[ids % 9, ids // 9]
    lock = np.full((n, 2), 0.5)
    plain = survey_corner_covariance(model, square, ids, zeros, zeros, phase=ph, lock=lock)
    pol = survey_corner_covariance(model, square, ids, zeros, zeros, phase=ph, lock=lock,
                                   grid=grid, polarity=np.full((n, 2), 0.3))
    assert np.allclose(np.diag(pol), np.diag(plain))
    assert np.all(np.linalg.eigvalsh(pol) > 0)
    # It is the covariance of sampled polarity fields (plus the rest of the model).
    sd = float(model.sd(10.7))
    fields = np.array([_polarity_field(n, rng).reshape(-1) for _ in range(4000)])
    emp = np.cov(fields.T) * 0.3 * sd ** 2
    rest = survey_corner_covariance(model, square, ids, zeros, zeros, phase=ph, lock=lock,
                                    grid=grid, polarity=np.zeros((n, 2)))
    assert np.allclose(rest, plain)
    assert np.abs(emp - (pol - plain + 0.3 * sd ** 2 * np.eye(2 * n))).max() < 0.1 * 0.3 * sd ** 2
    # A smooth field (the keystone x^2 in u, x y in v) sees a tenth of what independent errors
    # of the same size put there: the polarity part hardly reaches the pose.
    k = np.arange(n)
    x, y = (k % 9 - 4.0) / 4.0, (k // 9 - 2.5) / 2.5
    f = np.zeros(2 * n)
    f[0::2], f[1::2] = x ** 2 - np.mean(x ** 2), x * y
    white = 0.3 * sd ** 2 * np.eye(2 * n)
    assert (f @ (pol - plain + white) @ f) / (f @ white @ f) < 0.1
    # However much the residuals claim, half the sensor noise stays independent: definite.
    most = survey_corner_covariance(model, square, ids, zeros, zeros, phase=ph,
                                    lock=np.ones((n, 2)), grid=grid, polarity=np.ones((n, 2)))
    assert np.linalg.eigvalsh(most).min() > 0.4 * model.noise_fraction ** 2 * sd ** 2


def test_flat_board_stated_sd_across_the_line_of_sight_matches_the_estimates_spread():
    """Known truth: the top camera's face-on board at half resolution, its corners off by errors
    of a known make (a third of the variance pixel-locked, 45 % saddle polarity, the rest
    independent, at the corner model's sd); 20 draws fitted with the true intrinsics and board
    pose. With the polarity term the stated 1-sigma of the centre across the line of sight is
    within 0.75-1.33x the estimates' RMS error there; without it (the covariance before
    2026-12-25) above 1.45x (seed 13: 1.08 and 1.89; ~2-4 s)."""
    import fbtrack.calibrate.survey as S
    board = BoardSpec(square=0.04)
    R_tb, t_tb = B.surveyed_board_pose("top", load_tunnel(), board, placement="window")
    obj = board_object_points(board)
    n = len(obj)
    R, t = B.survey_camera_board_pose(CAM, R_tb, t_tb)
    truth = cv2.projectPoints(obj, cv2.Rodrigues(R)[0], t, CAM.K, DIST)[0].reshape(-1, 2)
    model = CORNER_ERROR["chessboard"]
    sd = model.sd(10.7)
    ph = np.mod(truth, 1.0)
    rng = np.random.default_rng(13)
    real = S.polarity_fraction
    err, stated = {True: [], False: []}, {True: [], False: []}
    for _ in range(20):
        locked = np.sqrt(2 / 3) * np.cos(2 * np.pi * ph + rng.uniform(0, 2 * np.pi, 2))
        e = sd * (locked + np.sqrt(0.45) * _polarity_field(n, rng)
                  + np.sqrt(1 - 1 / 3 - 0.45) * rng.standard_normal((n, 2)))
        for with_pol in (True, False):
            S.polarity_fraction = real if with_pol else (lambda r, *a: np.zeros((len(r), 2)))
            try:
                r = extrinsics_from_corners(truth + e, CAM.K, DIST, board, R_tb, t_tb,
                                            corner_error=model)
            finally:
                S.polarity_fraction = real
            across = CAM.R_cam_tunnel[:2]
            err[with_pol].append(across @ (r.centre - CAM.centre))
            stated[with_pol].append(np.diag(across @ r.centre_cov @ across.T))
    ratio = {k: float(np.sqrt(np.mean(stated[k]) / np.mean(np.square(err[k])))) for k in err}
    assert 0.75 < ratio[True] < 1.33, ratio
    assert ratio[False] > 1.45, ratio
