"""The twin's flight physics: a burning bark slab (or the reference sphere) in the tunnel's air.

Translation (tunnel frame, SI; physics.md 2.1-2.3), integrated with RK4 at ``dt_store/substeps``
and stored at ``dt_store`` (1/240 s):

* vertical: ``dv_z/dt = g ((u - v_z)|u - v_z| / v_T^2 - 1)``, ``u = u(z, f_eff(t)) (1 + I n(t))``:
  the true air mapping at the effective fan ``f_eff`` (the operator's logged steps through the
  flow lag) with axial turbulence ``n(t)`` (unit OU process, intensity ``I``);
* lateral: quasi-steady drag on the lateral relative velocity at rate ``g |w| / v_T^2`` (``w`` the
  air velocity relative to the body), a lift of the tilted slab perpendicular to ``w`` (normal
  force on a plate: ``~ 2 L g (|w|/v_T)^2 (n.w^)(n - (n.w^)w^)`` with ``n`` the slab normal, peak
  ``L g`` at 45 deg), a random OU force, a push inside the fast near-wall layer, and bounces with
  restitution when the box touches a wall (the section diverges: half side s(z)/2) or the screen.

Rotation: the body-frame angular velocity is an OU process per body axis; the quaternion is its
exact product integral. Burning (mass, size, v_T(t), flame, glow, phases) is in
:mod:`fbtrack.synth.burning`, the fan operator in :mod:`fbtrack.synth.operator`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from fbtrack.errors import InputError
from fbtrack.geometry.tunnel import AirMapping, Tunnel
from fbtrack.models import Sample, load_sample
from fbtrack.physics import (
    GRAVITY,
    air_density,
    reference_sphere_v_T,
    sphere_drag_coefficient,
)
from fbtrack.synth.burning import (
    BURNOUT,
    FLAMING,
    GLOWING,
    PHASES,
    BurnSchedule,
    ar1,
    draw_schedule,
    flame_intensity,
    glow_intensity,
    mean_projected_area,
    terminal_velocity,
    vertical_projected_area,
)
from fbtrack.synth.operator import FanOperator, effective_fan, fan_setting
from fbtrack.synth.presets import FlightSettings, preset_settings

__all__ = [
    "Ember",
    "Flight",
    "FlightSettings",
    "air_density",
    "flight_from_path",
    "preset_settings",
    "quaternion_matrix",
    "reference_sphere_v_T",
    "simulate_flight",
    "sphere_drag_coefficient",
]

# Shared with the estimator (a reference run's known v_T): fbtrack.physics.
G = GRAVITY

# ---------------------------------------------------------------------------------------------
# Quaternions (w, x, y, z), body -> tunnel
# ---------------------------------------------------------------------------------------------
def quaternion_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of quaternions (..., 4) (w, x, y, z)."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def quaternion_from_rotvec(rv: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) of rotation vectors (..., 3) (axis times angle, rad)."""
    rv = np.asarray(rv, float)
    angle = np.linalg.norm(rv, axis=-1)
    half = 0.5 * angle
    # sin(x/2)/x with its series near 0.
    k = np.where(angle > 1e-8, np.sin(half) / np.where(angle > 1e-8, angle, 1.0),
                 0.5 - angle**2 / 48.0)
    return np.concatenate([np.cos(half)[..., None], k[..., None] * rv], axis=-1)


def quaternion_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4) (w, x, y, z): column i is body
    axis i in the tunnel frame (``p_tunnel = R @ p_body``)."""
    q = np.asarray(q, float)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], axis=-2)


def _prefix_product(q: np.ndarray) -> np.ndarray:
    """Running products q_0 q_1 ... q_k (k = 0..M-1) of quaternions (M, 4), by doubling
    (log2 M vectorised passes instead of M sequential products)."""
    out = q.copy()
    step = 1
    while step < len(out):
        out[step:] = quaternion_multiply(out[:-step], out[step:])
        step *= 2
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def _ou(rng: np.random.Generator, n: int, dt: float, tau: float, sd: float,
        dims: int = 1) -> np.ndarray:
    """Stationary Ornstein-Uhlenbeck samples (n, dims) at step dt: correlation time tau (s),
    standard deviation sd (exact AR(1) discretisation)."""
    if sd == 0.0 or n == 0:
        return np.zeros((n, dims))
    return sd * ar1(rng.standard_normal((n, dims)), math.exp(-dt / tau))


def _tumble(rng: np.random.Generator, n: int, dt: float, spin_sd: tuple[float, float, float],
            spin_time: float, q0: np.ndarray) -> np.ndarray:
    """Orientations (n, 4) at step dt from q0 under an OU body-frame angular velocity."""
    omega = np.concatenate([_ou(rng, n - 1, dt, spin_time, s) for s in spin_sd], axis=1)
    steps = quaternion_from_rotvec(omega * dt)
    # Body-frame rates: q_{k+1} = q_k * dq_k.
    return _prefix_product(np.concatenate([q0[None, :], steps], axis=0))


def _random_attitude(rng: np.random.Generator, tilt_sd: float | None) -> np.ndarray:
    """Initial orientation: random yaw and a tilt of ~tilt_sd rad (None: uniform on SO(3))."""
    if tilt_sd is None:
        q = rng.standard_normal(4)
        return q / np.linalg.norm(q)
    yaw = quaternion_from_rotvec(np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi)]))
    tilt = quaternion_from_rotvec(np.array([*(tilt_sd * rng.standard_normal(2)), 0.0]))
    return quaternion_multiply(yaw, tilt)


# ---------------------------------------------------------------------------------------------
# Results
# ---------------------------------------------------------------------------------------------
@dataclass
class Ember:
    """A shed burning fragment that moves independently.

    ``times`` (M,) s since insertion on the flight's grid, ``positions`` (M, 3) m (tunnel frame),
    ``brightness`` (M,) 0..1, ``size`` m, ``v_T`` its terminal velocity (m/s).
    """

    times: np.ndarray
    positions: np.ndarray
    brightness: np.ndarray
    size: float
    v_T: float = 0.0


@dataclass
class Flight:
    """A simulated flight, stored at a uniform step (1/240 s) from insertion (t = 0).

    Arrays (N = number of stored times): ``times`` (N,) s; ``position``, ``velocity``,
    ``acceleration`` (N, 3) m, m/s, m/s^2 (tunnel frame, centre of the body); ``orientation``
    (N, 4) unit quaternion (w, x, y, z) body -> tunnel (body x along L, y along W, z along D);
    ``dims`` (N, 3) current L, W, D (m); ``v_T`` (N,) m/s the terminal velocity in force;
    ``mass`` (N,) kg; ``air_speed`` (N,) m/s on the axis at the body's height incl. lag and
    turbulence; ``fan`` (N,) % as set (step function); ``phase`` (N,) str; ``flame``, ``glow``
    (N,) 0..1. ``fan_events`` is the operator's log [(time s, setting %)], first at t = 0.

    Extra truth: ``fan_effective`` (N,) % the setting the air follows (through the lag);
    ``rho_air`` kg/m^3; ``wall_hits`` [(time s, "front"|"back"|"left"|"right"|"screen"|"exit")]
    (impacts, one per face per 0.2 s);
    ``burn`` the drawn :class:`~fbtrack.synth.burning.BurnSchedule` (None for a given path with
    a fixed phase); ``seed``.
    """

    times: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    orientation: np.ndarray
    dims: np.ndarray
    v_T: np.ndarray
    mass: np.ndarray
    air_speed: np.ndarray
    fan: np.ndarray
    phase: np.ndarray
    flame: np.ndarray
    glow: np.ndarray
    fan_events: list[tuple[float, float]]
    embers: list[Ember]
    shape: str
    fan_effective: np.ndarray | None = None
    rho_air: float = float("nan")
    wall_hits: list[tuple[float, str]] = field(default_factory=list)
    burn: BurnSchedule | None = None
    seed: int = 0

    @property
    def dt(self) -> float:
        """Storage step, s."""
        return float(self.times[1] - self.times[0])

    @property
    def duration(self) -> float:
        """Last stored time, s."""
        return float(self.times[-1])

    def at(self, t: np.ndarray) -> dict[str, np.ndarray]:
        """Fields at times t (M,) s (clamped to the flight): ``position``, ``velocity``,
        ``acceleration``, ``dims``, ``mass``, ``flame``, ``glow``, ``v_T``, ``air_speed``
        (linear), ``orientation`` (normalised lerp, (M, 4)), ``fan`` (the logged setting, hold),
        ``phase`` (nearest stored time), and ``time`` itself."""
        t = np.atleast_1d(np.asarray(t, float))
        x = np.clip((t - self.times[0]) / self.dt, 0.0, len(self.times) - 1.0)
        i0 = np.minimum(np.floor(x).astype(int), len(self.times) - 2)
        w = (x - i0)[:, None]
        out: dict[str, np.ndarray] = {"time": t}

        def lerp(a: np.ndarray) -> np.ndarray:
            a2 = a if a.ndim == 2 else a[:, None]
            r = (1.0 - w) * a2[i0] + w * a2[i0 + 1]
            return r if a.ndim == 2 else r[:, 0]

        for name in ("position", "velocity", "acceleration", "dims", "mass", "flame", "glow",
                     "v_T", "air_speed"):
            out[name] = lerp(getattr(self, name))
        q0, q1 = self.orientation[i0], self.orientation[i0 + 1]
        q1 = np.where(np.sum(q0 * q1, axis=1, keepdims=True) < 0, -q1, q1)
        q = (1.0 - w) * q0 + w * q1
        out["orientation"] = q / np.linalg.norm(q, axis=1, keepdims=True)
        out["fan"] = fan_setting(self.fan_events, t)
        out["phase"] = self.phase[np.rint(x).astype(int)]
        return out

    def phase_intervals(self) -> list[tuple[str, float, float]]:
        """Phases as (label, start s, end s) segments in time order, from the stored labels."""
        change = np.flatnonzero(self.phase[1:] != self.phase[:-1]) + 1
        starts = np.concatenate([[0], change])
        ends = np.concatenate([change, [len(self.phase) - 1]])
        return [(str(self.phase[a]), float(self.times[a]), float(self.times[b]))
                for a, b in zip(starts, ends, strict=True)]

    def phase_durations(self) -> dict[str, float]:
        """Total time (s) in each phase (sums of segments, re-flaming included)."""
        total = dict.fromkeys(PHASES, 0.0)
        for label, a, b in self.phase_intervals():
            total[label] += b - a
        return total


# ---------------------------------------------------------------------------------------------
# Simulation
# ---------------------------------------------------------------------------------------------
def _sphere_sample(settings: FlightSettings) -> Sample:
    d = settings.sphere_diameter
    return Sample(id="reference-sphere", L=d, W=d, D=d, wet_mass=settings.sphere_mass,
                  moisture_content=0.0)


def _check_settings(settings: FlightSettings) -> None:
    if not settings.duration > 0 or not np.isfinite(settings.duration):
        raise InputError(f"flight duration must be > 0 s, got {settings.duration!r}")
    if settings.shape not in ("slab", "sphere"):
        raise InputError(f"shape must be 'slab' or 'sphere', got {settings.shape!r}")
    if not settings.dt_store > 0 or settings.substeps < 1:
        raise InputError("dt_store must be > 0 and substeps >= 1")
    if not 0 <= settings.sphere_drag_sd <= 0.2:
        raise InputError(f"sphere_drag_sd must be in [0, 0.2], got {settings.sphere_drag_sd!r}")
    if settings.v_T0 is not None and not settings.v_T0 > 0:
        raise InputError(f"v_T0 must be > 0 m/s, got {settings.v_T0!r}")


def _n_store(duration: float, dt: float) -> int:
    return int(math.floor(duration / dt + 1e-9)) + 1


def simulate_flight(tunnel: Tunnel, sample: Sample | None, settings: FlightSettings,
                    air: AirMapping | None = None, seed: int = 0) -> Flight:
    """Simulate one flight from insertion to ``settings.duration``.

    Parameters
    ----------
    tunnel:
        The tunnel; its ``air`` is the prior mapping, which the operator believes.
    sample:
        The bark sample (None: the first sample of the built-in table; ignored for the
        reference sphere, whose mass and diameter are in ``settings``).
    settings:
        From :func:`fbtrack.synth.presets.preset_settings`, possibly modified.
    air:
        The TRUE air mapping of this run (default ``tunnel.air``).
    seed:
        Seed of every random draw (independent streams per component).
    """
    _check_settings(settings)
    air = air or tunnel.air
    # Children 0-7 are the same for any spawn count: a stream added at the end leaves the
    # others' draws as they were.
    streams = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(9)]
    rng_burn, rng_tumble, rng_turb, rng_lat, rng_op, rng_ins, rng_app, rng_emb, rng_drag = \
        streams
    sphere = settings.shape == "sphere"
    if sphere:
        sample = _sphere_sample(settings)
    elif sample is None:
        sample = load_sample()
    rho = air_density(settings.temperature_c, settings.pressure_pa, settings.humidity)

    dt = settings.dt_store
    n_store = _n_store(settings.duration, dt)
    sub = settings.substeps
    h = dt / sub
    n_sim = (n_store - 1) * sub
    n_half = 2 * n_sim + 1
    hh = h / 2.0
    t_half = np.arange(n_half) * hh

    # --- burning, size, drag area on the half-step grid ------------------------------------
    burning = replace(settings.burning, burning=settings.burning.burning and not sphere)
    schedule = draw_schedule(sample, burning, settings.duration, rng_burn)
    mass_h = schedule.mass(t_half)
    dims_h = schedule.dims(t_half)

    # --- orientation ------------------------------------------------------------------------
    q0 = _random_attitude(rng_tumble, None if sphere else 0.3)
    quat_h = _tumble(rng_tumble, n_half, hh, settings.spin_sd, settings.spin_time, q0)
    R_h = quaternion_matrix(quat_h)
    normal_h = R_h[:, :, 2]
    # Half extent of the box along each tunnel axis (its support function).
    ext_h = 0.5 * np.einsum("nij,nj->ni", np.abs(R_h), dims_h)

    if sphere:
        # The ball's true drag departs from the correlation by a draw of its own stream.
        factor = 1.0 + settings.sphere_drag_sd * float(rng_drag.standard_normal())
        v_T_const = reference_sphere_v_T(settings.sphere_mass, settings.sphere_diameter, rho,
                                         drag_factor=max(factor, 0.5))
        if settings.v_T0 is not None:
            v_T_const = settings.v_T0
        v_T_h = np.full(n_half, v_T_const)
    else:
        cd_area = burning.cd * mean_projected_area(dims_h)
        v_T_h = terminal_velocity(mass_h, cd_area, rho)
        if settings.v_T0 is not None:
            v_T_h *= settings.v_T0 / v_T_h[0]
        if burning.tumble_modulation > 0:
            ratio = mean_projected_area(dims_h) / vertical_projected_area(dims_h, R_h)
            mod = ratio ** (0.5 * burning.tumble_modulation)
            v_T_h *= mod / mod.mean()
    gvt2_h = G / v_T_h**2

    # --- air: turbulence and lateral forcing ------------------------------------------------
    turb_h = 1.0 + air.turbulence_intensity * _ou(rng_turb, n_half, hh,
                                                  settings.turbulence_time, 1.0)[:, 0]
    lat_h = _ou(rng_lat, n_half, hh, settings.lateral_force_time, settings.lateral_force_sd, 2)

    # --- insertion and the operator ---------------------------------------------------------
    op = FanOperator(tunnel, settings.operator, rng_op, time_quantum=h)
    fan0 = op.initial_setting(float(v_T_h[0]))
    z_start = float(rng_ins.uniform(*settings.insert_height))
    r_start = float(rng_ins.uniform(*settings.insert_offset))
    ang = float(rng_ins.uniform(0, 2 * np.pi))
    v_start = settings.insert_speed_sd * rng_ins.standard_normal(3)
    state = [r_start * math.cos(ang), r_start * math.sin(ang), z_start, *v_start.tolist()]

    pos, vel, acc, hits = _integrate(
        tunnel, air, settings, op, fan0, state, h, sub, n_store,
        gvt2_h.tolist(), turb_h.tolist(), lat_h[:, 0].tolist(), lat_h[:, 1].tolist(),
        normal_h[:, 0].tolist(), normal_h[:, 1].tolist(), normal_h[:, 2].tolist(),
        ext_h[:, 0].tolist(), ext_h[:, 1].tolist(), ext_h[:, 2].tolist(),
        0.0 if sphere else settings.lift_gain)

    # --- stored fields ----------------------------------------------------------------------
    times = np.arange(n_store) * dt
    k = np.arange(n_store) * 2 * sub  # stored times on the half-step grid
    events = [e for e in op.events if e[0] <= times[-1] + 1e-12]
    f_eff = effective_fan(events, times, air.flow_lag)
    air_speed = tunnel.air_speed(pos[:, 2], f_eff, air) * turb_h[k]
    phase = schedule.phase(times)
    flame = flame_intensity(schedule, times, burning, rng_app)
    glow = glow_intensity(schedule, times, burning, rng_app)
    flight = Flight(
        times=times, position=pos, velocity=vel, acceleration=acc, orientation=quat_h[k],
        dims=dims_h[k], v_T=v_T_h[k], mass=mass_h[k], air_speed=air_speed,
        fan=fan_setting(events, times), phase=phase, flame=flame, glow=glow,
        fan_events=list(events), embers=[], shape="sphere" if sphere else "slab",
        fan_effective=f_eff, rho_air=rho, wall_hits=hits, burn=schedule, seed=seed,
    )
    flight.embers = _shed_embers(flight, tunnel, air, settings, rng_emb)
    return flight


def _integrate(tunnel: Tunnel, air: AirMapping, settings: FlightSettings, op: FanOperator,
               fan0: float, state: list[float], h: float, sub: int, n_store: int,
               gvt2: list[float], turb: list[float], fxl: list[float], fyl: list[float],
               nxl: list[float], nyl: list[float], nzl: list[float], exl: list[float],
               eyl: list[float], ezl: list[float], lift: float,
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[tuple[float, str]]]:
    """RK4 of the translational ODE with the operator in the loop (plain floats: ~10x faster
    than numpy on a 6-vector). Inputs are lists on the half-step grid (index 2*i at step i)."""
    g = G
    s0, tt2 = tunnel.side_base, 2.0 * tunnel.tan_theta
    sref = s0 + tt2 * air.z_ref
    cf, cs = air.core_factor, air.core_slope
    gain, off = air.fan_gain, air.fan_offset
    lag = air.flow_lag
    length = tunnel.length
    e = settings.restitution
    layer, push = settings.wall_layer, settings.wall_push * g
    sqrt, exp, copysign = math.sqrt, math.exp, math.copysign

    def deriv(x: float, y: float, z: float, vx: float, vy: float, vz: float, U: float,
              j: int) -> tuple[float, float, float]:
        s = s0 + tt2 * z
        r = sref / s
        u = (cf + cs * z) * U * r * r
        wz = u - vz
        gv = gvt2[j]
        az = gv * wz * abs(wz) - g
        wm = sqrt(vx * vx + vy * vy + wz * wz)
        rate = gv * wm
        ax = fxl[j] - rate * vx
        ay = fyl[j] - rate * vy
        if lift > 0.0 and wm > 1e-9:
            nx, ny, nz = nxl[j], nyl[j], nzl[j]
            ndw = (nz * wz - nx * vx - ny * vy) / wm
            c = 2.0 * lift * gv * wm * wm * ndw
            ax += c * (nx + ndw * vx / wm)
            ay += c * (ny + ndw * vy / wm)
        if layer > 0.0:
            hw = 0.5 * s
            d = hw - abs(x) - exl[j]
            if d < layer:
                ax -= push * (1.0 - max(d, 0.0) / layer) ** 2 * copysign(1.0, x)
            d = hw - abs(y) - eyl[j]
            if d < layer:
                ay -= push * (1.0 - max(d, 0.0) / layer) ** 2 * copysign(1.0, y)
        return ax, ay, az

    x, y, z, vx, vy, vz = state
    pos = np.empty((n_store, 3))
    vel = np.empty((n_store, 3))
    acc = np.empty((n_store, 3))
    hits: list[tuple[float, str]] = []
    last_hit: dict[str, float] = {}

    def hit(t: float, face: str) -> None:
        # One contact per face per 0.2 s: a brand resting or chattering on a surface (its extent
        # changes as it tumbles) counts once.
        if t - last_hit.get(face, -1.0) > 0.2:
            hits.append((t, face))
        last_hit[face] = t

    f_set, f_e0, t_e = fan0, fan0, 0.0
    pending: list[tuple[int, float]] = []
    i = 0
    for kstore in range(n_store):
        t = i * h
        pos[kstore] = (x, y, z)
        vel[kstore] = (vx, vy, vz)
        if kstore > 0:
            change = op.observe(t, z, vz)
            if change is not None:
                pending.append((int(round(change[0] / h)), change[1]))
        if kstore == n_store - 1:
            break
        for _ in range(sub):
            t = i * h
            if pending and pending[0][0] <= i:
                _, new = pending.pop(0)
                f_e0 = f_set + (f_e0 - f_set) * exp(-(t - t_e) / lag) if lag > 0 else new
                t_e, f_set = t, new
            if lag > 0.0:
                d0 = f_e0 - f_set
                fa = f_set + d0 * exp(-(t - t_e) / lag)
                fb = f_set + d0 * exp(-(t + 0.5 * h - t_e) / lag)
                fc = f_set + d0 * exp(-(t + h - t_e) / lag)
            else:
                fa = fb = fc = f_set
            j = 2 * i
            Ua = (gain * fa + off) * turb[j]
            Ub = (gain * fb + off) * turb[j + 1]
            Uc = (gain * fc + off) * turb[j + 2]
            a1x, a1y, a1z = deriv(x, y, z, vx, vy, vz, Ua, j)
            if i % sub == 0:
                acc[kstore] = (a1x, a1y, a1z)
            hh = 0.5 * h
            x2, y2, z2 = x + hh * vx, y + hh * vy, z + hh * vz
            u2x, u2y, u2z = vx + hh * a1x, vy + hh * a1y, vz + hh * a1z
            a2x, a2y, a2z = deriv(x2, y2, z2, u2x, u2y, u2z, Ub, j + 1)
            x3, y3, z3 = x + hh * u2x, y + hh * u2y, z + hh * u2z
            u3x, u3y, u3z = vx + hh * a2x, vy + hh * a2y, vz + hh * a2z
            a3x, a3y, a3z = deriv(x3, y3, z3, u3x, u3y, u3z, Ub, j + 1)
            x4, y4, z4 = x + h * u3x, y + h * u3y, z + h * u3z
            u4x, u4y, u4z = vx + h * a3x, vy + h * a3y, vz + h * a3z
            a4x, a4y, a4z = deriv(x4, y4, z4, u4x, u4y, u4z, Uc, j + 2)
            h6 = h / 6.0
            x += h6 * (vx + 2 * u2x + 2 * u3x + u4x)
            y += h6 * (vy + 2 * u2y + 2 * u3y + u4y)
            z += h6 * (vz + 2 * u2z + 2 * u3z + u4z)
            vx += h6 * (a1x + 2 * a2x + 2 * a3x + a4x)
            vy += h6 * (a1y + 2 * a2y + 2 * a3y + a4y)
            vz += h6 * (a1z + 2 * a2z + 2 * a3z + a4z)
            i += 1
            # Contacts: reflect the overshoot and the normal velocity, with restitution.
            j = 2 * i
            lim = 0.5 * (s0 + tt2 * z) - exl[j]
            if abs(x) > lim:
                side = copysign(1.0, x)
                x = side * (lim - e * (abs(x) - lim))
                if vx * side > 0:
                    vx = -e * vx
                    hit(i * h, "right" if side > 0 else "left")
            lim = 0.5 * (s0 + tt2 * z) - eyl[j]
            if abs(y) > lim:
                side = copysign(1.0, y)
                y = side * (lim - e * (abs(y) - lim))
                if vy * side > 0:
                    vy = -e * vy
                    hit(i * h, "back" if side > 0 else "front")
            lim = ezl[j]
            if z < lim:
                z = lim + e * (lim - z)
                if vz < 0:
                    vz = -e * vz
                    hit(i * h, "screen")
            elif z > length - lim:
                z = length - lim - e * (z - length + lim)
                if vz > 0:
                    vz = -e * vz
                    hit(i * h, "exit")
    # Acceleration at the last stored time.
    n_last = n_store - 1
    t_last = n_last * sub * h
    f_last = f_set + (f_e0 - f_set) * exp(-(t_last - t_e) / lag) if lag > 0 else f_set
    j = 2 * n_last * sub
    acc[n_last] = deriv(x, y, z, vx, vy, vz, (gain * f_last + off) * turb[j], j)
    return pos, vel, acc, hits


# ---------------------------------------------------------------------------------------------
# Embers
# ---------------------------------------------------------------------------------------------
def _shed_embers(flight: Flight, tunnel: Tunnel, air: AirMapping, settings: FlightSettings,
                 rng: np.random.Generator, max_life: float = 4.0) -> list[Ember]:
    """Embers shed as a Poisson process (rate by phase) from the body; each is carried by the
    air with its own small v_T (vertical drag law, lateral drag and a small random walk) until
    its brightness fades below 0.02, it leaves the exit, or the run ends."""
    times, dt = flight.times, flight.dt
    rate = np.where(flight.phase == FLAMING, settings.ember_rate_flaming,
                    np.where(flight.phase == GLOWING, settings.ember_rate_glowing, 0.0))
    counts = rng.poisson(rate * dt)
    starts = np.repeat(np.arange(len(times)), counts)
    f_eff = flight.fan_effective if flight.fan_effective is not None else flight.fan
    embers = []
    s0, tt2 = tunnel.side_base, 2.0 * tunnel.tan_theta
    sref = s0 + tt2 * air.z_ref
    sqrt, exp = math.sqrt, math.exp
    cf, cs = air.core_factor, air.core_slope

    def accel(zz: float, ux: float, uy: float, uz: float, U: float,
              gv: float) -> tuple[float, float, float]:
        r = sref / (s0 + tt2 * zz)
        wz = (cf + cs * zz) * U * r * r - uz
        wm = sqrt(ux * ux + uy * uy + wz * wz)
        return -gv * wm * ux, -gv * wm * uy, gv * wz * abs(wz) - G

    for k0 in starts.tolist():
        vt = float(rng.uniform(*settings.ember_v_T))
        size = float(rng.uniform(*settings.ember_size))
        life = float(rng.uniform(*settings.ember_life))
        b0 = float(rng.uniform(0.6, 1.0))
        offset = (rng.uniform(-0.5, 0.5, 3) * flight.dims[k0]).tolist()
        x, y, z = (flight.position[k0] + offset).tolist()
        vx, vy, vz = (flight.velocity[k0] + 0.3 * rng.standard_normal(3)).tolist()
        n_max = min(len(times) - k0, int(max_life / dt) + 1)
        kicks = (0.4 * math.sqrt(dt) * rng.standard_normal((n_max, 2))).tolist()
        gv = G / vt**2
        pts, bright = [], []
        for m in range(n_max):
            b = b0 * exp(-m * dt / life)
            if b < 0.02 or z > tunnel.length:
                break
            pts.append((x, y, z))
            bright.append(b)
            U = air.fan_gain * float(f_eff[k0 + m]) + air.fan_offset
            # Midpoint (RK2) step: the ember's response time v_T/g >= 0.03 s >> dt/2.
            a1 = accel(z, vx, vy, vz, U, gv)
            hd = 0.5 * dt
            a2 = accel(z + hd * vz, vx + hd * a1[0], vy + hd * a1[1], vz + hd * a1[2], U, gv)
            x += dt * (vx + hd * a1[0])
            y += dt * (vy + hd * a1[1])
            z += dt * (vz + hd * a1[2])
            vx += dt * a2[0] + kicks[m][0]
            vy += dt * a2[1] + kicks[m][1]
            vz += dt * a2[2]
            lim = 0.5 * (s0 + tt2 * z) - 0.5 * size
            if abs(x) > lim:
                x, vx = math.copysign(lim, x), -0.3 * vx
            if abs(y) > lim:
                y, vy = math.copysign(lim, y), -0.3 * vy
            z = max(z, 0.5 * size)
        if len(pts) >= 2:
            embers.append(Ember(times=times[k0:k0 + len(pts)].copy(), positions=np.array(pts),
                                brightness=np.array(bright), size=size, v_T=vt))
    return embers


# ---------------------------------------------------------------------------------------------
# A given path
# ---------------------------------------------------------------------------------------------
def flight_from_path(times: np.ndarray, positions: np.ndarray, sample: Sample | None = None,
                     phase: str | None = "flaming", settings: FlightSettings | None = None,
                     tunnel: Tunnel | None = None, air: AirMapping | None = None,
                     fan: float | None = None, noise: float = 0.0, seed: int = 0) -> Flight:
    """A Flight along a given 3D path (for ``fbtrack synth --trajectory FILE``).

    Parameters
    ----------
    times, positions:
        (K,) s since insertion, strictly increasing, starting at or before 1/240 s; (K, 3) m in
        the tunnel frame, inside the section. K >= 6.
    sample:
        The sample (size, mass; default: the first of the built-in table).
    phase:
        A phase held for the whole path (``flaming``, ``glowing`` or ``burnout``, mass and size
        constant), or None for the burning schedule of ``settings`` (mass loss, phases).
    settings:
        Appearance, tumble and embers (default: the ``easy`` preset for the path's duration, a
        gentle tumble).
    tunnel, air:
        The tunnel (default: built-in) and the true air mapping (default ``tunnel.air``).
    fan:
        Constant fan setting (%); default: the setting that holds the sample's initial v_T at the
        path's median height.
    noise:
        1-sigma position noise of the path (m): the smoothing of the quintic spline (0 =
        interpolate). Velocity and acceleration are the spline's derivatives.

    The stored ``v_T`` is the one the drag law needs for this path under the fan,
    ``|u - v_z| / sqrt(1 + a_z/g)`` (physics.md 2.3; ``1 + a_z/g`` floored at 0.05), so that the
    path is a solution of the vertical model; ``mass``/``dims`` are for appearance.
    """
    from scipy.interpolate import make_splrep

    from fbtrack.models import load_tunnel

    t_in = np.asarray(times, float)
    p_in = np.asarray(positions, float)
    if t_in.ndim != 1 or p_in.shape != (len(t_in), 3):
        raise InputError(f"trajectory: need times (K,) and positions (K, 3), got {t_in.shape} "
                         f"and {p_in.shape}")
    if len(t_in) < 6:
        raise InputError(f"trajectory: need at least 6 points, got {len(t_in)}")
    if not (np.all(np.isfinite(t_in)) and np.all(np.isfinite(p_in))):
        raise InputError("trajectory: times and positions must be finite (no NaN)")
    if np.any(np.diff(t_in) <= 0):
        bad = int(np.flatnonzero(np.diff(t_in) <= 0)[0]) + 1
        raise InputError(f"trajectory: times must be strictly increasing (row {bad})")
    tunnel = tunnel or load_tunnel()
    air = air or tunnel.air
    if not np.all(tunnel.contains(p_in)):
        bad = int(np.flatnonzero(~tunnel.contains(p_in))[0])
        raise InputError(f"trajectory: point {bad} {p_in[bad].tolist()} is outside the working "
                         "section")
    settings = settings or preset_settings("easy", float(t_in[-1]))
    _check_settings(settings)
    dt = settings.dt_store
    if t_in[0] > dt + 1e-12:
        raise InputError(f"trajectory: must start at insertion (t = 0), starts at {t_in[0]} s")
    if phase is not None and phase not in PHASES:
        raise InputError(f"trajectory: phase must be one of {PHASES} or None, got {phase!r}")
    sphere = settings.shape == "sphere"
    if sphere:
        sample = _sphere_sample(settings)
    elif sample is None:
        sample = load_sample()
    streams = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(4)]
    rng_burn, rng_tumble, rng_app, rng_emb = streams

    t = np.arange(_n_store(float(t_in[-1]), dt)) * dt
    smooth = len(t_in) * noise**2
    pos = np.empty((len(t), 3))
    vel = np.empty((len(t), 3))
    acc = np.empty((len(t), 3))
    for ax in range(3):
        spl = make_splrep(t_in, p_in[:, ax], k=5, s=smooth)
        pos[:, ax] = spl(t)
        vel[:, ax] = spl.derivative(1)(t)
        acc[:, ax] = spl.derivative(2)(t)

    burning = replace(settings.burning, burning=settings.burning.burning and not sphere)
    schedule = draw_schedule(sample, burning, float(t[-1]), rng_burn)
    if phase == FLAMING and not sphere:
        schedule = replace(schedule, burning=True, t_flame_out=np.inf, t_burnout=np.inf,
                           tau_f=np.inf, reflame=())
    elif phase == GLOWING and not sphere:
        schedule = replace(schedule, burning=True, t_flame_out=0.0, t_burnout=np.inf,
                           m_char=schedule.m0, glow_rate=0.0, reflame=())
    elif phase == BURNOUT or sphere:
        schedule = replace(schedule, burning=False)
    q0 = _random_attitude(rng_tumble, None if sphere else 0.3)
    quat = _tumble(rng_tumble, len(t), dt, settings.spin_sd, settings.spin_time, q0)
    rho = air_density(settings.temperature_c, settings.pressure_pa, settings.humidity)
    mass = schedule.mass(t)
    dims = schedule.dims(t)
    if sphere:
        v_T0 = reference_sphere_v_T(settings.sphere_mass, settings.sphere_diameter, rho)
    else:
        v_T0 = float(terminal_velocity(mass[0], burning.cd * mean_projected_area(dims[0]), rho))
    if fan is None:
        fan = tunnel.fan_for_hover(v_T0, float(np.median(pos[:, 2])), air)
    fan = float(fan)
    air_speed = tunnel.air_speed(pos[:, 2], fan, air)
    v_T = np.abs(air_speed - vel[:, 2]) / np.sqrt(np.maximum(1.0 + acc[:, 2] / G, 0.05))
    events = [(0.0, fan)]
    flight = Flight(
        times=t, position=pos, velocity=vel, acceleration=acc, orientation=quat, dims=dims,
        v_T=v_T, mass=mass, air_speed=air_speed, fan=np.full(len(t), fan),
        phase=schedule.phase(t), flame=flame_intensity(schedule, t, burning, rng_app),
        glow=glow_intensity(schedule, t, burning, rng_app), fan_events=events, embers=[],
        shape="sphere" if sphere else "slab", fan_effective=np.full(len(t), fan), rho_air=rho,
        wall_hits=[], burn=schedule if phase is None else None, seed=seed,
    )
    flight.embers = _shed_embers(flight, tunnel, air, settings, rng_emb)
    return flight
