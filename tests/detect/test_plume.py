"""The body, not its plume (issue 12, :mod:`fbtrack.detect.plume`): what physics guarantees --
the flame, smoke and sparks go downstream; smoke is grey, glowing char red-orange -- tells the
body from the bright things it gives off. Closed forms on the helpers, then small rendered
scenes (numbers against the truth), each also run with ``plume_rules = False`` (the detector
before) to show the scene is a real test."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from detect_scenes import centre_errors, make_scene, sample_dims

from fbtrack.detect import (
    CameraTracker,
    DetectParams,
    array_frames,
    make_backend,
    visibility_map,
)
from fbtrack.detect.background import RunningBackground, build_background
from fbtrack.detect.plume import lit_smoke, plume_members, warm_core_centre, warm_pixels
from fbtrack.detect.tracker import coarse_factor_for

GLOW = (20, 50, 190)          # BGR: a glowing body, red-orange char


def run_tracker(scene, params: DetectParams, running: bool = False,
                before_step=None) -> pd.DataFrame:
    """The tracker over a scene's frames (no video codec); ``running``: with the running
    background (as ``detect_camera`` has it); ``before_step(i, tracker)``: called before the
    ``i``-th step after insertion."""
    size, small, large = sample_dims()
    frames = list(array_frames(scene.frames))
    bg, noise = build_background(iter(frames[:scene.insertion_frame]), 20, 0.1)
    cam = scene.camera
    f = coarse_factor_for(size * cam.pixels_per_metre(np.array([0, 0, 1.0])))
    be = make_backend("opencv", 20, 20, f, bg)
    tracker = CameraTracker(cam, scene.tunnel, size, small, large, params, be,
                            visibility_map(cam, scene.tunnel), noise,
                            background=RunningBackground(bg, params.background_every)
                            if running else None)
    rows = []
    for k in range(scene.insertion_frame, len(frames)):
        if before_step is not None:
            before_step(k - scene.insertion_frame, tracker)
        rows.append(tracker.step(frames[k - 1], frames[k]))
    return pd.DataFrame(rows)


def size_px(scene) -> float:
    return sample_dims()[0] * scene.camera.pixels_per_metre(np.array([0, 0, 1.0]))


# -- closed forms ----------------------------------------------------------------------------
def test_plume_members_keeps_the_upstream_one():
    up = np.array([0.0, -2.0])                     # +z is up the image (v decreasing)
    uv = np.array([[100.0, 200.0],                 # the body
                   [104.0, 150.0],                 # 50 px downstream, 4 px across: its plume
                   [100.0, 260.0],                 # upstream: not the body's plume
                   [160.0, 150.0],                 # 60 px across at 50 px: outside the cone
                   [100.0, 40.0]])                 # 160 px downstream: beyond the reach
    out = plume_members(uv, [up] * 5, half_width=5.0, reach=100.0, angle=0.3)
    # The body lies downstream of the upstream point (60 px, on axis): it is that one's plume
    # too; of the chain only the most upstream point is left.
    assert out.tolist() == [True, True, False, False, False]
    # Across the flow the cone is half_width + tan(angle) * distance: 5 + 15.5 px at 50 px.
    edge = np.array([[0.0, 0.0], [20.4, -50.0], [20.6, -50.0]])
    assert plume_members(edge, [up] * 3, 5.0, 100.0, 0.3).tolist() == [False, True, False]
    # A camera looking along the flow (no direction) has no plume line.
    assert not plume_members(uv, [None] * 5, 5.0, 100.0, 0.3).any()


def _crop():
    """A grey wall (70), a lit grey smoke disc (170) and a red-orange body rectangle beside
    it, and the blob that covers both."""
    h, w = 60, 80
    bgr = np.full((h, w, 3), 70, np.uint8)
    yy, xx = np.mgrid[:h, :w]
    disc = (xx - 45) ** 2 + (yy - 30) ** 2 <= 15 ** 2
    bgr[disc] = 170
    body = (xx >= 20) & (xx < 30) & (yy >= 25) & (yy < 31)      # centre (24.5, 27.5)
    bgr[body] = GLOW
    blob = disc | body
    wall = ~np.pad(blob, 3)[3:-3, 3:-3] & ~blob
    return bgr, blob, body, disc, wall


def test_warm_core_is_the_red_body_not_the_grey_smoke():
    bgr, blob, body, disc, wall = _crop()
    warm = warm_pixels(blob, bgr, wall)
    assert warm is not None
    assert warm[body].mean() > 0.9 and warm[disc & ~body].sum() == 0
    got = warm_core_centre(warm, (100, 200), 20, 200)
    assert got is not None
    centre, box = got
    assert np.allclose(centre, [124.5, 227.5], atol=0.6)          # the body's centroid, full px
    assert box == (120.0, 225.0, 129.0, 230.0)
    # Outside the area bounds (a speck, a flame too big to be over the body): no core.
    assert warm_core_centre(warm, (0, 0), 100, 200) is None
    assert warm_core_centre(warm, (0, 0), 1, 30) is None
    # The smoke's pixels are lit smoke; the body's are not.
    luma = bgr.mean(axis=2)
    background = np.full(luma.shape, 70.0)
    # (less the disc's pixels beside the body: chroma bleeds a pixel across 4:2:0 blocks)
    assert 0.98 * disc.sum() < lit_smoke(disc, bgr, luma, background, warm, wall) <= disc.sum()
    assert lit_smoke(body, bgr, luma, background, warm, wall) == 0
    # Too little to judge: None.
    assert warm_pixels(np.zeros_like(blob), bgr, wall) is None


# -- scenes ----------------------------------------------------------------------------------
def _bright_plume_over_dim_body(seed: int):
    """A side view: a dim glowing body rising at 0.3 m/s and drifting sideways, a bright,
    dense smoke plume above it (brighter than the body, moving with it): the global search and
    the tracker's frame difference see both."""
    n = 40
    t = np.arange(n) / 30.0
    rng = np.random.default_rng(seed)
    x0, y0 = rng.uniform(-0.1, 0.1, 2)
    path = np.c_[x0 + 0.05 * np.sin(2 * t), np.full(n, y0), 0.9 + 0.3 * t]
    return make_scene("front", n_frames=n, seed=seed, path=path, embers=False, flicker=False,
                      dark_from=0, dark_level=GLOW, smoke=0.8, smoke_level=200.0,
                      smoke_from=0.15, smoke_length=0.3)


@pytest.mark.parametrize("seed", [0, 3])
def test_search_starts_the_track_on_the_body_not_its_plume(seed):
    """Seeds where the global search sees the body and its plume as two candidates (on others
    its coarse blocks join them and the track starts on the pair, as before, moving onto the
    body within about 15 frames)."""
    scene = _bright_plume_over_dim_body(seed)
    size = size_px(scene)
    err, merged = centre_errors(run_tracker(scene, DetectParams(plume_rules=True)), scene.truth)
    assert len(err) >= 0.8 * int(merged["visible"].sum())
    assert err[0] < 0.25 * size and np.all(err < size) and np.median(err) < 0.1 * size
    # The premise: the detector before these rules starts the track on the plume.
    err0, _ = centre_errors(run_tracker(scene, DetectParams(plume_rules=False)), scene.truth)
    assert err0[0] > 1.5 * size


def test_spark_far_from_the_body_is_not_tracked():
    """Sparks shed by a flaming body rise 2-4 m/s faster than it, far beyond the search radius
    within a few frames; none is ever the detection, and no track starts on one."""
    scene = make_scene("left", n_frames=60, seed=3, embers=False, flicker=True, sparks=3.0)
    rows = run_tracker(scene, DetectParams(plume_rules=True, flame_correction=False))
    err, merged = centre_errors(rows, scene.truth)
    assert len(err) >= 0.85 * int(merged["visible"].sum())
    assert np.sum(err > 0.5 * size_px(scene)) == 0
    det = np.isfinite(merged["u_raw"].to_numpy(float))
    assert not np.any(det & ~merged["visible"].to_numpy(bool))


def test_top_view_centre_is_the_glowing_body_under_its_smoke():
    """The top view looks down the flow: a glowing body's smoke wisp rises towards the camera
    and shows as a grey glow over and beside it, far larger than the body. The centre is the
    body's warm core, stated with a tenth of the sample size; without the rule it is the
    glow's centre."""
    scene = make_scene("top", n_frames=40, seed=2, embers=False, flicker=False, dark_from=0,
                       dark_level=GLOW, smoke=0.3, smoke_level=190.0, meander=0.3)
    size = size_px(scene)
    rows = run_tracker(scene, DetectParams(plume_rules=True))
    err, merged = centre_errors(rows, scene.truth)
    assert len(err) >= 0.9 * int(merged["visible"].sum())
    assert np.median(err) < 0.1 * size and np.percentile(err, 90) < 0.3 * size
    # The rule was needed: the core's stated 1-sigma (a tenth of the sample size) above the
    # floor (0.5 px and 2 % of the size).
    cored = merged["u_sd"].to_numpy(float) > 0.07 * size
    assert cored.mean() > 0.5
    err0, _ = centre_errors(run_tracker(scene, DetectParams(plume_rules=False)), scene.truth)
    assert np.median(err0) > 3 * np.median(err) and np.median(err0) > 0.25 * size


def test_a_white_reference_body_is_not_taken_for_smoke():
    """A non-burning white body (the reference ball's look: grey, brighter than the wall) is
    as grey as lit smoke but compact: the top view keeps its centre and its sub-pixel 1-sigma."""
    scene = make_scene("top", n_frames=30, seed=2, embers=False, flicker=False, dark_from=0,
                       dark_level=(200, 200, 200))
    size = size_px(scene)
    err, merged = centre_errors(run_tracker(scene, DetectParams()), scene.truth)
    assert len(err) >= 0.9 * int(merged["visible"].sum()) and np.median(err) < 0.1 * size
    assert np.nanmax(merged["u_sd"].to_numpy(float)) < 0.05 * size


def test_top_view_states_a_wide_spread_where_smoke_hides_the_body():
    """Dense smoke right over a dark (burnt-out) body: no warm core shows; the centre is the
    glow's, and its stated 1-sigma covers the error instead of claiming a pixel."""
    scene = make_scene("top", n_frames=40, seed=5, embers=False, flicker=False, dark_from=0,
                       dark_level=(40, 40, 45), smoke=0.7, smoke_level=190.0, meander=0.3)
    size = size_px(scene)
    rows = run_tracker(scene, DetectParams(plume_rules=True))
    err, merged = centre_errors(rows, scene.truth)
    det = np.isfinite(merged["u_raw"].to_numpy(float)) & merged["visible"].to_numpy(bool)
    sd = np.hypot(merged["u_sd"], merged["v_sd"]).to_numpy(float)[det]
    assert np.median(sd) >= 0.5 * size
    assert np.mean(err <= 2.0 * sd) > 0.9
    rows0 = run_tracker(scene, DetectParams(plume_rules=False))
    sd0 = np.hypot(rows0["u_sd"], rows0["v_sd"]).to_numpy(float)
    assert np.nanmedian(sd0) < 0.1 * size                     # before: a confident wrong centre


def test_a_change_left_upstream_does_not_pull_the_side_view_centre():
    """A side view's body rising past a patch of wall that changes just below it (smoke the
    running background learnt and then lost, or kept out around the body while the wall
    changed): the background difference joins it to the body, whose upstream edge the centre
    rests on; the moving body's own edges bound it, and the track stays with the body."""
    n = 40
    t = np.arange(n) / 30.0
    path = np.c_[np.full(n, 0.05), np.zeros(n), 0.85 + 0.5 * t]
    scene = make_scene("front", n_frames=n, seed=1, path=path, embers=False, flicker=True)
    first = scene.truth.iloc[15]
    size = size_px(scene)
    # Right where the body was at frame 15, wider than it (as a smoke plume is): a patch of
    # wall that changes over 5 frames (too slowly for the frame difference).
    u0, v0 = int(first.u - 1.25 * size), int(first.v - 0.2 * size)
    patch = (12, (u0, v0, u0 + int(2.5 * size), v0 + int(0.6 * size)), 140.0, 5)
    scene = make_scene("front", n_frames=n, seed=1, path=path, embers=False, flicker=True,
                       patch=patch)
    merged = centre_errors(run_tracker(scene, DetectParams(plume_rules=True)), scene.truth)[1]
    e = np.hypot(merged["u_raw"] - merged["u_true"], merged["v_raw"] - merged["v_true"])
    e = e.to_numpy(float)
    # While the body's trailing edge still crosses the patch the centre is pulled by at most
    # a sample size; once past, it is back on the body.
    assert np.all(e[12:] < size) and np.all(e[24:] < 0.25 * size)
    m0 = centre_errors(run_tracker(scene, DetectParams(plume_rules=False)), scene.truth)[1]
    e0 = np.hypot(m0["u_raw"] - m0["u_true"], m0["v_raw"] - m0["v_true"]).to_numpy(float)
    assert np.all(e0[-5:] > 2 * size)                 # before: the track stays on the patch


def _rising_out(**kw):
    """A 70-frame front-view scene of a body rising out of the window's top, its visibility
    per frame and the last frame it is seen (asserted well inside the scene)."""
    n = 70
    t = np.arange(n) / 30.0
    path = np.c_[np.full(n, 0.05), np.zeros(n), 1.2 + 1.0 * t]
    scene = make_scene("front", n_frames=n, seed=2, path=path, embers=False, flicker=True, **kw)
    vis = scene.truth["visible"].to_numpy(bool)
    last = int(np.nonzero(vis)[0][-1])
    assert 15 < last < n - 30                                 # the premise: it leaves
    return scene, vis, last


def test_a_static_change_is_not_tracked_once_the_body_has_left():
    """The body rises out of the window's top; a patch of wall where it left keeps changing
    from the background (smoke the running background learnt, kept out around the body):
    the tracker stays on it while it can be the body, and lets it go once it has not moved
    for twice ``background_every`` frames, as no burning brand stays that still."""
    scene, vis, last = _rising_out()
    size = size_px(scene)
    r = scene.truth.iloc[last - 3]
    u0, v0 = int(r.u - 1.25 * size), int(r.v - 0.3 * size)
    patch = (last - 6, (u0, v0, u0 + int(2.5 * size), v0 + int(0.6 * size)), 140.0, 5)
    scene = _rising_out(patch=patch)[0]
    params = DetectParams(plume_rules=True)
    det = np.isfinite(run_tracker(scene, params, running=True)["u_raw"].to_numpy(float))
    assert int((det & ~vis).sum()) <= 2 * params.background_every + 2
    assert not det[-15:].any()
    det0 = np.isfinite(run_tracker(scene, DetectParams(plume_rules=False), running=True)
                       ["u_raw"].to_numpy(float))
    assert det0[~vis].all()                                    # before: tracked for good


def _tracker_with_ghost(scene, params: DetectParams, at: int, box, level: float):
    """``run_tracker`` with the running background given a dark patch ``box`` (u0, v0, u1,
    v1 px, grey ``level``) at step ``at`` after insertion: what the background holds once it
    has learnt a body that then left (its ghost); the frames themselves show the wall."""
    def paint(i, tracker):
        if i == at:
            u0, v0, u1, v1 = box
            bg = tracker.running.background.copy()
            bg[v0:v1, u0:u1] = np.uint8(level)
            tracker.running.background = bg
            tracker.backend.set_background(bg)

    return run_tracker(scene, params, running=True, before_step=paint)


def test_a_ghost_of_the_running_background_is_dropped_within_ghost_frames():
    """The body rises out of the window's top; where it was last, the running background
    holds a dark patch (it learnt the body there) while the frames show the wall: a ghost. The
    tracker takes it (it is where the body was), and drops it after ``ghost_frames`` still
    frames because its pixels show the wall as lit before insertion; with the ghost test off
    (``ghost_frames = 0``) it is held until the static rule, twice ``background_every``."""
    scene, vis, last = _rising_out()
    size = size_px(scene)
    r = scene.truth.iloc[last - 2]
    h = int(0.35 * size)
    box = (int(r.u) - h, int(r.v) - h, int(r.u) + h, int(r.v) + h)
    params = DetectParams(plume_rules=True)
    assert params.ghost_frames == 4
    det = np.isfinite(_tracker_with_ghost(scene, params, last + 1, box, 40.0)["u_raw"]
                      .to_numpy(float))
    off = DetectParams(plume_rules=True, ghost_frames=0)
    det0 = np.isfinite(_tracker_with_ghost(scene, off, last + 1, box, 40.0)["u_raw"]
                       .to_numpy(float))
    held, held0 = int((det & ~vis).sum()), int((det0 & ~vis).sum())
    assert held0 >= 2 * params.background_every - 2          # the premise: a ghost is held
    # ghost_frames still frames (the count starts on its first), and up to two frames of the
    # body leaving the image's edge (cut: not counted visible by the truth).
    assert held <= params.ghost_frames + 2
    # A still blob that does not show the wall (a patch of wall changed: smoke, haze) is
    # not a ghost: the body-shaped test above keeps the static rule's timing for it.
    assert det[vis].sum() == det0[vis].sum()


def test_plume_settings_are_validated_and_in_the_fingerprint(tmp_path):
    p = DetectParams.from_dict({"plume_rules": False, "plume_reach": 6.0})
    assert not p.plume_rules and p.plume_reach == 6.0
    assert p.fingerprint() != DetectParams().fingerprint()
    from fbtrack.errors import InputError

    for bad in ({"plume_reach": 0}, {"plume_angle": 2.0}, {"core_area": 0.5},
                {"plume_rules": 1}, {"ghost_frames": -1}, {"ghost_fraction": 1.5}):
        with pytest.raises(InputError) as exc:
            DetectParams.from_dict(bad, tmp_path / "experiment.toml")
        assert "experiment.toml" in str(exc.value)


def test_the_body_is_found_again_at_once_after_its_ghost_is_dropped():
    """The body hovers, then rises on through the window; the running background holds a dark
    patch where it hovered (it learnt it there) while the frames show the wall. The tracker,
    predicting the body where it was, holds the ghost; once it is dropped (``ghost_frames``)
    the ghost is put back to the empty tunnel in the background, and the body, which the
    ghost no longer hides from the growing search, is found again within two frames and
    tracked to within a quarter of its size. Those frames held by the ghost say so (``dropped``,
    ``ghost_back``). Without the ghost test the static rule holds the ghost for twice
    ``background_every`` frames and the body is lost meanwhile."""
    n = 60
    t = np.arange(n) / 30.0
    hover = 14
    z = np.where(np.arange(n) < hover, 1.0, 1.0 + 0.9 * (t - t[hover]))
    path = np.c_[np.full(n, 0.05), np.zeros(n), z]
    scene = make_scene("front", n_frames=n, seed=3, path=path, embers=False, flicker=True,
                       meander=0.0)
    size = size_px(scene)
    r = scene.truth.iloc[hover - 1]
    h = int(0.35 * size)
    box = (int(r.u) - h, int(r.v) - h, int(r.u) + h, int(r.v) + h)
    params = DetectParams(plume_rules=True)
    rows = _tracker_with_ghost(scene, params, hover + 1, box, 40.0)
    merged = centre_errors(rows, scene.truth)[1]
    e = merged["err"].to_numpy(float)
    # Seen, and not about to leave the window (the last frames show it cut by its top edge).
    seen = merged["visible"].to_numpy(bool)
    vis = seen & np.r_[seen[3:], np.zeros(3, bool)]
    ghost = np.nonzero(rows["dropped"].to_numpy(object) == "ghost")[0]
    assert len(ghost) == 1                                  # recognised once
    g = int(ghost[0])
    assert hover < g <= hover + 1 + params.ghost_frames + 2
    # The frames before it that held the ghost are counted back to where it began.
    assert g - int(rows["ghost_back"].iloc[g]) >= hover
    # Found again within two frames, and on the body from then on while it is seen.
    later = np.arange(len(e)) >= g + 2
    assert np.all(np.isfinite(e[later & vis])) and np.nanmax(e[later & vis]) < 0.25 * size
    off = _tracker_with_ghost(scene, DetectParams(plume_rules=True, ghost_frames=0), hover + 1,
                              box, 40.0)
    e0 = centre_errors(off, scene.truth)[1]["err"].to_numpy(float)
    lost0 = int((vis & ~(np.nan_to_num(e0, nan=1e9) < 0.25 * size))[hover:].sum())
    assert lost0 >= params.background_every                  # the premise: a real ghost


def test_the_frames_a_ghost_held_are_dropped_with_it():
    """``_drop_held_ghosts``: the row that recognised a ghost says how many frames before it
    held the same ghost; those rows become misses marked ``dropped = "ghost"``, the others are
    kept as they were, and the helper column goes."""
    from fbtrack.detect.camera_pass import _drop_held_ghosts

    frames = np.arange(10, 20)
    rows = pd.DataFrame({"camera": "left", "frame": frames, "pts": frames / 30.0,
                         "u_raw": frames * 1.0, "v_raw": frames * 2.0, "n_pixels": 50,
                         "quality": 1.0, "occluded": False, "centre_cue": "blob",
                         "dropped": [""] * 6 + ["ghost"] + [""] * 3,
                         "ghost_back": [0] * 6 + [3] + [0] * 3})
    rows.loc[6, ["u_raw", "v_raw", "n_pixels"]] = [np.nan, np.nan, 0]
    out = _drop_held_ghosts(rows, "left.mp4")
    assert "ghost_back" not in out.columns
    dropped = out["dropped"].to_numpy(object) == "ghost"
    assert list(frames[dropped]) == [13, 14, 15, 16]
    assert np.isnan(out["u_raw"].to_numpy(float)[dropped]).all()
    assert (out["n_pixels"].to_numpy(int)[dropped] == 0).all()
    assert np.array_equal(out["u_raw"].to_numpy(float)[~dropped], frames[~dropped] * 1.0)
