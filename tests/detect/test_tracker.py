"""The per-camera loop on synthetic scenes (numbers against truth), its settings, resuming, and
``detect_experiment`` end to end with its bad-input errors."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pandas as pd
import pytest
from detect_scenes import centre_errors, make_scene, path_3d, sample_dims, write_video

from fbtrack.detect import (
    DETECTION_COLUMNS,
    CameraTracker,
    DetectParams,
    array_frames,
    camera_at_size,
    detect_camera,
    detect_experiment,
    make_backend,
    visibility_map,
)
from fbtrack.detect.background import build_background
from fbtrack.detect.tracker import coarse_factor_for
from fbtrack.errors import InputError
from fbtrack.models import load_rig, load_tunnel


def run_tracker(scene, params=None, predictor=None):
    size, small, large = sample_dims()
    frames = list(array_frames(scene.frames))
    bg, noise = build_background(iter(frames[:scene.insertion_frame]), 20, 0.1)
    cam = scene.camera
    f = coarse_factor_for(size * cam.pixels_per_metre(np.array([0, 0, 1.0])))
    tracker = CameraTracker(cam, scene.tunnel, size, small, large, params or DetectParams(),
                            make_backend("opencv", 20, 20, f, bg),
                            visibility_map(cam, scene.tunnel), noise, predictor=predictor)
    rows = [tracker.step(frames[k - 1], frames[k])
            for k in range(scene.insertion_frame, len(frames))]
    return pd.DataFrame(rows)


def size_px(scene):
    return sample_dims()[0] * scene.camera.pixels_per_metre(np.array([0, 0, 1.0]))


# -- settings ------------------------------------------------------------------------------------
def test_params_defaults_and_validation(tmp_path):
    p = DetectParams.from_dict({})
    assert p.threshold == 20 and p.radius_factor == 2.0 and p.chunk_frames == 300
    p = DetectParams.from_dict({"threshold": 25, "init": {"front": [100, 200.5]},
                                "reflection_cameras": ["top"], "use_background": False})
    assert p.threshold == 25 and p.init == {"front": (100.0, 200.5)} and not p.use_background
    f = tmp_path / "experiment.toml"
    for bad in ({"thresold": 20}, {"threshold": "20"}, {"threshold": 300},
                {"init": {"front": [1]}}, {"coarse_factor": 3}, {"use_background": 1},
                {"chunk_frames": 0}):
        with pytest.raises(InputError) as exc:
            DetectParams.from_dict(bad, f)
        assert str(f) in str(exc.value)
    assert DetectParams().fingerprint() == DetectParams(threads=2).fingerprint()
    assert DetectParams().fingerprint() != DetectParams(threshold=21).fingerprint()


# -- accuracy on scenes --------------------------------------------------------------------------
@pytest.mark.parametrize("name,seed", [("front", 0), ("front", 5), ("left", 1), ("left", 6),
                                       ("top", 2)])
def test_tracks_within_pixels_with_embers_and_flicker(name, seed):
    scene = make_scene(name, n_frames=70, seed=seed, embers=True, flicker=True)
    # These scenes' flame is a patch detached above the body (not anchored at it as the twin's
    # plume is), which the waist estimate of the body centre does not model: centroid here.
    err, merged = centre_errors(run_tracker(scene, DetectParams(flame_correction=False)),
                                scene.truth)
    visible = int(merged["visible"].sum())
    assert len(err) >= 0.85 * visible
    assert np.median(err) < 1.6 and np.percentile(err, 95) < 4.0
    assert np.sum(err > size_px(scene)) == 0                      # no false detections
    det = np.isfinite(merged["u_raw"].to_numpy(float))
    assert not np.any(det & ~merged["visible"].to_numpy(bool))    # none in occluded frames


def test_occlusion_behind_the_mount_and_reacquisition():
    """The sample crosses behind the front window's mount and comes back: those frames are
    marked occluded with no detection, and the track is picked up again afterwards."""
    tunnel = load_tunnel()
    n = 120
    t = np.arange(n) / 30.0
    x = 0.38 * np.sin(2 * np.pi * t / 4.0)             # out to the wall, behind the mount
    path = np.c_[x, 0.05 * np.sin(t), 1.0 + 0.05 * np.cos(t)]
    path[:, 0] = np.clip(path[:, 0], -tunnel.half_width(1.0) + 0.05,
                         tunnel.half_width(1.0) - 0.05)
    scene = make_scene("front", n_frames=n, seed=3, path=path, embers=False)
    rows = run_tracker(scene)
    err, m = centre_errors(rows, scene.truth)
    vis = m["visible"].to_numpy(bool)
    det = np.isfinite(m["u_raw"].to_numpy(float))
    assert (~vis).sum() > 20 and not np.any(det & ~vis)
    assert m.loc[~vis, "occluded"].mean() > 0.9
    # Visible again after the hidden spell: detected again within 10 frames.
    back = np.nonzero(vis[1:] & ~vis[:-1])[0] + 1
    assert len(back) >= 1
    for b in back:
        if b + 15 < n:
            assert det[b:b + 15].sum() >= 5
    assert np.median(err) < 1.6


def test_stationary_sample_is_found_from_the_background():
    path = np.tile([[0.02, 0.0, 1.0]], (40, 1))
    scene = make_scene("left", n_frames=40, seed=4, path=path, embers=False, flicker=False)
    rows = run_tracker(scene, DetectParams(search_background=True))
    err, _ = centre_errors(rows, scene.truth)
    assert len(err) >= 30 and np.median(err) < 1.5


def test_manual_initialisation_detects_from_the_first_frame():
    scene = make_scene("front", n_frames=20, seed=8)
    u0, v0 = scene.truth.iloc[0][["u", "v"]]
    rows = run_tracker(scene, DetectParams(init={"front": (u0 + 3.0, v0 - 2.0)}))
    assert np.isfinite(rows["u_raw"].iloc[0])
    auto = run_tracker(scene)
    assert np.isnan(auto["u_raw"].iloc[0])     # automatic start waits for confirmation


# -- resumable chunks ----------------------------------------------------------------------------
def test_killed_run_resumes_to_the_same_table(tmp_path):
    scene = make_scene("front", n_frames=80, seed=11)
    video = write_video(scene.frames, tmp_path / "front.mp4")
    params = DetectParams(chunk_frames=20)
    dims = sample_dims()
    full = detect_camera(video, scene.camera, scene.tunnel, dims, params, scene.insertion_frame,
                         tmp_path / "a", lit_first=0, progress=False)
    calls = {"n": 0}

    def bomb(crop, mask):
        calls["n"] += 1
        if calls["n"] == 50:
            raise KeyboardInterrupt   # as a user's Ctrl-C would, mid-chunk
        return {"mean": float(crop.mean())}

    with pytest.raises(KeyboardInterrupt):
        detect_camera(video, scene.camera, scene.tunnel, dims, params, scene.insertion_frame,
                      tmp_path / "b", lit_first=0, features=bomb, progress=False)
    done = sorted(p.name for p in (tmp_path / "b" / "front").glob("chunk_*.json"))
    assert 1 <= len(done) < 4
    resumed = detect_camera(video, scene.camera, scene.tunnel, dims, params,
                            scene.insertion_frame, tmp_path / "b", lit_first=0,
                            features=lambda c, m: {"mean": float(c.mean())}, progress=False)
    cols = ["frame", "u_raw", "v_raw", "xmin", "ymax", "n_pixels", "occluded"]
    pd.testing.assert_frame_equal(full[cols], resumed[cols])
    assert len(full) == 80 and full["frame"].tolist() == list(range(12, 92))


def test_chunks_of_other_detector_code_are_redone_not_resumed(tmp_path, monkeypatch):
    """A killed run resumed by other detector code (an upgrade, an edit: the digest of
    fbtrack/detect's source differs) redoes its finished chunks: rows of two detectors are
    never mixed in one table. The same code resumes after them."""
    import fbtrack.detect.camera_pass as cp

    scene = make_scene("front", n_frames=60, seed=11)
    video = write_video(scene.frames, tmp_path / "front.mp4")
    params, dims = DetectParams(chunk_frames=20), sample_dims()
    digest = cp.detector_code_digest()
    assert len(digest) == 16 and digest == cp.detector_code_digest()

    def killed(folder):
        calls = {"n": 0}

        def bomb(crop, mask):
            calls["n"] += 1
            if calls["n"] == 45:
                raise KeyboardInterrupt
            return {"mean": float(crop.mean())}

        with pytest.raises(KeyboardInterrupt):
            detect_camera(video, scene.camera, scene.tunnel, dims, params,
                          scene.insertion_frame, folder, lit_first=0, features=bomb,
                          progress=False)
        assert list((folder / "front").glob("chunk_*.json"))

    def resumed(folder):
        seen = {"n": 0}

        def count(crop, mask):
            seen["n"] += 1
            return {"mean": float(crop.mean())}

        table = detect_camera(video, scene.camera, scene.tunnel, dims, params,
                              scene.insertion_frame, folder, lit_first=0, features=count,
                              progress=False)
        return table, seen["n"]

    _, n_fresh = resumed(tmp_path / "fresh")          # no chunks: every frame looked at
    killed(tmp_path / "same")
    same, n_same = resumed(tmp_path / "same")
    killed(tmp_path / "other")
    monkeypatch.setattr(cp, "detector_code_digest", lambda: "0" * 16)
    other, n_other = resumed(tmp_path / "other")
    # The same code skips its finished chunks; other code redoes every frame.
    assert n_same < n_fresh and n_other == n_fresh
    pd.testing.assert_frame_equal(same[["frame", "u_raw", "v_raw"]],
                                  other[["frame", "u_raw", "v_raw"]])


# -- the experiment ------------------------------------------------------------------------------
def _experiment(tmp_path, n_frames=45, seed=0, short=None):
    folder = tmp_path / "exp"
    (folder / "videos").mkdir(parents=True)
    rng = np.random.default_rng(seed)
    path = path_3d(n_frames, 30.0, rng, load_tunnel(), amplitude=0.12)
    truths, sync = {}, {"reference": "front", "fps": 30.0, "cameras": {}}
    for k, cam in enumerate(("front", "left", "top")):
        sc = make_scene(cam, n_frames=n_frames, seed=seed + k, path=path, pre_frames=10 + k)
        frames = sc.frames[:-20] if cam == short else sc.frames
        write_video(frames, folder / "videos" / f"{cam}.mp4")
        truths[cam] = sc.truth
        sync["cameras"][cam] = {"insertion_frame": sc.insertion_frame, "n_frames": len(frames),
                                "lit_first": 0}
    (folder / "results").mkdir()
    (folder / "results" / "sync.json").write_text(json.dumps(sync))
    (folder / "experiment.toml").write_text(
        '[models]\nsample = "sample.toml"\nsample_id = "01"\n'
        '[videos]\nfront = "videos/front.mp4"\nleft = "videos/left.mp4"\n'
        'top = "videos/top.mp4"\n[detect]\nchunk_frames = 20\n'
        # The scenes' flame patch is detached above the body (see the test above).
        'flame_correction = false\n')
    from fbtrack.models import builtin_model

    shutil.copy(builtin_model("samples/messmate_table1.toml"), folder / "sample.toml")
    return folder, truths


@pytest.mark.filterwarnings("ignore:.*calibration file")
@pytest.mark.filterwarnings("ignore:.*phase")
def test_detect_experiment_writes_the_table(tmp_path):
    folder, truths = _experiment(tmp_path)
    out = detect_experiment(folder / "experiment.toml", progress=False)
    assert out == folder / "results" / "detections.csv"
    df = pd.read_csv(out)
    pq = pd.read_parquet(folder / "results" / "detections.parquet")
    assert tuple(df.columns) == DETECTION_COLUMNS and tuple(pq.columns) == DETECTION_COLUMNS
    assert not list((folder / "results").glob("*.tmp"))
    # Every detection says which cue placed it (an unlit body: no flame check, the blob).
    found = df[np.isfinite(df.u)]
    assert len(found) and set(found.centre_cue) <= {"blob", "partial", "opaque", "outline",
                                                    "waist", "edge", "mean", "core", "smoke"}
    assert df[~np.isfinite(df.u)].centre_cue.isna().all()
    for k, cam in enumerate(("front", "left", "top")):
        d = df[df.camera == cam]
        assert len(d) == 45 and d["frame"].iloc[0] == 10 + k
        # Same time for the same scene frame in every camera, from the container timestamps.
        assert np.allclose(d["time"].to_numpy(), np.arange(45) / 30.0, atol=1e-6)
        err, _ = centre_errors(d, truths[cam])
        assert len(err) > 30 and np.median(err) < 1.6
        ok = np.isfinite(d["u"])
        # Undistorted = the lens model inverted at the raw centre; boxes contain their centres.
        cam_at = camera_at_size(load_rig()[cam], (672, 380))
        q = cam_at.undistort_pixels(d.loc[ok, ["u_raw", "v_raw"]].to_numpy(float))
        assert np.allclose(q, d.loc[ok, ["u", "v"]].to_numpy(float), atol=1e-6)
        assert np.all((d.xmin[ok] <= d.u_raw[ok]) & (d.u_raw[ok] <= d.xmax[ok]))
        assert np.all((d.xmin_und[ok] <= d.u[ok]) & (d.u[ok] <= d.xmax_und[ok]))


@pytest.mark.filterwarnings("ignore:.*calibration file")
@pytest.mark.filterwarnings("ignore:.*phase")
def test_detect_experiment_bad_inputs(tmp_path):
    folder, _ = _experiment(tmp_path, n_frames=30, short="left")
    with pytest.raises(InputError, match="shorter than the others") as exc:
        detect_experiment(folder / "experiment.toml", progress=False)
    assert "left.mp4" in str(exc.value)
    assert not (folder / "results" / "detections.csv").exists()
    # A corrupt file.
    (folder / "videos" / "left.mp4").write_bytes(b"\x00not a video" * 100)
    with pytest.raises(InputError) as exc:
        detect_experiment(folder / "experiment.toml", progress=False)
    assert "left.mp4" in str(exc.value)
    # A missing file.
    (folder / "videos" / "left.mp4").unlink()
    with pytest.raises(InputError, match="not found") as exc:
        detect_experiment(folder / "experiment.toml", progress=False)
    assert "left.mp4" in str(exc.value)
    # No sync file.
    (folder / "results" / "sync.json").unlink()
    with pytest.raises(InputError, match="sync"):
        detect_experiment(folder / "experiment.toml", progress=False)
