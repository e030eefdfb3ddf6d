"""Settings of the estimator (``[estimate]`` in the experiment file)."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

from fbtrack.errors import InputError

__all__ = ["FitSettings"]


@dataclass(frozen=True)
class FitSettings:
    """Tunable parts of :func:`fbtrack.estimate.fit`; defaults are physical, not tuned to a seed.

    Noise: ``pixel_sigma`` px (starting value; re-estimated per camera when
    ``estimate_noise``), ``huber_k`` (robust threshold, in sigma). Process densities
    (m^2/s^3): ``q_lateral``, ``q_vertical`` (drag model error), ``q_kinematic`` (every axis of
    the kinematic model), ``q_ballistic``; ``q_log_vt`` 1/s (random walk of log v_T);
    ``estimate_noise`` re-estimates the pixel sigmas and the process densities by EM
    (``noise_iterations`` rounds). ``g_prior`` (mean, sd) m/s^2 for the ballistic model.
    ``refine_cameras`` False holds the extrinsics at the calibration. Solver: ``solver`` ("auto":
    Gauss-Newton with a Levenberg-Marquardt fallback, "gn" or "lm"), ``max_steps``, ``rtol``,
    ``atol``; ``pad_multiple`` pads T so that runs of similar
    length share one compilation. MCMC: ``walkers``, ``target_ess``, ``min_steps``,
    ``max_steps_mcmc``, ``max_seconds``, ``n_propagate`` posterior samples propagated to the
    per-frame quantities, ``seed``.
    """

    pixel_sigma: float = 1.0
    huber_k: float = 3.0
    q_lateral: float = 0.02
    q_vertical: float = 0.02
    q_kinematic: float = 0.5
    q_ballistic: float = 1e-4
    q_log_vt: float = 2e-4
    estimate_noise: bool = True
    noise_iterations: int = 3
    g_prior: tuple[float, float] = (9.0, 3.0)
    refine_cameras: bool = True
    solver: str = "auto"
    max_steps: int = 200
    rtol: float = 1e-7
    atol: float = 1e-7
    pad_multiple: int = 128
    walkers: int = 16
    target_ess: int = 1000
    min_steps: int = 300
    max_steps_mcmc: int = 6000
    max_seconds: float = 120.0
    n_propagate: int = 200
    seed: int = 0

    @classmethod
    def from_mapping(cls, data: dict[str, Any], path=None) -> FitSettings:
        """Build from an ``[estimate]`` table; unknown keys raise InputError naming them."""
        names = {f.name for f in fields(cls)}
        bad = sorted(set(data) - names)
        if bad:
            raise InputError(f"[estimate]: unknown settings {bad}", path)
        kw = dict(data)
        if "g_prior" in kw:
            kw["g_prior"] = tuple(kw["g_prior"])
        return cls(**kw)

    def __post_init__(self) -> None:
        if self.solver not in ("auto", "lm", "gn"):
            raise InputError(f"[estimate] solver must be 'auto', 'lm' or 'gn', got "
                             f"{self.solver!r}")
        for name in ("pixel_sigma", "huber_k", "q_lateral", "q_vertical", "q_kinematic",
                     "q_ballistic", "q_log_vt"):
            if not getattr(self, name) > 0:
                raise InputError(f"[estimate] {name} must be > 0")
