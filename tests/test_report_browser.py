"""The report pages checked the way a person sees them (issue 15): the experiment page, the
campaign page and the page of a fit-only folder (``fbtrack fit --detections --calibration``,
then ``fbtrack report DIR``: any rig, no tunnel), each opened in headless Chromium, every
figure loaded (``complete`` and ``naturalWidth > 0``, as the browser decoded it), every link to
a local file pointing at a file that exists, the key numbers (the terminal velocity and its
90 % interval, the phase durations, as the page's own tables beside it give them; a fit's g
and its 95 % interval, cameras and noise scales, as its fit_summary.json gives them) in the
text the browser rendered, and a full-page screenshot kept to look at.

The driver is the Chromium command line, no Python dependency: a copy of the page with a
``<base>`` at the original's folder (so its relative figures and links resolve as the
original's do) and a small script that, at the load event, writes what the browser saw
(images, resolved links, ``document.body.innerText``, the page's height) into a hidden element,
base64-encoded JSON; ``--dump-dom`` returns it, and ``--screenshot`` with a window as tall as
the page takes the picture. The screenshots go to a folder the tests print (``-s`` shows it)
and are copied into ``$FBTRACK_SCREENSHOTS`` (``experiment.png``, ``campaign.png``,
``fit.png``) when it is set.

Skipped only when no Chromium is on PATH (``.ci/run`` installs Debian's package when it is
absent, and says so loudly when it cannot).
"""

from __future__ import annotations

import base64
import json
import os
import re
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import unquote, urlsplit

import numpy as np
import pandas as pd
import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="no chromium binary on PATH (chromium, chromium-browser): "
    "`.ci/run` installs Debian's package, or `apt-get install chromium`")

WIDTH = 1280        # px: a laptop's browser window
MAX_HEIGHT = 16384  # px: Chromium's largest screenshot surface; a longer page is cut there

# Runs at the load event (every image loaded or failed by then); innerText and the height are
# read before the hidden result element is added, so neither includes it.
_PROBE = """<script>
window.addEventListener('load', function () {
  var seen = {
    images: Array.prototype.map.call(document.images, function (im) {
      return {src: im.src.slice(0, 120), complete: im.complete, width: im.naturalWidth}; }),
    links: Array.prototype.map.call(document.querySelectorAll('a[href]'), function (a) {
      var raw = a.getAttribute('href');
      return {href: a.href, raw: raw, anchor: raw.charAt(0) === '#'
              ? !!document.getElementById(decodeURIComponent(raw.slice(1))) : null}; }),
    text: document.body.innerText,
    height: Math.max(document.documentElement.scrollHeight, document.body.scrollHeight),
    width: document.documentElement.scrollWidth
  };
  var out = document.createElement('pre');
  out.id = 'fbtrack-probe';
  out.hidden = true;
  out.textContent = btoa(unescape(encodeURIComponent(JSON.stringify(seen))));
  document.body.appendChild(out);
});
</script>"""


@dataclass(frozen=True)
class Seen:
    """What the browser saw of one page: per ``<img>`` its src (the first 120 characters),
    ``complete`` and ``width`` (naturalWidth, px); per ``<a href>`` its href as the browser
    resolved it, as written (``raw``), and for an in-page ``#id`` whether the id exists
    (``anchor``; None for other links); ``document.body.innerText``; the page's scroll height
    and width (px) in a WIDTH-wide window; the screenshot (PNG, WIDTH x min(height,
    MAX_HEIGHT))."""

    images: list[dict] = field(repr=False)
    links: list[dict] = field(repr=False)
    text: str = field(repr=False)
    height: int
    width: int
    screenshot: Path


def _chromium(args: list[str], profile: Path) -> str:
    # --no-sandbox: CI runs as root, where Chromium's sandbox refuses to start; the pages are
    # the suite's own files. A profile per call: other runs on the machine share nothing.
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu",
           "--no-first-run", "--disable-extensions", f"--user-data-dir={profile}",
           "--virtual-time-budget=10000", *args]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, f"{' '.join(cmd)} failed ({run.returncode}):\n{run.stderr}"
    return run.stdout


def look(page: Path, out: Path, keep: bool = True) -> Seen:
    """Open ``page`` in headless Chromium; the probe copy and the screenshot go to ``out``,
    and with ``keep`` a copy of the screenshot to ``$FBTRACK_SCREENSHOTS/<out's name>.png``."""
    out.mkdir(parents=True, exist_ok=True)
    text = page.read_text(encoding="utf-8")
    assert "<head>" in text and "</body>" in text, f"{page}: no <head> or </body>"
    base = page.parent.resolve().as_uri() + "/"
    head, _, tail = text.rpartition("</body>")
    copy = out / f"{page.stem}.probe.html"
    copy.write_text(head.replace("<head>", f"<head><base href='{base}'>", 1) + _PROBE
                    + "</body>" + tail, encoding="utf-8")
    # The page measured in the window the screenshot uses (its height depends on the width).
    dom = _chromium([f"--window-size={WIDTH},1000", "--dump-dom", copy.as_uri()],
                    out / "profile")
    found = re.search(r"<pre id=\"fbtrack-probe\"[^>]*>([A-Za-z0-9+/=]*)</pre>", dom)
    assert found, f"{page}: the probe never ran in Chromium (no load event?)"
    seen = json.loads(base64.b64decode(found.group(1)).decode("utf-8"))
    shot = out / f"{page.stem}.png"
    height = min(int(seen["height"]), MAX_HEIGHT)
    _chromium([f"--window-size={WIDTH},{height}", f"--screenshot={shot}", copy.as_uri()],
              out / "profile")
    assert shot.is_file() and shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", shot
    if keep and os.environ.get("FBTRACK_SCREENSHOTS"):
        kept = Path(os.environ["FBTRACK_SCREENSHOTS"])
        kept.mkdir(parents=True, exist_ok=True)
        shutil.copy2(shot, kept / f"{out.name}.png")
    print(f"screenshot of {page}: {shot}")
    return Seen(seen["images"], seen["links"], seen["text"], int(seen["height"]),
                int(seen["width"]), shot)


def broken_figures(seen: Seen) -> list[str]:
    """The images the browser could not show (not complete, or no pixels)."""
    return [im["src"] for im in seen.images if not (im["complete"] and im["width"] > 0)]


def broken_links(seen: Seen) -> list[str]:
    """Links to local files that do not exist, and in-page anchors with no target."""
    bad = []
    for link in seen.links:
        url = urlsplit(link["href"])
        if link["anchor"] is False:
            bad.append(link["raw"])
        elif link["anchor"] is None and url.scheme == "file" and not Path(
                unquote(url.path)).exists():
            bad.append(link["href"])
    return bad


def tables(text: str) -> list[list[list[str]]]:
    """The tables in rendered text: innerText writes a row as its cells joined by tabs, one
    row a line; a run of such lines with one cell count is a table, its first line the
    header."""
    found: list[list[list[str]]] = []
    rows: list[list[str]] = []
    for line in [*text.splitlines(), ""]:
        cells = line.split("\t") if "\t" in line else None
        if rows and (cells is None or len(cells) != len(rows[0])):
            found.append(rows)
            rows = []
        if cells is not None:
            rows.append(cells)
    return found


def cell(text: str, key: dict[str, str], column: str) -> str:
    """The shown cell of ``column`` in the row whose cells match ``key`` (column: shown text),
    in the first rendered table with all those columns that has such a row."""
    for table in tables(text):
        head = table[0]
        if column in head and all(k in head for k in key):
            for row in table[1:]:
                if all(row[head.index(k)] == v for k, v in key.items()):
                    return row[head.index(column)]
    raise AssertionError(f"no table on the page has a row {key} with a column {column!r}")


#: The experiment page's header of a tables/*.csv column where the page adds its unit (the
#: page shows the CSV's numbers under these names; the campaign page's CSV names carry theirs).
SHOWN = {"v_T_median": "v_T median (m/s)", "v_T_lo90": "v_T lo90 (m/s)",
         "v_T_hi90": "v_T hi90 (m/s)", "duration": "duration (s)",
         "duration_lo": "duration lo (s)", "duration_hi": "duration hi (s)"}


def _png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[16:24]
    return int.from_bytes(head[:4], "big"), int.from_bytes(head[4:], "big")


# -- the pages ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def shots(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("screenshots")
    print(f"report screenshots in {folder}")
    return folder


@pytest.fixture(scope="module")
def experiment_page(tmp_path_factory, shots) -> tuple[Path, Seen]:
    """``make_report`` on tests/test_report.py's experiment (a known 12 s flight through the
    built-in rig, flaming/glowing/burnout 3/7/2 s, truth and sync), seen by Chromium."""
    from test_report import _build

    from fbtrack.report import make_report

    folder = _build(tmp_path_factory.mktemp("exp") / "run")
    page = make_report(folder / "experiment.toml")
    return folder / "results", look(page, shots / "experiment")


@pytest.fixture(scope="module")
def campaign_page(tmp_path_factory, shots) -> tuple[Path, Seen]:
    """``fbtrack batch``'s campaign page on tests/test_cross_sample.py's fake campaign (five
    samples and a reference run, every stage up to date), seen by Chromium."""
    from test_cross_sample import make_campaign

    import fbtrack
    from fbtrack import batch

    campaign = fbtrack.Campaign.load(make_campaign(tmp_path_factory.mktemp("camp")))
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(batch, "plan_campaign", lambda c, cfg=None: ([], []))
        summary = campaign.run(progress=False)
    assert summary.report is not None
    return summary.report.parent, look(summary.report, shots / "campaign")


#: The fit-only page's rig: tests/estimate/test_any_rig.py's cameras, named as another lab would.
FIT_CAMERAS = ["cam_A", "east", "north-west", "overhead"]


@pytest.fixture(scope="module")
def fit_page(tmp_path_factory, shots) -> tuple[Path, Seen]:
    """``fbtrack report`` on a fit-only folder: tests/estimate/test_any_rig.py's ballistic
    scene (a 1 s throw at 60 fps, g = 9.80665 m/s^2, four cameras of a random rig with their
    own names, 1 px noise, seed 3), fitted from its detections table and calibration alone
    (``fbtrack fit --detections --calibration``: no videos, no tunnel) with g sampled by emcee
    on a short chain, seen by Chromium."""
    from fbtrack._jax import enable_x64
    from fbtrack.cli import main
    from fbtrack.estimate import fit_experiment
    from fbtrack.estimate.simulate import calibration_about_centres
    from fbtrack.estimate.simulate_throw import detections_from_rig, random_rig, thrown_flight
    from fbtrack.io.calibration import write_calibration

    enable_x64()    # as the fit and tests/estimate do: the calibration's noise in float64
    folder = tmp_path_factory.mktemp("fit")
    throw = thrown_flight(seconds=1.0, fps=60.0, seed=3)
    cams = random_rig(throw, len(FIT_CAMERAS), seed=3, names=FIT_CAMERAS)
    write_calibration(calibration_about_centres(cams, np.deg2rad(0.05), 0.002, 3),
                      folder / "calibration.json")
    detections_from_rig(throw, cams, pixel_sd=1.0, seed=3).to_csv(folder / "detections.csv",
                                                                  index=False)
    # What `fbtrack fit --detections --calibration --model ballistic --out` runs, with a
    # 100-step chain (the page, not the sampler, is under test; a step limit, not a time
    # limit, so the chain is the same on any machine).
    fit_experiment(detections=folder / "detections.csv", calibration=folder / "calibration.json",
                   model="ballistic", out_dir=folder / "results", progress=False,
                   min_steps=100, max_steps_mcmc=100, max_seconds=600.0)
    # The command's own path: `fbtrack report DIR` finds a fit folder, not an experiment.
    assert main(["report", str(folder / "results")]) == 0
    return folder / "results", look(folder / "results" / "report.html", shots / "fit")


@pytest.mark.heavy
@pytest.mark.parametrize("which, n_figures", [("experiment_page", 10), ("campaign_page", 7),
                                              ("fit_page", 3)])
def test_every_figure_and_link_works_in_the_browser(request, which, n_figures):
    folder, seen = request.getfixturevalue(which)
    page = seen.screenshot.with_suffix(".probe.html").read_text(encoding="utf-8")
    assert len(seen.images) == page.count("<img") and len(seen.images) >= n_figures
    assert broken_figures(seen) == [], f"figures the browser could not show ({seen.screenshot})"
    assert broken_links(seen) == []
    assert _png_size(seen.screenshot) == (WIDTH, min(seen.height, MAX_HEIGHT))
    assert seen.height <= MAX_HEIGHT, f"the page is {seen.height} px tall: the screenshot is cut"
    # Nothing sticks out of the page's side (a wide table scrolls in its own box): what a
    # reader scrolls to sideways, a screenshot leaves out.
    assert seen.width <= WIDTH, f"the page is {seen.width} px wide in a {WIDTH} px window"


@pytest.mark.heavy
def test_the_experiment_page_shows_its_terminal_velocity_and_phases(experiment_page):
    res, seen = experiment_page
    text = seen.text
    # The summary's median v_T and median 90 % interval, from the trajectory beside the page.
    traj = pd.read_csv(res / "trajectory.csv")
    med = [np.nanmedian(traj[c]) for c in ("v_T", "v_T_lo90", "v_T_hi90")]
    assert (cell(text, {"quantity": "median v_T (m/s) [median 90 % interval]"}, "value")
            == f"{med[0]:.3f} [{med[1]:.3f}, {med[2]:.3f}]")
    # Per phase: v_T and its interval (4 decimals), the run's duration and its bounds (3).
    vt = pd.read_csv(res / "tables" / "vt_by_phase.csv")
    assert list(vt["phase"]) == ["flaming", "glowing", "burnout"]
    for _, row in vt.iterrows():
        for col in ("v_T_median", "v_T_lo90", "v_T_hi90"):
            assert cell(text, {"phase": row["phase"]}, SHOWN[col]) == f"{row[col]:.4f}", \
                (row["phase"], col)
    runs = pd.read_csv(res / "tables" / "phase_runs.csv")
    np.testing.assert_allclose(runs["duration"], [3.0, 7.0, 2.0], atol=1e-6)
    for _, row in runs.iterrows():
        for col in ("duration", "duration_lo", "duration_hi"):
            assert cell(text, {"run": str(row["run"]), "phase": row["phase"]},
                        SHOWN[col]) == f"{row[col]:.3f}", (row["phase"], col)
    for heading in ("Terminal velocity per phase", "Combustion phases", "Figures"):
        assert heading in text


@pytest.mark.heavy
def test_the_campaign_page_shows_each_samples_terminal_velocity_and_phases(campaign_page):
    folder, seen = campaign_page
    text = seen.text
    drag = pd.read_csv(folder / "tables" / "cross_sample_drag.csv")
    flight = drag[drag["period"] == "flight"]
    assert len(flight) >= 5
    for _, row in flight.iterrows():
        for col in ("v_T (m/s)", "v_T_lo90 (m/s)", "v_T_hi90 (m/s)"):
            assert cell(text, {"experiment": row["experiment"], "period": "flight"},
                        col) == f"{row[col]:.4g}", (row["experiment"], col)
    phases = pd.read_csv(folder / "tables" / "cross_sample_phases.csv")
    assert len(phases) >= 5
    for _, row in phases.iterrows():
        for col in ("flaming (s)", "glowing (s)", "burnout (s)"):
            assert cell(text, {"experiment": row["experiment"]}, col) == f"{row[col]:.4g}", \
                (row["experiment"], col)
    # Every experiment's own report is linked (the files exist: the test above).
    reports = [lk["href"] for lk in seen.links if lk["href"].endswith("/results/report.html")]
    assert len(reports) == len(phases) + 1      # the samples and the reference run


@pytest.mark.heavy
def test_the_fit_page_shows_g_the_cameras_and_the_noise_scales(fit_page):
    res, seen = fit_page
    text = seen.text
    summary = json.loads((res / "fit_summary.json").read_text())
    assert summary["model"] == "ballistic"
    g = summary["globals"]["g"]
    # emcee's median and 95 % interval, as the page writes them (4 decimals), in its sentence
    # and in the globals table; the interval holds the simulated g (9.80665 m/s^2).
    assert f"g = {g['median']:.4f} m/s2 (95 % interval {g['q025']:.4f} .. {g['q975']:.4f})" \
        in text.replace("\u00b2", "2")
    assert g["q025"] <= 9.80665 <= g["q975"], g
    for col, key in (("median", "median"), ("95 % low", "q025"), ("95 % high", "q975")):
        assert cell(text, {"quantity": "g", "unit": "m/s^2"}, col) == f"{g[key]:.4f}", col
    # Every camera named, each pixel sigma and each process-noise scale with the value used
    # and the status the summary gives it (estimated or assumed).
    status = summary["noise_status"]
    assert set(status) == {f"pixel_sigma_{n}" for n in FIT_CAMERAS} | {"q_x", "q_y", "q_z"}
    assert {"estimated", "assumed"} <= set(status.values())
    for scale, said in status.items():
        key = scale.replace("pixel_sigma_", "sigma_px_")
        assert cell(text, {"scale": scale}, "status") == said, scale
        assert cell(text, {"scale": scale}, "value") == \
            f"{summary['globals'][key]['value']:.4g}", scale
        assert cell(text, {"scale": scale}, "unit") == \
            ("px" if scale.startswith("pixel") else "m^2/s^3"), scale
    for name in FIT_CAMERAS:
        assert name in text
    for note in summary["notes"]:
        assert note in text
    # No tunnel in this fit: the page speaks of none.
    for word in ("tunnel", "side view", "fan", "screen"):
        assert word not in text.lower(), word


# -- the probe itself ---------------------------------------------------------------------------
_PIXEL = ("iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mP8z8BQDwAEhQGAhKmMIQAAAABJ"
          "RU5ErkJggg==")     # a 1 x 1 PNG


def test_the_probe_finds_a_broken_figure_and_a_broken_link(tmp_path):
    """A hand-written page with good and broken figures and links: the probe names exactly
    the broken ones, so a report page with such a figure fails the tests above."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "good.png").write_bytes(base64.b64decode(_PIXEL))
    (site / "other.html").write_text("<html><body>other</body></html>")
    (site / "page.html").write_text(
        "<!DOCTYPE html><html><head><meta charset='utf-8'></head><body><h1 id='top'>Page</h1>"
        f"<img src='data:image/png;base64,{_PIXEL}'><img src='good.png'>"
        "<img src='missing.png'><img src='data:image/png;base64,AAAA'>"
        "<p>v_T 4.250 m/s</p><a href='other.html'>ok</a><a href='#top'>top</a>"
        "<a href='gone/report.html'>gone</a><a href='#nowhere'>nowhere</a></body></html>")
    seen = look(site / "page.html", tmp_path / "seen", keep=False)
    assert len(seen.images) == 4
    broken = broken_figures(seen)
    assert len(broken) == 2 and broken[0].endswith("/site/missing.png")
    assert broken[1].startswith("data:image/png;base64,AAAA")
    links = broken_links(seen)
    assert len(links) == 2 and links[0].endswith("/site/gone/report.html")
    assert links[1] == "#nowhere"
    assert "v_T 4.250 m/s" in seen.text and "fbtrack-probe" not in seen.text
