"""The ``fbtrack compare`` stage: a model against a fitted flight, written as tables and a
figure (the numbers are :mod:`fbtrack.analysis.model_comparison`'s, the figure
:mod:`fbtrack.plots.model_comparison`'s). The model is a trajectory file someone else simulated
(:func:`compare_model_file`) or a transport model fbtrack fits to the flight itself
(:func:`compare_transport_model`: ``3dof`` or ``6dof``), judged "agrees" / "disagrees"
(:func:`fbtrack.transport.compare.verdict`)."""

from __future__ import annotations

import json
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from fbtrack.analysis.model_comparison import compare_with_model, read_model_trajectory
from fbtrack.errors import InputError
from fbtrack.io.atomic import atomic_write_text
from fbtrack.io.tables import read_table
from fbtrack.plots.model_comparison import plot_model_comparison
from fbtrack.plots.style import save_figure

__all__ = ["DATA_CHOICES", "TRANSPORT_MODELS", "ComparisonFiles", "SearchSettings",
           "compare_experiment_model", "compare_model_file", "compare_transport_model",
           "kept_starts", "pixel_summary"]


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
#: The path's velocity rows, shown but not judged when a 6-DOF fit was fitted to the pixels
#: (:func:`compare_transport_model`).
_SMOOTHED_VELOCITIES = ("vx", "vy", "vz", "speed")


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
                             stride: int = 1, data: str = "auto",
                             search: SearchSettings | None = None,
                             pixel_sd: float = 1.0) -> ComparisonFiles:
    """``fbtrack compare``: ``model`` a name in :data:`TRANSPORT_MODELS` (fitted to the flight
    by :func:`compare_transport_model`; ``stride`` thins the data for the fit; ``data``,
    ``search``, ``pixel_sd``: what the 6-DOF model is fitted to and how) or a model
    trajectory file (:func:`compare_model_file`; ``offset``/``fit_offset`` place it on the
    fitted clock)."""
    if str(model) in TRANSPORT_MODELS:
        return compare_transport_model(fitted, str(model), out_dir, quantities, stride, data,
                                       search, pixel_sd)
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
                            stride: int = 1, data: str = "auto",
                            search: SearchSettings | None = None,
                            pixel_sd: float = 1.0) -> ComparisonFiles:
    """Fit a transport model to an experiment's flight, simulate it and score it.

    **3dof** (:mod:`fbtrack.transport.compare`): fitted to ``results/trajectory.csv``
    (posterior medians, the 90 % intervals as the data's sd, every ``stride``-th frame).

    **6dof** (the sample's slab, :func:`_fit_6dof`, :mod:`fbtrack.transport.fit6dof`):
    ``data`` chooses what it is fitted to:

    - ``"pixels"``: the 2D detections (``results/detections.parquet`` or ``.csv``) through
      the cameras of ``results/calibration.json``
      (:class:`~fbtrack.transport.fit6dof.PixelData`: undistorted pixels, every ``stride``-th
      detection time from insertion, each with the detector's own ``u_sd, v_sd`` and
      ``pull_sd`` in quadrature, ``pixel_sd`` px where the table states none; detections
      more than 10 px from the estimator path's projection dropped as gross errors). The
      estimator's smoother keeps only ~5 % of a tumbling brand's lateral flutter, the
      signature that sets the moment ``cm1``: fitted to the path, cm1 came out 8-12 % low
      (experiments/transport_6dof_twin).
    - ``"path"``: ``results/trajectory.csv`` as the 3-DOF fit uses it (another lab's
      trajectory without detections).
    - ``"auto"`` (default): pixels where the detections and the calibration exist, else the
      path with a warning naming the missing file.

    Either way the starts do not know the orientation and the horizon grows
    (``search``, :class:`SearchSettings`: :func:`~fbtrack.transport.fit6dof.fit_6dof_search`
    over uniform SO(3) orientations x spin axes, screened on the first 15 % of the flight
    and carried through 30, 50, 75 % to all of it): a one-shot fit of a 5 s tumbling path
    from fixed starts ended in a wrong valley (cm1 12 % low even on the true path).

    The fitted flight is compared with the measurement on every quantity both have (x, y,
    z, vx, vy, vz, speed, v_T; or ``quantities``) by
    :func:`fbtrack.analysis.model_comparison.compare_with_model` on the same clock, and
    judged by :func:`fbtrack.transport.compare.verdict`: **agrees** when every scored row
    has ``z_rms <= 2`` and ``inside90 >= 0.5``, **disagrees** otherwise. For a 6-DOF fit to
    pixels the rows are the path's quantities *and* one per camera and image axis
    (``u_front``, ``v_front``, ...): ``z_rms`` the RMS of the pixel residuals over their sd
    (``sqrt(chi2 / n)`` of that camera's axis), ``inside90`` the fraction within
    +-1.645 sd: the same rule on what was fitted and on the estimator's path, except the
    path's velocities (vx, vy, vz, speed): they are the smoother's, which cannot follow a
    tumbling body's flutter, so for a fit to the pixels they are shown (``judged`` False in
    the summary) and the evidence says so; velocity is in the pixels that are judged.

    Writes into ``out_dir`` (default ``results/``): ``model_comparison.csv`` (summary, with
    the verdict), ``model_comparison_frames.csv``, ``model_comparison.png``,
    ``transport_fit_<kind>.csv`` (fitted parameters: value, sd, 90 % interval, chi2),
    ``model_trajectory_<kind>.csv`` (the fitted model's flight) and
    ``model_comparison_verdict.txt`` (the verdict line); for 6dof also
    ``transport_fit_6dof.json`` (:func:`_report_6dof`: coefficients with 90 % intervals,
    the data fitted, the search and its kept starts, warnings).
    """
    from fbtrack.config import load_experiment
    from fbtrack.transport import compare as tc

    if kind not in TRANSPORT_MODELS:
        raise InputError(f"unknown transport model {kind!r} (known: {', '.join(TRANSPORT_MODELS)})")
    if data not in DATA_CHOICES:
        raise InputError(f"unknown data {data!r} for the transport fit (known: "
                         f"{', '.join(DATA_CHOICES)})")
    path = Path(experiment)
    if path.suffix.lower() != ".toml" and not path.is_dir():
        raise InputError("a transport model needs the experiment file (its sample, tunnel and "
                         "fan log), not a trajectory table", path)
    exp = load_experiment(path)
    if kind == "3dof" and data == "pixels":
        raise InputError("--data pixels is for the 6-DOF model (the 3-DOF fit uses the "
                         "trajectory: --data path or auto)", exp.path)
    traj_path = exp.results_dir / "trajectory.csv"
    if not traj_path.is_file():
        raise InputError("no results/trajectory.csv: run 'fbtrack fit' first", exp.path)
    trajectory = read_table(traj_path, columns=["time", "x", "y", "z"])
    t_end = float(trajectory["time"].max())
    air = _tunnel_air(exp, t_end)
    times = trajectory["time"].to_numpy(float)
    report = None
    extra = None
    if kind == "6dof":
        source = _choose_data(exp, data)
        fit, model_tab, params, pixels = _fit_6dof(exp, trajectory, air, t_end, stride, source,
                                                   search or SearchSettings(), pixel_sd)
        extra = pixel_summary(fit, pixels, air) if pixels is not None else None
    else:
        fit = tc.fit_to_trajectory(trajectory, _start_model(exp, t_end), air, stride=stride)
        model_tab = tc.model_table(fit, times[times >= float(fit_start(trajectory))], air)
        params = tc.parameters_table(fit)
    cmp = compare_with_model(trajectory, model_tab, quantities)
    scored, word, evidence = judge_comparison(cmp.summary, extra,
                                              source if kind == "6dof" else "path")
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
    if kind == "6dof":
        report = _report_6dof(fit, source, pixels, search or SearchSettings(), stride, word,
                              evidence, exp)
        for w in report["warnings"]:
            warnings.warn(w, UserWarning, stacklevel=2)
        written.append(atomic_write_text(out / "transport_fit_6dof.json",
                                         json.dumps(report, indent=1) + "\n"))
    fig = plot_model_comparison(cmp, title=f"fitted {kind} model {word} with the measurement",
                                model_label=f"{kind} fit")
    save_figure(fig, out / "model_comparison.png")
    summary = scored.assign(offset_s=cmp.offset, model=kind, verdict=word)
    written.append(out / "model_comparison.png")
    s = atomic_write_text(out / "model_comparison.csv", summary.to_csv(index=False))
    return ComparisonFiles(s, line, (s, *written))



def judge_comparison(path_rows: pd.DataFrame, pixel_rows: pd.DataFrame | None = None,
                     source: str = "path") -> tuple[pd.DataFrame, str, str]:
    """The verdict of a transport model against the measurement: ``(rows, word, evidence)``.

    ``path_rows``: :func:`~fbtrack.analysis.model_comparison.compare_with_model`'s summary
    (one row per path quantity); ``pixel_rows``: a 6-DOF pixel fit's :func:`pixel_summary`
    (or None); ``source``: what the model was fitted to, ``"pixels"`` or ``"path"``. The rows
    come back together with ``scored_on`` ("trajectory" / "pixels") and ``judged``; the word
    and evidence are :func:`fbtrack.transport.compare.verdict`'s on the judged rows.

    A model fitted to the pixels is judged on them and on the measured positions, and its
    path velocities (:data:`_SMOOTHED_VELOCITIES`) are shown, not judged, saying so in the
    evidence: the measured velocities are the smoother's posterior, whose random-acceleration
    prior cannot follow a tumbling body's flutter (7 rad/s on the twin's slab), so a model
    that flies the pixels to their noise still "misses" them (v_x z_rms 10-29 on three twin
    flights). The velocity is in the pixels."""
    from fbtrack.transport import compare as tc

    rows = path_rows.assign(scored_on="trajectory", judged=True)
    if pixel_rows is not None:
        rows = pd.concat([rows, pixel_rows.assign(scored_on="pixels", judged=True)],
                         ignore_index=True)
    if source == "pixels":
        rows.loc[rows["quantity"].isin(_SMOOTHED_VELOCITIES)
                 & (rows["scored_on"] == "trajectory"), "judged"] = False
    word, evidence = tc.verdict(rows[rows["judged"]])
    shown = rows.loc[~rows["judged"], "quantity"].tolist()
    if shown:
        evidence += (f"; shown, not judged: {', '.join(shown)} (a fit to the pixels is judged "
                     "on them and the measured positions: the measured velocities are a "
                     "smoother's, which does not follow the model's tumbling flutter)")
    return rows, word, evidence

#: What a 6-DOF comparison fits (``fbtrack compare --data``; :func:`compare_transport_model`).
DATA_CHOICES = ("auto", "pixels", "path")
#: Kept starts that end in another valley within this chi^2 of the best one: the data do not
#: tell the valleys apart (a warning; e.g. a weak moment with strong damping against the true
#: pair on 2 s of a tumbling path).
VALLEY_CHI2 = 4.0
#: Two kept starts are in the same valley when every coefficient agrees within this many of
#: the best fit's Laplace sd (log scale).
VALLEY_SD = 3.0


@dataclass(frozen=True)
class SearchSettings:
    """The 6-DOF fit's search (:func:`fbtrack.transport.fit6dof.fit_6dof_search`):
    ``n_orientations`` uniform over SO(3) (seeded by ``seed``) times the spin axes (none, body
    x, body y at ``spin`` rad/s) as starts; each fitted ``screen_steps`` Levenberg-Marquardt
    steps to the first ``screen[0]`` of the flight, the ``keep`` best carried through the
    further prefixes (the coefficients pulled to the start by ``screen_prior`` on the log
    scale there) to all of it, at most ``max_steps`` steps; RK4 at ``dt`` s. ``guess``: the
    coefficients' start by name (default the built-in ``bark_slab_6dof``'s). ``free_burning``:
    the burning phases (:data:`fbtrack.transport.fit6dof.BURN`) are fitted with the
    coefficients, started at the 3-DOF fit's to the path (held at the built-in bark phases,
    the rendered twin's true coefficients and state lay at chi^2 3e6 against 63:
    experiments/transport_6dof_twin, fourth pass). ``guess_factors``: the coefficient starts
    as factors on ``guess``; by default the built-in slab's and a stiffer moment with a decade
    more damping (cm1 x 3, damping_cd x 10). With both (the defaults) the search ended in the
    truth's valley on the three rendered twin seeds, converged, at chi^2 below the truth's
    own (experiments/transport_6dof_twin, fifth pass)."""

    n_orientations: int = 12
    spin: float = 6.0
    keep: int = 3
    screen: tuple[float, ...] = (0.15, 0.3, 0.5, 0.75)
    screen_steps: int = 60
    screen_prior: float = 0.3
    max_steps: int = 400
    dt: float = 0.004
    seed: int = 0
    guess: tuple[tuple[str, float], ...] = ()
    free_burning: bool = True
    #: The coefficient starts as factors on ``guess`` (the search tries each, keep - 1 kept
    #: each where more than one): the built-in slab's and a stiffer moment with a decade more
    #: damping (started from the built-in one alone, the fourth pass ended at cm1 0.13,
    #: damping_cd 1.8 on seed 2).
    guess_factors: tuple[tuple[tuple[str, float], ...], ...] = (
        (), (("cm1", 3.0), ("damping_cd", 10.0)))


def _detection_files(exp) -> tuple[Path | None, Path]:
    """(the detections table or None, the calibration path) under ``results/``."""
    res = exp.results_dir
    det = next((p for p in (res / "detections.parquet", res / "detections.csv")
                if p.is_file()), None)
    return det, res / "calibration.json"


def _choose_data(exp, data: str) -> str:
    """``"pixels"`` or ``"path"`` for a 6-DOF fit (:data:`DATA_CHOICES`): ``auto`` falls back
    to the path with a warning naming what is missing; ``pixels`` without them is an error."""
    if data == "path":
        return "path"
    det, cal = _detection_files(exp)
    missing = [str(p) for p, ok in ((exp.results_dir / "detections.csv", det is not None),
                                    (cal, cal.is_file())) if not ok]
    if not missing:
        return "pixels"
    if data == "pixels":
        raise InputError(f"--data pixels needs {' and '.join(missing)} (run 'fbtrack "
                         "calibrate' and 'fbtrack detect'), or fit the path: --data path",
                         exp.path)
    warnings.warn(f"{' and '.join(missing)} not found: the 6-DOF model is fitted to the "
                  "estimator's smoothed path (results/trajectory.csv) instead of the "
                  "detections through the cameras; the smoother keeps little of a tumbling "
                  "brand's flutter, so the moment cm1 may come out low (--data path chooses "
                  "this without the warning)", UserWarning, stacklevel=3)
    return "path"


def _fit_6dof(exp, trajectory, air, t_end: float, stride: int, source: str,
              search: SearchSettings, pixel_sd: float):
    """(fit, model table, parameters table, PixelData or None) of the 6-DOF slab
    (:mod:`fbtrack.transport.fit6dof`): the sample's box and wet mass, the 3-DOF start's
    burning law, the built-in ``bark_slab_6dof`` coefficients as the start; fitted to the
    detections through the cameras (``source`` ``"pixels"``) or to the trajectory
    (``"path"``) by :func:`fbtrack.transport.fit6dof.fit_6dof_search` with ``search``."""
    from fbtrack.io.calibration import read_calibration
    from fbtrack.transport import RigidBody6DOF, builtin_transport
    from fbtrack.transport.compare import fit_to_trajectory
    from fbtrack.transport.fit import FlightData
    from fbtrack.transport.fit6dof import (
        AERO,
        BURN,
        PixelData,
        aero_values,
        fit_6dof_search,
        model_table_6dof,
        parameters_table_6dof,
    )
    from fbtrack.transport.integrate import enable_x64

    enable_x64()
    if stride < 1:
        raise InputError(f"stride must be >= 1, got {stride}")
    s = exp.sample
    m3 = _start_model(exp, t_end)
    ref = builtin_transport("bark_slab_6dof").model
    burn = m3.burn
    if search.free_burning:   # the 3-DOF fit's phases as the start (the mass history)
        burn = fit_to_trajectory(trajectory, m3, air, stride=stride).model.burn
    model = RigidBody6DOF(burn=burn, dims0=(s.L, s.W, s.D), aero=ref.aero,
                          area_ref0=s.L * s.W, length_ref0=max(s.L, s.W, s.D), rho=m3.rho,
                          damping_cd=ref.damping_cd, shape="slab", axis=2)
    rows = trajectory[trajectory["time"] >= 0.0].reset_index(drop=True)
    if len(rows) < 3 * stride:
        raise InputError(f"the trajectory has {len(rows)} frames at or after insertion: too "
                         "few to fit a transport model")
    pixels = None
    if source == "pixels":
        det_path, cal_path = _detection_files(exp)
        pixels = PixelData.from_detections(read_table(det_path, columns=["camera", "time", "u",
                                                                         "v"]),
                                           read_calibration(cal_path), sd_px=pixel_sd,
                                           t_min=float(rows["time"].iloc[0]), path=rows,
                                           stride=stride, stated_sd=True)
        if len(pixels.times) < 3:
            raise InputError(f"{len(pixels.times)} detection times at or after insertion: too "
                             "few to fit a transport model", det_path)
        data = pixels
    else:
        data = FlightData.from_trajectory(rows, stride=stride)
    # The coefficient starts: the guess (the built-in slab's), and each of guess_factors on it;
    # each keeps keep - 1 starts through the horizon (two guesses: 4 whole-path fits, not 6).
    start = aero_values(model) | dict(search.guess)
    guesses = [{n: start[n] * f for n, f in factors} for factors in search.guess_factors]
    keep = max(1, search.keep - 1) if len(guesses) > 1 else search.keep
    fit = fit_6dof_search(data, model, air, n_orientations=search.n_orientations,
                          spin=search.spin, seed=search.seed, screen=search.screen,
                          screen_steps=search.screen_steps, keep=keep,
                          screen_prior=search.screen_prior, dt=search.dt,
                          max_steps=search.max_steps, guess=dict(search.guess) or None,
                          guesses=guesses,
                          free=AERO + BURN if search.free_burning else AERO)
    times = rows["time"].to_numpy(float)
    table = model_table_6dof(fit, times[times >= float(fit.t0)], air, dt=search.dt)
    return fit, table, parameters_table_6dof(fit), pixels


def pixel_summary(fit, pixels, air, dt: float = 0.004) -> pd.DataFrame:
    """Per camera and image axis, the fitted 6-DOF flight against the detections it was
    fitted to: rows ``quantity`` (``u_<camera>``, ``v_<camera>``), ``n``, ``bias`` and ``rms``
    (px, model - detection), ``z_rms`` (RMS of the residuals over their sd) and ``inside90``
    (fraction within +-1.645 sd), ``scored_on = "pixels"``: the columns of
    :func:`fbtrack.analysis.model_comparison.compare_with_model`'s summary, for
    :func:`fbtrack.transport.compare.verdict`."""
    from fbtrack.analysis.model_comparison import Z90
    from fbtrack.transport.integrate import simulate

    res = simulate(fit.model, fit.y0, pixels.times, air, solver="rk4", dt=dt,
                   t0=float(fit.t0))
    pos = np.asarray(res.position)
    z = pixels.whitened_residuals(pos)
    d = pixels.project(pos) - pixels.uv
    rows = []
    for c, name in enumerate(pixels.cameras):
        sel = pixels.camera_index == c
        for a, axis in enumerate("uv"):
            za, da = z[sel, a], d[sel, a]
            n = int(sel.sum())
            rows.append({"quantity": f"{axis}_{name}", "n": n,
                         "bias": float(da.mean()) if n else np.nan,
                         "rms": float(np.sqrt(np.mean(da * da))) if n else np.nan,
                         "z_rms": float(np.sqrt(np.mean(za * za))) if n else np.nan,
                         "inside90": float(np.mean(np.abs(za) <= Z90)) if n else np.nan,
                         "scored_on": "pixels"})
    return pd.DataFrame(rows)


def kept_starts(best: dict[str, float], sd_log: dict[str, float], best_chi2: float,
                chis: Sequence[float], values: Sequence[Sequence[float]]
                ) -> tuple[list[dict], list[dict]]:
    """The kept starts of a 6-DOF search against the fit (the best of them): per start
    ``chi2``, ``delta_chi2`` (to ``best_chi2``), ``coefficients`` (by the names of ``best``, in
    its order) and ``same_valley`` (every coefficient within :data:`VALLEY_SD` of the best
    fit's Laplace sd ``sd_log`` on the log scale); and the rivals: kept starts in another
    valley within :data:`VALLEY_CHI2` of the best chi^2 (the data do not choose)."""
    names = list(best)
    kept = []
    for chi2, vals in zip(chis, values, strict=True):
        far = max(abs(np.log(v / best[n])) / max(sd_log[n], 1e-12)
                  for n, v in zip(names, vals, strict=True))
        kept.append({"chi2": float(chi2), "delta_chi2": float(chi2) - best_chi2,
                     "coefficients": dict(zip(names, map(float, vals), strict=True)),
                     "same_valley": bool(far <= VALLEY_SD)})
    rivals = [k for k in kept if not k["same_valley"] and k["delta_chi2"] < VALLEY_CHI2]
    return kept, rivals


def _report_6dof(fit, source: str, pixels, search: SearchSettings, stride: int, word: str,
                 evidence: str, exp) -> dict:
    """The JSON report of a 6-DOF comparison: ``coefficients`` (value, sd, 90 % interval),
    ``data`` (what was fitted, how many residuals), ``search`` (starts tried and kept, each
    kept start's chi^2 and coefficients, whether they end in the best one's valley: every
    coefficient within :data:`VALLEY_SD` of its Laplace sd on the log scale), ``chi2``,
    ``converged``, the verdict, and ``warnings`` (not converged; a kept start in another
    valley within :data:`VALLEY_CHI2` of the best chi^2: the data do not determine which)."""
    free = list(fit.free)
    coef = {}
    sd_log = {}
    for name in free:
        i = fit.names.index(name)
        lo, hi = fit.interval(name, 0.90)
        sd_log[name] = float(np.sqrt(max(float(fit.theta_covariance[i, i]), 0.0)))
        coef[name] = {"value": fit.value(name), "sd": float(fit.sd[i]), "lo90": lo, "hi90": hi}
    best = float(fit.chi2)
    kept, rivals = kept_starts({n: c["value"] for n, c in coef.items()}, sd_log, best,
                               fit.starts_chi2, fit.starts_coefficients)
    notes = []
    if not bool(fit.converged):
        notes.append(f"{exp.path}: the 6-DOF fit did not reach Levenberg-Marquardt's "
                     f"tolerance in {search.max_steps} steps (converged false): the "
                     "intervals are those at where it stopped")
    if rivals:
        alt = "; ".join(", ".join(f"{n} {v:.3g}" for n, v in k["coefficients"].items())
                        + f" (chi2 +{k['delta_chi2']:.2f})" for k in rivals)
        notes.append(f"{exp.path}: kept starts of the 6-DOF search end in different valleys "
                     f"within {VALLEY_CHI2:g} in chi2 of the best ({alt}): the data do not "
                     "determine which valley, so the coefficients' intervals understate "
                     "their uncertainty")
    if source == "pixels":
        det, cal = _detection_files(exp)
        n_det = len(pixels.uv)
        data = {"fitted": "pixels", "files": [str(det), str(cal)], "detections": n_det,
                "cameras": list(pixels.cameras), "times": len(pixels.times),
                "sd_px": "the detector's u_sd, v_sd (pull_sd added to v_sd in quadrature)",
                "sd_px_median": [float(v) for v in np.median(pixels.sd_uv(), axis=0)]}
    else:
        data = {"fitted": "path", "files": [str(exp.results_dir / "trajectory.csv")],
                "sd_m": "the trajectory's 90 % half-widths / 1.645"}
    data |= {"stride": stride, "n_residuals": int(fit.n_data), "t0": float(fit.t0)}
    return {
        "model": "6dof", "verdict": word, "evidence": evidence,
        "coefficients": coef, "level": 0.90,
        "chi2": best, "n_data": int(fit.n_data), "chi2_per_datum": best / fit.n_data,
        "converged": bool(fit.converged), "num_steps": int(fit.num_steps),
        "log_evidence_flat1": fit.log_evidence(1.0),
        "data": data,
        "search": {"starts_tried": int(fit.n_starts), "kept": len(kept),
                   "orientations": search.n_orientations, "spin_rad_s": search.spin,
                   "screen": list(search.screen), "screen_steps": search.screen_steps,
                   "screen_prior": search.screen_prior, "max_steps": search.max_steps,
                   "kept_starts": kept,
                   "agree": bool(all(k["same_valley"] for k in kept))},
        "warnings": notes,
    }


def fit_start(trajectory) -> float:
    """The first trajectory time a transport fit uses (s): the first at or after insertion."""
    t = trajectory["time"].to_numpy(float)
    return float(t[t >= 0.0].min())
