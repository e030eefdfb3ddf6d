"""2D detection: per camera and frame, where the sample is in the image, and its combustion phase.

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
where a flame hides the body's top (:class:`~fbtrack.detect.tracker.DetectParams`
``body_model``).
"""

from __future__ import annotations

import json
import logging
import os
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from fbtrack.detect.backends import (
    BACKENDS,
    Backend,
    Frame,
    KorniaBackend,
    OpenCVBackend,
    VideoMeta,
    array_frames,
    make_backend,
    prefetched,
    probe_video,
    video_frames,
)
from fbtrack.detect.background import RunningBackground, build_background
from fbtrack.detect.chunks import track_camera
from fbtrack.detect.difference import luma_threshold
from fbtrack.detect.occlusion import VisibilityMap, occluded_points, visibility_map
from fbtrack.detect.params import DetectParams
from fbtrack.detect.repeats import ChangeMeter, mark_repeats
from fbtrack.detect.tracker import CameraTracker, TrackState, coarse_factor_for
from fbtrack.errors import InputError
from fbtrack.geometry.camera import Camera
from fbtrack.geometry.tunnel import Tunnel
from fbtrack.geometry.views import camera_at_size, triangulate

__all__ = [
    "BACKENDS", "Backend", "CameraTracker", "DETECTION_COLUMNS", "DetectParams", "Frame",
    "KorniaBackend", "OpenCVBackend", "RunningBackground", "TrackState", "VisibilityMap",
    "array_frames", "background_window_start", "camera_at_size",
    "detect_camera", "detect_experiment", "make_backend", "occluded_points", "probe_video",
    "refill_camera",
    "triangulate", "undistort_rows", "video_frames", "visibility_map",
]

log = logging.getLogger(__name__)

DETECTION_COLUMNS = ("camera", "frame", "time", "u", "v", "u_raw", "v_raw", "xmin", "ymin",
                     "xmax", "ymax", "n_pixels", "quality", "occluded", "phase", "score_flaming",
                     "score_glowing", "score_burnout", "xmin_und", "ymin_und", "xmax_und",
                     "ymax_und", "repeated", "u_sd", "v_sd")
SIDE_FIRST = ("front", "left", "top")


def undistort_rows(df: pd.DataFrame, camera: Camera) -> pd.DataFrame:
    """Add the undistorted centre ``u, v`` and box ``xmin_und .. ymax_und`` (px) to rows with
    distorted ``u_raw, v_raw, xmin, ymin, xmax, ymax``.

    The undistorted box is the extent of the undistorted corners and edge midpoints.
    """
    df = df.copy()
    n = len(df)
    for col in ("u", "v", "xmin_und", "ymin_und", "xmax_und", "ymax_und"):
        df[col] = np.nan
    ok = np.isfinite(df["u_raw"].to_numpy(float)) if n else np.zeros(0, bool)
    if ok.any():
        sub = df.loc[ok]
        q = camera.undistort_pixels(sub[["u_raw", "v_raw"]].to_numpy(float))
        df.loc[ok, "u"], df.loc[ok, "v"] = q[:, 0], q[:, 1]
        x0, y0 = sub["xmin"].to_numpy(float), sub["ymin"].to_numpy(float)
        x1, y1 = sub["xmax"].to_numpy(float), sub["ymax"].to_numpy(float)
        xm, ym = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        pts = np.stack([np.c_[x0, y0], np.c_[xm, y0], np.c_[x1, y0], np.c_[x1, ym],
                        np.c_[x1, y1], np.c_[xm, y1], np.c_[x0, y1], np.c_[x0, ym]], axis=1)
        und = camera.undistort_pixels(pts.reshape(-1, 2)).reshape(-1, 8, 2)
        df.loc[ok, "xmin_und"], df.loc[ok, "ymin_und"] = und[:, :, 0].min(1), und[:, :, 1].min(1)
        df.loc[ok, "xmax_und"], df.loc[ok, "ymax_und"] = und[:, :, 0].max(1), und[:, :, 1].max(1)
    return df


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


def _load_cameras(exp: Any) -> dict[str, Camera]:
    path = exp.results_dir / "calibration.json"
    if path.is_file():
        from fbtrack.io.calibration import read_calibration

        return dict(read_calibration(path).cameras)
    warnings.warn(f"{path}: no calibration file, using the rig description's cameras",
                  stacklevel=3)
    return dict(exp.rig.cameras)


def _face_areas(exp: Any, params: DetectParams) -> tuple[float, float, float]:
    """(size, smallest face area, largest face area) of the sample, m and m^2."""
    if params.sample_size is not None:
        s = params.sample_size
        return s, 0.2 * s * s, 0.5 * s * s
    if exp.sample is None:
        raise InputError("no sample in [models] and no detect.sample_size: the detector needs "
                         "the sample size", exp.path)
    a = exp.sample.face_areas
    return exp.sample.size, min(a), max(a)


def _phase_functions(params: DetectParams, path: Path) -> tuple[Any, Any, Any]:
    """(colour_features, classify_phases, phase params) from :mod:`fbtrack.detect.phase`, or
    Nones when that module is not available."""
    try:
        from fbtrack.detect import phase as phase_mod
    except ImportError:
        warnings.warn("fbtrack.detect.phase is not available: no combustion phase", stacklevel=3)
        return None, None, None
    features = getattr(phase_mod, "colour_features", None)
    classify = getattr(phase_mod, "classify_phases", None)
    pp = None
    cls = getattr(phase_mod, "PhaseParams", None)
    if cls is not None:
        try:
            pp = cls.from_dict(params.phase) if hasattr(cls, "from_dict") else cls(**params.phase)
        except InputError:
            raise
        except (TypeError, ValueError) as exc:
            raise InputError(f"[detect.phase]: {exc}", path) from None
    return features, classify, pp


# ---------------------------------------------------------------------------------------------
# One camera
# ---------------------------------------------------------------------------------------------
@dataclass
class _CameraSetup:
    """What detecting in one camera's video needs: its metadata, the camera at the video's
    size, the visibility map, the backend (with the first background), the first background and
    the noise mask (or None), the fingerprint of the settings for resuming, and the whole-frame
    change of the background window's frames (:class:`~fbtrack.detect.repeats.ChangeMeter`,
    in frame order up to the insertion: the repeated-picture rule's context before the first
    tracked frame)."""

    meta: Any
    camera: Camera
    vis: VisibilityMap
    backend: Backend
    background: np.ndarray | None
    noise: np.ndarray | None
    fingerprint: str
    stream: _SplitReader | None = None
    pre_change: np.ndarray | None = None


class _SplitReader:
    """One reader for a camera's background window and its tracking pass: :meth:`head` gives
    the frames before ``at`` (the background), :meth:`tail` the rest from frame ``at - 1`` on
    (the tracker's first previous frame), so the video is opened, seeked and decoded once and
    the decoder thread never stops between the two."""

    def __init__(self, frames: Any, at: int) -> None:
        self.frames, self.at = frames, int(at)
        self.last: Frame | None = None
        self.first_after: Frame | None = None

    def head(self) -> Any:
        for fr in self.frames:
            if fr.index >= self.at:
                self.first_after = fr
                return
            self.last = fr
            yield fr

    def tail(self) -> Any:
        for fr in (self.last, self.first_after):
            if fr is not None:
                yield fr
        self.last = self.first_after = None
        yield from self.frames

    def close(self) -> None:
        close = getattr(self.frames, "close", None)
        if close is not None:
            close()


def background_window_start(insertion_frame: int, lit_first: int | None,
                            params: DetectParams) -> int:
    """First frame of a camera's background window: the ``background_frames`` frames before
    the insertion, after the lights came back on (``lit_first`` + 2, the LEDs settled). Returns
    ``insertion_frame`` (no window) when fewer than 5 frames are left: too few for a median."""
    b0 = max(insertion_frame - params.background_frames,
             (int(lit_first) + 2) if lit_first is not None else 0)
    return b0 if insertion_frame - b0 >= 5 else insertion_frame


def _setup_camera(video: str | Path, camera: Camera, tunnel: Tunnel, size: float,
                  params: DetectParams, insertion_frame: int, backend: str,
                  lit_first: int | None, stop: int | None = None,
                  meta: VideoMeta | None = None) -> _CameraSetup:
    meta = meta or probe_video(video)      # the caller may have probed it already
    stop = meta.n_frames if stop is None else stop
    if not 0 <= insertion_frame < stop:
        raise InputError(f"insertion frame {insertion_frame} outside the video's {stop} frames",
                         video)
    camera = camera_at_size(camera, meta.size)
    size_px = size * camera.pixels_per_metre(np.array([0.0, 0.0, 1.0]))
    factor = params.coarse_factor or coarse_factor_for(size_px)
    thr = luma_threshold(params.threshold, meta.limited_range)
    bthr = luma_threshold(params.background_threshold, meta.limited_range)
    background = noise = stream = pre_change = None
    # The visibility map is built by a thread while the background window decodes (the
    # tracker's thread mostly waits for those frames), so it costs no time of its own.
    with ThreadPoolExecutor(1, thread_name_prefix="fbtrack-vis") as pool:
        vis_job = pool.submit(visibility_map, camera, tunnel)
        if params.use_background or params.noise_fraction < 1:
            b0 = background_window_start(insertion_frame, lit_first, params)
            if b0 < insertion_frame:
                stream = _SplitReader(prefetched(video_frames(video, b0, stop, params.threads,
                                                              pts=meta.pts), params.prefetch),
                                      insertion_frame)
                meter, changes = ChangeMeter(), []

                def metered(frames: Any) -> Any:
                    for fr in frames:
                        changes.append(meter(fr.luma))
                        yield fr

                background, noise = build_background(metered(stream.head()), thr,
                                                     params.noise_fraction)
                pre_change = np.asarray(changes, float)
        vis = vis_job.result()
    if not params.use_background:
        background = None
    be = make_backend(backend, thr, bthr, factor, background, params.batch_size,
                      luma_scale=luma_threshold(1.0, meta.limited_range))
    fingerprint = "|".join([params.fingerprint(), str(meta.n_frames), str(meta.size),
                            str(os.path.getsize(video)), str(insertion_frame), "repeats1",
                            np.array2string(np.r_[camera.K.ravel(), camera.dist,
                                                  camera.t_cam_tunnel], precision=6)])
    return _CameraSetup(meta, camera, vis, be, background, noise, fingerprint, stream,
                        pre_change)


def _with_time(rows: pd.DataFrame, meta: Any, insertion_frame: int) -> pd.DataFrame:
    rows["time"] = rows["pts"].to_numpy(float) - float(meta.pts[insertion_frame])
    bad = ~np.isfinite(rows["time"].to_numpy(float))
    if bad.any():
        rows.loc[bad, "time"] = (rows.loc[bad, "frame"] - insertion_frame) / (meta.fps or 30.0)
    return rows


def detect_camera(video: str | Path, camera: Camera, tunnel: Tunnel, sample_dims: tuple[
        float, float, float], params: DetectParams, insertion_frame: int,
        chunk_dir: str | Path, backend: str = "opencv", lit_first: int | None = None,
        predictor: Any = None, features: Any = None, progress: bool = True,
        n_frames: int | None = None, setup: _CameraSetup | None = None) -> pd.DataFrame:
    """Detections of one camera from ``insertion_frame`` to the end of its video.

    Returns rows with ``camera, frame, pts`` and the raw (distorted) detection columns plus
    colour features (``feat_*``) when ``features`` is given. ``sample_dims`` = (size, smallest
    face, largest face) (m, m^2). ``lit_first``: first lit frame after the lights-off event (the
    background is built from the lit frames before insertion). ``setup``: the camera's prepared
    state (:func:`_setup_camera`), when the caller already has it.
    """
    size, small, large = sample_dims
    job = setup or _setup_camera(video, camera, tunnel, size, params, insertion_frame, backend,
                                 lit_first, n_frames)
    stop = job.meta.n_frames if n_frames is None else n_frames
    be, background = job.backend, job.background

    def factory(state: TrackState | None) -> CameraTracker:
        running = None
        if background is not None:
            be.set_background(background)
            running = RunningBackground(background, params.background_every)
        return CameraTracker(job.camera, tunnel, size, small, large, params, be, job.vis,
                             job.noise, predictor=predictor, features=features, state=state,
                             background=running)

    stream, job.stream = job.stream, None          # the tracking pass takes the open reader
    rows = track_camera(video, factory, insertion_frame, stop,
                        Path(chunk_dir) / job.camera.name, job.fingerprint, params, be,
                        progress=progress, pts=job.meta.pts, source=stream)
    if params.repeat_ratio > 0:
        rows = mark_repeats(rows, video, context=job.pre_change, ratio=params.repeat_ratio)
    else:
        rows = rows.assign(repeated=False)
    return undistort_rows(_with_time(rows, job.meta, insertion_frame), job.camera)


def _frame_predictor(points: dict[int, np.ndarray], frame_pts: np.ndarray, insertion_frame: int,
                     fps: float) -> Any:
    """Frame index -> 3D point (3,) m from ``points`` by scene frame (None where unknown)."""
    t0 = float(frame_pts[insertion_frame])

    def predictor(k: int) -> np.ndarray | None:
        if k >= len(frame_pts):
            return None
        return points.get(int(np.round((frame_pts[k] - t0) * fps)))

    return predictor


def _runs(frames: np.ndarray, join: int) -> list[tuple[int, int]]:
    """Runs ``[first, last]`` of sorted frame indices, joined across gaps of up to ``join``."""
    if not len(frames):
        return []
    cut = np.nonzero(np.diff(frames) > join + 1)[0]
    firsts = np.r_[frames[0], frames[cut + 1]]
    lasts = np.r_[frames[cut], frames[-1]]
    return [(int(a), int(b)) for a, b in zip(firsts, lasts, strict=True)]


def refill_camera(video: str | Path, camera: Camera, tunnel: Tunnel,
                  sample_dims: tuple[float, float, float], params: DetectParams,
                  insertion_frame: int, rows: pd.DataFrame, points: dict[int, np.ndarray],
                  fps: float, chunk_dir: str | Path, backend: str = "opencv",
                  lit_first: int | None = None, features: Any = None,
                  setup: _CameraSetup | None = None) -> pd.DataFrame:
    """Look again, with the other views' help, where one camera lost the sample.

    Beyond the paper. After a window mount or the beam hid the sample, a side view finds it
    again only once a new track is confirmed over several frames (a dark glowing sample on a
    dark wall: many frames). ``points`` (scene frame -> (3,) m) is the 3D position the *other*
    two views measure; where this camera (``rows``: its table from :func:`detect_camera`) has no
    detection but that position is in its view (:func:`occluded_points`), the frames are
    processed again by a tracker predicting from ``points`` (as the top view's), which searches
    right there and accepts the body at once. A detection farther than one sample size from the
    prediction is not taken. The running background is the one the first pass ended with (its
    chunk in ``chunk_dir``). Returns ``rows`` with the new detections in place (same columns).
    ``setup``: the camera's prepared state from the first pass (:func:`_setup_camera`).
    """
    if not points or not len(rows):
        return rows
    size, small, large = sample_dims
    job = setup or _setup_camera(video, camera, tunnel, size, params, insertion_frame, backend,
                                 lit_first)
    cam = job.camera
    keys = _scene_key(rows["time"].to_numpy(float), fps)
    X = np.array([points.get(int(k), (np.nan,) * 3) for k in keys], float)
    miss = ~np.isfinite(rows["u_raw"].to_numpy(float))
    if "repeated" in rows.columns:   # a repeated picture shows the previous frame: not a miss
        miss &= ~rows["repeated"].fillna(False).to_numpy(bool)
    known = np.all(np.isfinite(X), axis=1)
    cand = np.zeros(len(rows), bool)
    idx = np.nonzero(miss & known)[0]
    if len(idx):
        cand[idx] = ~occluded_points(cam, tunnel, X[idx], margin_px=0.5 * size * float(
            cam.pixels_per_metre(np.nanmean(X[idx], axis=0))))
    frames = rows["frame"].to_numpy(int)
    runs = _runs(frames[cand], join=2)
    if not runs:
        return rows
    running = None
    if job.background is not None:
        running = RunningBackground(job.background, params.background_every)
        saved = sorted((Path(chunk_dir) / cam.name).glob("chunk_*.bg.npz"))
        if saved:
            try:
                with np.load(saved[-1]) as data:
                    running.load_arrays(dict(data))
            except (OSError, ValueError, KeyError, TypeError):
                running = RunningBackground(job.background, params.background_every)
        job.backend.set_background(running.background)
    predictor = _frame_predictor(points, job.meta.pts, insertion_frame, fps)
    by_frame = {int(f): i for i, f in enumerate(frames)}
    found = np.isfinite(rows["u_raw"].to_numpy(float))
    new_rows: list[dict[str, Any]] = []
    for a, b in runs:
        # The body's usual extent (to complete a body cut by a mount) from the detections
        # just before the gap.
        before = rows.iloc[:by_frame[a]]
        before = before[found[:by_frame[a]]].tail(5)
        ref = None
        if len(before):
            ref = [float((before["xmax"] - before["xmin"] + 1).median()),
                   float((before["ymax"] - before["ymin"] + 1).median()),
                   float(before["n_pixels"].median())]
        tracker = CameraTracker(cam, tunnel, size, small, large, params, job.backend, job.vis,
                                job.noise, predictor=predictor, features=features,
                                state=TrackState(ref=ref), background=running)
        prev: Frame | None = None
        for frame in job.backend.stream(prefetched(video_frames(
                video, max(a - 1, 0), b + 1, params.threads, pts=job.meta.pts), params.prefetch)):
            if prev is None and frame.index < a:
                prev = frame
                continue
            row = tracker.step(prev if prev is not None else frame, frame)
            prev = frame
            if not np.isfinite(row["u_raw"]) or frame.index not in by_frame:
                continue
            if not miss[by_frame[frame.index]]:
                continue            # a run joins misses across first-pass detections: kept
            X_k = predictor(frame.index)
            q = cam.project(np.asarray(X_k)[None, :])[0] if X_k is not None else None
            px = size * cam.pixels_per_metre(np.asarray(X_k)) if X_k is not None else 0.0
            if q is None or np.hypot(row["u_raw"] - q[0], row["v_raw"] - q[1]) > px:
                continue
            new_rows.append(row)
    if not new_rows:
        return rows
    new = pd.DataFrame(new_rows)
    new = undistort_rows(_with_time(new, job.meta, insertion_frame), cam)
    out = rows.copy()
    where = np.array([by_frame[int(f)] for f in new["frame"]], int)
    for col in new.columns:
        if col not in out.columns:
            out[col] = np.nan
        out.iloc[where, out.columns.get_loc(col)] = new[col].to_numpy()
    # A new detection is a visible frame.
    out.iloc[where, out.columns.get_loc("occluded")] = False
    return out


# ---------------------------------------------------------------------------------------------
# Cross-view steps
# ---------------------------------------------------------------------------------------------
def _scene_key(time: np.ndarray, fps: float) -> np.ndarray:
    return np.round(np.asarray(time, float) * fps).astype(np.int64)


def _points_by_key(tables: dict[str, pd.DataFrame], cams: dict[str, Camera], use: list[str],
                   fps: float, max_gap: int = 5) -> dict[int, np.ndarray]:
    """3D points by scene frame from the cameras ``use`` (two or more), gaps of up to
    ``max_gap`` frames filled by linear interpolation."""
    keys = sorted(set().union(*[set(_scene_key(tables[c]["time"], fps)) for c in use]))
    if not keys:
        return {}
    idx = {k: i for i, k in enumerate(keys)}
    uvs = []
    for c in use:
        q = np.full((len(keys), 2), np.nan)
        t = tables[c]
        kk = _scene_key(t["time"], fps)
        q[[idx[k] for k in kk]] = t[["u", "v"]].to_numpy(float)
        uvs.append(q)
    X = triangulate([cams[c] for c in use], uvs)
    arr = np.asarray(keys)
    ok = np.all(np.isfinite(X), axis=1)
    out: dict[int, np.ndarray] = {int(k): X[i] for i, k in enumerate(arr) if ok[i]}
    if ok.sum() >= 2:
        good = np.nonzero(ok)[0]
        for a, b in zip(good[:-1], good[1:], strict=True):
            if 1 < arr[b] - arr[a] <= max_gap + 1:
                for k in range(arr[a] + 1, arr[b]):
                    w = (k - arr[a]) / (arr[b] - arr[a])
                    out[int(k)] = (1 - w) * X[a] + w * X[b]
    return out


def _gap_track(keys: np.ndarray, X: np.ndarray, fps: float, max_extrapolate: float = 1.0
               ) -> np.ndarray:
    """3D positions (len(keys), 3) m at every scene frame ``keys`` (sorted ints) from the rows of
    ``X`` (len(keys), 3) that are finite: gaps between known frames are filled by cubic Hermite
    interpolation with the end velocities (finite differences over up to 3 frames), so a
    sample that flies out of a view and back follows a plausible arc rather than a chord; after
    the last (before the first) known frame the position is extrapolated at constant velocity
    for up to ``max_extrapolate`` s, then held. NaN where nothing is known at all."""
    out = X.copy()
    ok = np.all(np.isfinite(X), axis=1)
    idx = np.nonzero(ok)[0]
    if len(idx) == 0:
        return out
    k = keys.astype(float)

    def vel(i: int, side: int) -> np.ndarray:
        # Velocity (m per frame) at known row i from the known rows on one side (up to 3 frames).
        nb = [j for j in idx if 0 < side * (j - i) and abs(k[j] - k[i]) <= 3]
        if not nb:
            nb = [j for j in idx if 0 < -side * (j - i) and abs(k[j] - k[i]) <= 3]
        if not nb:
            return np.zeros(3)
        j = nb[-1] if side > 0 else nb[0]
        return (X[j] - X[i]) / (k[j] - k[i])

    for a, b in zip(idx[:-1], idx[1:], strict=True):
        if b - a <= 1:
            continue
        T = k[b] - k[a]
        va, vb = vel(a, -1) * T, vel(b, 1) * T
        for m in range(a + 1, b):
            s = (k[m] - k[a]) / T
            h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
            h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
            out[m] = h00 * X[a] + h10 * va + h01 * X[b] + h11 * vb
    limit = max_extrapolate * fps
    for end, side in ((idx[-1], 1), (idx[0], -1)):
        v = vel(end, -side)
        rng = range(end + 1, len(keys)) if side > 0 else range(end - 1, -1, -1)
        for m in rng:
            dt = float(np.clip(k[m] - k[end], -limit, limit))
            out[m] = X[end] + v * dt
    return out


def _occlusion_pass(tables: dict[str, pd.DataFrame], cams: dict[str, Camera], tunnel: Tunnel,
                    fps: float) -> None:
    """Where a camera has no detection, set ``occluded`` from the geometry: the sample's 3D
    position (triangulated from the other views where two see it; else the 3D track through
    the gap, :func:`_gap_track`, moved onto the ray of any one view that sees it) is hidden
    from, or outside the image of, that camera. Frames with a detection stay unoccluded."""
    names = list(tables)
    if len(names) < 3:
        return
    keys = np.asarray(sorted(set().union(*[set(_scene_key(tables[c]["time"], fps))
                                           for c in names])))
    if not len(keys):
        return
    pos = {int(kk): i for i, kk in enumerate(keys)}
    uvs = {}
    for c in names:
        q = np.full((len(keys), 2), np.nan)
        t = tables[c]
        q[[pos[int(kk)] for kk in _scene_key(t["time"], fps)]] = t[["u", "v"]].to_numpy(float)
        uvs[c] = q
    X_all = triangulate([cams[c] for c in names], [uvs[c] for c in names])
    track = _gap_track(keys, X_all, fps)
    for c, t in tables.items():
        others = [o for o in names if o != c]
        X = triangulate([cams[o] for o in others], [uvs[o] for o in others])
        est = np.where(np.all(np.isfinite(X), axis=1)[:, None], X, track)
        # Where only one other view sees it, keep the track's height along that view's ray
        # (top) or the track's depth along it (side views): the image position is measured.
        for o in others:
            single = ~np.all(np.isfinite(X), axis=1) & np.all(np.isfinite(uvs[o]), axis=1) \
                & np.all(np.isfinite(track), axis=1)
            for i in np.nonzero(single)[0]:
                d = cams[o].ray(uvs[o][i][None, :])[0]
                co = cams[o].centre
                # The point on the ray nearest to the track's estimate.
                est[i] = co + max(float((track[i] - co) @ d), 0.0) * d
        miss = ~np.isfinite(t["u"].to_numpy(float))
        rows = np.array([pos[int(kk)] for kk in _scene_key(t["time"], fps)], int)
        sel = np.nonzero(miss & np.all(np.isfinite(est[rows]), axis=1))[0]
        if not len(sel):
            continue
        hidden = occluded_points(cams[c], tunnel, est[rows[sel]])
        col = t["occluded"].to_numpy(bool).copy()
        # Two other views measure the point: their answer stands. Else the estimate is a
        # guess through a gap, and the tracker's own flag (its prediction went where the
        # camera cannot see) is kept as well.
        measured = np.all(np.isfinite(X[rows[sel]]), axis=1)
        # A measured point just outside the section (within 5 cm: a flame-biased centre by the
        # wall, triangulated) says little about this camera's view: the tracker's flag stands
        # there. Farther out (the sample has left the section) it is hidden.
        pts = est[rows[sel]]
        inside = tunnel.contains(pts)
        near = ~inside & _near_section(tunnel, pts, 0.05)
        guess = np.where(measured, hidden, hidden | col[sel])
        if abs(float(cams[c].R_cam_tunnel[2, 2])) > 0.7:
            # A camera looking along the flow (the top view) sees the whole section: a guessed
            # position outside it is a poor extrapolation, not a reason to be hidden.
            guess = np.where(~measured & ~inside, col[sel], guess)
        col[sel] = np.where(near, col[sel], guess)
        t["occluded"] = col


def _near_section(tunnel: Tunnel, points: np.ndarray, margin: float) -> np.ndarray:
    """Whether points (N, 3) m lie within ``margin`` m of the section (moved that far towards
    its axis and into its length, they are inside)."""
    p = np.array(points, float)
    r = np.hypot(p[:, 0], p[:, 1])
    scale = np.clip(1.0 - margin / np.maximum(r, 1e-9), 0.0, 1.0)
    p[:, 0] *= scale
    p[:, 1] *= scale
    p[:, 2] = np.clip(p[:, 2], np.minimum(margin, p[:, 2] + margin),
                      np.maximum(tunnel.length - margin, p[:, 2] - margin))
    return tunnel.contains(p)


def _merge_phase(df: pd.DataFrame, classify: Any, phase_params: Any, fps: float) -> pd.DataFrame:
    feat_cols = [c for c in df.columns if c.startswith("feat_")]
    df = df.copy()
    df["phase"] = None
    for s in ("score_flaming", "score_glowing", "score_burnout"):
        df[s] = np.nan
    if classify is None or not feat_cols:
        return df
    feats = df[["camera", "frame", "time"] + feat_cols].rename(
        columns={c: c[len("feat_"):] for c in feat_cols})
    try:
        phases = classify(feats, fps, phase_params)
    except InputError:
        raise
    except Exception as exc:  # a classifier problem leaves the detections usable
        warnings.warn(f"phase classification failed: {exc}", stacklevel=3)
        return df
    if phases is None or len(phases) == 0:
        return df
    ph = phases.copy()
    ph["_key"] = _scene_key(ph["time"], fps)
    ph = ph.drop_duplicates("_key").set_index("_key")
    keys = _scene_key(df["time"], fps)
    for col in ("phase", "score_flaming", "score_glowing", "score_burnout"):
        if col in ph.columns:
            df[col] = ph[col].reindex(keys).to_numpy()
    return df


def _atomic_table(df: pd.DataFrame, csv_path: Path, parquet_path: Path) -> None:
    tmp_csv = csv_path.with_name(csv_path.name + ".tmp")
    tmp_pq = parquet_path.with_name(parquet_path.name + ".tmp")
    df.to_csv(tmp_csv, index=False)
    df.to_parquet(tmp_pq, index=False)
    os.replace(tmp_pq, parquet_path)
    os.replace(tmp_csv, csv_path)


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
    results.mkdir(parents=True, exist_ok=True)
    chunk_dir = results / ".detect_chunks"
    tables: dict[str, pd.DataFrame] = {}
    setups: dict[str, _CameraSetup] = {}
    sized = {c: camera_at_size(cams[c], metas[c].size) for c in metas}
    order = [c for c in SIDE_FIRST if c in exp.videos] + [c for c in exp.videos
                                                           if c not in SIDE_FIRST]
    def start_setup(cam: str) -> Any:
        s = sync["cameras"][cam]
        lit = s.get("lit_first")
        return pool.submit(_setup_camera, exp.videos[cam], sized[cam], exp.tunnel, dims[0],
                           params, int(s["insertion_frame"]), backend,
                           int(lit) if lit is not None else None, meta=metas[cam])

    with ThreadPoolExecutor(1, thread_name_prefix="fbtrack-setup") as pool:
        pending = start_setup(order[0]) if order else None
        for i, cam in enumerate(order):
            s = sync["cameras"][cam]
            predictor = None
            sides = [c for c in tables if c != cam]
            if cam in params.reflection_cameras and len(sides) >= 2:
                predictor = _frame_predictor(_points_by_key(tables, sized, sides, fps),
                                             metas[cam].pts, int(s["insertion_frame"]), fps)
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
                tables[cam], _points_by_key(tables, sized, others, fps), fps, chunk_dir,
                backend=backend, lit_first=int(lit) if lit is not None else None,
                features=features, setup=setups[cam])
    _occlusion_pass(tables, sized, exp.tunnel, fps)
    df = pd.concat([tables[c] for c in order], ignore_index=True)
    df = _merge_phase(df, classify, phase_params, fps)
    df["occluded"] = df["occluded"].astype(bool)
    df["n_pixels"] = df["n_pixels"].astype(int)
    df["repeated"] = df["repeated"].fillna(False).astype(bool) if "repeated" in df.columns \
        else False
    df = df[list(DETECTION_COLUMNS)]
    csv_path = results / "detections.csv"
    _atomic_table(df, csv_path, results / "detections.parquet")
    return csv_path
