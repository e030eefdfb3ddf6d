"""Shared look of fbtrack's figures: colours, the time colour map, the tunnel outline, saving.

Figures are built on :class:`matplotlib.figure.Figure` with the Agg canvas directly, never
through ``pyplot``: no global backend is chosen (the library must not call
``matplotlib.use``), no figure is left open, and plotting works headless and in threads.
"""

from __future__ import annotations

import io
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path

import matplotlib as mpl
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from fbtrack.analysis.velocity import box_stats
from fbtrack.geometry.tunnel import Tunnel
from fbtrack.io.atomic import atomic_write_bytes

#: Colours of the velocity components, as the paper's Fig. 7 (x blue, y green, z red, |v| black).
COMPONENT_COLOURS = {"vx": "tab:blue", "vy": "tab:green", "vz": "tab:red", "speed": "black",
                     "x": "tab:blue", "y": "tab:green", "z": "tab:red"}
#: Colours of the combustion phases.
PHASE_COLOURS = {"flaming": "#f28e2b", "glowing": "#b2182b", "burnout": "#7f7f7f"}
#: Estimator vs baseline vs truth.
METHOD_COLOURS = {"estimate": "#1f77b4", "baseline": "#ff7f0e", "truth": "black"}
#: Time since insertion, red at the start to blue at the end as the paper (turbo is the
#: perceptually smoother relative of the paper's jet-like gradient).
TIME_CMAP = "turbo_r"

RC = {
    "figure.dpi": 100,
    "savefig.dpi": 130,
    "font.size": 9,
    "axes.titlesize": 10,
    "axes.labelsize": 9,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "legend.fontsize": 8,
    "legend.framealpha": 0.85,
    "lines.linewidth": 1.2,
}


@contextmanager
def style() -> Iterator[None]:
    """The fbtrack rc settings, for the duration of the block only."""
    with mpl.rc_context(RC):
        yield


def new_figure(width: float = 7.0, height: float = 4.5) -> Figure:
    """A Figure (inches) attached to an Agg canvas, made under :func:`style`."""
    with style():
        fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def time_norm(times: np.ndarray) -> mpl.colors.Normalize:
    """Normalisation of the time colour map over ``times`` (s)."""
    t = np.asarray(times, float)
    t = t[np.isfinite(t)]
    lo, hi = (float(t.min()), float(t.max())) if len(t) else (0.0, 1.0)
    return mpl.colors.Normalize(lo, hi if hi > lo else lo + 1.0)


def time_colours(times: np.ndarray, norm: mpl.colors.Normalize | None = None) -> np.ndarray:
    """RGBA colours (N, 4) of times (N,) s on :data:`TIME_CMAP`."""
    norm = norm or time_norm(times)
    return mpl.colormaps[TIME_CMAP](norm(np.asarray(times, float)))


def add_time_colourbar(fig: Figure, ax, norm: mpl.colors.Normalize, label: str = "time since "
                       "insertion (s)") -> None:
    """A colour bar of the time colour map beside ``ax``."""
    sm = mpl.cm.ScalarMappable(norm=norm, cmap=TIME_CMAP)
    fig.colorbar(sm, ax=ax, label=label, shrink=0.9)


def tunnel_outline(ax, tunnel: Tunnel, view: str, z_max: float | None = None,
                   windows: bool = True) -> None:
    """Draw the working section as a view sees it: walls ``±s(z)/2`` diverging with height for
    the side views (horizontal axis x for ``front``, y for ``left``; vertical axis z), the square
    cross-section at the base and at ``z_max`` for the ``top`` view (x right, y up); windows of
    the side views shaded."""
    z_max = tunnel.length if z_max is None else float(z_max)
    z = np.linspace(0.0, z_max, 50)
    h = tunnel.half_width(z)
    kw = {"color": "0.35", "lw": 1.0, "zorder": 1}
    if view in ("front", "left"):
        ax.plot(-h, z, **kw)
        ax.plot(h, z, **kw)
        ax.plot([-h[0], h[0]], [0, 0], color="0.35", lw=2.0, zorder=1)
        face = "front" if view == "front" else "left"
        if windows and face in tunnel.window_faces:
            w = 0.5 * tunnel.window_width
            for z0, z1 in tunnel.window_ranges():
                if z0 < z_max:
                    ax.fill_betweenx([z0, min(z1, z_max)], -w, w, color="tab:cyan", alpha=0.06,
                                     lw=0, zorder=0)
        ax.set_xlabel(("x" if view == "front" else "y") + " (m)")
        ax.set_ylabel("z (m)")
        ax.set_aspect("equal", adjustable="datalim")
    elif view == "top":
        for zz, ls in ((0.0, "-"), (z_max, ":")):
            s = float(tunnel.half_width(zz))
            ax.plot([-s, s, s, -s, -s], [-s, -s, s, s, -s], color="0.35", lw=1.0, ls=ls,
                    zorder=1)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_aspect("equal", adjustable="datalim")
    else:
        raise ValueError(f"unknown view {view!r}")


def save_figure(fig: Figure, path: str | Path, pdf: bool = False) -> Path:
    """Save ``fig`` as PNG at ``path`` (suffix forced to ``.png``), and as PDF beside it when
    ``pdf``; each file written atomically. Returns the PNG path."""
    path = Path(path).with_suffix(".png")
    path.parent.mkdir(parents=True, exist_ok=True)
    for target, fmt in ((path, "png"), (path.with_suffix(".pdf"), "pdf")):
        if fmt == "pdf" and not pdf:
            continue
        buf = io.BytesIO()
        fig.savefig(buf, format=fmt)
        atomic_write_bytes(target, buf.getvalue())
    return path


def no_data(ax, message: str = "no data") -> None:
    """Mark an empty panel."""
    ax.text(0.5, 0.5, message, transform=ax.transAxes, ha="center", va="center", color="0.4")


def box_plot(ax, data: Mapping[str, np.ndarray], colours: Sequence[str], labels: Sequence[str],
             dots: bool = False) -> bool:
    """Box plots on ``ax`` of each array of ``data`` (key -> values, at x = its index; an empty
    one leaves its place free), filled with ``colours`` (one per key), ticks ``labels`` (one
    per key): 25-75 %, the median in orange, whiskers and outliers by
    :func:`fbtrack.analysis.velocity.box_stats`; ``dots``: every value as a jittered dot
    (a fixed seed: the figure is reproducible). No value at all: "no data" on the panel and
    False (no ticks set)."""
    stats, pos, cols = [], [], []
    for i, (key, c) in enumerate(zip(data, colours, strict=True)):
        s = box_stats(data[key])
        if s["n"] == 0:
            continue
        stats.append({"med": s["median"], "q1": s["q1"], "q3": s["q3"],
                      "whislo": s["whisker_lo"], "whishi": s["whisker_hi"],
                      "fliers": s["outliers"], "label": labels[i]})
        pos.append(i)
        cols.append(c)
    if not stats:
        no_data(ax)
        return False
    art = ax.bxp(stats, positions=pos, patch_artist=True, widths=0.6,
                 medianprops={"color": "tab:orange", "lw": 1.5},
                 flierprops={"markersize": 3, "alpha": 0.6})
    for patch, c in zip(art["boxes"], cols, strict=True):
        patch.set_facecolor(c)
        patch.set_alpha(0.5)
    if dots:
        rng = np.random.default_rng(0)   # fixed jitter: the figure is reproducible
        for i, key in enumerate(data):
            v = np.asarray(data[key], float)
            ax.plot(i + rng.uniform(-0.12, 0.12, len(v)), v, "k.", ms=4, alpha=0.7)
    ax.set_xticks(range(len(labels)), labels)
    return True
