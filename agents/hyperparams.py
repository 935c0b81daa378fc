"""Hyperparameters per algorithm: ``agents/hyperparams/<algo>.yml`` (rl-zoo3 style).

Each file holds one block per env id. Entries are SB3 constructor arguments, except the
dahl-gym keys in :data:`TRAINING_KEYS` (env batch, reward scaling, evaluation cadence,
...) and :data:`ENV_KEYS` (arguments of the residual env). ``--hp key=value`` overrides
an entry; the value is parsed as YAML (``3e-4``, ``[64,64]``, ``true``) and a dotted key
reaches into a mapping (``policy_kwargs.net_arch=[64,64]``).
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

from dahl_gym import defaults
from dahl_gym.yamlio import YamlError, load_yaml

HYPERPARAMS_DIR = Path(__file__).with_name("hyperparams")
#: SB3 (sac, td3, ppo) and sb3-contrib (tqc, crossq) algorithms, each with a file here.
ALGOS = ("sac", "td3", "ppo", "tqc", "crossq")
ENV_ID = "DahlArmResidual-v0"

#: dahl-gym keys that are not SB3 arguments.
TRAINING_KEYS = {
    "n_envs": "rows of the batched training env",
    "n_timesteps": "default total env steps (--steps)",
    "reward_scale": "factor on the env reward seen by the learner",
    "normalize": "VecNormalize of the observation (exported with the policy)",
    "zero_init_actor": "zero the last layer of the actor mean (fresh policy = baseline)",
    "eval_freq": "env steps between evaluations",
    "eval_episodes": "evaluation episodes (held-out family trajectories, fixed seeds)",
    "checkpoint_freq": "env steps between checkpoints",
    "torch_threads": "torch.set_num_threads",
    "backend": "torch (SB3, sb3-contrib) or jax (SBX, extra jax: SAC, TQC, TD3, CrossQ; agents/jax_backend.py)",
    "fast_learner": "skip work in the gradient step that does not change the update (agents.training.fast_learner; the jax backend: agents.jax_backend.fast_learner_kwargs)",
    "noise_type": "TD3 exploration noise: normal or none",
    "noise_std": "TD3 exploration noise std (fraction of the residual bound)",
}
#: Arguments of the residual env settable from the hyperparameters.
ENV_KEYS = (
    "residual_scale",
    "action_period",
    "torque_penalty",
    "termination_penalty",
    "duration",
    "observe_disturbance",
    "residual_gate",
    "preview",
    "observe_previous_action",
    "compensate_disturbance",
    "residual_ramp",
    "action_rate_penalty",
    "observer_bandwidth",
    "filter_bandwidth",
    "compensation_period",
    "velocity_lag",
)
#: Entries a file may leave out: the project's defaults (:mod:`dahl_gym.defaults`, where the
#: ``+dob`` reference takes its bound from too), so the residual bound is written once.
DEFAULTS = {"residual_scale": defaults.RESIDUAL_SCALE, "action_period": defaults.ACTION_PERIOD}


class HyperparameterError(ValueError):
    """A bad hyperparameter file or override."""


def load_hyperparams(
    algo: str, overrides: list[str] | dict[str, Any] | None = None, path: str | Path | None = None
) -> dict:
    """The hyperparameters of ``algo`` for the residual env, with ``overrides`` applied.

    Entries of :data:`DEFAULTS` the file does not set take the project's defaults.
    overrides: ``["key=value", ...]`` (CLI form) or a ``{key: value}`` mapping.
    path: another YAML file (default ``agents/hyperparams/<algo>.yml``).
    """
    if algo not in ALGOS:
        raise HyperparameterError(f"unknown algorithm {algo!r}; valid: {', '.join(ALGOS)}")
    path = Path(path) if path is not None else HYPERPARAMS_DIR / f"{algo}.yml"
    try:
        data = load_yaml(path)
    except YamlError as exc:
        raise HyperparameterError(str(exc)) from None
    if not isinstance(data, dict) or not isinstance(data.get(ENV_ID), dict):
        raise HyperparameterError(f"{path}: expected a mapping with a {ENV_ID!r} block")
    hp = {**DEFAULTS, **copy.deepcopy(data[ENV_ID])}
    for key, value in parse_overrides(overrides).items():
        set_dotted(hp, key, value)
    return hp


def parse_overrides(overrides: list[str] | dict[str, Any] | None) -> dict[str, Any]:
    """``["a=1", "policy_kwargs.net_arch=[64,64]"]`` -> ``{"a": 1, ...}`` (YAML values)."""
    if overrides is None:
        return {}
    if isinstance(overrides, dict):
        return dict(overrides)
    out = {}
    for item in overrides:
        key, sep, text = str(item).partition("=")
        key = key.strip()
        if not sep or not key:
            raise HyperparameterError(f"--hp expects key=value, got {item!r}")
        try:
            value = load_yaml(text) if text.strip() else None  # 1e-3 is a float, as in the files
        except YamlError as exc:
            raise HyperparameterError(f"--hp {key}: cannot parse {text!r} ({exc})") from None
        out[key] = value
    return out


def set_dotted(hp: dict, key: str, value: Any) -> None:
    parts = key.split(".")
    node = hp
    for part in parts[:-1]:
        child = node.get(part)
        if child is None:
            child = node[part] = {}
        if not isinstance(child, dict):
            raise HyperparameterError(f"--hp {key}: {part!r} is not a mapping")
        node = child
    node[parts[-1]] = value


def split_hyperparams(hp: dict) -> tuple[dict, dict, dict]:
    """(SB3 kwargs, dahl-gym training settings, env kwargs) of a hyperparameter block."""
    sb3, training, env = {}, {}, {}
    for key, value in hp.items():
        if key in TRAINING_KEYS:
            training[key] = value
        elif key in ENV_KEYS:
            env[key] = value
        else:
            sb3[key] = value
    return sb3, training, env
