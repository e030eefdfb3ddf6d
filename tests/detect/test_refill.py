"""Cross-view re-acquisition (:func:`fbtrack.detect.refill_camera`): a side view that lost the
sample behind a window mount looks again where the other two views' 3D position says it is, and
finds it at once instead of after a new track is confirmed."""

from __future__ import annotations

import numpy as np
import pytest
from detect_scenes import make_scene, sample_dims, write_video

from fbtrack.detect import DetectParams, detect_camera, refill_camera


def _crossing_scene(seed: int, n: int = 90):
    """Fast to the right behind the front window's mount (x > ~0.325 m hidden at this height)
    and back out, turning dark (glowing) while hidden: the frame difference of the dark body
    coming out is weak, so the first pass needs several frames to start a new track."""
    t = np.arange(n) / 30.0
    x = 0.12 + 0.3 * np.sin(np.pi * t / t[-1]) ** 2
    path = np.c_[x, 0.02 * np.sin(t), 1.0 + 0.05 * t]
    return make_scene("front", n_frames=n, seed=seed, path=path, embers=False, dark_from=40)


@pytest.mark.parametrize("seed", [0, 3])
def test_refill_finds_the_sample_right_after_the_mount(tmp_path, seed):
    scene = _crossing_scene(seed)
    video = write_video(scene.frames, tmp_path / "front.mp4")
    params = DetectParams(chunk_frames=1000)
    dims = sample_dims()
    ins = scene.insertion_frame
    rows = detect_camera(video, scene.camera, scene.tunnel, dims, params, ins, tmp_path / "c",
                         lit_first=0, progress=False)
    truth = scene.truth.set_index("frame").loc[rows["frame"]]
    vis = truth["visible"].to_numpy(bool)
    hidden = np.nonzero(~vis)[0]
    assert 10 <= len(hidden) <= 50                        # the premise: a hidden spell
    after = np.arange(len(rows)) > hidden[-1]             # back in view
    det0 = np.isfinite(rows["u_raw"].to_numpy(float))
    missed0 = int((~det0 & after & vis).sum())
    assert missed0 >= 3                                   # the first pass is slow to find it
    # The other views' 3D position (here: the truth) by scene frame (frames since insertion).
    points = {int(k - ins): scene.positions[k] for k in range(ins, len(scene.frames))}
    out = refill_camera(video, scene.camera, scene.tunnel, dims, params, ins, rows, points,
                        30.0, tmp_path / "c", lit_first=0)
    assert list(out.columns) == list(rows.columns) and len(out) == len(rows)
    det = np.isfinite(out["u_raw"].to_numpy(float))
    missed = int((~det & after & vis).sum())
    assert missed <= 1 and missed < missed0
    assert not np.any(det & ~vis)                         # nothing behind the mount
    size = dims[0] * scene.camera.pixels_per_metre(np.array([0.3, 0.0, 1.0]))
    err = np.hypot(out["u_raw"] - truth["u"].to_numpy(), out["v_raw"] - truth["v"].to_numpy())
    assert np.nanmax(err[det & after]) < 0.3 * size
    # The first pass's detections are kept as they were.
    same = det0
    assert np.allclose(out.loc[same, "u_raw"], rows.loc[same, "u_raw"])
    assert not out.loc[det & after, "occluded"].any()


def test_refill_without_points_changes_nothing(tmp_path):
    scene = _crossing_scene(0, n=40)
    video = write_video(scene.frames, tmp_path / "front.mp4")
    params = DetectParams(chunk_frames=1000)
    rows = detect_camera(video, scene.camera, scene.tunnel, sample_dims(), params,
                         scene.insertion_frame, tmp_path / "c", lit_first=0, progress=False)
    out = refill_camera(video, scene.camera, scene.tunnel, sample_dims(), params,
                        scene.insertion_frame, rows, {}, 30.0, tmp_path / "c", lit_first=0)
    assert out is rows
