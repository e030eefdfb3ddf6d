"""The estimator: a JAX multi-view smoother with honest uncertainty.

Public API::

    fit(detections, calibration, tunnel, fan_log, model="drag", mcmc=True, settings=None,
        progress=True) -> FitResult
    fit_campaign(runs: list[RunData], tunnel, model="drag", mcmc=True, settings=None,
                 progress=True) -> CampaignResult
    fit_experiment(experiment=None, detections=None, calibration=None, model="drag",
                   mcmc=True, out_dir=None, progress=True) -> Path   # what `fbtrack fit` runs

Implementation modules: :mod:`.camera_jax` (pinhole + OpenCV distortion in JAX),
:mod:`.dynamics` (drag, kinematic, ballistic), :mod:`.model` (layout, whitened residuals,
priors, gauge), :mod:`.blocksolve` (the O(T) block-arrow lineax solver), :mod:`.map`
(optimistix LM / GN), :mod:`.laplace` (marginals, log det), :mod:`.noise` (EM of the noise
scales), :mod:`.mcmc` (emcee), :mod:`.campaign`, :mod:`.quantities`, :mod:`.outputs`,
:mod:`.simulate` (synthetic truth for tests). See docs/estimation.md.
"""

from __future__ import annotations

from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

from fbtrack.estimate.campaign import CampaignResult, RunData, fit_campaign  # noqa: E402
from fbtrack.estimate.fitting import FitResult, RunFit, fit  # noqa: E402
from fbtrack.estimate.settings import FitSettings  # noqa: E402

__all__ = ["fit", "fit_campaign", "fit_experiment", "FitResult", "RunFit", "FitSettings",
           "RunData", "CampaignResult"]


def _read_detections(path: Path):
    import pandas as pd

    from fbtrack.errors import InputError

    if not path.is_file():
        raise InputError("detections table not found (run 'fbtrack detect' first)", path)
    try:
        from fbtrack.io.tables import read_table

        return read_table(path)
    except ImportError:  # pragma: no cover - the tables module is part of the package
        return pd.read_parquet(path) if path.suffix == ".parquet" else pd.read_csv(path)


def fit_experiment(experiment=None, detections=None, calibration=None, model: str = "drag",
                   mcmc: bool = True, out_dir=None, progress: bool = True) -> Path:
    """Fit an experiment (or a detections table plus a calibration file, without videos) and
    write the results folder; returns the path of ``trajectory.csv``.

    From an experiment: its tunnel, rig, fan log and ``[estimate]`` settings; detections from
    ``results/detections.parquet`` (or ``.csv``) and calibration from
    ``results/calibration.json`` unless given. Without one: ``detections`` and ``calibration``
    paths are required; the tunnel is the built-in one; the fan log is a ``fan_log.csv`` beside
    the detections or a ``fan`` column of the table (needed by the drag model).
    """
    import numpy as np
    import pandas as pd

    from fbtrack.errors import InputError
    from fbtrack.estimate.outputs import write_fit
    from fbtrack.io.calibration import Calibration, read_calibration
    from fbtrack.models import load_tunnel

    settings = FitSettings()
    fan_log = None
    attrs = {}
    if experiment is not None:
        from fbtrack.config import load_experiment

        exp = load_experiment(experiment)
        tunnel = exp.tunnel
        settings = FitSettings.from_mapping(exp.section("estimate"), exp.path)
        res_dir = exp.results_dir
        if detections is None:
            cands = [res_dir / "detections.parquet", res_dir / "detections.csv"]
            detections = next((p for p in cands if p.is_file()), cands[-1])
        if calibration is None:
            calibration = res_dir / "calibration.json"
        fan_log = exp.fan_log
        out = Path(out_dir) if out_dir is not None else res_dir
        attrs["experiment"] = exp.name
        if not Path(calibration).is_file():
            cal = Calibration.from_rig(exp.rig)
            attrs["calibration"] = "rig file (no calibration.json)"
        else:
            cal = read_calibration(calibration)
    else:
        if detections is None or calibration is None:
            raise InputError("without an experiment file, give both --detections and "
                             "--calibration")
        tunnel = load_tunnel()
        cal = read_calibration(calibration)
        out = Path(out_dir) if out_dir is not None else Path(detections).parent
    det_path = Path(detections)
    table = _read_detections(det_path)
    if fan_log is None and model == "drag":
        beside = det_path.parent / "fan_log.csv"
        if beside.is_file():
            fan_log = beside
        elif "fan" in table.columns:
            per_frame = table.dropna(subset=["fan"]).groupby("frame")[["time", "fan"]].first()
            fan_log = pd.DataFrame({"time": per_frame["time"].to_numpy(float),
                                    "fan": per_frame["fan"].to_numpy(float)})
        else:
            raise InputError("the drag model needs a fan log: give an experiment with "
                             "[logs] fan, put fan_log.csv beside the detections, or use "
                             "--model kinematic", det_path)
    result = fit(table, cal, tunnel, fan_log, model=model, mcmc=mcmc, settings=settings,
                 progress=progress, name=det_path.stem)
    for k, v in list(attrs.items()):
        attrs[k] = str(v)
    attrs["n_frames"] = int(np.size(result.time))
    return write_fit(result, out, attrs=attrs)
