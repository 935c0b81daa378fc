"""The JAX backend of training (extra ``jax``: ``sbx-rl``): SBX's SAC, TQC, TD3 and CrossQ.

``backend: jax`` in a hyperparameter block (``dahl-gym train --backend jax``) builds the
model with SBX (https://github.com/araffin/sbx), the JAX/flax implementation of SB3's
off-policy algorithms. SBX subclasses SB3's ``OffPolicyAlgorithm``, so the run's loop,
callbacks, checkpoints, replay buffer, ``predict`` and ``save``/``load`` are SB3's; only
the networks and the gradient step are JAX (the gradient steps of one ``train`` call
jitted as one loop). The run folder is the same as the torch backend's and exports to the
same numpy-only ``policy.npz`` (:func:`policy_from_model`), so the deployed controller
needs neither torch nor JAX.

What differs from the torch backend, and how it is mapped here (:func:`translate_kwargs`):

* ``policy_kwargs.optimizer_kwargs``: torch's ``fused`` is dropped (no meaning in optax),
  ``betas: [b1, b2]`` becomes optax's ``b1``, ``b2``;
* CrossQ's ``batch_norm_momentum`` is written in torch's convention in ``crossq.yml``
  (0.01: the weight of the new batch), flax's is its complement (0.99);
* TQC's ``top_quantiles_to_drop_per_net`` is an argument of the algorithm in both;
* SBX's SAC/TQC/CrossQ ignore ``log_std_init``: the residual start
  (:func:`zero_init_actor`) sets the log-std head's bias to it, as the torch backend does.

``fast_learner: true`` (the hyperparameter files' default) cuts per-step work that does not
change the learning, as on the torch backend (:func:`fast_learner_kwargs`): the rollout's
key split and action sampling in one jitted call, and a replay buffer whose samples are not
copied into torch tensors that SBX turns back into numpy. The same updates, bit for bit.

XLA runs one intra-op thread per process here (``XLA_FLAGS`` set before JAX is first
imported, unless already set), so two runs share the 2 cores as the torch runs do
(``torch_threads: 1``).

Fine-tuning on the arm (``dahl-gym finetune``) runs SB3's torch SAC/TQC learner: a SAC or
TQC run of this backend is converted to the SB3 model of the same architecture first
(:func:`torch_model_from`: actor, critics, target critics, entropy coefficient and the Adam
moments of each), so one fine-tuning learner serves both backends. CrossQ and TD3 runs are
not fine-tuned (nor are the torch backend's).
"""

from __future__ import annotations

import os
from functools import partial

os.environ.setdefault(
    "XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
)

from dahl_gym.extras import needs

with needs("the JAX backend (backend: jax) needs sbx-rl", "jax"):
    import jax
    import jax.numpy as jnp
    import numpy as np
    import torch
    from sbx import SAC, TD3, TQC, CrossQ
    from sbx.crossq.policies import CrossQPolicy
    from sbx.sac.policies import SACPolicy
    from sbx.tqc.policies import TQCPolicy
    from stable_baselines3.common.buffers import ReplayBuffer

from .policy_io import NumpyPolicy

ALGO_CLASSES = {"sac": SAC, "tqc": TQC, "td3": TD3, "crossq": CrossQ}
#: SBX algorithms whose actor is a squashed Gaussian (Dense hidden layers, mean, log-std).
SQUASHED_GAUSSIAN = (SAC, TQC, CrossQ)
#: flax activations by name (a loaded model's are unpickled copies, not the same objects).
_ACTIVATIONS = {
    "relu": "relu",
    "tanh": "tanh",
    "elu": "elu",
    "silu": "silu",
    "swish": "silu",
    "leaky_relu": "leaky_relu",
}
_BATCH_RENORM_EPSILON = 1e-3  # sbx.common.jax_layers.BatchRenorm's default epsilon


def model_class(algo: str):
    """The SBX class of ``algo``; a clear error for an algorithm SBX does not offer here."""
    if algo not in ALGO_CLASSES:
        raise ValueError(
            f"the jax backend runs {', '.join(ALGO_CLASSES)}, not {algo!r} (use backend: torch)"
        )
    return ALGO_CLASSES[algo]


def translate_kwargs(algo: str, sb3_kwargs: dict) -> dict:
    """SB3/sb3-contrib constructor arguments (a hyperparameter file's) -> SBX's (module docstring)."""
    kwargs = dict(sb3_kwargs)
    policy_kwargs = dict(kwargs.get("policy_kwargs") or {})
    opt = dict(policy_kwargs.pop("optimizer_kwargs", None) or {})
    opt.pop("fused", None)
    if "betas" in opt:
        opt["b1"], opt["b2"] = (float(v) for v in opt.pop("betas"))
    if opt:
        policy_kwargs["optimizer_kwargs"] = opt
    if algo == "crossq" and "batch_norm_momentum" in policy_kwargs:
        policy_kwargs["batch_norm_momentum"] = 1.0 - float(policy_kwargs["batch_norm_momentum"])
    kwargs["policy_kwargs"] = policy_kwargs
    return kwargs


def build_model(algo: str, venv, sb3_kwargs: dict, training: dict, seed: int, tensorboard_log: str | None,
                action_noise=None):  # fmt: skip
    """An SBX model of ``algo`` on ``venv`` (the residual start applied unless ``zero_init_actor: false``)."""
    cls = model_class(algo)
    kwargs = translate_kwargs(algo, sb3_kwargs)
    policy = kwargs.pop("policy", "MlpPolicy")
    if training.get("fast_learner", False):
        policy, kwargs = fast_learner_kwargs(algo, policy, kwargs)
    if action_noise is not None:
        kwargs["action_noise"] = action_noise
    model = cls(policy, venv, seed=seed, verbose=0, tensorboard_log=tensorboard_log, **kwargs)
    if training.get("zero_init_actor", True):
        zero_init_actor(
            model, float((sb3_kwargs.get("policy_kwargs") or {}).get("log_std_init", -3.0))
        )
    return model


# --- a faster learner, same updates (fast_learner: true) -----------------------------------------
@partial(jax.jit, static_argnums=0)
def _split_and_sample(sample_action, actor_state, observations, key):
    """SBX's ``reset_noise`` (a key split) and ``sample_action`` in one dispatch: the same
    keys and actions (the same computation, traced into one XLA program)."""
    key, noise_key = jax.random.split(key, 2)
    return key, noise_key, sample_action(actor_state, observations, noise_key)


class _FusedSampling:
    """The rollout's stochastic action in one JAX dispatch instead of two (a Python-level
    ``jax.random.split`` costs as much as the 64x64 actor's forward pass).

    SBX's policy is a torch ``Module``, whose ``__setattr__`` looks for parameters, buffers
    and submodules on every assignment: SBX assigns the keys at each action, the training
    flag at each rollout and the train states at each ``train``. A plain attribute that is
    already set (not a tensor nor a module: torch keeps those out of ``__dict__``) is
    assigned directly, which is what torch's ``__setattr__`` ends up doing for it."""

    def __setattr__(self, name: str, value) -> None:
        if name in self.__dict__ and not isinstance(value, (torch.Tensor, torch.nn.Module)):
            self.__dict__[name] = value
        else:
            super().__setattr__(name, value)

    def _predict(self, observation, deterministic: bool = False):
        if deterministic or self.use_sde:
            return super()._predict(observation, deterministic=deterministic)
        self.key, self.noise_key, action = _split_and_sample(
            self.sample_action, self.actor_state, observation, self.key
        )
        return action


class FastSACPolicy(_FusedSampling, SACPolicy):
    """SBX's SAC policy, the stochastic action in one dispatch (:class:`_FusedSampling`)."""


class FastTQCPolicy(_FusedSampling, TQCPolicy):
    """SBX's TQC policy, the stochastic action in one dispatch (:class:`_FusedSampling`)."""


class FastCrossQPolicy(_FusedSampling, CrossQPolicy):
    """SBX's CrossQ policy, the stochastic action in one dispatch (:class:`_FusedSampling`)."""


_FAST_POLICIES = {"sac": FastSACPolicy, "tqc": FastTQCPolicy, "crossq": FastCrossQPolicy}


class NumpyReplayBuffer(ReplayBuffer):
    """SB3's replay buffer whose samples wrap their numpy arrays as CPU tensors without a
    copy: SBX's ``train`` turns them straight back into numpy (``.numpy()``, no copy either).
    The same samples (the same indices from numpy's global generator); each sample's arrays
    are fresh (fancy indexing), so nothing aliases the buffer's storage."""

    def to_torch(self, array: np.ndarray, copy: bool = True) -> torch.Tensor:
        return torch.as_tensor(array, device=self.device)


def fast_learner_kwargs(algo: str, policy, kwargs: dict) -> tuple:
    """(policy, kwargs) for ``fast_learner: true`` on the JAX backend: per-step work cut, the
    same updates bit for bit (tests/test_jax_backend.py):

    * SAC/TQC/CrossQ's ``MlpPolicy``: the key split and the sampling of the rollout's action
      fused into one jitted call (:class:`FastSACPolicy` ...);
    * the replay buffer: :class:`NumpyReplayBuffer` (no torch copies of each batch), unless
      the hyperparameters name a buffer or n-step returns.

    The classes are saved with the model (SB3 pickles SBX's policy and the buffer's class), so a
    resumed run keeps them.
    """
    kwargs = dict(kwargs)
    if policy == "MlpPolicy" and algo in _FAST_POLICIES:
        policy = _FAST_POLICIES[algo]
    if kwargs.get("replay_buffer_class") is None and int(kwargs.get("n_steps", 1)) == 1:
        kwargs["replay_buffer_class"] = NumpyReplayBuffer
    return policy, kwargs


def _dense_names(params: dict) -> list[str]:
    """The actor's ``Dense_<k>`` layers in order (flax names them by creation)."""
    return sorted((k for k in params if k.startswith("Dense_")), key=lambda k: int(k.split("_")[1]))


def zero_init_actor(model, log_std_init: float = -3.0) -> None:
    """The residual start: the actor mean's last layer zero (the deterministic action is 0,
    the baseline); for SAC, TQC and CrossQ the log-std head's kernel zero and its bias
    ``log_std_init``; TD3's target actor a copy. CrossQ's BatchRenorm layers sit before the
    mean's layer, so a zero layer gives 0 whatever their statistics."""
    state = model.policy.actor_state
    params = jax.tree_util.tree_map(lambda x: x, state.params)  # a copy, as plain nested dicts
    params = _unfreeze(params)
    layers = _layers(params)
    names = _dense_names(layers)
    if isinstance(model, SQUASHED_GAUSSIAN):
        mean, log_std = names[-2], names[-1]
        layers[log_std] = {"kernel": jnp.zeros_like(layers[log_std]["kernel"]),
                           "bias": jnp.full_like(layers[log_std]["bias"], log_std_init)}  # fmt: skip
    else:
        mean = names[-1]
    layers[mean] = {k: jnp.zeros_like(v) for k, v in layers[mean].items()}
    state = state.replace(params=params)
    if isinstance(model, TD3):
        state = state.replace(target_params=jax.tree_util.tree_map(lambda x: x, params))
    model.policy.actor_state = state


def _layers(params: dict) -> dict:
    """The actor's layers by name: SAC/TQC/TD3 keep them under ``params``, CrossQ's
    ``BatchNormTrainState`` directly (its ``batch_stats`` apart)."""
    return params.get("params", params)


def _unfreeze(tree):
    if hasattr(tree, "unfreeze"):
        return tree.unfreeze()
    if isinstance(tree, dict):
        return {k: _unfreeze(v) for k, v in tree.items()}
    return tree


def is_jax_model(model) -> bool:
    return isinstance(model, tuple(ALGO_CLASSES.values()))


def policy_from_model(model, obs_rms=None, obs_epsilon: float = 1e-8, obs_clip: float = 10.0,
                      metadata: dict | None = None) -> NumpyPolicy:  # fmt: skip
    """A :class:`NumpyPolicy` equal to ``model.predict(obs, deterministic=True)`` of an SBX model.

    Flax's ``Dense`` kernel is (in, out): the export's weight is its transpose. SAC/TQC/CrossQ:
    the hidden layers and the mean (the log-std head is not needed for the deterministic
    action, ``tanh(mean)``); TD3: every layer, ``tanh`` of the last. CrossQ's BatchRenorm
    layers (eval mode: the running statistics, ``(x - mean) / sqrt(var + eps) * scale + bias``;
    one on the observation, one after each hidden activation) are folded into the dense layer
    after them, in float64.
    """
    state = model.policy.actor_state
    layers = _layers(_unfreeze(state.params))
    stats = _unfreeze(getattr(state, "batch_stats", None) or {})
    dense = _dense_names(layers)
    if isinstance(model, SQUASHED_GAUSSIAN):
        dense = dense[:-1]  # drop the log-std head
    renorms = sorted(
        (k for k in layers if k.startswith("BatchRenorm_")), key=lambda k: int(k.split("_")[1])
    )
    use_bn = isinstance(model, CrossQ) and bool(getattr(model.policy, "batch_norm_actor", True))
    if use_bn and len(renorms) != len(dense):
        raise ValueError(
            f"unexpected CrossQ actor: {len(renorms)} BatchRenorm layers for {len(dense)} dense layers"
        )
    weights, biases = [], []
    for i, name in enumerate(dense):
        w = np.asarray(layers[name]["kernel"], dtype=np.float64).T
        b = np.asarray(layers[name]["bias"], dtype=np.float64)
        if use_bn:  # W (a x + c) + b with the BatchRenorm before this layer
            bn, st = layers[renorms[i]], stats[renorms[i]]
            a = np.asarray(bn["scale"], np.float64) / np.sqrt(
                np.asarray(st["var"], np.float64) + _BATCH_RENORM_EPSILON
            )
            c = np.asarray(bn["bias"], np.float64) - np.asarray(st["mean"], np.float64) * a
            w, b = w * a[None, :], w @ c + b
        weights.append(w.astype(np.float32))
        biases.append(b.astype(np.float32))
    activation = _ACTIVATIONS.get(getattr(model.policy.activation_fn, "__name__", None))
    if activation is None:
        raise ValueError(f"cannot export the activation {model.policy.activation_fn!r}")
    return NumpyPolicy(
        weights=weights, biases=biases, activation=activation, output="tanh", metadata=dict(metadata or {}),
        obs_mean=None if obs_rms is None else np.array(obs_rms.mean), obs_var=None if obs_rms is None else np.array(obs_rms.var),
        obs_epsilon=obs_epsilon, obs_clip=obs_clip,
    )  # fmt: skip


# --- SBX -> SB3 (torch), for fine-tuning on the arm ----------------------------------------------
_TORCH_ACTIVATIONS = {"relu": "ReLU", "tanh": "Tanh"}


def torch_model_from(model, sb3_kwargs: dict):
    """The SB3 SAC / sb3-contrib TQC model (torch, CPU) that equals the SBX SAC/TQC ``model``.

    ``sb3_kwargs`` are the run's SB3 constructor arguments (its hyperparameter block, torch
    convention: what :func:`build_model` translated). The layouts (flax ``Dense`` kernels are
    (in, out), torch ``Linear`` weights (out, in): every kernel is transposed):

    * actor: SBX ``Dense_0..Dense_{h-1}``, the mean ``Dense_h``, the log-std head
      ``Dense_{h+1}`` (both clipped to [-20, 2] as SB3's) -> ``latent_pi``'s ``Linear``s,
      ``mu``, ``log_std``;
    * SAC critics: SBX's ``VmapContinuousCritic_0`` holds the ``n_critics`` critics stacked on
      a leading axis -> ``critic.q_networks[i]``; its ``target_params`` -> ``critic_target``;
    * TQC critics: SBX's ``qf1_state``/``qf2_state`` (two critics, whatever ``n_critics``
      says) -> ``critic.q_networks[0]``/``[1]`` (a TQC run with ``n_critics`` other than 2
      is refused), targets likewise;
    * the entropy coefficient: SBX's ``log_ent_coef`` -> ``log_ent_coef`` (or both constant);
    * each Adam state (optax's ``count``, ``mu``, ``nu`` -> torch's ``step``, ``exp_avg``,
      ``exp_avg_sq``: the same update rule when ``b1``, ``b2``, ``eps`` agree, checked here,
      and ``eps_root`` is 0), and the step counters.

    Raises ``ValueError`` for a model this mapping does not cover (CrossQ, TD3, another
    activation, different Adam constants).
    """
    import torch

    from .training import ALGO_CLASSES as TORCH_CLASSES

    if isinstance(model, SAC):
        algo = "sac"
    elif isinstance(model, TQC):
        algo = "tqc"
    else:
        raise ValueError(
            f"only SBX SAC and TQC models convert to SB3 (fine-tuning), not {type(model).__name__}"
        )
    policy = model.policy
    if getattr(policy, "use_sde", False):
        raise ValueError("gSDE actors do not convert to SB3")
    activation = _ACTIVATIONS.get(getattr(policy.activation_fn, "__name__", None))
    if activation not in _TORCH_ACTIVATIONS:
        raise ValueError(f"only ReLU or tanh networks convert to SB3, not {policy.activation_fn!r}")
    kwargs = dict(sb3_kwargs)
    policy_name = kwargs.pop("policy", "MlpPolicy")
    policy_kwargs = dict(kwargs.pop("policy_kwargs", None) or {})
    if algo == "tqc" and int(policy_kwargs.get("n_critics", 2)) != 2:
        raise ValueError(
            f"SBX's TQC trains 2 critics, this run asked for n_critics={policy_kwargs['n_critics']}: "
            "it does not convert to sb3-contrib's TQC"
        )
    policy_kwargs["net_arch"] = {"pi": list(policy.net_arch_pi), "qf": list(policy.net_arch_qf)}
    policy_kwargs["activation_fn"] = getattr(torch.nn, _TORCH_ACTIVATIONS[activation])
    out = TORCH_CLASSES[algo](policy_name, None, device="cpu", policy_kwargs=policy_kwargs,
                              _init_setup_model=False, **kwargs)  # fmt: skip
    out.observation_space, out.action_space = model.observation_space, model.action_space
    out.n_envs = int(model.n_envs)
    out._setup_model()
    out.num_timesteps, out._n_updates = int(model.num_timesteps), int(model._n_updates)
    out._current_progress_remaining = float(model._current_progress_remaining)

    torch_policy = out.policy
    actor = torch_policy.actor
    layers = _layers(_unfreeze(policy.actor_state.params))
    names = _dense_names(layers)
    linears = [m for m in actor.latent_pi if isinstance(m, torch.nn.Linear)] + [
        actor.mu,
        actor.log_std,
    ]
    if len(linears) != len(names):
        raise ValueError(f"SBX actor of {len(names)} dense layers, SB3's has {len(linears)}")
    _copy_adam(policy.actor_state.opt_state, actor.optimizer,
               [(linear, layers[n], "params", n) for linear, n in zip(linears, names)])  # fmt: skip

    critic, target = torch_policy.critic, torch_policy.critic_target
    if algo == "sac":
        stacked = _unfreeze(policy.qf_state.params)["params"]["VmapContinuousCritic_0"]
        stacked_target = _unfreeze(policy.qf_state.target_params)["params"][
            "VmapContinuousCritic_0"
        ]
        critic_names = _dense_names(stacked)
        n_critics = next(iter(stacked.values()))["kernel"].shape[0]
        if n_critics != len(critic.q_networks):
            raise ValueError(f"SBX has {n_critics} critics, SB3's model {len(critic.q_networks)}")
        pairs, target_pairs = [], []
        for i in range(n_critics):
            mods = [m for m in critic.q_networks[i] if isinstance(m, torch.nn.Linear)]
            target_mods = [m for m in target.q_networks[i] if isinstance(m, torch.nn.Linear)]
            for mod, target_mod, n in zip(mods, target_mods, critic_names, strict=True):
                pairs.append((mod, {k: v[i] for k, v in stacked[n].items()}, "stacked", (n, i)))
                target_pairs.append((target_mod, {k: v[i] for k, v in stacked_target[n].items()}))
        _copy_adam(policy.qf_state.opt_state, critic.optimizer, pairs)
    else:
        target_pairs = []
        states = (policy.qf1_state, policy.qf2_state)
        for i, state in enumerate(states):
            params = _unfreeze(state.params)["params"]
            target_params = _unfreeze(state.target_params)["params"]
            critic_names = _dense_names(params)
            mods = [m for m in critic.q_networks[i] if isinstance(m, torch.nn.Linear)]
            target_mods = [m for m in target.q_networks[i] if isinstance(m, torch.nn.Linear)]
            pairs = [(m, params[n], "params", n) for m, n in zip(mods, critic_names, strict=True)]
            _copy_adam(state.opt_state, critic.optimizer, pairs)
            target_pairs += [(m, target_params[n]) for m, n in zip(target_mods, critic_names, strict=True)]  # fmt: skip
    with torch.no_grad():
        for mod, layer in target_pairs:
            _copy_dense(mod, layer)

    learned = type(model.ent_coef).__name__ == "EntropyCoef"
    if learned != (out.ent_coef_optimizer is not None):
        raise ValueError(
            "the entropy coefficient is learned in one model and constant in the other"
        )
    if learned:
        with torch.no_grad():
            out.log_ent_coef.fill_(float(model.ent_coef_state.params["log_ent_coef"]))
        adam = _adam_state(model.ent_coef_state.opt_state)
        if int(adam.count) > 0:
            out.ent_coef_optimizer.state[out.log_ent_coef] = {
                "step": torch.tensor(float(adam.count), dtype=torch.float32),
                "exp_avg": _tensor(adam.mu["log_ent_coef"]).reshape(out.log_ent_coef.shape),
                "exp_avg_sq": _tensor(adam.nu["log_ent_coef"]).reshape(out.log_ent_coef.shape),
            }
    if float(np.asarray(out.target_entropy)) != float(np.asarray(model.target_entropy)):
        raise ValueError(
            f"target entropy {model.target_entropy} in SBX, {out.target_entropy} in SB3"
        )
    return out


def _tensor(x):
    """A float32 torch tensor of its own (a C-ordered copy: torch's fused Adam reads its state
    tensors' memory in order, and a view of JAX's read-only buffer must not be written)."""
    import torch

    return torch.from_numpy(np.array(x, dtype=np.float32, order="C", copy=True))


def _copy_dense(linear, layer: dict) -> None:
    """flax Dense ``{"kernel": (in, out), "bias": (out,)}`` -> torch Linear (weight (out, in))."""
    kernel = np.asarray(layer["kernel"], dtype=np.float32)
    if tuple(linear.weight.shape) != kernel.T.shape:
        raise ValueError(
            f"a dense layer of kernel {kernel.shape} for a Linear of weight {tuple(linear.weight.shape)}"
        )
    linear.weight.copy_(_tensor(kernel.T))
    linear.bias.copy_(_tensor(layer["bias"]))


def _adam_state(opt_state):
    """optax's ``ScaleByAdamState`` inside an (``inject_hyperparams``) Adam state."""
    inner = getattr(opt_state, "inner_state", opt_state)
    adam = inner[0]
    if not all(hasattr(adam, k) for k in ("count", "mu", "nu")):
        raise ValueError(f"not an optax Adam state: {type(adam).__name__}")
    return adam


def _copy_adam(opt_state, optimizer, pairs) -> None:
    """Copy each (torch Linear, flax layer, where, name) pair's weights, and the Adam moments
    of that layer (``where``: "params" -> ``mu["params"][name]``; "stacked" ->
    ``mu["params"]["VmapContinuousCritic_0"][name][i]``) into ``optimizer``'s state."""
    import torch

    adam = _adam_state(opt_state)
    hyper = getattr(opt_state, "hyperparams", {})
    group = optimizer.param_groups[0]
    for ours, theirs in ((("b1", "b2"), group["betas"]), (("eps",), (group["eps"],))):
        for key, value in zip(ours, theirs):
            if key in hyper and not np.isclose(float(hyper[key]), float(value), rtol=1e-6, atol=0):
                raise ValueError(f"Adam's {key} is {float(hyper[key])} in SBX, {value} in SB3")
    if "eps_root" in hyper and float(hyper["eps_root"]) != 0.0:
        raise ValueError("optax's eps_root is not 0: torch's Adam has no such term")
    count = int(adam.count)
    mu, nu = _unfreeze(adam.mu)["params"], _unfreeze(adam.nu)["params"]
    with torch.no_grad():
        for linear, layer, where, name in pairs:
            _copy_dense(linear, layer)
            if count == 0:
                continue
            if where == "stacked":
                n, i = name
                m = {k: v[i] for k, v in mu["VmapContinuousCritic_0"][n].items()}
                v = {k: x[i] for k, x in nu["VmapContinuousCritic_0"][n].items()}
            else:
                m, v = mu[name], nu[name]
            for param, key in ((linear.weight, "kernel"), (linear.bias, "bias")):
                transpose = key == "kernel"
                optimizer.state[param] = {
                    "step": torch.tensor(float(count), dtype=torch.float32),
                    "exp_avg": _tensor(np.asarray(m[key]).T if transpose else m[key]),
                    "exp_avg_sq": _tensor(np.asarray(v[key]).T if transpose else v[key]),
                }
