"""Rendering one synthetic camera: the mp4 a real camera would record, and its truth table.

For every frame ``k`` (exposure centred on scene time ``timing.start_time + k / fps``):

1. the static view of the camera (:func:`fbtrack.synth.scene.build_scene`, traced once) with the
   LEDs at this frame's gain (flicker, drift, lights off) and the hatch open or closed;
2. the firebrand from ``t = 0`` (insertion) while the flight lasts, averaged over
   ``blur_samples`` sub-frames across the exposure (motion blur): its reflections in the side
   windows first, then the body and flame, all clipped to the pixels that really see into the
   section; then the shed embers;
3. the appearance's own camera response (the ``ribbon`` look's tone curve, vignetting,
   fixed-pattern noise; the ``tuft`` camera's shake and auto-gain), sensor noise; then the frame
   is encoded (H.264, pts ``k / fps``; a look may set its own key-frame interval).

Optionally (``repeated``) some frames are a recorder's repeats: the camera lost the frame and
the recorder filled its slot with the previous picture, encoded again by the same writer with
the regular timestamp (new packet bytes, same picture). The frame is still rendered (so every
other frame, and the noise stream, are those of the run without repeats) but the previous
frame's picture is written in its place.

Only the region around the body is re-rendered per frame, so the cost is dominated by the
background copy, noise and encoding; memory does not grow with the duration.

Frames are whole: the LEDs are on or off, and the hatch open or closed, for the entire exposure of
a frame: the frame exposed at ``lights_off[0]`` is the first dark one, the frame exposed at
``lights_off[1]`` the first lit one (same for the hatch; see :func:`appearance.in_interval`).
"""

from __future__ import annotations

import sys
import zlib
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from fbtrack.errors import InputError
from fbtrack.geometry.camera import Camera
from fbtrack.geometry.tunnel import FACES, Tunnel
from fbtrack.synth.appearance import (
    AppearanceSettings,
    BodyRenderer,
    NoiseBank,
    appearance_for_preset,
    in_interval,
    led_gain,
    quaternion_matrix,
    silhouette_points,
)
from fbtrack.synth.scene import CameraScene, build_scene
from fbtrack.synth.videoio import VideoWriter

__all__ = [
    "AppearanceSettings",
    "CameraTiming",
    "SceneEvents",
    "appearance_for_preset",
    "ghost_pixels",
    "render_camera",
    "truth_columns",
]


@dataclass(frozen=True)
class CameraTiming:
    """When a camera's frames are exposed on the scene clock.

    ``start_time``: scene time (s since insertion, negative) at which frame 0 is exposed (the
    exposure centre; it already includes the camera's lag); frame k is exposed at
    ``start_time + k / fps``.
    """

    start_time: float
    n_frames: int
    fps: float = 30.0

    def times(self) -> np.ndarray:
        """Exposure times (n_frames,) of every frame, s."""
        return self.start_time + np.arange(self.n_frames) / self.fps


@dataclass(frozen=True)
class SceneEvents:
    """Operator events on the scene clock (s since insertion).

    ``lights_off``: (off, on): the LEDs go off at [0] and back on at [1] (both < 0).
    ``hatch_open``: (open, close): the insertion hatch is open in this interval (close = 0).
    """

    lights_off: tuple[float, float]
    hatch_open: tuple[float, float]


def truth_columns() -> list[str]:
    """Columns of the truth table returned by :func:`render_camera`."""
    return ["time", "frame", "visible", "u", "v", "xmin", "ymin", "xmax", "ymax",
            "visible_fraction", "phase", "lights_on", "hatch_open",
            "ghost_front_u", "ghost_front_v", "ghost_left_u", "ghost_left_v", "repeated"]


def ghost_pixels(tunnel: Tunnel, camera: Camera, scene: CameraScene, points: np.ndarray,
                 face: str) -> np.ndarray:
    """Distorted pixels (N, 2) of the reflections of points (N, 3) in the window of ``face``, NaN
    where that reflection is not seen (the camera's ray to the mirror image must meet the face
    inside a window, after entering the section: ``scene.window_face`` marks those pixels)."""
    p = np.atleast_2d(np.asarray(points, float))
    out = np.full((len(p), 2), np.nan)
    if face not in tunnel.window_faces:
        return out
    mirrored = tunnel.mirror(p, face)
    uv = camera.project(mirrored)
    ok = camera.in_image(uv)
    # Where the line of sight to the mirror image crosses the face plane.
    n, d = tunnel.face_plane(face)
    c = camera.centre
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (d - c @ n) / ((mirrored - c) @ n)
    hit = c + s[:, None] * (mirrored - c)
    ok &= (s > 0) & (s < 1) & tunnel.in_window(hit, face)
    w, h = camera.image_size
    col = np.clip(np.rint(np.nan_to_num(uv[:, 0])).astype(int), 0, w - 1)
    row = np.clip(np.rint(np.nan_to_num(uv[:, 1])).astype(int), 0, h - 1)
    ok &= scene.window_face[row, col] == FACES.index(face)
    out[ok] = uv[ok]
    return out


def _validate(timing: CameraTiming, events: SceneEvents, camera: Camera) -> None:
    if timing.n_frames < 1 or not np.isfinite(timing.start_time):
        raise InputError(f"camera {camera.name}: bad timing {timing!r}")
    if timing.fps <= 0:
        raise InputError(f"camera {camera.name}: fps must be > 0, got {timing.fps!r}")
    for name in ("lights_off", "hatch_open"):
        a, b = getattr(events, name)
        if not (np.isfinite(a) and np.isfinite(b) and a <= b):
            raise InputError(f"scene events: {name} must be an interval (start <= end), "
                             f"got {(a, b)!r}")


def _states(flight: object, times: np.ndarray) -> dict[str, np.ndarray]:
    """Flight fields at ``times`` (M,) with rotation matrices (M, 3, 3) added as ``R``."""
    st = flight.at(np.asarray(times, float))
    out = {
        "position": np.asarray(st["position"], float).reshape(-1, 3),
        "R": quaternion_matrix(np.asarray(st["orientation"], float).reshape(-1, 4)),
        "dims": np.asarray(st["dims"], float).reshape(-1, 3),
        "flame": np.asarray(st.get("flame", np.zeros(len(times))), float).reshape(-1),
        "glow": np.asarray(st.get("glow", np.zeros(len(times))), float).reshape(-1),
        "phase": np.asarray(st.get("phase", np.full(len(times), "burnout")), dtype=object),
    }
    return out


def _pick(states: dict[str, np.ndarray], i: int) -> dict:
    return {k: v[i] for k, v in states.items()}


def _silhouette_truth(camera: Camera, scene: CameraScene, uv: np.ndarray
                      ) -> tuple[tuple[float, float, float, float], float]:
    """Box (xmin, ymin, xmax, ymax) of the projected silhouette points uv (K, 2), clipped to the
    image, and the fraction of its area on pixels that see into the section."""
    import cv2

    w, h = camera.image_size
    xmin, ymin = float(uv[:, 0].min()), float(uv[:, 1].min())
    xmax, ymax = float(uv[:, 0].max()), float(uv[:, 1].max())
    box = (max(xmin, -0.5), max(ymin, -0.5), min(xmax, w - 0.5), min(ymax, h - 0.5))
    x0, y0 = max(0, int(np.floor(xmin))), max(0, int(np.floor(ymin)))
    x1, y1 = min(w, int(np.ceil(xmax)) + 1), min(h, int(np.ceil(ymax)) + 1)
    if x1 <= x0 or y1 <= y0:
        return box, 0.0
    ss = 4
    canvas = np.zeros(((y1 - y0) * ss, (x1 - x0) * ss), np.uint8)
    pts = np.rint(((uv - [x0 - 0.5, y0 - 0.5]) * ss - 0.5) * 16).astype(np.int32)
    cv2.fillConvexPoly(canvas, cv2.convexHull(pts), 1, cv2.LINE_8, 4)
    cover = cv2.resize(canvas.astype(np.float32), (x1 - x0, y1 - y0),
                       interpolation=cv2.INTER_AREA)
    total = float(cover.sum())
    if total <= 0:
        return box, 0.0
    inside = float((cover * scene.aperture[y0:y1, x0:x1]).sum())
    return box, inside / total


def render_camera(flight: object, tunnel: Tunnel, camera: Camera, timing: CameraTiming,
                  events: SceneEvents, out_path: str | Path, appearance: AppearanceSettings,
                  seed: int = 0, progress: bool = True, scene: CameraScene | None = None,
                  repeated: Iterable[int] = ()) -> pd.DataFrame:
    """Render one camera's video of ``flight`` to ``out_path`` (mp4) and return its truth table.

    Parameters
    ----------
    flight: the flight (see :mod:`fbtrack.synth.physics`): ``times`` (N,) s, ``at(t)`` giving
        position (M, 3) m, orientation (M, 4) quaternion (w, x, y, z) body -> tunnel, dims (M, 3)
        L, W, D m, flame, glow (M,) 0..1, phase (M,) str; ``embers``; ``shape``.
    tunnel: the tunnel model (windows, occluders, LEDs).
    camera: the camera at render scale (its ``image_size`` is the video size).
    timing: exposure times of the frames; events: lights-off and hatch intervals.
    out_path: the mp4 to write (atomically). appearance: effect strengths (a preset's settings).
    seed: the camera's seed: fixes its sensor noise. What belongs to the scene (LED flicker
        phase, the body's glow layout and flame sway, the lab's clutter) follows the flight's own
        ``seed`` (else ``seed``), so that all cameras see the same scene.
    progress: show a progress bar on stderr.
    scene: a pre-built static view (else traced here with the scene's seed).
    repeated: frame indices (>= 1) whose picture is the previous frame's again (a recorder's
        repeat, re-encoded with the regular pts); the truth row keeps the true state at the
        frame's time and says ``repeated``.

    Returns
    -------
    One row per frame: ``time`` (exposure centre, s), ``frame``, ``visible`` (the body's centre is
    seen: ``t >= 0`` within the flight, :meth:`Tunnel.visible_from` the camera, inside the image),
    ``u, v`` (distorted px of the centre, NaN if not visible), ``xmin, ymin, xmax, ymax``
    (distorted px box of the silhouette at the exposure centre, clipped to the image, NaN if not
    visible), ``visible_fraction`` (share of the silhouette on pixels that see into the
    section), ``phase``, ``lights_on``, ``hatch_open``, and ``ghost_<face>_u/v`` (where the
    reflection of the centre in that window is drawn, NaN elsewhere), ``repeated`` (the
    picture written is the previous frame's).
    """
    from tqdm import tqdm

    _validate(timing, events, camera)
    out_path = Path(out_path)
    repeat = {int(k) for k in repeated}
    if any(not 1 <= k < timing.n_frames for k in repeat):
        raise InputError(f"camera {camera.name}: repeated frames must be in "
                         f"1..{timing.n_frames - 1}, got {sorted(repeat)}")
    scene_seed = int(getattr(flight, "seed", seed))
    scene = scene or build_scene(tunnel, camera, seed=scene_seed)
    shape = str(getattr(flight, "shape", "slab"))
    body = BodyRenderer(camera, tunnel, scene, appearance, shape, scene_seed)
    shape = body.shape       # the appearance's body shape (a slab flight drawn as bark, ...)
    # Each camera has its own sensor: its noise differs from the other cameras' for one seed.
    noise = NoiseBank(camera.image_size, appearance.noise_sigma, appearance.noise_chroma,
                      seed=seed + zlib.crc32(camera.name.encode()) % 10007)
    f_times = np.asarray(flight.times, float)
    t_first, t_last = float(f_times[0]), float(f_times[-1])
    embers = list(getattr(flight, "embers", []) or [])
    times = timing.times()
    gains = led_gain(times, appearance, events.lights_off, scene_seed, timing.fps)
    hatch = in_interval(times, events.hatch_open, timing.fps)
    n_sub = appearance.blur_samples
    offsets = appearance.exposure * ((np.arange(n_sub) + 0.5) / n_sub - 0.5)
    # A microsecond's tolerance: the last frame's time, computed from its index, can land a few
    # ulps past the flight's end, and the body vanished from that one frame (S61's top view).
    present = (times >= max(0.0, t_first) - 1e-6) & (times <= t_last + 1e-6)

    rows: dict[str, list] = {c: [] for c in truth_columns()}
    frame = np.empty((camera.image_size[1], camera.image_size[0], 3), np.uint8)
    shown = np.empty_like(frame) if repeat else None   # the picture a repeat writes again
    chunk = 64
    # A look's own key-frame interval (gop_seconds > 0), else the writer's default (1 s).
    gop = int(round(appearance.gop_seconds * timing.fps)) if appearance.gop_seconds > 0 else None
    with VideoWriter(out_path, camera.image_size, timing.fps, crf=appearance.crf,
                     preset=appearance.encoder_preset, gop=gop) as writer, \
            tqdm(total=timing.n_frames, desc=f"render {camera.name}", unit="frame",
                 disable=not progress, file=sys.stderr, leave=False) as bar:
        for c0 in range(0, timing.n_frames, chunk):
            ks = np.arange(c0, min(timing.n_frames, c0 + chunk))
            live = ks[present[ks]]
            centre = sub = None
            if len(live):
                centre = _states(flight, np.clip(times[live], t_first, t_last))
                sub_t = np.clip(times[live][:, None] + offsets[None, :], t_first, t_last)
                sub = _states(flight, sub_t.ravel())
                visible = tunnel.visible_from(centre["position"], camera.centre)
                uv_c = camera.project(centre["position"])
                visible &= camera.in_image(uv_c)
                ghosts = {face: ghost_pixels(tunnel, camera, scene, centre["position"], face)
                          for face in ("front", "left")}
            li = 0
            for k in ks:
                t = float(times[k])
                scene.background(float(gains[k]), bool(hatch[k]), out=frame)
                row = {"time": t, "frame": int(k), "visible": False, "u": np.nan,
                       "v": np.nan, "xmin": np.nan, "ymin": np.nan, "xmax": np.nan,
                       "ymax": np.nan, "visible_fraction": 0.0, "phase": "",
                       "lights_on": bool(gains[k] > 0), "hatch_open": bool(hatch[k]),
                       "ghost_front_u": np.nan, "ghost_front_v": np.nan,
                       "ghost_left_u": np.nan, "ghost_left_v": np.nan,
                       "repeated": k in repeat}
                if present[k]:
                    st = _pick(centre, li)
                    sub_states = [_pick(sub, li * n_sub + j) for j in range(n_sub)]
                    body.draw(frame, sub_states, t + offsets, float(gains[k]))
                    row["phase"] = str(st["phase"])
                    sil = camera.project(silhouette_points(st["position"], st["R"], st["dims"],
                                                           shape, camera.centre))
                    if visible[li] and np.all(np.isfinite(sil)):
                        box, frac = _silhouette_truth(camera, scene, sil)
                        row.update(visible=True, u=float(uv_c[li, 0]), v=float(uv_c[li, 1]),
                                   xmin=box[0], ymin=box[1], xmax=box[2], ymax=box[3],
                                   visible_fraction=frac)
                    if appearance.ghost_gain > 0:
                        for face, g in ghosts.items():
                            if face in body.mirrors and np.all(np.isfinite(g[li])):
                                row[f"ghost_{face}_u"] = float(g[li, 0])
                                row[f"ghost_{face}_v"] = float(g[li, 1])
                    li += 1
                if embers:
                    body.draw_embers(frame, embers, t + offsets)
                body.finish(frame)           # the look's own camera response (ribbon only)
                noise.apply(frame)
                if k in repeat:
                    writer.write(shown)      # the previous picture again (kept for a run)
                else:
                    writer.write(frame)
                    if k + 1 in repeat:
                        shown[...] = frame
                for key, value in row.items():
                    rows[key].append(value)
                bar.update(1)
    table = pd.DataFrame(rows, columns=truth_columns())
    table["frame"] = table["frame"].astype(np.int64)
    return table
