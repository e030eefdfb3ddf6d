"""ChArUco's corner-error model against rendered boards (the way ``experiments/survey_pose_mc``
``run.py --corners --pattern charuco`` measured it).

Face-on-ish ChArUco boards (10 x 7, markers 3/4 of a square, DICT_4X4_50) rendered by the twin
through the front camera at half resolution with squares of ~18 and ~40 px; the detector's RMS
error per coordinate against the true corners, pooled over a few photos per size, must lie
within the model's sd by the spread a few photos give (0.6-1.6x), and at ~18 px must exceed the
rule it replaced (the chessboard's model doubled) by more than 2x, so the test can fail.
"""

from __future__ import annotations

import cv2
import numpy as np

from fbtrack.board_spec import BoardSpec
from fbtrack.calibrate import CORNER_ERROR, object_points
from fbtrack.calibrate.boards import detect_board
from fbtrack.geometry.rotation import rodrigues
from fbtrack.models import load_rig
from fbtrack.synth import boards as B

BOARD = BoardSpec(10, 7, 0.025, "charuco", 0.01875, "DICT_4X4_50")


def _rms_at(square_px: float, n: int, rng: np.random.Generator) -> float:
    cam = load_rig().scaled(0.5)["front"]
    obj = object_points(BOARD.inner_corners, BOARD.square)
    w, h = cam.image_size
    errs = []
    while len(errs) < n:
        tilt, phi = np.deg2rad(rng.uniform(0, 30)), rng.uniform(0, 2 * np.pi)
        R = rodrigues(np.array([0, 0, rng.uniform(-0.3, 0.3)])) @ rodrigues(
            tilt * np.array([np.cos(phi), np.sin(phi), 0]))
        uv = np.array([rng.uniform(0.35, 0.65) * w, rng.uniform(0.35, 0.65) * h])
        t = (np.linalg.solve(cam.K, np.r_[uv, 1.0]) * cam.K[0, 0] * BOARD.square / square_px
             - R @ B.board_centre(BOARD))
        img = B.render_board_image(cam, BOARD, R, t, rng, blur=float(rng.uniform(0.4, 0.9)),
                                   background=B._background_image(rng, (w, h), level=0.18))
        found = detect_board(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), BOARD)
        if found is None:
            continue
        c, ids = found
        truth = cv2.projectPoints(obj, cv2.Rodrigues(R)[0], t, cam.K, cam.dist)[0].reshape(-1, 2)
        errs.append(c - truth[ids])
    return float(np.sqrt(np.mean(np.concatenate(errs) ** 2)))


def test_charuco_corner_error_model_matches_rendered_boards():
    rng = np.random.default_rng(21)
    model, chess = CORNER_ERROR["charuco"], CORNER_ERROR["chessboard"]
    for square_px in (18.0, 40.0):
        rms = _rms_at(square_px, 4, rng)
        sd = float(model.sd(square_px))
        assert 0.6 * sd < rms < 1.6 * sd, (square_px, rms, sd)
        if square_px == 18.0:
            assert rms > 2.0 * 2.0 * float(chess.sd(square_px)), (rms, chess.sd(square_px))


def test_charuco_noise_part_matches_rerendered_boards():
    """ChArUco's noise part (the scatter of each corner over re-renders of one photo, new sensor
    noise each time) against the model's ``noise_fraction ** 2`` of the variance: two poses at
    ~28 px squares, 4 renders each; measured 0.43 +- 0.03 of the variance where the chessboard's
    is 0.12, so the test can fail."""
    cam = load_rig().scaled(0.5)["front"]
    obj = object_points(BOARD.inner_corners, BOARD.square)
    w, h = cam.image_size
    rng = np.random.default_rng(28)
    fractions = []
    for pose in range(2):
        R = rodrigues(np.array([0, 0, rng.uniform(-0.3, 0.3)])) @ rodrigues(
            np.deg2rad(rng.uniform(0, 30)) * np.array([np.cos(pose), np.sin(pose), 0]))
        uv = np.array([rng.uniform(0.4, 0.6) * w, rng.uniform(0.4, 0.6) * h])
        t = (np.linalg.solve(cam.K, np.r_[uv, 1.0]) * cam.K[0, 0] * BOARD.square / 28.0
             - R @ B.board_centre(BOARD))
        truth = cv2.projectPoints(obj, cv2.Rodrigues(R)[0], t, cam.K, cam.dist)[0].reshape(-1, 2)
        background = B._background_image(rng, (w, h), level=0.18)
        errs: dict[int, list] = {}
        for k in range(4):
            img = B.render_board_image(cam, BOARD, R, t, np.random.default_rng(100 * pose + k),
                                       blur=0.6, background=background)
            found = detect_board(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), BOARD)
            assert found is not None
            for c, i in zip(*found, strict=True):
                errs.setdefault(int(i), []).append(c - truth[i])
        e = np.array([v for v in errs.values() if len(v) == 4])    # (corners, renders, 2)
        noise = np.sum((e - e.mean(axis=1, keepdims=True)) ** 2) / (e.size - e[:, 0].size)
        fractions.append(noise / np.mean(e ** 2))
    model, chess = CORNER_ERROR["charuco"], CORNER_ERROR["chessboard"]
    assert 0.5 * model.noise_fraction ** 2 < np.mean(fractions) < 1.5 * model.noise_fraction ** 2
    assert np.mean(fractions) > 2.0 * chess.noise_fraction ** 2, fractions
