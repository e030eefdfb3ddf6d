"""A lab's own conventions in a twin run: its calibration boards and how it logs the fan.

A tunnel or rig file may say how its lab works (docs/own-tunnel.md):

- the rig file's ``[calibration]`` (:class:`fbtrack.models.CalibrationKit`): the hand-held
  intrinsics board, each camera's surveyed board and where its jig holds it;
- the tunnel file's ``[fan] log_unit`` (``"%"``, ``"Hz"``, ``"rpm"``, ``"m/s"``) and
  ``log_clock`` (``"insertion"``, ``"lights_off"``, ``"wallclock"``): what the fan controller
  writes.

``fbtrack synth`` photographs those boards, writes the fan log so, and says all of it in the
experiment file it writes (``[calibration.survey_board.<camera>]``, ``[logs] fan_unit``,
``fan_clock``), so that ``fbtrack run`` reads the run as that lab's own files. Where a file says
nothing the twin's CSIRO defaults hold (25 mm boards, % on the insertion clock) and the output
is what it always was.

Units: m, s; fan settings in % of full speed inside, the log's unit on disk.
"""

from __future__ import annotations

from datetime import datetime, timedelta
from pathlib import Path

import numpy as np

from fbtrack.config import BoardSpec
from fbtrack.geometry.tunnel import Tunnel
from fbtrack.models import Rig

__all__ = ["board_toml", "calibration_toml_lines", "fan_log_rows", "logs_toml_lines",
           "survey_plan", "write_lab_fan_log"]


def board_toml(board) -> str:
    """A board (:class:`fbtrack.config.BoardSpec`) as an inline TOML table."""
    parts = [f"columns = {board.columns}", f"rows = {board.rows}", f"square = {board.square!r}"]
    if board.pattern != "chessboard":
        parts.append(f'pattern = "{board.pattern}"')
    if board.marker is not None:
        parts += [f"marker = {board.marker!r}", f'dictionary = "{board.dictionary}"']
    return "{ " + ", ".join(parts) + " }"


def survey_plan(rig: Rig, tunnel: Tunnel
                ) -> dict[str, tuple[BoardSpec, np.ndarray, np.ndarray]]:
    """Per camera of ``rig``: its surveyed board (BoardSpec), ``R_tunnel_board`` (3, 3) and
    ``t_tunnel_board`` (3,) m, on the jig the rig file's ``[calibration.survey_jig]`` places
    (else the twin's CSIRO placement, :func:`fbtrack.synth.boards.surveyed_board_pose`)."""
    from fbtrack.synth.boards import surveyed_board_pose

    kit = rig.calibration
    out = {}
    for name in rig.names:
        board = kit.survey_board(name)
        R, t = surveyed_board_pose(name, tunnel, board, centre=kit.survey_jig.get(name))
        out[name] = (board, R, t)
    return out


def calibration_toml_lines(rig: Rig) -> list[str]:
    """The experiment file's ``[calibration.survey_board.<camera>]`` tables of the cameras
    whose surveyed board is not the hand-held one (none for a rig file without
    ``[calibration]``)."""
    kit = rig.calibration
    hand = kit.intrinsics_board()
    lines: list[str] = []
    for name in rig.names:
        b = kit.survey_board(name)
        if b == hand:
            continue
        lines += ["", f"[calibration.survey_board.{name}]   # the board surveyed for {name}",
                  f"columns = {b.columns}", f"rows = {b.rows}", f"square = {b.square!r}"]
        if b.pattern != "chessboard":
            lines.append(f'pattern = "{b.pattern}"')
        if b.marker is not None:
            lines += [f"marker = {b.marker!r}", f'dictionary = "{b.dictionary}"']
    return lines


def fan_log_rows(tunnel: Tunnel, events: np.ndarray, lights_off: float, end: float
                 ) -> tuple[np.ndarray, np.ndarray, str, str]:
    """The fan log's rows as the tunnel's controller writes them.

    ``events`` (K, 2): the operator's changes ``(t, setting)`` in s since insertion and % of
    full speed; ``lights_off``: lights-off in s since insertion (< 0); ``end``: the end of the
    run, s since insertion. Returns times (K',) on the log's clock, values (K',) in its unit,
    the unit and the clock. Off the insertion clock the first setting is logged at lights-off
    and the last once more 1 s after ``end`` (a log on the lights-off or wall clock must cover the
    run: docs/experiment-file.md).
    """
    from fbtrack.models import load_fan_full_speed

    unit = tunnel.fan_log.get("unit", "%")
    clock = tunnel.fan_log.get("clock", "insertion")
    ev = np.asarray(events, float).reshape(-1, 2)
    t, f = ev[:, 0].copy(), ev[:, 1].copy()
    if clock != "insertion":
        # The controller logs from when it starts (lights-off: the fan already at its first
        # setting) to the end of the run, so that the log covers the run on its own clock.
        if t[0] > lights_off:
            t, f = np.r_[lights_off, t], np.r_[f[0], f]
        if t[-1] < end + 1.0:
            t, f = np.r_[t, end + 1.0], np.r_[f, f[-1]]
    if unit != "%":
        full = load_fan_full_speed(tunnel.source).get(unit) if tunnel.source else None
        if full is None:
            raise ValueError(f"the tunnel logs its fan in {unit} but states no full speed in "
                             f"{unit} ([fan] in its file)")
        f = f * full / 100.0
    if clock == "lights_off":
        t = t - lights_off
    return t, f, unit, clock


def write_lab_fan_log(path: str | Path, tunnel: Tunnel, events: np.ndarray, lights_off: float,
                      end: float, insertion_wallclock: datetime) -> dict[str, str]:
    """Write the twin's fan log in the tunnel's declared unit and on its clock (with a
    ``wallclock`` column, the lab clock at each row) and return the experiment file's
    ``[logs]`` keys that say so (``fan_unit``, ``fan_clock``; empty for % on the insertion
    clock)."""
    from fbtrack.io.fanlog import write_fan_log

    t, f, unit, clock = fan_log_rows(tunnel, events, lights_off, end)
    t_ins = t + lights_off if clock == "lights_off" else t
    stamps = [insertion_wallclock + timedelta(seconds=float(s)) for s in t_ins]
    if unit == "%":
        write_fan_log(path, t, f, wallclock=[s.isoformat() for s in stamps])
    else:
        _write_rows(Path(path), t, f, stamps)
    keys = {}
    if unit != "%":
        keys["fan_unit"] = unit
    if clock != "insertion":
        keys["fan_clock"] = clock
    return keys


def _write_rows(path: Path, t: np.ndarray, f: np.ndarray, stamps: list[datetime]) -> None:
    """A fan log CSV in any unit (``write_fan_log`` checks settings as %)."""
    from fbtrack.io.atomic import atomic_write_text

    rows = ["time,fan,wallclock"]
    rows += [f"{float(a)!r},{float(b)!r},{c.isoformat(timespec='milliseconds')}"
             for a, b, c in zip(t, f, stamps, strict=True)]
    atomic_write_text(path, "\n".join(rows) + "\n")


def logs_toml_lines(keys: dict[str, str]) -> list[str]:
    """``[logs]`` lines for the keys of :func:`write_lab_fan_log`."""
    return [f'{k} = "{v}"' for k, v in keys.items()]
