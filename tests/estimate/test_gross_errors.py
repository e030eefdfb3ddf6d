"""The gross-error mixture (``[estimate] robust = "mixture"``): its loss in closed form, an
outlier's term independent of the pixel sigma (what the Cauchy loss gets wrong), the EM
M-step against a simulated mixture, and a thrown ball whose one camera tracks a ghost."""

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fbtrack._jax import enable_x64
from fbtrack.errors import InputError
from fbtrack.estimate import FitSettings, fit
from fbtrack.estimate.model import cauchy_scale, mixture_cut, mixture_scale, outlier_density
from fbtrack.estimate.noise import OUTLIER_PRIOR_B, _mixture_update, outlier_responsibility
from fbtrack.estimate.simulate import calibration_about_centres
from fbtrack.estimate.simulate_throw import detections_from_rig, random_rig, thrown_flight

# Many small fits, compile-bound: XLA's passes off (tests/conftest.py).
pytestmark = pytest.mark.xla_fast_compile

CX, CY = 672.0, 380.0  # a half-resolution camera: image area 4 cx cy px^2


def _fake_problem(sigma, pi, T=1, C=1, k=3.0):
    K = np.zeros((1, C, 3, 3))
    K[..., 0, 2], K[..., 1, 2] = CX, CY
    return SimpleNamespace(K=jnp.asarray(K), sigma=jnp.full((1, C), float(sigma)),
                           out_pi=jnp.full((1, C), float(pi)), mask=jnp.ones((T, C)),
                           run=jnp.zeros(T, int), huber_k=jnp.asarray(k))


def test_mixture_loss_in_closed_form():
    enable_x64()
    c, k = 3e-7, 3.0
    s = jnp.asarray([0.0, 1e-9, 0.5, 4.0, 20.0, 40.0, 400.0, 1e5, 1e7])
    sn = np.asarray(s)
    L = np.asarray(mixture_scale(s, c, k)) ** 2 * sn
    core = (1 + sn / k ** 2) ** (-k ** 2 / 2)
    exact = 2.0 * (np.log1p(c) - np.log(core + c))
    np.testing.assert_allclose(L[2:], exact[2:], rtol=1e-10)
    # The Cauchy loss k^2 log(1 + s / k^2) where the core dominates (up to c's share) ...
    cauchy = np.asarray(cauchy_scale(s, k)) ** 2 * sn
    np.testing.assert_allclose(L[2:5], cauchy[2:5], atol=2e-4)
    # ... quadratic near zero (s / (1 + c)), level far out: 2 log((1 + c) / c).
    assert float(mixture_scale(jnp.asarray(0.0), c, k)) == pytest.approx(1 / np.sqrt(1 + c))
    assert L[-1] == pytest.approx(2.0 * np.log((1 + c) / c), rel=1e-6)
    assert float(mixture_cut(jnp.asarray(c), k)) == pytest.approx(k ** 2 * (c ** (-2 / k ** 2)
                                                                            - 1))
    # dL/ds is the core's IRLS weight 1 / (1 + s / k^2) times the responsibility f / (f + c).
    dL = jax.vmap(jax.grad(lambda x: mixture_scale(x, c, k) ** 2 * x))(s[2:])
    want = outlier_responsibility(sn[2:], c, k) / (1 + sn[2:] / k ** 2)
    np.testing.assert_allclose(np.asarray(dL), want, rtol=1e-7, atol=1e-15)


def test_an_outliers_term_does_not_depend_on_the_pixel_sigma():
    """-log p of a detection 400 px off is -log(pi / A) at any sigma under the mixture (its loss
    plus its normaliser, as the Laplace marginal likelihood counts them); under the Cauchy loss
    the same term falls by about k^2 - 2 nats per e-fold of sigma, which pulls sigmas up."""
    enable_x64()
    pi, err, k = 0.05, 400.0, 3.0
    area = 4 * CX * CY
    out = []
    for sigma in (1.0, 2.0, 4.0):
        c = float(outlier_density(_fake_problem(sigma, pi))[0, 0])
        Z = 2 * np.pi * sigma ** 2 * k ** 2 / (k ** 2 - 2)  # the Cauchy core's normaliser
        assert c == pytest.approx(pi / (1 - pi) * Z / area)
        s = (err / sigma) ** 2
        loss = float(mixture_scale(jnp.asarray(s), c, k)) ** 2 * s / 2.0
        norm = np.log1p(-pi) - np.log(Z) + np.log1p(c)
        out.append(loss - norm)
    np.testing.assert_allclose(out, -np.log(pi / area), rtol=1e-6)
    cauchy = [float(cauchy_scale(jnp.asarray((err / sg) ** 2), k)) ** 2 * (err / sg) ** 2 / 2
              + 2 * np.log(sg) for sg in (1.0, np.e)]
    assert cauchy[0] - cauchy[1] == pytest.approx(k * k - 2.0, abs=0.05)


def test_m_step_recovers_a_simulated_mixture():
    """2000 detections, 20 % of them anywhere in the image, the rest with 2 px errors: from
    sigma 1 px and rate 0.05 the M-step's fixed point is within sampling error of the truth."""
    rng = np.random.default_rng(3)
    n, frac, sd = 2000, 0.2, 2.0
    err = rng.normal(0, sd, (n, 2))
    bad = rng.random(n) < frac
    err[bad] = rng.uniform([-CX, -CY], [CX, CY], (int(bad.sum()), 2))
    sigma, pi = 1.0, 0.05
    for _ in range(60):
        pb = _fake_problem(sigma, pi, T=n)
        e2 = (np.sum(err ** 2, axis=1) / sigma ** 2)[:, None]
        new_sigma, _, new_pi = _mixture_update(pb, e2)
        sigma, pi = float(new_sigma[0, 0]), float(new_pi[0, 0])
    assert sigma == pytest.approx(sd, rel=0.05)
    # The posterior mode under Beta(1, B): (n_out) / (n + B - 1); a few uniform draws land
    # inside the inlier core and count as inliers.
    assert pi == pytest.approx(bad.sum() / (n + OUTLIER_PRIOR_B - 1), abs=0.02)


def test_mixture_with_ar1_errors_is_refused():
    with pytest.raises(InputError, match="mixture"):
        FitSettings(robust="mixture", error_model="ar1")
    with pytest.raises(InputError, match="outlier_rate"):
        FitSettings(robust="mixture", outlier_rate=0.7)


def _ghost_case(seed=9, share=0.35):
    """A thrown ball (1 s at 60 fps, three cameras, 1.5 px white errors) whose camera ``a``
    detector, from 40 % of its frames on and for ``share`` of them, is stuck where the ball was
    then (a ghost in the difference image; 0.3 px jitter)."""
    throw = thrown_flight(seconds=1.0, fps=60.0, seed=seed)
    cams = random_rig(throw, 3, seed=seed, names=["a", "b", "c"])
    cal = calibration_about_centres(cams, np.deg2rad(0.05), 0.002, seed)
    det = detections_from_rig(throw, cams, pixel_sd=1.5, seed=seed)
    rows = det.index[(det.camera == "a") & np.isfinite(det.u_raw)]
    k0 = int(0.4 * len(rows))
    ghost = rows[k0:k0 + int(share * len(rows))]
    rng = np.random.default_rng(1)
    det.loc[ghost, "u_raw"] = det.loc[rows[k0], "u_raw"] + rng.normal(0, 0.3, len(ghost))
    det.loc[ghost, "v_raw"] = det.loc[rows[k0], "v_raw"] + rng.normal(0, 0.3, len(ghost))
    return throw, cal, det, len(ghost) / len(rows)


@pytest.mark.slow  # four starts of a fit (about a minute on an idle core); the pieces above
def test_a_ghost_track_is_set_aside_learnt_and_named():
    throw, cal, det, share = _ghost_case()
    with pytest.warns(UserWarning, match="camera a:.*disagree"):      # said, not only noted
        f = fit(det, cal, None, model="ballistic", mcmc=False, progress=False,
                settings=FitSettings(robust="mixture"))
    noise = f.map_info["noise"]
    vals, status = noise["values"], noise["status"]
    # Camera a's sigma is its real detections' (1.5 px), not inflated by the ghost; its rate
    # is the ghost's share less the first ghost frames, which are still near the ball.
    assert 1.2 <= vals["pixel_sigma_a"] <= 2.0, vals
    assert 0.5 * share <= vals["outlier_rate_a"] <= share + 0.05, (vals, share)
    assert vals["outlier_rate_b"] < 0.05 and vals["outlier_rate_c"] < 0.05, vals
    assert status["outlier_rate_a"] == "estimated"
    # The high rate started the fit again without each camera; the kept start is named.
    starts = noise["gross_error_starts"]
    assert set(starts["starts"]) == {"all cameras", "without camera a", "without camera b",
                                     "without camera c"}
    assert any("camera a:" in n and "disagree" in n for n in f.runs[0].notes)
    # The path: as a clean fit of this rig (1.4 / 4.6 / 2.4 mm RMS), g within its interval.
    run = f.runs[0]
    tr = throw.position[run.frames]
    rms = [float(np.sqrt(np.mean((run.trajectory[q].to_numpy() - tr[:, i]) ** 2))) * 1e3
           for i, q in enumerate("xyz")]
    assert max(rms) < 7.0, rms
    g = f.globals.set_index("name").loc["g"]
    assert abs(g["map"] - 9.81) < 2.5 * g["sd"] + 0.01, g


def test_a_sigma_widened_to_swallow_another_blob_is_named():
    from fbtrack.estimate.fitting import inflated_sigmas

    counts = {"front": 200, "left": 40, "top": 230}
    # soot seed 901's Cauchy fit: the front camera's sigma 240 px against 6.8 and 0.7 px
    # (their median 3.75 px).
    notes = inflated_sigmas({"front": 240.0, "left": 6.8, "top": 0.71}, counts)
    assert len(notes) == 1 and notes[0].startswith("camera front:") and "64x" in notes[0]
    # A merely noisier camera (x4), a small sigma (3 px) or too few detections: no note.
    assert inflated_sigmas({"front": 4.0, "left": 1.0, "top": 1.0}, counts) == []
    assert inflated_sigmas({"front": 3.0, "left": 0.1, "top": 0.1}, counts) == []
    assert inflated_sigmas({"front": 240.0, "left": 1.0, "top": 1.0},
                           {**counts, "front": 5}) == []


def test_a_camera_off_the_others_path_widens_the_positions_it_sees():
    """``disagreement_sd``: a camera whose detections spread 10 px about the path (1.4826 x
    the median |du|, |dv|) leaves the position unknown by 10 px over its px per m at the brand,
    on the tunnel axes in its image plane (the front camera looks along +y: x and z, not y);
    the largest over the flagged cameras; nothing without residuals. ``residual_spread`` is
    the robust spread, outliers included."""
    import pandas as pd

    from fbtrack.estimate.fitting import disagreement_sd, residual_spread
    from fbtrack.models import load_rig

    cams = load_rig().cameras
    rng = np.random.default_rng(0)
    n = 400
    resid = pd.concat([
        pd.DataFrame({"camera": "front", "du": 10.0 / 1.4826 * np.sign(rng.standard_normal(n)),
                      "dv": -10.0 / 1.4826 * np.ones(n)}),
        pd.DataFrame({"camera": "left", "du": rng.normal(0, 1, n), "dv": rng.normal(0, 1, n)})])
    assert residual_spread(resid, "front") == pytest.approx(10.0)
    assert residual_spread(resid, "left") == pytest.approx(1.0, rel=0.15)
    assert np.isnan(residual_spread(resid, "top"))
    path = np.tile([0.0, 0.0, 1.2], (50, 1))
    sd = disagreement_sd(resid, cams, path, ["front"])
    d = np.asarray(cams["front"].R_cam_tunnel)[2]
    want = 10.0 / cams["front"].pixels_per_metre(path[0]) * np.sqrt(1 - d**2)
    assert np.allclose(sd, want) and sd[1] < 0.1 * sd[0] and 0.005 < sd[0] < 0.05
    both = disagreement_sd(resid, cams, path, ["front", "left"])
    assert np.all(both >= sd) and both[1] > 0
    assert np.all(disagreement_sd(resid.iloc[:0], cams, path, ["front"]) == 0)


def test_cameras_off_the_path_are_named_against_the_others_or_their_own_stated_sd():
    """``off_path_cameras``: relative to the other cameras' spread (3x, above 3 px); and, where
    two of three views are off (the others' spread is no reference: the held-out plate's hard
    seed 901, front 36 px and top 39 px about the path against stated 1.5 and 0.8 px), against
    the camera's own stated centre sd (5x)."""
    from fbtrack.estimate.fitting import off_path_cameras

    counts = {"front": 50, "left": 50, "top": 50}
    # One camera off, the others tight: the relative rule.
    notes = off_path_cameras({"front": 12.0, "left": 1.0, "top": 1.2}, counts, set())
    assert len(notes) == 1 and notes[0].startswith("camera front:") and "other cameras" in notes[0]
    # Two of three off: the relative rule names neither (36 and 39 px against each other) ...
    spread = {"front": 36.2, "left": 8.0, "top": 38.6}
    assert off_path_cameras(spread, counts, set()) == []
    # ... their own detector's stated sds do.
    stated = {"front": 1.5, "left": 2.3, "top": 0.8}
    notes = off_path_cameras(spread, counts, set(), stated=stated)
    assert [n.split(":")[0] for n in notes] == ["camera front", "camera top"]
    assert "24x the centre sd its detector states (1.5 px)" in notes[0]
    # Left: 8.0 px is 3.5x its 2.3 px: not named. Below 3 px nothing is, whatever the ratio;
    # a camera already named, or with too few detections, is not named again.
    assert off_path_cameras({"front": 2.9, "left": 0.1, "top": 0.1}, counts, set(),
                            stated={"front": 0.1, "left": 0.1, "top": 0.1}) == []
    assert off_path_cameras(spread, counts, {"front", "top"}, stated=stated) == []
    assert off_path_cameras(spread, {**counts, "front": 5, "top": 5}, set(), stated=stated) == []
