"""Closed-loop runs of a controller on the simulated plant: the paper's trial.

The loop is the one a real rig runs at 1 kHz: at each sample t_k = k h the controller
gets the reference sample and the measured q, qdot, returns a torque, and the torque is
held over [t_k, t_k+1) while the (compiled, batched) plant advances. Both controller
and plant are compiled; the Python loop only sequences them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .metrics import l2t, peak_error_deg_s
from .params import EPISODE_DURATION, SAMPLE_PERIOD, PlantParams
from .plant import DEFAULT_SUBSTEPS
from .rig import Rig
from .trajectory import desired_acceleration, desired_velocity


@dataclass(frozen=True)
class Trial:
    """Histories of one closed-loop run, time first.

    t: (T+1,) s. w_d, qdot, q, z, velocity_error: (T+1, n, 2). torque: (T, n, 2) Nm,
    the torque held after each sample.
    """

    t: np.ndarray
    w_d: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    z: np.ndarray
    torque: np.ndarray

    @property
    def velocity_error(self) -> np.ndarray:
        """w~ = w_d - qdot, (T+1, n, 2) rad/s."""
        return self.w_d - self.qdot

    def l2t(self) -> np.ndarray:
        """L2_T per env, (n,) rad/s (eq. 30)."""
        return np.atleast_1d(l2t(self.velocity_error, dt=float(self.t[1] - self.t[0])))

    def peaks_deg_s(self) -> np.ndarray:
        """Peak |w~_i| per env and joint, (n, 2) deg/s."""
        return np.atleast_2d(peak_error_deg_s(self.velocity_error))


def run_trial(
    controller,
    params: PlantParams = PlantParams(),
    duration: float = EPISODE_DURATION,
    dt: float = SAMPLE_PERIOD,
    substeps: int = DEFAULT_SUBSTEPS,
    num_envs: int = 1,
) -> Trial:
    """Run ``controller`` on the paper's trajectory from rest at q = 0.

    controller: anything with ``reset(num_envs)`` and ``step(w_d, wdot_d, q, qdot)``
    (a :class:`baselines.Controller`). Sensing is ideal here (the ``paper`` setup).
    """
    steps = int(round(duration / dt))
    if steps < 1 or abs(steps * dt - duration) > 1e-9:
        raise ValueError(f"duration {duration} s must be a positive multiple of dt {dt} s")
    rig = Rig(params, num_envs=num_envs, dt=dt, substeps=substeps)
    plant = rig.plant
    controller.reset(num_envs)
    t = np.arange(steps + 1) * dt
    w_d = np.ascontiguousarray(np.broadcast_to(desired_velocity(t)[:, None, :], (steps + 1, num_envs, 2)))
    wdot_d = np.ascontiguousarray(np.broadcast_to(desired_acceleration(t)[:, None, :], (steps + 1, num_envs, 2)))
    q = np.empty((steps + 1, num_envs, 2))
    qdot = np.empty_like(q)
    z = np.empty_like(q)
    torque = np.empty((steps, num_envs, 2))
    step = controller._step  # inputs are built here with the right shapes and dtypes
    for k in range(steps + 1):
        q[k], qdot[k], z[k] = plant.q, plant.qdot, plant.z  # the truth, for the metric
        if k == steps:
            break
        q_meas, qdot_meas = rig.measure()
        step(w_d[k], wdot_d[k], q_meas, qdot_meas, torque[k])
        rig.apply(torque[k])
    return Trial(t=t, w_d=w_d, q=q, qdot=qdot, z=z, torque=torque)
