"""The paper's Table 1 (sample characteristics) with measured columns beside it.

Typed columns come from the sample file (:func:`fbtrack.models.load_samples`), derived ones
from :class:`fbtrack.models.Sample`; the measured columns (phase durations, terminal velocity
per phase) come from the analysis of each sample's run. Written as CSV and Markdown.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd

from fbtrack.io.atomic import atomic_write_text
from fbtrack.models import Sample, load_samples

#: Measured columns, in order, with their units.
MEASURED_COLUMNS = (
    "flaming (s)", "glowing (s)", "burnout (s)", "re-flaming",
    "v_T flaming (m/s)", "v_T glowing (m/s)", "v_T burnout (m/s)",
    "dv_T/dt glowing (m/s2)",
)


def measured_columns(durations: Mapping[str, float] | None = None,
                     vt_by_phase: pd.DataFrame | None = None) -> dict[str, float]:
    """The measured columns of one sample's row from :func:`fbtrack.analysis.phases.
    phase_durations` and :func:`fbtrack.analysis.velocity.terminal_velocity_by_phase`
    (missing values NaN)."""
    out = {c: float("nan") for c in MEASURED_COLUMNS}
    if durations is not None:
        for p in ("flaming", "glowing", "burnout"):
            out[f"{p} (s)"] = float(durations.get(p, float("nan")))
        out["re-flaming"] = float(durations.get("n_reflaming", float("nan")))
    if vt_by_phase is not None and len(vt_by_phase):
        by = vt_by_phase.set_index("phase")
        for p in ("flaming", "glowing", "burnout"):
            if p in by.index:
                out[f"v_T {p} (m/s)"] = float(by.loc[p, "v_T_median"])
        if "glowing" in by.index:
            out["dv_T/dt glowing (m/s2)"] = float(by.loc["glowing", "slope"])
    return out


def sample_table(samples: Mapping[str, Sample] | None = None,
                 measured: Mapping[str, Mapping[str, float]] | pd.DataFrame | None = None
                 ) -> pd.DataFrame:
    """Table 1 rows (paper's units: cm, cm^2, cm^3, 1/cm, g, kg/m^3) for ``samples`` (default the
    built-in table), joined with ``measured`` values keyed by sample id (a mapping of
    :func:`measured_columns` dicts or a DataFrame indexed by id). Samples without measurements
    get NaN in the measured columns; measured ids without a sample are ignored."""
    samples = load_samples() if samples is None else samples
    table = pd.DataFrame([s.table_row() for s in samples.values()])
    if measured is not None:
        m = (measured if isinstance(measured, pd.DataFrame)
             else pd.DataFrame.from_dict(dict(measured), orient="index"))
        m.index = m.index.astype(str)
        table = table.join(m, on="ID")
    return table


def _fmt(value: object, digits: int) -> str:
    if isinstance(value, float | np.floating):
        if math.isnan(value):
            return ""
        return f"{value:.{digits}f}"
    return str(value)


def to_markdown(table: pd.DataFrame, digits: int = 2) -> str:
    """A GitHub-flavoured Markdown table of a DataFrame (NaN as an empty cell)."""
    cols = [str(c) for c in table.columns]
    lines = ["| " + " | ".join(cols) + " |",
             "|" + "|".join("---:" if pd.api.types.is_numeric_dtype(table[c]) else ":---"
                            for c in table.columns) + "|"]
    for _, row in table.iterrows():
        lines.append("| " + " | ".join(_fmt(v, digits).replace("|", "\\|") for v in row) + " |")
    return "\n".join(lines) + "\n"


def write_sample_table(table: pd.DataFrame, path_csv: str | Path,
                       digits: int = 2) -> tuple[Path, Path]:
    """Write the table as CSV and Markdown (same name, ``.md``), each atomically; returns both
    paths."""
    path_csv = Path(path_csv)
    path_csv.parent.mkdir(parents=True, exist_ok=True)
    path_md = path_csv.with_suffix(".md")
    for path, text in ((path_csv, table.to_csv(index=False)), (path_md, to_markdown(table,
                                                                                    digits))):
        atomic_write_text(path, text)
    return path_csv, path_md
