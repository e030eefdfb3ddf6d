"""The campaign report: one self-contained HTML page of a campaign's cross-sample science.

:func:`make_campaign_report` (``fbtrack batch`` at its end, :meth:`fbtrack.campaign.Campaign.
report`) computes :func:`fbtrack.analysis.cross_sample.cross_sample` from the experiments'
results, draws :func:`fbtrack.plots.cross_sample.plot_cross_sample` and writes, in the
campaign's folder::

    campaign_report.html          the page: figures embedded as base64 PNG, no external asset
    figures/*.png                 the figures
    tables/cross_sample_*.csv     every table of the page

The page links each experiment's own ``report.html`` by a path relative to the page, so the
campaign folder and the experiments can be moved together. Every file is written atomically
(:mod:`fbtrack.io.atomic`). The page keeps the digest of what it was made from
(:func:`inputs_digest`); a campaign re-run with nothing changed leaves it as it is.
"""

from __future__ import annotations

import base64
import html
import os
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING

import pandas as pd

from fbtrack.analysis.cross_sample import (
    LEVEL,
    RHO_STANDARD,
    CrossSample,
    cross_sample,
    write_tables,
)
from fbtrack.analysis.velocity import ALBINI_SLOPE
from fbtrack.campaign_table import campaign_table
from fbtrack.io.atomic import atomic_write_text, ensure_folder

if TYPE_CHECKING:
    from fbtrack.campaign_file import CampaignFile

__all__ = ["REPORT_NAME", "failed_runs", "inputs_digest", "make_campaign_report",
           "render_campaign_html"]

#: The page's file name in the campaign folder.
REPORT_NAME = "campaign_report.html"

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:2em auto;
max-width:1200px;color:#222;line-height:1.4;padding:0 1em}
h2{border-bottom:1px solid #ccc;padding-bottom:0.2em;margin-top:1.6em}
table{border-collapse:collapse;font-size:0.8em;margin:0.6em 0;display:block;overflow-x:auto}
th,td{border:1px solid #ddd;padding:3px 6px;text-align:right;white-space:nowrap}
th{background:#f3f3f3} td:first-child,th:first-child{text-align:left}
figure{margin:1em 0} figure img{max-width:100%;border:1px solid #eee}
figcaption{font-size:0.9em;color:#555} .note{background:#fff8e1;padding:0.5em 0.8em;
border-left:4px solid #f0b400;font-size:0.9em} .meta{color:#666;font-size:0.9em}
"""


def _table(df: pd.DataFrame | None, digits: int = 4, drop: tuple[str, ...] = ()) -> str:
    if df is None or len(df) == 0:
        return "<p class='meta'>(none)</p>"
    d = df.drop(columns=[c for c in drop if c in df.columns])
    return d.to_html(index=False, na_rep="", border=0, escape=True,
                     float_format=lambda v: f"{v:.{digits}g}")


def _img(path: Path, caption: str) -> str:
    b64 = base64.b64encode(Path(path).read_bytes()).decode("ascii")
    return (f"<figure><img alt='{html.escape(caption)}' src='data:image/png;base64,{b64}'>"
            f"<figcaption>{html.escape(caption)}</figcaption></figure>")


def _link(report: Path | None, page_folder: Path) -> str:
    if report is None:
        return "(no report)"
    rel = Path(os.path.relpath(report, page_folder)).as_posix()
    return f"<a href='{html.escape(rel, quote=True)}'>report</a>"


def _experiments(campaign: CampaignFile, cs: CrossSample, table: pd.DataFrame | None,
                 page_folder: Path) -> str:
    """The experiments with their status and a link to each one's own report."""
    from fbtrack.results_layout import ResultsLayout

    e = html.escape
    status = {}
    if table is not None and len(table) and "experiment" in table:
        for _, r in table.iterrows():
            err = r.get("error", "")
            status[str(r["experiment"])] = (str(r.get("status", "")),
                                            "" if pd.isna(err) else str(err))
    reports = {r.name: r.report for r in cs.results}
    rows = ["<table><thead><tr><th>experiment</th><th>day</th><th>reference</th>"
            "<th>sample</th><th>status</th><th>in the cross-sample tables</th>"
            "<th>report</th></tr></thead><tbody>"]
    samples = {r.name: r.sample_id for r in cs.results}
    for run in campaign.runs:
        st, err = status.get(run.name, ("", ""))
        report = reports.get(run.name)
        if report is None and run.error is None:
            try:
                from fbtrack.config import load_experiment

                candidate = ResultsLayout(load_experiment(run.path).results_dir).report
                report = candidate if candidate.is_file() else None
            except Exception:  # an unreadable file: its status says why
                report = None
        used = "yes" if run.name not in cs.left_out else f"no: {cs.left_out[run.name]}"
        rows.append(f"<tr><td>{e(run.name)}</td><td>{e(run.day)}</td>"
                    f"<td>{'yes' if run.reference else ''}</td>"
                    f"<td>{e(samples.get(run.name, ''))}</td>"
                    f"<td>{e(st)}{(': ' + e(err)) if err else ''}</td><td>{e(used)}</td>"
                    f"<td>{_link(report, page_folder)}</td></tr>")
    rows.append("</tbody></table>")
    return "\n".join(rows)


def render_campaign_html(campaign: CampaignFile, cs: CrossSample, figures: dict[str, Path],
                         table: pd.DataFrame | None = None,
                         page_folder: Path | None = None) -> str:
    """The campaign page (one string: figures embedded, experiment reports linked relative to
    ``page_folder``, the campaign's folder by default)."""
    e = html.escape
    page_folder = Path(page_folder or campaign.folder)
    lvl = f"{100 * LEVEL:.0f} %"
    n = len(cs.results)
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>fbtrack campaign: "
             f"{e(campaign.name)}</title><style>{_CSS}</style></head><body>",
             f"<h1>fbtrack campaign: {e(campaign.name)}</h1>",
             f"<p class='meta'>Campaign file {e(str(campaign.path))}; {len(campaign.runs)} "
             f"experiment(s) in {len(campaign.days)} day(s), {n} in the cross-sample analysis; "
             f"generated {datetime.now(UTC).isoformat(timespec='seconds')}. Every interval is "
             f"{lvl}; time is s since insertion. The tables are also in tables/ beside this "
             "page (CSV).</p>"]
    parts += [f"<p class='note'>{e(note)}</p>" for note in cs.notes]
    parts += ["<h2>Experiments</h2>", _experiments(campaign, cs, table, page_folder)]
    parts += ["<h2>Figures</h2>"] + [_img(p, c) for c, p in figures.items()]
    parts += ["<h2>Samples (Table 1) with the measured columns</h2>",
              "<p>The sample's own columns (the paper's units) from its sample file, the "
              "measured ones beside them: phase durations (s, from the classifier's labels, "
              "with each run's bounds <code>_lo</code> / <code>_hi</code>) and re-flaming "
              "runs, v_T per phase and over the "
              f"flight (median over the frames, interval: the median of the per-frame {lvl} "
              "bounds), the glowing phase's dv_T/dt, C_d A / m and v_T in standard air.</p>",
              _table(cs.samples)]
    parts += ["<h2>Drag characteristic and standard air</h2>",
              f"<p>At terminal velocity m g = &rho; C_d A v_T&sup2; / 2: g / v_T&sup2; = &rho; "
              f"C_d A / (2 m) needs no air density, C_d A / m = 2 g / (&rho; v_T&sup2;) is in "
              f"the run's air (the environment log's mean state, else standard air, as "
              f"<code>rho_air_source</code> says). v_T in standard air ({RHO_STANDARD} "
              f"kg/m&sup3;: dry, 20 C, 101.325 kPa) is v_T &radic;(&rho; / {RHO_STANDARD}), "
              "only where there is an environment log (<code>density_correction</code>). "
              "Intervals: g / v_T&sup2; is v_T's quantiles through the formula; C_d A / m and "
              "v_T in standard air also carry the air density's own uncertainty "
              "(<code>rho_air_sd</code>: the log's sensors, CS215 / CS100 datasheet accuracy "
              "unless <code>[analyse] air_*_sd</code> says otherwise, and the log's variation), "
              "combined with v_T's in logs; a run in assumed standard air has none.</p>",
              _table(cs.drag)]
    parts += ["<h2>v_T against the sample</h2>",
              "<p>Power law v_T = a x<sup>b</sup> across samples (least squares in logs, "
              f"Student-t {lvl} intervals); the drag balance at fixed C_d predicts b = 0.5 "
              "for the surface density M_w / (L W).</p>", _table(cs.size_fits)]
    parts += ["<h2>Combustion phases across samples</h2>",
              "<p>Per sample each phase's total duration and first start (s) with bounds "
              "(<code>_lo</code>, <code>_hi</code>): where the classifier's own evidence puts "
              "each change (frames no camera saw, ambiguous scores, merged flicker, the "
              "classifier's resolution; each experiment's report shows them per run).</p>",
              _table(cs.phases),
              "<h3>Statistics across samples</h3>",
              f"<p>Median with its distribution-free {lvl} interval taking in each sample's "
              "bounds (the order statistics of the lower bounds for its low end, of the upper "
              "bounds for its high end: <code>median_coverage</code>, its exact coverage, is "
              "kept; none below 5 samples), the median's own range from the bounds "
              "(<code>median_min</code>, <code>median_max</code>), the nominal interval "
              "beside; mean with its Student-t interval widened by the mean bound; box-plot "
              "numbers of the nominal values; re-flaming: the fraction of samples that "
              "re-flamed (Clopper-Pearson interval) and the runs counted.</p>",
              _table(cs.phase_stats)]
    parts += ["<h2>Trend of v_T(t) per phase</h2>",
              "<p>Each sample's least-squares slope of v_T on time over the phase's frames "
              "(standard error corrected for autocorrelation, Student-t interval on "
              "n_eff - 2 degrees of freedom), and per phase the inverse-variance weighted "
              "mean with Cochran's Q (a small p: the samples' trends differ beyond their "
              f"intervals), against the Tarifa/Albini burning law's {ALBINI_SLOPE:.3f} "
              "m/s&sup2;.</p>", _table(cs.trend_comparison), _table(cs.trends)]
    parts += ["<h2>Velocity components per sample (Fig. 8 numbers)</h2>",
              "<p>Box-plot numbers of each flight's per-frame velocities: they describe the "
              "flight's spread, not an estimate's uncertainty.</p>",
              _table(cs.velocity_box, drop=("outliers (m/s)",))]
    parts.append("</body></html>")
    return "\n".join(parts)


def failed_runs(table: pd.DataFrame) -> dict[str, str]:
    """Experiment -> its error, for the campaign table's failed runs (their results on disk
    may be an earlier run's: the cross-sample tables leave them out)."""
    if "status" not in table:
        return {}
    return {str(r["experiment"]): "" if pd.isna(r.get("error")) else str(r["error"])
            for _, r in table[table["status"] == "failed"].iterrows()}


def inputs_digest(campaign: CampaignFile, table: pd.DataFrame) -> str:
    """The hex SHA-256 of what the page is made from: fbtrack's version, the campaign file,
    the campaign table (which holds each sample's dimensions, mass and air density) and, per
    experiment, its file, the results the cross-sample analysis reads and whether its report
    exists."""
    import hashlib

    import fbtrack
    from fbtrack.results_layout import ResultsLayout

    h = hashlib.sha256()
    for part in (fbtrack.__version__, campaign.path.read_bytes(),
                 table.to_csv(index=False)):
        h.update(part.encode() if isinstance(part, str) else part)
    for run in campaign.runs:
        lay = ResultsLayout(run.path.parent / "results")
        for p in (run.path, lay.trajectory, lay.table("phase_runs"), lay.table("vt_by_phase"),
                  lay.table("velocity_time")):
            h.update(str(p).encode())
            h.update(p.read_bytes() if p.is_file() else b"\0missing")
        h.update(b"report" if lay.report.is_file() else b"no report")
    return h.hexdigest()


_META = "<meta name='fbtrack-inputs' content='{}'>"


def _up_to_date(page: Path, key: str) -> bool:
    try:
        with open(page, encoding="utf-8") as fh:
            head = fh.read(4096)
    except OSError:
        return False
    return _META.format(key) in head


def make_campaign_report(campaign: CampaignFile, table: pd.DataFrame | None = None,
                         include_reference: bool = False, force: bool = False) -> Path:
    """Write the campaign page with its figures and tables (module docstring); ``table``: the
    campaign table (statuses and errors; default read now). A page made from the same inputs
    (:func:`inputs_digest`, kept in the page) is left as it is unless ``force``. Returns the
    page's path."""
    folder = ensure_folder(campaign.folder)
    if table is None:
        table = campaign_table(campaign)
    key = inputs_digest(campaign, table)
    page_path = folder / REPORT_NAME
    if not force and _up_to_date(page_path, key):
        return page_path
    cs = cross_sample(campaign, include_reference, failed_runs(table))
    from fbtrack.plots.cross_sample import plot_cross_sample

    figures = plot_cross_sample(cs, folder / "figures")
    write_tables(cs, folder / "tables")
    page = render_campaign_html(campaign, cs, figures, table, folder)
    page = page.replace("<head>", "<head>" + _META.format(key), 1)
    return atomic_write_text(page_path, page)
