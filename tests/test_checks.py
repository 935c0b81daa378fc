"""`dahl-gym check` (dahl_gym.envs.checks): every contract check fails on an env broken in
exactly the way it is meant to catch, and a check that could not run is not a pass."""

import gymnasium as gym
import numpy as np
import pytest

from dahl_gym import ENV_IDS
from dahl_gym.defaults import ENV_RESIDUAL_SCALE as RESIDUAL_SCALE
from dahl_gym.envs import checks
from dahl_gym.envs.arm_env import ArmEnv
from dahl_gym.envs.checks import format_report, run_checks
from dahl_gym.envs.residual_env import DahlArmResidualEnv
from dahl_gym.envs.torque_env import DahlArmTorqueEnv

RESIDUAL = "DahlArmResidual-v0"
TORQUE = "DahlArmTorque-v0"
CLASSES = {TORQUE: DahlArmTorqueEnv, RESIDUAL: DahlArmResidualEnv}
MAX_STEPS = {env_id: gym.spec(env_id).max_episode_steps for env_id in ENV_IDS}


def _status(env_id, check, **kwargs):
    (result,) = run_checks([env_id], checks=[check], **kwargs)
    return result


@pytest.fixture
def broken_id():
    """Register an env id built by a factory for the test; removed afterwards."""
    made = []

    def register(factory, max_episode_steps=None):
        env_id = f"BrokenArm{len(made)}-v0"
        gym.register(id=env_id, entry_point=factory, max_episode_steps=max_episode_steps)
        made.append(env_id)
        return env_id

    yield register
    for env_id in made:
        del gym.registry[env_id]


# --- seeding: a reset that ignores the seed ---------------------------------------------------
@pytest.mark.parametrize("scenario", ["paper", "lab"])
@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("ignored_as", ["unseeded", "always seed 0"])
def test_seeding_fails_when_reset_ignores_the_seed(monkeypatch, env_id, scenario, ignored_as):
    assert _status(env_id, "seeding", scenario=scenario).status == "pass"
    reset = ArmEnv.reset

    def reset_ignoring_the_seed(self, *, seed=None, options=None):
        return reset(self, seed=None if ignored_as == "unseeded" else 0, options=options)

    monkeypatch.setattr(ArmEnv, "reset", reset_ignoring_the_seed)
    result = _status(env_id, "seeding", scenario=scenario)
    assert result.status == "fail", format_report([result])
    assert "seed" in result.message


# --- the return: a reward on the measured instead of the true velocity error -------------------
class MeasuredErrorReward(gym.Wrapper):
    """The env with its reward recomputed from the *measured* velocity error (one sample per
    step: the factories below set a 1 ms action period)."""

    def step(self, action):
        obs, _, terminated, truncated, info = self.env.step(action)
        core = self.env.unwrapped.core
        clipped = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        reward = -float(
            np.sum((core.w_now[0] - core.qdot_meas[0]) ** 2)
        ) - core.config.torque_penalty * float(clipped @ clipped)
        return obs, reward, terminated, truncated, info


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_return_check_fails_when_the_reward_uses_the_measured_error(broken_id, env_id):
    cls = CLASSES[env_id]
    broken = broken_id(lambda **kw: MeasuredErrorReward(cls(**{"action_period": 1, **kw})))
    # on lab measured != true; on paper (ideal sensing, the default) they are equal, so the
    # check also runs on lab-sensing there: the broken reward fails on both
    for scenario in ("lab", "paper"):
        result = _status(broken, "return_is_l2t", scenario=scenario, duration=1.0)
        assert result.status == "fail" and "info['l2t']" in result.message, format_report([result])
        assert _status(env_id, "return_is_l2t", scenario=scenario, duration=1.0).status == "pass"
    (default,) = run_checks(
        [broken], checks=["return_is_l2t"], duration=1.0
    )  # dahl-gym check's default scenario
    assert default.status == "fail" and "lab-sensing" in default.message, format_report([default])


# --- the residual bound: ten times too large ------------------------------------------------------
def _ten_times_the_bound(**kwargs):
    """The residual env applying 10 x the residual bound it reports (and was asked for)."""
    scale = kwargs.pop("residual_scale", RESIDUAL_SCALE)
    env = DahlArmResidualEnv(residual_scale=10 * scale, **kwargs)
    object.__setattr__(env.unwrapped.core.config, "residual_scale", scale)
    return env


@pytest.mark.parametrize("scenario", ["paper", "lab"])
def test_residual_bound_check_fails_on_a_ten_times_larger_bound(broken_id, scenario):
    broken = broken_id(_ten_times_the_bound)
    result = _status(broken, "residual_bound", scenario=scenario)
    assert result.status == "fail" and "exceeds the residual bound" in result.message, (
        format_report([result])
    )
    assert _status(RESIDUAL, "residual_bound", scenario=scenario).status == "pass"
    assert _status(TORQUE, "residual_bound", scenario=scenario).status == "n/a"


def test_residual_bound_check_fails_when_full_action_falls_short(broken_id):
    def half_the_bound(**kwargs):
        scale = kwargs.pop("residual_scale", RESIDUAL_SCALE)
        env = DahlArmResidualEnv(residual_scale=scale / 2, **kwargs)
        object.__setattr__(env.unwrapped.core.config, "residual_scale", scale)
        return env

    result = _status(broken_id(half_the_bound), "residual_bound")
    assert result.status == "fail" and "full actions" in result.message, format_report([result])


# --- the episode length: truncation one step late (or early) -----------------------------------------
def _one_step_late(cls):
    """An env whose episodes run one policy step past the duration it reports."""

    def make(**kwargs):
        env = cls(**kwargs)
        duration, period = (
            env.unwrapped.core.config.duration,
            env.unwrapped.core.config.action_period,
        )
        env = cls(**{**kwargs, "duration": duration + period * 1e-3})
        object.__setattr__(env.unwrapped.core.config, "duration", duration)
        return env

    return make


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("time_limit", ["right", "one late"])
def test_episode_length_check_fails_on_truncation_one_step_late(broken_id, env_id, time_limit):
    steps = MAX_STEPS[env_id] + (1 if time_limit == "one late" else 0)
    broken = broken_id(_one_step_late(CLASSES[env_id]), max_episode_steps=steps)
    result = _status(broken, "episode_length")
    assert result.status == "fail" and "late" in result.message, format_report([result])


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_episode_length_check_fails_on_a_time_limit_one_step_early(broken_id, env_id):
    broken = broken_id(CLASSES[env_id], max_episode_steps=MAX_STEPS[env_id] - 1)
    result = _status(broken, "episode_length")
    assert result.status == "fail" and "early" in result.message, format_report([result])
    assert _status(env_id, "episode_length", scenario="lab").status == "pass"


# --- skips are not passes ----------------------------------------------------------------------------
def test_a_skipped_check_fails_the_command_unless_allowed(monkeypatch, capsys):
    from dahl_gym_cli import main

    def cannot_run(env_id, kwargs):
        raise checks.Skip("needs a thing that is not installed")

    monkeypatch.setitem(checks.CHECKS, "determinism", cannot_run)
    assert main(["check", TORQUE, "--only", "determinism"]) == 1
    captured = capsys.readouterr()
    assert (
        "SKIP" in captured.out
        and "not installed" in captured.out
        and "--allow-skip" in captured.err
    )
    assert main(["check", TORQUE, "--only", "determinism", "--allow-skip"]) == 0
    with pytest.raises(AssertionError, match="not installed"):
        checks.assert_env_ok(TORQUE, checks=["determinism"])
    assert checks.assert_env_ok(TORQUE, checks=["determinism"], allow_skip=True)[0].status == "skip"


def test_a_check_that_does_not_apply_is_not_a_skip(capsys):
    from dahl_gym_cli import main

    assert main(["check", TORQUE, "--only", "residual_bound,zero_residual_is_baseline"]) == 0
    out = capsys.readouterr().out
    assert out.count("N/A") == 2 and "0 skipped, 2 not applicable" in out


# --- the observation: frozen at reset, or blind to the state ----------------------------------------
class FrozenObservation(gym.Wrapper):
    """The env whose every step returns the reset observation."""

    def reset(self, **kwargs):
        self._frozen, info = self.env.reset(**kwargs)
        return self._frozen, info

    def step(self, action):
        _, reward, terminated, truncated, info = self.env.step(action)
        return self._frozen.copy(), reward, terminated, truncated, info


class ClockObservation(FrozenObservation):
    """The env observing only the time: the reset observation plus the step count."""

    def step(self, action):
        _, reward, terminated, truncated, info = self.env.step(action)
        steps = float(self.env.unwrapped.core.steps[0])
        space = self.observation_space
        return (
            np.clip(self._frozen + np.float32(1e-3 * steps), space.low, space.high),
            reward,
            terminated,
            truncated,
            info,
        )


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("wrapper, message", [(FrozenObservation, "still the reset one"),
                                              (ClockObservation, "different measured states")])  # fmt: skip
def test_observation_check_fails_when_the_observation_ignores_the_state(
    broken_id, env_id, wrapper, message
):
    broken = broken_id(lambda **kw: wrapper(CLASSES[env_id](**kw)))
    for scenario in ("paper", "lab"):
        assert _status(env_id, "observation_responds", scenario=scenario).status == "pass"
        result = _status(broken, "observation_responds", scenario=scenario)
        assert result.status == "fail" and message in result.message, format_report([result])
