"""``fbtrack calibrate``: every camera of an experiment, or one folder of board photos.

:func:`calibrate_experiment` reads the experiment file's ``[calibration]`` and ``[calibrate]``,
calibrates each camera (:mod:`~fbtrack.calibrate.intrinsics`, :mod:`~fbtrack.calibrate.survey`),
checks it against the rig file (:mod:`~fbtrack.calibrate.rig_check`) and writes
``results/calibration.json`` and a picture per camera; :func:`calibrate_folder` writes one camera's
intrinsics. The only module of the package that draws (:mod:`fbtrack.plots.calibration`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from fbtrack.calibrate.boards import charuco_board, list_images, read_grey
from fbtrack.calibrate.intrinsics import calibrate_intrinsics
from fbtrack.calibrate.rig_check import (
    RIG_TOLERANCE,
    CalibrationWarning,
    SurveyedCamera,
    check_rig,
    rescaled_camera,
)
from fbtrack.calibrate.survey import extrinsics_from_images, survey_poses_from_table
from fbtrack.config import load_experiment
from fbtrack.errors import InputError
from fbtrack.geometry.camera import Camera
from fbtrack.io.atomic import atomic_write_text, ensure_folder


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
    gray = read_grey(path)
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
    ensure_folder(path.parent)
    return atomic_write_text(path, json.dumps(data, indent=1))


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
        poses[cam] = survey_poses_from_table(exp.survey_board_pose[cam], cam, len(photos[cam]),
                                             exp.path)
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
    paths = list_images(images_dir)
    result = calibrate_intrinsics(paths, pattern=pattern, square=square, progress=progress)
    out = Path(out) if out is not None else images_dir / "calibration.json"
    data = {"format": "fbtrack-intrinsics", "version": 1, **result.to_dict()}
    _write_json(out, data)
    if plot:
        from fbtrack.plots.calibration import plot_calibration

        plot_calibration(result, out.with_suffix(".png"), title=f"{images_dir.name}")
    return out
