"""The twin's opt-in recorder repeats (``repeated_frames``): drawn by the seed, written as the
truth says, and nothing else of the run changes."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from fbtrack.detect.backends import video_frames
from fbtrack.errors import InputError
from fbtrack.synth.experiment import repeated_frame_indices, synthesize
from fbtrack.synth.presets import PRESETS, preset_settings

TIMINGS = {"front": {"insertion_frame": 100, "n_frames": 160},
           "left": {"insertion_frame": 90, "n_frames": 150}}


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_indices_follow_the_seed_after_insertion_never_adjacent(seed):
    rep = repeated_frame_indices(TIMINGS, 12, seed)
    assert rep == repeated_frame_indices(TIMINGS, 12, seed)
    for cam, ks in rep.items():
        tm = TIMINGS[cam]
        assert len(ks) == 12 and ks == sorted(ks)
        assert tm["insertion_frame"] < ks[0] and ks[-1] < tm["n_frames"]
        assert np.all(np.diff(ks) >= 2)
    assert rep != repeated_frame_indices(TIMINGS, 12, seed + 10)
    assert repeated_frame_indices(TIMINGS, 0, seed) == {"front": [], "left": []}
    # The extremes: every other frame; one too many; a negative count.
    assert repeated_frame_indices(TIMINGS, 30, seed)["front"] == list(range(101, 160, 2))
    with pytest.raises(InputError, match="does not fit"):
        repeated_frame_indices(TIMINGS, 31, seed)
    with pytest.raises(InputError, match=">= 0"):
        repeated_frame_indices(TIMINGS, -1, seed)


def test_presets_have_no_repeats():
    assert all(preset_settings(p, 5.0).repeated_frames == 0 for p in PRESETS)


def _luma(path) -> np.ndarray:
    return np.stack([f.luma.astype(np.int16) for f in video_frames(path)])


def test_twin_writes_what_the_truth_says(tmp_path):
    kw = dict(preset="standard", seconds=1.0, scale=0.1, seed=2, progress=False)
    plain = synthesize(tmp_path / "plain", **kw)
    rep = synthesize(tmp_path / "rep", repeated_frames=2, **kw)
    sync = json.loads((rep / "truth" / "sync.json").read_text())["cameras"]
    plain_sync = json.loads((plain / "truth" / "sync.json").read_text())["cameras"]
    assert all(v["repeated_frames"] == [] for v in plain_sync.values())
    pd.testing.assert_frame_equal(pd.read_csv(plain / "truth" / "frames.csv"),
                                  pd.read_csv(rep / "truth" / "frames.csv"))
    for cam, v in sync.items():
        ks = v["repeated_frames"]
        assert len(ks) == 2 and all(k > v["insertion_frame"] for k in ks)
        truth = pd.read_csv(rep / "truth" / f"{cam}.csv")
        assert truth.index[truth["repeated"]].tolist() == ks
        # The truth of every frame is the run's without repeats (the repeat's row included:
        # it is the truth at that time, the picture is what is stale).
        base = pd.read_csv(plain / "truth" / f"{cam}.csv")
        assert not base["repeated"].any()
        pd.testing.assert_frame_equal(base.drop(columns="repeated"),
                                      truth.drop(columns="repeated"))
        # (The pictures are not compared bit for bit with the plain run's: x264's threaded
        # look-ahead rate control sees the repeats some frames ahead.)
        a, b = _luma(plain / "videos" / f"{cam}.mp4"), _luma(rep / "videos" / f"{cam}.mp4")
        assert a.shape == b.shape
        change = np.abs(np.diff(b, axis=0)).mean(axis=(1, 2))      # change[k - 1]: k vs k - 1
        after = np.arange(v["insertion_frame"] + 1, len(b))
        others = np.setdiff1d(after, ks)
        for k in ks:
            # The previous picture again: next to no change (a key frame re-codes it afresh).
            if k % 30:
                assert change[k - 1] < 0.1 * np.median(change[others - 1]), (cam, k)
