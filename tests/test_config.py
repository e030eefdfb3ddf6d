"""The experiment file loader."""

import pytest

from fbtrack.config import load_experiment
from fbtrack.errors import InputError


def _write(tmp_path, text):
    path = tmp_path / "experiment.toml"
    path.write_text(text)
    return path


def test_minimal_experiment_uses_builtin_models(tmp_path):
    exp = load_experiment(_write(tmp_path, '[experiment]\nname = "x"\n[videos]\nfront = "f.mp4"\n'))
    assert exp.name == "x"
    assert exp.videos["front"] == (tmp_path / "f.mp4").resolve()
    assert exp.rig.names == ("front", "left", "top")
    assert exp.board.inner_corners == (9, 6)
    assert exp.results_dir == tmp_path.resolve() / "results"


def test_folder_is_accepted_for_the_file(tmp_path):
    _write(tmp_path, "[experiment]\n")
    assert load_experiment(tmp_path).path.name == "experiment.toml"


@pytest.mark.parametrize("text, fragment", [
    ("[videos]\nside = 'a.mp4'\n", "videos.side"),
    ("[calibration]\nboard = { columns = 2, rows = 7 }\n", "calibration.board"),
    ("[models]\nrig = 'missing.toml'\n", "file not found"),
    ("[experiment\n", "malformed TOML"),
])
def test_bad_experiment_files_name_the_problem(tmp_path, text, fragment):
    with pytest.raises(InputError, match=fragment.replace(".", r"\.")):
        load_experiment(_write(tmp_path, text))


def test_missing_experiment_file(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        load_experiment(tmp_path / "nope.toml")


def test_settings_from_table_checks_every_key() -> None:
    from dataclasses import dataclass

    from fbtrack.config import settings_from_table

    @dataclass(frozen=True)
    class Params:
        on: bool = True
        count: int = 3
        rate: float = 0.5
        offset: float = 0.0
        name: str = "a"
        pair: tuple[float, ...] = (1.0, 2.0)
        optional: float | None = None

    got = settings_from_table(Params, {"on": False, "count": 4.0, "rate": 2, "offset": -1.5,
                                       "pair": [3, 4], "optional": 7}, "stage", "e.toml",
                              positive=["rate"], signed=["offset"])
    assert got == {"on": False, "count": 4, "rate": 2.0, "offset": -1.5, "pair": (3.0, 4.0),
                   "optional": 7.0}
    assert isinstance(got["count"], int) and isinstance(got["rate"], float)
    cases = [({"cont": 1}, r"\[stage\] unknown key 'cont' \(known: on, count"),
             ({"on": 1}, "on must be true or false"),
             ({"count": 2.5}, "count must be an integer"),
             ({"count": -1}, "count must be >= 0"),
             ({"rate": 0}, "rate must be > 0"),
             ({"rate": float("nan")}, "rate must be a finite number"),
             ({"name": 3}, "name must be a string"),
             ({"pair": "1,2"}, "pair must be a list of numbers"),
             ({"optional": "x"}, "optional must be a finite number")]
    for table, message in cases:
        with pytest.raises(InputError, match=message) as err:
            settings_from_table(Params, table, "stage", "e.toml", positive=["rate"])
        assert "e.toml" in str(err.value)

    def upper(value):
        if not isinstance(value, str):
            raise ValueError("must be text")
        return value.upper()

    assert settings_from_table(Params, {"name": "b"}, "s", custom={"name": upper}) == \
        {"name": "B"}
    with pytest.raises(InputError, match=r"\[s\] name: must be text"):
        settings_from_table(Params, {"name": 1}, "s", custom={"name": upper})


def test_every_stage_checks_its_table_with_the_shared_helper() -> None:
    """[detect] and [estimate] go through settings_from_table: a wrong type is named with its
    section, key and file, and the stage's own range checks still apply."""
    import pytest

    from fbtrack.detect import DetectParams
    from fbtrack.errors import InputError
    from fbtrack.estimate import FitSettings

    s = FitSettings.from_mapping({"accel_time": [0.3, 1.0], "walkers": 20.0,
                                  "air_level": "joint"}, "e.toml")
    assert s.accel_time == (0.3, 1.0) and s.walkers == 20 and isinstance(s.walkers, int)
    for bad, msg in (({"walkrs": 2}, r"\[estimate\] unknown key 'walkrs'"),
                     ({"walkers": "x"}, r"\[estimate\] walkers must be an integer"),
                     ({"walls": 1}, r"\[estimate\] walls must be true or false"),
                     ({"air_level": "both"}, r"\[estimate\] air_level must be 'joint' or 'cut'"),
                     ({"gn_tol": 0}, r"\[estimate\] gn_tol must be > 0")):
        with pytest.raises(InputError, match=msg) as exc:
            FitSettings.from_mapping(bad, "e.toml")
        assert "e.toml" in str(exc.value)
    for bad, msg in (({"threshold": "20"}, r"\[detect\] threshold must be a finite number"),
                     ({"init": {"front": [1]}}, r"\[detect\] init: front must be \[u, v\]"),
                     ({"coarse_factor": 3}, r"\[detect\] coarse_factor must be a power of two")):
        with pytest.raises(InputError, match=msg):
            DetectParams.from_dict(bad, "e.toml")


def test_every_unknown_key_is_listed_at_once_with_the_nearest_known_one(tmp_path):
    text = ('[experiment]\nname = "x"\n[calibration]\nbord = { columns = 10, rows = 7 }\n'
            '[calibration.survey_board.front]\nsqare = 0.04\n'
            '[logs]\nfan = "fan.csv"\nfan_clok = "lights_off"\n'
            '[videos]\ntpo = "t.mp4"\n[report]\ntitle = "x"\n')
    path = _write(tmp_path, text)
    with pytest.raises(InputError) as err:
        load_experiment(path)
    assert err.value.path == path
    assert err.value.problem == (
        "5 problems: unknown key 'calibration.bord' (did you mean 'calibration.board'?); "
        "unknown key 'calibration.survey_board.front.sqare' (did you mean "
        "'calibration.survey_board.front.square'?); unknown key 'logs.fan_clok' (did you mean "
        "'logs.fan_clock'?); videos.tpo: camera names must be one of ('front', 'left', 'top') "
        "(did you mean 'videos.top'?); unknown table [report] (known: experiment, models, "
        "videos, calibration, logs, annotations, truth, calibrate, sync, detect, estimate, "
        "analyse, reference)")
    assert not (tmp_path / "results").exists()


def test_the_calibration_keys_of_other_boards_are_known(tmp_path):
    """Per-purpose boards: pattern, ChArUco's marker and dictionary, a survey board per camera,
    several survey photos per camera."""
    from fbtrack.schema import EXPERIMENT_FILE, problems

    data = {"calibration": {
        "board": {"columns": 10, "rows": 7, "square": 0.025, "pattern": "charuco",
                  "marker": 0.018, "dictionary": "DICT_5X5_100"},
        "survey": {"front": ["a.png", "b.png"], "top": "c.png"},
        "survey_board": {"top": {"columns": 8, "rows": 6, "square": 0.045,
                                 "pattern": "chessboard"}},
        "survey_board_pose": {"top": {"rvec": [0, 0, 0], "t": [0, 0, 0], "sd_rot": 1e-3,
                                      "sd_t": 1e-3}}}}
    assert problems(data, EXPERIMENT_FILE) == []


@pytest.mark.parametrize("logs, experiment, fragment", [
    ('fan_clock = "lightsoff"', "", "logs.fan_clock must be one of 'insertion', 'lights_off', "
     "'wallclock', got 'lightsoff'"),
    ('fan_unit = "kW"', "", "logs.fan_unit must be one of '%', 'Hz', 'rpm', 'm/s', got 'kW'"),
    ('environment_clock = 3', "", "logs.environment_clock must be one of"),
    ('fan_clock = "wallclock"', "", "logs.fan_clock = 'wallclock' needs [experiment] "
     "insertion_wallclock"),
    ("", 'insertion_wallclock = "10 am"', "experiment.insertion_wallclock is not an ISO 8601 "
     "date-time: '10 am'"),
    ("", 'timezone = "Mars/Olympus"', "experiment.timezone unknown time zone 'Mars/Olympus'"),
    ('fan_unit = "Hz"', "", "logs.fan_unit = 'Hz': the tunnel file states no full speed in Hz; "
     "give [fan] full_speed_hz"),
])
def test_bad_log_clocks_and_units_are_one_clear_error(tmp_path, logs, experiment, fragment):
    path = _write(tmp_path, f'[experiment]\n{experiment}\n[logs]\nfan = "fan.csv"\n{logs}\n')
    with pytest.raises(InputError) as err:
        load_experiment(path)
    assert fragment in err.value.problem and err.value.path == path


def test_clock_keys_are_read(tmp_path):
    from datetime import datetime, timedelta, timezone

    exp = load_experiment(_write(tmp_path, (
        '[experiment]\ninsertion_wallclock = "2026-03-02T10:00:00+11:00"\n'
        'lights_off_wallclock = 2026-03-02T09:59:52\ntimezone = "+11:00"\n'
        '[logs]\nfan = "fan.csv"\nfan_clock = "lights_off"\n')))
    zone = timezone(timedelta(hours=11))
    assert exp.insertion_wallclock == datetime(2026, 3, 2, 10, tzinfo=zone)
    assert exp.lights_off_wallclock == datetime(2026, 3, 2, 9, 59, 52, tzinfo=zone)
    assert (exp.fan_clock, exp.fan_unit, exp.environment_clock) == ("lights_off", "%",
                                                                     "wallclock")
