"""The ``fbtrack`` command line: thin wrappers over public functions a notebook can call.

Each subcommand imports its stage lazily (so ``fbtrack --help`` is fast) and turns
:class:`fbtrack.errors.FbtrackError` into one clear line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import fbtrack
from fbtrack.errors import FbtrackError


def _length(text: str) -> float:
    """Parse a length such as ``25mm``, ``2.5cm``, ``0.025`` (m) into metres."""
    t = text.strip().lower()
    for suffix, factor in (("mm", 1e-3), ("cm", 1e-2), ("m", 1.0)):
        if t.endswith(suffix):
            return float(t[: -len(suffix)]) * factor
    return float(t)


def _cmd_synth(a: argparse.Namespace) -> None:
    from fbtrack.synth.experiment import synthesize

    out = synthesize(a.out_dir, preset=a.preset, seconds=a.seconds, scale=a.scale, seed=a.seed,
                     trajectory=a.trajectory, progress=not a.quiet, overwrite=a.overwrite,
                     tunnel_file=a.tunnel, rig_file=a.rig, repeated_frames=a.repeated_frames,
                     air_seed=a.air_seed, appearance=a.appearance,
                     **({} if a.board_images is None else {"board_images": a.board_images}))
    print(out / "experiment.toml")


def _cmd_demo(a: argparse.Namespace) -> None:
    from fbtrack.demo import run_demo

    run_demo(a.out_dir, seconds=a.seconds, scale=a.scale, seed=a.seed, progress=not a.quiet)


def _corners(text: str, option: str) -> tuple[int, int]:
    """Inner corners ``COLSxROWS`` (e.g. ``9x6``) of a board option."""
    try:
        cols, rows = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise FbtrackError(f"{option} must be inner corners COLSxROWS, e.g. 9x6, got "
                           f"{text!r}") from None
    return cols, rows


def _cmd_calibrate(a: argparse.Namespace) -> None:
    from fbtrack.calibrate import calibrate_folder

    if a.images is not None:
        if a.out is None:
            raise FbtrackError("calibrate --images needs --out FILE.json")
        cols, rows = _corners(a.board, "--board")
        if a.survey:
            from fbtrack.calibrate.one_camera import calibrate_camera
            from fbtrack.config import BoardSpec

            if a.survey_pose is None or a.camera is None:
                raise FbtrackError("calibrate --survey needs --survey-pose POSE.toml and "
                                   "--camera NAME")
            board = BoardSpec(cols + 1, rows + 1, _length(a.square))
            sc, sr = _corners(a.survey_board or a.board, "--survey-board")
            survey_board = BoardSpec(sc + 1, sr + 1, _length(a.survey_square or a.square))
            print(calibrate_camera(a.images, a.survey, a.survey_pose, a.camera, a.out, board,
                                   survey_board, fps=a.fps, progress=not a.quiet))
            return
        print(calibrate_folder(a.images, pattern=(cols, rows), square=_length(a.square),
                               out=a.out))
    elif a.experiment is not None:
        print(_stage(a, "calibrate"))
    else:
        raise FbtrackError("calibrate needs an EXPERIMENT file or --images DIR")


def _stage(a: argparse.Namespace, stage: str, **options) -> object:
    """Run one stage of an experiment through the pipeline's runner (lock, upstream check,
    manifest: docs/campaigns.md); returns what the stage returned (its output path)."""
    from fbtrack.pipeline import run_stage
    from fbtrack.stages import StageOptions

    return run_stage(a.experiment, stage, options=StageOptions(**options),
                     progress=not a.quiet).result


def _cmd_sync(a: argparse.Namespace) -> None:
    print(_stage(a, "sync"))


def _cmd_detect(a: argparse.Namespace) -> None:
    print(_stage(a, "detect", backend=a.backend))


def _cmd_fit(a: argparse.Namespace) -> None:
    from fbtrack.errors import InputError
    from fbtrack.pipeline import run_fit_together
    from fbtrack.stages import StageOptions

    if len(a.experiment) > 1:
        if (a.detections is not None or a.calibration is not None or a.out is not None
                or a.tunnel is not None):
            raise InputError("a campaign (several experiments) reads each experiment's own "
                             "results and writes into them: --detections, --calibration, "
                             "--tunnel and --out are for one experiment")
        for outcome in run_fit_together(a.experiment, options=StageOptions(
                model=a.model, mcmc=not a.no_mcmc), progress=not a.quiet):
            print(outcome.result)
        return
    overrides = {}
    if a.gravity is not None:
        try:
            gv = tuple(float(x) for x in a.gravity.split(","))
        except ValueError:
            gv = ()
        if len(gv) != 3:
            raise InputError(f"--gravity needs three numbers X,Y,Z, got {a.gravity!r}")
        overrides["gravity"] = gv
    if a.time_unit is not None:
        overrides["time_unit"] = a.time_unit
    if a.duplicates is not None:
        overrides["duplicates"] = a.duplicates
    if a.experiment and a.detections is None and a.calibration is None and a.out is None \
            and a.tunnel is None:
        # An experiment's own fit: through the runner, so its outputs are committed as a set.
        from fbtrack.pipeline import run_stage

        path = run_stage(a.experiment[0], "fit", options=StageOptions(
            model=a.model, mcmc=not a.no_mcmc, fit_overrides=tuple(sorted(overrides.items()))),
            progress=not a.quiet).result
    else:
        from fbtrack.estimate import fit_experiment

        path = fit_experiment(a.experiment[0] if a.experiment else None,
                              detections=a.detections, calibration=a.calibration,
                              model=a.model, mcmc=not a.no_mcmc, out_dir=a.out,
                              progress=not a.quiet, tunnel=a.tunnel, **overrides)
    _print_fit_summary(path.parent / "fit_summary.json")
    print(path)


def _fit_models() -> dict[str, str]:
    """The estimator's registered motion models (fbtrack.estimate.models: one module per model,
    named after it) and the first line of each module's docstring, read without importing them
    (the registry imports jax; the parser must stay quick). ``fit`` checks the name again against
    the registry itself."""
    import ast

    import fbtrack

    folder = Path(fbtrack.__file__).parent / "estimate" / "models"
    out = {}
    for path in sorted(folder.glob("*.py")):
        if path.stem.startswith("_"):
            continue
        doc = ast.get_docstring(ast.parse(path.read_text())) or ""
        first = doc.split("\n\n")[0].replace("\n", " ")
        out[path.stem] = first.split(": ", 1)[-1].rstrip(".")
    default = "drag"
    return dict(sorted(out.items(), key=lambda kv: (kv[0] != default, kv[0])))


def _print_fit_summary(summary: Path) -> None:
    """The fit's physical globals (g of the ballistic model, the air mapping) and which noise
    scales were estimated or assumed, on stderr (stdout keeps the one path)."""
    import json

    if not summary.is_file():
        return
    data = json.loads(summary.read_text())
    for name, row in data.get("globals", {}).items():
        if "median" in row or "sd" in row:
            mid = row.get("median", row.get("map"))
            lo, hi = row.get("q025"), row.get("q975")
            band = f" (95 % {lo:.4g} .. {hi:.4g})" if lo is not None and hi is not None else \
                f" +- {row['sd']:.3g} (1 sd)"
            print(f"fbtrack fit: {name} = {mid:.5g}{band}", file=sys.stderr)
    grav = data.get("gravity")
    if grav is not None:
        print(f"fbtrack fit: gravity along {grav}", file=sys.stderr)
    assumed = data.get("noise_assumed", [])
    if assumed:
        print("fbtrack fit: noise scales assumed, not estimated (the data cannot determine "
              "them): " + ", ".join(assumed), file=sys.stderr)
    for note in data.get("notes", []):
        if str(note).startswith("camera "):    # a camera whose detections disagree
            print(f"fbtrack fit: WARNING {note}", file=sys.stderr)


def _cmd_report(a: argparse.Namespace) -> None:
    from fbtrack.report_fit import is_fit_folder, make_fit_report

    if is_fit_folder(a.experiment):  # a fit of any rig, without an experiment file
        print(make_fit_report(a.experiment))
        return
    print(_stage(a, "report"))


def _cmd_compare(a: argparse.Namespace) -> None:
    from fbtrack.compare import SearchSettings, compare_experiment_model

    res = compare_experiment_model(a.fitted, a.model, out_dir=a.out, offset=a.offset,
                                   fit_offset=a.fit_offset, stride=a.stride, data=a.data,
                                   search=SearchSettings(n_orientations=a.orientations),
                                   pixel_sd=a.pixel_sd)
    print(res.summary.read_text().rstrip())
    if res.verdict is not None:
        print(res.verdict)
    print(res.summary)


def _cmd_run(a: argparse.Namespace) -> None:
    from fbtrack.pipeline import run_experiment

    def say(outcome) -> None:
        print(f"fbtrack run: {outcome.line()}", file=sys.stderr)

    outcomes = run_experiment(a.experiment, progress=not a.quiet, force=a.force,
                              until=a.until, on_stage=say)
    print(outcomes[-1].result)


def _cmd_batch(a: argparse.Namespace) -> int:
    from fbtrack.campaign import Campaign

    campaign = Campaign.load(a.campaign)
    summary = campaign.run(scheduler=a.scheduler, n_workers=a.workers,
                           threads_per_worker=a.threads, progress=not a.quiet,
                           dry_run=a.dry_run)
    if summary is None:   # --dry-run: the plan was printed
        return 0
    for path in summary.tables:
        print(path)
    return 1 if summary.failed else 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (exposed for the docs and the tests)."""
    p = argparse.ArgumentParser(prog="fbtrack", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"fbtrack {fbtrack.__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("synth", help="render a synthetic twin experiment with ground truth")
    s.add_argument("out_dir", type=Path)
    s.add_argument("--preset", default="standard",
                   help="easy, standard, hard or reference (a non-burning sphere)")
    s.add_argument("--seconds", type=float, default=20.0, help="flight duration after insertion")
    s.add_argument("--scale", type=float, default=1.0, help="image scale (0.5 = half resolution)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--trajectory", type=Path, default=None,
                   help="CSV (time, x, y, z) of a 3D path to render instead of simulating one")
    s.add_argument("--tunnel", type=Path, default=None, help="tunnel description (TOML)")
    s.add_argument("--rig", type=Path, default=None, help="camera-rig description (TOML)")
    s.add_argument("--air-seed", type=int, default=None, metavar="S",
                   help="seed of the tunnel's true air mapping (default: the run's seed); runs "
                   "with one air seed are one campaign day (fbtrack fit BRAND REF)")
    s.add_argument("--repeated-frames", type=int, default=None, metavar="N",
                   help="per camera, N frames after insertion whose picture the recorder repeats "
                        "(re-encoded, regular timestamps; default: the preset's, 0)")
    s.add_argument("--appearance", default="twin", metavar="NAME",
                   help="how the burning brand looks: twin (default), splat, splat-cylinder, "
                        "plume, soot, ribbon, quill, lifted, tuft, plate (these have been seen "
                        "by the detector), twig (held out: never run through the detector or "
                        "the fit) or FLAME/BODY (e.g. splat/bark; the ribbon, quill, lifted, "
                        "tuft, plate and twig flames each draw their own body only)")
    s.add_argument("--board-images", type=int, default=None, metavar="N",
                   help="hand-held board photos per camera for the intrinsics (default: the "
                        "twin's, fbtrack.synth.experiment.N_BOARD_IMAGES; fewer render faster "
                        "and calibrate worse)")
    s.add_argument("--overwrite", action="store_true", help="replace an existing OUT_DIR")
    s.set_defaults(func=_cmd_synth)

    d = sub.add_parser("demo", help="render a short scene and run the whole pipeline on it")
    d.add_argument("out_dir", type=Path, nargs="?", default=Path("fbtrack-demo"))
    d.add_argument("--seconds", type=float, default=20.0)
    d.add_argument("--scale", type=float, default=0.5)
    d.add_argument("--seed", type=int, default=1)
    d.set_defaults(func=_cmd_demo)

    c = sub.add_parser("calibrate", help="intrinsics and extrinsics from chequerboard images")
    c.add_argument("experiment", type=Path, nargs="?", default=None)
    c.add_argument("--images", type=Path, default=None, help="calibrate one camera from a folder")
    c.add_argument("--board", default="9x6", help="inner corners, columns x rows (with --images)")
    c.add_argument("--square", default="25mm", help="square size, e.g. 25mm (with --images)")
    c.add_argument("--out", type=Path, default=None, help="output JSON (with --images)")
    c.add_argument("--survey", type=Path, action="append", default=[], metavar="PHOTO",
                   help="with --images: a photo of the surveyed board (repeat for several); "
                        "writes a calibration file of one camera, intrinsics and pose")
    c.add_argument("--survey-pose", type=Path, default=None, metavar="POSE.toml",
                   help="the surveyed board's pose: rvec (rad), t (m), sd_rot, sd_t")
    c.add_argument("--survey-board", default=None,
                   help="the surveyed board's inner corners (default --board)")
    c.add_argument("--survey-square", default=None,
                   help="the surveyed board's square size (default --square)")
    c.add_argument("--camera", default=None, help="the camera's name (with --survey)")
    c.add_argument("--fps", type=float, default=30.0, help="the camera's frame rate (with "
                   "--survey)")
    c.set_defaults(func=_cmd_calibrate)

    y = sub.add_parser("sync", help="synchronise the cameras on the lights-off event")
    y.add_argument("experiment", type=Path)
    y.set_defaults(func=_cmd_sync)

    t = sub.add_parser("detect", help="2D detections and combustion phase per camera and frame")
    t.add_argument("experiment", type=Path)
    t.add_argument("--backend", default="opencv", choices=["opencv", "kornia"])
    t.set_defaults(func=_cmd_detect)

    f = sub.add_parser("fit", help="3D path, velocities and terminal velocity with uncertainty",
                       description="Fit one experiment, or several of one campaign together "
                       "(the tunnel's air mapping shared; experiments with a [reference] table "
                       "are reference runs of known v_T, docs/estimation.md).")
    f.add_argument("experiment", type=Path, nargs="*", default=[],
                   help="experiment file(s) or folder(s); two or more: one campaign")
    f.add_argument("--detections", type=Path, default=None,
                   help="a detections table (CSV/Parquet) instead of the experiment's")
    f.add_argument("--calibration", type=Path, nargs="+", default=None,
                   help="a calibration JSON, or one per camera (merged)")
    models = _fit_models()
    f.add_argument("--model", default=None, choices=list(models),
                   help="the motion model (default: the experiment's [estimate] model, else "
                        "drag): " + "; ".join(f"{n}: {d}" for n, d in models.items()))
    f.add_argument("--tunnel", type=Path, default=None,
                   help="without an experiment file: a tunnel description (TOML); default none "
                        "(any rig: no walls, no air mapping)")
    f.add_argument("--gravity", default=None, metavar="X,Y,Z",
                   help="direction gravity pulls in the calibration's frame (default 0,0,-1: "
                        "the frame's -z; [estimate] gravity)")
    f.add_argument("--time-unit", default=None, choices=["s", "ms", "us", "frames"],
                   help="unit of the detections' time column (default s; frames: frame / fps)")
    f.add_argument("--duplicates", default=None, choices=["error", "quality", "nearest"],
                   help="several candidates of one camera and frame: an error (default), the "
                        "highest quality, or the one nearest the camera's track")
    f.add_argument("--no-mcmc", action="store_true", help="Laplace intervals only (faster)")
    f.add_argument("--out", type=Path, default=None, help="output folder (default: results/)")
    f.set_defaults(func=_cmd_fit)

    r = sub.add_parser("report", help="tables and figures of a fitted experiment")
    r.add_argument("experiment", type=Path,
                   help="experiment file or folder, or a fit's results folder (fbtrack fit "
                        "--detections ... --out DIR: any rig, no experiment file)")
    r.set_defaults(func=_cmd_report)

    m = sub.add_parser("compare", help="score a flight model (fbtrack's 3-DOF or 6-DOF "
                                       "fitted to the flight, or a trajectory file) against "
                                       "the fitted flight and its intervals")
    m.add_argument("fitted", type=Path, help="experiment file or a trajectory table")
    m.add_argument("--model", required=True,
                   help="'3dof' or '6dof': fit fbtrack's 3-DOF point mass or 6-DOF slab to "
                        "the flight (needs the experiment file), simulate it, say whether it "
                        "agrees; or the model's trajectory: CSV/Parquet with time and x, y, z, "
                        "vx, vy, vz, speed or v_T (SI, tunnel frame)")
    m.add_argument("--data", choices=("auto", "pixels", "path"), default="auto",
                   help="6dof: what the slab is fitted to. 'pixels': the 2D detections "
                        "(results/detections.csv) through the cameras of "
                        "results/calibration.json, each with the detector's u_sd, v_sd; "
                        "'path': the estimator's smoothed results/trajectory.csv (another "
                        "lab's trajectory without detections; the smoother removes most of "
                        "the flutter that sets the moment cm1); 'auto': pixels where both "
                        "files exist, else the path with a warning naming the missing one. "
                        "Either way the starts search the orientation (uniform over SO(3) x "
                        "spin axes) over a growing horizon (the first 15, 30, 50, 75 percent "
                        "of the flight, then all of it); transport_fit_6dof.json reports the "
                        "data, the search and its kept starts. 3dof always fits the path")
    m.add_argument("--orientations", type=int, default=12,
                   help="6dof: starting orientations of the search (times 3 spin axes)")
    m.add_argument("--pixel-sd", type=float, default=1.0,
                   help="6dof on pixels: the detections' sd (px) where the table states no "
                        "u_sd, v_sd")
    m.add_argument("--stride", type=int, default=1,
                   help="3dof/6dof: fit every N-th frame (the path: about the smoother's "
                        "correlation time, its intervals are marginal; pixels: every N-th "
                        "detection time)")
    m.add_argument("--offset", type=float, default=0.0,
                   help="seconds added to the model's time (default 0: t = 0 at insertion)")
    m.add_argument("--fit-offset", action="store_true",
                   help="find the time offset (within +-2 s of --offset) that fits best")
    m.add_argument("--out", type=Path, default=None, help="output folder (default: results/)")
    m.set_defaults(func=_cmd_compare)

    a = sub.add_parser("run", help="calibrate, sync, detect, fit and report in one go",
                       description="Run every stage in order, skipping each one whose "
                       "outputs are up to date (their manifest matches the content of every "
                       "input and setting the stage reads; docs/campaigns.md).")
    a.add_argument("experiment", type=Path)
    a.add_argument("--force", action="store_true", help="re-run every stage")
    a.add_argument("--until", default=None, choices=["calibrate", "sync", "detect", "fit",
                                                     "report"],
                   help="stop after this stage")
    a.set_defaults(func=_cmd_run)

    b = sub.add_parser("batch", help="run a campaign's experiments on Dask",
                       description="Run every stage of every experiment of a campaign file on "
                       "dask.distributed (a local cluster, or --scheduler), each stage once "
                       "per change of what it reads; a day's runs fitted together; then the "
                       "campaign table (docs/campaigns.md). Exit code 1 if an experiment "
                       "failed (the others are finished).")
    b.add_argument("campaign", type=Path, help="the campaign file (TOML)")
    b.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="an existing Dask scheduler, e.g. tcp://10.0.0.5:8786 (default: a "
                        "local cluster sized to this machine)")
    b.add_argument("--workers", type=int, default=None, metavar="N",
                   help="local cluster: worker processes (default: the campaign file's "
                        "[dask] n_workers, else sized to the machine)")
    b.add_argument("--threads", type=int, default=None, metavar="N",
                   help="local cluster: threads (tasks at once) per worker (default 1)")
    b.add_argument("--dry-run", action="store_true",
                   help="print what would run (stages out of date and why) and stop")
    b.set_defaults(func=_cmd_batch)

    for sp in (s, d, c, y, t, f, r, a, b):
        sp.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``fbtrack`` command; returns the exit code."""
    args = build_parser().parse_args(argv)
    try:
        code = args.func(args)   # a command may return an exit code (batch: 1 if a run failed)
    except FbtrackError as exc:
        print(f"fbtrack: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("fbtrack: interrupted; finished chunks are kept, rerun to resume", file=sys.stderr)
        return 130
    return code if isinstance(code, int) else 0


if __name__ == "__main__":
    sys.exit(main())
