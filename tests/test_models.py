"""Model descriptions: the built-in tunnel, rig and sample table, and their validation."""

import numpy as np
import pytest

from fbtrack import InputError, load_rig, load_sample, load_samples, load_tunnel


def test_tunnel_geometry_matches_the_facility():
    tunnel = load_tunnel()
    assert tunnel.divergence_deg == pytest.approx(1.55, abs=0.005)
    assert tunnel.side(0.0) == pytest.approx(0.770)
    assert tunnel.side(4.25) == pytest.approx(1.000)
    # Continuity: U(z)/U0 = (s0/s(z))^2, the table of physics.md 2.2.
    for z, ratio in [(0.5, 0.933), (1.0, 0.873), (2.0, 0.769), (4.25, 0.593)]:
        assert tunnel.air_speed(z, 50.0) / tunnel.air_speed(0.0, 50.0) == pytest.approx(
            ratio, abs=0.001)


def test_hover_height_inverts_the_air_mapping():
    tunnel = load_tunnel()
    fan = tunnel.fan_for_hover(5.0, 1.2)
    assert tunnel.air_speed(1.2, fan) == pytest.approx(5.0)
    assert tunnel.hover_height(5.0, fan) == pytest.approx(1.2, abs=1e-6)


def test_sample_derived_columns_follow_table_1():
    s = load_sample(sample_id="01")
    row = s.table_row()
    # Table 1, sample 01: AR1 1.9, AR2 2.7, AR3 1.4, M_d 12.6 g, rho 64 kg/m3.
    assert row["AR1 (L/W)"] == pytest.approx(1.9, abs=0.05)
    assert row["AR2 (L/D)"] == pytest.approx(2.7, abs=0.05)
    assert row["AR3 (W/D)"] == pytest.approx(1.4, abs=0.05)
    assert row["M_d (g)"] == pytest.approx(12.6, abs=0.05)
    assert row["rho (kg/m3)"] == pytest.approx(64, abs=1)
    assert len(load_samples()) == 10


def test_rig_has_the_three_cameras_at_full_resolution():
    rig = load_rig()
    assert rig.names == ("front", "left", "top")
    assert rig.image_size == (2688, 1520)
    # The left camera sits farther from the tunnel than the front one.
    assert np.linalg.norm(rig["left"].centre[:2]) > np.linalg.norm(rig["front"].centre[:2])
    half = rig.scaled(0.5)
    assert half.image_size == (1344, 760)
    p = np.array([[0.05, 0.02, 1.1]])
    np.testing.assert_allclose(half["front"].project(p) + 0.5,
                               (rig["front"].project(p) + 0.5) * 0.5, atol=1e-9)


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("name = 'x'\n[section]\nlength = 'long'\n", "section.length"),
        ("name = 'x'\n", "[section]"),
        ("[section\n", "malformed TOML"),
    ],
)
def test_malformed_tunnel_files_name_the_problem(tmp_path, text, fragment):
    path = tmp_path / "tunnel.toml"
    path.write_text(text)
    with pytest.raises(InputError) as err:
        load_tunnel(path)
    assert fragment in str(err.value) and str(path) in str(err.value)


def test_missing_model_file_is_named(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        load_rig(tmp_path / "nope.toml")


def test_unknown_camera_name_rejected(tmp_path):
    path = tmp_path / "rig.toml"
    path.write_text("image_size = [100, 80]\nfps = 30.0\n[cameras.side]\nfx = 1.0\n")
    with pytest.raises(InputError, match="camera names"):
        load_rig(path)


def test_unknown_keys_of_model_files_are_all_listed(tmp_path):
    from fbtrack.models import builtin_model, load_samples

    text = builtin_model("tunnels/csiro_vwt.toml").read_text()
    bad = tmp_path / "tunnel.toml"
    bad.write_text(text.replace("fan_gain_sd", "fan_gian_sd").replace("[windows]", "[windws]")
                   .replace('name = "steel beam', 'nmae = "steel beam', 1))
    with pytest.raises(InputError) as err:
        load_tunnel(bad)
    assert err.value.path == bad
    assert err.value.problem == (
        "3 problems: unknown table [windws] (did you mean 'windows'?); unknown key "
        "'occluders[0].nmae' (did you mean 'occluders[0].name'?); unknown key "
        "'air.fan_gian_sd' (did you mean 'air.fan_gain_sd'?)")
    rig = tmp_path / "rig.toml"
    rig.write_text(builtin_model("rigs/csiro_vwt_rig.toml").read_text().replace(
        "tilt_deg = [0.30", "tilt = [0.30"))
    with pytest.raises(InputError, match=r"unknown key 'cameras\.front\.tilt' \(did you mean "
                                         r"'cameras\.front\.tilt_deg'\?\)$"):
        load_rig(rig)
    sample = tmp_path / "sample.toml"
    sample.write_text('unit = { length = "cm" }\n[[samples]]\nL = 1\nW = 1\nD = 1\n'
                      'wet_mas = 2\n')
    with pytest.raises(InputError, match=r"2 problems: unknown table \[unit\] \(did you mean "
                                         r"'units'\?\); unknown key 'samples\[0\]\.wet_mas'"):
        load_samples(sample)


def test_fan_full_speed_and_screen(tmp_path):
    from fbtrack.models import builtin_model, load_fan_full_speed

    text = builtin_model("tunnels/csiro_vwt.toml").read_text()
    path = tmp_path / "tunnel.toml"
    path.write_text(text + "\n[fan]\nfull_speed_hz = 50.0\nfull_speed_rpm = 1450\n")
    assert load_fan_full_speed(path) == {"Hz": 50.0, "rpm": 1450.0}
    assert load_fan_full_speed() == {}
    path.write_text(text + "\n[fan]\nfull_speed_hz = 0\n")
    with pytest.raises(InputError, match=r"'fan\.full_speed_hz' must be > 0"):
        load_tunnel(path)
    path.write_text(text.replace("z = 0.0 ", "z = 0.1 "))
    with pytest.raises(InputError, match="screen.z must be 0"):
        load_tunnel(path)
