"""The package people install: the wheel holds every module and every model file, the installed
layout finds its model files without the checkout, and the version is written in one place."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
#: What the build reads (pyproject's readme, setup.py's package list, the sources).
SOURCES = ("pyproject.toml", "setup.py", "README.md", "fbtrack", "models")
_JUNK = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")


def _files(folder: Path) -> set[str]:
    """Files under ``folder`` (posix, relative), bytecode left out."""
    return {p.relative_to(folder).as_posix() for p in folder.rglob("*")
            if p.is_file() and "__pycache__" not in p.parts and p.suffix != ".pyc"}


def _setuptools_major() -> int:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return int(version("setuptools").split(".")[0])
    except (PackageNotFoundError, ValueError):
        return 0


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel built (no dependencies) from a copy of the sources, so that neither a stale
    ``build/`` folder nor the shared tree is involved."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for name in SOURCES:
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, src / name, ignore=_JUNK)
        else:
            shutil.copy2(ROOT / name, src / name)
    # Without build isolation (no download) where this environment's setuptools can build it
    # (the dev extra installs one); else pip fetches pyproject's build requirements.
    isolation = [] if _setuptools_major() < 77 else ["--no-build-isolation"]
    out = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", *isolation,
                          "--no-cache-dir", "-q", "-w", str(tmp / "dist"), str(src)],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    (whl,) = (tmp / "dist").glob("fbtrack-*.whl")
    return whl


def test_wheel_holds_every_module_and_model_file(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    modules = {f"fbtrack/{f}" for f in _files(ROOT / "fbtrack") if f.endswith(".py")}
    missing = sorted(modules - names)
    assert not missing, f"modules not in the wheel (a subpackage without __init__.py?): {missing}"
    data = {f"fbtrack/_models/{f}" for f in _files(ROOT / "models")}
    assert {"fbtrack/_models/tunnels/csiro_vwt.toml", "fbtrack/_models/rigs/csiro_vwt_rig.toml",
            "fbtrack/_models/samples/messmate_table1.toml"} <= data
    assert not sorted(data - names), "model files not in the wheel (pyproject package-data)"
    # Any other data file inside the package (not .py) must ship too.
    other = {f"fbtrack/{f}" for f in _files(ROOT / "fbtrack") if not f.endswith(".py")}
    assert not sorted(other - names)
    assert not [n for n in names if n.endswith(".pyc") or n.startswith(("models/", "tests/"))]


def test_version_is_written_once(wheel):
    import fbtrack
    from fbtrack.cli import build_parser

    with (ROOT / "pyproject.toml").open("rb") as fh:
        version = tomllib.load(fh)["project"]["version"]
    assert fbtrack.__version__ == version
    assert wheel.name.startswith(f"fbtrack-{version}-")
    meta = zipfile.ZipFile(wheel).read(f"fbtrack-{version}.dist-info/METADATA").decode()
    assert f"\nVersion: {version}\n" in meta
    (action,) = [a for a in build_parser()._actions if a.option_strings == ["--version"]]
    assert action.version.split()[-1] == version, "fbtrack --version disagrees with pyproject"


_PROBE = """
import json, sys
import fbtrack, fbtrack.models as m
sys.stdout.write(json.dumps({
    "package": fbtrack.__file__, "models_dir": str(m.MODELS_DIR), "version": fbtrack.__version__,
    "tunnel": str(m.load_tunnel().source), "rig": m.load_rig().names,
    "sample": m.load_sample(None, "06").id, "jax": "jax" in sys.modules,
    "sys_path": sys.path}))
"""


def test_installed_layout_finds_its_model_files(wheel, tmp_path):
    target, cwd = tmp_path / "site", tmp_path / "elsewhere"
    cwd.mkdir()
    out = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-index",
                          "-q", "--target", str(target), str(wheel)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    # -S: no site hooks (the checkout's editable finder stays out); sys.path is the target, the
    # standard library and, last, this interpreter's folders of dependencies, less the checkout
    # and any folder holding an fbtrack of its own.
    deps = [p for p in sys.path if p and Path(p).is_dir() and Path(p).resolve() != ROOT
            and not (Path(p) / "fbtrack").exists()]
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    env["PYTHONPATH"] = str(target)
    code = f"import sys; sys.path.extend({deps!r})\n" + _PROBE
    run = subprocess.run([sys.executable, "-S", "-c", code], cwd=cwd, env=env,
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    got = json.loads(run.stdout)
    assert Path(got["package"]).is_relative_to(target)
    assert Path(got["models_dir"]) == target / "fbtrack" / "_models"
    assert Path(got["tunnel"]) == target / "fbtrack" / "_models" / "tunnels" / "csiro_vwt.toml"
    assert got["rig"] == ["front", "left", "top"] and got["sample"] == "06"
    assert got["version"] == __import__("fbtrack").__version__
    assert not got["jax"]
    assert not any(Path(p).resolve() == ROOT for p in got["sys_path"] if p)


def test_a_checkout_reads_its_own_models_folder():
    """From the checkout (an editable install, or the source on sys.path) the model files are
    the top-level models/ that users edit, not a copy."""
    import fbtrack
    from fbtrack.models import MODELS_DIR, builtin_model

    if not Path(fbtrack.__file__).resolve().is_relative_to(ROOT):
        pytest.skip("fbtrack is imported from an installed wheel, not from this checkout")
    assert MODELS_DIR.resolve() == ROOT / "models"
    assert builtin_model("rigs/csiro_vwt_rig.toml") == MODELS_DIR / "rigs" / "csiro_vwt_rig.toml"
