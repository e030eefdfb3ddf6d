"""Frame sources and the two backends: identical masks, identical detections (kornia on CPU)."""

from __future__ import annotations

import numpy as np
import pytest
from detect_scenes import make_scene, sample_dims, write_video

from fbtrack.detect import detect_camera, make_backend, probe_video, video_frames
from fbtrack.detect.backends import array_frames
from fbtrack.errors import InputError


def test_video_frames_luma_colour_and_held_frames(tmp_path):
    import av

    scene = make_scene("front", n_frames=20, seed=1, pre_frames=4)
    path = write_video(scene.frames, tmp_path / "v.mp4")
    meta = probe_video(path)
    assert meta.n_frames == 24 and meta.size == (672, 380) and meta.limited_range
    assert np.allclose(np.diff(meta.pts), 1 / 30)
    with av.open(str(path)) as c:
        ref = [(f.to_ndarray(format="gray"), f.to_ndarray(format="bgr24"))
               for f in c.decode(video=0)]
    held = list(video_frames(path))      # all frames held at once: buffers must stay valid
    assert [f.index for f in held] == list(range(24))
    roi = (100, 60, 180, 120)
    for f, (grey, bgr) in zip(held, ref, strict=True):
        # Limited-range luma maps to PyAV's full-range grey.
        expected = np.clip(np.round((f.luma.astype(float) - 16) * 255 / 219), 0, 255)
        assert np.abs(expected - grey).max() <= 1
        crop = f.bgr(roi).astype(int)
        assert crop.shape == (60, 80, 3)
        assert np.abs(crop - bgr[60:120, 100:180].astype(int)).mean() < 2.0
    sub = list(video_frames(path, start=10, stop=13))
    assert [f.index for f in sub] == [10, 11, 12]
    assert np.array_equal(sub[0].luma, held[10].luma)


def test_bad_videos_name_the_file(tmp_path):
    with pytest.raises(InputError, match="not found") as exc:
        probe_video(tmp_path / "missing.mp4")
    assert "missing.mp4" in str(exc.value)
    bad = tmp_path / "corrupt.mp4"
    bad.write_bytes(b"\x00\x01garbage" * 500)
    with pytest.raises(InputError) as exc:
        probe_video(bad)
    assert "corrupt.mp4" in str(exc.value)


def _kornia_or_skip():
    pytest.importorskip("torch")
    pytest.importorskip("kornia")


@pytest.mark.parametrize("seed", [0, 1])
def test_kornia_masks_equal_opencv(seed):
    _kornia_or_skip()
    rng = np.random.default_rng(seed)
    imgs = [rng.integers(0, 256, (64, 96, 3), dtype=np.uint8) for _ in range(7)]
    bg = rng.integers(0, 256, (64, 96), dtype=np.uint8)
    cv = make_backend("opencv", 17.2, 30.0, 4, bg)
    ko = make_backend("kornia", 17.2, 30.0, 4, bg, batch_size=3)
    a = list(cv.stream(array_frames(imgs)))
    b = list(ko.stream(array_frames(imgs)))
    for k in range(1, 7):
        roi = (4, 8, 60, 48)
        assert np.array_equal(cv.diff_roi(a[k - 1], a[k], roi), ko.diff_roi(b[k - 1], b[k], roi))
        assert np.array_equal(cv.background_roi(a[k], roi), ko.background_roi(b[k], roi))
        for x, y in zip(cv.coarse_diff(a[k - 1], a[k]), ko.coarse_diff(b[k - 1], b[k]),
                        strict=True):
            assert np.array_equal(x, y)
        assert cv.diff_roi(a[k - 1], a[k], roi).any()


@pytest.mark.parametrize("factor", [2, 4, 8])
def test_coarse_masks_on_cells_equal_the_whole_frame_there(factor):
    """The global search's block masks computed on a block region (``cells``, grown by one block
    for the dilation) equal the whole frame's inside it, and are False outside; for the frame
    difference and the background difference (whose cached block means follow the region)."""
    rng = np.random.default_rng(factor)
    h, w = 16 * factor, 24 * factor
    # Smooth blocks with moving bright squares: masks set in some blocks, not in others.
    base = rng.integers(0, 60, (h, w), dtype=np.uint8)
    imgs = []
    for _ in range(4):
        img = base.copy()
        y, x = (int(v) for v in rng.integers(0, [h - 3 * factor, w - 3 * factor]))
        img[y:y + 3 * factor, x:x + 3 * factor] = 250
        imgs.append(img)
    be = make_backend("opencv", 20.0, 30.0, factor, base)
    frames = list(be.stream(array_frames(imgs)))
    rows, cols = h // factor, w // factor
    for cells in [(3, 12, 2, 20), (0, rows, 0, cols), (1, 5, 10, cols)]:
        r0, r1, c0, c1 = cells
        inner = np.zeros((rows, cols), bool)
        inner[r0 + (r0 > 0):r1 - (r1 < rows), c0 + (c0 > 0):c1 - (c1 < cols)] = True
        for k in range(1, 4):
            whole = be.coarse_diff(frames[k - 1], frames[k])
            part = be.coarse_diff(frames[k - 1], frames[k], cells)
            whole_bg = be.coarse_background(frames[k], 1.0)
            part_bg = be.coarse_background(frames[k], 1.0, cells)
            for x, y in [*zip(whole, part, strict=True), *zip(whole_bg, part_bg, strict=True)]:
                assert y.shape == (rows, cols)
                assert np.array_equal(x[inner], y[inner])
                assert not y[~np.pad(np.ones((r1 - r0, c1 - c0), bool),
                                     ((r0, rows - r1), (c0, cols - c1)))].any()
        assert whole[0].any() and whole_bg[0].any()


def test_kornia_detections_equal_opencv(tmp_path):
    _kornia_or_skip()
    scene = make_scene("top", n_frames=40, seed=2, ghost=True)
    video = write_video(scene.frames, tmp_path / "top.mp4")
    from fbtrack.detect import DetectParams

    params = DetectParams(chunk_frames=15, batch_size=8)
    out = {}
    for name in ("opencv", "kornia"):
        out[name] = detect_camera(video, scene.camera, scene.tunnel, sample_dims(), params,
                                  scene.insertion_frame, tmp_path / name, backend=name,
                                  lit_first=0, progress=False)
    cols = ["frame", "u_raw", "v_raw", "u", "v", "xmin", "ymin", "xmax", "ymax", "n_pixels",
            "quality", "occluded"]
    assert np.isfinite(out["opencv"]["u"]).sum() > 30
    import pandas as pd

    pd.testing.assert_frame_equal(out["opencv"][cols], out["kornia"][cols])


def test_unknown_backend():
    with pytest.raises(InputError, match="unknown detection backend"):
        make_backend("cuda-magic", 20, 20, 4)
