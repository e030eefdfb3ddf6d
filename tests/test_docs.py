"""The documentation: the site builds with ``mkdocs build --strict`` (a broken link or anchor
fails it), the CLI reference is the parsers' own, and the notebook walk-through runs."""

from __future__ import annotations

import contextlib
import importlib.util
import io
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
HAVE_MKDOCS = all(importlib.util.find_spec(m) is not None
                  for m in ("mkdocs", "mkdocstrings", "mkdocstrings_handlers.python"))
needs_mkdocs = pytest.mark.skipif(not HAVE_MKDOCS, reason="mkdocs not installed (docs extra)")


def _cli_reference():
    spec = importlib.util.spec_from_file_location("cli_reference", DOCS / "cli_reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_cli_reference_is_up_to_date():
    page = _cli_reference().render()
    assert (DOCS / "cli.md").read_text() == page, \
        "docs/cli.md is out of date: run `python docs/cli_reference.py`"


def test_cli_reference_holds_every_command_and_option():
    from fbtrack.cli import build_parser

    page = _cli_reference().render()
    (sub,) = [a for a in build_parser()._actions if a.dest == "command"]
    for name, parser in sub.choices.items():
        assert f"\n## fbtrack {name}\n" in page
        section = page.split(f"\n## fbtrack {name}\n")[1].split("\n## ")[0]
        for action in parser._actions:
            for option in action.option_strings:
                if option not in ("-h", "--help"):
                    assert f"`{option}" in section or f", {option}" in section, (name, option)
            if action.help and action.option_strings != ["-h", "--help"]:
                assert " ".join(action.help.split()).replace("|", "\\|") in section


def _build(config: Path, out: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-f",
                           str(config), "-d", str(out)], capture_output=True, text=True,
                          timeout=300, cwd=config.parent)


@needs_mkdocs
def test_site_builds_strict(tmp_path):
    out = _build(ROOT / "mkdocs.yml", tmp_path / "site")
    assert out.returncode == 0, out.stdout + out.stderr
    api = (tmp_path / "site" / "api" / "index.html").read_text()
    for name in ("fbtrack.api.Experiment", "posterior", "fbtrack.estimate.fit_experiment",
                 "fbtrack.errors.InputError"):
        assert name in api, name
    cli = (tmp_path / "site" / "cli" / "index.html").read_text()
    assert 'id="fbtrack-fit"' in cli and "--no-mcmc" in cli
    assert (tmp_path / "site" / "walkthrough" / "index.html").is_file()


@needs_mkdocs
def test_a_broken_link_fails_the_build(tmp_path):
    """The strictness the site test relies on: with mkdocs.yml's own validation settings, one
    bad link and one bad anchor fail the build."""
    import yaml

    validation = yaml.safe_load((ROOT / "mkdocs.yml").read_text())["validation"]
    (tmp_path / "docs").mkdir()
    shutil.copy(DOCS / "conventions.md", tmp_path / "docs" / "conventions.md")
    (tmp_path / "docs" / "index.md").write_text(
        "# Home\n\n[fine](conventions.md), [gone](no-such-page.md), "
        "[bad anchor](conventions.md#no-such-heading)\n")
    (tmp_path / "mkdocs.yml").write_text(yaml.safe_dump(
        {"site_name": "t", "docs_dir": "docs", "validation": validation}))
    out = _build(tmp_path / "mkdocs.yml", tmp_path / "site")
    assert out.returncode != 0
    assert "no-such-page.md" in out.stderr and "#no-such-heading" in out.stderr
    assert out.stderr.count("WARNING") == 2  # the good link passes


# -- the walk-through --------------------------------------------------------------------------

_BLOCK = re.compile(r"(<!-- fast -->\n)?```python\n(.*?)```", re.S)


def _blocks(fast_only: bool) -> list[str]:
    found = [(bool(m.group(1)), m.group(2)) for m in _BLOCK.finditer(
        (DOCS / "walkthrough.md").read_text())]
    return [code for fast, code in found if fast or not fast_only]


def _run(blocks: list[str]) -> tuple[dict, str]:
    """Execute the blocks in order in one namespace, as a notebook would; returns it and what
    they printed."""
    ns: dict = {"__name__": "__walkthrough__"}
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        for i, code in enumerate(blocks):
            exec(compile(code, f"walkthrough.md block {i}", "exec"), ns)
    return ns, out.getvalue()


def test_walkthrough_fast_blocks(tmp_path, monkeypatch):
    """The blocks marked fast (load, a missing result, detect, phases) on a 1.5 s render at
    scale 0.2. Calibration and sync are the twin's truth here (its boards are too small to
    calibrate at this scale); the slow test below runs every block."""
    from fbtrack.synth.experiment import synthesize, write_oracle_inputs

    assert len(_blocks(fast_only=True)) == 4 and len(_blocks(fast_only=False)) >= 10
    folder = synthesize(tmp_path / "fbtrack-demo", preset="standard", seconds=1.5, scale=0.2,
                        seed=1, progress=False)
    write_oracle_inputs(folder)
    monkeypatch.chdir(tmp_path)
    ns, printed = _run(_blocks(fast_only=True))
    exp = ns["exp"]
    assert exp.folder == folder.resolve()
    assert f"missing posterior.nc: run 'fbtrack fit {exp.path}'" in printed
    det = ns["det"]
    assert set(det["camera"]) == {"front", "left", "top"}
    assert (ns["seen"] > 0.2).all()
    # Each camera's detections against the twin's true pixel positions.
    for cam in ("front", "left", "top"):
        truth = pd.read_csv(folder / "truth" / f"{cam}.csv")
        m = det[det["camera"] == cam].merge(truth, on="frame", suffixes=("", "_true"))
        err = np.hypot(m["u_raw"] - m["u_true"], m["v_raw"] - m["v_true"]).dropna()
        assert len(err) >= 5 and np.median(err) < 1.0, (cam, np.median(err))
    phases = ns["phases"]
    assert list(phases.columns[:5]) == ["run", "phase", "start", "end", "duration"]
    assert set(phases["phase"]) <= {"flaming", "glowing", "burnout"}
    assert phases["duration"].sum() == pytest.approx(1.5, abs=0.1)


@pytest.mark.slow
def test_walkthrough_end_to_end(tmp_path, monkeypatch):
    """Every block, on a 2 s render at the demo's scale (0.5; at 0.35 a survey board is no
    longer found) with 8 board photos per camera (the demo's 15 cost twice the rendering and
    corner finding): calibrate, sync, detect, fit, truth comparison, report. Measured: x / y /
    z RMS 1.6 / 0.5 / 1.6 mm over the 24 frames two cameras see, v_T's 90 % interval covering
    the truth on all of them."""
    import matplotlib

    matplotlib.use("Agg")
    from fbtrack.synth import experiment

    experiment.synthesize(tmp_path / "fbtrack-demo", preset="standard", seconds=2.0, scale=0.5,
                          seed=1, progress=False, board_images=8)
    monkeypatch.chdir(tmp_path)
    ns, printed = _run(_blocks(fast_only=False))
    import matplotlib.pyplot as plt

    plt.close("all")
    exp = ns["exp"]
    # The walk-through scores the fit as `fbtrack demo` does (fbtrack.demo.summarise).
    from fbtrack.demo import summarise

    lines = summarise(exp.folder)
    rms = re.search(r"x ([\d.]+) mm, y ([\d.]+) mm, z ([\d.]+) mm", lines).groups()
    assert [round(ns["rms_mm"][a], 1) for a in "xyz"] == [float(r) for r in rms], lines
    cover = float(re.search(r"cover the truth on (\d+) %", lines).group(1))
    assert 100 * ns["inside"].mean() == pytest.approx(cover, abs=0.5)
    assert max(ns["rms_mm"].values()) < 30.0 and cover >= 50, lines
    assert exp.report_path.is_file() and "v_T over the flight" in printed
    table = pd.read_csv(exp.results_dir / "tables" / "phase_runs.csv")
    pd.testing.assert_frame_equal(exp.phases.reset_index(drop=True), table,
                                  check_dtype=False)
