"""Calibration boards as the experiment and rig files describe them: the pattern (chequerboard or
ChArUco), its squares and markers (m), parsed from a TOML table with errors naming the key and the
file. Below both :mod:`fbtrack.config` and :mod:`fbtrack.models`, which read board tables."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fbtrack.errors import InputError

__all__ = ["BOARD_KEYS", "BOARD_PATTERNS", "BoardSpec", "board_spec"]

#: Board patterns fbtrack detects (``[calibration.board] pattern``).
BOARD_PATTERNS = ("chessboard", "charuco")
#: Keys of a board table (``[calibration.board]``, ``[calibration.survey_board.<camera>]``).
BOARD_KEYS = ("columns", "rows", "square", "pattern", "marker", "dictionary")


@dataclass(frozen=True)
class BoardSpec:
    """A calibration board: ``columns`` x ``rows`` squares of ``square`` m (inner corners one
    fewer).

    ``pattern``: ``"chessboard"`` (a plain chequerboard, found by ``findChessboardCornersSB``) or
    ``"charuco"`` (a ChArUco board, OpenCV's layout: an ArUco marker of side ``marker`` m from
    the OpenCV dictionary ``dictionary``, e.g. ``"DICT_5X5_100"``, in each white square; found by
    ``cv2.aruco.CharucoDetector``, partly hidden boards included).
    """

    columns: int = 10
    rows: int = 7
    square: float = 0.025
    pattern: str = "chessboard"
    marker: float | None = None
    dictionary: str | None = None

    @property
    def is_charuco(self) -> bool:
        return self.pattern == "charuco"

    def describe(self) -> str:
        """Short words for messages, e.g. ``chessboard 10x7 squares of 25 mm``."""
        text = f"{self.pattern} {self.columns}x{self.rows} squares of {1e3 * self.square:g} mm"
        if self.is_charuco:
            text += f" ({self.dictionary}, markers {1e3 * float(self.marker or 0):g} mm)"
        return text

    @property
    def inner_corners(self) -> tuple[int, int]:
        """OpenCV's pattern size (corners per row, corners per column)."""
        return self.columns - 1, self.rows - 1


def board_spec(table: Any, key: str, path: Path | None = None,
               default: BoardSpec | None = None) -> BoardSpec:
    """A board table (``columns``, ``rows``, ``square`` m, ``pattern``, ChArUco's ``marker`` m
    and ``dictionary``) as a :class:`BoardSpec`; keys it lacks come from ``default`` (the
    built-in 10 x 7 chessboard of 25 mm squares if None). Errors name ``key`` and the file."""
    default = BoardSpec() if default is None else default
    if not isinstance(table, dict):
        raise InputError(f"'{key}' must be a table (columns, rows, square), got {table!r}", path)
    unknown = [k for k in table if k not in BOARD_KEYS]
    if unknown:
        raise InputError(f"'{key}': unknown key '{unknown[0]}' (known: {', '.join(BOARD_KEYS)})",
                         path)
    pattern = table.get("pattern", default.pattern)
    if pattern not in BOARD_PATTERNS:
        raise InputError(f"'{key}.pattern' must be one of {BOARD_PATTERNS}, got {pattern!r}", path)
    charuco = pattern == "charuco"
    same = pattern == default.pattern  # ChArUco's marker/dictionary only from a ChArUco default
    try:
        for name in ("columns", "rows"):
            if isinstance(table.get(name), bool) or not isinstance(table.get(name, 0), int):
                raise TypeError(name)
        spec = BoardSpec(int(table.get("columns", default.columns)),
                         int(table.get("rows", default.rows)),
                         float(table.get("square", default.square)), pattern,
                         (float(table["marker"]) if "marker" in table else
                          default.marker if same else None) if charuco else None,
                         (str(table["dictionary"]) if "dictionary" in table else
                          default.dictionary if same else None) if charuco else None)
    except (TypeError, ValueError):
        raise InputError(f"'{key}' is malformed: {table!r}", path) from None
    if spec.columns < 3 or spec.rows < 3 or not (spec.square > 0 and math.isfinite(spec.square)):
        raise InputError(f"'{key}': need >= 3 x 3 squares and square > 0 (m), got {table!r}",
                         path)
    if charuco:
        if spec.marker is None or spec.dictionary is None:
            raise InputError(f"'{key}': a charuco board needs 'marker' (side, m) and 'dictionary' "
                             "(e.g. \"DICT_5X5_100\")", path)
        if not 0 < spec.marker < spec.square:
            raise InputError(f"'{key}.marker' must be > 0 and smaller than the square "
                             f"({spec.square} m), got {spec.marker!r}", path)
        import cv2

        if not spec.dictionary.startswith("DICT_") or not hasattr(cv2.aruco, spec.dictionary):
            raise InputError(f"'{key}.dictionary': {spec.dictionary!r} is not an OpenCV aruco "
                             "dictionary (e.g. \"DICT_4X4_50\", \"DICT_5X5_100\")", path)
    elif any(k in table for k in ("marker", "dictionary")):
        raise InputError(f"'{key}': 'marker' and 'dictionary' are for pattern = \"charuco\"",
                         path)
    return spec
