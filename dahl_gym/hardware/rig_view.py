"""A backend seen through the :class:`~dahl_gym.rig.Rig` sample interface, for the envs.

The envs' core steps a Rig: ``reset(mask, q0, rng)``, ``measure()``, ``apply(torque)``,
and reads ``rig.sensors.q/qdot`` (the measurement) and ``rig.plant.q/qdot`` (the truth,
for the metric). :class:`BackendRig` gives any :class:`~dahl_gym.hardware.backend.Backend`
exactly those names, with arrays updated in place after every ``reset``/``apply``, so an
env takes a hardware backend by building ``BackendRig(open_backend("udp://..."),
episode_periods=N)`` where it builds its Rig::

    self.rig = BackendRig(open_backend(backend), episode_periods=self.last)   # instead of make_rig(n)

``plant.q/qdot`` hold the truth when the backend reports it (simulator, emulator) and
the measurement otherwise (a real arm); ``plant.z`` is NaN (no backend reports it).
``episode_periods`` lets the arm side end each episode by itself at sample N (a real-time
server would otherwise wait for a command after the last sample).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from .backend import Backend, Measurement, SimulatorBackend


def seed_of(rng):
    """An int seed for a UDP backend from what ``Rig.reset`` takes (None, an int, a
    Generator, one per row): a fresh ``default_rng(s)`` gives back ``s``."""
    if rng is None or isinstance(rng, (int, np.integer)):
        return None if rng is None else int(rng)
    if not isinstance(rng, np.random.Generator):
        rng = list(rng)
        if len(rng) != 1:
            raise ValueError(f"a UDP backend is one arm: got {len(rng)} generators")
        return seed_of(rng[0])
    entropy = getattr(rng.bit_generator, "seed_seq", None)
    entropy = getattr(entropy, "entropy", None)
    if isinstance(entropy, int) and 0 <= entropy < 2**63:
        return entropy
    return int(rng.integers(2**63))


class BackendRig:
    """A Rig-shaped view of ``backend`` (see the module docstring)."""

    def __init__(self, backend: Backend, episode_periods: int | None = None) -> None:
        self.backend = backend
        self.num_envs = n = backend.num_envs
        self.dt = backend.dt
        self.episode_periods = episode_periods
        self.time = np.zeros(n)
        self.plant = SimpleNamespace(q=np.zeros((n, 2)), qdot=np.zeros((n, 2)), z=np.full((n, 2), np.nan))
        self.sensors = SimpleNamespace(
            q=np.zeros((n, 2)), qdot=np.zeros((n, 2)), position_std=np.zeros((n, 2)), velocity_std=np.zeros((n, 2))
        )
        self.measurement: Measurement | None = None
        self._apply = self.apply  # the envs' fast-path name

    def _update(self, m: Measurement) -> None:
        self.measurement = m
        self.sensors.q[...] = m.q
        self.sensors.qdot[...] = m.qdot
        self.plant.q[...] = m.true_q if m.true_q is not None else m.q
        self.plant.qdot[...] = m.scoring_qdot
        self.time[...] = m.time

    def reset(self, mask=None, q0=None, rng=None) -> None:
        seed = rng if isinstance(self.backend, SimulatorBackend) else seed_of(rng)
        self._update(self.backend.reset(q0=q0, seed=seed, mask=mask, periods=self.episode_periods))

    def measure(self) -> tuple[np.ndarray, np.ndarray]:
        return self.sensors.q.copy(), self.sensors.qdot.copy()

    def apply(self, torque) -> np.ndarray:
        applied = self.backend.apply(torque)
        self._update(self.backend.measure())
        return applied

    def close(self) -> None:
        self.backend.close()
