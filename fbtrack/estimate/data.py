"""From the pipeline's inputs (detections table, calibration, tunnel, fan log) to the arrays of a
:class:`fbtrack.estimate.model.Problem`, with validation and a starting guess.

Frames: the union of the table's frames for one run, trimmed to the first and last frame with a
detection; ``time`` is the synchronised time of each frame (s since insertion). Rows with
``occluded`` True, ``repeated`` True (the camera's picture is the previous frame's again: it
shows where the sample was, not where it is; :mod:`fbtrack.detect.repeats`) or a NaN
``u_raw``/``v_raw`` give no term. The distorted pixels ``u_raw, v_raw``
are fitted with the full distortion model.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from fbtrack._jax import enable_x64
from fbtrack.errors import EstimationError, InputError
from fbtrack.estimate.dynamics import lagged_fan
from fbtrack.estimate.models import get_model, model_names
from fbtrack.geometry.tunnel import Tunnel
from fbtrack.io.calibration import Calibration

__all__ = ["FanSchedule", "as_fan_schedule", "PreparedRun", "prepare_run", "triangulate",
           "build_problem", "initial_states", "consistent_start", "gravity_direction",
           "detector_offset_sd", "single_view_weights", "with_process"]

@dataclass(frozen=True)
class FanSchedule:
    """A step log of the fan setting: ``times`` (N,) s and ``settings`` (N,) %."""

    times: np.ndarray
    settings: np.ndarray
    source: str = "fan log"

    def effective(self, times: np.ndarray, lag: float) -> np.ndarray:
        """Effective (lagged) setting at ``times`` (see :func:`.dynamics.lagged_fan`)."""
        return lagged_fan(times, self.times, self.settings, lag)


def as_fan_schedule(fan_log: Any) -> FanSchedule | None:
    """Accept a FanLog-like object (``times``, ``settings``), a DataFrame ``time, fan``, a CSV
    path, a constant number, or None."""
    if fan_log is None:
        return None
    if isinstance(fan_log, FanSchedule):
        return fan_log
    if isinstance(fan_log, int | float):
        return FanSchedule(np.array([-1e9]), np.array([float(fan_log)]), "constant setting")
    source = "fan log"
    if isinstance(fan_log, str | Path):
        path = Path(fan_log)
        from fbtrack.io.fanlog import read_fan_log

        fan_log = read_fan_log(path)
        source = str(path)
    if isinstance(fan_log, pd.DataFrame):
        if not {"time", "fan"} <= set(fan_log.columns):
            raise InputError("fan log needs columns 'time' and 'fan'", source)
        times, settings = fan_log["time"].to_numpy(float), fan_log["fan"].to_numpy(float)
    else:
        times = np.asarray(fan_log.times, float)
        settings = np.asarray(fan_log.settings, float)
    if len(times) == 0 or not (np.all(np.isfinite(times)) and np.all(np.isfinite(settings))):
        raise InputError("fan log is empty or has non-finite entries", source)
    order = np.argsort(times, kind="stable")
    return FanSchedule(times[order], settings[order], source)


@dataclass
class PreparedRun:
    """One run's observations on its frame grid.

    ``frames`` (T,) frame numbers, ``times`` (T,) s, ``uv`` (T, C, 2) distorted px (NaN where
    missing), ``mask`` (T, C) bool, ``fan`` (T,) effective fan %, ``cameras`` names in order.
    ``blob``: the detections are a blob detector's (boxes); ``offset_sd`` (T, 3) m or None: the
    detector's own stated uncertainty of its centre (``u_sd, v_sd`` px) as an sd per tunnel
    axis (:func:`detector_offset_sd`), which the centre offset's prior takes where larger;
    ``pull_sd`` (T, 3) m or None: the detector's unlearnt flame pull (``pull_sd`` px along the
    flow, :mod:`fbtrack.detect.cue_calibration`) per tunnel axis, a systematic term that widens
    the position intervals after the fit (:func:`~fbtrack.estimate.quantities.
    widen_systematic`); ``stated_sd_px`` (C,) px or None: each camera's median stated centre
    sd (the root mean square of ``u_sd, v_sd``; NaN without any), against which the fit's
    residuals are checked (:func:`~fbtrack.estimate.fitting.off_path_cameras`).
    """

    name: str
    frames: np.ndarray
    times: np.ndarray
    uv: np.ndarray
    mask: np.ndarray
    fan: np.ndarray
    cameras: tuple[str, ...]
    calibration: Calibration
    known_v_T: tuple[float, float] | None = None
    notes: list[str] = field(default_factory=list)
    blob: bool = False
    offset_sd: np.ndarray | None = None
    pull_sd: np.ndarray | None = None
    stated_sd_px: np.ndarray | None = None


def prepare_run(detections: pd.DataFrame, calibration: Calibration, tunnel: Tunnel | None,
                fan_log: Any, model: Any, name: str = "run",
                known_v_T: tuple[float, float] | None = None,
                source: str | Path | None = None, time_unit: str = "s",
                duplicates: str = "error") -> PreparedRun:
    """Validate one run's inputs and put them on a frame grid (raises InputError /
    EstimationError with the file and the problem).

    ``model``: the process model (a registered name or class; :mod:`fbtrack.estimate.models`).
    ``tunnel`` None: no tunnel (any rig; a model that ``needs_tunnel`` is refused).
    ``source``: the table's file,
    named in every message. ``time_unit``, ``duplicates``: how to read a table from another
    tracker (:func:`fbtrack.estimate.detections.normalise_detections`).
    """
    from fbtrack.estimate.detections import normalise_detections

    src = str(source) if source is not None else "detections table"
    cls = get_model(model)
    if cls.needs_tunnel and tunnel is None:
        raise InputError(f"the {cls.name} model needs a tunnel (its air mapping): give an "
                         "experiment file or --tunnel FILE, or fit --model "
                         f"{_any_rig_models()}", src)
    detections, read_notes = normalise_detections(detections, calibration, src, time_unit,
                                                  duplicates)
    cams = tuple(c for c in calibration.names if c in set(detections["camera"]))
    if not cams:
        raise InputError("no camera of the detections is in the calibration", src)
    for cname in cams:
        cam = calibration.cameras[cname]
        for label, arr in (("K", cam.K), ("R_cam_tunnel", cam.R_cam_tunnel),
                           ("pose_cov", calibration.pose_cov[cname])):
            if not np.all(np.isfinite(arr)):
                raise InputError(f"calibration of camera {cname!r}: {label} is not finite", src)
        if abs(np.linalg.det(cam.K)) < 1e-9 or abs(np.linalg.det(cam.R_cam_tunnel) - 1) > 1e-6:
            raise InputError(f"calibration of camera {cname!r} is singular (K or R)", src)
        ev = np.linalg.eigvalsh(0.5 * (calibration.pose_cov[cname] + calibration.pose_cov[cname].T))
        if ev.min() <= 0:
            raise InputError(f"calibration of camera {cname!r}: pose_cov is not positive "
                             "definite (a singular calibration)", src)
    df = detections.copy()
    if not np.all(np.isfinite(df["time"].to_numpy(float))):
        raise InputError("some rows have no finite 'time'", src)
    # `frame` is each camera's own video index; the common grid is the synchronised clock:
    # scene frame = round(time / dt), so the same instant lines up across cameras.
    t_all = df["time"].to_numpy(float)
    steps = np.diff(np.unique(np.round(t_all, 9)))
    steps = steps[steps > 1e-6]
    if len(steps) == 0:
        raise InputError("detections cover a single instant; need a time series", src)
    dt = float(np.median(steps))
    df["frame"] = np.round(t_all / dt).astype(int)
    frames = np.unique(df["frame"].to_numpy(int))
    times_by_frame = df.groupby("frame")["time"].mean().reindex(frames).to_numpy(float)
    T, C = len(frames), len(cams)
    uv = np.full((T, C, 2), np.nan)
    has_sd = {"u_sd", "v_sd"} <= set(df.columns)
    sd_px = np.full((T, C, 2), np.nan)
    has_pull = "pull_sd" in df.columns
    pull_px = np.full((T, C), np.nan)
    pos = {f: i for i, f in enumerate(frames)}
    n_repeated = 0
    for c, cname in enumerate(cams):
        sub = df[df["camera"] == cname]
        idx = np.array([pos[f] for f in sub["frame"].to_numpy(int)], int)
        vals = sub[["u_raw", "v_raw"]].to_numpy(float).copy()
        if "occluded" in sub.columns:
            vals[sub["occluded"].fillna(False).to_numpy(bool)] = np.nan
        if "repeated" in sub.columns:
            rep = sub["repeated"].fillna(False).to_numpy(bool)
            n_repeated += int((rep & np.all(np.isfinite(vals), axis=1)).sum())
            vals[rep] = np.nan
        ok = np.all(np.isfinite(vals), axis=1)
        hits = np.bincount(idx[ok], minlength=T)
        if np.any(hits > 1):
            f_bad = frames[np.flatnonzero(hits > 1)[:3]]
            t_bad = [sorted(sub["time"].to_numpy(float)[ok & np.isin(sub["frame"], [f])])
                     for f in f_bad]
            raise InputError(f"camera {cname!r}: several detections fall on one frame of the "
                             f"common clock (step {dt:.6g} s), at times {t_bad} s: the times "
                             "are irregular or a frame is listed twice", src)
        uv[idx[ok], c] = vals[ok]
        if has_sd:
            sd_px[idx[ok], c] = sub[["u_sd", "v_sd"]].to_numpy(float)[ok]
        if has_pull:
            pull_px[idx[ok], c] = sub["pull_sd"].to_numpy(float)[ok]
    mask = np.all(np.isfinite(uv), axis=2)
    notes = list(read_notes)
    n_nan = int((~mask).sum() - (T * C - len(df)))
    views = mask.sum(axis=1)
    if not np.any(views >= 2):
        raise EstimationError(f"{src}: no frame is seen by two or more cameras, so no 3D "
                              "position can be estimated")
    seen = np.flatnonzero(views > 0)
    lo, hi = seen[0], seen[-1] + 1
    if lo > 0 or hi < T:
        notes.append(f"trimmed {lo} leading and {T - hi} trailing frames without detections")
    frames, times, uv, mask = frames[lo:hi], times_by_frame[lo:hi], uv[lo:hi], mask[lo:hi]
    sd_px = sd_px[lo:hi]
    pull_px = pull_px[lo:hi]
    if np.any(np.diff(times) <= 0):
        raise InputError("frame times are not strictly increasing", src)
    if n_nan > 0:
        notes.append(f"{n_nan} detections are NaN or occluded and give no term")
    if n_repeated > 0:
        notes.append(f"{n_repeated} detections on repeated frames (the previous picture "
                     "again) give no term")
    # A blob detector's output carries the boxes of what it found (point detections do not):
    # its centre is the centre of what glows, off the body's by a common, slowly varying offset.
    box = [c for c in ("xmin", "ymin", "xmax", "ymax") if c in df.columns]
    blob = len(box) == 4 and bool(np.any(np.all(np.isfinite(df[box].to_numpy(float)), axis=1)))
    fan = np.zeros(len(times))
    if "fan" in cls.input_names:
        sched = as_fan_schedule(fan_log)
        if sched is None:
            raise InputError(f"the {cls.name} model needs a fan log (time, fan) or a constant "
                             "setting", src)
        if sched.times[0] > times[0] + 1e-6:
            raise InputError(f"fan log starts at {sched.times[0]:.3f} s, after the run's first "
                             f"frame at {times[0]:.3f} s: it does not cover the run",
                             sched.source)
        fan = sched.effective(times, tunnel.air.flow_lag)
    run = PreparedRun(name, frames, times, uv, mask, fan, cams, calibration, known_v_T, notes,
                      blob)
    if has_sd and np.isfinite(sd_px).any():
        run.offset_sd = detector_offset_sd(run, sd_px)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)      # a camera without any sd
            run.stated_sd_px = np.nanmedian(np.sqrt(np.nanmean(sd_px**2, axis=-1)), axis=0)
        notes.append("the detector's stated centre uncertainty (u_sd, v_sd) widens the centre "
                     "offset's prior where larger")
    if has_pull and np.nan_to_num(pull_px, nan=0.0).max() > 0:
        run.pull_sd = flow_pull_sd(run, pull_px)
        notes.append("the detector could not learn the flame's pull on some body cues "
                     "(pull_sd): the position intervals are widened by it")
    return run


def detector_offset_sd(run: PreparedRun, sd_px: np.ndarray) -> np.ndarray:
    """Per frame and tunnel axis (T, 3) m, the detector's stated 1-sigma of its centre: each
    camera's ``(u_sd, v_sd)`` px (``sd_px`` (T, C, 2), NaN where none) taken to metres at the
    brand's depth (triangulated, interpolated over gaps) along the camera's image axes, the
    largest over the cameras seeing the frame (the offset is common to them: a camera that
    cannot place the body along an axis it sees makes that axis uncertain); 0 where no camera
    states one."""
    out = np.zeros((len(run.times), 3))
    p = _filled_path(run)
    if p is None:
        return out
    for c, cname in enumerate(run.cameras):
        cam = run.calibration.cameras[cname]
        depth = cam.depth(p)
        R = np.asarray(cam.R_cam_tunnel, float)
        s = np.nan_to_num(sd_px[:, c], nan=0.0) * np.stack(
            [depth / cam.K[0, 0], depth / cam.K[1, 1]], axis=1)  # (T, 2) m
        # Image u and v run along the camera's x and y axes: rows 0, 1 of R_cam_tunnel.
        per_axis = np.sqrt((s[:, :1] * R[0][None]) ** 2 + (s[:, 1:] * R[1][None]) ** 2)
        out = np.maximum(out, np.where(run.mask[:, c:c + 1], per_axis, 0.0))
    return out


def _filled_path(run: PreparedRun) -> np.ndarray | None:
    """The triangulated path (T, 3) m, interpolated over frames without it (held where only
    one frame has it), or None where no frame can be triangulated."""
    p, _ = triangulate(run)
    ok = np.all(np.isfinite(p), axis=1)
    if ok.sum() < 1:
        return None
    return _fill(run.times, p) if ok.sum() >= 2 else np.repeat(p[ok][:1], len(p), axis=0)


def flow_pull_sd(run: PreparedRun, pull_px: np.ndarray, eps: float = 0.01) -> np.ndarray:
    """Per frame and tunnel axis (T, 3) m, the detector's unlearnt flame pull as a 1-sigma
    along the frame's +z, the flow (a flame and its plume go downstream, whatever the
    camera's tilt): each camera's ``pull_px`` (T, C) px, stated along the flow's image
    direction, over that camera's px per m along +z at the brand (the projection of a step
    ``eps`` m up from the triangulated path, interpolated over gaps); the largest over the
    cameras seeing the frame; x and y zero. A camera that looks along the flow (its image of
    a step along z shorter than a fifth of its px per m there: a top view) cannot state a
    pull along z and is left out; NaN reads as no pull."""
    out = np.zeros((len(run.times), 3))
    p = _filled_path(run)
    if p is None:
        return out
    step = np.array([0.0, 0.0, eps])
    for c, cname in enumerate(run.cameras):
        pull = np.nan_to_num(pull_px[:, c], nan=0.0)
        use = run.mask[:, c] & (pull > 0)
        if not use.any():
            continue
        cam = run.calibration.cameras[cname]
        k = np.linalg.norm(cam.project(p[use] + step) - cam.project(p[use]), axis=1) / eps
        scale = float(np.sqrt(cam.K[0, 0] * cam.K[1, 1])) / cam.depth(p[use])  # px per m
        along = k >= 0.2 * scale
        sd = np.where(along, pull[use] / np.maximum(k, 1e-12), 0.0)
        out[use, 2] = np.maximum(out[use, 2], sd)
    return out


def triangulate(run: PreparedRun) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame least-squares ray intersection (the simple triangulation baseline).

    Returns positions (T, 3) m (NaN where fewer than two views) and the number of views (T,).
    """
    T, C = run.mask.shape
    Asum = np.zeros((T, 3, 3))
    bsum = np.zeros((T, 3))
    for c, cname in enumerate(run.cameras):
        cam = run.calibration.cameras[cname]
        ok = run.mask[:, c]
        if not ok.any():
            continue
        d = cam.ray(run.uv[ok, c])
        P = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
        Asum[ok] += P
        bsum[ok] += P @ cam.centre
    views = run.mask.sum(axis=1)
    out = np.full((T, 3), np.nan)
    good = views >= 2
    out[good] = np.linalg.solve(Asum[good], bsum[good][..., None])[..., 0]
    return out, views


def _fill(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    ok = np.all(np.isfinite(x), axis=1)
    return np.stack([np.interp(t, t[ok], x[ok, k]) for k in range(x.shape[1])], axis=1)


def _any_rig_models() -> str:
    """The models that need no tunnel, for messages ("kinematic or ballistic")."""
    names = [n for n in model_names() if not get_model(n).needs_tunnel]
    return " or ".join([", ".join(names[:-1]), names[-1]]) if len(names) > 1 else names[0]


def initial_states(run: PreparedRun, tunnel: Tunnel | None, model: Any) -> np.ndarray:
    """Starting states (T, d) from triangulation: median-filtered, interpolated over gaps,
    Savitzky-Golay smoothed; velocities from its derivative; the model's own states from those
    (:meth:`~fbtrack.estimate.models.AbstractProcessModel.start_states`: e.g. log v_T from the
    drag balance)."""
    from scipy.ndimage import median_filter
    from scipy.signal import savgol_filter

    p, views = triangulate(run)
    t = run.times
    p = _fill(t, p)
    T = len(t)
    dt = float(np.median(np.diff(t))) if T > 1 else 1 / 30
    if T >= 9:
        p = median_filter(p, size=(9, 1), mode="nearest")
    win = min(31, T if T % 2 else T - 1)
    if win >= 5:
        ps = savgol_filter(p, win, 2, axis=0, mode="interp")
        v = savgol_filter(p, win, 2, deriv=1, delta=dt, axis=0, mode="interp")
        a = savgol_filter(p, win, 2, deriv=2, delta=dt, axis=0, mode="interp")
    else:
        ps, v, a = p, np.gradient(p, t, axis=0) if T > 1 else np.zeros_like(p), np.zeros_like(p)
    x = np.concatenate([ps, v], axis=1)
    return get_model(model).start_states(x, a, run, tunnel)


def consistent_start(run: PreparedRun, x0: np.ndarray, tunnel: Tunnel | None, process,
                     pairs: slice, theta0: np.ndarray, pixel_sigma: float,
                     down: np.ndarray | None = None) -> np.ndarray:
    """A starting path (T, d) consistent with the process model, from the triangulated one.

    A local polynomial fit of the triangulated path (:func:`initial_states`) has velocities and
    accelerations that the process model, whose whitened residuals have sd of micrometres per
    frame, does not believe (a whitened cost ~1e8 at 3000 frames): Gauss-Newton then spends its
    first steps making them consistent, and a longer flight needs more of them. Here, per axis,
    the linear smoother of the same process model (``process``, the problem's model instance,
    with this run's rows ``pairs`` of its per-pair arrays:
    :meth:`~fbtrack.estimate.models.AbstractProcessModel.start_path`) is run on the
    triangulated positions (sd ``pixel_sigma`` x depth / focal length; wrong triangulations
    rejected and the smoother rerun): one banded solve. ``theta0`` (k,) the physical globals at
    their prior means, gravity along the unit vector ``down`` (3,). The camera and physical
    globals start at 0 (their priors)."""
    T = len(run.times)
    if T < 3:
        return x0
    down = np.array([0.0, 0.0, -1.0]) if down is None else np.asarray(down, float)
    p_tri, views = triangulate(run)
    good = np.all(np.isfinite(p_tri), axis=1)
    if good.sum() < 2:
        return x0
    p_tri = np.where(good[:, None], p_tri, np.nan)
    # Position sd of a triangulated point: a pixel at the brand's depth.
    f = np.median([run.calibration.cameras[c].K[0, 0] for c in run.cameras])
    depth = np.median([np.linalg.norm(p_tri[good] - run.calibration.cameras[c].centre, axis=1)
                       for c in run.cameras])
    sig = max(float(pixel_sigma) * float(depth) / float(f), 1e-4)
    x = np.array(x0, float, copy=True)
    return process.start_path(run, x, p_tri, sig, pairs, tunnel, np.asarray(theta0, float),
                              down)


def build_problem(runs: list[PreparedRun], init: list[np.ndarray], tunnel: Tunnel | None,
                  model: Any,
                  settings, sigma: np.ndarray | None = None, q: np.ndarray | None = None,
                  qs: tuple[float, float] | None = None, refine_start: bool = True):
    """Stack one or more prepared runs into a padded :class:`~.model.Problem` and its starting
    ``y0``; returns (problem, y0, index) where ``index`` (T_real,) are the rows of the real
    frames (runs one after the other). ``refine_start``: replace each run's path ``init`` (from
    :func:`initial_states`) by :func:`consistent_start` in ``y0`` (fewer Gauss-Newton steps;
    the problem itself is the same either way). ``tunnel`` None: no walls and no air mapping
    (the models for any rig). ``model``: the process model's name or class; ``q``, ``qs``: its
    starting noise densities instead of the settings' (see its ``initial``)."""
    enable_x64()
    import jax.numpy as jnp

    from fbtrack.estimate.model import Problem, n_globals

    cls = get_model(model)
    d = len(cls.state_names)
    down = gravity_direction(settings, cls)
    cams = runs[0].cameras
    for r in runs:
        if r.cameras != cams:
            raise InputError(f"run {r.name!r} has cameras {r.cameras}, expected {cams}")
    R, C = len(runs), len(cams)
    T_real = sum(len(r.times) for r in runs)
    pad = max(int(settings.pad_multiple), 1)
    T = int(np.ceil(max(T_real, 3) / pad) * pad)
    uv = np.zeros((T, C, 2))
    mask = np.zeros((T, C))
    run_idx = np.zeros(T, int)
    times = np.zeros(T)
    fan = np.zeros(T)
    proc_w = np.zeros(T - 1)
    spans = []
    prior_mean = np.zeros((T, d))
    prior_w = np.zeros((T, d))
    traj0 = np.zeros((T, d))
    k = 0
    for i, (r, x0) in enumerate(zip(runs, init, strict=True)):
        n = len(r.times)
        sl = slice(k, k + n)
        uv[sl] = np.nan_to_num(r.uv)
        mask[sl] = r.mask
        run_idx[sl] = i
        times[sl] = r.times
        fan[sl] = r.fan
        proc_w[k:k + n - 1] = 1.0
        traj0[sl] = x0
        # Weak prior on each run's first state keeps H positive definite whatever the data.
        prior_mean[k] = x0[0]
        prior_w[k, :3] = 1.0  # 1 m
        prior_w[k, 3:6] = 0.2  # 5 m/s
        cls.first_state_prior(r, prior_mean[k], prior_w[k])
        spans.append((k, n))
        k += n
    # Padding: pinned copies of the last real state, no coupling to the real frames.
    last = traj0[k - 1]
    traj0[k:] = last
    prior_mean[k:] = last
    prior_w[k:] = 1.0
    times[k:] = times[k - 1] + np.arange(1, T - k + 1) / 30.0
    run_idx[k:] = R - 1
    dt = np.diff(times)
    dt[proc_w == 0] = np.where(dt[proc_w == 0] > 0, dt[proc_w == 0], 1 / 30.0)

    # Camera sets: one per run, or one for all runs when they share the rig (the same cameras
    # on the same day: one refinement per camera, constrained by every run's brand).
    shared = bool(getattr(settings, "share_cameras", False)) and R > 1
    if shared:
        ref = runs[0].calibration
        for r in runs[1:]:
            for cname in cams:
                a, b = ref.cameras[cname], r.calibration.cameras[cname]
                if not (np.allclose(a.R_cam_tunnel, b.R_cam_tunnel, atol=1e-12)
                        and np.allclose(a.t_cam_tunnel, b.t_cam_tunnel, atol=1e-12)
                        and np.allclose(a.K, b.K) and np.allclose(a.dist, b.dist)):
                    raise InputError(f"share_cameras: run {r.name!r} has another calibration "
                                     f"of camera {cname!r} than run {runs[0].name!r}; a shared "
                                     "rig needs one calibration for all runs")
        run_idx[:] = 0
    n_sets = 1 if shared else R
    K = np.zeros((n_sets, C, 3, 3))
    dist = np.zeros((n_sets, C, 5))
    R0 = np.zeros((n_sets, C, 3, 3))
    t0 = np.zeros((n_sets, C, 3))
    Lcam = np.zeros((n_sets, C, 6, 6))
    for i, r in enumerate(runs[:n_sets]):
        for c, cname in enumerate(cams):
            cam = r.calibration.cameras[cname]
            K[i, c], dist[i, c] = cam.K, cam.dist
            R0[i, c], t0[i, c] = cam.R_cam_tunnel, cam.t_cam_tunnel
            cov = 0.5 * (r.calibration.pose_cov[cname] + r.calibration.pose_cov[cname].T)
            Lcam[i, c] = np.linalg.cholesky(cov) if settings.refine_cameras else 0.0
    if sigma is None:
        sigma = np.full((n_sets, C), settings.pixel_sigma)
    process = cls.initial(dt, settings, runs, spans, q, qs)
    glob_mean, glob_sd = cls.global_priors(tunnel, settings)
    if refine_start:
        # The start, made consistent with the process model (the first-state prior keeps the
        # unrefined x0[0], so the MAP does not depend on this).
        k = 0
        for i, r in enumerate(runs):
            n = len(r.times)
            traj0[k:k + n] = consistent_start(
                r, traj0[k:k + n], tunnel, process, slice(k, k + n - 1), glob_mean,
                float(np.min(np.asarray(sigma)[min(i, n_sets - 1)])), down)
            k += n
        traj0[k:] = traj0[k - 1]
        prior_mean[k:] = traj0[k - 1]
    if tunnel is not None:
        shape = [tunnel.side_base, 2.0 * tunnel.tan_theta, tunnel.air.z_ref]
        walls = [tunnel.length, settings.wall_softness, 1.0 if settings.walls else 0.0]
    else:  # any rig: no air mapping (a model that needs one is refused), no walls
        shape = [1.0, 0.0, 0.0]
        walls = [1.0, settings.wall_softness, 0.0]
    # consts (6,): the tunnel's shape (3,), then the unit vector of gravity (3,).
    consts = np.concatenate([shape, down])
    f = jnp.asarray
    off_a = off_s = None
    n_off = 0
    mode = getattr(settings, "centre_offset", "off")
    if mode == "on" or (mode == "auto" and any(r.blob or r.offset_sd is not None
                                                 for r in runs)):
        # The centre offset: 3 more states per frame, an AR(1) per axis (exact OU steps), its
        # prior on each run's first frame; runs of point detections hold it at ~0. Its sd per
        # frame is the stated prior, or the detector's own stated uncertainty where larger.
        n_off = 3
        across, along = settings.centre_offset_sd
        sd_frame = np.full((T, 3), 1e-6)
        k = 0
        for r in runs:
            n = len(r.times)
            if r.blob or mode == "on" or r.offset_sd is not None:
                base = np.array([across, across, along], float)
                sd_frame[k:k + n] = base if r.offset_sd is None else np.maximum(base,
                                                                                r.offset_sd)
            k += n
        off_a = np.repeat(np.exp(-dt / float(settings.centre_offset_time))[:, None], 3, axis=1)
        # Innovation sd: the marginal sd follows sd_frame where it rises and relaxes towards it
        # at the AR(1)'s own rate where it falls (a constant sd gives the stationary OU step).
        s0, s1 = sd_frame[:-1], sd_frame[1:]
        off_s = np.sqrt(np.maximum(s1 ** 2 - off_a ** 2 * s0 ** 2, (1.0 - off_a ** 2) * s1 ** 2))
        w_off = np.ones((T, 3))  # padding: pinned
        k = 0
        for r in runs:
            w_off[k:k + len(r.times)] = 0.0
            w_off[k] = 1.0 / sd_frame[k]
            k += len(r.times)
        z3 = np.zeros((T, 3))
        traj0 = np.concatenate([traj0, z3], axis=1)
        prior_mean = np.concatenate([prior_mean, z3], axis=1)
        prior_w = np.concatenate([prior_w, w_off], axis=1)
        off_a, off_s = f(off_a), f(off_s)
    inputs = {"fan": fan}
    inp = np.stack([inputs[n] for n in cls.input_names], axis=1) if cls.input_names else \
        np.zeros((T, 0))
    pb = Problem(K=f(K), dist=f(dist), R0=f(R0), t0=f(t0), Lcam=f(Lcam), sigma=f(sigma),
                 uv=f(uv), mask=f(mask), run=f(run_idx), dt=f(dt), inputs=f(inp),
                 proc_w=f(proc_w), process=process,
                 prior_mean=f(prior_mean), prior_w=f(prior_w), glob_mean=f(glob_mean),
                 glob_sd=f(glob_sd), consts=f(consts),
                 walls=f(np.array(walls, float)),
                 huber_k=f(float(settings.huber_k)), robust=f(0.0),
                 off_a=off_a, off_s=off_s, n_off=n_off,
                 cam_w=f(single_view_weights(mask)) if getattr(settings, "single_view_cut",
                                                               False) else None,
                 obs_rho=f(np.full((n_sets, C), float(settings.pixel_rho)))
                 if getattr(settings, "error_model", "white") == "ar1" else None)
    G = n_globals(cls, n_sets, C)
    y0 = {"traj": f(traj0), "glob": jnp.zeros(G)}
    return pb, y0, np.arange(T_real)


def gravity_direction(settings, model: Any) -> np.ndarray:
    """The unit vector (3,) along which gravity pulls, in the calibration's frame, from
    ``settings.gravity`` (default the tunnel frame's -z), checked by the process model (a
    tunnel's air flows along z, so its models need gravity along -z within 1 deg)."""
    gv = np.asarray(getattr(settings, "gravity", (0.0, 0.0, -1.0)), float)
    down = gv / np.linalg.norm(gv)
    get_model(model).check_gravity(down, gv)
    return down


def single_view_weights(mask: np.ndarray) -> np.ndarray:
    """1 for frames whose detections may inform the camera refinement (two or more cameras),
    0 otherwise: ``mask`` (T, C) 0/1 -> (T,) (see ``FitSettings.single_view_cut``)."""
    return ((np.asarray(mask) > 0).sum(axis=1) >= 2).astype(float)


def with_process(pb, process):
    """The problem ``pb`` with another instance of its process model (new noise arrays)."""
    import equinox as eqx

    return eqx.tree_at(lambda p: p.process, pb, process)
