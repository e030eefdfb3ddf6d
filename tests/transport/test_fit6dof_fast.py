"""The 6-DOF fit, fast: a 1 s simulated noisy path of a tumbling slab (30 points) is enough for
the face-on drag and the moment; the fit recovers all four coefficients inside their 90 %
intervals, and the two the path resolves (ca0, cm1) move out of reach of the start. The 2 s
case with tighter checks is test_fit6dof.py (slow)."""

from __future__ import annotations

import numpy as np
import pytest

from fbtrack.transport import BurnLaw, CrossFlow, RigidBody6DOF, initial_state_6dof, simulate
from fbtrack.transport.air import UniformAir
from fbtrack.transport.dynamics6dof import quaternion_from_rotvec
from fbtrack.transport.fit import FlightData, parameters_table
from fbtrack.transport.fit6dof import (
    AERO,
    NUISANCE,
    fit_6dof,
    fit_6dof_search,
    search_starts,
    uniform_orientations,
    with_aero,
)

TRUE = {"ca0": 1.17, "cn90": 0.45, "cm1": 0.30, "damping_cd": 10.0}
GUESS = {"ca0": 1.05, "cn90": 0.5, "cm1": 0.27, "damping_cd": 8.0}   # 10-20 % off
SD = 0.002        # m, position noise per axis
DT = 0.005        # s, RK4 step of the truth and the fit (a tenth of the ~0.1 s flutter)
# The file's time is compiling (two LM programmes of ~15 s against ~6 s of fitting): XLA's
# passes off took it from 43 to ~30 CPU s cold (conftest.py, xla_fast_compile).
pytestmark = pytest.mark.xla_fast_compile


@pytest.fixture(scope="module")
def case():
    m0, dims = 0.0156, (0.10, 0.06, 0.025)
    model = RigidBody6DOF(burn=BurnLaw.from_phases(m0, 0.24 * m0, 0.05 * m0, 7.0, 28.0),
                          dims0=dims, aero=CrossFlow(ca0=1.17, cn90=0.45, cm1=0.30),
                          area_ref0=dims[0] * dims[1], length_ref0=dims[0], rho=1.12,
                          damping_cd=10.0)
    air = UniformAir((0.0, 0.0, 7.0))
    y0 = initial_state_6dof([0.05, 0.0, 0.5], [0.0, 0.0, 0.0],
                            quaternion_from_rotvec([0.3, 0.0, 0.0]), [0.0, 6.0, 0.0])
    t = np.arange(0.0, 1.0, 1 / 30)
    path = np.asarray(simulate(model, y0, t, air, solver="rk4", dt=DT).position)
    noisy = path + np.random.default_rng(5).normal(0.0, SD, path.shape)
    data = FlightData.from_sd(t, noisy, SD)
    y_start = np.asarray(y0).copy()
    y_start[0:3] = noisy[0]
    y_start[10:13] += [0.3, -0.3, 0.2]
    fit = fit_6dof(data, with_aero(model, GUESS), air, y0=y_start, dt=DT)
    return fit, data, air, y_start


def test_short_path_recovers_the_coefficients(case):
    fit = case[0]
    assert bool(fit.converged)
    assert fit.names == AERO + NUISANCE and fit.n_data == 90
    # The noise's chi^2: 90 data, 16 parameters (5-95 % of chi^2_74: 55-95).
    assert 50.0 < float(fit.chi2) < 100.0
    for name in AERO:
        lo, hi = fit.interval(name, 0.90)
        assert lo <= TRUE[name] <= hi, (name, lo, fit.value(name), hi)
    # ca0 and cm1 are resolved: their intervals (about +-12 %) exclude the start.
    for name in ("ca0", "cm1"):
        lo, hi = fit.interval(name, 0.90)
        assert not lo <= GUESS[name] <= hi and (hi - lo) / TRUE[name] < 0.3, (name, lo, hi)


def test_parameters_table_is_the_fits_intervals(case):
    fit = case[0]
    par = parameters_table(fit).set_index("name")
    assert list(par.index) == list(fit.names) + ["chi2", "n_data", "converged"]
    for name in ("cm1", "rvx", "omy0"):
        lo, hi = fit.interval(name, 0.90)
        assert par.loc[name, "value"] == pytest.approx(fit.value(name))
        assert (par.loc[name, "lo"], par.loc[name, "hi"]) == pytest.approx((lo, hi))
    # A coefficient's interval is symmetric on the log scale, a nuisance one as it is.
    v, lo, hi = par.loc["cm1", ["value", "lo", "hi"]]
    assert np.log(v / lo) == pytest.approx(np.log(hi / v))
    v, lo, hi = par.loc["omy0", ["value", "lo", "hi"]]
    assert v - lo == pytest.approx(hi - v)
    assert par.loc["converged", "value"] == 1.0


def test_search_screens_the_starts_and_keeps_the_best(case):
    """fit_6dof_search on the same data from a start of random attitude spinning about body x
    and the fixture's start, keeping one: the start carried on from the prefix (0.4 s; both
    reach the same prefix optimum here, chi^2 18.27) must end at the fixture's optimum
    (screen_steps = the fit's max_steps, and unscaled as fit_6dof: the fixture's compilation;
    scaled, the search's default, it ends at the same optimum, chi^2 equal to 1e-14, but
    compiles its own ~15 s programme: the scaled search runs in test_compare_6dof.py, its
    scaling in the test below)."""
    fit, data, air, y_start = case
    wrong = search_starts(data, n_orientations=1, seed=3)
    assert len(wrong) == 3 and np.allclose(wrong[1][10:13], [6.0, 0.0, 0.0])
    found = fit_6dof_search(data, with_aero(fit.model, GUESS), air, starts=[wrong[1], y_start],
                            keep=1, screen=0.4, screen_steps=200, dt=DT, scaled=False)
    assert len(found.starts_chi2) == 1
    assert float(found.chi2) == pytest.approx(float(fit.chi2), rel=1e-6)
    assert found.value("cm1") == pytest.approx(fit.value("cm1"), rel=1e-4)


def test_uniform_orientations_are_uniform():
    q = uniform_orientations(4000, seed=1)
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0) and np.all(q[:, 0] >= 0)
    # The body z axis they rotate to is uniform on the sphere: E[n_z] = 0, E[n_z^2] = 1/3.
    nz = 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2)
    assert abs(nz.mean()) < 0.03 and abs((nz**2).mean() - 1 / 3) < 0.02


def test_pixel_data_projects_as_the_cameras_and_gates_gross_errors():
    """PixelData (the 6-DOF fit through the cameras): its projection is the cameras'
    undistorted pinhole one, and a detection 40 px off the path is dropped at the 10 px gate."""
    import pandas as pd

    from fbtrack.io.calibration import Calibration
    from fbtrack.models import load_rig
    from fbtrack.transport.fit6dof import PixelData, _Pixels
    from fbtrack.transport.integrate import enable_x64

    enable_x64()                            # as the fits do at their entry
    cal = Calibration.from_rig(load_rig())
    t = np.arange(6) / 30.0
    path = np.stack([0.01 * np.sin(5 * t), 0.02 * t, 0.5 + 0.1 * t], 1)
    rows = []
    for name, cam in cal.cameras.items():
        uv = cam.undistort_pixels(cam.project(path))
        rows += [{"camera": name, "time": tk, "u": u, "v": v}
                 for tk, (u, v) in zip(t, uv, strict=True)]
    det = pd.DataFrame(rows)
    det.loc[4, "u"] += 40.0                 # a gross error (camera 0, time 4)
    det.loc[7, ["u", "v"]] = np.nan         # nothing detected
    traj = pd.DataFrame({"time": t, "x": path[:, 0], "y": path[:, 1], "z": path[:, 2]})
    data = PixelData.from_detections(det, cal, sd_px=1.5, path=traj)
    n_cam = len(cal.cameras)
    assert len(data.uv) == 6 * n_cam - 2 and np.all(data.sd == 1.5)
    assert np.allclose(data.positions, path)
    pix = _Pixels(time_index=data.time_index, K=data.K[data.camera_index],
                  R=data.R[data.camera_index], t=data.t[data.camera_index])
    assert np.max(np.abs(np.asarray(pix.project(path)) - data.uv)) < 1e-6


def test_lm_runs_on_the_parameters_scaled_by_their_jacobian_columns(case):
    """Optimistix's LM damps with lambda I, so _solve (scaled, as the search runs it) fits
    theta / s with s the inverse column norms of the whitened residuals' Jacobian at the
    start: here the raw columns span a factor
    > 100 (log ca0 and the position against a body rate), the scaled ones are all of unit
    norm; a problem that sees nothing (every residual masked, no pull) is left unscaled."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from fbtrack.transport.fit6dof import _jacobi_scale, _residuals, _starts

    fit, data, air, y_start = case
    thetas, problems = _starts(data, with_aero(fit.model, GUESS), air, [y_start], None, AERO,
                               DT)
    theta, pb = thetas[0], problems[0]
    blind = eqx.tree_at(lambda p: p.mask, pb, jnp.zeros_like(pb.mask))

    @eqx.filter_jit   # one compilation for the three (op by op: ~90 small ones, 7 s)
    def jacobian_and_scales(theta, pb, blind):
        return (jax.jacfwd(_residuals)(theta, pb), _jacobi_scale(theta, pb),
                _jacobi_scale(theta, blind))

    jac, scale, blind_scale = map(np.asarray, jacobian_and_scales(theta, pb, blind))
    col = np.linalg.norm(jac, axis=0)
    assert col.max() / col.min() > 100.0
    assert np.allclose(np.linalg.norm(jac * scale, axis=0), 1.0, rtol=1e-10)
    assert np.array_equal(blind_scale, np.ones(len(theta)))
