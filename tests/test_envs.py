"""The Gymnasium environments: the sanity suite over every id, and the env contracts."""

import dataclasses
import inspect
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import dahl_gym
from baselines import make_controller
from dahl_gym import ENV_IDS
from dahl_gym.defaults import TORQUE_LIMIT, VELOCITY_LIMIT
from dahl_gym.envs import references
from dahl_gym.envs.checks import CHECKS, assert_env_ok, format_report, run_checks
from dahl_gym.envs.vector_env import ArmVectorEnv
from dahl_gym.identification.model_file import nominal_model
from dahl_gym.params import DahlParams

RESIDUAL = "DahlArmResidual-v0"
TORQUE = "DahlArmTorque-v0"


# --- the sanity suite, every id ---------------------------------------------------------
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_sanity_suite(env_id):
    results = assert_env_ok(env_id)
    assert {r.name for r in results} == set(CHECKS)


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("scenario", ["lab", "randomized"])
def test_sanity_suite_other_scenarios(env_id, scenario):
    checks = ["determinism", "single_vs_vector", "zero_residual_is_baseline", "finite_random_actions", "return_is_l2t",
              "seeding", "episode_length", "residual_bound"]  # fmt: skip
    assert_env_ok(env_id, checks=checks, scenario=scenario)


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("scenario", ["lab", "randomized"])
def test_full_sanity_suite_other_scenarios(env_id, scenario):
    assert_env_ok(env_id, scenario=scenario)


def test_ids_registered_with_both_entry_points():
    assert set(ENV_IDS) >= {TORQUE, RESIDUAL}
    for env_id in ENV_IDS:
        spec = gym.spec(env_id)
        assert spec.entry_point and spec.vector_entry_point
        assert spec.max_episode_steps is not None


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_make_and_make_vec(env_id):
    env = gym.make(env_id)
    horizon = env.unwrapped.core.horizon
    assert env.spec.max_episode_steps == horizon  # 10 s at the default action period
    assert horizon * env.unwrapped.core.period == 10_000
    venv = gym.make_vec(env_id, num_envs=4)
    assert isinstance(venv, ArmVectorEnv)
    assert venv.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP  # as sync/async
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (4, env.observation_space.shape[0]) and obs.dtype == np.float32
    venv.close()
    env.close()


def test_import_registers_without_heavy_dependencies():
    code = (
        "import sys, gymnasium as gym, dahl_gym\n"
        "assert all(i in gym.registry for i in dahl_gym.ENV_IDS)\n"
        "bad = [m for m in ('torch', 'stable_baselines3', 'matplotlib') if m in sys.modules]\n"
        "assert not bad, bad\n"
        "env = gym.make('DahlArmResidual-v0'); env.reset(seed=0); env.step(env.action_space.sample())\n"
        "assert 'matplotlib' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


# --- arguments --------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"scenario": "no-such-rig"}, "unknown scenario"),
        ({"baseline": "pid"}, "unknown baseline"),
        ({"action_period": -10}, "positive"),
        ({"action_period": 0}, "positive"),
        ({"action_period": 2.5}, "multiple of the 1 ms"),
        ({"residual_scale": -0.1}, "residual_scale"),
        ({"reference": "sinusoid"}, "unknown reference"),
        ({"duration": 0.015}, "whole number of action periods"),
        ({"torque_safety": 0.5}, "torque_safety"),
    ],
)
def test_bad_kwargs_are_clear_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make(RESIDUAL, **kwargs)
    with pytest.raises(ValueError, match=match):
        gym.make_vec(RESIDUAL, num_envs=2, **kwargs)


def test_baseline_can_be_a_controller_object():
    ctrl = make_controller("pd-dahl", k0=(0.5, 0.5))
    env = gym.make(RESIDUAL, baseline=ctrl)
    assert env.unwrapped.core.controller is not ctrl  # each env its own copy
    results = assert_env_ok(RESIDUAL, checks=["zero_residual_is_baseline"], baseline=ctrl)
    assert "pd-dahl" in results[0].message
    with pytest.raises(ValueError, match="controller"):
        gym.make(RESIDUAL, baseline=42)


def test_direct_env_has_no_baseline_argument():
    with pytest.raises(TypeError, match="'baseline' \\(an option of the residual env only\\)"):
        gym.make(TORQUE, baseline="pd-dahl")
    with pytest.raises(TypeError, match="'observe_disturbance'"):
        gym.make_vec(TORQUE, num_envs=2, observe_disturbance=True)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_an_unknown_keyword_is_a_type_error_naming_it(env_id):
    with pytest.raises(TypeError, match="'torque_limt' \\(did you mean 'torque_limit'\\?\\)"):
        gym.make(env_id, torque_limt=3.0)
    with pytest.raises(TypeError, match="VectorEnv got an unexpected keyword argument 'nope'"):
        gym.make_vec(env_id, num_envs=2, nope=1)


# Every option at a value other than its default (an option forwarded nowhere would show;
# backend: the one other value needs a server, tests/test_hardware.py).
_OPTIONS = {
    "scenario": "lab",
    "action_period": 2,
    "reference": "family",
    "duration": 0.5,
    "torque_limit": (12.0, 3.0),
    "velocity_limit": 8.0,
    "torque_safety": 4.0,
    "torque_penalty": 1e-5,
    "termination_penalty": 3.0,
    "backend": "sim",
}
_RESIDUAL_OPTIONS = {
    "baseline": "pd-static", "baseline_kwargs": {"kv": (40.0, 4.0)}, "residual_scale": 0.3,
    "action_rate_penalty": 0.01, "observe_disturbance": True, "residual_gate": 0.05,
    "model": nominal_model(), "preview": 2, "observe_previous_action": True, "compensate_disturbance": True,
    "residual_ramp": True, "observer_bandwidth": 60.0, "filter_bandwidth": 70.0,
    "compensation_period": 2, "velocity_lag": (0.001, 0.002),
}  # fmt: skip


@pytest.mark.parametrize("env_id, mode", [(TORQUE, "torque"), (RESIDUAL, "residual")])
def test_every_env_class_forwards_every_option_of_the_one_declaration(env_id, mode):
    from dahl_gym.envs.core import EnvConfig, option_names

    options = dict(_OPTIONS, **(_RESIDUAL_OPTIONS if mode == "residual" else {}))
    assert set(options) == set(option_names(mode))  # the tables above name every option
    expected = EnvConfig.build(mode, **options)
    again = dataclasses.replace(expected)  # normalising a normalised config changes nothing
    assert all(np.array_equal(getattr(again, n), getattr(expected, n)) for n in option_names(mode)
               if n not in ("scenario", "model", "baseline_kwargs"))  # fmt: skip
    single = gym.make(env_id, **options).unwrapped
    vector = gym.make_vec(env_id, num_envs=2, **options)
    for config in (single.config, vector.config):
        for name in ("mode", *option_names(mode)):
            a, b = getattr(config, name), getattr(expected, name)
            if name == "scenario":
                a, b = a.scenario.name, b.scenario.name
            assert np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b, name
    assert vector.core.controller is None or vector.core.controller.name == "pd-static"
    for cls in (type(single), type(vector)):
        params = inspect.signature(cls).parameters
        assert set(option_names(mode)) <= set(params)  # help() shows the options
        assert all(f"``{name}``" in cls.__doc__ for name in option_names(mode))
        assert "{options}" not in cls.__doc__


def test_the_hyperparameters_env_keys_are_options_of_the_residual_env():
    from agents.hyperparams import ENV_KEYS
    from dahl_gym.envs.core import option_names

    assert set(ENV_KEYS) <= set(option_names("residual"))


def test_the_env_guide_names_every_option():
    from dahl_gym.envs.core import OPTION_NAMES

    guide = (Path(__file__).resolve().parents[1] / "docs" / "envs.md").read_text()
    assert [name for name in OPTION_NAMES if f"`{name}`" not in guide] == []


def test_action_period_must_be_integer_ms_type():
    with pytest.raises(TypeError, match="action_period"):
        gym.make(RESIDUAL, action_period="10")


# --- actions ----------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_raises(env_id, bad):
    env = gym.make(env_id)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step(np.array([0.0, bad]))
    venv = gym.make_vec(env_id, num_envs=2)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="NaN or inf"):
        venv.step(np.array([[0.0, 0.0], [bad, 0.0]]))


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_out_of_range_actions_are_clipped(env_id):
    outs = []
    for action in ([7.0, -3.0], [1.0, -1.0]):
        env = gym.make(env_id)
        env.reset(seed=1)
        outs.append([env.step(np.array(action)) for _ in range(5)])
    for a, b in zip(*outs):
        np.testing.assert_array_equal(a[0], b[0])
        assert a[1] == b[1]


def test_wrong_action_shape_is_an_error():
    env = gym.make(RESIDUAL)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))


def test_stepping_after_the_end_needs_reset():
    env = gym.make(RESIDUAL, duration=0.02).unwrapped
    env.reset(seed=0)
    env.step(np.zeros(2))
    _, _, _, truncated, _ = env.step(np.zeros(2))
    assert truncated
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2))


# --- rewards, metrics, the baseline -------------------------------------------------------
@pytest.mark.parametrize("scenario", ["paper", "lab"])
@pytest.mark.parametrize("baseline", ["pd-dahl", "id-static"])
def test_zero_residual_return_maps_to_the_baseline_l2t(scenario, baseline):
    env = gym.make(RESIDUAL, scenario=scenario, baseline=baseline)
    env.reset(seed=5)
    rewards = []
    while True:
        _, reward, terminated, truncated, info = env.step(np.zeros(2))
        rewards.append(reward)
        if terminated or truncated:
            break
    assert truncated and not terminated and len(rewards) == 1000
    core = env.unwrapped.core
    trial = core.config.scenario.trial(make_controller(baseline), 10.0, core.episode_seeds[0])
    assert info["l2t"] == trial.l2t()[0]  # exactly, as reproduce
    np.testing.assert_array_equal(info["peak_error_deg_s"], trial.peaks_deg_s()[0])
    assert np.sqrt(-np.mean(rewards)) == pytest.approx(info["l2t"], rel=1e-12)


def test_reproduce_table_value_equals_the_env():
    from baselines.compare import compare_baselines

    result = compare_baselines("paper")
    env = gym.make(RESIDUAL, baseline="pd-static")
    env.reset(seed=0)
    while not (out := env.step(np.zeros(2)))[3]:
        pass
    assert out[4]["l2t"] == result.l2t("pd-static")


def test_direct_env_with_the_baseline_torque_tracks_like_the_baseline():
    """Feeding the baseline's torque as the direct action reproduces the closed loop."""
    env = gym.make(TORQUE, torque_limit=(40.0, 40.0), velocity_limit=(50.0, 50.0)).unwrapped
    env.reset(seed=0)
    core = env.core
    ctrl = make_controller("pd-dahl")
    ctrl.reset(1)
    torque = np.empty((1, 2))
    while True:
        ctrl.step_into(
            core.w_now.copy(),
            core.wdot_now.copy(),
            core.q_meas.copy(),
            core.qdot_meas.copy(),
            torque,
        )
        _, _, terminated, truncated, info = env.step(torque[0] / 40.0)
        if terminated or truncated:
            break
    expected = dahl_gym.run_trial(make_controller("pd-dahl")).l2t()[0]
    assert info["l2t"] == pytest.approx(expected, rel=1e-6)


@pytest.mark.parametrize("scenario", ["paper", "lab"])
def test_full_residual_action_adds_residual_scale_times_torque_limit(scenario):
    """Gate off: applied torque minus the baseline's = +-residual_scale x torque_limit at |a| = 1."""
    scale, limit = 0.2, np.array([12.0, 3.0])
    env = gym.make(
        RESIDUAL, scenario=scenario, residual_scale=scale, torque_limit=limit, action_period=1
    ).unwrapped
    env.reset(seed=0)
    core = env.core
    for k in range(30):
        action = np.array([1.0, -1.0]) * (-1) ** k
        baseline = core.base[0].copy()  # the baseline torque of the sample about to be applied
        env.step(action)
        np.testing.assert_allclose(
            core.torque[0] - baseline, action * scale * limit, rtol=0, atol=1e-12
        )


def test_torque_penalty_is_documented_size():
    env = gym.make(RESIDUAL, torque_penalty=1e-3)
    env.reset(seed=0)
    _, r_zero, *_ = env.step(np.zeros(2))
    env.reset(seed=0)
    _, r_full, *_ = env.step(np.ones(2))
    assert r_zero <= 0 and r_full < r_zero


def test_action_rate_penalty_charges_the_change_of_the_clipped_action():
    """reward(c) - reward(0) = -c ||a_k - a_(k-1)||^2 with a_(-1) = 0, actions clipped,
    and the previous action forgotten at a reset."""
    c = 0.5
    envs = [gym.make(RESIDUAL, action_rate_penalty=p, reference="family") for p in (0.0, c)]
    actions = [np.array([0.3, -0.2]), np.array([1.7, 0.4]), np.array([0.1, 0.4])]  # 1.7 counts as 1
    for seed in (0, 1):  # the second episode starts from a zero previous action again
        for env in envs:
            env.reset(seed=seed)
        previous = np.zeros(2)
        for a in actions:
            r0, rc = (env.step(a)[1] for env in envs)
            change = np.clip(a, -1, 1) - previous
            assert rc - r0 == pytest.approx(-c * float(change @ change), rel=1e-9, abs=1e-15)
            previous = np.clip(a, -1, 1)
    with pytest.raises(ValueError, match="action_rate_penalty must be a number >= 0"):
        gym.make(RESIDUAL, action_rate_penalty=-1.0)


def test_episode_info_has_the_torque_smoothness_of_run_trial():
    """info['dtau_rms'] at the end of a zero-residual episode = the RMS sample-to-sample
    change of the torque run_trial commands with the baseline alone (evaluate's dtau RMS)."""
    from agents.evaluation import torque_smoothness
    from dahl_gym.runner import run_trial

    env = gym.make(RESIDUAL, scenario="lab", duration=2.0)
    env.reset(seed=0)
    done, info = False, {}
    while not done:
        _, _, terminated, truncated, info = env.step(np.zeros(2))
        done = terminated or truncated
    trial = run_trial(make_controller("pd-dahl"), "lab", duration=2.0, seed=0)
    expected, _ = torque_smoothness(trial.commanded_torque[:, 0, :], 1e-3)
    np.testing.assert_allclose(info["dtau_rms"], expected, rtol=1e-9)
    assert np.all(np.asarray(info["dtau_rms"]) > 0)


def test_velocity_safety_terminates_with_the_penalty():
    env = gym.make(RESIDUAL).unwrapped
    env.reset(seed=0)
    env.core.set_state(qdot=(11.0, 0.0))
    _, reward, terminated, truncated, info = env.step(np.zeros(2))
    assert terminated and not truncated and info["terminated_by_safety"]
    limit_cost = np.sum(np.square(VELOCITY_LIMIT))
    assert reward < -limit_cost * (env.core.horizon - 1) * 0.999


def test_fixed_termination_penalty():
    rewards = []
    for penalty in (0.0, 3.0):
        env = gym.make(RESIDUAL, termination_penalty=penalty).unwrapped
        env.reset(seed=0)
        env.core.set_state(qdot=(11.0, 0.0))
        _, reward, terminated, _, _ = env.step(np.zeros(2))
        assert terminated
        rewards.append(reward)
    assert rewards[0] - rewards[1] == pytest.approx(3.0)


# --- vector env and SB3 adapter ---------------------------------------------------------------
def test_vector_env_autoresets_in_the_same_step_and_honours_max_episode_steps():
    venv = gym.make_vec(RESIDUAL, num_envs=2, max_episode_steps=3, autoreset_mode="same_step")
    venv.reset(seed=[4, 9])
    for _ in range(2):
        _, _, _, truncated, infos = venv.step(np.zeros((2, 2)))
        assert not truncated.any() and not infos
    obs, _, _, truncated, infos = venv.step(np.zeros((2, 2)))
    assert truncated.all() and infos["_final_obs"].all()
    assert infos["final_info"]["episode_time"] == pytest.approx([0.03, 0.03])
    np.testing.assert_array_equal(venv.unwrapped.core.k, [0, 0])  # new episodes started


def test_vector_seed_list_equals_single_envs():
    venv = gym.make_vec(TORQUE, num_envs=2)
    obs, _ = venv.reset(seed=[10, 3])
    actions = np.random.default_rng(0).uniform(-1, 1, (20, 2, 2))
    singles = [gym.make(TORQUE) for _ in range(2)]
    for env, seed in zip(singles, (10, 3)):
        env.reset(seed=seed)
    for a in actions:
        v = venv.step(a)
        for i, env in enumerate(singles):
            s = env.step(a[i])
            np.testing.assert_array_equal(s[0], v[0][i])
            assert s[1] == v[1][i]


def test_sb3_vec_env_adapter_reports_terminal_observation():
    pytest.importorskip("stable_baselines3")
    from agents.vec_env import DahlArmVecEnv

    venv = DahlArmVecEnv(RESIDUAL, num_envs=2, duration=0.03)
    venv.seed(1)
    obs = venv.reset()
    assert obs.shape == (2, 16)
    for _ in range(2):
        _, _, dones, infos = venv.step(np.zeros((2, 2), np.float32))
        assert not dones.any() and infos[0] == {"TimeLimit.truncated": False}
    obs, rewards, dones, infos = venv.step(np.zeros((2, 2), np.float32))
    assert dones.all() and rewards.dtype == np.float32
    for info in infos:
        assert info["TimeLimit.truncated"] is True
        assert info["terminal_observation"].shape == (16,)
        assert info["l2t"] > 0
    assert venv.core.k.tolist() == [0, 0]
    venv.close()


def test_sb3_learns_on_the_adapter():
    """PPO collects whole episodes through the adapter and takes gradient steps on them."""
    sb3 = pytest.importorskip("stable_baselines3")
    import torch
    from stable_baselines3.common.vec_env import VecMonitor

    from agents.vec_env import DahlArmVecEnv

    venv = VecMonitor(
        DahlArmVecEnv(RESIDUAL, num_envs=2, duration=0.1)
    )  # episodes of 10 policy steps
    model = sb3.PPO("MlpPolicy", venv, n_steps=16, batch_size=16, n_epochs=1, seed=0, device="cpu")
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(64)
    assert model.num_timesteps == 64
    episodes = list(model.ep_info_buffer)
    assert len(episodes) == 6 and all(e["l"] == 10 and -1.0 < e["r"] < 0.0 for e in episodes), (
        episodes
    )
    changed = [not torch.equal(a, b.detach()) for a, b in zip(before, model.policy.parameters())]
    assert all(changed), changed  # every layer got a gradient step
    venv.close()


def test_sb3_adapter_attributes_and_methods_honour_indices():
    """The rows share one batch: reads give one value per requested row; writes and calls act
    on every row once, and are refused for a strict subset of rows."""
    pytest.importorskip("stable_baselines3")
    from agents.vec_env import DahlArmVecEnv, MixedVecEnv

    venv = DahlArmVecEnv(RESIDUAL, num_envs=3, duration=0.03)
    assert venv.get_attr("render_mode") == [None] * 3
    assert venv.get_attr("num_envs", indices=[0, 2]) == [3, 3] and venv.get_attr(
        "num_envs", indices=1
    ) == [3]
    with pytest.raises(IndexError, match="out of range"):
        venv.get_attr("render_mode", indices=[3])
    venv.set_attr("tag", "a")
    venv.set_attr("tag", "b", indices=[2, 0, 1])
    with pytest.raises(ValueError, match="share one batch"):
        venv.set_attr("tag", "c", indices=[1])
    assert venv.get_attr("tag", indices=[1]) == ["b"]
    calls = []
    venv.set_attr("probe", lambda: calls.append(1) or len(calls))
    assert venv.env_method("probe") == [1, 1, 1] and calls == [1]  # called once for the batch
    with pytest.raises(ValueError, match="share one batch"):
        venv.env_method("probe", indices=[0, 1])
    assert calls == [1]
    mixed = MixedVecEnv([venv, DahlArmVecEnv(RESIDUAL, num_envs=1, duration=0.03)])
    mixed.set_attr("tag", "x")
    mixed.set_attr("tag", "y", indices=[3])  # every row of the second part
    assert mixed.get_attr("tag") == ["x", "x", "x", "y"] and mixed.get_attr(
        "tag", indices=[3, 0]
    ) == ["y", "x"]
    with pytest.raises(ValueError, match="share one batch"):
        mixed.set_attr("tag", "z", indices=[0, 3])
    assert mixed.env_method("probe", indices=[0, 1, 2]) == [2, 2, 2] and calls == [1, 1]
    mixed.close()


# --- a controller scored by SB3's evaluate_policy ---------------------------------------------
@pytest.mark.parametrize("scenario", ["paper", "lab"])
def test_evaluate_policy_scores_a_controller_on_the_measurement_view(scenario):
    """README: predict on the (n, 8) measurement vector lets evaluate_policy score a controller;
    the return is -H L2_T^2 of the closed loop, the same loop as the baseline's own."""
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.evaluation import evaluate_policy

    from baselines import MEASUREMENT_FIELDS
    from dahl_gym.envs import MeasurementObservation
    from dahl_gym.envs.measurement import FIELDS

    assert FIELDS == MEASUREMENT_FIELDS
    env = MeasurementObservation(
        gym.make(TORQUE, scenario=scenario, duration=2.0, torque_penalty=0.0)
    )
    returns, lengths = evaluate_policy(
        make_controller("pd-dahl"), env, n_eval_episodes=1, warn=False, return_episode_rewards=True
    )
    horizon = env.unwrapped.core.horizon
    assert lengths == [horizon]
    baseline = gym.make(RESIDUAL, scenario=scenario, baseline="pd-dahl", duration=2.0)
    baseline.reset(seed=0)
    while not (out := baseline.step(np.zeros(2)))[3]:
        pass
    assert np.sqrt(-returns[0] / horizon) == pytest.approx(out[4]["l2t"], rel=1e-6)


def test_measurement_view_is_si_and_refuses_the_residual_env():
    from dahl_gym.envs import MeasurementObservation

    env = MeasurementObservation(gym.make(TORQUE, torque_limit=(12.0, 3.0)))
    obs, _ = env.reset(seed=0)
    assert (
        obs.shape == (8,) and obs.dtype == np.float64 and np.all(obs == 0.0)
    )  # at rest, w_d(0) = 0
    np.testing.assert_array_equal(env.action_space.high, [12.0, 3.0])
    obs, *_ = env.step(np.array([12.0, -3.0]))  # full torque: the arm starts to move
    core = env.unwrapped.core
    np.testing.assert_array_equal(
        obs, np.concatenate([core.w_now[0], core.wdot_now[0], core.q_meas[0], core.qdot_meas[0]])
    )
    assert obs[6] > 0 > obs[7]
    with pytest.raises(ValueError, match="direct-torque"):
        MeasurementObservation(gym.make(RESIDUAL))


# --- references -------------------------------------------------------------------------
def test_paper_reference_matches_run_trial_samples():
    w, wdot = references.paper_reference(10.0, 1e-3)
    t = np.arange(10_001) * 1e-3
    np.testing.assert_array_equal(w, dahl_gym.desired_velocity(t))
    np.testing.assert_array_equal(wdot, dahl_gym.desired_acceleration(t))


@pytest.mark.parametrize("kind", ["family", "sines"])
@pytest.mark.parametrize("heldout", [False, True])
def test_family_is_seeded_bounded_and_reverses_often(heldout, kind):
    limit = np.array(TORQUE_LIMIT)
    draws = [
        references.family_reference(
            np.random.default_rng(s), 10.0, 1e-3, limit, heldout=heldout, kind=kind
        )
        for s in (0, 0, 1)
    ]
    np.testing.assert_array_equal(draws[0][0], draws[1][0])
    assert not np.array_equal(draws[0][0], draws[2][0])
    paper_w = dahl_gym.desired_velocity(np.arange(10_001) * 1e-3)
    for w, wdot in draws:
        assert w.shape == (10_001, 2) and np.all(w[0] == 0) and np.all(wdot[0] == 0)
        assert np.max(np.abs(w)) <= references.MAX_SPEED
        reversals = np.sum(np.diff(np.sign(w[1:]), axis=0) != 0, axis=0)
        assert np.all(reversals >= 4)
        if heldout:
            distance = np.sqrt(np.mean((w - paper_w) ** 2) / np.mean(paper_w**2))
            assert distance >= references.HELDOUT_DISTANCE


def test_sines_are_the_paper_trajectory_with_its_constants_drawn():
    """A sines member with the paper's constants is the paper's w_d; the draws differ from it."""
    from dahl_gym import trajectory

    t = references.sample_times(10.0, 1e-3)
    params = references._draw_sines_params(np.random.default_rng(0), 10.0)
    assert params["amplitude"].shape == (1, 2) and np.all(params["chirp_amplitude"] == 0)
    params.update(
        offset=trajectory.OFFSET,
        amplitude=trajectory.AMPLITUDE[None],
        omega=trajectory.FREQUENCY[None],
        phase=np.zeros((1, 2)),
    )
    _, w, wdot = references._family_member(t, params)
    np.testing.assert_allclose(w, dahl_gym.desired_velocity(t), atol=1e-12)
    np.testing.assert_allclose(wdot, dahl_gym.desired_acceleration(t), atol=1e-9)
    for seed in range(
        4
    ):  # after the start-up envelope each joint is one sine at its drawn frequency and phase
        drawn = references._draw_sines_params(np.random.default_rng(seed), 10.0)
        w, _ = references.family_reference(
            np.random.default_rng(seed), 10.0, 1e-3, np.array(TORQUE_LIMIT), kind="sines"
        )
        assert not np.allclose(w, dahl_gym.desired_velocity(t), atol=0.1)
        shape = np.cos(drawn["omega"][0] * t[3000:, None] + drawn["phase"][0])
        gain = np.sum(shape * w[3000:], axis=0) / np.sum(shape * shape, axis=0)
        np.testing.assert_allclose(w[3000:], gain * shape, atol=1e-9)
        assert np.all(gain > 0) and np.all(
            gain <= drawn["amplitude"][0] * drawn["omega"][0] + 1e-12
        )


def test_family_exact_tracking_torque_within_limits():
    limit = np.array(TORQUE_LIMIT)
    for seed in range(3):
        params = references._draw_family_params(np.random.default_rng(seed), 10.0)
        w, wdot = references.family_reference(np.random.default_rng(seed), 10.0, 1e-3, limit)
        q = np.concatenate([np.zeros((1, 2)), np.cumsum(0.5 * (w[1:] + w[:-1]) * 1e-3, axis=0)])
        torque = references.exact_tracking_torque(q, w, wdot)
        assert np.all(np.max(np.abs(torque), axis=0) <= limit * 0.81), params


def test_family_reference_in_env_differs_per_episode_and_is_seeded():
    env = gym.make(RESIDUAL, reference="family-heldout")
    env.reset(seed=3)
    first = env.unwrapped.core.ref_w[0].copy()
    env.reset()
    assert not np.array_equal(first, env.unwrapped.core.ref_w[0])
    env.reset(seed=3)
    np.testing.assert_array_equal(first, env.unwrapped.core.ref_w[0])


# --- rendering --------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_render_rgb_array(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    env.step(env.action_space.sample())
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert frame.std() > 0
    env.close()


def test_vector_render_gives_one_frame_per_row():
    venv = gym.make_vec(RESIDUAL, num_envs=2, render_mode="rgb_array")
    venv.reset(seed=0)
    frames = venv.render()
    assert len(frames) == 2 and frames[0].shape == frames[1].shape
    venv.close()


# --- property: finite everywhere inside the documented limits --------------------------------
_ENVS = {env_id: gym.make(env_id, duration=1000.0).unwrapped for env_id in ENV_IDS}
_finite = dict(allow_nan=False, allow_infinity=False)


@settings(max_examples=2500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    env_id=st.sampled_from(ENV_IDS),
    q=st.tuples(st.floats(-4 * np.pi, 4 * np.pi), st.floats(-4 * np.pi, 4 * np.pi)),
    qdot=st.tuples(st.floats(-10.0, 10.0), st.floats(-10.0, 10.0)),
    bristle=st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)),
    action=st.tuples(st.floats(-1e300, 1e300, **_finite), st.floats(-1e300, 1e300, **_finite)),
)
def test_any_state_inside_the_limits_and_any_action_give_finite_outputs(
    env_id, q, qdot, bristle, action
):
    """States: any angle, |qdot| <= velocity_limit, |z| <= fc / sigma0 (the bristle bound)."""
    env = _ENVS[env_id]
    if env.core.k[0] == 0 or env.core.k[0] > 900_000:
        env.reset(seed=0)
    fc_over_sigma0 = np.divide(DahlParams().coulomb, DahlParams().sigma0)
    env.core.set_state(q=q, qdot=qdot, z=np.asarray(bristle) * fc_over_sigma0)
    env._ended = False
    obs, reward, *_ = env.step(np.asarray(action))
    assert np.all(np.isfinite(obs)) and np.isfinite(reward)
    assert env.observation_space.contains(obs)


# --- the check command ----------------------------------------------------------------------
def test_check_cli_passes(capsys):
    from dahl_gym_cli import main

    assert main(["check", RESIDUAL, "--only", "determinism,finite_random_actions"]) == 0
    out = capsys.readouterr().out
    assert "PASS" in out and "2 passed, 0 failed" in out


def test_check_cli_fails_readably(monkeypatch, capsys):
    from dahl_gym.envs import checks
    from dahl_gym_cli import main

    def broken(env_id, kwargs):
        raise AssertionError("obs differ at step 3")

    monkeypatch.setitem(checks.CHECKS, "determinism", broken)
    assert main(["check", TORQUE, "--only", "determinism"]) == 1
    out = capsys.readouterr().out
    assert "FAIL" in out and "obs differ at step 3" in out and "1 failed" in out


def test_check_cli_bad_input(capsys):
    from dahl_gym_cli import main

    assert main(["check", "NoSuchEnv-v0"]) == 2
    assert main(["check", "--scenario", "nowhere"]) == 2
    assert main(["check", "--only", "vibes"]) == 2
    assert "unknown" in capsys.readouterr().err


def test_report_lists_checks_that_do_not_apply_with_reasons():
    results = run_checks([TORQUE], checks=["zero_residual_is_baseline"])
    assert results[0].status == "n/a" and "no baseline" in format_report(results)
