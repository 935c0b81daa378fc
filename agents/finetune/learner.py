"""The learner: SB3 SAC/TQC from a simulation-trained run, fed by the actor on the arm.

:class:`Finetuner` (``dahl-gym finetune``) loads the run's model (actor, critics, entropy
coefficient; a run of the JAX backend converted to the SB3 model first), starts the actor
process (:mod:`agents.finetune.actor`) on the backend, and then, never blocking it: drains
the transitions the actor streams into SB3's replay buffer (optionally seeded first with
simulated transitions of the same policy on the training scenario), takes gradient steps
at ``utd`` per transition once ``learning_starts`` are in, publishes the actor's weights
after each chunk, writes TensorBoard scalars and checkpoints by arm time, and shows a
progress bar in arm time. Torch runs on one thread at a lower OS priority than the loop
(``learner_nice``).

Deadline misses are booked by the actor per period into "learning" and "quiet" windows:
for ``quiet_for`` s of every ``quiet_every`` s of arm time the learner sleeps, so the
loop's misses without the learner are measured in the same run, on the same machine load.

In lockstep mode (``dahl-gym serve --mode lockstep``) actor and learner meet every
``sync_every`` transitions: the learner trains on exactly the transitions before the
barrier, publishes, and the actor continues with those weights, so a seeded run is
reproducible bit for bit. In real time they never wait for each other.

Ctrl-C (SIGINT): the actor ends the session at once (zero torque, disarmed), the learner
adds what was streamed, saves the model and the policy, and the run exits with 130.
A watchdog trip or any fault of the arm side ends the run the same way (exit 1).
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import signal
import time
import traceback
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from dahl_gym.params import SAMPLE_PERIOD

from . import shared as S
from .actor import VALIDATION_SEED

OUTPUTS = """Output folder (``--out``)::

    config.json          what was run: the source run, the backend, the options, versions
    policy_start.npz     the simulation-trained policy (deterministic export) before fine-tuning
    policy.npz           the fine-tuned policy (``dahl-gym export`` format; ``dahl-gym run --policy``): with
                         ``keep="best"`` the weights of the evaluation episode with the lowest L2_T on the
                         validation reference, else the last weights
    policy_last.npz      the last weights (``keep="best"`` only; final_model.zip holds them too)
    final_model.zip      the SB3 model at the end (also after Ctrl-C or a fault)
    checkpoints/         ft_<transitions>_steps.zip + .npz every ``checkpoint_every`` arm s; latest.json
    episodes.csv         one row per episode: kind, arm time, L2_T, cut, homing, misses, policy version
    summary.json         arm time, transitions, gradient steps, cuts, faults, deadline misses by window,
                         L2_T before/after on the paper trajectory (and of the baselines), the kept episode
    curve.png            L2_T of the evaluation episodes (validation reference or paper trajectory) against arm minutes
    tb/                  TensorBoard event files (if tensorboard is installed) and progress.csv
"""


class FinetuneError(ValueError):
    """Bad input for fine-tuning (the message says what)."""


def _rate(percent: float) -> str:
    """A miss rate for the progress bar: 'n/a' before a period of the window was counted."""
    return f"{percent:.2f} %" if math.isfinite(percent) else "n/a"


def write_summary(path: Path, summary: dict) -> None:
    """``summary.json``: strict JSON, every NaN or infinity (a rate without periods, an L2_T
    not scored) written as ``null`` (:func:`strict_json`)."""
    path.write_text(
        json.dumps(strict_json(summary), indent=2, allow_nan=False, default=float) + "\n"
    )


def strict_json(value):
    """``value`` (dicts, lists, numbers, numpy scalars) with every NaN or infinity as None,
    so that ``json.dumps(..., allow_nan=False)`` writes strict JSON (``null``, not ``NaN``)."""
    if isinstance(value, dict):
        return {k: strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


@dataclass
class FinetuneConfig:
    """The options of one run (``dahl-gym finetune --help`` says each)."""

    source: str
    backend: str
    minutes: float
    out: str
    seed: int = 0
    which: str = "best"
    utd: float = 1.0  # gradient steps per transition
    learning_starts: int = 1000  # transitions on the arm before the first gradient step
    batch_size: int | None = None  # None: the run's
    learning_rate: float | None = None  # None: the run's
    sim_buffer: int = 0  # simulated transitions put in the buffer first
    reference: str | None = (
        None  # training episodes' references: a held-out family; None: the run's own (eval_reference_for)
    )
    episode_duration: float = 10.0  # s
    eval_every: float = 90.0  # arm s between evaluation episodes (0: none), and one more at the end
    eval_reference: str = "validation"  # the evaluation episodes' reference: "validation" (a fixed held-out draw) or "paper"
    keep: str = "best"  # the fine-tuned policy: "best" (the evaluation episode with the lowest L2_T) or "last" (the final weights)
    validation_seed: int = (
        VALIDATION_SEED  # the validation reference's draw (the same for every run)
    )
    homing_allowance: float = 4.0  # arm s left for the homing after the final evaluation
    settle_timeout: float = (
        5.0  # s after a homing move to reach rest (dahl_gym.hardware.homing.HomingLimits)
    )
    hold_window: float = 0.5  # s, the homing's limit-cycle rule (HomingLimits.hold_window; 0: off)
    checkpoint_every: float = 150.0  # arm s
    velocity_envelope: float = 0.6  # rad/s, measured |w_d - qdot| of either joint
    torque_envelope: float = 1.5  # x the torque limit, |commanded torque|
    quiet_every: float = 120.0  # arm s
    quiet_for: float = 12.0  # arm s the learner sleeps in each quiet_every
    sync_every: int = 20  # lockstep: transitions between actor/learner barriers
    chunk: int = 16  # gradient steps between weight publications (real time)
    learner_nice: int = 5
    learner_duty: float = 1.0  # real time: the share of wall time the learner computes; after each gradient step of t s it sleeps t (1 - duty) / duty
    actor_cpus: tuple | None = (
        None  # pin the actor's process to these CPUs (e.g. (0,), beside `dahl-gym serve --cpu 0`)
    )
    learner_cpus: tuple | None = (
        None  # pin the learner to these CPUs (e.g. (1,)): it then never competes with the loop
    )
    actor_rt_priority: int | None = (
        None  # SCHED_FIFO priority of the actor's process (below the server's --rt-priority)
    )
    evaluate: bool = True
    baselines: list = field(default_factory=lambda: ["pd-dahl", "pd-dahl+dob"])
    sim_scenario: str | None = None
    start_pose: tuple = (0.0, 0.0)
    arm_seed: int = 0
    timeout: float = 2.0
    progress: bool = True
    pause: tuple | None = None  # (arm s, s): the learner sleeps once (tests: a learner that stalls)

    def validate(self) -> None:
        def positive(name, value, zero_ok=False):
            if not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
                    and (value >= 0 if zero_ok else value > 0)):  # fmt: skip
                raise FinetuneError(
                    f"--{name.replace('_', '-')} must be a number {'>=' if zero_ok else '>'} 0, got {value!r}"
                )

        def whole(name, minimum):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
                raise FinetuneError(
                    f"--{name.replace('_', '-')} must be a whole number >= {minimum}, got {v!r}"
                )

        positive("minutes", self.minutes)
        positive("utd", self.utd, zero_ok=True)
        positive("episode_duration", self.episode_duration)
        positive("eval_every", self.eval_every, zero_ok=True)
        positive("checkpoint_every", self.checkpoint_every)
        positive("settle_timeout", self.settle_timeout)
        positive("hold_window", self.hold_window, zero_ok=True)
        positive("velocity_envelope", self.velocity_envelope)
        positive("torque_envelope", self.torque_envelope)
        positive("quiet_every", self.quiet_every)
        if not (
            isinstance(self.learner_duty, (int, float))
            and not isinstance(self.learner_duty, bool)
            and 0.0 < self.learner_duty <= 1.0
        ):
            raise FinetuneError(
                f"--learner-duty must be a share of the time in (0, 1], got {self.learner_duty!r}"
            )
        positive("quiet_for", self.quiet_for, zero_ok=True)
        if self.quiet_for >= self.quiet_every:
            raise FinetuneError(
                f"--quiet-for ({self.quiet_for} s) must be shorter than --quiet-every ({self.quiet_every} s)"
            )
        whole("learning_starts", 0)
        whole("sim_buffer", 0)
        if self.actor_rt_priority is not None and (isinstance(self.actor_rt_priority, bool) or not isinstance(self.actor_rt_priority, int)
                                                   or not 1 <= self.actor_rt_priority <= 99):  # fmt: skip
            raise FinetuneError(
                f"--actor-rt-priority must be a SCHED_FIFO priority 1-99, got {self.actor_rt_priority!r}"
            )
        whole("sync_every", 1)
        whole("chunk", 1)
        if not (isinstance(self.backend, str) and self.backend.startswith("udp://")):
            raise FinetuneError(
                f"--backend must be udp://HOST:PORT (a `dahl-gym serve` server), got {self.backend!r}"
            )
        from dahl_gym.envs.references import HELDOUT_REFERENCES

        if self.reference is not None and self.reference not in HELDOUT_REFERENCES:
            raise FinetuneError(f"--reference must be a held-out family ({', '.join(HELDOUT_REFERENCES)}): fine-tuning never "
                                f"trains on the paper trajectory, the test; got {self.reference!r}")  # fmt: skip
        if self.eval_reference not in ("validation", "paper"):
            raise FinetuneError(
                f"--eval-reference must be validation or paper, got {self.eval_reference!r}"
            )
        if self.keep not in ("best", "last"):
            raise FinetuneError(f"--keep must be best or last, got {self.keep!r}")
        if self.keep == "best" and self.eval_every == 0:
            raise FinetuneError(
                "--keep best chooses among the evaluation episodes; it needs --eval-every > 0 (or pass --keep last)"
            )
        if self.keep == "best" and self.eval_reference == "paper":
            raise FinetuneError("--keep best with --eval-reference paper would choose the policy on the paper trajectory, the "
                                "test; evaluate on the validation reference (default) or pass --keep last")  # fmt: skip
        if self.which not in ("best", "final", "latest") and not str(self.which).endswith(".zip"):
            raise FinetuneError(
                f"--which must be best, final, latest or a model .zip, got {self.which!r}"
            )


def resolve_source(source: str, which: str = "best") -> tuple[Path, Path, dict]:
    """(run folder, model zip, run config) of a training run folder or of an exported
    policy whose metadata names its run (``dahl-gym export`` records it)."""
    path = Path(source)
    if path.is_file():
        from ..policy_io import PolicyFileError, load_policy

        try:
            meta = load_policy(path).metadata
        except PolicyFileError as exc:
            raise FinetuneError(str(exc)) from None
        if meta.get("ensemble"):
            raise FinetuneError(f"{path}: an ensemble of {meta['ensemble']} policies; fine-tuning takes one of its runs "
                                f"({', '.join(str(m.get('run')) for m in meta.get('members') or [])})")  # fmt: skip
        run = meta.get("run")
        if not run or not (Path(run) / "config.json").is_file():
            raise FinetuneError(
                f"{path}: fine-tuning needs the SB3 model (actor and critics), and this policy's metadata names no run "
                f"folder that exists here (run: {run!r}); pass the training run folder instead"
            )
        path, which = Path(run), meta.get("model_file") or which
    if not path.is_dir():
        raise FinetuneError(f"{source}: no such run folder or policy file")
    config_path = path / "config.json"
    if not config_path.is_file():
        raise FinetuneError(f"{path}: not a training run (no config.json)")
    config = json.loads(config_path.read_text())
    if config.get("algo") not in ("sac", "tqc"):
        raise FinetuneError(
            f"{path}: fine-tuning runs SAC or TQC runs (squashed-Gaussian actors), this one is {config.get('algo')!r}"
        )
    backend = config.get("training", {}).get("backend", "torch")
    if backend not in ("torch", "jax"):
        raise FinetuneError(f"{path}: a run of the unknown backend {backend!r}")
    if backend == "jax":  # converted to SB3 (load_torch_model): SBX loads it first
        try:
            import agents.jax_backend  # noqa: F401
        except ImportError as exc:
            raise FinetuneError(f"{path}: a run of the JAX backend: {exc}") from None
    if config.get("training", {}).get("normalize"):
        raise FinetuneError(
            f"{path}: the run normalises observations (VecNormalize); fine-tuning takes runs without it"
        )
    from ..training import _model_files

    try:
        zip_path, _ = _model_files(path, which)
    except FileNotFoundError as exc:
        raise FinetuneError(str(exc)) from None
    return path, zip_path, config


def load_torch_model(run_config: dict, zip_path: Path):
    """The run's SB3 (torch) SAC/TQC model from ``zip_path``: a run of the JAX backend (SBX) is
    converted to the SB3 model of the same architecture (:func:`agents.jax_backend.torch_model_from`:
    the same actions, critics, targets, entropy coefficient and Adam moments), so the one
    torch learner fine-tunes both."""
    from ..training import ALGO_CLASSES

    algo = run_config["algo"]
    if run_config.get("training", {}).get("backend", "torch") != "jax":
        return ALGO_CLASSES[algo].load(zip_path, device="cpu")
    from ..hyperparams import split_hyperparams
    from ..jax_backend import model_class, torch_model_from

    sb3_kwargs, _, _ = split_hyperparams(run_config["hyperparams"])
    try:
        return torch_model_from(model_class(algo).load(zip_path), sb3_kwargs)
    except ValueError as exc:
        raise FinetuneError(f"{zip_path}: {exc}") from None


def constant_schedule(value: float):
    """SB3's constant learning-rate schedule for ``value`` (``ConstantSchedule`` where the
    installed SB3 has it, else the older ``get_schedule_fn``, which newer releases deprecate)."""
    try:
        from stable_baselines3.common.utils import ConstantSchedule
    except ImportError:  # an older stable-baselines3
        from stable_baselines3.common.utils import get_schedule_fn

        return get_schedule_fn(float(value))
    return ConstantSchedule(float(value))


def set_learning_rate(model, value: float) -> None:
    """Train ``model`` (SB3 SAC/TQC) at the constant learning rate ``value`` from its next
    gradient step on: SB3 sets every optimizer's rate from ``lr_schedule`` in ``train``."""
    model.learning_rate = float(value)
    model.lr_schedule = constant_schedule(value)


def actor_shapes(model) -> tuple[list, list, str]:
    """The actor's dense layers (torch modules) in the shared order: hidden, mean, log-std;
    their (out, in) shapes; the activation name."""
    import torch

    actor = model.policy.actor
    if getattr(actor, "use_sde", False):
        raise FinetuneError("fine-tuning does not support gSDE actors")
    hidden = [m for m in actor.latent_pi if isinstance(m, torch.nn.Linear)]
    acts = {type(m).__name__ for m in actor.latent_pi if not isinstance(m, torch.nn.Linear)}
    names = {"ReLU": "relu", "Tanh": "tanh"}
    if len(acts) > 1 or not acts <= set(names):
        raise FinetuneError(f"fine-tuning supports ReLU or Tanh actors, got {sorted(acts)}")
    layers = [*hidden, actor.mu, actor.log_std]
    return (
        layers,
        [tuple(m.weight.shape) for m in layers],
        names[next(iter(acts))] if acts else "relu",
    )


def flatten(layers) -> np.ndarray:
    import torch

    with torch.no_grad():
        return (
            torch.cat([t.detach().reshape(-1) for m in layers for t in (m.weight, m.bias)])
            .float()
            .cpu()
            .numpy()
        )


def unflatten(layers, flat: np.ndarray) -> None:
    """Copy ``flat`` (the :func:`flatten` order) into the layers' weights and biases."""
    import torch

    at = 0
    with torch.no_grad():
        for m in layers:
            for t in (m.weight, m.bias):
                n = t.numel()
                t.copy_(
                    torch.from_numpy(np.asarray(flat[at : at + n], dtype=np.float32)).reshape(
                        t.shape
                    )
                )
                at += n
    if at != len(flat):
        raise ValueError(f"{len(flat)} weights for layers that hold {at}")


def _trials_on_arm(controllers: dict, backend, timeout: float) -> dict:
    """The standard trial (paper trajectory from rest at q = 0, ``run_trial``) of each
    controller on ``backend``: L2_T (rad/s), the arm side's deadline misses, missing samples."""
    from dahl_gym import open_arm
    from dahl_gym.runner import run_trial

    results: dict = {}
    arm = open_arm(backend, timeout=timeout)
    try:
        for name, ctrl in controllers.items():
            trial = run_trial(ctrl, arm)
            stats = trial.stats or {}
            results[name] = {"l2t": float(trial.l2t()[0]), "deadline_misses": stats.get("deadline_misses"),
                             "missing": trial.missing, "scored_on": trial.scored_on}  # fmt: skip
    finally:
        arm.close()
    return results


def _interrupt_once(signum, frame) -> None:
    """SIGINT handler: KeyboardInterrupt once, then ignore SIGINT, so that a second one (the
    terminal's and the parent's both arrive) cannot interrupt the arm's disarm."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    raise KeyboardInterrupt


def _trials_entry(controllers: dict, backend, timeout: float, cpus, rt_priority, conn) -> None:
    """A child process's entry point: pinned to ``cpus`` and at SCHED_FIFO ``rt_priority`` (as
    the actor is; best effort, what could not be set is reported), the trials on the arm."""
    signal.signal(
        signal.SIGINT, _interrupt_once
    )  # Ctrl-C (ours, or forwarded by the parent): the trial disarms the arm
    from .actor import place_process

    loop: dict = {
        "pid": os.getpid(),
        **{f"{k}_error": v for k, v in place_process(cpus, rt_priority).items()},
    }
    loop["cpus"] = sorted(os.sched_getaffinity(0))
    loop["fifo"] = os.sched_getscheduler(0) == os.SCHED_FIFO
    try:
        conn.send({"results": _trials_on_arm(controllers, backend, timeout), "loop": loop})
    except BaseException as exc:  # noqa: BLE001 - reported to the parent, which raises it
        conn.send(
            {
                "error": f"{type(exc).__name__}: {exc}",
                "traceback": traceback.format_exc(),
                "loop": loop,
            }
        )
    finally:
        conn.close()


def evaluate_controllers(controllers: dict, backend, sim_scenario=None, timeout: float = 2.0, cpus=None,
                         rt_priority: int | None = None) -> dict:  # fmt: skip
    """L2_T (rad/s) of each controller on the paper trajectory: on ``backend`` (the standard
    trial from rest at q = 0, ``run_trial``) and, with ``sim_scenario``, on that simulated rig.

    With ``cpus`` or ``rt_priority`` (the actor's ``--actor-cpus`` and ``--actor-rt-priority``)
    the trials on the arm run in a child process pinned and prioritized as the fine-tuning
    loop is, so that they are timed as the loop is (a niced or busy parent misses deadlines a
    real-time loop does not); each result's ``"loop"`` then says where it ran (CPUs, FIFO)."""
    if cpus or rt_priority is not None:
        ctx = mp.get_context("spawn")
        receiver, sender = ctx.Pipe(duplex=False)
        child = ctx.Process(target=_trials_entry, args=(controllers, backend, timeout, list(cpus or []), rt_priority, sender),
                            name="dahl-gym-trials", daemon=True)  # fmt: skip
        child.start()
        sender.close()
        try:
            try:
                message = receiver.recv()
            except EOFError:
                message = {
                    "error": f"the trials' process ended without a result (exit code {child.exitcode})"
                }
            except (
                BaseException
            ):  # Ctrl-C here: the child ends its trial at zero torque before we go on
                if child.is_alive():
                    os.kill(child.pid, signal.SIGINT)
                raise
        finally:
            child.join(10.0)
            if child.is_alive():
                child.terminate()
                child.join(5.0)
        if "error" in message:
            raise RuntimeError(f"trials on {backend}: {message['error']}")
        results = message["results"]
        for entry in results.values():
            entry["loop"] = message["loop"]
    else:
        results = _trials_on_arm(controllers, backend, timeout)
    if sim_scenario is not None:
        from dahl_gym.runner import run_trial
        from dahl_gym.scenarios import get_scenario

        scenario = get_scenario(sim_scenario)
        for name, ctrl in controllers.items():
            results[name]["sim_l2t"] = float(run_trial(ctrl, scenario).l2t()[0])
    return results


def actor_config(
    cfg: FinetuneConfig,
    meta: dict,
    shapes: list,
    activation: str,
    torque_penalty: float = 1e-6,
    action_rate_penalty: float = 0.0,
) -> dict:
    """The actor's configuration (a plain dict: it crosses into the actor's process)."""
    return {
        "backend": cfg.backend, "timeout": cfg.timeout, "metadata": meta, "shapes": shapes, "activation": activation,
        "seed": cfg.seed, "arm_seconds": cfg.minutes * 60.0, "episode_duration": cfg.episode_duration,
        "reference": cfg.reference, "eval_every": cfg.eval_every, "eval_reference": cfg.eval_reference,
        "validation_seed": cfg.validation_seed, "homing_allowance": cfg.homing_allowance, "velocity_envelope": cfg.velocity_envelope,
        "torque_envelope": cfg.torque_envelope, "torque_penalty": torque_penalty, "action_rate_penalty": action_rate_penalty, "start_pose": list(cfg.start_pose),
        "homing": {"settle_timeout": cfg.settle_timeout, "hold_window": cfg.hold_window},
        "arm_seed": cfg.arm_seed, "sync_every": cfg.sync_every, "cpus": list(cfg.actor_cpus) if cfg.actor_cpus else None, "rt_priority": cfg.actor_rt_priority,
    }  # fmt: skip


def layout_for(cfg: FinetuneConfig, obs_size: int, shapes: list, action_period: int) -> S.Layout:
    """Shared tables big enough for ``cfg.minutes`` of arm time."""
    capacity = (
        int(cfg.minutes * 60 / (action_period * SAMPLE_PERIOD) * 1.05)
        + 4 * int(cfg.episode_duration * 1000 / action_period)
        + 64
    )
    return S.Layout(obs_size, S.actor_layout(shapes), capacity, int(cfg.minutes * 60 / 1.0) + 64)


class Finetuner:
    """One fine-tuning run (see the module docstring); :meth:`run` returns the summary."""

    def __init__(self, config: FinetuneConfig) -> None:
        config.validate()
        self.out = Path(config.out)
        self.run_dir, self.zip_path, self.run_config = resolve_source(config.source, config.which)
        if config.reference is None:  # the family the policy was trained and chosen on, held out
            from ..training import eval_reference_for

            config = replace(
                config,
                reference=eval_reference_for(
                    str(self.run_config.get("reference", "family-heldout"))
                ),
            )
        self.cfg = config
        if config.sim_scenario is not None:
            from dahl_gym.params import ParameterError
            from dahl_gym.scenarios import get_scenario

            try:
                get_scenario(config.sim_scenario)
            except (ParameterError, ValueError, OSError) as exc:
                raise FinetuneError(f"--sim-scenario: {exc}") from None
        from baselines import is_controller_name

        for name in config.baselines:
            if not is_controller_name(name):
                raise FinetuneError(f"--baselines: unknown controller {name!r}")
        self._stop = False
        self._interrupts = 0

    # --- signals ------------------------------------------------------------------------------
    def _on_sigint(self, signum, frame) -> None:
        self._interrupts += 1
        self._stop = True
        if (
            self._interrupts > 2
        ):  # a third Ctrl-C: quit now (the actor still ends its session at zero torque)
            raise KeyboardInterrupt

    # --- the run --------------------------------------------------------------------------------
    def run(self) -> dict:
        import torch
        from stable_baselines3.common.utils import set_random_seed

        from ..controller import ResidualController

        cfg, out = self.cfg, self.out
        out.mkdir(parents=True, exist_ok=True)
        (out / "checkpoints").mkdir(exist_ok=True)
        torch.set_num_threads(1)
        set_random_seed(cfg.seed)
        model, meta, start_policy = self._load_start()
        batch_size = cfg.batch_size or int(model.batch_size)
        reward_scale = float(self.run_config.get("training", {}).get("reward_scale", 1.0))
        summary: dict = {
            "algo": self.run_config["algo"],
            "source": str(self.run_dir),
            "backend": cfg.backend,
            "seed": cfg.seed,
        }
        if cfg.evaluate:
            summary["before"] = self._evaluate(
                {"policy": ResidualController(start_policy)}, with_baselines=True
            )

        layers, shapes, activation = actor_shapes(model)
        period = int(meta["action_period"])
        layout = layout_for(cfg, int(model.observation_space.shape[0]), shapes, period)
        shared = S.SharedState.create(layout)
        buffer = self._replay_buffer(model, layout.capacity, reward_scale)
        shared.publish(flatten(layers))
        actor, receiver, sender = self._actor_process(meta, shapes, activation, layout, shared)
        previous = signal.signal(signal.SIGINT, self._on_sigint)
        report: dict = {}
        stats = _Progress()
        try:
            actor.start()
            sender.close()
            self._place_learner()  # after the actor started: it keeps its priority and CPUs
            stats = self._learn(
                model, shared, buffer, layers, meta, reward_scale, batch_size, period, actor
            )
        finally:
            # whatever happened here, the actor ends its session (zero torque)
            shared.control[S.C_STOP] = 1
            report = self._actor_report(receiver, actor)
            signal.signal(signal.SIGINT, previous)
            self._drain(shared, buffer, stats, reward_scale, until=None)
            episodes = self._episodes(shared, period)
            control = shared.control.copy()
            best = shared.best.copy() if control[S.C_BEST_EPISODE] > 0 else None
            final = self._save(
                model, meta, layers, stats, final=True, kept=self._kept(episodes, control, best)
            )
            shared.close()
        summary.update(self._summarize(stats, control, report, episodes))
        summary["final_model"] = str(final)
        summary["kept"] = self._kept_info
        if cfg.evaluate and not summary.get("fault") and not report.get("error"):
            self._evaluate_after(summary)
        write_summary(out / "summary.json", summary)
        try:
            from .report import plot_runs

            plot_runs([out], out / "curve.png")
        except Exception as exc:  # noqa: BLE001 - a figure must not fail a finished run
            summary["curve_error"] = str(exc)
        return summary

    def _load_start(self):
        """(model, policy metadata, the starting policy): the run's model with the learner's
        options, its deterministic export saved as policy_start.npz, and config.json."""
        from ..training import (
            fast_learner,
            load_run_policy,
            policy_from_model,
            versions,
        )

        cfg, out = self.cfg, self.out
        algo = self.run_config["algo"]
        model = load_torch_model(self.run_config, self.zip_path)
        if self.run_config.get("training", {}).get("fast_learner"):
            fast_learner(model)
        if cfg.learning_rate is not None:
            set_learning_rate(model, cfg.learning_rate)
        meta = dict(load_run_policy(self.run_dir, str(self.zip_path)).metadata)
        meta["finetune"] = {"source": str(self.run_dir), "backend": cfg.backend, "seed": cfg.seed}
        start_policy = policy_from_model(model, metadata=meta)
        start_policy.save(out / "policy_start.npz")
        (out / "config.json").write_text(json.dumps({**asdict(self.cfg), "run": str(self.run_dir), "model": str(self.zip_path),
                                                     "algo": algo, "source_backend": self.run_config.get("training", {}).get("backend", "torch"),
                                                     "versions": versions()}, indent=2, default=str))  # fmt: skip
        return model, meta, start_policy

    def _replay_buffer(self, model, capacity: int, reward_scale: float):
        """The model's replay buffer, room for every arm transition and the simulated seed
        (added now); the model's logger writes to out/tb."""
        from stable_baselines3.common.buffers import ReplayBuffer
        from stable_baselines3.common.logger import configure

        from ..training import tensorboard_available

        buffer = ReplayBuffer(capacity + self.cfg.sim_buffer + 16, model.observation_space, model.action_space,
                              device="cpu", n_envs=1, handle_timeout_termination=False)  # fmt: skip
        model.replay_buffer = buffer
        if self.cfg.sim_buffer:
            self._seed_buffer(model, buffer, reward_scale)
        formats = (["tensorboard"] if tensorboard_available() else []) + ["csv"]
        model.set_logger(configure(str(self.out / "tb"), formats))
        return buffer

    def _actor_process(self, meta, shapes, activation, layout, shared):
        """(the actor process, not started; the pipe end its report arrives on; the actor's end)."""
        env = self.run_config.get("env", {})
        actor_cfg = actor_config(self.cfg, meta, shapes, activation, env.get("torque_penalty", 1e-6),
                                 env.get("action_rate_penalty", 0.0))  # fmt: skip
        ctx = mp.get_context("spawn")
        receiver, sender = ctx.Pipe(duplex=False)
        actor = ctx.Process(
            target=_actor_entry,
            args=(actor_cfg, layout, shared.names, sender),
            name="dahl-gym-actor",
            daemon=True,
        )
        return actor, receiver, sender

    def _place_learner(self) -> None:
        """The learner's OS priority (``learner_nice``) and CPUs (``learner_cpus``)."""
        cfg = self.cfg
        if cfg.learner_nice:
            try:
                os.nice(int(cfg.learner_nice))
            except OSError:
                pass
        if cfg.learner_cpus:
            try:
                os.sched_setaffinity(0, set(cfg.learner_cpus))
            except (OSError, ValueError) as exc:
                print(
                    f"dahl-gym finetune: warning: cannot pin the learner to CPU(s) {cfg.learner_cpus}: {exc}"
                )

    @staticmethod
    def _actor_report(receiver, actor) -> dict:
        """The actor's last word (fault, error, arm-side statistics); the process joined."""
        report: dict = {}
        if receiver.poll(30.0):
            try:
                report = receiver.recv()
            except EOFError:
                report = {"error": "the actor process ended without a report"}
        actor.join(10.0)
        if actor.is_alive():
            actor.terminate()
            actor.join(5.0)
        return report

    def _evaluate_after(self, summary: dict) -> None:
        """summary["after"]: the kept policy (and the last weights, if they differ) on the
        arm, beside the baselines measured before; summary["change_percent"]."""
        from ..controller import ResidualController
        from ..policy_io import load_policy

        out = self.out
        kept = {"policy": ResidualController(load_policy(out / "policy.npz"))}
        if (
            out / "policy_last.npz"
        ).is_file():  # what keeping the best bought: the last weights too
            kept["last"] = ResidualController(load_policy(out / "policy_last.npz"))
        summary["after"] = self._evaluate(kept, with_baselines=False)
        summary["after"].update(
            {k: v for k, v in summary.get("before", {}).items() if k != "policy"}
        )
        b, a = summary["before"]["policy"]["l2t"], summary["after"]["policy"]["l2t"]
        summary["change_percent"] = 100.0 * (a / b - 1.0)

    def _evaluate(self, controllers: dict, with_baselines: bool) -> dict:
        from baselines import make_controller

        cfg = self.cfg
        if with_baselines:
            controllers = {**controllers, **{name: make_controller(name) for name in cfg.baselines}}
        return evaluate_controllers(controllers, cfg.backend, cfg.sim_scenario, cfg.timeout, cpus=cfg.actor_cpus,
                                    rt_priority=cfg.actor_rt_priority)  # timed as the loop is  # fmt: skip

    def _seed_buffer(self, model, buffer, reward_scale: float) -> None:
        """Simulated transitions of the starting policy (stochastic, as SAC explores) on the
        run's training scenario and references."""
        from ..training import ENV_KEYS, make_venv

        rc = self.run_config
        env = {k: v for k, v in rc["env"].items() if k in ENV_KEYS}
        venv = make_venv(
            rc["baseline"], rc["scenario"], rc["reference"], 4, env, rc.get("baseline_gains")
        )
        venv.seed(self.cfg.seed + 7)
        obs = venv.reset()
        added = 0
        while added < self.cfg.sim_buffer:
            action, _ = model.predict(obs, deterministic=False)
            next_obs, reward, done, infos = venv.step(action)
            for i in range(len(action)):
                if added >= self.cfg.sim_buffer:
                    break
                final = infos[i].get("terminal_observation") if done[i] else None
                terminated = bool(done[i]) and not infos[i].get("TimeLimit.truncated", False)
                buffer.add(obs[i : i + 1], (final if final is not None else next_obs[i])[None], action[i : i + 1],
                           np.array([reward[i] * reward_scale]), np.array([terminated]), [{}])  # fmt: skip
                added += 1
            obs = next_obs
        venv.close()

    def _drain(self, shared, buffer, stats, reward_scale: float, until: int | None) -> int:
        c = shared.control
        end = int(c[S.C_TRANSITIONS]) if until is None else min(until, int(c[S.C_TRANSITIONS]))
        col = shared.layout.columns()
        table = shared.transitions
        while stats.added < end:
            row = table[stats.added]
            buffer.add(row[col["obs"]][None].astype(np.float32), row[col["next_obs"]][None].astype(np.float32),
                       row[col["action"]][None].astype(np.float32), np.array([row[col["reward"]] * reward_scale]),
                       np.array([row[col["terminated"]] > 0.5]), [{}])  # fmt: skip
            stats.added += 1
        return stats.added

    def _learn(
        self, model, shared, buffer, layers, meta, reward_scale, batch_size, period, actor
    ) -> _Progress:
        """The learner's loop until the actor is done: drain, train, publish; checkpoints,
        logs and the bar by arm time. Lockstep (``sync_every``): one round per barrier."""
        cfg, c = self.cfg, shared.control
        loop = _Loop(model, shared, buffer, layers, reward_scale, batch_size, _Progress(),
                     next_checkpoint=cfg.checkpoint_every, next_log=time.monotonic())  # fmt: skip
        while c[S.C_ACTOR_STATE] == S.ACTOR_STARTING:  # the HELLO and the first homing
            if self._stop or not actor.is_alive():
                return loop.stats
            time.sleep(0.01)
        one_pass = (
            self._lockstep_pass
            if c[S.C_MODE] == S.MODE_LOCKSTEP and cfg.sync_every > 0
            else self._free_pass
        )
        bar = self._bar()
        try:
            while True:
                state = int(c[S.C_ACTOR_STATE])
                if self._stop:
                    c[S.C_STOP] = 1
                arm_s = int(c[S.C_ARM_SAMPLE]) * SAMPLE_PERIOD
                finished = state in (S.ACTOR_DONE, S.ACTOR_FAILED) or not actor.is_alive()
                after = one_pass(loop, finished, arm_s)
                if after == _DONE:
                    break
                if after == _AGAIN:
                    continue
                self._on_arm_time(loop, arm_s, meta, period, bar)
        finally:
            c[S.C_LEARNER] = S.LEARNER_IDLE
            if bar is not None:
                bar.n = min(int(int(c[S.C_ARM_SAMPLE]) * SAMPLE_PERIOD), bar.total)
                bar.close()
            self._log(
                model.logger, shared, loop.stats, int(c[S.C_ARM_SAMPLE]) * SAMPLE_PERIOD, period
            )
        return loop.stats

    def _lockstep_pass(self, loop: _Loop, finished: bool, arm_s: float) -> str:
        """At the next barrier: train on exactly the transitions before it, publish, ack."""
        cfg, c = self.cfg, loop.shared.control
        barrier_end = loop.barrier * cfg.sync_every
        if int(c[S.C_TRANSITIONS]) >= barrier_end:
            self._drain(loop.shared, loop.buffer, loop.stats, loop.reward_scale, until=barrier_end)
            if loop.stats.added >= cfg.learning_starts and cfg.utd > 0:
                c[S.C_LEARNER] = S.LEARNER_TRAINING
                steps = int(round(cfg.utd * cfg.sync_every))
                loop.model.train(gradient_steps=steps, batch_size=loop.batch_size)
                loop.stats.gradient_steps += steps
                loop.shared.publish(flatten(loop.layers))
            c[S.C_ACK] = loop.barrier
            loop.barrier += 1
        elif finished or self._stop:
            self._drain(loop.shared, loop.buffer, loop.stats, loop.reward_scale, until=None)
            if finished:
                return _DONE
            time.sleep(0.001)
        else:
            time.sleep(0.0002)
        return _ON

    def _free_pass(self, loop: _Loop, finished: bool, arm_s: float) -> str:
        """Real time: drain what came, then a chunk of gradient steps, a quiet window or a nap."""
        cfg, c, stats = self.cfg, loop.shared.control, loop.stats
        self._drain(loop.shared, loop.buffer, stats, loop.reward_scale, until=None)
        if finished:
            return _DONE
        if cfg.pause is not None and not loop.paused and arm_s >= cfg.pause[0]:
            loop.paused = True
            time.sleep(cfg.pause[1])  # a learner that stalls (tests): the loop must not notice
            return _AGAIN
        quiet = cfg.quiet_for > 0 and (arm_s % cfg.quiet_every) < cfg.quiet_for
        if self._stop:
            time.sleep(0.01)
        elif quiet:
            c[S.C_LEARNER] = S.LEARNER_QUIET
            time.sleep(0.02)
        elif stats.added < cfg.learning_starts or cfg.utd == 0:
            c[S.C_LEARNER] = S.LEARNER_IDLE
            time.sleep(0.02)
        else:
            c[S.C_LEARNER] = S.LEARNER_TRAINING
            target = int(cfg.utd * (stats.added - cfg.learning_starts)) + 1
            todo = min(cfg.chunk, target - stats.gradient_steps)
            if todo > 0:
                self._train(loop.model, todo, loop.batch_size)
                stats.gradient_steps += todo
                loop.shared.publish(flatten(loop.layers))
            else:
                time.sleep(0.005)
        return _ON

    def _on_arm_time(self, loop: _Loop, arm_s: float, meta, period, bar) -> None:
        """A checkpoint every ``checkpoint_every`` arm s; logs and the bar every 2 s of wall clock."""
        if arm_s >= loop.next_checkpoint and not self._stop:
            loop.next_checkpoint += self.cfg.checkpoint_every
            self._save(loop.model, meta, loop.layers, loop.stats, final=False)
        now = time.monotonic()
        if now >= loop.next_log:
            loop.next_log = now + 2.0
            self._log(loop.model.logger, loop.shared, loop.stats, arm_s, period)
            if bar is not None:
                bar.n = min(int(arm_s), bar.total)
                bar.set_postfix_str(self._postfix(loop.shared, loop.stats), refresh=False)
                bar.refresh()

    def _train(self, model, steps: int, batch_size: int) -> None:
        """``steps`` gradient steps; under ``learner_duty`` < 1 one at a time (or the target
        network's update interval at a time), each followed by a sleep of (1 - duty) / duty of
        its own length, so the learner's CPU is idle in short,
        frequent gaps (on a VM the loop's CPU stalls less then: ``benchmarks.coupling``)."""
        duty = self.cfg.learner_duty
        if duty >= 1.0:
            model.train(gradient_steps=steps, batch_size=batch_size)
            return
        rest = (1.0 - duty) / duty
        per_call = max(
            1, int(getattr(model, "target_update_interval", 1))
        )  # SB3 counts the target's interval within a call
        done = 0
        while done < steps:
            n = min(per_call, steps - done)
            t0 = time.perf_counter()
            model.train(gradient_steps=n, batch_size=batch_size)
            done += n
            time.sleep((time.perf_counter() - t0) * rest)

    def _bar(self):
        if not self.cfg.progress:
            return None
        from tqdm.auto import tqdm

        return tqdm(
            total=int(round(self.cfg.minutes * 60)),
            unit="s",
            desc="fine-tuning (arm s)",
            dynamic_ncols=True,
        )

    @staticmethod
    def _miss_rates(c) -> tuple[float, float]:
        rate = lambda p, m: 100.0 * m / p if p else float("nan")  # noqa: E731
        return rate(c[S.C_PERIODS_LEARNING], c[S.C_MISSES_LEARNING]), rate(
            c[S.C_PERIODS_QUIET], c[S.C_MISSES_QUIET]
        )

    def _postfix(self, shared, stats) -> str:
        c = shared.control
        learning, quiet = self._miss_rates(c)
        last = self._last_l2t(shared)
        return (
            f"{stats.added} transitions, {stats.gradient_steps} grad steps, {int(c[S.C_CUTS])} cuts, "
            f"misses {_rate(learning)} learning / {_rate(quiet)} quiet"
            + (f", {self.cfg.eval_reference} L2_T {last:.4f}" if last is not None else "")
        )  # the episodes' reference

    @staticmethod
    def _last_l2t(shared) -> float | None:
        n = int(shared.control[S.C_EPISODES])
        rows = shared.episodes[:n]
        evals = rows[rows[:, S.E_KIND] == S.EPISODE_EVAL]
        return float(evals[-1, S.E_L2T]) if len(evals) else None

    def _log(self, logger, shared, stats, arm_s, period) -> None:
        c = shared.control
        learning, quiet = self._miss_rates(c)
        n = int(c[S.C_EPISODES])
        rows = shared.episodes[:n]
        logger.record("arm/minutes", arm_s / 60.0)
        logger.record("arm/episodes", n)
        logger.record("arm/cuts", int(c[S.C_CUTS]))
        logger.record("arm/homing_s", int(c[S.C_HOMING_SAMPLES]) * SAMPLE_PERIOD)
        logger.record("arm/miss_percent_learning", learning)
        logger.record("arm/miss_percent_quiet", quiet)
        logger.record("learner/gradient_steps", stats.gradient_steps)
        logger.record("learner/transitions", stats.added)
        train = rows[rows[:, S.E_KIND] == S.EPISODE_TRAIN]
        if len(train):
            logger.record("rollout/train_l2t", float(train[-1, S.E_L2T]))
        last = self._last_l2t(shared)
        if last is not None:
            logger.record(
                f"eval/{self.cfg.eval_reference}_l2t", last
            )  # the evaluation episodes' reference: validation or paper
        logger.dump(step=stats.added)

    def _kept(self, episodes: list, control, best) -> np.ndarray | None:
        """The weights to export as the fine-tuned policy (None: the last ones); sets
        ``_kept_info`` (which episode, its arm time and L2_T, for the summary)."""
        self._kept_info = {"rule": self.cfg.keep, "reference": self.cfg.eval_reference}
        index = int(control[S.C_BEST_EPISODE]) - 1
        if self.cfg.keep != "best" or best is None or not 0 <= index < len(episodes):
            self._kept_info["episode"] = (
                None  # the last weights (nothing was evaluated whole, or --keep last)
            )
            return None
        e = episodes[index]
        last_eval = max(i for i, x in enumerate(episodes) if x["kind"] == "eval")
        self._kept_info.update({"episode": index, "arm_minutes": e["end_min"], "l2t": e["l2t"], "version": e["version"],
                                "is_last_evaluation": index == last_eval})  # fmt: skip
        return best

    def _save(
        self, model, meta, layers, stats, final: bool, kept: np.ndarray | None = None
    ) -> Path:
        from ..training import policy_from_model

        out = self.out
        meta = {**meta, "steps": int(model.num_timesteps), "finetune": {**meta.get("finetune", {}), "transitions": stats.added,
                                                                        "gradient_steps": stats.gradient_steps}}  # fmt: skip
        policy = policy_from_model(model, metadata=meta)
        if final:
            path = out / "final_model.zip"
            model.save(
                path
            )  # the last weights and critics: what a further fine-tuning continues from
            if kept is None:
                policy.save(out / "policy.npz")
                return path
            policy.save(out / "policy_last.npz")
            last = flatten(layers)
            unflatten(layers, kept)
            try:
                meta["finetune"]["kept"] = dict(self._kept_info)
                policy_from_model(model, metadata=meta).save(out / "policy.npz")
            finally:
                unflatten(layers, last)
            return path
        name = f"ft_{stats.added}_steps"
        model.save(out / "checkpoints" / f"{name}.zip")
        policy.save(out / "checkpoints" / f"{name}.npz")
        (out / "checkpoints" / "latest.json").write_text(
            json.dumps({"checkpoint": f"{name}.zip", "transitions": stats.added})
        )
        return out / "checkpoints" / f"{name}.zip"

    def _episodes(self, shared, period) -> list[dict]:
        n = int(shared.control[S.C_EPISODES])
        rows = shared.episodes[:n].copy()
        lines = ["kind,start_min,end_min,l2t,cut,homing_s,misses,version"]
        episodes = []
        for r in rows:
            e = {"kind": "eval" if r[S.E_KIND] == S.EPISODE_EVAL else "train", "start_min": r[S.E_START] / 60000.0,
                 "end_min": r[S.E_END] / 60000.0, "l2t": float(r[S.E_L2T]), "cut": bool(r[S.E_CUT]),
                 "homing_s": r[S.E_HOMING] / 1000.0, "misses": int(r[S.E_MISSES]), "version": int(r[S.E_VERSION])}  # fmt: skip
            episodes.append(e)
            lines.append(
                ",".join(
                    str(e[k])
                    for k in (
                        "kind",
                        "start_min",
                        "end_min",
                        "l2t",
                        "cut",
                        "homing_s",
                        "misses",
                        "version",
                    )
                )
            )
        (self.out / "episodes.csv").write_text("\n".join(lines) + "\n")
        return episodes

    def _summarize(self, stats, c, report, episodes) -> dict:
        learning, quiet = self._miss_rates(c)
        arm_stats = report.get("arm_stats") or {}
        evals = [e for e in episodes if e["kind"] == "eval"]
        return {
            "arm_minutes": int(c[S.C_ARM_SAMPLE]) / 60000.0,
            "transitions": stats.added,
            "gradient_steps": stats.gradient_steps,
            "episodes": len(episodes),
            "cuts": int(c[S.C_CUTS]),
            "homing_minutes": int(c[S.C_HOMING_SAMPLES]) / 60000.0,
            "homing_unsettled": int(c[S.C_UNSETTLED]),
            "rejected_weights": int(c[S.C_REJECTED_WEIGHTS]),
            "mode": {S.MODE_REALTIME: "realtime", S.MODE_LOCKSTEP: "lockstep"}.get(
                int(c[S.C_MODE]), "unknown"
            ),
            "deadline_misses": {
                "learning": {
                    "periods": int(c[S.C_PERIODS_LEARNING]),
                    "misses": int(c[S.C_MISSES_LEARNING]),
                    "percent": learning,
                },
                "quiet": {
                    "periods": int(c[S.C_PERIODS_QUIET]),
                    "misses": int(c[S.C_MISSES_QUIET]),
                    "percent": quiet,
                },
                "other": {"periods": int(c[S.C_PERIODS_OTHER]), "misses": int(c[S.C_MISSES_OTHER])},
                "ratio": learning / quiet if quiet and quiet > 0 else None,
                "arm_side_total": arm_stats.get("deadline_misses"),
                "arm_side_periods": arm_stats.get("periods"),
            },
            "fault": report.get("fault"),
            "error": report.get("error"),
            "interrupted": bool(self._stop),
            "eval_curve": [(e["end_min"], e["l2t"]) for e in evals],
        }


@dataclass
class _Progress:
    added: int = 0
    gradient_steps: int = 0


# What one pass of the learner's loop asks of the loop: go on, start the next pass at once
# (skipping checkpoints and logs), or stop (the actor is done).
_ON, _AGAIN, _DONE = "on", "again", "done"


@dataclass
class _Loop:
    """What the learner's loop carries from one pass to the next."""

    model: object
    shared: S.SharedState
    buffer: object
    layers: list
    reward_scale: float
    batch_size: int
    stats: _Progress
    next_checkpoint: float  # arm s
    next_log: float  # time.monotonic() s
    barrier: int = 1  # lockstep: the next barrier, in units of sync_every transitions
    paused: bool = False


def _actor_entry(config, layout, names, conn) -> None:
    from .actor import run_actor

    run_actor(config, layout, names, conn)


def finetune(**kwargs) -> dict:
    """:class:`Finetuner` (``FinetuneConfig(**kwargs)``).run()."""
    return Finetuner(FinetuneConfig(**kwargs)).run()
