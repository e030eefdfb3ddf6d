"""Force and moment coefficient laws, coefficient tables, inertia and strip damping."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fbtrack.errors import InputError
from fbtrack.transport import CrossFlow, Isotropic, Tabulated, load_table
from fbtrack.transport.coefficients import AbstractCoefficients
from fbtrack.transport.inertia import damping_coefficients, principal_inertia
from fbtrack.transport.integrate import enable_x64


@pytest.fixture(autouse=True)
def _x64() -> None:
    enable_x64()


def _winds(n: int = 40, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(0.0, 3.0, (n, 3))


def _batch(law: AbstractCoefficients, axis: int, generic: bool = False):
    fm = (lambda w: AbstractCoefficients.force_moment(law, w, axis)) if generic else \
        (lambda w: law.force_moment(w, axis))
    return jax.jit(jax.vmap(fm))


def test_crossflow_closed_form_equals_the_angle_of_attack_definition() -> None:
    law = CrossFlow(cn90=1.1, ca0=0.3, cm1=-0.07)
    w = jnp.asarray(_winds())
    f1, m1 = _batch(law, 2)(w)
    f2, m2 = _batch(law, 2, generic=True)(w)
    np.testing.assert_allclose(np.asarray(f1), np.asarray(f2), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(m1), np.asarray(m2), rtol=1e-12, atol=1e-12)


def test_drag_and_lift_and_moment_sign() -> None:
    """Force along the wind = C_N sin a + C_A cos a; across it C_N cos a - C_A sin a; a positive
    C_m turns the axis toward the wind."""
    cn90, ca0, cm1 = 1.2, 0.4, 0.1
    law = CrossFlow(cn90=cn90, ca0=ca0, cm1=cm1)
    alpha = np.deg2rad([10.0, 35.0, 60.0, 85.0])
    zero = np.zeros_like(alpha)
    w = 2.5 * np.stack([np.sin(alpha), zero, np.cos(alpha)], 1)      # axis z, wind in x-z
    f, m = (np.asarray(a) for a in _batch(law, 2)(jnp.asarray(w)))
    cn, ca = cn90 * np.sin(alpha) ** 2, ca0 * np.cos(alpha) ** 2
    w_hat = w / np.linalg.norm(w, axis=1, keepdims=True)
    lift_dir = np.stack([np.cos(alpha), zero, -np.sin(alpha)], 1)   # in the (w, e_a) plane
    q = np.sum(w * w, 1)
    np.testing.assert_allclose(np.sum(f * w_hat, 1),
                               q * (cn * np.sin(alpha) + ca * np.cos(alpha)), rtol=1e-12)
    np.testing.assert_allclose(np.sum(f * lift_dir, 1),
                               q * (cn * np.cos(alpha) - ca * np.sin(alpha)), rtol=1e-12)
    # Rotation about +y turns e_z toward +x, i.e. toward the wind.
    np.testing.assert_allclose(m[:, 1], q * cm1 * np.sin(2 * alpha), rtol=1e-12)
    np.testing.assert_array_equal(m[:, [0, 2]], 0.0)


def test_isotropic_is_drag_along_the_wind_whatever_the_attitude() -> None:
    law = Isotropic(cd=0.44)
    w = jnp.asarray(_winds(seed=1))
    f, m = _batch(law, 2)(w)
    expected = 0.44 * np.linalg.norm(np.asarray(w), axis=1)[:, None] * np.asarray(w)
    np.testing.assert_allclose(np.asarray(f), expected, rtol=1e-13)
    assert float(jnp.max(jnp.abs(m))) == 0.0
    np.testing.assert_allclose(np.asarray(law.coefficients(jnp.pi / 6)),
                               [0.22, 0.44 * np.cos(np.pi / 6), 0.0], rtol=1e-14)


def test_dense_table_reproduces_the_crossflow_law() -> None:
    law = CrossFlow(cn90=1.1, ca0=0.3, cm1=0.05)
    a = np.linspace(0.0, np.pi / 2, 721)
    cn, ca, cm = (np.array(c) for c in law.coefficients(a))
    cn[0], ca[-1], cm[[0, -1]] = 0.0, 0.0, 0.0
    table = Tabulated(alpha=a, cn=cn, ca=ca, cm=cm)
    w = jnp.asarray(_winds(seed=2))
    f1, m1 = _batch(law, 0)(w)
    f2, m2 = _batch(table, 0)(w)
    scale = float(jnp.max(jnp.abs(f1)))
    # Linear interpolation at 0.125 deg: error ~ (h^2/8) max|C''| ~ 6e-6 of the peak.
    assert float(jnp.max(jnp.abs(f2 - f1))) < 1e-5 * scale
    assert float(jnp.max(jnp.abs(m2 - m1))) < 1e-5 * scale
    # At rest in still air: zero force, finite gradient (no NaN from arctan2 or the norms).
    g = jax.jit(jax.grad(lambda w: jnp.sum(table.force_moment(w, 0)[0] ** 2)))(jnp.zeros(3))
    assert np.all(np.isfinite(np.asarray(g)))


def test_load_table_csv_toml_and_errors(tmp_path: Path) -> None:
    csv = tmp_path / "c.csv"
    csv.write_text("# a comment\nalpha_deg,cn,ca,cm\n0,0,1.2,0\n45,0.5,0.6,0.1\n90,1.0,0,0\n")
    t = load_table(csv)
    np.testing.assert_allclose(np.asarray(t.alpha), np.deg2rad([0, 45, 90]))
    cn, ca, cm = t.coefficients(jnp.deg2rad(22.5))
    assert (float(cn), float(ca), float(cm)) == pytest.approx((0.25, 0.9, 0.05), rel=1e-12)
    toml = tmp_path / "c.toml"
    toml.write_text("alpha_deg = [0, 90]\ncn = [0, 1.0]\nca = [0.8, 0]\ncm = [0, 0]\n")
    assert float(load_table(toml).coefficients(jnp.pi / 4)[0]) == pytest.approx(0.5)

    bad = tmp_path / "bad.csv"
    bad.write_text("alpha_deg,cn,ca,cmx\n0,0,1,0\n90,1,0,0\n")
    with pytest.raises(InputError, match=r"bad\.csv: coefficient table: unknown column\(s\) "
                                         r"\['cmx'\]; missing column\(s\) \['cm'\]"):
        load_table(bad)
    bad.write_text("alpha_deg,cn,ca,cm\n0,0,1,0\n60,1,0,0\n")
    with pytest.raises(InputError, match="must run from 0 to 90"):
        load_table(bad)
    bad.write_text("alpha_deg,cn,ca,cm\n0,0.2,1,0\n90,1,0,0\n")
    with pytest.raises(InputError, match="cn = 0 at alpha 0"):
        load_table(bad)
    with pytest.raises(InputError, match="file not found"):
        load_table(tmp_path / "none.csv")


def _box_inertia_numeric(dims: np.ndarray, inside, n: int = 60) -> np.ndarray:
    """Principal moments per unit mass of a uniform body by the midpoint rule on a grid."""
    axes = [(np.arange(n) + 0.5) / n * d - d / 2 for d in dims]
    x, y, z = np.meshgrid(*axes, indexing="ij")
    keep = inside(x, y, z)
    x, y, z = x[keep], y[keep], z[keep]
    return np.array([np.mean(y * y + z * z), np.mean(x * x + z * z), np.mean(x * x + y * y)])


def test_inertia_of_slab_cylinder_sphere_match_the_volume_integrals() -> None:
    dims = np.array([0.10, 0.05, 0.03])
    slab = np.asarray(principal_inertia("slab", dims, 1.0))
    np.testing.assert_allclose(slab, _box_inertia_numeric(dims, lambda x, y, z: x == x),
                               rtol=1e-3)
    cyl_dims = np.array([0.10, 0.02, 0.02])
    cyl = np.asarray(principal_inertia("cylinder", cyl_dims, 1.0))
    numeric = _box_inertia_numeric(cyl_dims, lambda x, y, z: y * y + z * z <= 0.01**2, n=100)
    np.testing.assert_allclose(cyl, numeric, rtol=5e-3)
    sph = np.asarray(principal_inertia("sphere", np.full(3, 0.04), 1.0))
    numeric = _box_inertia_numeric(np.full(3, 0.04),
                                   lambda x, y, z: x * x + y * y + z * z <= 0.02**2, n=100)
    np.testing.assert_allclose(sph, numeric, rtol=5e-3)


def test_strip_damping_is_the_integral_of_strip_drag() -> None:
    """k_y of a box: int over the two arms of 1/2 rho C d_y (omega r)^2 r dr, per omega^2; the
    rod's transverse value reduces to physics.md 3.1's rho C D L^4 / 64 (plus the D^5 arm)."""
    rho, c = 1.12, 1.2
    dims = np.array([0.10, 0.05, 0.03])
    k = np.asarray(damping_coefficients("slab", dims, rho, c))
    r = np.linspace(-0.5, 0.5, 200_001)

    def arm(length: float, width: float) -> float:
        rr = r * length
        return float(np.trapezoid(0.5 * rho * c * width * np.abs(rr) ** 3, rr))

    assert k[1] == pytest.approx(arm(dims[0], dims[1]) + arm(dims[2], dims[1]), rel=1e-8)
    assert k[2] == pytest.approx(arm(dims[0], dims[2]) + arm(dims[1], dims[2]), rel=1e-8)
    rod = np.asarray(damping_coefficients("cylinder", np.array([0.1, 0.01, 0.01]), rho, c))
    assert rod[0] == 0.0
    assert rod[1] == pytest.approx(rho * c * 0.01 * 0.1**4 / 64 * (1 + 1e-4), rel=1e-12)
