"""The pipeline's stages: what each reads, its fingerprint, and whether it is up to date.

A stage is up to date when its manifest (:mod:`fbtrack.io.manifest`) records the fingerprint of
what the stage would read now, and its outputs still hash as recorded. The fingerprint covers

* every input file the stage reads, found from the resolved experiment file (videos, board and
  survey photos, the model files of tunnel, rig and sample, the fan and environment logs, the
  truth table the report compares with), each by the SHA-256 of its content;
* the outputs of the stages upstream, by content too, so that a stage re-run whose outputs come
  out identical does not re-run what follows;
* the stage's settings (its tables of the experiment file and the options of the command, e.g.
  ``fit --model``), as written there: a key added with its default value counts as an edit;
* fbtrack's version.

File times play no part: touching a file re-runs nothing, and an edit that keeps the time stamp
is still seen. :data:`STAGES` is the table the runner (:mod:`fbtrack.pipeline`) and the campaign
scheduler (:mod:`fbtrack.batch`) read; a stage's implementation can be swapped for another
(``dataclasses.replace(STAGES["detect"], run=...)``), e.g. another lab's tracker.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fbtrack.config import Experiment, load_experiment
from fbtrack.errors import FbtrackError
from fbtrack.io.atomic import is_temporary
from fbtrack.io.manifest import Manifest, digest, file_sha256, output_problems, read_manifest
from fbtrack.models import builtin_model, read_toml
from fbtrack.results_layout import STAGE_NAMES, ResultsLayout

__all__ = ["STAGES", "STAGE_NAMES", "StageOptions", "StageSpec", "StageStatus", "Fingerprint",
           "ExperimentState", "fingerprint", "group_fingerprint", "stage_status",
           "recorded_options", "stage_outputs", "version"]


def version() -> str:
    """fbtrack's version (part of every fingerprint)."""
    import fbtrack

    return str(getattr(fbtrack, "__version__", "0"))


@dataclass(frozen=True)
class StageOptions:
    """Options of a stage's command that change its result (part of its settings):
    ``backend`` of detect, ``model`` (None: the experiment's ``[estimate] model``, else drag)
    and ``mcmc`` of fit and ``fit_overrides`` (``FitSettings`` fields set on the command line,
    e.g. ``gravity``)."""

    backend: str = "opencv"
    model: str | None = None
    mcmc: bool = True
    fit_overrides: tuple[tuple[str, Any], ...] = ()

    def settings_of(self, stage: str) -> dict[str, Any]:
        if stage == "detect":
            return {"backend": self.backend}
        if stage == "fit":
            return {"model": self.model, "mcmc": self.mcmc,
                    "overrides": [list(kv) for kv in self.fit_overrides]}
        return {}


class ExperimentState:
    """One experiment as the stages see it: the loaded :class:`Experiment`, its file as parsed
    (``data``, for the tables and paths kept as written) and its results layout."""

    def __init__(self, experiment: str | Path | Experiment) -> None:
        self.exp = experiment if isinstance(experiment, Experiment) else \
            load_experiment(experiment)
        self.data: dict[str, Any] = read_toml(self.exp.path)
        self.layout = ResultsLayout(self.exp.results_dir)

    @property
    def name(self) -> str:
        return self.exp.name

    def label(self, path: Path) -> str:
        """A file's name in manifests: relative to the experiment folder where inside it."""
        try:
            return Path(path).resolve().relative_to(self.exp.folder).as_posix()
        except ValueError:
            return Path(path).resolve().as_posix()

    def table(self, name: str) -> dict[str, Any]:
        value = self.data.get(name, {})
        return dict(value) if isinstance(value, dict) else {}

    def model_file(self, kind: str) -> Path | None:
        """The tunnel / rig / sample file the experiment resolves to (the built-in one where
        ``[models]`` names none; None for no sample)."""
        models = self.table("models")
        if kind in models and isinstance(models[kind], str):
            p = Path(models[kind])
            return p if p.is_absolute() else (self.exp.folder / p).resolve()
        if kind == "tunnel":
            return Path(self.exp.tunnel.source) if self.exp.tunnel.source else \
                builtin_model("tunnels/csiro_vwt.toml")
        if kind == "rig":
            return Path(self.exp.rig.source) if self.exp.rig.source else \
                builtin_model("rigs/csiro_vwt_rig.toml")
        return None

    def truth_table(self) -> Path | None:
        """The truth table the report compares with, if any (a twin's ``truth/frames.csv``)."""
        for d in (self.exp.truth_dir, self.exp.folder / "truth"):
            if d is not None and (d / "frames.csv").is_file():
                return d / "frames.csv"
        return None


#: label -> (role, path or None)
Inputs = dict[str, tuple[str, Path | None]]


def _files(state: ExperimentState, role: str, paths: list[Path | None]) -> Inputs:
    return {state.label(p): (role, p) for p in paths if p is not None}


def _videos(s: ExperimentState) -> Inputs:
    out: Inputs = {}
    for cam, p in s.exp.videos.items():
        out |= _files(s, f"video {cam}", [p])
    return out


def _calibrate_inputs(s: ExperimentState) -> Inputs:
    out: Inputs = {}
    for cam, photos in s.exp.board_images.items():
        out |= _files(s, f"board photo {cam}", list(photos))
    for cam, photos in s.exp.survey_photos.items():
        out |= _files(s, f"survey photo {cam}", list(photos))
    out |= _files(s, "rig model", [s.model_file("rig")])
    return out | _videos(s)   # the videos' image size scales the calibration


def _sync_inputs(s: ExperimentState) -> Inputs:
    return _videos(s)


def _detect_inputs(s: ExperimentState) -> Inputs:
    return _videos(s) | _files(s, "tunnel model", [s.model_file("tunnel")]) | _files(
        s, "rig model", [s.model_file("rig")]) | _files(s, "sample model",
                                                        [s.model_file("sample")])


def _fit_inputs(s: ExperimentState) -> Inputs:
    return _files(s, "tunnel model", [s.model_file("tunnel")]) | _files(
        s, "fan log", [s.exp.fan_log]) | _files(s, "environment log", [s.exp.environment_log])


def _report_inputs(s: ExperimentState) -> Inputs:
    return _files(s, "tunnel model", [s.model_file("tunnel")]) | _files(
        s, "sample model", [s.model_file("sample")]) | _files(
        s, "fan log", [s.exp.fan_log]) | _files(s, "truth", [s.truth_table()])


def _log_keys(s: ExperimentState) -> dict[str, Any]:
    """The logs' clocks and units and the wall-clock ties of ``[experiment]``."""
    logs = {k: v for k, v in s.table("logs").items() if k not in ("fan", "environment")}
    exp = {k: v for k, v in s.table("experiment").items()
           if k in ("insertion_wallclock", "lights_off_wallclock", "timezone")}
    return {"logs": logs, "experiment": exp}


def _calibrate_settings(s: ExperimentState) -> dict[str, Any]:
    return {"calibration": s.table("calibration"), "calibrate": s.table("calibrate"),
            "cameras": list(s.exp.cameras), "name": s.name}


def _sync_settings(s: ExperimentState) -> dict[str, Any]:
    return {"sync": s.table("sync"), "cameras": list(s.exp.videos)}


def _detect_settings(s: ExperimentState) -> dict[str, Any]:
    return {"detect": s.table("detect"), "cameras": list(s.exp.videos),
            "sample_id": s.table("models").get("sample_id")}


def _fit_settings(s: ExperimentState) -> dict[str, Any]:
    return {"estimate": s.table("estimate"), "reference": s.table("reference"),
            "name": s.name, **_log_keys(s)}


def _report_settings(s: ExperimentState) -> dict[str, Any]:
    return {"analyse": s.table("analyse"), "name": s.name,
            "sample_id": s.table("models").get("sample_id"), **_log_keys(s)}


# -- the stages' implementations (imported when run) ------------------------------------------
def _run_calibrate(path: Path, options: StageOptions, progress: bool) -> Any:
    from fbtrack.calibrate import calibrate_experiment

    return calibrate_experiment(path, progress=progress)


def _run_sync(path: Path, options: StageOptions, progress: bool) -> Any:
    from fbtrack.sync import sync_experiment

    return sync_experiment(path, progress=progress)


def _run_detect(path: Path, options: StageOptions, progress: bool) -> Any:
    from fbtrack.detect import detect_experiment

    return detect_experiment(path, backend=options.backend, progress=progress)


def _fit_kwargs(options: StageOptions) -> dict[str, Any]:
    kw: dict[str, Any] = {"mcmc": options.mcmc}
    if options.model is not None:
        kw["model"] = options.model
    return kw


def _run_fit(path: Path, options: StageOptions, progress: bool) -> Any:
    from fbtrack.estimate import fit_experiment

    return fit_experiment(path, progress=progress, **_fit_kwargs(options),
                          **dict(options.fit_overrides))


def _run_fit_group(paths: list[Path], options: StageOptions, progress: bool) -> Any:
    """Several experiments fitted together (the air mapping shared; ``fbtrack fit A B``)."""
    from fbtrack.estimate import fit_campaign_experiments

    return fit_campaign_experiments(list(paths), progress=progress, **_fit_kwargs(options))


def _run_report(path: Path, options: StageOptions, progress: bool) -> Any:
    from fbtrack.report import make_report

    return make_report(path)


@dataclass(frozen=True)
class StageSpec:
    """One stage: its name; ``requires`` (upstream stages whose outputs it reads, which must be
    a committed set) and ``uses`` (upstream stages it reads where their outputs exist, e.g.
    detect falls back on the rig without a calibration); ``inputs`` and ``settings`` (what of
    the experiment it reads); ``run(experiment path, options, progress)``; for fit,
    ``run_group(paths, options, progress)`` fitting several experiments together."""

    name: str
    requires: tuple[str, ...]
    uses: tuple[str, ...]
    inputs: Callable[[ExperimentState], Inputs]
    settings: Callable[[ExperimentState], dict[str, Any]]
    run: Callable[[Path, StageOptions, bool], Any]
    run_group: Callable[[list[Path], StageOptions, bool], Any] | None = None

    @property
    def upstream(self) -> tuple[str, ...]:
        return self.requires + self.uses

    def command(self, exp: Experiment) -> str:
        return f"fbtrack {self.name} {exp.path}"


#: The pipeline, in order.
STAGES: dict[str, StageSpec] = {
    "calibrate": StageSpec("calibrate", (), (), _calibrate_inputs, _calibrate_settings,
                           _run_calibrate),
    "sync": StageSpec("sync", (), (), _sync_inputs, _sync_settings, _run_sync),
    "detect": StageSpec("detect", ("sync",), ("calibrate",), _detect_inputs, _detect_settings,
                        _run_detect),
    "fit": StageSpec("fit", ("detect", "calibrate"), ("sync",), _fit_inputs, _fit_settings,
                     _run_fit, _run_fit_group),
    "report": StageSpec("report", ("fit", "detect", "calibrate"), ("sync",), _report_inputs,
                        _report_settings, _run_report),
}
assert tuple(STAGES) == STAGE_NAMES


def stage_outputs(state: ExperimentState, stage: str) -> dict[str, Path]:
    """The output files of ``stage`` present now (relative name -> path), temporaries
    excluded."""
    files = state.layout.stage_files(stage, tuple(state.exp.cameras))
    found = [p for p in (*files.required, *files.optional) if p.is_file()]
    for folder in files.folders:
        if folder.is_dir():
            found += [p for p in folder.rglob("*") if p.is_file() and not is_temporary(p)]
    return {state.layout.relative(p): p for p in sorted(found)}


@dataclass(frozen=True)
class Fingerprint:
    """What a stage would read now: ``inputs`` (label -> role and sha256, None for a missing
    file), ``settings`` and their ``value`` (the digest a manifest must match); ``group``: the
    experiments fitted together."""

    stage: str
    value: str
    settings: dict[str, Any]
    inputs: dict[str, dict[str, Any]]
    group: list[str] | None = None   # absolute experiment file paths


def _hashed(inputs: Inputs) -> dict[str, dict[str, Any]]:
    out = {}
    for label, (role, path) in sorted(inputs.items()):
        sha = file_sha256(path) if path is not None and path.is_file() else None
        out[label] = {"role": role, "sha256": sha}
    return out


def _own_parts(state: ExperimentState, stage: str, options: StageOptions
               ) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    spec = STAGES[stage]
    settings = {**spec.settings(state), **options.settings_of(stage)}
    inputs = _hashed(spec.inputs(state))
    for up in spec.upstream:
        # An upstream stage's data files (not its plots): what the stage reads of it.
        for path in state.layout.stage_files(up).required:
            if path.is_file():
                inputs[f"results/{state.layout.relative(path)}"] = {
                    "role": f"{up} output", "sha256": file_sha256(path)}
    return settings, inputs


def _value(stage: str, settings: Mapping[str, Any], inputs: Mapping[str, Mapping[str, Any]]
           ) -> str:
    return digest({"stage": stage, "fbtrack": version(), "settings": settings,
                   "inputs": {k: v["sha256"] for k, v in inputs.items()}})


def fingerprint(state: ExperimentState, stage: str,
                options: StageOptions | None = None) -> Fingerprint:
    """The fingerprint of ``stage`` of one experiment, as it would run now."""
    settings, inputs = _own_parts(state, stage, options or StageOptions())
    return Fingerprint(stage, _value(stage, settings, inputs), settings, inputs)


def group_fingerprint(states: list[ExperimentState],
                      options: StageOptions | None = None) -> Fingerprint:
    """The fingerprint of one fit of several experiments together (each run's inputs and
    settings, prefixed by its name, and the order of the runs); one experiment: its own."""
    if len(states) == 1:
        return fingerprint(states[0], "fit", options)
    settings: dict[str, Any] = {"members": [s.name for s in states]}
    inputs: dict[str, dict[str, Any]] = {}
    for s in states:
        own_settings, own_inputs = _own_parts(s, "fit", options or StageOptions())
        settings[s.name] = own_settings
        inputs |= {f"{s.name}: {k}": v for k, v in own_inputs.items()}
    return Fingerprint("fit", _value("fit", settings, inputs), settings, inputs,
                       [str(s.exp.path) for s in states])


@dataclass(frozen=True)
class StageStatus:
    """Where a stage of one experiment stands.

    ``state``: ``"done"`` (committed, matching, outputs intact), ``"stale"`` (committed, but an
    input or a setting changed, or an output was altered or removed), ``"pending"`` (started and
    never committed: killed or failed, its outputs are not a set), ``"external"`` (outputs on
    disk that no fbtrack stage run committed, e.g. a calibration made elsewhere), or
    ``"missing"`` (no outputs). ``reasons``: what changed, for messages.
    """

    stage: str
    state: str
    reasons: tuple[str, ...] = ()
    fingerprint: Fingerprint | None = None
    manifest: Manifest | None = None

    @property
    def done(self) -> bool:
        return self.state == "done"

    def describe(self) -> str:
        why = f" ({'; '.join(self.reasons)})" if self.reasons else ""
        return {"done": "up to date", "stale": "out of date", "pending": "did not finish",
                "external": "outputs not made by an fbtrack stage run",
                "missing": "not run"}[self.state] + why


def _changes(old: Manifest, new: Fingerprint) -> list[str]:
    """What differs between a manifest and the current fingerprint, in words."""
    out = []
    if old.fbtrack_version != version():
        out.append(f"fbtrack {old.fbtrack_version} -> {version()}")
    if (old.group or None) != (new.group or None):
        def names(group: list[str]) -> str:
            return ", ".join(Path(p).parent.name for p in group)

        was = f"fitted with {names(old.group)}" if old.group else "fitted alone"
        now = f"with {names(new.group)}" if new.group else "alone"
        out.append(f"{was}, now {now}")
    for label in sorted(set(old.inputs) | set(new.inputs)):
        a = old.inputs.get(label, {}).get("sha256", "absent")
        b = new.inputs.get(label, {}).get("sha256", "absent")
        if label not in old.inputs:
            out.append(f"new input {label}")
        elif label not in new.inputs:
            out.append(f"{label} no longer read")
        elif a != b:
            out.append(f"{label} changed" if a and b else
                       f"{label} {'appeared' if b else 'is missing'}")
    keys = sorted(set(old.settings) | set(new.settings))
    changed = [k for k in keys if digest(old.settings.get(k)) != digest(new.settings.get(k))]
    if changed:
        out.append("settings changed: " + ", ".join(changed))
    return out or ["fingerprint changed"]


def recorded_options(manifest: Manifest) -> StageOptions:
    """The command options a manifest's stage ran with (see :class:`StageOptions`)."""
    st = manifest.settings
    if manifest.group:
        members = st.get("members") or []
        st = st.get(members[0], {}) if members else {}
    return StageOptions(backend=st.get("backend", "opencv"), model=st.get("model"),
                        mcmc=bool(st.get("mcmc", True)),
                        fit_overrides=tuple(tuple(kv) for kv in st.get("overrides", [])))


def _recorded_fingerprint(state: ExperimentState, manifest: Manifest) -> Fingerprint:
    """The fingerprint the stage of ``manifest`` would have now, run the way it was (its
    options; a group fit with the same experiments)."""
    options = recorded_options(manifest)
    if not manifest.group:
        return fingerprint(state, manifest.stage, options)
    members = []
    for p in manifest.group:
        if Path(p).resolve() == state.exp.path:
            members.append(state)
        else:
            members.append(ExperimentState(p))   # InputError if it is gone or broken
    return group_fingerprint(members, options)


def stage_status(state: ExperimentState, stage: str, options: StageOptions | None = None,
                 expected: Fingerprint | None = None) -> StageStatus:
    """Where ``stage`` of the experiment stands (see :class:`StageStatus`).

    The fingerprint it must match: ``expected`` (e.g. a group fit's) if given, else the stage
    alone run with ``options`` if given, else the stage run the way its manifest records (its
    command's options, the experiments it was fitted with), so that a fit made with
    ``--model kinematic`` or with a campaign day stays up to date while nothing it read
    changed."""
    layout = state.layout
    manifest = read_manifest(layout.manifest(stage))
    if manifest is None:
        if layout.pending(stage).is_file():
            return StageStatus(stage, "pending", ("started and never committed: killed or "
                                                  "failed",))
        if stage_outputs(state, stage):
            return StageStatus(stage, "external")
        return StageStatus(stage, "missing")
    if expected is not None:
        fp = expected
    elif options is not None:
        fp = fingerprint(state, stage, options)
    else:
        try:
            fp = _recorded_fingerprint(state, manifest)
        except FbtrackError as exc:
            return StageStatus(stage, "stale", (f"a run it was fitted with cannot be read: "
                                                f"{exc}",), None, manifest)
    problems = output_problems(manifest, layout.root)
    if problems:
        return StageStatus(stage, "stale", tuple(problems), fp, manifest)
    if manifest.fingerprint != fp.value:
        return StageStatus(stage, "stale", tuple(_changes(manifest, fp)), fp, manifest)
    return StageStatus(stage, "done", (), fp, manifest)
