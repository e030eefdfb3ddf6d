"""TOA5 (Campbell Scientific CR1000) reading and writing."""

from __future__ import annotations

from datetime import datetime, timedelta
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fbtrack.errors import InputError
from fbtrack.io.toa5 import LONG_MISSING, read_toa5, write_toa5

DATA = Path(__file__).parent / "data"

# data/campbell_toa5_example.dat: the example of the LoggerNet manual's TOA5 page, as
# Campbell Scientific documents it.
CAMPBELL_EXAMPLE = (DATA / "campbell_toa5_example.dat").read_text()

# A 5 Hz table as a CR1000 writes it: whole and fractional seconds mixed, quoted "NAN",
# array-element names, a LONG field with its missing-value sentinel, CRLF line ends.
FIVE_HZ = (
    '"TOA5","VWT_Env","CR1000","5518","CR1000.Std.32.03","CPU:VWT_env.CR1","21034","Env5Hz"\r\n'
    '"TIMESTAMP","RECORD","AirT_C(1)","AirT_C(2)","RH","Count"\r\n'
    '"TS","RN","Deg C","Deg C","%",""\r\n'
    '"","","Smp","Smp","Avg","Tot"\r\n'
    '"2026-03-01 10:00:00",100,21.31,24.05,38.2,5\r\n'
    '"2026-03-01 10:00:00.2",101,21.32,"NAN",38.1,-2147483648\r\n'
    '"2026-03-01 10:00:00.4",102,21.3,24.07,"NAN",7\r\n'
    '"2026-03-01 10:00:00.6",103,"INF",24.08,38.3,8\r\n'
    '"2026-03-01 10:00:00.8",104,21.29,24.1,38.2,9\r\n'
    '"2026-03-01 10:00:01",105,21.28,24.1,38.2,10\r\n'
)


def test_campbell_documented_example(tmp_path):
    p = tmp_path / "test.dat"
    p.write_text(CAMPBELL_EXAMPLE)
    t = read_toa5(p)
    assert t.meta == {"format": "TOA5", "station": "CR1000", "model": "CR1000", "serial": "1031",
                      "os": "CR1000.Std.00.60", "program": "CPU:Test.CR1", "signature": "4062",
                      "table": "Test"}
    assert t.units == {"TIMESTAMP": "TS", "RECORD": "RN", "batt_volt_Min": "Volts", "PTemp": "C"}
    assert t.processing["batt_volt_Min"] == "Min" and t.processing["PTemp"] == "Smp"
    assert list(t.data.index) == [pd.Timestamp("2004-11-11 15:03:45"),
                                  pd.Timestamp("2004-11-11 15:04:00")]
    assert t.data["RECORD"].tolist() == [0, 1]
    assert t.data["PTemp"].tolist() == [24.92, 24.95]
    assert t.warnings == []


def test_mixed_fractional_seconds_nan_inf_and_long_missing(tmp_path):
    p = tmp_path / "env.dat"
    p.write_bytes(FIVE_HZ.encode())
    t = read_toa5(p)
    assert isinstance(t.data.index, pd.DatetimeIndex)
    # Every timestamp parsed, fractions kept (the parse_dates pitfall leaves them as text).
    np.testing.assert_allclose(t.seconds_since("2026-03-01 10:00:00"),
                               [0.0, 0.2, 0.4, 0.6, 0.8, 1.0], atol=1e-9)
    a2 = t.data["AirT_C(2)"].to_numpy()
    assert a2.dtype == float and np.isnan(a2[1]) and a2[0] == 24.05
    assert np.isnan(t.data["RH"].iloc[2])
    assert t.data["AirT_C(1)"].iloc[3] == np.inf
    count = t.data["Count"].to_numpy()
    assert np.isnan(count[1]) and count[0] == 5 and count[-1] == 10
    assert t.data["RECORD"].dtype == np.int64 and t.data["RECORD"].iloc[0] == 100
    assert t.meta["table"] == "Env5Hz" and t.units["AirT_C(1)"] == "Deg C"
    assert t.processing["Count"] == "Tot"


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_write_read_round_trip(tmp_path, seed):
    rng = np.random.default_rng(seed)
    n = 40
    t0 = datetime(2026, 3, 1, 9, 59, 58)
    stamps = [t0 + timedelta(milliseconds=200 * i) for i in range(n)]
    temp = 21 + rng.standard_normal(n)
    temp[rng.choice(n, 3, replace=False)] = np.nan
    rh = 40 + rng.standard_normal(n) * 1e-3
    rh[5] = -np.inf
    counts = rng.integers(0, 1000, n)
    status = np.array([f"ok {i}" if i % 7 else 'say "hi"' for i in range(n)], dtype=object)
    p = write_toa5(tmp_path / "e.dat", stamps,
                   {"AirT": temp, "RH": rh, "N": counts, "Status": status},
                   {"AirT": "Deg C", "RH": "%"}, {"AirT": "Avg"}, station="VWT", table="Env5Hz")
    lines = p.read_text().splitlines()
    assert lines[0].startswith('"TOA5","VWT","CR1000"') and lines[0].endswith('"Env5Hz"')
    assert lines[1] == '"TIMESTAMP","RECORD","AirT","RH","N","Status"'
    assert lines[2] == '"TS","RN","Deg C","%","",""'
    assert lines[3] == '"","","Avg","Smp","Smp","Smp"'
    # Whole seconds are written without a fraction, others with one, as a logger does.
    assert lines[4].startswith('"2026-03-01 09:59:58",0,')
    assert lines[5].startswith('"2026-03-01 09:59:58.2",1,')
    assert '"NAN"' in p.read_text() and '"-INF"' in p.read_text()

    t = read_toa5(p)
    assert list(t.data.index) == [pd.Timestamp(s) for s in stamps]
    assert np.array_equal(t.data["AirT"].to_numpy(), temp, equal_nan=True)
    assert np.array_equal(t.data["RH"].to_numpy(), rh)
    assert np.array_equal(t.data["N"].to_numpy(), counts)
    assert t.data["Status"].tolist() == list(status)
    assert t.data["RECORD"].tolist() == list(range(n))
    assert t.meta["station"] == "VWT"


def test_reader_errors_name_file_and_line(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_toa5(tmp_path / "none.dat")
    p = tmp_path / "x.dat"
    p.write_text("a,b\n1,2\n3,4\n5,6\n")
    with pytest.raises(InputError, match="not a TOA5 file") as err:
        read_toa5(p)
    assert str(p) in str(err.value)
    lines = CAMPBELL_EXAMPLE.splitlines()
    p.write_text("\n".join([*lines, '"2004-11-11 15:04:15",2,13.7']) + "\n")
    with pytest.raises(InputError, match="line 7: 3 fields, header declares 4"):
        read_toa5(p)
    p.write_text("\n".join([*lines, '"yesterday noon",2,13.7,24.9']) + "\n")
    with pytest.raises(InputError, match="line 7: cannot parse TIMESTAMP"):
        read_toa5(p)
    p.write_text("\n".join([*lines, *lines]) + "\n")
    with pytest.raises(InputError, match="line 7: a second TOA5 header"):
        read_toa5(p)
    p.write_text("\n".join([lines[0], lines[1], lines[2][: -len(',"C"')], lines[3]]) + "\n")
    with pytest.raises(InputError, match="header lines 2-4"):
        read_toa5(p)


def test_record_reset_is_reported(tmp_path):
    p = tmp_path / "r.dat"
    p.write_text(CAMPBELL_EXAMPLE + '"2004-11-11 15:04:15",0,13.6,24.9\n')
    t = read_toa5(p)
    assert any("RECORD" in w for w in t.warnings)


def test_writer_rejects_bad_input(tmp_path):
    with pytest.raises(ValueError, match="expected 2"):
        write_toa5(tmp_path / "a.dat", [datetime(2026, 1, 1)] * 2, {"x": np.arange(3)}, {})
    assert LONG_MISSING == -(2**31)
