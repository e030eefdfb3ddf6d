"""The centre offset: a slowly varying 3D offset common to the cameras (a blob detector's centre
of what glows), injected into a simulated flight with a known truth."""

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from fbtrack.errors import InputError
from fbtrack.estimate import FitSettings, fit
from fbtrack.estimate.data import prepare_run
from fbtrack.estimate.simulate import (
    calibration_with_errors,
    detections_from_flight,
    draw_air,
    simulate_flight,
)

SD = np.array([0.0015, 0.0015, 0.003])  # m, the default prior (across, across, along the flow)
TAU = 0.5  # s


def ou_offset(times: np.ndarray, seed: int) -> np.ndarray:
    """An exact OU path (T, 3) m with the default prior's sd and correlation time."""
    rng = np.random.default_rng(seed + 555)
    o = np.zeros((len(times), 3))
    o[0] = SD * rng.standard_normal(3)
    for t in range(1, len(times)):
        a = np.exp(-(times[t] - times[t - 1]) / TAU)
        o[t] = a * o[t - 1] + SD * np.sqrt(1 - a * a) * rng.standard_normal(3)
    return o


def offset_case(tunnel, rig, seed, seconds=10.0):
    air = draw_air(tunnel.air, seed)
    flight = simulate_flight(tunnel, seconds=seconds, seed=seed, air=air)
    off = ou_offset(flight.times, seed)
    seen = replace(flight, position=flight.position + off)  # what the detector's centre is
    det = detections_from_flight(seen, rig.cameras, seed=seed, tunnel=tunnel)
    cal = calibration_with_errors(rig.cameras, np.deg2rad(0.05), 0.001, seed)
    return flight, off, det, cal


def coverage(tab: pd.DataFrame, flight, det: pd.DataFrame) -> dict[str, float]:
    views = det.assign(s=np.isfinite(det["u_raw"])).groupby("frame")["s"].sum().to_numpy()
    idx = np.searchsorted(flight.times, tab["time"].to_numpy() - 1e-9)
    two = views[idx] >= 2
    truth = {"z": flight.position[idx, 2], "vz": flight.velocity[idx, 2]}
    return {q: float(np.mean(((tab[f"{q}_lo90"] <= truth[q]) & (truth[q] <= tab[f"{q}_hi90"]))
                             [two])) for q in truth}


def test_offset_state_recovers_the_injected_offset_and_covers_vz(tunnel, rig, seed=21):
    """With a known OU offset common to the cameras (1.5 / 1.5 / 3 mm, 0.5 s) in the detections
    of a 6 s flight: without the offset state (here the same state held at ~0 by a 1 um prior,
    which reproduces ``centre_offset="off"`` and shares its compilation) the smoother reads the
    offset as motion and z's 90 % interval misses; with it z is covered, v_z no worse, and the
    offset's own 90 % interval covers the injected offset. Checked on seeds 21-28 (z coverage
    gain 0.39-0.59, on >= 0.71; offset coverage per axis >= 0.67, mean >= 0.76)."""
    flight, off, det, cal = offset_case(tunnel, rig, seed, seconds=6.0)
    kw = dict(mcmc=False, progress=False)
    plain = fit(det, cal, tunnel, flight.fan_log, **kw,
                settings=FitSettings(centre_offset="on", centre_offset_sd=(1e-6, 1e-6)))
    with_off = fit(det, cal, tunnel, flight.fan_log, settings=FitSettings(centre_offset="on"),
                   **kw)
    c0 = coverage(plain.trajectory, flight, det)
    c1 = coverage(with_off.trajectory, flight, det)
    assert c1["z"] >= c0["z"] + 0.3 and 0.65 <= c1["z"] <= 1.0, (c0, c1)
    assert c1["vz"] >= c0["vz"], (c0, c1)
    # The offset is seen only through the dynamics (the cameras see p + o): its posterior is
    # mostly the prior, but it is centred where the injected offset is.
    run = with_off.runs[0]
    idx = np.searchsorted(flight.times, run.time - 1e-9)
    o, sd = run.states[:, 11:14], run.state_sd[:, 11:14]
    inside = np.mean(np.abs(o - off[idx]) <= 1.645 * sd, axis=0)
    assert np.all(inside >= 0.6) and np.mean(inside) >= 0.7, inside
    assert np.all(sd <= SD * 1.05), sd.max(axis=0)
    # The pinned fit carries no offset: it is the plain fit.
    assert np.max(np.abs(plain.runs[0].states[:, 11:14])) < 1e-5


def test_auto_turns_the_offset_on_for_blob_detections(tunnel, rig):
    """``auto``: on for a blob detector's output (boxes), off for point detections."""
    flight = simulate_flight(tunnel, seconds=2.0, seed=3)
    det = detections_from_flight(flight, rig.cameras, seed=3, tunnel=tunnel)
    cal = calibration_with_errors(rig.cameras, np.deg2rad(0.05), 0.001, 3)
    assert not prepare_run(det, cal, tunnel, flight.fan_log, "drag").blob
    boxed = det.assign(xmin=det["u"] - 5, xmax=det["u"] + 5, ymin=det["v"] - 5,
                       ymax=det["v"] + 5)
    assert prepare_run(boxed, cal, tunnel, flight.fan_log, "drag").blob
    with pytest.raises(InputError):
        FitSettings(centre_offset="maybe")
    with pytest.raises(InputError):
        FitSettings(centre_offset_sd=(0.002, 0.0))


def test_a_stated_detector_uncertainty_widens_z_where_the_flame_pulls(tunnel, rig, seed=23):
    """A flame that pulls the detected centre 15 mm up the flow for 2 s (a flaming phase the
    detector cannot separate from the body), the detector saying so in ``v_sd`` (15 mm in px at
    the brand's depth there, 1 mm elsewhere): with the columns z's 90 % interval covers the
    truth there; without them (the default 3 mm prior) it misses."""
    flight, off, det, cal = offset_case(tunnel, rig, seed, seconds=6.0)
    t = det["time"].to_numpy()
    pull = (t >= 2.0) & (t < 4.0)
    sd_m = np.where(pull, 0.015, 0.001)
    det = det.copy()
    idx = np.searchsorted(flight.times, t - 1e-9)
    for name, cam in rig.cameras.items():
        sel = (det["camera"] == name).to_numpy()
        p = flight.position[idx[sel]]
        lifted = p + np.array([0.0, 0.0, 0.015]) * pull[sel, None]
        uv = cam.project(lifted)
        ok = det.loc[sel, "u_raw"].notna().to_numpy()
        rows = np.flatnonzero(sel)[ok & pull[sel]]
        det.loc[rows, ["u_raw", "v_raw"]] = (uv[ok & pull[sel]]
                                             + np.random.default_rng(seed).normal(
                                                 0, 1.0, (len(rows), 2)))
        depth = cam.depth(p)
        det.loc[sel, "u_sd"] = 0.001 * cam.K[0, 0] / depth
        det.loc[sel, "v_sd"] = sd_m[sel] * cam.K[1, 1] / depth
    kw = dict(mcmc=False, progress=False, settings=FitSettings(centre_offset="on"))
    stated = fit(det, cal, tunnel, flight.fan_log, **kw)
    silent = fit(det.drop(columns=["u_sd", "v_sd"]), cal, tunnel, flight.fan_log, **kw)
    tab_s, tab_0 = stated.trajectory, silent.trajectory
    win = ((tab_s["time"] >= 2.3) & (tab_s["time"] < 3.7)).to_numpy()
    truth = flight.position[np.searchsorted(flight.times, tab_s["time"].to_numpy() - 1e-9), 2]

    def cover(tab):
        return float(np.mean(((tab["z_lo90"] <= truth) & (truth <= tab["z_hi90"]))[win]))

    assert cover(tab_s) >= 0.8 and cover(tab_0) <= 0.5, (cover(tab_s), cover(tab_0))
    assert any("u_sd, v_sd" in n for n in stated.runs[0].notes)
