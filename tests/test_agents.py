"""Residual policies: the fresh policy is the baseline, export parity, bad files, tiny
training runs (bit-identical, resume, Ctrl-C), and the train/evaluate/export/sweep CLIs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from tiny_runs import (  # tests/tiny_runs.py
    assert_fresh_policy_is_the_baseline,
    dob_model_file,
    rollout,
    tiny_hp,
)

pytest.importorskip("stable_baselines3")
torch = pytest.importorskip("torch")

from agents import PolicyFileError, ResidualController, load_policy  # noqa: E402
from agents.evaluation import mean_ci, t95  # noqa: E402
from agents.hyperparams import (  # noqa: E402
    ALGOS,
    HyperparameterError,
    load_hyperparams,
    parse_overrides,
    split_hyperparams,
)
from agents.policy_io import NumpyPolicy  # noqa: E402
from agents.training import ALGO_CLASSES, Trainer, build_model, make_venv, policy_from_model  # noqa: E402
from baselines import make_controller  # noqa: E402
from dahl_gym.runner import run_trial  # noqa: E402
from dahl_gym_cli import main  # noqa: E402

torch.set_num_threads(1)
assert ALGOS == (
    "sac",
    "td3",
    "ppo",
    "tqc",
    "crossq",
)  # every test parametrized over ALGOS covers them all

TINY = tiny_hp()  # tests/tiny_runs.py: 1 s episodes, tiny nets
TINY_PPO = {
    "n_envs": 2,
    "n_steps": 64,
    "batch_size": 32,
    "n_epochs": 2,
    "policy_kwargs.net_arch": {"pi": [16, 16], "vf": [16, 16]},
    "eval_freq": 150,
    "eval_episodes": 1,
    "checkpoint_freq": 128,
    "duration": 1.0,
}


def tiny(algo: str) -> dict:
    hp = dict(TINY_PPO if algo == "ppo" else TINY)
    if algo == "ppo":
        return hp
    return hp


def _model(algo: str, scenario="lab", duration=10.0):
    hp = load_hyperparams(algo, tiny(algo))
    sb3, training, env = split_hyperparams(hp)
    env["duration"] = duration
    venv = make_venv("pd-dahl", scenario, "paper", 1, env)
    if training.get("normalize"):
        from stable_baselines3.common.vec_env import VecNormalize

        venv = VecNormalize(venv, norm_obs=True, norm_reward=False)
    return build_model(algo, venv, sb3, training, seed=0, tensorboard_log=None), venv


# --- the residual start ----------------------------------------------------------------------
@pytest.mark.parametrize("algo", ALGOS)
def test_fresh_deterministic_policy_is_the_baseline_exactly(algo):
    assert_fresh_policy_is_the_baseline(*_model(algo), _meta(algo))


def _meta(algo):
    return {
        "algo": algo,
        "baseline": "pd-dahl",
        "baseline_gains": make_controller("pd-dahl").gains(),
        "action_period": 10,
        "residual_scale": 0.1,
        "torque_limit": [15.0, 4.0],
        "observe_disturbance": True,  # the hyperparameter files' defaults
        "residual_gate": 0.05,
        "observe_previous_action": bool(
            load_hyperparams(algo).get("observe_previous_action", False)
        ),
    }


# --- export parity -----------------------------------------------------------------------------
@pytest.mark.parametrize("algo", ALGOS)
def test_export_matches_sb3_deterministic_actions(algo, tmp_path):
    model, venv = _model(algo, duration=1.0)
    gen = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for p in model.policy.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=gen))
        for (
            name,
            buf,
        ) in model.policy.named_buffers():  # CrossQ's BatchRenorm: non-trivial running statistics
            if name.endswith("ra_mean"):
                buf.copy_(0.5 * torch.randn(buf.shape, generator=gen))
            elif name.endswith("ra_var"):
                buf.copy_(torch.rand(buf.shape, generator=gen) + 0.2)
    norm = model.get_vec_normalize_env()
    if norm is not None:  # non-trivial normalisation statistics
        size = venv.observation_space.shape[0]
        norm.obs_rms.mean = np.linspace(-0.5, 0.5, size)
        norm.obs_rms.var = np.linspace(0.5, 2.0, size)
        norm.training = False  # keep them during the rollout
    observations, actions, _ = rollout(model, venv)
    assert np.abs(actions).max() > 0.05  # a policy that acts
    path = policy_from_model(
        model,
        norm.obs_rms if norm else None,
        norm.epsilon if norm else 1e-8,
        norm.clip_obs if norm else 10.0,
        _meta(algo),
    ).save(tmp_path / "policy.npz")
    loaded = load_policy(path)
    np.testing.assert_allclose(loaded.act(observations), actions, atol=1e-5, rtol=0)
    with np.load(path, allow_pickle=False) as data:  # plain arrays only
        assert all(data[k].dtype != object for k in data.files)
        meta = json.loads(str(data["metadata"][()]))
    assert meta["algo"] == algo and meta["baseline"] == "pd-dahl" and meta["action_period"] == 10


@pytest.mark.parametrize(
    "observe_disturbance, residual_gate, preview, previous, compensate",
    [(False, None, 0, False, False), (True, None, 0, False, False), (True, 0.05, 0, False, False),
     (False, 0.3, 0, False, False), (False, None, [5, 10, 20, 40], True, False), (True, 0.05, 3, False, False),
     (True, None, [40], True, False), (True, 0.05, 0, True, True), (False, None, 0, False, True),
     (True, 0.05, 0, True, "ramp"), (True, 0.05, 0, True, "fast")],
)  # fmt: skip
def test_controller_builds_the_env_observation_exactly(
    observe_disturbance, residual_gate, preview, previous, compensate
):
    """ResidualController observes with the env's code: same arrays as the env, sample for
    sample, with a policy that acts (so the held residual and, with the disturbance
    observer, the previous commanded torque matter); with the reference preview and the
    previous residual too (the exported metadata carries them)."""
    from dahl_gym.observation import obs_size, preview_offsets

    seen, taken = [], []

    class Recorder(NumpyPolicy):
        def act(self, obs):
            seen.append(np.array(obs))
            action = (0.6 * np.sin(3.0 * obs[:, [4, 11]] + obs[:, [0, 2]])).astype(np.float32)
            taken.append(action)
            return action

    offsets = list(preview_offsets(preview, 10))
    size = obs_size(True, observe_disturbance, offsets, previous)
    w = [np.zeros((4, size), np.float32), np.zeros((2, 4), np.float32)]
    b = [np.zeros(4, np.float32), np.zeros(2, np.float32)]
    meta = {**_meta("sac"), "observe_disturbance": observe_disturbance, "residual_gate": residual_gate, "preview": offsets,
            "observe_previous_action": previous, "compensate_disturbance": bool(compensate),
            "residual_ramp": compensate == "ramp"}  # fmt: skip
    # "fast": the tuned observer, its compensation refreshed every sample under the held action
    fast = (
        {"observer_bandwidth": 150.0, "filter_bandwidth": 120.0, "compensation_period": 1}
        if compensate == "fast"
        else {}
    )
    meta.update(fast)
    controller = ResidualController(Recorder(w, b, "relu", "tanh", metadata=meta))
    trial = run_trial(controller, "lab", duration=1.0)
    del seen[0], taken[0]  # run_trial's warm-up step (on zeros, then a reset)
    env = {"duration": 1.0, "observe_disturbance": observe_disturbance, "residual_gate": residual_gate, "preview": preview,
           "observe_previous_action": previous, "compensate_disturbance": bool(compensate),
           "residual_ramp": compensate == "ramp", **fast}  # fmt: skip
    venv = make_venv("pd-dahl", "lab", "paper", 1, env)
    venv.seed(0)
    obs = [venv.reset()]
    for action in taken[:-1]:
        obs.append(venv.step(action)[0])
    *_, infos = venv.step(taken[-1])
    np.testing.assert_array_equal(np.concatenate(seen), np.concatenate(obs))
    assert np.abs(np.concatenate(taken)).max() > 0.3
    assert trial.l2t()[0] == infos[0]["l2t"]
    if observe_disturbance:  # lab: the estimate is far from zero
        assert np.abs(np.concatenate(seen)[:, 16:18]).max() > 0.5
    if offsets:  # the preview moves (the paper trajectory ramps up over the first second)
        start = obs_size(True, observe_disturbance)
        assert np.abs(np.concatenate(seen)[:, start : start + 2 * len(offsets)]).max() > 0.01


def test_trainer_takes_the_tuned_observer_from_the_model_file_and_exports_it(tmp_path):
    """A model file's dob section sets a compensating run's observer where the hyperparameters
    do not (the residual's zero is the tuned +dob); the export metadata carries it; a run
    without it exports nothing new (today's defaults)."""
    from agents.controller import observer_settings

    model = dob_model_file(tmp_path / "model.yaml", 150, 120, 1)
    trainer = Trainer(out=tmp_path / "run", steps=10, hp={**tiny("sac"), "compensate_disturbance": True}, progress=False,
                      quiet=True, baseline_kwargs={"model": str(model)})  # fmt: skip
    assert {
        k: trainer.env_kwargs[k]
        for k in ("observer_bandwidth", "filter_bandwidth", "compensation_period")
    } == {"observer_bandwidth": 150.0, "filter_bandwidth": 120.0, "compensation_period": 1}
    mine = Trainer(out=tmp_path / "run2", steps=10, hp={**tiny("sac"), "compensate_disturbance": True, "compensation_period": 2},
                   progress=False, quiet=True, baseline_kwargs={"model": str(model)})  # fmt: skip
    assert mine.env_kwargs["compensation_period"] == 2  # the hyperparameters win
    assert observer_settings(trainer.env_kwargs) == {"observer_bandwidth": 150.0, "filter_bandwidth": 120.0,
                                                      "compensation_period": 1}  # fmt: skip
    assert observer_settings({"compensate_disturbance": True}) == {}
    lagged = dob_model_file(tmp_path / "lagged.yaml", 150, 120, 1, velocity_lag=(0.002, 0.001))
    run = Trainer(out=tmp_path / "run3", steps=10, hp={**tiny("sac"), "compensate_disturbance": True}, progress=False,
                  quiet=True, baseline_kwargs={"model": str(lagged)})  # fmt: skip
    assert run.env_kwargs["velocity_lag"] == [
        0.002,
        0.001,
    ]  # the residual's zero: that +dob, lag included
    assert observer_settings(run.env_kwargs)["velocity_lag"] == [
        0.002,
        0.001,
    ]  # and the export's metadata
    assert run.dob_options()["velocity_lag"] == [0.002, 0.001]


def test_controller_interface_and_masked_reset():
    w = [np.full((2, 18), 0.01, np.float32)]
    meta = {
        **_meta("sac"),
        "observe_previous_action": False,
    }  # 18 entries: the observation with d_hat
    controller = ResidualController(
        NumpyPolicy(w, [np.zeros(2, np.float32)], "relu", "tanh", metadata=meta)
    )
    controller.reset(num_envs=3)
    z = np.zeros((3, 2))
    torque = controller.step(z + 0.1, z, z, z)
    assert torque.shape == (3, 2) and np.all(np.isfinite(torque))
    controller.reset(mask=np.array([True, False, False]))
    assert controller.state[0].sum() == 0 and controller.control.count.tolist() == [0, 1, 1]
    action, state = controller.predict(
        np.zeros((3, 8)), episode_start=np.array([False, True, False])
    )
    assert action.shape == (3, 2) and state is None


# --- bad files -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kind, message",
    [
        ("garbage", "not a readable .npz"),
        ("foreign", "no 'metadata'"),
        ("pickled", "plain-array"),
        ("format", "not a dahl-gym policy"),
        ("missing", "missing arrays"),
        ("json", "not valid JSON"),
    ],
)
def test_bad_policy_file_is_a_clear_error(kind, message, tmp_path):
    path = tmp_path / "bad.npz"
    good = NumpyPolicy(
        [np.zeros((2, 16), np.float32)],
        [np.zeros(2, np.float32)],
        "relu",
        "tanh",
        metadata=_meta("sac"),
    )
    if kind == "garbage":
        path.write_bytes(b"PK\x03\x04 this is not a zip file at all")
    elif kind == "foreign":
        np.savez(path, x=np.arange(3))
    elif kind == "pickled":
        np.savez(path, metadata=np.array([{"format": "x"}], dtype=object))
    else:
        good.save(path)
        with np.load(path) as data:
            arrays = {k: data[k] for k in data.files}
        meta = json.loads(str(arrays["metadata"][()]))
        if kind == "format":
            meta["format"] = "something-else"
        elif kind == "missing":
            del arrays["w0"]
        arrays["metadata"] = np.array("{not json" if kind == "json" else json.dumps(meta))
        np.savez(path, **arrays)
    with pytest.raises(PolicyFileError, match=message):
        load_policy(path)


# --- scenario mixtures -------------------------------------------------------------------------------
def test_scenario_mixture_rows_equal_their_own_envs():
    from agents.vec_env import MixedVecEnv, parse_mixture

    assert parse_mixture("lab:3,paper:1", 4) == [("lab", 3), ("paper", 1)]
    assert parse_mixture("lab,paper,randomized", 4) == [("lab", 2), ("paper", 1), ("randomized", 1)]
    for bad, message in [
        ("lab:3,paper:2", "has 5 rows but n_envs is 4"),
        ("lab,,paper", "empty entry"),
        ("lab:0,paper", "no rows"),
    ]:
        with pytest.raises(ValueError, match=message):
            parse_mixture(bad, 4)
    env = {"duration": 0.2}
    mixed = make_venv("pd-dahl", "lab:2,paper:1", "family", 3, env)
    assert isinstance(mixed, MixedVecEnv) and mixed.num_envs == 3
    lab, paper = (
        make_venv("pd-dahl", "lab", "family", 2, env),
        make_venv("pd-dahl", "paper", "family", 1, env),
    )
    for venv, seed in ((mixed, 5), (lab, 5), (paper, 7)):
        venv.seed(seed)
    got, want = [mixed.reset()], [np.concatenate([lab.reset(), paper.reset()])]
    actions = np.random.default_rng(0).uniform(-1, 1, (20, 3, 2)).astype(np.float32)
    for a in actions:
        obs, rew, done, infos = mixed.step(a)
        lo, lr, ld, li = lab.step(a[:2])
        po, pr, pd, pi = paper.step(a[2:])
        got.append(obs), want.append(np.concatenate([lo, po]))
        np.testing.assert_array_equal(rew, np.concatenate([lr, pr]))
        np.testing.assert_array_equal(done, np.concatenate([ld, pd]))
    np.testing.assert_array_equal(np.array(got), np.array(want))
    assert done.all() and infos[2]["l2t"] == pi[0]["l2t"] and infos[0]["l2t"] == li[0]["l2t"]
    assert not np.array_equal(got[10][0], got[10][2])  # lab and paper rows differ
    assert mixed.get_attr("render_mode") == [None] * 3


def test_sb3_adapter_resets_in_the_same_step_though_make_vec_defaults_to_next_step():
    import gymnasium as gym
    from gymnasium.vector import AutoresetMode

    from agents.vec_env import DahlArmVecEnv

    venv = DahlArmVecEnv("DahlArmResidual-v0", num_envs=2, duration=0.05)  # 5 steps per episode
    assert venv.venv.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP
    venv.seed(1)
    venv.reset()
    for _ in range(5):
        obs, _, done, infos = venv.step(np.zeros((2, 2), dtype=np.float32))
    assert done.all() and all(info["TimeLimit.truncated"] and "l2t" in info for info in infos)
    assert not np.array_equal(obs, np.stack([info["terminal_observation"] for info in infos]))
    np.testing.assert_array_equal(
        venv.core.steps, [0, 0]
    )  # the rows are in their new episodes already
    venv.close()
    with pytest.raises(ValueError, match="SAME_STEP"):
        DahlArmVecEnv(gym.make_vec("DahlArmResidual-v0", 2).unwrapped)
    with pytest.raises(ValueError, match="SAME_STEP"):
        DahlArmVecEnv("DahlArmResidual-v0", 2, autoreset_mode="NextStep")
    DahlArmVecEnv(
        gym.make_vec("DahlArmResidual-v0", 2, autoreset_mode="SameStep").unwrapped
    ).close()


# --- hyperparameters -------------------------------------------------------------------------------
def test_hyperparams_files_and_overrides():
    for algo in ALGOS:
        hp = load_hyperparams(algo)
        assert hp["zero_init_actor"] is True and "policy_kwargs" in hp
    hp = load_hyperparams(
        "sac", ["learning_rate=1e-3", "policy_kwargs.net_arch=[64,64]", "normalize=true"]
    )
    assert (
        hp["learning_rate"] == 1e-3
        and hp["policy_kwargs"]["net_arch"] == [64, 64]
        and hp["normalize"] is True
    )
    assert hp["policy_kwargs"]["log_std_init"] == -3.0  # the rest of the mapping stays
    sb3, training, env = split_hyperparams(load_hyperparams("sac", {"residual_scale": 0.3}))
    assert "learning_rate" in sb3 and "n_envs" in training
    assert env == {
        "residual_scale": 0.3,
        "action_period": 10,
        "observe_disturbance": True,
        "residual_gate": 0.05,
        "observe_previous_action": True,
        "action_rate_penalty": 0.01,
    }
    with pytest.raises(HyperparameterError, match="key=value"):
        parse_overrides(["learning_rate"])
    with pytest.raises(HyperparameterError, match="unknown algorithm"):
        load_hyperparams("dqn")


def test_hyperparams_take_the_residual_bound_and_period_from_dahl_gym_defaults(
    tmp_path, monkeypatch
):
    from agents import hyperparams
    from dahl_gym import defaults
    from dahl_gym.yamlio import load_yaml

    sac = load_hyperparams("sac")  # sac.yml sets neither: the project's defaults
    assert (
        (sac["residual_scale"], sac["action_period"])
        == (defaults.RESIDUAL_SCALE, defaults.ACTION_PERIOD)
        == (0.2, 10)
    )
    assert (
        "residual_scale"
        not in load_yaml(hyperparams.HYPERPARAMS_DIR / "sac.yml")["DahlArmResidual-v0"]
    )
    assert all(
        load_hyperparams(a)["residual_scale"] == 0.2 for a in ALGOS
    )  # every algorithm: +dob's bound
    own = tmp_path / "own.yml"
    own.write_text("DahlArmResidual-v0:\n  residual_scale: 0.05\n  learning_rate: 1e-3\n")
    hp = load_hyperparams("sac", path=own)
    assert (
        hp["residual_scale"] == 0.05 and hp["action_period"] == 10 and hp["learning_rate"] == 1e-3
    )  # a float
    monkeypatch.setitem(
        hyperparams.DEFAULTS, "residual_scale", 0.25
    )  # read from the one table, not copied
    assert load_hyperparams("sac")["residual_scale"] == 0.25


def test_t_quantile_equals_the_closed_forms():
    # Student-t quantiles with 1 and 2 degrees of freedom have closed forms (Cauchy; t_2).
    p = 0.975
    assert t95(1) == pytest.approx(np.tan(np.pi * (p - 0.5)), rel=1e-12)
    assert t95(2) == pytest.approx((2 * p - 1) / np.sqrt(2 * p * (1 - p)), rel=1e-12)
    assert t95(10**6) == pytest.approx(1.959964, abs=1e-5)  # the normal quantile in the limit
    m, ci = mean_ci([1.0, 2.0, 3.0])
    assert m == 2.0 and ci == pytest.approx(t95(2) / np.sqrt(3), rel=1e-12)
    assert mean_ci([5.0]) == (5.0, 0.0)


@pytest.mark.parametrize("n", [2, 4, 40])
def test_mean_ci_covers_the_mean_95_percent_of_the_time(n):
    # Coverage by simulation: 4000 normal samples of size n; a 95 % interval holds the true
    # mean in 95 % +- 1.5 % of them (binomial sd 0.34 %). The normal quantile 1.96 instead
    # of t would cover 70 % (n = 2) and 86 % (n = 4).
    rng = np.random.default_rng(n)
    samples = rng.normal(3.0, 2.0, (4000, n))
    hits = [abs(m - 3.0) <= ci for m, ci in map(mean_ci, samples)]
    assert np.mean(hits) == pytest.approx(0.95, abs=0.015)


# --- tiny training runs ----------------------------------------------------------------------------
def _train(out, algo="sac", steps=300, seed=3, **kw):
    return Trainer(
        out=out, algo=algo, steps=steps, seed=seed, hp=tiny(algo), progress=False, quiet=True, **kw
    ).run()


def _params(path: Path, algo: str):
    """Every parameter and buffer (CrossQ's BatchRenorm statistics too) of a saved model."""
    model = ALGO_CLASSES[algo].load(path, device="cpu")
    return [v.detach().numpy().copy() for v in model.policy.state_dict().values()]


@pytest.mark.parametrize("algo", ALGOS)
def test_tiny_training_is_bit_identical_under_the_same_seed(algo, tmp_path):
    a, b = _train(tmp_path / "a", algo), _train(tmp_path / "b", algo)
    assert a.steps == b.steps >= 300
    for pa, pb in zip(
        _params(tmp_path / "a" / "final_model.zip", algo),
        _params(tmp_path / "b" / "final_model.zip", algo),
    ):
        np.testing.assert_array_equal(pa, pb)
    ea = [e["l2t"] for e in json.loads((tmp_path / "a" / "evaluations.json").read_text())]
    eb = [e["l2t"] for e in json.loads((tmp_path / "b" / "evaluations.json").read_text())]
    assert ea == eb and len(ea) >= 3
    _train(tmp_path / "c", algo, seed=4)
    assert any(
        not np.array_equal(x, y)
        for x, y in zip(
            _params(tmp_path / "a" / "final_model.zip", algo),
            _params(tmp_path / "c" / "final_model.zip", algo),
        )
    )
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert summary["agent_steps_per_s"] > 0 and 0 < summary["env_share"] < 1


@pytest.mark.parametrize("algo", [a for a in ALGOS if a != "ppo"])
def test_fast_learner_makes_the_same_updates_bit_for_bit(algo, tmp_path):
    """fast_learner (agents.training.fast_learner) only skips work whose result SB3 discards."""
    runs = {}
    for fast in (False, True):
        hp = {**tiny(algo), "fast_learner": fast, "policy_kwargs.optimizer_kwargs": {"fused": True}}
        out = tmp_path / str(fast)
        Trainer(out=out, algo=algo, steps=300, seed=3, hp=hp, progress=False, quiet=True).run()
        runs[fast] = (
            _params(out / "final_model.zip", algo),
            json.loads((out / "evaluations.json").read_text()),
        )
    for a, b in zip(runs[False][0], runs[True][0]):
        np.testing.assert_array_equal(a, b)
    assert [e["l2t"] for e in runs[False][1]] == [e["l2t"] for e in runs[True][1]]


@pytest.mark.parametrize("algo", ALGOS)
def test_export_of_a_trained_run_matches_predict(algo, tmp_path):
    """After real updates (CrossQ: BatchRenorm statistics from training, folded into the
    dense layers), the exported run equals the model's deterministic action."""
    from agents.training import load_run_policy

    _train(tmp_path / "run", algo)
    policy = load_run_policy(tmp_path / "run", "final")
    model = ALGO_CLASSES[algo].load(tmp_path / "run" / "final_model.zip", device="cpu")
    if algo == "crossq":
        ra_mean = [b for n, b in model.policy.actor.named_buffers() if n.endswith("ra_mean")]
        assert ra_mean and all(
            torch.any(b != 0) for b in ra_mean
        )  # trained statistics, not the initial ones
    env = {
        k: v
        for k, v in split_hyperparams(load_hyperparams(algo))[2].items()
        if k in ("observe_disturbance", "residual_gate", "observe_previous_action")
    }
    venv = make_venv("pd-dahl", "lab", "paper", 1, {"duration": 1.0, **env})
    observations = rollout(model, venv)[0]
    if policy.obs_mean is not None:  # PPO: the model sees the VecNormalize'd observation
        norm = np.clip(
            (observations - policy.obs_mean) / np.sqrt(policy.obs_var + policy.obs_epsilon), -10, 10
        )
        expected = model.predict(norm.astype(np.float32), deterministic=True)[0]
    else:
        expected = model.predict(observations, deterministic=True)[0]
    assert np.abs(expected).max() > 0  # trained away from the fresh policy's 0
    np.testing.assert_allclose(policy.act(observations), expected, atol=1e-5, rtol=0)


def _checkpoint_files(run: Path) -> list[str]:
    return sorted(p.name for p in (run / "checkpoints").iterdir())


def test_resume_continues_the_step_count(tmp_path):
    run = tmp_path / "run"
    # checkpoints every 100 steps (2 rows), the newest two kept; keep_buffer: a finished run keeps its buffers
    first = _train(run, steps=200, keep_buffer=True)
    assert first.steps == 200
    assert _checkpoint_files(run) == ["ckpt_100_steps.zip", "ckpt_200_steps.zip", "ckpt_replay_buffer_100_steps.pkl",
                                      "ckpt_replay_buffer_200_steps.pkl", "latest.json"]  # fmt: skip
    resumed = Trainer(out=run, algo="sac", steps=400, seed=3, hp=tiny("sac"), resume=run, progress=False, quiet=True,
                      keep_buffer=True).run()  # fmt: skip
    assert resumed.steps == 400 and resumed.summary["steps_this_session"] == 200
    steps = [e["steps"] for e in json.loads((run / "evaluations.json").read_text())]
    assert steps == sorted(steps) and steps[0] == 0 and steps[-1] == 400
    assert _checkpoint_files(run) == ["ckpt_300_steps.zip", "ckpt_400_steps.zip", "ckpt_replay_buffer_300_steps.pkl",
                                      "ckpt_replay_buffer_400_steps.pkl", "latest.json"]  # fmt: skip
    latest = json.loads((run / "checkpoints" / "latest.json").read_text())
    assert latest["checkpoint"] == "ckpt_400_steps.zip" and latest["steps"] == 400
    assert latest["elapsed_s"] == pytest.approx(
        resumed.summary["wall_s_total"], abs=1.0
    )  # both sessions' wall clock
    model = ALGO_CLASSES["sac"].load(run / "checkpoints" / "ckpt_400_steps.zip", device="cpu")
    model.load_replay_buffer(run / "checkpoints" / "ckpt_replay_buffer_400_steps.pkl")
    # 2 rows: the second session alone stores at most 100 positions, so more means the buffer was resumed.
    assert model.replay_buffer.size() > 100


def test_ppo_checkpoints_hold_the_vecnormalize_statistics(tmp_path):
    from agents import training

    run = tmp_path / "ppo"
    _train(run, "ppo", steps=256)  # normalize: true in ppo.yml; checkpoints every 128 steps
    assert _checkpoint_files(run) == ["ckpt_128_steps.zip", "ckpt_256_steps.zip", "ckpt_vecnormalize_128_steps.pkl",
                                      "ckpt_vecnormalize_256_steps.pkl", "latest.json"]  # fmt: skip
    latest = training.load_run_policy(run, "latest")
    final = training.load_run_policy(run, "final")
    np.testing.assert_array_equal(latest.obs_mean, final.obs_mean)
    assert latest.metadata["steps"] == 256 and np.any(latest.obs_mean != 0)


def test_checkpoint_companions_of_runs_made_before_sb3s_names(tmp_path):
    from agents.training import _companion, latest_checkpoint

    d = tmp_path / "checkpoints"
    d.mkdir()
    for name in (
        "ckpt_100_steps.zip",
        "replay_buffer_100_steps.pkl",
        "vecnormalize_100_steps.pkl",
        "ckpt_200_steps.zip",
    ):
        (d / name).write_bytes(b"")
    assert _companion(d / "ckpt_100_steps.zip", "vecnormalize").name == "vecnormalize_100_steps.pkl"
    assert (
        _companion(d / "ckpt_200_steps.zip", "replay_buffer").name
        == "ckpt_replay_buffer_200_steps.pkl"
    )
    assert (
        latest_checkpoint(tmp_path).name == "ckpt_200_steps.zip"
    )  # no latest.json: the newest zip
    (d / "latest.json").write_text(json.dumps({"checkpoint": "ckpt_100_steps.zip", "steps": 100}))
    assert (
        latest_checkpoint(tmp_path).name == "ckpt_100_steps.zip"
    )  # 200's companions may be incomplete


def test_progress_bar_is_sb3s_and_shows_the_budget_when_there_is_one():
    import time

    from stable_baselines3.common.callbacks import ProgressBarCallback

    from agents.training import BudgetProgressBar, progress_bar

    assert (
        type(progress_bar(None, time.perf_counter())) is ProgressBarCallback
    )  # learn(progress_bar=True)'s
    bar = progress_bar(900.0, time.perf_counter() - 245.3)
    assert isinstance(bar, BudgetProgressBar) and isinstance(bar, ProgressBarCallback)
    bar.num_timesteps = 12345
    bar._on_training_start()
    try:
        assert bar.pbar.total == 900.0 and bar.pbar.n == pytest.approx(245.3, abs=1.0)
        assert bar.pbar.desc == "4:05 of 15:00, 12 345 steps"
    finally:
        bar._on_training_end()


def test_ctrl_c_leaves_a_usable_checkpoint(tmp_path, monkeypatch):
    from agents import training

    def interrupt(self):
        if self.num_timesteps >= 120:
            raise KeyboardInterrupt
        return True

    monkeypatch.setattr(training.StopCallback, "_on_step", interrupt)
    run = tmp_path / "run"
    result = _train(run, steps=1000)
    assert result.interrupted and result.stopped_by == "interrupt"
    ckpt = training.latest_checkpoint(run)
    assert ckpt is not None and int(ckpt.stem.split("_")[1]) >= 120
    monkeypatch.undo()
    resumed = Trainer(
        out=run,
        algo="sac",
        steps=300,
        seed=3,
        hp=tiny("sac"),
        resume=run,
        progress=False,
        quiet=True,
    ).run()
    assert resumed.steps == 300 and not resumed.interrupted


def test_budget_stops_training(tmp_path):
    # With its progress bar (the budget's time) drawn along.
    result = Trainer(
        out=tmp_path / "r", steps=10**6, hp=tiny("sac"), budget_min=0.05, progress=True, quiet=True
    ).run()
    assert result.stopped_by == "budget" and result.steps < 10**6


def test_evaluations_record_the_torque_smoothness_and_the_action_rate_penalty_reaches_the_env(
    tmp_path,
):
    """Each evaluation stores dtau RMS per validation row and joint and its ratio to the
    fresh policy's (= the baseline's: [1, 1] at the first); the summary carries the best
    model's; ``action_rate_penalty`` from the hyperparameters reaches the training env."""
    run = tmp_path / "r"
    trainer = Trainer(out=run, algo="sac", steps=300, seed=3, hp={**tiny("sac"), "action_rate_penalty": 0.01},
                      progress=False, quiet=True)  # fmt: skip
    result = trainer.run()
    assert trainer._train_core.config.action_rate_penalty == 0.01
    evals = json.loads((run / "evaluations.json").read_text())
    assert len(evals) >= 2 and evals[0]["dtau_ratio"] == [1.0, 1.0]
    for e in evals:
        assert len(e["dtau_rows"]) == len(e["l2t_rows"]) and all(
            len(r) == 2 and min(r) > 0 for r in e["dtau_rows"]
        )
    best = min(evals, key=lambda e: e["l2t"])
    assert result.summary["best_validation_dtau_ratio"] == best["dtau_ratio"]


# --- the CLIs ----------------------------------------------------------------------------------------
def test_train_export_evaluate_cli(tmp_path, capsys):
    run = tmp_path / "run"
    hp = [f"--hp={k}={json.dumps(v)}" for k, v in TINY.items()]
    assert (
        main(["train", "--steps", "200", "--seed", "1", "--out", str(run), "--no-progress", *hp])
        == 0
    )
    out = capsys.readouterr().out
    assert (
        "train: sac on pd-dahl, randomized -> eval randomized: 200 steps" in out
        and "agent steps/s" in out
    )
    assert (
        main(["train", "--steps", "200", "--out", str(run)]) == 2
    )  # a run is there: refuse to overwrite
    assert main(["export", str(run), "--out", str(tmp_path / "policy.npz")]) == 0
    assert main(["export", str(tmp_path / "nope"), "--out", str(tmp_path / "x.npz")]) == 2
    ev = tmp_path / "ev"
    code = main(["evaluate", str(tmp_path / "policy.npz"), "--scenarios", "paper", "--seeds", "2",
                 "--baselines", "pd-dahl,id-dahl", "--out", str(ev)])  # fmt: skip
    assert code == 0
    table = capsys.readouterr().out
    assert "| pd-dahl + sac |" in table and "| id-dahl |" in table
    result = json.loads((ev / "evaluation.json").read_text())
    row = result["scenarios"]["paper"]["pd-dahl + sac"]
    assert len(row["l2t"]) == 2 and row["base"] == "pd-dahl"
    assert (ev / "fig10_l2t_paper.png").is_file() and (ev / "errors_paper.png").is_file()


def _sweep_config(tmp_path: Path, workers: int) -> Path:
    cfg = {
        "out": str(tmp_path / "sweep"),
        "seeds": [0, 1] if workers > 1 else [0],
        "baselines": ["pd-dahl"],
        "algos": ["sac"],
        "scenarios": ["randomized"],
        "steps": 120,
        "hp": dict(TINY, eval_freq=1000, checkpoint_freq=1000),
        "workers": workers,
        "evaluate": {"scenarios": ["paper"], "seeds": 2, "baselines": ["pd-dahl"]},
    }
    path = tmp_path / "sweep.yml"
    import yaml

    path.write_text(yaml.safe_dump(cfg))
    return path


def test_sweep_cli_local_pool(tmp_path, capsys):
    assert main(["sweep", str(_sweep_config(tmp_path, workers=2))]) == 0
    out = capsys.readouterr().out
    assert "| pd-dahl + sac |" in out
    assert (
        "x the baseline's" in out and "torque change (dtau RMS)" in out
    )  # each job's smoothness beside its L2_T
    runs = sorted((tmp_path / "sweep").glob("pd-dahl-sac-randomized-s*"))
    assert len(runs) == 2 and all((r / "summary.json").is_file() for r in runs)
    assert json.loads((tmp_path / "sweep" / "evaluation.json").read_text())["scenarios"]["paper"][
        "pd-dahl + sac"
    ]["l2t"]
    bad = tmp_path / "bad.yml"
    bad.write_text("algos: [dqn]\n")
    assert main(["sweep", str(bad)]) == 2


def test_sweep_on_a_local_ray_cluster(tmp_path):
    ray = pytest.importorskip(
        "ray", reason="Ray is not installed (the optional 'ray' extra: pip install -e '.[ray]')"
    )
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        address = ray.get_runtime_context().gcs_address
        proc = subprocess.run(
            [sys.executable, "-m", "dahl_gym_cli", "sweep", str(_sweep_config(tmp_path, workers=1)), "--ray", address],
            capture_output=True, text=True, timeout=600,
        )  # fmt: skip
    finally:
        ray.shutdown()
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "on Ray at" in proc.stdout and "| pd-dahl + sac |" in proc.stdout
    assert len(list((tmp_path / "sweep").glob("*/summary.json"))) == 1


def test_agents_controller_imports_no_torch():
    code = "import sys, agents, agents.controller, agents.policy_io; assert 'torch' not in sys.modules, 'torch imported'"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_evaluate_scores_a_dob_reference_against_its_base():
    from agents.evaluation import baseline_entries, evaluate, format_table, gap_closure

    entries = baseline_entries(["pd-dahl", "pd-dahl+dob"])
    assert [(e.label, e.base) for e in entries] == [
        ("pd-dahl", "pd-dahl"),
        ("pd-dahl+dob", "pd-dahl"),
    ]
    result = evaluate(entries, ["lab", "lab-matched"], seeds=1, keep_histories=False)
    rows = result["scenarios"]["lab"]
    assert (
        rows["pd-dahl+dob"]["change_vs_base_pct_mean"] < -30
        and rows["pd-dahl"]["l2t"] != rows["pd-dahl+dob"]["l2t"]
    )
    table = format_table(result)
    assert "| pd-dahl+dob |" in table and "%" in table.split("| pd-dahl+dob |")[1].splitlines()[0]
    assert "pd-dahl+dob" in gap_closure(result)
    with pytest.raises(ValueError, match=r"unknown baseline 'pd-dahl\+xyz'"):
        baseline_entries(["pd-dahl+xyz"])


def test_sweep_config_rejects_unknown_evaluation_baselines_before_training(tmp_path):
    from agents.sweep import SweepConfigError, jobs, load_config

    path = tmp_path / "sweep.yml"
    path.write_text(
        "scenarios: ['lab:2,randomized:2']\nevaluate:\n  baselines: [pd-dahl+dob, nope]\n"
    )
    with pytest.raises(SweepConfigError, match="evaluate: unknown baseline.*nope"):
        load_config(path)
    path.write_text(
        "scenarios: ['lab:2,randomized:2']\nevaluate:\n  baselines: [pd-dahl, pd-dahl+dob]\n"
    )
    assert jobs(load_config(path))[0]["out"].endswith("pd-dahl-sac-lab2-randomized2-s0")


def test_a_preview_policy_reads_the_reference_at_the_arm_s_sample_after_a_skip():
    """Real time, samples skipped (the period held): the policy's preview index and its action
    period's phase follow the arm's sample (``skip_to``), not the count of its steps."""
    from dahl_gym.observation import obs_size, preview_offsets
    from dahl_gym.rig import Rig

    class SkippingRig(Rig):  # two periods pass on the commands of samples 300 and 501
        def apply_into(self, torque):
            k = int(self.current.sample[0])
            out = super().apply_into(torque)
            return super().apply_into(torque) if k in (300, 501) else out

    offsets = list(preview_offsets([5, 10], 10))
    size = obs_size(True, False, offsets, False)
    w = [np.zeros((4, size), np.float32), np.zeros((2, 4), np.float32)]
    b = [np.zeros(4, np.float32), np.zeros(2, np.float32)]
    meta = {
        **_meta("sac"),
        "preview": offsets,
        "observe_disturbance": False,
        "observe_previous_action": False,
    }
    policy = NumpyPolicy(w, b, "relu", "tanh", metadata=meta)
    controller = ResidualController(policy)
    trial = run_trial(controller, SkippingRig("lab", rng=0), duration=0.6)
    assert trial.missing == 2 and controller.control.count[0] == 600
