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
