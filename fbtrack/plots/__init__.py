"""Figures of a run, one module per family; each function takes tables and an output path,
writes a PNG (optionally a PDF beside it) and returns the PNG path.

- :mod:`fbtrack.plots.trajectory`: 2D per view (the paper's Fig. 5), 3D (Fig. 6), position
  errors of the baseline and the estimator against truth;
- :mod:`fbtrack.plots.velocity`: components with 90 % bands (Fig. 7), box plot (Fig. 8),
  velocity-time distributions (Fig. 9);
- :mod:`fbtrack.plots.phases`: phase timeline and durations across runs (Fig. 10);
- :mod:`fbtrack.plots.terminal_velocity`: v_T(t) with its band, air speed and fan setting.

Figures are drawn on the Agg canvas without pyplot (see :mod:`fbtrack.plots.style`).
"""

from fbtrack.plots.phases import plot_phase_durations, plot_phase_timeline
from fbtrack.plots.terminal_velocity import plot_terminal_velocity
from fbtrack.plots.trajectory import plot_position_errors, plot_trajectory_3d, plot_views_2d
from fbtrack.plots.velocity import (
    plot_velocity_boxplot,
    plot_velocity_components,
    plot_velocity_time_distributions,
)

__all__ = [
    "plot_phase_durations",
    "plot_phase_timeline",
    "plot_position_errors",
    "plot_terminal_velocity",
    "plot_trajectory_3d",
    "plot_velocity_boxplot",
    "plot_velocity_components",
    "plot_velocity_time_distributions",
    "plot_views_2d",
]
