"""Training residual policies with stable-baselines3 (extra ``rl``: torch + SB3 + sb3-contrib).

:func:`train` is ``dahl-gym train``: SAC (default), TD3, PPO, or sb3-contrib's TQC and
CrossQ on ``DahlArmResidual-v0`` over a baseline and a training scenario or a mixture
of rows (``randomized`` draws with the ``family-heldout`` references by default, so
neither the paper trajectory nor a test rig such as ``lab`` is seen), with

* the residual start: the last layer of the actor mean zero-initialised (a fresh
  deterministic policy *is* the baseline), low initial log-std (SAC, TQC, CrossQ, PPO) or small
  action noise (TD3), the bounded residual of the env, VecNormalize where asked (PPO);
* the hyperparameter files' env defaults: the disturbance observer's estimate in the
  observation (``observe_disturbance``) and the mismatch gate (``residual_gate``);
* SB3's progress bar (the env steps; with a wall-clock budget, the budget's time instead),
  TensorBoard logs (if ``tensorboard`` is installed), periodic evaluation by L2_T on the
  validation set (``eval_scenario``, default ``randomized`` rigs with fixed seeds on
  held-out family references, :data:`VALIDATION_SCENARIO`; best model kept; the reward is
  not the metric) and, with ``report_scenarios`` (test rigs such as ``lab``), a score of
  each on the paper trajectory for the learning curves that no choice reads, SB3's
  ``CheckpointCallback`` (model, replay buffer, VecNormalize; the newest two kept),
  ``resume`` from a checkpoint continuing the step count and the wall clock, a wall-clock
  budget (a total over all sessions of the run: a 15-min budget split by an interrupt still
  totals 15 min), a final summary line; Ctrl-C (or :func:`set_stop_event`'s event, which a
  sweep sets) saves a checkpoint first and marks the run interrupted, so it can be resumed;
* the replay buffer (about 49 MB a run) kept only while the run can be resumed: a run that
  finishes normally (steps or budget reached, not interrupted) deletes its checkpoints'
  replay-buffer pickles (the model zips stay) unless ``keep_buffer`` (``--keep-buffer``).

Run folder (``--out``)::

    config.json           what was run (algo, baseline, scenarios, seed, hyperparameters, versions)
    evaluations.json      [{steps, time_s, l2t, l2t_rows, ratio, overhead_s, report}] of every evaluation: l2t on
                          the validation rows (the first: the fresh policy = baseline; it also holds dob_l2t, the
                          pd-dahl+dob level on the same rows, and report_dob, its level on each report scenario);
                          report: {scenario: L2_T on the paper trajectory}, test numbers never used for model
                          selection; overhead_s: wall clock spent on both so far (not charged to the budget);
                          train_s: time_s less the overhead before it (the x axis of `dahl-gym curves`)
    best_model.zip        the best evaluation's model (+ best_vecnormalize.pkl)
    final_model.zip       the model at the end (+ final_vecnormalize.pkl)
    checkpoints/          ckpt_<steps>_steps.zip, ckpt_replay_buffer_<steps>_steps.pkl, ckpt_vecnormalize_<steps>_steps.pkl
                          (SB3's CheckpointCallback names; the replay buffers deleted once the run has
                          finished, unless keep_buffer), latest.json (the newest complete one, its steps
                          and the run's wall-clock seconds up to it over all sessions)
    summary.json          steps, wall time (this session, and over all sessions), agent steps/s, env
                          share of wall time, best and baseline L2_T on the validation set (the eval
                          scenario's held-out family trajectories, not the paper trajectory of the
                          tables), interrupted (true: resume it; a sweep does)
    tb/                   TensorBoard event files
"""

from __future__ import annotations

import json
import math
import platform
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dahl_gym.extras import needs

with needs("training needs torch, stable-baselines3 and sb3-contrib", "rl"):
    import torch
    from sb3_contrib import TQC, CrossQ
    from sb3_contrib.common.torch_layers import BatchRenorm
    from stable_baselines3 import PPO, SAC, TD3
    from stable_baselines3.common.callbacks import (
        BaseCallback,
        CallbackList,
        CheckpointCallback,
        ProgressBarCallback,
    )
    from stable_baselines3.common.noise import NormalActionNoise
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
    from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper, VecNormalize

from dahl_gym import defaults

from .controller import observer_settings
from .hyperparams import ALGOS, ENV_ID, ENV_KEYS, load_hyperparams, split_hyperparams
from .policy_io import NumpyPolicy
from .vec_env import DahlArmVecEnv, MixedVecEnv, parse_mixture

ALGO_CLASSES = {"sac": SAC, "td3": TD3, "ppo": PPO, "tqc": TQC, "crossq": CrossQ}
#: Algorithms whose actor is SAC's squashed Gaussian (``latent_pi``, ``mu``, ``log_std``).
SQUASHED_GAUSSIAN = (SAC, TQC, CrossQ)
EVAL_SEED = (
    defaults.VALIDATION_SEED
)  # 1_000_003: seeds of the evaluation rows during training (never a training seed)
EVAL_REFERENCE = "family-heldout"  # model selection never sees the paper trajectory either


def eval_reference_for(reference: str) -> str:
    """The validation set's references for a run trained on ``reference``: its own family
    held out (``sines-heldout`` for ``sines``), :data:`EVAL_REFERENCE` otherwise (``paper``,
    ``family``): never the paper trajectory."""
    from dahl_gym.envs.references import HELDOUT_REFERENCES

    held = reference if reference.endswith("-heldout") else f"{reference}-heldout"
    return held if held in HELDOUT_REFERENCES else EVAL_REFERENCE


#: The validation set (every model-selection choice is made on it): ``eval_episodes`` rows of
#: the ``randomized`` ranges, row i seeded ``EVAL_SEED + i``, each on a family-heldout
#: reference (sines-heldout for a run trained on the sines: :func:`eval_reference_for`)
#: drawn from that row's generator. Its rigs and references are draws of their own
#: generator streams: training rows are seeded ``seed + i`` (SB3's convention, small seeds),
#: ``dahl-gym evaluate``'s test samples use ``default_rng(EVAL_SEED_BASE + i)`` (20000 + i)
#: directly as the rig's generator, and an env row's rig generator is
#: ``default_rng(s)`` with ``s`` a 63-bit draw of the row's stream (tested disjoint:
#: tests/test_protocol.py). The test rigs (``lab``, ``paper``, ``lab-sensing``, rig files,
#: randomized draws of ``evaluate``) are only ever scored as ``report_scenarios``, never selected on.
VALIDATION_SCENARIO = "randomized"
REPORT_SEED = (
    20_000  # the report rows' seed (agents.evaluation.EVAL_SEED_BASE: evaluate's first test sample)
)
REPORT_DURATION = (
    10.0  # s: the report scenarios run the whole paper trajectory, as `dahl-gym evaluate`
)


_STOP_EVENT = None  # an Event (threading or multiprocessing) that asks running Trainers to stop


def set_stop_event(event) -> None:
    """Trainers in this process stop (checkpoint saved, run marked interrupted) once
    ``event.is_set()``; None: only Ctrl-C stops them. A sweep sets one per worker."""
    global _STOP_EVENT
    _STOP_EVENT = event


def stop_requested() -> bool:
    return _STOP_EVENT is not None and _STOP_EVENT.is_set()


def tensorboard_available() -> bool:
    try:
        import tensorboard  # noqa: F401
    except ImportError:
        return False
    return True


def versions() -> dict[str, str]:
    import gymnasium
    import stable_baselines3

    from dahl_gym import __version__ as dahl_version

    return {
        "dahl_gym": dahl_version,
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "numpy": np.__version__,
        "gymnasium": gymnasium.__version__,
        "python": platform.python_version(),
    }


def _jax_versions(training: dict) -> dict[str, str]:
    """jax's and sbx-rl's versions for a run of the JAX backend (nothing for torch's)."""
    if backend_of(training) != "jax":
        return {}
    from importlib.metadata import version

    return {"jax": version("jax"), "flax": version("flax"), "sbx_rl": version("sbx-rl")}


# --- env ---------------------------------------------------------------------------------
class TimedVecEnv(VecEnvWrapper):
    """Scales the reward by ``reward_scale`` and times the env (``env_seconds``)."""

    def __init__(self, venv: VecEnv, reward_scale: float = 1.0) -> None:
        super().__init__(venv)
        self.reward_scale = float(reward_scale)
        self.env_seconds = 0.0

    def reset(self):
        t = time.perf_counter()
        obs = self.venv.reset()
        self.env_seconds += time.perf_counter() - t
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self.venv.step_async(actions)

    def step_wait(self):
        t = time.perf_counter()
        obs, rewards, dones, infos = self.venv.step_wait()
        self.env_seconds += time.perf_counter() - t
        return obs, rewards * np.float32(self.reward_scale), dones, infos


def make_venv(
    baseline: str,
    scenario,
    reference: str,
    n_envs: int,
    env_kwargs: dict,
    baseline_kwargs: dict | None = None,
):
    """The training (or evaluation) VecEnv: ``n_envs`` rows of the residual env on ``scenario``.

    ``scenario`` may be a mixture ``"lab:3,paper:1"`` (:func:`agents.vec_env.parse_mixture`):
    then the rows are split between the scenarios (a :class:`MixedVecEnv`).
    """
    parts = (
        parse_mixture(scenario, int(n_envs))
        if isinstance(scenario, str) and "," in scenario
        else [(scenario, int(n_envs))]
    )
    venvs = [
        DahlArmVecEnv(
            ENV_ID,
            num_envs=rows,
            scenario=name,
            baseline=baseline,
            baseline_kwargs=baseline_kwargs or {},
            reference=reference,
            **env_kwargs,
        )  # fmt: skip
        for name, rows in parts
    ]
    return venvs[0] if len(venvs) == 1 else MixedVecEnv(venvs)


def find_timed(venv) -> TimedVecEnv | None:
    while venv is not None:
        if isinstance(venv, TimedVecEnv):
            return venv
        venv = getattr(venv, "venv", None)
    return None


# --- the residual start ------------------------------------------------------------------
def zero_init_actor(model) -> None:
    """Zero the last layer of the actor's mean: the deterministic action is 0 (= baseline).

    SAC, TQC and CrossQ (without gSDE) have a state-dependent log-std head, which SB3 does
    not initialise from ``log_std_init``; here its weights are zeroed and its bias set to
    ``log_std_init``, so the initial exploration is small too (std ~ e^-3 of the residual
    bound). CrossQ's BatchRenorm layers sit before the mean's last layer, so a zero last
    layer gives 0 whatever their statistics.
    """
    policy = model.policy
    with torch.no_grad():
        if isinstance(model, SQUASHED_GAUSSIAN):
            layers = [policy.actor.mu]
            if not policy.actor.use_sde:
                policy.actor.log_std.weight.zero_()
                policy.actor.log_std.bias.fill_(float(policy.actor.log_std_init))
        elif isinstance(model, TD3):
            layers = [[m for m in policy.actor.mu if isinstance(m, torch.nn.Linear)][-1]]
        else:
            layers = [policy.action_net]
        for layer in layers:
            layer.weight.zero_()
            layer.bias.zero_()
        if isinstance(model, TD3):
            policy.actor_target.load_state_dict(policy.actor.state_dict())


BACKENDS = ("torch", "jax")


def backend_of(training: dict) -> str:
    """The training block's ``backend`` (``torch``: SB3/sb3-contrib; ``jax``: SBX, :mod:`agents.jax_backend`)."""
    backend = str(training.get("backend") or "torch")
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    return backend


def model_class(algo: str, training: dict):
    """The model class of ``algo`` on the block's backend (the JAX one imported only if asked)."""
    if backend_of(training) == "jax":
        from .jax_backend import model_class as jax_class

        return jax_class(algo)
    return ALGO_CLASSES[algo]


def is_jax_model(model) -> bool:
    """An SBX model (the JAX backend), told apart without importing JAX."""
    return type(model).__module__.split(".")[0] == "sbx"


def build_model(
    algo: str,
    venv: VecEnv,
    sb3_kwargs: dict,
    training: dict,
    seed: int,
    tensorboard_log: str | None,
):
    kwargs = dict(sb3_kwargs)
    if algo == "td3":
        noise = training.get("noise_type", "normal")
        std = float(training.get("noise_std", 0.05))
        if noise == "normal" and std > 0:
            kwargs["action_noise"] = NormalActionNoise(mean=np.zeros(2), sigma=std * np.ones(2))
        elif noise not in ("normal", "none", None):
            raise ValueError(f"noise_type must be 'normal' or 'none', got {noise!r}")
    if backend_of(training) == "jax":
        from . import jax_backend

        noise = kwargs.pop("action_noise", None)
        return jax_backend.build_model(
            algo, venv, kwargs, training, seed, tensorboard_log, action_noise=noise
        )
    cls = ALGO_CLASSES[algo]
    policy = kwargs.pop("policy", "MlpPolicy")
    model = cls(
        policy, venv, seed=seed, verbose=0, tensorboard_log=tensorboard_log, device="cpu", **kwargs
    )
    if training.get("zero_init_actor", True):
        zero_init_actor(model)
    if training.get("fast_learner", False):
        fast_learner(model)
    return model


# --- a faster learner, same updates ----------------------------------------------------------
_MODE_DEPENDENT = (
    torch.nn.modules.batchnorm._BatchNorm,
    torch.nn.modules.dropout._DropoutNd,
    BatchRenorm,
)


def fast_learner(model) -> None:
    """Cut work from SB3's gradient step that does not change the update (``fast_learner: true``).

    * The actor's loss runs the critic on the actor's actions: SB3 back-propagates into
      the critic's weights too, gradients that its next critic step discards (each critic
      step starts with ``zero_grad``). Here the critic's own parameters do not require
      grad during that forward pass (told apart by actions that require grad; the target
      critics and the critic's loss run on stored actions), so the backward pass computes
      only what the actor's update needs: the same updates, bit for bit
      (tests/test_agents.py), about 10 % less time per gradient step.
    * ``set_training_mode`` walks every module twice per gradient step and once per
      action; a policy with no mode-dependent module (batch norm, dropout; CrossQ has
      them) computes the same either way, so its walk is skipped.

    Applied again after loading (resume): the patches are not saved with the model.
    """
    policy = model.policy
    critic = getattr(policy, "critic", None)
    if critic is not None and hasattr(policy, "actor"):
        shared = {id(p) for p in policy.actor.parameters()}
        own = [p for p in critic.parameters() if id(p) not in shared]
        for name in ("forward", "q1_forward"):  # q1_forward: TD3's actor loss
            if hasattr(critic, name):
                setattr(critic, name, _frozen_when_differentiated(getattr(critic, name), own))
    if not any(isinstance(m, _MODE_DEPENDENT) for m in policy.modules()):

        def set_training_mode(mode: bool) -> None:
            policy.training = (
                mode  # the flag SB3's own version sets last; the modules' flags are never read
            )

        policy.set_training_mode = set_training_mode


def _frozen_when_differentiated(method, params):
    def call(obs, actions):
        if not (torch.is_grad_enabled() and actions.requires_grad):
            return method(obs, actions)
        for p in params:
            p.requires_grad_(False)
        try:
            return method(obs, actions)
        finally:
            for p in params:
                p.requires_grad_(True)

    return call


# --- export: SB3 actor -> plain arrays ---------------------------------------------------------
_ACTIVATION_NAMES = {
    "ReLU": "relu",
    "Tanh": "tanh",
    "ELU": "elu",
    "LeakyReLU": "leaky_relu",
    "SiLU": "silu",
}


def actor_modules(model) -> tuple[list, str]:
    """The modules of the deterministic actor, in order, and its output transform."""
    policy = model.policy
    if isinstance(model, SQUASHED_GAUSSIAN):
        if policy.actor.use_sde:
            raise ValueError("export of gSDE actors is not supported")
        return [*policy.actor.latent_pi, policy.actor.mu], "tanh"
    if isinstance(model, TD3):
        mods = list(policy.actor.mu)
        if type(mods[-1]).__name__ != "Tanh":
            raise ValueError("unexpected TD3 actor (no final Tanh)")
        return mods[:-1], "tanh"
    return [*policy.mlp_extractor.policy_net, policy.action_net], "clip"


def batch_renorm_affine(m) -> tuple[np.ndarray, np.ndarray]:
    """A BatchRenorm layer in eval mode (what ``predict`` runs) as ``x -> a * x + c`` (float64):
    the running statistics' normalisation, then the layer's scale and bias."""
    mean = m.ra_mean.detach().cpu().double().numpy()
    a = 1.0 / np.sqrt(m.ra_var.detach().cpu().double().numpy() + m.eps)
    c = -mean * a
    if m.affine:
        scale, bias = (
            m.scale.detach().cpu().double().numpy(),
            m.bias.detach().cpu().double().numpy(),
        )
        a, c = scale * a, scale * c + bias
    return a, c


def policy_from_model(
    model,
    obs_rms=None,
    obs_epsilon: float = 1e-8,
    obs_clip: float = 10.0,
    metadata: dict | None = None,
) -> NumpyPolicy:
    """A :class:`NumpyPolicy` equal to ``model.predict(obs, deterministic=True)``.

    BatchRenorm layers (CrossQ's actor: one before each dense layer) are affine in eval
    mode and are folded into the dense layer after them (or, directly after one, into
    that one), in float64, so the export stays plain dense layers.
    """
    if is_jax_model(model):
        from . import jax_backend

        return jax_backend.policy_from_model(model, obs_rms, obs_epsilon, obs_clip, metadata)
    mods, output = actor_modules(model)
    weights, biases, acts = [], [], []
    pending = None  # a BatchRenorm's (a, c), waiting for the next dense layer
    after_dense = False
    for m in mods:
        if isinstance(m, torch.nn.Linear):
            w = m.weight.detach().cpu().double().numpy()
            b = m.bias.detach().cpu().double().numpy()
            if pending is not None:  # W (a x + c) + b
                a, c = pending
                w, b, pending = w * a[None, :], w @ c + b, None
            weights.append(w)
            biases.append(b)
            after_dense = True
        elif isinstance(m, BatchRenorm):
            a, c = batch_renorm_affine(m)
            if after_dense:  # a (W x + b) + c
                weights[-1], biases[-1] = a[:, None] * weights[-1], a * biases[-1] + c
            elif pending is not None:
                pending = (a * pending[0], a * pending[1] + c)
            else:
                pending = (a, c)
        elif type(m).__name__ in _ACTIVATION_NAMES:
            after_dense = False
            if type(m).__name__ == "LeakyReLU" and m.negative_slope != 0.01:
                raise ValueError("only LeakyReLU(0.01) is exported")
            acts.append(_ACTIVATION_NAMES[type(m).__name__])
        elif not isinstance(m, torch.nn.Identity):
            raise ValueError(f"cannot export actor module {m!r}")
    if pending is not None:
        raise ValueError("cannot export a BatchRenorm layer with no dense layer after it")
    weights = [w.astype(np.float32) for w in weights]
    biases = [b.astype(np.float32) for b in biases]
    if len(set(acts)) > 1 or len(acts) != len(weights) - 1:
        raise ValueError(
            f"the actor must be dense layers with one activation between them, got {acts}"
        )
    return NumpyPolicy(
        weights=weights, biases=biases, activation=acts[0] if acts else "relu", output=output, metadata=dict(metadata or {}),
        obs_mean=None if obs_rms is None else np.array(obs_rms.mean), obs_var=None if obs_rms is None else np.array(obs_rms.var),
        obs_epsilon=obs_epsilon, obs_clip=obs_clip,
    )  # fmt: skip


def load_run_policy(run_dir: str | Path, which: str = "best") -> NumpyPolicy:
    """The deterministic actor of a training run as a :class:`NumpyPolicy` (for export/evaluate).

    which: ``best`` (best evaluation, the default), ``final``, ``latest`` (newest
    checkpoint) or a path to a model ``.zip`` inside the run.
    """
    run = Path(run_dir)
    config_path = run / "config.json"
    if not config_path.is_file():
        raise FileNotFoundError(f"{run}: not a training run (no config.json)")
    config = json.loads(config_path.read_text())
    zip_path, norm_path = _model_files(run, which)
    model = model_class(config["algo"], config["training"]).load(zip_path, device="cpu")
    obs_rms, eps, clip = None, 1e-8, 10.0
    if config["training"].get("normalize"):
        if norm_path is None or not norm_path.is_file():
            raise FileNotFoundError(
                f"{run}: the run normalises observations but {norm_path} is missing"
            )
        env = {
            k: v for k, v in config["env"].items() if k in ENV_KEYS
        }  # the run's observation size
        vn = VecNormalize.load(
            str(norm_path), make_venv(config["baseline"], "paper", "paper", 1, env)
        )
        obs_rms, eps, clip = vn.obs_rms, vn.epsilon, vn.clip_obs
    meta = {
        "algo": config["algo"],
        "baseline": config["baseline"],
        "baseline_gains": config["baseline_gains"],
        "action_period": config["env"]["action_period"],
        "residual_scale": config["env"]["residual_scale"],
        "torque_limit": config["env"]["torque_limit"],
        "observe_disturbance": bool(config["env"].get("observe_disturbance", False)),
        "residual_gate": float(config["env"].get("residual_gate") or 0.0),
        "preview": [
            int(v) for v in config["env"].get("preview") or []
        ],  # offsets in samples (the env's, normalised)
        "observe_previous_action": bool(config["env"].get("observe_previous_action", False)),
        "compensate_disturbance": bool(config["env"].get("compensate_disturbance", False)),
        "residual_ramp": bool(config["env"].get("residual_ramp", False)),
        "duration": float(config["env"].get("duration") or 10.0),
        **observer_settings(config["env"]),  # only those the run set
        "train_scenario": config["scenario"],
        "eval_scenario": config["eval_scenario"],
        "reference": config["reference"],
        "seed": config["seed"],
        "steps": int(model.num_timesteps),
        "model_file": zip_path.name,
        "versions": versions(),
        "run": str(run),
    }
    return policy_from_model(model, obs_rms, eps, clip, meta)


def _model_files(run: Path, which: str) -> tuple[Path, Path | None]:
    if which == "best":
        return _existing(run / "best_model.zip"), run / "best_vecnormalize.pkl"
    if which == "final":
        return _existing(run / "final_model.zip"), run / "final_vecnormalize.pkl"
    if which == "latest":
        ckpt = latest_checkpoint(run)
        if ckpt is None:
            raise FileNotFoundError(f"{run}: no checkpoint")
        return ckpt, _companion(ckpt, "vecnormalize")
    path = Path(which)
    path = path if path.is_absolute() or path.exists() else run / path
    return _existing(path), _companion(path, "vecnormalize")


def _existing(path: Path) -> Path:
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such model file")
    return path


def _companion(ckpt: Path, kind: str) -> Path:
    """checkpoints/ckpt_<n>_steps.zip -> checkpoints/ckpt_<kind>_<n>_steps.pkl (SB3's
    CheckpointCallback names; kind: ``replay_buffer`` or ``vecnormalize``), or the
    ``<kind>_<n>_steps.pkl`` of runs made before it, if that is what exists."""
    path = ckpt.with_name(ckpt.stem.replace("ckpt_", f"ckpt_{kind}_", 1) + ".pkl")
    before = ckpt.with_name(ckpt.stem.replace("ckpt", kind, 1) + ".pkl")
    return before if not path.is_file() and before.is_file() else path


def _checkpoints(d: Path) -> list[Path]:
    return sorted(d.glob("ckpt_*_steps.zip"), key=lambda p: int(p.stem.split("_")[1]))


def latest_checkpoint(run_or_dir: str | Path) -> Path | None:
    """The newest complete checkpoint (the one ``latest.json`` names, else the newest zip)."""
    d = Path(run_or_dir)
    d = d / "checkpoints" if (d / "checkpoints").is_dir() else d
    latest = d / "latest.json"
    if latest.is_file():  # written after the model, the replay buffer and the VecNormalize
        path = d / json.loads(latest.read_text())["checkpoint"]
        if path.is_file():
            return path
    ckpts = _checkpoints(d)
    return ckpts[-1] if ckpts else None


# --- callbacks ---------------------------------------------------------------------------------
class BudgetProgressBar(ProgressBarCallback):
    """SB3's progress bar over a wall-clock budget: time elapsed of the budget, then the steps.

    ``--budget-min`` usually ends a run long before its step count, so a bar over the
    steps would stop at a few per cent; this one fills with the budget's time
    (``4:05 of 15:00, 12 345 steps``).
    """

    def __init__(self, budget_s: float, start: float) -> None:
        super().__init__()
        self.budget_s, self.start = float(budget_s), start
        self._shown = -1

    def _on_training_start(self) -> None:
        from rich.progress import BarColumn
        from tqdm import TqdmExperimentalWarning
        from tqdm.rich import tqdm

        with warnings.catch_warnings():  # as SB3's own bar: tqdm.rich warns that it is experimental
            warnings.simplefilter("ignore", TqdmExperimentalWarning)
            self.pbar = tqdm(
                total=self.budget_s,
                unit="s",
                progress=("{task.description}", BarColumn(bar_width=None)),
            )
        self._update()

    def _on_step(self) -> bool:
        self._update()
        return True

    def _on_training_end(self) -> None:
        self._update(force=True)  # where it stopped: the budget's end, or the steps' before it
        super()._on_training_end()

    def _update(self, force: bool = False) -> None:
        elapsed = min(time.perf_counter() - self.start, self.budget_s)
        if int(elapsed) == self._shown and not force:  # redraw once a second, not every env step
            return
        self._shown = int(elapsed)
        steps = f"{self.num_timesteps:,}".replace(",", " ")
        self.pbar.set_description_str(
            f"{_clock(elapsed)} of {_clock(self.budget_s)}, {steps} steps", refresh=False
        )
        self.pbar.update(elapsed - self.pbar.n)


def _clock(seconds: float) -> str:
    """``905.2`` -> ``"15:05"`` (``h:mm:ss`` from an hour)."""
    minutes, secs = divmod(int(seconds), 60)
    return (
        f"{minutes // 60}:{minutes % 60:02d}:{secs:02d}"
        if minutes >= 60
        else f"{minutes}:{secs:02d}"
    )


def progress_bar(budget_s: float | None, start: float) -> ProgressBarCallback | None:
    """SB3's progress bar (what ``learn(progress_bar=True)`` adds), or the budget's; None without ``rich``."""
    try:
        return ProgressBarCallback() if budget_s is None else BudgetProgressBar(budget_s, start)
    except ImportError:  # SB3's bar needs tqdm and rich
        return None


class StopCallback(BaseCallback):
    """Stops at the wall-clock budget (s over all sessions: ``elapsed_before`` s before this
    session, which started at ``start``), at ``total`` steps, or when a stop is requested
    (:func:`set_stop_event`; reason ``interrupt``)."""

    def __init__(
        self, total: int, budget_s: float | None, start: float, elapsed_before: float = 0.0
    ) -> None:
        super().__init__()
        self.total, self.budget_s, self.start = total, budget_s, start
        self.elapsed_before = float(elapsed_before)
        self.reason = "steps"

    def _on_step(self) -> bool:
        if stop_requested():
            self.reason = "interrupt"
            return False
        if (
            self.budget_s is not None
            and self.elapsed_before + time.perf_counter() - self.start >= self.budget_s
        ):
            self.reason = "budget"
            return False
        return self.num_timesteps < self.total


class L2TEvalCallback(BaseCallback):
    """Every ``eval_freq`` env steps: L2_T of the deterministic policy on the eval scenario.

    The eval rows run ``eval_episodes`` held-out family trajectories with fixed seeds (the
    paper trajectory stays unseen); the best mean L2_T's model is saved as ``best_model.zip``.
    """

    def __init__(self, trainer: Trainer, eval_freq: int) -> None:
        super().__init__()
        self.trainer, self.eval_freq = trainer, int(eval_freq)
        self.next_eval = 0

    def _on_training_start(self) -> None:
        self.next_eval = (self.num_timesteps // self.eval_freq + 1) * self.eval_freq

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.next_eval:
            self.trainer.evaluate_now(self.model, self.logger)
            self.next_eval += self.eval_freq
        return True


class Checkpoints(CheckpointCallback):
    """SB3's ``CheckpointCallback`` every ``freq`` env steps (model, replay buffer and
    VecNormalize), then ``latest.json`` and pruning to the newest ``keep``; :meth:`save_now`
    saves one outside the schedule (Ctrl-C, the end of a run)."""

    def __init__(
        self, run_dir: Path, freq: int, num_envs: int, keep: int = 2, elapsed=None
    ) -> None:
        # SB3 counts calls; one call steps every row.
        super().__init__(max(int(freq) // int(num_envs), 1), str(run_dir / "checkpoints"), name_prefix="ckpt",
                         save_replay_buffer=True, save_vecnormalize=True)  # fmt: skip
        self.keep = int(keep)
        self.elapsed = (
            elapsed  # () -> the run's wall-clock s over all sessions, recorded in latest.json
        )

    def _on_step(self) -> bool:
        due = self.n_calls % self.save_freq == 0
        super()._on_step()
        if due:
            self._after_save()
        return True

    def save_now(self, model) -> Path:
        """A checkpoint of ``model`` at its current step count; its zip's path."""
        if getattr(self, "model", None) is None:  # learn() never ran (nothing left to train)
            self.init_callback(model)
        self.num_timesteps = model.num_timesteps
        freq, self.save_freq = self.save_freq, 1  # SB3's own save, due now
        try:
            super()._on_step()
        finally:
            self.save_freq = freq
        return self._after_save()

    def _after_save(self) -> Path:
        d = Path(self.save_path)
        path = Path(self._checkpoint_path(extension="zip"))
        latest = {"checkpoint": path.name, "steps": int(self.num_timesteps)}
        if self.elapsed is not None:
            latest["elapsed_s"] = round(float(self.elapsed()), 2)
        (d / "latest.json").write_text(json.dumps(latest) + "\n")
        for old in _checkpoints(d)[: -self.keep]:
            for f in (old, _companion(old, "replay_buffer"), _companion(old, "vecnormalize")):
                f.unlink(missing_ok=True)
        return path

    def delete_replay_buffers(self) -> int:
        """Remove every replay-buffer pickle of the run's checkpoints (a finished run: the
        model zips stay); the number of bytes freed."""
        freed = 0
        for f in Path(self.save_path).glob("*replay_buffer_*_steps.pkl"):
            freed += f.stat().st_size
            f.unlink(missing_ok=True)
        return freed


def checkpoint_elapsed(ckpt: Path) -> float:
    """The run's wall-clock s (over all sessions) up to checkpoint ``ckpt``, from latest.json
    (0 for runs made before it was recorded; for an older checkpoint than latest.json's, in
    proportion to its steps)."""
    latest = ckpt.parent / "latest.json"
    if not latest.is_file():
        return 0.0
    info = json.loads(latest.read_text())
    if info.get("elapsed_s") is None:
        return 0.0
    if info.get("checkpoint") == ckpt.name:
        return float(info["elapsed_s"])
    steps = int(ckpt.stem.split("_")[1])
    return float(info["elapsed_s"]) * min(1.0, steps / max(int(info.get("steps") or 0), 1))


# --- the trainer -----------------------------------------------------------------------------
@dataclass
class TrainResult:
    run_dir: Path
    steps: int
    wall_s: float
    steps_per_s: float
    env_share: float
    best_l2t: float | None
    baseline_l2t: float | None
    stopped_by: str
    interrupted: bool = False
    summary: dict = field(default_factory=dict)

    def line(self) -> str:
        s = self.summary
        best = "n/a" if self.best_l2t is None else f"{self.best_l2t:.5f}"
        base = "n/a" if self.baseline_l2t is None else f"{self.baseline_l2t:.5f}"
        change = ""
        if self.best_l2t is not None and self.baseline_l2t:
            change = f" ({100 * (self.best_l2t / self.baseline_l2t - 1):+.1f} %)"
        total = s.get("wall_s_total")
        sessions = (
            f" ({total:.0f} s over all sessions)"
            if total is not None and total > self.wall_s + 0.5
            else ""
        )
        where = s.get("validation_set", f"eval scenario {s['eval_scenario']}")
        return (
            f"train: {s['algo']} on {s['baseline']}, {s['scenario']} -> eval {s['eval_scenario']}: {self.steps} steps in "
            f"{self.wall_s:.0f} s{sessions} ({self.steps_per_s:.0f} agent steps/s, env {100 * self.env_share:.1f} % of wall time); "
            f"on the validation set ({where}): best L2_T {best} rad/s vs the baseline's {base}{change} "
            f"(the paper-trajectory test numbers are `dahl-gym evaluate`'s), stopped by {self.stopped_by}; run in {self.run_dir}"
        )


class Trainer:
    """One training run (see the module docstring); :meth:`run` trains and returns a :class:`TrainResult`."""

    def __init__(
        self,
        out: str | Path,
        algo: str = "sac",
        baseline: str = "pd-dahl",
        scenario: str = "randomized",
        eval_scenario: str = VALIDATION_SCENARIO,
        reference: str = "family-heldout",
        steps: int | None = None,
        seed: int = 0,
        hp: list[str] | dict | None = None,
        hyperparams_file: str | Path | None = None,
        budget_min: float | None = None,
        resume: str | Path | None = None,
        progress: bool = True,
        baseline_kwargs: dict | None = None,
        quiet: bool = False,
        keep_buffer: bool = False,
        report_scenarios: str | list[str] | None = None,
    ) -> None:
        if algo not in ALGOS:
            raise ValueError(f"unknown algorithm {algo!r}; valid: {', '.join(ALGOS)}")
        self.report_scenarios = _scenario_list(report_scenarios)
        self.run_dir = Path(out)
        self.algo, self.baseline, self.scenario, self.eval_scenario = (
            algo,
            baseline,
            scenario,
            eval_scenario,
        )
        self.reference, self.seed, self.quiet = reference, int(seed), quiet
        self.eval_reference = eval_reference_for(reference)  # the validation set's references
        self.hp = load_hyperparams(algo, hp, hyperparams_file)
        self.sb3_kwargs, self.training, self.env_kwargs = split_hyperparams(self.hp)
        if resume is not None:  # a resumed run keeps the backend it was trained with
            run_config = Path(out) / "config.json"
            if run_config.is_file():
                trained = json.loads(run_config.read_text()).get("training", {}).get("backend")
                if trained is not None:
                    self.training["backend"] = self.hp["backend"] = trained
        cls = model_class(
            algo, self.training
        )  # a clear error now: an unknown backend, or jax without its extra
        _check_sb3_keys(
            algo, self.sb3_kwargs, cls
        )  # before anything is written: a typo is named, not relayed
        _check_scenario_spec(scenario, int(self.training.get("n_envs", 4)), "scenario")
        _check_scenario_spec(
            eval_scenario, int(self.training.get("eval_episodes", 4)), "eval_scenario"
        )
        self.steps = int(steps if steps is not None else self.training.get("n_timesteps", 100_000))
        if self.steps < 1:
            raise ValueError(f"--steps must be >= 1, got {self.steps}")
        if budget_min is not None and not (math.isfinite(budget_min) and budget_min > 0):
            raise ValueError(f"--budget-min must be > 0, got {budget_min}")
        self.budget_s = None if budget_min is None else 60.0 * float(budget_min)
        self.resume = resume
        self.keep_buffer = bool(keep_buffer)
        self.elapsed_before = 0.0  # wall-clock s of earlier sessions of this run (a resume)
        self.progress = progress
        self.baseline_kwargs = dict(baseline_kwargs or {})
        self._observer_from_model()
        self.evaluations: list[dict] = []
        self.best_l2t: float | None = None
        self._eval_venv = None
        self._eval_ready = False
        self._report_venvs: dict = {}
        self._overhead_s = 0.0  # wall clock spent on the +dob levels and the report evaluations
        self._stop = None  # the run's StopCallback: the overhead is not charged to the budget
        self.selects_by_ratio = isinstance(eval_scenario, str) and "," in eval_scenario
        self._best_key = math.inf
        self._best_record: dict = {}
        self._start = time.perf_counter()
        self._cpu_start = time.process_time()
        self._cpu_before = 0.0  # CPU s of earlier sessions, up to their last evaluation (a resume)

    def _observer_from_model(self) -> None:
        """A model file with a ``dob:`` section (``dahl-gym tune-classical``) sets the observer
        of a run that compensates or observes the disturbance, where the hyperparameters do
        not: K_O, K_F and (with ``compensate_disturbance``) the compensation period, so the
        residual's zero is the tuned +dob. Written into the run's config (and export)."""
        model = self.baseline_kwargs.get("model")
        env = self.env_kwargs
        if model is None or not (
            env.get("compensate_disturbance") or env.get("observe_disturbance")
        ):
            return
        from dahl_gym.identification.model_file import dob_options

        dob = dob_options(model)
        for key in ("observer_bandwidth", "filter_bandwidth"):
            if key in dob and env.get(key) is None:
                env[key] = float(dob[key])
        if (
            env.get("compensate_disturbance")
            and "action_period" in dob
            and env.get("compensation_period") is None
        ):
            env["compensation_period"] = int(dob["action_period"])
        if "velocity_lag" in dob and env.get("velocity_lag") is None:
            env["velocity_lag"] = [float(v) for v in dob["velocity_lag"]]

    # --- pieces -------------------------------------------------------------------------
    def _log(self, msg: str) -> None:
        if not self.quiet:
            print(msg, flush=True)

    def _make_train_env(self):
        n_envs = int(self.training.get("n_envs", 4))
        base = make_venv(
            self.baseline,
            self.scenario,
            self.reference,
            n_envs,
            self.env_kwargs,
            self.baseline_kwargs,
        )
        self._train_core = base.core
        venv = TimedVecEnv(base, self.training.get("reward_scale", 1.0))
        if self.training.get("normalize"):
            venv = VecNormalize(venv, norm_obs=True, norm_reward=False, clip_obs=10.0)
        return venv

    def evaluate_now(self, model, logger=None) -> float:
        """Mean L2_T (rad/s) of the deterministic policy on the validation rows; keeps the best model.

        The first evaluation (the fresh policy = the baseline) also records the +dob level on
        the same rows (``dob_l2t``) and, with ``report_scenarios``, on those. Then, with
        ``report_scenarios``, each is scored on the paper trajectory (``record["report"]``):
        after the model choice, which never reads them.
        """
        if self._eval_venv is None:
            self._eval_venv = make_venv(
                self.baseline, self.eval_scenario, self.eval_reference, int(self.training.get("eval_episodes", 4)),
                self.env_kwargs, self.baseline_kwargs,
            )  # fmt: skip
        norm = model.get_vec_normalize_env()

        def policy(obs, venv):
            return model.predict(
                norm.normalize_obs(obs) if norm is not None else obs, deterministic=True
            )[0]

        first = not self.evaluations
        if first:
            self._record_levels()
        l2ts, dtaus = episode_scores(self._eval_venv, EVAL_SEED, policy)
        value = float(np.mean(l2ts))
        now = self.elapsed_before + time.perf_counter() - self._start
        record = {
            "steps": int(model.num_timesteps),
            "time_s": round(now, 2),
            "l2t": value,
            "l2t_rows": l2ts,
            "train_s": round(
                now - self._overhead_s, 2
            ),  # the wall clock less the +dob levels and reports so far
            # the CPU time of the process (all threads; over sessions, up to the last evaluation before a resume)
            "cpu_s": round(self._cpu_before + time.process_time() - self._cpu_start, 2),
        }
        # Against the fresh policy (= the baseline) on the same rows: the mean ratio per row.
        base_rows = self.evaluations[0]["l2t_rows"] if self.evaluations else l2ts
        record["ratio"] = float(np.mean([a / b for a, b in zip(l2ts, base_rows)]))
        # The torque's smoothness on the same rows: dtau RMS per row and joint (Nm per 1 ms
        # sample) and its mean ratio to the baseline's per joint (the chatter a policy adds).
        base_dtau = self.evaluations[0]["dtau_rows"] if self.evaluations else dtaus
        record["dtau_rows"] = dtaus
        record["dtau_ratio"] = [float(np.mean([a[j] / b[j] for a, b in zip(dtaus, base_dtau) if b[j] > 0] or [1.0]))
                                for j in range(2)]  # fmt: skip
        if first:
            record.update(self._levels)
        self.evaluations.append(record)
        if logger is not None:
            logger.record("eval/l2t", value)
            logger.record("eval/ratio_to_baseline", record["ratio"])
        # Model selection: the mean L2_T; on a scenario mixture (e.g. "lab:4,paper:2", whose
        # rows differ by orders of magnitude) the mean ratio to the baseline per row instead.
        key = "ratio" if self.selects_by_ratio else "l2t"
        if self.best_l2t is None or record[key] < self._best_key:
            self._best_key = record[key]
            self.best_l2t = value
            self._best_record = record
            model.save(self.run_dir / "best_model.zip")
            if norm is not None:
                norm.save(str(self.run_dir / "best_vecnormalize.pkl"))
        # Test scenarios, for the curves only: after the choice above, never read by it.
        if self.report_scenarios:
            t0 = time.perf_counter()
            record["report"] = {name: float(episode_l2ts(self._report_venv(name), REPORT_SEED, policy)[0])
                                for name in self.report_scenarios}  # fmt: skip
            self._exclude(time.perf_counter() - t0)
            if logger is not None:
                for name, v in record["report"].items():
                    logger.record(f"report/{name}/l2t", v)
        record["overhead_s"] = round(self._overhead_s, 3)
        (self.run_dir / "evaluations.json").write_text(
            json.dumps(self.evaluations, indent=1) + "\n"
        )
        return value

    def _report_venv(self, name: str):
        """One row of the report scenario ``name`` on the whole paper trajectory."""
        if name not in self._report_venvs:
            env = {**self.env_kwargs, "duration": REPORT_DURATION}
            self._report_venvs[name] = make_venv(
                self.baseline, name, "paper", 1, env, self.baseline_kwargs
            )
        return self._report_venvs[name]

    def _record_levels(self) -> None:
        """The classical reference pd-dahl+dob on the validation rows and on the report
        scenarios, once: ``dob_l2t``, ``dob_l2t_rows``, ``report_dob`` of the first record. It
        is the residual env with action 0 and ``compensate_disturbance`` at +dob's own bound
        and settings (:meth:`dob_options`), which is ``make_controller(baseline + "+dob",
        model=..., **dob_options)`` bit for bit (tests/test_residual.py)."""
        from dahl_gym import defaults

        t0 = time.perf_counter()
        env = {k: v for k, v in self.env_kwargs.items() if k not in ("preview", "observe_previous_action", "residual_gate",
                                                              "compensate_disturbance", "residual_ramp",
                                                              "compensation_period", "observer_bandwidth",
                                                              "filter_bandwidth", "velocity_lag")}  # fmt: skip
        dob = self.dob_options()
        period = (
            defaults.ACTION_PERIOD
            if defaults.ACTION_PERIOD % dob["action_period"] == 0
            else dob["action_period"]
        )
        env.update(observe_disturbance=True, residual_scale=defaults.RESIDUAL_SCALE, action_period=period,
                   compensate_disturbance=True, compensation_period=dob["action_period"],
                   observer_bandwidth=dob["observer_bandwidth"], filter_bandwidth=dob["filter_bandwidth"],
                   velocity_lag=dob.get("velocity_lag"))  # fmt: skip

        def dob_policy(obs, venv):
            return np.zeros((venv.num_envs, 2), dtype=np.float32)

        venv = make_venv(self.baseline, self.eval_scenario, self.eval_reference, int(self.training.get("eval_episodes", 4)), env,
                         self.baseline_kwargs)  # fmt: skip
        rows = episode_l2ts(venv, EVAL_SEED, dob_policy)
        venv.close()
        self._levels = {"dob_l2t": float(np.mean(rows)), "dob_l2t_rows": rows, "dob": f"{self.baseline}+dob",
                        "dob_options": dob}  # fmt: skip
        if self.report_scenarios:
            report = {}
            for name in self.report_scenarios:
                venv = make_venv(
                    self.baseline,
                    name,
                    "paper",
                    1,
                    {**env, "duration": REPORT_DURATION},
                    self.baseline_kwargs,
                )
                report[name] = float(episode_l2ts(venv, REPORT_SEED, dob_policy)[0])
                venv.close()
            self._levels["report_dob"] = report
        self._exclude(time.perf_counter() - t0)

    def dob_options(self) -> dict:
        """The +dob this run is compared with: a compensating run's own observer and period (its
        fresh policy), else the model file's ``dob:`` section, else +dob's defaults."""
        from dahl_gym import defaults
        from dahl_gym.identification.model_file import dob_options

        out = {"observer_bandwidth": defaults.DOB_OBSERVER_BANDWIDTH, "filter_bandwidth": defaults.DOB_FILTER_BANDWIDTH,
               "action_period": defaults.DOB_ACTION_PERIOD}  # fmt: skip
        model = self.baseline_kwargs.get("model")
        if model is not None:
            out.update(dob_options(model))
        env = self.env_kwargs
        if env.get("compensate_disturbance"):
            out["observer_bandwidth"] = float(
                env.get("observer_bandwidth") or defaults.LEGACY_DOB["observer_bandwidth"]
            )
            out["filter_bandwidth"] = float(
                env.get("filter_bandwidth") or defaults.LEGACY_DOB["filter_bandwidth"]
            )
            out["action_period"] = int(
                env.get("compensation_period") or env.get("action_period") or defaults.ACTION_PERIOD
            )
            out["velocity_lag"] = env.get("velocity_lag")
        lag = (
            {}
            if out.get("velocity_lag") is None
            else {"velocity_lag": [float(v) for v in out["velocity_lag"]]}
        )
        return {"observer_bandwidth": float(out["observer_bandwidth"]), "filter_bandwidth": float(out["filter_bandwidth"]),
                "action_period": int(out["action_period"]), **lag}  # fmt: skip

    def _exclude(self, seconds: float) -> None:
        """Book ``seconds`` of +dob-level or report evaluation: recorded as ``overhead_s`` (the
        curves take it off the wall clock) and not charged to the budget, so that a run with
        ``report_scenarios`` trains as long as one without."""
        self._overhead_s += seconds
        if self._stop is not None:
            self._stop.start += seconds

    def _config(self, core) -> dict:
        return {
            "algo": self.algo,
            "baseline": self.baseline,
            "baseline_gains": core.controller.gains(),
            "scenario": str(self.scenario),
            "eval_scenario": str(self.eval_scenario),
            "reference": self.reference,
            "eval_reference": self.eval_reference,
            "eval_seed": EVAL_SEED,
            "eval_episodes": int(self.training.get("eval_episodes", 4)),
            "report_scenarios": list(
                self.report_scenarios
            ),  # test rigs: scored for the curves, never selected on
            "report_seed": REPORT_SEED,
            "seed": self.seed,
            "steps": self.steps,
            "budget_min": None if self.budget_s is None else self.budget_s / 60.0,
            "hyperparams": self.hp,
            "training": self.training,
            "env": {
                "action_period": int(core.config.action_period),
                "residual_scale": float(core.config.residual_scale),
                "torque_limit": [float(v) for v in core.config.torque_limit],
                **{
                    k: v
                    for k, v in self.env_kwargs.items()
                    if k not in ("action_period", "residual_scale")
                },
                "preview": [
                    int(v) for v in core.config.preview
                ],  # offsets in samples (an int N in the file: N periods)
            },
            "versions": {**versions(), **_jax_versions(self.training)},
        }

    def _resume_model(self, venv, tb_log):
        path = Path(self.resume)
        if path.is_dir():
            ckpt = latest_checkpoint(path)
            if ckpt is None:
                raise FileNotFoundError(f"{path}: no checkpoint to resume from")
            path = ckpt
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such checkpoint")
        self.elapsed_before = checkpoint_elapsed(path)
        if self.training.get("normalize"):
            norm_path = _companion(path, "vecnormalize")
            venv = VecNormalize.load(
                str(norm_path), venv.venv if isinstance(venv, VecNormalize) else venv
            )
            venv.training = True
        model = model_class(self.algo, self.training).load(
            path, env=venv, device="cpu", tensorboard_log=tb_log
        )
        if self.training.get("fast_learner", False) and backend_of(self.training) == "torch":
            fast_learner(model)
        buffer = _companion(path, "replay_buffer")
        if isinstance(model, OffPolicyAlgorithm):
            if buffer.is_file():
                model.load_replay_buffer(buffer)
            else:  # a finished run's buffers are deleted (keep_buffer keeps them)
                self._log(
                    f"note: {buffer.name} is not there (a finished run without --keep-buffer): the replay buffer starts empty"
                )
        evals = self.run_dir / "evaluations.json"
        if evals.is_file():
            self.evaluations = [
                e for e in json.loads(evals.read_text()) if e["steps"] <= model.num_timesteps
            ]
            if self.evaluations:
                self._cpu_before = float(self.evaluations[-1].get("cpu_s", 0.0))
                key = "ratio" if self.selects_by_ratio else "l2t"
                best = min(self.evaluations, key=lambda e: e.get(key, e["l2t"]))
                self.best_l2t, self._best_key = best["l2t"], best.get(key, best["l2t"])
                self._best_record = best
        self._log(
            f"resumed from {path} at step {model.num_timesteps}, {self.elapsed_before:.0f} s of wall clock already spent"
        )
        return model

    def validation_set_label(self) -> str:
        """What the training evaluations (model selection, the summary's L2_T) run on."""
        rows = int(self.training.get("eval_episodes", 4))
        return (f"eval scenario {self.eval_scenario}, {rows} rows seeded {EVAL_SEED}+i, "
                f"{rows} held-out family trajectories ({self.eval_reference})")  # fmt: skip

    # --- the run --------------------------------------------------------------------------
    def run(self) -> TrainResult:
        """Build (or resume) the model, learn until steps, budget or Ctrl-C, save and summarise."""
        torch.set_num_threads(int(self.training.get("torch_threads", 1)))
        self._prepare_run_dir()
        tb_log = self._tensorboard_log()
        venv = self._make_train_env()
        model = self._start_model(venv, tb_log)
        venv = model.get_env() if self.resume is not None else venv
        timed = find_timed(venv)
        config = self._config(self._train_core)
        (self.run_dir / "config.json").write_text(json.dumps(config, indent=2) + "\n")
        start_steps = int(model.num_timesteps)
        self._start = start = time.perf_counter()
        self._cpu_start = time.process_time()
        stop, checkpoints, bar, callbacks = self._callbacks(venv, start)
        if start_steps == 0:
            self.evaluate_now(model)  # the fresh policy: the baseline's L2_T
        baseline_l2t = self.evaluations[0]["l2t"] if self.evaluations else None
        interrupted = self._learn(model, stop, bar, callbacks, self.steps - start_steps)
        if interrupted:
            ckpt = checkpoints.save_now(model)
            self._log(
                f"\ninterrupted: checkpoint {ckpt} saved; continue with --resume {self.run_dir}"
            )
        wall = time.perf_counter() - start
        if not interrupted:
            self._save_finished(model, checkpoints)
        steps = int(model.num_timesteps)
        summary = self._summary(steps, steps - start_steps, wall, timed, baseline_l2t, stop, interrupted, config)  # fmt: skip
        (self.run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        self._close_venvs(venv)
        return TrainResult(
            run_dir=self.run_dir, steps=steps, wall_s=wall, steps_per_s=summary["agent_steps_per_s"] or 0.0,
            env_share=summary["env_share"] or 0.0, best_l2t=self.best_l2t, baseline_l2t=baseline_l2t,
            stopped_by=stop.reason, interrupted=interrupted, summary=summary,
        )  # fmt: skip

    def _prepare_run_dir(self) -> None:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        # Until this session writes its own, the run is not finished (a session killed outright
        # leaves a checkpoint and no summary: a sweep resumes it) ...
        (self.run_dir / "summary.json").unlink(missing_ok=True)
        if self.resume is None:  # ... and a fresh start over an old run drops the old checkpoints,
            for f in (self.run_dir / "checkpoints").glob("*"):  # which would outrank the new ones
                if f.name == "latest.json" or (
                    f.name.startswith("ckpt_") and f.suffix in (".zip", ".pkl")
                ):
                    f.unlink()

    def _tensorboard_log(self) -> str | None:
        if tensorboard_available():
            return str(self.run_dir / "tb")
        self._log("note: tensorboard is not installed, so no TensorBoard logs (pip install tensorboard); "
                  "the evaluations are in evaluations.json")  # fmt: skip
        return None

    def _start_model(self, venv, tb_log):
        """A fresh model, or the one of the checkpoint ``resume`` names (with its VecNormalize)."""
        if self.resume is None:
            return build_model(self.algo, venv, self.sb3_kwargs, self.training, self.seed, tb_log)
        model = self._resume_model(venv, tb_log)
        if self.evaluations:  # the earlier sessions' +dob-level and report seconds
            self._overhead_s = float(self.evaluations[-1].get("overhead_s", 0.0))
        return model

    def _callbacks(self, venv, start: float):
        """(stop, checkpoints, progress bar or None, all callbacks in their order)."""
        stop = StopCallback(self.steps, self.budget_s, start, self.elapsed_before)
        self._stop = stop
        checkpoints = Checkpoints(self.run_dir, int(self.training.get("checkpoint_freq", 50_000)), venv.num_envs,
                                  elapsed=lambda: self.elapsed_before + time.perf_counter() - start)  # fmt: skip
        callbacks = [
            stop,
            L2TEvalCallback(self, int(self.training.get("eval_freq", 10_000))),
            checkpoints,
        ]
        bar = progress_bar(self.budget_s, start - self.elapsed_before) if self.progress else None
        if self.progress and bar is None:
            self._log("note: no progress bar: SB3's needs rich (pip install rich)")
        if bar is not None:  # SB3's progress_bar=True, as an instance so that Ctrl-C can close it
            callbacks.append(bar)
        return stop, checkpoints, bar, callbacks

    def _learn(self, model, stop: StopCallback, bar, callbacks: list, remaining: int) -> bool:
        """``model.learn`` for the remaining steps; True if interrupted (Ctrl-C or a stop request)."""
        interrupted = False
        if self.budget_s is not None and self.elapsed_before >= self.budget_s:
            remaining, stop.reason = 0, "budget"  # a resume of a run whose budget is spent
        try:
            if remaining > 0 and not stop_requested():
                model.learn(remaining, callback=CallbackList(callbacks), reset_num_timesteps=False, tb_log_name="tb",
                            progress_bar=False)  # fmt: skip
        except KeyboardInterrupt:
            interrupted = True
            if bar is not None and getattr(bar, "pbar", None) is not None:
                bar.pbar.close()
        if interrupted or stop_requested() or stop.reason == "interrupt":
            interrupted, stop.reason = True, "interrupt"
        return interrupted

    def _save_finished(self, model, checkpoints: Checkpoints) -> None:
        """The last evaluation, final_model.zip and a last checkpoint; the replay buffers go
        (nothing resumes a finished run) unless keep_buffer."""
        if not self.evaluations or self.evaluations[-1]["steps"] != model.num_timesteps:
            self.evaluate_now(model, model.logger)
        model.save(self.run_dir / "final_model.zip")
        norm = model.get_vec_normalize_env()
        if norm is not None:
            norm.save(str(self.run_dir / "final_vecnormalize.pkl"))
        checkpoints.save_replay_buffer = self.keep_buffer
        checkpoints.save_now(model)
        if not self.keep_buffer:
            freed = checkpoints.delete_replay_buffers()
            if freed:
                self._log(
                    f"finished: deleted the replay buffers ({freed / 1e6:.0f} MB; --keep-buffer keeps them)"
                )

    def _summary(self, steps: int, done: int, wall: float, timed, baseline_l2t, stop: StopCallback,
                 interrupted: bool, config: dict) -> dict:  # fmt: skip
        """summary.json: steps, speed, the validation L2_T of the best model and the baseline."""
        return {
            "algo": self.algo,
            "baseline": self.baseline,
            "scenario": str(self.scenario),
            "eval_scenario": str(self.eval_scenario),
            "seed": self.seed,
            "steps": steps,
            "steps_this_session": done,
            "wall_s": round(wall, 2),
            "agent_steps_per_s": round(done / wall, 1) if wall > 0 else None,
            "env_seconds": round(timed.env_seconds, 2) if timed else None,
            "env_share": round(timed.env_seconds / wall, 4) if timed and wall > 0 else None,
            "wall_s_total": round(self.elapsed_before + wall, 2),
            # On the validation set (the eval scenario's held-out family trajectories), NOT the
            # paper trajectory of `dahl-gym evaluate`'s tables: *_eval_* are kept as aliases.
            "validation_set": self.validation_set_label(),
            "best_validation_l2t": self.best_l2t,
            "baseline_validation_l2t": baseline_l2t,
            "best_eval_l2t": self.best_l2t,
            "best_eval_ratio": None
            if not math.isfinite(self._best_key) or not self.selects_by_ratio
            else self._best_key,
            "baseline_eval_l2t": baseline_l2t,
            "dob_validation_l2t": self.evaluations[0].get("dob_l2t") if self.evaluations else None,
            # The best model's torque smoothness on the same rows: dtau RMS against the baseline's, per joint.
            "best_validation_dtau_ratio": self._best_record.get("dtau_ratio"),
            # Test scenarios on the paper trajectory at the last evaluation (never used for any choice).
            "report_last": self.evaluations[-1].get("report") if self.evaluations else None,
            "stopped_by": stop.reason,
            "interrupted": interrupted,
            "finished": not interrupted,
            "replay_buffer_kept": bool(self.keep_buffer or interrupted),
            "budget_min": config["budget_min"],
        }

    def _close_venvs(self, venv) -> None:
        venv.close()
        if self._eval_venv is not None:
            self._eval_venv.close()
        for report_venv in self._report_venvs.values():
            report_venv.close()


def _check_sb3_keys(algo: str, sb3_kwargs: dict, cls=None) -> None:
    """Refuse hyperparameters that are neither dahl-gym's nor an argument of the algorithm's
    constructor (a typo such as ``learning_rat``), naming them and the nearest valid key."""
    import difflib
    import inspect

    from .hyperparams import TRAINING_KEYS, HyperparameterError

    cls = ALGO_CLASSES[algo] if cls is None else cls  # the backend's class (SB3's or SBX's)
    fixed = {
        "self",
        "env",
        "seed",
        "verbose",
        "tensorboard_log",
        "device",
        "_init_setup_model",
    }  # set here
    valid = [k for k in inspect.signature(cls.__init__).parameters if k not in fixed]
    unknown = [k for k in sb3_kwargs if k not in valid]
    if unknown:
        known = sorted(set(valid) | set(TRAINING_KEYS) | set(ENV_KEYS))
        hints = [f"{k!r}" + (f" (did you mean {m[0]!r}?)" if (m := difflib.get_close_matches(k, known, 1)) else "")
                 for k in unknown]  # fmt: skip
        raise HyperparameterError(f"unknown hyperparameter {', '.join(hints)} for {cls.__name__}; valid: "
                                  f"{', '.join(known)}")  # fmt: skip


def _check_scenario_spec(value, rows: int, what: str) -> None:
    """A scenario, or a mixture ``NAME[:ROWS],...`` over ``rows`` rows, checked to resolve."""
    from dahl_gym.params import ParameterError
    from dahl_gym.scenarios import get_scenario

    if not isinstance(value, str):
        return
    try:
        names = [n for n, _ in parse_mixture(value, rows)] if "," in value else [value]
        for name in names:
            get_scenario(name)
    except ValueError as exc:
        raise ParameterError(f"{what}: {exc}") from None


def _scenario_list(value) -> list[str]:
    """``"lab,rig.yaml"`` or a list -> the names, each checked to load (a clear error otherwise)."""
    from dahl_gym.scenarios import get_scenario

    if value is None:
        return []
    names = (
        [v.strip() for v in value.split(",")] if isinstance(value, str) else [str(v) for v in value]
    )
    names = [n for n in names if n]
    for name in names:
        get_scenario(name)
    return names


def episode_l2ts(venv, seed: int, act) -> list[float]:
    """L2_T (rad/s) of each row's first episode of ``venv`` seeded ``seed`` (inf where the
    safety ended it), with actions ``act(obs, venv)``."""
    return episode_scores(venv, seed, act)[0]


def episode_scores(venv, seed: int, act) -> tuple[list[float], list[list[float]]]:
    """Per row's first episode of ``venv`` seeded ``seed``, with actions ``act(obs, venv)``:
    the L2_T (rad/s; inf where the safety ended it) and the torque's smoothness
    ``dtau_rms`` ([joint 1, joint 2] Nm per 1 ms sample, the env's info)."""
    venv.seed(seed)
    obs = venv.reset()
    l2ts: list[float | None] = [None] * venv.num_envs
    dtaus: list[list[float] | None] = [None] * venv.num_envs
    while any(v is None for v in l2ts):
        obs, _, dones, infos = venv.step(act(obs, venv))
        for i in np.flatnonzero(dones):
            if l2ts[i] is None:
                l2ts[i] = (
                    float(infos[i]["l2t"])
                    if not infos[i].get("terminated_by_safety")
                    else float("inf")
                )
                dtaus[i] = [float(v) for v in infos[i]["dtau_rms"]]
    return l2ts, dtaus


def train(**kwargs: Any) -> TrainResult:
    """``Trainer(**kwargs).run()``; see :class:`Trainer` for the arguments."""
    return Trainer(**kwargs).run()


def train_job(job: dict) -> dict:
    """A sweep job (a dict of :class:`Trainer` arguments) -> its summary (picklable, for pools and Ray)."""
    job = dict(job)
    job.pop(
        "variant", None
    )  # the sweep's label of the job's hyperparameter set (already in job["hp"])
    result = Trainer(progress=False, quiet=True, **job).run()
    return {**result.summary, "run_dir": str(result.run_dir)}
