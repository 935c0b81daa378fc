"""Homing: bring an arm back to a start pose the way a real arm can (no teleport).

Between the episodes of learning on an arm (``dahl-gym finetune``) the arm is moved back
to the start pose by its baseline controller along a smooth minimum-jerk trajectory,
then held there until it is at rest. A velocity controller (the paper's four) tracks
``w_d = qdot_mj(t) + position_gain (q_mj(t) - q)``, ``wdot_d = qddot_mj(t)``: the
trajectory's velocity with a slow position loop around it, so the move ends where it
should whatever the friction. The move's peak velocity and acceleration stay within
:class:`HomingLimits` (its duration is chosen from the distance), and the whole move runs
on the arm side's safety like any episode.

:class:`Homing` is a small system a 1 kHz loop steps (``start``, then one ``reference``
per sample), and a callback of the one loop (:func:`dahl_gym.runner.run_loop`: it ends the
loop when the arm is home); :func:`home` runs it on any :class:`~dahl_gym.arm.Arm` (the
simulated rig, ``dahl-gym serve``) with a controller, for tests and scripts::

    result = home(arm, make_controller("pd-dahl"), target=(0.0, 0.0))
    print(result.samples * arm.dt, "s;", result.q)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..arm import Arm, Measurement
from ..params import SAMPLE_PERIOD
from ..runner import LoopCallback, run_loop

#: Rows of :attr:`Homing.tables` (stride 0: no memory), more samples than any homing takes.
TABLE_ROWS = 2**40


class HomingError(RuntimeError):
    """The arm did not come to rest at the target within the timeout."""


@dataclass(frozen=True)
class HomingLimits:
    """How a homing move may go.

    max_velocity: rad/s, peak |qdot_d| of the move per joint. max_acceleration: rad/s^2,
    peak |qddot_d|. min_duration: s, the shortest move. position_gain: 1/s, the position
    loop around the trajectory. position_tolerance: rad, |q - target| at rest.
    rest_velocity: rad/s, |measured qdot| at rest, low-passed over ``rest_filter`` s (the
    encoders' velocity noise must not keep a resting arm "moving"). rest_time: s the arm
    must stay at rest.
    hold_window: s, the limit-cycle rule. After the move the peak ``|q - target|`` per
    joint is taken over consecutive windows of this length; once a whole window stays
    within ``position_tolerance`` and no joint's peak has shrunk below ``hold_ratio``
    times the window before's, the arm is holding the pose but not converging any more (a
    limit cycle of a few mrad, which friction and the baseline's observer can keep up:
    rig-e's shoulder under pd-dahl hunts +-4 mrad at 0.065 rad/s for as long as it is held),
    and the homing ends there with ``settled`` False, after two windows at the earliest.
    An arm still converging keeps being held until it is at rest. 0 turns the rule off
    (then only the settle timeout ends a homing that is not at rest).
    settle_timeout: s after the move to reach rest. If by then the arm is within
    ``position_tolerance`` but has not stayed still for ``rest_time``, the homing ends
    there with ``settled`` False; outside the tolerance it raises :class:`HomingError`.
    """

    max_velocity: float = 1.5  # rad/s
    max_acceleration: float = 6.0  # rad/s^2
    min_duration: float = 0.5  # s
    position_gain: float = 8.0  # 1/s
    position_tolerance: float = 0.01  # rad
    rest_velocity: float = 0.02  # rad/s
    rest_filter: float = 0.1  # s (one encoder count per ms is 0.1 rad/s on a 65536-count encoder)
    rest_time: float = 0.2  # s
    hold_window: float = 0.5  # s
    hold_ratio: float = (
        0.8  # a window's peak error below this fraction of the one before: still converging
    )
    settle_timeout: float = 5.0  # s

    def __post_init__(self) -> None:
        for name in (
            "max_velocity",
            "max_acceleration",
            "min_duration",
            "position_tolerance",
            "rest_velocity",
            "settle_timeout",
        ):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"HomingLimits.{name} must be a number > 0, got {value!r}")
        if not (isinstance(self.hold_ratio, (int, float)) and 0 < self.hold_ratio <= 1):
            raise ValueError(
                f"HomingLimits.hold_ratio must be a number in (0, 1], got {self.hold_ratio!r}"
            )
        for name in ("position_gain", "rest_time", "rest_filter", "hold_window"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"HomingLimits.{name} must be a number >= 0, got {value!r}")

    def duration(self, distance) -> float:
        """The move's length, s, for ``distance`` (2,) rad: the minimum-jerk peaks
        (1.875 d / T and 5.774 d / T^2) within the limits, at least ``min_duration``."""
        d = float(np.max(np.abs(np.asarray(distance, dtype=np.float64))))
        return max(
            self.min_duration,
            1.875 * d / self.max_velocity,
            math.sqrt(5.7735 * d / self.max_acceleration),
        )


def minimum_jerk(
    q_start, q_end, duration: float, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q, qdot, qddot), each (N + 1, 2), of the minimum-jerk move from rest at ``q_start``
    to rest at ``q_end`` (rad) over ``duration`` s sampled every ``dt`` s."""
    steps = max(1, int(math.ceil(duration / dt - 1e-9)))
    s = np.minimum(np.arange(steps + 1) * dt / duration, 1.0)[:, None]
    d = (np.asarray(q_end, dtype=np.float64) - np.asarray(q_start, dtype=np.float64)).reshape(1, 2)
    p = 10 * s**3 - 15 * s**4 + 6 * s**5
    dp = (30 * s**2 - 60 * s**3 + 30 * s**4) / duration
    ddp = (60 * s - 180 * s**2 + 120 * s**3) / duration**2
    return np.asarray(q_start, dtype=np.float64).reshape(1, 2) + d * p, d * dp, d * ddp


class Homing(LoopCallback):
    """The homing reference, one sample at a time.

    ``start(q, target)`` plans the move from the measured ``q`` (2,) rad; then per 1 ms
    sample ``reference(q, qdot)`` returns ``(w_d, wdot_d)`` as (1, 2) arrays (the
    object's own, overwritten each call) for the baseline controller and advances;
    ``done`` turns True once the arm has stayed at rest at the target for ``rest_time``
    (that sample is no longer the move's: do not command it). ``samples`` counts the
    samples the move commanded; ``settled`` says whether the arm was found at rest (False:
    the limit-cycle rule or the settle timeout ended it within the position tolerance;
    ``holding`` says which). :class:`HomingError` after the settle timeout outside the
    position tolerance.

    As a :class:`~dahl_gym.runner.LoopCallback` it takes each sample's ``reference`` and
    ends the loop once ``done``; the loop reads the reference from :attr:`tables`.
    """

    def __init__(self, limits: HomingLimits = HomingLimits(), dt: float = SAMPLE_PERIOD) -> None:
        self.limits = limits
        self.dt = float(dt)
        self.w_d, self.wdot_d = np.zeros((1, 2)), np.zeros((1, 2))
        # every row is w_d (wdot_d) itself (stride 0): row k is this sample's reference, whichever
        # k a real-time arm reaches
        self.tables = tuple(np.lib.stride_tricks.as_strided(a, (TABLE_ROWS, 1, 2), (0, *a.strides))
                            for a in (self.w_d, self.wdot_d))  # fmt: skip
        self.target = np.zeros(2)
        self.done = True
        self.settled = True
        self.holding = False
        self.samples = 0

    def start(self, q, target) -> float:
        """Plan the move from ``q`` to ``target`` (rad, (2,) each); returns its duration, s."""
        q = np.asarray(q, dtype=np.float64).reshape(2)
        self.target = np.asarray(target, dtype=np.float64).reshape(2).copy()
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(self.target))):
            raise ValueError(f"homing needs finite angles, got q = {q}, target = {self.target}")
        duration = self.limits.duration(self.target - q)
        self._q, self._w, self._wdot = minimum_jerk(q, self.target, duration, self.dt)
        self._move = self._q.shape[0] - 1
        self._timeout = self._move + int(round(self.limits.settle_timeout / self.dt))
        self._rest_needed = int(round(self.limits.rest_time / self.dt))
        self._rest = 0
        self._speed = np.zeros(2)  # low-passed |qdot|, rad/s
        self._alpha = (
            1.0 if self.limits.rest_filter == 0 else -math.expm1(-self.dt / self.limits.rest_filter)
        )
        self._window = int(round(self.limits.hold_window / self.dt))
        self._peak = np.zeros(2)  # peak |q - target| in the current window, rad
        self._last_peak = np.full(2, np.inf)  # the window before's
        self.samples = 0
        self.done = False
        self.settled = False
        self.holding = False
        return duration

    def reference(self, q, qdot) -> tuple[np.ndarray, np.ndarray]:
        """(w_d, wdot_d) (1, 2) for this sample from the measured q, qdot ((1, 2) or (2,))."""
        lim = self.limits
        k = self.samples
        q = np.asarray(q).reshape(2)
        qdot = np.asarray(qdot).reshape(2)
        if k < self._move:
            np.add(self._w[k], lim.position_gain * (self._q[k] - q), out=self.w_d[0])
            self.wdot_d[0] = self._wdot[k]
        else:
            np.multiply(lim.position_gain, self.target - q, out=self.w_d[0])
            self.wdot_d[0] = 0.0
            self._speed += self._alpha * (qdot - self._speed)
            error = np.abs(q - self.target)  # rad, (2,)
            at_pose = bool(np.all(error <= lim.position_tolerance))
            at_rest = at_pose and np.all(np.abs(self._speed) <= lim.rest_velocity)
            self._rest = self._rest + 1 if at_rest else 0
            if self._window > 0:
                np.maximum(self._peak, error, out=self._peak)
                if (k - self._move + 1) % self._window == 0:  # a window ends
                    self.holding = bool(
                        np.all(self._peak <= lim.position_tolerance)
                        and np.all(self._peak >= lim.hold_ratio * self._last_peak)
                    )
                    self._last_peak[:] = self._peak
                    self._peak[:] = 0.0
            if self._rest > self._rest_needed:
                self.done = self.settled = True
                self.holding = False
            elif self.holding:
                self.done = True  # at the pose, a limit cycle that no longer shrinks: waiting longer buys nothing
            elif k >= self._timeout and at_pose:
                self.done = True  # at the pose, not still: a limit cycle within the tolerance ends the homing unsettled
            elif k >= self._timeout:
                raise HomingError(
                    f"the arm did not settle at {self.target.tolist()} rad within {lim.settle_timeout} s after the move "
                    f"and is outside the position tolerance {lim.position_tolerance} rad (q = {q.tolist()} rad, qdot = {qdot.tolist()} rad/s)"
                )
        np.clip(self.w_d, -lim.max_velocity, lim.max_velocity, out=self.w_d)
        if (
            not self.done
        ):  # this sample is commanded by the move (the one that finds the arm at rest is not)
            self.samples = k + 1
        return self.w_d, self.wdot_d

    def _on_step(self, k: int, measurement: Measurement) -> bool:
        self.reference(measurement.q, measurement.qdot)
        return not self.done


@dataclass(frozen=True)
class HomingResult:
    """What :func:`home` did: samples taken (the arm time is ``samples * dt``), the final
    measured q, qdot (2,) and the peak |commanded torque| (2,) Nm and |qdot| (2,) rad/s;
    ``settled``: found at rest (False: ended by the settle timeout within the tolerance)."""

    samples: int
    q: np.ndarray
    qdot: np.ndarray
    peak_torque: np.ndarray
    peak_velocity: np.ndarray
    settled: bool = True


class _Peaks(LoopCallback):
    """:func:`home`'s record: the peak |commanded torque| and |measured qdot| of a homing."""

    def __init__(self, homing: Homing) -> None:
        self.homing = homing
        self.torque, self.velocity = np.zeros(2), np.zeros(2)

    def _on_step(self, k: int, measurement: Measurement) -> bool:
        if self.n_calls > 1:  # a measurement after a command
            np.maximum(self.velocity, np.abs(measurement.qdot[0]), out=self.velocity)
        return self.homing._on_step(k, measurement)

    def _on_command(self, k: int, torque: np.ndarray) -> bool:
        np.maximum(self.torque, np.abs(torque[0]), out=self.torque)
        return True


def home(arm: Arm, controller, target=(0.0, 0.0), limits: HomingLimits = HomingLimits()
         ) -> HomingResult:  # fmt: skip
    """Move an armed one-row ``arm`` (after its ``reset``) to ``target`` under
    ``controller`` (a :class:`baselines.Controller`, reset here) and wait until at rest.
    On a real-time arm, step the controller once before arming (as ``run_trial`` does):
    its compiled code must not load inside the watchdog's window."""
    if arm.num_envs != 1:
        raise ValueError(f"home() moves one arm, this one has {arm.num_envs} rows")
    homing = Homing(limits, arm.dt)
    controller.reset(1)
    homing.start(arm.current.q[0], target)
    peaks = _Peaks(homing)
    run_loop(controller, arm, *homing.tables, peaks, TABLE_ROWS - 1)
    cur = arm.current
    q, qdot = cur.q[0].copy(), cur.qdot[0].copy()
    return HomingResult(homing.samples, q, qdot, peaks.torque, peaks.velocity, homing.settled)
