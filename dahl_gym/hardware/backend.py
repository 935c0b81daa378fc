"""The backend interface: one arm (or a batch of simulated ones) behind reset / measure / apply.

A plain control loop, the paper's trial (:func:`dahl_gym.hardware.loop.run_backend_trial`)
and the Gymnasium envs all drive a backend the same way, the sample ordering of
:func:`dahl_gym.rollout.run_trial`::

    backend = open_backend("sim", scenario="lab")      # or open_backend("udp://127.0.0.1:5005")
    m = backend.reset(seed=0)                          # sample 0: Measurement
    for k in range(10_000):
        torque = controller.step(w_d[k], wdot_d[k], m.q, m.qdot)   # (n, 2) Nm
        backend.apply(torque)                          # held over [t_k, t_k+1)
        m = backend.measure()                          # sample k + 1
    backend.close()

Two implementations: :class:`SimulatorBackend` (a :class:`~dahl_gym.rig.Rig`, batch-first,
no network) and :class:`~dahl_gym.hardware.client.UdpBackend` (one arm behind
``dahl-gym serve``: the emulator or a real driver). Both return the same
:class:`Measurement`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from ..params import SAMPLE_PERIOD
from . import protocol as P


class BackendError(RuntimeError):
    """The backend cannot continue (no server, a timeout, a refused request)."""


class ArmFault(BackendError):
    """The arm side latched a fault (watchdog, e-stop, trip, shutdown): torque is zero.

    ``fault`` is a :class:`~dahl_gym.hardware.protocol.Fault`; clear it with
    ``backend.clear_fault()`` (the explicit re-arm), then ``reset()`` again.
    """

    def __init__(self, fault: P.Fault, message: str = "") -> None:
        super().__init__(message or f"the arm side latched fault {P.Fault(fault).name}")
        self.fault = P.Fault(fault)


@dataclass(frozen=True)
class Measurement:
    """What the arm gives at one sample, batch-first (n rows; n = 1 for an arm).

    sample: (n,) int, k since the episode's reset; time: (n,) s since the reset (k h on
    the simulator and in lockstep, the arm side's clock in real time).
    q: (n, 2) rad and qdot: (n, 2) rad/s, measured; counts: (n, 2) int64 encoder counts.
    applied_torque: (n, 2) Nm, the torque held over the previous period (0 at sample 0).
    state, fault, flags: (n,) int, :class:`~dahl_gym.hardware.protocol.State`,
    :class:`~dahl_gym.hardware.protocol.Fault` and ``MEAS_*`` bits.
    true_q, true_qdot: (n, 2) the plant's truth when the backend knows it (simulator,
    emulator), else None; L2_T is scored on ``true_qdot`` when present, as ``run_trial``
    does, and on the measured ``qdot`` otherwise (a real arm).
    """

    sample: np.ndarray
    time: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    counts: np.ndarray
    applied_torque: np.ndarray
    state: np.ndarray
    fault: np.ndarray
    flags: np.ndarray
    true_q: np.ndarray | None = None
    true_qdot: np.ndarray | None = None

    @property
    def scoring_qdot(self) -> np.ndarray:
        """The velocity the metric uses: the truth if known, else the measurement, (n, 2) rad/s."""
        return self.true_qdot if self.true_qdot is not None else self.qdot

    @classmethod
    def from_body(cls, body: P.MeasurementBody) -> "Measurement":
        truth = bool(body.flags & P.MEAS_TRUTH)
        row = lambda pair: np.array([pair], dtype=np.float64)  # noqa: E731
        return cls(
            sample=np.array([body.sample]),
            time=np.array([body.time]),
            q=row(body.q),
            qdot=row(body.qdot),
            counts=np.array([body.counts], dtype=np.int64),
            applied_torque=row(body.applied),
            state=np.array([body.state]),
            fault=np.array([body.fault]),
            flags=np.array([body.flags]),
            true_q=row(body.true_q) if truth else None,
            true_qdot=row(body.true_qdot) if truth else None,
        )


class Backend(ABC):
    """An arm (or a batch of simulated arms) stepped at a fixed period.

    Attributes: ``num_envs`` (rows), ``dt`` (s), ``name`` (for tables and logs),
    ``knows_truth`` (measurements carry the plant's truth).
    """

    num_envs: int = 1
    dt: float = SAMPLE_PERIOD
    name: str = "backend"
    knows_truth: bool = False

    @abstractmethod
    def reset(self, q0=None, seed=None, mask=None, periods: int | None = None) -> Measurement:
        """Start an episode at rest at ``q0`` ((2,) or (n, 2) rad, default 0) and return
        sample 0. seed: the simulated rig's draws and noise (int or Generator; default 0,
        as ``run_trial``). mask: (n,) bool, reset only those rows (simulator).
        periods: the episode's length if known (the arm side then ends it by itself)."""

    @abstractmethod
    def measure(self) -> Measurement:
        """The measurement at the current sample (after the last ``apply``)."""

    @abstractmethod
    def apply(self, torque) -> np.ndarray:
        """Command ``torque`` (n, 2) Nm for the current period; returns the torque applied
        over it (n, 2) Nm (after limits, amplifier, delay). Advances one sample."""

    def episode_stats(self) -> dict:
        """Timing and packet statistics of the current (or last) episode; {} if none."""
        return {}

    def close(self) -> None:
        """Stop (zero torque) and release the backend."""

    def __enter__(self) -> "Backend":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class SimulatorBackend(Backend):
    """The simulated rig as a backend: ``num_envs`` rows of ``scenario``, no network.

    ``reset`` without ``mask`` builds the rig afresh with ``rng=seed`` (as
    :func:`dahl_gym.rollout.run_trial` and the emulator do), so the three agree sample
    for sample; with ``mask`` it resets those rows (``Rig.reset``). Measurements carry
    the plant's truth.
    """

    knows_truth = True

    def __init__(self, scenario="paper", num_envs: int = 1, dt: float = SAMPLE_PERIOD, substeps: int | None = None) -> None:
        from ..plant import DEFAULT_SUBSTEPS
        from ..rig import Rig

        self._rig_type = Rig
        self.scenario = scenario
        self.dt = float(dt)
        self.substeps = DEFAULT_SUBSTEPS if substeps is None else int(substeps)
        self.rig = Rig(scenario, num_envs=num_envs, dt=dt, substeps=self.substeps, rng=0)
        self.num_envs = self.rig.num_envs
        self.name = f"sim:{self.rig.scenario.name}"
        self.sample = np.zeros(self.num_envs, dtype=np.int64)
        self._applied = np.zeros((self.num_envs, 2))
        self._zeros = np.zeros(self.num_envs, dtype=np.int64)

    def reset(self, q0=None, seed=None, mask=None, periods: int | None = None) -> Measurement:
        seed = 0 if seed is None else seed
        if mask is None and isinstance(seed, (int, np.integer, np.random.Generator)):
            self.rig = self._rig_type(self.scenario, num_envs=self.num_envs, dt=self.dt, substeps=self.substeps, rng=seed)
            if q0 is not None:
                self.rig.reset(q0=q0, rng=seed)
            rows = np.ones(self.num_envs, dtype=bool)
        else:  # some rows, or one generator per row: the rig's own masked reset
            rows = np.ones(self.num_envs, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
            self.rig.reset(mask=rows, q0=q0, rng=seed)
        self.sample[rows] = 0
        self._applied[rows] = 0.0
        return self.measure()

    def measure(self) -> Measurement:
        rig = self.rig
        q, qdot = rig.measure()
        resolution = np.where(rig.sensors.resolution > 0, rig.sensors.resolution, 2 * np.pi / 655_360)
        return Measurement(
            sample=self.sample.copy(), time=rig.time.copy(), q=q, qdot=qdot,
            counts=np.rint(q / resolution).astype(np.int64), applied_torque=self._applied.copy(),
            state=np.full(self.num_envs, int(P.State.ARMED)), fault=self._zeros.copy(),
            flags=np.full(self.num_envs, P.MEAS_TRUTH), true_q=rig.plant.q.copy(), true_qdot=rig.plant.qdot.copy(),
        )  # fmt: skip

    def apply(self, torque) -> np.ndarray:
        applied = self.rig.apply(torque)
        self._applied[...] = applied
        self.sample += 1
        return applied


def open_backend(spec: str = "sim", scenario="paper", num_envs: int = 1, key: bytes | None = None, **kwargs) -> Backend:
    """``"sim"`` -> :class:`SimulatorBackend` of ``scenario``; ``"udp://HOST:PORT"`` ->
    :class:`~dahl_gym.hardware.client.UdpBackend` (one arm; the scenario is the server's).

    key: the shared key for a non-loopback server (or ``DAHL_GYM_KEY_FILE``).
    """
    if spec == "sim":
        return SimulatorBackend(scenario, num_envs=num_envs, **kwargs)
    from .client import UdpBackend

    if num_envs != 1:
        raise ValueError(f"a UDP backend is one arm: num_envs must be 1, got {num_envs}")
    return UdpBackend(spec, key=key, **kwargs)
