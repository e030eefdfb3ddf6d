"""The detection stage: per camera and frame, where the sample is in the image, and its phase.

``detect_experiment(experiment)`` reads the experiment's videos, ``results/sync.json`` (insertion
frame per camera) and ``results/calibration.json`` (the rig description when there is none), runs
the paper's detector made robust (:mod:`fbtrack.detect.tracker`) on each camera -- the side views
first, then the top view with the side views' 3D estimate for its reflection filter -- marks frames
where the geometry says the camera cannot see the sample as occluded, undistorts the detections,
classifies the combustion phase (:mod:`fbtrack.detect.phase`) and writes ``results/detections.csv``
and ``results/detections.parquet`` atomically.

Columns (one row per camera and frame from insertion to the end of that camera's video):
``camera, frame, time, u, v, u_raw, v_raw, xmin, ymin, xmax, ymax, n_pixels, quality, occluded,
phase, score_flaming, score_glowing, score_burnout`` then ``xmin_und, ymin_und, xmax_und,
ymax_und, repeated, u_sd, v_sd`` (docs/formats.md). ``time``: s since insertion on the
synchronised clock (from the container timestamps); ``u, v``: undistorted centre (px); ``u_raw,
v_raw`` and ``xmin..ymax``: as recorded (distorted) px; ``*_und``: the box undistorted (extent
of its undistorted corners and edge midpoints); NaN when there is no detection; ``quality`` 0..1;
``occluded``: the camera cannot see the sample there (no detection is invented); ``repeated``:
the frame's picture is the previous frame's again, re-encoded with a regular timestamp (a frame
lost in the camera, :mod:`fbtrack.detect.repeats`): its detection columns are NaN; ``u_sd,
v_sd``: the detector's own 1-sigma (px) of its centre along u and v, larger along the flow
where a flame hides the body's top (:class:`~fbtrack.detect.params.DetectParams`
``body_model``).
"""

from __future__ import annotations

import json
import logging
import warnings
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from fbtrack.detect.backends import BACKENDS, probe_video
from fbtrack.detect.camera_pass import (
    CameraSetup,
    detect_camera,
    frame_predictor,
    refill_camera,
    setup_camera,
    undistort_rows,
)
from fbtrack.detect.cross_view import occlusion_pass, points_by_key, scene_key
from fbtrack.detect.cue_calibration import PLUME_PHASES, calibrate_cues
from fbtrack.detect.params import DetectParams
from fbtrack.detect.tracker import Features
from fbtrack.errors import InputError
from fbtrack.geometry.camera import Camera
from fbtrack.geometry.views import camera_at_size, looks_along_flow, side_views_first
from fbtrack.io.atomic import atomic_path, ensure_folder

if TYPE_CHECKING:
    from fbtrack.config import Experiment
    from fbtrack.detect.phase import PhaseParams

__all__ = ["DETECTION_COLUMNS", "detect_experiment"]

log = logging.getLogger(__name__)

#: ``classify(features, fps, params) -> phases`` (:func:`fbtrack.detect.phase.classify_phases`).
Classifier = Callable[..., pd.DataFrame]

DETECTION_COLUMNS = ("camera", "frame", "time", "u", "v", "u_raw", "v_raw", "xmin", "ymin",
                     "xmax", "ymax", "n_pixels", "quality", "occluded", "phase", "score_flaming",
                     "score_glowing", "score_burnout", "xmin_und", "ymin_und", "xmax_und",
                     "ymax_und", "repeated", "u_sd", "v_sd", "centre_cue", "pull_sd", "dropped")


# ---------------------------------------------------------------------------------------------
# Experiment inputs
# ---------------------------------------------------------------------------------------------
def _read_sync(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise InputError("synchronisation file not found (run 'fbtrack sync' first)", path)
    try:
        data = json.loads(path.read_text())
        cams = data["cameras"]
        for c in cams.values():
            int(c["insertion_frame"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"malformed sync file ({exc})", path) from None
    return data


def _load_cameras(exp: Experiment) -> dict[str, Camera]:
    path = exp.results_dir / "calibration.json"
    if path.is_file():
        from fbtrack.io.calibration import read_calibration

        return dict(read_calibration(path).cameras)
    warnings.warn(f"{path}: no calibration file, using the rig description's cameras",
                  stacklevel=3)
    return dict(exp.rig.cameras)


def _face_areas(exp: Experiment, params: DetectParams) -> tuple[float, float, float]:
    """(size, smallest face area, largest face area) of the sample, m and m^2."""
    if params.sample_size is not None:
        s = params.sample_size
        return s, 0.2 * s * s, 0.5 * s * s
    if exp.sample is None:
        raise InputError("no sample in [models] and no detect.sample_size: the detector needs "
                         "the sample size", exp.path)
    a = exp.sample.face_areas
    return exp.sample.size, min(a), max(a)


def _phase_functions(params: DetectParams, path: Path
                     ) -> tuple[Features, Classifier, PhaseParams]:
    """(colour_features, classify_phases, the ``[detect.phase]`` parameters) of
    :mod:`fbtrack.detect.phase`; a bad ``[detect.phase]`` table is an error naming ``path``."""
    from fbtrack.detect.phase import PhaseParams as _PhaseParams
    from fbtrack.detect.phase import classify_phases, colour_features

    try:
        pp = _PhaseParams.from_dict(params.phase, path)
    except InputError:
        raise
    except (TypeError, ValueError) as exc:
        raise InputError(f"[detect.phase]: {exc}", path) from None
    return colour_features, classify_phases, pp


def _merge_phase(df: pd.DataFrame, classify: Classifier | None, phase_params: PhaseParams | None,
                 fps: float, primary: str = "top") -> pd.DataFrame:
    feat_cols = [c for c in df.columns if c.startswith("feat_")]
    df = df.copy()
    df["phase"] = None
    for s in ("score_flaming", "score_glowing", "score_burnout"):
        df[s] = np.nan
    if classify is None or not feat_cols:
        return df
    feats = df[["camera", "frame", "time"] + feat_cols].rename(
        columns={c: c[len("feat_"):] for c in feat_cols})
    phases = classify(feats, fps, phase_params, primary=primary)
    if phases is None or len(phases) == 0:
        return df
    ph = phases.copy()
    ph["_key"] = scene_key(ph["time"], fps)
    ph = ph.drop_duplicates("_key").set_index("_key")
    keys = scene_key(df["time"], fps)
    for col in ("phase", "score_flaming", "score_glowing", "score_burnout"):
        if col in ph.columns:
            df[col] = ph[col].reindex(keys).to_numpy()
    return df


def _calibrated_cues(df: pd.DataFrame, cameras: dict[str, Camera], fps: float,
                     videos: dict[str, Path]) -> pd.DataFrame:
    """The detections ``df`` (all cameras, with their phase) with the side views' inferred body
    cues' along-flow bias learnt and applied, per phase with a plume (:data:`~fbtrack.detect.
    cue_calibration.PLUME_PHASES`: a flame, a smoulder's smoke) (:func:`~fbtrack.detect.
    cue_calibration.calibrate_cues`), undistorted again; a cue whose bias the run cannot
    determine is named in a warning (its possible pull goes to ``pull_sd``)."""
    if "centre_cue" not in df.columns:
        return df
    tables = {str(c): g for c, g in df.groupby("camera", sort=False)}
    biases = []
    for phase in PLUME_PHASES:
        tables, found = calibrate_cues(tables, fps, phase=phase)
        biases += [(phase, b) for b in found]
    for phase, b in biases:
        if b.determined:
            log.info("%s: %s cue along-flow bias while %s %.2f +- %.2f px (%d rows, %s)",
                     videos[b.camera], b.cue, phase, b.bias_px, b.se_px, b.rows,
                     "applied" if b.shifted else "not applied")
        elif b.widened_px > 0:           # a pull_sd was stated: say so, by name
            warnings.warn(f"{videos[b.camera]}: the {b.cue!r} body cue's along-flow bias "
                          f"while {phase} cannot be learnt from this run ({b.rows} rows; too "
                          f"few frames where the body itself shows, or its standard error "
                          f"above 10 mm): "
                          f"the fit's position intervals are widened by its possible pull "
                          f"({b.widened_px:.1f} px, 1-sigma)", stacklevel=2)
    if biases and "pull_sd" not in df.columns:
        df["pull_sd"] = np.nan
    for cam in {b.camera for _, b in biases}:
        fixed = undistort_rows(tables[cam], cameras[cam])
        df.loc[fixed.index, fixed.columns] = fixed
    return df


def _warn_dropped(df: pd.DataFrame, videos: dict[str, Path]) -> None:
    """Name, per camera, the frames whose blob was dropped (``dropped``: a ghost of the running
    background, a static change) and that the cross-view pass did not find again: the camera
    did not see the body there, though its picture may hold it."""
    if "dropped" not in df.columns:
        return
    missing = ~np.isfinite(df["u_raw"].to_numpy(float))
    for why, what in (("ghost", "a still blob showing the empty tunnel (a ghost of the running "
                                "background where the body had hovered)"),
                      ("static", "a blob that did not move for two background updates (a "
                                 "static change of the scene, not the body)")):
        hit = missing & (df["dropped"].to_numpy(object) == why)
        for cam, g in df[hit].groupby("camera", sort=False):
            warnings.warn(f"{videos[str(cam)]}: {len(g)} frame(s) dropped as {what}: frames "
                          f"{frame_ranges(g['frame'].to_numpy(int))}; the body is not measured "
                          "there by this camera", stacklevel=3)


def frame_ranges(frames: np.ndarray, most: int = 6) -> str:
    """``"12-15, 40, 52-60"`` for frame numbers (the first ``most`` runs, then a count)."""
    frames = np.unique(np.asarray(frames, int))
    if not len(frames):
        return ""
    cuts = np.nonzero(np.diff(frames) > 1)[0]
    starts = np.r_[frames[0], frames[cuts + 1]]
    ends = np.r_[frames[cuts], frames[-1]]
    runs = [f"{a}" if a == b else f"{a}-{b}" for a, b in zip(starts, ends, strict=True)]
    more = f" and {len(runs) - most} more runs" if len(runs) > most else ""
    return ", ".join(runs[:most]) + more


def _write_tables(df: pd.DataFrame, csv_path: Path, parquet_path: Path) -> None:
    """Write the detections table as CSV and Parquet, each atomically (:mod:`fbtrack.io.atomic`:
    a unique temporary per writer, so two runs on one experiment do not collide; nothing is left
    on a failure, a full disk or a read-only folder is an :class:`OutputError`). Both are written
    before either is renamed; the Parquet file is renamed first, the CSV (the stage's output)
    last."""
    with atomic_path(csv_path) as tmp_csv, atomic_path(parquet_path) as tmp_pq:
        df.to_csv(tmp_csv, index=False)
        df.to_parquet(tmp_pq, index=False)


# ---------------------------------------------------------------------------------------------
# The experiment
# ---------------------------------------------------------------------------------------------
def detect_experiment(experiment_path: str | Path, backend: str = "opencv",
                      progress: bool = True, settings: dict[str, Any] | None = None) -> Path:
    """Detect the sample in every camera of an experiment; returns ``results/detections.csv``.

    ``settings``: ``[detect]`` keys that override the experiment file's (benchmarks, tests).

    Needs ``results/sync.json`` (``fbtrack sync``); uses ``results/calibration.json`` when it
    exists (else the rig description). Finished chunks in ``results/.detect_chunks/`` make a
    killed run resumable. Bad input (missing or corrupt video, a video shorter than the others,
    malformed settings) raises :class:`InputError` naming the file; nothing is half-written.
    """
    from fbtrack.config import load_experiment

    if backend not in BACKENDS:
        raise InputError(f"unknown detection backend {backend!r} (choose from {BACKENDS})")
    exp = load_experiment(experiment_path)
    params = DetectParams.from_dict({**(exp.section("detect") or {}), **(settings or {})},
                                    exp.path)
    if not exp.videos:
        raise InputError("no [videos] in the experiment file", exp.path)
    results = exp.results_dir
    sync = _read_sync(results / "sync.json")
    cams = _load_cameras(exp)
    dims = _face_areas(exp, params)
    metas = {}
    for cam, video in exp.videos.items():
        if cam not in sync["cameras"]:
            raise InputError(f"camera {cam!r} is not in the sync file", results / "sync.json")
        if cam not in cams:
            raise InputError(f"camera {cam!r} has no calibration", results / "calibration.json")
        metas[cam] = probe_video(video)
        expected = sync["cameras"][cam].get("n_frames")
        if expected is not None and metas[cam].n_frames < int(expected):
            raise InputError(f"video has {metas[cam].n_frames} frames but sync.json recorded "
                             f"{int(expected)} (truncated file?)", video)
    fps = float(sync.get("fps") or next(iter(metas.values())).fps or 30.0)
    post = {c: metas[c].n_frames - int(sync["cameras"][c]["insertion_frame"]) for c in metas}
    longest = max(post.values())
    for c, n in post.items():
        if longest - n > params.max_length_mismatch * fps:
            raise InputError(f"video is shorter than the others: {n} frames after insertion, "
                             f"the longest has {longest}", exp.videos[c])
    features, classify, phase_params = _phase_functions(params, exp.path)
    ensure_folder(results)
    chunk_dir = results / ".detect_chunks"
    tables: dict[str, pd.DataFrame] = {}
    setups: dict[str, CameraSetup] = {}
    sized = {c: camera_at_size(cams[c], metas[c].size) for c in metas}
    # Side views first, views along the flow after (guided by the sides), by each camera's
    # pose; the phase is decided by the first view along the flow (the paper's top view).
    order = side_views_first({c: sized[c] for c in exp.videos})
    along = [c for c in order if looks_along_flow(sized[c])]
    primary = along[0] if along else ""  # none: the side views decide (classify_phases)
    def start_setup(cam: str) -> Future[CameraSetup]:
        s = sync["cameras"][cam]
        lit = s.get("lit_first")
        return pool.submit(setup_camera, exp.videos[cam], sized[cam], exp.tunnel, dims[0],
                           params, int(s["insertion_frame"]), backend,
                           int(lit) if lit is not None else None, meta=metas[cam])

    with ThreadPoolExecutor(1, thread_name_prefix="fbtrack-setup") as pool:
        pending = start_setup(order[0]) if order else None
        for i, cam in enumerate(order):
            s = sync["cameras"][cam]
            predictor = None
            sides = [c for c in tables if c != cam]
            if cam in params.reflection_cameras and len(sides) >= 2:
                predictor = frame_predictor(points_by_key(tables, sized, sides, fps),
                                             metas[cam].pts, int(s["insertion_frame"]), fps)
            assert pending is not None   # started for order[i] (before the loop, or at i - 1)
            setups[cam] = pending.result()
            # The next camera's set-up (its background window decoding) runs while this one
            # tracks: the tracker leaves the decoder's core part of the time.
            pending = start_setup(order[i + 1]) if i + 1 < len(order) else None
            lit = s.get("lit_first")
            cam_params = params
            if params.refill and len(exp.videos) >= 3 and predictor is None and \
                    "search_every" not in (exp.section("detect") or {}) | (settings or {}):
                cam_params = replace(params, search_every=2)
            tables[cam] = detect_camera(
                exp.videos[cam], sized[cam], exp.tunnel, dims, cam_params,
                int(s["insertion_frame"]),
                chunk_dir, backend=backend, lit_first=int(lit) if lit is not None else None,
                predictor=predictor, features=features, progress=progress,
                n_frames=metas[cam].n_frames, setup=setups[cam])
    if params.refill and len(tables) >= 3:
        # The views the others did not guide (the side views): look again where they lost
        # the sample while the other two saw it.
        for cam in order:
            if cam in params.reflection_cameras:
                continue
            others = [c for c in order if c != cam]
            s = sync["cameras"][cam]
            lit = s.get("lit_first")
            tables[cam] = refill_camera(
                exp.videos[cam], sized[cam], exp.tunnel, dims, params, int(s["insertion_frame"]),
                tables[cam], points_by_key(tables, sized, others, fps), fps, chunk_dir,
                backend=backend, lit_first=int(lit) if lit is not None else None,
                features=features, setup=setups[cam])
    occlusion_pass(tables, sized, exp.tunnel, fps)
    df = pd.concat([tables[c] for c in order], ignore_index=True)
    df = _merge_phase(df, classify, phase_params, fps, primary)
    if params.cue_calibration:
        df = _calibrated_cues(df, sized, fps, exp.videos)
    # The unlearnt flame pull's 1-sigma (px along the flow): 0 where none, NaN without a row.
    pull = df["pull_sd"].to_numpy(float) if "pull_sd" in df.columns else np.zeros(len(df))
    df["pull_sd"] = np.where(np.isfinite(df["u_raw"].to_numpy(float)),
                             np.nan_to_num(pull, nan=0.0), np.nan)
    df["occluded"] = df["occluded"].astype(bool)
    df["n_pixels"] = df["n_pixels"].astype(int)
    df["repeated"] = df["repeated"].fillna(False).astype(bool) if "repeated" in df.columns \
        else False
    df["dropped"] = df["dropped"].fillna("").astype(str) if "dropped" in df.columns else ""
    _warn_dropped(df, exp.videos)
    df = df[list(DETECTION_COLUMNS)]
    csv_path = results / "detections.csv"
    _write_tables(df, csv_path, results / "detections.parquet")
    return csv_path
