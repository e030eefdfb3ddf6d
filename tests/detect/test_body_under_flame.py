"""The body, not the bright blob (issue 12): a side view's centre of a flaming body from what
physics guarantees (the flame goes downstream; the body's upstream edge and its known size),
checked on frames of the twin's splat flame (an appearance the detector did not grow up beside),
and the detector's own 1-sigma of its centre (``u_sd, v_sd``)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from fbtrack.detect.filters import (
    checked_body_centre,
    flame_free_centre,
    upstream_edge_offset,
)
from fbtrack.models import load_rig, load_tunnel
from fbtrack.synth.appearance import BodyRenderer, appearance_for_preset, quaternion_matrix
from fbtrack.synth.scene import build_scene

DIMS = (0.10, 0.05, 0.03)


def test_edge_offset_is_bounded_by_the_body():
    """The centre lies downstream of the upstream edge by between the shrunk body's smallest
    and the whole body's largest half-extent (plus the stand-off)."""
    mean, sd, low, high = upstream_edge_offset(DIMS, standoff=0.0)
    diag = float(np.linalg.norm(DIMS))
    assert 0.6 * 0.5 * DIMS[2] * 0.9 < low < mean < high < 0.5 * diag
    assert 0.1 * mean < sd < 0.5 * mean
    m2, _, lo2, hi2 = upstream_edge_offset(DIMS, standoff=0.01)
    assert m2 == pytest.approx(mean + 0.005, abs=0.001) and hi2 > high
    assert upstream_edge_offset(DIMS) == upstream_edge_offset(DIMS)      # deterministic


def test_a_rounded_body_lies_nearer_its_upstream_edge_than_a_box():
    """A sphere's side view is a disc of radius r whatever its orientation: its centre lies
    r - h above the height h below which 1 % of the disc's area lies (closed form, bisection).
    ``rounded`` = 1 (the inscribed ellipsoid) gives that; a cube of side 2r (``rounded`` = 0)
    lies further (its corners reach lower); the default, shape unknown, lies between."""
    r = 0.02
    one = upstream_edge_offset((2 * r,) * 3, shrink=(1.0, 1.0), rounded=1.0)

    def below(h: float) -> float:      # the disc's area fraction below height h from its bottom
        return (r * r * np.arccos((r - h) / r) - (r - h) * np.sqrt(2 * r * h - h * h)) / (
            np.pi * r * r)

    lo, hi = 0.0, r
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if below(mid) < 0.01 else (lo, mid)
    assert one[0] == pytest.approx(r - lo, rel=0.01) and one[1] < 0.01 * r
    box = upstream_edge_offset((2 * r,) * 3, shrink=(1.0, 1.0), rounded=0.0)
    mixed = upstream_edge_offset((2 * r,) * 3, shrink=(1.0, 1.0))
    assert box[0] > one[0] + 0.1 * r
    assert mixed[0] == pytest.approx(0.5 * (box[0] + one[0]), abs=0.02 * r)
    assert mixed[1] > box[1]                   # the unknown shape widens the spread
    # The sample's default: the rounded share moves the mean by ~4 mm (half the ~9 mm gap).
    m0, m5 = (upstream_edge_offset(DIMS, rounded=x)[0] for x in (0.0, 0.5))
    assert 0.002 < m0 - m5 < 0.007


@pytest.fixture(scope="module")
def front():
    tunnel = load_tunnel()
    cam = load_rig().scaled(0.5)["front"]
    return tunnel, cam, build_scene(tunnel, cam, seed=2)


def _flaming_frame(front, seed: int, appearance: str):
    tunnel, cam, scene = front
    rng = np.random.default_rng(seed)
    q = rng.normal(size=4)
    p = np.array([0.0, 0.0, 1.0]) + rng.uniform(-0.05, 0.05, 3)
    st = {"position": p, "R": quaternion_matrix(q / np.linalg.norm(q))[0],
          "dims": np.array(DIMS), "flame": 1.0, "glow": 0.0, "phase": "flaming"}
    app = appearance_for_preset("standard", appearance)
    body = BodyRenderer(cam, tunnel, scene, app, "slab", seed=seed)
    bg = scene.background(1.0)
    frame = bg.copy()
    t = 0.1 + 0.037 * seed
    body.draw(frame, [st] * app.blur_samples, t + np.linspace(-0.006, 0.006, app.blur_samples),
              1.0, ghosts=False)
    return frame, bg, cam, p


@pytest.mark.parametrize("seed", range(6))
def test_centre_of_a_flaming_splat_body(front, seed):
    """On a splat flame (a flame body far longer and wider than the twin's), the checked centre
    is within 3 sigma of the orientation prior (3 x its sd, ~8 px here) plus 2 px (blur,
    chroma, the flame's soft base) of the body's projected centre; the blob's centroid is not."""
    import cv2

    frame, bg, cam, p = _flaming_frame(front, seed, "splat")
    diff = np.abs(frame.astype(int) - bg.astype(int)).max(axis=2) > 12
    rows, cols = np.nonzero(diff)
    pts = np.column_stack([cols, rows]).astype(float)
    truth = cam.project(p[None])[0]
    dz = 0.01
    q = cam.project(np.stack([p, p + [0, 0, dz]]))
    up = (q[1] - q[0]) / dz
    x0, y0 = int(cols.min()) - 6, int(rows.min()) - 6
    x1, y1 = int(cols.max()) + 7, int(rows.max()) + 7
    luma = cv2.cvtColor(frame[y0:y1, x0:x1], cv2.COLOR_BGR2GRAY)
    bgl = cv2.cvtColor(bg[y0:y1, x0:x1], cv2.COLOR_BGR2GRAY).astype(np.float32)
    k = float(np.hypot(*up))
    ppm2 = cam.pixels_per_metre(p) ** 2
    max_half = 0.5 * float(np.linalg.norm(DIMS)) * k
    cue, method = flame_free_centre(pts, (x0, y0), luma, bgl, frame[y0:y1, x0:x1, 0], up,
                                    max_half=max_half, min_body_pixels=0.5 * 0.05 * 0.03 * ppm2,
                                    max_body_pixels=2.0 * 0.0058 * ppm2)
    edge = upstream_edge_offset(DIMS, 0.1 * DIMS[0])
    centre, along, across = checked_body_centre(cue, method, pts, up, max_half, edge, DIMS[0])
    bound = 3.0 * edge[1] * k + 2.0
    assert np.hypot(*(centre - truth)) < bound, (method, centre - truth, bound)
    assert along >= across
    # The bright blob's centroid lies far above the body.
    assert truth[1] - pts[:, 1].mean() > 0.03 * k


@pytest.fixture(scope="module")
def detected(tmp_path_factory):
    from fbtrack.detect import detect_experiment
    from fbtrack.synth.experiment import synthesize, write_oracle_inputs

    folder = tmp_path_factory.mktemp("splat") / "S"
    # The truth's calibration (write_oracle_inputs) stands in for the boards': one photo per
    # camera instead of 15 (the videos and every other file are drawn as before).
    synthesize(folder, preset="standard", seconds=1.6, scale=0.25, seed=5, progress=False,
               appearance="splat", board_images=1)
    write_oracle_inputs(folder)
    det = pd.read_csv(detect_experiment(folder / "experiment.toml", progress=False))
    return folder, det


def test_sd_columns_exist_and_grow_while_flaming(detected):
    folder, det = detected
    assert {"u_sd", "v_sd"} <= set(det.columns)
    found = np.isfinite(det.u_raw)
    assert np.all(np.isfinite(det.loc[found, ["u_sd", "v_sd"]].to_numpy()))
    assert det.loc[found, ["u_sd", "v_sd"]].to_numpy().min() > 0
    assert det.loc[~found, ["u_sd", "v_sd"]].isna().all().all()
    for cam in ("front", "left"):
        tr = pd.read_csv(folder / "truth" / f"{cam}.csv")[["frame", "phase"]]
        m = det[(det.camera == cam) & found].merge(tr, on="frame")
        fl, gl = m[m.phase_y == "flaming"], m[m.phase_y == "glowing"]
        assert len(fl) > 5 and len(gl) > 5
        # Along the flow (v in the side views) the flaming centre is less certain than across
        # it and than a whole glowing body's (the floor: blur and noise; a body cut by a mount
        # is less certain still, in both directions).
        assert fl.v_sd.median() > 1.2 * gl.v_sd.min()
        assert fl.v_sd.median() > fl.u_sd.median()
