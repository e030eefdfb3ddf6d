"""Logs on any declared clock and unit (fbtrack.io.logclock): conversions to s since insertion
and %, and one clear error, writing nothing, for each kind of bad input."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import numpy as np
import pandas as pd
import pytest

from fbtrack.config import load_experiment
from fbtrack.errors import InputError
from fbtrack.experiment_logs import (
    environment_seconds,
    experiment_fan_log,
    lights_off_since_insertion,
)
from fbtrack.io.logclock import (
    ClockTies,
    clock_to_insertion,
    fan_log_since_insertion,
    parse_timezone,
)
from fbtrack.models import builtin_model
from fbtrack.sync import CameraSync, SyncResult, write_sync

FPS = 30.0


def _sync(dark_first: int = 40, insertion: int = 190, off_subframe: float | None = 40.25
          ) -> SyncResult:
    """One camera, 30 fps from t = 0: lights-off at frame 40.25, insertion at frame 190, so
    lights-off is (40.25 - 190) / 30 s = -4.991666... s since insertion."""
    levels = {} if off_subframe is None else {"off_subframe": off_subframe}
    cam = CameraSync("front", "front.mp4", 600, FPS, 0, None, insertion, dark_first, 60, None,
                     [], [], [], 1.0 / FPS, [(0, 0.0)], levels)
    return SyncResult("front", FPS, {"front": cam}, 0, None, 0, [])


def _folder(tmp_path, logs: str, experiment: str = "", tunnel_fan: str | None = None,
            sync: SyncResult | None = None):
    """An experiment folder: experiment.toml with ``[logs]`` (and ``[experiment]``) lines, an
    optional tunnel file with a ``[fan]`` table, an optional results/sync.json."""
    lines = ["[experiment]", 'name = "clock-test"', experiment]
    if tunnel_fan is not None:
        text = builtin_model("tunnels/csiro_vwt.toml").read_text() + "\n[fan]\n" + tunnel_fan
        (tmp_path / "tunnel.toml").write_text(text)
        lines += ["[models]", 'tunnel = "tunnel.toml"']
    lines += ["[logs]", 'fan = "fan.csv"', logs]
    (tmp_path / "experiment.toml").write_text("\n".join(lines) + "\n")
    if sync is not None:
        write_sync(sync, tmp_path / "results" / "sync.json")
    return tmp_path / "experiment.toml"


def _detections(t_last: float = 10.0) -> pd.DataFrame:
    t = np.arange(0.0, t_last + 1e-9, 1.0 / FPS)
    u = np.full(t.size, 500.0)
    u[-3:] = np.nan           # the last frames without a detection do not count
    return pd.DataFrame({"camera": "front", "frame": np.arange(t.size), "time": t + 0.0,
                         "u": u, "v": u})


def test_lights_off_from_the_synchronisation():
    assert lights_off_since_insertion(_sync()) == pytest.approx((40.25 - 190) / FPS)
    assert lights_off_since_insertion(_sync(off_subframe=None)) == pytest.approx(-150 / FPS)
    assert lights_off_since_insertion(_sync(dark_first=None, off_subframe=None)) is None


def test_a_lights_off_log_in_hz_becomes_seconds_since_insertion_and_percent(tmp_path):
    (tmp_path / "fan.csv").write_text("time,fan\n0.0,30.0\n7.5,35.0\n16.0,35.0\n")
    exp = load_experiment(_folder(tmp_path, 'fan_clock = "lights_off"\nfan_unit = "Hz"',
                                  tunnel_fan="full_speed_hz = 50.0", sync=_sync()))
    assert exp.fan_full_speed == {"Hz": 50.0}
    log = experiment_fan_log(exp, _detections(10.0))
    off = (40.25 - 190) / FPS
    np.testing.assert_allclose(log.times, [off, 7.5 + off, 16.0 + off])
    np.testing.assert_allclose(log.settings, [60.0, 70.0, 70.0])


def test_a_wallclock_log_with_zones_is_tied_by_the_insertion_instant(tmp_path):
    # The log in UTC, the experiment's instant in local time with a stated zone (+11:00).
    (tmp_path / "fan.csv").write_text(
        "wallclock,fan\n2026-03-01T22:59:55Z,50\n2026-03-01T23:00:04.5Z,55\n"
        "2026-03-01T23:00:20Z,55\n")
    exp = load_experiment(_folder(
        tmp_path, 'fan_clock = "wallclock"',
        'insertion_wallclock = "2026-03-02T10:00:00"\ntimezone = "Australia/Melbourne"'))
    assert exp.insertion_wallclock.utcoffset() == timedelta(hours=11)
    log = experiment_fan_log(exp, _detections(12.0))
    np.testing.assert_allclose(log.times, [-5.0, 4.5, 20.0])
    np.testing.assert_allclose(log.settings, [50.0, 55.0, 55.0])


def test_wallclock_through_lights_off_and_naive_lab_clock():
    ties = ClockTies(lights_off=-6.0, lights_off_wallclock=datetime(2026, 3, 1, 9, 59, 50))
    t = clock_to_insertion("wallclock", ties, wallclock=[pd.Timestamp("2026-03-01 10:00:00")])
    np.testing.assert_allclose(t, [4.0])      # 10 s after lights-off, which is 6 s before
    aware = ClockTies(insertion_wallclock=datetime(2026, 3, 1, 10, tzinfo=UTC))
    with pytest.raises(InputError, match="give \\[experiment\\] timezone"):
        clock_to_insertion("wallclock", aware, wallclock=[pd.Timestamp("2026-03-01 10:00:00")])
    # Without a synchronisation, both wall-clock instants give lights-off.
    both = ClockTies(insertion_wallclock=datetime(2026, 3, 1, 10, 0, 5),
                     lights_off_wallclock=datetime(2026, 3, 1, 10, 0, 0))
    np.testing.assert_allclose(clock_to_insertion("lights_off", both, times=[0.0, 1.0]),
                               [-5.0, -4.0])
    assert parse_timezone("+10:00").utcoffset(None) == timedelta(hours=10)
    assert parse_timezone("UTC-05:30").utcoffset(None) == -timedelta(hours=5, minutes=30)
    with pytest.raises(ValueError, match="unknown time zone"):
        parse_timezone("Mars/Olympus")


def test_environment_log_times_on_its_clock(tmp_path):
    (tmp_path / "fan.csv").write_text("time,fan\n0,50\n")
    exp = load_experiment(_folder(tmp_path, 'environment = "env.dat"',
                                  'insertion_wallclock = "2026-03-01T10:00:00"'))
    stamps = pd.DatetimeIndex(["2026-03-01 09:59:58", "2026-03-01 10:00:00.2"])
    np.testing.assert_allclose(environment_seconds(exp, stamps), [-2.0, 0.2])


def _fails(tmp_path, exp_path, pattern, detections=None):
    """experiment_fan_log raises one InputError matching ``pattern``; nothing is written."""
    before = sorted(p.name for p in tmp_path.rglob("*"))
    with pytest.raises(InputError, match=pattern) as err:
        experiment_fan_log(load_experiment(exp_path), detections)
    assert sorted(p.name for p in tmp_path.rglob("*")) == before
    return err.value


def test_a_log_that_ends_before_the_run_names_the_file_and_the_gap(tmp_path):
    (tmp_path / "fan.csv").write_text("time,fan\n0.0,50\n8.0,55\n")   # lights-off clock
    exp = _folder(tmp_path, 'fan_clock = "lights_off"', sync=_sync())
    off = (40.25 - 190) / FPS
    last = _detections(10.0)["time"].to_numpy()[-4]
    err = _fails(tmp_path, exp, f"fan log ends {last - (8.0 + off):.3f} s before the run's "
                 "last detection", _detections(10.0))
    assert err.path == tmp_path / "fan.csv"


def test_a_log_that_starts_after_insertion_names_the_gap(tmp_path):
    (tmp_path / "fan.csv").write_text("time,fan\n6.0,50\n30.0,55\n")
    exp = _folder(tmp_path, 'fan_clock = "lights_off"', sync=_sync())
    gap = 6.0 + (40.25 - 190) / FPS
    _fails(tmp_path, exp, f"fan log starts {gap:.3f} s after insertion", _detections())


def test_a_lights_off_log_without_sync_says_what_to_run_first(tmp_path):
    (tmp_path / "fan.csv").write_text("time,fan\n0.0,50\n30.0,55\n")
    err = _fails(tmp_path, _folder(tmp_path, 'fan_clock = "lights_off"'),
                 r"results/sync\.json does not exist: run 'fbtrack sync' on this experiment "
                 "first", _detections())
    assert err.path == tmp_path / "experiment.toml"


def test_a_wallclock_log_without_its_wallclock_column(tmp_path):
    (tmp_path / "fan.csv").write_text("time,fan\n0.0,50\n30.0,55\n")
    exp = _folder(tmp_path, 'fan_clock = "wallclock"',
                  'insertion_wallclock = "2026-03-01T10:00:00"')
    _fails(tmp_path, exp, "is on the wall clock but has no wallclock column", _detections())


def test_a_setting_above_full_speed_names_the_line(tmp_path):
    (tmp_path / "fan.csv").write_text("time,fan\n-1.0,1200\n5.0,1500\n")
    exp = _folder(tmp_path, 'fan_unit = "rpm"', tunnel_fan="full_speed_rpm = 1450")
    _fails(tmp_path, exp, r"line 3: fan setting 1500 rpm is 103\.4 % of the tunnel's full "
           r"speed \(1450 rpm\), above 100 %")


def test_the_default_log_keeps_todays_meaning(tmp_path):
    """Insertion clock, %: the first row at or before insertion, the last setting holding to
    the end of the flight (no end check), the old reader's errors."""
    (tmp_path / "fan.csv").write_text("time,fan\n-1.0,50\n3.0,55\n")
    log = experiment_fan_log(load_experiment(_folder(tmp_path, "")), _detections(20.0))
    np.testing.assert_array_equal(log.times, [-1.0, 3.0])
    (tmp_path / "fan.csv").write_text("time,fan\n1.0,50\n")
    _fails(tmp_path, tmp_path / "experiment.toml", "line 2: first row is at t = 1 s")
    with pytest.raises(InputError, match="unknown unit 'kW'"):
        fan_log_since_insertion(tmp_path / "fan.csv", unit="kW")


def test_fit_stops_on_a_log_that_ends_before_the_run_and_writes_nothing(tmp_path):
    from fbtrack.estimate import fit_experiment
    from fbtrack.io.calibration import Calibration, write_calibration
    from fbtrack.models import load_rig

    (tmp_path / "fan.csv").write_text("time,fan\n0.0,50\n8.0,55\n")
    exp = _folder(tmp_path, 'fan_clock = "lights_off"', sync=_sync())
    res = tmp_path / "results"
    write_calibration(Calibration.from_rig(load_rig()), res / "calibration.json")
    _detections(10.0).to_csv(res / "detections.csv", index=False)
    before = sorted(p.name for p in res.iterdir())
    with pytest.raises(InputError, match=r"fan log ends \d+\.\d{3} s before"):
        fit_experiment(exp, mcmc=False, progress=False)
    assert sorted(p.name for p in res.iterdir()) == before
