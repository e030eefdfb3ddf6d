"""Physics the estimator and the twin share: gravity, the density of moist air, and a sphere's
drag and terminal velocity (physics.md 2.1).

The estimator uses them for a reference run's known terminal velocity
(:mod:`fbtrack.estimate.reference`); the twin (:mod:`fbtrack.synth.physics`) flies its
reference ball with them. SI units.
"""

from __future__ import annotations

import math

import numpy as np

from fbtrack.errors import InputError

__all__ = ["GRAVITY", "MU_AIR", "RHO_STANDARD", "STANDARD_AIR", "STANDARD_AIR_LABEL",
           "air_density", "reference_sphere_v_T", "sphere_drag_coefficient"]

#: Standard gravity, m/s^2 (the value the twin and the estimator use).
GRAVITY = 9.81
#: Dynamic viscosity of air at 20 deg C, Pa s.
MU_AIR = 1.81e-5
#: Standard air (ASHRAE's: dry air at 20 deg C and 101.325 kPa) as (deg C, Pa, relative
#: humidity 0..1): the one state every table and comparison assumes where a run has no
#: environment log, and the state v_T is corrected to.
STANDARD_AIR = (20.0, 101_325.0, 0.0)
#: Its density, kg/m^3 (``air_density(*STANDARD_AIR)`` = 1.2041, rounded as published).
RHO_STANDARD = 1.204
#: How tables name it.
STANDARD_AIR_LABEL = "standard air (dry, 20 C, 101.325 kPa, 1.204 kg/m^3)"


def air_density(temperature_c: float, pressure_pa: float, rh: float = 0.5) -> float:
    """Density of moist air (kg/m^3) at ``temperature_c`` (deg C), ``pressure_pa`` (Pa) and
    relative humidity ``rh`` (0..1): ``rho = p_d/(R_d T) + p_v/(R_v T)``, with the vapour pressure
    ``p_v = rh * p_sat(T)`` (Buck 1981). Canberra, 94.6 kPa, dry: 1.164 / 1.124 / 1.087 kg/m^3 at
    10 / 20 / 30 deg C (physics.md 2.1).
    """
    if not (np.isfinite(temperature_c) and -60.0 <= temperature_c <= 60.0):
        raise InputError(f"air temperature must be in -60..60 deg C, got {temperature_c!r}")
    if not (np.isfinite(pressure_pa) and 50_000.0 <= pressure_pa <= 120_000.0):
        raise InputError(f"air pressure must be in 50..120 kPa (Pa units), got {pressure_pa!r}")
    if not (np.isfinite(rh) and 0.0 <= rh <= 1.0):
        raise InputError(f"relative humidity must be a fraction in 0..1, got {rh!r}")
    T = temperature_c + 273.15
    p_sat = 611.21 * math.exp((18.678 - temperature_c / 234.5)
                              * (temperature_c / (257.14 + temperature_c)))
    p_v = rh * p_sat
    return float((pressure_pa - p_v) / (287.05 * T) + p_v / (461.5 * T))


def sphere_drag_coefficient(re: np.ndarray | float) -> np.ndarray:
    """Sphere C_d(Re) as in FDS (physics.md 2.1): 24/Re (Re < 1), 24(0.85 + 0.15 Re^0.687)/Re
    (Re < 1000), 0.44 above."""
    re = np.maximum(np.asarray(re, float), 1e-12)
    return np.where(re < 1.0, 24.0 / re,
                    np.where(re < 1000.0, 24.0 * (0.85 + 0.15 * re**0.687) / re, 0.44))


def reference_sphere_v_T(mass: float, diameter: float, rho_air: float, g: float = GRAVITY,
                         mu: float = MU_AIR, drag_factor: float = 1.0) -> float:
    """Terminal velocity (m/s) of a sphere of ``mass`` (kg) and ``diameter`` (m) in air of density
    ``rho_air`` (kg/m^3) and viscosity ``mu`` (Pa s): the root of
    ``v = sqrt(2 m g / (rho C_d(Re(v)) A))``, ``Re = rho v d / mu``, ``A = pi d^2 / 4``.
    ``drag_factor``: the true C_d relative to the correlation's (1: the correlation).
    """
    if not (mass > 0 and diameter > 0 and rho_air > 0 and g > 0 and mu > 0
            and drag_factor > 0):
        raise InputError("reference sphere: mass, diameter, air density, g, viscosity and "
                         "drag factor must be > 0")
    from scipy.optimize import brentq

    area = math.pi * diameter**2 / 4.0

    def residual(v: float) -> float:
        cd = drag_factor * float(sphere_drag_coefficient(rho_air * v * diameter / mu))
        return 0.5 * rho_air * cd * area * v * v - mass * g

    v_hi = 1.0
    while residual(v_hi) < 0:
        v_hi *= 2.0
    return float(brentq(residual, 0.0, v_hi, xtol=1e-12, rtol=1e-12))
