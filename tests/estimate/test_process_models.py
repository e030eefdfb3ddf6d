"""The motion model as an object: the registry, ``[estimate] model``, the classes' contracts, and
fits equal to those of the code before the refactor (stored results)."""

from pathlib import Path

import numpy as np
import pytest

from fbtrack.errors import InputError
from fbtrack.estimate import FitSettings
from fbtrack.estimate.models import (
    AbstractProcessModel,
    get_model,
    model_names,
    registry,
)

from .conftest import make_case

DATA = Path(__file__).parent / "data"


def test_the_registry_names_every_model_and_refuses_others():
    names = model_names()
    assert names[0] == "drag" and {"drag", "kinematic", "ballistic"} <= set(names)
    for name, cls in registry().items():
        assert get_model(name) is cls and cls.name == name
        assert issubclass(cls, AbstractProcessModel)
        # The CLI lists the models from their modules' names without importing jax.
        assert cls.__module__ == f"fbtrack.estimate.models.{name}"
        assert not cls.__subclasses__(), f"{name} is final"
        assert len(cls.global_names) == len(cls.global_units)
        assert set(cls.absent) <= {"v_T", "air_speed"}
        for rows in cls.noise_groups.values():
            assert all(0 <= r for r in rows)
    with pytest.raises(InputError, match=r"unknown model 'dragg'; the known models are drag, "):
        get_model("dragg")


def test_the_experiment_file_names_the_model(tmp_path):
    assert FitSettings().model == "drag"
    assert FitSettings.from_mapping({"model": "kinematic"}).model == "kinematic"
    exp = tmp_path / "experiment.toml"
    with pytest.raises(InputError, match=r"experiment\.toml: \[estimate\] model must be one of "
                                         r"\['drag', .*got 'balistic'"):
        FitSettings.from_mapping({"model": "balistic"}, exp)


def test_the_cli_lists_the_registry(capsys):
    from fbtrack.cli import _fit_models

    assert list(_fit_models()) == list(model_names())
    assert all(_fit_models().values())


# --- the refactor preserved the fits ------------------------------------------------------

def _baseline_arrays(tunnel, rig) -> dict[str, np.ndarray]:
    """MAP, Laplace sd and log marginal likelihood of a drag flight (10 s, seed 11) and of a
    thrown ball (ballistic, no tunnel) at their settings' noise scales (no EM): the shapes of
    the other tests' fits, so nothing new is compiled. Uses only what the code before the
    refactor had too (``data/baseline_pre_refactor.npz`` was written by it)."""
    from fbtrack.estimate.data import build_problem, initial_states, prepare_run
    from fbtrack.estimate.laplace import frame_sd, laplace
    from fbtrack.estimate.map import solve_map
    from fbtrack.estimate.noise import log_marginal
    from fbtrack.estimate.simulate import calibration_about_centres
    from fbtrack.estimate.simulate_throw import detections_from_rig, random_rig, thrown_flight

    flight, det, cal = make_case(tunnel, rig, 11)
    throw = thrown_flight(seconds=1.0, fps=60.0, seed=5, v_T=20.0)
    cams = random_rig(throw, 3, seed=5)
    cases = {"drag": (det, cal, tunnel, flight.fan_log),
             "ballistic": (detections_from_rig(throw, cams, pixel_sd=1.0, seed=5),
                           calibration_about_centres(cams, np.deg2rad(0.05), 0.002, 5), None,
                           None)}
    out = {}
    st = FitSettings()
    for model, (d, c, tun, fan) in cases.items():
        run = prepare_run(d, c, tun, fan, model)
        pb, y0, _ = build_problem([run], [initial_states(run, tun, model)], tun, model, st)
        res = solve_map(pb, y0, "auto", st.rtol, st.atol, st.max_steps, st.gn_tol)
        lap = laplace(res.y, pb)
        out[f"{model}_traj"] = np.asarray(res.y["traj"])
        out[f"{model}_glob"] = np.asarray(res.y["glob"])
        out[f"{model}_sd"] = frame_sd(lap.marg)
        out[f"{model}_log_marginal"] = np.array([log_marginal(pb, lap), res.cost])
    return out


def test_fits_equal_those_before_the_refactor(tunnel, rig):
    """The process models as objects are the string-dispatched code rearranged: the same MAP,
    Laplace sds and marginal likelihood (to 1e-12 relative; bit-identical on the machine that
    stored them). The full comparison (noise EM, probes, emcee chains, campaigns, every model)
    is /work/notes/baseline_fits/make.py (max abs diff 0 on every array)."""
    ref = dict(np.load(DATA / "baseline_pre_refactor.npz"))
    new = _baseline_arrays(tunnel, rig)
    assert set(ref) == set(new)
    for k, a in ref.items():
        np.testing.assert_allclose(new[k], a, rtol=1e-12, atol=1e-12 * np.max(np.abs(a)),
                                   err_msg=k)

