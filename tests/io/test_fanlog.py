"""Fan log: round trip, step-hold lookup, and one clear error per kind of bad file."""

from __future__ import annotations

from datetime import datetime, timedelta

import numpy as np
import pytest

from fbtrack.errors import InputError
from fbtrack.io.fanlog import FanChange, FanLog, read_fan_log, write_fan_log


def test_setting_at_holds_each_change():
    log = FanLog(np.array([-2.0, 3.0, 7.5]), np.array([50.0, 55.0, 52.5]))
    t = np.array([-3.0, -2.0, 0.0, 2.999, 3.0, 7.4, 7.5, 100.0])
    np.testing.assert_array_equal(log.setting_at(t),
                                  [np.nan, 50, 50, 50, 55, 55, 52.5, 52.5])
    assert log.setting_at(4.0).shape == ()
    assert log.covers(0.0, 20.0) and not log.covers(-5.0, 1.0)
    assert log.changes() == [FanChange(3.0, 50.0, 55.0), FanChange(7.5, 55.0, 52.5)]
    assert log.changes(0.0, 5.0) == [FanChange(3.0, 50.0, 55.0)]
    np.testing.assert_array_equal(log.breakpoints(0.0, 7.5), [3.0])
    assert len(FanLog.from_events([(0.0, 40.0), (1.0, 41.0)])) == 2


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_round_trip_with_wallclock(tmp_path, seed):
    rng = np.random.default_rng(seed)
    times = np.concatenate([[-rng.uniform(0, 5)], np.sort(rng.uniform(0.1, 60, 6))])
    settings = rng.uniform(20, 80, times.size)
    t0 = datetime(2026, 3, 1, 10, 0, 0)
    wall = [t0 + timedelta(seconds=float(t)) for t in times]
    p = write_fan_log(tmp_path / "fan.csv", times, settings, wallclock=wall)
    assert p.read_text().splitlines()[0] == "time,fan,wallclock"
    log = read_fan_log(p)
    assert np.array_equal(log.times, times) and np.array_equal(log.settings, settings)
    # Wallclock is stored to the millisecond; the insertion instant comes back to 1 ms.
    offset = (log.insertion_wallclock - np.datetime64(t0, "ns")) / np.timedelta64(1, "ms")
    assert abs(offset) <= 1.0
    p2 = write_fan_log(tmp_path / "plain.csv", times, settings)
    back = read_fan_log(p2)
    assert back.wallclock is None and back.insertion_wallclock is None
    assert np.array_equal(back.settings, settings)


@pytest.mark.parametrize(("text", "pattern"), [
    ("time,fan\n0,50\n2,nan\n", r"line 3: fan setting is nan"),
    ("time,fan\n0,50\n5,52\n4,53\n", r"line 4: time 4 s is not after the previous row's 5 s"),
    ("time,fan\n0,50\n5,52\n5,53\n", r"line 4: time 5 s is not after"),
    ("time,setting\n0,50\n", r"line 1: missing column\(s\) fan"),
    ("fan\n50\n", r"line 1: missing column\(s\) time"),
    ("time,fan\n0,50\n1,-3\n", r"line 3: fan setting -3 % is outside"),
    ("time,fan\n0,50\n1,abc\n", r"line 3: fan 'abc' is not a number"),
    ("time,fan\n1.5,50\n", r"line 2: first row is at t = 1.5 s, after insertion"),
    ("time,fan\n0,50,1\n", r"line 2: 3 fields, header has 2"),
    ("# operator log\ntime,fan\n0,50\ninf,51\n", r"line 4: time is inf"),
    ("time,fan\n", r"header but no rows"),
    ("", r"empty"),
    ("time,fan,wallclock\n0,50,2026-03-01T10:00:00\n1,51,soon\n", r"line 3: wallclock 'soon'"),
])
def test_bad_fan_logs_give_one_clear_error(tmp_path, text, pattern):
    p = tmp_path / "fan.csv"
    p.write_text(text)
    with pytest.raises(InputError, match=pattern) as err:
        read_fan_log(p)
    assert str(err.value).startswith(str(p))


def test_missing_file_and_invalid_writer_input(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_fan_log(tmp_path / "nope.csv")
    with pytest.raises(ValueError, match="not after"):
        write_fan_log(tmp_path / "f.csv", [0.0, 2.0, 1.0], [50.0, 51.0, 52.0])
    assert not (tmp_path / "f.csv").exists()
