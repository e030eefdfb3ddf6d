"""One run's fit, the estimator's public :func:`fit`.

Why a module of its own: under the default ``air_level = "cut"`` a run is fitted as a campaign of
one (:func:`fbtrack.estimate.campaign.fit_campaign`: the air mapping from the tunnel's prior,
propagated to v_T), otherwise by the shared core :func:`fbtrack.estimate.fitting.fit_runs`. It
sits above both, so the core does not reach back up into campaigns.
"""

from __future__ import annotations

from typing import Any

import pandas as pd

from fbtrack._jax import enable_x64
from fbtrack.estimate.campaign import RunData, fit_campaign
from fbtrack.estimate.data import prepare_run
from fbtrack.estimate.fitting import FitResult, fit_runs
from fbtrack.estimate.models import get_model
from fbtrack.estimate.settings import FitSettings
from fbtrack.geometry.tunnel import Tunnel
from fbtrack.io.calibration import Calibration

__all__ = ["fit"]


def fit(detections: pd.DataFrame, calibration: Calibration, tunnel: Tunnel | None,
        fan_log: Any = None, model: Any = None, mcmc: bool = True,
        settings: FitSettings | None = None, progress: bool = True, name: str = "run",
        source: str | None = None) -> FitResult:
    """Fit one run: the 3D path, velocities, the process model's globals and derived quantities
    (v_T(t) and the air mapping of the drag model), refined cameras, with Laplace and
    (``mcmc``) emcee uncertainty.

    ``model``: the process model, a registered name (:func:`fbtrack.estimate.models.
    model_names`) or class; None: ``settings.model`` (default ``"drag"``).

    ``detections``: the pipeline's table (``camera, frame, time, u_raw, v_raw, ...``) or
    another tracker's (:mod:`fbtrack.estimate.detections`; ``source`` its file, named in
    messages); ``calibration``: cameras and pose covariances; ``tunnel``: geometry and the
    air-mapping prior, or None for any rig (no walls, no air: kinematic and ballistic models,
    gravity along ``settings.gravity``); ``fan_log``: FanLog, DataFrame ``time, fan``, CSV path
    or a constant setting (needed by a model with a ``fan`` input). Raises InputError /
    EstimationError on input
    that cannot give a result.
    With ``settings.air_level == "cut"`` (the default) the air mapping is the tunnel prior,
    propagated to v_T (:func:`fbtrack.estimate.campaign.fit_campaign`); no emcee is needed
    then, since nothing in the run informs the coefficients.
    """
    enable_x64()
    settings = settings or FitSettings()
    cls = get_model(settings.model if model is None else model)
    if settings.air_level == "cut" and cls.air_mapping:
        return fit_campaign([RunData(detections, calibration, fan_log, name, source=source)],
                            tunnel, cls, mcmc, settings, progress)
    run = prepare_run(detections, calibration, tunnel, fan_log, cls, name, source=source,
                      time_unit=settings.time_unit, duplicates=settings.duplicates)
    return fit_runs([run], tunnel, cls, mcmc, settings, progress)
