"""Transport model files: the built-in ones load to the models they describe; bad files give one
clear error naming the file and the key."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from fbtrack.errors import InputError
from fbtrack.models import MODELS_DIR
from fbtrack.transport import (
    CrossFlow,
    PointMass3DOF,
    RigidBody6DOF,
    Tabulated,
    builtin_transport,
    load_transport_model,
)
from fbtrack.transport.integrate import enable_x64

GOOD = """
name = "t"
model = "6dof"
[body]
shape = "slab"
length_m = 0.1
width_m = 0.05
thickness_m = 0.03
mass_kg = 0.015
[burning]
flame_out_s = 7.0
burnout_s = 28.0
char_fraction = 0.24
ash_fraction = 0.05
[aero]
cn90 = 0.45
ca0 = 1.17
[air]
density_kg_m3 = 1.12
"""


@pytest.fixture(autouse=True)
def _x64() -> None:
    enable_x64()


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "model.toml"
    path.write_text(text)
    return path


def test_builtin_files_load_to_their_models() -> None:
    names = sorted(p.stem for p in (MODELS_DIR / "transport").glob("*.toml"))
    assert {"bark_slab_6dof", "sphere_3dof", "bark_point_3dof", "rod_6dof",
            "bark_slab_table_6dof"} <= set(names)
    for name in names:
        f = builtin_transport(name)
        assert f.y0.shape == (f.model.n_state,)
    slab = builtin_transport("bark_slab_6dof").model
    assert isinstance(slab, RigidBody6DOF) and isinstance(slab.aero, CrossFlow)
    assert (slab.shape, slab.axis) == ("slab", 2)
    assert float(slab.area_ref0) == pytest.approx(0.10 * 0.05)
    assert float(slab.burn.m_char) == pytest.approx(0.24 * 0.015)
    rod = builtin_transport("rod_6dof").model
    assert (rod.shape, rod.axis) == ("cylinder", 0)
    assert float(rod.area_ref0) == pytest.approx(0.10 * 0.01)
    sphere = builtin_transport("sphere_3dof").model
    assert isinstance(sphere, PointMass3DOF)
    assert float(sphere.area0) == pytest.approx(math.pi * 0.02**2)
    bark = builtin_transport("bark_point_3dof").model
    assert float(bark.area0) == pytest.approx(0.5 * (0.005 + 0.003 + 0.0015))
    # The example table samples the cross-flow law of bark_slab_6dof at its nodes.
    table = builtin_transport("bark_slab_table_6dof").model.aero
    assert isinstance(table, Tabulated)
    expected = [np.asarray(c) for c in slab.aero.coefficients(np.asarray(table.alpha))]
    for got, want in zip((table.cn, table.ca, table.cm), expected, strict=True):
        np.testing.assert_allclose(np.asarray(got), want, atol=1e-9)


def test_unknown_key_and_table_are_named_with_the_nearest_known(tmp_path: Path) -> None:
    path = _write(tmp_path, GOOD.replace("mass_kg", "mass_kgg") + "[aerodynamics]\nx = 1\n")
    with pytest.raises(InputError) as err:
        load_transport_model(path)
    msg = str(err.value)
    assert str(path) in msg
    assert "unknown key 'body.mass_kgg' (did you mean 'body.mass_kg'?)" in msg
    assert "unknown table [aerodynamics]" in msg


@pytest.mark.parametrize(("edit", "message"), [
    (("mass_kg = 0.015", "mass_kg = -0.01"), "'body.mass_kg' must be > 0, got -0.01"),
    (("burnout_s = 28.0", "burnout_s = 5.0"),
     "'burning.burnout_s' must be after 'burning.flame_out_s' (7 s), got 5"),
    (("ash_fraction = 0.05", "ash_fraction = 0.5"),
     "'burning.ash_fraction' must be below 'burning.char_fraction' (0.24), got 0.5"),
    (("cn90 = 0.45", "cd = 0.45"),
     "'aero.cd' does not apply to coefficients = 'crossflow'"),
    (("shape = \"slab\"", "shape = \"disc\""),
     "'body.shape' must be one of ('slab', 'cylinder', 'sphere'), got 'disc'"),
    (("model = \"6dof\"", "model = \"3dof\""),
     "[aero] is for model = '6dof'; a 3-DOF model takes [drag]"),
    (("density_kg_m3 = 1.12", "density_kg_m3 = \"dense\""),
     "'air.density_kg_m3' must be a finite number, got 'dense'"),
    (("width_m = 0.05", "diameter_m = 0.05"),
     "'body.diameter_m' does not apply to shape = 'slab'"),
])
def test_bad_values_name_the_file_and_the_key(tmp_path: Path, edit: tuple[str, str],
                                              message: str) -> None:
    path = _write(tmp_path, GOOD.replace(*edit))
    with pytest.raises(InputError) as err:
        load_transport_model(path)
    assert str(err.value).startswith(f"{path}: ")
    assert message in str(err.value)


def test_good_file_and_missing_file(tmp_path: Path) -> None:
    f = load_transport_model(_write(tmp_path, GOOD))
    assert f.name == "t"
    np.testing.assert_allclose(f.y0, [0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0])
    with pytest.raises(InputError, match="transport model file not found"):
        load_transport_model(tmp_path / "nope.toml")
    with pytest.raises(InputError, match="no built-in transport model 'nope'"):
        builtin_transport("nope")
