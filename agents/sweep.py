"""``dahl-gym sweep CONFIG``: seeds x baselines x algorithms x scenarios, then one table.

CONFIG (YAML)::

    out: runs/sweep             # one run folder per job: <out>/<baseline>-<algo>-<scenario>-s<seed>
    seeds: [0, 1, 2, 3, 4]
    baselines: [pd-dahl]
    algos: [sac]
    scenarios: ["lab:2,randomized:2"]   # training scenarios (or mixtures of rows)
    eval_scenario: lab          # model selection during training
    reference: family-heldout
    steps: 1000000              # per job (upper bound)
    budget_min: 15              # per job, wall clock (optional)
    hp: {}                      # overrides for every job (key: value, dotted keys allowed)
    workers: 2                  # local process pool size
    evaluate:                   # the table after training (optional)
      scenarios: [lab, paper, randomized, lab-matched]
      seeds: 5
      baselines: [id-static, id-dahl, pd-static, pd-dahl]

Jobs run on a local process pool (``spawn``) by default, or as Ray tasks on an existing
cluster with ``ray_address`` (``--ray ADDRESS``; Ray is the optional ``ray`` extra).
Each job is :func:`agents.training.train_job`; a finished job's run folder is reused
(``summary.json`` present) unless ``force``.
"""

from __future__ import annotations

import itertools
import json
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from dahl_gym.yamlio import YamlError, load_yaml

from .hyperparams import ALGOS

DEFAULTS: dict[str, Any] = {
    "out": "runs/sweep",
    "seeds": [0],
    "baselines": ["pd-dahl"],
    "algos": ["sac"],
    "scenarios": ["lab,randomized"],
    "eval_scenario": "lab",
    "reference": "family-heldout",
    "steps": None,
    "budget_min": None,
    "hp": {},
    "workers": 2,
    "evaluate": None,
}


class SweepConfigError(ValueError):
    pass


def load_config(path: "str | Path") -> dict:
    path = Path(path)
    if not path.is_file():
        raise SweepConfigError(f"{path}: no such file")
    try:
        data = load_yaml(path) or {}
    except YamlError as exc:
        raise SweepConfigError(str(exc)) from None
    if not isinstance(data, dict):
        raise SweepConfigError(f"{path}: expected a mapping")
    unknown = sorted(set(data) - set(DEFAULTS))
    if unknown:
        raise SweepConfigError(f"{path}: unknown key(s) {', '.join(unknown)}; valid: {', '.join(DEFAULTS)}")
    config = {**DEFAULTS, **data}
    for key in ("seeds", "baselines", "algos", "scenarios"):
        if not isinstance(config[key], list) or not config[key]:
            raise SweepConfigError(f"{path}: {key} must be a non-empty list")
    bad = [a for a in config["algos"] if a not in ALGOS]
    if bad:
        raise SweepConfigError(f"{path}: unknown algorithm(s) {', '.join(bad)}; valid: {', '.join(ALGOS)}")
    from baselines import CONTROLLERS, is_controller_name

    bad = [b for b in config["baselines"] if b not in CONTROLLERS]
    if bad:
        raise SweepConfigError(f"{path}: unknown baseline(s) {', '.join(bad)}; valid: {', '.join(CONTROLLERS)}")
    spec = config.get("evaluate") or {}
    if not isinstance(spec, dict):
        raise SweepConfigError(f"{path}: evaluate must be a mapping (scenarios, seeds, baselines)")
    bad = [b for b in spec.get("baselines") or [] if not is_controller_name(b)]
    if bad:  # checked before hours of training, not after
        raise SweepConfigError(
            f"{path}: evaluate: unknown baseline(s) {', '.join(map(str, bad))}; valid: {', '.join(CONTROLLERS)} (each also with '+dob')"
        )
    return config


def scenario_label(scenario) -> str:
    """A folder-safe name: ``"lab:3,paper:1"`` -> ``"lab3-paper1"``, ``"rigs/my.yaml"`` -> ``"my"``."""
    parts = [Path(p.strip()).stem.replace(":", "") for p in str(scenario).split(",")]
    return "-".join(parts)


def jobs(config: dict) -> list[dict]:
    """The Trainer arguments of every job, in a fixed order."""
    out = Path(config["out"])
    result = []
    for baseline, algo, scenario, seed in itertools.product(config["baselines"], config["algos"], config["scenarios"], config["seeds"]):
        result.append({
            "out": str(out / f"{baseline}-{algo}-{scenario_label(scenario)}-s{seed}"),
            "algo": algo,
            "baseline": baseline,
            "scenario": scenario,
            "eval_scenario": config["eval_scenario"],
            "reference": config["reference"],
            "steps": config["steps"],
            "seed": int(seed),
            "hp": dict(config["hp"] or {}),
            "budget_min": config["budget_min"],
        })  # fmt: skip
    return result


def _run_local(todo: list[dict], workers: int) -> list[dict]:
    from .training import train_job

    if workers <= 1:
        return [train_job(j) for j in todo]
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        return list(pool.map(train_job, todo))


def _run_ray(todo: list[dict], address: str) -> list[dict]:
    try:
        import ray
    except ImportError:
        raise RuntimeError("--ray needs Ray (the 'ray' extra): pip install -e '.[ray]'") from None
    from .training import train_job

    ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
    try:
        task = ray.remote(num_cpus=1)(train_job)
        return ray.get([task.remote(j) for j in todo])
    finally:
        ray.shutdown()


def run_sweep(config: dict, ray_address: str | None = None, force: bool = False, log=print) -> dict:
    """Train every job (skipping finished ones), then evaluate; returns the sweep result."""
    all_jobs = jobs(config)
    todo = [j for j in all_jobs if force or not (Path(j["out"]) / "summary.json").is_file()]
    log(f"sweep: {len(all_jobs)} jobs ({len(all_jobs) - len(todo)} already done), on "
        f"{'Ray at ' + ray_address if ray_address else str(config['workers']) + ' local worker(s)'}")  # fmt: skip
    if todo:
        summaries = _run_ray(todo, ray_address) if ray_address else _run_local(todo, int(config["workers"]))
        for s in summaries:
            log(f"  done {s['run_dir']}: {s['steps']} steps in {s['wall_s']:.0f} s ({s['agent_steps_per_s']} steps/s), "
                f"best eval L2_T {s['best_eval_l2t']:.5f} (baseline {s['baseline_eval_l2t']:.5f})")  # fmt: skip
    summaries = [json.loads((Path(j["out"]) / "summary.json").read_text()) | {"run_dir": j["out"]} for j in all_jobs]
    out = Path(config["out"])
    out.mkdir(parents=True, exist_ok=True)
    result: dict[str, Any] = {"config": config, "runs": summaries}
    spec = config.get("evaluate")
    if spec:
        from .evaluation import baseline_entries, evaluate, format_table, gap_closure, policy_entry, to_json, write_figures

        entries = baseline_entries(spec.get("baselines"))
        groups: dict[tuple, list[str]] = {}
        for j in all_jobs:
            groups.setdefault((j["baseline"], j["algo"], j["scenario"]), []).append(j["out"])
        for (baseline, algo, scenario), runs in groups.items():
            label = f"{baseline} + {algo}" if len(config["scenarios"]) == 1 else f"{baseline} + {algo} ({scenario})"
            entries.append(policy_entry(runs, label=label))
        evaluation = evaluate(entries, list(spec.get("scenarios", ["lab", "paper"])), int(spec.get("seeds", 5)))
        table = format_table(evaluation)
        gaps = gap_closure(evaluation)
        if gaps:
            table += "\n" + "\n".join(f"Gap to the model-matched plant closed by {k} on lab: {100 * v:.1f} %" for k, v in gaps.items()) + "\n"
        (out / "evaluation.md").write_text(table)
        (out / "evaluation.json").write_text(to_json(evaluation | {"gap_closure": gaps}))
        write_figures(evaluation, out)
        result["table"] = table
        log(table)
    (out / "sweep.json").write_text(json.dumps({k: v for k, v in result.items() if k != "table"}, indent=2, default=str) + "\n")
    return result
