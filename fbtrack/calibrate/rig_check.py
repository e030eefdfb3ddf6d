"""The calibrated cameras against the rig file, and a calibration at another image size.

:func:`check_rig` compares every calibrated camera with the rig file's nominal camera (centre m,
rotation deg, focal length) within :class:`RigTolerance` and names the likely cause of a large
offset (another camera's photos, a wrong square size, swapped survey photos, a wrong survey pose);
:func:`rescaled_camera` maps a calibration onto a video of another size (a pure rescale only).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fbtrack.board_spec import BoardSpec
from fbtrack.calibrate.intrinsics import IntrinsicResult
from fbtrack.calibrate.survey import ExtrinsicResult
from fbtrack.geometry.camera import Camera
from fbtrack.geometry.rotation import rotation_vector
from fbtrack.geometry.views import camera_at_size


@dataclass(frozen=True)
class RigTolerance:
    """How far a calibrated camera may sit from the rig file's nominal camera.

    Beyond a ``*_warn`` value the calibration warns, naming the camera and the likely cause;
    beyond a ``*_error`` value it stops with an :class:`InputError` (``[calibrate] rig_check =
    "warn"`` accepts it knowingly; ``rig_tolerance`` multiplies every value). The defaults allow
    a rig file measured with a tape and set up by eye: the twin's cameras sit 5 mm / 0.5 deg
    (1 sigma) from their nominal description, while the mistakes this catches move a camera by
    0.2-2 m or halve its focal length.

    Attributes
    ----------
    centre_warn_m, centre_error_m: camera centre distance from the nominal position, m.
    rotation_warn_deg, rotation_error_deg: angle of the rotation between the calibrated and the
        nominal camera frames, deg.
    focal_warn, focal_error: relative difference of fx or fy from the nominal lens's (after
        scaling the rig's intrinsics to the calibration photos' size), dimensionless.
    square_ratio_min: a survey-board scale ratio (see :func:`check_rig`) nearer 1 than this is
        not called a wrong square size, dimensionless.
    """

    centre_warn_m: float = 0.10
    centre_error_m: float = 0.50
    rotation_warn_deg: float = 3.0
    rotation_error_deg: float = 15.0
    focal_warn: float = 0.10
    focal_error: float = 0.30
    square_ratio_min: float = 0.02

    def scaled(self, factor: float) -> RigTolerance:
        """Every tolerance times ``factor`` (``[calibrate] rig_tolerance``)."""
        return RigTolerance(*(getattr(self, f) * factor for f in (
            "centre_warn_m", "centre_error_m", "rotation_warn_deg", "rotation_error_deg",
            "focal_warn", "focal_error")), self.square_ratio_min)


#: The default tolerances of the rig check.
RIG_TOLERANCE = RigTolerance()


class CalibrationWarning(UserWarning):
    """A calibration result to look at (also written to ``warnings`` in calibration.json)."""


@dataclass
class SurveyedCamera:
    """What the rig check needs of one calibrated camera: its intrinsics, its joint survey fit,
    the surveyed board and its pose(s) ``(R_tunnel_board, t_tunnel_board, sd_rot, sd_t)``."""

    name: str
    intrinsics: IntrinsicResult
    extrinsics: ExtrinsicResult
    board: BoardSpec
    poses: list[tuple[Any, ...]]


@dataclass
class RigCheck:
    """One camera against the rig file: ``level`` ``"ok"``, ``"warn"`` or ``"error"``;
    ``message`` (naming the camera and the likely cause; empty when ok); ``cause`` a short key
    (``"focal"``, ``"square"``, ``"swapped"``, ``"pose"``); ``numbers``: the offsets (m, deg,
    ratios) written to calibration.json as ``rig_check``."""

    camera: str
    level: str
    message: str = ""
    cause: str = ""
    numbers: dict[str, Any] = field(default_factory=dict)


def _nominal_at(cam: Camera, size: tuple[int, int]) -> Camera:
    """The rig's camera with its intrinsics scaled to the calibration photos' ``size``."""
    w, h = cam.image_size
    if (w, h) == tuple(size):
        return cam
    from dataclasses import replace

    K = cam.K.copy()
    sx, sy = size[0] / w, size[1] / h
    K[0, 0] *= sx
    K[1, 1] *= sy
    K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return replace(cam, K=K, image_size=tuple(size))


def _angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    return float(np.degrees(np.linalg.norm(rotation_vector(R_a @ R_b.T))))


def check_rig(cameras: dict[str, SurveyedCamera], rig: Any,
              tolerance: RigTolerance = RIG_TOLERANCE, rig_label: str = "the rig file"
              ) -> dict[str, RigCheck]:
    """Compare every calibrated camera with the rig file's nominal camera.

    Per camera: the centre distance (m) and the rotation angle (deg) from the nominal pose, and
    fx, fy against the nominal lens (scaled to the photos' size). Beyond ``tolerance``'s warn
    values the likely cause is named, tried in this order:

    1. ``focal``: fx or fy far from the nominal lens -- the board photos of another camera (named
       when its nominal fx matches), or another lens or zoom;
    2. ``square``: a wrong survey square size. PnP scales the camera's distance from the board by
       stated / true square, so the centre in the board frame ``c_b`` is rescaled by the ratio
       ``k`` that brings ``R_tunnel_board k c_b + t_tunnel_board`` nearest the nominal centre;
       when that lands within the warn distance, the square ``k * square`` is named;
    3. ``swapped``: the survey photo composed with another camera's surveyed pose (its board's
       square, its focal length) lands near that camera's nominal centre -- swapped survey
       photos -- or near this camera's -- this camera's survey pose is that camera's;
       2 and 3 are weighed by how near each brings the camera to its nominal centre, the
       fitted ratio of 2 charged a quarter of ``centre_warn_m``;
    4. ``pose``: otherwise a wrong surveyed pose (or rig file): the board pose that would put
       the camera at its nominal pose is given, with its distance from the surveyed one.

    ``rig``: a :class:`fbtrack.models.Rig`; cameras it lacks are skipped (level ok, a note).
    Returns a :class:`RigCheck` per camera.
    """
    tol = tolerance
    out: dict[str, RigCheck] = {}
    nominal = {}
    for name, sc in cameras.items():
        if name in rig.cameras:
            nominal[name] = _nominal_at(rig[name], sc.intrinsics.image_size)
    for name, sc in cameras.items():
        if name not in nominal:
            out[name] = RigCheck(name, "ok", numbers={"note": f"camera not in {rig_label}"})
            continue
        nom, ext, intr = nominal[name], sc.extrinsics, sc.intrinsics
        dc = float(np.linalg.norm(ext.centre - nom.centre))
        drot = _angle_deg(ext.R_cam_tunnel, nom.R_cam_tunnel)
        fx_r = float(intr.K[0, 0] / nom.K[0, 0])
        fy_r = float(intr.K[1, 1] / nom.K[1, 1])
        df = max(abs(fx_r - 1.0), abs(fy_r - 1.0))
        numbers: dict[str, Any] = {
            "centre_offset_m": dc, "rotation_offset_deg": drot, "fx_ratio": fx_r,
            "fy_ratio": fy_r, "nominal_centre": nom.centre.tolist(),
            "nominal_fx": float(nom.K[0, 0]), "tolerance": {
                k: getattr(tol, k) for k in ("centre_warn_m", "centre_error_m",
                                             "rotation_warn_deg", "rotation_error_deg",
                                             "focal_warn", "focal_error")}}
        err = dc > tol.centre_error_m or drot > tol.rotation_error_deg or df > tol.focal_error
        warn = dc > tol.centre_warn_m or drot > tol.rotation_warn_deg or df > tol.focal_warn
        if not warn:
            out[name] = RigCheck(name, "ok", numbers=numbers)
            continue
        what = (f"camera {name!r} is {1e3 * dc:.0f} mm and {drot:.1f} deg from its nominal pose "
                f"in {rig_label}, fx {intr.K[0, 0]:.0f} px vs nominal {nom.K[0, 0]:.0f} px "
                f"(x{fx_r:.2f})")
        cause, why = "", ""
        # The first survey photo's board pose in the camera, and its surveyed pose.
        first = ext.photos[0] if ext.photos else ext
        R_cb, t_cb = first.R_cam_board, first.t_cam_board
        R_tb, t_tb = (np.asarray(sc.poses[0][0], float), np.asarray(sc.poses[0][1], float))
        c_b = -R_cb.T @ t_cb  # camera centre in the board frame, m
        if df > tol.focal_warn:
            cause = "focal"
            match = [o for o, n in nominal.items() if o != name
                     and abs(intr.K[0, 0] / n.K[0, 0] - 1.0) < tol.focal_warn]
            why = ("another camera's board photos? " + (
                f"fx matches camera {match[0]!r}'s nominal {nominal[match[0]].K[0, 0]:.0f} px; "
                if match else "") + f"check calibration.images.{name} (or the lens and zoom, "
                "or the rig file's fx)")
        if not cause:
            # Candidate explanations, each with how near it brings the camera to the nominal
            # position (m); the nearest under the warn distance is named. The square ratio is
            # fitted (one free number), the others are not: it is charged a quarter of the warn
            # distance, so that a swap that fits as well wins (front and left look alike).
            candidates: list[tuple[float, str, str, dict[str, Any]]] = []
            v = R_tb @ c_b
            k = float(v @ (nom.centre - t_tb) / max(float(v @ v), 1e-12))
            rest = float(np.linalg.norm(k * v + t_tb - nom.centre))
            numbers["square_ratio"] = k
            numbers["centre_offset_after_square_ratio_m"] = rest
            if abs(k - 1.0) > tol.square_ratio_min and rest < min(tol.centre_warn_m, 0.5 * dc):
                candidates.append((rest + 0.25 * tol.centre_warn_m, "square", (
                    f"a wrong survey square size? the camera is {1.0 / k:.3f} x as far from "
                    f"the board as {rig_label} implies; a square of "
                    f"{1e3 * k * sc.board.square:.1f} mm instead of "
                    f"{1e3 * sc.board.square:.1f} mm (ratio {k:.3f}) would bring it within "
                    f"{1e3 * rest:.0f} mm of its nominal position: check "
                    f"calibration.survey_board.{name}.square"), {}))
            for other, osc in cameras.items():
                if other == name or other not in nominal:
                    continue
                scale = osc.board.square / sc.board.square * (
                    osc.intrinsics.K[0, 0] / intr.K[0, 0])
                R_to, t_to = (np.asarray(osc.poses[0][0], float),
                              np.asarray(osc.poses[0][1], float))
                d_other = float(np.linalg.norm(R_to @ (scale * c_b) + t_to
                                               - nominal[other].centre))
                if d_other < tol.centre_warn_m:
                    candidates.append((d_other, "swapped", (
                        f"swapped survey photos? with camera {other!r}'s surveyed board pose "
                        f"this photo puts the camera {1e3 * d_other:.0f} mm from {other!r}'s "
                        f"nominal position: check calibration.survey.{name} and "
                        f"calibration.survey.{other}"), {"swapped_with": other}))
                d_own = float(np.linalg.norm(R_to @ c_b + t_to - nom.centre))
                if d_own < tol.centre_warn_m:
                    candidates.append((d_own, "pose", (
                        f"a wrong survey pose? with camera {other!r}'s surveyed board pose the "
                        f"camera lands {1e3 * d_own:.0f} mm from its nominal position: check "
                        f"calibration.survey_board_pose.{name}"), {"pose_of": other}))
            if candidates:
                _, cause, why, extra = min(candidates, key=lambda c: c[0])
                numbers.update(extra)
        if not cause:
            cause = "pose"
            # The board pose that puts the camera at its nominal pose: T_tb = T_tc_nom T_cb.
            R_tb_n = nom.R_cam_tunnel.T @ R_cb
            t_tb_n = nom.R_cam_tunnel.T @ (t_cb - nom.t_cam_tunnel)
            dt = float(np.linalg.norm(t_tb_n - t_tb))
            dr = _angle_deg(R_tb_n, R_tb)
            numbers["implied_board_t"] = t_tb_n.tolist()
            numbers["implied_board_rvec"] = rotation_vector(R_tb_n).tolist()
            numbers["implied_board_offset_m"] = dt
            numbers["implied_board_rotation_deg"] = dr
            why = (f"a wrong survey pose? for the camera to sit at its nominal pose the board "
                   f"(first inner corner) would be at t = [{t_tb_n[0]:.3f}, {t_tb_n[1]:.3f}, "
                   f"{t_tb_n[2]:.3f}] m, {1e3 * dt:.0f} mm and {dr:.1f} deg from "
                   f"calibration.survey_board_pose.{name} (or {rig_label} is wrong)")
        level = "error" if err else "warn"
        out[name] = RigCheck(name, level, f"{what}: {why}", cause, numbers)
    return out


def rescaled_camera(camera: Camera, size: tuple[int, int], what: str = "the video") -> Camera:
    """The camera with its intrinsics rescaled to an image ``size`` (w, h) px, pixel centres kept
    (``u' + 0.5 = (u + 0.5) * w' / w``); a size of another aspect ratio raises an
    :class:`InputError` naming the camera and both sizes.

    The calibration's name for :func:`fbtrack.geometry.views.camera_at_size`, which holds the
    rule (one source of truth for the calibration check and the detector)."""
    return camera_at_size(camera, size, what)
