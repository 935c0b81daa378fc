"""The simulated rig: truth plant + sensing + actuation, batch-first, one sample at a time.

It implements the one sample interface (:class:`dahl_gym.arm.Arm`) directly; the
closed-loop trial (:func:`dahl_gym.runner.run_trial`), the Gymnasium environments and the
hardware emulator all step it. Per 1 ms sample::

    rig = Rig("lab", num_envs=8)           # a Scenario, its name, a file, or PlantParams
    m = rig.reset(seed=0)                  # all rows at rest at q = 0 (draws if randomized)
    m.q, m.qdot                            # what the encoders give now, (n, 2) rad, rad/s
    applied = rig.apply(torque)            # actuation, then the plant advances one period
    m = rig.measure()                      # sample 1 (rig.current: the same, no copies)

What happens inside :meth:`Rig.apply`, in order: the command is saturated, DAC-quantised
and optionally delayed by one sample (:mod:`dahl_gym.actuation`); the drifting friction
parameters are set for the current time; the plant holds the applied torque for one
period (:class:`dahl_gym.plant.ArmPlant`); the sensors take the next measurement
(:mod:`dahl_gym.sensing`). The truth state is ``rig.plant.q``, ``.qdot``, ``.z`` (also
``measurement.true_q``, ``.true_qdot``); a controller must only use ``q`` and ``qdot``.

With the ``paper`` scenario (every effect off) the rig is the paper's plant bit for bit.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .actuation import Actuators
from .arm import MEAS_TRUTH, Arm, Measurement
from .dynamics import as_batch
from .params import (
    ARM_SIZE,
    FRICTION_SIZE,
    SAMPLE_PERIOD,
    PlantParams,
)
from .plant import DEFAULT_SUBSTEPS, ArmPlant, pack_params
from .scenarios import Scenario, _drift_friction, get_scenario, pack_truth, unpack_truth
from .sensing import Sensors


def as_generator(rng: np.random.Generator | int | None) -> np.random.Generator:
    """A numpy Generator from a Generator (used as is), a seed, or None (fresh entropy)."""
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or (isinstance(rng, (int, np.integer)) and not isinstance(rng, bool)):
        return np.random.default_rng(rng)
    raise TypeError(f"rng must be a numpy Generator, an int seed or None, got {type(rng).__name__}")


class Rig(Arm):
    """A batch of ``num_envs`` simulated rigs of one scenario (an :class:`~dahl_gym.arm.Arm`).

    Args:
        scenario: a :class:`~dahl_gym.scenarios.Scenario`, a registered name
            (``"paper"``, ``"lab"``, ``"randomized"``), a ``.yaml``/``.toml`` file, or a
            :class:`~dahl_gym.params.PlantParams` (one, or one per env) used as the truth
            plant with ideal sensing and actuation.
        num_envs: batch size n.
        dt: sample period, s. substeps: plant sub-steps per sample.
        rng: numpy Generator (or seed) for randomized draws and noise keys; replaced by
            the ``seed`` given to :meth:`reset` (which also takes one seed per row).

    The constructor resets every row. Attributes: ``scenario``, ``plant``
    (:class:`ArmPlant`, the truth state), ``time`` (n,) s since each row's reset,
    ``values`` (the per-env scenario values: dotted key -> (n, 2) or (n,) array, the
    current draws for a randomized scenario), ``sensors``, ``actuators``, ``rng``,
    ``current`` (the live :class:`~dahl_gym.arm.Measurement`: the sensors', plant's and
    actuators' own arrays).
    """

    knows_truth = True

    def __init__(
        self,
        scenario: Scenario | str | PlantParams | Sequence[PlantParams] = "paper",
        num_envs: int = 1,
        dt: float = SAMPLE_PERIOD,
        substeps: int = DEFAULT_SUBSTEPS,
        rng: np.random.Generator | int | None = None,
    ) -> None:
        self.plant = ArmPlant(num_envs=num_envs, dt=dt, substeps=substeps)
        n = self.num_envs = self.plant.num_envs
        self.dt = self.plant.dt
        self._given_plant = None
        if isinstance(scenario, PlantParams) or (
            isinstance(scenario, Sequence) and not isinstance(scenario, str)
        ):
            arm, fric = pack_params(scenario)
            if arm.shape[0] not in (1, n):
                raise ValueError(f"got {arm.shape[0]} parameter sets for {n} envs")
            self._given_plant = (
                np.repeat(arm, n // arm.shape[0], axis=0),
                np.repeat(fric, n // fric.shape[0], axis=0),
            )
            self.scenario = Scenario(
                name="custom-plant", description="a given PlantParams; ideal sensing and actuation"
            )
        else:
            self.scenario = get_scenario(scenario)
        self._nominal = (
            self.scenario.nominal()
        )  # the model the mismatch is relative to (base_model)
        self.rng = as_generator(rng)
        self._clock = 0  # samples applied since construction
        self._reset_clock = np.zeros(n, dtype=np.int64)  # the clock at each row's reset
        self.sensors = Sensors(n, self.dt)
        self.actuators = Actuators(n)
        self.values = self.scenario.values(n)
        self._arm = np.empty((n, ARM_SIZE))
        self._fric_base = np.empty((n, 2, FRICTION_SIZE))
        self._fric = np.empty((n, 2, FRICTION_SIZE))
        self._drift_coulomb = np.zeros((n, 2))
        self._drift_viscous = np.zeros((n, 2))
        self._drift_time_constant = np.ones(n)
        self._drifts = False
        self._applied = np.zeros((n, 2))
        self._sample = np.zeros(n, dtype=np.int64)  # k since each row's reset
        self._time = np.zeros(n)  # s since each row's reset
        self._configure(np.ones(n, dtype=bool), self.values)
        self.name = f"sim:{self.scenario.name}"
        self._current = Measurement(
            sample=self._sample,
            time=self._time,
            q=self.sensors.q,
            qdot=self.sensors.qdot,
            applied_torque=self._applied,
            state=np.ones(n, dtype=np.int64),
            fault=np.zeros(n, dtype=np.int64),
            flags=np.full(n, MEAS_TRUTH, dtype=np.int64),
            true_q=self.plant.q,
            true_qdot=self.plant.qdot,
            resolution=self.sensors.resolution,
        )  # fmt: skip; the live arrays: the state is ARMED (1), never a fault
        self.reset()

    @property
    def time(self) -> np.ndarray:
        """Time since each row's reset, (n,) s (a fresh array)."""
        return (self._clock - self._reset_clock) * self.dt

    @property
    def current(self) -> Measurement:
        """The live measurement (see :class:`~dahl_gym.arm.Arm`): q, qdot, the truth and the
        applied torque are the rig's own arrays; sample and time are refreshed on access."""
        np.subtract(self._clock, self._reset_clock, out=self._sample)
        np.multiply(self._sample, self.dt, out=self._time)
        return self._current

    @property
    def bristle_state(self) -> np.ndarray:
        """The truth plant's bristle states z, (n, 2) rad (its own array)."""
        return self.plant.z

    @property
    def sample(self) -> np.ndarray:
        """Samples since each row's reset, (n,) int64 (a fresh array)."""
        return self._clock - self._reset_clock

    # --- parameters ----------------------------------------------------------------
    def _configure(self, rows: np.ndarray, values: dict[str, np.ndarray]) -> None:
        """Set the parameters of ``rows`` from per-row values (k entries each)."""
        for key, v in values.items():
            self.values[key][rows] = v
        if self._given_plant is None:
            arm, fric = pack_truth(values, self._nominal)
        else:
            arm, fric = self._given_plant[0][rows], self._given_plant[1][rows]
        self._arm[rows] = arm
        self._fric_base[rows] = fric
        self._fric[rows] = fric
        self._drift_coulomb[rows] = values["friction.drift_coulomb"]
        self._drift_viscous[rows] = values["friction.drift_viscous"]
        self._drift_time_constant[rows] = values["friction.drift_time_constant"]
        self._drifts = bool(self._drift_coulomb.any() or self._drift_viscous.any())
        self.sensors.configure(rows, values)
        self.actuators.configure(rows, values)
        self.plant.set_packed_params(self._arm, self._fric)

    def truth_params(self, env: int = 0) -> PlantParams:
        """The truth plant of row ``env`` for the coming period (its draws, its friction
        drift at ``time[env]``)."""
        return unpack_truth(self._arm[env], self._fric[env])

    def _update_drift(self) -> None:
        _drift_friction(
            self._fric_base,
            self._drift_coulomb,
            self._drift_viscous,
            self._drift_time_constant,
            self.time,
            self._fric,
        )
        self.plant.set_packed_params(self._arm, self._fric)

    # --- the sample interface ------------------------------------------------------
    def reset(self, q0=None, seed=None, mask=None, periods: int | None = None) -> Measurement:
        """Reset all rows (or those where ``mask`` (n,) is True) to rest at ``q0``; return
        the measurement of sample 0 (:meth:`measure`).

        q0: (n, 2) or (2,) rad, default 0 (hanging down).
        seed: the randomness of the reset rows, one of

        * a numpy Generator (e.g. an env's ``np_random``) or an int seed: it becomes the
          rig's generator, and the reset rows' draws come from it together (an int seed
          on all rows gives exactly the rig built with ``rng=seed``);
        * a sequence of Generators or seeds, one per reset row (in row order): row i's
          draws come from its own generator only, so a row equals a single rig reset
          with that generator, whatever the rest of the batch does;
        * None: the rig's current generator.

        From each row's generator: first the randomized scenario's draws
        (:meth:`~dahl_gym.scenarios.Scenario.sample`), then the row's 64-bit sensor-noise
        key. The delay line, velocity difference, filter and noise counter restart.
        periods: accepted for the interface (a simulated episode has no length of its own).
        """
        self._reset(mask, q0, seed)
        return self.measure()

    def _reset(self, mask=None, q0=None, seed=None) -> None:
        """:meth:`reset` without building the returned measurement (the envs' path)."""
        rows = np.ones(self.num_envs, bool) if mask is None else np.asarray(mask, dtype=bool)
        if rows.shape != (self.num_envs,):
            raise ValueError(f"mask must have shape ({self.num_envs},), got {rows.shape}")
        q0 = np.zeros((1, 2)) if q0 is None else as_batch(q0, "q0")
        if q0.shape[0] not in (1, self.num_envs):
            raise ValueError(f"q0 must have shape (2,) or ({self.num_envs}, 2), got {q0.shape}")
        index = np.flatnonzero(rows)
        if seed is not None and not isinstance(seed, (np.random.Generator, int, np.integer)):
            generators = [as_generator(g) for g in seed]
            if len(generators) != len(index):
                raise ValueError(f"seed: got {len(generators)} seeds for {len(index)} reset rows")
            self._draw(rows, generators)
        else:
            if seed is not None:
                self.rng = as_generator(seed)
            self._draw(rows, [self.rng])
        self.plant.q[rows] = np.broadcast_to(q0, (self.num_envs, 2))[rows]
        self.plant.qdot[rows] = 0.0
        self.plant.z[rows] = 0.0
        self._reset_clock[rows] = self._clock
        self._applied[rows] = 0.0
        if self._drifts:
            self._update_drift()
        self.actuators.reset(rows)
        self.sensors.sample(self.plant.q, self.plant.qdot, rows=rows, restart=rows)

    def _draw(self, rows: np.ndarray, generators: list[np.random.Generator]) -> None:
        """Scenario draws (if randomized), then noise keys, for ``rows``: from one generator
        for all of them, or from one generator per row (one call each, then vectorised)."""
        k = int(rows.sum())
        if k == 0:
            return
        width = self.scenario.draw_width
        if len(generators) == 1:
            uniform = generators[0].random((k, width))
            keys = generators[0].integers(0, 2**63, size=k, dtype=np.int64)
        else:
            uniform, keys = np.empty((k, width)), np.empty(k, dtype=np.int64)
            for t, g in enumerate(
                generators
            ):  # the same calls as the one-generator path with k = 1
                uniform[t] = g.random((1, width))[0]
                keys[t] = g.integers(0, 2**63, size=1, dtype=np.int64)[0]
        if self.scenario.randomized:
            self._configure(rows, self.scenario.sample_from_uniform(uniform))
        self.sensors.noise_key[rows] = keys.astype(np.uint64)

    def measure(self) -> Measurement:
        """The measurement at the current sample (measured q rad, qdot rad/s, the truth, the
        torque held over the last period; see :class:`~dahl_gym.arm.Measurement`), fresh arrays."""
        return self.current.copy()

    def apply(self, torque) -> np.ndarray:
        """Command ``torque`` (n, 2) Nm for one period; returns the applied torque (n, 2) Nm.

        The applied torque is the command after saturation, DAC and delay; the plant
        holds it over the period, then the sensors take the next measurement.
        """
        torque = np.ascontiguousarray(torque, dtype=np.float64)
        if torque.shape != (self.num_envs, 2):
            raise ValueError(f"torque must have shape ({self.num_envs}, 2), got {torque.shape}")
        return self.apply_into(torque).copy()

    def apply_into(self, torque: np.ndarray) -> np.ndarray:
        """:meth:`apply` for a caller that guarantees a C-contiguous float64 (n, 2) array.

        Returns the rig's own applied-torque buffer (valid until the next call); the
        per-sample fast path of the envs and trials.
        """
        if not self.actuators.apply(torque, self._applied):
            raise ValueError("torque contains NaN or inf")
        self.plant.step(self._applied)
        self._clock += 1
        if self._drifts:
            self._update_drift()  # the friction of the next period, at its start time
        self.sensors.sample(self.plant.q, self.plant.qdot)
        return self._applied
