"""The simulated rig: plant + sensing + actuation, batch-first, one sample at a time.

This is the one core that the closed-loop trial (:func:`dahl_gym.rollout.run_trial`),
the Gymnasium environments and the hardware emulator all step. Per 1 ms sample::

    q_meas, qdot_meas = rig.measure()      # what the encoders give now, (n, 2)
    applied = rig.apply(torque)            # actuation, then the plant advances one period

In the ``paper`` scenario sensing is ideal (the plant's q, qdot) and actuation applies
the commanded torque unchanged.
"""

from __future__ import annotations

import numpy as np

from .dynamics import as_batch
from .params import SAMPLE_PERIOD, PlantParams
from .plant import DEFAULT_SUBSTEPS, ArmPlant


class Rig:
    """A batch of ``num_envs`` simulated rigs.

    Args:
        params: the truth plant (one set or one per env).
        num_envs: batch size n.
        dt: sample period, s. substeps: plant sub-steps per sample.

    Attributes: ``plant`` (:class:`ArmPlant`), ``time`` (n,) s since each env's reset.
    """

    def __init__(
        self,
        params: PlantParams = PlantParams(),
        num_envs: int = 1,
        dt: float = SAMPLE_PERIOD,
        substeps: int = DEFAULT_SUBSTEPS,
    ) -> None:
        self.plant = ArmPlant(params, num_envs=num_envs, dt=dt, substeps=substeps)
        self.num_envs = self.plant.num_envs
        self.dt = self.plant.dt
        self.time = np.zeros(self.num_envs)

    def reset(self, mask=None, q0=None) -> None:
        """Reset all envs (or the rows where ``mask`` is True) to rest at ``q0`` (default 0)."""
        rows = np.ones(self.num_envs, bool) if mask is None else np.asarray(mask, dtype=bool)
        if rows.shape != (self.num_envs,):
            raise ValueError(f"mask must have shape ({self.num_envs},), got {rows.shape}")
        q0 = np.zeros((1, 2)) if q0 is None else as_batch(q0, "q0")
        self.plant.q[rows] = np.broadcast_to(q0, (self.num_envs, 2))[rows]
        self.plant.qdot[rows] = 0.0
        self.plant.z[rows] = 0.0
        self.time[rows] = 0.0

    def measure(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured (q rad, qdot rad/s) at the current sample, each (n, 2), fresh arrays."""
        return self.plant.q.copy(), self.plant.qdot.copy()

    def apply(self, torque) -> np.ndarray:
        """Apply the commanded torque (n, 2) Nm for one period; returns the applied torque."""
        torque = np.ascontiguousarray(torque, dtype=np.float64)
        if torque.shape != (self.num_envs, 2):
            raise ValueError(f"torque must have shape ({self.num_envs}, 2), got {torque.shape}")
        self.plant.step(torque)
        self.time += self.dt
        return torque
