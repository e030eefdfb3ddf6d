"""Per-frame reported quantities and their intervals.

Names (SI): ``x, y, z`` m, ``vx, vy, vz`` m/s, ``speed`` = |v| m/s, ``v_T`` m/s (drag model),
``air_speed`` m/s (axis air speed at the brand's height, drag model). Intervals: median and the
5/95 % and 2.5/97.5 % quantiles (columns ``<name>``, ``<name>_lo90``, ``<name>_hi90``,
``<name>_lo95``, ``<name>_hi95``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
from scipy.stats import norm

from fbtrack.estimate.dynamics import air_speed

jax.config.update("jax_enable_x64", True)

QUANTITIES = ("x", "y", "z", "vx", "vy", "vz", "speed", "v_T", "air_speed")
LEVELS = {"": 0.5, "_lo90": 0.05, "_hi90": 0.95, "_lo95": 0.025, "_hi95": 0.975}

__all__ = ["QUANTITIES", "LEVELS", "laplace_table", "sample_table", "derived"]


def derived(x: np.ndarray, fan: np.ndarray, coef: np.ndarray, consts: np.ndarray,
            model: str) -> dict[str, np.ndarray]:
    """The nine quantities of states ``x`` (..., d) (NaN for v_T and air_speed without drag)."""
    out = {n: x[..., i] for i, n in enumerate(("x", "y", "z", "vx", "vy", "vz"))}
    out["speed"] = np.linalg.norm(x[..., 3:6], axis=-1)
    if model == "drag":
        out["v_T"] = np.exp(x[..., 6])
        out["air_speed"] = np.asarray(air_speed(x[..., 2], fan, coef, consts))
    else:
        out["v_T"] = np.full(x.shape[:-1], np.nan)
        out["air_speed"] = np.full(x.shape[:-1], np.nan)
    return out


def _gaussian_columns(name: str, mean: np.ndarray, sd: np.ndarray, out: dict) -> None:
    for suffix, p in LEVELS.items():
        out[name + suffix] = mean + norm.ppf(p) * sd


def laplace_table(time: np.ndarray, x: np.ndarray, P: np.ndarray, cross: np.ndarray,
                  P_glob: np.ndarray, air_idx: slice | None, air_sd: np.ndarray,
                  fan: np.ndarray, coef: np.ndarray, consts: np.ndarray,
                  model: str) -> pd.DataFrame:
    """Intervals from the Gaussian (Laplace) posterior: exact for x..vz, lognormal for v_T,
    delta method for speed and air speed (the latter with the air-mapping uncertainty)."""
    out: dict[str, np.ndarray] = {"time": time}
    sd = np.sqrt(np.clip(np.diagonal(P, axis1=1, axis2=2), 0, None))
    for i, n in enumerate(("x", "y", "z", "vx", "vy", "vz")):
        _gaussian_columns(n, x[:, i], sd[:, i], out)
    v = x[:, 3:6]
    sp = np.linalg.norm(v, axis=1)
    gdir = v / np.maximum(sp, 1e-12)[:, None]
    sp_sd = np.sqrt(np.einsum("ti,tij,tj->t", gdir, P[:, 3:6, 3:6], gdir))
    _gaussian_columns("speed", sp, sp_sd, out)
    if model == "drag":
        for suffix, p in LEVELS.items():
            out["v_T" + suffix] = np.exp(x[:, 6] + norm.ppf(p) * sd[:, 6])
        u = np.asarray(air_speed(jnp.asarray(x[:, 2]), jnp.asarray(fan), jnp.asarray(coef),
                                 jnp.asarray(consts)))
        dz = np.asarray(jax.vmap(jax.grad(lambda z, f: air_speed(z, f, coef, consts)))(
            jnp.asarray(x[:, 2]), jnp.asarray(fan)))
        dc = np.asarray(jax.vmap(jax.grad(lambda c, z, f: air_speed(z, f, c, consts)),
                                 in_axes=(None, 0, 0))(jnp.asarray(coef), jnp.asarray(x[:, 2]),
                                                       jnp.asarray(fan)))
        dc = dc * air_sd[None, :]  # per whitened air global
        var = dz ** 2 * P[:, 2, 2]
        if air_idx is not None:
            Pa = P_glob[air_idx, air_idx]
            ca = cross[:, 2, air_idx]
            var = var + 2 * dz * np.einsum("ti,ti->t", ca, dc) + np.einsum(
                "ti,ij,tj->t", dc, Pa, dc)
        _gaussian_columns("air_speed", u, np.sqrt(np.clip(var, 0, None)), out)
    else:
        for suffix in LEVELS:
            out["v_T" + suffix] = np.full(len(time), np.nan)
            out["air_speed" + suffix] = np.full(len(time), np.nan)
    return pd.DataFrame(out)


def sample_table(time: np.ndarray, means: np.ndarray, P: np.ndarray, fans: np.ndarray,
                 coefs: np.ndarray, consts: np.ndarray, model: str, draws: int = 5,
                 seed: int = 0, chunk: int = 512) -> pd.DataFrame:
    """Intervals from a mixture: for each of S posterior samples of the globals, the path mode
    ``means[s]`` (S, T, d) and the conditional per-frame covariance ``P`` (T, d, d); ``draws``
    Gaussian draws per sample and frame, all nine quantities computed per draw."""
    rng = np.random.default_rng(seed)
    S, T, d = means.shape
    L = np.linalg.cholesky(P + 1e-18 * np.eye(d))
    cols: dict[str, list[np.ndarray]] = {n + s: [] for n in QUANTITIES for s in LEVELS}
    for a in range(0, T, chunk):
        b = min(T, a + chunk)
        eps = rng.standard_normal((S, draws, b - a, d))
        xs = means[:, None, a:b] + np.einsum("tij,sktj->skti", L[a:b], eps)
        fan = np.broadcast_to(fans[None, None, a:b], xs.shape[:-1])
        qs = {n: [] for n in QUANTITIES}
        for s in range(S):
            dq = derived(xs[s], fan[s], coefs[s], consts, model)
            for n in QUANTITIES:
                qs[n].append(dq[n])
        for n in QUANTITIES:
            arr = np.concatenate(qs[n], axis=0)  # (S * draws, b - a)
            if model != "drag" and n in ("v_T", "air_speed"):
                for suffix in LEVELS:
                    cols[n + suffix].append(np.full(b - a, np.nan))
                continue
            qv = np.quantile(arr, list(LEVELS.values()), axis=0)
            for k, suffix in enumerate(LEVELS):
                cols[n + suffix].append(qv[k])
    out = {"time": time}
    out.update({k: np.concatenate(v) for k, v in cols.items()})
    return pd.DataFrame(out)
