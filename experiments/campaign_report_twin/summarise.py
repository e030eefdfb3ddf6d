"""Summarise the twin campaign (run.sh): per brand, the phase bounds against the twin's truth,
the campaign table's phase and drag columns, and what the campaign page holds. Prints JSON."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from fbtrack.analysis.phases import bounds_against_truth, phase_runs


def main(out: Path) -> dict:
    camp = out / "campaign"
    table = pd.read_csv(camp / "campaign.csv")
    keep = ["experiment", "status", "flaming_s", "flaming_s_lo", "flaming_s_hi", "glowing_s",
            "glowing_s_lo", "glowing_s_hi", "burnout_start_s", "burnout_start_s_lo",
            "burnout_start_s_hi", "air_density", "air_density_sd", "v_T_glowing",
            "CdA_m_glowing", "CdA_m_glowing_lo90", "CdA_m_glowing_hi90"]
    summary: dict = {"campaign_table": table[[c for c in keep if c in table]].to_dict("records"),
                     "runs": {}}
    for folder in sorted((out / "runs").glob("brand*")):
        runs_csv = folder / "results" / "tables" / "phase_runs.csv"
        if not runs_csv.is_file():
            summary["runs"][folder.name] = "no phase_runs.csv (the run failed: see batch)"
            continue
        runs = pd.read_csv(runs_csv)
        truth = pd.read_csv(folder / "truth" / "frames.csv")
        m = bounds_against_truth(runs, phase_runs(truth["time"].to_numpy(float),
                                                  truth["phase"].to_numpy(object), 0.5))
        cols = ["phase", "occurrence", "start_lo", "start", "start_hi", "truth_start",
                "start_inside", "duration_lo", "duration", "duration_hi", "truth_duration",
                "duration_inside", "start_unseen", "start_unclear"]
        summary["runs"][folder.name] = m[cols].round(4).replace({np.nan: None}).to_dict(
            "records")
    page = camp / "campaign_report.html"
    if page.is_file():
        text = page.read_text(encoding="utf-8")
        summary["page"] = {"bytes": len(text), "figures": text.count("data:image/png;base64"),
                           "links": text.count("report.html'")}
    stats = camp / "tables" / "cross_sample_phase_stats.csv"
    if stats.is_file():
        s = pd.read_csv(stats)
        summary["phase_stats"] = s[[c for c in ("phase", "quantity", "n", "median",
                                                "median_lo90", "median_hi90", "median_min",
                                                "median_max") if c in s]].round(4).replace(
            {np.nan: None}).to_dict("records")
    return summary


if __name__ == "__main__":
    print(json.dumps(main(Path(sys.argv[1])), indent=1, default=str))
