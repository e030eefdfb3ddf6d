"""Rendering a flight the twin did not simulate: positions and orientations supplied from outside
(e.g. a :mod:`fbtrack.transport` 6-DOF solution), drawn by the twin's renderer as its own slab.

:func:`flight_from_states` builds a :class:`~fbtrack.synth.physics.Flight` from states on the
twin's storage grid (``k * dt_store`` from insertion, 1/240 s by default): position (N, 3) m,
orientation (N, 4) quaternion (w, x, y, z) body -> tunnel, optional velocity (N, 3) m/s, and the
burning schedule (mass, size, phases) the flight burns by (a drawn
:class:`~fbtrack.synth.burning.BurnSchedule`). Flame and glow are drawn from the seed as the
twin draws them, embers shed as the twin sheds them; the fan is a given step log.

:func:`synthesize_flight` writes a whole twin experiment folder (videos, calibration images,
logs, truth) of such a flight exactly as :func:`fbtrack.synth.experiment.synthesize` writes a
simulated one, with the run's cameras, sample and air mapping drawn from its seed
(:func:`~fbtrack.synth.experiment.draw_run`). Nothing here changes how the twin renders its
own flights.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from fbtrack.errors import InputError
from fbtrack.geometry.tunnel import AirMapping, Tunnel
from fbtrack.models import Sample
from fbtrack.synth.burning import (
    BurnSchedule,
    flame_intensity,
    glow_intensity,
    mean_projected_area,
    terminal_velocity,
)
from fbtrack.synth.operator import effective_fan, fan_setting
from fbtrack.synth.physics import Flight, air_density
from fbtrack.synth.presets import FlightSettings

__all__ = ["flight_from_states", "synthesize_flight"]


def flight_from_states(times: np.ndarray, position: np.ndarray, orientation: np.ndarray,
                       schedule: BurnSchedule, settings: FlightSettings, tunnel: Tunnel,
                       air: AirMapping, fan_events: list[tuple[float, float]],
                       velocity: np.ndarray | None = None, v_T: np.ndarray | None = None,
                       seed: int = 0, embers: bool = True) -> Flight:
    """A twin :class:`~fbtrack.synth.physics.Flight` of externally supplied states.

    Parameters
    ----------
    times:
        (N,) s, the storage grid ``k * settings.dt_store``, k = 0..N-1 (N >= 2).
    position, orientation:
        (N, 3) m centre of the body (tunnel frame); (N, 4) quaternion (w, x, y, z), body ->
        tunnel (body x along L, y along W, z along D: the slab's normal), normalised here.
    schedule:
        The burning schedule (mass, size and phases against time).
    settings:
        The run's flight settings (its ``burning`` for flame and glow, air state for rho,
        embers).
    tunnel, air:
        The tunnel and the run's true air mapping (the stored ``air_speed``).
    fan_events:
        The fan log [(time s, setting %)], first at t = 0.
    velocity:
        (N, 3) m/s (default: the central difference of ``position``).
    v_T:
        (N,) m/s, the terminal velocity to store as the flight's truth (default: the twin's own,
        from ``settings.burning.cd`` on the mean projected area of the current box).
    seed:
        Seed of the appearance draws (flame, glow) and embers; the renderer's scene seed.
    embers:
        Shed embers as the twin does (else none).
    """
    from fbtrack.synth.physics import _shed_embers

    t = np.asarray(times, float)
    n = len(t)
    dt = float(settings.dt_store)
    if t.ndim != 1 or n < 2 or not np.allclose(t, np.arange(n) * dt, rtol=0.0, atol=1e-9):
        raise InputError(f"external flight: times must be the storage grid k * {dt:g} s from 0 "
                         f"(got {n} times from {t[0] if n else None})")
    pos = np.asarray(position, float)
    quat = np.asarray(orientation, float)
    if pos.shape != (n, 3) or quat.shape != (n, 4):
        raise InputError(f"external flight: need position (N, 3) and orientation (N, 4), N = "
                         f"{n}; got {pos.shape} and {quat.shape}")
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(quat))):
        raise InputError("external flight: positions and orientations must be finite")
    norm = np.linalg.norm(quat, axis=1, keepdims=True)
    if np.any(norm < 1e-9):
        raise InputError("external flight: an orientation quaternion is zero")
    quat = quat / norm
    vel = np.gradient(pos, dt, axis=0) if velocity is None else np.asarray(velocity, float)
    if vel.shape != (n, 3):
        raise InputError(f"external flight: velocity must be (N, 3), got {vel.shape}")
    acc = np.gradient(vel, dt, axis=0)
    rng_app, rng_emb = (np.random.default_rng(s)
                        for s in np.random.SeedSequence([seed, 8101]).spawn(2))
    rho = air_density(settings.temperature_c, settings.pressure_pa, settings.humidity)
    mass = schedule.mass(t)
    dims = schedule.dims(t)
    if v_T is None:
        v_T = terminal_velocity(mass, settings.burning.cd * mean_projected_area(dims), rho)
    events = [(float(a), float(b)) for a, b in fan_events]
    if not events or abs(events[0][0]) > 1e-12:
        raise InputError("external flight: the fan log must start at t = 0")
    f_eff = effective_fan(events, t, air.flow_lag)
    burning = replace(settings.burning, burning=schedule.burning)
    flight = Flight(
        times=t, position=pos, velocity=vel, acceleration=acc, orientation=quat, dims=dims,
        v_T=np.asarray(v_T, float), mass=mass, air_speed=tunnel.air_speed(pos[:, 2], f_eff, air),
        fan=fan_setting(events, t), phase=schedule.phase(t),
        flame=flame_intensity(schedule, t, burning, rng_app),
        glow=glow_intensity(schedule, t, burning, rng_app), fan_events=events, embers=[],
        shape="slab", fan_effective=f_eff, rho_air=rho, wall_hits=[], burn=schedule, seed=seed)
    if embers:
        flight.embers = _shed_embers(flight, tunnel, air, settings, rng_emb)
    return flight


def synthesize_flight(out_dir: str | Path, flight: Flight, run, tunnel: Tunnel,
                      scale: float, progress: bool = False, overwrite: bool = False,
                      appearance: str = "twin") -> Path:
    """Write a twin experiment folder of ``flight`` (an external flight,
    :func:`flight_from_states`) as :func:`fbtrack.synth.experiment.synthesize` writes its own.

    ``run``: the :class:`~fbtrack.synth.experiment.TwinRun` drawn for this run
    (``draw_run(preset, seconds, seed, tunnel, rig, scale, simulate=False)``): its sample, true
    air mapping, true cameras at the render scale, settings and random stream (camera timings,
    repeats, logs continue from it); ``scale`` the render scale ``run`` was drawn at. The run
    lasts ``flight.duration``.
    """
    from fbtrack.io.atomic import atomic_output_dir
    from fbtrack.synth.appearance import parse_appearance
    from fbtrack.synth.experiment import _write_run, camera_timings, repeated_frame_indices

    parse_appearance(appearance)
    seconds = float(flight.duration)
    rig = run.rig
    timings, lights_off = camera_timings(rig.names, seconds, rig.fps, run.rng)
    repeats = repeated_frame_indices(timings, int(run.settings.repeated_frames), run.seed)
    out_dir = Path(out_dir)
    sample: Sample = run.sample
    with atomic_output_dir(out_dir, overwrite=overwrite) as tmp:
        _write_run(tmp, out_dir.name, run.preset, run.seed, seconds, scale, tunnel,
                   sample, run.air, rig, flight, timings, lights_off, progress, repeats,
                   run.settings, appearance)
    return out_dir

