"""Benchmark of the twin's renderer: frames per second and peak memory per camera and scale.

Renders a short simulated flight (standard preset) for each camera at each scale and prints one
JSON document: per (scale, camera) the scene-tracing time, the render rate (frames/s, wall clock
and per CPU-second: the machine may be shared), the peak Python/numpy memory (tracemalloc) and
the process's peak resident set size; plus, per scale, the estimated wall time of a
``fbtrack synth --seconds 20`` run (25 s of video across the three cameras).

Usage: ``python benchmarks/bench_render.py [--seconds 4] [--scales 0.5 1.0]``
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=4.0, help="flight seconds rendered")
    parser.add_argument("--pre", type=float, default=1.0, help="seconds before insertion")
    parser.add_argument("--scales", type=float, nargs="+", default=[0.5, 1.0])
    parser.add_argument("--cameras", nargs="+", default=["front", "left", "top"])
    parser.add_argument("--preset", default="standard")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    from fbtrack.models import load_rig, load_sample, load_tunnel
    from fbtrack.synth.physics import simulate_flight
    from fbtrack.synth.presets import preset_settings
    from fbtrack.synth.render import (
        CameraTiming,
        SceneEvents,
        appearance_for_preset,
        render_camera,
    )
    from fbtrack.synth.scene import build_scene

    tunnel = load_tunnel()
    sample = None if args.preset == "reference" else load_sample()
    flight = simulate_flight(tunnel, sample, preset_settings(args.preset, args.seconds),
                             seed=args.seed)
    appearance = appearance_for_preset(args.preset)
    events = SceneEvents(lights_off=(-0.9, -0.6), hatch_open=(-0.4, 0.0))
    fps = 30.0
    n_frames = int(round((args.seconds + args.pre) * fps))
    timing = CameraTiming(start_time=-args.pre, n_frames=n_frames, fps=fps)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for scale in args.scales:
            rig = load_rig().scaled(scale)
            for name in args.cameras:
                cam = rig[name]
                t0, c0 = time.perf_counter(), time.process_time()
                scene = build_scene(tunnel, cam, seed=args.seed)
                t1, c1 = time.perf_counter(), time.process_time()
                render_camera(flight, tunnel, cam, timing, events, Path(tmp) / f"{name}.mp4",
                              appearance, seed=args.seed, progress=False, scene=scene)
                t2, c2 = time.perf_counter(), time.process_time()
                size = (Path(tmp) / f"{name}.mp4").stat().st_size
                del scene
                # Memory in a separate, short pass: tracemalloc slows every allocation, and the
                # render streams (its peak does not grow with the number of frames).
                tracemalloc.start()
                scene = build_scene(tunnel, cam, seed=args.seed)
                short = CameraTiming(start_time=0.0, n_frames=min(n_frames, 15), fps=fps)
                render_camera(flight, tunnel, cam, short, events, Path(tmp) / "mem.mp4",
                              appearance, seed=args.seed, progress=False, scene=scene)
                _, peak = tracemalloc.get_traced_memory()
                tracemalloc.stop()
                results.append({
                    "scale": scale, "camera": name, "image_size": list(cam.image_size),
                    "frames": n_frames,
                    "scene_s": round(t1 - t0, 3), "scene_cpu_s": round(c1 - c0, 3),
                    "render_fps": round(n_frames / (t2 - t1), 2),
                    "render_fps_per_cpu_s": round(n_frames / max(c2 - c1, 1e-9), 2),
                    "tracemalloc_peak_mb": round(peak / 2**20, 1),
                    "video_mb_per_s": round(size / 2**20 / (n_frames / fps), 2),
                })
                del scene
    maxrss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    estimate = {}
    for scale in args.scales:
        rows = [r for r in results if r["scale"] == scale]
        # A 20 s flight plus ~5 s before insertion, three cameras, at the measured rates.
        estimate[str(scale)] = round(sum(r["scene_s"] + 750 / r["render_fps"] for r in rows)
                                     * 3 / len(rows), 1)
    out = {
        "benchmark": "render",
        "preset": args.preset,
        "seconds_rendered": args.seconds + args.pre,
        "results": results,
        "peak_rss_mb": round(maxrss_mb, 1),
        "estimated_synth_20s_wall_s": estimate,
        "python": sys.version.split()[0],
    }
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
