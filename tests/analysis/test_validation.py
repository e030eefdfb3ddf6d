"""Detection validation metrics on constructed cases with known answers."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from fbtrack.analysis.validation import (
    compare_detections,
    match_detections,
    reference_from_tracks,
    reference_from_truth,
    sample_size_from_reference,
)
from fbtrack.errors import InputError
from fbtrack.io.annotations import BoxTrack


def _case(rng, camera: str, n_correct: int = 80):
    """100 reference frames: ``n_correct`` detections at known errors 0, 0.05, 0.1, ... px,
    5 far off (50 px), 10 missing, and 5 frames where the sample is hidden but something is
    detected."""
    n = 100
    u = rng.uniform(100, 2500, n)
    v = rng.uniform(100, 1400, n)
    visible = np.ones(n, bool)
    err = np.full(n, np.nan)
    err[:n_correct] = 0.05 * np.arange(n_correct)
    err[n_correct:n_correct + 5] = 50.0
    hidden = np.arange(n - 5, n)
    visible[hidden] = False
    err[hidden] = 3.0
    perm = rng.permutation(n)  # order must not matter
    ang = rng.uniform(0, 2 * np.pi, n)
    du, dv = err * np.cos(ang), err * np.sin(ang)
    ref = pd.DataFrame({"camera": camera, "frame": np.arange(n), "visible": visible,
                        "u": np.where(visible, u, np.nan), "v": np.where(visible, v, np.nan)})
    det = pd.DataFrame({"camera": camera, "frame": np.arange(n), "u_raw": u + du,
                        "v_raw": v + dv, "occluded": False}).iloc[perm]
    return ref, det


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_known_offsets_give_known_metrics(seed):
    rng = np.random.default_rng(seed)
    ref_f, det_f = _case(rng, "front")
    ref_t, det_t = _case(rng, "top", n_correct=60)
    ref = pd.concat([ref_t, ref_f], ignore_index=True)
    det = pd.concat([det_f, det_t], ignore_index=True)
    table = compare_detections(det, ref, {"front": 20.0, "top": 20.0, "left": 5.0})
    assert list(table.index) == ["front", "top", "all"]
    f = table.loc["front"]
    assert (f.n_frames, f.n_reference, f.n_detected) == (100, 95, 90)
    assert (f.n_correct, f.n_false, f.n_missed) == (80, 10, 15)
    e = 0.05 * np.arange(80)
    assert f.error_median_px == pytest.approx(0.05 * 39.5, abs=1e-9)
    assert f.error_p95_px == pytest.approx(0.05 * 0.95 * 79, abs=1e-9)
    assert f.error_mean_px == pytest.approx(e.mean(), abs=1e-9)
    # 85 errors (80 small, 5 at 50 px): the 95th percentile sits at rank 0.95 * 84 = 79.8.
    assert f.error_p95_all_px == pytest.approx(3.95 + 0.8 * (50.0 - 3.95), abs=1e-9)
    assert f.miss_rate == pytest.approx(15 / 95)
    assert f.false_rate == pytest.approx(10 / 90)
    assert f.false_per_visible == pytest.approx(10 / 95)
    t = table.loc["top"]
    # 60 correct, 5 far, 30 frames without detection (20 of the "correct" block had none).
    assert (t.n_detected, t.n_correct, t.n_false, t.n_missed) == (70, 60, 10, 35)
    assert t.error_median_px == pytest.approx(0.05 * 29.5, abs=1e-9)
    a = table.loc["all"]
    assert (a.n_frames, a.n_correct, a.n_false) == (200, 140, 20)
    assert a.miss_rate == pytest.approx(50 / 190)


def test_sample_size_sets_the_false_detection_distance():
    rng = np.random.default_rng(5)
    ref, det = _case(rng, "left")
    # With a 60 px limit the 50 px detections become correct.
    t = compare_detections(det, ref, 60.0).loc["left"]
    assert (t.n_correct, t.n_false, t.n_missed) == (85, 5, 10)
    m = match_detections(det, ref, 60.0)
    assert m["false"].sum() == 5 and not m.loc[~m["visible"], "correct"].any()


def test_input_problems_are_reported():
    rng = np.random.default_rng(0)
    ref, det = _case(rng, "front")
    with pytest.raises(ValueError, match="no entry for camera"):
        compare_detections(det, ref, {"top": 10.0})
    with pytest.raises(ValueError, match="several rows for camera 'front' frame 3"):
        compare_detections(pd.concat([det, det[det.frame == 3]]), ref, 10.0)
    with pytest.raises(ValueError, match="lacks column"):
        compare_detections(det.drop(columns="u_raw"), ref, 10.0)
    with pytest.raises(ValueError, match="must be > 0"):
        compare_detections(det, ref, 0.0)


def test_reference_from_tracks_uses_box_centres_and_outside():
    t = BoxTrack("front", [5, 6, 7], [[10, 20, 30, 60], [12, 20, 32, 60], [0, 0, 0, 0]],
                 [False, False, True], "bark", keyframe=[True, False, True])
    ref = reference_from_tracks([t])
    assert ref["frame"].tolist() == [5, 6, 7]
    assert ref["visible"].tolist() == [True, True, False]
    np.testing.assert_allclose(ref[["u", "v"]].to_numpy()[:2], [[20, 40], [22, 40]])
    assert ref[["u", "v"]].iloc[2].isna().all()
    assert ref["keyframe"].tolist() == [True, False, True]
    assert sample_size_from_reference(ref) == {"front": 40.0}
    det = pd.DataFrame({"camera": "front", "frame": [5, 6, 7], "u_raw": [21.0, np.nan, 5.0],
                        "v_raw": [40.0, np.nan, 5.0]})
    row = compare_detections(det, ref, 40.0).loc["front"]
    assert (row.n_correct, row.n_false, row.n_missed) == (1, 1, 1)
    assert row.error_median_px == pytest.approx(1.0)
    overlap = BoxTrack("front", [6], [[0, 0, 4, 4]], [False])
    with pytest.raises(ValueError, match="two tracks are in view"):
        reference_from_tracks([t, overlap])
    with pytest.raises(ValueError, match="no camera"):
        reference_from_tracks([BoxTrack("", [1], [[0, 0, 1, 1]], [False])])


def test_reference_from_truth(tmp_path):
    truth = tmp_path / "truth"
    truth.mkdir()
    pd.DataFrame({"time": [0.0, 1 / 30], "frame": [12, 13], "visible": [True, False],
                  "u": [100.0, np.nan], "v": [200.0, np.nan], "xmin": [90.0, np.nan],
                  "ymin": [190.0, np.nan], "xmax": [110.0, np.nan], "ymax": [215.0, np.nan]}
                 ).to_csv(truth / "left.csv", index=False)
    ref = reference_from_truth(truth)
    assert ref["camera"].tolist() == ["left", "left"]
    assert ref["visible"].tolist() == [True, False]
    assert sample_size_from_reference(ref) == {"left": 25.0}
    (truth / "top.csv").write_text("frame,visible,u\n1,True,2\n")
    with pytest.raises(InputError, match="missing column.*v"):
        reference_from_truth(truth)
    with pytest.raises(InputError, match="truth folder not found"):
        reference_from_truth(tmp_path / "nope")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match="no camera truth files"):
        reference_from_truth(empty)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noisy_cvat_annotations_round_trip_to_known_error(tmp_path, seed):
    """Truth -> human-like CVAT keyframes (each corner off by N(0, sigma)) -> XML -> reference:
    against the truth centre, the keyframe centre error is Rayleigh with per-axis sigma/sqrt(2)
    (mean of two corners), so its median is sigma * sqrt(ln 2), and unbiased (no half-pixel
    slip between the CVAT and fbtrack pixel conventions)."""
    from fbtrack.io.annotations import read_cvat_video_xml, write_cvat_video_xml

    rng = np.random.default_rng(seed)
    n, every, sigma = 20000, 10, 1.5
    frames = np.arange(n)
    u = 1300 + 600 * np.sin(frames / 400.0)
    v = 700 + 300 * np.cos(frames / 300.0)
    half = np.array([-20.0, -12.0, 20.0, 12.0])
    truth_boxes = np.column_stack([u, v, u, v]) + half
    keys = frames[::every]
    noisy = truth_boxes[keys] + rng.normal(0.0, sigma, (keys.size, 4))
    track = BoxTrack("front", keys, noisy, np.zeros(keys.size, bool), "bark")
    p = write_cvat_video_xml(tmp_path / "front.xml", [track], (2688, 1520), n, "twin front")
    ref = reference_from_tracks(read_cvat_video_xml(p))
    # Dense from the first keyframe; the writer closed the track after the last one.
    assert ref["frame"].tolist() == list(range(keys[-1] + 2))
    assert ref["visible"].tolist() == [True] * (keys[-1] + 1) + [False]
    truth_as_detections = pd.DataFrame({"camera": "front", "frame": frames, "u_raw": u,
                                        "v_raw": v})
    hand = ref[ref["keyframe"] & ref["visible"]]
    row = compare_detections(truth_as_detections, hand, 40.0).loc["front"]
    assert row.n_reference == keys.size and row.n_false == 0
    assert row.error_median_px == pytest.approx(sigma * np.sqrt(np.log(2)), rel=0.08)
    k = hand
    assert abs((k["u"].to_numpy() - u[keys]).mean()) < 0.1
    assert abs((k["v"].to_numpy() - v[keys]).mean()) < 0.1
