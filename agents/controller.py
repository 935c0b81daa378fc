"""``ResidualController``: a baseline plus an exported residual policy, numpy only.

It is a controller like the baselines (:class:`baselines.Controller`: ``reset``, one
``step`` per 1 ms sample, ``predict`` on the measurement vector), so ``run_trial``,
``dahl-gym evaluate`` and the hardware backend run it unchanged. Per sample k it does
what ``DahlArmResidual-v0`` does around the policy:

* the wrapped baseline computes its torque from the sample's measurement;
* every ``action_period`` samples (k = 0, P, 2P, ...) the policy observation is built by
  the env's own encoder (:func:`dahl_gym.observation.observe`) and the policy's deterministic
  action, times ``residual_scale * torque_limit``, becomes the held residual;
* the integral of the measured velocity error is advanced after the sample is observed;
* for a policy trained with ``observe_disturbance`` (its metadata says so), the
  disturbance observer of the env (:class:`dahl_gym.disturbance.DisturbanceObserver`,
  the baseline's model) is advanced at every sample with the torque this controller
  commanded over the previous one, and its estimate ends the observation;
* with a ``residual_gate`` (metadata), the residual is multiplied by the observer's
  mismatch gate (:func:`dahl_gym.disturbance.mismatch_gate`), as in the env;
* for a policy trained with a reference ``preview`` (metadata: the offsets in samples),
  the observation ends with ``w_d(k + m) - w_d(k)`` per offset, read from the trial's
  reference table (``run_trial`` hands it over with :meth:`ResidualController.set_reference`
  before the trial; the paper trajectory otherwise), held at its last sample, by the env's
  own kernel (:func:`dahl_gym.observation.encode_extras`); with ``observe_previous_action``
  the residual held over the period just ended follows;
* for a policy trained with ``compensate_disturbance`` (metadata), the held residual adds
  the observer's ``-d_hat`` (the policy corrects ``baseline+dob``), as in the env;
* with ``residual_ramp`` (metadata), the residual ramps linearly to each new value over
  the period instead of stepping, as in the env;
* the observer's bandwidths and the compensation period (metadata ``observer_bandwidth``,
  ``filter_bandwidth``, ``compensation_period``; absent: 50, 50 and the action period, as
  policies exported before they existed were trained) and the compensated velocity lag
  (``velocity_lag``; absent: none) are the env's;
* the torque is baseline + held residual.

All of it but the policy and the observation is :class:`dahl_gym.residual.ResidualControl`,
the component the residual env steps, so env and deployed controller agree by
construction. No torch: the policy is the plain-array export of ``dahl-gym export``
(:mod:`agents.policy_io`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from baselines import Controller, make_controller
from baselines.residual import ResidualBaseline
from dahl_gym.observation import encode_extras, obs_size, observe, preview_offsets
from dahl_gym.params import EPISODE_DURATION

from .policy_io import NumpyPolicy, PolicyFileError, load_policy


def observer_settings(settings: dict) -> dict:
    """The disturbance observer's settings among ``settings`` (a run's env or a policy's
    metadata): observer_bandwidth, filter_bandwidth (1/s), compensation_period (samples) and
    velocity_lag ([2] s), only those set (a run without them used the defaults). Raises
    TypeError/ValueError."""
    out = {
        k: float(settings[k])
        for k in ("observer_bandwidth", "filter_bandwidth")
        if settings.get(k) is not None
    }
    if settings.get("compensation_period") is not None:
        out["compensation_period"] = int(settings["compensation_period"])
    if settings.get("velocity_lag") is not None:
        lag = [float(v) for v in settings["velocity_lag"]]
        if len(lag) != 2:
            raise ValueError(
                f"velocity_lag: two time constants expected, got {settings['velocity_lag']!r}"
            )
        out["velocity_lag"] = lag
    return out


class ResidualController(ResidualBaseline):
    """Baseline + held residual of an exported policy (numpy only).

    Args:
        policy: a :class:`~agents.policy_io.NumpyPolicy` (or anything with its ``act``,
            ``obs_size`` and ``metadata``) or the path of a ``policy.npz``.
        baseline: the controller to wrap; default: rebuilt from the policy's metadata
            (its name and gains).

    ``state`` columns: xi (2, rad); the held residual, the sample counter, the previous
    commanded torque and the observer live in ``control``
    (:class:`dahl_gym.residual.ResidualControl`, the residual env's own component).
    """

    name = "residual"

    def __init__(
        self, policy: NumpyPolicy | str | Path, baseline: Controller | None = None
    ) -> None:
        self.policy = load_policy(policy) if isinstance(policy, (str, Path)) else policy
        meta = self.policy.metadata
        try:
            baseline = (
                baseline
                if baseline is not None
                else make_controller(meta["baseline"], **meta["baseline_gains"])
            )
            action_period = int(meta["action_period"])
            torque_limit = np.asarray(meta["torque_limit"], dtype=np.float64).reshape(2)
            residual_scale = float(meta["residual_scale"])
        except (KeyError, TypeError, ValueError) as exc:
            raise PolicyFileError(
                f"policy metadata unusable for a ResidualController: {exc}"
            ) from None
        if action_period < 1:
            raise PolicyFileError(f"action_period must be >= 1 sample, got {action_period}")
        self.observe_disturbance = bool(meta.get("observe_disturbance", False))
        self.observe_previous_action = bool(meta.get("observe_previous_action", False))
        self.compensate_disturbance = bool(meta.get("compensate_disturbance", False))
        self.residual_ramp = bool(meta.get("residual_ramp", False))
        try:  # the observer's settings; a policy exported without them used the defaults
            observer = observer_settings(meta)
        except (TypeError, ValueError):
            raise PolicyFileError("policy metadata: observer_bandwidth, filter_bandwidth, compensation_period and "
                                  "velocity_lag must be numbers") from None  # fmt: skip
        try:
            self.preview = preview_offsets(meta.get("preview") or 0, action_period)
        except ValueError as exc:
            raise PolicyFileError(
                f"policy metadata unusable for a ResidualController: {exc}"
            ) from None
        self.obs_size = obs_size(
            True, self.observe_disturbance, self.preview, self.observe_previous_action
        )
        if self.policy.obs_size != self.obs_size:
            raise PolicyFileError(
                f"a residual policy {'with' if self.observe_disturbance else 'without'} observe_disturbance"
                f"{f', preview {list(self.preview)}' if self.preview else ''}"
                f"{', observe_previous_action' if self.observe_previous_action else ''} observes "
                f"{self.obs_size} entries, this one {self.policy.obs_size}"
            )
        self._extras = bool(self.preview) or self.observe_previous_action
        self._extras_start = obs_size(True, self.observe_disturbance)
        self._offsets = np.asarray(self.preview, dtype=np.int64)
        self._duration = float(meta.get("duration") or EPISODE_DURATION)
        self._ref_w: np.ndarray | None = (
            None  # (1 or n, T + 1, 2): the trial's w_d, for the preview
        )
        try:
            gate = float(meta.get("residual_gate") or 0.0)
        except (TypeError, ValueError):
            raise PolicyFileError(
                f"residual_gate must be a number, got {meta.get('residual_gate')!r}"
            ) from None
        self.name = f"{baseline.name}{'+dob' if self.compensate_disturbance else ''}+{meta.get('algo', 'policy')}"
        try:
            super().__init__(baseline, residual_scale, torque_limit, action_period, observer=self.observe_disturbance, gate=gate,
                             compensate=self.compensate_disturbance, ramp=self.residual_ramp, **observer)  # fmt: skip
        except ValueError as exc:
            raise PolicyFileError(
                f"policy metadata unusable for a ResidualController: {exc}"
            ) from None
        self._obs = np.zeros((1, self.obs_size), dtype=np.float32)

    @property
    def residual_gate(self) -> float:
        return self.control.gate

    @property
    def observer(self):
        return self.control.observer

    @classmethod
    def load(cls, path: str | Path, baseline: Controller | None = None) -> ResidualController:
        """From a ``dahl-gym export`` file; :class:`~agents.policy_io.PolicyFileError` if unreadable."""
        return cls(load_policy(path), baseline)

    def set_reference(self, w_d, wdot_d=None) -> None:
        """The trial's reference ahead of time, for the preview: w_d (T + 1, 2) or
        (T + 1, n, 2) rad/s (``run_trial``'s table; wdot_d is not needed). Sample k of the
        trial (counted from :meth:`reset`) reads row k + m, the last row beyond the end.
        Without it the preview reads the paper trajectory (of the metadata's ``duration``)."""
        table = np.asarray(w_d, dtype=np.float64)
        if table.ndim == 2:
            table = table[:, None, :]
        if table.ndim != 3 or table.shape[2] != 2 or table.shape[0] < 1:
            raise ValueError(
                f"reference w_d must have shape (T + 1, 2) or (T + 1, n, 2), got {np.shape(w_d)}"
            )
        self._ref_w = np.ascontiguousarray(table.transpose(1, 0, 2))

    def _reference_table(self) -> np.ndarray:
        if self._ref_w is None:
            from dahl_gym.envs.references import paper_reference

            self._ref_w = np.ascontiguousarray(paper_reference(self._duration, self.dt)[0][None])
        if self._ref_w.shape[0] not in (1, self.num_envs):
            raise ValueError(
                f"the reference has {self._ref_w.shape[0]} rows, the controller {self.num_envs}"
            )
        return self._ref_w

    def _action(self, w_d, wdot_d, q, qdot) -> np.ndarray:
        if self._obs.shape[0] != self.num_envs:
            self._obs = np.zeros((self.num_envs, self.obs_size), dtype=np.float32)
        control = self.control
        obs = observe(q, qdot, w_d, wdot_d, control.base, w_d - qdot, self.state[:, 0:2], self.torque_limit, out=self._obs,
                      disturbance=control.disturbance if self.observe_disturbance else None,
                      action_scale=self.action_scale)  # fmt: skip
        if (
            self._extras
        ):  # control.count is this sample's index k; control.held the last period's residual
            encode_extras(self._reference_table(), control.count, self._offsets, control.held, self.action_scale,
                          self._extras_start, self.observe_previous_action, obs)  # fmt: skip
        return self.policy.act(obs).astype(np.float64)

    def gains(self) -> dict:
        return {
            "baseline": self.baseline.name,
            **self.baseline.gains(),
            "action_period": [float(self.action_period)],
        }

    def __repr__(self) -> str:
        return f"ResidualController({self.baseline!r}, algo={self.policy.metadata.get('algo')!r})"
