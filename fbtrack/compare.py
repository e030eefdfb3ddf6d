"""The ``fbtrack compare`` stage: a model trajectory file against a fitted flight, written as
tables and a figure (the numbers are :mod:`fbtrack.analysis.model_comparison`'s, the figure
:mod:`fbtrack.plots.model_comparison`'s)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from fbtrack.analysis.model_comparison import compare_with_model, read_model_trajectory
from fbtrack.errors import InputError
from fbtrack.io.atomic import atomic_write_text
from fbtrack.io.tables import read_table
from fbtrack.plots.model_comparison import plot_model_comparison
from fbtrack.plots.style import save_figure

__all__ = ["compare_model_file"]


def compare_model_file(fitted: str | Path, model_path: str | Path, out_dir: str | Path | None
                       = None, offset: float = 0.0, fit_offset: bool = False,
                       quantities: Sequence[str] | None = None) -> Path:
    """Compare a model trajectory file with a fitted flight and write the results.

    ``fitted``: an experiment file (its ``results/trajectory.csv`` is used) or a trajectory
    table. Writes ``model_comparison.csv`` (the summary), ``model_comparison_frames.csv`` (the
    aligned frames) and ``model_comparison.png`` into ``out_dir`` (default: the trajectory's
    folder), atomically; returns the summary's path.
    """
    fitted = Path(fitted)
    if fitted.suffix.lower() == ".toml":
        traj_path = fitted.parent / "results" / "trajectory.csv"
        if not traj_path.is_file():
            raise InputError("no results/trajectory.csv: run 'fbtrack fit' first", fitted)
    else:
        traj_path = fitted
    trajectory = read_table(traj_path, columns=["time"])
    model = read_model_trajectory(model_path)
    cmp = compare_with_model(trajectory, model, quantities, offset, fit_offset)
    out = Path(out_dir) if out_dir is not None else traj_path.parent
    out.mkdir(parents=True, exist_ok=True)
    summary = cmp.summary.assign(offset_s=cmp.offset)
    atomic_write_text(out / "model_comparison_frames.csv", cmp.aligned.to_csv(index=False))
    fig = plot_model_comparison(cmp, model_label=Path(model_path).stem)
    save_figure(fig, out / "model_comparison.png")
    return atomic_write_text(out / "model_comparison.csv", summary.to_csv(index=False))
