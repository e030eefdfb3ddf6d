"""The figure of a model-vs-measurement comparison (:mod:`fbtrack.analysis.model_comparison`)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from fbtrack.analysis.model_comparison import Z90, ModelComparison
from fbtrack.plots.style import COMPONENT_COLOURS, METHOD_COLOURS, new_figure

__all__ = ["plot_model_comparison"]


def plot_model_comparison(cmp: ModelComparison, title: str = "",
                          model_label: str = "model") -> Figure:
    """One panel per quantity: the posterior median and 90 % band over time with the model on
    top, each panel titled with the model's inside-90 % fraction and standardized RMS; a bottom
    panel of the standardized differences. Returns the matplotlib Figure."""
    qs = cmp.quantities
    n = len(qs)
    fig = new_figure(9.0, 2.0 * (n + 1))
    axes = fig.subplots(n + 1, 1, sharex=True)
    al = cmp.aligned
    t = al["time"].to_numpy()
    scores = cmp.summary.set_index("quantity")
    for ax, q in zip(axes[:-1], qs, strict=True):
        colour = COMPONENT_COLOURS.get(q, METHOD_COLOURS["estimate"])
        ax.fill_between(t, al[f"{q}_lo90"], al[f"{q}_hi90"], color=colour, alpha=0.25, lw=0,
                        label="fbtrack 90 %")
        ax.plot(t, al[q], color=colour, lw=1.2, label="fbtrack median")
        ax.plot(t, al[f"{q}_model"], color="black", lw=1.0, ls="--", label=model_label)
        unit = "m" if q in ("x", "y", "z") else "m/s"
        s = scores.loc[q]
        ax.set_ylabel(f"{q} ({unit})")
        ax.set_title(f"{q}: model inside the 90 % band {100 * s['inside90']:.0f} % of frames, "
                     f"standardized RMS {s['z_rms']:.2f}, bias {s['bias']:+.3g} {unit}",
                     fontsize=9, loc="left")
        ax.legend(fontsize=7, loc="upper right", ncol=3)
    zax = axes[-1]
    for q in qs:
        sd = np.maximum((al[f"{q}_hi90"] - al[f"{q}_lo90"]) / (2 * Z90), 1e-12)
        zax.plot(t, (al[f"{q}_model"] - al[q]) / sd, lw=0.8, label=q,
                 color=COMPONENT_COLOURS.get(q), ls="-" if q in ("x", "y", "z") else ":")
    zax.axhspan(-Z90, Z90, color="0.85", zorder=0)
    zax.set(ylabel="(model - median) / sd", xlabel="time since insertion (s)")
    zax.legend(fontsize=7, ncol=len(qs), loc="upper right")
    fig.suptitle(title or f"model vs measurement (model time offset {cmp.offset:+.3f} s)")
    return fig
