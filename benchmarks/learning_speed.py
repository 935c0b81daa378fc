"""Time to a validation level, per variant of a learning-speed sweep (issue 32).

``python -m benchmarks.learning_speed RUNS [--reference VARIANT] [--level L2T] [--max-steps N] [--out FIG.png]``

Reads the runs of ``dahl-gym sweep agents/sweeps/learning-speed.yml`` (each run's
``config.json`` and ``evaluations.json``; a run's variant is the sweep's name for its
hyperparameter set, in its folder name ``<baseline>-<algo>-<variant>-<scenario>-s<seed>``)
and prints, per variant (the mean over its seeds), on the validation set only:

* the env steps and the CPU seconds of the run (``cpu_s`` of its evaluations: the process's
  CPU time, the time the run takes on a core of its own) and their ratio;
* the best validation L2_T (rad/s) and the last;
* the env steps and CPU minutes until an evaluation first reaches ``level`` (default: the
  reference variant's best validation L2_T, so the reference reaches it at its own end)
  and the speed-up against the reference in CPU time to that level.

With ``--out`` a figure: validation L2_T against CPU minutes and against env steps, one
line per variant. The machine's load changes wall clocks, not CPU seconds much: that is why
the CPU time is the clock here (say the load when you report it).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from dahl_gym.cli_options import add_string

from . import cli_parser


def variant_of(run: Path, config: dict) -> str:
    """The sweep's variant name of ``run`` (its folder: ``<baseline>-<algo>-<variant>-<scenario>-s<seed>``)."""
    head = f"{config['baseline']}-{config['algo']}-"
    tail = f"-{config['scenario']}-s{config['seed']}"
    name = run.name
    if name.startswith(head) and name.endswith(tail) and len(name) > len(head) + len(tail):
        return name[len(head) : -len(tail)]
    return name


def load_runs(root: str | Path, max_steps: int | None = None) -> dict[str, list[dict]]:
    """``{variant: [{run, steps, cpu_s, l2t, ...}, ...]}`` of every run under ``root``, each
    cut at its evaluations up to ``max_steps`` env steps (None: all): seeded runs stopped
    early agree with full runs up to there, so a table cut at ``max_steps`` is reproducible."""
    root = Path(root)
    runs: dict[str, list[dict]] = {}
    dirs = (
        [root]
        if (root / "config.json").is_file()
        else sorted(p for p in root.iterdir() if (p / "config.json").is_file())
    )
    if not dirs:
        raise SystemExit(f"{root}: no training runs (no */config.json)")
    for d in dirs:
        evals_path = d / "evaluations.json"
        if not evals_path.is_file():
            continue
        config = json.loads((d / "config.json").read_text())
        evals = [
            e
            for e in json.loads(evals_path.read_text())
            if max_steps is None or e["steps"] <= max_steps
        ]
        if not evals or "cpu_s" not in evals[-1]:
            raise SystemExit(
                f"{d}: its evaluations have no cpu_s (a run made before it was recorded)"
            )
        runs.setdefault(variant_of(d, config), []).append({
            "run": d,
            "config": config,
            "steps": np.array([e["steps"] for e in evals], dtype=float),
            "cpu_s": np.array([e["cpu_s"] for e in evals], dtype=float),
            "l2t": np.array([e["l2t"] for e in evals], dtype=float),
        })  # fmt: skip
    return runs


def first_reach(run: dict, level: float) -> tuple[float, float] | None:
    """(env steps, CPU s) of the first evaluation at or below ``level``; None if none is."""
    hit = np.flatnonzero(run["l2t"] <= level)
    if hit.size == 0:
        return None
    return float(run["steps"][hit[0]]), float(run["cpu_s"][hit[0]])


def _mean(values: list[float]) -> float:
    return float(np.mean(values)) if values else math.nan


def describe(config: dict) -> str:
    hp = config["hyperparams"]
    training = config.get("training", {})
    net = (hp.get("policy_kwargs") or {}).get("net_arch")
    ups = float(hp.get("gradient_steps", 1)) / (
        float(hp.get("train_freq", 1)) * int(training.get("n_envs", 4))
    )
    return f"{training.get('backend', 'torch')}, {net}, batch {hp.get('batch_size')}, {ups:g} updates/agent step"


def table(
    runs: dict[str, list[dict]], reference: str, level: float | None = None
) -> tuple[str, float]:
    """The Markdown table (module docstring) and the level it used."""
    if reference not in runs:
        raise SystemExit(
            f"no runs of the reference variant {reference!r}; variants: {', '.join(runs)}"
        )
    if level is None:
        level = _mean([float(r["l2t"].min()) for r in runs[reference]])
    rows, ref_cpu = [], None
    for name in [reference, *[v for v in runs if v != reference]]:
        group = runs[name]
        reached = [first_reach(r, level) for r in group]
        hits = [x for x in reached if x is not None]
        cpu_to = _mean([c for _, c in hits]) if len(hits) == len(group) else math.nan
        if name == reference:
            ref_cpu = cpu_to
        rows.append((name, group, hits, cpu_to))
    lines = [
        (
            f"| variant (SAC) | settings | seeds | env steps | CPU s | agent steps per CPU s | best validation L2_T | last | "
            f"env steps to {level:.5f} | CPU min to it | speed-up in CPU time to it |"
        ),
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, group, hits, cpu_to in rows:
        steps = _mean([r["steps"][-1] for r in group])
        cpu = _mean([r["cpu_s"][-1] for r in group])
        reach = (
            f"{_mean([s for s, _ in hits]):.0f}"
            if len(hits) == len(group)
            else f"{len(hits)}/{len(group)} seeds reach it"
        )
        speed = (
            f"{ref_cpu / cpu_to:.2f}x"
            if math.isfinite(cpu_to) and ref_cpu and math.isfinite(ref_cpu)
            else "n/a"
        )
        lines.append(
            f"| {name} | {describe(group[0]['config'])} | {len(group)} | {steps:.0f} | {cpu:.0f} | {steps / cpu:.0f} | "
            f"{_mean([r['l2t'].min() for r in group]):.5f} | {_mean([r['l2t'][-1] for r in group]):.5f} | {reach} | "
            f"{cpu_to / 60:.2f} | {speed} |"
        )
    return "\n".join(lines), level


def figure(runs: dict[str, list[dict]], level: float, out: str | Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_cpu, ax_steps) = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for k, (name, group) in enumerate(runs.items()):
        color = f"C{k}"
        for j, r in enumerate(group):
            label = name if j == 0 else None
            ax_cpu.plot(r["cpu_s"] / 60.0, r["l2t"], color=color, label=label)
            ax_steps.plot(r["steps"], r["l2t"], color=color, label=label)
    base = next(iter(runs.values()))[0]["l2t"][0]
    for ax in (ax_cpu, ax_steps):
        ax.axhline(base, color="gray", ls=":", lw=1, label="baseline (fresh policy)")
        ax.axhline(level, color="k", ls="--", lw=1, label=f"level {level:.4f}")
        ax.grid(alpha=0.3)
    ax_cpu.set(
        xlabel="CPU minutes of the run (a core of its own)", ylabel="validation L2_T (rad/s)"
    )
    ax_steps.set(xlabel="env steps")
    ax_cpu.legend(fontsize=8)
    fig.suptitle(
        "SAC on DahlArmResidual-v0: validation L2_T (8 randomized rigs, held-out references)"
    )
    from dahl_gym.figures import save_figure

    return save_figure(fig, out)


def main(argv=None) -> None:
    parser = cli_parser("benchmarks.learning_speed", __doc__)
    parser.add_argument("runs", help="a sweep's out folder (or one run)")
    add_string(parser, "--reference", "torch256", "the variant the speed-up is against")
    parser.add_argument(
        "--level",
        type=float,
        help="validation L2_T level (default: the reference's best)",
    )
    parser.add_argument("--max-steps", type=int, help="cut every run at this many env steps")
    parser.add_argument("--out", metavar="FIG.png", help="also draw the curves")
    args = parser.parse_args(argv)
    runs = load_runs(args.runs, args.max_steps)
    text, level = table(runs, args.reference, args.level)
    print(text)
    if args.out:
        print(f"\nfigure: {figure(runs, level, args.out)}")


if __name__ == "__main__":
    main()
