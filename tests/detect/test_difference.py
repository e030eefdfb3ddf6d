"""The paper's frame difference and threshold, on luma, grey and block means."""

from __future__ import annotations

import numpy as np
import pytest

from fbtrack.detect.difference import (
    LIMITED_RANGE_SPAN,
    block_mean,
    coarse_difference_mask,
    difference_mask,
    frame_difference,
    luma_threshold,
    threshold_mask,
)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_difference_and_threshold_match_numpy(seed):
    rng = np.random.default_rng(seed)
    a = rng.integers(0, 256, (37, 53), dtype=np.uint8)
    b = rng.integers(0, 256, (37, 53), dtype=np.uint8)
    expected = np.abs(a.astype(int) - b.astype(int))
    assert np.array_equal(frame_difference(a, b), expected.astype(np.uint8))
    assert np.array_equal(threshold_mask(frame_difference(a, b), 20), expected > 20)
    assert np.array_equal(difference_mask(a, b, 20), expected > 20)


def test_luma_threshold_is_the_grey_threshold_on_limited_range():
    # grey = (Y - 16) * 255 / 219 on limited-range luma: the masks agree for every level pair.
    y = np.arange(16, 236)
    ya, yb = np.meshgrid(y, y)
    grey_mask = np.abs((ya - yb) * 255.0 / 219.0) > 20
    luma_mask = np.abs(ya - yb) > luma_threshold(20, limited_range=True)
    assert np.array_equal(grey_mask, luma_mask)
    assert luma_threshold(20, limited_range=False) == 20
    assert luma_threshold(255, True) == pytest.approx(219.0 * LIMITED_RANGE_SPAN * 255 / 219)


def test_luma_threshold_matches_decoded_grey(tmp_path):
    """On a real H.264 file the Y-plane mask equals PyAV's full-range grey mask (up to rounding)."""
    import av

    from fbtrack.detect.backends import video_frames

    rng = np.random.default_rng(3)
    path = tmp_path / "v.mp4"
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=30)
        s.width, s.height, s.pix_fmt = 64, 48, "yuv420p"
        s.options = {"crf": "0", "preset": "veryfast"}
        for _ in range(4):
            img = np.repeat(np.repeat(rng.integers(0, 256, (6, 8, 1), dtype=np.uint8), 8, 0),
                            8, 1).repeat(3, 2)
            for pkt in s.encode(av.VideoFrame.from_ndarray(img, format="bgr24")):
                c.mux(pkt)
        for pkt in s.encode():
            c.mux(pkt)
    greys = []
    with av.open(str(path)) as c:
        greys = [f.to_ndarray(format="gray").astype(int) for f in c.decode(video=0)]
    frames = list(video_frames(path))
    agree = []
    for k in range(1, len(frames)):
        luma = np.abs(frames[k].luma.astype(int) - frames[k - 1].luma.astype(int)) > \
            luma_threshold(20, True)
        grey = np.abs(greys[k] - greys[k - 1]) > 20
        agree.append(np.mean(luma == grey))
    assert min(agree) > 0.98


@pytest.mark.parametrize("factor", [2, 4, 8, 16])
def test_block_mean_is_exact(factor):
    """Exact block means, with or without reused work arrays (a dict kept between calls, here
    reused across two images and a change of size)."""
    rng = np.random.default_rng(factor)
    work: dict = {}
    for shape in [(50, 70), (50, 70), (81, 66)]:
        img = rng.integers(0, 256, shape, dtype=np.uint8)
        h, w = (shape[0] // factor) * factor, (shape[1] // factor) * factor
        expected = img[:h, :w].reshape(h // factor, factor, w // factor, factor).astype(
            np.float64).mean(axis=(1, 3))
        assert np.array_equal(block_mean(img, factor).astype(np.float64), expected)
        assert np.array_equal(block_mean(img, factor, work).astype(np.float64), expected)


def test_coarse_mask_finds_a_moving_square_not_single_pixel_noise():
    a = np.full((64, 96), 30, np.uint8)
    b = a.copy()
    a[16:32, 16:32] = 200          # square at its old place
    b[16:32, 24:40] = 200          # moved by 8 px
    b[50, 80] = 255                # a single hot pixel: averaged away by the 4x4 blocks
    mask = coarse_difference_mask(a, b, 4, 20)
    assert mask.shape == (16, 24)
    assert mask[4:8, 4:6].all() and mask[4:8, 8:10].all()   # trailing and leading edges
    assert not mask[4:8, 6:8].any()                          # the overlap did not change
    assert not mask[12, 20]
