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
from fbtrack.analysis.phases import PHASES
from fbtrack.analysis.velocity import ALBINI_SLOPE
from fbtrack.campaign_table import campaign_table
from fbtrack.io.atomic import atomic_write_text, ensure_folder
from fbtrack.report import _CSS as _REPORT_CSS
from fbtrack.report import html_table

if TYPE_CHECKING:
    from fbtrack.campaign_file import CampaignFile

__all__ = ["REPORT_NAME", "failed_runs", "inputs_digest", "make_campaign_report",
           "render_campaign_html"]

#: The page's file name in the campaign folder.
REPORT_NAME = "campaign_report.html"

# The experiment page's look (fbtrack.report): headers wrap, numbers right-aligned, text left,
# a table too wide for the page scrolls in its own box; tables a little smaller here.
_CSS = _REPORT_CSS.replace("font-size:0.85em;margin:0.6em 0", "font-size:0.8em;margin:0.6em 0")


def _table(df: pd.DataFrame | None, digits: int = 4, drop: tuple[str, ...] = (),
           formats: dict[str, object] | None = None,
           headers: dict[str, str] | None = None) -> str:
    """``df`` as HTML, floats with ``digits`` significant digits (:func:`fbtrack.report.
    html_table`)."""
    return html_table(df, digits, drop, formats, headers, style="g")


def _groups(df: pd.DataFrame, key: list[str],
            groups: list[tuple[str, tuple[str, ...]]]) -> list[tuple[str, pd.DataFrame]]:
    """``df`` cut into narrower tables by column, each with the ``key`` columns first: per
    ``(title, prefixes)`` of ``groups`` the columns starting with one of the prefixes, the
    first group taking every column no other group claims. Groups with no column are left
    out; every column of ``df`` is in one table."""
    rest = [c for c in df.columns if c not in key]
    claimed = {title: [c for c in rest if c.startswith(prefixes)]
               for title, prefixes in groups[1:]}
    taken = {c for cols in claimed.values() for c in cols}
    out = [(groups[0][0], [c for c in rest if c not in taken])] + list(claimed.items())
    return [(title, df[key + cols]) for title, cols in out if cols]


def _grouped(df: pd.DataFrame | None, key: list[str],
             groups: list[tuple[str, tuple[str, ...]]], **kw) -> str:
    if df is None or len(df) == 0:
        return _table(df)
    parts = []
    for title, part in _groups(df, [k for k in key if k in df.columns], groups):
        parts += [f"<h3>{html.escape(title)}</h3>", _table(part, **kw)]
    return "\n".join(parts)


#: Table 1 in four tables that each fit the page (the CSV beside it keeps one table).
_TABLE1 = [("The samples (the sample file's columns, the paper's units)", ()),
           ("Phase durations (s) with bounds, and re-flaming runs",
            ("flaming", "glowing", "burnout", "re-flaming")),
           (f"v_T per period (m/s): median over the frames and {100 * LEVEL:.0f} % interval",
            ("v_T ", "v_T_lo90 ", "v_T_hi90 ")),
           ("Glowing-phase trend, drag characteristic and v_T in standard air",
            ("dv_T/dt", "CdA/m", "v_T_std"))]
#: The per-phase tables of the phase statistics: the median's columns, then the rest.
_PHASE_STATS = [("Median across samples", ("median",)),
                ("Mean, box-plot numbers and re-flaming", ("mean", "bounds", "q1", "q3",
                                                           "whisker", "n_outliers", "re-flaming",
                                                           "samples"))]
_PHASES_TABLES = [("Total duration per phase (s), with bounds", ()),
                  ("First start per phase (s since insertion), with bounds",
                   tuple(f"{p} start" for p in PHASES))]
#: Air-density columns of the drag table: one value per experiment, shown once.
_AIR = ("rho_air (kg/m3)", "rho_air_sd (kg/m3)", "rho_air_lo90 (kg/m3)",
        "rho_air_hi90 (kg/m3)", "rho_air_source", "density_correction")


def _drag_html(drag: pd.DataFrame) -> str:
    """The drag table as two: the air of each experiment (its density, that density's
    uncertainty, where it came from as a footnote, the correction applied) once per
    experiment where it is the same for every period, and v_T, g / v_T^2, C_d A / m and
    v_T in standard air per period."""
    if drag is None or len(drag) == 0:
        return _table(drag)
    air = [c for c in _AIR if c in drag.columns]
    per = "experiment" if "experiment" in drag.columns else None
    key = [c for c in ("experiment", "sample") if c in drag.columns]
    if not air:
        return _table(drag)
    same = per is not None and bool(
        (drag.groupby(per, sort=False)[air].nunique(dropna=False) <= 1).all().all())
    air_table = (drag.drop_duplicates(per)[key + air] if same
                 else drag[key + [c for c in ("period",) if c in drag] + air]).copy()
    notes: list[str] = []
    if "rho_air_source" in air_table:
        def mark(text: object) -> object:
            if not isinstance(text, str) or not text:
                return text
            if text not in notes:
                notes.append(text)
            short = text.split(" (", 1)[0].split(":", 1)[0]
            return f"{short} [{notes.index(text) + 1}]"
        air_table["rho_air_source"] = air_table["rho_air_source"].map(mark)
    e = html.escape
    foot = ("<ol class='fn'>" + "".join(f"<li>{e(n)}</li>" for n in notes) + "</ol>"
            if notes else "")
    return "\n".join([
        "<h3>Air density of each run</h3>",
        _table(air_table, headers={"rho_air_source": "rho_air source (note)"}), foot,
        "<h3>Drag characteristic and v_T in standard air, per period</h3>",
        _table(drag.drop(columns=air))])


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
              _grouped(cs.samples, ["experiment", "ID"], _TABLE1)]
    parts += ["<h2>Drag characteristic and standard air</h2>",
              f"<p>At terminal velocity m g = &rho; C_d A v_T&sup2; / 2: g / v_T&sup2; = &rho; "
              f"C_d A / (2 m) needs no air density, C_d A / m = 2 g / (&rho; v_T&sup2;) is in "
              f"the run's air (the environment log's mean state, else standard air, as "
              f"the air table's source column says, with its note in full below it). v_T in "
              f"standard air ({RHO_STANDARD} kg/m&sup3;: dry, 20 C, 101.325 kPa) is "
              f"v_T &radic;(&rho; / {RHO_STANDARD}), "
              "only where there is an environment log (<code>density_correction</code>). "
              "Intervals: g / v_T&sup2; is v_T's quantiles through the formula; C_d A / m and "
              "v_T in standard air also carry the air density's own uncertainty "
              "(<code>rho_air_sd</code>: the log's sensors, CS215 / CS100 datasheet accuracy "
              "unless <code>[analyse] air_*_sd</code> says otherwise, and the log's variation), "
              "combined with v_T's in logs; a run in assumed standard air has none.</p>",
              _drag_html(cs.drag)]
    parts += ["<h2>v_T against the sample</h2>",
              "<p>Power law v_T = a x<sup>b</sup> across samples (least squares in logs, "
              f"Student-t {lvl} intervals); the drag balance at fixed C_d predicts b = 0.5 "
              "for the surface density M_w / (L W).</p>", _table(cs.size_fits)]
    parts += ["<h2>Combustion phases across samples</h2>",
              "<p>Per sample each phase's total duration and first start (s) with bounds "
              "(<code>_lo</code>, <code>_hi</code>): where the classifier's own evidence puts "
              "each change (frames no camera saw, ambiguous scores, merged flicker, the "
              "classifier's resolution; each experiment's report shows them per run).</p>",
              _grouped(cs.phases, ["experiment", "sample"], _PHASES_TABLES),
              "<h3>Statistics across samples</h3>",
              f"<p>Median with its distribution-free {lvl} interval taking in each sample's "
              "bounds (the order statistics of the lower bounds for its low end, of the upper "
              "bounds for its high end: <code>median_coverage</code>, its exact coverage, is "
              "kept; none below 5 samples), the median's own range from the bounds "
              "(<code>median_min</code>, <code>median_max</code>), the nominal interval "
              "beside; mean with its Student-t interval widened by the mean bound; box-plot "
              "numbers of the nominal values; re-flaming: the fraction of samples that "
              "re-flamed (Clopper-Pearson interval) and the runs counted.</p>",
              _grouped(cs.phase_stats, ["phase", "quantity", "unit", "n"], _PHASE_STATS)]
    parts += ["<h2>Trend of v_T(t) per phase</h2>",
              "<p>Each sample's least-squares slope of v_T on time over the phase's frames "
              "(standard error corrected for autocorrelation, Student-t interval on "
              "n_eff - 2 degrees of freedom), and per phase the inverse-variance weighted "
              "mean with Cochran's Q (a small p: the samples' trends differ beyond their "
              f"intervals), against the Tarifa/Albini burning law's {ALBINI_SLOPE:.3f} "
              "m/s&sup2;.</p>",
              "<h3>Across samples: weighted mean, Cochran's Q and median per phase</h3>",
              _table(cs.trend_comparison),
              "<h3>Per sample: slope of v_T(t) in each phase</h3>", _table(cs.trends)]
    parts += ["<h2>Velocity components per sample (Fig. 8 numbers)</h2>",
              "<p>Box-plot numbers of each flight's per-frame velocities: they describe the "
              "flight's spread, not an estimate's uncertainty.</p>",
              _table(cs.velocity_box, drop=("outliers (m/s)",),
                     formats={c: ".4f" for c in cs.velocity_box.columns
                              if str(c).endswith("(m/s)")})]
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
