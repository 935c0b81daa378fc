"""The fine-tuning runs' table and learning curve: ``python -m agents.finetune.report RUN [RUN ...] --out curve.png``.

Each run folder is a ``dahl-gym finetune --out`` folder (summary.json, episodes.csv). The
curve is L2_T of the evaluation episodes on the arm (the policy's deterministic action with
fixed weights, the arm warm and homed: on the validation reference, or on the paper
trajectory with ``--eval-reference paper``) against arm minutes, one line per run, a star
at the episode whose weights were kept; beside it, the standard trials on the paper
trajectory before and after (markers at 0 and at the end) and the baselines' levels.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

import numpy as np

from dahl_gym.cli_options import add_flag
from dahl_gym.text import plural


def load_run(path) -> dict:
    path = Path(path)
    summary_path = path / "summary.json"
    if not summary_path.is_file():
        raise FileNotFoundError(f"{path}: not a finished fine-tuning run (no summary.json)")
    summary = json.loads(summary_path.read_text())
    episodes = []
    if (path / "episodes.csv").is_file():
        with open(path / "episodes.csv") as fh:
            episodes = list(csv.DictReader(fh))
    return {"path": path, "summary": summary, "episodes": episodes}


def plot_runs(paths, out) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [load_run(p) for p in paths]
    references = {r["summary"].get("kept", {}).get("reference", "paper") for r in runs}
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), gridspec_kw={"width_ratios": [3, 2]})
    ax, ax_test = axes
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, run in enumerate(runs):
        color = colors[i % len(colors)]
        ev = [
            (float(e["end_min"]), float(e["l2t"]))
            for e in run["episodes"]
            if e["kind"] == "eval" and e["l2t"] != "nan"
        ]
        label = f"{run['path'].name} (arm episodes)"
        if ev:
            ax.plot(*zip(*ev), "-o", ms=3, color=color, label=label)
        s = run["summary"]
        kept = s.get("kept") or {}
        if kept.get("episode") is not None:
            ax.plot([kept["arm_minutes"]], [kept["l2t"]], "*", color=color, ms=13, mec="k", mew=0.6)
        if "before" in s:
            ax_test.plot([0], [s["before"]["policy"]["l2t"]], "s", color=color, mfc="none", ms=7)
        if "after" in s:
            x = s.get("arm_minutes", 0)
            ax_test.plot(
                [0, x],
                [s["before"]["policy"]["l2t"], s["after"]["policy"]["l2t"]],
                "-",
                color=color,
                lw=0.8,
            )
            ax_test.plot(
                [x], [s["after"]["policy"]["l2t"]], "D", color=color, ms=6, label=run["path"].name
            )
    levels = next(
        (r["summary"]["before"] for r in runs if len(r["summary"].get("before", {})) > 1), {}
    )
    for j, name in enumerate(k for k in levels if k != "policy" and k != "last"):
        ax_test.axhline(
            levels[name]["l2t"], ls="--", lw=1, color="0.3" if j == 0 else "0.6", label=name
        )
    befores = [r["summary"]["before"]["policy"]["l2t"] for r in runs if "before" in r["summary"]]
    if befores:
        ax_test.axhline(
            0.7 * float(np.mean(befores)),
            ls=":",
            lw=1,
            color="tab:red",
            label="-30 % of the sim-only mean",
        )
    where = " / ".join(
        sorted(
            "the validation reference" if r == "validation" else "the paper trajectory"
            for r in references
        )
    )
    ax.set_xlabel("arm time (min): episodes, homing and evaluations")
    ax.set_ylabel(f"L2_T on {where} (rad/s)")
    ax.set_title("Evaluation episodes while fine-tuning (star: kept)", fontsize=10)
    ax_test.set_xlabel("arm time (min)")
    ax_test.set_yscale("log")  # pd-dahl sits 2-6x above the rest
    ax_test.set_ylabel("L2_T on the paper trajectory (rad/s, log)")
    ax_test.set_title("Standard trials: before (square), after (diamond)", fontsize=10)
    for a in axes:
        a.grid(alpha=0.3)
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=7, loc="best", framealpha=0.8)
    from dahl_gym.figures import save_figure

    return save_figure(fig, out)


def rate_ratio_interval(
    k1: int, n1: int, k2: int, n2: int, level: float = 0.95
) -> tuple[float, float, float]:
    """The ratio of two Poisson rates, ``(k1 / n1) / (k2 / n2)``, and its exact ``level``
    interval (Clopper-Pearson on ``k1`` given ``k1 + k2``): k events (misses) in n trials
    (1 ms periods). With a few quiet-window misses the interval is wide, and a ratio of
    1.8 may not differ from 1.5 at all. Returns (ratio, low, high); nan without events."""
    from scipy.stats import beta

    if min(n1, n2) <= 0 or min(k1, k2) < 0:
        raise ValueError(
            f"rate_ratio_interval needs counts >= 0 and trials > 0, got k1={k1}, n1={n1}, k2={k2}, n2={n2}"
        )
    if k1 + k2 == 0:
        return math.nan, math.nan, math.nan
    a = 1.0 - level
    lo = 0.0 if k1 == 0 else float(beta.ppf(a / 2, k1, k2 + 1))
    hi = 1.0 if k2 == 0 else float(beta.ppf(1 - a / 2, k1 + 1, k2))
    to_ratio = lambda p: math.inf if p >= 1.0 else p * n2 / ((1.0 - p) * n1)  # noqa: E731
    ratio = math.inf if k2 == 0 else (k1 / n1) / (k2 / n2)
    return ratio, to_ratio(lo), to_ratio(hi)


def ratio_text(k1, n1, k2, n2) -> str:
    """'ratio [low, high]' of :func:`rate_ratio_interval` to 2 decimals ('n/a' without events)."""
    r, lo, hi = rate_ratio_interval(k1, n1, k2, n2)
    return "n/a" if r != r else f"{r:.2f} [{lo:.2f}, {hi:.2f}]"


def _ratio_cell(learning: dict, quiet: dict) -> str:
    """'ratio [low, high]' from the {'periods', 'misses'} of the two windows ('n/a' without them)."""
    try:
        return ratio_text(
            int(learning["misses"]),
            int(learning["periods"]),
            int(quiet["misses"]),
            int(quiet["periods"]),
        )
    except (KeyError, TypeError, ValueError):
        return "n/a"


def _misses_cell(learning: dict, quiet: dict) -> str:
    """'k1 / k2 (r1 / r2 %)': the two windows' misses and rates (4 decimals: on a quiet host a
    15-minute session misses a handful of its 900 000 periods)."""
    count = lambda w: int(w.get("misses", 0))  # noqa: E731
    rate = lambda w: _cell(100.0 * count(w) / w["periods"] if w.get("periods") else math.nan, ".4f")  # noqa: E731
    return f"{count(learning)} / {count(quiet)} ({rate(learning)} / {rate(quiet)} %)"


def _number(value) -> float:
    """A summary's number as a float: nan where it is missing (None: JSON's null)."""
    return math.nan if value is None else float(value)


def _cell(value: float, spec: str, unit: str = "") -> str:
    """``value`` formatted with ``spec`` (and ``unit``), or 'n/a' where it is not a number."""
    return f"{value:{spec}}{unit}" if math.isfinite(value) else "n/a"


def table(paths) -> str:
    """Markdown: per run, L2_T before/after on the paper trajectory (the standard trial on the
    backend, and on the simulated rig if scored), arm time, learning, safety and deadline misses
    by window, the miss ratio learning / quiet with its 95 % interval (``rate_ratio_interval``)
    and, for several runs, that ratio pooled over them; then the baselines' levels (scored in
    the first run that scored them)."""
    runs = [load_run(p)["summary"] for p in paths]
    nan = math.nan
    get = lambda d, k, f="l2t": _number((d.get(k) or {}).get(f))  # noqa: E731
    pct = lambda a, b: 100.0 * (a / b - 1.0) if b == b and a == a and b else nan  # noqa: E731
    # the simulated rig's columns only when a run scored one (--sim-scenario): no column of n/a
    sim = any(get(r.get(w, {}), "policy", "sim_l2t") == get(r.get(w, {}), "policy", "sim_l2t")
              for r in runs for w in ("before", "after"))  # fmt: skip
    sim_head, sim_rule = (
        (" sim before | sim after | sim change |", "---:|---:|---:|") if sim else ("", "")
    )
    lines = [
        (f"| run | L2_T before (rad/s) | after | change |{sim_head} kept at min (last weights: after{', sim' if sim else ''}) | "
         "arm min (homing) | transitions | gradient steps | cuts | faults | misses learning / quiet | ratio [95 % interval] |"),
        f"|---|---:|---:|---:|{sim_rule}---|---:|---:|---:|---:|---|---:|---:|",
    ]  # fmt: skip
    for p, s in zip(paths, runs):
        before, after = s.get("before", {}), s.get("after", {})
        dm = s.get("deadline_misses", {})
        b, a = get(before, "policy"), get(after, "policy")
        sb, sa = get(before, "policy", "sim_l2t"), get(after, "policy", "sim_l2t")
        kept = s.get("kept") or {}
        if kept.get("episode") is None:
            where = "last"
        else:
            last_sim = f", {_cell(get(after, 'last', 'sim_l2t'), '.5f')}" if sim else ""
            where = f"{kept['arm_minutes']:.2f} ({_cell(get(after, 'last'), '.5f')}{last_sim})"
        sim_cells = (
            f" {_cell(sb, '.5f')} | {_cell(sa, '.5f')} | {_cell(pct(sa, sb), '+.1f', ' %')} |"
            if sim
            else ""
        )
        lines.append(
            f"| {Path(p).name} | {_cell(b, '.5f')} | {_cell(a, '.5f')} | {_cell(pct(a, b), '+.1f', ' %')} |{sim_cells} {where} | "
            f"{_cell(_number(s.get('arm_minutes')), '.2f')} ({_cell(_number(s.get('homing_minutes')), '.2f')}) | "
            f"{s.get('transitions')} | {s.get('gradient_steps')} | "
            f"{s.get('cuts')} | {s.get('fault') or 'none'} | {_misses_cell(dm.get('learning', {}), dm.get('quiet', {}))} | "
            f"{_ratio_cell(dm.get('learning', {}), dm.get('quiet', {}))} |"
        )
    if len(runs) > 1:  # the misses of every run pooled: one ratio for the round
        pooled = {w: {f: sum(int(r.get("deadline_misses", {}).get(w, {}).get(f, 0)) for r in runs) for f in ("periods", "misses")}
                  for w in ("learning", "quiet")}  # fmt: skip
        if pooled["learning"]["periods"] and pooled["quiet"]["periods"]:
            empty = " |" * (
                lines[0].count("|") - 4
            )  # every column but the run's and the two of misses
            lines.append(f"| pooled ({len(runs)} runs) |{empty} {_misses_cell(pooled['learning'], pooled['quiet'])} | "
                         f"{_ratio_cell(pooled['learning'], pooled['quiet'])} |")  # fmt: skip
    levels = next((r["before"] for r in runs if len(r.get("before", {})) > 1), {})
    if levels:
        if sim:
            lines += [
                "",
                "| baseline | L2_T (rad/s), emulator | simulated rig |",
                "|---|---:|---:|",
            ]
            lines += [f"| {k} | {_cell(get(levels, k), '.5f')} | {_cell(get(levels, k, 'sim_l2t'), '.5f')} |"
                      for k in levels if k not in ("policy", "last")]  # fmt: skip
        else:
            lines += ["", "| baseline | L2_T (rad/s), emulator |", "|---|---:|"]
            lines += [
                f"| {k} | {_cell(get(levels, k), '.5f')} |"
                for k in levels
                if k not in ("policy", "last")
            ]
    return "\n".join(lines)


def control_table(paths, control) -> str:
    """Markdown: the learning runs' misses (learning and quiet windows, pooled) against a
    control session's (``dahl-gym finetune --utd 0``: the learner idle throughout), every
    window of it counted, each ratio with its exact 95 % interval."""
    runs = [load_run(p)["summary"] for p in paths]
    control_summary = load_run(control)["summary"]
    dm_c = control_summary.get("deadline_misses", {})
    if int(control_summary.get("gradient_steps", 0)) != 0:
        raise ValueError(
            f"{control}: not a control session (it took gradient steps; run it with --utd 0)"
        )
    count = lambda dm, w: (
        int(dm.get(w, {}).get("misses", 0)),
        int(dm.get(w, {}).get("periods", 0)),
    )  # noqa: E731
    k_c, n_c = (sum(v) for v in zip(*(count(dm_c, w) for w in ("learning", "quiet", "other"))))
    if n_c == 0:
        raise ValueError(f"{control}: no deadline-miss counts in summary.json")
    lines = [
        "| run | misses (of periods) | rate (%) | against the control (95 % interval) |",
        "|---|---:|---:|---:|",
    ]
    for w in ("learning", "quiet"):
        k, n = (sum(v) for v in zip(*(count(r.get("deadline_misses", {}), w) for r in runs)))
        if n:
            lines.append(
                f"| {plural(len(runs), 'learning run')}, {w} windows (pooled) | {k} of {n} | {100 * k / n:.4f} | {ratio_text(k, n, k_c, n_c)} |"
            )
    lines.append(
        f"| control {Path(control).name}, learner idle, the whole session | {k_c} of {n_c} | {100 * k_c / n_c:.4f} | 1 |"
    )
    return "\n".join(lines)


def _setting(path) -> str:
    """A run's folder name without its seed suffix (``lr3e-4-s1`` -> ``lr3e-4``): the setting
    its seeds share."""
    import re

    return re.sub(r"-s\d+$", "", Path(path).name)


def validation_table(paths) -> str:
    """Markdown: per run, the evaluation episodes' L2_T on their reference (the validation
    reference unless ``--eval-reference paper``): the first (the starting weights), the kept
    (the lowest) and the last, each with its change from the first; then, for every setting
    (a run folder's name without ``-s<seed>``) with several runs, the mean changes. This is
    the table to choose a fine-tuning setting on: it reads no paper-trajectory trial."""
    runs = [load_run(p) for p in paths]
    lines = ["| run | reference | first (rad/s) | kept | change | last | change | gradient steps |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
    changes: dict = {}
    for run in runs:
        evals = [
            float(e["l2t"])
            for e in run["episodes"]
            if e["kind"] == "eval" and e["l2t"] not in ("", "nan")
        ]
        if len(evals) < 2:
            raise ValueError(
                f"{run['path']}: fewer than 2 evaluation episodes in episodes.csv (run with --eval-every > 0)"
            )
        first, kept, last = evals[0], min(evals), evals[-1]
        kc, lc = 100.0 * (kept / first - 1.0), 100.0 * (last / first - 1.0)
        changes.setdefault(_setting(run["path"]), []).append((kc, lc))
        reference = run["summary"].get("kept", {}).get("reference", "validation")
        lines.append(f"| {run['path'].name} | {reference} | {first:.4f} | {kept:.4f} | {kc:+.1f} % | {last:.4f} | {lc:+.1f} % | "
                     f"{run['summary'].get('gradient_steps')} |")  # fmt: skip
    groups = {k: v for k, v in changes.items() if len(v) > 1}
    if groups:
        lines += [
            "",
            "| setting | runs | mean change, kept | mean change, last |",
            "|---|---:|---:|---:|",
        ]
        lines += [
            f"| {k} | {len(v)} | {np.mean([c[0] for c in v]):+.1f} % | {np.mean([c[1] for c in v]):+.1f} % |"
            for k, v in groups.items()
        ]
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m agents.finetune.report", description=__doc__.splitlines()[0]
    )
    p.add_argument("runs", nargs="+", help="dahl-gym finetune output folders")
    p.add_argument("--out", help="write the learning curve PNG here")
    p.add_argument(
        "--control",
        help="a control session (dahl-gym finetune --utd 0): also print the runs' "
        "deadline misses against its, with 95 %% intervals",
    )
    add_flag(
        p,
        "--validation",
        "print the evaluation episodes' table instead (first, kept and "
        "last L2_T on the validation reference, mean changes per setting): "
        "the one to choose a setting on",
    )
    args = p.parse_args(argv)
    try:
        text = validation_table(args.runs) if args.validation else table(args.runs)
        if (
            args.control
        ):  # both tables before either is printed: a bad control prints nothing but the error
            text += "\n\n" + control_table(args.runs, args.control)
        print(text)
        if args.out:
            print(f"wrote {plot_runs(args.runs, args.out)}")
    except (FileNotFoundError, KeyError, ValueError, json.JSONDecodeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
