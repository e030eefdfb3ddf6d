"""CVAT for video 1.1 XML and MOT 1.1 CSV: hand-written exports and round trips."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fbtrack.errors import InputError
from fbtrack.io.annotations import (
    BoxTrack,
    read_cvat_video_xml,
    read_mot_csv,
    write_cvat_video_xml,
    write_mot_csv,
)

DATA = Path(__file__).parent / "data"

# data/cvat_video_export.xml: a "CVAT for video 1.1" export as CVAT writes it: every shape
# of the track, the in-betweens with keyframe="0" (their values are CVAT's own linear
# interpolation), outside="1" where the bark leaves the view, and the last keyframe held to
# stop_frame.
CVAT_EXPORT = (DATA / "cvat_video_export.xml").read_text()

EXPECTED_FRAMES = [0, 1, 2, 3, 4, 5, 6, 9, 10, 11]


def _check_bark(t: BoxTrack) -> None:
    assert t.camera == "left" and t.label == "bark" and t.track_id == 0
    assert t.frames.tolist() == EXPECTED_FRAMES
    assert t.outside.tolist() == [False] * 6 + [True] + [False] * 3
    assert t.keyframe.tolist() == [True, False, False, False, True, False, True, True, False,
                                   False]
    assert t.occluded.tolist() == [False] * 4 + [True] * 3 + [False] * 3
    # CVAT corners minus half a pixel: the centre of the top-left pixel is (0, 0) in fbtrack.
    np.testing.assert_allclose(t.boxes[0], [100.0, 200.0, 140.0, 230.0])
    np.testing.assert_allclose(t.boxes[2], [110.0, 205.0, 150.0, 240.0])
    np.testing.assert_allclose(t.boxes[1], [105.0, 202.5, 145.0, 235.0])
    np.testing.assert_allclose(t.centres[4], [140.0, 230.0])
    assert np.isnan(t.centres[6]).all()
    np.testing.assert_allclose(t.boxes[9], [300.0, 400.0, 330.0, 420.0])


def test_cvat_export_as_cvat_writes_it(tmp_path):
    p = tmp_path / "annotations.xml"
    p.write_text(CVAT_EXPORT)
    tracks = read_cvat_video_xml(p)
    assert [t.label for t in tracks] == ["bark", "ember"]
    _check_bark(tracks[0])
    assert tracks[1].frames.tolist() == [3, 4] and tracks[1].outside.tolist() == [False, True]
    assert [t.label for t in read_cvat_video_xml(p, labels=("bark",))] == ["bark"]
    assert read_cvat_video_xml(p, camera="front")[0].camera == "front"


def test_keyframes_alone_give_the_same_track(tmp_path):
    # What a person might write: only the keyframes. Interpolation and the hold to stop_frame
    # must recreate exactly what CVAT exported.
    lines = [ln for ln in CVAT_EXPORT.splitlines(keepends=True)]
    out, skip = [], False
    for ln in lines:
        if 'keyframe="0"' in ln:
            skip = True
            continue
        if skip:
            if "</box>" in ln:
                skip = False
            continue
        out.append(ln)
    p = tmp_path / "keys.xml"
    p.write_text("".join(out))
    _check_bark(read_cvat_video_xml(p)[0])


def test_cvat_frame_step_and_start(tmp_path):
    xml = CVAT_EXPORT.replace("<start_frame>0</start_frame>", "<start_frame>100</start_frame>")
    xml = xml.replace("<stop_frame>11</stop_frame>", "<stop_frame>122</stop_frame>")
    xml = xml.replace("<frame_filter></frame_filter>", "<frame_filter>step=2</frame_filter>")
    start = ('<track id="0" label="bark" source="manual">\n'
             '    <box frame="100" keyframe="1" outside="0" occluded="0" xtl="0.5" ytl="0.5" '
             'xbr="10.5" ybr="10.5" z_order="0"></box>\n'
             '    <box frame="104" keyframe="1" outside="1" occluded="0" xtl="4.5" ytl="0.5" '
             'xbr="14.5" ybr="10.5" z_order="0"></box>\n  </track>\n')
    head = xml[: xml.index('<track id="0"')]
    p = tmp_path / "step.xml"
    p.write_text(head + start + "</annotations>\n")
    t = read_cvat_video_xml(p)[0]
    assert t.frames.tolist() == [100, 102, 104]
    np.testing.assert_allclose(t.boxes[1], [2.0, 0.0, 12.0, 10.0])
    p.write_text(head + start.replace('frame="104"', 'frame="103"') + "</annotations>\n")
    with pytest.raises(InputError, match="frame grid"):
        read_cvat_video_xml(p)


def _random_track(rng, camera="top", n_frames=300):
    frames = np.sort(rng.choice(np.arange(5, n_frames - 10), 12, replace=False))
    xy = rng.uniform(0, 2000, (frames.size, 2))
    wh = rng.uniform(10, 80, (frames.size, 2))
    boxes = np.hstack([xy, xy + wh])
    outside = rng.random(frames.size) < 0.25
    outside[0] = False
    return BoxTrack(camera, frames, boxes, outside, "bark", rng.random(frames.size) < 0.2)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_cvat_round_trip(tmp_path, seed):
    rng = np.random.default_rng(seed)
    track = _random_track(rng)
    p = write_cvat_video_xml(tmp_path / "top.xml", [track], (2688, 1520), 300, "run top",
                             source="top.mp4")
    back = read_cvat_video_xml(p)
    assert len(back) == 1 and back[0].camera == "top"
    # The reader's dense track equals the writer's keyframes completed by CVAT's rules (the
    # writer closes the track after its last frame), to CVAT's 2-decimal precision.
    expect = track.interpolated()
    got = back[0]
    n = len(expect)
    assert got.frames[:n].tolist() == expect.frames.tolist()
    assert got.outside[:n].tolist() == expect.outside.tolist()
    assert got.occluded[:n].tolist() == expect.occluded.tolist()
    vis = ~expect.outside
    np.testing.assert_allclose(got.boxes[:n][vis], expect.boxes[vis], atol=0.0051)
    if not track.outside[-1]:
        assert got.frames[-1] == track.frames[-1] + 1 and got.outside[-1]


def test_writer_is_deterministic_with_a_fixed_dump_time(tmp_path):
    from datetime import datetime

    track = _random_track(np.random.default_rng(7))
    when = datetime(2026, 3, 2, 10, 0, 0)
    a = write_cvat_video_xml(tmp_path / "a.xml", [track], (2688, 1520), 300, "t", dumped=when)
    b = write_cvat_video_xml(tmp_path / "b.xml", [track], (2688, 1520), 300, "t", dumped=when)
    assert a.read_bytes() == b.read_bytes()


def test_writer_refuses_mixed_cameras(tmp_path):
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="several cameras"):
        write_cvat_video_xml(tmp_path / "x.xml", [_random_track(rng, "front"),
                                                  _random_track(rng, "left")],
                             (2688, 1520), 300, "x")


def test_cvat_reader_errors(tmp_path):
    p = tmp_path / "a.xml"
    with pytest.raises(InputError, match="not found"):
        read_cvat_video_xml(p)
    p.write_text("<annotations><track id='0' label='bark'>")
    with pytest.raises(InputError, match="not well-formed"):
        read_cvat_video_xml(p)
    p.write_text("<dataset/>")
    with pytest.raises(InputError, match="not a CVAT annotations file"):
        read_cvat_video_xml(p)
    p.write_text("<annotations><version>1.1</version><track id='0' label='bark'>"
                 "<box frame='1' outside='0' keyframe='1' xtl='1' ytl='1' xbr='2'/>"
                 "</track></annotations>")
    with pytest.raises(InputError, match="lacks 'ybr'"):
        read_cvat_video_xml(p)
    p.write_text("<annotations><version>1.1</version><track id='0' label='bark'>"
                 "<box frame='1' xtl='1' ytl='1' xbr='2' ybr='2'/>"
                 "<box frame='1' xtl='1' ytl='1' xbr='2' ybr='2'/></track></annotations>")
    with pytest.raises(InputError, match="two boxes on frame 1"):
        read_cvat_video_xml(p)


def test_cvat_for_images_is_read_as_keyframes(tmp_path):
    p = tmp_path / "img.xml"
    p.write_text("<annotations><version>1.1</version>"
                 "<image id='3' name='frame_000003.png' width='2688' height='1520'>"
                 "<box label='bark' occluded='1' xtl='10.5' ytl='20.5' xbr='30.5' ybr='40.5'/>"
                 "</image><image id='5' name='frame_000005.png' width='2688' height='1520'>"
                 "<box label='bark' occluded='0' xtl='12.5' ytl='22.5' xbr='32.5' ybr='42.5'/>"
                 "</image></annotations>")
    (t,) = read_cvat_video_xml(p, camera="front")
    assert t.frames.tolist() == [3, 5] and t.occluded.tolist() == [True, False]
    np.testing.assert_allclose(t.centres, [[20.0, 30.0], [22.0, 32.0]])


# MOT 1.1 gt.txt as CVAT exports it (first row is the example of CVAT's MOT page), with a gap
# in track 1 (frames 3-4) and an ignored row.
MOT_GT = """1,1,1363,569,103,241,1,1,0.86014
2,1,1365,570,103,241,1,1,0.8
3,1,1367,571,103,241,1,1,0.2
6,1,1370,580,100,240,1,1,1
2,2,50,60,10,12,1,2,1
3,2,52,60,10,12,0,2,1
"""


def test_mot_as_cvat_exports_it(tmp_path):
    gt = tmp_path / "gt" / "gt.txt"
    gt.parent.mkdir()
    gt.write_text(MOT_GT)
    (gt.parent / "labels.txt").write_text("bark\nember\n")
    tracks = read_mot_csv(gt, camera="front")
    assert [t.label for t in tracks] == ["bark", "ember"]
    bark = tracks[0]
    # 1-based MOT frames -> 0-based video frames; outside after the gap and at the end.
    assert bark.frames.tolist() == [0, 1, 2, 3, 5, 6]
    assert bark.outside.tolist() == [False, False, False, True, False, True]
    assert bark.occluded[:3].tolist() == [False, False, True]
    np.testing.assert_allclose(bark.boxes[0], [1362.5, 568.5, 1465.5, 809.5])
    np.testing.assert_allclose(bark.centres[0], [1414.0, 689.0])
    ember = tracks[1]  # the ignored row (7th column 0) is dropped
    assert ember.visible().frames.tolist() == [1]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_mot_round_trip(tmp_path, seed):
    rng = np.random.default_rng(seed)
    tracks = [_random_track(rng, "left"), _random_track(rng, "left")]
    tracks[1].label = "ember"
    p = write_mot_csv(tmp_path / "gt.txt", tracks)
    assert (tmp_path / "labels.txt").read_text().split() == ["bark", "ember"]
    back = read_mot_csv(p, camera="left")
    assert [t.label for t in back] == ["bark", "ember"]
    for orig, got in zip(tracks, back, strict=True):
        want = orig.interpolated().visible()
        have = got.visible()
        assert have.frames.tolist() == want.frames.tolist()
        np.testing.assert_allclose(have.boxes, want.boxes, rtol=0, atol=1e-9)
        assert have.occluded.tolist() == want.occluded.tolist()


def test_mot_errors(tmp_path):
    p = tmp_path / "gt.txt"
    p.write_text("1,1,10,10,5\n")
    with pytest.raises(InputError, match="line 1: 5 fields"):
        read_mot_csv(p)
    p.write_text("1,1,10,10,5,5\n0,1,10,10,5,5\n")
    with pytest.raises(InputError, match="line 2: frame 0"):
        read_mot_csv(p)
    p.write_text("1,1,10,10,5,5\n1,1,11,10,5,5\n")
    with pytest.raises(InputError, match="line 2: track 1 has two rows"):
        read_mot_csv(p)
    p.write_text("1,1,10,x,5,5\n")
    with pytest.raises(InputError, match="non-numeric"):
        read_mot_csv(p)
