"""``dahl-gym evaluate``: baselines and residual policies in one table, over seeds.

Everything is scored by ONE loop, :func:`dahl_gym.runner.run_trial` (the paper's 10 s
trial on a scenario's rig, the loop of ``dahl-gym reproduce`` and of a real rig): a
baseline is a controller, and a residual policy is a controller too
(:class:`agents.controller.ResidualController`: its baseline plus the exported policy,
numpy only, exactly what runs on the hardware backend). So a policy is evaluated in the
form it is deployed in.

Seeds: sample i of an entry runs with the scenario draw / sensor-noise seed
``EVAL_SEED_BASE + i`` (never a training seed, so a ``randomized`` draw the policy never
saw); for a policy entry with several runs (training seeds), sample i uses run
``i mod len(runs)``. All samples of an entry on a scenario run as ONE batch through
``run_trial`` (row i on its own seed, bit for bit the trial it would be alone; a policy
entry's rows each with their own run's policy). Per entry and scenario: mean and 95 % t-interval of L2_T, peak
|w~| per joint, RMS applied torque per joint, the torque's smoothness per joint beside
L2_T (``torque_step_rms``: the RMS of the applied torque's sample-to-sample change, in Nm
per 1 ms sample; ``torque_hf_share``: the share of the torque's power, mean removed and
Hann-windowed, above 50 Hz), and the change of L2_T against the entry's base controller on the same seed (paired).

Scenarios are listed (and their figures named) by :attr:`Scenario.name`: a scenario file
``my_rig.yaml`` is ``my_rig`` (or the file's ``name:``), a repeated name gets ``#2``.

Scenario ``lab-matched`` (registered in :mod:`dahl_gym.scenarios`) is ``lab`` with the
friction equal to the controllers' model (no LuGre/Stribeck, asymmetry, position
dependence, drift or misidentified friction), same rigid-body errors, ripple, sensing and
actuation: the best a perfect friction compensation could do on the lab rig.
"""

from __future__ import annotations

import json
import math
import re
import textwrap
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from baselines import CONTROLLERS, DOB_SUFFIX, is_controller_name, make_controller
from dahl_gym.arm import Arm
from dahl_gym.extras import needs
from dahl_gym.metrics import l2t
from dahl_gym.rig import Rig
from dahl_gym.runner import Trial, run_trial
from dahl_gym.scenarios import Scenario, get_scenario

from .controller import ResidualController
from .policy_io import NumpyPolicy, load_policy

EVAL_SEED_BASE = 20_000
DEFAULT_SEEDS = 5
HF_CUTOFF_HZ = 50.0  # torque_hf_share: the share of the torque's power above this frequency


def torque_smoothness(
    torque: np.ndarray, dt: float, cutoff_hz: float = HF_CUTOFF_HZ
) -> tuple[list[float], list[float]]:
    """Per joint: the RMS of the torque's sample-to-sample change (Nm per sample) and the share
    of its power (mean removed, Hann window) above ``cutoff_hz``. torque: (T, 2) Nm at period ``dt`` s."""
    torque = np.asarray(torque, dtype=np.float64)
    step = (
        np.sqrt(np.mean(np.diff(torque, axis=0) ** 2, axis=0))
        if len(torque) > 1
        else np.zeros(torque.shape[1])
    )
    window = np.hanning(len(torque))[:, None]  # no leakage from the trial's ends into the high bins
    power = np.abs(np.fft.rfft((torque - torque.mean(axis=0)) * window, axis=0)) ** 2
    freqs = np.fft.rfftfreq(len(torque), d=dt)
    total = power[1:].sum(axis=0)
    high = power[freqs > cutoff_hz].sum(axis=0)
    share = np.divide(high, total, out=np.zeros_like(total), where=total > 0)
    return step.tolist(), share.tolist()


def t95(df: int) -> float:
    """The two-sided 95 % Student-t quantile with ``df`` degrees of freedom (``t.ppf(0.975, df)``)."""
    with needs("the 95 % intervals need scipy", "rl"):
        from scipy.stats import t
    return float(t.ppf(0.975, df))


def mean_ci(values) -> tuple[float, float]:
    """Mean and the half-width of its 95 % t-interval (0 for one sample or no spread)."""
    v = np.asarray(values, dtype=np.float64)
    if v.size < 2 or np.all(v == v[0]):  # no spread: exactly 0, not the rounding of the std
        return float(v.mean()), 0.0
    return float(v.mean()), float(t95(v.size - 1) * v.std(ddof=1) / math.sqrt(v.size))


# --- entries -------------------------------------------------------------------------------
@dataclass
class Entry:
    """A row of the table: a baseline (by name) or a residual policy group (one or more runs)."""

    label: str
    base: str  # the base controller's name
    policies: list[NumpyPolicy] = field(default_factory=list)
    sources: list[str] = field(default_factory=list)
    model: object = (
        None  # a baseline's model (model.yaml path, docs/identification.md); None = the paper's
    )
    options: dict = field(
        default_factory=dict
    )  # a +dob baseline's options (make_controller's DOB_OPTIONS)

    @property
    def is_policy(self) -> bool:
        return bool(self.policies)

    @property
    def is_derived(self) -> bool:
        """A policy or a compensated baseline (``pd-dahl+dob``): scored against its base."""
        return self.is_policy or self.label != self.base

    def controller(self, sample: int):
        """The controller of sample ``sample`` alone."""
        if not self.policies:
            name = (
                self.base + DOB_SUFFIX
                if self.label.startswith(self.base + DOB_SUFFIX)
                else self.base
            )
            return make_controller(
                name, model=self.model, **(self.options if name != self.base else {})
            )
        return ResidualController(self.policies[sample % len(self.policies)])

    def batch_controller(self, samples: int):
        """One controller for ``samples`` rows (row i as :meth:`controller` ``(i)``), or None
        when the entry's runs differ in what the controller is built from (metadata)."""
        if not self.policies:
            return self.controller(0)
        policies = [self.policies[i % len(self.policies)] for i in range(samples)]
        if any(p.metadata != policies[0].metadata for p in policies):
            return None
        return ResidualController(RowPolicies(policies))


class RowPolicies:
    """Policies with one metadata acting row by row: row i's action is ``policies[i].act`` of
    row i alone, exactly as if it ran by itself (so a batch of seeds is one trial)."""

    def __init__(self, policies: list[NumpyPolicy]) -> None:
        self.policies = policies
        self.metadata = policies[0].metadata
        self.obs_size = policies[0].obs_size

    def act(self, obs: np.ndarray) -> np.ndarray:
        if obs.shape[0] != len(self.policies):
            raise ValueError(f"{len(self.policies)} policies for {obs.shape[0]} rows")
        return np.concatenate([p.act(obs[i : i + 1]) for i, p in enumerate(self.policies)])


def policy_entry(paths: list[str], label: str | None = None, which: str = "best") -> Entry:
    """An entry of exported ``.npz`` files and/or training run folders (loaded via torch)."""
    policies = []
    for p in paths:
        path = Path(p)
        if path.is_dir():
            from .training import load_run_policy

            policies.append(load_run_policy(path, which))
        else:
            policies.append(load_policy(path))
    bases = {pol.metadata["baseline"] for pol in policies}
    if len(bases) != 1:
        raise ValueError(f"one policy entry must share one baseline, got {sorted(bases)}")
    base = bases.pop()
    algo = policies[0].metadata.get("algo", "policy")
    return Entry(
        label=label or f"{base} + {algo}",
        base=base,
        policies=policies,
        sources=[str(p) for p in paths],
    )


# --- the loop --------------------------------------------------------------------------------
def _samples(trial: Trial) -> list[dict[str, Any]]:
    """Per row of a trial: metrics and the error history (each row's arrays on their own, so
    a row of a batch scores exactly as the same trial run alone)."""
    out = []
    for i in range(trial.w_d.shape[1]):
        row = trial.row(i)
        error = np.ascontiguousarray(row.velocity_error)  # (T+1, 1, 2) rad/s
        torque = np.ascontiguousarray(row.torque[:, 0, :])  # (T, 2) Nm
        dt = float(trial.t[1] - trial.t[0])
        step, hf = torque_smoothness(torque, dt)
        out.append({
            "l2t": float(l2t(error, dt=dt)[0]), "peak_deg_s": row.peaks_deg_s()[0].tolist(),
            "rms_torque": np.sqrt(np.mean(torque**2, axis=0)).tolist(), "torque_step_rms": step, "torque_hf_share": hf,
            "t": trial.t, "velocity_error": error[:, 0, :],
        })  # fmt: skip
    return out


def score(controller, scenario: Scenario, seed: int) -> dict[str, Any]:
    """One trial (the one loop of baselines and policies) on seed ``seed``: metrics and history."""
    return _samples(run_trial(controller, scenario, seed=np.random.default_rng(seed)))[0]


def score_entry(entry: Entry, scenario: Scenario | Arm, seeds: int) -> list[dict[str, Any]]:
    """Samples 0..seeds-1 of ``entry`` on ``scenario``: one batched trial of ``seeds`` rows
    (row i on ``default_rng(EVAL_SEED_BASE + i)``), or one trial each where the entry's
    runs cannot share a controller. On an :class:`~dahl_gym.arm.Arm` (e.g. a UDP link to
    the emulator or a real arm), one trial per sample on that arm."""
    if isinstance(scenario, Arm):
        return [
            _samples(run_trial(entry.controller(i), scenario, seed=EVAL_SEED_BASE + i))[0]
            for i in range(seeds)
        ]
    controller = entry.batch_controller(seeds)
    if controller is None:
        return [score(entry.controller(i), scenario, EVAL_SEED_BASE + i) for i in range(seeds)]
    rng = [np.random.default_rng(EVAL_SEED_BASE + i) for i in range(seeds)]
    return _samples(run_trial(controller, Rig(scenario, num_envs=seeds), seed=rng))


def evaluate(
    entries: list[Entry],
    scenarios: list[str | Arm],
    seeds: int = DEFAULT_SEEDS,
    keep_histories: bool = True,
) -> dict:
    """Every entry on every scenario for ``seeds`` samples; the result dict (JSON-ready but histories).

    scenarios: scenario names (or files), or :class:`~dahl_gym.arm.Arm` objects; each is
    listed under its ``name`` (a file's :attr:`Scenario.name`, not its path), made unique
    with ``#2``, ``#3`` where two share one."""
    if seeds < 1:
        raise ValueError(f"seeds must be >= 1, got {seeds}")
    result: dict[str, Any] = {"seeds": seeds, "seed_base": EVAL_SEED_BASE, "scenarios": {}}
    histories: dict[str, dict[str, np.ndarray]] = {}
    for item in scenarios:
        scenario = item if isinstance(item, Arm) else get_scenario(item)
        name = first = str(item.name if isinstance(item, Arm) else scenario.name)
        k = 2
        while name in result["scenarios"]:
            name, k = f"{first}#{k}", k + 1
        result["scenarios"][name] = {}
        rows: dict[str, dict] = {}
        base_l2t: dict[str, list[float]] = {}
        needed = [e for e in entries if not e.is_derived] + [
            Entry(e.base, e.base) for e in entries if e.is_derived
        ]
        for entry in needed:  # the base controllers first (paired improvement)
            if entry.base in base_l2t:
                continue
            samples = score_entry(entry, scenario, seeds)
            base_l2t[entry.base] = [s["l2t"] for s in samples]
            if not any(e.label == entry.label and not e.is_derived for e in entries):
                continue
            rows[entry.label] = _summarise(entry, samples, base_l2t[entry.base])
            if keep_histories:
                histories.setdefault(name, {})[entry.label] = (
                    samples[0]["t"],
                    samples[0]["velocity_error"],
                )
        for entry in entries:
            if not entry.is_derived:
                continue
            samples = score_entry(entry, scenario, seeds)
            rows[entry.label] = _summarise(entry, samples, base_l2t[entry.base])
            if keep_histories:
                histories.setdefault(name, {})[entry.label] = (
                    samples[0]["t"],
                    samples[0]["velocity_error"],
                )
        order = [e.label for e in entries if e.label in rows]
        result["scenarios"][name] = {label: rows[label] for label in order}
    result["_histories"] = histories
    return result


def _summarise(entry: Entry, samples: list[dict], base: list[float]) -> dict:
    l2t = [s["l2t"] for s in samples]
    peaks = np.array([s["peak_deg_s"] for s in samples])
    rms = np.array([s["rms_torque"] for s in samples])
    step = np.array([s["torque_step_rms"] for s in samples])
    hf = np.array([s["torque_hf_share"] for s in samples])
    change = [100.0 * (v / b - 1.0) for v, b in zip(l2t, base)]
    m, ci = mean_ci(l2t)
    cm, cci = mean_ci(change)
    return {
        "base": entry.base,
        "policy": entry.is_policy,
        "derived": entry.is_derived,
        "sources": entry.sources,
        "l2t": l2t,
        "l2t_mean": m,
        "l2t_ci95": ci,
        "peak_deg_s_mean": peaks.mean(axis=0).tolist(),
        "rms_torque_mean": rms.mean(axis=0).tolist(),
        "torque_step_rms": step.tolist(),  # per sample, per joint: RMS of tau[k+1] - tau[k], Nm per 1 ms sample
        "torque_step_rms_mean": step.mean(axis=0).tolist(),
        "torque_hf_share_mean": hf.mean(
            axis=0
        ).tolist(),  # share of torque power above HF_CUTOFF_HZ
        "change_vs_base_pct": change,
        "change_vs_base_pct_mean": cm,
        "change_vs_base_pct_ci95": cci,
    }


# --- output --------------------------------------------------------------------------------
def format_table(result: dict) -> str:
    """Markdown tables, one per scenario. dtau RMS: the RMS of the applied torque's
    sample-to-sample change per joint (Nm per 1 ms sample; the torque's smoothness, beside
    L2_T); >50 Hz: the share of the torque's power above 50 Hz."""
    out = []
    n = result["seeds"]

    def pm(mean: float, ci: float, digits: int) -> str:  # one seed has no interval: no "± 0"
        return f"{mean:.{digits}f}" if n < 2 else f"{mean:.{digits}f} ± {ci:.{digits}f}"

    for name, rows in result["scenarios"].items():
        what = "1 seed, no interval" if n < 2 else f"{n} seeds, mean ± 95 % CI"
        out.append(f"Scenario: {name} (paper trajectory, {what})\n")
        out.append("| controller | L2_T (rad/s) | dtau1 RMS (Nm/sample) | dtau2 RMS (Nm/sample) | peak w~1 (deg/s) | peak w~2 (deg/s) | "
                   "RMS tau1 (Nm) | RMS tau2 (Nm) | tau >50 Hz (1 / 2) | L2_T vs base |")  # fmt: skip
        out.append("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
        for label, r in rows.items():
            change = (
                "-"
                if not r.get("derived", r["policy"])
                else f"{'+' if r['change_vs_base_pct_mean'] >= 0 else ''}"
                f"{pm(r['change_vs_base_pct_mean'], r['change_vs_base_pct_ci95'], 1)} %"
            )
            step = r.get("torque_step_rms_mean", [float("nan")] * 2)
            hf = r.get("torque_hf_share_mean", [float("nan")] * 2)
            out.append(
                f"| {label} | {pm(r['l2t_mean'], r['l2t_ci95'], 5)} | {step[0]:.4f} | {step[1]:.4f} | {r['peak_deg_s_mean'][0]:.3f} | "
                f"{r['peak_deg_s_mean'][1]:.3f} | {r['rms_torque_mean'][0]:.3f} | {r['rms_torque_mean'][1]:.3f} | "
                f"{100 * hf[0]:.1f} % / {100 * hf[1]:.1f} % | {change} |"
            )
        out.append("")
    return "\n".join(out).rstrip() + "\n"


def gap_closure(
    result: dict, scenario: str = "lab", matched: str = "lab-matched"
) -> dict[str, float]:
    """Share of the gap base(lab) - base(lab-matched) that each policy (or +dob entry) closes, per label."""
    rows, mrows = result["scenarios"].get(scenario), result["scenarios"].get(matched)
    if rows is None or mrows is None:
        return {}
    out = {}
    for label, r in rows.items():
        if not r.get("derived", r["policy"]) or r["base"] not in rows or r["base"] not in mrows:
            continue
        gap = rows[r["base"]]["l2t_mean"] - mrows[r["base"]]["l2t_mean"]
        if gap > 0:
            out[label] = (rows[r["base"]]["l2t_mean"] - r["l2t_mean"]) / gap
    return out


def table_and_gaps(result: dict) -> tuple[str, dict[str, float]]:
    """:func:`format_table` followed by one line per :func:`gap_closure` entry; (text, gaps)."""
    table = format_table(result)
    gaps = gap_closure(result)
    if gaps:
        lines = (
            f"Gap to the model-matched plant closed by {k} on lab: {100 * v:.1f} %"
            for k, v in gaps.items()
        )
        table += "\n" + "\n".join(lines) + "\n"
    return table, gaps


def to_json(result: dict) -> str:
    return json.dumps({k: v for k, v in result.items() if not k.startswith("_")}, indent=2) + "\n"


def _slug(name: str) -> str:
    """A file-name part for a scenario or arm name (``udp://127.0.0.1:5005 (...)`` -> ``udp_127.0.0.1_5005``)."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name.split(" (")[0]).strip("_")


def spread_label(seeds: int, cis: list[float]) -> str:
    """What a bar chart's error bars really show: a 95 % CI over seeds, or that there is none."""
    if seeds < 2:
        return "1 seed, no interval"
    if not any(c > 0 for c in cis):
        return f"{seeds} seeds, all equal: no spread (deterministic), no interval"
    note = "; bars without one: the same value on every seed" if any(c == 0 for c in cis) else ""
    return f"mean ± 95 % CI over {seeds} seeds{note}"


def write_figures(result: dict, out: Path) -> list[Path]:
    """Per scenario: Fig. 10-style L2_T bars (values on the bars, a log axis when one is 20x
    another, error bars the 95 % CI over seeds where there is spread) and the error histories
    (sample 0), one colour per controller throughout (:func:`dahl_gym.figures.controller_colors`),
    the scenario's name in every title, legends beside the traces."""
    from dahl_gym.figures import _pyplot, bars, controller_colors

    plt = _pyplot()
    paths = []
    colors = controller_colors([label for rows in result["scenarios"].values() for label in rows])
    for name, rows in result["scenarios"].items():
        labels = list(rows)
        fig, ax = plt.subplots(figsize=(max(5.0, 1.1 * len(labels) + 2), 3.8))
        means = [rows[k]["l2t_mean"] for k in labels]
        cis = [rows[k]["l2t_ci95"] for k in labels]
        log = bars(ax, labels, means, cis if any(c > 0 for c in cis) else None, colors)
        ax.set_ylabel("$L_2^T$ (rad/s)" + (", log scale" if log else ""))
        title = f"$L_2^T$ on {name}, paper trajectory ({spread_label(result['seeds'], cis)})"
        ax.set_title(
            textwrap.fill(title, width=int(13 * fig.get_figwidth())), fontsize=9
        )  # never cut at the edges
        fig.tight_layout()
        path = out / f"fig10_l2t_{_slug(name)}.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        paths.append(path)
        hist = result.get("_histories", {}).get(name, {})
        if hist:
            fig, axes = plt.subplots(2, 1, sharex=True, figsize=(9, 5))
            for label, (t, err) in hist.items():
                for j, ax in enumerate(axes):
                    ax.plot(t, np.degrees(err[:, j]), lw=0.7, label=label, color=colors.get(label))
            for j, ax in enumerate(axes):
                ax.set_ylabel(f"$\\tilde\\omega_{j + 1}$ (deg/s)")
                ax.grid(alpha=0.3)
            handles, names = axes[0].get_legend_handles_labels()
            axes[-1].set_xlabel("t (s)")
            fig.suptitle(
                f"Velocity error on {name}, paper trajectory (sample 0: seed {result.get('seed_base', EVAL_SEED_BASE)})"
            )
            fig.tight_layout(
                rect=(0, 0, 0.8, 1)
            )  # the legend to the right of the traces, not on them
            fig.legend(
                handles,
                names,
                loc="center left",
                bbox_to_anchor=(0.8, 0.5),
                fontsize=8,
                frameon=False,
            )
            path = out / f"errors_{_slug(name)}.png"
            fig.savefig(path, dpi=120)
            plt.close(fig)
            paths.append(path)
            paths.append(reversal_figure(hist, name, colors, out / f"reversals_{_slug(name)}.png"))
    return paths


def reversal_windows(
    t: np.ndarray, err: np.ndarray, joint: int = 1, count: int = 3, half_width: float = 0.15
) -> list[tuple[float, float]]:
    """The ``count`` reversals of the paper trajectory's w_d on ``joint`` (0-based) where
    ``err[:, joint]`` (rad/s, shape (N, 2) on the samples ``t``, s) peaks highest, as time
    windows (start, end) of +- ``half_width`` s around each zero crossing of w_d."""
    from dahl_gym.trajectory import desired_velocity

    w = desired_velocity(t)[:, joint]
    crossings = np.flatnonzero(np.sign(w[1:]) * np.sign(w[:-1]) < 0) + 1
    scored = []
    for k in crossings:
        inside = np.abs(t - t[k]) <= half_width
        scored.append((float(np.max(np.abs(err[inside, joint]))), float(t[k])))
    chosen = sorted(tc for _, tc in sorted(scored, reverse=True)[:count])
    return [(tc - half_width, tc + half_width) for tc in chosen]


def reversal_figure(hist: dict, name: str, colors: dict, path: Path) -> Path:
    """Joint 2's velocity error around the paper trajectory's three worst reversals (of the
    first controller in ``hist``: {label: (t (N,), error (N, 2) rad/s)}), every controller."""
    from dahl_gym.figures import _pyplot

    plt = _pyplot()
    first_t, first_err = next(iter(hist.values()))
    windows = reversal_windows(first_t, first_err)
    fig, axes = plt.subplots(1, max(len(windows), 1), sharey=True, figsize=(10, 3.4), squeeze=False)
    for ax, (lo, hi) in zip(axes[0], windows):
        for label, (t, err) in hist.items():
            inside = (t >= lo) & (t <= hi)
            ax.plot(
                t[inside], np.degrees(err[inside, 1]), lw=0.9, label=label, color=colors.get(label)
            )
        ax.axvline(0.5 * (lo + hi), color="0.6", lw=0.6, ls=":")
        ax.set_xlabel("t (s)")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("$\\tilde\\omega_2$ (deg/s)")
    handles, names = axes[0][0].get_legend_handles_labels()
    fig.suptitle(
        f"Joint 2 at the velocity reversals of w_d (dotted) on {name}: the three largest spikes of {next(iter(hist))}",
        fontsize=9,
    )
    fig.tight_layout(rect=(0, 0, 0.8, 1))
    fig.legend(
        handles, names, loc="center left", bbox_to_anchor=(0.8, 0.5), fontsize=8, frameon=False
    )
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def baseline_entries(
    names: list[str] | None = None, model=None, dob: dict | None = None
) -> list[Entry]:
    """Entries of baselines by name: the four, or one with ``+dob`` (scored against its base);
    ``model``: their model (an identified arm's ``model.yaml``), default the paper's.
    ``dob``: the ``+dob`` entries' options (``observer_bandwidth``, ``filter_bandwidth``,
    ``action_period``; a model file's ``dob:`` section otherwise). A name may carry its own:
    ``pd-dahl+dob@50/50/10`` is K_O 50 /s, K_F 50 /s, P 10 (the earlier default, for a
    continuity column). A +dob entry whose options are not the defaults is labelled with
    them, e.g. ``pd-dahl+dob (K_O 50, K_F 50, P 10)``."""
    from dahl_gym import defaults

    names = list(CONTROLLERS) if names is None else names
    parsed = [_dob_name(n) for n in names]
    for n, _ in parsed:
        if not is_controller_name(n):
            raise ValueError(
                f"unknown baseline {n!r}; valid names: {', '.join(CONTROLLERS)} (each also with {DOB_SUFFIX!r})"
            )
    standard = {"observer_bandwidth": defaults.DOB_OBSERVER_BANDWIDTH, "filter_bandwidth": defaults.DOB_FILTER_BANDWIDTH,
                "action_period": defaults.DOB_ACTION_PERIOD}  # fmt: skip
    out = []
    for n, own in parsed:
        if not n.endswith(DOB_SUFFIX):
            out.append(Entry(n, n, model=model))
            continue
        options = {**(dob or {}), **own}
        label = n
        if options or model is not None:
            c = make_controller(n, model=model, **options)
            if c.dob_options() != standard:
                label = f"{n} (K_O {c.observer_bandwidth:g}, K_F {c.filter_bandwidth:g}, P {c.action_period})"
            if "feedforward" in options:
                label += " + feed-forward"
        out.append(Entry(label, n[: -len(DOB_SUFFIX)], model=model, options=options))
    return out


def _dob_name(name: str) -> tuple[str, dict]:
    """``NAME+dob@K_O/K_F/P`` -> (``NAME+dob``, its options); any other name as is, no options."""
    if not isinstance(name, str) or "@" not in name:
        return name, {}
    base, _, spec = name.partition("@")
    parts = spec.split("/")
    try:
        if not base.endswith(DOB_SUFFIX) or len(parts) != 3:
            raise ValueError
        k_o, k_f, period = float(parts[0]), float(parts[1]), float(parts[2])
    except ValueError:
        raise ValueError(f"baseline {name!r}: options go as NAME+dob@K_O/K_F/P (1/s, 1/s, samples), "
                         "e.g. pd-dahl+dob@50/50/10") from None  # fmt: skip
    return base, {"observer_bandwidth": k_o, "filter_bandwidth": k_f, "action_period": period}
