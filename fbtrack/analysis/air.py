"""The air density of a run with its uncertainty, and what it does to v_T in standard air and to
the drag characteristic C_d A / m.

The density is the moist-air formula of :func:`fbtrack.physics.air_density` at the
environment log's mean state (the room sensors preferred, as the fit's reference runs read it:
:func:`fbtrack.estimate.reference.air_state_from_log`). Its uncertainty has two parts per
variable (temperature T, pressure p, relative humidity RH), added in quadrature:

- the sensor's own: a datasheet's accuracy ``+-a`` read as a rectangular distribution, 1-sigma
  ``a / sqrt(3)`` (GUM, JCGM 100:2008, 4.3.7). The defaults are a Campbell Scientific logger's
  usual room sensors: the CS215 probe, T +-0.4 deg C over +5 to +40 deg C and RH +-4 % over 0-100
  % RH, and the CS100 barometer, +-1.0 hPa over 0 to 40 deg C. A calibration is systematic: it
  does not average down over the log's samples. Override them in the experiment file's
  ``[analyse]``: ``air_temperature_sd`` (K), ``air_pressure_sd`` (Pa), ``air_humidity_sd``
  (a fraction, 0..1, like ``[reference] air_humidity``);
- the log's variation over the run: the samples' standard deviation (the air the brand fell
  through was any of them; the mean stands for all).

Propagated linearly, with the formula's partial derivatives in closed form
(:func:`density_partials`): ``sd_rho^2 = sum_i (d rho / d x_i)^2 sd_i^2``. The quantities of a
run scale as powers of v_T and rho, ``q = K v_T^a rho^b`` (v_T in standard air: a = 1, b = 1/2;
C_d A / m: a = -2, b = -1), so their intervals combine in logs (:func:`combined_interval`): each
end's distance from the median in ``ln q`` is the quadrature sum of v_T's (from its 90 %
interval, ends swapped where ``a < 0``) and rho's (``z_90 |b| sd_rho / rho``). Exact for
log-normal v_T and rho, and the density's part is a per-mille effect beside v_T's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fbtrack.errors import InputError

__all__ = ["AIR_SENSOR_SOURCE", "DEFAULT_HUMIDITY_SD", "DEFAULT_PRESSURE_SD",
           "DEFAULT_TEMPERATURE_SD", "AirDensity", "SensorAccuracy", "air_density_from_log",
           "combined_interval", "density_partials", "density_sd"]

_SQRT3 = math.sqrt(3.0)
#: K: the CS215's +-0.4 deg C (+5 to +40 deg C) as a rectangular 1-sigma.
DEFAULT_TEMPERATURE_SD = 0.4 / _SQRT3
#: Pa: the CS100's +-1.0 hPa (0 to 40 deg C) as a rectangular 1-sigma.
DEFAULT_PRESSURE_SD = 100.0 / _SQRT3
#: Fraction: the CS215's +-4 % RH (0-100 % RH) as a rectangular 1-sigma.
DEFAULT_HUMIDITY_SD = 0.04 / _SQRT3
AIR_SENSOR_SOURCE = ("sensor accuracy: Campbell Scientific CS215 (T +-0.4 C, RH +-4 %) and CS100 "
                     "(p +-1.0 hPa) datasheets, rectangular: sd = a/sqrt(3)")
_RD, _RV = 287.05, 461.5      # J/(kg K): dry air, water vapour (as fbtrack.physics)
_Z90 = 1.6448536269514722     # the standard normal's 95 % quantile


@dataclass(frozen=True)
class SensorAccuracy:
    """1-sigma accuracy of the environment log's sensors: ``temperature_sd`` (K),
    ``pressure_sd`` (Pa), ``humidity_sd`` (fraction); ``source`` says where they came from."""

    temperature_sd: float = DEFAULT_TEMPERATURE_SD
    pressure_sd: float = DEFAULT_PRESSURE_SD
    humidity_sd: float = DEFAULT_HUMIDITY_SD
    source: str = AIR_SENSOR_SOURCE

    @classmethod
    def from_settings(cls, settings: object) -> SensorAccuracy:
        """From :class:`fbtrack.analysis.settings.AnalyseSettings` (``air_*_sd``); the source
        says "[analyse]" where any differs from the default."""
        t, p, h = (float(getattr(settings, f"air_{k}_sd")) for k in
                   ("temperature", "pressure", "humidity"))
        default = (t, p, h) == (DEFAULT_TEMPERATURE_SD, DEFAULT_PRESSURE_SD, DEFAULT_HUMIDITY_SD)
        return cls(t, p, h, AIR_SENSOR_SOURCE if default else
                   f"sensor accuracy: [analyse] air_*_sd (T {t:g} K, p {p:g} Pa, RH {h:g})")


def _p_sat(t_c: float) -> tuple[float, float]:
    """(Pa, Pa/K): the saturation vapour pressure (Buck 1981, as fbtrack.physics) and its
    derivative."""
    u = (18.678 - t_c / 234.5) * (t_c / (257.14 + t_c))
    du = -t_c / (234.5 * (257.14 + t_c)) + (18.678 - t_c / 234.5) * 257.14 / (257.14 + t_c) ** 2
    p = 611.21 * math.exp(u)
    return p, p * du


def density_partials(temperature_c: float, pressure_pa: float, rh: float
                     ) -> tuple[float, float, float]:
    """(d rho/dT in kg/m^3/K, d rho/dp in kg/m^3/Pa, d rho/dRH in kg/m^3 per unit fraction) of
    the moist-air density ``rho = (p - p_v)/(R_d T) + p_v/(R_v T)``, ``p_v = RH p_sat(T)``."""
    T = temperature_c + 273.15
    ps, dps = _p_sat(temperature_c)
    pv = rh * ps
    k = 1.0 / _RV - 1.0 / _RD
    rho = (pressure_pa - pv) / (_RD * T) + pv / (_RV * T)
    return (-rho / T + rh * dps * k / T, 1.0 / (_RD * T), ps * k / T)


def density_sd(temperature_c: float, pressure_pa: float, rh: float, temperature_sd: float,
               pressure_sd: float, humidity_sd: float) -> tuple[float, float]:
    """(rho, sd_rho) in kg/m^3: the density and its linearly propagated 1-sigma for independent
    1-sigma errors of T (K), p (Pa) and RH (fraction)."""
    from fbtrack.physics import air_density

    rho = air_density(temperature_c, pressure_pa, rh)
    dt, dp, dh = density_partials(temperature_c, pressure_pa, rh)
    return rho, math.sqrt((dt * temperature_sd) ** 2 + (dp * pressure_sd) ** 2
                          + (dh * humidity_sd) ** 2)


@dataclass(frozen=True)
class AirDensity:
    """A run's air: the mean state (deg C, Pa, fraction) of ``n_samples`` log samples, each
    variable's 1-sigma from the sensor (``*_sensor_sd``) and from the log's variation
    (``*_spread_sd``), and the density ``rho`` (kg/m^3) with its 1-sigma ``rho_sd``."""

    temperature_c: float
    pressure_pa: float
    rh: float
    temperature_sensor_sd: float
    pressure_sensor_sd: float
    humidity_sensor_sd: float
    temperature_spread_sd: float
    pressure_spread_sd: float
    humidity_spread_sd: float
    n_samples: int
    rho: float
    rho_sd: float
    source: str

    @property
    def rho_lo90(self) -> float:
        return self.rho - _Z90 * self.rho_sd

    @property
    def rho_hi90(self) -> float:
        return self.rho + _Z90 * self.rho_sd

    @property
    def rel_sd(self) -> float:
        """sd_rho / rho."""
        return self.rho_sd / self.rho

    def describe(self) -> str:
        return (f"environment log ({self.temperature_c:.1f} C, {self.pressure_pa / 1000:.2f} kPa, "
                f"{100 * self.rh:.0f} % RH; rho +-{self.rho_sd:.4f} kg/m3 1-sigma from "
                f"{self.n_samples} samples and {self.source})")


def air_density_from_log(log: str | Path, accuracy: SensorAccuracy | None = None
                         ) -> AirDensity:
    """The density of a TOA5 environment log's mean air state with its uncertainty (module
    docstring); the columns are found by their units as
    :func:`fbtrack.estimate.reference.air_state_from_log` finds them (the same means)."""
    from fbtrack.estimate.reference import _PRESSURE_UNITS, _pick, air_state_from_log
    from fbtrack.io.toa5 import read_toa5

    acc = accuracy or SensorAccuracy()
    log = Path(log)
    t_c, p_pa, rh = air_state_from_log(log)       # checks the columns, names what is missing
    data = read_toa5(log)
    cols = list(data.data.columns)

    def spread(col: str | None, scale: float) -> tuple[float, int]:
        v = np.asarray(data.data[col], float) * scale
        v = v[np.isfinite(v)]
        return (float(v.std(ddof=1)) if len(v) > 1 else 0.0), len(v)

    p_col = _pick(cols, data.units, set(_PRESSURE_UNITS))
    s_t, n = spread(_pick(cols, data.units, {"deg c", "degc", "c"}), 1.0)
    s_p, _ = spread(p_col, _PRESSURE_UNITS[str(data.units[p_col]).strip().lower()])
    s_h, _ = spread(_pick(cols, data.units, {"%"}), 0.01)
    sd = [math.hypot(a, b) for a, b in ((acc.temperature_sd, s_t), (acc.pressure_sd, s_p),
                                        (acc.humidity_sd, s_h))]
    try:
        rho, rho_sd = density_sd(t_c, p_pa, rh, *sd)
    except InputError as exc:
        raise InputError(f"environment log: {exc}", log) from None
    return AirDensity(t_c, p_pa, rh, acc.temperature_sd, acc.pressure_sd, acc.humidity_sd,
                      s_t, s_p, s_h, n, rho, rho_sd, acc.source)


def combined_interval(q: float, v: float, v_lo: float, v_hi: float, rho_rel_sd: float,
                      a: float, b: float, level: float = 0.90) -> tuple[float, float]:
    """(lo, hi) of ``q = K v_T^a rho^b`` at ``level``: ``q`` at the medians, v_T's median ``v``
    and interval ``[v_lo, v_hi]`` (m/s, at ``level``), rho's relative 1-sigma ``rho_rel_sd``.
    In ``ln q`` each end lies ``sqrt((|a| d_v)^2 + (z |b| rho_rel_sd)^2)`` from the median,
    ``d_v`` being v_T's distance in ``ln v_T`` on the side that maps to that end (the ends swap
    where ``a < 0``) and ``z`` the normal quantile of ``level``. NaN where an input is not a
    positive finite number."""
    from scipy.stats import norm

    nan = float("nan")
    if not all(np.isfinite(x) and x > 0 for x in (q, v, v_lo, v_hi)):
        return nan, nan
    z = float(norm.ppf(0.5 + level / 2.0))
    rho_part = z * abs(b) * rho_rel_sd
    d_lo, d_hi = math.log(v / v_lo), math.log(v_hi / v)
    down, up = (a * d_lo, a * d_hi) if a >= 0 else (-a * d_hi, -a * d_lo)
    return q * math.exp(-math.hypot(down, rho_part)), q * math.exp(math.hypot(up, rho_part))
