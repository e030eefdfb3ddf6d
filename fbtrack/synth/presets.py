"""The twin's flight presets: everything that differs between an easy, standard, hard and
reference (non-burning sphere) run, in one frozen :class:`FlightSettings`.

Phase durations scale with the run: flaming lasts ``min(7 s, 0.25 * seconds)`` and glowing
``min(21 s, 0.5 * seconds)`` (medians; the paper's medians are ~7 s and ~21 s), each with a
log-normal scatter between flights, and burning always ends by ``0.8 * seconds``; so a 20 s run
flames ~5 s, glows ~10 s and shows >= 4 s of burnout, and a run of 40 s or more has the paper's
durations.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from fbtrack.errors import InputError
from fbtrack.synth.burning import BurningSettings
from fbtrack.synth.operator import OperatorSettings

PRESETS = ("easy", "standard", "hard", "reference")

#: The reference body: a regulation table-tennis ball (ITTF: 40 mm, 2.7 g), a sphere of known
#: drag law (C_d(Re), physics.md 2.1), v_T ~ 9.2 m/s at 1.12 kg/m^3.
REFERENCE_SPHERE_DIAMETER = 0.040
REFERENCE_SPHERE_MASS = 0.0027


@dataclass(frozen=True)
class FlightSettings:
    """Everything a preset sets for :func:`fbtrack.synth.physics.simulate_flight`.

    Attributes
    ----------
    preset:
        Name of the preset these came from.
    duration:
        Run length after insertion, s.
    shape:
        ``"slab"`` (a bark sample, box L x W x D) or ``"sphere"`` (the reference ball).
    dt_store:
        Step of the stored flight, s (1/240).
    substeps:
        RK4 steps per stored step (the integration step is ``dt_store / substeps``).
    v_T0:
        If set, the body's initial terminal velocity, m/s (the drag coefficient is scaled to
        give it; mass and size are the sample's). None: from the sample and ``burning.cd``.
    insert_height:
        (lo, hi) uniform range of the release height through the hatch, m.
    insert_offset:
        (lo, hi) uniform range of the horizontal distance of the release point from the axis, m.
    insert_speed_sd:
        1-sigma of each component of the velocity given by the forceps at release, m/s.
    temperature_c, pressure_pa, humidity:
        Air state (deg C, Pa, relative humidity 0..1) for the air density.
    turbulence_time:
        Correlation time of the axial turbulence (OU process; its intensity is the true
        ``AirMapping.turbulence_intensity``), s.
    lateral_force_sd, lateral_force_time:
        1-sigma (m/s^2) and correlation time (s) of the random lateral forcing (OU, per axis).
    lift_gain:
        Peak lift of the tilted slab as a fraction of its weight at hover (acts perpendicular to
        the relative wind, in the plane of the wind and the slab normal; 0 for a sphere).
    restitution:
        Coefficient of restitution of a wall (or screen) bounce.
    wall_layer, wall_push:
        Thickness (m) of the fast near-wall layer and the push it gives a body entering it, at the
        wall, as a fraction of g (the tunnel's faster boundary layer keeps brands off the walls).
    spin_sd, spin_time:
        1-sigma (rad/s, per body axis L, W, D) and correlation time (s) of the angular velocity
        (OU process) that tumbles the body.
    burning:
        Burning model settings (:class:`fbtrack.synth.burning.BurningSettings`).
    operator:
        Fan operator settings (:class:`fbtrack.synth.operator.OperatorSettings`).
    ember_rate_flaming, ember_rate_glowing:
        Poisson rate of shed embers in each phase, 1/s.
    ember_v_T:
        (lo, hi) uniform range of an ember's terminal velocity, m/s.
    ember_size:
        (lo, hi) uniform range of an ember's size, m.
    ember_life:
        (lo, hi) uniform range of the e-folding time of an ember's brightness, s.
    sphere_diameter, sphere_mass:
        The reference sphere (m, kg), used when ``shape == "sphere"``.
    sphere_drag_sd:
        1-sigma of the reference sphere's true drag coefficient relative to the standard
        correlation (:func:`fbtrack.physics.sphere_drag_coefficient`): no real ball
        follows a correlation exactly (surface, seam, the correlation's own scatter), so the
        twin draws the run's factor and the experimenter, who computes v_T from the
        correlation, is off by it. 2 % on C_d is 1 % on v_T where C_d is constant (Re > 1000).
    repeated_frames:
        Per camera, how many frames after insertion the recorder fills with the previous
        picture, re-encoded with a regular timestamp (a frame lost in the camera; chosen by the
        seed, :func:`fbtrack.synth.experiment.repeated_frame_indices`). 0 in every preset:
        an opt-in failure mode (``synthesize(..., repeated_frames=n)``).
    """

    preset: str
    duration: float
    shape: str = "slab"
    dt_store: float = 1.0 / 240.0
    substeps: int = 5
    v_T0: float | None = None
    insert_height: tuple[float, float] = (0.3, 0.5)
    insert_offset: tuple[float, float] = (0.05, 0.15)
    insert_speed_sd: float = 0.15
    temperature_c: float = 20.0
    pressure_pa: float = 94_600.0
    humidity: float = 0.5
    turbulence_time: float = 0.3
    lateral_force_sd: float = 0.15
    lateral_force_time: float = 0.6
    lift_gain: float = 0.03
    restitution: float = 0.4
    wall_layer: float = 0.12
    wall_push: float = 0.3
    spin_sd: tuple[float, float, float] = (1.0, 1.0, 1.5)
    spin_time: float = 0.8
    burning: BurningSettings = field(default_factory=BurningSettings)
    operator: OperatorSettings = field(default_factory=OperatorSettings)
    ember_rate_flaming: float = 0.5
    ember_rate_glowing: float = 0.1
    ember_v_T: tuple[float, float] = (0.5, 2.0)
    ember_size: tuple[float, float] = (0.002, 0.005)
    ember_life: tuple[float, float] = (0.4, 1.5)
    sphere_diameter: float = REFERENCE_SPHERE_DIAMETER
    sphere_mass: float = REFERENCE_SPHERE_MASS
    sphere_drag_sd: float = 0.0
    repeated_frames: int = 0

    @property
    def dt_sim(self) -> float:
        """Integration step, s."""
        return self.dt_store / self.substeps


def _burning_for(seconds: float, **kw: object) -> BurningSettings:
    return BurningSettings(flaming_duration=min(7.0, 0.25 * seconds),
                           glowing_duration=min(21.0, 0.5 * seconds), **kw)


def preset_settings(preset: str, seconds: float) -> FlightSettings:
    """The settings of a named preset for a run of ``seconds`` s after insertion.

    * ``easy``: gentle flight (slow tumble, weak lateral forcing, a careful operator with a
      small initial error), few embers, no re-flaming.
    * ``standard``: the paper's typical run: moderate tumble and lateral motion, ~4 % initial fan
      error, some embers.
    * ``hard``: fast tumbling with tumble-dependent v_T, strong glide and lateral forcing (wall
      contacts), re-flaming (12 %), many embers, a larger initial error and a slower operator.
    * ``reference``: a non-burning 40 mm, 2.7 g table-tennis ball (v_T from C_d(Re)), spinning
      arbitrarily, phase ``burnout`` throughout, no embers.

    Raises :class:`fbtrack.errors.InputError` on an unknown preset or ``seconds <= 0``.
    """
    if not isinstance(preset, str) or preset not in PRESETS:
        raise InputError(f"unknown preset {preset!r}: choose one of {', '.join(PRESETS)}")
    try:
        seconds = float(seconds)
    except (TypeError, ValueError):
        raise InputError(f"--seconds must be a number, got {seconds!r}") from None
    if not seconds > 0 or seconds == float("inf"):
        raise InputError(f"--seconds must be a finite duration > 0 s, got {seconds!r}")
    base = FlightSettings(preset=preset, duration=seconds, burning=_burning_for(seconds))
    if preset == "easy":
        return replace(
            base,
            insert_offset=(0.03, 0.08),
            insert_speed_sd=0.05,
            lateral_force_sd=0.05,
            lift_gain=0.01,
            spin_sd=(0.3, 0.3, 0.6),
            spin_time=1.5,
            ember_rate_flaming=0.15,
            ember_rate_glowing=0.0,
            operator=OperatorSettings(initial_error=0.02, reaction_delay=0.8, band=(0.55, 1.05)),
        )
    if preset == "standard":
        return base
    if preset == "hard":
        return replace(
            base,
            insert_offset=(0.10, 0.22),
            insert_speed_sd=0.3,
            lateral_force_sd=0.5,
            lateral_force_time=0.4,
            lift_gain=0.10,
            restitution=0.5,
            wall_layer=0.08,
            wall_push=0.25,
            spin_sd=(3.0, 3.0, 4.0),
            spin_time=0.5,
            burning=_burning_for(seconds, duration_jitter=0.3, tumble_modulation=0.3,
                                 reflame_probability=0.12),
            ember_rate_flaming=3.0,
            ember_rate_glowing=0.6,
            ember_v_T=(0.3, 3.0),
            operator=OperatorSettings(initial_error=0.08, reaction_delay=1.2, delay_jitter=0.5,
                                      min_interval=(2.0, 3.5), band=(0.45, 1.2)),
        )
    # reference: the non-burning sphere.
    return replace(
        base,
        shape="sphere",
        insert_offset=(0.03, 0.10),
        insert_speed_sd=0.1,
        lateral_force_sd=0.1,
        lift_gain=0.0,
        spin_sd=(2.0, 2.0, 2.0),
        spin_time=1.0,
        burning=BurningSettings(burning=False, cd=0.44),
        sphere_drag_sd=0.02,
        ember_rate_flaming=0.0,
        ember_rate_glowing=0.0,
        operator=OperatorSettings(initial_error=0.03),
    )
