"""The campaign report (fbtrack.campaign_report): one self-contained HTML page over the fake
campaign of tests/test_cross_sample.py (five samples and a reference run), made by
``Campaign.report()`` and by ``fbtrack batch`` at its end."""

from __future__ import annotations

import base64
import re
from pathlib import Path

import pandas as pd
import pytest
from test_cross_sample import SAMPLES, make_campaign, true_vt

import fbtrack
from fbtrack import batch
from fbtrack.analysis.cross_sample import cross_sample
from fbtrack.campaign import Campaign
from fbtrack.campaign_report import failed_runs, inputs_digest


@pytest.fixture(scope="module")
def made(tmp_path_factory) -> tuple[Campaign, batch.BatchSummary]:
    """``fbtrack batch`` on the fake campaign, every stage up to date (an empty plan: no
    cluster), so that its end makes the table and the page (``Campaign.report``)."""
    root = tmp_path_factory.mktemp("camp")
    campaign = fbtrack.Campaign.load(make_campaign(root))
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(batch, "plan_campaign", lambda c, cfg=None: ([], []))
        summary = campaign.run(progress=False)
    return campaign, summary


@pytest.fixture(scope="module")
def page(made) -> tuple[Campaign, Path, str]:
    campaign, summary = made
    return campaign, summary.report, summary.report.read_text(encoding="utf-8")


def test_the_page_is_self_contained_and_links_each_experiments_report(page):
    campaign, path, text = page
    assert path == campaign.report_path == campaign.folder / "campaign_report.html"
    assert "http://" not in text and "https://" not in text
    assert "<script" not in text and "<link" not in text
    srcs = re.findall(r"src=['\"]([^'\"]*)['\"]", text)
    assert len(srcs) == 7 and all(s.startswith("data:image/png;base64,") for s in srcs)
    for s in srcs:      # every figure decodes to a PNG
        assert base64.b64decode(s.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    hrefs = re.findall(r"href=['\"]([^'\"]*)['\"]", text)
    # Every experiment's own report, relative to the page, and nothing else.
    assert len(hrefs) == len(SAMPLES) + 1
    for h in hrefs:
        assert not Path(h).is_absolute() and h.endswith("report.html")
        assert (path.parent / h).resolve().is_file()
    assert "../runs/a/results/report.html" in hrefs


def test_the_page_holds_every_sample_and_its_numbers(page):
    campaign, path, text = page
    for name in SAMPLES:
        assert f"<td>{name}</td>" in text and f"S{name}" in text
        assert f"{true_vt(name):.4g}" in text         # its v_T, as the tables print it
    assert "a reference run (not a sample)" in text   # ref: listed, linked, left out
    assert "not applied to c, e" in text               # the density correction, by name
    for fig in ("Fig. 9", "Fig. 10", "Fig. 8", "C_d A / m", "standard air"):
        assert fig in text
    # The tables beside the page are the page's.
    t1 = pd.read_csv(campaign.folder / "tables" / "cross_sample_table1.csv")
    assert list(t1["experiment"]) == list(SAMPLES)
    assert (campaign.folder / "figures" / "velocity_time_across.png").is_file()


def test_fbtrack_batch_writes_the_report_at_its_end(made):
    campaign, summary = made
    assert summary.report == campaign.report_path and summary.report.is_file()
    assert list(summary.table["experiment"]) == [*SAMPLES, "ref"]
    assert "<td>ok</td>" in summary.report.read_text()


def test_a_report_that_fails_does_not_fail_the_campaign(made, monkeypatch, capsys):
    campaign, _ = made
    monkeypatch.setattr(batch, "plan_campaign", lambda c, cfg=None: ([], []))

    def broken(campaign, table=None):
        raise ValueError("no figures today")

    monkeypatch.setattr(batch, "make_campaign_report", broken)
    summary = campaign.run(progress=False)
    assert summary.report is None and summary.tables[0].is_file()
    assert "no campaign report (ValueError: no figures today)" in capsys.readouterr().err


def test_an_unchanged_campaign_keeps_its_page_and_an_edit_is_seen(made):
    campaign, summary = made
    page = summary.report
    before = page.stat()
    assert campaign.report(summary.table) == page
    after = page.stat()
    assert (after.st_ino, after.st_mtime_ns) == (before.st_ino, before.st_mtime_ns)
    key = inputs_digest(campaign, summary.table)
    assert f"<meta name='fbtrack-inputs' content='{key}'>" in page.read_text()
    vt = campaign.runs[0].path.parent / "results" / "tables" / "vt_by_phase.csv"
    text = vt.read_text()
    try:
        vt.write_text(text.replace("flaming", "flaming", 1) + "\n")
        assert inputs_digest(campaign, summary.table) != key
    finally:
        vt.write_text(text)
    assert inputs_digest(campaign, summary.table) == key


def test_a_run_that_failed_now_is_left_out_of_the_cross_sample_tables(made):
    campaign, summary = made
    table = summary.table.copy()
    table.loc[table["experiment"] == "c", ["status", "error"]] = ["failed", "fit: diverged"]
    failed = failed_runs(table)
    assert failed == {"c": "fit: diverged"}
    cs = cross_sample(campaign, failed=failed)
    assert cs.left_out == {"c": "failed: fit: diverged", "ref": "a reference run (not a sample)"}
    assert "c" not in set(cs.drag["experiment"]) and len(cs.samples) == len(SAMPLES) - 1


def test_the_campaign_table_carries_the_phase_bounds_and_the_densitys_uncertainty(made):
    import math

    from test_cross_sample import DT, HALF

    from fbtrack.analysis.air import combined_interval, density_sd

    _, summary = made
    t = summary.table.set_index("experiment")
    # "a": a steady environment log (25 C, 950 hPa, 40 %): the sensors' uncertainty alone.
    a = t.loc["a"]
    rho, sd = density_sd(25.0, 95_000.0, 0.4, 0.4 / math.sqrt(3), 100 / math.sqrt(3),
                         0.04 / math.sqrt(3))
    assert a["air_density"] == pytest.approx(rho) and a["air_density_sd"] == pytest.approx(sd)
    v = true_vt("a")
    c = 2 * 9.80665 / (rho * v * v)
    lo, hi = combined_interval(c, v, v - HALF, v + HALF, sd / rho, -2.0, -1.0)
    assert a["CdA_m_flaming_lo90"] == pytest.approx(lo) and a["CdA_m_flaming_hi90"] == \
        pytest.approx(hi)
    assert hi > 2 * 9.80665 / (rho * (v - HALF) ** 2)      # wider than v_T's alone
    assert math.isnan(a["flaming_s_lo"])                   # its runs carry no bounds
    # "c": no environment log (standard air, no density uncertainty); bounded runs:
    # flaming 240 frames, its end in (frame 239 - 0.1 s, frame 240 + 0.1 s].
    c_row = t.loc["c"]
    assert c_row["air_density_sd"] == 0.0
    assert c_row["flaming_s"] == pytest.approx(240 * DT)
    assert c_row["flaming_s_lo"] == pytest.approx(239 * DT - 0.1)
    assert c_row["flaming_s_hi"] == pytest.approx(240 * DT + 0.1)
    assert c_row["glowing_start_s_lo"] == pytest.approx(239 * DT - 0.1)
    assert c_row["burnout_start_s_hi"] == pytest.approx(960 * DT + 0.1)
