"""The decoder process gives exactly the frames of the in-process reader, stops cleanly when
closed early, reports bad files by name, and falls back to a thread for other pixel formats."""

from __future__ import annotations

import itertools
import os

import numpy as np
import pytest
from detect_scenes import make_scene, write_video

from fbtrack.detect import DetectParams, probe_video, video_frames
from fbtrack.detect.decode_process import SHM_DIR, open_frames, process_frames
from fbtrack.errors import InputError

pytestmark = pytest.mark.skipif(not SHM_DIR.is_dir(), reason="no /dev/shm: thread decoding only")
ROI = (10, 8, 70, 52)


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    scene = make_scene("front", n_frames=40, seed=4, scale=0.25, pre_frames=1)
    return write_video(scene.frames, tmp_path_factory.mktemp("dproc") / "clip.mp4", gop=10)


def _frames(it):
    return [(f.index, f.pts, f.luma.copy(), f.bgr(ROI).copy()) for f in it]


@pytest.mark.parametrize("start,stop", [(0, None), (13, 31)])
def test_process_frames_equal_the_in_process_reader(clip, start, stop):
    meta = probe_video(clip)
    want = _frames(video_frames(clip, start, stop, pts=meta.pts))
    got = _frames(process_frames(clip, start, stop, 1, meta.pts, meta.size, depth=3))
    assert [g[0] for g in got] == [w[0] for w in want] and len(got) == len(want) > 5
    for g, w in zip(got, want, strict=True):
        assert g[1] == w[1]
        assert np.array_equal(g[2], w[2]) and np.array_equal(g[3], w[3])


def test_held_frames_stay_valid_for_hold_frames(clip):
    """The tracker's pattern: the previous frame is still intact when the next one arrives."""
    meta = probe_video(clip)
    want = {f.index: f.luma.copy() for f in video_frames(clip)}
    prev = None
    for fr in process_frames(clip, 0, None, 1, meta.pts, meta.size, depth=2, hold=2):
        if prev is not None:
            assert np.array_equal(prev.luma, want[prev.index])
        prev = fr


def test_closing_early_leaves_the_server_ready_for_the_next_stream(clip):
    meta = probe_video(clip)
    for start in (0, 7, 20):
        g = process_frames(clip, start, None, 1, meta.pts, meta.size, depth=4)
        assert [f.index for f in itertools.islice(g, 3)] == [start, start + 1, start + 2]
        g.close()
    assert len(_frames(process_frames(clip, 0, 10, 1, meta.pts, meta.size))) == 10
    assert not list(SHM_DIR.glob(f"fbtrack-{os.getpid()}-*"))     # no ring left behind


def test_a_missing_file_is_named(tmp_path, clip):
    meta = probe_video(clip)
    with pytest.raises(InputError, match="nothing.mp4"):
        list(process_frames(tmp_path / "nothing.mp4", 0, None, 1, None, meta.size))
    assert len(_frames(process_frames(clip, 0, 5, 1, meta.pts, meta.size))) == 5


def test_a_full_range_video_falls_back_to_the_thread_reader(tmp_path):
    av = pytest.importorskip("av")
    path = tmp_path / "full.mp4"
    rng = np.random.default_rng(0)
    with av.open(str(path), "w") as out:
        st = out.add_stream("libx264", rate=30)
        st.width, st.height, st.pix_fmt = 64, 48, "yuvj420p"
        for _ in range(8):
            img = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
            for pkt in st.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                out.mux(pkt)
        for pkt in st.encode():
            out.mux(pkt)
    meta = probe_video(path)
    want = _frames(video_frames(path))
    got = _frames(open_frames(path, 0, None, 1, meta.pts, meta.size, 3, "process"))
    assert len(got) == len(want) == 8
    assert all(np.array_equal(g[2], w[2]) and np.array_equal(g[3], w[3])
               for g, w in zip(got, want, strict=True))


def test_the_decoder_setting_is_checked(clip):
    assert DetectParams.from_dict({"decoder": "thread"}).decoder == "thread"
    with pytest.raises(InputError, match=r"\[detect\] decoder"):
        DetectParams.from_dict({"decoder": "gpu"}, "exp.toml")
    with pytest.raises(InputError, match="unknown decoder"):
        open_frames(clip, 0, None, 1, None, (10, 10), 2, "gpu")


def test_no_room_for_the_ring_falls_back_to_the_thread_reader(clip, monkeypatch):
    """A container's small /dev/shm: the ring cannot be reserved, the frames still come."""
    import fbtrack.detect.decode_process as dp

    monkeypatch.setattr(dp, "_make_ring", lambda path, size: None)
    meta = probe_video(clip)
    want = _frames(video_frames(clip, 5, 15, pts=meta.pts))
    got = _frames(process_frames(clip, 5, 15, 1, meta.pts, meta.size))
    assert [g[0] for g in got] == [w[0] for w in want]
    assert all(np.array_equal(g[2], w[2]) for g, w in zip(got, want, strict=True))
