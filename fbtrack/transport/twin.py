"""A transport model's flight as a twin flight: simulated by :mod:`fbtrack.transport` on the
twin's storage grid and handed to the twin's renderer
(:func:`fbtrack.synth.external.flight_from_states`), so a 6-DOF body's path and tumbling are
what the cameras see.

Shapes: (N,) times on the grid ``k * dt_store`` s from insertion; positions (N, 3) m, tunnel
frame; quaternions (N, 4) scalar first, body -> tunnel (the twin's and the transport models'
common convention).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fbtrack.transport.integrate import TransportResult, enable_x64, simulate

__all__ = ["simulate_on_grid", "twin_flight"]


def simulate_on_grid(model: Any, y0: Any, air: Any, seconds: float, dt_store: float,
                     substeps: int = 4) -> TransportResult:
    """``model``'s flight from insertion (t = 0, state ``y0``) to ``seconds``, saved every
    ``dt_store`` s (RK4 at ``dt_store / substeps``)."""
    enable_x64()
    n = int(np.floor(seconds / dt_store + 1e-9)) + 1
    ts = np.arange(n) * dt_store
    return simulate(model, y0, ts, air, solver="rk4", dt=dt_store / substeps)


def twin_flight(result: TransportResult, schedule: Any, settings: Any, tunnel: Any,
                air_mapping: Any, fan_events: list[tuple[float, float]], seed: int = 0,
                embers: bool = True) -> Any:
    """The :class:`fbtrack.synth.physics.Flight` of a 6-DOF ``result`` on the twin's grid
    (:func:`simulate_on_grid`), burning by the twin ``schedule`` its model's law came from
    (:meth:`fbtrack.transport.BurnLaw.from_schedule`), in the run's tunnel, true air mapping
    and fan log, for rendering. ``v_T`` stored as the twin's own (orientation-averaged area)."""
    from fbtrack.synth.external import flight_from_states

    if result.kind != "6dof":
        raise ValueError("a twin flight needs a 6-DOF result (the renderer draws the "
                         "orientation)")
    return flight_from_states(np.asarray(result.ts), np.asarray(result.position),
                              np.asarray(result.quaternion), schedule, settings, tunnel,
                              air_mapping, fan_events, velocity=np.asarray(result.velocity),
                              seed=seed, embers=embers)
