"""The per-camera pass of detection: one camera's video from insertion to its end.

:func:`setup_camera` prepares a camera (its video's metadata, the camera at the video's size,
the visibility map, the first background and noise mask from the lit frames before insertion,
the backend, the settings' fingerprint for resuming); :func:`detect_camera` runs the tracker
(:mod:`fbtrack.detect.tracker`) over the video resumably (:mod:`fbtrack.detect.chunks`), marks
repeated pictures (:mod:`fbtrack.detect.repeats`) and undistorts the detections
(:func:`undistort_rows`); :func:`refill_camera` looks again, with the other views' 3D position,
where a side view lost the sample.
"""

from __future__ import annotations

import functools
import hashlib
import os
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from fbtrack.detect.backends import (
    Backend,
    Frame,
    VideoMeta,
    make_backend,
    prefetched,
    probe_video,
    video_frames,
)
from fbtrack.detect.background import RunningBackground, build_background
from fbtrack.detect.chunks import track_camera
from fbtrack.detect.cross_view import scene_key
from fbtrack.detect.difference import luma_threshold
from fbtrack.detect.occlusion import VisibilityMap, occluded_points, visibility_map
from fbtrack.detect.params import DetectParams
from fbtrack.detect.repeats import ChangeMeter, mark_repeats
from fbtrack.detect.tracker import (
    CameraTracker,
    Features,
    Predictor,
    TrackState,
    coarse_factor_for,
)
from fbtrack.errors import InputError
from fbtrack.geometry.camera import Camera
from fbtrack.geometry.tunnel import Tunnel
from fbtrack.geometry.views import camera_at_size

__all__ = ["CameraSetup", "background_window_start", "detect_camera", "frame_predictor",
           "refill_camera", "setup_camera", "undistort_rows"]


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


@dataclass
class CameraSetup:
    """What detecting in one camera's video needs: its metadata, the camera at the video's
    size, the visibility map, the backend (with the first background), the first background and
    the noise mask (or None), the fingerprint of the settings for resuming, and the whole-frame
    change of the background window's frames (:class:`~fbtrack.detect.repeats.ChangeMeter`,
    in frame order up to the insertion: the repeated-picture rule's context before the first
    tracked frame)."""

    meta: VideoMeta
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

    def __init__(self, frames: Iterator[Frame], at: int) -> None:
        self.frames, self.at = frames, int(at)
        self.last: Frame | None = None
        self.first_after: Frame | None = None

    def head(self) -> Iterator[Frame]:
        for fr in self.frames:
            if fr.index >= self.at:
                self.first_after = fr
                return
            self.last = fr
            yield fr

    def tail(self) -> Iterator[Frame]:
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


@functools.cache
def detector_code_digest() -> str:
    """A digest (16 hex) of the detector's own source (``fbtrack/detect/*.py``), part of every
    chunk's fingerprint: a killed run resumed by other detector code (an upgrade, a developer's
    edit) redoes its chunks instead of mixing rows of two detectors, whose columns or meaning
    may differ (a chunk without ``centre_cue`` would give the estimator no ``pull_sd``)."""
    h = hashlib.sha256()
    for path in sorted(Path(__file__).resolve().parent.glob("*.py")):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def setup_camera(video: str | Path, camera: Camera, tunnel: Tunnel, size: float,
                 params: DetectParams, insertion_frame: int, backend: str,
                 lit_first: int | None, stop: int | None = None,
                 meta: VideoMeta | None = None) -> CameraSetup:
    """Prepare one camera's pass (:class:`CameraSetup`): ``camera`` is rescaled to the video's
    size; ``size`` the sample's size (m); the background window (``background_frames`` lit
    frames before ``insertion_frame``) is decoded once, by the reader the tracking pass then
    continues. ``stop``: the end frame (default: the video's); ``meta``: the video's metadata
    when the caller has probed it already."""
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

                def metered(frames: Iterator[Frame]) -> Iterator[Frame]:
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
    fingerprint = "|".join([params.fingerprint(), detector_code_digest(), str(meta.n_frames),
                            str(meta.size), str(os.path.getsize(video)), str(insertion_frame),
                            "repeats1",
                            np.array2string(np.r_[camera.K.ravel(), camera.dist,
                                                  camera.t_cam_tunnel], precision=6)])
    return CameraSetup(meta, camera, vis, be, background, noise, fingerprint, stream,
                        pre_change)


def _with_time(rows: pd.DataFrame, meta: VideoMeta, insertion_frame: int) -> pd.DataFrame:
    rows["time"] = rows["pts"].to_numpy(float) - float(meta.pts[insertion_frame])
    bad = ~np.isfinite(rows["time"].to_numpy(float))
    if bad.any():
        rows.loc[bad, "time"] = (rows.loc[bad, "frame"] - insertion_frame) / (meta.fps or 30.0)
    return rows


def _drop_held_ghosts(rows: pd.DataFrame, video: str | Path) -> pd.DataFrame:
    """``rows`` with the frames a ghost of the running background held the track dropped too:
    a row the tracker dropped as a ghost (``dropped == "ghost"``) says in ``ghost_back`` how many
    frames before it held the same still blob showing the empty tunnel; those become misses
    (``dropped = "ghost"``) for the cross-view pass to look at again (the stage names what is
    still dropped after it in a warning). ``ghost_back`` is not kept."""
    if "dropped" not in rows.columns:
        return rows
    rows = rows.copy()
    rows["dropped"] = rows["dropped"].fillna("").astype(str)
    back = rows.pop("ghost_back").fillna(0).to_numpy(int) if "ghost_back" in rows.columns \
        else np.zeros(len(rows), int)
    frames = rows["frame"].to_numpy(int)
    blank = np.zeros(len(rows), bool)
    for i in np.nonzero(back > 0)[0]:
        blank |= (frames >= frames[i] - back[i]) & (frames < frames[i])
    if blank.any():
        lost = [c for c in rows.columns if c not in ("camera", "frame", "pts", "change",
                                                     "occluded", "dropped", "n_pixels",
                                                     "quality", "centre_cue")]
        rows.loc[blank, lost] = np.nan
        rows.loc[blank, ["n_pixels", "quality"]] = 0
        rows.loc[blank, "centre_cue"] = ""
        rows.loc[blank, "dropped"] = "ghost"
    return rows


def detect_camera(video: str | Path, camera: Camera, tunnel: Tunnel, sample_dims: tuple[
        float, float, float], params: DetectParams, insertion_frame: int,
        chunk_dir: str | Path, backend: str = "opencv", lit_first: int | None = None,
        predictor: Predictor | None = None, features: Features | None = None,
        progress: bool = True, n_frames: int | None = None,
        setup: CameraSetup | None = None) -> pd.DataFrame:
    """Detections of one camera from ``insertion_frame`` to the end of its video.

    Returns rows with ``camera, frame, pts`` and the raw (distorted) detection columns plus
    colour features (``feat_*``) when ``features`` is given. ``sample_dims`` = (size, smallest
    face, largest face) (m, m^2). ``lit_first``: first lit frame after the lights-off event (the
    background is built from the lit frames before insertion). ``setup``: the camera's prepared
    state (:func:`setup_camera`), when the caller already has it.
    """
    size, small, large = sample_dims
    job = setup or setup_camera(video, camera, tunnel, size, params, insertion_frame, backend,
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
    rows = _drop_held_ghosts(rows, video)
    if params.repeat_ratio > 0:
        rows = mark_repeats(rows, video, context=job.pre_change, ratio=params.repeat_ratio)
    else:
        rows = rows.assign(repeated=False)
    return undistort_rows(_with_time(rows, job.meta, insertion_frame), job.camera)


def frame_predictor(points: dict[int, np.ndarray], frame_pts: np.ndarray, insertion_frame: int,
                    fps: float) -> Predictor:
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
                  lit_first: int | None = None, features: Features | None = None,
                  setup: CameraSetup | None = None) -> pd.DataFrame:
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
    ``setup``: the camera's prepared state from the first pass (:func:`setup_camera`).
    """
    if not points or not len(rows):
        return rows
    size, small, large = sample_dims
    job = setup or setup_camera(video, camera, tunnel, size, params, insertion_frame, backend,
                                 lit_first)
    cam = job.camera
    keys = scene_key(rows["time"].to_numpy(float), fps)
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
    predictor = frame_predictor(points, job.meta.pts, insertion_frame, fps)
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
    # (A ghost's earlier frames are the first pass's to drop: not the refill's.)
    new = pd.DataFrame(new_rows).drop(columns=["ghost_back"], errors="ignore")
    new = undistort_rows(_with_time(new, job.meta, insertion_frame), cam)
    out = rows.copy()
    where = np.array([by_frame[int(f)] for f in new["frame"]], int)
    for col in new.columns:
        if col not in out.columns:
            out[col] = np.nan
        vals = new[col].to_numpy()
        if not pd.api.types.is_numeric_dtype(new[col]):   # bools count as numeric
            # Labels (centre_cue): into an object column whatever the first pass left there
            # (all NaN: float; a string dtype refuses NaN-filled values).
            out[col] = out[col].astype(object)
            vals = vals.astype(object)
        out.iloc[where, out.columns.get_loc(col)] = vals
    # A new detection is a visible frame.
    out.iloc[where, out.columns.get_loc("occluded")] = False
    return out
