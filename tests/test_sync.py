"""Synchronisation: dark-frame offsets, insertion, frame timing, overrides and bad input.

The test videos are made here with PyAV (H.264, 160x90, a few hundred frames) the way the twin
films: each camera starts recording at a random time before insertion and lags 0-2 frames; the
LEDs go off for 0.3-1.0 s and back on; a bright flickering blob (the sample) appears at
insertion in every view on the same scene frame. Truth is the insertion frame per camera.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from fbtrack.errors import InputError
from fbtrack.sync import (
    SyncParams,
    dark_event_from_brightness,
    estimate_offsets,
    find_dark_event,
    load_sync,
    sync_experiment,
    timestamp_segments,
)

CAMS = ("front", "left", "top")
W, H = 160, 90
TB = Fraction(1, 15360)        # 512 ticks per frame at 30 fps


def write_video(path: Path, frames: list[np.ndarray], pts: list[int] | None = None,
                fps: int = 30, faststart: bool = False, dup_packet: int | None = None) -> Path:
    """Encode BGR frames as H.264 mp4 with the given pts (ticks of 1/15360 s).

    ``dup_packet``: the packet of the frame with this pts is written twice, as a recorder that
    duplicates a frame does: the copy takes the next timestamp, later frames shift by one.
    """
    import av

    ticks = 15360 // fps
    with av.open(str(path), "w", options={"movflags": "faststart"} if faststart else {}) as c:
        s = c.add_stream("libx264", rate=fps,
                         options={"bf": "0", "preset": "ultrafast", "crf": "16", "g": "30"})
        s.width, s.height, s.pix_fmt = W, H, "yuv420p"
        s.time_base = TB
        s.codec_context.time_base = TB
        shift = 0

        def mux(packets: list) -> None:
            nonlocal shift
            for p in packets:
                original = p.pts
                p.pts += shift
                p.dts += shift
                c.mux(p)
                if dup_packet is not None and original == dup_packet:
                    q = av.Packet(bytes(p))
                    q.stream, q.time_base = s, p.time_base
                    q.pts, q.dts = p.pts + ticks, p.dts + ticks
                    shift += ticks
                    c.mux(q)

        for i, f in enumerate(frames):
            vf = av.VideoFrame.from_ndarray(f, format="bgr24")
            vf.pts = int(pts[i]) if pts is not None else i * ticks
            vf.time_base = TB
            mux(s.encode(vf))
        mux(s.encode(None))
    return path


@dataclass
class Scene:
    """Scene events in scene frames relative to insertion (frame 0 = hatch closed)."""

    off: int            # first dark scene frame (< 0)
    dark_len: int       # frames the LEDs stay off
    post: int           # scene frames recorded after insertion
    path_uv: np.ndarray  # (post, 2) blob centre per scene frame, camera-independent scale


def camera_frames(rng: np.random.Generator, scene: Scene, insertion: int, cam: int,
                  post: int) -> list[np.ndarray]:
    """Frames of one camera whose frame ``insertion`` shows scene frame 0."""
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    # A textured background (tunnel interior), a clipped LED strip, faint ambient when dark.
    bg = (60 + 50 * np.sin(xx / (9 + 3 * cam)) * np.cos(yy / 11.0)
          + rng.uniform(-15, 15, (H, W))).astype(np.float32)
    bg[:, 150:153] = 255.0
    colour = np.array([0.9, 1.0, 1.05], np.float32)
    ambient = 4.0 + 6.0 * rng.random()
    phase = rng.uniform(0, 2 * np.pi)
    # Per-camera projection of the sample's path.
    flip = (1.0, -1.0, 1.0)[cam]
    frames = []
    for k in range(insertion + post):
        s = k - insertion
        lit = not (scene.off <= s < scene.off + scene.dark_len)
        if lit:
            gain = 1.0 + 0.03 * np.sin(2 * np.pi * 0.7 * s / 30.0 + phase)   # LED flicker
            img = bg * gain
        else:
            img = np.full((H, W), ambient, np.float32)
        img = img[..., None] * colour
        if -12 <= s < 0 and cam < 2:     # the open hatch: a darker patch in the side views
            img[70:90, 10:60] *= 0.6
        if s >= 0:
            u0, v0 = scene.path_uv[s]
            u, v = 80 + flip * u0, v0
            flick = 0.75 + 0.25 * np.sin(2 * np.pi * 8.0 * s / 30.0 + cam)
            blob = np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * 3.0 ** 2)) * 230 * flick
            img = img + blob[..., None] * np.array([0.3, 0.85, 1.0], np.float32)
        img = img + rng.normal(0, 2.0, img.shape)
        frames.append(np.clip(img, 0, 255).astype(np.uint8))
    return frames


def make_experiment(root: Path, seed: int, *, fps: dict[str, int] | None = None,
                    shorten: dict[str, int] | None = None, lights_off: bool = True,
                    sync_table: str = "") -> dict[str, int]:
    """Write three videos and an experiment file; returns the true insertion frame per camera."""
    rng = np.random.default_rng(seed)
    gap = int(rng.integers(5, 40))                   # lights-on to insertion
    dark_len = int(rng.integers(9, 31))              # 0.3-1.0 s
    post = int(rng.integers(20, 40))
    t = np.arange(post)
    path_uv = np.stack([rng.uniform(-30, 30) + 10 * np.sin(t / 9.0),
                        55 - 0.6 * t + 3 * np.cos(t / 5.0)], axis=1)
    scene = Scene(off=-(gap + dark_len), dark_len=dark_len, post=post, path_uv=path_uv)
    truth = {}
    root.mkdir(parents=True, exist_ok=True)
    for i, cam in enumerate(CAMS):
        start = int(rng.integers(5, 60))              # recording starts before lights-off
        lag = int(rng.integers(0, 3))                 # on-board processing lag
        insertion = start + lag + gap + dark_len
        truth[cam] = insertion
        if not lights_off:
            scene_c = Scene(off=-10**6, dark_len=0, post=post, path_uv=path_uv)
        else:
            scene_c = scene
        n_post = post - (shorten or {}).get(cam, 0)
        frames = camera_frames(rng, scene_c, insertion, i, n_post)
        write_video(root / f"{cam}.mp4", frames, fps=(fps or {}).get(cam, 30))
    (root / "experiment.toml").write_text(
        "[experiment]\nname = \"sync-test\"\n\n[videos]\n"
        + "".join(f'{c} = "{c}.mp4"\n' for c in CAMS) + "\n" + sync_table)
    return truth


@pytest.mark.parametrize("seed", range(20))
def test_sync_recovers_true_lag_exactly(tmp_path: Path, seed: int) -> None:
    truth = make_experiment(tmp_path, seed)
    out = sync_experiment(tmp_path / "experiment.toml", progress=False)
    assert out == tmp_path / "results" / "sync.json"
    data = json.loads(out.read_text())
    ref = data["reference"]
    assert ref == "front"
    for cam in CAMS:
        c = data["cameras"][cam]
        assert c["insertion_frame"] == truth[cam], (cam, c)
        assert c["offset_frames"] == truth[cam] - truth[ref]
        assert c["offset_frames_lit"] == truth[cam] - truth[ref]
        assert c["dropped_after"] == [] and c["duplicated"] == []
    assert data["residual_frames"] == 0
    assert data["insertion_spread_frames"] <= 1
    assert data["fps"] == pytest.approx(30.0)
    sync = load_sync(out)
    for cam in CAMS:
        assert sync.frame_to_time(cam, truth[cam]) == 0.0
        assert sync.frame_to_time(cam, truth[cam] + 15) == pytest.approx(0.5)
        assert sync.time_to_frame(cam, -0.5) == truth[cam] - 15


def test_dark_event_threshold_is_relative_and_subframe() -> None:
    # Lit at 40 +- 1, dark at 30 (bright ambient): an absolute threshold would miss it.
    rng = np.random.default_rng(3)
    b = 40 + rng.normal(0, 0.5, 200)
    b[80:95] = 30 + rng.normal(0, 0.2, 15)
    b[79] = 40 - 0.25 * 10     # lights went off 3/4 through frame 79's exposure
    b[95] = 30 + 0.6 * 10      # lights on 40 % into frame 95
    lv = dark_event_from_brightness(b, min_dark_frames=3, min_drop=0.2)
    assert (lv.first_dark, lv.first_lit) == (80, 95)
    assert lv.off_subframe == pytest.approx(79.75, abs=0.15)
    assert lv.on_subframe == pytest.approx(95.4, abs=0.15)
    # A 2-frame dip is not a dark event; no drop at all is none either.
    c = 40 + rng.normal(0, 0.5, 200)
    c[50:52] = 10
    assert dark_event_from_brightness(c, min_dark_frames=3) is None
    assert dark_event_from_brightness(40 + rng.normal(0, 0.5, 200)) is None


def test_find_dark_event_on_video(tmp_path: Path) -> None:
    truth = make_experiment(tmp_path, 101)
    ev = find_dark_event(tmp_path / "left.mp4", search_seconds=10.0)
    rng = np.random.default_rng(101)
    gap, dark_len = int(rng.integers(5, 40)), int(rng.integers(9, 31))
    assert ev.first_lit == truth["left"] - gap
    assert ev.first_dark == truth["left"] - gap - dark_len
    assert ev.dark_frames == dark_len
    assert ev.pts_dark == pytest.approx(ev.first_dark / 30.0)
    events = {c: find_dark_event(tmp_path / f"{c}.mp4") for c in CAMS}
    off = estimate_offsets(events, "top")
    for c in CAMS:
        assert off.offset_frames[c] == truth[c] - truth["top"]
        assert off.offset_seconds[c] == pytest.approx((truth[c] - truth["top"]) / 30.0)
    assert off.residual_frames == 0 and off.residual_subframe < 0.3


def test_dropped_and_duplicated_frames(tmp_path: Path) -> None:
    """One camera drops a frame, repeats a timestamp and duplicates a packet (the recorder
    re-sends a frame; later frames shift by one): all flagged, and the insertion stays on the
    frame that shows the sample first."""
    truth = make_experiment(tmp_path, 7)
    rng = np.random.default_rng(70)
    frames = camera_frames(rng, _scene_for_seed(7), truth["left"], 1, 30)
    ins = truth["left"]
    drop = 3                         # frame removed (pts gap)
    dup_ts = 8                       # image repeated with a timestamp 1 tick later
    dup_pkt = ins - 3                # packet re-sent between lights-on and insertion
    out_frames, pts = [], []
    for k, f in enumerate(frames):
        if k == drop:
            continue
        out_frames.append(f)
        pts.append(k * 512)
        if k == dup_ts:
            out_frames.append(f)
            pts.append(k * 512 + 1)
    write_video(tmp_path / "left.mp4", out_frames, pts, dup_packet=dup_pkt * 512)
    out = sync_experiment(tmp_path / "experiment.toml", progress=False)
    c = json.loads(out.read_text())["cameras"]["left"]
    # Video frame 2 is followed by a two-period gap.
    assert c["dropped_after"] == [drop - 1]
    # Video indices: -1 (drop) +1 (timestamp repeat) before dup_pkt, whose copy follows it.
    assert c["duplicated"] == [dup_ts, dup_pkt + 1]
    assert c["repeated_packets"] == [dup_pkt + 1]
    # The sample first shows at video index ins - 1 + 1 + 1: the content, not the clock.
    assert c["insertion_frame"] == ins + 1
    assert c["insertion_detected"] == ins + 1
    for cam in ("front", "top"):
        assert json.loads(out.read_text())["cameras"][cam]["insertion_frame"] == truth[cam]
    sync = load_sync(out)
    assert sync.frame_to_time("left", c["insertion_frame"]) == 0.0
    # Container time keeps the gap: video frame 2 -> 3 spans two periods.
    cs = sync.cameras["left"]
    assert cs.timestamp(3) - cs.timestamp(2) == pytest.approx(2 / 30.0)


def _scene_for_seed(seed: int) -> Scene:
    rng = np.random.default_rng(seed)
    gap = int(rng.integers(5, 40))
    dark_len = int(rng.integers(9, 31))
    post = int(rng.integers(20, 40))
    t = np.arange(max(post, 40))
    path_uv = np.stack([rng.uniform(-30, 30) + 10 * np.sin(t / 9.0),
                        55 - 0.6 * t + 3 * np.cos(t / 5.0)], axis=1)
    return Scene(off=-(gap + dark_len), dark_len=dark_len, post=post, path_uv=path_uv)


def test_timestamp_segments_roundtrip() -> None:
    ts = np.arange(100) / 30.0
    ts = np.concatenate([ts[:40], ts[41:] , [ts[-1] + 1 / 30]])
    segs = timestamp_segments(ts, 1 / 30.0)
    assert segs[0] == (0, 0.0) and segs[1][0] == 40 and len(segs) == 2


# ---------------------------------------------------------------- overrides and bad input

def test_overrides_replace_the_dark_event(tmp_path: Path) -> None:
    truth = make_experiment(tmp_path / "x", 11, lights_off=False)
    with pytest.raises(InputError) as err:
        sync_experiment(tmp_path / "x" / "experiment.toml", progress=False)
    msg = str(err.value)
    assert "no lights-off dark event" in msg and "front.mp4" in msg
    assert "frames 0-" in msg and "[sync]" in msg and "dark_search_seconds" in msg
    # Manual insertion frames for every camera: no dark event needed.
    table = "[sync]\n" + "".join(f"insertion_frame.{c} = {truth[c]}\n" for c in CAMS)
    (tmp_path / "x" / "experiment.toml").write_text(
        (tmp_path / "x" / "experiment.toml").read_text() + table)
    data = json.loads(sync_experiment(tmp_path / "x" / "experiment.toml",
                                      progress=False).read_text())
    for c in CAMS:
        assert data["cameras"][c]["insertion_frame"] == truth[c]
        assert data["cameras"][c]["offset_frames"] == truth[c] - truth["front"]
    assert len(data["overrides"]) == 3
    # Offsets by hand plus the reference's insertion frame, the rest derived.
    table = (f"[sync]\ninsertion_frame.front = {truth['front']}\n"
             f"offset_frames.left = {truth['left'] - truth['front']}\n"
             f"offset_frames.top = {truth['top'] - truth['front']}\n")
    base = (tmp_path / "x" / "experiment.toml").read_text().split("[sync]")[0]
    (tmp_path / "x" / "experiment.toml").write_text(base + table)
    data = json.loads(sync_experiment(tmp_path / "x" / "experiment.toml",
                                      progress=False).read_text())
    for c in CAMS:
        assert data["cameras"][c]["insertion_frame"] == truth[c]


def test_manual_insertion_with_dark_events(tmp_path: Path) -> None:
    truth = make_experiment(tmp_path, 5, sync_table="")
    text = (tmp_path / "experiment.toml").read_text()
    (tmp_path / "experiment.toml").write_text(
        text + f"[sync]\ninsertion_frame.top = {truth['top'] + 3}\ndark_search_seconds = 8\n")
    data = json.loads(sync_experiment(tmp_path / "experiment.toml", progress=False).read_text())
    # The override moves the insertion 3 frames later in every view (same scene frame).
    for c in CAMS:
        assert data["cameras"][c]["insertion_frame"] == truth[c] + 3
        assert data["cameras"][c]["insertion_detected"] in (None, truth[c])


def test_bad_sync_table(tmp_path: Path) -> None:
    make_experiment(tmp_path, 2, sync_table="[sync]\ndark_seconds = 5\n")
    with pytest.raises(InputError, match="unknown key 'dark_seconds'"):
        sync_experiment(tmp_path / "experiment.toml", progress=False)
    with pytest.raises(InputError, match="no video for camera 'side'"):
        SyncParams.from_dict({"insertion_frame": {"side": 3}}, "x.toml", CAMS)
    with pytest.raises(InputError, match="must be an integer"):
        SyncParams.from_dict({"offset_frames": {"top": 1.5}}, "x.toml", CAMS)


def test_fps_mismatch(tmp_path: Path) -> None:
    make_experiment(tmp_path, 3, fps={"top": 25})
    with pytest.raises(InputError) as err:
        sync_experiment(tmp_path / "experiment.toml", progress=False)
    assert "top.mp4" in str(err.value) and "frame rate 25.0" in str(err.value)


def test_shorter_video(tmp_path: Path) -> None:
    make_experiment(tmp_path, 4, shorten={"left": 0})
    # Cut the left video to end well before the others (1.2 s earlier).
    import av

    frames = []
    with av.open(str(tmp_path / "left.mp4")) as c:
        for f in c.decode(video=0):
            frames.append(f.to_ndarray(format="bgr24"))
    write_video(tmp_path / "left.mp4", frames[:-36])
    with pytest.raises(InputError) as err:
        sync_experiment(tmp_path / "experiment.toml", progress=False)
    assert "left.mp4" in str(err.value) and "shorter than the others" in str(err.value)
    assert not (tmp_path / "results" / "sync.json").exists()


def test_missing_corrupt_truncated(tmp_path: Path) -> None:
    make_experiment(tmp_path, 6)
    exp = tmp_path / "experiment.toml"
    (tmp_path / "top.mp4").rename(tmp_path / "top.bak")
    with pytest.raises(InputError, match="not found") as err:
        sync_experiment(exp, progress=False)
    assert "top.mp4" in str(err.value)
    (tmp_path / "top.mp4").write_bytes(np.random.default_rng(0).bytes(4000))
    with pytest.raises(InputError, match="cannot open video") as err:
        sync_experiment(exp, progress=False)
    assert "top.mp4" in str(err.value)
    # A faststart file cut short: the header lists more frames than the file holds.
    frames = []
    import av

    (tmp_path / "top.bak").rename(tmp_path / "top.mp4")
    with av.open(str(tmp_path / "top.mp4")) as c:
        for f in c.decode(video=0):
            frames.append(f.to_ndarray(format="bgr24"))
    write_video(tmp_path / "top.mp4", frames, faststart=True)
    data = (tmp_path / "top.mp4").read_bytes()
    (tmp_path / "top.mp4").write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(InputError, match="truncated") as err:
        sync_experiment(exp, progress=False)
    assert "top.mp4" in str(err.value)
    assert not (tmp_path / "results" / "sync.json").exists()


def test_load_sync_errors(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="not found"):
        load_sync(tmp_path / "nope.json")
    (tmp_path / "s.json").write_text('{"reference": "front"}')
    with pytest.raises(InputError, match="malformed sync file"):
        load_sync(tmp_path / "s.json")


# ---------------------------------------------------------------------- the twin's videos

def test_twin_videos(tmp_path: Path, seed: int = 0) -> None:
    """On the twin's rendered videos: dark spell, offsets and insertion exactly as its truth.

    One short scene keeps the suite fast; docs/sync-and-phase.md reports ten more (standard and
    hard presets), all exact."""
    from fbtrack.synth import experiment

    # One board photo per camera instead of 15 (sync reads none; the videos are as before).
    out = experiment.synthesize(tmp_path / "twin", preset="standard", seconds=1.0,
                                scale=0.25, seed=seed, progress=False, board_images=1)
    truth = json.loads((out / "truth" / "sync.json").read_text())["cameras"]
    data = json.loads(sync_experiment(out / "experiment.toml", progress=False).read_text())
    ref = data["reference"]
    for cam, t in truth.items():
        c = data["cameras"][cam]
        assert c["dark_first"] == t["dark_first_frame"]
        assert c["lit_first"] == t["lit_first_frame"]
        assert c["insertion_frame"] == t["insertion_frame"]
        assert c["offset_frames"] == t["insertion_frame"] - truth[ref]["insertion_frame"]
        assert c["n_frames"] == t["n_frames"]
    assert data["residual_frames"] == 0
