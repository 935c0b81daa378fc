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
    if deployed == "feedforward":
        options += f" --feedforward {out / 'feedforward.npz'}"
    return f"dahl-gym run {backend} --controller {choice['controller']} --model {out / 'model.yaml'}{options}"


def _save(fig, path: Path, out: Path) -> str:
    """Lay out, write (110 dpi) and close ``fig``; the path relative to the run folder."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return _rel(path, out)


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
        figures["classical"] = _save(fig, folder / "classical.png", out)
    except Exception as exc:  # noqa: BLE001 - a figure must not fail a finished run
        figures["errors"]["classical"] = str(exc)
    ff = stages.get("feedforward", {})
    if ff.get("rounds"):
        try:  # the rounds on the arm: the arm score per round, per reference
            fig, ax = plt.subplots(figsize=(6.5, 3.6))
            levels = np.array([r["levels"] for r in ff["rounds"]])  # (rounds, references)
            for i in range(levels.shape[1]):
                ax.plot(
                    range(len(levels)), levels[:, i], "o-", ms=3, alpha=0.6, label=f"ref {i + 1}"
                )
            ax.plot(range(len(levels)), levels.mean(axis=1), "k-", lw=2, label="mean")
            ax.plot(ff["kept_round"], levels[ff["kept_round"]].mean(), "k*", ms=12)
            ax.set_xlabel("round (0: the tuned classical controller); star: the weights kept")
            ax.set_ylabel("arm score (L2_T, smoothed encoder velocity), rad/s")
            ax.set_title(
                f"feed-forward: {levels.shape[1]} training references; ridge {ff['ridge']}",
                fontsize=9,
            )
            ax.legend(fontsize=7, ncol=3)
            figures["feedforward"] = _save(fig, folder / "feedforward.png", out)
        except Exception as exc:  # noqa: BLE001
            figures["errors"]["feedforward"] = str(exc)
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
        r = np.asarray(acc["classical"])
        cands = acceptance_candidates(acc)
        fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 3.8), gridspec_kw={"width_ratios": [3, 2]})
        x = np.arange(len(r))
        ax.plot(x, r, "o", label="tuned classical")
        for name, cand in cands.items():
            c = np.asarray(cand["scores"], dtype=float)
            ax.plot(x, np.where(np.isfinite(c), c, np.nan), "s", label=name)
        ax.set_xticks(x, [f"ref {i + 1}" for i in x])
        ax.set_ylabel("arm score on the arm, rad/s")
        ax.set_title("acceptance: held-out references on the arm")
        ax.legend()
        for k, cand in enumerate(cands.values()):
            test = cand["test"]
            if test.get("ratio") is not None:
                lo, hi = test["ratio_ci95"]
                ax2.errorbar(
                    [k],
                    [test["ratio"]],
                    yerr=[[test["ratio"] - lo], [hi - test["ratio"]]],
                    fmt="o",
                    capsize=6,
                    color=f"C{k + 1}",  # the left panel's colour of this candidate
                )
                ax2.plot([k], [test["ratio_upper"]], "v", color="C3",
                         label=f"one-sided {100 * test['confidence']:g} % bound" if k == 0 else None)  # fmt: skip
        if any(c["test"].get("ratio") is not None for c in cands.values()):
            ax2.legend()
        ax2.axhline(1.0, color="k", ls="--")
        ax2.set_xticks(range(len(cands)), list(cands))
        ax2.set_ylabel("candidate / classical (mean ratio, 95 % CI)")
        ax2.set_title(f"deployed: {acc['deployed']}")
        figures["acceptance"] = _save(fig, folder / "acceptance.png", out)
    except Exception as exc:  # noqa: BLE001
        figures["errors"]["acceptance"] = str(exc)
    return figures


def acceptance_candidates(acc: dict) -> dict:
    """``{name: {"scores", "test"}}`` of an accept stage's record (one candidate or several)."""
    if acc.get("candidates"):
        return acc["candidates"]
    return {"candidate": {"scores": acc["candidate"], "test": acc["test"]}}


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
        if deployed_kind == "feedforward":
            deployed["feedforward"] = "feedforward.npz"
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
    ff = stages.get("feedforward", {})
    test = acc["test"]
    cands = acceptance_candidates(acc)
    deployed = summary["deployed"]
    headline = ("the policy (policy.npz)" if deployed == "policy" else
                "the tuned classical controller with the learned feed-forward (feedforward.npz)"
                if isinstance(deployed, dict) and deployed.get("feedforward") else "the tuned classical controller")  # fmt: skip
    fig = summary["figures"]
    lines = [
        f"# dahl-gym tune: {tuner.out.name}",
        "",
        f"Backend `{cfg.backend}`"
        + (f" (the emulator of `{cfg.scenario}`, lockstep)" if cfg.backend == "sim" else "")
        + f"; arm time {summary['arm_minutes']:.2f} of {cfg.arm_minutes:g} min; wall time {summary['wall_minutes']:.1f} min.",
        "",
        (f"**Deployed: {headline}** - {summary['reason']}."),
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
        "## 4. Feed-forward learned on the arm",
        "",
        *_feedforward_lines(ff, fig),
        "",
        "## 5. Training in simulation",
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
        "## 6. Fine-tuning on the arm",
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
        "## 7. Acceptance on the arm",
        "",
        (
            f"{test['n']} held-out references (family `{cfg.reference}`, their own seed; never the paper trajectory), "
            "each tracked once by every controller, in alternating order. One-sided paired t-test on the log ratios "
            f"per candidate, at {100 * test.get('confidence', 0.95):g} % (95 % over the {len(cands)} candidate(s), Bonferroni): "
            "a candidate is deployed only if its upper bound of the mean log ratio is below 0; of several, the lowest ratio. "
            "Scores: the arm score, L2_T with the velocity estimated offline from the encoder (21 ms zero-phase slope), "
            "what a real arm has."
        ),
        "",
        "| reference | tuned classical score |" + "".join(f" {n} score | ratio |" for n in cands),
        "|---:|---:|" + "---:|---:|" * len(cands),
        *[
            f"| {i + 1} | {r:.5f} |"
            + "".join(
                f" {_fmt(c['scores'][i])} | {_fmt(c['scores'][i] / r if np.isfinite(c['scores'][i]) else None, '.3f')} |"
                for c in cands.values()
            )
            for i, r in enumerate(acc["classical"])
        ],
        "",
        *[
            f"- {n}: mean ratio {_fmt(c['test'].get('ratio'), '.3f')}, 95 % CI "
            f"{[round(v, 3) for v in c['test']['ratio_ci95']] if c['test'].get('ratio_ci95') else 'n/a'}, one-sided bound "
            f"{_fmt(c['test'].get('ratio_upper'), '.3f')}: {c['test']['reason']}."
            for n, c in cands.items()
        ],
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


def _feedforward_lines(ff: dict, fig: dict) -> list[str]:
    if not ff or ff.get("skipped"):
        return [f"Skipped: {ff.get('skipped', 'not run')}."]
    if "rounds" not in ff:
        return [
            "Made by an earlier version of the stage (ILC tables); rerun the stage for this section."
        ]
    refs, rounds = ff["references"], ff["rounds"]
    lines = [
        f"The observer's d_hat on {len(refs)} training references on the arm, regressed on position, "
        "reference (now, 5 ms and 10-40 ms ahead) and the model bristle through the observer's own low-passes, "
        f"round 0 the tuned classical controller, then {len(rounds) - 1} fits, each tried on every reference in the next "
        f"round (`feedforward.npz`; {ff['rule']}: ridge {ff['ridge']}, "
        + (
            f"with {ff['harmonics']} position harmonics per joint)."
            if ff.get("harmonics")
            else "no position harmonics)."
        )
        + f" Kept: round {ff['kept_round']}. Arm score (L2_T of the encoder's smoothed velocity), rad/s:",
        "",
        "| reference | " + " | ".join(f"round {k}" for k in range(len(rounds))) + " |",
        "|---:|" + "---:|" * len(rounds),
        *[
            f"| {i + 1} | " + " | ".join(f"{r['levels'][i]:.5f}" for r in rounds) + " |"
            for i in range(len(refs))
        ],
        "| mean | " + " | ".join(f"{r['mean']:.5f}" for r in rounds) + " |",
    ]
    if fig.get("feedforward"):
        lines += ["", f"![feedforward]({fig['feedforward']})"]
    return lines
