"""JAX's float64 switch: importing fbtrack leaves it alone; the public fit turns it on.

Both run in a fresh interpreter: in the test session the estimator's conftest (and any fit an
earlier test made) has switched float64 on for the whole process already.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

_SCRIPT = textwrap.dedent("""
    import importlib, json, pkgutil
    import jax
    import fbtrack

    names = [m.name for m in pkgutil.walk_packages(fbtrack.__path__, "fbtrack.")
             if m.name != "fbtrack.__main__"]
    flipped = []
    for name in names:
        importlib.import_module(name)
        if jax.config.jax_enable_x64 and not flipped:
            flipped.append(name)
    print(json.dumps({"modules": len(names), "x64": bool(jax.config.jax_enable_x64),
                      "flipped_by": flipped}), flush=True)

    import numpy as np
    from fbtrack.estimate import FitSettings, fit
    from fbtrack.estimate.simulate import (calibration_with_errors, detections_from_flight,
                                           simulate_flight)
    from fbtrack.models import load_rig, load_tunnel

    tunnel, rig = load_tunnel(), load_rig()
    flight = simulate_flight(tunnel, seconds=1.0, seed=3)
    det = detections_from_flight(flight, rig.cameras, seed=3, tunnel=tunnel)
    cal = calibration_with_errors(rig.cameras, np.deg2rad(0.05), 0.001, 3)
    # The smallest public fit (any rig, no noise EM, no emcee): its compilation is the cost.
    res = fit(det, cal, None, model="kinematic", mcmc=False, progress=False,
              settings=FitSettings(estimate_noise=False))
    run = res.runs[0]
    print(json.dumps({"x64": bool(jax.config.jax_enable_x64), "states": str(run.states.dtype),
                      "state_sd": str(run.state_sd.dtype)}))
""")


@pytest.fixture(scope="module")
def fresh() -> list[dict]:
    """The script's two JSON lines (after every import; after the fit)."""
    # XLA's optimisation passes off in the fresh interpreter (as the suite's compile-bound
    # files, tests/conftest.py): a dtype does not depend on them, and the fit's compilation,
    # this file's whole cost, falls from ~20 to ~13 CPU s.
    env = {**os.environ, "JAX_DISABLE_MOST_OPTIMIZATIONS": "1"}
    out = subprocess.run([sys.executable, "-c", _SCRIPT], capture_output=True, text=True,
                         timeout=600, env=env)
    lines = [json.loads(x) for x in out.stdout.splitlines() if x.startswith("{")]
    assert lines, out.stderr[-3000:]
    return lines + [{"error": out.stderr[-3000:]}] * (2 - len(lines))


def test_importing_fbtrack_leaves_jax_float64_off(fresh):
    imports = fresh[0]
    assert imports["modules"] > 100          # every module of the package was imported
    assert imports["x64"] is False, f"x64 switched on by importing {imports['flipped_by']}"


def test_a_public_fit_computes_in_float64(fresh):
    after = fresh[1]
    assert "error" not in after, after.get("error")
    # Without the entry point's switch the same fit returns float32 states (checked by hand
    # with enable_x64 stubbed out).
    assert after == {"x64": True, "states": "float64", "state_sd": "float64"}
