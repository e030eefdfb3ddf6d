"""trajectory.csv and posterior.nc: round trip, CF structure, atomic writes, bad input."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

from fbtrack.errors import InputError
from fbtrack.io.results import (
    NAMES,
    netcdf_engine,
    quantiles_from_frame,
    read_trajectory,
    trajectory_columns,
    write_trajectory,
)


def _quantiles(T: int, seed: int, names=NAMES):
    rng = np.random.default_rng(seed)
    out = {}
    for name in names:
        m = rng.normal(size=T).cumsum() * 0.01 + 1.0
        s = rng.uniform(0.001, 0.05, T)
        out[name] = {"median": m, "lo90": m - 1.645 * s, "hi90": m + 1.645 * s,
                     "lo95": m - 1.96 * s, "hi95": m + 1.96 * s}
    return out


@pytest.mark.parametrize("seed", [0, 1])
def test_round_trip_csv_and_netcdf(tmp_path, seed):
    T = 120
    t = np.arange(T) / 30.0 + 0.1 * seed
    q = _quantiles(T, seed)
    summary = {"fan_offset": {"median": 0.05, "lo90": -0.1, "hi90": 0.2},
               "sigma_px": 0.8, "converged": True, "camera": "front"}
    csv, nc = write_trajectory(tmp_path / "res", t, q, summary,
                               {"experiment": "twin", "model": "drag", "n_cameras": 3})
    assert csv.name == "trajectory.csv" and nc.name == "posterior.nc"
    assert not list((tmp_path / "res").glob(".*tmp*"))  # no temporary file left behind
    a = read_trajectory(csv)
    b = read_trajectory(nc)
    assert list(a.columns) == trajectory_columns() == list(b.columns)
    np.testing.assert_array_equal(a["time"], t)  # repr precision: exact round trip
    np.testing.assert_array_equal(b["time"], t)  # NetCDF keeps float64 exactly
    for name in NAMES:
        for key, suffix in (("median", ""), ("lo90", "_lo90"), ("hi95", "_hi95")):
            np.testing.assert_array_equal(b[name + suffix], q[name][key])
            np.testing.assert_array_equal(a[name + suffix], q[name][key])
    assert b.attrs["globals_summary"] == summary
    assert b.attrs["model"] == "drag"
    back = quantiles_from_frame(b)
    np.testing.assert_array_equal(back["v_T"]["lo95"], q["v_T"]["lo95"])


def test_cf_trajectory_structure(tmp_path):
    T = 30
    t = np.arange(T) / 30.0
    q = _quantiles(T, 3, names=("x", "y", "z", "vz"))
    q["vz"] = {"median": q["vz"]["median"], "lo90": q["vz"]["lo90"], "hi90": q["vz"]["hi90"]}
    _, nc = write_trajectory(tmp_path, t, q, {"fan_gain": {"median": 0.2, "sd": 0.004}}, {})
    with xr.open_dataset(nc, engine=netcdf_engine(), decode_times=False) as ds:
        assert ds.attrs["Conventions"] == "CF-1.8"
        assert ds.attrs["featureType"] == "trajectory"
        assert ds.sizes["trajectory"] == 1 and ds.sizes["obs"] == T
        assert ds["trajectory"].attrs["cf_role"] == "trajectory_id"
        assert ds["z"].attrs["units"] == "m" and ds["z"].attrs["positive"] == "up"
        assert ds["vz"].attrs["units"] == "m s-1"
        assert ds["vz"].attrs["ancillary_variables"] == "vz_lo90 vz_hi90"
        assert ds["vz_lo90"].attrs["ci_level"] == pytest.approx(0.9)
        assert ds["vz_hi90"].attrs["quantile"] == pytest.approx(0.95)
        assert "vz_lo95" not in ds  # not given: not invented
        assert set(ds["vz"].encoding["coordinates"].split()) == {"time", "x", "y", "z"}
        assert ds["parameter"].values.tolist() == ["fan_gain"]
        assert ds["parameter_sd"].values.tolist() == [0.004]
    # Quantities not estimated are NaN columns in the CSV, so the column set never changes.
    table = read_trajectory(tmp_path / "trajectory.csv")
    assert table["v_T"].isna().all() and table["vz_lo95"].isna().all()
    assert np.isfinite(table["vz_lo90"]).all()


def test_bad_input_writes_nothing(tmp_path):
    t = np.arange(10) / 30.0
    q = _quantiles(10, 0, names=("x", "y", "z"))
    with pytest.raises(InputError, match="strictly increasing"):
        write_trajectory(tmp_path, t[::-1], q, None, {})
    with pytest.raises(InputError, match="position component 'z'"):
        write_trajectory(tmp_path, t, {"x": q["x"], "y": q["y"]}, None, {})
    with pytest.raises(InputError, match="shape"):
        write_trajectory(tmp_path, t, {**q, "vx": {"median": np.zeros(9)}}, None, {})
    with pytest.raises(InputError, match="unknown quantities"):
        write_trajectory(tmp_path, t, {**q, "w": {"median": t}}, None, {})
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(InputError, match="not found"):
        read_trajectory(tmp_path / "trajectory.csv")
    (tmp_path / "bad.csv").write_text("time,x,y,z\n0.1,0,0,0\n0.0,0,0,0\n")
    with pytest.raises(InputError, match="strictly increasing"):
        read_trajectory(tmp_path / "bad.csv")
    (tmp_path / "no_z.csv").write_text("time,x,y\n0.0,0,0\n")
    with pytest.raises(InputError, match="'z'"):
        read_trajectory(tmp_path / "no_z.csv")
