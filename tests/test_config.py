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
