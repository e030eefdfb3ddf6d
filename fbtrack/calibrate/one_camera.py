"""One camera on its own: a calibration file from its board photos and its surveyed board.

Another lab calibrates each camera separately and has no fbtrack experiment file:
``fbtrack calibrate --images DIR --board 9x6 --square 25mm --survey PHOTO [--survey PHOTO2]
--survey-pose POSE.toml [--survey-board 9x6 --survey-square 40mm] --camera NAME --out
NAME.json`` writes a calibration file (``fbtrack-calibration``, docs/formats.md) with that one
camera: its intrinsics (:func:`fbtrack.calibrate.intrinsics.calibrate_intrinsics`) and its
pose in the lab's frame from the survey photos
(:func:`fbtrack.calibrate.survey.extrinsics_from_images`, the board at the surveyed pose of
``POSE.toml``: ``rvec`` rad and ``t`` m of ``R_lab_board``, ``t_lab_board``, with ``sd_rot`` rad
and ``sd_t`` m, as ``[calibration.survey_board_pose.<cam>]`` of an experiment file; a list
``[[pose]]`` of tables gives one pose per photo). ``fbtrack fit --calibration A.json B.json ...``
then merges the cameras' files.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

from fbtrack.board_spec import BoardSpec
from fbtrack.calibrate.boards import list_images
from fbtrack.calibrate.intrinsics import calibrate_intrinsics
from fbtrack.calibrate.survey import extrinsics_from_images, survey_pose_from_table
from fbtrack.errors import InputError
from fbtrack.io.calibration import Calibration, write_calibration

__all__ = ["calibrate_camera"]


def _poses(path: Path, camera: str, n_photos: int) -> list:
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise InputError(f"cannot read the survey pose: {exc}", path) from None
    if "pose" in data and isinstance(data["pose"], list):
        tables = data["pose"]
        if len(tables) != n_photos:
            raise InputError(f"lists {len(tables)} poses for {n_photos} survey photo(s): give "
                             "one [[pose]] per photo, or one table for all", path)
        return [survey_pose_from_table(t, camera, path, f"pose[{k}]") for k, t in enumerate(tables)]
    table = data.get("pose", data)
    unknown = sorted(set(table) - {"rvec", "t", "sd_rot", "sd_t"})
    if unknown:
        raise InputError(f"unknown keys {unknown} (known: rvec, t, sd_rot, sd_t)", path)
    return [survey_pose_from_table(table, camera, path, "pose")]


def calibrate_camera(images_dir: str | Path, survey: list[str | Path], survey_pose: str | Path,
                     camera: str, out: str | Path, board: BoardSpec,
                     survey_board: BoardSpec | None = None, fps: float = 30.0,
                     progress: bool = False) -> Path:
    """Calibrate one camera (intrinsics from the photos in ``images_dir``, pose from the
    ``survey`` photos of ``survey_board`` (default ``board``) at ``survey_pose``) and write a
    one-camera calibration file ``out``; returns its path. Problems raise InputError naming
    the file."""
    images_dir = Path(images_dir)
    photos = [Path(p) for p in survey]
    for p in photos:
        if not p.is_file():
            raise InputError("survey photo not found", p)
    poses = _poses(Path(survey_pose), camera, len(photos))
    intr = calibrate_intrinsics(list_images(images_dir), board=board, progress=progress,
                                label=camera)
    ext = extrinsics_from_images(photos, intr, survey_board or board, poses, label=camera)
    cam = intr.camera(camera, ext.R_cam_tunnel, ext.t_cam_tunnel, fps)
    d = intr.to_dict()
    for key in ("K", "dist", "image_size", "intrinsics_sd"):
        d.pop(key)
    d["warnings"] = intr.warnings + ext.warnings
    d["survey"] = ext.to_dict()
    d["survey"]["board"] = (survey_board or board).describe()
    cal = Calibration({camera: cam}, {camera: ext.pose_cov}, {camera: dict(intr.sd)},
                      {camera: d})
    return write_calibration(cal, out)
