"""The JAX backend (agents/jax_backend.py, extra ``jax``: sbx-rl): the fresh policy is the
baseline, the export round trip, a tiny seeded run reproducible and resumable, and the
deployed side free of JAX. Skipped, saying why, without the extra (CI installs it)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from tiny_runs import assert_fresh_policy_is_the_baseline, rollout, tiny_hp  # tests/tiny_runs.py

pytest.importorskip("stable_baselines3")
pytest.importorskip(
    "sbx", reason="the JAX backend needs the 'jax' extra (pip install -e '.[jax]': sbx-rl)"
)

from agents import load_policy  # noqa: E402
from agents.hyperparams import load_hyperparams, split_hyperparams  # noqa: E402
from agents.jax_backend import ALGO_CLASSES, translate_kwargs  # noqa: E402
from agents.training import (  # noqa: E402
    Trainer,
    build_model,
    load_run_policy,
    make_venv,
    policy_from_model,
)
from baselines import make_controller  # noqa: E402

JAX_ALGOS = tuple(ALGO_CLASSES)  # sac, tqc, td3, crossq
TINY = tiny_hp(backend="jax")


def _model(algo: str, duration: float = 10.0, **changes):
    sb3, training, env = split_hyperparams(load_hyperparams(algo, {**TINY, **changes}))
    env["duration"] = duration
    venv = make_venv("pd-dahl", "lab", "paper", 1, env)
    return build_model(algo, venv, sb3, training, seed=0, tensorboard_log=None), venv


def _meta(algo: str) -> dict:
    return {"algo": algo, "baseline": "pd-dahl", "baseline_gains": make_controller("pd-dahl").gains(), "action_period": 10,
            "residual_scale": 0.2, "torque_limit": [15.0, 4.0], "observe_disturbance": True, "residual_gate": 0.05,
            "observe_previous_action": True}  # fmt: skip


def test_translate_kwargs_maps_torch_only_settings():
    kw = translate_kwargs("crossq", {"policy_kwargs": {"optimizer_kwargs": {"fused": True, "betas": [0.5, 0.999]},
                                                       "batch_norm_momentum": 0.01}})  # fmt: skip
    assert kw["policy_kwargs"]["optimizer_kwargs"] == {"b1": 0.5, "b2": 0.999}
    assert kw["policy_kwargs"]["batch_norm_momentum"] == pytest.approx(0.99)  # flax's convention
    assert (
        "optimizer_kwargs"
        not in translate_kwargs("sac", {"policy_kwargs": {"optimizer_kwargs": {"fused": True}}})[
            "policy_kwargs"
        ]
    )


@pytest.mark.parametrize("algo", JAX_ALGOS)
def test_fresh_jax_policy_is_the_baseline_exactly(algo):
    assert_fresh_policy_is_the_baseline(*_model(algo), _meta(algo))


def _perturb(model, scale: float = 0.3) -> None:
    """Random actor weights (and, for CrossQ, running statistics) far from the fresh ones."""
    import jax

    state = model.policy.actor_state
    rng = np.random.default_rng(1)
    noisy = jax.tree_util.tree_map(
        lambda x: x + scale * rng.standard_normal(np.shape(x)).astype(np.float32), state.params
    )
    state = state.replace(params=noisy)
    if hasattr(state, "batch_stats"):

        def stats(path, x):
            name = str(path[-1])
            if "mean" in name:
                return 0.5 * rng.standard_normal(np.shape(x)).astype(np.float32)
            if "var" in name:
                return (rng.random(np.shape(x)) + 0.2).astype(np.float32)
            return x

        state = state.replace(
            batch_stats=jax.tree_util.tree_map_with_path(stats, state.batch_stats)
        )
    model.policy.actor_state = state


@pytest.mark.parametrize("algo", JAX_ALGOS)
def test_jax_export_round_trip(algo, tmp_path):
    """policy.npz, evaluated with numpy, gives SBX's deterministic action: the file's arrays
    are the flax kernels (transposed) bit for bit, the actions equal to float32 rounding
    (XLA and numpy's BLAS sum the dot products in different orders); CrossQ's BatchRenorm
    statistics are folded into the dense layers (float64, then float32)."""
    model, venv = _model(algo, duration=1.0)
    _perturb(model)
    observations, actions, _ = rollout(model, venv)
    assert np.abs(actions).max() > 0.05  # a policy that acts
    path = policy_from_model(model, metadata=_meta(algo)).save(tmp_path / "policy.npz")
    loaded = load_policy(path)
    np.testing.assert_allclose(loaded.act(observations), actions, atol=2e-6, rtol=0)
    if algo != "crossq":  # no folding: the arrays are the parameters themselves
        layers = model.policy.actor_state.params["params"]
        with np.load(path, allow_pickle=False) as data:
            np.testing.assert_array_equal(data["w0"], np.asarray(layers["Dense_0"]["kernel"]).T)
            np.testing.assert_array_equal(data["b0"], np.asarray(layers["Dense_0"]["bias"]))


def _train(out, algo="sac", steps=300, **changes):
    return Trainer(
        out=out, algo=algo, steps=steps, seed=3, hp={**TINY, **changes}, progress=False, quiet=True
    ).run()


def _final_params(run):
    from agents.jax_backend import model_class

    model = model_class(json.loads((run / "config.json").read_text())["algo"]).load(
        run / "final_model.zip"
    )
    import jax

    return [
        np.asarray(x)
        for x in jax.tree_util.tree_leaves(
            (model.policy.actor_state.params, model.policy.qf_state.params)
        )
    ]


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["sac", "crossq"])
def test_tiny_seeded_jax_run_is_reproducible_and_exports(algo, tmp_path):
    a, b = _train(tmp_path / "a", algo), _train(tmp_path / "b", algo)
    ea = json.loads((tmp_path / "a" / "evaluations.json").read_text())
    eb = json.loads((tmp_path / "b" / "evaluations.json").read_text())
    assert [e["l2t"] for e in ea] == [e["l2t"] for e in eb] and len(ea) >= 2
    for x, y in zip(_final_params(tmp_path / "a"), _final_params(tmp_path / "b")):
        np.testing.assert_array_equal(x, y)
    assert ea[-1]["l2t"] != ea[0]["l2t"]  # it learned something: not the fresh policy
    config = json.loads((tmp_path / "a" / "config.json").read_text())
    assert config["training"]["backend"] == "jax" and "sbx_rl" in config["versions"]
    # the run exports like a torch run: the final model's deterministic action
    from agents.jax_backend import model_class

    policy = load_run_policy(tmp_path / "a", "final")
    model = model_class(algo).load(tmp_path / "a" / "final_model.zip")
    obs = np.random.default_rng(0).normal(size=(32, policy.obs_size)).astype(np.float32)
    np.testing.assert_allclose(
        policy.act(obs), model.predict(obs, deterministic=True)[0], atol=2e-6, rtol=0
    )
    assert a.steps == b.steps == 300


@pytest.mark.parametrize("algo", ["sac", "tqc", "crossq"])
def test_the_fast_jax_learner_samples_the_same_actions_and_batches(algo):
    """fast_learner (the fused key split and sampling, the numpy-backed buffer): the same
    stochastic actions and keys as SBX's own policy, step after step, and the same batches."""
    from agents.jax_backend import NumpyReplayBuffer

    plain, _ = _model(algo, duration=1.0, fast_learner=False)
    fast, _ = _model(algo, duration=1.0, fast_learner=True)
    assert type(fast.policy) is not type(plain.policy) and isinstance(
        fast.replay_buffer, NumpyReplayBuffer
    )
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(2, plain.observation_space.shape[0])).astype(np.float32)
    for _ in range(20):
        a, b = plain.predict(obs, deterministic=False)[0], fast.predict(obs, deterministic=False)[0]
        np.testing.assert_array_equal(a, b)
        assert not np.array_equal(a, plain.predict(obs, deterministic=True)[0])  # it explores
    np.testing.assert_array_equal(np.asarray(plain.policy.key), np.asarray(fast.policy.key))
    np.testing.assert_array_equal(
        np.asarray(plain.policy.noise_key), np.asarray(fast.policy.noise_key)
    )
    n_obs, n = plain.observation_space.shape[0], plain.n_envs
    for k in range(100):
        step = (rng.normal(size=(n, n_obs)).astype(np.float32), rng.normal(size=(n, n_obs)).astype(np.float32),
                rng.uniform(-1, 1, size=(n, 2)).astype(np.float32), rng.normal(size=n), np.arange(n) == k % 7,
                [{"TimeLimit.truncated": k % 11 == 0}] * n)  # fmt: skip
        plain.replay_buffer.add(*step)
        fast.replay_buffer.add(*step)
    np.random.seed(4)
    a = plain.replay_buffer.sample(64)
    np.random.seed(4)
    b = fast.replay_buffer.sample(64)
    for x, y in zip(a, b, strict=True):
        if x is None:  # discounts: only for n-step returns
            assert y is None
            continue
        np.testing.assert_array_equal(x.numpy(), y.numpy())
        assert x.dtype == y.dtype


@pytest.mark.slow
def test_a_seeded_jax_run_learns_the_same_with_the_fast_learner(tmp_path):
    """fast_learner changes no update: a tiny seeded run with it and without it ends with the
    same actor and critics, bit for bit, and the same evaluations."""
    _train(tmp_path / "fast", fast_learner=True)
    _train(tmp_path / "plain", fast_learner=False)
    for x, y in zip(
        _final_params(tmp_path / "fast"), _final_params(tmp_path / "plain"), strict=True
    ):
        np.testing.assert_array_equal(x, y)
    ea, eb = (
        json.loads((tmp_path / n / "evaluations.json").read_text()) for n in ("fast", "plain")
    )
    assert [e["l2t"] for e in ea] == [e["l2t"] for e in eb]
    from agents.jax_backend import FastSACPolicy, model_class

    assert isinstance(
        model_class("sac").load(tmp_path / "fast" / "final_model.zip").policy, FastSACPolicy
    )


@pytest.mark.slow
def test_jax_run_resumes_with_its_backend(tmp_path):
    _train(tmp_path / "run", steps=200)
    # resumed without saying jax: the run's own backend is used, the step count continues
    result = Trainer(out=tmp_path / "run", algo="sac", steps=400, seed=3, hp=tiny_hp(), resume=tmp_path / "run",
                     progress=False, quiet=True).run()  # fmt: skip
    assert result.steps == 400 and not result.interrupted


def test_jax_backend_refuses_ppo():
    with pytest.raises(ValueError, match="jax backend runs"):
        Trainer(out="unused", algo="ppo", hp={"backend": "jax"}, progress=False, quiet=True)


# --- SBX -> SB3 (torch): a jax run fine-tunes on the arm with the torch learner ---------------------
def _trained_state(state, rng, steps: int = 3):
    """``state`` after ``steps`` Adam steps on random gradients: moments and a count that are
    not the fresh ones (what a trained model carries), without a training run."""
    import jax

    for _ in range(steps):
        grads = jax.tree_util.tree_map(
            lambda x: rng.standard_normal(np.shape(x)).astype(np.float32), state.params
        )
        state = state.apply_gradients(grads=grads)
    return state


def _critic_states(model) -> list[str]:
    return ["qf_state"] if algo_of(model) == "sac" else ["qf1_state", "qf2_state"]


def algo_of(model) -> str:
    return type(model).__name__.lower()


def _trained_sbx(algo: str):
    """A tiny SBX model whose actor, critics, targets, entropy coefficient and Adam states all
    differ from the fresh ones (and the targets from the critics)."""
    import jax

    model, venv = _model(algo, duration=1.0)
    _perturb(model)
    rng = np.random.default_rng(2)
    policy = model.policy
    policy.actor_state = _trained_state(policy.actor_state, rng)
    for name in _critic_states(model):
        state = _trained_state(getattr(policy, name), rng)
        target = jax.tree_util.tree_map(
            lambda x: x + 0.1 * rng.standard_normal(np.shape(x)).astype(np.float32),
            state.params,
        )
        setattr(policy, name, state.replace(target_params=target))
    model.ent_coef_state = _trained_state(model.ent_coef_state, rng)
    return model, venv


def _sbx_q(model, obs, act, target=False) -> np.ndarray:
    """SBX's Q values as SB3's critic returns them: SAC (n_critics, n, 1); TQC (n, 2, n_quantiles)."""
    states = [getattr(model.policy, n) for n in _critic_states(model)]
    q = [np.asarray(s.apply_fn(s.target_params if target else s.params, obs, act)) for s in states]
    return q[0] if algo_of(model) == "sac" else np.stack(q, axis=1)


@pytest.mark.parametrize("algo", ["sac", "tqc"])
def test_a_jax_model_converts_to_the_same_sb3_model(algo, tmp_path):
    """torch_model_from: the SB3 model's deterministic action is SBX's and the exported
    policy.npz's (float32 rounding: XLA, torch and numpy sum in different orders), its critics
    and target critics give SBX's Q values, the entropy coefficient is SBX's, and one more Adam
    step on the same gradient moves the actor's and the critics' weights as optax does (the
    moments and step counts carried over)."""
    import jax
    import torch

    from agents.jax_backend import torch_model_from

    model, _ = _trained_sbx(algo)
    sb3, _, _ = split_hyperparams(load_hyperparams(algo, TINY))
    converted = torch_model_from(model, sb3)
    assert type(converted).__module__.split(".")[0] in ("stable_baselines3", "sb3_contrib")
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(64, model.observation_space.shape[0])).astype(np.float32)
    act = rng.uniform(-1, 1, size=(64, 2)).astype(np.float32)
    action = model.predict(obs, deterministic=True)[0]
    assert np.abs(action).max() > 0.05  # a policy that acts
    np.testing.assert_allclose(
        converted.predict(obs, deterministic=True)[0], action, atol=2e-6, rtol=0
    )
    exported = load_policy(policy_from_model(model, metadata=_meta(algo)).save(tmp_path / "p.npz"))
    np.testing.assert_allclose(
        exported.act(obs), converted.predict(obs, deterministic=True)[0], atol=2e-6, rtol=0
    )
    with torch.no_grad():
        for net, target in ((converted.critic, False), (converted.critic_target, True)):
            q = net(torch.from_numpy(obs), torch.from_numpy(act))
            q = torch.stack(q).numpy() if algo == "sac" else q.numpy()
            np.testing.assert_allclose(q, _sbx_q(model, obs, act, target), atol=1e-5, rtol=1e-6)
    assert not np.allclose(_sbx_q(model, obs, act), _sbx_q(model, obs, act, True))  # targets apart
    log_ent = float(model.ent_coef_state.params["log_ent_coef"])
    assert float(converted.log_ent_coef.detach()) == log_ent != np.log(0.1)
    # one more Adam step on one gradient, in both: the same weights after it
    state = model.policy.actor_state
    grads = jax.tree_util.tree_map(
        lambda x: rng.standard_normal(np.shape(x)).astype(np.float32), state.params
    )
    after = state.apply_gradients(grads=grads).params["params"]
    actor = converted.actor
    linears = [m for m in actor.latent_pi if isinstance(m, torch.nn.Linear)] + [
        actor.mu,
        actor.log_std,
    ]
    names = sorted(after, key=lambda k: int(k.split("_")[1]))
    for m, n in zip(linears, names, strict=True):
        m.weight.grad = torch.from_numpy(np.asarray(grads["params"][n]["kernel"]).T.copy())
        m.bias.grad = torch.from_numpy(np.asarray(grads["params"][n]["bias"]))
    actor.optimizer.step()
    for m, n in zip(linears, names):
        np.testing.assert_allclose(
            m.weight.detach().numpy(), np.asarray(after[n]["kernel"]).T, atol=2e-7, rtol=1e-6
        )
        np.testing.assert_allclose(
            m.bias.detach().numpy(), np.asarray(after[n]["bias"]), atol=2e-7, rtol=1e-6
        )
    assert converted.actor.optimizer.state[actor.mu.weight]["step"] == 4  # 3 steps, then this one  # fmt: skip


@pytest.mark.parametrize("algo", ["crossq", "td3"])
def test_crossq_and_td3_do_not_convert_to_sb3_and_say_so(algo):
    from agents.jax_backend import torch_model_from

    model, _ = _model(algo, duration=1.0)
    with pytest.raises(ValueError, match="only SBX SAC and TQC models convert"):
        torch_model_from(model, split_hyperparams(load_hyperparams(algo, TINY))[0])


def test_a_jax_tqc_run_of_other_than_2_critics_is_refused():
    """SBX's TQC always trains 2 critics: a run that asked for 3 would not fine-tune what it
    says it trained."""
    from agents.jax_backend import torch_model_from

    model, _ = _model("tqc", duration=1.0)
    sb3, _, _ = split_hyperparams(load_hyperparams("tqc", {**TINY, "policy_kwargs.n_critics": 3}))
    with pytest.raises(ValueError, match="SBX's TQC trains 2 critics"):
        torch_model_from(model, sb3)


def test_cli_backend_jax_bad_algo_is_a_clear_error(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "dahl_gym_cli", "train", "--algo", "ppo", "--backend", "jax",
                           "--out", str(tmp_path / "r")], check=False, capture_output=True, text=True)  # fmt: skip
    assert proc.returncode != 0 and "jax backend runs" in proc.stderr
    assert not (tmp_path / "r").exists()


def test_deployed_side_imports_no_jax():
    code = ("import sys, dahl_gym, baselines, agents, agents.controller, agents.policy_io\n"
            "bad = [m for m in ('jax', 'flax', 'sbx', 'torch') if m in sys.modules]; assert not bad, bad")  # fmt: skip
    subprocess.run([sys.executable, "-c", code], check=True)
