"""The direct-torque env seen through a controller's interface: SI measurements in, Nm out.

:class:`MeasurementObservation` wraps ``DahlArmTorque-v0`` so that anything with the
controllers' ``predict(obs, state, episode_start, deterministic)`` on the (n, 8)
measurement vector (the four baselines) can be scored by stable-baselines3's
``evaluate_policy``::

    from stable_baselines3.common.evaluation import evaluate_policy
    env = MeasurementObservation(gym.make("DahlArmTorque-v0", torque_penalty=0.0))
    mean_return, _ = evaluate_policy(make_controller("pd-dahl"), env, n_eval_episodes=1)
    l2t = (-mean_return / env.unwrapped.core.horizon) ** 0.5     # run_trial's L2_T

At the env's default 1 ms action period the controller sees at every sample exactly what
``run_trial`` gives it, and its torque is held over that sample. Without torque penalty
the episode return is ``-H L2_T^2`` (H policy steps; docs/envs.md, Rewards). With a
longer action period the torque of the period's first sample is held over the period.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

#: The observation's columns, SI units; the same layout as ``baselines.MEASUREMENT_FIELDS``
#: (``dahl_gym`` does not import ``baselines``; a test keeps the two equal).
FIELDS = ("w_d1", "w_d2", "wdot_d1", "wdot_d2", "q1", "q2", "qdot1", "qdot2")


class MeasurementObservation(gym.Wrapper):
    """``DahlArmTorque-v0`` with the raw measurement as observation and the torque in Nm as action.

    ## Observation Space

    ``Box(-inf, inf, (8,), float64)``, unnormalised:

    | index | observation | unit |
    |---|---|---|
    | 0, 1 | desired velocity w_d1, w_d2 at this sample | rad/s |
    | 2, 3 | desired acceleration wdot_d1, wdot_d2 | rad/s^2 |
    | 4, 5 | measured q1, q2 (the rig's encoders) | rad |
    | 6, 7 | measured qdot1, qdot2 (the rig's velocity estimate) | rad/s |

    float64, so the measurement reaches the controller unrounded (SB3's ``DummyVecEnv``
    buffers observations in the space's dtype).

    ## Action Space

    ``Box(-torque_limit, torque_limit, (2,), float64)``: the motor torque in Nm, divided by
    the env's torque limit into its normalised action (clipped there to [-1, 1]).

    Rewards, episode end and info are the wrapped env's.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        core = env.unwrapped.core
        if core.config.mode != "torque":
            raise ValueError(
                "MeasurementObservation wraps the direct-torque env (DahlArmTorque-v0): a controller's "
                f"predict returns the whole motor torque, got an env in {core.config.mode!r} mode"
            )
        self._scale = np.array(core.config.action_scale, dtype=np.float64)  # Nm per unit action
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(len(FIELDS),), dtype=np.float64)
        self.action_space = spaces.Box(-self._scale, self._scale, dtype=np.float64)

    def _measurement(self) -> np.ndarray:
        core = self.env.unwrapped.core
        return np.concatenate([core.w_now[0], core.wdot_now[0], core.q_meas[0], core.qdot_meas[0]])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        _, info = self.env.reset(seed=seed, options=options)
        return self._measurement(), info

    def step(self, action):
        torque = np.asarray(action, dtype=np.float64).reshape(2)
        _, reward, terminated, truncated, info = self.env.step(torque / self._scale)
        return self._measurement(), reward, terminated, truncated, info
