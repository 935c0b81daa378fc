"""Stage 7 of ``dahl-gym tune``: DIR/summary.json, DIR/report.md, DIR/figures/, DIR/policy.npz."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np


def _rel(path, out: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(out.resolve()))
    except ValueError:
        return str(path)


def deploy_command(tuner, deployed: str) -> str:
    """The ``dahl-gym run`` command that runs the deployed controller on the arm."""
    cfg, out = tuner.cfg, tuner.out
    backend = (
        f"--backend sim --scenario {cfg.scenario}"
        if cfg.backend == "sim"
        else f"--backend {cfg.backend}"
    )
    if deployed == "policy":
        return f"dahl-gym run {backend} --policy {out / 'policy.npz'}"
    choice = tuner.classical_choice()
    options = "".join(f" --{k.replace('_', '-')} {v}" for k, v in (choice.get("cli") or {}).items())
    return f"dahl-gym run {backend} --controller {choice['controller']} --model {out / 'model.yaml'}{options}"


def _figures(tuner, folder: Path) -> dict:
    """Every figure the report shows (missing ones are named in ``errors``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    out, stages = tuner.out, tuner.state["stages"]
    figures: dict = {"errors": {}}
    ident = sorted((out / "identification" / "figures").glob("*.png"))
    figures["identification"] = [_rel(p, out) for p in ident]
    try:  # classical: the validation L2_T of what was compared
        choice = stages["classical"]["choice"]
        rows = [
            (c["label"], c["l2t"], "C0" if c.get("feasible", True) else "0.75")
            for c in choice.get("candidates", [])
        ]
        rows.append(
            ("the earlier default (K_O 50 K_F 50 P 10)", choice["default_validation"]["l2t"], "0.4")
        )
        fig, ax = plt.subplots(figsize=(7.5, 0.8 + 0.32 * len(rows)))
        ax.barh(
            [r[0] for r in rows][::-1], [r[1] for r in rows][::-1], color=[r[2] for r in rows][::-1]
        )
        ax.set_xlabel("mean L2_T on the validation rigs, rad/s (grey: over the chatter budget)")
        ax.set_title(
            f"classical reference: the best candidates; chosen {choice['options']}", fontsize=9
        )
        fig.tight_layout()
        fig.savefig(folder / "classical.png", dpi=110)
        plt.close(fig)
        figures["classical"] = _rel(folder / "classical.png", out)
    except Exception as exc:  # noqa: BLE001 - a figure must not fail a finished run
        figures["errors"]["classical"] = str(exc)
    try:
        from agents.curves import curves

        runs = [r["run"] for r in stages["train"]["runs"]]
        result = curves(runs, out=folder / "train.png")
        figures["train"] = [_rel(p, out) for p in result.figures]
    except Exception as exc:  # noqa: BLE001
        figures["errors"]["train"] = str(exc)
    parts = [p["out"] for p in stages.get("finetune", {}).get("parts", [])]
    if parts:
        try:
            from agents.finetune.report import plot_runs

            figures["finetune"] = _rel(plot_runs(parts, folder / "finetune.png"), out)
        except Exception as exc:  # noqa: BLE001
            figures["errors"]["finetune"] = str(exc)
    try:
        acc = stages["accept"]
        c, r = np.asarray(acc["candidate"]), np.asarray(acc["classical"])
        fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 3.8), gridspec_kw={"width_ratios": [3, 2]})
        x = np.arange(len(c))
        ax.plot(x, r, "o", label="tuned classical")
        ax.plot(x, np.where(np.isfinite(c), c, np.nan), "s", label="candidate")
        ax.set_xticks(x, [f"ref {i + 1}" for i in x])
        ax.set_ylabel("L2_T on the arm, rad/s")
        ax.set_title("acceptance: held-out references on the arm")
        ax.legend()
        test = acc["test"]
        if test.get("ratio") is not None:
            lo, hi = test["ratio_ci95"]
            ax2.errorbar(
                [0],
                [test["ratio"]],
                yerr=[[test["ratio"] - lo], [hi - test["ratio"]]],
                fmt="o",
                capsize=6,
            )
            ax2.plot([0], [test["ratio_upper"]], "v", color="C3", label="one-sided 95 % bound")
            ax2.legend()
        ax2.axhline(1.0, color="k", ls="--")
        ax2.set_xticks([])
        ax2.set_ylabel("candidate / classical (mean ratio, 95 % CI)")
        ax2.set_title(f"deployed: {acc['deployed']}")
        fig.tight_layout()
        fig.savefig(folder / "acceptance.png", dpi=110)
        plt.close(fig)
        figures["acceptance"] = _rel(folder / "acceptance.png", out)
    except Exception as exc:  # noqa: BLE001
        figures["errors"]["acceptance"] = str(exc)
    return figures


def _fmt(v, spec=".5f") -> str:
    return "n/a" if v is None else format(v, spec)


def write_outputs(tuner) -> dict:
    """Write the outputs; returns the stage's record (``deployed``, ``command``)."""
    from .pipeline import write_json

    out, cfg, stages = tuner.out, tuner.cfg, tuner.state["stages"]
    acc = stages["accept"]
    choice = stages["classical"]["choice"]
    deployed_kind = acc["deployed"]
    policy_path = out / "policy.npz"
    if deployed_kind == "policy":
        shutil.copyfile(tuner.candidate_path(), policy_path)
        deployed = "policy"
    else:
        policy_path.unlink(missing_ok=True)
        deployed = {
            "controller": choice["controller"],
            "options": choice.get("options", {}),
            "model": "model.yaml",
        }
    command = deploy_command(tuner, deployed_kind)
    figures = _figures(tuner, out / "figures")
    summary = {
        "deployed": deployed,
        "reason": acc["test"]["reason"],
        "command": command,
        "backend": cfg.backend,
        "scenario": cfg.scenario,
        "arm_minutes": round(float(tuner.state["arm_s"]) / 60.0, 4),
        "arm_minutes_budget": cfg.arm_minutes,
        "wall_minutes": round(float(tuner.state["wall_s"]) / 60.0, 3),
        "stages": {k: v for k, v in stages.items() if k not in ("outputs", "finetune_parts")},
        "figures": figures,
        "config": tuner.state["config"],
        "sessions": tuner.state.get("sessions", [tuner.state["config"]]),
    }
    write_json(out / "summary.json", summary)
    (out / "report.md").write_text(format_report(tuner, summary))
    return {"deployed": deployed, "command": command}


def format_report(tuner, summary: dict) -> str:
    cfg, stages = tuner.cfg, tuner.state["stages"]
    ident, ranges, classical = stages["identify"], stages["ranges"], stages["classical"]["choice"]
    train, ft, acc = stages["train"], stages["finetune"], stages["accept"]
    test = acc["test"]
    fig = summary["figures"]
    lines = [
        f"# dahl-gym tune: {tuner.out.name}",
        "",
        f"Backend `{cfg.backend}`"
        + (f" (the emulator of `{cfg.scenario}`, lockstep)" if cfg.backend == "sim" else "")
        + f"; arm time {summary['arm_minutes']:.2f} of {cfg.arm_minutes:g} min; wall time {summary['wall_minutes']:.1f} min.",
        "",
        (
            f"**Deployed: {'the policy (policy.npz)' if summary['deployed'] == 'policy' else 'the tuned classical controller'}** "
            f"- {summary['reason']}."
        ),
        "",
        "```bash",
        summary["command"],
        "```",
        "",
        "## 1. Identification",
        "",
        (
            f"`model.yaml` ({ident['identified_parameters']} parameters identified); held-out validation torque error "
            f"{', '.join(f'{100 * v:.2f} %' for v in ident['validation'].get('torque_rms_relative', []))} (joint 1, 2). "
            "The fits, intervals and settings: `identification/report.md`."
        ),
        "",
        *[f"![{Path(p).stem}]({p})" for p in fig.get("identification", [])],
        "",
        "## 2. Ranges around the identified model",
        "",
        "`scenario.yaml`, by the rule of `agents/tune/ranges.py` (docs/tune.md):",
        "",
        "| parameter | range | from |",
        "|---|---|---|",
        *[f"| {r['key']} | {r['range']} | {r['rule']} |" for r in ranges["rows"]],
        "",
        "## 3. The classical reference",
        "",
        (
            f"{classical['controller']} with {classical['options']}, written into `model.yaml`'s `dob:` section "
            f"(docs/classical.md; rule: {classical.get('method', '')}): validation L2_T {_fmt(classical['validation']['l2t'])} rad/s "
            f"against the earlier default (50, 50, 10) {_fmt(classical['default_validation']['l2t'])}; dtau1 "
            f"{_fmt(classical['validation'].get('dtau1'), '.4f')} Nm/sample, at most "
            f"{_fmt(classical['validation'].get('dtau1_ratio'), '.2f')}x pd-dahl's on a row."
        ),
        "",
        f"![classical]({fig['classical']})" if fig.get("classical") else "",
        "",
        "## 4. Training in simulation",
        "",
        "| seed | steps | best validation L2_T | the classical level (fresh policy) |",
        "|---:|---:|---:|---:|",
        *[
            f"| {r['seed']} | {r['steps']} | {_fmt(r['best_validation_l2t'])} | {_fmt(r['baseline_validation_l2t'])} |"
            for r in train["runs"]
        ],
        "",
        f"Chosen: seed {train['chosen']['seed']} ({train['rule']}).",
        "",
        *[f"![train]({p})" for p in fig.get("train", [])[:1]],
        "",
        "## 5. Fine-tuning on the arm",
        "",
    ]
    if ft.get("skipped"):
        lines.append(f"Skipped: {ft['skipped']}; the candidate is the simulation-trained policy.")
    for i, p in enumerate(ft.get("parts", [])):
        kept = p.get("kept") or {}
        lines.append(f"- part {i + 1}: {_fmt(p.get('arm_minutes'), '.2f')} arm min, {p.get('transitions')} transitions, "
                     f"{p.get('gradient_steps')} gradient steps, {p.get('cuts')} cuts, fault {p.get('fault')}; kept: "
                     f"{'evaluation episode ' + str(kept.get('episode')) + ', validation L2_T ' + _fmt(kept.get('l2t')) if kept.get('episode') is not None else 'the last weights'}")  # fmt: skip
    if fig.get("finetune"):
        lines += ["", f"![finetune]({fig['finetune']})"]
    lines += [
        "",
        "## 6. Acceptance on the arm",
        "",
        (
            f"{test['n']} held-out references (family `{cfg.reference}`, their own seed; never the paper trajectory), "
            "each tracked once by both, in alternating order. One-sided paired t-test on the log ratios "
            "(deploy the candidate only if the 95 % upper bound of the mean log ratio is below 0)."
        ),
        "",
        "| reference | tuned classical L2_T | candidate L2_T | ratio |",
        "|---:|---:|---:|---:|",
        *[
            f"| {i + 1} | {r:.5f} | {_fmt(c)} | {_fmt(c / r if c is not None and np.isfinite(c) else None, '.3f')} |"
            for i, (r, c) in enumerate(zip(acc["classical"], acc["candidate"]))
        ],
        "",
        (
            f"Mean ratio {_fmt(test.get('ratio'), '.3f')}, 95 % CI {[round(v, 3) for v in test['ratio_ci95']] if test.get('ratio_ci95') else 'n/a'}, "
            f"one-sided bound {_fmt(test.get('ratio_upper'), '.3f')}: {test['reason']}."
        ),
        "",
        f"![acceptance]({fig['acceptance']})" if fig.get("acceptance") else "",
        "",
        "## Stage times",
        "",
        "| stage | arm s | wall s |",
        "|---|---:|---:|",
        *[
            f"| {k} | {v.get('arm_s', 0):.1f} | {v.get('wall_s', 0):.1f} |"
            for k, v in stages.items()
            if k != "finetune_parts"
        ],
        "",
    ]
    if fig.get("errors"):
        lines += [
            "Figures that could not be drawn: "
            + "; ".join(f"{k}: {v}" for k, v in fig["errors"].items()),
            "",
        ]
    return "\n".join(lines) + "\n"
