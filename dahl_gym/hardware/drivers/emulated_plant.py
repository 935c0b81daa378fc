"""What the emulated motors (MIT and moteus) share: the simulated arm behind them."""

from __future__ import annotations

import numpy as np


class EmulatedPlant:
    """A one-row simulated rig (``self.rig``) that emulated motors drive.

    The subclass sets ``_rig_type``, ``scenario``, ``seed``, ``_lock`` and ``_pending``
    before its first :meth:`reset`, and calls :meth:`_stepped` after each period.
    ``on_step``: called with the plant's truth after each reset and period (the emulator
    process publishes it to the driver, :mod:`.emulator_process`)."""

    on_step = None

    def reset(self, q0=None, seed: int | None = None) -> None:
        """A fresh rig of the scenario with ``seed`` (default the emulator's), at rest at ``q0``."""
        with self._lock:
            seed = self.seed if seed is None else int(seed)
            self.rig = self._rig_type(self.scenario, num_envs=1, rng=seed)
            if q0 is not None:
                self.rig.reset(q0=np.asarray(q0, dtype=np.float64), seed=seed)
            self._pending = [None, None]
            self._round_deadline = None
            self._stepped()

    def _stepped(self) -> None:
        if self.on_step is not None:
            self.on_step(*self.truth())

    def truth(self):
        """The plant's true (q rad, qdot rad/s), each a pair."""
        q, v = self.rig.plant.q[0], self.rig.plant.qdot[0]
        return (float(q[0]), float(q[1])), (float(v[0]), float(v[1]))
