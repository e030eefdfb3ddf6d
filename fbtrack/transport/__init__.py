"""Firebrand transport models: a burning 3-DOF point mass and a burning 6-DOF rigid body with
angle-of-attack coefficients, integrated with diffrax (adaptive or fixed step, differentiable,
vmapped over ensembles). See docs/transport.md.

Frames and units: the tunnel frame (docs/conventions.md), SI; quaternions scalar first
``(w, x, y, z)``, body -> tunnel; body angular velocity in body axes.

Public API (re-exported from private-by-convention implementation modules):

- models: :class:`PointMass3DOF`, :class:`RigidBody6DOF`, :class:`BurnLaw`, coefficient laws
  :class:`CrossFlow`, :class:`Isotropic`, :class:`Tabulated` (:func:`load_table`);
- model files: :func:`load_transport_model`, :func:`builtin_transport`;
- states: :func:`initial_state_3dof`, :func:`initial_state_6dof`;
- solving: :func:`simulate`, :func:`simulate_ensemble` (:func:`vary`, :func:`stack`,
  :func:`member`), :class:`TransportResult`;
- fitting a 3-DOF model to a measured path: :func:`fit_3dof`, :class:`FlightData`,
  :class:`TransportFit`; a 6-DOF model's coefficients: :func:`fit_6dof`,
  :func:`fit_6dof_restarts`, :class:`Fit6DOF` (:mod:`fbtrack.transport.fit6dof`).

Air fields of the tunnel and the atmosphere live in :mod:`fbtrack.transport.air`; any callable
``air(t, x) -> u`` works (still air, :class:`fbtrack.transport.air.StillAir`, by default).
"""

from fbtrack.transport.burning import BurnLaw
from fbtrack.transport.coefficients import CrossFlow, Isotropic, Tabulated, load_table
from fbtrack.transport.dynamics3dof import PointMass3DOF, initial_state_3dof
from fbtrack.transport.dynamics6dof import (
    RigidBody6DOF,
    angular_momentum,
    energy,
    initial_state_6dof,
)
from fbtrack.transport.ensemble import member, simulate_ensemble, stack, vary
from fbtrack.transport.fit import FlightData, TransportFit, fit_3dof
from fbtrack.transport.fit6dof import Fit6DOF, fit_6dof, fit_6dof_restarts
from fbtrack.transport.integrate import SOLVERS, TransportResult, simulate
from fbtrack.transport.modelfile import (
    TransportModelFile,
    builtin_transport,
    load_transport_model,
)

__all__ = [
    "BurnLaw", "CrossFlow", "Isotropic", "Tabulated", "load_table",
    "PointMass3DOF", "initial_state_3dof",
    "RigidBody6DOF", "initial_state_6dof", "energy", "angular_momentum",
    "simulate", "simulate_ensemble", "vary", "stack", "member", "SOLVERS", "TransportResult",
    "TransportModelFile", "load_transport_model", "builtin_transport",
    "FlightData", "TransportFit", "fit_3dof", "Fit6DOF", "fit_6dof", "fit_6dof_restarts",
]
