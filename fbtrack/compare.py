"""The ``fbtrack compare`` stage: a model against a fitted flight, written as tables and a
figure (the numbers are :mod:`fbtrack.analysis.model_comparison`'s, the figure
:mod:`fbtrack.plots.model_comparison`'s). The model is a trajectory file someone else simulated
(:func:`compare_model_file`) or a transport model fbtrack fits to the flight itself
(:func:`compare_transport_model`: ``3dof`` or ``6dof``), judged "agrees" / "disagrees"
(:func:`fbtrack.transport.compare.verdict`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from fbtrack.analysis.model_comparison import compare_with_model, read_model_trajectory
from fbtrack.errors import InputError
from fbtrack.io.atomic import atomic_write_text
from fbtrack.io.tables import read_table
from fbtrack.plots.model_comparison import plot_model_comparison
from fbtrack.plots.style import save_figure

__all__ = ["TRANSPORT_MODELS", "ComparisonFiles", "compare_experiment_model",
           "compare_model_file", "compare_transport_model"]


def compare_model_file(fitted: str | Path, model_path: str | Path, out_dir: str | Path | None
                       = None, offset: float = 0.0, fit_offset: bool = False,
                       quantities: Sequence[str] | None = None) -> Path:
    """Compare a model trajectory file with a fitted flight and write the results.

    ``fitted``: an experiment file (its ``results/trajectory.csv`` is used) or a trajectory
    table. Writes ``model_comparison.csv`` (the summary), ``model_comparison_frames.csv`` (the
    aligned frames) and ``model_comparison.png`` into ``out_dir`` (default: the trajectory's
    folder), atomically; returns the summary's path.
    """
    fitted = Path(fitted)
    if fitted.suffix.lower() == ".toml":
        traj_path = fitted.parent / "results" / "trajectory.csv"
        if not traj_path.is_file():
            raise InputError("no results/trajectory.csv: run 'fbtrack fit' first", fitted)
    else:
        traj_path = fitted
    trajectory = read_table(traj_path, columns=["time"])
    model = read_model_trajectory(model_path)
    cmp = compare_with_model(trajectory, model, quantities, offset, fit_offset)
    out = Path(out_dir) if out_dir is not None else traj_path.parent
    out.mkdir(parents=True, exist_ok=True)
    summary = cmp.summary.assign(offset_s=cmp.offset)
    atomic_write_text(out / "model_comparison_frames.csv", cmp.aligned.to_csv(index=False))
    fig = plot_model_comparison(cmp, model_label=Path(model_path).stem)
    save_figure(fig, out / "model_comparison.png")
    return atomic_write_text(out / "model_comparison.csv", summary.to_csv(index=False))


#: Transport models ``fbtrack compare --model`` fits itself (anything else is a trajectory file).
TRANSPORT_MODELS = ("3dof", "6dof")


@dataclass(frozen=True)
class ComparisonFiles:
    """What :func:`compare_experiment_model` wrote: ``summary`` (model_comparison.csv);
    ``verdict`` the one-line verdict (``"<model> agrees|disagrees: evidence"``; None for a
    trajectory file, which is scored but not judged); ``files`` every path written."""

    summary: Path
    verdict: str | None
    files: tuple[Path, ...]


def compare_experiment_model(fitted: str | Path, model: str | Path,
                             out_dir: str | Path | None = None, offset: float = 0.0,
                             fit_offset: bool = False, quantities: Sequence[str] | None = None,
                             stride: int = 1) -> ComparisonFiles:
    """``fbtrack compare``: ``model`` a name in :data:`TRANSPORT_MODELS` (fitted to the flight
    by :func:`compare_transport_model`; ``stride`` thins the trajectory for the fit) or a
    model trajectory file (:func:`compare_model_file`; ``offset``/``fit_offset`` place it on the
    fitted clock)."""
    if str(model) in TRANSPORT_MODELS:
        return compare_transport_model(fitted, str(model), out_dir, quantities, stride)
    summary = compare_model_file(fitted, model, out_dir, offset, fit_offset, quantities)
    return ComparisonFiles(summary, None, (summary, summary.with_name(
        "model_comparison_frames.csv"), summary.with_name("model_comparison.png")))


def _air_density(exp) -> float:
    """kg/m^3: the environment log's mean state, else standard air
    (:data:`fbtrack.physics.RHO_STANDARD`)."""
    from fbtrack.physics import RHO_STANDARD, air_density

    if exp.environment_log is not None and exp.environment_log.is_file():
        from fbtrack.estimate.reference import air_state_from_log

        return air_density(*air_state_from_log(exp.environment_log))
    return RHO_STANDARD


def _start_model(exp, t_end: float):
    """The 3-DOF model of the experiment's sample (wet mass, S/4 of its box, the twin's shrink
    exponent 1/3, the run's air density) with the built-in bark law's phases as the start
    guess (flame-out 7 s, burnout 28 s, char 0.24, ash 0.05; both moved inside a shorter
    flight: flame-out at 40 %, burnout at 90 % of it)."""
    from fbtrack.transport import BurnLaw, PointMass3DOF
    from fbtrack.transport.dynamics3dof import mean_projected_area

    s = exp.sample
    if s is None:
        raise InputError("[models] sample is missing: the 3-DOF model needs the sample's mass "
                         "and size", exp.path)
    m0 = float(s.wet_mass)
    t_f = min(7.0, 0.4 * t_end)
    burn = BurnLaw.from_phases(m0, 0.24 * m0, 0.05 * m0, t_f, max(min(28.0, 0.9 * t_end),
                                                                t_f + 1.0))
    return PointMass3DOF(burn=burn, cd=1.2, area0=float(mean_projected_area((s.L, s.W, s.D))),
                         rho=_air_density(exp))


def _tunnel_air(exp, t_end: float):
    """The experiment's tunnel air (:class:`fbtrack.transport.air.TunnelAir`) under its fan log,
    with the mapping coefficients the fit estimated where its fit_summary.json has them (else
    the tunnel file's)."""
    from fbtrack.experiment_logs import experiment_fan_log
    from fbtrack.transport.air import TunnelAir, air_coefficients_from_fit

    log = experiment_fan_log(exp)
    if log is None:
        raise InputError("[logs] fan is missing: the 3-DOF model flies in the tunnel air that "
                         "the fan log sets", exp.path)
    try:
        coef = air_coefficients_from_fit(exp.results_dir)
    except InputError:
        coef = None
    return TunnelAir.from_fan_log(exp.tunnel, log, t_end=t_end + 1.0, coefficients=coef)


def compare_transport_model(experiment: str | Path, kind: str = "3dof",
                            out_dir: str | Path | None = None,
                            quantities: Sequence[str] | None = None,
                            stride: int = 1) -> ComparisonFiles:
    """Fit a transport model to an experiment's fitted flight, simulate it and score it.

    The 3-DOF model (:mod:`fbtrack.transport.compare`; ``6dof``: the slab of
    :func:`_fit_6dof`, :mod:`fbtrack.transport.fit6dof`) is fitted to ``results/trajectory.csv``
    (posterior medians, the 90 % intervals as the data's sd, every ``stride``-th frame) in the
    tunnel air of the experiment's fan log; the fitted flight is compared with the measurement
    on every quantity both have (x, y, z, vx, vy, vz, speed, v_T; or ``quantities``) by
    :func:`fbtrack.analysis.model_comparison.compare_with_model` on the same clock, and judged
    by :func:`fbtrack.transport.compare.verdict`: **agrees** when every quantity has
    ``z_rms <= 2`` and ``inside90 >= 0.5``, **disagrees** otherwise.

    Writes into ``out_dir`` (default ``results/``): ``model_comparison.csv`` (summary, with
    the verdict), ``model_comparison_frames.csv``, ``model_comparison.png``,
    ``transport_fit_<kind>.csv`` (fitted parameters: value, sd, 90 % interval, chi2),
    ``model_trajectory_<kind>.csv`` (the fitted model's flight) and
    ``model_comparison_verdict.txt`` (the verdict line).
    """
    from fbtrack.config import load_experiment
    from fbtrack.transport import compare as tc

    if kind not in TRANSPORT_MODELS:
        raise InputError(f"unknown transport model {kind!r} (known: {', '.join(TRANSPORT_MODELS)})")
    path = Path(experiment)
    if path.suffix.lower() != ".toml" and not path.is_dir():
        raise InputError("a transport model needs the experiment file (its sample, tunnel and "
                         "fan log), not a trajectory table", path)
    exp = load_experiment(path)
    traj_path = exp.results_dir / "trajectory.csv"
    if not traj_path.is_file():
        raise InputError("no results/trajectory.csv: run 'fbtrack fit' first", exp.path)
    trajectory = read_table(traj_path, columns=["time", "x", "y", "z"])
    t_end = float(trajectory["time"].max())
    air = _tunnel_air(exp, t_end)
    times = trajectory["time"].to_numpy(float)
    if kind == "6dof":
        fit, model_tab, params = _fit_6dof(exp, trajectory, air, t_end, stride)
    else:
        fit = tc.fit_to_trajectory(trajectory, _start_model(exp, t_end), air, stride=stride)
        model_tab = tc.model_table(fit, times[times >= float(fit_start(trajectory))], air)
        params = tc.parameters_table(fit)
    cmp = compare_with_model(trajectory, model_tab, quantities)
    word, evidence = tc.verdict(cmp.summary)
    line = f"{kind} {word}: {evidence}"
    out = Path(out_dir) if out_dir is not None else exp.results_dir
    out.mkdir(parents=True, exist_ok=True)
    written = [
        atomic_write_text(out / f"transport_fit_{kind}.csv",
                          params.to_csv(index=False)),
        atomic_write_text(out / f"model_trajectory_{kind}.csv", model_tab.to_csv(index=False)),
        atomic_write_text(out / "model_comparison_frames.csv", cmp.aligned.to_csv(index=False)),
        atomic_write_text(out / "model_comparison_verdict.txt", line + "\n"),
    ]
    fig = plot_model_comparison(cmp, title=f"fitted {kind} model {word} with the measurement",
                                model_label=f"{kind} fit")
    save_figure(fig, out / "model_comparison.png")
    summary = cmp.summary.assign(offset_s=cmp.offset, model=kind, verdict=word)
    written.append(out / "model_comparison.png")
    s = atomic_write_text(out / "model_comparison.csv", summary.to_csv(index=False))
    return ComparisonFiles(s, line, (s, *written))


def _fit_6dof(exp, trajectory, air, t_end: float, stride: int):
    """(fit, model table, parameters table) of the 6-DOF slab (:mod:`fbtrack.transport.fit6dof`)
    fitted to the trajectory: the sample's box and wet mass, the 3-DOF start's burning law, the
    built-in ``bark_slab_6dof`` coefficients as the start, and six starts of the unmeasured
    orientation and spin (face-on, and tilted 0.3 rad about body x or y, each without spin and
    spinning 6 rad/s about body y); the lowest chi^2 is kept."""
    import numpy as np

    from fbtrack.transport import RigidBody6DOF, builtin_transport
    from fbtrack.transport.dynamics6dof import quaternion_from_rotvec
    from fbtrack.transport.fit import FlightData
    from fbtrack.transport.fit6dof import (
        fit_6dof_restarts,
        model_table_6dof,
        parameters_table_6dof,
    )

    s = exp.sample
    m3 = _start_model(exp, t_end)
    ref = builtin_transport("bark_slab_6dof").model
    model = RigidBody6DOF(burn=m3.burn, dims0=(s.L, s.W, s.D), aero=ref.aero,
                          area_ref0=s.L * s.W, length_ref0=max(s.L, s.W, s.D), rho=m3.rho,
                          damping_cd=ref.damping_cd, shape="slab", axis=2)
    rows = trajectory[trajectory["time"] >= 0.0].reset_index(drop=True)
    if len(rows) < 3 * stride:
        raise InputError(f"the trajectory has {len(rows)} frames at or after insertion: too "
                         "few to fit a transport model")
    data = FlightData.from_trajectory(rows, stride=stride)
    v0 = (data.positions[1] - data.positions[0]) / (data.times[1] - data.times[0])
    starts = []
    for rv in ((0.0, 0.0, 0.0), (0.3, 0.0, 0.0), (0.0, 0.3, 0.0)):
        for om in ((0.0, 0.0, 0.0), (0.0, 6.0, 0.0)):
            q = np.asarray(quaternion_from_rotvec(np.asarray(rv)))
            starts.append(np.concatenate([data.positions[0], v0, q, om]))
    fit = fit_6dof_restarts(data, model, air, starts=starts)
    times = rows["time"].to_numpy(float)
    table = model_table_6dof(fit, times[times >= float(fit.t0)], air)
    return fit, table, parameters_table_6dof(fit)


def fit_start(trajectory) -> float:
    """The first trajectory time a transport fit uses (s): the first at or after insertion."""
    t = trajectory["time"].to_numpy(float)
    return float(t[t >= 0.0].min())
