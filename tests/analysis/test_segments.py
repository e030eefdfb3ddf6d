"""Visibility segments (the paper's rule) and per-second segments on constructed patterns."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from fbtrack.analysis.segments import (
    label_segments,
    segment_table,
    segments_from_detections,
    time_segments,
    visibility_from_detections,
)


def test_label_segments_runs_of_both_views():
    both = np.array([0, 1, 1, 0, 0, 1, 1, 1, 0, 1], bool)
    assert label_segments(both).tolist() == [-1, 0, 0, -1, -1, 1, 1, 1, -1, 2]
    # Bridging a gap of up to one frame merges the last two runs (and labels the gap).
    assert label_segments(both, max_gap=1).tolist() == [-1, 0, 0, -1, -1, 1, 1, 1, 1, 1]
    assert label_segments(both, max_gap=2).tolist() == [-1] + [0] * 9
    assert label_segments(np.zeros(4, bool)).tolist() == [-1] * 4


def test_segment_table_constructed_pattern():
    fps = 30.0
    # 1 s both, 0.5 s front only, 2 s both, 0.2 s neither, 0.3 s left only, 1 s both.
    pattern = [("both", 30), ("front", 15), ("both", 60), ("none", 6), ("left", 9),
               ("both", 30)]
    front = np.concatenate([np.full(n, k in ("both", "front")) for k, n in pattern])
    left = np.concatenate([np.full(n, k in ("both", "left")) for k, n in pattern])
    t = np.arange(len(front)) / fps
    table = segment_table(t, front, left)
    assert table["kind"].tolist() == [k for k, _ in pattern]
    assert table["segment"].tolist() == [0, -1, 1, -1, -1, 2]
    np.testing.assert_allclose(table["duration"], [n / fps for _, n in pattern])
    np.testing.assert_allclose(table["start"], np.cumsum([0] + [n for _, n in pattern[:-1]])
                               / fps)
    assert table["n_frames"].sum() == len(t)
    assert table.iloc[2]["first_frame"] == 45 and table.iloc[2]["last_frame"] == 104


def test_time_segments_one_second_each():
    t = np.arange(0, 3.0, 1 / 30)
    seg = time_segments(t)
    assert seg[0] == 0 and seg[29] == 0 and seg[30] == 1 and seg[-1] == 2
    assert np.bincount(seg).tolist() == [30, 30, 30]
    with pytest.raises(ValueError):
        time_segments(t, period=0)


def test_segments_from_detections_respects_occlusion_and_nan():
    t = np.arange(6) / 30.0
    rows = []
    for cam in ("front", "left", "top"):
        for i, ti in enumerate(t):
            u = np.nan if (cam == "left" and i == 2) else 100.0 + i
            occ = cam == "front" and i == 4
            rows.append({"camera": cam, "frame": i, "time": ti, "u": u, "v": 50.0,
                         "occluded": occ})
    det = pd.DataFrame(rows)
    vis = visibility_from_detections(det)
    assert vis["front"].tolist() == [True, True, True, True, False, True]
    assert vis["left"].tolist() == [True, True, False, True, True, True]
    table = segments_from_detections(det)
    assert table["kind"].tolist() == ["both", "front", "both", "left", "both"]
    assert table["segment"].tolist() == [0, -1, 1, -1, 2]
