"""``fbtrack synth``: write a complete synthetic experiment folder with its ground truth.

The folder is what fbtrack reads from a real experiment (``experiment.toml`` plus videos,
chequerboard images, logs, sample file and annotations) and, beside it, ``truth/``:

- ``truth/frames.csv``: per scene frame ``time, x, y, z, vx, vy, vz, ax, ay, az, qw, qx, qy, qz,
  v_T, mass, air_speed, fan, phase`` (SI, tunnel frame, time s since insertion);
- ``truth/<camera>.csv``: ``time, frame, visible, u, v, xmin, ymin, xmax, ymax`` (distorted px
  of that camera's video, ``frame`` the index in its video), ..., ``repeated`` (the recorder
  wrote the previous picture again in this frame: ``repeated_frames``; the row's other columns
  are the truth at the frame's time);
- ``truth/sync.json``: per camera the video frame of insertion, the lag, the dark spell and
  ``repeated_frames`` (the list of repeated frames, empty unless asked for);
- ``truth/air.json``: the true air-velocity mapping of the run (drawn from the tunnel model's
  prior, which is what the estimator is given);
- ``truth/rig.toml``: the true cameras (the experiment's ``models/rig.toml`` is the nominal
  design an experimenter would write; calibration measures the truth);
- ``truth/flight.npz``: the full-rate flight arrays.

Everything is written into a temporary sibling folder renamed into place at the end, so a
failure leaves no partial output folder.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, replace
from datetime import datetime, timedelta
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from fbtrack.config import BoardSpec
from fbtrack.errors import InputError
from fbtrack.geometry.camera import Camera
from fbtrack.geometry.rotation import rodrigues
from fbtrack.geometry.tunnel import AirMapping, Tunnel
from fbtrack.models import Rig, Sample, load_rig, load_samples, load_tunnel

if TYPE_CHECKING:   # the twin's physics imports stay lazy at run time
    from fbtrack.synth.physics import Flight
    from fbtrack.synth.presets import FlightSettings

PRESETS = ("easy", "standard", "hard", "reference")
#: Seconds of video recorded before insertion (lights-off spell and hatch inside it).
PRE_ROLL = (3.0, 4.5)
BOARD = BoardSpec(10, 7, 0.025)
N_BOARD_IMAGES = 15
WALLCLOCK_START = datetime(2026, 3, 2, 10, 0, 0)


# ---------------------------------------------------------------------------------------------
# Drawing the run's hidden truth
# ---------------------------------------------------------------------------------------------
def true_air_mapping(prior: AirMapping, rng: np.random.Generator) -> AirMapping:
    """The run's true air mapping, drawn from the tunnel model's prior (1 sigma per coefficient)."""
    return replace(
        prior,
        fan_gain=prior.fan_gain + prior.fan_gain_sd * rng.standard_normal(),
        fan_offset=prior.fan_offset + prior.fan_offset_sd * rng.standard_normal(),
        core_factor=prior.core_factor + prior.core_factor_sd * rng.standard_normal(),
        core_slope=prior.core_slope + prior.core_slope_sd * rng.standard_normal(),
    )


def true_rig(rig: Rig, rng: np.random.Generator, rotation_sd_deg: float = 0.3,
             position_sd: float = 0.005) -> Rig:
    """The run's true cameras: the rig description moved by small random amounts (cameras get
    bumped between runs), which calibration must measure."""
    cams = {}
    for name, cam in rig.cameras.items():
        cams[name] = cam.perturbed(np.deg2rad(rotation_sd_deg) * rng.standard_normal(3),
                                   position_sd * rng.standard_normal(3))
    return replace(rig, cameras=cams)   # the rig file's calibration kit goes along


def camera_timings(names: tuple[str, ...], seconds: float, fps: float,
                   rng: np.random.Generator) -> tuple[dict[str, dict], tuple[float, float]]:
    """Per-camera recording start and lag (whole frames), and the lights-off spell (scene s).

    Each camera starts recording at its own moment before insertion and lags 0-2 frames; frame
    ``k`` of camera ``c`` is exposed at scene time ``(k - insertion_frame[c]) / fps``.
    """
    n_after = int(np.ceil(seconds * fps)) + 1
    dark_start = -int(round(rng.uniform(1.6, 2.6) * fps))
    dark_frames = int(round(rng.uniform(0.3, 1.0) * fps))
    lights_off = (dark_start / fps, (dark_start + dark_frames) / fps)
    timings = {}
    for name in names:
        pre = int(round(rng.uniform(*PRE_ROLL) * fps))
        lag = int(rng.integers(0, 3))
        insertion_frame = pre + lag
        timings[name] = {
            "insertion_frame": insertion_frame,
            "lag_frames": lag,
            "start_time": -insertion_frame / fps,
            "n_frames": insertion_frame + n_after,
            "dark_first_frame": insertion_frame + dark_start,
            "lit_first_frame": insertion_frame + dark_start + dark_frames,
        }
    return timings, lights_off


def repeated_frame_indices(timings: dict[str, dict], count: int, seed: int
                           ) -> dict[str, list[int]]:
    """Per camera, ``count`` frames after insertion whose picture the recorder repeats.

    Drawn from their own stream (``[seed, 7003]``), so asking for repeats changes no other draw
    of the run; uniform over the frames after the insertion frame, never two adjacent ones
    (each repeat shows the frame before it, a real one). Sorted lists of video frame indices.
    """
    count = int(count)
    if count < 0:
        raise InputError(f"repeated_frames must be >= 0, got {count}")
    out: dict[str, list[int]] = {}
    rng = np.random.default_rng([seed, 7003])
    for name, tm in timings.items():
        first, stop = int(tm["insertion_frame"]) + 1, int(tm["n_frames"])
        if count == 0:
            out[name] = []
            continue
        if 2 * count - 1 > stop - first:
            raise InputError(f"repeated_frames={count} does not fit the {stop - first} frames "
                             f"after insertion of camera {name!r}")
        # Non-adjacent draws: choose count of (n - count + 1) slots, then spread them apart.
        slots = np.sort(rng.choice(stop - first - count + 1, size=count, replace=False))
        out[name] = [int(first + s + i) for i, s in enumerate(slots)]
    return out


@dataclass
class TwinRun:
    """The hidden truth of one twin run, drawn from its seed (everything but the pictures)."""

    preset: str
    seed: int
    settings: FlightSettings
    sample: Sample
    air: AirMapping           # the run's true air mapping
    rig: Rig                  # the run's true cameras (at the render scale)
    flight: Flight | None     # None where drawn with simulate=False
    rng: np.random.Generator  # the stream the rest of the run's draws continue from


def draw_run(preset: str, seconds: float, seed: int, tunnel: Tunnel | None = None,
             rig: Rig | None = None, scale: float = 1.0, simulate: bool = True,
             air_seed: int | None = None) -> TwinRun:
    """Draw a run's sample, true air mapping, true cameras and flight from its seed, exactly as
    :func:`synthesize` does, so that studies without rendering see the same truth.
    ``air_seed``: draw the true air mapping from this seed instead (runs of one campaign day
    share their tunnel's truth); every other draw is the run seed's, as without it."""
    from fbtrack.synth.physics import simulate_flight
    from fbtrack.synth.presets import preset_settings

    tunnel = tunnel or load_tunnel()
    rig = rig or load_rig()
    settings = preset_settings(preset, seconds)
    rng = np.random.default_rng([seed, 7001])
    sample = choose_sample(seed)
    air = true_air_mapping(tunnel.air, rng)      # drawn in any case: the stream goes on alike
    if air_seed is not None:
        air = true_air_mapping(tunnel.air, np.random.default_rng([int(air_seed), 7001]))
    rig_truth = true_rig(rig, rng)
    if scale != 1.0:
        rig_truth = rig_truth.scaled(scale)
    flight = None
    if simulate:
        flight = simulate_flight(tunnel, sample if preset != "reference" else None, settings,
                                 air=air, seed=seed)
    return TwinRun(preset, seed, settings, sample, air, rig_truth, flight, rng)


def choose_sample(seed: int) -> Sample:
    """A sample of the paper's Table 1, chosen by the seed."""
    samples = list(load_samples().values())
    return samples[seed % len(samples)]


# ---------------------------------------------------------------------------------------------
# Writing the folder
# ---------------------------------------------------------------------------------------------
def _toml_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float | np.floating | np.integer):
        return repr(float(value)) if isinstance(value, float | np.floating) else str(int(value))
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list | tuple | np.ndarray):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value)} to TOML")


def _toml_table(name: str, values: dict) -> str:
    lines = [f"[{name}]"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in values.items()]
    return "\n".join(lines) + "\n"


def rig_to_toml(rig: Rig, explicit_pose: bool, comment: str) -> str:
    """A rig file: explicit ``rvec``/``tvec`` poses (truth) or the look-at design form."""
    out = [f"# {comment}", f"name = {json.dumps(rig.name)}",
           f"image_size = {_toml_value(list(rig.image_size))}", f"fps = {rig.fps!r}", ""]
    for name, cam in rig.cameras.items():
        table = {"fx": cam.K[0, 0], "fy": cam.K[1, 1], "cx": cam.K[0, 2], "cy": cam.K[1, 2],
                 "dist": list(cam.dist)}
        if explicit_pose:
            table |= {"rvec": list(cam.rvec), "tvec": list(cam.t_cam_tunnel)}
        else:
            table |= cam.extras.get("design", {})
        out.append(_toml_table(f"cameras.{name}", table))
    return "\n".join(out)


def nominal_rig(rig: Rig, scale: float) -> tuple[Rig, str]:
    """The design rig an experimenter writes (look-at poses, no tilts, nominal intrinsics) and
    its TOML text, at the video resolution."""
    from fbtrack.models import builtin_model, read_toml

    design = read_toml(builtin_model("rigs/csiro_vwt_rig.toml"))["cameras"]
    cams = {}
    for name, cam in rig.cameras.items():
        K = cam.K.copy()
        f = 0.5 * (K[0, 0] + K[1, 1])
        K[0, 0] = K[1, 1] = round(f, 1)
        K[0, 2] = (rig.image_size[0] - 1) / 2.0
        K[1, 2] = (rig.image_size[1] - 1) / 2.0
        d = cam.extras.get("design") or design[name]   # the rig file's own placement
        table = {"position": d["position"], "look_at": d["look_at"], "up": d["up"]}
        cams[name] = replace(cam, K=K, dist=np.zeros(5), extras={"design": table})
    nominal = Rig("nominal design rig", cams, rig.image_size, rig.fps)
    return nominal, rig_to_toml(nominal, explicit_pose=False,
                                comment="Nominal design rig (edit to your lab); calibrate "
                                        "measures the real cameras.")


def sample_to_toml(sample: Sample) -> str:
    """A one-row sample table in the paper's units."""
    return (
        "# Sample of this run (the paper's Table 1 columns; derived columns are computed).\n"
        f"moisture_content = {sample.moisture_content!r}\n"
        'units = { length = "cm", mass = "g" }\n\n'
        "[[samples]]\n"
        f"id = {json.dumps(sample.id)}\n"
        f"L = {sample.L * 100:.3f}\nW = {sample.W * 100:.3f}\nD = {sample.D * 100:.3f}\n"
        f"wet_mass = {sample.wet_mass * 1000:.3f}\n"
    )


def frames_truth(flight, seconds: float, fps: float) -> pd.DataFrame:
    """Truth per scene frame (t = n / fps, n = 0 .. ceil(seconds fps))."""
    n = int(np.ceil(seconds * fps)) + 1
    t = np.arange(n) / fps
    t = t[t <= flight.times[-1] + 1e-9]
    s = flight.at(t)
    pos, vel = s["position"], s["velocity"]
    acc = s.get("acceleration", np.gradient(vel, t, axis=0))
    q = s["orientation"]
    return pd.DataFrame({
        "time": t, "x": pos[:, 0], "y": pos[:, 1], "z": pos[:, 2],
        "vx": vel[:, 0], "vy": vel[:, 1], "vz": vel[:, 2],
        "ax": acc[:, 0], "ay": acc[:, 1], "az": acc[:, 2],
        "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3],
        "v_T": s["v_T"], "mass": s["mass"], "air_speed": s["air_speed"], "fan": s["fan"],
        "phase": s["phase"],
    })


def environment_log(path: Path, start: datetime, seconds: float, rng: np.random.Generator,
                    temperature_c: float = 20.0, pressure_pa: float = 94_600.0,
                    humidity: float = 0.5) -> None:
    """A CR1000 TOA5 file at 5 Hz: temperatures and RH (room, tunnel exit), pressure; a few NAN
    samples as a logger drops them. The room sensors read the air the tunnel draws in, the
    flight's air state (``temperature_c`` deg C, ``pressure_pa`` Pa, ``humidity`` 0..1); the
    exit is 3 deg C warmer (fan work, the burning sample)."""
    from fbtrack.io.toa5 import write_toa5

    n = int(seconds * 5) + 1
    stamps = [start + timedelta(seconds=0.2 * i) for i in range(n)]
    tt = np.arange(n) * 0.2
    t_room = temperature_c + 0.3 * np.sin(tt / 60.0) + 0.02 * rng.standard_normal(n)
    t_exit = temperature_c + 3.0 + 0.5 * np.sin(tt / 45.0) + 0.05 * rng.standard_normal(n)
    rh_room = 100.0 * humidity + 0.2 * rng.standard_normal(n)
    rh_exit = 100.0 * humidity - 5.0 + 0.3 * rng.standard_normal(n)
    pressure = pressure_pa / 100.0 + 0.05 * rng.standard_normal(n)
    for arr in (t_exit, rh_exit):
        arr[rng.choice(n, size=max(1, n // 400), replace=False)] = np.nan
    write_toa5(path, stamps,
               {"AirT_room": t_room, "RH_room": rh_room, "AirT_exit": t_exit,
                "RH_exit": rh_exit, "BP_mbar": pressure},
               {"AirT_room": "Deg C", "RH_room": "%", "AirT_exit": "Deg C", "RH_exit": "%",
                "BP_mbar": "mbar"},
               {"AirT_room": "Smp", "RH_room": "Smp", "AirT_exit": "Smp", "RH_exit": "Smp",
                "BP_mbar": "Smp"})


def human_annotations(truth: pd.DataFrame, camera: str, rng: np.random.Generator,
                      every: int = 10, stretch: int = 100):
    """A human-like CVAT track of the sample.

    The annotator labels some stretches of ``stretch`` frames (70 %), with a keyframe every
    ``every`` frames; each corner is a few px off (more for larger boxes), 3 % are loose; an
    ``outside`` keyframe closes every stretch (so CVAT does not interpolate across the gap) and
    marks the frames where the sample is hidden.
    """
    from fbtrack.io.annotations import BoxTrack

    n = len(truth)
    vis = truth["visible"].to_numpy(bool)
    frames = truth["frame"].to_numpy(int)
    boxes = truth[["xmin", "ymin", "xmax", "ymax"]].to_numpy(float)
    # Annotators start at insertion; stretches count from there.
    first = int(np.argmax(truth["time"].to_numpy() >= 0))
    m = n - first
    chosen = rng.random(m // stretch + 1) < 0.7
    if not chosen.any():  # an annotator labels at least the stretch with most of the sample
        chosen[np.argmax(np.add.reduceat(vis[first:].astype(int), np.arange(0, m, stretch)))] = True
    labelled = np.zeros(n, bool)
    labelled[first:] = np.repeat(chosen, stretch)[:m]
    key = labelled & ((np.arange(n) - first) % every == 0)
    size = np.maximum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1])
    spread = np.maximum(1.5, 0.06 * np.nan_to_num(size))[:, None]  # px, grows with the box
    noise = rng.normal(0.0, 1.0, (n, 4)) * spread
    loose = rng.random(n) < 0.03
    noise[loose] += rng.normal(0.0, 1.0, (int(loose.sum()), 4)) * 8.0
    noisy = np.round(boxes + noise, 1)
    noisy[:, [0, 2]] = np.sort(noisy[:, [0, 2]], axis=1)
    noisy[:, [1, 3]] = np.sort(noisy[:, [1, 3]], axis=1)
    # Close each labelled stretch with an outside keyframe on the first unlabelled frame.
    closing = np.zeros(n, bool)
    closing[1:] = labelled[:-1] & ~labelled[1:]
    sel = key | closing
    outside = closing[sel] | ~vis[sel]
    # Outside keyframes carry the last labelled box, as CVAT's UI writes them.
    filled = pd.DataFrame(np.where(key[:, None], noisy, np.nan)).ffill().to_numpy()
    boxes_sel = np.where(np.isfinite(noisy[sel]) & ~outside[:, None], noisy[sel],
                         np.nan_to_num(filled[sel]))
    return BoxTrack(camera=camera, frames=frames[sel], boxes=boxes_sel, outside=outside,
                    label="bark")


#: What the experimenter states for the v_T a ball's mass, diameter and C_d(Re) give: 1 %, the
#: twin's draw of the ball's true drag (``FlightSettings.sphere_drag_sd``, 2 % on C_d).
REFERENCE_V_T_REL_SD = 0.01


def reference_table(settings) -> dict[str, float]:
    """The ``[reference]`` table of a reference run's experiment file: the ball's mass (kg) and
    diameter (m) as weighed and measured, and the relative 1-sigma of the v_T they give."""
    return {"sphere_mass": float(settings.sphere_mass),
            "sphere_diameter": float(settings.sphere_diameter),
            "v_T_rel_sd": REFERENCE_V_T_REL_SD}


def experiment_toml(name: str, cameras: tuple[str, ...], survey_poses: dict[str, dict],
                    insertion_wallclock: datetime, preset: str, seed: int,
                    reference: dict[str, float] | None = None,
                    lab: tuple | None = None) -> str:
    """The experiment file of a twin run; ``reference``: the ``[reference]`` table of a
    reference run (what the experimenter knows of the ball: mass, diameter, how well C_d(Re)
    gives its v_T)."""
    lines = [
        "# fbtrack experiment file (docs/experiment-file.md). Paths relative to this file.",
        "[experiment]",
        f"name = {json.dumps(name)}",
        f"insertion_wallclock = {json.dumps(insertion_wallclock.isoformat())}",
        f'synthetic = {{ preset = "{preset}", seed = {seed} }}',
        "",
        "[models]",
        'tunnel = "models/tunnel.toml"',
        'rig = "models/rig.toml"',
        'sample = "sample.toml"',
        "",
        "[videos]",
    ]
    lines += [f'{c} = "videos/{c}.mp4"' for c in cameras]
    lines += ["", "[calibration]",
              f"board = {{ columns = {BOARD.columns}, rows = {BOARD.rows}, "
              f"square = {BOARD.square} }}", ""]
    if lab is not None:     # (hand-held board, survey-board lines, [logs] keys): fbtrack.synth.lab
        from fbtrack.synth.lab import board_toml

        lines[-2] = f"board = {board_toml(lab[0])}"
        lines[-1:-1] = lab[1]
    lines += ["[calibration.images]"] + [f'{c} = "calibration/{c}/*.png"' for c in cameras]
    lines += ["", "[calibration.survey]"] + [f'{c} = "calibration/survey/{c}.png"'
                                             for c in cameras]
    for c in cameras:
        pose = survey_poses[c]
        lines += ["", f"[calibration.survey_board_pose.{c}]",
                  f"rvec = {_toml_value(pose['rvec'])}", f"t = {_toml_value(pose['t'])}",
                  f"sd_rot = {pose['sd_rot']!r}", f"sd_t = {pose['sd_t']!r}"]
    lines += ["", "[logs]", 'fan = "logs/fan.csv"']
    if lab is not None:
        lines += [f'{k} = "{v}"' for k, v in lab[2].items()]
    lines += ['environment = "logs/environment.dat"', "",
              "[annotations]"] + [f'{c} = "annotations/{c}.xml"' for c in cameras]
    if reference:
        lines += ["", "[reference]                     # a body of known terminal velocity"]
        lines += [f"{k} = {v!r}" for k, v in reference.items()]
    lines += ["", "[truth]", 'dir = "truth"', ""]
    return "\n".join(lines)


def synthesize(out_dir: str | Path, preset: str = "standard", seconds: float = 20.0,
               scale: float = 1.0, seed: int = 0, trajectory: str | Path | None = None,
               progress: bool = True, overwrite: bool = False,
               tunnel_file: str | Path | None = None, rig_file: str | Path | None = None,
               repeated_frames: int | None = None, air_seed: int | None = None,
               appearance: str = "twin", board_images: int = N_BOARD_IMAGES) -> Path:
    """Render a synthetic experiment into ``out_dir`` and return its path.

    Parameters
    ----------
    out_dir: the experiment folder to create (must not exist, or be empty, unless ``overwrite``).
    preset: ``easy``, ``standard``, ``hard`` or ``reference`` (a non-burning sphere).
    seconds: flight duration after insertion, s (> 0).
    scale: image scale in (0, 1]; 0.5 renders 1344 x 760 videos.
    seed: the run's random seed (sample, cameras, air mapping, physics, appearance).
    trajectory: optional CSV with columns ``time, x, y, z`` (s, m) to render instead of a
        simulated flight.
    tunnel_file, rig_file: tunnel and rig descriptions to render (default: the built-in CSIRO
        VWT and its three-camera rig).
    repeated_frames: per camera, the number of frames after insertion that the recorder fills
        with the previous picture, re-encoded with a regular timestamp (chosen by the seed:
        :func:`repeated_frame_indices`; listed in ``truth/sync.json`` and the ``repeated``
        column of ``truth/<camera>.csv``). None: the preset's (0: no repeats, every other file
        exactly as without the option).
    air_seed: the seed of the tunnel's true air mapping (None: the run's own seed). Runs
        rendered with one ``air_seed`` are one campaign day in one tunnel (a brand and a
        reference run fitted together by ``fbtrack fit BRAND REF``); ``truth/air.json`` holds
        it. A run's own draws other than the air mapping do not depend on it. The air seed
        ``s`` gives the same mapping as the run seed ``s``.
    appearance: how the burning brand looks (:data:`fbtrack.synth.appearance.APPEARANCES`:
        ``twin``, ``splat``, ``splat-cylinder``, ``plume``, ``soot``, ``ribbon`` (held out of
        all detector tuning), or ``FLAME/BODY``); the flight, the truth and every other file do
        not depend on it (``truth/<camera>.csv`` u, v stay the body's centre projected).
    board_images: hand-held board photos per camera for the intrinsics (>= 1; default
        :data:`N_BOARD_IMAGES`). Fewer render faster but calibrate worse (the coverage check
        warns below ~12); the photos have their own random stream, so the videos, the survey
        photos and the truth do not depend on the count.
    """
    from fbtrack.synth.appearance import parse_appearance
    parse_appearance(appearance)
    if preset not in PRESETS:
        raise InputError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    if isinstance(board_images, bool) or not isinstance(board_images, int | np.integer) \
            or board_images < 1:
        raise InputError(f"--board-images must be a whole number >= 1, got {board_images!r}")
    if not np.isfinite(seconds) or seconds <= 0:
        raise InputError(f"--seconds must be a positive duration, got {seconds}")
    if not (0.05 <= scale <= 1.0):
        raise InputError(f"--scale must be in [0.05, 1], got {scale}")
    tunnel = load_tunnel(tunnel_file)
    rig_design = load_rig(rig_file)

    from fbtrack.io.atomic import atomic_output_dir
    path_data = None
    if trajectory is not None:
        trajectory = Path(trajectory)
        if not trajectory.is_file():
            raise InputError("trajectory file not found", trajectory)
        try:
            path_data = pd.read_csv(trajectory)
            tpath = path_data[["time", "x", "y", "z"]].to_numpy(float)
        except (KeyError, ValueError, pd.errors.ParserError) as exc:
            raise InputError(f"trajectory CSV needs numeric columns time, x, y, z ({exc})",
                             trajectory) from None
        if not np.all(np.isfinite(tpath)) or np.any(np.diff(tpath[:, 0]) <= 0):
            raise InputError("trajectory has NaN values or times that do not increase",
                             trajectory)

    if path_data is not None:
        run = draw_run(preset, seconds, seed, tunnel, rig_design, scale, simulate=False,
                       air_seed=air_seed)
        from fbtrack.synth.physics import flight_from_path

        flight = flight_from_path(tpath[:, 0], tpath[:, 1:], sample=run.sample, phase=None,
                                  settings=run.settings, tunnel=tunnel, air=run.air, seed=seed)
        seconds = float(tpath[-1, 0])
    else:
        run = draw_run(preset, seconds, seed, tunnel, rig_design, scale, air_seed=air_seed)
        assert run.flight is not None   # draw_run simulates unless told not to
        flight = run.flight
    sample, air_truth, rig_truth, rng = run.sample, run.air, run.rig, run.rng
    fps = rig_truth.fps
    timings, lights_off = camera_timings(rig_truth.names, seconds, fps, rng)
    n_repeat = run.settings.repeated_frames if repeated_frames is None else repeated_frames
    try:
        n_repeat = int(n_repeat)
    except (TypeError, ValueError):
        raise InputError(f"repeated_frames must be a whole number, got {n_repeat!r}") from None
    repeats = repeated_frame_indices(timings, n_repeat, seed)

    out_dir = Path(out_dir)
    with atomic_output_dir(out_dir, overwrite=overwrite) as tmp:
        _write_run(tmp, out_dir.name, preset, seed, seconds, scale, tunnel, sample, air_truth,
                   rig_truth, flight, timings, lights_off, progress, repeats, run.settings,
                   appearance, board_images)
    return out_dir


def _write_run(out: Path, name: str, preset: str, seed: int, seconds: float, scale: float,
               tunnel: Tunnel, sample: Sample, air_truth: AirMapping, rig_truth: Rig, flight,
               timings: dict, lights_off: tuple[float, float], progress: bool,
               repeats: dict[str, list[int]] | None = None, settings=None,
               appearance_name: str = "twin", board_images: int = N_BOARD_IMAGES) -> None:
    """Write every file of a twin run into ``out``; ``settings``: the run's flight settings
    (its air state goes into the environment log; default: the preset's); ``board_images``:
    hand-held board photos per camera."""
    from fbtrack.io.annotations import write_cvat_video_xml
    from fbtrack.synth.presets import preset_settings

    if settings is None:
        settings = preset_settings(preset, seconds)
    from fbtrack.io.fanlog import write_fan_log
    from fbtrack.models import builtin_model
    from fbtrack.synth.boards import write_board_images, write_survey_image
    from fbtrack.synth.render import (
        CameraTiming,
        SceneEvents,
        appearance_for_preset,
        render_camera,
    )

    fps = rig_truth.fps
    for sub in ("videos", "models", "logs", "annotations", "truth", "calibration/survey"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng([seed, 7002])

    # Models: the tunnel as described, the nominal rig, the sample.
    (out / "models" / "tunnel.toml").write_text(
        Path(tunnel.source or builtin_model("tunnels/csiro_vwt.toml")).read_text())
    _, nominal_text = nominal_rig(rig_truth, scale)
    (out / "models" / "rig.toml").write_text(nominal_text)
    (out / "sample.toml").write_text(sample_to_toml(sample))
    (out / "truth" / "rig.toml").write_text(
        rig_to_toml(rig_truth, explicit_pose=True, comment="TRUE cameras of this run."))
    (out / "truth" / "air.json").write_text(json.dumps(asdict(air_truth), indent=1))

    # Videos and per-camera truth.
    appearance = appearance_for_preset(preset, appearance_name)
    events = SceneEvents(lights_off=lights_off, hatch_open=(-1.2, 0.0))
    for k, cam_name in enumerate(rig_truth.names):
        cam: Camera = rig_truth[cam_name]
        tm = timings[cam_name]
        timing = CameraTiming(start_time=tm["start_time"], n_frames=tm["n_frames"], fps=fps)
        truth = render_camera(flight, tunnel, cam, timing, events,
                              out / "videos" / f"{cam_name}.mp4", appearance,
                              seed=seed * 10 + k, progress=progress,
                              repeated=(repeats or {}).get(cam_name, ()))
        truth.to_csv(out / "truth" / f"{cam_name}.csv", index=False)
        track = human_annotations(truth, cam_name, rng)
        write_cvat_video_xml(out / "annotations" / f"{cam_name}.xml", [track],
                             image_size=cam.image_size, frame_count=tm["n_frames"],
                             task_name=f"{name} {cam_name}")

    # Calibration images through the true cameras.
    from fbtrack.synth.lab import calibration_toml_lines, survey_plan, write_lab_fan_log

    plan = survey_plan(rig_truth, tunnel)
    hand_board = rig_truth.calibration.intrinsics_board()
    survey_poses = {}
    for k, cam_name in enumerate(rig_truth.names):
        cam = rig_truth[cam_name]
        # The rig file's boards and survey jigs (fbtrack.synth.lab; default the twin's).
        write_board_images(out / "calibration" / cam_name, cam, hand_board, board_images,
                           seed=seed * 100 + k)
        survey_board, R_tb, t_tb = plan[cam_name]
        write_survey_image(out / "calibration" / "survey" / f"{cam_name}.png", cam,
                           survey_board, R_tb, t_tb, seed=seed * 100 + 50 + k)
        from fbtrack.geometry.rotation import rotation_vector

        survey_poses[cam_name] = {"rvec": list(rotation_vector(R_tb)), "t": list(t_tb),
                                  "sd_rot": 0.0005, "sd_t": 0.0005}

    # Logs.
    insertion_wallclock = WALLCLOCK_START + timedelta(seconds=int(seed) * 3600 % 86400)
    ev = np.asarray(flight.fan_events, float).reshape(-1, 2)
    log_keys: dict[str, str] = {}
    if tunnel.fan_log:      # the tunnel file's [fan] log_unit / log_clock
        log_keys = write_lab_fan_log(out / "logs" / "fan.csv", tunnel, ev, lights_off[0],
                                     seconds, insertion_wallclock)
    else:
        write_fan_log(out / "logs" / "fan.csv", ev[:, 0], ev[:, 1],
                      wallclock=[insertion_wallclock + timedelta(seconds=float(t))
                                 for t in ev[:, 0]])
    pre = max(tm["insertion_frame"] for tm in timings.values()) / fps
    environment_log(out / "logs" / "environment.dat",
                    insertion_wallclock - timedelta(seconds=pre), seconds + pre + 1.0, rng,
                    settings.temperature_c, settings.pressure_pa, settings.humidity)

    # Truth tables.
    frames_truth(flight, seconds, fps).to_csv(out / "truth" / "frames.csv", index=False)
    sync_truth = {"fps": fps, "lights_off": list(lights_off),
                  "cameras": {c: {**tm, "repeated_frames": list((repeats or {}).get(c, []))}
                              for c, tm in timings.items()}}
    (out / "truth" / "sync.json").write_text(json.dumps(sync_truth, indent=1))
    np.savez_compressed(out / "truth" / "flight.npz", times=flight.times,
                        position=flight.position, velocity=flight.velocity,
                        orientation=flight.orientation, v_T=flight.v_T, mass=flight.mass,
                        air_speed=flight.air_speed, fan=flight.fan,
                        phase=np.asarray(flight.phase, dtype="U8"))
    (out / "experiment.toml").write_text(
        experiment_toml(name, rig_truth.names, survey_poses, insertion_wallclock, preset, seed,
                        reference_table(settings) if preset == "reference" else None,
                        lab=(hand_board, calibration_toml_lines(rig_truth), log_keys)))


def write_oracle_inputs(folder: str | Path,
                        pose_sd: tuple[float, float] | None = None,
                        pose_error_seed: int | None = None) -> dict:
    """``results/calibration.json`` and ``results/sync.json`` of a twin folder from its truth
    (the true cameras, the true insertion frames), written atomically, so that detection or
    fitting can be studied without calibration and synchronisation errors. Returns the truth's
    ``sync.json`` content.

    ``pose_sd``: the (rotation rad, translation m) 1-sigma per axis the calibration states
    for its exact poses; None: :meth:`Calibration.from_rig`'s survey-like 0.2 deg and 5 mm,
    which a fit's intervals then carry although the poses are exact (coverage studies of
    detection and fitting alone want a small one). ``pose_error_seed``: the poses are not exact
    but off by a draw (seeded) from the covariance the calibration states, in the estimator's
    parametrisation (``R = Exp(d_omega) R_true``, ``t = t_true + d_t``, per camera), as a
    survey's are: the intervals that carry the stated sd can then be calibrated."""
    from fbtrack.io.atomic import atomic_write_text
    from fbtrack.io.calibration import Calibration, write_calibration

    folder = Path(folder)
    res = folder / "results"
    res.mkdir(exist_ok=True)
    rig = load_rig(folder / "truth" / "rig.toml")
    cal = Calibration.from_rig(rig) if pose_sd is None else Calibration.from_rig(
        rig, rotation_sd=float(pose_sd[0]), translation_sd=float(pose_sd[1]))
    if pose_error_seed is not None:
        rng = np.random.default_rng([int(pose_error_seed), 7919])
        for name in sorted(cal.cameras):
            cam = cal.cameras[name]
            d = rng.multivariate_normal(np.zeros(6), cal.pose_cov[name])
            cal.cameras[name] = cam.with_pose(rodrigues(d[:3]) @ np.asarray(cam.R_cam_tunnel),
                                              np.asarray(cam.t_cam_tunnel) + d[3:])
    write_calibration(cal, res / "calibration.json")
    ts = json.loads((folder / "truth" / "sync.json").read_text())
    cams = {c: {"insertion_frame": v["insertion_frame"], "n_frames": v["n_frames"],
                "lit_first": v["lit_first_frame"]} for c, v in ts["cameras"].items()}
    atomic_write_text(res / "sync.json", json.dumps({"fps": ts["fps"], "cameras": cams}))
    return ts
