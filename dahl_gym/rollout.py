"""Closed-loop runs of a controller on the simulated rig: the paper's trial.

The loop is the one a real rig runs at 1 kHz: at each sample t_k = k h the controller
gets the reference sample and the *measured* q, qdot (:meth:`dahl_gym.rig.Rig.measure`),
returns a torque, and the rig applies it (saturation, DAC, delay) and holds it over
[t_k, t_k+1) while the (compiled, batched) plant advances. Controller, sensing,
actuation and plant are compiled; the Python loop only sequences them.

L2_T and the peak errors are computed on the *true* velocity error ``w_d - qdot``
(the plant's velocity), not on the measured one: the metric scores the arm's motion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .metrics import l2t, peak_error_deg_s
from .params import EPISODE_DURATION, SAMPLE_PERIOD, PlantParams
from .plant import DEFAULT_SUBSTEPS
from .rig import Rig
from .scenarios import Scenario
from .trajectory import desired_acceleration, desired_velocity


@dataclass(frozen=True)
class Trial:
    """Histories of one closed-loop run, time first.

    t: (T+1,) s. w_d, and the truth q, qdot, z, velocity_error: (T+1, n, 2).
    torque: (T, n, 2) Nm, the torque applied (held) after each sample;
    commanded_torque: (T, n, 2) Nm, the controller's output before actuation.
    q_measured, qdot_measured: (T+1, n, 2), what the controller saw.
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

    @property
    def velocity_error(self) -> np.ndarray:
        """w~ = w_d - qdot with the plant's true qdot, (T+1, n, 2) rad/s."""
        return self.w_d - self.qdot

    def l2t(self) -> np.ndarray:
        """L2_T per env, (n,) rad/s (eq. 30)."""
        return np.atleast_1d(l2t(self.velocity_error, dt=float(self.t[1] - self.t[0])))

    def peaks_deg_s(self) -> np.ndarray:
        """Peak |w~_i| per env and joint, (n, 2) deg/s."""
        return np.atleast_2d(peak_error_deg_s(self.velocity_error))


def run_trial(
    controller,
    scenario: "Scenario | str | PlantParams" = "paper",
    duration: float = EPISODE_DURATION,
    dt: float = SAMPLE_PERIOD,
    substeps: int = DEFAULT_SUBSTEPS,
    num_envs: int = 1,
    rng: "np.random.Generator | int | None" = 0,
) -> Trial:
    """Run ``controller`` on the paper's trajectory from rest at q = 0 on a rig.

    controller: anything with ``reset(num_envs)`` and ``step(w_d, wdot_d, q, qdot)``
    (a :class:`baselines.Controller`); it sees only the rig's measurements.
    scenario: a :class:`~dahl_gym.scenarios.Scenario`, its name or file, or a
    :class:`PlantParams` (that plant, ideal sensing and actuation); default the paper.
    rng: Generator or seed for randomized draws and noise (default seed 0, so a run
    is reproducible; the same seed gives every controller the same draws).
    """
    steps = int(round(duration / dt))
    if steps < 1 or abs(steps * dt - duration) > 1e-9:
        raise ValueError(f"duration {duration} s must be a positive multiple of dt {dt} s")
    rig = Rig(scenario, num_envs=num_envs, dt=dt, substeps=substeps, rng=rng)
    plant, sensors = rig.plant, rig.sensors
    controller.reset(num_envs)
    t = np.arange(steps + 1) * dt
    w_d = np.ascontiguousarray(np.broadcast_to(desired_velocity(t)[:, None, :], (steps + 1, num_envs, 2)))
    wdot_d = np.ascontiguousarray(np.broadcast_to(desired_acceleration(t)[:, None, :], (steps + 1, num_envs, 2)))
    q = np.empty((steps + 1, num_envs, 2))
    qdot, z, q_meas, qdot_meas = (np.empty_like(q) for _ in range(4))
    torque = np.empty((steps, num_envs, 2))
    command = np.empty_like(torque)
    step = controller._step  # inputs are built here with the right shapes and dtypes
    for k in range(steps + 1):
        q[k], qdot[k], z[k] = plant.q, plant.qdot, plant.z  # the truth, for the metric
        q_meas[k], qdot_meas[k] = sensors.q, sensors.qdot  # = rig.measure(), without the copies
        if k == steps:
            break
        step(w_d[k], wdot_d[k], q_meas[k], qdot_meas[k], command[k])
        torque[k] = rig.apply(command[k])
    return Trial(
        t=t, w_d=w_d, q=q, qdot=qdot, z=z, torque=torque, commanded_torque=command, q_measured=q_meas, qdot_measured=qdot_meas
    )
