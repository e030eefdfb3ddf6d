"""Calibration refinement on the twin: a camera 1 deg / 10 mm off comes back within 0.1 deg and
2 mm when the data carry that information; a well calibrated camera is not moved beyond its
prior (experiments/calibration_refinement has the full study).

The information on a camera's centre grows with the number of frames over the pixel variance
(:mod:`fbtrack.estimate.poseinfo`). The configuration that reaches 2 mm on the twin -- a day's
~4 x 100 s runs sharing the rig, the other cameras calibrated to 0.01 deg / 0.25 mm -- is too
long for a unit test, so the small version keeps the information and shortens the flight: 20 s
at 0.1 px carries what 2000 s at 1 px does, and the test checks that premise with the
information bound before it fits. One fit per test (the fits dominate the runtime); the cases
were checked on other seeds and cameras too (seeds 303-308, front and left: README).
"""

import numpy as np

from fbtrack.estimate import FitSettings, fit
from fbtrack.estimate.poseinfo import centre_covariance, pose_posterior
from fbtrack.estimate.simulate import calibration_about_centres, perturb_cameras, pose_covariance
from fbtrack.io.calibration import Calibration
from fbtrack.io.fanlog import FanLog
from fbtrack.models import load_rig
from fbtrack.synth.detections import detections_from_truth, truth_table
from fbtrack.synth.experiment import draw_run

SECONDS = 20.0


def _settings(pixel_sd):
    """The default fit with the detection noise stated, not estimated: the noise EM is tested
    by the default fits of tests/estimate/test_fit.py, and its compilation would add ~12 s here,
    where the runtime is almost all compilation (a second 20 s fit costs ~1-2 s)."""
    return FitSettings(pixel_sigma=pixel_sd, estimate_noise=False)


def _angle_deg(a, b):
    dR = a.R_cam_tunnel @ b.R_cam_tunnel.T
    return float(np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1))))


def _case(tunnel, seed, pixel_sd):
    run = draw_run("standard", SECONDS, seed, tunnel, load_rig())
    det = detections_from_truth(run.flight, run.rig, tunnel, SECONDS, seed=seed,
                                pixel_sd=pixel_sd)
    truth = truth_table(run.flight, run.rig.fps, SECONDS)
    return run, det, truth, FanLog.from_events(run.flight.fan_events)


def _prior_mahalanobis(before, after, cov6):
    """How far the refinement moved a camera's centre, in its prior's sd (3 dof)."""
    move = after.centre - before.centre
    return float(np.sqrt(move @ np.linalg.solve(centre_covariance(before, cov6), move)))


def test_perturbed_camera_comes_back_within_0p1_deg_and_2_mm(tunnel):
    """The front camera turned 1 deg and moved 10 mm, saying so; the others at 0.01 deg /
    0.25 mm, saying so; 0.1 px detections. The front comes back within 0.1 deg / 2 mm, its
    posterior sd agrees with the information bound and covers the error, and the tightly
    calibrated cameras are not pulled beyond their priors."""
    _perturbed_case(tunnel, 305, "front")


def _perturbed_case(tunnel, seed, target):
    run, det, truth, fan = _case(tunnel, seed, pixel_sd=0.1)
    true = dict(run.rig.cameras)
    good = calibration_about_centres(true, np.deg2rad(0.01), 0.25e-3, seed)
    cams = dict(good.cameras) | {target: perturb_cameras(true, 1.0, 0.010, seed=seed,
                                                         names=(target,))[target]}
    cov = dict(good.pose_cov) | {target: pose_covariance(cams[target], np.deg2rad(1.0), 0.010)}
    cal = Calibration(cams, cov)
    # The premise: these data pin the centre to <= 0.6 mm per axis (2 mm is then ~3.3 sd in 3D).
    seen = np.stack([np.isfinite(det[det["camera"] == n].sort_values("frame")["u_raw"]
                                 .to_numpy()) for n in true], axis=1)
    P = pose_posterior(true, cov, [truth[["x", "y", "z"]].to_numpy()], [seen], 0.1)
    k = list(true).index(target)
    bound_sd = np.sqrt(np.diag(centre_covariance(true[target], P[6 * k:6 * k + 6,
                                                                 6 * k:6 * k + 6])))
    assert bound_sd.max() < 0.6e-3, (seed, target, bound_sd)

    res = fit(det, cal, tunnel, fan, mcmc=False, progress=False, settings=_settings(0.1))
    after = res.calibration.cameras[target]
    assert _angle_deg(cams[target], true[target]) > 0.99
    assert np.linalg.norm(cams[target].centre - true[target].centre) > 9.9e-3
    assert _angle_deg(after, true[target]) < 0.1, (seed, target)
    err = after.centre - true[target].centre
    assert np.linalg.norm(err) < 2e-3, (seed, target, err)
    # The fit's own posterior agrees with the information bound and covers the error.
    sd = np.sqrt(np.diag(centre_covariance(after, res.calibration.pose_cov[target])))
    np.testing.assert_allclose(sd, bound_sd, rtol=0.3)
    assert np.all(np.abs(err) < 4 * sd), (err, sd)
    for n in true:
        if n != target:
            d = _prior_mahalanobis(cal.cameras[n], res.calibration.cameras[n], cov[n])
            assert d < 3.0, (seed, n, d)


def test_good_cameras_not_moved_beyond_their_prior(tunnel):
    """Every camera calibrated to 0.02 deg / 0.5 mm and saying so, 1 px detections: the
    refinement moves each centre by less than 3 prior sd (Mahalanobis, 3 dof) and leaves it no
    farther from the truth than before plus one prior sd."""
    _good_case(tunnel, 306)


def _good_case(tunnel, seed):
    run, det, _, fan = _case(tunnel, seed, pixel_sd=1.0)
    true = dict(run.rig.cameras)
    cal = calibration_about_centres(true, np.deg2rad(0.02), 0.5e-3, seed)
    res = fit(det, cal, tunnel, fan, mcmc=False, progress=False, settings=_settings(1.0))
    for n, cam in res.calibration.cameras.items():
        before = cal.cameras[n]
        assert _prior_mahalanobis(before, cam, cal.pose_cov[n]) < 3.0, (seed, n)
        e0 = np.linalg.norm(before.centre - true[n].centre)
        e1 = np.linalg.norm(cam.centre - true[n].centre)
        assert e1 < e0 + 0.5e-3, (seed, n, e0, e1)
        assert _angle_deg(cam, true[n]) < _angle_deg(before, true[n]) + 0.02, (seed, n)
