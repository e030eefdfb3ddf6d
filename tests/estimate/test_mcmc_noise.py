"""emcee's inner model with the noise scales sampled: the frozen-Jacobian log posterior must
match the re-solved Laplace marginal likelihood and peak at the EM noise scales."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

from fbtrack.estimate.data import build_problem, initial_states, prepare_run
from fbtrack.estimate.laplace import laplace
from fbtrack.estimate.map import solve_map
from fbtrack.estimate.mcmc import inner_model
from fbtrack.estimate.noise import estimate_noise, log_marginal
from fbtrack.estimate.settings import FitSettings
from fbtrack.estimate.simulate import (
    calibration_with_errors,
    detections_from_flight,
    draw_air,
    simulate_flight,
)


def _problem(tunnel, rig, seed, outliers):
    """MAP and Laplace of a 10 s simulated flight at its EM noise scales."""
    flight = simulate_flight(tunnel, seconds=10.0, seed=seed, air=draw_air(tunnel.air, seed))
    det = detections_from_flight(flight, rig.cameras, seed=seed, tunnel=tunnel,
                                 outlier_fraction=outliers)
    cal = calibration_with_errors(rig.cameras, np.deg2rad(0.05), 0.001, seed)
    st = FitSettings()
    run = prepare_run(det, cal, tunnel, flight.fan_log, "drag", "r", None)
    pb, y0, _ = build_problem([run], [initial_states(run, tunnel, "drag")], tunnel, "drag", st)

    def solve(p, y):
        return solve_map(p, y, "auto", st.rtol, st.atol, st.max_steps)

    res = solve(pb, y0)
    nf = estimate_noise(pb, res.y, solve, st.noise_iterations)
    pb = nf.pb
    y = solve(pb, nf.res.y).y
    air = np.arange(pb.slices["physical"].start, pb.slices["physical"].stop)
    return pb, y, laplace(y, pb), air, solve


@pytest.fixture(scope="module")
def clean(tunnel, rig):
    return _problem(tunnel, rig, seed=3, outliers=0.0)


def test_noise_mode_reduces_to_the_air_only_posterior(clean):
    pb, y, lap, air, _ = clean
    old = inner_model(pb, y, lap, air)
    new = inner_model(pb, y, lap, air, sample_noise=True)
    E = len(new.noise.labels)
    assert [lab[0] for lab in new.noise.labels].count("pixel_sigma") == 3
    assert [lab[1] for lab in new.noise.labels if lab[0] == "process_scale"] == \
        ["lateral", "vertical", "log_vt"]
    th = np.asarray(y["glob"])[air][None] + 0.5 * np.random.default_rng(0).standard_normal((4, 4))
    lp_old = np.asarray(old.fn(jnp.asarray(th))[0])
    lp_new = np.asarray(new.fn(jnp.asarray(np.concatenate([th, np.zeros((4, E))], 1)))[0])
    # Same noise scales: the log posteriors differ by the constant -1/2 log det H only.
    diff = lp_new - lp_old
    assert np.ptp(diff) < 1e-6 * np.abs(diff).max()
    assert diff[0] == pytest.approx(-0.5 * float(old.marg.logdet), rel=1e-9)


def test_pixel_sigma_posterior_matches_the_resolved_marginal(clean):
    pb, y, lap, air, solve = clean
    new = inner_model(pb, y, lap, air, sample_noise=True)
    noise = new.noise
    E = len(noise.labels)
    g0 = np.asarray(y["glob"])[air]

    def ours(u):
        return float(new.fn(jnp.asarray(np.concatenate([g0, u])[None]))[0][0])

    def resolved(u):
        scales = noise.physical(u[None])[0]
        sig = np.asarray(pb.sigma, float).copy()
        for lab, s in zip(noise.labels, scales, strict=True):
            if lab[0] == "pixel_sigma":
                sig[lab[1], lab[2]] = s
        p2 = eqx.tree_at(lambda p: p.sigma, pb, jnp.asarray(sig))
        return log_marginal(p2, laplace(solve(p2, y).y, p2))

    base_o, base_r = ours(np.zeros(E)), resolved(np.zeros(E))
    for j, lab in enumerate(noise.labels):
        if lab[0] != "pixel_sigma":
            continue
        for u in (-3.0, 3.0):
            uv = np.zeros(E)
            uv[j] = u
            d_ours, d_res = ours(uv) - base_o, resolved(uv) - base_r
            # One unit of u is about one posterior sd: a 3-sd step costs about 9/2 nats...
            assert -6.5 < d_ours < -3.0, (lab, u, d_ours)
            # ... and the frozen-Jacobian value is the re-solved Laplace marginal's (to 10 %:
            # rows past Huber's threshold count as Gaussian here, as in the noise EM).
            assert d_ours == pytest.approx(d_res, rel=0.1, abs=0.15), (lab, u)


def test_outliers_do_not_inflate_the_sampled_pixel_sigma(tunnel, rig):
    pb, y, lap, air, _ = _problem(tunnel, rig, seed=4, outliers=0.01)
    new = inner_model(pb, y, lap, air, sample_noise=True)
    E = len(new.noise.labels)
    g0 = np.asarray(y["glob"])[air]
    for j, lab in enumerate(new.noise.labels):
        if lab[0] != "pixel_sigma":
            continue
        lp = []
        for u in (-3.0, 0.0, 3.0):
            uv = np.zeros(E)
            uv[j] = u
            lp.append(float(new.fn(jnp.asarray(np.concatenate([g0, uv])[None]))[0][0]))
        # Peaked at the EM sigma (inliers only), not pushed up by the 1 % gross outliers.
        assert lp[1] > lp[0] + 2.5 and lp[1] > lp[2] + 2.5, (lab, lp)


def test_fit_samples_the_noise_scales_on_request(tunnel, rig):
    from fbtrack.estimate import fit

    seed = 6
    flight = simulate_flight(tunnel, seconds=10.0, seed=seed, air=draw_air(tunnel.air, seed))
    det = detections_from_flight(flight, rig.cameras, seed=seed, tunnel=tunnel)
    cal = calibration_with_errors(rig.cameras, np.deg2rad(0.05), 0.001, seed)
    # One chunk of 100 steps (what the 15 s limit ran on the busy 2-core machine; a fast one
    # ran more, at ~0.2 CPU s a step): the same chain on any machine.
    res = fit(det, cal, tunnel, flight.fan_log, mcmc=True, progress=False,
              settings=FitSettings(air_level="joint", mcmc_noise=True, target_ess=50,
                                   min_steps=60, max_seconds=15, max_steps_mcmc=100))
    g = res.globals.set_index("name")
    for cam in ("front", "left", "top"):
        # The twin's pixel noise is 1 px: the sampled sigma's 90 % interval is near it.
        row = g.loc[f"pixel_sigma_{cam}"]
        assert 0.85 < row["q05"] < row["median"] < row["q95"] < 1.2, (cam, row)
    assert {"process_scale_lateral", "process_scale_vertical", "process_scale_log_vt"} <= \
        set(g.index)
    assert res.mcmc.chain.shape[2] == 4 + 6
    assert np.isfinite(res.trajectory["v_T_lo90"]).all()
