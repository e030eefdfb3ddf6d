"""The single-view cut (``FitSettings.single_view_cut``): frames seen by one camera do not
inform the camera refinement, and every derivative of the model agrees on it."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

from fbtrack.estimate import FitSettings
from fbtrack.estimate.blocksolve import apply_transpose
from fbtrack.estimate.data import (
    build_problem,
    initial_states,
    prepare_run,
    single_view_weights,
)
from fbtrack.estimate.jacobian import direct_local_jacobians, direct_normal
from fbtrack.estimate.laplace import normal_blocks
from fbtrack.estimate.map import solve_map
from fbtrack.estimate.model import residuals
from fbtrack.estimate.simulate import (
    calibration_with_errors,
    detections_from_flight,
    simulate_flight,
)

from .conftest import assert_structured_matches

# Small solves and one Jacobian probe, compile-bound (seed 11's two solves run in 0.2 s once
# seed 3 compiled them): XLA's passes off (tests/conftest.py), cold CPU 26 -> 18 s.
pytestmark = pytest.mark.xla_fast_compile

SECONDS = 3.0
ALONE = (1.0, 2.0)  # s: only the top camera sees the brand, its detections biased
BIAS = 25.0  # px on u


def _problem(tunnel, rig, seed, cut, drop=False, pad=128, seconds=SECONDS, alone=ALONE):
    """A 3 s flight whose frames in ``alone`` (s) are seen by the top camera only, with a +25 px
    bias there (``drop``: those frames have no detection at all)."""
    flight = simulate_flight(tunnel, seconds=seconds, seed=seed)
    det = detections_from_flight(flight, rig.cameras, seed=seed, tunnel=None, gap_seconds=0.0,
                                 dropout=0.0, outlier_fraction=0.0)
    alone = (det["time"] >= alone[0]) & (det["time"] < alone[1])
    hide = alone & ((det["camera"] != "top") | drop)
    for col in ("u", "v", "u_raw", "v_raw"):
        det.loc[hide, col] = np.nan
    biased = alone & (det["camera"] == "top")
    det.loc[biased, "u_raw"] += BIAS
    cal = calibration_with_errors(rig.cameras, np.deg2rad(0.05), 0.002, seed)
    run = prepare_run(det, cal, tunnel, flight.fan_log, "drag")
    pb, y0, _ = build_problem([run], [initial_states(run, tunnel, "drag")], tunnel, "drag",
                              FitSettings(pad_multiple=pad, single_view_cut=True,
                                          centre_offset="off"))
    if not cut:  # same shapes and pytree (no recompilation), every frame informing the cameras
        pb = eqx.tree_at(lambda p: p.cam_w, pb, jnp.ones_like(pb.cam_w))
    return pb, y0


def test_single_view_weights():
    mask = np.array([[1, 1, 0], [0, 0, 1], [0, 0, 0], [1, 1, 1]])
    np.testing.assert_array_equal(single_view_weights(mask), [1, 0, 0, 1])


@pytest.mark.parametrize("seed", [3, 11])
def test_biased_single_view_frames_barely_move_the_cameras(tunnel, rig, seed):
    """The joint model (no cut, the default): a second of single-view detections biased by
    25 px moves the refined cameras < 0.5 prior sd from where the multi-view frames alone put
    them (measured 0.14 and 0.24). The stop-gradient cut is *not* asserted to do so: it runs
    away (19 prior sd on these seeds, see experiments/hard_preset_walls/README.md)."""
    out = {}
    for label, drop in (("joint", False), ("drop", True)):
        pb, y0 = _problem(tunnel, rig, seed, cut=False, drop=drop)
        res = solve_map(pb, y0, "auto")
        assert np.isfinite(res.cost)
        out[label] = np.asarray(res.y["glob"][pb.slices["cameras"]])  # prior-sd units
    dev = np.max(np.abs(out["joint"] - out["drop"]))
    assert dev < 0.5, dev


def test_cut_jacobians_equal_the_probes(tunnel, rig):
    """With the cut, the structured Jacobian and normal equations equal the generic probes of
    the stop-gradient model, the camera columns of single-view frames are exactly zero, and the
    residual values are those of the uncut model (the cut changes derivatives only). The block
    solve itself is checked against dense algebra in test_blocksolve."""
    pb, y0 = _problem(tunnel, rig, 5, True, pad=8, seconds=1.0, alone=(0.4, 0.7))
    assert 0 < float(jnp.sum(pb.cam_w)) < float(jnp.sum(jnp.asarray(pb.mask).sum(1) > 0))
    rng = np.random.default_rng(1)
    y = {"traj": y0["traj"] + 1e-3 * rng.standard_normal(y0["traj"].shape),
         "glob": jnp.asarray(0.5 * rng.standard_normal(y0["glob"].shape))}
    pb1 = eqx.tree_at(lambda p: p.cam_w, pb, jnp.ones_like(pb.cam_w))

    @eqx.filter_jit
    def both(y, pb, pb1):
        return (normal_blocks(y, pb), direct_local_jacobians(y, pb)[1], direct_normal(y, pb),
                residuals(y, pb1))

    (blocks, r, lj), lj2, (_, b3, _, bg), r1 = both(y, pb, pb1)
    assert_structured_matches(lj, lj2, blocks, b3)
    _, gg = apply_transpose(lj, r)
    np.testing.assert_allclose(bg, gg, rtol=1e-10, atol=1e-12 * float(jnp.max(jnp.abs(gg))))
    k = sorted(r).index("obs")
    Jg_obs = np.asarray(lj2.parts[k][1])  # (T, 2C, G)
    alone = np.asarray(pb.cam_w) == 0
    assert np.all(Jg_obs[alone] == 0) and np.any(Jg_obs[~alone] != 0)
    for key in r:
        np.testing.assert_allclose(np.asarray(r[key]), np.asarray(r1[key]), rtol=1e-12, atol=1e-14)
