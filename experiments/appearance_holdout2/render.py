"""Render the held-out ``soot`` appearance (issue 12) and draw a contact sheet; no detection.

Question: does the new held-out look (a ray-marched sooty flame and dark smoke coloured by
Planck's law, a torn bark flake with patchy glowing char, ember streaks, rolling shutter and
auto-exposure; ``fbtrack/synth/flames_soot.py``) look like a burning bark firebrand in the
tunnel, and what does it cost to render against ``plume``?

Method: for each seed, ``synthesize`` the standard preset, 3 s, scale 0.5, with
``appearance="soot"`` (and, with ``--compare``, the same seed with ``"plume"``), timing each
run (wall and process CPU time). Then crop every camera's frame around the truth's centre at a
flaming time and two glowing times that all three cameras see (``truth/frames.csv`` and the
cameras' ``visible``) and tile the crops (front / left / top rows, a column per seed and time) into
``contact_sheet.png``; the truth's centre is marked by a small green tick left of each crop,
and a 3x inset (top right) shows the 40 x 40 px round it.
The detector is not run (the appearance stays held out until the detector is final).

Run: ``python experiments/appearance_holdout2/render.py OUT_DIR [--seeds 27 35] [--compare]``;
writes ``OUT_DIR/contact_sheet.png`` and ``OUT_DIR/timing.json`` and prints the timing.
"""

from __future__ import annotations

import argparse
import json
import resource
import time
from pathlib import Path

import numpy as np
import pandas as pd

from fbtrack.synth.appearance import HELD_OUT_APPEARANCE

CAMERAS = ("front", "left", "top")
CROP = (150, 230)          # crop width, height (px at scale 0.5); the centre 2/3 down


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def render(folder: Path, appearance: str, seed: int, seconds: float) -> dict:
    """Render one run (if not there yet) and return its wall and CPU seconds."""
    from fbtrack.synth.experiment import synthesize

    if (folder / "experiment.toml").is_file():
        return {}
    w0, c0 = time.perf_counter(), _cpu()
    synthesize(folder, preset="standard", seconds=seconds, scale=0.5, seed=seed,
               progress=False, appearance=appearance)
    return {"wall_s": round(time.perf_counter() - w0, 2), "cpu_s": round(_cpu() - c0, 2)}


def phase_times(folder: Path) -> list[tuple[str, float]]:
    """(label, time s): the middle of the flaming phase, a third and two thirds into the part of
    the glowing phase that every camera sees (the body leaves the side views as it rises)."""
    frames = pd.read_csv(folder / "truth" / "frames.csv")
    t = frames["time"].to_numpy()
    seen = np.ones(len(t), bool)
    for cam in CAMERAS:
        truth = pd.read_csv(folder / "truth" / f"{cam}.csv")
        k = np.clip(np.searchsorted(truth["time"].to_numpy(), t), 0, len(truth) - 1)
        seen &= truth["visible"].to_numpy(bool)[k]
    out = []
    fl = t[(frames["phase"] == "flaming").to_numpy() & seen]
    gl = t[(frames["phase"] == "glowing").to_numpy() & seen]
    if len(fl):
        out.append(("flaming", float(fl[len(fl) // 2])))
    if len(gl):
        out.append(("glowing", float(gl[len(gl) // 3])))
        out.append(("later glowing", float(gl[2 * len(gl) // 3])))
    return out


def crop_at(folder: Path, camera: str, t: float) -> tuple[np.ndarray, tuple[float, float]]:
    """The RGB crop (H, W, 3) around the truth's centre of ``camera``'s frame nearest ``t``,
    and the centre's position in the crop."""
    import av

    truth = pd.read_csv(folder / "truth" / f"{camera}.csv")
    k = int(np.argmin(np.abs(truth["time"].to_numpy() - t)))
    row = truth.iloc[k]
    with av.open(str(folder / "videos" / f"{camera}.mp4")) as box:
        for i, fr in enumerate(box.decode(video=0)):
            if i == k:
                img = fr.to_ndarray(format="rgb24")
                break
    w, h = CROP
    if not bool(row["visible"]):
        return np.zeros((h, w, 3), np.uint8), (np.nan, np.nan)
    u, v = float(row["u"]), float(row["v"])
    x0, y0 = int(round(u)) - w // 2, int(round(v)) - 2 * h // 3
    pad = np.zeros((img.shape[0] + 2 * h, img.shape[1] + 2 * w, 3), np.uint8)
    pad[h:h + img.shape[0], w:w + img.shape[1]] = img
    return pad[y0 + h:y0 + 2 * h, x0 + w:x0 + 2 * w], (u - x0, v - y0)


def contact_sheet(folders: dict[int, Path], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = [(seed, label, t) for seed, f in folders.items() for label, t in phase_times(f)]
    fig, axes = plt.subplots(len(CAMERAS), len(cols), figsize=(1.9 * len(cols), 8.6),
                             squeeze=False)
    for j, (seed, label, t) in enumerate(cols):
        for i, cam in enumerate(CAMERAS):
            ax = axes[i, j]
            img, (cu, cv) = crop_at(folders[seed], cam, t)
            ax.imshow(img, interpolation="nearest")
            if np.isfinite(cu):
                ax.plot([cu - 14, cu - 8], [cv, cv], color="lime", lw=0.8)
                # A 3x inset of the body (40 x 40 px round the centre), top right.
                ins = ax.inset_axes([0.52, 0.66, 0.46, 0.32])
                r0, c0 = int(round(cv)) - 20, int(round(cu)) - 20
                ins.imshow(img[max(r0, 0):r0 + 40, max(c0, 0):c0 + 40], interpolation="nearest")
                ins.set_xticks([])
                ins.set_yticks([])
                for side in ins.spines.values():
                    side.set_color("lime")
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(f"seed {seed}\n{label} t={t:.2f} s", fontsize=7)
            if j == 0:
                ax.set_ylabel(cam, fontsize=8)
    fig.suptitle(f"held-out appearance '{HELD_OUT_APPEARANCE}': standard preset, scale 0.5 "
                 "(crops 150 x 230 px; green tick: the truth's body centre)", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=130)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--seeds", type=int, nargs="+", default=[27, 35])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--compare", action="store_true", help="also render 'plume' and time it")
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    timing: dict = {}
    folders = {}
    for seed in a.seeds:
        apps = [HELD_OUT_APPEARANCE] + (["plume"] if a.compare else [])
        for app in apps:
            folder = a.out / f"{app}_{seed}"
            got = render(folder, app, seed, a.seconds)
            if got:
                timing[f"{app}_{seed}"] = got
        folders[seed] = a.out / f"{HELD_OUT_APPEARANCE}_{seed}"
    contact_sheet(folders, a.out / "contact_sheet.png")
    if timing:
        (a.out / "timing.json").write_text(json.dumps(timing, indent=1))
    print(json.dumps(timing))


if __name__ == "__main__":
    main()
