"""The white-noise family: position and velocity (d = 6), a deterministic acceleration of the
model's own (none, gravity, gravity and still-air drag, ...) plus white-noise acceleration of
density ``q`` m^2/s^3 per axis (estimated).

Between frames t and t+1 (step dt) the deterministic acceleration is taken as linear in time, so
it adds ``dt^2 (a0/3 + a1/6)`` to p and ``dt (a0 + a1)/2`` to v; the white noise gives the error
covariance ``q [[dt^3/3, dt^2/2], [dt^2/2, dt]]`` per axis, whitened by its Cholesky factor.
A final model says its deterministic acceleration, its globals and their priors, what it
reports beside the path, and what a process noise the data determine means for it.
"""

from __future__ import annotations

import abc
from typing import Any, ClassVar

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from fbtrack.estimate.chain import robust_chain
from fbtrack.estimate.models._base import AbstractProcessModel

__all__ = ["AbstractWhiteNoiseModel"]


class AbstractWhiteNoiseModel(AbstractProcessModel):
    """Position and velocity with white-noise acceleration (see the module docstring).

    Final classes define the field ``q`` (3,) m^2/s^3 and the class attributes ``q_setting``
    (the :class:`~fbtrack.estimate.settings.FitSettings` field of its starting density) and
    ``unexplained`` (None, or what a process noise the data determine means: a force the model
    lacks), and implement :meth:`acceleration`, :meth:`start_acceleration`, the globals and the
    reported quantities."""

    q: eqx.AbstractVar[jnp.ndarray]
    q_setting: eqx.AbstractClassVar[str]
    unexplained: eqx.AbstractClassVar[str | None]

    state_names: ClassVar[tuple[str, ...]] = ("x", "y", "z", "vx", "vy", "vz")
    input_names: ClassVar[tuple[str, ...]] = ()
    needs_tunnel: ClassVar[bool] = False
    air_mapping: ClassVar[bool] = False
    #: Process-residual rows: p then v over (x, y, z).
    noise_groups: ClassVar[dict[str, tuple[int, ...]]] = {"lateral": (0, 1, 3, 4),
                                                          "vertical": (2, 5)}
    n_accel_rows: ClassVar[int] = 6

    @abc.abstractmethod
    def start_acceleration(self, theta0: np.ndarray, down: np.ndarray) -> np.ndarray:
        """Constant acceleration (3,) m/s^2 the starting path assumes (the globals at their
        prior means ``theta0``, gravity along ``down``)."""

    # --- setting up -------------------------------------------------------------------------

    @classmethod
    def check_gravity(cls, down: np.ndarray, stated: Any) -> None:
        return None  # any direction: the frame's gravity is stated

    @classmethod
    def initial(cls, dt, settings, runs, spans, q=None, qs=None):
        if q is None:
            q = [getattr(settings, cls.q_setting)] * 3
        return cls(q=jnp.asarray(np.asarray(q, float)))

    @classmethod
    def first_state_prior(cls, run, mean, w) -> None:
        return None  # p and v only

    @classmethod
    def start_states(cls, x, acc, run, tunnel) -> np.ndarray:
        return x

    def start_path(self, run, x, p_tri, sig, pairs, tunnel, theta0, down) -> np.ndarray:
        T = len(run.times)
        dt = np.diff(run.times)
        q = np.asarray(self.q, float)
        acc_all = self.start_acceleration(theta0, down)
        l11, l21, l22 = np.sqrt(dt ** 3 / 3.0), 0.5 * np.sqrt(3.0 * dt), 0.5 * np.sqrt(dt)
        for a in range(3):
            W = np.zeros((T - 1, 2, 2))
            W[:, 0, 0] = 1.0 / l11
            W[:, 1, 0] = -l21 / (l11 * l22)
            W[:, 1, 1] = 1.0 / l22
            W /= np.sqrt(float(q[a]))
            F = np.zeros((T - 1, 2, 2))
            F[:, 0, 0] = F[:, 1, 1] = 1.0
            F[:, 0, 1] = dt
            acc = float(acc_all[a])
            det = np.stack([0.5 * acc * dt * dt, acc * dt], axis=1)
            s, _ = robust_chain(W, -np.einsum("tij,tjk->tik", W, F),
                                np.einsum("tij,tj->ti", W, det), p_tri[:, a], sig)
            x[:, a], x[:, 3 + a] = s[:, 0], s[:, 1]
        return x

    # --- dynamics ---------------------------------------------------------------------------

    def pair_args(self, dt):
        return (dt,)

    def pair_residual(self, x0, x1, u0, u1, theta, consts, dt):
        """(6,) for p then v, each whitened by the white-noise covariance of its axis."""
        a0 = self.acceleration(x0, u0, theta, consts)
        a1 = self.acceleration(x1, u1, theta, consts)
        sq = jnp.sqrt(self.q)
        ep = x1[:3] - x0[:3] - dt * x0[3:6] - dt * dt * (a0 / 3.0 + a1 / 6.0)
        ev = x1[3:6] - x0[3:6] - 0.5 * dt * (a0 + a1)
        l11 = jnp.sqrt(dt ** 3 / 3.0)
        l21 = 0.5 * jnp.sqrt(3.0 * dt)
        l22 = 0.5 * jnp.sqrt(dt)
        w1 = ep / l11
        w2 = (ev - l21 * w1) / l22
        return jnp.concatenate([w1 / sq, w2 / sq])

    # --- process noise ----------------------------------------------------------------------

    def em_update(self, r2, W2, w, dt, update_trend):
        q = np.array(self.q, float)
        if w.sum() >= 10:
            for a in range(3):
                q[a] *= 0.5 * (np.mean(r2[w, a]) + np.mean(r2[w, 3 + a]))
        return eqx.tree_at(lambda m: m.q, self, jnp.asarray(q))

    def log_normaliser(self, w, dt) -> list[float]:
        return [-(float(w.sum()) * float(np.sum(np.log(np.asarray(self.q)))))]

    def trend_free(self, proc_w) -> np.ndarray:
        return np.asarray(proc_w) > 0

    def pack(self, free, update_trend) -> list[np.ndarray]:
        return [np.log(np.asarray(self.q, float))]

    def unpack(self, theta, dt, free, update_trend):
        return eqx.tree_at(lambda m: m.q, self, jnp.asarray(np.exp(theta[:3])))

    def scale_names(self, free, update_trend) -> list[str]:
        return [f"q_{a}" for a in "xyz"]

    def correlation_times(self, settings) -> tuple[float, ...]:
        return ()

    def with_correlation_time(self, dt, tau):
        return self

    def noise_summary(self, tau, proc_w) -> dict[str, float]:
        return {"q_x": float(self.q[0]), "q_y": float(self.q[1]), "q_z": float(self.q[2])}

    def noise_notes(self, status, values) -> list[str]:
        fitted = [k for k in ("q_x", "q_y", "q_z") if status.get(k, "").startswith("estimated")]
        if self.unexplained is None or not fitted:
            return []
        # A free flight has no random acceleration to speak of: one the data determine is a
        # force the model lacks, and the globals absorb its mean.
        return [f"the data show accelerations the {self.name} model does not explain ("
                + ", ".join(f"{k} = {values[k]:.3g} m^2/s^3" for k in fitted)
                + " estimated): " + self.unexplained]
