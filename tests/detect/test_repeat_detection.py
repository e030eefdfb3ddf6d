"""Repeated pictures (a recorder's re-encoded copy of the previous frame): the change statistic,
the rule, and the detector's table."""

from __future__ import annotations

import logging

import cv2
import numpy as np
import pandas as pd
import pytest
from detect_scenes import make_scene, sample_dims, write_video

from fbtrack.detect import DetectParams, detect_camera
from fbtrack.detect.repeats import (
    ChangeMeter,
    change_statistic,
    flag_repeats,
    grid_step,
    mark_repeats,
    scan_video,
)
from fbtrack.synth.videoio import VideoWriter

W, H, N, GOP = 640, 368, 100, 30


def _repeats(rng: np.random.Generator, first: int, stop: int, count: int = 2) -> list[int]:
    """``count`` non-adjacent frames in [first, stop), none on a key frame (see the module:
    a repeat coded as a key frame is not found)."""
    while True:
        ks = np.sort(rng.choice(np.arange(first, stop), count, replace=False))
        if np.all(np.diff(ks) > 1) and np.all(ks % GOP != 0):
            return [int(k) for k in ks]


def _write_test_video(path, seed: int) -> tuple[list[int], dict[str, range]]:
    """A small video with what must not be flagged: a lights-off spell (dim, weak clipped
    noise), the hatch opening and closing, a hovering sample and a moving one; fresh noise in
    every frame; two frames that repeat the previous picture (the normal writer, regular pts)."""
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur(rng.uniform(20, 200, (H, W, 3)).astype(np.float32), (0, 0), 6)
    dark, hatch = range(12, 27), range(30, 36)
    repeats = _repeats(rng, 40, N)
    shown = None
    with VideoWriter(path, (W, H), 30.0, gop=GOP) as writer:
        for k in range(N):
            img = base * (0.04 if k in dark else 1.0)
            if k in hatch:
                img[20:120, 250:390] = 230.0                     # the open hatch
            if k >= 36:
                jitter = rng.normal(0, 0.2, 2)                   # a hovering sample
                cv2.circle(img, (int(200 + jitter[0]), int(250 + jitter[1])), 9,
                           (40, 150, 250), -1)
                cv2.circle(img, (300 + 3 * (k - 36), 180), 8, (60, 200, 255), -1)
            sigma = 0.8 if k in dark else 2.5
            img = np.clip(img + rng.normal(0, sigma, img.shape), 0, 255).astype(np.uint8)
            if k in repeats:
                writer.write(shown)
            else:
                writer.write(img)
                shown = img
    return repeats, {"dark": dark, "hatch": hatch}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_repeated_frames_are_found_and_nothing_else(tmp_path, seed):
    repeats, spans = _write_test_video(tmp_path / "v.mp4", seed)
    scan = scan_video(tmp_path / "v.mp4")
    assert len(scan) == N and np.isnan(scan["change"].iloc[0])
    assert scan.index[scan["repeated"]].tolist() == repeats
    s = scan["change"].to_numpy()
    # The lights-off spell is dim (its floor is lower), and yet no frame of it is flagged.
    assert scan["mean_luma"].iloc[spans["dark"][3]] < 0.2 * scan["mean_luma"].iloc[5]
    normal = np.setdiff1d(np.arange(40, N), repeats)
    assert s[repeats].max() < 0.1 * np.median(s[normal])


def test_statistic_is_the_grid_mean_absolute_difference():
    rng = np.random.default_rng(3)
    a = rng.integers(0, 256, (64, 96), dtype=np.uint8)
    b = rng.integers(0, 256, (64, 96), dtype=np.uint8)
    ref = np.abs(a[8::16, 8::16].astype(int) - b[8::16, 8::16]).mean()
    assert change_statistic(a, b, step=16) == pytest.approx(ref, rel=1e-12)
    # The default grid reads ~16,000 points at any size (here every pixel).
    assert change_statistic(a, b) == pytest.approx(np.abs(a.astype(int) - b).mean(), rel=1e-12)
    assert [grid_step(2688, 1520), grid_step(1344, 760), grid_step(640, 368)] == [16, 8, 4]
    assert change_statistic(a, a) == 0.0
    meter = ChangeMeter(16)
    assert np.isnan(meter(a))
    assert meter(b) == pytest.approx(ref, rel=1e-12)
    assert meter(b) == 0.0
    assert np.isnan(meter(b[:32]))             # a size change: no statistic


def test_rule_against_the_local_floor():
    rng = np.random.default_rng(0)
    s = 0.1 * np.exp(0.3 * rng.standard_normal(200))     # a codec-like fluctuating floor
    s[60:90] *= 0.2                                      # a dim spell: a step in the floor
    s[60] = 5.0                                          # the lights going off
    s[[30, 120, 121]] = [0.003, 0.001, 0.002]            # repeats, two in a row
    s[0] = np.nan
    assert np.flatnonzero(flag_repeats(s)).tolist() == [30, 120, 121]
    # A floor below the measurable level flags nothing; NaN is never flagged.
    assert not flag_repeats(s * 0.01).any()
    assert not flag_repeats(np.full(50, np.nan)).any()
    assert flag_repeats([]).shape == (0,)
    with pytest.raises(ValueError):
        flag_repeats(np.zeros((3, 3)))


def test_mark_repeats_removes_the_detection_and_warns(caplog):
    rows = pd.DataFrame({"camera": "front", "frame": np.arange(40, 0, -1),
                         "change": 0.2, "u_raw": 10.0, "v_raw": 20.0, "xmin": 5.0,
                         "ymin": 6.0, "xmax": 15.0, "ymax": 25.0, "n_pixels": 30,
                         "quality": 0.9, "occluded": False, "feat_r": 1.0})
    rows.loc[rows["frame"] == 17, "change"] = 0.001
    with caplog.at_level(logging.WARNING, logger="fbtrack.detect.repeats"):
        out = mark_repeats(rows, "videos/front.mp4")
    hit = out["frame"] == 17
    assert out["repeated"].tolist() == hit.tolist()
    assert out.loc[hit, ["u_raw", "v_raw", "xmin", "ymax", "feat_r"]].isna().all(axis=None)
    assert (out.loc[hit, ["n_pixels", "quality"]] == 0).all(axis=None)
    assert out.loc[~hit, "u_raw"].eq(10.0).all() and not out["occluded"].any()
    assert "videos/front.mp4" in caplog.text and "[17]" in caplog.text
    assert not mark_repeats(rows.drop(columns="change"))["repeated"].any()


def test_the_background_window_is_the_first_rows_context():
    """Right after the insertion the sample's first fast motion makes the frames after a quiet
    frame change ~10x more than it does (F77's front view, frame 118): with the frames after
    alone as its floor it looked like a repeat; with the background window before it (the
    static tunnel, the same noise level) it is a real frame. A repeat there is still found,
    and the context's frames are never flagged."""
    quiet, fast = 0.065, 0.7
    change = np.r_[np.nan, quiet, np.full(10, fast), np.full(30, 0.2)]     # rows from insertion
    rows = pd.DataFrame({"camera": "front", "frame": 117 + np.arange(len(change)),
                         "change": change, "u_raw": 1.0, "v_raw": 1.0})
    assert mark_repeats(rows)["repeated"].tolist()[1]                       # no context: flagged
    window = np.r_[np.nan, np.full(29, 0.07)]                              # frames 87-116
    out = mark_repeats(rows, context=window)
    assert not out["repeated"].any() and len(out) == len(rows)
    rows.loc[1, "change"] = 0.002                                          # a real repeat
    assert mark_repeats(rows, context=window)["repeated"].tolist() == [False, True] + [False] * (
        len(rows) - 2)


def test_detector_table_flags_the_repeated_frames(tmp_path):
    scene = make_scene("front", n_frames=60, seed=4)
    frames = list(scene.frames)
    k0 = scene.insertion_frame
    repeats = [k0 + 13, k0 + 37]
    for k in repeats:
        frames[k] = frames[k - 1]
    video = write_video(frames, tmp_path / "front.mp4")
    rows = detect_camera(video, scene.camera, scene.tunnel, sample_dims(),
                         DetectParams(chunk_frames=25), k0, tmp_path / "chunks", lit_first=0,
                         progress=False)
    assert rows.loc[rows["repeated"], "frame"].tolist() == repeats
    assert rows.loc[rows["repeated"], ["u_raw", "u", "v"]].isna().all(axis=None)
    # The frames before the repeats have their detections.
    assert np.isfinite(rows.set_index("frame").loc[[k - 1 for k in repeats], "u_raw"]).all()
    # ``repeat_ratio = 0`` turns the check off: the repeated pictures keep their detections.
    off = detect_camera(video, scene.camera, scene.tunnel, sample_dims(),
                        DetectParams(chunk_frames=25, repeat_ratio=0.0), k0, tmp_path / "off",
                        lit_first=0, progress=False)
    assert not off["repeated"].any()
    assert np.isfinite(off.set_index("frame").loc[repeats, "u_raw"]).all()
