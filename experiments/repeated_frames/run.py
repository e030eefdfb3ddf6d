"""Repeated pictures on the twin: recall and false flags of :mod:`fbtrack.detect.repeats`.

``--render SEED...`` first writes standard scale-0.5 twin runs with ``--repeats`` repeated frames
per camera into ``--out`` (with the oracle calibration and sync). Then, for every folder (the
rendered ones and any given), each camera's video is scanned with the detector's statistic and
rule over the frames from insertion on (what ``fbtrack detect`` sees) and over the whole video
(lights-off spell and hatch included), and compared with ``truth/sync.json``'s
``repeated_frames`` (none in folders rendered without the option). Prints one JSON line per
camera and a total; reads videos only (nothing is written into the given folders).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from fbtrack.detect import DetectParams, background_window_start
from fbtrack.detect.repeats import _side_medians, flag_repeats, scan_video


def render(out: Path, seeds: list[int], repeats: int, seconds: float) -> list[Path]:
    from fbtrack.synth.experiment import synthesize, write_oracle_inputs

    made = []
    for seed in seeds:
        p = synthesize(out / f"R{seed}", preset="standard", seconds=seconds, scale=0.5,
                       seed=seed, progress=False, overwrite=True, repeated_frames=repeats)
        write_oracle_inputs(p)
        made.append(p)
    return made


def scan_folder(folder: Path) -> list[dict]:
    sync = json.loads((folder / "truth" / "sync.json").read_text())["cameras"]
    rows = []
    for cam, v in sync.items():
        true = set(v.get("repeated_frames", []))
        ins = int(v["insertion_frame"])
        s = scan_video(folder / "videos" / f"{cam}.mp4")["change"].to_numpy(float)
        # The detector's series: the frames from insertion on, with its background window
        # before them as context (never flagged), as `fbtrack detect` measures them.
        lit = v.get("lit_first_frame")
        b0 = background_window_start(ins, int(lit) if lit is not None else None, DetectParams())
        ctx = s[b0:ins].copy()
        if len(ctx):
            ctx[0] = np.nan                     # the window's first frame has no predecessor
        series = np.r_[ctx, s[ins:]]
        post = ins + np.flatnonzero(flag_repeats(series)[len(ctx):])
        whole = np.flatnonzero(flag_repeats(s))
        before, after = _side_medians(series, 8)
        ratio = (series / np.fmin(before, after))[len(ctx):]
        real = ~np.isin(np.arange(ins, len(s)), sorted(true))
        rows.append({
            "folder": folder.name, "camera": cam, "frames_after_insertion": int(real.sum()),
            "frames": len(s) - len(true), "repeats": sorted(true),
            "found": sorted(set(post.tolist()) & true),
            "false_after_insertion": sorted(set(post.tolist()) - true),
            "false_whole_video": sorted(set(whole.tolist()) - true),
            "lowest_real_ratio": round(float(np.nanmin(ratio[real])), 3),
            "repeat_ratios": [round(float(ratio[k - ins]), 3) for k in sorted(true)],
        })
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("folders", nargs="*", type=Path)
    ap.add_argument("--render", type=int, nargs="*", default=[], metavar="SEED")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "output")
    args = ap.parse_args()
    folders = render(args.out, args.render, args.repeats, args.seconds) + list(args.folders)
    tot = {"repeats": 0, "found": 0, "false_after_insertion": 0, "false_whole_video": 0,
           "frames_after_insertion": 0, "frames": 0}
    for folder in folders:
        for row in scan_folder(folder):
            print(json.dumps(row), flush=True)
            for k in ("repeats", "found", "false_after_insertion", "false_whole_video"):
                tot[k] += len(row[k])
            tot["frames_after_insertion"] += row["frames_after_insertion"]
            tot["frames"] += row["frames"]
    print(json.dumps({"total": tot}))


if __name__ == "__main__":
    main()
