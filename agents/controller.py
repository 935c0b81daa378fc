"""``ResidualController``: a baseline plus an exported residual policy, numpy only.

It is a controller like the baselines (:class:`baselines.Controller`: ``reset``, one
``step`` per 1 ms sample, ``predict`` on the measurement vector), so ``run_trial``,
``dahl-gym evaluate`` and the hardware backend run it unchanged. Per sample k it does
what ``DahlArmResidual-v0`` does around the policy:

* the wrapped baseline computes its torque from the sample's measurement;
* every ``action_period`` samples (k = 0, P, 2P, ...) the policy observation is built by
  the env's own code (:func:`dahl_gym.envs.core.observe`) and the policy's deterministic
  action, times ``residual_scale * torque_limit``, becomes the held residual;
* the integral of the measured velocity error is advanced after the sample is observed;
* for a policy trained with ``observe_disturbance`` (its metadata says so), the
  disturbance observer of the env (:class:`dahl_gym.disturbance.DisturbanceObserver`,
  the baseline's model) is advanced at every sample with the torque this controller
  commanded over the previous one, and its estimate ends the observation;
* with a ``residual_gate`` (metadata), the residual is multiplied by the observer's
  mismatch gate (:func:`dahl_gym.disturbance.mismatch_gate`), as in the env;
* the torque is baseline + held residual.

No torch: the policy is the plain-array export of ``dahl-gym export``
(:mod:`agents.policy_io`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from baselines import Controller, make_controller
from dahl_gym.disturbance import DisturbanceObserver, mismatch_gate
from dahl_gym.envs.core import observe

from .policy_io import NumpyPolicy, PolicyFileError, load_policy

# State columns (floats, so Controller.reset's masking applies to all of them).
_XI = slice(0, 2)  # integral of the measured velocity error, rad
_HELD = slice(2, 4)  # held residual torque, Nm
_K = 4  # samples since reset
_PREV = slice(5, 7)  # torque commanded at the previous sample, Nm (the disturbance observer's input)


class ResidualController(Controller):
    """Baseline + held residual of an exported policy (numpy only).

    Args:
        policy: a :class:`~agents.policy_io.NumpyPolicy` or the path of a ``policy.npz``.
        baseline: the controller to wrap; default: rebuilt from the policy's metadata
            (its name and gains).

    ``state`` columns: xi (2, rad), held residual (2, Nm), sample counter (1), previous
    commanded torque (2, Nm).
    """

    name = "residual"
    state_size = 7

    def __init__(self, policy: "NumpyPolicy | str | Path", baseline: Controller | None = None) -> None:
        self.policy = policy if isinstance(policy, NumpyPolicy) else load_policy(policy)
        meta = self.policy.metadata
        try:
            self.baseline = baseline if baseline is not None else make_controller(meta["baseline"], **meta["baseline_gains"])
            self.action_period = int(meta["action_period"])
            self.torque_limit = np.asarray(meta["torque_limit"], dtype=np.float64).reshape(2)
            self.action_scale = float(meta["residual_scale"]) * self.torque_limit
        except (KeyError, TypeError, ValueError) as exc:
            raise PolicyFileError(f"policy metadata unusable for a ResidualController: {exc}") from None
        if self.action_period < 1:
            raise PolicyFileError(f"action_period must be >= 1 sample, got {self.action_period}")
        self.observe_disturbance = bool(meta.get("observe_disturbance", False))
        self.obs_size = 18 if self.observe_disturbance else 16
        if self.policy.obs_size != self.obs_size:
            raise PolicyFileError(
                f"a residual policy {'with' if self.observe_disturbance else 'without'} observe_disturbance observes "
                f"{self.obs_size} entries, this one {self.policy.obs_size}"
            )
        try:
            self.residual_gate = float(meta.get("residual_gate") or 0.0)
        except (TypeError, ValueError):
            raise PolicyFileError(f"residual_gate must be a number, got {meta.get('residual_gate')!r}") from None
        self.observer = None
        if self.observe_disturbance or self.residual_gate > 0:
            self.observer = DisturbanceObserver(self.baseline.arm, self.baseline.friction, dt=self.baseline.dt)
        self.name = f"{self.baseline.name}+{meta.get('algo', 'policy')}"
        super().__init__(self.baseline.arm, self.baseline.friction, self.baseline.dt)

    @classmethod
    def load(cls, path: "str | Path", baseline: Controller | None = None) -> "ResidualController":
        """From a ``dahl-gym export`` file; :class:`~agents.policy_io.PolicyFileError` if unreadable."""
        return cls(load_policy(path), baseline)

    def reset(self, num_envs: int | None = None, mask=None) -> None:
        super().reset(num_envs, mask)
        if hasattr(self, "baseline"):
            self.baseline.reset(num_envs, mask)
            self._base = np.zeros((self.num_envs, 2))
            self._obs = np.zeros((self.num_envs, self.obs_size), dtype=np.float32)
            if self.observer is not None:
                self.observer.reset_like(self.num_envs, mask)

    def _step(self, w_d, wdot_d, q, qdot, out) -> None:
        if self.baseline.num_envs != self.num_envs:
            self.baseline.reset(self.num_envs)
        base = self._base
        self.baseline._step(w_d, wdot_d, q, qdot, base)
        state = self.state
        error = w_d - qdot
        dist = None
        if self.observer is not None:
            if self.observer.num_envs != self.num_envs:
                self.observer.reset(self.num_envs)
            dist = self.observer._update(q, qdot, state[:, _PREV])  # a strided view: numba takes it without a copy
        act = state[:, _K] % self.action_period == 0
        if act.any():
            obs = observe(q, qdot, w_d, wdot_d, base, error, state[:, _XI], self.torque_limit, out=self._obs,
                          disturbance=dist if self.observe_disturbance else None, action_scale=self.action_scale)  # fmt: skip
            action = self.policy.act(obs).astype(np.float64)
            torque = action * self.action_scale  # the env's order of operations: (a * scale) * gate
            if self.residual_gate > 0:
                torque *= mismatch_gate(self.observer.envelope, self.residual_gate, self.action_scale)[:, None]
            state[act, _HELD] = torque[act]
        state[:, _XI] += self.dt * error
        state[:, _K] += 1
        np.add(base, state[:, _HELD], out=out)
        state[:, _PREV] = out

    def residual_torque(self) -> np.ndarray:
        """The residual being held, (n, 2) Nm."""
        return self.state[:, _HELD].copy()

    def gains(self) -> dict:
        return {"baseline": self.baseline.name, **self.baseline.gains(), "action_period": [float(self.action_period)]}

    def __repr__(self) -> str:
        return f"ResidualController({self.baseline!r}, algo={self.policy.metadata.get('algo')!r})"
