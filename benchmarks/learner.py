"""The learner's speed behind ``python -m benchmarks``: agent steps/s of a training run's loop.

An agent step is one env step of one row of the batched training env, as in a run's
``summary.json`` (``agent_steps_per_s``); it includes the env, the rollout's actions and
the gradient steps (SAC's defaults: one per ``n_envs`` = 4 agent steps, UTD 0.25).

:func:`compare` builds one model per setting (same seed, same hyperparameter file, the
settings as ``--hp`` overrides), fills each past ``learning_starts`` untimed, then times
them in alternating slices of the same length, so a change of the machine's load in the
middle of the run falls on both alike. :data:`PREVIOUS` is what the files said before
``fast_learner`` and the fused Adam (``policy_kwargs.optimizer_kwargs``) became their
defaults; the files' own settings are "now". Nothing here changes the learning itself:
tests/test_agents.py checks that ``fast_learner`` makes the same updates bit for bit.
"""

from __future__ import annotations

import time

#: The learner settings before this benchmark's row was added (as ``--hp`` overrides).
PREVIOUS = {"backend": "torch", "policy_kwargs.net_arch": [256, 256], "fast_learner": False,
            "policy_kwargs.optimizer_kwargs": None}  # fmt: skip
#: sac.yml's learner when issue 32 was opened: SB3 (torch) with ``fast_learner`` and fused Adam,
#: 256x256, batch 256, one gradient step per 4 agent steps; the speed-up target is against it.
ISSUE_32_START = {"backend": "torch", "policy_kwargs.net_arch": [256, 256], "batch_size": 256, "gradient_steps": 1,
                  "n_envs": 4}  # fmt: skip
#: The same learner on the JAX backend (SBX), to tell the framework's share from the network's.
JAX_SAME_NETWORK = {**ISSUE_32_START, "backend": "jax"}
#: Tiny networks and buffers for ``--quick`` (the numbers mean nothing).
QUICK_OVERRIDES = {
    "policy_kwargs.net_arch": [16, 16],
    "learning_starts": 50,
    "batch_size": 32,
    "buffer_size": 2000,
    "n_envs": 2,
}


def backend_available(name: str) -> bool:
    """Whether the learner backend ``name`` (torch, jax) can be imported here."""
    try:
        if name == "jax":
            import agents.jax_backend  # noqa: F401
        else:
            import agents.training  # noqa: F401
    except ImportError:
        return False
    return True


def _model(algo: str, overrides: dict, seed: int, scenario: str):
    import torch

    from agents.hyperparams import load_hyperparams, split_hyperparams
    from agents.training import TimedVecEnv, build_model, make_venv

    hp = load_hyperparams(algo, overrides)
    sb3, training, env = split_hyperparams(hp)
    torch.set_num_threads(int(training.get("torch_threads", 1)))
    venv = TimedVecEnv(make_venv("pd-dahl", scenario, "family-heldout", int(training.get("n_envs", 4)), env),
                       training.get("reward_scale", 1.0))  # fmt: skip
    return build_model(algo, venv, sb3, training, seed=seed, tensorboard_log=None), int(
        training.get("torch_threads", 1)
    )


def compare(settings: dict[str, dict], algo: str = "sac", seconds: float = 25.0, slices: int = 5, seed: int = 0,
            extra: dict | None = None, scenario: str = "lab,randomized") -> dict[str, dict]:  # fmt: skip
    """``{name: {steps, gradient_steps, wall_s, cpu_s, steps_per_s, steps_per_cpu_s, threads}}``
    of ``algo`` under each setting (``--hp`` overrides on top of ``extra``), ``seconds`` of
    training each, timed in ``slices`` alternating slices."""
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    class Until(BaseCallback):
        def __init__(self, deadline: float) -> None:
            super().__init__()
            self.deadline = deadline

        def _on_step(self) -> bool:
            return time.perf_counter() < self.deadline

    models, results = {}, {}
    for name, overrides in settings.items():
        model, threads = _model(algo, {**(extra or {}), **overrides}, seed, scenario)
        # Untimed: past learning_starts and the first gradient steps (allocations, warm caches).
        model.learn(model.learning_starts + 8 * model.n_envs, reset_num_timesteps=False)
        models[name] = (model, threads)
        results[name] = {
            "steps": 0,
            "gradient_steps": 0,
            "wall_s": 0.0,
            "cpu_s": 0.0,
            "threads": threads,
        }
    for _ in range(max(1, slices)):
        for name, (model, threads) in models.items():
            torch.set_num_threads(threads)
            steps, updates = model.num_timesteps, model._n_updates
            cpu, wall = time.process_time(), time.perf_counter()
            model.learn(
                10**12, callback=Until(wall + seconds / max(1, slices)), reset_num_timesteps=False
            )
            r = results[name]
            r["wall_s"] += time.perf_counter() - wall
            r["cpu_s"] += time.process_time() - cpu
            r["steps"] += model.num_timesteps - steps
            r["gradient_steps"] += model._n_updates - updates
    for r in results.values():
        r["steps_per_s"] = r["steps"] / max(r["wall_s"], 1e-9)
        r["steps_per_cpu_s"] = r["steps"] / max(r["cpu_s"], 1e-9)
    for model, _ in models.values():
        model.get_env().close()
    return results


def table(results: dict[str, dict], against: dict[str, str], seconds: float) -> str:
    """A Markdown table of :func:`compare`'s ``results``; each row's ratio per CPU second is
    to the row ``against[name]`` (the first setting where not given)."""
    first = next(iter(results))
    lines = [
        f"| setting ({seconds:g} s each, same seed, alternating slices) | agent steps | gradient steps "
        "| agent steps/s (wall) | per CPU second | ratio (per CPU second) |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for name, r in results.items():
        ref = against.get(name, first)
        ratio = r["steps_per_cpu_s"] / results[ref]["steps_per_cpu_s"]
        lines.append(f"| {name} | {r['steps']} | {r['gradient_steps']} | {r['steps_per_s']:.0f} | "
                     f"{r['steps_per_cpu_s']:.0f} | {ratio:.2f}x {name} / {ref} |")  # fmt: skip
    return "\n".join(lines)


def main(argv=None) -> None:
    """``python -m benchmarks.learner --setting NAME [vs=OTHER] KEY=VALUE ... --setting ...``:
    SAC's training loop under each setting (``--hp`` overrides of sac.yml), timed side by side
    in alternating slices in one process, agent steps per CPU second."""
    import os
    import platform

    from agents.hyperparams import parse_overrides

    from . import cli_parser

    parser = cli_parser("benchmarks.learner", __doc__)
    parser.add_argument("--setting", nargs="+", action="append", required=True, metavar="ARG",
                        help="NAME, then optionally vs=OTHER (the row its ratio is to), then --hp overrides "
                             "(e.g. --setting jax64 backend=jax policy_kwargs.net_arch=[64,64])")  # fmt: skip
    parser.add_argument("--algo", default="sac")
    parser.add_argument("--seconds", type=float, default=25.0, help="timed seconds per setting")
    parser.add_argument("--slices", type=int, default=5, help="alternating slices")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scenario", default="lab,randomized")
    args = parser.parse_args(argv)
    settings, against = {}, {}
    for name, *rest in args.setting:
        if name in settings or "=" in name:
            parser.error(f"--setting: a new NAME first, got {name!r}")
        if rest and rest[0].startswith("vs="):
            against[name] = rest.pop(0)[3:]
        settings[name] = parse_overrides(rest)
    for name, ref in against.items():
        if ref not in settings:
            parser.error(f"--setting {name}: vs={ref} names no setting")
    load = os.getloadavg()[0]
    start = time.time()
    results = compare(
        settings, args.algo, args.seconds, args.slices, args.seed, scenario=args.scenario
    )
    print(table(results, against, args.seconds))
    print(f"\n({platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}; {args.algo} on "
          f"{args.scenario}, {args.slices} slices; load average {load:.2f} at start, {os.getloadavg()[0]:.2f} at the "
          f"end; {time.time() - start:.0f} s in all.)")  # fmt: skip


if __name__ == "__main__":
    main()
