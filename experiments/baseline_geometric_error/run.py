"""Map the geometric error of the paper's reconstruction over the working section.

Perfect detections (the exact projection of known points through the built-in rig) go through
:func:`fbtrack.baseline.reconstruct_baseline`; what remains is the method's own error.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from fbtrack.baseline import exact_detections, reconstruct_baseline
from fbtrack.models import load_rig, load_tunnel


def error_grid(z: float, n: int = 41, margin: float = 0.03) -> tuple[np.ndarray, np.ndarray]:
    """Reconstruction error (n, n, 3) in m on an n x n grid of a horizontal slice at height z."""
    rig, tunnel = load_rig(), load_tunnel()
    h = float(tunnel.half_width(z)) - margin
    xs = np.linspace(-h, h, n)
    X, Y = np.meshgrid(xs, xs)
    pts = np.c_[X.ravel(), Y.ravel(), np.full(X.size, z)]
    det = exact_detections(np.arange(len(pts)) / 30.0, pts, dict(rig.cameras))
    rec = reconstruct_baseline(det, dict(rig.cameras))
    err = rec[["x", "y", "z"]].to_numpy() - pts
    return xs, err.reshape(n, n, 3)


def cloud_rms(n: int = 4000, seed: int = 0) -> dict[str, float]:
    """RMS error per axis (mm) over points uniform in the lower 2 m, 30 mm from the walls."""
    rng = np.random.default_rng(seed)
    rig, tunnel = load_rig(), load_tunnel()
    z = rng.uniform(0.1, 2.0, n)
    h = tunnel.half_width(z) - 0.03
    pts = np.c_[rng.uniform(-1, 1, n) * h, rng.uniform(-1, 1, n) * h, z]
    det = exact_detections(np.arange(n) / 30.0, pts, dict(rig.cameras))
    rec = reconstruct_baseline(det, dict(rig.cameras))
    err = rec[["x", "y", "z"]].to_numpy() - pts
    return {a: float(1000 * np.sqrt(np.nanmean(err[:, i] ** 2))) for i, a in enumerate("xyz")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "output")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)

    from matplotlib.figure import Figure

    heights = (0.3, 1.0, 1.8)
    fig = Figure(figsize=(12, 10), constrained_layout=True)
    axes = fig.subplots(len(heights), 3)
    for row, z in enumerate(heights):
        xs, err = error_grid(z)
        for col, axis in enumerate("xyz"):
            ax = axes[row, col]
            lim = max(1.0, float(np.nanmax(np.abs(1000 * err[:, :, col]))))
            im = ax.pcolormesh(xs, xs, 1000 * err[:, :, col], cmap="RdBu_r", vmin=-lim,
                               vmax=lim, shading="auto")
            ax.set(aspect="equal", xlabel="x (m)", ylabel="y (m)",
                   title=f"{axis} error at z = {z:.1f} m")
            fig.colorbar(im, ax=ax, label=f"{axis} error (mm)")
    fig.suptitle("Geometric error of the paper's central-plane reconstruction (perfect detections)")
    fig.savefig(args.out / "error_maps.png", dpi=110)
    summary = {"rms_mm_uniform_lower_2m": cloud_rms(), "paper_mm": {"x": 23, "y": 12, "z": 36}}
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
