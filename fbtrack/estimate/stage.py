"""The fit stage: one experiment's (or a day's campaign's) inputs read and fitted, what
`fbtrack fit` runs (:func:`fit_experiment`, :func:`fit_campaign_experiments`; re-exported by
:mod:`fbtrack.estimate`)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from fbtrack._jax import enable_x64
from fbtrack.estimate.campaign import RunData, fit_campaign
from fbtrack.estimate.models import get_model, model_names
from fbtrack.estimate.one_run import fit
from fbtrack.estimate.settings import FitSettings

if TYPE_CHECKING:   # annotations only: these modules stay lazy at run time
    from fbtrack.geometry.tunnel import Tunnel
    from fbtrack.io.fanlog import FanLog

__all__ = ["fit_campaign_experiments", "fit_experiment"]


def _read_detections(path: Path):
    from fbtrack.errors import InputError

    if not path.is_file():
        raise InputError("detections table not found (run 'fbtrack detect' first)", path)
    from fbtrack.io.tables import read_table

    return read_table(path)


def _experiment_inputs(experiment=None, detections=None, calibration=None,
                       model=None, out_dir=None, tunnel_file=None,
                       overrides: dict | None = None) -> dict:
    """What a fit of one experiment needs: ``table`` (detections), ``calibration``,
    ``tunnel``, ``fan_log``, ``settings``, ``model`` (the process model's class: ``model``, or
    the experiment's ``[estimate] model``), ``out`` (results folder), ``attrs`` (output
    metadata), ``name`` and ``known_v_T`` (a reference run's ``[reference]``, else None).
    ``tunnel_file``: without an experiment, a tunnel description (default: none, any rig);
    ``overrides``: ``FitSettings`` fields set from the command line (gravity, time unit, ...)."""
    import pandas as pd

    from fbtrack.errors import InputError
    from fbtrack.io.calibration import read_calibrations
    from fbtrack.models import load_tunnel

    settings = FitSettings()
    # [logs] fan as a path, then on its clock (FanLog), or one beside the detections, or the
    # table's own fan column: whatever as_fan_schedule takes.
    fan_log: Path | FanLog | pd.DataFrame | None = None
    tunnel: Tunnel | None
    attrs: dict = {}
    known_v_T = None
    if experiment is not None:
        from fbtrack.config import load_experiment
        from fbtrack.estimate.reference import known_v_T_from_table

        exp = load_experiment(experiment)
        tunnel = exp.tunnel
        settings = FitSettings.from_mapping(exp.section("estimate"), exp.path)
        if tunnel_file is not None:
            raise InputError("--tunnel is for fits without an experiment file (the experiment "
                             "names its tunnel in [models])", exp.path)
        res_dir = exp.results_dir
        if detections is None:
            cands = [res_dir / "detections.parquet", res_dir / "detections.csv"]
            detections = next((p for p in cands if p.is_file()), cands[-1])
        if calibration is None:
            calibration = res_dir / "calibration.json"
        fan_log = exp.fan_log
        out = Path(out_dir) if out_dir is not None else res_dir
        attrs["experiment"] = exp.name
        name = exp.name
        if exp.section("reference"):
            known_v_T = known_v_T_from_table(exp.section("reference"), exp.environment_log,
                                             exp.path)
        cal_paths = [calibration] if isinstance(calibration, str | Path) else list(calibration)
        missing = [p for p in cal_paths if not Path(p).is_file()]
        if missing:
            # The rig file's nominal poses are no calibration: fitting on them gave paths
            # centimetres off with intervals that missed. Say so rather than guess.
            raise InputError("no calibration: run 'fbtrack calibrate' on this experiment first "
                             "(or give --calibration FILE)", missing[0])
        cal = read_calibrations(cal_paths)
    else:
        if detections is None or calibration is None:
            raise InputError("without an experiment file, give both --detections and "
                             "--calibration")
        # Any rig: no tunnel unless one is named (no walls, no air mapping; the drag model
        # needs one). The built-in tunnel's walls once moved a small rig's path onto z = 0.
        tunnel = load_tunnel(tunnel_file) if tunnel_file is not None else None
        cls = get_model(settings.model if model is None else model)
        if tunnel is None and cls.needs_tunnel:
            any_rig = [n for n in model_names() if not get_model(n).needs_tunnel]
            raise InputError(f"the {cls.name} model needs a tunnel (its air mapping): give an "
                             "experiment file or --tunnel FILE, or fit --model "
                             f"{' or '.join(any_rig)} (any rig)", detections)
        attrs["tunnel"] = str(tunnel_file) if tunnel_file is not None else "none (any rig)"
        cal = read_calibrations(calibration)
        out = Path(out_dir) if out_dir is not None else Path(detections).parent
        name = Path(detections).stem
    if overrides:
        settings = replace(settings, **overrides)
    cls = get_model(settings.model if model is None else model)
    det_path = Path(detections)
    table = _read_detections(det_path)
    if experiment is not None and fan_log is not None:
        # The fan log on its declared clock and unit, checked to cover the run.
        from fbtrack.experiment_logs import experiment_fan_log

        fan_log = experiment_fan_log(exp, table)
    if fan_log is None and "fan" in cls.input_names:
        beside = det_path.parent / "fan_log.csv"
        if beside.is_file():
            fan_log = beside
        elif "fan" in table.columns:
            per_frame = table.dropna(subset=["fan"]).groupby("frame")[["time", "fan"]].first()
            fan_log = pd.DataFrame({"time": per_frame["time"].to_numpy(float),
                                    "fan": per_frame["fan"].to_numpy(float)})
        else:
            raise InputError(f"the {cls.name} model needs a fan log: give an experiment with "
                             "[logs] fan, put fan_log.csv beside the detections, or use "
                             "--model kinematic", det_path)
    return {"table": table, "calibration": cal, "tunnel": tunnel, "fan_log": fan_log,
            "settings": settings, "model": cls, "out": out, "attrs": attrs, "name": name,
            "known_v_T": known_v_T, "det_path": det_path}


def fit_experiment(experiment=None, detections=None, calibration=None, model=None,
                   mcmc: bool = True, out_dir=None, progress: bool = True, tunnel=None,
                   **overrides) -> Path:
    """Fit an experiment (or a detections table plus a calibration file, without videos) and
    write the results folder; returns the path of ``trajectory.csv``.

    From an experiment: its tunnel, rig, fan log and ``[estimate]`` settings; detections from
    ``results/detections.parquet`` (or ``.csv``) and calibration from
    ``results/calibration.json`` unless given (a missing one is an error: the rig file's nominal
    poses are no calibration). Without one: ``detections`` and ``calibration`` paths are
    required; there is no tunnel (no walls, no air mapping: any rig) unless ``tunnel`` names a
    tunnel file; the fan log is a ``fan_log.csv`` beside the detections or a ``fan`` column of
    the table (needed by the drag model, which needs a tunnel too). ``overrides``: FitSettings
    fields (``gravity``, ``time_unit``, ``duplicates``, ...) over the experiment's. A
    ``[reference]`` table is used by campaigns (:func:`fit_campaign_experiments`); alone, a
    reference run is fitted like any other (its v_T estimated, a check of the stated one).
    """
    enable_x64()
    import numpy as np

    from fbtrack.estimate.outputs import write_fit

    inp = _experiment_inputs(experiment, detections, calibration, model, out_dir, tunnel,
                             overrides)
    result = fit(inp["table"], inp["calibration"], inp["tunnel"], inp["fan_log"],
                 model=inp["model"],
                 mcmc=mcmc, settings=inp["settings"], progress=progress,
                 name=inp["det_path"].stem, source=str(inp["det_path"]))
    attrs: dict[str, str | int] = {k: str(v) for k, v in inp["attrs"].items()}
    attrs["n_frames"] = int(np.size(result.time))
    return write_fit(result, inp["out"], attrs=attrs)


def fit_campaign_experiments(experiments: list, model=None, mcmc: bool = True,
                             progress: bool = True) -> list[Path]:
    """Fit several experiments of one campaign together (what ``fbtrack fit A B ...`` runs):
    the tunnel's air mapping shared, each run's path, v_T and cameras its own, experiments with
    a ``[reference]`` table (:mod:`fbtrack.estimate.reference`) as reference runs of known v_T.
    Tunnel and ``[estimate]`` settings are the first experiment's; every experiment must name
    the same tunnel. Each run's results go to its own results folder (as ``fbtrack fit``), the
    shared coefficients' posterior in each; returns the ``trajectory.csv`` paths in order."""
    enable_x64()
    import numpy as np

    from fbtrack.errors import InputError
    from fbtrack.estimate.outputs import write_fit

    if len(experiments) < 2:
        raise InputError("a campaign needs at least two experiments")
    inputs = [_experiment_inputs(e, model=model) for e in experiments]
    first = inputs[0]
    names = [i["name"] for i in inputs]
    if len(set(names)) != len(names):
        raise InputError(f"the campaign's experiments need different names, got {names} "
                         "(set [experiment] name)")
    for e, i in zip(experiments[1:], inputs[1:], strict=True):
        if i["tunnel"].air.coefficients() != first["tunnel"].air.coefficients() or \
                i["tunnel"].air.prior_sd() != first["tunnel"].air.prior_sd():
            raise InputError("its tunnel's air mapping differs from the first experiment's: a "
                             "campaign shares one tunnel", e)
    runs = [RunData(i["table"], i["calibration"], i["fan_log"], i["name"], i["known_v_T"],
                    str(i["det_path"])) for i in inputs]
    result = fit_campaign(runs, first["tunnel"], model=first["model"], mcmc=mcmc,
                          settings=first["settings"], progress=progress)
    paths = []
    for k, i in enumerate(inputs):
        attrs: dict[str, str | int] = {k2: str(v) for k2, v in i["attrs"].items()}
        attrs["n_frames"] = int(np.size(result.runs[k].time))
        attrs["campaign"] = ", ".join(names)
        if i["known_v_T"] is not None:
            attrs["reference_v_T"] = f"{i['known_v_T'][0]:.4f} +- {i['known_v_T'][1]:.4f} m/s"
        paths.append(write_fit(result, i["out"], run=k, attrs=attrs))
    return paths
