"""Seeking frame reader: the same frames, numbered the same, as decoding from the start."""

from __future__ import annotations

import numpy as np
import pytest
from detect_scenes import make_scene, write_video

from fbtrack.detect import probe_video, video_frames


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    scene = make_scene("front", n_frames=75, seed=3, scale=0.25, pre_frames=1)
    return write_video(scene.frames, tmp_path_factory.mktemp("seek") / "clip.mp4", gop=10)


@pytest.mark.parametrize("start,stop", [(0, 12), (1, 5), (9, 21), (10, 11), (37, 60), (64, None)])
def test_seeking_gives_the_frames_of_a_full_decode(clip, start, stop):
    meta = probe_video(clip)
    full = {f.index: (f.pts, f.luma.copy()) for f in video_frames(clip, 0, stop)}
    got = [(f.index, f.pts, f.luma.copy()) for f in video_frames(clip, start, stop, pts=meta.pts)]
    expect = [k for k in sorted(full) if k >= start]
    assert [g[0] for g in got] == expect
    for k, t, y in got:
        assert t == pytest.approx(full[k][0]) and np.array_equal(y, full[k][1])


def test_timestamps_that_do_not_match_fall_back_to_decoding(clip):
    meta = probe_video(clip)
    wrong = meta.pts + 0.013                       # not the file's timestamps
    got = [f.index for f in video_frames(clip, 20, 30, pts=wrong)]
    assert got == list(range(20, 30))


def test_the_reader_really_seeks(clip):
    """The seeking path itself (no fall-back) numbers the frames from the key frame on."""
    from fbtrack.detect.backends import _seek_frames

    meta = probe_video(clip)
    got = [f.index for f in _seek_frames(clip, 37, 45, 0, meta.pts)]
    assert got == list(range(37, 45))


def test_prefetched_frames_are_the_same_and_errors_come_through(clip):
    import threading

    from fbtrack.detect.backends import prefetched
    from fbtrack.errors import InputError

    direct = [(f.index, f.luma.copy()) for f in video_frames(clip, 5, 25)]
    ahead = [(f.index, f.luma.copy()) for f in prefetched(video_frames(clip, 5, 25), 3)]
    assert [a[0] for a in ahead] == [d[0] for d in direct]
    assert all(np.array_equal(a[1], d[1]) for a, d in zip(ahead, direct, strict=True))

    def broken():
        yield from video_frames(clip, 0, 3)
        raise InputError("video is corrupt", clip)

    got = []
    with pytest.raises(InputError, match="corrupt"):
        for f in prefetched(broken(), 2):
            got.append(f.index)
    assert got == [0, 1, 2]
    # A consumer that stops early leaves no decoding thread behind.
    gen = prefetched(video_frames(clip, 0, None), 2)
    next(gen)
    gen.close()
    assert not any(t.name == "fbtrack-decode" and t.is_alive() for t in threading.enumerate())
