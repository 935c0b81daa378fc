"""``dahl-gym curves RUN [RUN ...]``: learning curves of training runs, one line per algorithm.

Reads each run's ``config.json`` and ``evaluations.json`` (:mod:`agents.training`) and draws

* the validation set (the rows model selection runs on): L2_T of the evaluated
  deterministic policy against the wall clock (minutes, ``train_s``: less the time spent
  on the +dob levels and report evaluations, so runs with and without them compare) and
  against env steps, two panels; one colour per algorithm (runs grouped by the config's
  ``algo``, and by its training ``scenario`` where one algorithm's runs differ in it), the mean over seeds as a thick line, each seed thin, a band (95 % t-interval
  from 3 seeds, min-max for 2), and the baseline (the fresh policy) and pd-dahl+dob levels
  as horizontal lines;
* for each report scenario the runs recorded (``report_scenarios``, e.g. ``lab``): the
  L2_T on the paper trajectory of the model *chosen on the validation set so far* (what
  the run would deploy at that time; never a choice made on the test rig), with the
  baseline, +dob and -70 % levels, in ``<out stem>_report_<scenario>.png``.

The printed table gives, per algorithm, the wall-clock minutes until the chosen model
reaches the +dob level and -70 % against the baseline on each report scenario (and the
+dob level on the validation set): mean over the seeds that reach it, with how many do.

A folder that is not a run but holds runs (a sweep's ``out``) stands for those runs.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dahl_gym.text import plural

from .sweep import scenario_label

#: Colours by algorithm, the same in every curves figure.
ALGO_COLORS = {
    "sac": "tab:blue",
    "td3": "tab:orange",
    "ppo": "tab:green",
    "tqc": "tab:purple",
    "crossq": "tab:brown",
}
TARGET_REDUCTION = 0.70  # "-70 % against the baseline" on the report scenarios


class CurvesError(ValueError):
    """A folder that is not a training run, or a run without usable evaluations."""


@dataclass
class RunCurve:
    """One run's evaluations as arrays (time in minutes of training wall clock)."""

    path: Path
    algo: str
    seed: int
    config: dict
    minutes: np.ndarray
    steps: np.ndarray
    l2t: np.ndarray
    selection: (
        np.ndarray
    )  # the key the trainer chose the best model by (l2t, or ratio on a mixture)
    baseline: float
    dob: float | None
    report: dict[str, np.ndarray] = field(default_factory=dict)  # scenario -> L2_T per evaluation
    report_baseline: dict[str, float] = field(default_factory=dict)
    report_dob: dict[str, float] = field(default_factory=dict)

    def chosen(self) -> np.ndarray:
        """Index of the model chosen on the validation set after each evaluation (first best kept)."""
        best, out = 0, np.zeros(len(self.l2t), dtype=np.int64)
        for i, v in enumerate(self.selection):
            if v < self.selection[best]:
                best = i
            out[i] = best
        return out

    def minutes_to(self, target: float, scenario: str | None = None) -> float | None:
        """Minutes until the model chosen on validation is at or below ``target`` (on the report
        scenario ``scenario``, or on the validation set); None if it never is."""
        values = self.l2t if scenario is None else self.report[scenario]
        for i, c in enumerate(self.chosen()):
            if values[c] <= target:
                return float(self.minutes[i])
        return None


def find_runs(paths) -> list[Path]:
    """Run folders from ``paths`` (a run, or a folder of runs); CurvesError for anything else."""
    out: list[Path] = []
    for p in paths:
        path = Path(p)
        if not path.exists():
            raise CurvesError(f"{path}: no such folder")
        if not path.is_dir():
            raise CurvesError(
                f"{path}: not a training run folder (a file; give the run's folder, e.g. runs/NAME)"
            )
        if (path / "config.json").is_file():
            out.append(path)
            continue
        inside = sorted(c.parent for c in path.glob("*/config.json")) or sorted(
            c.parent for c in path.glob("*/*/config.json")
        )
        inside = [c for c in inside if (c / "evaluations.json").is_file()]
        if not inside:
            raise CurvesError(
                f"{path}: not a training run (no config.json) and no run folders inside it"
            )
        out.extend(inside)
    if not out:
        raise CurvesError("no runs given")
    return out


def _read_json(path: Path, what: str):
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise CurvesError(f"{path.parent}: no {path.name} ({what})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CurvesError(f"{path}: not valid JSON ({exc})") from None


def load_run(path: str | Path) -> RunCurve:
    """A run's curve; CurvesError naming the problem if it is not a usable run."""
    path = Path(path)
    if not (path / "config.json").is_file():
        raise CurvesError(f"{path}: not a training run (no config.json)")
    config = _read_json(path / "config.json", "not a training run")
    evals = _read_json(path / "evaluations.json", "the run has not been evaluated yet")
    if not isinstance(config, dict) or "algo" not in config:
        raise CurvesError(f"{path}/config.json: not a dahl-gym training config (no 'algo')")
    if (
        not isinstance(evals, list)
        or not evals
        or not all(isinstance(e, dict) and "l2t" in e and "steps" in e for e in evals)
    ):
        raise CurvesError(
            f"{path}/evaluations.json: no evaluations (expected a list of {{steps, time_s, l2t}})"
        )
    first = evals[0]
    seconds = np.array([e.get("train_s", e.get("time_s", 0.0)) for e in evals], dtype=np.float64)
    key = "ratio" if "," in str(config.get("eval_scenario", "")) else "l2t"
    run = RunCurve(
        path=path, algo=str(config["algo"]), seed=int(config.get("seed", 0)), config=config, minutes=seconds / 60.0,
        steps=np.array([e["steps"] for e in evals], dtype=np.float64), l2t=np.array([e["l2t"] for e in evals], dtype=np.float64),
        selection=np.array([e.get(key, e["l2t"]) for e in evals], dtype=np.float64), baseline=float(first["l2t"]),
        dob=None if first.get("dob_l2t") is None else float(first["dob_l2t"]),
    )  # fmt: skip
    names = [
        n for n in (first.get("report") or {}) if all(n in (e.get("report") or {}) for e in evals)
    ]
    for name in names:
        run.report[name] = np.array([e["report"][name] for e in evals], dtype=np.float64)
        run.report_baseline[name] = float(first["report"][name])
        if name in (first.get("report_dob") or {}):
            run.report_dob[name] = float(first["report_dob"][name])
    return run


def _training_set(run: RunCurve) -> str:
    """The run's training scenario, as a short name (a scenario file's stem; the sweep's label)."""
    return scenario_label(run.config.get("scenario", "?"))


def group_runs(runs: list[RunCurve]) -> dict[str, list[RunCurve]]:
    """Runs by algorithm, in a fixed order (the known algorithms first). When the runs of
    one algorithm were trained on different scenarios, by algorithm and training scenario
    (``"tqc (rig-a-identified-tight)"``), so that seeds of one setup are never pooled with
    another's."""
    scenarios: dict[str, set[str]] = {}
    for r in runs:
        scenarios.setdefault(r.algo, set()).add(_training_set(r))
    groups: dict[str, list[RunCurve]] = {}
    for r in runs:
        key = r.algo if len(scenarios[r.algo]) == 1 else f"{r.algo} ({_training_set(r)})"
        groups.setdefault(key, []).append(r)
    rank = {a: i for i, a in enumerate(ALGO_COLORS)}
    order = sorted(
        groups, key=lambda k: (rank.get(groups[k][0].algo, len(rank)), groups[k][0].algo, k)
    )
    return {k: sorted(groups[k], key=lambda r: r.seed) for k in order}


def _colors(groups: dict[str, list[RunCurve]]) -> dict[str, str | None]:
    """One colour per group: the algorithm's own for its first group, then shades nobody else uses."""
    spare = iter(["tab:red", "tab:olive", "tab:cyan", "tab:pink", "tab:gray", "black"])
    out: dict[str, str | None] = {}
    taken: set[str] = set()
    for key, runs in groups.items():
        algo = runs[0].algo
        if algo in ALGO_COLORS and algo not in taken:
            out[key] = ALGO_COLORS[algo]
        else:
            out[key] = next(spare, None)
        taken.add(algo)
    return out


def band(xs: list[np.ndarray], ys: list[np.ndarray], points: int = 200):
    """Mean and band of curves ``(x_i, y_i)`` on a common grid over their shared range:
    (grid, mean, low, high, label); the band is the 95 % t-interval from 3 curves, min-max for 2."""
    end = min(float(x[-1]) for x in xs)
    start = max(float(x[0]) for x in xs)
    grid = np.linspace(start, end, points) if end > start else np.array([start])
    values = np.array([np.interp(grid, x, y) for x, y in zip(xs, ys)])
    mean = values.mean(axis=0)
    n = len(xs)
    if n >= 3:
        from .evaluation import t95

        half = t95(n - 1) * values.std(axis=0, ddof=1) / math.sqrt(n)
        return grid, mean, mean - half, mean + half, f"95 % CI, {n} seeds"
    if n == 2:
        return grid, mean, values.min(axis=0), values.max(axis=0), "min-max, 2 seeds"
    return grid, mean, None, None, "1 seed"


def _level(values: list[float]) -> float | None:
    values = [v for v in values if v is not None]
    return float(np.mean(values)) if values else None


def _plot(groups: dict[str, list[RunCurve]], value, levels: list[tuple[str, float | None, str, str]], title: str,
          ylabel: str, out: Path) -> Path:  # fmt: skip
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.6), sharey=True)
    colors = _colors(groups)
    for ax, axis, xlabel in ((axes[0], "minutes", "wall clock, min (training; evaluations of the report/+dob levels excluded)"),
                             (axes[1], "steps", "env steps")):  # fmt: skip
        for algo, runs in groups.items():
            color = colors[algo]
            xs = [getattr(r, axis) for r in runs]
            ys = [value(r) for r in runs]
            for x, y in zip(xs, ys):
                ax.plot(x, y, color=color, lw=0.8, alpha=0.35)
            grid, mean, low, high, label = band(xs, ys)
            ax.plot(grid, mean, color=color, lw=2.2, label=f"{algo} ({label})")
            if low is not None:
                ax.fill_between(grid, low, high, color=color, alpha=0.18, lw=0)
        for name, v, style, color in levels:
            if v is not None:
                ax.axhline(v, ls=style, color=color, lw=1.3, label=f"{name} {v:.5f}")
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel(ylabel)
    axes[1].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    fig.suptitle(title)
    from dahl_gym.figures import save_figure

    return save_figure(fig, out)


def _safe(name: str) -> str:
    stem = Path(name).stem if Path(name).suffix else name
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in stem)


def _minutes_text(values: list[float | None]) -> str:
    reached = [v for v in values if v is not None]
    if not reached:
        return f"not reached (0/{plural(len(values), 'seed')})"
    text = f"at {np.mean(reached):.1f} min"
    if len(reached) > 1:
        text += f" ({min(reached):.1f}-{max(reached):.1f})"
    return text + f", {len(reached)}/{plural(len(values), 'seed')}"


@dataclass
class CurvesResult:
    figures: list[Path]
    lines: list[str]
    table: dict


def curves(paths, out: str | Path | None = None) -> CurvesResult:
    """Draw the learning curves of the runs at ``paths`` (runs or folders of runs) to ``out``
    (default ``curves.png`` in the run, or in the runs' common folder); the report figures
    beside it; returns the figure paths, the printed lines and the times to reach as a dict."""
    runs = [load_run(p) for p in find_runs(paths)]
    groups = group_runs(runs)
    if out is None:
        folders = sorted({r.path.resolve() for r in runs})
        common = (
            folders[0]
            if len(folders) == 1
            else Path(os.path.commonpath([str(f.parent) for f in folders]))
        )
        out = common / "curves.png"
    out = Path(out)
    if out.suffix.lower() != ".png":
        raise CurvesError(f"--out {out}: the figure is a .png file")
    lines: list[str] = []
    validation = {str(r.config.get("eval_scenario")) for r in runs}
    if len({round(r.baseline, 12) for r in runs}) > 1:
        lines.append("warning: the runs' baseline levels differ: they were not evaluated on the same validation set "
                     f"(eval scenarios {', '.join(sorted(validation))})")  # fmt: skip
    baseline, dob = _level([r.baseline for r in runs]), _level([r.dob for r in runs])
    base_name = runs[0].config.get("baseline", "baseline")
    compensated = bool((runs[0].config.get("env") or {}).get("compensate_disturbance"))
    if (
        compensated
    ):  # the policy sits on baseline+dob: the fresh policy's level is +dob's, no separate line
        base_name, dob = f"{base_name}+dob (the fresh policy)", None
    rows = runs[0].config.get("eval_episodes")
    title = (f"L2_T on the validation set ({', '.join(sorted(validation))}, {plural(rows, 'rig') if rows else '? rigs'}, held-out family "
             f"references; the model selection set), {plural(len(runs), 'run')}")  # fmt: skip
    figures = [_plot(groups, lambda r: r.l2t, [(base_name, baseline, "--", "k"), (f"{base_name}+dob", dob, "-.", "0.45")],
                     title, "L2_T, rad/s", out)]  # fmt: skip
    table: dict = {"validation": {}, "report": {}}
    lines.append(
        f"validation set: {base_name} {baseline:.5f} rad/s"
        + ("" if dob is None else f", {base_name}+dob {dob:.5f}")
    )
    for algo, group in groups.items():
        last = [float(r.l2t[r.chosen()[-1]]) for r in group]
        entry = {"chosen_l2t": last, "minutes_total": [float(r.minutes[-1]) for r in group]}
        text = f"  {algo}: chosen model {np.mean(last):.5f} after {np.mean(entry['minutes_total']):.1f} min"
        if dob is not None:
            entry["minutes_to_dob"] = [r.minutes_to(dob) for r in group]
            text += f"; +dob level {_minutes_text(entry['minutes_to_dob'])}"
        table["validation"][algo] = entry
        lines.append(text)
    names = sorted({n for r in runs for n in r.report})
    for name in names:
        shown = scenario_label(name)  # a scenario file: its name, not its path
        having = {a: [r for r in g if name in r.report] for a, g in groups.items()}
        having = {a: g for a, g in having.items() if g}
        base = _level([r.report_baseline[name] for g in having.values() for r in g])
        dob_r = (
            None
            if compensated
            else _level([r.report_dob.get(name) for g in having.values() for r in g])
        )
        target = (1.0 - TARGET_REDUCTION) * base
        path = out.with_name(f"{out.stem}_report_{_safe(name)}{out.suffix}")
        levels = [(base_name, base, "--", "k"), (f"{base_name}+dob", dob_r, "-.", "0.45"),
                  (f"-{100 * TARGET_REDUCTION:.0f} %", None if compensated else target, ":", "tab:red")]  # fmt: skip
        figures.append(_plot(having, lambda r, n=name: r.report[n][r.chosen()], levels,
                             f"L2_T on {shown} (test rig, paper trajectory) of the model chosen on the validation set so far",
                             "L2_T, rad/s", path))  # fmt: skip
        lines.append(f"report {shown} (paper trajectory; the model chosen on validation): {base_name} {base:.5f}"
                     + ("" if dob_r is None else f", +dob {dob_r:.5f}") + ("" if compensated else f", -70 % {target:.5f}"))  # fmt: skip
        table["report"][name] = {}
        for algo, group in having.items():
            entry = {"chosen_l2t": [float(r.report[name][r.chosen()[-1]]) for r in group],
                     "minutes_to_target": [r.minutes_to(target, name) for r in group]}  # fmt: skip
            parts = []
            if dob_r is not None:
                entry["minutes_to_dob"] = [r.minutes_to(dob_r, name) for r in group]
                parts.append(f"+dob level {_minutes_text(entry['minutes_to_dob'])}")
            if not compensated:  # -70 % is against pd-dahl, whose level such runs do not record
                parts.append(f"-70 % {_minutes_text(entry['minutes_to_target'])}")
            parts.append(f"the chosen model at the end {np.mean(entry['chosen_l2t']):.5f}")
            text = f"  {algo}: " + "; ".join(parts)
            table["report"][name][algo] = entry
            lines.append(text)
    if not names:
        lines.append(
            "no report scenarios in these runs (train with --report-scenarios lab for the test-rig curves)"
        )
    lines.extend(f"figure: {f}" for f in figures)
    return CurvesResult(figures=figures, lines=lines, table=table)
