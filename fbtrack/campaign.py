"""Campaigns: many experiments, grouped by day, run as one (``fbtrack batch CAMPAIGN.toml``).

A campaign file (TOML; docs/campaigns.md) lists the experiments by day, each day with its
reference runs::

    [campaign]
    name = "messmate-2026"      # default: the file's name
    results = "results"         # the campaign's folder (table, JAX cache), relative to the file
    fit = "day"                 # "day": a day's runs fitted together (air mapping shared); "each"
    model = "drag"              # fit model (default: each experiment's [estimate] model, else drag)
    mcmc = true
    require_reference = true    # every day needs a reference run

    [dask]                      # optional; the command line's options win
    n_workers = 4
    threads_per_worker = 1
    memory_limit = "4GiB"       # per worker (default: the machine's memory shared out)
    scheduler = "tcp://10.0.0.5:8786"   # an existing cluster instead of a local one

    [[day]]
    name = "2026-03-02"
    experiments = ["day1/*"]    # experiment files or folders, or globs of them
    reference = ["day1/ball"]   # the day's reference runs (experiments with a [reference] table)

:meth:`Campaign.load` checks the whole file before any work starts and lists every problem at
once (an unknown key, an entry that matches no experiment, two experiments of one name or one
experiment in two days, a reference run without its ``[reference]`` table, a day without a
reference run where one is required, a day whose runs name different tunnels). An experiment
file that exists but cannot be read is not a campaign problem: that experiment is reported as
failed when the campaign runs, and the others go on.

:meth:`Campaign.run` runs every stage of every experiment on Dask (:mod:`fbtrack.batch`) and
writes :attr:`Campaign.table` (one row per experiment: the sample, phase durations, v_T per
phase with its 90 % interval, the drag characteristic C_d A / m, the fit's quality) as Parquet
and CSV in the campaign's folder, then :meth:`Campaign.report` (the campaign report: one HTML
page of the cross-sample science, :mod:`fbtrack.campaign_report`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pandas as pd

from fbtrack.batch import BatchSummary, run_campaign
from fbtrack.campaign_file import CAMPAIGN_FILE, FIT_MODES, CampaignFile, CampaignRun, DaskSettings
from fbtrack.campaign_report import make_campaign_report
from fbtrack.campaign_table import campaign_table, drag_characteristic, experiment_row

__all__ = ["CAMPAIGN_FILE", "Campaign", "CampaignRun", "campaign_table", "FIT_MODES",
           "DaskSettings", "drag_characteristic", "experiment_row"]


class Campaign(CampaignFile):
    """A loaded campaign file (:class:`fbtrack.campaign_file.CampaignFile`: ``path``,
    ``name``, ``folder``, ``runs``, ``days``, ``fit``, ``options``, ``require_reference``,
    ``dask``; make one with :meth:`load`) that runs itself (:meth:`run`), draws its report
    (:meth:`report`) and reads its table (:attr:`table`)."""

    # -- running --------------------------------------------------------------------------------
    def run(self, scheduler: str | None = None, client: Any = None, n_workers: int | None = None,
            threads_per_worker: int | None = None, progress: bool = True,
            dry_run: bool = False, report: bool = True) -> BatchSummary | None:
        """Run every stage of every experiment that is not up to date, on Dask
        (:func:`fbtrack.batch.run_campaign`), and write the campaign table, then the campaign
        report (:meth:`report`) unless ``report`` is False. ``client``: an existing
        ``distributed.Client``; ``scheduler``: an address; neither: a local cluster. Returns
        the :class:`~fbtrack.batch.BatchSummary` (None for ``dry_run``)."""
        return run_campaign(self, scheduler=scheduler, client=client, n_workers=n_workers,
                            threads_per_worker=threads_per_worker, progress=progress,
                            dry_run=dry_run, report=report)

    @property
    def report_path(self) -> Path:
        """Where :meth:`report` writes the campaign page."""
        return self.folder / "campaign_report.html"

    def report(self, table: pd.DataFrame | None = None, force: bool = False) -> Path:
        """Write the campaign report: one self-contained HTML page of the cross-sample
        science, linking each experiment's report (:func:`fbtrack.campaign_report.
        make_campaign_report`; ``table``: the campaign table, default read now; a page made
        from the same inputs is kept unless ``force``). Returns its path."""
        return make_campaign_report(self, table, force=force)

    @property
    def table(self) -> pd.DataFrame:
        """The campaign table, read from the experiments' results now
        (:func:`campaign_table`)."""
        return campaign_table(self)
