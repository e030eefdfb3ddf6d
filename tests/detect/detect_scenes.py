"""Small synthetic scenes for the detector's tests (until and besides the twin's renderer).

A scene is what one camera of the built-in rig (scaled down) films: a dark lab, the section seen
through its window (brighter, textured), a burning slab (the sample's dimensions, tumbling) moving
on a smooth 3D path, projected with the full camera model (``Camera.project``, distortion
included) and drawn only where the camera sees the section; optionally a flickering flame patch,
shed embers (small bright dots moving away), a ghost reflection (top view), LED gain flicker and
sensor noise. Truth: the projection of the 3D centre and whether the camera sees it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from fbtrack.detect.occlusion import VISIBLE, occluded_points, visibility_map
from fbtrack.detect.reflections import ghost_positions
from fbtrack.geometry.camera import Camera
from fbtrack.geometry.tunnel import Tunnel
from fbtrack.models import load_rig, load_sample, load_tunnel

DIMS = (0.100, 0.053, 0.037)  # sample 01 of Table 1, m


@dataclass
class Scene:
    frames: list[np.ndarray]        # BGR (H, W, 3) uint8, pre-insertion frames first
    truth: pd.DataFrame             # frame, visible, u, v (distorted px), x, y, z (m)
    camera: Camera
    tunnel: Tunnel
    insertion_frame: int
    lit_first: int
    positions: np.ndarray           # (N, 3) m per frame (NaN before insertion)


def _rotation(t: float, rates: np.ndarray, phase: np.ndarray) -> np.ndarray:
    a, b, c = rates * t + phase
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    return rz @ ry @ rx


def path_3d(n: int, fps: float, rng: np.random.Generator, tunnel: Tunnel,
            amplitude: float = 0.22) -> np.ndarray:
    """A smooth wandering 3D path (n, 3) m inside the section (a few sinusoids per axis)."""
    t = np.arange(n) / fps
    out = np.zeros((n, 3))
    centre = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.8, 1.2)])
    for ax in range(3):
        amp = amplitude * (0.6 if ax == 2 else 1.0)
        for _ in range(3):
            f = rng.uniform(0.05, 0.4)
            out[:, ax] += amp / 3 * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi))
    out += centre
    half = tunnel.half_width(out[:, 2]) - 0.06
    out[:, 0] = np.clip(out[:, 0], -half, half)
    out[:, 1] = np.clip(out[:, 1], -half, half)
    return out


def make_scene(camera_name: str = "front", n_frames: int = 90, seed: int = 0,
               scale: float = 0.25, pre_frames: int = 12, embers: bool = True,
               flicker: bool = True, ghost: bool = False, led_flicker: float = 0.03,
               noise: float = 2.0, path: np.ndarray | None = None,
               body_level: tuple[int, int, int] = (40, 150, 250),
               dark_from: int | None = None,
               dark_level: tuple[int, int, int] = (35, 40, 75),
               smoke: float = 0.0, smoke_level: float = 170.0, smoke_length: float = 0.35,
               smoke_from: float = 0.05,
               meander: float = 0.15, sparks: float = 0.0,
               patch: tuple[int, tuple[int, int, int, int], float, int] | None = None
               ) -> Scene:
    """Render ``pre_frames`` lit frames without the sample, then ``n_frames`` with it.

    ``dark_from``: from this frame after insertion on, the body is drawn in ``dark_level`` (BGR:
    a glowing body, darker than the section behind it) without a flame, as after the flaming
    phase.

    Issue 12's plume (all off by default): ``smoke`` > 0 draws a grey smoke plume of that peak
    opacity downstream of the body (+z, in front of it: the top camera sees it over the body),
    lit to grey level ``smoke_level``, from ``smoke_from`` m above the body over ``smoke_length`` m,
    spreading at 0.15 rad and meandering sideways by ``meander`` times the height (at 0.8 Hz);
    ``sparks`` (per frame) sheds tiny incandescent sparks from the body that rise at 2-4 m/s
    for 0.4 s; ``patch`` = (frame after insertion, (u0, v0, u1, v1) px, grey level, frames):
    from that frame on, a static rectangle of the wall fades to that level over that many
    frames (a change too slow for the frame difference, which the running background has not
    learnt yet)."""
    rng = np.random.default_rng(seed)
    rig = load_rig().scaled(scale)
    tunnel = load_tunnel()
    cam = rig[camera_name]
    w, h = cam.image_size
    fps = cam.fps
    vis = visibility_map(cam, tunnel, step=1)
    seen = vis.codes == VISIBLE
    base = np.full((h, w), 25.0)
    texture = cv2.GaussianBlur(rng.normal(0, 8, (h, w)), (0, 0), 3)
    base[seen] = 70.0
    base += texture
    background = np.clip(np.dstack([base * 0.9, base, base * 1.05]), 0, 255)
    pos = path if path is not None else path_3d(n_frames, fps, rng, tunnel)
    rates = rng.uniform(-2.0, 2.0, 3)
    rot0 = rng.uniform(0, 2 * np.pi, 3)
    half = 0.5 * np.array(DIMS)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1)
                        for sz in (-1, 1)]) * half
    ember_list: list[list[np.ndarray]] = []  # [position (3,), velocity (3,)]
    spark_list: list[list[np.ndarray]] = []  # [position (3,), velocity (3,), age (1,)]
    # The plume's own generator: the scenes without one draw the same numbers as before.
    plume_rng = np.random.default_rng([seed, 12])
    meander_phase = plume_rng.uniform(0, 2 * np.pi, 2)
    frames, rows, positions = [], [], []
    bank = rng.normal(0, noise, (4, h, w, 3)).astype(np.int16)
    bg8 = background.astype(np.uint8)

    def finish(img: np.ndarray, k: int) -> np.ndarray:
        shift = int(rng.integers(0, h))
        nz = np.roll(bank[k % 4], shift, axis=0)
        return np.clip(img.astype(np.int16) + nz, 0, 255).astype(np.uint8)

    def gain_at(k: int) -> float:
        return 1.0 + led_flicker * np.sin(2 * np.pi * 0.7 * k / fps)

    for k in range(pre_frames):
        frames.append(finish(cv2.convertScaleAbs(bg8, alpha=gain_at(k)), k))
        positions.append(np.full(3, np.nan))

    def draw(img: np.ndarray, uv: np.ndarray, colour: np.ndarray, opacity: float) -> None:
        hull = cv2.convexHull(np.round(uv).astype(np.int32))
        x, y, bw, bh = cv2.boundingRect(hull)
        x0, y0, x1, y1 = max(x, 0), max(y, 0), min(x + bw, w), min(y + bh, h)
        if x1 <= x0 or y1 <= y0:
            return
        m = np.zeros((y1 - y0, x1 - x0), np.uint8)
        cv2.fillConvexPoly(m, hull - np.array([x0, y0]), 1)
        m = (m == 1) & seen[y0:y1, x0:x1]
        roi = img[y0:y1, x0:x1]
        roi[m] = np.clip(roi[m] * (1 - opacity) + colour * opacity, 0, 255).astype(np.uint8)

    for i in range(n_frames):
        t = i / fps
        k = pre_frames + i
        img = cv2.convertScaleAbs(bg8, alpha=gain_at(k))
        p = pos[i]
        R = _rotation(t, rates, rot0)
        if ghost:
            for g in ghost_positions(p, tunnel, cam):
                draw(img, cam.project(g.point[None, :] + corners @ R.T),
                     np.array(body_level, float), 0.45)
        dark = dark_from is not None and i >= dark_from
        level = dark_level if dark else body_level
        draw(img, cam.project(p[None, :] + corners @ R.T), np.array(level, float), 1.0)
        if flicker and not dark:
            # A flickering flame patch hugging the body (the plume rises with the flow).
            c = cam.project(p[None, :])[0]
            r = 0.4 * DIMS[0] * cam.pixels_per_metre(p)
            up = cam.project((p + np.array([0, 0, 0.05]))[None, :])[0] - c
            fl = c + up * rng.uniform(0.6, 1.0)
            ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
            ell = fl + np.c_[r * rng.uniform(0.5, 0.9) * np.cos(ang), 0.6 * r * np.sin(ang)]
            draw(img, ell, np.array([120.0, 230.0, 255.0]), float(rng.uniform(0.4, 0.9)))
        if smoke > 0:
            # Puffs downstream, in front of the body (drawn after it), spreading and
            # thinning, the plume's axis swaying sideways.
            sway = np.sin(2 * np.pi * 0.8 * t + meander_phase)
            for dz in np.linspace(smoke_from, smoke_from + smoke_length, 8):
                c3 = p + np.array([meander * dz * sway[0], meander * dz * sway[1], dz])
                r = (0.015 + 0.15 * dz) * cam.pixels_per_metre(c3)
                c = cam.project(c3[None, :])[0]
                if not np.all(np.isfinite(c)):
                    continue
                ang = np.linspace(0, 2 * np.pi, 20, endpoint=False)
                ell = c + np.c_[r * np.cos(ang), r * np.sin(ang)]
                fade = 1.0 - 0.7 * (dz - smoke_from) / smoke_length
                draw(img, ell, np.full(3, smoke_level), smoke * fade)
        if sparks > 0:
            for _ in range(int(plume_rng.poisson(sparks))):
                spark_list.append([p + plume_rng.normal(0, 0.01, 3),
                                   np.r_[plume_rng.normal(0, 0.3, 2),
                                         plume_rng.uniform(2.0, 4.0)], np.zeros(1)])
            for sp in spark_list:
                sp[0] = sp[0] + sp[1] / fps
                sp[2] += 1.0 / fps
                q = cam.project(sp[0][None, :])[0]
                if np.all(np.isfinite(q)) and cam.in_image(q[None, :], 2)[0] and \
                        seen[int(q[1]), int(q[0])]:
                    img[int(q[1]), int(q[0])] = (120, 230, 255)
            spark_list = [sp for sp in spark_list if sp[2][0] < 0.4]
        if patch is not None and i >= patch[0]:
            u0, v0, u1, v1 = patch[1]
            wgt = min(1.0, (i - patch[0] + 1) / max(patch[3], 1))
            img[v0:v1, u0:u1] = np.clip(img[v0:v1, u0:u1] * (1 - wgt) + patch[2] * wgt, 0,
                                        255).astype(np.uint8)
        if embers:
            if rng.random() < 0.25:
                ember_list.append([p.copy(), rng.normal(0, 0.6, 3)])
            for e in ember_list:
                e[0] = e[0] + e[1] / fps
                q = cam.project(e[0][None, :])[0]
                if np.all(np.isfinite(q)) and cam.in_image(q[None, :], 2)[0] and \
                        seen[int(q[1]), int(q[0])]:
                    cv2.circle(img, (int(q[0]), int(q[1])), 1, (150, 220, 255), -1)
            ember_list = [e for e in ember_list if tunnel.contains(e[0][None, :])[0]]
        frames.append(finish(img, k))
        centre = cam.project(p[None, :])[0]
        hidden = occluded_points(cam, tunnel, p[None, :])[0]
        rows.append({"frame": k, "visible": not hidden, "u": centre[0], "v": centre[1],
                     "x": p[0], "y": p[1], "z": p[2]})
        positions.append(p)
    return Scene(frames, pd.DataFrame(rows), cam, tunnel, pre_frames, 0, np.array(positions))


def sample_dims() -> tuple[float, float, float]:
    """(size, smallest face, largest face) of sample 01, m and m^2."""
    s = load_sample(sample_id="01")
    return s.size, min(s.face_areas), max(s.face_areas)


def write_video(frames: list[np.ndarray], path: Path, fps: int = 30, gop: int = 30) -> Path:
    """H.264 (yuv420p) mp4 with pts k / fps and a key frame every ``gop`` frames, via PyAV."""
    import av

    h, w = frames[0].shape[:2]
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=fps)
        s.width, s.height, s.pix_fmt = w, h, "yuv420p"
        s.options = {"crf": "12", "preset": "veryfast", "g": str(gop),
                     "x264-params": f"keyint={gop}:min-keyint={gop}:scenecut=0:bframes=0"}
        for img in frames:
            for pkt in s.encode(av.VideoFrame.from_ndarray(img, format="bgr24")):
                c.mux(pkt)
        for pkt in s.encode():
            c.mux(pkt)
    return path


def centre_errors(rows: pd.DataFrame, truth: pd.DataFrame) -> tuple[np.ndarray, pd.DataFrame]:
    """Centre errors (px) of detected visible frames and the merged table."""
    t = truth.rename(columns={"u": "u_true", "v": "v_true"})
    m = rows.merge(t, on="frame")
    det = np.isfinite(m["u_raw"].to_numpy(float))
    err = np.hypot(m["u_raw"] - m["u_true"], m["v_raw"] - m["v_true"])
    m["err"] = np.where(det, err, np.nan)
    return m.loc[det & m["visible"], "err"].to_numpy(float), m
