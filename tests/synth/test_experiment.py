"""``fbtrack synth``: the experiment folder is complete, self-consistent and readable by fbtrack."""

import json
from dataclasses import replace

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


def test_reference_run_files_state_the_ball_and_the_air_it_flew_in(tmp_path):
    """A twin reference run's experiment file says what the experimenter knows (the ball's mass
    and diameter, 1 % on the v_T they give) and its environment log the air the twin flew it
    in: together they give the correlation's v_T, which the twin's ball departs from by its
    drawn drag (truth)."""
    from datetime import datetime

    from fbtrack.config import load_experiment
    from fbtrack.estimate.reference import known_v_T_from_table
    from fbtrack.models import builtin_model, load_tunnel
    from fbtrack.synth.experiment import environment_log, experiment_toml, reference_table
    from fbtrack.synth.physics import simulate_flight
    from fbtrack.synth.presets import preset_settings

    st = preset_settings("reference", 1.0)
    poses = {c: {"rvec": [0.0, 0.0, 0.0], "t": [0.0, 0.0, 0.0], "sd_rot": 1e-3, "sd_t": 1e-3}
             for c in ("front", "left", "top")}
    (tmp_path / "experiment.toml").write_text(experiment_toml(
        "ref", ("front", "left", "top"), poses, datetime(2026, 3, 2, 12), "reference", 5,
        reference_table(st)))
    (tmp_path / "models").mkdir()
    for kind, name in (("tunnel", "tunnels/csiro_vwt.toml"), ("rig", "rigs/csiro_vwt_rig.toml")):
        (tmp_path / "models" / f"{kind}.toml").write_text(builtin_model(name).read_text())
    (tmp_path / "sample.toml").write_text(
        builtin_model("samples/messmate_table1.toml").read_text())
    (tmp_path / "logs").mkdir()
    environment_log(tmp_path / "logs" / "environment.dat", datetime(2026, 3, 2, 12), 20.0,
                    np.random.default_rng(5), st.temperature_c, st.pressure_pa, st.humidity)
    exp = load_experiment(tmp_path / "experiment.toml")
    v, sd = known_v_T_from_table(exp.section("reference"), exp.environment_log, exp.path)
    exact = simulate_flight(load_tunnel(), None, replace(st, sphere_drag_sd=0.0), seed=5)
    assert v == pytest.approx(exact.v_T[0], rel=1e-3) and sd == pytest.approx(0.01 * v)
    drawn = simulate_flight(load_tunnel(), None, st, seed=5)
    assert drawn.v_T[0] != exact.v_T[0] and abs(drawn.v_T[0] / v - 1) < 4 * 0.01


def test_air_seed_makes_runs_share_their_tunnels_truth():
    """Runs of one campaign day (``synthesize(..., air_seed=)``, ``fbtrack synth --air-seed``)
    share the tunnel's true air mapping; everything else stays the run seed's."""
    from fbtrack.synth.experiment import draw_run

    own = draw_run("standard", 1.0, 5, simulate=False)
    day = draw_run("standard", 1.0, 5, simulate=False, air_seed=9)
    ref = draw_run("reference", 1.0, 77, simulate=False, air_seed=9)
    assert day.air == ref.air == draw_run("standard", 1.0, 9, simulate=False).air
    assert day.air != own.air
    assert day.sample == own.sample
    for cam in own.rig.names:
        np.testing.assert_array_equal(day.rig[cam].R_cam_tunnel, own.rig[cam].R_cam_tunnel)
    assert day.rng.standard_normal() == own.rng.standard_normal()


def test_oracle_poses_can_be_off_by_what_they_state(run, tmp_path):
    """``write_oracle_inputs(pose_error_seed=...)``: the oracle calibration's poses are the true
    cameras moved by a draw from the covariance it states, in the estimator's parametrisation
    (R = Exp(d_omega) R_true, t = t_true + d_t): over 60 draws of 3 cameras the normalised
    deviations have unit spread; without a seed the poses are exact; a seed repeats."""
    import shutil

    from fbtrack.geometry.rotation import rotation_vector
    from fbtrack.io.calibration import read_calibration
    from fbtrack.synth.experiment import write_oracle_inputs

    folder = tmp_path / "run"
    (folder / "truth").mkdir(parents=True)
    for name in ("rig.toml", "sync.json"):
        shutil.copy(run / "truth" / name, folder / "truth" / name)
    true = load_rig(folder / "truth" / "rig.toml").cameras
    sd = (np.deg2rad(0.2), 0.005)

    def deviations(seed):
        write_oracle_inputs(folder, sd, pose_error_seed=seed)
        cal = read_calibration(folder / "results" / "calibration.json")
        out = []
        for name, cam in cal.cameras.items():
            t0 = true[name]
            dw = rotation_vector(np.asarray(cam.R_cam_tunnel) @ np.asarray(t0.R_cam_tunnel).T)
            dt = np.asarray(cam.t_cam_tunnel) - np.asarray(t0.t_cam_tunnel)
            assert np.allclose(np.sqrt(np.diag(cal.pose_cov[name])), [sd[0]] * 3 + [sd[1]] * 3)
            out.append(np.r_[dw / sd[0], dt / sd[1]])
        return np.array(out)

    assert np.allclose(deviations(None), 0.0, atol=1e-9)
    z = np.concatenate([deviations(s) for s in range(60)])
    assert z.shape == (180, 6)
    assert 0.9 < float(z.std()) < 1.1 and abs(float(z.mean())) < 0.1
    assert np.array_equal(deviations(5), deviations(5))


@pytest.mark.parametrize("count", [0, -3, 2.5, True])
def test_a_board_photo_count_that_is_not_a_whole_positive_number_is_refused(tmp_path, count):
    from fbtrack.errors import InputError

    with pytest.raises(InputError, match="--board-images must be a whole number >= 1"):
        synthesize(tmp_path / "x", seconds=1.0, scale=0.25, progress=False, board_images=count)
    assert not (tmp_path / "x").exists()
