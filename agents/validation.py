"""``dahl-gym validate``: a policy's L2_T on the validation set its training runs chose on.

The validation set (README "How results are chosen") is where every choice is made: a
training run scores its deterministic policy there at every evaluation and keeps the best
model (``agents.training.Trainer.evaluate_now``). This module scores any policy, an
exported ``.npz``, a run folder or an :class:`~agents.policy_io.EnsemblePolicy` of several
runs, on exactly those rows, so that a choice made after training (keep one seed or an
ensemble of seeds?) is made on validation too, never on a test rig.

The rows are rebuilt from each member run's ``config.json`` (baseline, ``eval_scenario``,
``eval_episodes``, the env options), seeded ``eval_seed`` + i, on held-out family
references; the members of an ensemble must agree on them. A run's own policy scores
here what its ``evaluations.json`` recorded for it (tested). Needs the ``rl`` extra.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from .hyperparams import ENV_KEYS
from .policy_io import EnsemblePolicy, NumpyPolicy, load_policy


class ValidationError(ValueError):
    """A policy whose validation set cannot be rebuilt (the message says why)."""


def load_entry(source: str, which: str = "best") -> NumpyPolicy | EnsemblePolicy:
    """A policy from a run folder (``which`` model, via torch) or an exported ``.npz``."""
    path = Path(source)
    if path.is_dir():
        from .training import load_run_policy

        try:
            return load_run_policy(path, which)
        except FileNotFoundError as exc:
            raise ValidationError(str(exc)) from None
    return load_policy(path)


def validation_setup(policy: NumpyPolicy | EnsemblePolicy) -> dict[str, Any]:
    """The validation rows of ``policy``'s training runs: baseline, scenario, reference,
    rows, seed and env options, from each member run's ``config.json``."""
    members = getattr(policy, "members", [policy])
    setups = []
    for m in members:
        run = m.metadata.get("run")
        config_path = Path(run) / "config.json" if run else None
        if config_path is None or not config_path.is_file():
            raise ValidationError(
                f"the validation set is rebuilt from the training run's config.json, and this policy's run "
                f"({run!r}) is not here; validate on the machine that holds the runs"
            )
        config = json.loads(config_path.read_text())
        if isinstance(config.get("baseline_gains"), dict) and "model" in config["baseline_gains"]:
            raise ValidationError(
                f"{run}: a run on an identified model's baseline; validate rebuilds paper-model baselines only"
            )
        setups.append({
            "baseline": config["baseline"], "scenario": config["eval_scenario"],
            "reference": config.get("eval_reference", "family-heldout"), "rows": int(config["eval_episodes"]),
            "seed": int(config["eval_seed"]),
            "env": {k: v for k, v in config["env"].items() if k in ENV_KEYS},
        })  # fmt: skip
    for s, m in zip(setups[1:], members[1:]):
        if s != setups[0]:
            differ = sorted(k for k in s if s[k] != setups[0][k])
            raise ValidationError(f"ensemble members were validated on different sets ({', '.join(differ)} differ: "
                                  f"{m.metadata.get('run')} against {members[0].metadata.get('run')})")  # fmt: skip
    return setups[0]


def validate(policy: NumpyPolicy | EnsemblePolicy) -> dict[str, Any]:
    """Score ``policy`` and its baseline (zero residual) on its validation rows.

    Returns ``l2t`` (mean over rows, rad/s), ``l2t_rows``, ``baseline_rows``, ``ratio``
    (mean per-row ratio to the baseline), ``dtau_ratio`` ([joint 1, joint 2]: the mean
    per-row ratio of the torque's sample-to-sample RMS change to the baseline's) and the
    ``setup`` (:func:`validation_setup`).
    """
    from .training import episode_scores, make_venv

    setup = validation_setup(policy)
    venv = make_venv(
        setup["baseline"], setup["scenario"], setup["reference"], setup["rows"], setup["env"]
    )
    try:
        zero = np.zeros((setup["rows"], 2), dtype=np.float32)
        base, base_dtau = episode_scores(venv, setup["seed"], lambda obs, v: zero)
        rows, dtau = episode_scores(venv, setup["seed"], lambda obs, v: policy.act(obs))
    finally:
        venv.close()
    return {
        "l2t": float(np.mean(rows)), "l2t_rows": rows, "baseline_rows": base,
        "ratio": float(np.mean([a / b for a, b in zip(rows, base)])),
        "dtau_ratio": [float(np.mean([a[j] / b[j] for a, b in zip(dtau, base_dtau) if b[j] > 0] or [1.0])) for j in range(2)],
        "setup": setup,
    }  # fmt: skip


def format_results(results: list[tuple[str, dict]]) -> str:
    """A Markdown table of :func:`validate` results, one row per (label, result)."""
    lines = [
        "| policy | validation L2_T (rad/s) | ratio to the baseline | dtau1 ratio | rows |",
        "|---|---:|---:|---:|---:|",
    ]
    if results and all(
        r["setup"] == results[0][1]["setup"] for _, r in results
    ):  # one set: its baseline once
        base = results[0][1]
        lines.append(f"| {base['setup']['baseline']} (zero residual) | {np.mean(base['baseline_rows']):.5f} | 1.000 | 1.00 | "
                     f"{len(base['baseline_rows'])} |")  # fmt: skip
    for label, r in results:
        lines.append(
            f"| {label} | {r['l2t']:.5f} | {r['ratio']:.3f} | {r['dtau_ratio'][0]:.2f} | {len(r['l2t_rows'])} |"
        )
    return "\n".join(lines) + "\n"
