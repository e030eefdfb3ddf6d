"""Aerodynamic force and moment coefficients of a firebrand against its angle of attack.

One reference axis ``e_a`` fixed in the body (a rod's axis, a plate's normal) and the relative
air velocity ``w = u_air - v`` in body axes define the angle of attack ``alpha`` in [0, 90] deg:
``cos(alpha) = |e_a . w| / |w|`` (the body is taken symmetric under ``e_a -> -e_a``). With the
axial part ``w_a = (e_a . w) e_a`` and the cross-flow part ``w_n = w - w_a``, the quasi-steady
force and moment about the centroid are (physics.md 3.1, the windborne-debris formulation of
Tachikawa, Baker 2007 and Holmes et al. 2006 on which Tohidi & Kaye 2017a build):

    F = 1/2 rho A_ref |w|^2 [ C_N(alpha) w_n/|w_n| + C_A(alpha) sign(e_a . w) e_a ]
    M = 1/2 rho A_ref L_ref |w|^2 C_m(alpha) sign(e_a . w) (e_a x w)/|e_a x w|

so a positive ``C_m`` turns the axis ``e_a`` toward the relative wind (decreases ``alpha``).
Drag and lift follow as ``C_D = C_N sin(alpha) + C_A cos(alpha)``,
``C_L = C_N cos(alpha) - C_A sin(alpha)``.

Three coefficient laws:

* :class:`CrossFlow` (the default): the cross-flow ("independence") model of physics.md 3.1,
  ``C_N = C_N90 sin^2(alpha)``, ``C_A = C_A0 cos^2(alpha)``, i.e. each velocity component is
  resisted by its own quadratic drag, plus a centre-of-pressure moment ``C_m = C_m1 sin(2 alpha)``
  (the simplest form vanishing at 0 and 90 deg; its amplitude is a parameter to fit, not a
  published value). Evaluated in closed form, smooth everywhere.
* :class:`Isotropic`: ``F = 1/2 rho A C_d |w| w``, no moment (a sphere, or an orientation-averaged
  brand): ``C_N = C_d sin(alpha)``, ``C_A = C_d cos(alpha)``.
* :class:`Tabulated`: ``C_N, C_A, C_m`` linear in ``alpha`` between tabulated points, read from a
  CSV file or a TOML table (:func:`load_table`) so that published fits (e.g. Tohidi & Kaye 2017a)
  drop in.

Each law returns the force and moment in units of ``1/2 rho A_ref`` and ``1/2 rho A_ref L_ref``
(:meth:`AbstractCoefficients.force_moment`); the dynamics multiply by the air density and the
current (shrinking) reference area and length.
"""

from __future__ import annotations

import csv
import tomllib
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from fbtrack.errors import InputError
from fbtrack.transport.burning import as_leaf

__all__ = ["AbstractCoefficients", "CrossFlow", "Isotropic", "Tabulated", "load_table",
           "TABLE_COLUMNS"]

#: The columns of a coefficient table (CSV header or TOML keys), in this order.
TABLE_COLUMNS = ("alpha_deg", "cn", "ca", "cm")


def _split(w_b: jax.Array, axis: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(e_a, w_a scalar, w_n (3,)) of a body-frame relative velocity ``w_b`` (3,)."""
    e = jnp.zeros(3).at[axis].set(1.0)
    w_a = w_b[axis]
    return e, w_a, w_b - w_a * e


def _safe_norm(v: jax.Array) -> jax.Array:
    """|v| with a zero (not NaN) gradient at v = 0."""
    n2 = jnp.sum(v * v)
    positive = n2 > 0.0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, n2, 1.0)), 0.0)


class AbstractCoefficients(eqx.Module):
    """A force-and-moment coefficient law (module docstring)."""

    def coefficients(self, alpha: Any) -> tuple[jax.Array, jax.Array, jax.Array]:
        """(C_N, C_A, C_m) at angles of attack ``alpha`` (rad, in [0, pi/2]), each its shape."""
        raise NotImplementedError

    def force_moment(self, w_b: jax.Array, axis: int) -> tuple[jax.Array, jax.Array]:
        """Force (3,) in units of ``1/2 rho A_ref`` (m^2/s^2) and moment (3,) in units of
        ``1/2 rho A_ref L_ref`` (m^2/s^2), body frame, for the relative air velocity ``w_b``
        (3,) m/s in body axes and the reference axis index ``axis`` (0, 1, 2)."""
        e, w_a, w_n = _split(w_b, axis)
        speed = _safe_norm(w_b)
        cross = _safe_norm(w_n)
        moving = speed > 0.0
        # arctan2's gradient is 0/0 at w = 0 (a body at rest in still air): feed it (0, 1) there.
        alpha = jnp.arctan2(jnp.where(moving, cross, 0.0), jnp.where(moving, jnp.abs(w_a), 1.0))
        cn, ca, cm = self.coefficients(alpha)
        q = speed * speed
        safe_cross = jnp.where(cross > 0.0, cross, 1.0)
        unit_n = jnp.where(cross > 0.0, w_n / safe_cross, 0.0)
        sign = jnp.sign(w_a)
        force = q * (cn * unit_n + ca * sign * e)
        moment = q * cm * sign * jnp.where(cross > 0.0, jnp.cross(e, w_b) / safe_cross, 0.0)
        return force, moment


class CrossFlow(AbstractCoefficients):
    """Cross-flow law ``C_N = cn90 sin^2 a``, ``C_A = ca0 cos^2 a``, ``C_m = cm1 sin 2a``.

    Attributes: ``cn90`` normal-force coefficient broadside (alpha = 90 deg), ``ca0`` axial-force
    coefficient end-on (alpha = 0), ``cm1`` moment amplitude (all on ``A_ref``, ``L_ref``).
    """

    cn90: Any = eqx.field(converter=as_leaf)
    ca0: Any = eqx.field(converter=as_leaf)
    cm1: Any = eqx.field(converter=as_leaf, default=0.0)

    def coefficients(self, alpha: Any) -> tuple[jax.Array, jax.Array, jax.Array]:
        s, c = jnp.sin(alpha), jnp.cos(alpha)
        return self.cn90 * s * s, self.ca0 * c * c, self.cm1 * 2.0 * s * c

    def force_moment(self, w_b: jax.Array, axis: int) -> tuple[jax.Array, jax.Array]:
        # Closed form: |w|^2 sin^2(a) w_n/|w_n| = |w_n| w_n, |w|^2 cos^2(a) sign e = |w_a| w_a e,
        # |w|^2 sin(2a) sign (e x w)/|e x w| = 2 w_a (e x w): no division, exact zeros.
        e, w_a, w_n = _split(w_b, axis)
        force = self.cn90 * _safe_norm(w_n) * w_n + self.ca0 * jnp.abs(w_a) * w_a * e
        moment = 2.0 * self.cm1 * w_a * jnp.cross(e, w_b)
        return force, moment


class Isotropic(AbstractCoefficients):
    """Orientation-independent drag ``F = 1/2 rho A cd |w| w``, no moment (attribute ``cd``)."""

    cd: Any = eqx.field(converter=as_leaf)

    def coefficients(self, alpha: Any) -> tuple[jax.Array, jax.Array, jax.Array]:
        return self.cd * jnp.sin(alpha), self.cd * jnp.cos(alpha), jnp.zeros_like(alpha)

    def force_moment(self, w_b: jax.Array, axis: int) -> tuple[jax.Array, jax.Array]:
        return self.cd * _safe_norm(w_b) * w_b, jnp.zeros(3)


class Tabulated(AbstractCoefficients):
    """Coefficients linear between tabulated points (use :func:`load_table` to read a file).

    Attributes: ``alpha`` (K,) rad, strictly increasing from 0 to pi/2; ``cn``, ``ca``, ``cm``
    (K,) the coefficients there. ``C_N(0)`` and ``C_A(pi/2)`` should be 0 for a body symmetric
    about ``e_a`` (the force directions are undefined there); :func:`load_table` checks it.
    """

    alpha: Any = eqx.field(converter=as_leaf)
    cn: Any = eqx.field(converter=as_leaf)
    ca: Any = eqx.field(converter=as_leaf)
    cm: Any = eqx.field(converter=as_leaf)

    def coefficients(self, alpha: Any) -> tuple[jax.Array, jax.Array, jax.Array]:
        return (jnp.interp(alpha, self.alpha, self.cn), jnp.interp(alpha, self.alpha, self.ca),
                jnp.interp(alpha, self.alpha, self.cm))


def _check_table(cols: dict[str, np.ndarray], path: Path) -> Tabulated:
    alpha = cols["alpha_deg"]
    if len(alpha) < 2:
        raise InputError("coefficient table: need at least 2 rows", path)
    for name in TABLE_COLUMNS:
        if not np.all(np.isfinite(cols[name])):
            raise InputError(f"coefficient table: column '{name}' has non-finite values", path)
    if np.any(np.diff(alpha) <= 0):
        raise InputError("coefficient table: 'alpha_deg' must be strictly increasing", path)
    if abs(alpha[0]) > 1e-9 or abs(alpha[-1] - 90.0) > 1e-9:
        raise InputError(f"coefficient table: 'alpha_deg' must run from 0 to 90, got "
                         f"{alpha[0]:g}..{alpha[-1]:g}", path)
    tol = 1e-9
    if abs(cols["cn"][0]) > tol or abs(cols["ca"][-1]) > tol:
        raise InputError("coefficient table: a body symmetric about its reference axis has "
                         "cn = 0 at alpha 0 and ca = 0 at alpha 90 (the force directions are "
                         "undefined there)", path)
    if abs(cols["cm"][0]) > tol or abs(cols["cm"][-1]) > tol:
        raise InputError("coefficient table: cm must be 0 at alpha 0 and 90 (the moment axis "
                         "is undefined there)", path)
    return Tabulated(alpha=np.deg2rad(alpha), cn=cols["cn"], ca=cols["ca"], cm=cols["cm"])


def load_table(source: str | Path | dict[str, Any], path: str | Path | None = None) -> Tabulated:
    """Read a coefficient table: a CSV file with the header ``alpha_deg,cn,ca,cm`` (``#`` lines
    are comments), a TOML file with those four keys as lists, or an already-parsed table (a dict
    with those keys; ``path`` then names the file it came from, for errors).

    ``alpha_deg`` runs from 0 to 90 deg, strictly increasing; the coefficients are on the
    model's ``A_ref`` and ``L_ref``. Unknown or missing columns are errors naming the file.
    """
    if isinstance(source, dict):
        where = Path(path) if path is not None else Path("<table>")
        raw = source
    else:
        where = Path(source)
        if not where.is_file():
            raise InputError("coefficient table: file not found", where)
        if where.suffix.lower() == ".toml":
            try:
                raw = tomllib.loads(where.read_text())
            except tomllib.TOMLDecodeError as exc:
                raise InputError(f"malformed TOML: {exc}", where) from None
        else:
            lines = [ln for ln in where.read_text().splitlines()
                     if ln.strip() and not ln.lstrip().startswith("#")]
            reader = csv.reader(lines)
            try:
                header = [h.strip() for h in next(reader)]
            except StopIteration:
                raise InputError("coefficient table: empty file", where) from None
            rows = list(reader)
            raw = {}
            for j, name in enumerate(header):
                try:
                    raw[name] = [float(r[j]) for r in rows]
                except (IndexError, ValueError):
                    raise InputError(f"coefficient table: column '{name}' must hold one number "
                                     "per row", where) from None
    unknown = [k for k in raw if k not in TABLE_COLUMNS]
    missing = [k for k in TABLE_COLUMNS if k not in raw]
    if unknown or missing:
        parts = ([f"unknown column(s) {unknown}"] if unknown else []) + \
            ([f"missing column(s) {missing}"] if missing else [])
        raise InputError(f"coefficient table: {'; '.join(parts)} (columns: "
                         f"{', '.join(TABLE_COLUMNS)})", where)
    try:
        cols = {k: np.asarray(raw[k], dtype=float) for k in TABLE_COLUMNS}
    except (TypeError, ValueError):
        raise InputError("coefficient table: every column must be a list of numbers",
                         where) from None
    lengths = {k: v.shape for k, v in cols.items()}
    if len(set(lengths.values())) != 1 or cols["alpha_deg"].ndim != 1:
        raise InputError(f"coefficient table: columns must be 1-D lists of one length, got "
                         f"{lengths}", where)
    return _check_table(cols, where)
