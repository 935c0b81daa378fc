"""The residual component (dahl_gym.residual): one object behind the env, the deployed
controller and +dob, so they agree by construction; these tests guard it."""

import gymnasium as gym
import numpy as np
import pytest

import dahl_gym  # noqa: F401  (registers the envs)
from baselines import make_controller
from dahl_gym import defaults
from dahl_gym.residual import ResidualControl
from dahl_gym.runner import run_trial


@pytest.mark.parametrize("scenario", ["lab", "randomized"])
def test_dob_equals_the_residual_env_fed_minus_d_hat(scenario):
    env = gym.make("DahlArmResidual-v0", scenario=scenario, baseline="pd-dahl", residual_scale=defaults.RESIDUAL_SCALE,
                   observe_disturbance=True, duration=2.0).unwrapped  # fmt: skip
    env.reset(seed=3)
    core = env.core
    commanded, done = [], False
    while not done:
        action = -core.disturbance[0] / core.config.action_scale  # what +dob's "policy" returns
        _, _, terminated, truncated, info = env.step(action)
        commanded.append(core.torque[0].copy())
        done = terminated or truncated
    # the env's observer at its defaults (K_O = K_F = 50) and a 10 ms action: the earlier +dob
    trial = run_trial(make_controller("pd-dahl+dob", **defaults.LEGACY_DOB), scenario, duration=2.0,
                      seed=np.random.default_rng(int(core.episode_seeds[0])))  # fmt: skip
    assert info["l2t"] == trial.l2t()[0]
    np.testing.assert_array_equal(
        np.array(commanded),
        trial.commanded_torque[defaults.ACTION_PERIOD - 1 :: defaults.ACTION_PERIOD, 0],
    )
    assert np.abs(trial.commanded_torque - run_trial(make_controller("pd-dahl"), scenario, duration=2.0,
                  seed=np.random.default_rng(int(core.episode_seeds[0]))).commanded_torque).max() > 0.05  # fmt: skip


def test_dob_bound_and_settings_are_the_shared_defaults():
    dob = make_controller("pd-dahl+dob")
    np.testing.assert_array_equal(
        dob.bound, defaults.RESIDUAL_SCALE * np.asarray(defaults.TORQUE_LIMIT)
    )
    assert dob.dob_options() == {"observer_bandwidth": defaults.DOB_OBSERVER_BANDWIDTH, "filter_bandwidth": defaults.DOB_FILTER_BANDWIDTH,
                                 "action_period": defaults.DOB_ACTION_PERIOD}  # fmt: skip
    assert (
        make_controller("pd-dahl+dob", **defaults.LEGACY_DOB).dob_options() == defaults.LEGACY_DOB
    )


def test_component_holds_clipped_scaled_gated_actions_and_counts():
    control = ResidualControl(
        make_controller("pd-dahl"), action_scale=(3.0, 0.8), action_period=4, num_envs=2
    )
    z = np.zeros((2, 2))
    out = np.empty((2, 2))
    for k in range(9):
        control.update(z + 0.1, z, z, z)
        assert control.due().tolist() == [k % 4 == 0] * 2
        if control.due().any():
            control.hold(np.array([[2.0, -0.5], [np.float64(k), 0.0]]))
        control.command(out)
        np.testing.assert_array_equal(out, control.base + control.held)
        np.testing.assert_array_equal(control.previous, out)
    np.testing.assert_array_equal(
        control.held, [[3.0, -0.4], [3.0, 0.0]]
    )  # clipped to [-1, 1], times the bound
    assert control.count.tolist() == [9, 9]
    with pytest.raises(ValueError, match="NaN or inf"):
        control.hold(np.array([[np.nan, 0.0], [0.0, 0.0]]))
    control.reset(mask=np.array([True, False]))
    assert (
        control.count.tolist() == [0, 9]
        and np.all(control.held[0] == 0)
        and control.held[1, 0] == 3.0
    )


def test_gate_shut_on_a_plant_the_model_explains():
    control = ResidualControl(make_controller("pd-dahl"), action_scale=(3.0, 0.8), gate=0.05)
    z = np.zeros((1, 2))
    control.update(z, z, z, z)
    control.hold(np.ones((1, 2)))  # the envelope is zero: the gate is shut
    np.testing.assert_array_equal(control.held, [[0.0, 0.0]])


@pytest.mark.parametrize("compensate", [False, True])
def test_gate_threshold_pinned_shut_just_below_open_just_above(compensate):
    """The gate opens at envelope = threshold x bound (either joint) and is fully open at
    twice that (dahl_gym.disturbance.mismatch_gate); pinned on both hold paths, so a
    threshold scaled on one of them cannot pass."""
    scale, threshold = np.array([3.0, 0.8]), 0.05
    ratios = np.array([0.99, 1.01, 1.5, 2.5])  # envelope / (threshold x bound) on the larger joint
    control = ResidualControl(make_controller("pd-dahl"), action_scale=scale, gate=threshold,
                              compensate=compensate, num_envs=4)  # fmt: skip
    z = np.zeros((4, 2))
    control.update(z, z, z, z)
    control.observer.estimate[:] = 0.0  # no compensation: the gated part alone
    envelope = np.zeros((4, 2))
    envelope[:2, 0] = (
        ratios[:2] * threshold * scale[0]
    )  # joint 1 decides rows 0-1, joint 2 rows 2-3
    envelope[2:, 1] = ratios[2:] * threshold * scale[1]
    envelope[2:, 0] = 0.5 * threshold * scale[0]
    control.observer.envelope[:] = envelope
    control.hold(np.full((4, 2), 0.5))
    gate = np.array([0.0, 0.01, 0.5, 1.0])
    np.testing.assert_allclose(
        control.held, 0.5 * gate[:, None] * scale[None, :], rtol=1e-9, atol=1e-12
    )


@pytest.mark.parametrize("scenario", ["lab", "randomized"])
def test_compensated_residual_at_zero_is_dob_and_a_policy_corrects_on_top(scenario):
    """compensate_disturbance: action 0 is pd-dahl+dob bit for bit (with the gate on, which
    acts on the policy's part only); a constant action shifts the held torque by action x bound
    wherever the sum stays inside the bound."""

    def episode(action):
        env = gym.make("DahlArmResidual-v0", scenario=scenario, baseline="pd-dahl", residual_scale=defaults.RESIDUAL_SCALE,
                       observe_disturbance=True, compensate_disturbance=True, residual_gate=0.05, duration=2.0).unwrapped  # fmt: skip
        env.reset(seed=3)
        core, held, done = env.core, [], False
        while not done:
            _, _, terminated, truncated, info = env.step(np.asarray(action, dtype=np.float64))
            held.append((core.held[0].copy(), core.disturbance[0].copy(), core.envelope[0].copy()))
            done = terminated or truncated
        return info, held, int(core.episode_seeds[0])

    info, _, seed = episode([0.0, 0.0])
    trial = run_trial(
        make_controller("pd-dahl+dob", **defaults.LEGACY_DOB),
        scenario,
        duration=2.0,
        seed=np.random.default_rng(seed),
    )
    assert info["l2t"] == trial.l2t()[0]
    _, held, _ = episode([0.3, -0.2])
    bound = defaults.RESIDUAL_SCALE * np.asarray(defaults.TORQUE_LIMIT)
    shifted = 0
    for k in range(
        1, len(held)
    ):  # held at step k was set from d_hat and the envelope at the end of step k - 1
        h, (_, d, env) = held[k][0], held[k - 1]
        from dahl_gym.disturbance import mismatch_gate

        gate = mismatch_gate(env[None], 0.05, bound)[0]
        expect = np.clip(np.array([0.3, -0.2]) * gate - d / bound, -1, 1) * bound
        np.testing.assert_allclose(h, expect, rtol=0, atol=1e-12)
        shifted += gate > 0
    assert shifted > 0  # the gate opened somewhere, so the policy's part was seen


def test_compensate_is_a_residual_option_only():
    from dahl_gym.envs.core import EnvConfig

    with pytest.raises(ValueError, match="compensate_disturbance is an option of the residual env"):
        EnvConfig.build("torque", compensate_disturbance=True)
    with pytest.raises(ValueError, match="compensate_disturbance must be True or False"):
        gym.make("DahlArmResidual-v0", compensate_disturbance="yes")


def test_ramp_moves_linearly_to_each_new_residual_over_the_period():
    control = ResidualControl(
        make_controller("pd-dahl"), action_scale=(2.0, 1.0), action_period=4, ramp=True, num_envs=1
    )
    z = np.zeros((1, 2))
    out, applied = np.empty((1, 2)), []
    actions = {0: [0.5, -1.0], 4: [-0.5, 1.0], 8: [0.25, 0.0]}
    for k in range(12):
        control.update(z + 0.1, z, z, z)
        if control.due().any():
            control.hold(np.array([actions[k]]))
        control.command(out)
        np.testing.assert_array_equal(control.previous, out)
        applied.append(out[0] - control.base[0])
    applied = np.array(applied)
    targets = np.array([actions[k] for k in (0, 4, 8)]) * [2.0, 1.0]
    starts = np.vstack([[0.0, 0.0], targets[:-1]])
    for p in range(
        3
    ):  # period p: from the last applied value to the new target, reached at its last sample
        expect = starts[p] + np.arange(1, 5)[:, None] / 4 * (targets[p] - starts[p])
        np.testing.assert_allclose(applied[4 * p : 4 * p + 4], expect, rtol=0, atol=1e-15)
    # the largest sample-to-sample change is a quarter of the largest step
    assert (
        np.abs(np.diff(applied, axis=0, prepend=0.0)).max()
        <= np.abs(np.diff(np.vstack([[0, 0], targets]), axis=0)).max() / 4 + 1e-15
    )


def test_ramp_in_the_env_equals_the_deployed_controller_and_smooths_the_torque():
    from agents.controller import ResidualController
    from agents.policy_io import NumpyPolicy

    taken = []

    class Wobble(NumpyPolicy):
        def act(self, obs):
            a = np.where(len(taken) % 2, 0.8, -0.8) * np.ones((obs.shape[0], 2), np.float32)
            taken.append(a)
            return a

    w = [np.zeros((4, 16), np.float32), np.zeros((2, 4), np.float32)]
    b = [np.zeros(4, np.float32), np.zeros(2, np.float32)]
    meta = {"algo": "sac", "baseline": "pd-dahl", "baseline_gains": make_controller("pd-dahl").gains(), "action_period": 10,
            "residual_scale": 0.2, "torque_limit": [15.0, 4.0], "observe_disturbance": False, "residual_gate": 0.0,
            "residual_ramp": True}  # fmt: skip
    controller = ResidualController(Wobble(w, b, "relu", "tanh", metadata=meta))
    trial = run_trial(controller, "lab", duration=1.0)
    del taken[0]  # run_trial's warm-up step
    env = gym.make("DahlArmResidual-v0", scenario="lab", baseline="pd-dahl", residual_scale=0.2, residual_ramp=True,
                   duration=1.0).unwrapped  # fmt: skip
    env.reset(seed=0)
    for a in taken:
        *_, info = env.step(a[0].astype(np.float64))
    assert info["l2t"] == trial.l2t()[0]
    stepped = ResidualController(
        Wobble(w, b, "relu", "tanh", metadata={**meta, "residual_ramp": False})
    )
    taken.clear()
    hard = run_trial(stepped, "lab", duration=1.0)
    rate = lambda t: np.sqrt(np.mean(np.diff(t.commanded_torque[:, 0, 0]) ** 2))  # noqa: E731
    assert rate(trial) < 0.5 * rate(hard)  # the same +-0.8 square wave, ramped


# --- the tunable +dob (issue 36): observer bandwidths and the compensation's own period ------
DOB_OPTS = {"observer_bandwidth": 150.0, "filter_bandwidth": 120.0}


def _zero_policy(meta):
    from agents.policy_io import NumpyPolicy
    from dahl_gym.observation import obs_size

    size = obs_size(True, bool(meta.get("observe_disturbance")))
    w = [np.zeros((4, size), np.float32), np.zeros((2, 4), np.float32)]
    b = [np.zeros(4, np.float32), np.zeros(2, np.float32)]
    return NumpyPolicy(w, b, "relu", "tanh", metadata=meta)


def _meta(**extra):
    return {"algo": "sac", "baseline": "pd-dahl", "baseline_gains": make_controller("pd-dahl").gains(), "action_period": 10,
            "residual_scale": defaults.RESIDUAL_SCALE, "torque_limit": list(defaults.TORQUE_LIMIT), "observe_disturbance": False,
            "residual_gate": 0.0, "compensate_disturbance": True, **extra}  # fmt: skip


@pytest.mark.parametrize("period, lag", [(1, None), (2, None), (10, None), (2, (0.002, 0.001))])
def test_compensated_zero_action_is_the_tuned_dob_in_the_env_bit_for_bit(period, lag):
    """The env's compensation refreshed every ``compensation_period`` samples while the (zero)
    action is held 10 ms: exactly make_controller("pd-dahl+dob", the same K_O, K_F,
    action_period=compensation_period, velocity_lag), every sample's torque."""
    env = gym.make("DahlArmResidual-v0", scenario="lab", baseline="pd-dahl", residual_scale=defaults.RESIDUAL_SCALE,
                   compensate_disturbance=True, compensation_period=period, velocity_lag=lag, duration=1.0,
                   **DOB_OPTS).unwrapped  # fmt: skip
    env.reset(seed=5)
    core, commanded, done = env.core, [], False
    while not done:
        _, _, terminated, truncated, info = env.step(np.zeros(2))
        commanded.append(core.torque[0].copy())
        done = terminated or truncated
    dob = make_controller("pd-dahl+dob", action_period=period, velocity_lag=lag, **DOB_OPTS)
    trial = run_trial(
        dob, "lab", duration=1.0, seed=np.random.default_rng(int(core.episode_seeds[0]))
    )
    assert info["l2t"] == trial.l2t()[0]
    np.testing.assert_array_equal(
        np.array(commanded),
        trial.commanded_torque[defaults.ACTION_PERIOD - 1 :: defaults.ACTION_PERIOD, 0],
    )
    held10 = run_trial(make_controller("pd-dahl+dob", action_period=10, **DOB_OPTS), "lab", duration=1.0,
                       seed=np.random.default_rng(int(core.episode_seeds[0])))  # fmt: skip
    assert (info["l2t"] != held10.l2t()[0]) == (
        period != 10 or lag is not None
    )  # the options change the loop


@pytest.mark.parametrize("period", [1, 5])
def test_deployed_controller_zero_action_is_the_tuned_dob_bit_for_bit(period):
    from agents.controller import ResidualController

    controller = ResidualController(_zero_policy(_meta(compensation_period=period, **DOB_OPTS)))
    assert (
        controller.control.compensation_period == period
        and controller.observer.observer_bandwidth == 150.0
    )
    trial = run_trial(controller, "lab", duration=1.0, seed=7)
    dob = run_trial(
        make_controller("pd-dahl+dob", action_period=period, **DOB_OPTS),
        "lab",
        duration=1.0,
        seed=7,
    )
    np.testing.assert_array_equal(trial.commanded_torque, dob.commanded_torque)


def test_policies_exported_before_the_options_keep_todays_held_compensation():
    """Metadata without observer_bandwidth / filter_bandwidth / compensation_period: K = 50,
    compensation held with the action (10 ms), exactly today's pd-dahl+dob."""
    from agents.controller import ResidualController

    controller = ResidualController(_zero_policy(_meta()))
    assert (
        controller.control.compensation_period == 10
        and controller.observer.observer_bandwidth == 50.0
    )
    trial = run_trial(controller, "lab", duration=1.0, seed=7)
    legacy = make_controller("pd-dahl+dob", **defaults.LEGACY_DOB)
    np.testing.assert_array_equal(
        trial.commanded_torque, run_trial(legacy, "lab", duration=1.0, seed=7).commanded_torque
    )


def test_compensation_refreshes_between_actions_while_the_policy_part_is_held():
    control = ResidualControl(make_controller("pd-dahl"), action_scale=(3.0, 0.8), action_period=4, compensate=True,
                              compensation_period=1)  # fmt: skip
    out = np.empty((1, 2))
    for k in range(8):
        q = np.array([[0.01 * k**2, -0.02 * k]])
        control.update(np.full((1, 2), 0.3), np.zeros((1, 2)), q, np.full((1, 2), 0.1 * k))
        if control.due().any():
            control.hold(np.array([[0.25, -0.5]]))
        control.command(out)
        expect = (
            np.clip(np.array([0.25, -0.5]) - control.disturbance / control.action_scale, -1, 1)
            * control.action_scale
        )
        np.testing.assert_array_equal(
            control.held, expect
        )  # this sample's d_hat, the action of the last due sample
    assert np.abs(control.disturbance).max() > 0


def test_dob_options_are_checked():
    with pytest.raises(
        ValueError, match="compensation_period must be a whole number of samples >= 1 that divides"
    ):
        ResidualControl(
            make_controller("pd-dahl"),
            1.0,
            action_period=10,
            compensate=True,
            compensation_period=3,
        )
    with pytest.raises(ValueError, match="must divide action_period"):
        gym.make("DahlArmResidual-v0", compensate_disturbance=True, compensation_period=4)
    with pytest.raises(ValueError, match="applies with compensate_disturbance=True only"):
        gym.make("DahlArmResidual-v0", compensation_period=1)
    with pytest.raises(ValueError, match="observer_bandwidth must be None or a number > 0"):
        gym.make("DahlArmResidual-v0", observer_bandwidth=-1.0)
    with pytest.raises(TypeError, match="apply to a '\\+dob' controller only"):
        make_controller("pd-dahl", observer_bandwidth=100.0)
    with pytest.raises(ValueError, match="action_period must be a whole number of samples"):
        make_controller("pd-dahl+dob", action_period=2.5)
    with pytest.raises(ValueError, match="observer_bandwidth must be a number > 0"):
        make_controller("pd-dahl+dob", observer_bandwidth=0.0)


def test_dob_rebuilds_from_its_gains():
    dob = make_controller("pd-dahl+dob", action_period=1, **DOB_OPTS)
    again = make_controller("pd-dahl+dob", **dob.gains())
    assert again.dob_options() == {**DOB_OPTS, "action_period": 1}
    np.testing.assert_array_equal(
        run_trial(dob, "lab", duration=0.5, seed=1).commanded_torque,
        run_trial(again, "lab", duration=0.5, seed=1).commanded_torque,
    )


def test_model_file_dob_section_round_trip_and_use(tmp_path):
    from dahl_gym.identification.model_file import (
        ModelFileError,
        load_model,
        nominal_model,
        with_dob,
    )

    path = tmp_path / "model.yaml"
    model = with_dob(nominal_model(), {"observer_bandwidth": 150, "filter_bandwidth": 120, "action_period": 1},
                     tuning={"rule": "test"})  # fmt: skip
    path.write_text(model.to_yaml())
    loaded = load_model(path)
    assert loaded.dob == {
        "observer_bandwidth": 150.0,
        "filter_bandwidth": 120.0,
        "action_period": 1,
        "tuning": {"rule": "test"},
    }
    dob = make_controller("pd-dahl+dob", model=path)
    assert dob.dob_options() == {**DOB_OPTS, "action_period": 1}
    assert (
        make_controller("pd-dahl+dob", model=path, action_period=2).action_period == 2
    )  # the keyword wins
    assert make_controller("pd-dahl", model=path).name == "pd-dahl"  # the section is +dob's only
    np.testing.assert_array_equal(
        run_trial(dob, "lab", duration=0.3, seed=1).commanded_torque,
        run_trial(
            make_controller("pd-dahl+dob", action_period=1, **DOB_OPTS), "lab", duration=0.3, seed=1
        ).commanded_torque,
    )  # nominal = the paper's model
    for text, message in (("dob:\n  observer_bandwidth: -3\n", "dob.observer_bandwidth: must be > 0"),
                          ("dob:\n  action_period: 1.5\n", "dob.action_period: must be a whole number"),
                          ("dob:\n  gain: 1\n", "dob.gain: unknown key")):  # fmt: skip
        bad = tmp_path / "bad.yaml"
        bad.write_text(nominal_model().to_yaml() + text)
        with pytest.raises(ModelFileError, match=message):
            load_model(bad)


# --- the measured velocity's lag compensated from the reference (velocity_lag) ----------------
LAG = (0.002, 0.001)  # s, per joint


def test_deployed_controller_with_a_velocity_lag_is_that_dob_bit_for_bit():
    from agents.controller import ResidualController

    controller = ResidualController(
        _zero_policy(_meta(compensation_period=1, velocity_lag=list(LAG), **DOB_OPTS))
    )
    assert controller.control.velocity_lag == LAG
    trial = run_trial(controller, "rig-g", duration=1.0, seed=7)
    dob = make_controller("pd-dahl+dob", action_period=1, velocity_lag=LAG, **DOB_OPTS)
    np.testing.assert_array_equal(
        trial.commanded_torque, run_trial(dob, "rig-g", duration=1.0, seed=7).commanded_torque
    )
    again = make_controller("pd-dahl+dob", **dob.gains())  # rebuilt from its gains, lag included
    assert again.velocity_lag == LAG and again.dob_options()["velocity_lag"] == list(LAG)


def test_a_velocity_lag_resets_per_row_and_is_checked():
    control = ResidualControl(make_controller("pd-dahl"), 1.0, velocity_lag=LAG, num_envs=2)
    w = np.array([[1.0, -1.0], [1.0, -1.0]])
    q, qdot = np.zeros((2, 2)), np.zeros((2, 2))
    out = np.empty((2, 2))
    for _ in range(3):
        control.update(w, np.zeros((2, 2)), q, qdot)
        control.command(out)
    control.reset(mask=np.array([False, True]))
    control.update(2 * w, np.zeros((2, 2)), q, qdot)
    seen = control._lag[2]
    assert np.all(seen[1] == 0.0)  # a reset row's lag starts at its reference: nothing to add
    assert np.all(np.abs(seen[0]) > 0)  # the other row's lag is behind the reference step
    with pytest.raises(ValueError, match=r"velocity_lag must be two time constants in \[0, 1\] s"):
        ResidualControl(make_controller("pd-dahl"), 1.0, velocity_lag=(-0.001, 0.0))
    with pytest.raises(TypeError, match="'velocity_lag' \\(an option of the residual env only\\)"):
        gym.make("DahlArmTorque-v0", velocity_lag=LAG)
    with pytest.raises(ValueError, match=r"velocity_lag must be two time constants"):
        gym.make("DahlArmResidual-v0", velocity_lag=(0.001,))


def test_model_file_dob_section_carries_the_velocity_lag(tmp_path):
    from dahl_gym.identification.model_file import (
        ModelFileError,
        load_model,
        nominal_model,
        with_dob,
    )

    path = tmp_path / "model.yaml"
    path.write_text(
        with_dob(
            nominal_model(), {**DOB_OPTS, "action_period": 1, "velocity_lag": list(LAG)}
        ).to_yaml()
    )
    assert load_model(path).dob["velocity_lag"] == list(LAG)
    assert make_controller("pd-dahl+dob", model=path).velocity_lag == LAG
    bad = tmp_path / "bad.yaml"
    for text, message in (("dob:\n  velocity_lag: 0.002\n", "must be two time constants"),
                          ("dob:\n  velocity_lag: [0.002, -1]\n", r"must lie in \[0, 1\] s")):  # fmt: skip
        bad.write_text(nominal_model().to_yaml() + text)
        with pytest.raises(ModelFileError, match=f"dob.velocity_lag: {message}"):
            load_model(bad)
