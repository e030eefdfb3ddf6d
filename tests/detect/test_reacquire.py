"""Re-acquisition of a dark, slow sample: the failure the twin showed (a glowing body on a dark
screen, after the flaming phase, lost and never found again) on a scene with known truth.

The sample is inserted bright (flaming) and moving, turns dark (glowing: darker than the section
behind it, by ~35 grey levels, no flame) after 15 frames, drifts slowly (~0.2 px/frame) behind the
front window's mount and comes back out. The frame difference of such a body is noise; the
detector must keep it from the running background, mark the hidden frames occluded, and find it
again when it comes back. The paper's detector (fixed background threshold, no local
re-acquisition) loses it for good, which the second half of the test checks so that the test can
fail.
"""

from __future__ import annotations

import numpy as np
import pytest
from detect_scenes import centre_errors, make_scene, sample_dims
from test_tracker import run_tracker

from fbtrack.detect import DetectParams


def _dark_slow_scene(seed: int, n: int = 120):
    t = np.arange(n) / 30.0
    # 0.4 s fast to the right (bright), then a slow excursion behind the mount (x > ~0.325 m is
    # hidden from the front camera at this height) and back to the clear.
    slow = np.clip((t - 0.4) / (t[-1] - 0.4), 0.0, 1.0)
    x = np.where(t < 0.4, 0.05 + 0.5 * t, 0.2 + 0.14 * np.sin(np.pi * slow))
    path = np.c_[x, 0.02 * np.sin(t), 1.0 + 0.03 * np.cos(t)]
    return make_scene("front", n_frames=n, seed=seed, path=path, embers=False, dark_from=15)


@pytest.mark.parametrize("seed", [0, 3])
def test_dark_slow_sample_is_reacquired_after_the_mount(seed):
    scene = _dark_slow_scene(seed)
    size = sample_dims()[0] * scene.camera.pixels_per_metre(np.array([0.2, 0.0, 1.0]))
    err, m = centre_errors(run_tracker(scene), scene.truth)
    vis = m["visible"].to_numpy(bool)
    det = np.isfinite(m["u_raw"].to_numpy(float))
    e = np.hypot(m["u_raw"] - m["u_true"], m["v_raw"] - m["v_true"]).to_numpy(float)
    assert 20 <= (~vis).sum() <= 45                       # the premise: a hidden spell
    # Dark and slow, wholly in view (x < 0.27 m: half a body clear of the mount): kept, though
    # the frame difference alone sees only noise there.
    x = scene.truth["x"].to_numpy(float)
    clear = (np.arange(len(m)) >= 15) & (x < 0.27)
    assert clear.sum() >= 25 and det[clear].mean() >= 0.9
    # Behind the mount: nothing invented, flagged occluded.
    assert not np.any(det & ~vis)
    assert m.loc[~vis, "occluded"].mean() >= 0.9
    # Out in the clear again (the last 15 frames): found again, on the body.
    assert clear[-15:].all() and det[-15:].all() and np.all(e[-15:] < 0.3 * size)
    assert np.median(err) < 0.3 * size and not np.any(err > size)
    # The paper's detector (fixed threshold 20, global search only) does not find it again.
    old = run_tracker(scene, DetectParams(background_noise_k=0, reacquire_frames=0,
                                          partial_fraction=0))
    _, mo = centre_errors(old, scene.truth)
    assert np.isfinite(mo["u_raw"].to_numpy(float))[-15:].mean() < 0.5
