"""Air fields: closed forms of the tunnel and log/power laws, the estimator's mapping, and the
turbulence's intensity, mean, spectrum and seed behaviour."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from fbtrack._jax import enable_x64
from fbtrack.errors import InputError
from fbtrack.models import load_tunnel
from fbtrack.transport.air import (
    KARMAN,
    BoundaryLayerWind,
    FourierTurbulence,
    LogProfile,
    PowerProfile,
    StillAir,
    TunnelAir,
    UniformAir,
    air_coefficients_from_fit,
    lagged_fan_knots,
)

enable_x64()  # before the module's arrays are made

# Compiling is most of the file's time (~12 of 16 CPU s cold, many small programmes): XLA's
# passes off took it to ~9 (conftest.py, xla_fast_compile).
pytestmark = pytest.mark.xla_fast_compile

COEF = {"fan_gain": 0.21, "fan_offset": -0.3, "core_factor": 0.97, "core_slope": 0.004}


@pytest.fixture(scope="module")
def tunnel():
    t = load_tunnel()
    return replace(t, air=replace(t.air, z_ref=0.6))  # a non-zero reference height


def test_still_and_uniform():
    x = jnp.array([0.1, -0.2, 3.0])
    assert np.all(np.asarray(StillAir()(2.0, x)) == 0.0)
    u = UniformAir([1.5, -0.5, 0.25])
    np.testing.assert_array_equal(np.asarray(u(7.0, x)), [1.5, -0.5, 0.25])
    with pytest.raises(ValueError, match="shape"):
        UniformAir([1.0, 2.0])


def test_tunnel_matches_estimator_mapping(tunnel):
    # imported here: the estimator is heavy, and only these two tests compare against it
    from fbtrack.estimate.dynamics import air_speed as estimator_air_speed

    air = TunnelAir.from_tunnel(tunnel, 0.0, None, coefficients=COEF)
    coef = jnp.array([COEF[k] for k in ("fan_gain", "fan_offset", "core_factor", "core_slope")])
    consts = jnp.array([tunnel.side_base, 2.0 * tunnel.tan_theta, tunnel.air.z_ref, 0, 0, -1.0])
    geo = replace(tunnel.air, **COEF)
    for z, fan in ((0.0, 30.0), (0.6, 52.5), (2.1, 70.0), (4.25, 95.0), (3.3, 11.0)):
        ref = float(estimator_air_speed(jnp.asarray(z), jnp.asarray(fan), coef, consts))
        assert float(air.speed(z, fan)) == pytest.approx(ref, rel=1e-12, abs=1e-12)
        assert float(air.speed(z, fan)) == pytest.approx(float(tunnel.air_speed(z, fan, geo)),
                                                         rel=1e-12)
        assert abs(ref - 0.0) > 1.0  # a real speed, not a degenerate zero


def test_tunnel_continuity_and_gradient():
    tun = load_tunnel()  # the CSIRO VWT: 0.77 -> 1.00 m over 4.25 m, k = 1
    air = TunnelAir.from_tunnel(tun, [0.0, 20.0], [40.0, 80.0],
                                coefficients={"core_factor": 1.0, "core_slope": 0.0})
    z = np.linspace(0.0, tun.length, 9)
    u = np.asarray(air.speed(jnp.asarray(z), air.fan(5.0)))  # the call's own law, vectorised
    assert float(air(5.0, jnp.array([0.0, 0.0, z[3]]))[2]) == pytest.approx(u[3], rel=1e-14)
    flux = u * np.asarray(tun.side(z)) ** 2
    np.testing.assert_allclose(flux, flux[0], rtol=1e-12)
    assert u[-1] / u[0] == pytest.approx((0.770 / 1.000) ** 2, rel=1e-9)  # 0.593 (physics.md)
    # du/dz = -4 u tan(theta) / s (physics.md 2.2), through jax.grad
    dudz = jax.grad(lambda zz: air.speed(zz, 50.0))(1.3)
    s = float(tun.side(1.3))
    assert float(dudz) == pytest.approx(-4 * float(air.speed(1.3, 50.0)) * tun.tan_theta / s,
                                        rel=1e-10)
    # the velocity is axial
    v = np.asarray(air(5.0, jnp.array([0.2, -0.1, 1.0])))
    assert v[0] == 0.0 and v[1] == 0.0 and v[2] > 0


def test_tunnel_fan_piecewise_linear(tunnel):
    air = TunnelAir.from_tunnel(tunnel, [0.0, 10.0, 12.0], [50.0, 60.0, 40.0])
    for t, f in ((-3.0, 50.0), (0.0, 50.0), (5.0, 55.0), (11.0, 50.0), (12.0, 40.0), (99.0, 40.0)):
        assert float(air.fan(t)) == pytest.approx(f, abs=1e-12)
    x = jnp.array([0.0, 0.0, 2.0])
    assert float(air(5.0, x)[2]) == pytest.approx(float(tunnel.air_speed(2.0, 55.0)), rel=1e-12)
    with pytest.raises(ValueError, match="increasing"):
        TunnelAir.from_tunnel(tunnel, [0.0, 0.0], [1.0, 2.0])
    with pytest.raises(ValueError, match="unknown coefficient"):
        TunnelAir.from_tunnel(tunnel, 50.0, coefficients={"fan_gian": 0.2})


def test_fan_log_lag_matches_estimator(tunnel):
    from fbtrack.estimate.dynamics import lagged_fan

    class Log:
        times = np.array([-2.0, 3.2, 9.75])
        settings = np.array([52.0, 57.5, 49.0])

    air = TunnelAir.from_fan_log(tunnel, Log, lag=1.5, t_end=20.0, dt=0.02)
    knots = np.asarray(air.fan_times)
    ref = lagged_fan(knots, Log.times, Log.settings, 1.5)
    np.testing.assert_allclose(np.asarray(air.fan_settings), ref, rtol=0, atol=1e-12)
    t_mid = 0.5 * (knots[:-1] + knots[1:])  # between knots: the stated linearisation bound
    err = np.abs(np.asarray(air.fan(t_mid)) - lagged_fan(t_mid, Log.times, Log.settings, 1.5))
    assert err.max() <= 0.02 ** 2 * 8.5 / (8 * 1.5 ** 2) + 1e-12
    assert err.max() > 0  # the bound is not vacuous: the lag does bend between knots
    t, f = lagged_fan_knots(Log.times, Log.settings, 0.0, t_end=12.0)
    step = np.interp([3.19, 3.2, 9.7, 9.75], t, f)
    np.testing.assert_allclose(step, [52.0, 57.5, 57.5, 49.0], atol=1e-6)


def test_air_coefficients_from_fit(tmp_path, tunnel):
    glob = {k: {"map": v, "median": v + 0.001} for k, v in COEF.items()}
    (tmp_path / "fit_summary.json").write_text(json.dumps({"model": "drag", "globals": glob}))
    got = air_coefficients_from_fit(tmp_path)
    assert got == pytest.approx({k: v + 0.001 for k, v in COEF.items()}, abs=1e-15)
    assert air_coefficients_from_fit(tmp_path, "map") == pytest.approx(COEF, abs=1e-15)
    air = TunnelAir.from_tunnel(tunnel, 50.0, coefficients=got)
    assert float(air.coef[0]) == pytest.approx(0.211)
    del glob["core_slope"]
    (tmp_path / "fit_summary.json").write_text(json.dumps({"globals": glob}))
    with pytest.raises(InputError, match="core_slope"):
        air_coefficients_from_fit(tmp_path)


def test_log_and_power_law_closed_forms():
    prof = LogProfile(friction_velocity=0.5, roughness_length=0.1, displacement=2.0)
    for z in (2.5, 5.0, 12.0, 100.0):
        assert float(prof.speed(z)) == pytest.approx(0.5 / KARMAN * math.log((z - 2.0) / 0.1),
                                                     rel=1e-12)
    assert float(prof.speed(2.05)) == 0.0 and float(prof.speed(0.0)) == 0.0
    ref = LogProfile.from_reference(8.0, 10.0, 0.03)
    assert float(ref.speed(10.0)) == pytest.approx(8.0, rel=1e-12)
    assert ref.friction_velocity == pytest.approx(KARMAN * 8.0 / math.log(10 / 0.03))
    # doubling height adds u*/kappa ln 2
    assert float(ref.speed(20.0) - ref.speed(10.0)) == pytest.approx(
        ref.friction_velocity / KARMAN * math.log(2.0), rel=1e-12)
    pw = PowerProfile(reference_speed=6.0, reference_height=10.0, exponent=1 / 7,
                      displacement=1.0)
    assert float(pw.speed(10.0)) == pytest.approx(6.0, rel=1e-12)
    assert float(pw.speed(37.0)) == pytest.approx(6.0 * 4.0 ** (1 / 7), rel=1e-12)
    assert float(pw.speed(0.5)) == 0.0
    assert np.isfinite(float(jax.grad(pw.speed)(0.5)))
    wind = BoundaryLayerWind(pw, direction=(0.0, 2.0))
    np.testing.assert_allclose(np.asarray(wind(0.0, jnp.array([3.0, 4.0, 10.0]))),
                               [0.0, 6.0, 0.0], atol=1e-12)
    with pytest.raises(ValueError, match="horizontal"):
        BoundaryLayerWind(pw, direction=(1.0, 0.0, 0.5))
    with pytest.raises(ValueError, match="roughness"):
        LogProfile(0.4, 0.0)


def _point_series(wind, z=10.0, t_end=3600.0, dt=0.5):
    t = jnp.arange(0.0, t_end, dt)
    return np.asarray(jax.jit(jax.vmap(lambda tt: wind(tt, jnp.array([2.0, -1.0, z]))))(t))


def test_turbulence_intensity_and_mean(spectrum="kaimal"):
    """Kaimal here; the von Karman draws are checked against their spectrum below (the
    intensity is the modes' sum whatever the spectrum)."""
    prof = LogProfile.from_reference(8.0, 10.0, 0.03)
    wind = BoundaryLayerWind.turbulent(prof, jax.random.PRNGKey(3), 0.15, direction=(1.0, 1.0),
                                       spectrum=spectrum)
    u = _point_series(wind)
    e = np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0)
    along, across, vert = u @ e, u @ np.array([-e[1], e[0], 0.0]), u[:, 2]
    mean = along.mean()
    assert mean == pytest.approx(8.0, rel=0.02)  # the profile's mean at 10 m
    assert abs(across.mean()) < 0.02 * 8.0 and abs(vert.mean()) < 0.02 * 8.0
    assert along.std() / mean == pytest.approx(0.15, rel=0.10)
    assert across.std() / mean == pytest.approx(0.15 * 0.8, rel=0.10)
    assert vert.std() / mean == pytest.approx(0.15 * 0.5, rel=0.10)
    # turbulence off: exactly the profile
    still = _point_series(BoundaryLayerWind(prof, (1.0, 1.0)), t_end=10.0)
    np.testing.assert_allclose(still @ e, 8.0, rtol=1e-12)


def test_turbulence_frozen_and_seeds():
    prof = LogProfile.from_reference(8.0, 10.0, 0.03)
    make = lambda k: BoundaryLayerWind.turbulent(prof, k, 0.2, n_modes=64)  # noqa: E731
    call = eqx.filter_jit(lambda w, t, x: w(t, x))  # one compiled call for every field
    w = make(jax.random.PRNGKey(0))
    x = jnp.array([1.0, 2.0, 10.0])
    tau = 3.7  # Taylor: convected at U(10 m) = U_c the fluctuation is unchanged
    a = np.asarray(call(w, 5.0, x)) / 8.0
    b = np.asarray(call(w, 5.0 + tau, x + jnp.array([8.0 * tau, 0.0, 0.0]))) / 8.0
    np.testing.assert_allclose(a - [1, 0, 0], b - [1, 0, 0], atol=1e-9)
    assert np.abs(a - [1, 0, 0]).max() > 1e-3
    # an ensemble over seeds, built inside vmap: as the same fields one by one, and at one
    # point it has the requested mean and intensity too
    keys = jax.random.split(jax.random.PRNGKey(11), 2000)
    ens = np.asarray(jax.jit(jax.vmap(lambda k: make(k)(5.0, x)))(keys))
    looped = np.stack([np.asarray(call(make(k), 5.0, x)) for k in keys[:3]])
    np.testing.assert_allclose(ens[:3], looped, rtol=1e-12)
    np.testing.assert_array_equal(np.asarray(call(make(keys[0]), 5.0, x)), looped[0])
    assert np.abs(np.diff(looped, axis=0)).min() > 0  # each seed its own field
    assert ens[:, 0].mean() == pytest.approx(8.0, rel=0.02)
    assert ens[:, 0].std() / 8.0 == pytest.approx(0.2, rel=0.10)


@pytest.mark.parametrize("spectrum", ["kaimal", "von_karman"])
def test_turbulence_frequencies_follow_spectrum(spectrum):
    """The modes' frequencies are draws from the truncated one-point spectrum: quartiles."""
    L, U, f_max = 40.0, 8.0, 5.0
    turb = FourierTurbulence.generate(jax.random.PRNGKey(5), 0.1, L, U, spectrum,
                                      n_modes=10000, f_max=f_max)
    f = np.asarray(turb.frequencies[0])
    a = L / U
    if spectrum == "kaimal":
        cdf = lambda ff: 1.0 - (1.0 + 6.0 * a * ff) ** (-2.0 / 3.0)  # noqa: E731
    else:  # x = sqrt(70.8) a f ~ |t(2/3)| / sqrt(2/3)
        nu = 2.0 / 3.0
        cdf = lambda ff: 2 * stats.t.cdf(math.sqrt(70.8) * a * ff * math.sqrt(nu), nu) - 1  # noqa: E731
    assert f.max() <= f_max
    for p in (0.25, 0.5, 0.75):
        assert cdf(np.quantile(f, p)) / cdf(f_max) == pytest.approx(p, abs=0.02)
