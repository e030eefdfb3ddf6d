"""Finding a calibration board in a photograph.

A chessboard's inner corners by ``cv2.findChessboardCornersSB`` (refined by ``cv2.cornerSubPix``),
a ChArUco board's by OpenCV's ``CharucoDetector`` (it may be partly hidden), put in the board
frame's order (:func:`canonical_corner_order`; the frame is that of :mod:`fbtrack.synth.boards`),
and the board-frame points they correspond to. Also reading a photo in grey and listing a folder
of photos. Corners are distorted px, (u, v) = (column, row) as OpenCV; board points are m.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from fbtrack.board_spec import BoardSpec
from fbtrack.errors import InputError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")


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


def read_grey(path: Path) -> np.ndarray:
    """A photo as a grey image (H, W) uint8; InputError naming the file if it is missing or
    unreadable."""
    if not path.is_file():
        raise InputError("image not found", path)
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise InputError("cannot read image (not an image file, or corrupt)", path)
    return img


def list_images(images_dir: Path) -> list[Path]:
    """The photos (:data:`IMAGE_SUFFIXES`) in a folder, sorted by name; InputError naming the
    folder if it is missing, not a folder or holds none."""
    if not images_dir.exists():
        raise InputError("image folder not found", images_dir)
    if not images_dir.is_dir():
        raise InputError("not a folder (give the folder of board photos)", images_dir)
    paths = sorted(p for p in images_dir.iterdir()
                   if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    if not paths:
        raise InputError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in the folder", images_dir)
    return paths
