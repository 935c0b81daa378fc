"""The paper's trial on any backend, its table and its replayable log.

:func:`run_backend_trial` is :func:`dahl_gym.rollout.run_trial` with the rig replaced by
a :class:`~dahl_gym.hardware.backend.Backend`: at each sample the controller gets the
reference at the measurement's own sample index and the measured q, qdot, and its torque
is held over the period. On the simulator backend and on the emulator in lockstep the
histories equal ``run_trial``'s exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..params import EPISODE_DURATION
from ..rollout import Trial
from ..trajectory import desired_acceleration, desired_velocity
from .backend import Backend

LOG_COLUMNS = ("t", "tau1", "tau2", "q1", "q2", "dq1", "dq2", "cmd1", "cmd2")


@dataclass(frozen=True)
class BackendTrial:
    """One trial on a backend: the :class:`~dahl_gym.rollout.Trial` and how it ran.

    ``trial.qdot`` is the plant's truth when the backend reports it, else the measured
    velocity (``scored_on``: ``"truth"`` or ``"measured"``); ``trial.z`` is NaN (no
    backend reports bristle states). ``missing``: samples never received (real time,
    filled with the previous sample). ``stats``: the backend's episode statistics.
    """

    trial: Trial
    scored_on: str
    missing: int
    stats: dict = field(default_factory=dict)

    def l2t(self) -> float:
        return float(self.trial.l2t()[0])

    def log_text(self) -> str:
        """CSV ``t,tau1,tau2,q1,q2,dq1,dq2,cmd1,cmd2``, one row per period: the sample time,
        the torque applied over the period, the measurement at its start, the command.
        ``dahl-gym simulate --torque`` replays it."""
        tr = self.trial
        rows = np.column_stack([tr.t[:-1], tr.torque[:, 0], tr.q_measured[:-1, 0], tr.qdot_measured[:-1, 0], tr.commanded_torque[:, 0]])
        return "\n".join([",".join(LOG_COLUMNS)] + [",".join(repr(float(v)) for v in row) for row in rows]) + "\n"


def run_backend_trial(
    backend: Backend, controller, duration: float = EPISODE_DURATION, seed: int | None = 0, q0=None
) -> BackendTrial:
    """Run ``controller`` (``reset(n)``, ``step(w_d, wdot_d, q, qdot)``) on the paper's
    trajectory for ``duration`` s on ``backend`` from rest at ``q0`` (default 0)."""
    dt = backend.dt
    steps = int(round(duration / dt))
    if steps < 1 or abs(steps * dt - duration) > 1e-9:
        raise ValueError(f"duration {duration} s must be a positive multiple of the period {dt} s")
    n = backend.num_envs
    t = np.arange(steps + 1) * dt
    w_d_table, wdot_d_table = desired_velocity(t), desired_acceleration(t)
    w_d = np.ascontiguousarray(np.broadcast_to(w_d_table[:, None, :], (steps + 1, n, 2)))
    wdot_d = np.ascontiguousarray(np.broadcast_to(wdot_d_table[:, None, :], (steps + 1, n, 2)))
    q, qdot, q_meas, qdot_meas = (np.full((steps + 1, n, 2), np.nan) for _ in range(4))
    torque, command = np.full((steps, n, 2), np.nan), np.full((steps, n, 2), np.nan)
    seen = np.zeros(steps + 1, dtype=bool)
    controller.reset(n)  # one warm-up step first: compiled code loads now, not at the first deadline
    controller.step(w_d[0], wdot_d[0], np.zeros((n, 2)), np.zeros((n, 2)))
    controller.reset(n)
    m = backend.reset(q0=q0, seed=seed, periods=steps)
    truth = m.true_qdot is not None
    try:
        while True:
            k = int(m.sample[0])
            if k > steps:
                break
            seen[k] = True
            q_meas[k], qdot_meas[k] = m.q, m.qdot
            q[k] = m.true_q if truth else m.q
            qdot[k] = m.true_qdot if truth else m.qdot
            if k > 0:
                torque[k - 1] = m.applied_torque
            if k == steps:
                break
            command[k] = controller.step(w_d[k], wdot_d[k], m.q, m.qdot)
            backend.apply(command[k])
            m = backend.measure()
    finally:
        disarm = getattr(backend, "disarm", None)
        stats = disarm() if disarm is not None else backend.episode_stats()
    missing = int((~seen).sum())
    if missing:  # real time only: fill the samples that never arrived with the one before
        for arr in (q, qdot, q_meas, qdot_meas, torque, command):
            _forward_fill(arr)
    trial = Trial(
        t=t, w_d=w_d, q=q, qdot=qdot, z=np.full_like(q, np.nan), torque=torque, commanded_torque=command,
        q_measured=q_meas, qdot_measured=qdot_meas,
    )  # fmt: skip
    return BackendTrial(trial=trial, scored_on="truth" if truth else "measured", missing=missing, stats=stats)


def _forward_fill(arr: np.ndarray) -> None:
    """Replace NaN rows (time axis 0) by the previous row (zeros before the first)."""
    bad = np.isnan(arr).any(axis=tuple(range(1, arr.ndim)))
    for k in np.flatnonzero(bad):
        arr[k] = arr[k - 1] if k > 0 else 0.0


def format_backend_table(results: dict[str, BackendTrial], scenario_name: str, backend_name: str) -> str:
    """The table of ``dahl-gym reproduce`` (all four controllers: the same text; fewer:
    their rows), then the backend and the arm side's timing statistics."""
    from baselines.compare import PAPER_PEAKS_DEG_S, Comparison, format_table
    from dahl_gym.scenarios import SCENARIOS, Scenario

    trials = {name: r.trial for name, r in results.items()}
    scenario = SCENARIOS.get(scenario_name) or Scenario(name=scenario_name)
    if set(trials) == set(PAPER_PEAKS_DEG_S):
        table = format_table(Comparison(scenario=scenario, trials={k: trials[k] for k in PAPER_PEAKS_DEG_S}, seed=0))
    else:
        lines = [
            f"Scenario: {scenario_name}",
            "",
            "| controller | L2_T (rad/s) | peak w~1 (deg/s) | peak w~2 (deg/s) | paper peak w~1 | paper peak w~2 |",
            "|---|---:|---:|---:|---:|---:|",
        ]
        for name, trial in trials.items():
            p1, p2 = trial.peaks_deg_s()[0]
            h1, h2 = PAPER_PEAKS_DEG_S.get(name, ("-", "-"))
            lines.append(f"| {name} | {float(trial.l2t()[0]):.5f} | {p1:.3f} | {p2:.3f} | {h1} | {h2} |")
        table = "\n".join(lines)
    scored = {r.scored_on for r in results.values()}
    lines = [table, "", f"Backend: {backend_name}; L2_T on the {'/'.join(sorted(scored))} velocity", ""]
    lines.append(format_timing_table(results))
    return "\n".join(lines)


def _fmt(value, spec: str = ".0f") -> str:
    return "n/a" if value is None or (isinstance(value, float) and math.isnan(value)) else format(value, spec)


def format_timing_table(results: dict[str, BackendTrial]) -> str:
    lines = [
        "| controller | mode | periods | deadline misses | misses % | jitter p50 (us) | jitter p99 (us) | jitter max (us) | late | dropped | missing samples |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, r in results.items():
        s = r.stats
        if not s:
            lines.append(f"| {name} | simulator | {r.trial.torque.shape[0]} | 0 | 0.000 | n/a | n/a | n/a | 0 | 0 | 0 |")
            continue
        dropped = sum(s.get("dropped", {}).values()) + sum(s.get("client", {}).get("dropped", {}).values())
        lines.append(
            f"| {name} | {s.get('mode', '-')} | {s['periods']} | {s['deadline_misses']} | {s['deadline_miss_percent']:.3f} | "
            f"{_fmt(s['jitter_p50_us'])} | {_fmt(s['jitter_p99_us'])} | {_fmt(s['jitter_max_us'])} | {s['late_commands']} | "
            f"{dropped} | {r.missing} |"
        )
    return "\n".join(lines)
