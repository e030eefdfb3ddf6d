"""The process model of the smoother as an object: what every motion model must say.

Equinox's abstract/final pattern (as optimistix's solvers): :class:`AbstractProcessModel` and
the two noise families (:mod:`._white_noise`, :mod:`._tunnel_drag`) are abstract; every model
is a small final class in its own module, registered by name (:mod:`fbtrack.estimate.models`).
Abstract attributes are ``eqx.AbstractClassVar`` (what the model is: its state layout, globals,
inputs, noise groups) or ``eqx.AbstractVar`` (its process-noise arrays); abstract methods are
implemented exactly once, by a family or by the final class, and never overridden.

An *instance* holds the model's process-noise parameters for one problem as arrays (jit sees
them as leaves: new noise scales do not recompile; another model does). It lives in
:class:`fbtrack.estimate.model.Problem` as ``pb.process``; every residual, Jacobian, noise-EM
step, MCMC proposal and reported quantity asks it.

Conventions of the methods (shapes per frame or per frame pair; SI units):

* ``x`` (d,) one frame's state (``state_names``); ``u`` (n_in,) its per-frame inputs
  (``input_names``, e.g. the effective fan setting %); ``theta`` (k,) the physical globals
  (``global_names``, in their units: ``prior mean + prior sd * whitened``); ``consts`` (6,) the
  tunnel's shape (side at z = 0 m, 2 tan(theta), z_ref m; see
  :func:`fbtrack.estimate.dynamics.air_speed`) then the unit vector of gravity.
* A process residual couples two neighbouring frames only, so ``J^T J`` stays block-arrow and
  the O(T) solver (:mod:`fbtrack.estimate.blocksolve`) serves every model.
"""

from __future__ import annotations

import abc
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np

__all__ = ["AbstractProcessModel", "absent_columns", "absent_derived", "linear_priors", "SUFFIXES"]

#: Interval suffixes of the reported per-frame quantities (see :mod:`..quantities`).
SUFFIXES = ("", "_lo90", "_hi90", "_lo95", "_hi95")


class AbstractProcessModel(eqx.Module):
    """A motion model of the smoother (see the module docstring).

    Class attributes: ``name`` (the registry's key: ``--model``, ``[estimate] model``),
    ``description`` (one line, for ``--help`` and the report), ``state_names`` (d,),
    ``global_names`` / ``global_units`` (k,) its physical globals (fitted, with priors, sampled by
    emcee), ``input_names`` per-frame inputs (``"fan"``: the effective fan setting, from a fan log),
    ``needs_tunnel`` (its air mapping; without one the fit is refused), ``air_mapping`` (its first
    four globals are the tunnel's air mapping: campaigns share them and the cut applies),
    ``noise_groups`` (rows of the process residual per process-noise group, for emcee's noise
    multipliers), ``n_accel_rows`` (the leading rows of the process residual whose joint second
    moments the noise EM needs), ``absent`` (reported quantities it does not estimate: NaN).
    """

    name: eqx.AbstractClassVar[str]
    description: eqx.AbstractClassVar[str]
    state_names: eqx.AbstractClassVar[tuple[str, ...]]
    global_names: eqx.AbstractClassVar[tuple[str, ...]]
    global_units: eqx.AbstractClassVar[tuple[str, ...]]
    input_names: eqx.AbstractClassVar[tuple[str, ...]]
    needs_tunnel: eqx.AbstractClassVar[bool]
    air_mapping: eqx.AbstractClassVar[bool]
    noise_groups: eqx.AbstractClassVar[dict[str, tuple[int, ...]]]
    n_accel_rows: eqx.AbstractClassVar[int]
    absent: eqx.AbstractClassVar[tuple[str, ...]]

    # --- setting up a problem ---------------------------------------------------------------

    @classmethod
    @abc.abstractmethod
    def global_priors(cls, tunnel: Any, settings: Any) -> tuple[np.ndarray, np.ndarray]:
        """Prior (mean (k,), sd (k,)) of the physical globals, in their units, from the tunnel
        file (None: none) and the :class:`~fbtrack.estimate.settings.FitSettings`."""

    @classmethod
    @abc.abstractmethod
    def check_gravity(cls, down: np.ndarray, stated: Any) -> None:
        """Raise InputError if the model cannot work with gravity along the unit vector
        ``down`` (3,) (``stated``: the setting as given, for the message)."""

    @classmethod
    @abc.abstractmethod
    def initial(cls, dt: np.ndarray, settings: Any, runs: list, spans: list[tuple[int, int]],
                q: np.ndarray | None = None, qs: Any = None) -> AbstractProcessModel:
        """The model with its process noise at the settings' starting values, for the stacked
        problem with frame steps ``dt`` (T-1,) s; ``runs`` the prepared runs and ``spans`` their
        (first row, frame count); ``q``, ``qs`` explicit starting densities (None: settings)."""

    @classmethod
    @abc.abstractmethod
    def first_state_prior(cls, run: Any, mean: np.ndarray, w: np.ndarray) -> None:
        """Fill the model's own entries of a run's first-frame prior, in place: ``mean`` (d,)
        and whitening weights ``w`` (d,) (position and velocity are set by the caller)."""

    @classmethod
    @abc.abstractmethod
    def start_states(cls, x: np.ndarray, acc: np.ndarray, run: Any, tunnel: Any) -> np.ndarray:
        """Starting states (T, d) from the smoothed triangulation ``x`` (T, 6) = (p, v) and its
        acceleration ``acc`` (T, 3) (the model's own states from them)."""

    @abc.abstractmethod
    def start_path(self, run: Any, x: np.ndarray, p_tri: np.ndarray, sig: float, pairs: slice,
                   tunnel: Any, theta0: np.ndarray, down: np.ndarray) -> np.ndarray:
        """A starting path (T, d) consistent with the process model: the linear smoother of its
        noise (:mod:`fbtrack.estimate.chain`) on the triangulated positions ``p_tri`` (T, 3)
        (NaN where fewer than two views) of sd ``sig`` m, from ``x`` (T, d); ``pairs`` this run's
        rows of the per-pair arrays, ``theta0`` the globals' prior means, ``down`` gravity."""

    # --- dynamics (jax) ---------------------------------------------------------------------

    @abc.abstractmethod
    def acceleration(self, x: jnp.ndarray, u: jnp.ndarray, theta: jnp.ndarray,
                     consts: jnp.ndarray) -> jnp.ndarray:
        """Deterministic acceleration (3,) m/s^2 of state ``x`` (d,) with inputs ``u``."""

    @abc.abstractmethod
    def pair_args(self, dt: jnp.ndarray) -> tuple[jnp.ndarray, ...]:
        """The per-pair arrays (each (T-1, ...)) :meth:`pair_residual` takes after ``consts``,
        mapped over frame pairs; ``dt`` (T-1,) s is the first."""

    @abc.abstractmethod
    def pair_residual(self, x0: jnp.ndarray, x1: jnp.ndarray, u0: jnp.ndarray,
                      u1: jnp.ndarray, theta: jnp.ndarray, consts: jnp.ndarray,
                      *args: jnp.ndarray) -> jnp.ndarray:
        """Whitened process residual (m,) between the states of two neighbouring frames."""

    @abc.abstractmethod
    def valid(self, theta: jnp.ndarray) -> jnp.ndarray:
        """Whether physical globals (k,) are physically possible (emcee rejects the others)."""

    # --- process noise ----------------------------------------------------------------------

    @abc.abstractmethod
    def em_update(self, r2: np.ndarray, W2: np.ndarray, w: np.ndarray, dt: np.ndarray,
                  update_trend: bool) -> AbstractProcessModel:
        """One EM step of the process-noise scales: ``r2`` (T-1, m) the expected squared
        whitened process residuals, ``W2`` (T-1, n, n) the expected outer products of the first
        ``n_accel_rows`` rows, ``w`` (T-1,) bool the real pairs; ``update_trend``: also the
        model's slow-trend noise (the log v_T walk), where it has one."""

    @abc.abstractmethod
    def log_normaliser(self, w: np.ndarray, dt: np.ndarray) -> list[float]:
        """Terms (added in order) of the Gaussian normalisation of the process residuals over
        the real pairs ``w`` (T-1,): ``sum log |whitening|`` (the noise scales' share of the
        Laplace marginal likelihood)."""

    @abc.abstractmethod
    def trend_free(self, proc_w: np.ndarray) -> np.ndarray:
        """(T-1,) bool: the pairs whose trend noise is estimated (reference runs hold theirs)."""

    @abc.abstractmethod
    def pack(self, free: np.ndarray, update_trend: bool) -> list[np.ndarray]:
        """The log noise scales the EM and its probes move, in :meth:`scale_names`' order."""

    @abc.abstractmethod
    def unpack(self, theta: np.ndarray, dt: np.ndarray, free: np.ndarray,
               update_trend: bool) -> AbstractProcessModel:
        """The model with the log noise scales ``theta`` (as :meth:`pack`) set."""

    @abc.abstractmethod
    def scale_names(self, free: np.ndarray, update_trend: bool) -> list[str]:
        """Names of the packed scales (``q_x`` ...), as the fit summary reports them."""

    @abc.abstractmethod
    def correlation_times(self, settings: Any) -> tuple[float, ...]:
        """Candidate correlation times (s) of the random acceleration, chosen among by the
        marginal likelihood; () for white-noise acceleration (nothing to choose)."""

    @abc.abstractmethod
    def with_correlation_time(self, dt: np.ndarray, tau: float) -> AbstractProcessModel:
        """The model with its random acceleration's correlation time set to ``tau`` s."""

    @abc.abstractmethod
    def noise_summary(self, tau: float, proc_w: np.ndarray) -> dict[str, float]:
        """The process-noise values a fit reports (``FitResult.q``)."""

    @abc.abstractmethod
    def noise_notes(self, status: dict[str, str], values: dict[str, float]) -> list[str]:
        """Notes on what the determined noise scales mean for this model."""

    # --- reported quantities (numpy) --------------------------------------------------------

    @abc.abstractmethod
    def derived(self, x: np.ndarray, inputs: np.ndarray, theta: np.ndarray,
                consts: np.ndarray) -> dict[str, np.ndarray]:
        """``v_T`` and ``air_speed`` (...,) m/s of states ``x`` (..., d) with ``inputs``
        (..., n_in) and globals ``theta`` (k,) (NaN where the model has none)."""

    @abc.abstractmethod
    def laplace_derived(self, x: np.ndarray, P: np.ndarray, cross: np.ndarray,
                        P_glob: np.ndarray, phys: slice, glob_sd: np.ndarray,
                        inputs: np.ndarray, theta: np.ndarray, consts: np.ndarray
                        ) -> dict[str, np.ndarray]:
        """Columns ``v_T``, ``air_speed`` and their bounds (``_lo90`` ...) from the Laplace
        posterior: ``x`` (T, d) modes, ``P`` (T, d, d), ``cross`` (T, d, G) Cov(x, glob),
        ``P_glob`` (G, G) of the whitened globals, ``phys`` where the physical ones are,
        ``glob_sd`` (k,) their prior sds (whitened -> physical)."""

    @abc.abstractmethod
    def widen_derived(self, out: Any, bad: np.ndarray, z: np.ndarray, z_lo: np.ndarray,
                      z_hi: np.ndarray, inputs: np.ndarray, theta: np.ndarray,
                      consts: np.ndarray) -> None:
        """Widen ``v_T``/``air_speed`` bounds of table ``out`` in place at rows ``bad`` (frames
        seen by fewer than two cameras), whose height may be anywhere in ``[z_lo, z_hi]`` m
        about the mode ``z`` (:func:`fbtrack.estimate.quantities.widen_unobserved`)."""


def absent_derived(x: np.ndarray) -> dict[str, np.ndarray]:
    """``v_T`` and ``air_speed`` NaN over the frames of ``x`` (..., d): a model without them."""
    nan = np.full(np.shape(x)[:-1], np.nan)
    return {"v_T": nan, "air_speed": nan.copy()}


def absent_columns(n: int) -> dict[str, np.ndarray]:
    """NaN columns (n,) of ``v_T`` and ``air_speed`` and their bounds."""
    return {q + s: np.full(n, np.nan) for q in ("v_T", "air_speed") for s in SUFFIXES}


def linear_priors(names: tuple[str, ...], values: dict[str, tuple[float, float]]
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(mean (k,), sd (k,)) in ``names``' order from ``{name: (mean, sd)}``."""
    mean = np.array([float(values[n][0]) for n in names])
    sd = np.array([float(values[n][1]) for n in names])
    return mean, sd

