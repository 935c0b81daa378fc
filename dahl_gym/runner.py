"""The one closed-loop runner: a controller on an arm, following a reference.

:func:`run_loop` is the loop a real rig runs at 1 kHz, and the only one in the project:
:func:`run_trial` (``dahl-gym reproduce``, ``run``, ``evaluate``, the identification
experiments), homing, fine-tuning's episodes and the benchmarks run on it, each as a
:class:`LoopCallback` (SB3's ``on_step`` shape: return False to stop). At each sample
t_k = k h the controller gets the reference sample and the *measured* q, qdot
(:attr:`dahl_gym.arm.Arm.current`), returns a torque, and the arm applies it
(saturation, DAC, delay on a simulated rig; the link and the arm side's safety on
hardware) and holds it over [t_k, t_k+1).

L2_T and the peak errors are computed on the *true* velocity error ``w_d - qdot`` when
the arm knows its truth (the simulated rig, the emulator), else on the measured one
(a real arm): :attr:`Trial.scored_on` says which.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .arm import MEAS_HELD, Arm, Measurement
from .arms import open_arm
from .controller import AbstractController
from .metrics import arm_l2t, l2t, peak_error_deg_s
from .params import EPISODE_DURATION, SAMPLE_PERIOD
from .plant import DEFAULT_SUBSTEPS
from .trajectory import desired_acceleration, desired_velocity

#: Columns of :meth:`Trial.log_csv` (``dahl-gym simulate --torque`` replays it).
LOG_COLUMNS = ("t", "tau1", "tau2", "q1", "q2", "dq1", "dq2", "cmd1", "cmd2")


@dataclass(frozen=True)
class Trial:
    """Histories of one closed-loop run, time first.

    t: (T+1,) s. w_d: (T+1, n, 2) rad/s. q, qdot: (T+1, n, 2), the truth when the arm
    knows it (``scored_on == "truth"``), else the measurement. z: (T+1, n, 2), the
    plant's bristle states (NaN where the arm does not report them).
    torque: (T, n, 2) Nm, the torque applied (held) after each sample;
    commanded_torque: (T, n, 2) Nm, the controller's output before actuation.
    q_measured, qdot_measured: (T+1, n, 2), what the controller saw.
    scored_on: ``"truth"`` or ``"measured"``. missing: samples that never arrived (real
    time; filled with the sample before). stats: the arm's episode statistics (timing,
    packets; {} on the simulator).
    """

    t: np.ndarray
    w_d: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    z: np.ndarray
    torque: np.ndarray
    commanded_torque: np.ndarray | None = None
    q_measured: np.ndarray | None = None
    qdot_measured: np.ndarray | None = None
    scored_on: str = "truth"
    missing: int = 0
    stats: dict = field(default_factory=dict)

    @property
    def velocity_error(self) -> np.ndarray:
        """w~ = w_d - qdot with :attr:`qdot` (the truth if known), (T+1, n, 2) rad/s."""
        return self.w_d - self.qdot

    @property
    def measured_velocity_error(self) -> np.ndarray:
        """w_d - qdot_measured, what the controller saw, (T+1, n, 2) rad/s."""
        return self.w_d - self.qdot_measured

    def l2t(self) -> np.ndarray:
        """L2_T per env, (n,) rad/s (eq. 30)."""
        return np.atleast_1d(l2t(self.velocity_error, dt=float(self.t[1] - self.t[0])))

    def arm_l2t(self) -> np.ndarray:
        """The encoder-only score per env, (n,) rad/s (:func:`dahl_gym.metrics.arm_l2t`): L2_T of
        ``w_d`` minus the zero-phase velocity estimate of :attr:`q_measured`, what a real arm
        can score itself by; inf for an env whose record is not finite (the safety ended it)."""
        dt = float(self.t[1] - self.t[0])
        out = np.full(self.w_d.shape[1], np.inf)
        for i in range(len(out)):
            q, w_d = self.q_measured[:, i], self.w_d[:, i]
            if np.all(np.isfinite(q)) and np.all(np.isfinite(w_d)):
                out[i] = arm_l2t(w_d, q, dt)
        return out

    def peaks_deg_s(self) -> np.ndarray:
        """Peak |w~_i| per env and joint, (n, 2) deg/s."""
        return np.atleast_2d(peak_error_deg_s(self.velocity_error))

    def row(self, i: int) -> Trial:
        """Env ``i`` of a batched trial as a one-row trial."""
        pick = lambda a: None if a is None else a[:, i : i + 1]  # noqa: E731
        return Trial(
            t=self.t, w_d=pick(self.w_d), q=pick(self.q), qdot=pick(self.qdot), z=pick(self.z), torque=pick(self.torque),
            commanded_torque=pick(self.commanded_torque), q_measured=pick(self.q_measured),
            qdot_measured=pick(self.qdot_measured), scored_on=self.scored_on, missing=self.missing, stats=self.stats,
        )  # fmt: skip

    def log_csv(self, env: int = 0) -> str:
        """CSV ``t,tau1,tau2,q1,q2,dq1,dq2,cmd1,cmd2`` of env ``env``, one row per period: the
        sample time, the torque applied over the period, the measurement at its start, the
        command. ``dahl-gym simulate --torque`` replays it."""
        rows = np.column_stack([self.t[:-1], self.torque[:, env], self.q_measured[:-1, env], self.qdot_measured[:-1, env],
                                self.commanded_torque[:, env]])  # fmt: skip
        return (
            "\n".join(
                [",".join(LOG_COLUMNS)] + [",".join(repr(float(v)) for v in row) for row in rows]
            )
            + "\n"
        )


def reference_tables(
    reference, steps: int, num_envs: int, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """The reference as C-contiguous (T+1, n, 2) tables (w_d rad/s, wdot_d rad/s^2).

    reference: ``"paper"`` (eq. 29) or a pair ``(w_d, wdot_d)`` of arrays (T+1, 2) (every
    env the same) or (T+1, n, 2) (one per env).
    """
    if isinstance(reference, str):
        if reference != "paper":
            raise ValueError(
                f"unknown reference {reference!r}: 'paper' or a pair (w_d, wdot_d) of arrays"
            )
        t = np.arange(steps + 1) * dt
        w_d, wdot_d = desired_velocity(t), desired_acceleration(t)
    else:
        try:
            w_d, wdot_d = (np.asarray(a, dtype=np.float64) for a in reference)
        except (TypeError, ValueError):
            raise ValueError(
                "reference must be 'paper' or a pair (w_d, wdot_d) of arrays"
            ) from None
    tables = []
    for name, table in (("w_d", w_d), ("wdot_d", wdot_d)):
        if table.ndim == 2:
            table = table[:, None, :]
        if table.shape != (steps + 1, num_envs, 2) and table.shape != (steps + 1, 1, 2):
            raise ValueError(
                f"reference {name} must have shape ({steps + 1}, 2) or ({steps + 1}, {num_envs}, 2), got {table.shape}"
            )
        if not np.all(np.isfinite(table)):
            raise ValueError(f"reference {name} contains NaN or inf")
        tables.append(np.ascontiguousarray(np.broadcast_to(table, (steps + 1, num_envs, 2))))
    return tables[0], tables[1]


class LoopCallback:
    """A hook of the one closed loop (:func:`run_loop`), shaped like SB3's ``BaseCallback``.

    The loop calls :meth:`on_step` at every sample with its measurement, before the sample
    is commanded (False: the loop ends there), and :meth:`on_command` once the controller
    has written the sample's torque, before the arm applies it (False: the loop ends and
    the torque is not applied). Subclasses fill in :meth:`_on_step` and :meth:`_on_command`
    (default: go on). ``n_calls`` counts the samples seen. Homing, fine-tuning's episodes,
    the benchmarks and :func:`run_trial`'s own record are callbacks on the one loop.
    """

    n_calls: int = 0

    def on_step(self, k: int, measurement: Measurement) -> bool:
        """Sample ``k`` (since the loop started) is measured: ``measurement`` is the arm's live
        :attr:`~dahl_gym.arm.Arm.current` (read it now). False: the loop ends uncommanded."""
        self.n_calls += 1
        return self._on_step(k, measurement)

    def _on_step(self, k: int, measurement: Measurement) -> bool:
        return True

    def on_command(self, k: int, torque: np.ndarray) -> bool:
        """The controller's torque for sample ``k``, (n, 2) Nm (the loop's own buffer, read it
        now). False ends the loop without applying it."""
        return self._on_command(k, torque)

    def _on_command(self, k: int, torque: np.ndarray) -> bool:
        return True


def run_loop(controller: AbstractController, arm: Arm, w_d: np.ndarray, wdot_d: np.ndarray,
             callback: LoopCallback, steps: int, out: np.ndarray | None = None) -> int:  # fmt: skip
    """The one closed loop: ``controller`` on ``arm`` from the arm's current sample, no checks.

    Per sample k = 0, 1, ... (counted from the arm's sample at the call; a real-time arm may
    skip some, and the controller is then told the k it resumes at, ``skip_to``): the
    controller is told of a period the arm held (``MEAS_HELD``);
    ``callback.on_step(k, arm.current)`` (False: stop); stop at ``k >= steps``; the
    controller writes the torque of ``w_d[k], wdot_d[k]`` and the measured q, qdot into
    ``out``; ``callback.on_command(k, out)`` (False: stop, not applied); the arm applies it.

    controller: a reset :class:`~dahl_gym.controller.AbstractController` (a
    :class:`baselines.Controller`). arm: an :class:`~dahl_gym.arm.Arm`
    at the start of the loop (after ``reset``). w_d, wdot_d: C-contiguous (> steps, n, 2)
    float64 tables, rad/s and rad/s^2 (any row read as (n, 2)). out: (n, 2) float64, the
    torque buffer (default: a new one). Returns the last k seen.
    """
    out = np.empty((arm.num_envs, 2)) if out is None else out
    step, held_period, apply = controller.step_into, controller.held_period, arm.apply_into
    on_step, on_command = callback.on_step, callback.on_command
    cur = arm.current
    start, expected = int(cur.sample[0]), 0
    while True:
        k = int(cur.sample[0]) - start
        if k > 0 and cur.flags[0] & MEAS_HELD:  # a real-time miss: the observer hears of it
            held_period(cur.applied_torque)
        if not on_step(k, cur) or k >= steps:
            return k
        if k != expected:  # samples skipped (real time): a table read by the sample re-aligns
            controller.skip_to(k)
        expected = k + 1
        step(w_d[k], wdot_d[k], cur.q, cur.qdot, out)
        if not on_command(k, out):
            return k
        apply(out)
        cur = arm.current


class _Record(LoopCallback):
    """:func:`run_trial`'s record of samples 0..steps (then the caller's ``callback``)."""

    def __init__(self, steps: int, n: int, callback: LoopCallback | None):
        # truth (the arm reports its true state) and bristle (its z, or None) are set by
        # run_trial once the arm is reset
        self.steps, self.truth, self.bristle, self.callback = steps, False, None, callback
        nan = lambda rows: np.full((rows, n, 2), np.nan)  # noqa: E731
        self.q, self.qdot, self.z, self.q_meas, self.qdot_meas = (nan(steps + 1) for _ in range(5))
        self.torque, self.command = nan(steps), nan(steps)
        self.seen = np.zeros(steps + 1, dtype=bool)

    def _on_step(self, k: int, cur: Measurement) -> bool:
        if k > self.steps:
            return False
        self.seen[k] = True
        self.q_meas[k], self.qdot_meas[k] = cur.q, cur.qdot
        self.q[k], self.qdot[k] = (cur.true_q, cur.true_qdot) if self.truth else (cur.q, cur.qdot)
        if self.bristle is not None:
            self.z[k] = self.bristle
        if k > 0:
            self.torque[k - 1] = cur.applied_torque
        return self.callback is None or self.callback.on_step(k, cur)

    def _on_command(self, k: int, torque: np.ndarray) -> bool:
        self.command[k] = torque
        return self.callback is None or self.callback.on_command(k, torque)


def run_trial(
    controller: AbstractController,
    arm: Arm | object = "paper",
    *,
    duration: float = EPISODE_DURATION,
    seed: np.random.Generator | int | None = 0,
    num_envs: int = 1,
    q0=None,
    reference="paper",
    dt: float = SAMPLE_PERIOD,
    substeps: int = DEFAULT_SUBSTEPS,
    callback: LoopCallback | None = None,
) -> Trial:
    """Run ``controller`` on ``arm`` for ``duration`` s from rest at ``q0`` (default 0).

    controller: an :class:`~dahl_gym.controller.AbstractController` (a
        :class:`baselines.Controller`); it sees only the measurements (and, through
        ``set_reference``, the whole reference table before the trial: a residual
        policy's preview).
    arm: an :class:`~dahl_gym.arm.Arm` (a :class:`~dahl_gym.rig.Rig`, a UDP link) or
        anything :func:`~dahl_gym.arms.open_arm` resolves: a scenario (name, file,
        :class:`~dahl_gym.scenarios.Scenario`), a :class:`~dahl_gym.params.PlantParams`,
        ``"udp://HOST:PORT"``. Given as a scenario, a rig of ``num_envs`` rows is built
        with ``dt`` and ``substeps``.
    seed: the rig's randomized draws and noise (int, Generator, or one per row; default
        0, so a run is reproducible and every controller gets the same draws).
    reference: ``"paper"`` (default) or a pair of arrays (see :func:`reference_tables`).
    callback: a :class:`LoopCallback` called at samples 0..steps after the trial's record
        (False ends the trial early; the samples not reached are filled as missing ones).
    """
    if not isinstance(arm, Arm):
        arm = open_arm(arm, num_envs=num_envs, dt=dt, substeps=substeps)
    dt, n = arm.dt, arm.num_envs
    steps = int(round(duration / dt))
    if steps < 1 or abs(steps * dt - duration) > 1e-9:
        raise ValueError(f"duration {duration} s must be a positive multiple of the period {dt} s")
    w_d, wdot_d = reference_tables(reference, steps, n, dt)
    controller.set_reference(w_d, wdot_d)  # a controller that previews the reference
    controller.reset(
        n
    )  # one warm-up step first: compiled code loads now, not at the first deadline
    controller.step_into(w_d[0], wdot_d[0], np.zeros((n, 2)), np.zeros((n, 2)), np.empty((n, 2)))
    controller.reset(n)
    # the record's (steps + 1, n, 2) arrays are filled before arming: after reset a
    # real-time arm side runs its clock, and filling them (~0.1 s for 10**6 samples on a
    # 2-core VM) made the first periods a run of deadline misses
    record = _Record(steps, n, callback)
    arm.reset(q0=q0, seed=seed, periods=steps)
    record.truth, record.bristle = arm.current.true_qdot is not None, arm.bristle_state
    stats: dict = {}
    try:
        run_loop(controller, arm, w_d, wdot_d, record, steps)
    finally:
        stats = arm.disarm()  # a real-time arm side ends the episode now
    q, qdot, q_meas, qdot_meas = record.q, record.qdot, record.q_meas, record.qdot_meas
    torque, command = record.torque, record.command
    missing = int((~record.seen).sum())
    if missing:  # real time only: fill the samples that never arrived with the one before
        for history in (q, qdot, q_meas, qdot_meas, torque, command):
            _forward_fill(history)
    return Trial(
        t=np.arange(steps + 1) * dt,
        w_d=w_d,
        q=q,
        qdot=qdot,
        z=record.z,
        torque=torque,
        commanded_torque=command,
        q_measured=q_meas,
        qdot_measured=qdot_meas,
        scored_on="truth" if record.truth else "measured",
        missing=missing,
        stats=stats,
    )


def _forward_fill(history: np.ndarray) -> None:
    """Replace NaN rows (time axis 0) by the previous row (zeros before the first)."""
    bad = np.isnan(history).any(axis=tuple(range(1, history.ndim)))
    for k in np.flatnonzero(bad):
        history[k] = history[k - 1] if k > 0 else 0.0


def _fmt(value, spec: str = ".0f") -> str:
    return (
        "n/a"
        if value is None or (isinstance(value, float) and math.isnan(value))
        else format(value, spec)
    )


def format_timing_table(trials: dict[str, Trial]) -> str:
    """Per controller: the arm side's timing and packet statistics (a simulator row if none)."""
    lines = [
        "| controller | mode | periods | deadline misses | misses % | jitter p50 (us) | jitter p99 (us) | jitter max (us) | late | dropped | missing samples |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, r in trials.items():
        s = r.stats
        if not s:
            lines.append(
                f"| {name} | simulator | {r.torque.shape[0]} | 0 | 0.000 | n/a | n/a | n/a | 0 | 0 | 0 |"
            )
            continue
        dropped = sum(s.get("dropped", {}).values()) + sum(
            s.get("client", {}).get("dropped", {}).values()
        )
        lines.append(
            f"| {name} | {s.get('mode', '-')} | {s['periods']} | {s['deadline_misses']} | {s['deadline_miss_percent']:.3f} | "
            f"{_fmt(s['jitter_p50_us'])} | {_fmt(s['jitter_p99_us'])} | {_fmt(s['jitter_max_us'])} | {s['late_commands']} | "
            f"{dropped} | {r.missing} |"
        )
    return "\n".join(lines)
