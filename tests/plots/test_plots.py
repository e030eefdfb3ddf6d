"""Every figure function writes a non-empty PNG of the stated size (PDF when asked), with and
without optional inputs, and draws what it is given (pixels differ when the data differ)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from matplotlib.image import imread

from fbtrack import plots
from fbtrack.analysis.phases import phase_runs, phase_summary
from fbtrack.analysis.velocity import terminal_velocity_by_phase, velocity_time_distributions
from fbtrack.baseline import exact_detections, reconstruct_baseline
from fbtrack.models import load_rig, load_tunnel

FPS = 30.0


@pytest.fixture(scope="module")
def scene():
    rig, tunnel = load_rig(), load_tunnel()
    t = np.arange(0, 12, 1 / FPS)
    p = np.c_[0.18 * np.sin(0.7 * t), 0.12 * np.cos(0.9 * t), 1.0 + 0.4 * np.sin(0.5 * t)]
    vis = {"front": ~((t > 3) & (t < 4)), "left": ~((t > 6) & (t < 6.5)),
           "top": np.ones(len(t), bool)}
    baseline = reconstruct_baseline(exact_detections(t, p, rig.cameras, vis), rig.cameras)
    v = np.gradient(p, t, axis=0)
    truth = pd.DataFrame({"time": t, "x": p[:, 0], "y": p[:, 1], "z": p[:, 2], "vx": v[:, 0],
                          "vy": v[:, 1], "vz": v[:, 2], "speed": np.linalg.norm(v, axis=1),
                          "v_T": 4.0 - 0.04 * t, "air_speed": 4.0 - 0.04 * t + v[:, 2],
                          "fan": np.where(t < 6, 20.0, 19.5)})
    rng = np.random.default_rng(0)
    traj = truth[["time"]].copy()
    for name in ("x", "y", "z", "vx", "vy", "vz", "speed", "v_T", "air_speed"):
        s = 0.003 if name in "xyz" else 0.03
        m = truth[name].to_numpy() + rng.normal(0, s, len(t))
        traj[name] = m
        for suffix, k in (("_lo90", -1.645), ("_hi90", 1.645), ("_lo95", -1.96),
                          ("_hi95", 1.96)):
            traj[name + suffix] = m + k * s
    phase = np.where(t < 3, "flaming", np.where(t < 10, "glowing", "burnout")).astype(object)
    return {"tunnel": tunnel, "baseline": baseline, "truth": truth, "traj": traj, "t": t,
            "phase": phase}


def _png_ok(path, min_size=(300, 200)):
    assert path.suffix == ".png" and path.stat().st_size > 5000
    img = imread(path)
    assert img.shape[1] >= min_size[0] and img.shape[0] >= min_size[1]
    # Not a blank canvas: many distinct colours.
    assert len(np.unique(img.reshape(-1, img.shape[-1])[::97], axis=0)) > 20
    return img


def test_trajectory_figures(scene, tmp_path):
    s = scene
    p = plots.plot_views_2d(s["baseline"], s["tunnel"], tmp_path / "views", pdf=True)
    _png_ok(p, (600, 400))
    assert p.with_suffix(".pdf").stat().st_size > 1000
    _png_ok(plots.plot_views_2d(s["traj"], s["tunnel"], tmp_path / "views_traj.png",
                                views=("left", "front", "top")))
    _png_ok(plots.plot_trajectory_3d(s["traj"], s["tunnel"], tmp_path / "t3d.png"))
    _png_ok(plots.plot_position_errors(s["truth"], tmp_path / "err.png", s["traj"],
                                       s["baseline"]))


def test_velocity_figures(scene, tmp_path):
    s = scene
    a = _png_ok(plots.plot_velocity_components(s["traj"], tmp_path / "v.png", s["truth"],
                                               s["baseline"]))
    b = _png_ok(plots.plot_velocity_components(s["traj"], tmp_path / "v2.png"))
    assert a.shape != b.shape or not np.array_equal(a, b)  # truth and baseline are drawn
    _png_ok(plots.plot_velocity_boxplot({"estimate": s["traj"], "baseline": s["baseline"]},
                                        tmp_path / "box.png"))
    d = velocity_time_distributions({"r1": s["traj"], "r2": s["traj"].assign(
        speed=s["traj"]["speed"] * 1.5), "r3": s["baseline"]}, 1 / FPS)
    _png_ok(plots.plot_velocity_time_distributions(d, tmp_path / "vtd.png"))


def test_phase_and_terminal_velocity_figures(scene, tmp_path):
    s = scene
    t, ph = s["t"], s["phase"]
    runs = phase_runs(t, ph)
    _png_ok(plots.plot_phase_timeline({"detected": runs, "truth": runs},
                                      tmp_path / "phases.png"))
    summary = phase_summary({f"r{i}": (t[: len(t) - 30 * i], ph[: len(t) - 30 * i])
                             for i in range(4)})
    _png_ok(plots.plot_phase_durations(summary, tmp_path / "dur.png",
                                       {p: t[ph == p] for p in ("flaming", "glowing")}))
    vbp = terminal_velocity_by_phase(t, s["traj"]["v_T"], ph)
    fan = pd.DataFrame({"time": [0.0, 6.0], "fan": [20.0, 19.5]})
    _png_ok(plots.plot_terminal_velocity(s["traj"], tmp_path / "vt.png", s["truth"], fan, runs,
                                         vbp))
    # A kinematic fit has no v_T: the figure still renders, saying so.
    kin = s["traj"].assign(v_T=np.nan, v_T_lo90=np.nan, v_T_hi90=np.nan, v_T_lo95=np.nan,
                           v_T_hi95=np.nan, air_speed=np.nan)
    _png_ok(plots.plot_terminal_velocity(kin, tmp_path / "vt_kin.png"))


def test_empty_inputs_still_give_a_figure(tmp_path, scene):
    empty = pd.DataFrame({"time": [0.0, 1 / FPS], "x": [np.nan] * 2, "y": [np.nan] * 2,
                          "z": [np.nan] * 2})
    path = plots.plot_views_2d(empty, scene["tunnel"], tmp_path / "empty.png")
    assert path.stat().st_size > 3000
    path = plots.plot_trajectory_3d(empty, scene["tunnel"], tmp_path / "empty3d.png")
    assert path.stat().st_size > 3000
