"""AR(1) pixel errors (``[estimate] error_model = "ar1"``): the M-step against a long simulated
series, and fits of errors that persist from frame to frame against the truth; the structured
Jacobian of the innovations is checked against the probes in test_blocksolve.py."""

import numpy as np
import pytest

from fbtrack.errors import InputError
from fbtrack.estimate import FitSettings, fit
from fbtrack.estimate.noise import ar1_m_step
from fbtrack.estimate.simulate import calibration_about_centres
from fbtrack.estimate.simulate_throw import detections_from_rig, random_rig, thrown_flight

# Compile-bound (the second seed's two fits run in ~1 s): XLA's passes off (tests/conftest.py).
# The white ballistic fit of three cameras (T padded to 128) is then the same programme as
# test_gross_errors' ghost fit's first stages: cold CPU 47 -> 43 s alone, and the two files in
# one process with one cache 81 -> 65 s.
pytestmark = pytest.mark.xla_fast_compile


def _ar1(n, rho, sd, rng):
    e = rng.normal(0, sd, (n, 2))
    for k in range(1, n):
        e[k] = rho * e[k - 1] + np.sqrt(1 - rho ** 2) * e[k]
    return e


@pytest.mark.parametrize("rho", [0.0, 0.5, 0.85, -0.3])
def test_m_step_recovers_a_known_ar1(rho):
    """From exact moments of 20 chains of 200 errors (2 px stationary sd), the variance and
    coefficient are the maximum-likelihood ones: within sampling error of the truth."""
    rng = np.random.default_rng(1)
    F = S00 = S11 = S01 = 0.0
    n_f = n_p = 0
    for _ in range(20):
        e = _ar1(200, rho, 2.0, rng)
        F += float(np.sum(e[0] ** 2))
        n_f += 1
        S00 += float(np.sum(e[:-1] ** 2))
        S11 += float(np.sum(e[1:] ** 2))
        S01 += float(np.sum(e[1:] * e[:-1]))
        n_p += len(e) - 1
    var, r = ar1_m_step(F, n_f, S00, S11, S01, n_p)
    assert abs(r - rho) < 0.03, r
    assert abs(np.sqrt(var) / 2.0 - 1) < 0.05 + 0.1 * abs(rho), np.sqrt(var)
    # Held coefficient: the variance alone, the closed form at that coefficient.
    var0, r0 = ar1_m_step(F, n_f, S00, S11, S01, n_p, rho_fixed=0.0)
    assert r0 == 0.0 and var0 == pytest.approx((F + S11) / (2 * (n_f + n_p)))


def _throw_case(rho, seed=4):
    throw = thrown_flight(seconds=1.0, fps=120.0, seed=seed)
    cams = random_rig(throw, 3, seed=seed, names=["a", "b", "c"])
    cal = calibration_about_centres(cams, np.deg2rad(0.05), 0.002, seed)
    det = detections_from_rig(throw, cams, pixel_sd=1.5, seed=seed, pixel_rho=rho)
    return throw, cal, det


@pytest.fixture(scope="module")
def correlated_fits():
    """One thrown ball (1 s at 120 fps, 3 cameras), pixel errors AR(1) with rho 0.8 and 1.5 px,
    fitted with white and with AR(1) errors (ballistic model, any rig)."""
    throw, cal, det = _throw_case(0.8, seed=9)  # every camera sees 109-115 of 120 frames
    out = {}
    for em in ("white", "ar1"):
        out[em] = fit(det, cal, None, model="ballistic", mcmc=False, progress=False,
                      settings=FitSettings(error_model=em))
    return throw, out


def test_ar1_fit_learns_the_coefficient_and_is_preferred(correlated_fits):
    throw, fits = correlated_fits
    noise = fits["ar1"].map_info["noise"]
    assert noise["error_model"] == "ar1"
    for cam in "abc":
        assert noise["status"][f"pixel_rho_{cam}"] == "estimated"
        assert 0.6 <= noise["values"][f"pixel_rho_{cam}"] <= 0.92, noise["values"]
        # The stationary sd (true 1.5 px), not the innovations' (0.9 px).
        assert 1.1 <= noise["values"][f"pixel_sigma_{cam}"] <= 2.2, noise["values"]
    # The Laplace evidence (type-II maximum) prefers the model that is true, decisively.
    lml = {em: f.map_info["noise"]["log_marginal_best"] for em, f in fits.items()}
    assert lml["ar1"] > lml["white"] + 20, lml
    # White errors read the slow wander as precise and understate the sigmas.
    white = fits["white"].map_info["noise"]["values"]
    assert all(white[f"pixel_sigma_{c}"] < noise["values"][f"pixel_sigma_{c}"] for c in "abc")


def test_ar1_intervals_cover_where_white_ones_miss(correlated_fits):
    """Positions' 90 % intervals pooled over the axes: white errors' intervals miss most frames
    (0.29 here: the slow wander is read as motion known to a fraction of a pixel), AR(1)'s cover
    0.75 (one throw: the calibration's pose error shifts the whole path, so one seed's coverage
    is coarse; experiments/any_rig_coverage pools 200); g's interval holds the true g."""
    throw, fits = correlated_fits
    cover = {}
    for em, f in fits.items():
        tr = f.trajectory
        idx = np.searchsorted(throw.times, tr["time"].to_numpy() - 1e-9)
        hits = [(tr[f"{k}_lo90"] <= throw.position[idx, i]) & (throw.position[idx, i] <=
                                                                 tr[f"{k}_hi90"])
                for i, k in enumerate("xyz")]
        cover[em] = float(np.mean(np.concatenate([np.asarray(h) for h in hits])))
    assert 0.70 <= cover["ar1"] <= 0.99, cover
    assert cover["ar1"] > cover["white"] + 0.3, cover
    g = fits["ar1"].globals.set_index("name").loc["g"]
    assert abs(g["map"] - throw.g) < 1.645 * g["sd"] + 1e-9, (g["map"], g["sd"], throw.g)


def test_white_errors_give_a_small_coefficient():
    """Errors that are white: the AR(1) fit's coefficient stays near 0 (|rho| < 0.25) and its
    positions agree with the white fit's to a fraction of their sd."""
    throw, cal, det = _throw_case(0.0, seed=5)
    a = fit(det, cal, None, model="ballistic", mcmc=False, progress=False,
            settings=FitSettings(error_model="ar1"))
    w = fit(det, cal, None, model="ballistic", mcmc=False, progress=False)
    vals = a.map_info["noise"]["values"]
    assert all(abs(vals[f"pixel_rho_{c}"]) < 0.25 for c in "abc"), vals
    d = np.abs(a.trajectory[["x", "y", "z"]].to_numpy() - w.trajectory[["x", "y", "z"]].to_numpy())
    sd = (w.trajectory[["x_hi90", "y_hi90", "z_hi90"]].to_numpy()
          - w.trajectory[["x_lo90", "y_lo90", "z_lo90"]].to_numpy()) / 3.29
    assert np.median(d / sd) < 0.3


def test_bad_error_model_settings_are_named():
    with pytest.raises(InputError, match="error_model"):
        FitSettings(error_model="ar2")
    with pytest.raises(InputError, match="pixel_rho"):
        FitSettings(error_model="ar1", pixel_rho=1.0)
    with pytest.raises(InputError, match="mcmc_noise"):
        FitSettings(error_model="ar1", mcmc_noise=True)
