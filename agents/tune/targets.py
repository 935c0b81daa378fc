"""The targets table of ``dahl-gym tune`` runs on emulated rigs (docs/results/tune.md).

    python -m agents.tune.targets runs/tune/rig-h-s0 [runs/tune/rig-i-s0 ...] [--seeds 3]
    python -m agents.tune.targets runs/tune/rig-g-rt --scenario rig-g   # a udp:// run of that emulator
    python -m agents.tune.targets runs/tune/rig-h-s1                   # a run stopped after its feedforward stage

For each run folder of ``dahl-gym tune --backend sim --scenario RIG``: the deployed
controller, the tuned classical reference (the run's ``model.yaml`` with its ``dob:``
section, with its velocity lag when the tuning chose it), the policy candidate and the
feed-forward (when the run made them), the earlier ``pd-dahl+dob`` default (50, 50, 10, no
lag compensated) and ``pd-dahl`` (the same identified model), each
on the paper trajectory of RIG in simulation (the test: no stage of the run ever tracked it),
``--seeds`` noise seeds; L2_T (rad/s), the deployed / tuned-classical ratio (target <= 0.7),
dtau1 (RMS joint-1 torque change per 1 ms sample) against pd-dahl's (target <= 1.5x), the
arm and wall minutes and the faults / cuts of the run. numpy only.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from dahl_gym.cli_options import add_number


def score(controller, scenario: str, seeds: int) -> tuple[float, float]:
    """(mean L2_T rad/s, mean dtau1 Nm/sample) on the paper trajectory of ``scenario``."""
    from dahl_gym.runner import run_trial

    l2t, dtau1 = [], []
    for seed in range(seeds):
        trial = run_trial(controller, scenario, seed=seed)
        l2t.append(float(trial.l2t()[0]))
        dtau1.append(float(np.sqrt(np.mean(np.diff(trial.commanded_torque[:, 0, 0]) ** 2))))
    return float(np.mean(l2t)), float(np.mean(dtau1))


def controllers_of(run: Path, summary: dict, **dob) -> dict:
    """The controllers of a tune run folder by label: ``pd-dahl``, ``+dob 50/50/10``, ``+dob
    tuned`` (the reference), ``feedforward`` and ``candidate`` (when the run made them) and
    ``deployed``. dob: options that override the model file's ``dob:`` section for the tuned
    reference and the feed-forward (e.g. ``velocity_lag=None``)."""
    from agents.controller import ResidualController
    from agents.policy_io import load_policy
    from baselines import make_controller

    model = str(run / "model.yaml")
    controllers = {
        "pd-dahl": make_controller("pd-dahl", model=model),
        "+dob 50/50/10": make_controller(
            "pd-dahl+dob",
            model=model,
            observer_bandwidth=50.0,
            filter_bandwidth=50.0,
            action_period=10,
            velocity_lag=None,  # the earlier default: no lag compensated, whatever the model's
        ),
        "+dob tuned": make_controller("pd-dahl+dob", model=model, **dob),
    }
    ff = run / "feedforward.npz"
    if ff.is_file():
        controllers["feedforward"] = make_controller(
            "pd-dahl+dob", model=model, feedforward=ff, **dob
        )
    deployed = summary["deployed"]
    if deployed == "policy":
        controllers["deployed"] = ResidualController(load_policy(run / "policy.npz"))
    elif isinstance(deployed, dict) and deployed.get("feedforward"):
        controllers["deployed"] = controllers["feedforward"]
    else:
        controllers["deployed"] = controllers["+dob tuned"]
    cand = run / "candidate_sim.npz"
    stages = summary["stages"]
    parts = stages.get("finetune", {}).get("parts", [])
    candidate = Path(parts[-1]["policy"]) if parts else cand
    if candidate.is_file():
        controllers["candidate"] = ResidualController(load_policy(candidate))
    return controllers


def targets(run: Path, seeds: int = 3, scenario: str | None = None) -> dict:
    summary = json.loads((run / "summary.json").read_text())
    if summary["backend"] != "sim" and scenario is None:
        raise ValueError(f"{run}: not a --backend sim run (the targets need the emulated rig's truth): "
                         "give --scenario RIG for a udp:// run against `dahl-gym serve --scenario RIG`")  # fmt: skip
    if summary["backend"] == "sim" and scenario is not None and scenario != summary["scenario"]:
        raise ValueError(
            f"{run}: a --backend sim run of {summary['scenario']}, not of --scenario {scenario}"
        )
    scenario = scenario or summary["scenario"]
    controllers = controllers_of(run, summary)
    stages = summary["stages"]
    parts = stages.get("finetune", {}).get("parts", [])
    scores = {name: score(c, scenario, seeds) for name, c in controllers.items()}
    out = {"run": str(run), "scenario": scenario, "deployed": summary["deployed"], "seeds": seeds,
           "l2t": {k: v[0] for k, v in scores.items()}, "dtau1": {k: v[1] for k, v in scores.items()},
           "ratio_to_tuned": scores["deployed"][0] / scores["+dob tuned"][0],
           "dtau1_to_pd_dahl": scores["deployed"][1] / scores["pd-dahl"][1],
           "arm_minutes": summary["arm_minutes"], "wall_minutes": summary["wall_minutes"],
           "faults": [p.get("fault") for p in parts if p.get("fault")], "cuts": sum(p.get("cuts") or 0 for p in parts),
           "acceptance": stages["accept"]["test"]}  # fmt: skip
    return out


def feedforward_targets(run: Path, seeds: int = 3) -> dict:
    """A run stopped after its feed-forward stage (``--stop-after feedforward``; DIR/tune.json,
    no summary.json): the tuned reference and the feed-forward on the paper trajectory of its
    rig, as :func:`targets` scores them. No acceptance decided anything here."""
    from baselines import make_controller

    state = json.loads((run / "tune.json").read_text())
    cfg = state["config"]
    if cfg["backend"] != "sim":
        raise ValueError(
            f"{run}: not a --backend sim run (the targets need the emulated rig's truth)"
        )
    if "feedforward" not in state.get("stages", {}) or not (run / "feedforward.npz").is_file():
        raise ValueError(
            f"{run}: neither finished (no summary.json) nor past its feedforward stage"
        )
    model = str(run / "model.yaml")
    controllers = {
        "pd-dahl": make_controller("pd-dahl", model=model),
        "+dob tuned": make_controller("pd-dahl+dob", model=model),
        "feedforward": make_controller(
            "pd-dahl+dob", model=model, feedforward=run / "feedforward.npz"
        ),
    }
    scores = {name: score(c, cfg["scenario"], seeds) for name, c in controllers.items()}
    return {"run": str(run), "scenario": cfg["scenario"], "seeds": seeds, "stopped_after": "feedforward",
            "l2t": {k: v[0] for k, v in scores.items()}, "dtau1": {k: v[1] for k, v in scores.items()},
            "ratio_to_tuned": scores["feedforward"][0] / scores["+dob tuned"][0],
            "dtau1_to_pd_dahl": scores["feedforward"][1] / scores["pd-dahl"][1],
            "arm_minutes": float(state.get("arm_s", 0.0)) / 60.0}  # fmt: skip


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m agents.tune.targets", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument(
        "runs",
        nargs="+",
        help="dahl-gym tune run folders (--backend sim, or udp:// with --scenario)",
    )
    add_number(parser, "--seeds", 3, "noise seeds per controller")
    parser.add_argument("--json", help="also write the rows as JSON")
    parser.add_argument("--scenario", metavar="RIG",
                        help="the rig behind udp:// runs (`dahl-gym serve --scenario RIG`): its truth scores them")  # fmt: skip
    args = parser.parse_args(argv)
    finished = [Path(r) for r in args.runs if (Path(r) / "summary.json").is_file()]
    partial = [Path(r) for r in args.runs if Path(r) not in finished]
    for r in partial:
        if not (r / "tune.json").is_file():
            parser.error(f"{r}: not a dahl-gym tune folder (no summary.json, no tune.json)")
    try:
        rows = [targets(r, args.seeds, args.scenario) for r in finished]
        stopped = [feedforward_targets(r, args.seeds) for r in partial]
    except ValueError as exc:
        parser.error(str(exc))
    if stopped:
        print(
            "| run (stopped after feedforward) | pd-dahl | +dob tuned | feed-forward | ratio (<= 0.7) | dtau1 / pd-dahl's (<= 1.5) | arm min |"
        )
        print("|---|---:|---:|---:|---:|---:|---:|")
        for r in stopped:
            print(f"| {Path(r['run']).name} | {r['l2t']['pd-dahl']:.4f} | {r['l2t']['+dob tuned']:.4f} | {r['l2t']['feedforward']:.4f} "
                  f"| {r['ratio_to_tuned']:.3f} | {r['dtau1_to_pd_dahl']:.2f} | {r['arm_minutes']:.1f} |")  # fmt: skip
        print()
    if rows:
        print(
            "| run | deployed | pd-dahl | +dob 50/50/10 | +dob tuned | policy | feed-forward | deployed | ratio (<= 0.7) | dtau1 / pd-dahl's (<= 1.5) "
            "| arm min | wall min | faults, cuts |"
        )
        print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    for r in rows:
        d = (
            r["deployed"]
            if r["deployed"] == "policy"
            else "feed-forward"
            if r["deployed"].get("feedforward")
            else "classical"
        )
        cand, ffl = r["l2t"].get("candidate"), r["l2t"].get("feedforward")
        print(
            f"| {Path(r['run']).name} | {d} | {r['l2t']['pd-dahl']:.4f} | {r['l2t']['+dob 50/50/10']:.4f} | {r['l2t']['+dob tuned']:.4f} "
            f"| {'n/a' if cand is None else f'{cand:.4f}'} | {'n/a' if ffl is None else f'{ffl:.4f}'} | {r['l2t']['deployed']:.4f} | {r['ratio_to_tuned']:.3f} "
            f"| {r['dtau1_to_pd_dahl']:.2f} | {r['arm_minutes']:.1f} | {r['wall_minutes']:.0f} | {len(r['faults'])}, {r['cuts']} |"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(rows + stopped, indent=2, default=float) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
