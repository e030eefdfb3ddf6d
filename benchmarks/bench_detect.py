"""Detection throughput against decode-only throughput of the same files, in the same run.

Usage::

    python benchmarks/bench_detect.py --experiment FOLDER [--oracle] [--cores 2 1] [--threads 1 2]
    python benchmarks/bench_detect.py [VIDEO] [--frames N] [--backend opencv|kornia]

``--experiment``: the whole :func:`fbtrack.detect.detect_experiment` (three cameras, the top
view guided by the side views, the cross-view re-acquisition, phase features, the tables
written) on an experiment folder that has ``results/sync.json`` and a calibration (``--oracle``
writes both from a twin folder's ``truth/``, as the detector's own measurements do), next to
decoding the same frames of the same files (the frames the detector reads: from the background
window before insertion to the end, with the same reader) without processing them. For each
number of CPU cores the process may use (``--cores``, by affinity) and decoder thread count
(``--threads``) it prints the wall times (each the best of ``--repeat``, default 3, for
decoding and detection alike), frames/s, the ratio ``detect_cost`` =
detect_s / decode_s - 1 (target <= 0.25) and ``realtime`` = experiment duration / detect_s (>= 1:
real time). Then one more detection under ``tracemalloc`` gives the peak of Python allocations
(``peak_python_MiB``); ``max_rss_MiB`` is the process's peak resident memory.

Without ``--experiment``: one camera (``detect_camera``) on VIDEO, or on a made full-resolution
H.264 scene (a moving bright slab with embers and flicker), best of 3.

One JSON object on stdout. Timings depend on what else runs on the machine: the ratio is
measured in the same run so that both sides see the same load (pause every other busy
process: a background job under ``nice`` still takes a share of two cores). The target is for
a 100 s experiment (``fbtrack synth L100 --seconds 100 --seed 601``, see ``benchmarks/README.md``);
on a 12 s run the fixed costs (about 1.2 s) weigh eight times as much.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import sys
import tempfile
import time
import tracemalloc
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests" / "detect"))


# -- one camera ---------------------------------------------------------------------------------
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


def detect_clip(path: Path, threads: int, n: int, backend: str) -> float:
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


def clip_benchmark(a: argparse.Namespace) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        video = a.video or make_video(Path(tmp) / "bench.mp4", a.frames)
        from fbtrack.detect import probe_video

        meta = probe_video(video)
        n = min(a.frames, meta.n_frames)
        out: dict = {"mode": "one camera", "video": str(a.video or "synthetic front scene"),
                     "size": meta.size, "frames": n, "backend": a.backend}
        for threads in a.threads:
            dec = max(decode_only(video, threads, n) for _ in range(3))
            det = max(detect_clip(video, threads, n, a.backend) for _ in range(3))
            out[f"threads_{threads}"] = {"decode_fps": round(dec, 1), "detect_fps": round(det, 1),
                                         "detect_cost": round(dec / det - 1.0, 3)}
        tracemalloc.start()
        detect_clip(video, a.threads[-1], n, a.backend)
        out["peak_python_MiB"] = round(tracemalloc.get_traced_memory()[1] / 2**20, 1)
        tracemalloc.stop()
    return out


# -- the whole experiment -----------------------------------------------------------------------
def experiment_frames(folder: Path) -> tuple[dict, float]:
    """Per camera (video, first frame the detector reads, frame count) and the duration (s)
    after insertion of the longest camera."""
    from fbtrack.config import load_experiment
    from fbtrack.detect import DetectParams, background_window_start, probe_video

    exp = load_experiment(folder / "experiment.toml")
    params = DetectParams.from_dict(exp.section("detect"), exp.path)
    sync = json.loads((exp.results_dir / "sync.json").read_text())
    out, duration = {}, 0.0
    for cam, video in exp.videos.items():
        s = sync["cameras"][cam]
        meta = probe_video(video)
        ins = int(s["insertion_frame"])
        lit = s.get("lit_first")
        # The frames the detector reads: its background window, else from the one before
        # the insertion (the tracker's first previous frame).
        b0 = background_window_start(ins, int(lit) if lit is not None else None, params)
        out[cam] = (Path(video), b0 if b0 < ins else max(ins - 1, 0), meta)
        duration = max(duration, float(meta.pts[-1] - meta.pts[ins]) + 1.0 / (meta.fps or 30))
    return out, duration


def decode_experiment(frames: dict, threads: int) -> tuple[float, int]:
    from fbtrack.detect.backends import video_frames

    t = time.perf_counter()
    n = 0
    for video, b0, meta in frames.values():
        for fr in video_frames(video, b0, None, threads, pts=meta.pts):
            fr.luma[::64, ::64].sum()           # touch the plane, as the detector does
            n += 1
    return time.perf_counter() - t, n


def detect_once(folder: Path, threads: int, backend: str) -> float:
    from fbtrack.detect import detect_experiment

    shutil.rmtree(folder / "results" / ".detect_chunks", ignore_errors=True)
    t = time.perf_counter()
    detect_experiment(folder / "experiment.toml", backend=backend, progress=False,
                      settings={"threads": threads})
    return time.perf_counter() - t


def pin(cores: set[int]) -> None:
    """Restrict every thread of this process (OpenCV's pool included) to ``cores``; threads
    started later (the decoder's) inherit it."""
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setaffinity(int(tid), cores)
        except OSError:
            pass                    # a thread that has just ended


def experiment_benchmark(a: argparse.Namespace) -> dict:
    folder = Path(a.experiment)
    if a.oracle:
        from fbtrack.synth.experiment import write_oracle_inputs

        write_oracle_inputs(folder)
    frames, duration = experiment_frames(folder)
    out: dict = {"mode": "experiment", "experiment": str(folder), "backend": a.backend,
                 "size": frames[next(iter(frames))][2].size, "cameras": len(frames),
                 "duration_s": round(duration, 2)}
    all_cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    for cores in a.cores:
        if all_cores:
            pin(set(all_cores[:cores]))
        for threads in a.threads:
            dec = [decode_experiment(frames, threads) for _ in range(a.repeat)]
            dec_s, n = min(d[0] for d in dec), dec[0][1]
            det_s = min(detect_once(folder, threads, a.backend) for _ in range(a.repeat))
            out[f"cores_{cores}_threads_{threads}"] = {
                "frames": n, "decode_s": round(dec_s, 2), "decode_fps": round(n / dec_s, 1),
                "detect_s": round(det_s, 2), "detect_fps": round(n / det_s, 1),
                "detect_cost": round(det_s / dec_s - 1.0, 3),
                "realtime": round(duration / det_s, 2)}
    if all_cores:
        pin(set(all_cores))
    if a.memory:
        tracemalloc.start()
        detect_once(folder, a.threads[-1], a.backend)
        out["peak_python_MiB"] = round(tracemalloc.get_traced_memory()[1] / 2**20, 1)
        tracemalloc.stop()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("video", nargs="?", type=Path)
    ap.add_argument("--experiment", type=Path, help="an experiment folder (whole pipeline)")
    ap.add_argument("--oracle", action="store_true",
                    help="write calibration and sync from the twin's truth/ first")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2],
                    help="decoder threads (FFmpeg), both sides")
    ap.add_argument("--cores", type=int, nargs="+", default=[2, 1],
                    help="CPU cores the run may use (experiment mode; Linux affinity)")
    ap.add_argument("--repeat", type=int, default=3,
                    help="best of N for decoding and for detection alike (experiment mode): on "
                    "a shared machine noise only adds time, and one run apart from the other "
                    "can land 20 %% either way")
    ap.add_argument("--no-memory", dest="memory", action="store_false",
                    help="skip the tracemalloc run (experiment mode)")
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--backend", default="opencv")
    a = ap.parse_args()
    warnings.filterwarnings("ignore")
    out = experiment_benchmark(a) if a.experiment else clip_benchmark(a)
    out["max_rss_MiB"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
