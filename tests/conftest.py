"""Suite-wide set-up: JAX's persistent compilation cache, shared by the xdist workers and by the
interpreters the tests start.

Most of the suite's time is XLA compiling the same fits (the same problem shapes) in several
test files, which the workers would otherwise each compile again, and in subprocesses (a fresh
interpreter, the command line) that start with an empty in-memory cache. The cache lives under
the repository's ``.pytest_cache`` (ignored by git), in a folder per CPU kind (XLA refuses
executables built for other CPU features), so a clean clone's first run fills it and shares it
within that run, and later runs load from it. The environment variables are set before any test
module imports JAX, and are inherited by subprocesses; a ``JAX_COMPILATION_CACHE_DIR`` already
set is kept. Caching changes no number: a loaded executable is the one XLA compiled.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from fbtrack.batch import cpu_tag

_CACHE = Path(__file__).resolve().parent.parent / ".pytest_cache" / "jax-compilation" / cpu_tag()
_SETTINGS = {
    "JAX_COMPILATION_CACHE_DIR": str(_CACHE),
    # Every compilation worth a file (the default 1 s leaves out the many 0.1-1 s ones a fit
    # makes); a load is a few milliseconds. No threshold at all (every 10-100 ms compilation
    # too) saved 3 of 24 CPU s on test_any_rig run twice in two processes, but the clean-clone
    # suite with it took 734 s against 673-697 s (2026-12-25): thousands of small entries
    # under the size limit's file lock; not kept.
    "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0.1",
    # A size limit turns on JAX's file lock, so a worker never reads an entry another worker
    # is still writing (the whole suite's cache is ~100 MB).
    "JAX_COMPILATION_CACHE_MAX_SIZE": str(4 << 30),
}
for _key, _value in _SETTINGS.items():
    os.environ.setdefault(_key, _value)
Path(os.environ["JAX_COMPILATION_CACHE_DIR"]).mkdir(parents=True, exist_ok=True)

if "jax" in sys.modules:  # a plugin imported JAX before this file: its config read the env already
    import jax

    jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
    jax.config.update("jax_persistent_cache_min_compile_time_secs",
                      float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))
    jax.config.update("jax_compilation_cache_max_size",
                      int(os.environ["JAX_COMPILATION_CACHE_MAX_SIZE"]))


# -- one BLAS thread per xdist worker -------------------------------------------------------------
# `-n auto` starts a worker per core, and each worker's OpenBLAS would start a thread per core
# as well: on the 2-core machine the survey Monte Carlo's CPU time was 3x its one-thread time,
# the threads spinning for each other. Under xdist each worker keeps to one BLAS thread (the
# variable for the subprocesses the tests start; numpy is already loaded by a plugin, so its
# OpenBLAS is told directly). A thread count changes no number here: OpenBLAS splits a product
# by blocks of rows and columns, not along the sum.
def _one_blas_thread() -> None:
    import ctypes

    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    try:
        with open("/proc/self/maps") as maps:
            libs = {line.split()[-1] for line in maps if "openblas" in line.lower()}
    except OSError:  # not Linux: the variable alone
        return
    for lib in sorted(libs):
        try:
            handle = ctypes.CDLL(lib)
        except OSError:
            continue
        for name in ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
                     "openblas_set_num_threads64_", "openblas_set_num_threads"):
            setter = getattr(handle, name, None)
            if setter is not None:
                setter(1)
                break


if os.environ.get("PYTEST_XDIST_WORKER"):
    _one_blas_thread()


# -- the quick tier ------------------------------------------------------------------------------
# `pytest -m "not heavy"` (README): the suite less the tests that fit, render or calibrate for
# more than a few seconds each (measured cold with `--durations`). Heavy tests still run in the
# README's whole-suite command; this is the developer's inner loop, not a replacement for it.
HEAVY = (
    # Over ~15 s each (cold, --durations, 2 busy cores):
    "tests/estimate/",                      # JAX fits (compile-bound): ~45 % of the suite
    "tests/transport/test_fit.py",
    "tests/transport/test_fit6dof.py",
    "tests/transport/test_fit6dof_fast.py",
    "tests/transport/test_fit6dof_burning.py",
    "tests/transport/test_compare.py",
    "tests/transport/test_compare_6dof.py",
    "tests/transport/test_simulate.py",
    "tests/test_calibrate.py",              # rendered boards, 300-draw Monte Carlo
    "tests/test_rig_check.py",
    "tests/test_x64.py",                    # a fit in a fresh interpreter
    "tests/test_batch.py",
    "tests/test_docs.py::test_walkthrough",
    "tests/synth/test_second_tunnel.py",
    "tests/synth/test_twin_repeats.py",
    "tests/detect/test_speckle.py",
    "tests/detect/test_body_under_flame.py",
    # 5-40 s a file: rendered scenes and videos, whole stages, reports, mkdocs.
    "tests/detect/test_tracker.py",
    "tests/detect/test_plume.py",
    "tests/detect/test_backends.py",
    "tests/detect/test_repeat_detection.py",
    "tests/detect/test_phase.py",
    "tests/detect/test_refill.py",
    "tests/detect/test_reflections.py",
    "tests/synth/test_render.py",
    "tests/synth/test_operator.py",
    "tests/synth/test_experiment.py",
    "tests/synth/test_appearance_",
    "tests/synth/test_external_flight.py",
    "tests/synth/test_boards.py",
    "tests/synth/test_physics.py",
    "tests/synth/test_scene.py",
    "tests/transport/test_air.py",
    "tests/test_report.py",
    "tests/test_pipeline_failures.py",
    "tests/test_pipeline.py",
    "tests/test_sync.py",
    "tests/test_campaign_report.py",
    "tests/test_calibrate_camera.py",
    "tests/plots/test_plots.py",
    "tests/test_docs.py::test_site_builds_strict",
    "tests/test_docs.py::test_a_broken_link_fails_the_build",
    "tests/test_survey_covariance.py::test_flat_top_board_centre_covariance_is_honest",
    "tests/test_calibrate_charuco_error.py",
    "tests/test_packaging.py",              # builds and installs the wheel
)


# -- the order of the files ---------------------------------------------------------------------
# xdist (`--dist loadfile`) hands the files to the workers in collection order, so a long file
# collected last (tests/test_*.py come after the folders) ran alone while the other workers
# idled: the longest files go first (longest processing time first), the rest keep their
# order, and tests keep their order within a file. By summed --durations in a clean-clone run
# on the 2-core machine, longest first; an order only, nothing is left out. The order also
# decides which file pays a shared programme's compilation: two files of one family (the
# 384-frame drag fits of estimate/test_fit, test_models_and_inputs, test_campaign_cut,
# test_mcmc_noise; test_pull_sd and test_centre_offset) started together on the two workers
# both compile it cold. Listing such pairs side by side did exactly that (2026-12-25: those
# files +12 to +28 CPU s each, the suite 727 s where this order gave 697 s before the files
# themselves were made cheaper), so this order, measured, is kept.
SLOWEST_FIRST = (
    "tests/estimate/test_blocksolve.py",
    "tests/estimate/test_any_rig.py",
    "tests/test_rig_check.py",
    "tests/test_docs.py",
    "tests/test_calibrate.py",
    "tests/estimate/test_fit.py",
    "tests/estimate/test_mcmc_noise.py",
    "tests/estimate/test_error_model.py",
    "tests/transport/test_fit.py",
    "tests/estimate/test_campaign_experiments.py",
    "tests/test_report.py",
    "tests/transport/test_compare.py",
    "tests/estimate/test_single_view_cut.py",
    "tests/synth/test_second_tunnel.py",
    "tests/estimate/test_still_air_drag.py",
    "tests/estimate/test_campaign_cut.py",
    "tests/estimate/test_gross_errors.py",
    "tests/estimate/test_centre_offset.py",
    "tests/test_x64.py",
)


def pytest_collection_modifyitems(config, items):  # noqa: ARG001 (pytest's hook signature)
    for item in items:
        if item.nodeid.startswith(HEAVY):
            item.add_marker(pytest.mark.heavy)
    rank = {path: k for k, path in enumerate(SLOWEST_FIRST)}
    # A stable sort: the order within a file, and of the files not named, is kept.
    items[:] = sorted(items, key=lambda item: rank.get(item.nodeid.split("::")[0], len(rank)))


# -- XLA's passes off where a file's time is compiling, not running --------------------------------
# A test file marked ``pytestmark = pytest.mark.xla_fast_compile`` compiles with XLA's
# optimisation passes off (``jax_disable_most_optimizations``): its fits are small and many, and
# LLVM's passes are most of each compilation. Measured in CPU seconds per file (FBTRACK_TEST_CPU
# below, the whole suite both ways on a clean clone): test_blocksolve 135 -> 82 s, test_any_rig
# 93 -> 70, test_campaign_experiments 38 -> 24, test_gross_errors 32 -> 24; where a fit runs
# long (the 6-DOF fits, 20-seed coverage, the centre-offset state) the unoptimised programme
# ran 1.3-2.6x longer, so the rest of the suite, like a user's fits, compiles optimised. The
# same programme, scheduled less cleverly: numbers move at rounding, far inside the suite's
# tolerances -- except in a search over several valleys, where rounding can pick another
# (test_compare_6dof's 6-DOF search ended elsewhere with the passes off, so that file compiles
# optimised). jit's in-memory caches do not key on the flag, so they are
# emptied where a file's setting differs from the last one's; the persistent cache does key
# on it.
_FAST_COMPILE = {"on": False}


@pytest.fixture(autouse=True, scope="module")
def _xla_passes(request):
    want = request.node.get_closest_marker("xla_fast_compile") is not None
    if "jax" not in sys.modules and not want:
        yield
        return
    import jax

    if want != _FAST_COMPILE["on"]:
        jax.clear_caches()
        jax.config.update("jax_disable_most_optimizations", want)
        _FAST_COMPILE["on"] = want
    yield


# -- CPU seconds per test (FBTRACK_TEST_CPU=FILE) ------------------------------------------------
# Wall times (``--durations``) on the shared 2-core machine move with the other sessions' load;
# a test's CPU seconds (its process's, all threads, and the subprocesses it waited for) hardly
# do. With FBTRACK_TEST_CPU set, each worker appends "<cpu s>\t<wall s>\t<node id>" per test
# (set-up, call and tear-down together) to FILE.<worker>.
if os.environ.get("FBTRACK_TEST_CPU"):
    import resource
    import time

    def _cpu_now() -> float:
        own = time.process_time()
        kids = resource.getrusage(resource.RUSAGE_CHILDREN)
        return own + kids.ru_utime + kids.ru_stime

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(item, nextitem):  # noqa: ARG001 (pytest's hook signature)
        c0, w0 = _cpu_now(), time.perf_counter()
        yield
        worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
        with open(f"{os.environ['FBTRACK_TEST_CPU']}.{worker}", "a") as out:
            out.write(f"{_cpu_now() - c0:.2f}\t{time.perf_counter() - w0:.2f}\t{item.nodeid}\n")


# -- board detection, once per photo -------------------------------------------------------------
def _memoised(detect):
    """``detect_board`` remembering its answer per (image bytes, board, refine): the files that
    calibrate the same rendered photos in several tests (each ``calibrate_experiment`` detects
    every photo again) detect each photo once. A copy is handed out every time, so no caller
    sees another's changes; the detector is deterministic, so no number changes."""
    import hashlib

    import numpy as np

    seen: dict = {}

    def detect_board(gray, board, *, refine=True):
        key = (hashlib.blake2b(np.ascontiguousarray(gray).data, digest_size=16).digest(),
               gray.shape, board, refine)
        if key not in seen:
            seen[key] = detect(gray, board, refine=refine)
        found = seen[key]
        return None if found is None else tuple(np.array(a, copy=True) for a in found)

    return detect_board


@pytest.fixture(scope="module")
def board_detection_once():
    """Board detection memoised for one test module (:func:`_memoised`), in the two places the
    calibration calls it (intrinsics and survey photos)."""
    from fbtrack.calibrate import boards, intrinsics, survey

    with pytest.MonkeyPatch.context() as mp:
        once = _memoised(boards.detect_board)
        mp.setattr(intrinsics, "detect_board", once)
        mp.setattr(survey, "detect_board", once)
        yield
