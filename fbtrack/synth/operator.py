"""The twin's fan operator: sets the fan for the sample, then trims it by hand.

The paper: "The fan speed was initially set approximately to each sample's terminal velocity,
based on prior experiments. Minimal adjustments were made [...] to keep the burning bark within
the lower 2 m of the working section [...]. Any subsequent adjustments of the fan speed during
the experiment were recorded." The model:

* Initial setting: the fan that would hold a brand of terminal velocity ``v_T0 (1 + e)`` at
  ``z_target``, ``e ~ N(0, initial_error)``, computed with the operator's belief of the fan law
  (the tunnel's prior mapping, not the run's true one), rounded to ``resolution`` %.
* Every ``check_interval`` s the operator looks at the brand (height seen with
  ``perception_noise``), extrapolates it ``lookahead`` s ahead with its vertical speed as seen
  over the last ``speed_window`` s (a person judges the drift, not the instantaneous speed) and,
  when the prediction leaves ``band`` (the wider ``settle_band`` while the brand settles in the
  first ``settle_time`` s), decides a step proportional to the error
  (``-gain * setting * (z_pred - z_target)``, i.e. lower the fan when the brand is too high),
  quantised to ``step_quantum`` and limited to ``[step_min, step_max]`` %.
* The change reaches the fan ``reaction_delay`` (+/- ``delay_jitter``) s after the decision and is
  logged at that time; changes are at least ``min_interval`` (drawn in a range each time) apart.

The air follows the setting through a first-order lag (:func:`effective_fan`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fbtrack.geometry.tunnel import AirMapping, Tunnel


@dataclass(frozen=True)
class OperatorSettings:
    """How the operator runs the fan (heights m, times s, settings %).

    Attributes
    ----------
    enabled:
        False: the fan stays at its initial setting (or ``fixed_fan``) for the whole run.
    fixed_fan:
        If not None, the initial setting (%) used as is (no estimate, no error).
    initial_error:
        1-sigma fractional error of the operator's guess of the sample's v_T.
    z_target:
        Height the operator aims to hold the brand at, m.
    band:
        (lo, hi) m: no action while the predicted height stays inside.
    lookahead:
        s, the operator's extrapolation ``z + vz * lookahead``.
    gain:
        Step as a fraction of the current setting per metre of predicted error.
    step_min, step_max, step_quantum:
        Smallest, largest and granularity of a step, %.
    reaction_delay, delay_jitter:
        Mean delay from decision to fan change, s, and its uniform +/- jitter, s.
    min_interval:
        (lo, hi) s: after a change, the next one comes no sooner than a uniform draw in this range.
    check_interval:
        How often the operator looks, s.
    perception_noise:
        1-sigma error of the height the operator sees, m.
    speed_window:
        s, the operator judges the vertical speed from the height change over this window.
    settle_time, settle_band:
        For ``settle_time`` s after insertion the operator lets the brand settle and acts only if
        its predicted height leaves the wider ``settle_band`` (m).
    resolution:
        Resolution of the initial setting, %.
    fan_limits:
        (lo, hi) allowed settings, %.
    """

    enabled: bool = True
    fixed_fan: float | None = None
    initial_error: float = 0.04
    z_target: float = 0.8
    band: tuple[float, float] = (0.5, 1.1)
    lookahead: float = 2.0
    gain: float = 0.3
    step_min: float = 0.5
    step_max: float = 3.0
    step_quantum: float = 0.5
    reaction_delay: float = 1.0
    delay_jitter: float = 0.3
    min_interval: tuple[float, float] = (2.0, 3.0)
    check_interval: float = 0.25
    perception_noise: float = 0.03
    speed_window: float = 1.0
    settle_time: float = 2.5
    settle_band: tuple[float, float] = (0.15, 1.8)
    resolution: float = 0.1
    fan_limits: tuple[float, float] = (0.0, 100.0)


class FanOperator:
    """A simulated operator; call :meth:`initial_setting` once, then :meth:`observe` as the
    flight advances.

    Parameters
    ----------
    tunnel:
        The tunnel (its ``air`` is the operator's belief of the fan law).
    settings:
        Operator behaviour.
    rng:
        Random stream of the operator.
    time_quantum:
        Logged change times are rounded to multiples of this (s): the simulation step, so that a
        change falls exactly on a step boundary.
    """

    def __init__(self, tunnel: Tunnel, settings: OperatorSettings, rng: np.random.Generator,
                 time_quantum: float = 0.0) -> None:
        self.tunnel = tunnel
        self.settings = settings
        self.rng = rng
        self.time_quantum = time_quantum
        self.events: list[tuple[float, float]] = []
        self.pending: tuple[float, float] | None = None
        self._next_allowed = 0.0
        self._next_check = 0.0
        self._seen: list[tuple[float, float]] = []

    @property
    def setting(self) -> float:
        """The setting currently logged (the last event), %."""
        return self.events[-1][1]

    def initial_setting(self, v_T0: float, belief: AirMapping | None = None) -> float:
        """Choose and log the setting at t = 0 for a sample of terminal velocity ``v_T0`` (m/s)."""
        s = self.settings
        if s.fixed_fan is not None:
            fan = float(s.fixed_fan)
        else:
            guess = v_T0 * (1.0 + s.initial_error * self.rng.standard_normal())
            fan = self.tunnel.fan_for_hover(guess, s.z_target, belief or self.tunnel.air)
            fan = round(round(fan / s.resolution) * s.resolution, 6)
        fan = float(np.clip(fan, *s.fan_limits))
        self.events = [(0.0, fan)]
        # First trim allowed as soon as the hatch is shut and the operator has reacted.
        self._next_allowed = s.reaction_delay
        self._next_check = s.check_interval
        return fan

    def observe(self, t: float, z: float, vz: float) -> tuple[float, float] | None:
        """The operator looks at the brand at time t (height z m, vertical speed vz m/s).

        Returns the change it schedules now, (time it reaches the fan s, new setting %), or
        None. ``vz`` is used until ``speed_window`` s of heights have been seen, then the speed
        is judged from the heights seen. The change is appended to :attr:`events` at once (the
        log is written when the fan changes, which the caller applies at that time).
        """
        s = self.settings
        if not s.enabled or t + 1e-12 < self._next_check:
            return None
        self._next_check = t + s.check_interval
        z_seen = z + s.perception_noise * self.rng.standard_normal()
        self._seen.append((t, z_seen))
        while len(self._seen) > 2 and self._seen[1][0] <= t - s.speed_window:
            self._seen.pop(0)
        if self.pending is not None and t >= self.pending[0]:
            self.pending = None
        if self.pending is not None or t + s.reaction_delay < self._next_allowed:
            return None
        t_old, z_old = self._seen[0]
        if s.speed_window > 0 and t - t_old >= s.speed_window - 1e-9:
            vz = (z_seen - z_old) / (t - t_old)
        z_pred = z_seen + vz * s.lookahead
        lo, hi = s.settle_band if t < s.settle_time else s.band
        if lo <= z_pred <= hi:
            return None
        current = self.setting
        step = -s.gain * current * (z_pred - s.z_target)
        size = float(np.clip(abs(step), s.step_min, s.step_max))
        size = max(s.step_quantum, round(size / s.step_quantum) * s.step_quantum)
        new = round(float(np.clip(current + np.sign(step) * size, *s.fan_limits)), 6)
        if new == current:
            return None
        delay = s.reaction_delay + self.rng.uniform(-s.delay_jitter, s.delay_jitter)
        # The jitter never brings a change closer than the minimum interval to the last one.
        when = max(t + max(delay, 0.0), self._next_allowed)
        if self.time_quantum > 0:
            when = round(when / self.time_quantum) * self.time_quantum
        self.pending = (when, new)
        self.events.append((when, new))
        self._next_allowed = when + float(self.rng.uniform(*s.min_interval))
        return self.pending


# ---------------------------------------------------------------------------------------------
# The fan log as functions of time
# ---------------------------------------------------------------------------------------------
def fan_setting(events: list[tuple[float, float]], t: np.ndarray) -> np.ndarray:
    """The logged setting (%) in force at times t (M,): the step function of ``events``."""
    times = np.array([e[0] for e in events], float)
    values = np.array([e[1] for e in events], float)
    idx = np.searchsorted(times, np.asarray(t, float), side="right") - 1
    return values[np.clip(idx, 0, len(values) - 1)]


def effective_fan(events: list[tuple[float, float]], t: np.ndarray, lag: float) -> np.ndarray:
    """The setting (%) the air actually follows at times t (M,): the logged steps through a
    first-order lag of time constant ``lag`` s, ``df/dt = (f_set - f) / lag``, starting steady at
    the first setting (the fan was set before insertion). ``lag = 0``: the steps themselves.
    """
    t = np.asarray(t, float)
    if lag <= 0.0:
        return fan_setting(events, t)
    times = np.array([e[0] for e in events], float)
    values = np.array([e[1] for e in events], float)
    # Effective value at each event time (closed form, event by event).
    start = np.empty(len(values))
    start[0] = values[0]
    for k in range(1, len(values)):
        start[k] = values[k - 1] + (start[k - 1] - values[k - 1]) * np.exp(
            -(times[k] - times[k - 1]) / lag)
    idx = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(values) - 1)
    elapsed = np.clip(t - times[idx], 0.0, None)
    return values[idx] + (start[idx] - values[idx]) * np.exp(-elapsed / lag)
