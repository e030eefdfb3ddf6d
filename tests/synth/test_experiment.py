"""``fbtrack synth``: the experiment folder is complete, self-consistent and readable by fbtrack."""

import json

import numpy as np
import pandas as pd
import pytest

from fbtrack.config import load_experiment
from fbtrack.io.annotations import read_cvat_video_xml
from fbtrack.io.fanlog import read_fan_log
from fbtrack.io.toa5 import read_toa5
from fbtrack.io.video import read_info
from fbtrack.models import load_rig
from fbtrack.synth.experiment import synthesize


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "run"
    return synthesize(out, preset="standard", seconds=2.0, scale=0.15, seed=3, progress=False)


def test_experiment_file_ties_everything_together(run):
    exp = load_experiment(run)
    assert set(exp.videos) == {"front", "left", "top"}
    assert all(p.is_file() for p in exp.videos.values())
    assert all(len(exp.board_images[c]) == 15 for c in exp.videos)
    assert all(exp.survey_images[c].is_file() for c in exp.videos)
    assert exp.sample is not None and exp.fan_log.is_file() and exp.environment_log.is_file()
    assert exp.truth_dir.is_dir()


def test_truth_tables_follow_the_contract(run):
    frames = pd.read_csv(run / "truth" / "frames.csv")
    for col in ["time", "x", "y", "z", "vx", "vy", "vz", "v_T", "air_speed", "fan", "phase"]:
        assert col in frames
    assert frames["time"].iloc[0] == 0.0
    np.testing.assert_allclose(np.diff(frames["time"]), 1 / 30, atol=1e-9)
    assert set(frames["phase"]) <= {"flaming", "glowing", "burnout"}
    for cam in ("front", "left", "top"):
        t = pd.read_csv(run / "truth" / f"{cam}.csv")
        for col in ["time", "frame", "visible", "u", "v", "xmin", "ymin", "xmax", "ymax"]:
            assert col in t
        assert not t.loc[t["time"] < 0, "visible"].any()  # nothing before insertion


def test_camera_truth_is_the_projection_of_the_path_through_the_true_cameras(run):
    frames = pd.read_csv(run / "truth" / "frames.csv")
    rig = load_rig(run / "truth" / "rig.toml")
    sync = json.loads((run / "truth" / "sync.json").read_text())
    for cam in ("front", "left", "top"):
        t = pd.read_csv(run / "truth" / f"{cam}.csv")
        ins = sync["cameras"][cam]["insertion_frame"]
        assert read_info(run / "videos" / f"{cam}.mp4").frame_count == len(t)
        np.testing.assert_allclose(t["time"].iloc[ins], 0.0, atol=1e-9)
        rows = t[t["visible"] & (t["time"] >= 0)]
        idx = np.round(rows["time"].to_numpy() * 30).astype(int)
        uv = rig[cam].project(frames[["x", "y", "z"]].to_numpy()[idx])
        np.testing.assert_allclose(rows[["u", "v"]].to_numpy(), uv, atol=1e-6)


def test_logs_and_annotations_parse_with_fbtracks_readers(run):
    fan = read_fan_log(run / "logs" / "fan.csv")
    assert fan.covers(0.0, 2.0)
    env = read_toa5(run / "logs" / "environment.dat")
    assert {"AirT_room", "RH_exit", "BP_mbar"} <= set(env.data.columns)
    assert env.data["RH_exit"].isna().any()  # the logger's NAN samples survive
    for cam in ("front", "left", "top"):
        tracks = read_cvat_video_xml(run / "annotations" / f"{cam}.xml")
        assert len(tracks) == 1 and len(tracks[0].frames) > 0
        # Annotated boxes are near the true ones (a human is a few px off, never far).
        truth = pd.read_csv(run / "truth" / f"{cam}.csv").set_index("frame")
        tr = tracks[0]
        seen = ~tr.outside & truth.loc[tr.frames, "visible"].to_numpy()
        true_c = truth.loc[tr.frames[seen], ["u", "v"]].to_numpy()
        if seen.any():
            assert np.median(np.abs(tr.centres[seen] - true_c)) < 4.0


def test_a_failed_render_leaves_no_folder(tmp_path, monkeypatch):
    import fbtrack.synth.render as render

    def boom(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(render, "render_camera", boom)
    out = tmp_path / "run"
    with pytest.raises(RuntimeError):
        synthesize(out, seconds=1.0, scale=0.1, seed=0, progress=False)
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []
