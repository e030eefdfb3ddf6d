"""Settings of the estimator (``[estimate]`` in the experiment file)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fbtrack.config import settings_from_table
from fbtrack.errors import InputError
from fbtrack.estimate.detections import DUPLICATE_RULES, TIME_UNITS

#: The robust losses of the reprojection terms (``[estimate] robust``).
ROBUST_LOSSES = ("huber", "cauchy", "mixture")
#: The pixel-error models (``[estimate] error_model``).
ERROR_MODELS = ("white", "ar1")

__all__ = ["FitSettings"]


@dataclass(frozen=True)
class FitSettings:
    """Tunable parts of :func:`fbtrack.estimate.fit`; defaults are physical, not tuned to a seed.

    ``model``: the process model (``[estimate] model``): a name of the registry
    (:func:`fbtrack.estimate.models.model_names`: "drag", the default, a firebrand in the
    tunnel's air; "kinematic"; "ballistic"; ...); ``fit(model=...)`` and ``fbtrack fit --model``
    take precedence.
    Noise: ``pixel_sigma`` px (starting value; re-estimated per camera when
    ``estimate_noise``), ``huber_k`` (robust threshold, in sigma), ``robust`` "huber",
    "cauchy" or "mixture" (the final loss: the fit starts with Huber, which is convex, then
    switches to the redescending Cauchy loss, under which a gross error has almost no pull on
    the path; "mixture" goes on to a gross-error mixture: each detection is of the body, with
    the camera's Gaussian pixel error, or with probability ``outlier_rate`` (a prior mean,
    learnt per run and camera by the noise EM) not of it at all, anywhere in the image. Under a
    Cauchy loss a track on the wrong blob still pulls the camera's pixel sigma up, by up to
    k^2 per detection against 1 of an inlier, until the camera is ignored at a sigma of
    hundreds of px and nothing is flagged; the mixture's outlier term does not depend on the
    sigma). ``walls``: keep the
    brand inside the working section (a hinge of ``wall_softness`` m on the distance beyond a
    wall, the screen or the exit; positions are reported inside). Drag model: the random
    acceleration (what the drag law does not explain) is an Ornstein-Uhlenbeck process per axis
    with starting sd ``accel_sd`` = (lateral, vertical) m/s^2 and a correlation time chosen
    among ``accel_time`` (s, shared by the axes) by the Laplace marginal likelihood (a short
    time is white-noise acceleration: rough forcing; a long one smooth forcing); ``accel_white``
    adds an estimated white-noise acceleration on top (rough forcing; see docs). White-noise
    acceleration densities (m^2/s^3):
    ``q_kinematic`` (every axis of the kinematic model), ``q_ballistic``; ``q_log_vt`` 1/s and
    ``q_log_vt_rate`` 1/s^3 (starting densities of log v_T's local linear trend: its own random
    walk and that of its rate; ``estimate_log_vt_walk`` False holds them). ``estimate_noise``
    estimates the pixel sigmas, the acceleration densities and the log v_T densities at the
    maximum of the Laplace marginal likelihood (accelerated EM, at most ``noise_iterations`` EM
    steps).
    ``g_prior`` (mean, sd) m/s^2 for the ballistic model.
    ``refine_cameras`` False holds the extrinsics at the calibration; ``single_view_cut`` (default
    False; measured harmful, kept for the ablation) lets only frames seen by two or more cameras
    inform the refinement (``stop_gradient`` on the other frames' poses, zero camera blocks in
    the Jacobian, the Laplace posterior and the noise EM). It is a fixed point with a positive
    feedback loop (a one-view frame's position follows the cameras through its pixel values and
    drags the multi-view frames, which move the cameras further): on the twin it worsened the
    position 1.5 -> 3.6 mm (see docs/estimation.md, "The single-view cut").
    Solver: ``solver`` ("auto":
    Gauss-Newton with a Levenberg-Marquardt fallback, "gn" or "lm"), ``max_steps``,
    ``gn_tol`` (Gauss-Newton stops when the RMS of its step in posterior-sd units is below it;
    10x looser inside the noise EM), ``rtol``, ``atol`` (Levenberg-Marquardt's Cauchy test);
    ``pad_multiple`` pads T so that runs of similar
    length share one compilation. MCMC: ``walkers``, ``target_ess``, ``min_steps``,
    ``max_steps_mcmc``, ``max_seconds``, ``air_level`` (``"cut"``, the default: the air
    mapping comes from the tunnel prior and reference runs only and its uncertainty is
    propagated to v_T; ``"joint"``: the brand's dynamics inform it too, which leans the level
    up on long flights -- see :mod:`fbtrack.estimate.campaign`; drag model only),
    ``share_cameras`` (a campaign's runs share one refinement per camera: the same rig on
    the same day, one calibration for all runs), ``mcmc_noise`` (also sample the pixel sigmas
    and the process-noise scales, the inner matrix refactorised per walker: slower),
    ``n_propagate``
    posterior samples propagated to the
    per-frame quantities, ``seed``.

    Centre offset (``centre_offset``: "auto", "on" or "off"): a blob detector reports the centre
    of what glows, which a flame or an uneven glow puts off the body's centre by a few mm, the
    same offset in every camera and slowly varying (measured on the twin's rendered runs through
    the detector: 3-6 mm RMS along the flow on the standard preset, 10-14 mm on the hard one,
    1-3 mm across; the front and left cameras' vertical pixel errors correlate 0.9, their
    correlation time is 0.3-0.7 s). Common to the cameras, it never shows in the residuals, and
    unmodelled the smoother reads it as motion. With the offset on, the state carries a 3D
    offset o (m) between the body's centre p and the point the cameras see (p + o), an
    Ornstein-Uhlenbeck process per axis with stationary sd ``centre_offset_sd`` = (across,
    along the flow) m and correlation time ``centre_offset_time`` s: a prior on the detector,
    not something the data can estimate. "auto" turns it on for detections that carry blob
    boxes (``xmin, ymin, xmax, ymax``: a blob detector's output) and off for point detections.

    Pixel errors (``error_model``): ``"white"`` (independent from frame to frame) or
    ``"ar1"``: each camera's errors an AR(1) in time with stationary sd ``pixel_sigma`` and
    coefficient rho per run and camera, learnt with the sigmas by the noise EM from
    ``pixel_rho`` (a flame that leans for several frames, flicker, a partly cut body make
    errors that persist; taken as independent they tell the smoother more than they know about
    velocities and less about the slow wander of a position). The reprojection residuals are
    then the AR(1)'s innovations; a gap in a camera's detections restarts its chain.

    Any rig: ``gravity`` (3,) the direction gravity pulls in the calibration's frame (default
    the tunnel frame's -z; the ballistic model's g acts along it, the drag model needs -z).
    Tables from other trackers (:mod:`fbtrack.estimate.detections`): ``time_unit`` of the
    table's ``time`` ("s", "ms", "us" or "frames": frame / fps), ``duplicates`` ("error",
    "quality" or "nearest": several candidates of one camera and frame).
    """

    model: str = "drag"
    pixel_sigma: float = 1.0
    huber_k: float = 3.0
    robust: str = "cauchy"
    walls: bool = True
    wall_softness: float = 0.005
    accel_sd: tuple[float, float] = (0.1, 0.1)
    accel_time: tuple[float, ...] = (0.5,)
    accel_white: bool = False
    q_kinematic: float = 0.5
    q_ballistic: float = 1e-4
    q_log_vt: float = 1e-4
    q_log_vt_rate: float = 1e-4
    estimate_noise: bool = True
    estimate_log_vt_walk: bool = True
    noise_iterations: int = 30
    g_prior: tuple[float, float] = (9.0, 3.0)
    refine_cameras: bool = True
    single_view_cut: bool = False
    solver: str = "auto"
    max_steps: int = 200
    gn_tol: float = 1e-4
    rtol: float = 1e-6
    atol: float = 1e-6
    pad_multiple: int = 128
    walkers: int = 16
    target_ess: int = 1000
    min_steps: int = 300
    max_steps_mcmc: int = 6000
    max_seconds: float = 120.0
    n_propagate: int = 200
    mcmc_noise: bool = False
    air_level: str = "cut"
    share_cameras: bool = False
    seed: int = 0
    centre_offset: str = "auto"
    centre_offset_sd: tuple[float, float] = (0.0015, 0.003)
    centre_offset_time: float = 0.5
    gravity: tuple[float, ...] = (0.0, 0.0, -1.0)
    time_unit: str = "s"
    duplicates: str = "error"
    error_model: str = "white"
    pixel_rho: float = 0.0
    outlier_rate: float = 0.05

    @classmethod
    def from_mapping(cls, data: dict[str, Any], path: str | Path | None = None
                     ) -> FitSettings:
        """Build from an ``[estimate]`` table: each key and the type of its value checked by
        :func:`fbtrack.config.settings_from_table`, then the ranges and choices here; every
        error names the key and the file."""
        kw = settings_from_table(cls, data, "estimate", path, signed=("gravity",))
        try:
            return cls(**kw)
        except InputError as exc:
            raise InputError(exc.problem, path) from None

    def __post_init__(self) -> None:
        from fbtrack.estimate.models import model_names

        if self.model not in model_names():
            raise InputError(f"[estimate] model must be one of {list(model_names())}, got "
                             f"{self.model!r}")
        if self.robust not in ROBUST_LOSSES:
            raise InputError(f"[estimate] robust must be one of {list(ROBUST_LOSSES)}, got "
                             f"{self.robust!r}")
        if not 0.0 < self.outlier_rate < 0.5:
            raise InputError(f"[estimate] outlier_rate must be in (0, 0.5) (the prior share "
                             f"of a camera's detections that are not of the body), got "
                             f"{self.outlier_rate}")
        if self.robust == "mixture" and not self.huber_k > 1.5:
            raise InputError(f"[estimate] robust = 'mixture' needs huber_k > 1.5 (its Cauchy "
                             f"core's scale; k^2 > 2 for a proper density), got {self.huber_k}")
        if self.robust == "mixture" and self.error_model == "ar1":
            raise InputError("[estimate] robust = 'mixture' with error_model = 'ar1': the "
                             "gross-error mixture is built for white pixel errors; use "
                             "robust = 'cauchy' with the AR(1) errors")
        if not self.wall_softness > 0:
            raise InputError("[estimate] wall_softness must be > 0")
        if self.air_level not in ("joint", "cut"):
            raise InputError(f"[estimate] air_level must be 'joint' or 'cut', got "
                             f"{self.air_level!r}")
        if self.solver not in ("auto", "lm", "gn"):
            raise InputError(f"[estimate] solver must be 'auto', 'lm' or 'gn', got "
                             f"{self.solver!r}")
        for name in ("gn_tol", "pixel_sigma", "huber_k", "q_kinematic", "q_ballistic", "q_log_vt",
                     "q_log_vt_rate"):
            if not getattr(self, name) > 0:
                raise InputError(f"[estimate] {name} must be > 0")
        if len(self.accel_sd) != 2 or not all(x > 0 for x in self.accel_sd):
            raise InputError("[estimate] accel_sd must be two numbers > 0 (lateral, vertical)")
        if self.centre_offset not in ("auto", "on", "off"):
            raise InputError(f"[estimate] centre_offset must be 'auto', 'on' or 'off', got "
                             f"{self.centre_offset!r}")
        if (len(self.centre_offset_sd) != 2 or not all(x > 0 for x in self.centre_offset_sd)
                or not self.centre_offset_time > 0):
            raise InputError("[estimate] centre_offset_sd must be two numbers > 0 (across, "
                             "along the flow) m and centre_offset_time > 0 s")
        if len(self.gravity) != 3 or not np.linalg.norm(self.gravity) > 0:
            raise InputError(f"[estimate] gravity must be a direction of three numbers (the "
                             f"calibration's frame), got {list(self.gravity)}")
        if self.time_unit not in (*TIME_UNITS, "frames"):
            raise InputError(f"[estimate] time_unit must be one of {[*TIME_UNITS, 'frames']}, "
                             f"got {self.time_unit!r}")
        if self.duplicates not in DUPLICATE_RULES:
            raise InputError(f"[estimate] duplicates must be one of {list(DUPLICATE_RULES)}, "
                             f"got {self.duplicates!r}")
        if self.error_model not in ERROR_MODELS:
            raise InputError(f"[estimate] error_model must be one of {list(ERROR_MODELS)}, "
                             f"got {self.error_model!r}")
        if not -0.5 <= self.pixel_rho <= 0.95:
            raise InputError(f"[estimate] pixel_rho must be in [-0.5, 0.95] (the AR(1) "
                             f"coefficient of the pixel errors), got {self.pixel_rho}")
        if self.mcmc_noise and self.error_model == "ar1":
            raise InputError("[estimate] mcmc_noise samples white pixel errors' sigmas only; "
                             "with error_model = 'ar1' leave it off (the sigmas and "
                             "coefficients come from the noise EM)")
        if len(self.accel_time) < 1 or not all(x > 0 for x in self.accel_time):
            raise InputError("[estimate] accel_time must be one or more times > 0 s")
