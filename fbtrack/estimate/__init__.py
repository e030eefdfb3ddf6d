"""The estimator: a JAX multi-view smoother with honest uncertainty.

Public API::

    fit(detections, calibration, tunnel, fan_log, model=None, mcmc=True, settings=None,
        progress=True) -> FitResult
    fit_campaign(runs: list[RunData], tunnel, model=None, mcmc=True, settings=None,
                 progress=True) -> CampaignResult
    fit_experiment(experiment=None, detections=None, calibration=None, model=None,
                   mcmc=True, out_dir=None, progress=True, tunnel=None, **settings)
        -> Path                                         # what `fbtrack fit` runs
    fit_campaign_experiments([exp1, exp2, ...], model=None, mcmc=True, progress=True)
        -> list[Path]                                   # `fbtrack fit exp1 exp2 ...`
    model_names() -> tuple[str, ...]; get_model(name) -> the model's class

``model``: a process model of :mod:`.models` by name ("drag", "kinematic", "ballistic", ...) or
class; None: ``FitSettings.model`` (``[estimate] model``, default "drag").

Implementation modules: :mod:`.camera_jax` (pinhole + OpenCV distortion in JAX),
:mod:`.models` (the process models as objects, one final class per model, and their registry),
:mod:`.dynamics` (their shared building blocks), :mod:`.model` (layout, whitened residuals,
priors, gauge), :mod:`.blocksolve` (the O(T) block-arrow lineax solver), :mod:`.map`
(optimistix LM / GN), :mod:`.laplace` (marginals, log det), :mod:`.noise` (EM of the noise
scales), :mod:`.mcmc` (emcee), :mod:`.campaign`, :mod:`.quantities`, :mod:`.outputs`,
:mod:`.simulate` (synthetic truth for tests), :mod:`.stage` (the fit stage: an experiment's
files read and fitted). See docs/estimation.md.
"""

from __future__ import annotations

from fbtrack.estimate.campaign import CampaignResult, RunData, fit_campaign
from fbtrack.estimate.fitting import FitResult, RunFit
from fbtrack.estimate.models import get_model, model_names
from fbtrack.estimate.one_run import fit
from fbtrack.estimate.settings import FitSettings
from fbtrack.estimate.stage import fit_campaign_experiments, fit_experiment

__all__ = ["fit", "fit_campaign", "fit_experiment", "fit_campaign_experiments", "FitResult",
           "RunFit", "FitSettings", "RunData", "CampaignResult", "model_names", "get_model"]
