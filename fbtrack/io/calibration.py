"""The calibration file (``results/calibration.json``): cameras with their uncertainties.

Written by :mod:`fbtrack.calibrate`, read by the estimator. Format (docs/formats.md)::

    {"format": "fbtrack-calibration", "version": 1,
     "cameras": {"front": {
        "image_size": [w, h], "K": [[3x3]], "dist": [k1, k2, p1, p2, k3], "rms": px,
        "intrinsics_sd": {"fx": px, "fy": px, "cx": px, "cy": px, "k1": .., "k2": .., "p1": ..,
                          "p2": .., "k3": ..},
        "R_cam_tunnel": [[3x3]], "t_cam_tunnel": [3] (m), "centre": [3] (m, tunnel frame),
        "pose_cov": [[6x6]],   # covariance of (d_omega (rad), d_t (m)), see below
        ... free-form diagnostics: "per_image", "rejected", "warnings"}}}

Pose perturbation convention (used by the estimator's extrinsic refinement):
``R = Exp(d_omega) @ R0`` with ``d_omega`` (3,) rad in the camera frame, ``t = t0 + d_t`` (3,) m.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fbtrack.errors import InputError
from fbtrack.geometry.camera import Camera
from fbtrack.io.atomic import atomic_write_text
from fbtrack.models import Rig

FORMAT = "fbtrack-calibration"
INTRINSIC_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
_CORE_KEYS = ("image_size", "fps", "K", "dist", "intrinsics_sd", "R_cam_tunnel", "t_cam_tunnel",
              "centre", "pose_cov")


@dataclass
class Calibration:
    """Calibrated cameras by name, with the covariance of each pose (6, 6) and the 1-sigma
    uncertainty of each intrinsic parameter."""

    cameras: dict[str, Camera]
    pose_cov: dict[str, np.ndarray]
    intrinsics_sd: dict[str, dict[str, float]] = field(default_factory=dict)
    diagnostics: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.cameras)

    @classmethod
    def from_rig(cls, rig: Rig, rotation_sd: float = np.deg2rad(0.2),
                 translation_sd: float = 0.005) -> Calibration:
        """A calibration taken from a rig description with stated pose uncertainty
        (``rotation_sd`` rad, ``translation_sd`` m, 1 sigma per axis)."""
        cov = np.diag([rotation_sd**2] * 3 + [translation_sd**2] * 3)
        return cls(dict(rig.cameras), {n: cov.copy() for n in rig.cameras})


def _camera_to_dict(cam: Camera, cov: np.ndarray, sd: dict[str, float],
                    diag: dict[str, Any]) -> dict[str, Any]:
    out = {
        "image_size": list(cam.image_size),
        "fps": cam.fps,
        "K": np.asarray(cam.K).tolist(),
        "dist": np.asarray(cam.dist).reshape(5).tolist(),
        "intrinsics_sd": dict(sd),
        "R_cam_tunnel": np.asarray(cam.R_cam_tunnel).tolist(),
        "t_cam_tunnel": np.asarray(cam.t_cam_tunnel).tolist(),
        "centre": cam.centre.tolist(),
        "pose_cov": np.asarray(cov).tolist(),
    }
    out.update(diag)
    return out


def calibration_to_json(cal: Calibration) -> str:
    """Serialise a calibration to the documented JSON text."""
    cams = {
        name: _camera_to_dict(cam, cal.pose_cov[name], cal.intrinsics_sd.get(name, {}),
                              cal.diagnostics.get(name, {}))
        for name, cam in cal.cameras.items()
    }
    return json.dumps({"format": FORMAT, "version": 1, "cameras": cams}, indent=1)


def write_calibration(cal: Calibration, path: str | Path) -> Path:
    """Write a calibration file atomically (temporary file, then rename)."""
    return atomic_write_text(path, calibration_to_json(cal))


def read_calibration(path: str | Path) -> Calibration:
    """Read a calibration file; any problem raises InputError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise InputError("calibration file not found (run 'fbtrack calibrate' first)", path)
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"cannot read calibration JSON: {exc}", path) from None
    if data.get("format") == "fbtrack-intrinsics":
        raise InputError("an intrinsics file (fbtrack calibrate --images): it has no camera "
                         "pose; calibrate the pose too with fbtrack calibrate --images DIR "
                         "--survey PHOTO --survey-pose POSE.toml --camera NAME --out NAME.json",
                         path)
    if data.get("format") != FORMAT:
        raise InputError(f"not an fbtrack calibration file (format={data.get('format')!r})", path)
    cameras, covs, sds, diags = {}, {}, {}, {}
    for name, c in data.get("cameras", {}).items():
        try:
            K = np.asarray(c["K"], float).reshape(3, 3)
            dist = np.asarray(c["dist"], float).reshape(5)
            R = np.asarray(c["R_cam_tunnel"], float).reshape(3, 3)
            t = np.asarray(c["t_cam_tunnel"], float).reshape(3)
            cov = np.asarray(c.get("pose_cov", np.eye(6) * 1e-6), float).reshape(6, 6)
            size = tuple(int(v) for v in c["image_size"])
        except (KeyError, ValueError, TypeError) as exc:
            raise InputError(f"camera {name!r}: missing or malformed entry ({exc})", path) from None
        for label, arr in (("K", K), ("dist", dist), ("R_cam_tunnel", R), ("t_cam_tunnel", t),
                           ("pose_cov", cov)):
            if not np.all(np.isfinite(arr)):
                raise InputError(f"camera {name!r}: {label} has non-finite values", path)
        if abs(np.linalg.det(K)) < 1e-9 or abs(np.linalg.det(R) - 1.0) > 1e-6:
            raise InputError(f"camera {name!r}: singular K or R_cam_tunnel is not a rotation",
                             path)
        cameras[name] = Camera(name, K, dist, R, t, size, float(c.get("fps", 30.0)))
        covs[name] = cov
        sds[name] = {k: float(v) for k, v in c.get("intrinsics_sd", {}).items()}
        # Everything beyond the camera model is a diagnostic (rms, per-image errors, rejected
        # images, warnings, intrinsics covariance, survey details): keep it all.
        diags[name] = {k: v for k, v in c.items() if k not in _CORE_KEYS}
    if not cameras:
        raise InputError("calibration file has no cameras", path)
    return Calibration(cameras, covs, sds, diags)


def read_calibrations(paths: list[str | Path] | str | Path) -> Calibration:
    """Read one calibration file, or several (one per camera, e.g. from ``fbtrack calibrate
    --images ... --camera NAME``) merged into one; a camera named in two files is an error
    naming both."""
    if isinstance(paths, str | Path):
        return read_calibration(paths)
    paths = [Path(p) for p in paths]
    if len(paths) == 1:
        return read_calibration(paths[0])
    cams, covs, sds, diags, where = {}, {}, {}, {}, {}
    for p in paths:
        c = read_calibration(p)
        for name in c.names:
            if name in cams:
                raise InputError(f"camera {name!r} is in two calibration files ({where[name]} "
                                 "and this one)", p)
            where[name] = p
            cams[name] = c.cameras[name]
            covs[name] = c.pose_cov[name]
            sds[name] = c.intrinsics_sd.get(name, {})
            diags[name] = c.diagnostics.get(name, {})
    return Calibration(cams, covs, sds, diags)
