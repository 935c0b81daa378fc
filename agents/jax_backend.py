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

XLA runs one intra-op thread per process here (``XLA_FLAGS`` set before JAX is first
imported, unless already set), so two runs share the 2 cores as the torch runs do
(``torch_threads: 1``).

Fine-tuning on the arm (``dahl-gym finetune``) runs the torch backend's SAC/TQC models:
a run of this backend is refused there with a message that says so.
"""

from __future__ import annotations

import os

os.environ.setdefault(
    "XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
)

from dahl_gym.extras import needs

with needs("the JAX backend (backend: jax) needs sbx-rl", "jax"):
    import jax
    import jax.numpy as jnp
    import numpy as np
    from sbx import SAC, TD3, TQC, CrossQ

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
    if action_noise is not None:
        kwargs["action_noise"] = action_noise
    model = cls(policy, venv, seed=seed, verbose=0, tensorboard_log=tensorboard_log, **kwargs)
    if training.get("zero_init_actor", True):
        zero_init_actor(
            model, float((sb3_kwargs.get("policy_kwargs") or {}).get("log_std_init", -3.0))
        )
    return model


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
