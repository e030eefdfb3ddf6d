"""Air fields for the transport models: still air, a uniform wind, the tunnel's axial flow and an
atmospheric boundary-layer wind with turbulence.

The interface every transport model relies on: an air field is an :class:`equinox.Module`
(subclass of :class:`AbstractAirField`) with ``field(t, x) -> u``, ``t`` a scalar (s), ``x``
shape (3,) the position (m), ``u`` shape (3,) the air velocity (m/s). Fields are jax-traceable
(``jit``, ``grad``, ``vmap`` over positions, times or whole fields built inside ``vmap``).

- :class:`StillAir`, :class:`UniformAir`.
- :class:`TunnelAir`: the tunnel frame (docs/conventions.md; z up along the flow). Axial speed
  by continuity through the diverging section with the estimator's mapping
  ``u(z, f) = (k0 + k1 z) (a f + b) (s(z_ref) / s(z))**2`` (``s(z) = s0 + 2 z tan(theta)``,
  :meth:`fbtrack.geometry.Tunnel.air_speed`, :func:`fbtrack.estimate.dynamics.air_speed`), the
  fan setting ``f(t)`` piecewise linear in time (``jnp.interp`` between knots).
- :class:`BoundaryLayerWind`: a ground frame with the same axes convention (z up, height above
  the ground; x, y horizontal). Mean wind ``U(z)`` along a stated horizontal direction
  (:class:`LogProfile` or :class:`PowerProfile`, both with a displacement height) plus, optionally,
  :class:`FourierTurbulence`: a sum of random Fourier modes whose one-point frequency spectrum is
  Kaimal or von Karman, deterministic given a PRNG key.

Constructors that take numbers from files (``TunnelAir.from_tunnel`` ...) switch jax to float64
(the transport models integrate in float64); the modules themselves follow their inputs' dtype.
"""

from __future__ import annotations

import abc
import json
import math
from collections.abc import Mapping
from functools import lru_cache, partial
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from fbtrack._jax import enable_x64
from fbtrack.errors import InputError

__all__ = ["KARMAN", "AbstractAirField", "StillAir", "UniformAir", "TunnelAir", "LogProfile",
           "PowerProfile", "FourierTurbulence", "BoundaryLayerWind", "lagged_fan_knots",
           "air_coefficients_from_fit"]

#: von Karman constant of the log law.
KARMAN = 0.41
#: Order of the tunnel mapping's coefficients (as the estimator's ``AIR_NAMES``).
AIR_COEFFICIENTS = ("fan_gain", "fan_offset", "core_factor", "core_slope")


class AbstractAirField(eqx.Module):
    """An air velocity field ``u = field(t, x)``: ``t`` scalar s, ``x`` (3,) m, ``u`` (3,) m/s."""

    @abc.abstractmethod
    def __call__(self, t: jax.Array | float, x: jax.Array) -> jax.Array:
        """Air velocity (3,) m/s at time ``t`` (s) and position ``x`` (3,) m."""


class StillAir(AbstractAirField):
    """No wind anywhere: ``u = 0``."""

    def __call__(self, t: jax.Array | float, x: jax.Array) -> jax.Array:
        x = jnp.asarray(x)
        return jnp.zeros(3, dtype=jnp.result_type(x.dtype, jnp.float32))


class UniformAir(AbstractAirField):
    """The same air velocity ``velocity`` (3,) m/s everywhere and always."""

    velocity: jax.Array

    def __init__(self, velocity: jax.Array | np.ndarray | tuple[float, float, float]) -> None:
        v = jnp.asarray(velocity, dtype=float)
        if v.shape != (3,):
            raise ValueError(f"UniformAir: velocity must have shape (3,), got {v.shape}")
        self.velocity = v

    def __call__(self, t: jax.Array | float, x: jax.Array) -> jax.Array:
        return self.velocity


# ---------------------------------------------------------------------------------------------
# The tunnel
# ---------------------------------------------------------------------------------------------
class TunnelAir(AbstractAirField):
    """The tunnel's axial air velocity ``(0, 0, u(z, f(t)))`` (m/s) in the tunnel frame.

    Fields: ``side_base`` s0 (m, side at z = 0), ``tan2`` = 2 tan(theta) (the side grows by
    ``tan2`` m per m of height), ``z_ref`` (m, the mapping's reference height), ``coef`` (4,) =
    (fan_gain (m/s)/%, fan_offset m/s, core_factor, core_slope 1/m), ``fan_times`` (K,) s
    increasing and ``fan_settings`` (K,) %: the knots of the piecewise-linear fan setting (held
    constant before the first and after the last knot). The mapping is extrapolated outside the
    section (z < 0 or above its exit) as it is written; the lateral profile (the faster
    near-wall flow) is not modelled: the air is axial and uniform across the section.
    """

    side_base: float
    tan2: float
    z_ref: float
    coef: jax.Array
    fan_times: jax.Array
    fan_settings: jax.Array

    def __init__(self, side_base: float, tan2: float, z_ref: float,
                 coef: jax.Array | np.ndarray, fan_times: jax.Array | np.ndarray,
                 fan_settings: jax.Array | np.ndarray) -> None:
        self.side_base, self.tan2, self.z_ref = side_base, tan2, z_ref
        self.coef = jnp.asarray(coef, dtype=float)
        self.fan_times = jnp.atleast_1d(jnp.asarray(fan_times, dtype=float))
        self.fan_settings = jnp.atleast_1d(jnp.asarray(fan_settings, dtype=float))
        if self.coef.shape != (4,):
            raise ValueError(f"TunnelAir: coef must have shape (4,), got {self.coef.shape}")
        if self.fan_times.shape != self.fan_settings.shape or self.fan_times.ndim != 1:
            raise ValueError("TunnelAir: fan_times and fan_settings must be 1-D of one length, "
                             f"got {self.fan_times.shape} and {self.fan_settings.shape}")

    # -- constructors ---------------------------------------------------------------------------
    @classmethod
    def from_tunnel(cls, tunnel, fan_times: np.ndarray | float, fan_settings: np.ndarray | None
                    = None, coefficients: Mapping[str, float] | None = None) -> TunnelAir:
        """The air of ``tunnel`` (:class:`fbtrack.geometry.Tunnel`) for a fan setting given at
        knots ``fan_times`` (K,) s, ``fan_settings`` (K,) % (one number alone: a constant
        setting), with the tunnel's mapping coefficients or, by name, ``coefficients`` (e.g. a
        fit's posterior: :func:`air_coefficients_from_fit`)."""
        enable_x64()
        if fan_settings is None:  # a constant setting
            fan_times, fan_settings = np.zeros(1), np.atleast_1d(np.asarray(fan_times, float))
        t = np.atleast_1d(np.asarray(fan_times, float))
        f = np.atleast_1d(np.asarray(fan_settings, float))
        if t.shape != f.shape or t.ndim != 1 or not (np.all(np.isfinite(t))
                                                    and np.all(np.isfinite(f))):
            raise ValueError("TunnelAir.from_tunnel: fan_times and fan_settings must be finite "
                             f"1-D arrays of one length, got {t.shape} and {f.shape}")
        if np.any(np.diff(t) <= 0):
            raise ValueError("TunnelAir.from_tunnel: fan_times must be strictly increasing")
        base = tunnel.air.coefficients()
        if coefficients is not None:
            unknown = sorted(set(coefficients) - set(AIR_COEFFICIENTS))
            if unknown:
                raise ValueError(f"TunnelAir.from_tunnel: unknown coefficient(s) {unknown}; "
                                 f"known: {list(AIR_COEFFICIENTS)}")
            base.update({k: float(v) for k, v in coefficients.items()})
        coef = np.array([base[k] for k in AIR_COEFFICIENTS], float)
        return cls(float(tunnel.side_base), float(2.0 * tunnel.tan_theta),
                   float(tunnel.air.z_ref), coef, t, f)

    @classmethod
    def from_fan_log(cls, tunnel, log, lag: float | None = None, t_end: float | None = None,
                     dt: float = 0.02, coefficients: Mapping[str, float] | None = None
                     ) -> TunnelAir:
        """The air of ``tunnel`` under a step fan log as the estimator sees it: each logged
        change followed with the first-order flow lag ``lag`` s (default the tunnel's
        ``air.flow_lag``), sampled every ``dt`` s up to ``t_end`` (default: 10 lags after the
        last change) plus at every change, and linear in between (:func:`lagged_fan_knots`).
        ``log``: a :class:`fbtrack.io.fanlog.FanLog` or anything with ``times`` and
        ``settings`` (s since insertion, %)."""
        lag = float(tunnel.air.flow_lag if lag is None else lag)
        t, f = lagged_fan_knots(np.asarray(log.times, float), np.asarray(log.settings, float),
                                lag, t_end=t_end, dt=dt)
        return cls.from_tunnel(tunnel, t, f, coefficients)

    # -- evaluation -----------------------------------------------------------------------------
    def fan(self, t: jax.Array | float) -> jax.Array:
        """Fan setting (%) at time(s) ``t`` (s): piecewise linear between the knots."""
        return jnp.interp(t, self.fan_times, self.fan_settings)

    def speed(self, z: jax.Array | float, fan: jax.Array | float) -> jax.Array:
        """Axial air speed (m/s) at height(s) ``z`` (m) for fan setting(s) ``fan`` (%)."""
        c = self.coef
        ratio = ((self.side_base + self.tan2 * self.z_ref) / (self.side_base + self.tan2 * z)) ** 2
        return (c[2] + c[3] * z) * (c[0] * fan + c[1]) * ratio

    def __call__(self, t: jax.Array | float, x: jax.Array) -> jax.Array:
        x = jnp.asarray(x)
        uz = self.speed(x[2], self.fan(t))
        zero = jnp.zeros((), uz.dtype)
        return jnp.stack([zero, zero, uz])


def lagged_fan_knots(log_times: np.ndarray, log_settings: np.ndarray, lag: float,
                     t_end: float | None = None, dt: float = 0.02
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Knots (times (K,) s, settings (K,) %) of the effective fan setting of a step log.

    The air follows each change of the log (``log_times`` (N,) s increasing, ``log_settings``
    (N,) %) with a first-order lag of time constant ``lag`` s (0: instantly), the same law as
    :func:`fbtrack.estimate.dynamics.lagged_fan`; it is sampled from the first entry to ``t_end``
    (default: 10 lags, at least 1 s, after the last entry) every ``dt`` s and at each change (and
    just before it when ``lag`` is 0, so the step stays a step). Linear interpolation between
    knots is within ``dt**2 |df| / (8 lag**2)`` of the exponential.
    """
    lt = np.asarray(log_times, float).reshape(-1)
    ls = np.asarray(log_settings, float).reshape(-1)
    if lt.shape != ls.shape or len(lt) == 0:
        raise ValueError("lagged_fan_knots: log_times and log_settings must be non-empty and of "
                         "one length")
    if np.any(np.diff(lt) <= 0) or not np.all(np.isfinite(lt)) or not np.all(np.isfinite(ls)):
        raise ValueError("lagged_fan_knots: log times must be finite and strictly increasing")
    if not dt > 0 or lag < 0:
        raise ValueError(f"lagged_fan_knots: need dt > 0 and lag >= 0, got dt={dt}, lag={lag}")
    end = float(lt[-1] + max(10.0 * lag, 1.0)) if t_end is None else float(t_end)
    grid = [np.arange(lt[0], end, dt), [end], lt[(lt >= lt[0]) & (lt <= end)]]
    if lag == 0:
        grid.append(lt[1:][lt[1:] <= end] - 1e-9)
    t = np.unique(np.concatenate(grid))
    out = np.full(t.shape, ls[0])
    for t_i, df in zip(lt[1:], np.diff(ls), strict=True):
        if df == 0.0:
            continue
        age = t - t_i
        resp = (np.where(age > 0, 1.0 - np.exp(-np.maximum(age, 0.0) / lag), 0.0) if lag > 0
                else (age >= 0).astype(float))
        out = out + df * resp
    return t, out


def air_coefficients_from_fit(path: str | Path, stat: str = "median") -> dict[str, float]:
    """The tunnel mapping's coefficients a fit estimated, from its ``fit_summary.json`` (the
    file or its folder): per coefficient ``stat`` (``median`` of emcee, or ``map``; ``median``
    falls back to ``map`` where the fit ran no emcee)."""
    path = Path(path)
    if path.is_dir():
        path = path / "fit_summary.json"
    if not path.is_file():
        raise InputError("fit summary not found (run 'fbtrack fit' first)", path)
    try:
        glob = json.loads(path.read_text())["globals"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"cannot read the fit's 'globals': {exc}", path) from None
    out = {}
    for name in AIR_COEFFICIENTS:
        entry = glob.get(name) if isinstance(glob, Mapping) else None
        if not isinstance(entry, Mapping):
            raise InputError(f"globals.{name} missing (not a drag fit in a tunnel?)", path)
        value = entry.get(stat, entry.get("map") if stat == "median" else None)
        if not isinstance(value, int | float) or not math.isfinite(value):
            raise InputError(f"globals.{name}.{stat} missing or not a finite number", path)
        out[name] = float(value)
    return out


# ---------------------------------------------------------------------------------------------
# The atmospheric boundary layer
# ---------------------------------------------------------------------------------------------
class LogProfile(eqx.Module):
    """Neutral log law ``U(z) = (u*/kappa) ln((z - d)/z0)`` for ``z - d > z0``, 0 below.

    ``friction_velocity`` u* (m/s), ``roughness_length`` z0 (m), ``displacement`` d (m, the
    zero-plane displacement of a canopy), kappa = :data:`KARMAN`.
    """

    friction_velocity: float
    roughness_length: float
    displacement: float = 0.0

    def __check_init__(self) -> None:
        if _concrete(self.roughness_length) and not float(self.roughness_length) > 0:
            raise ValueError(f"LogProfile: roughness_length must be > 0, got "
                             f"{self.roughness_length}")

    @classmethod
    def from_reference(cls, speed: float, height: float, roughness_length: float,
                       displacement: float = 0.0) -> LogProfile:
        """The log law through ``speed`` (m/s) at ``height`` (m), e.g. the 10 m wind."""
        if not height - displacement > roughness_length:
            raise ValueError("LogProfile.from_reference: height - displacement must exceed the "
                             "roughness length")
        u_star = KARMAN * speed / math.log((height - displacement) / roughness_length)
        return cls(u_star, roughness_length, displacement)

    def speed(self, z: jax.Array | np.ndarray | float) -> jax.Array | np.ndarray:
        """Mean wind speed (m/s) at height(s) ``z`` (m above the ground); numpy in, numpy
        out (analysis code), jax otherwise."""
        xp = _xp(z)
        zeta = xp.maximum((xp.asarray(z, dtype=float) - self.displacement)
                          / self.roughness_length, 1.0)
        return self.friction_velocity / KARMAN * xp.log(zeta)


class PowerProfile(eqx.Module):
    """Power law ``U(z) = U_ref ((z - d)/(z_ref - d))**alpha`` for ``z > d``, 0 below.

    ``reference_speed`` U_ref (m/s) at ``reference_height`` z_ref (m), ``exponent`` alpha
    (about 0.14 over open country, 0.3 over forest), ``displacement`` d (m).
    """

    reference_speed: float
    reference_height: float
    exponent: float
    displacement: float = 0.0

    def __check_init__(self) -> None:
        if (_concrete(self.reference_height) and _concrete(self.displacement)
                and not float(self.reference_height) > float(self.displacement)):
            raise ValueError("PowerProfile: reference_height must exceed the displacement")

    def speed(self, z: jax.Array | np.ndarray | float) -> jax.Array | np.ndarray:
        """Mean wind speed (m/s) at height(s) ``z`` (m above the ground); numpy in, numpy
        out (analysis code), jax otherwise."""
        xp = _xp(z)
        h = xp.asarray(z, dtype=float) - self.displacement
        safe = xp.where(h > 0, h, 1.0)  # no 0**alpha: its gradient is infinite
        ratio = safe / (self.reference_height - self.displacement)
        return xp.where(h > 0, self.reference_speed * ratio ** self.exponent, 0.0)


def _xp(z):
    """numpy for numpy arrays (no jax dispatch in numpy code), jax.numpy for anything else
    (jax arrays, tracers, Python numbers)."""
    return np if isinstance(z, np.ndarray | np.generic) else jnp


def _concrete(value) -> bool:
    try:
        float(value)
    except (TypeError, jax.errors.ConcretizationTypeError):
        return False
    return True


#: One-point frequency spectra f S(f) / sigma^2 as functions of n = f L / U (IEC 61400-1 forms).
SPECTRA = ("kaimal", "von_karman")
#: IEC 61400-1 Kaimal ratios: sigma_v / sigma_u, sigma_w / sigma_u and L_v / L_u, L_w / L_u.
SIGMA_RATIOS = (1.0, 0.8, 0.5)
LENGTH_RATIOS = (1.0, 2.7 / 8.1, 0.66 / 8.1)


class FourierTurbulence(eqx.Module):
    """Random Fourier modes: the turbulent part (3,) of a wind, relative to its mean speed.

    Component i (0 along the wind, 1 across it (z x along), 2 vertical) is
    ``I_i sqrt(2/N) sum_n cos(k_in . x - 2 pi f_in t + phi_in)`` times the local mean speed, so
    its variance is ``(I_i U)**2`` and its intensity ``I_i``, whatever the seed (each mode
    carries 1/N of the variance). Frequencies ``f_in`` are drawn from the one-point spectrum
    (Kaimal or von Karman), so the spectrum at a fixed point is the target's (truncated at
    ``f_max`` and renormalised: the requested intensity is the resolved one). Wavevectors follow
    Taylor's frozen turbulence, ``k = 2 pi f / U_c (e + eta)`` with ``eta`` a random transverse
    unit-variance offset: the field is frozen when convected at ``U_c``, and decorrelates across
    the wind over about the along-wind scale (an approximation: only the one-point spectrum is
    matched by construction).

    Arrays: ``intensity`` (3,), ``frequencies`` (3, N) Hz, ``wavevectors`` (3, N, 3) rad/m in the
    (along, across, vertical) basis, ``phases`` (3, N) rad.
    """

    intensity: jax.Array
    frequencies: jax.Array
    wavevectors: jax.Array
    phases: jax.Array

    @classmethod
    def generate(cls, key: jax.Array, intensity: float | jax.Array, length_scale: float,
                 convection_speed: float | jax.Array, spectrum: str = "kaimal",
                 n_modes: int = 256, f_max: float = 5.0,
                 sigma_ratios: tuple[float, float, float] = SIGMA_RATIOS,
                 length_ratios: tuple[float, float, float] = LENGTH_RATIOS
                 ) -> FourierTurbulence:
        """Draw the modes from PRNG ``key`` (jax-traceable: ``vmap`` over keys works).

        ``intensity``: along-wind turbulence intensity sigma_u / U; the other components get
        ``sigma_ratios`` times it. ``length_scale``: along-wind integral length L_u (m; the
        other components ``length_ratios`` times it). ``convection_speed`` U_c (m/s): the mean
        speed the spectrum refers to. ``spectrum``: ``kaimal`` (S(f) = 4 sigma^2 (L/U) /
        (1 + 6 f L/U)^(5/3)) or ``von_karman`` (S(f) = 4 sigma^2 (L/U) /
        (1 + 70.8 (f L/U)^2)^(5/6), its longitudinal form used for all three components).
        ``n_modes`` per component; ``f_max`` (Hz) the highest frequency kept (a brand responds
        over tenths of a second; faster modes only slow an adaptive integrator).
        """
        if spectrum not in SPECTRA:
            raise ValueError(f"FourierTurbulence: unknown spectrum {spectrum!r}; one of {SPECTRA}")
        if n_modes < 1 or not f_max > 0 or not length_scale > 0:
            raise ValueError("FourierTurbulence: need n_modes >= 1, f_max > 0, length_scale > 0")
        if _concrete(intensity) and float(intensity) < 0:
            raise ValueError(f"FourierTurbulence: intensity must be >= 0, got {intensity}")
        arrays = _draw_modes(key, jnp.asarray(intensity, dtype=float),
                             jnp.asarray(convection_speed, dtype=float), float(length_scale),
                             spectrum, int(n_modes), float(f_max), tuple(map(float, sigma_ratios)),
                             tuple(map(float, length_ratios)))
        return cls(*arrays)

    def __call__(self, t: jax.Array | float, xi: jax.Array) -> jax.Array:
        """Fluctuation (3,) in units of the mean speed, (along, across, vertical), at time
        ``t`` s and position ``xi`` (3,) m in the (along, across, vertical) basis."""
        n = self.frequencies.shape[-1]
        arg = self.wavevectors @ xi - 2.0 * jnp.pi * self.frequencies * t + self.phases
        return self.intensity * jnp.sqrt(2.0 / n) * jnp.sum(jnp.cos(arg), axis=-1)


@partial(jax.jit, static_argnums=(3, 4, 5, 6, 7, 8))
def _draw_modes(key: jax.Array, intensity: jax.Array, uc: jax.Array, length_scale: float,
                spectrum: str, n_modes: int, f_max: float, sigma_ratios: tuple[float, ...],
                length_ratios: tuple[float, ...]
                ) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """The arrays of :class:`FourierTurbulence` (one compiled graph: drawing them op by op
    costs seconds of dispatch)."""
    k_f, k_eta, k_phi = jax.random.split(key, 3)
    a = length_scale * jnp.asarray(length_ratios, dtype=float)[:, None] / uc  # L/U (3, 1) s
    if spectrum == "kaimal":
        # Pareto II in w = 6 a f with shape 2/3: inverse CDF of U(0, F(f_max)).
        q_max = 1.0 - (1.0 + 6.0 * a * f_max) ** (-2.0 / 3.0)
        q = jax.random.uniform(k_f, (3, n_modes)) * q_max
        freq = ((1.0 - q) ** -1.5 - 1.0) / (6.0 * a)
    else:
        # x = sqrt(70.8) a f has density ~ (1 + x^2)^(-5/6): inverse CDF of U(0, F(x_max)).
        x_max = math.sqrt(70.8) * a * f_max
        q = jax.random.uniform(k_f, (3, n_modes)) * _von_karman_cdf(x_max)
        freq = _von_karman_ppf(q) / (math.sqrt(70.8) * a)
    eta = jax.random.normal(k_eta, (3, n_modes, 2))
    direction = jnp.concatenate([jnp.ones((3, n_modes, 1)), eta], axis=-1)
    wavevectors = (2.0 * jnp.pi * freq / uc)[..., None] * direction
    phases = jax.random.uniform(k_phi, (3, n_modes), maxval=2.0 * jnp.pi)
    inten = intensity * jnp.asarray(sigma_ratios, dtype=float)
    return inten, freq, wavevectors, phases


@lru_cache(maxsize=1)
def _von_karman_table() -> tuple[np.ndarray, np.ndarray]:
    """(CDF, log x) on a log grid of x = sqrt(70.8) f L / U for the von Karman density
    ~ (1 + x^2)^(-5/6): x = |t| / sqrt(nu), t Student's with nu = 2/3, whose |t| CDF is
    1 - I_{nu / (nu + t^2)}(nu / 2, 1 / 2). Inverting by table keeps drawing cheap and traceable
    (relative error of x below 1e-5)."""
    from scipy.special import betainc

    nu = 2.0 / 3.0
    log_x = np.linspace(math.log(1e-9), math.log(1e9), 8001)
    t2 = np.exp(2.0 * log_x) * nu
    return 1.0 - betainc(nu / 2.0, 0.5, nu / (nu + t2)), log_x


def _von_karman_cdf(x: jax.Array) -> jax.Array:
    cdf, log_x = _von_karman_table()
    return jnp.interp(jnp.log(x), log_x, cdf)


def _von_karman_ppf(q: jax.Array) -> jax.Array:
    cdf, log_x = _von_karman_table()
    return jnp.exp(jnp.interp(q, cdf, log_x))


class BoundaryLayerWind(AbstractAirField):
    """Atmospheric boundary-layer wind in a ground frame (z up, m above the ground):
    ``u = U(z) (e + u'(t, x))`` with ``U`` the mean ``profile`` (:class:`LogProfile` or
    :class:`PowerProfile`), ``e`` = ``direction`` (3,) the horizontal unit vector the wind blows
    towards, and ``u'`` the optional :class:`FourierTurbulence` (components along ``e``, along
    ``z x e`` and vertical; zero mean, intensities relative to the local mean speed).
    """

    profile: LogProfile | PowerProfile
    direction: jax.Array
    turbulence: FourierTurbulence | None = None

    def __init__(self, profile: LogProfile | PowerProfile,
                 direction: jax.Array | np.ndarray | tuple[float, ...] = (1.0, 0.0, 0.0),
                 turbulence: FourierTurbulence | None = None) -> None:
        try:  # concrete (the usual case): check and normalise in numpy, no dispatch
            d = np.asarray(direction, dtype=float)
        except (TypeError, jax.errors.TracerArrayConversionError):
            d = None
        if d is None:  # traced inside a transform: trust the caller
            d = jnp.asarray(direction, dtype=float)
            self.direction = d / jnp.linalg.norm(d)
        else:
            if d.shape == (2,):
                d = np.append(d, 0.0)
            if d.shape != (3,):
                raise ValueError("BoundaryLayerWind: direction must have 2 or 3 components, "
                                 f"got shape {d.shape}")
            if abs(d[2]) > 1e-12 or math.hypot(d[0], d[1]) == 0:
                raise ValueError("BoundaryLayerWind: direction must be horizontal and non-zero "
                                 f"(z component 0), got {d.tolist()}")
            self.direction = jnp.asarray(d / np.linalg.norm(d))
        self.profile = profile
        self.turbulence = turbulence

    @classmethod
    def turbulent(cls, profile: LogProfile | PowerProfile, key: jax.Array,
                  intensity: float | jax.Array,
                  direction: jax.Array | np.ndarray | tuple[float, ...] = (1.0, 0.0, 0.0),
                  height: float = 10.0, length_scale: float | None = None,
                  spectrum: str = "kaimal", n_modes: int = 256, f_max: float = 5.0
                  ) -> BoundaryLayerWind:
        """A wind with turbulence of along-wind intensity ``intensity`` (sigma_u / U), drawn
        from ``key``. The spectrum refers to ``height`` (m): convection speed ``U(height)``,
        along-wind length ``length_scale`` (default IEC 61400-1: ``8.1 * 0.7 * min(height,
        60)`` m). See :meth:`FourierTurbulence.generate`; traceable in ``key`` and ``intensity``
        (``jax.vmap`` over seeds builds an ensemble of fields)."""
        enable_x64()
        if length_scale is None:
            length_scale = 8.1 * 0.7 * min(float(height), 60.0)
        uc = profile.speed(height)
        if _concrete(uc) and not float(uc) > 0:
            raise ValueError(f"BoundaryLayerWind.turbulent: the mean speed at height {height} m "
                             "is 0 (below the roughness length or displacement)")
        turb = FourierTurbulence.generate(key, intensity, length_scale, uc, spectrum, n_modes,
                                          f_max)
        return cls(profile, direction, turb)

    def mean_speed(self, z: jax.Array | float) -> jax.Array:
        """Mean horizontal wind speed (m/s) at height(s) ``z`` (m above the ground)."""
        return self.profile.speed(z)

    def __call__(self, t: jax.Array | float, x: jax.Array) -> jax.Array:
        x = jnp.asarray(x, dtype=float)
        e = self.direction
        up = jnp.array([0.0, 0.0, 1.0], dtype=e.dtype)
        across = jnp.cross(up, e)
        mean = self.profile.speed(x[2])
        if self.turbulence is None:
            return mean * e
        basis = jnp.stack([e, across, up])  # rows: along, across, vertical
        fluct = self.turbulence(t, basis @ x)
        return mean * (e + basis.T @ fluct)
