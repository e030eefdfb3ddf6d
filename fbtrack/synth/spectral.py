"""Spectral colour through a look's camera: Planck's law, the photopic curve, the camera signal
of a spectral radiance (8-bit RGB over the camera's white), and interpolated tables of the colour
of a blackbody and of soot over temperature.

Every appearance look has its own camera (its own spectral response, exposure, white balance and
soot exponent: those numbers stay in the look's module); the arithmetic that turns a spectrum
into a pixel value is the same for all of them and lives here, in :class:`SpectralCamera`.
Wavelengths in nm, temperatures in K, spectral radiance in W m^-2 sr^-1 m^-1.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import cached_property

import numpy as np

__all__ = ["LAMBDA_NM", "SpectralCamera", "gaussian_filters", "lambertian_white", "photopic",
           "planck"]

_H, _C, _KB = 6.62607015e-34, 2.99792458e8, 1.380649e-23
#: The wavelength grid (nm) every look integrates over: 380-800 nm in 2 nm steps.
LAMBDA_NM = np.arange(380.0, 801.0, 2.0)

#: A camera's relative spectral sensitivities (3, n) (R, G, B) at wavelengths (n,) nm.
Response = Callable[[np.ndarray], np.ndarray]


def planck(lambda_nm: np.ndarray, T: np.ndarray | float) -> np.ndarray:
    """Planck's spectral radiance B_lambda (W m^-2 sr^-1 m^-1) at wavelengths (..., n) nm and
    temperatures T K (broadcast)."""
    lam = np.asarray(lambda_nm, float) * 1e-9
    T = np.asarray(T, float)
    with np.errstate(over="ignore"):
        return 2 * _H * _C**2 / lam**5 / np.expm1(_H * _C / (lam * _KB * T))


def gaussian_filters(lambda_nm: np.ndarray, bands: Sequence[tuple[float, float]],
                     cut: tuple[float, float]) -> np.ndarray:
    """Relative spectral sensitivities (3, n) of a colour camera with Gaussian colour filters
    ``bands`` ((centre nm, sd nm) for R, G, B) behind an IR-cut filter ``cut`` (50 % point nm,
    logistic width nm), at wavelengths (n,) nm."""
    lam = np.asarray(lambda_nm, float)
    ir_cut = 1.0 / (1.0 + np.exp((lam - cut[0]) / cut[1]))
    return np.stack([np.exp(-0.5 * ((lam - c) / w) ** 2) for c, w in bands]) * ir_cut


def photopic(lambda_nm: np.ndarray) -> np.ndarray:
    """CIE photopic efficiency V(lambda) (a Gaussian fit, peak 1 at 559 nm)."""
    lam_um = np.asarray(lambda_nm, float) * 1e-3
    return 1.019 * np.exp(-285.4 * (lam_um - 0.559) ** 2)


def lambertian_white(response: Response, lux: float, cct: float,
                     lambda_nm: np.ndarray = LAMBDA_NM) -> np.ndarray:
    """Camera signal (3,) of a white Lambertian surface lit at ``lux`` lux by a blackbody of
    ``cct`` K, through ``response`` on ``lambda_nm`` (n,) nm."""
    lam = lambda_nm
    spec = planck(lam, cct)
    spec = spec / np.trapezoid(spec, lam * 1e-9)           # unit radiant power, W m^-2 per m
    lm_per_w = 683.0 * np.trapezoid(photopic(lam) * spec, lam * 1e-9)
    irradiance = lux / lm_per_w                             # W m^-2
    radiance = irradiance / np.pi * spec                    # W m^-2 sr^-1 m^-1
    return np.trapezoid(response(lam) * radiance, lam * 1e-9, axis=1)


class SpectralCamera:
    """One look's camera as seen by light: ``response`` its spectral sensitivities, exposed so
    that a white Lambertian surface lit at ``lux`` lux by a blackbody of ``white_cct`` K reads
    255 in every channel (the camera is white-balanced to that light), on the wavelength grid
    ``lambda_nm`` (n,) nm. Soot's spectral emissivity is ``(550 nm / lambda)^soot_alpha``; the
    colour tables span ``temps`` (m,) K (colours outside are clamped to its ends).

    Everything is computed on first use and kept (the tables are interpolated in log: the
    signal changes by orders of magnitude over them).
    """

    def __init__(self, response: Response, lux: float, white_cct: float,
                 soot_alpha: float = 1.0, lambda_nm: np.ndarray = LAMBDA_NM,
                 temps: np.ndarray | None = None) -> None:
        self.response = response
        self.lux = float(lux)
        self.white_cct = float(white_cct)
        self.soot_alpha = float(soot_alpha)
        self.lambda_nm = np.asarray(lambda_nm, float)
        self.temps = np.arange(500.0, 2501.0, 5.0) if temps is None else np.asarray(temps, float)
        self._tables: dict[bool, np.ndarray] = {}

    @cached_property
    def white(self) -> np.ndarray:
        """Camera signal (3,) of the white surface (:func:`lambertian_white`): it reads 255."""
        return lambertian_white(self.response, self.lux, self.white_cct, self.lambda_nm)

    @cached_property
    def _response(self) -> np.ndarray:
        return self.response(self.lambda_nm)

    def signal(self, spectral_radiance: np.ndarray) -> np.ndarray:
        """Pixel value (..., 3) RGB (8-bit units, linear, unclipped, neutral for the white light)
        of spectral radiance (..., n) W m^-2 sr^-1 m^-1 on :attr:`lambda_nm`."""
        sig = np.trapezoid(spectral_radiance[..., None, :] * self._response,
                           self.lambda_nm * 1e-9, axis=-1)
        return 255.0 * sig / self.white

    def log_table(self, soot: bool) -> np.ndarray:
        """Log pixel value (m, 3) of a blackbody (or of soot) at each of :attr:`temps`."""
        if soot not in self._tables:
            spec = planck(self.lambda_nm[None, :], self.temps[:, None])
            if soot:
                spec = spec * (550.0 / self.lambda_nm)[None, :] ** self.soot_alpha
            self._tables[soot] = np.log(np.maximum(self.signal(spec), 1e-300))
        return self._tables[soot]

    def _table_rgb(self, T: np.ndarray | float, soot: bool) -> np.ndarray:
        temps, logt = self.temps, self.log_table(soot)
        T = np.clip(np.asarray(T, float), temps[0], temps[-1])
        return np.exp(np.stack([np.interp(T, temps, logt[:, c]) for c in range(3)], axis=-1))

    def blackbody_rgb(self, T: np.ndarray | float) -> np.ndarray:
        """Pixel value (..., 3) RGB of a blackbody at T (...) K."""
        return self._table_rgb(T, False)

    def soot_rgb(self, T: np.ndarray | float) -> np.ndarray:
        """Pixel value (..., 3) RGB of soot (emissivity 1 at 550 nm, ~ lambda^-soot_alpha) at
        T (...) K."""
        return self._table_rgb(T, True)

    def bands_rgb(self, lines: Sequence[tuple[float, float, float]]) -> np.ndarray:
        """Colour (3,) RGB of Gaussian emission bands ``(centre nm, FWHM nm, relative peak)``
        (a flame's chemiluminescence), normalised to its largest channel."""
        lam = self.lambda_nm
        spec = np.zeros_like(lam)
        for lam0, fwhm, peak in lines:
            spec += peak * np.exp(-0.5 * ((lam - lam0) / (fwhm / 2.355)) ** 2)
        rgb = self.signal(spec)
        return rgb / rgb.max()
