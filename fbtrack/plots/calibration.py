"""The calibration picture of one camera: where the boards were, how well the model fits.

Four panels: (a) coverage of the image by the boards (each used view's corner hull, rejected
views in red, the image corners no board reached); (b) reprojection residual vectors at every
corner, magnified; (c) per-image RMS with the rejection limit; (d) the survey photograph with its
detected corners and magnified residuals (or, without extrinsics, the distortion field), with the
number of survey photos and their spread when there are several. A text line gives K, dist with
1-sigma and the warnings, the rig check's first (``extra_warnings``).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from fbtrack.plots.style import new_figure, no_data, save_figure

if TYPE_CHECKING:  # pragma: no cover
    from fbtrack.calibrate.intrinsics import IntrinsicResult
    from fbtrack.calibrate.survey import ExtrinsicResult


def _magnification(residuals: np.ndarray, image_width: float) -> float:
    """A round factor that draws the 95th-percentile residual as ~4 % of the image width."""
    r = np.linalg.norm(residuals, axis=1)
    p95 = float(np.percentile(r, 95)) if len(r) else 0.0
    if p95 <= 0:
        return 1.0
    raw = 0.04 * image_width / p95
    exp = 10 ** np.floor(np.log10(raw))
    return float(max(m for m in (1, 2, 5, 10) if m * exp <= raw) * exp)


def _image_axes(ax, size: tuple[int, int]) -> None:
    w, h = size
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")


def plot_calibration(result: IntrinsicResult, path: str | Path,
                     extrinsics: ExtrinsicResult | None = None, title: str | None = None,
                     pdf: bool = False, extra_warnings: list[str] | None = None) -> Path:
    """Draw a camera's calibration (see the module docstring) to ``path`` (PNG); returns it.

    ``extra_warnings``: warnings beyond the intrinsics' and the survey's (the rig check's),
    printed first."""
    size = result.image_size
    w, h = size
    fig = new_figure(12.0, 8.2)
    axes = fig.subplots(2, 2)
    used = result.used_views
    rejected = [v for v in result.views if v.found and not v.used]

    # (a) coverage
    ax = axes[0, 0]
    _image_axes(ax, size)
    colours = [f"C{k % 10}" for k in range(len(used))]
    for v, c in zip(used, colours, strict=True):
        hull = cv2.convexHull(v.corners.astype(np.float32)).reshape(-1, 2)
        ax.fill(hull[:, 0], hull[:, 1], color=c, alpha=0.12, lw=0)
        ax.plot(np.r_[hull[:, 0], hull[0, 0]], np.r_[hull[:, 1], hull[0, 1]], color=c, lw=0.8)
        ax.plot(v.corners[:, 0], v.corners[:, 1], ".", color=c, ms=1.5)
    for v in rejected:
        ax.plot(v.corners[:, 0], v.corners[:, 1], "x", color="red", ms=2.5)
    ax.set_title(f"(a) board coverage: {100 * result.coverage:.0f} % of the image, "
                 f"{len(used)} used, {len(rejected)} rejected")

    # (b) residual vectors
    ax = axes[0, 1]
    _image_axes(ax, size)
    if used:
        pts = np.concatenate([v.corners for v in used])
        res = np.concatenate([v.residuals for v in used])
        mag = _magnification(res, w)
        ax.quiver(pts[:, 0], pts[:, 1], res[:, 0] * mag, res[:, 1] * mag, angles="xy",
                  scale_units="xy", scale=1.0, width=0.0025, color="tab:blue")
        ax.set_title(f"(b) reprojection residuals x {mag:g} (RMS {result.rms:.3f} px)")
    else:
        no_data(ax)

    # (c) per-image RMS
    ax = axes[1, 0]
    views = list(result.views)
    rms = np.array([v.rms if v.found else np.nan for v in views])
    colour = ["tab:blue" if v.used else ("red" if v.found else "0.6") for v in views]
    x = np.arange(len(views))
    ax.bar(x, np.nan_to_num(rms), color=colour)
    for k, v in enumerate(views):
        if not v.found:
            ax.text(k, 0, "no board", rotation=90, ha="center", va="bottom", fontsize=6)
    if np.isfinite(rms[[v.used for v in views]]).any():
        med = float(np.nanmedian(rms[[v.used for v in views]]))
        ax.axhline(med, color="k", lw=0.8, ls=":", label=f"median {med:.3f} px")
        ax.legend(loc="upper right")
    ax.set_xticks(x, [str(k) for k in x], fontsize=6)
    ax.set_xlabel("image (in the order given; names in the calibration file)")
    ax.set_ylabel("RMS reprojection error (px)")
    ax.set_title("(c) per image (red: rejected, grey: board not found)")

    # (d) survey image or distortion field
    ax = axes[1, 1]
    if extrinsics is not None:
        img = cv2.imread(str(extrinsics.image), cv2.IMREAD_GRAYSCALE)
        if img is not None:
            ax.imshow(img, cmap="gray", extent=(-0.5, w - 0.5, h - 0.5, -0.5))
        _image_axes(ax, size)
        c, r = extrinsics.corners, extrinsics.residuals
        mag = _magnification(r, w / 4)
        ax.plot(c[:, 0], c[:, 1], "+", color="yellow", ms=4)
        ax.quiver(c[:, 0], c[:, 1], r[:, 0] * mag, r[:, 1] * mag, angles="xy", scale_units="xy",
                  scale=1.0, width=0.003, color="red")
        pad = 0.15 * max(np.ptp(c[:, 0]), np.ptp(c[:, 1]))
        ax.set_xlim(c[:, 0].min() - pad, c[:, 0].max() + pad)
        ax.set_ylim(c[:, 1].max() + pad, c[:, 1].min() - pad)
        sd_c = 1e3 * np.sqrt(np.diag(extrinsics.centre_cov))
        several = ""
        if extrinsics.photos:
            sp = extrinsics.spread
            several = (f" ({len(extrinsics.photos)} photos, the first shown; spread "
                       f"{1e3 * sp['max_centre_m']:.1f} mm, {sp['max_rotation_deg']:.2f} deg)")
        ax.set_title(f"(d) survey board: RMS {extrinsics.rms:.3f} px, residuals x {mag:g}"
                     f"{several}\ncamera centre 1-sigma x/y/z "
                     f"{sd_c[0]:.1f}/{sd_c[1]:.1f}/{sd_c[2]:.1f} mm")
    else:
        _image_axes(ax, size)
        gu, gv = np.meshgrid(np.linspace(0, w - 1, 17), np.linspace(0, h - 1, 10))
        uv = np.stack([gu.ravel(), gv.ravel()], axis=1)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
        und = cv2.undistortPoints(uv.reshape(-1, 1, 2), result.K, result.dist, None, None,
                                  result.K, crit).reshape(-1, 2)
        d = uv - und
        ax.quiver(und[:, 0], und[:, 1], d[:, 0], d[:, 1], angles="xy", scale_units="xy",
                  scale=1.0, width=0.003, color="tab:purple")
        ax.set_title(f"(d) lens distortion (true scale), max {np.abs(d).max():.0f} px")

    K, dist, sd = result.K, result.dist, result.sd
    text = (f"fx {K[0, 0]:.2f}±{sd['fx']:.2f}  fy {K[1, 1]:.2f}±{sd['fy']:.2f}  "
            f"cx {K[0, 2]:.2f}±{sd['cx']:.2f}  cy {K[1, 2]:.2f}±{sd['cy']:.2f} px   "
            + "  ".join(f"{n} {dist[k]:+.4g}±{sd[n]:.2g}"
                        for k, n in enumerate(("k1", "k2", "p1", "p2", "k3"))))
    warnings = list(extra_warnings or []) + result.warnings + (
        extrinsics.warnings if extrinsics is not None else [])
    if warnings:
        text += "\n" + "\n".join(f"! {m}" for m in warnings[:6])
    fig.suptitle((title + "\n" if title else "") + text, fontsize=8, ha="left", x=0.01)
    return save_figure(fig, path, pdf=pdf)
