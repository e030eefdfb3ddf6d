"""The campaign table's air density: a run whose environment log cannot be used says why,
instead of quietly taking standard air."""

from types import SimpleNamespace

import pytest

from fbtrack.campaign_table import _air_density
from fbtrack.physics import RHO_STANDARD, STANDARD_AIR, STANDARD_AIR_LABEL, air_density


def test_an_unusable_environment_log_is_named_in_the_source(tmp_path):
    log = tmp_path / "environment.csv"
    log.write_text("time,nonsense\n0,1\n")
    exp = SimpleNamespace(environment_log=log, path=tmp_path / "experiment.toml",
                          section=lambda name: {})
    rho, sd, source = _air_density(exp)
    # One standard air everywhere (dry, 20 C, 101.325 kPa): the published 1.204 kg/m^3
    # (1.2041 to the moist-air formula; rounded to 3 decimals as published).
    assert rho == RHO_STANDARD == pytest.approx(air_density(*STANDARD_AIR), abs=5e-4)
    assert sd == 0.0
    assert source.startswith("standard air") and "could not be used" in source
    assert "environment.csv" in source
    # No log at all: standard air, and nothing to explain.
    rho0, _, source0 = _air_density(SimpleNamespace(environment_log=None))
    assert rho0 == rho and source0 == STANDARD_AIR_LABEL
