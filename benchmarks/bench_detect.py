"""Detection throughput against decode-only throughput of the same file, in the same run.

Usage::

    python benchmarks/bench_detect.py [VIDEO] [--frames N] [--backend opencv|kornia]

Without VIDEO a full-resolution (2688 x 1520) H.264 scene is made (a moving bright slab with
embers and flicker, front camera of the built-in rig). For 1 and 2 decoder threads it measures
decode-only frames/s (PyAV, Y plane, as the detector reads it) and detection frames/s (decode +
the tracker), best of 3, and prints one JSON object: fps, the ratio ``detect_cost`` =
decode_fps / detect_fps - 1 (target <= 0.25), and the peak memory (tracemalloc peak of Python
allocations and the process's max RSS).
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

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests" / "detect"))


def make_video(path: Path, n: int) -> Path:
    from detect_scenes import make_scene, write_video

    scene = make_scene("front", n_frames=n, seed=0, scale=1.0, pre_frames=1)
    return write_video(scene.frames, path)


def decode_only(path: Path, threads: int, n: int) -> float:
    from fbtrack.detect.backends import video_frames

    t = time.perf_counter()
    k = 0
    for _ in video_frames(path, 0, n, threads):
        k += 1
    return k / (time.perf_counter() - t)


def detect(path: Path, threads: int, n: int, backend: str) -> float:
    from fbtrack.detect import DetectParams, detect_camera
    from fbtrack.models import load_rig, load_sample, load_tunnel

    s = load_sample(sample_id="01")
    params = DetectParams(threads=threads, chunk_frames=10**6)
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        rows = detect_camera(path, load_rig()["front"], load_tunnel(),
                             (s.size, min(s.face_areas), max(s.face_areas)), params, 1, tmp,
                             backend=backend, progress=False, n_frames=n)
        dt = time.perf_counter() - t
    assert np.isfinite(rows["u"]).sum() > 0.5 * len(rows), "the benchmark scene was not tracked"
    return len(rows) / dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("video", nargs="?", type=Path)
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--backend", default="opencv")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        video = a.video or make_video(Path(tmp) / "bench.mp4", a.frames)
        from fbtrack.detect import probe_video

        meta = probe_video(video)
        n = min(a.frames, meta.n_frames)
        out: dict = {"video": str(a.video or "synthetic front scene"), "size": meta.size,
                     "frames": n, "backend": a.backend}
        tracemalloc.start()
        for threads in (1, 2):
            dec = max(decode_only(video, threads, n) for _ in range(3))
            det = max(detect(video, threads, n, a.backend) for _ in range(3))
            out[f"threads_{threads}"] = {"decode_fps": round(dec, 1), "detect_fps": round(det, 1),
                                         "detect_cost": round(dec / det - 1.0, 3)}
        out["peak_python_MiB"] = round(tracemalloc.get_traced_memory()[1] / 2**20, 1)
        out["max_rss_MiB"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
