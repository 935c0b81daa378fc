"""``dahl-gym sweep CONFIG``: seeds x baselines x algorithms x scenarios, then one table.

CONFIG (YAML)::

    out: runs/sweep             # one run folder per job: <out>/<baseline>-<algo>[-<variant>]-<scenario>-s<seed>
    seeds: [0, 1, 2, 3, 4]
    baselines: [pd-dahl]
    algos: [sac]
    scenarios: [randomized]     # training scenarios (or mixtures of rows)
    variants:                   # named hyperparameter sets, each trained with every algo (optional)
      base: {}
      preview: {preview: [5, 10, 20, 40]}
      slow: {learning_rate: 1.0e-4, only: [ppo]}   # `only`: the variant's algorithms
      identified: {model: runs/identification/lab/model.yaml}  # `model`: the baseline's model file
    eval_scenario: randomized   # the validation set: model selection during training
    report_scenarios: [lab]     # test rigs scored for the learning curves only (never selected on)
    reference: family-heldout
    steps: 1000000              # per job (upper bound)
    budget_min: 15              # per job, wall clock (optional; a total over the job's sessions)
    hp: {}                      # overrides for every job (key: value, dotted keys allowed)
    workers: 2                  # local process pool size
    keep_buffer: false          # keep finished runs' replay buffers (--keep-buffer)
    evaluate:                   # the table after training (optional; model: the baselines' model file)
      scenarios: [lab, paper, randomized, lab-matched]
      seeds: 5
      baselines: [id-static, id-dahl, pd-static, pd-dahl]

Jobs run on a local process pool (``spawn``) by default, or as Ray tasks on an existing
cluster with ``ray_address`` (``--ray ADDRESS``; Ray is the optional ``ray`` extra).
Each job is :func:`agents.training.train_job`. A rerun of the same config continues
where the last one stopped: a job whose ``summary.json`` says it finished is reused
(unless ``force``); an interrupted one (``"interrupted": true``, or a run folder with a
checkpoint and no finished summary) is resumed from its newest checkpoint with the rest
of its wall-clock budget; the others start.

Progress: one line per job start and finish (its result) with the sweep's ETA (from the
budgets when set, else from the measured agent steps/s), and a bar over the jobs on a
terminal. Ctrl-C: the running jobs save a checkpoint and stop, no new job starts, and the
sweep exits with code 130 (:class:`SweepInterrupted`); a second Ctrl-C exits at once
(code 130, the workers killed; the newest complete checkpoint of each run stays usable).
"""

from __future__ import annotations

import itertools
import json
import os
import queue
import signal
import sys
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from dahl_gym.text import plural
from dahl_gym.yamlio import YamlError, load_yaml

from .hyperparams import ALGOS

DEFAULTS: dict[str, Any] = {
    "out": "runs/sweep",
    "seeds": [0],
    "baselines": ["pd-dahl"],
    "algos": ["sac"],
    "scenarios": ["randomized"],
    "variants": None,
    "eval_scenario": "randomized",
    "report_scenarios": [],
    "reference": "family-heldout",
    "steps": None,
    "budget_min": None,
    "hp": {},
    "workers": 2,
    "keep_buffer": False,
    "evaluate": None,
}


class SweepConfigError(ValueError):
    pass


class SweepInterrupted(Exception):
    """The sweep was stopped by Ctrl-C (checkpoints saved); a rerun resumes it."""


def load_config(path: str | Path) -> dict:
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
        raise SweepConfigError(
            f"{path}: unknown key(s) {', '.join(unknown)}; valid: {', '.join(DEFAULTS)}"
        )
    config = {**DEFAULTS, **data}
    for key in ("seeds", "baselines", "algos", "scenarios"):
        if not isinstance(config[key], list) or not config[key]:
            raise SweepConfigError(f"{path}: {key} must be a non-empty list")
    variants = config["variants"]
    if variants is not None and (
        not isinstance(variants, dict)
        or not variants
        or not all(
            isinstance(k, str) and k and isinstance(v, dict | None) for k, v in variants.items()
        )
    ):
        raise SweepConfigError(
            f"{path}: variants must be a mapping of names to hyperparameter overrides, e.g. {{base: {{}}, fast: {{learning_rate: 3e-4}}}}"
        )
    for name, overrides in (variants or {}).items():
        only = (overrides or {}).get("only")
        if only is not None and (not isinstance(only, list) or any(a not in ALGOS for a in only)):
            raise SweepConfigError(
                f"{path}: variants.{name}.only must be a list of algorithms ({', '.join(ALGOS)}), got {only!r}"
            )
    reports = config["report_scenarios"] or []
    if isinstance(reports, str):
        reports = [r.strip() for r in reports.split(",") if r.strip()]
    if not isinstance(reports, list):
        raise SweepConfigError(
            f"{path}: report_scenarios must be a list of scenario names or files"
        )
    config["report_scenarios"] = reports
    bad = [a for a in config["algos"] if a not in ALGOS]
    if bad:
        raise SweepConfigError(
            f"{path}: unknown algorithm(s) {', '.join(bad)}; valid: {', '.join(ALGOS)}"
        )
    from baselines import CONTROLLERS, is_controller_name

    bad = [b for b in config["baselines"] if b not in CONTROLLERS]
    if bad:
        raise SweepConfigError(
            f"{path}: unknown baseline(s) {', '.join(bad)}; valid: {', '.join(CONTROLLERS)}"
        )
    spec = config.get("evaluate") or {}
    if not isinstance(spec, dict):
        raise SweepConfigError(
            f"{path}: evaluate must be a mapping (scenarios, seeds, baselines, model)"
        )
    unknown = sorted(set(spec) - {"scenarios", "seeds", "baselines", "model"})
    if unknown:
        raise SweepConfigError(
            f"{path}: evaluate: unknown key(s) {', '.join(unknown)}; valid: scenarios, seeds, baselines, model"
        )
    if spec.get("model") is not None and not Path(str(spec["model"])).is_file():
        raise SweepConfigError(
            f"{path}: evaluate: model {spec['model']} is not a file (a model.yaml of dahl-gym identify)"
        )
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
    variants = config.get("variants") or {"": {}}
    result = []
    for baseline, algo, variant, scenario, seed in itertools.product(
        config["baselines"], config["algos"], list(variants), config["scenarios"], config["seeds"]
    ):
        overrides = dict(variants[variant] or {})
        only = overrides.pop(
            "only", None
        )  # a variant for some algorithms only (e.g. their own learning rate)
        model = overrides.pop(
            "model", None
        )  # the baseline's model: an identified arm (dahl-gym identify)
        if only is not None and algo not in only:
            continue
        name = f"{baseline}-{algo}-{variant}-" if variant else f"{baseline}-{algo}-"
        job = {
            "out": str(out / f"{name}{scenario_label(scenario)}-s{seed}"),
            "algo": algo,
            "baseline": baseline,
            "scenario": scenario,
            "eval_scenario": config["eval_scenario"],
            "reference": config["reference"],
            "steps": config["steps"],
            "seed": int(seed),
            "hp": {**(config["hp"] or {}), **overrides},
            "budget_min": config["budget_min"],
            "keep_buffer": bool(config.get("keep_buffer", False)),
        }  # fmt: skip
        if config.get("report_scenarios"):
            job["report_scenarios"] = list(config["report_scenarios"])
        if model is not None:
            job["baseline_kwargs"] = {"model": str(model)}
        if variant:
            job["variant"] = variant
        result.append(job)
    return result


# --- the state of a job's run folder ---------------------------------------------------------
def _read_json(path: Path) -> dict | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def run_state(out: str | Path) -> str:
    """``done`` (a finished summary.json), ``resume`` (interrupted: a summary marked
    interrupted, or a checkpoint without a finished summary) or ``new``."""
    out = Path(out)
    summary = _read_json(out / "summary.json")
    if (
        summary is not None
        and not summary.get("interrupted")
        and summary.get("stopped_by") != "interrupt"
    ):
        return "done"
    if any((out / "checkpoints").glob("ckpt_*_steps.zip")):
        return "resume"
    return "new"


def _resume_point(out: str) -> tuple[int, float]:
    """(steps, wall-clock s over all sessions) of a run's newest checkpoint (latest.json)."""
    info = _read_json(Path(out) / "checkpoints" / "latest.json") or {}
    return int(info.get("steps") or 0), float(info.get("elapsed_s") or 0.0)


def _clock(seconds: float) -> str:
    minutes, secs = divmod(int(round(seconds)), 60)
    return f"{minutes // 60}:{minutes % 60:02d}:{secs:02d}"


def _job_name(job: dict) -> str:
    return Path(job["out"]).name


# --- progress ------------------------------------------------------------------------------------
class SweepProgress:
    """Per-job start/finish lines and the sweep's ETA, plus a bar over the jobs on a terminal.

    ETA: each unfinished job's remaining time (its budget less the wall clock it has spent,
    when there is a budget; else its remaining steps at the measured agent steps/s of the
    finished jobs, or of a running one from its evaluations.json) scheduled greedily on the
    workers, plus the per-job overhead measured on finished jobs (setup, final evaluation).
    """

    def __init__(self, todo: list[dict], workers: int, log=print, bar: bool | None = None) -> None:
        self.todo = {j["out"]: j for j in todo}
        self.workers = max(int(workers), 1)
        self.log = log
        self.total = len(todo)
        self.started: dict[str, float] = {}
        self.finished: dict[str, dict] = {}
        self.rates: list[tuple[int, float]] = []  # (steps, s) of finished sessions
        self.overheads: list[float] = []
        self.start_points = {
            out: _resume_point(out) if j.get("resume") else (0, 0.0) for out, j in self.todo.items()
        }
        self._bar = None
        if bar is not False and self.total:
            try:
                from tqdm import tqdm

                self._bar = tqdm(total=self.total, unit="job", desc="sweep", file=sys.stderr, disable=None if bar is None else False,
                                 bar_format="{desc}: {n}/{total} jobs |{bar}| {postfix}", dynamic_ncols=True)  # fmt: skip
                if self._bar.disable:
                    self._bar = None
            except ImportError:
                self._bar = None

    def _say(self, msg: str) -> None:
        if self._bar is not None:
            self._bar.write(msg, file=sys.stderr)
        else:
            self.log(msg)

    def _steps_total(self, job: dict) -> int | None:
        if job.get("steps") is not None:
            return int(job["steps"])
        try:
            from .hyperparams import load_hyperparams

            return int(load_hyperparams(job["algo"], job.get("hp")).get("n_timesteps", 100_000))
        except Exception:  # noqa: BLE001 - only an estimate
            return None

    def _rate(self) -> float | None:
        if self.rates:
            steps, secs = map(sum, zip(*self.rates))
            return steps / secs if secs > 0 else None
        for out in self.started:  # a running, fresh job: its evaluations so far
            if out in self.finished or self.start_points[out][0]:
                continue
            evals = _read_json_list(Path(out) / "evaluations.json")
            if evals and evals[-1].get("time_s", 0) > 5:
                return evals[-1]["steps"] / evals[-1]["time_s"]
        return None

    def _remaining(self, out: str, now: float) -> float | None:
        job = self.todo[out]
        steps0, spent = self.start_points[out]
        running = now - self.started[out] if out in self.started else 0.0
        overhead = sum(self.overheads) / len(self.overheads) if self.overheads else 0.0
        estimates = []
        if job.get("budget_min") is not None:
            estimates.append(max(60.0 * float(job["budget_min"]) - spent - running, 0.0) + overhead)
        rate, total = self._rate(), self._steps_total(job)
        if rate and total is not None:
            estimates.append(max((total - steps0) / rate - running, 0.0) + overhead)
        return min(estimates) if estimates else None

    def eta(self) -> float | None:
        now = time.time()
        left = [out for out in self.todo if out not in self.finished]
        times = [self._remaining(out, now) for out in left]
        if any(t is None for t in times):
            return None
        running = sorted(t for out, t in zip(left, times) if out in self.started)
        queued = [t for out, t in zip(left, times) if out not in self.started]
        slots = (running + [0.0] * self.workers)[: max(self.workers, len(running))]
        for t in queued:
            slots.sort()
            slots[0] += t
        return max(slots) if slots else 0.0

    def _eta_text(self) -> str:
        eta = self.eta()
        if eta is None:
            return "ETA after the first measured steps/s"
        return f"ETA {_clock(eta)} (~{time.strftime('%H:%M', time.localtime(time.time() + eta))})"

    def start(self, out: str) -> None:
        if out in self.started or out not in self.todo:
            return
        self.started[out] = time.time()
        steps0, spent = self.start_points[out]
        how = (
            f"resuming at step {steps0} ({spent:.0f} s spent)"
            if self.todo[out].get("resume")
            else "new"
        )
        self._say(
            f"  [{len(self.started)}/{self.total}] start {_job_name(self.todo[out])}: {how}; {self._eta_text()}"
        )
        self.tick()

    def finish(self, out: str, summary: dict | None, error: BaseException | None = None) -> None:
        self.started.setdefault(out, time.time())
        self.finished[out] = summary or {}
        name = _job_name(self.todo[out])
        k = f"[{len(self.finished)}/{self.total}]"
        if error is not None:
            self._say(f"  {k} FAILED {name}: {type(error).__name__}: {error}")
        elif summary.get("interrupted"):
            self._say(
                f"  {k} interrupted {name} at step {summary['steps']} (checkpoint saved; a rerun resumes it)"
            )
        else:
            done, wall = (
                int(summary.get("steps_this_session") or 0),
                float(summary.get("wall_s") or 0.0),
            )
            if wall > 0 and done > 0:
                self.rates.append((done, wall))
                self.overheads.append(max(time.time() - self.started[out] - wall, 0.0))
            best, base = (
                summary.get("best_validation_l2t", summary.get("best_eval_l2t")),
                summary.get("baseline_validation_l2t", summary.get("baseline_eval_l2t")),
            )
            result = "n/a"
            if best is not None and base:
                result = (
                    f"{best:.5f} rad/s vs baseline {base:.5f} ({100 * (best / base - 1):+.1f} %)"
                )
                if summary.get("dob_validation_l2t"):
                    result += f", +dob {summary['dob_validation_l2t']:.5f}"
            ratio = summary.get("best_validation_dtau_ratio")
            if ratio:
                result += (
                    f"; torque change (dtau RMS) {ratio[0]:.2f}x / {ratio[1]:.2f}x the baseline's"
                )
            total = summary.get("wall_s_total", wall)
            self._say(f"  {k} done {name}: {summary['steps']} steps in {total:.0f} s ({summary.get('agent_steps_per_s')} steps/s), "
                      f"stopped by {summary.get('stopped_by')}; validation L2_T {result}; {self._eta_text()}")  # fmt: skip
        if self._bar is not None:
            self._bar.update(1)
        self.tick()

    def tick(self) -> None:
        if self._bar is not None:
            self._bar.set_postfix_str(self._eta_text(), refresh=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def _read_json_list(path: Path) -> list:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return []
    return data if isinstance(data, list) else []


# --- Ctrl-C ------------------------------------------------------------------------------------
class _CtrlC:
    """The parent's SIGINT handler while a sweep runs: the first sets ``event`` (running
    jobs save a checkpoint and stop, no new one starts), the second kills the workers and
    exits at once with code 130."""

    def __init__(self, log) -> None:
        self.log = log
        self.count = 0
        self.event: Any = None
        self.kill = lambda: None
        self._previous = None
        self._installed = False

    def __enter__(self) -> _CtrlC:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)
            self._installed = True
        return self

    def __exit__(self, *exc) -> None:
        if self._installed:
            signal.signal(signal.SIGINT, self._previous)

    def _handle(self, signum, frame) -> None:
        self.count += 1
        if self.count == 1:
            if self.event is not None:
                self.event.set()
            print("\nCtrl-C: stopping the sweep: the running jobs save a checkpoint and stop, no new job starts "
                  "(Ctrl-C again to quit at once); rerun the same command to resume.", file=sys.stderr, flush=True)  # fmt: skip
            return
        print("\nCtrl-C again: quitting now (workers killed; each run keeps its newest complete checkpoint, "
              "a rerun resumes from it).", file=sys.stderr, flush=True)  # fmt: skip
        try:
            self.kill()
        finally:
            sys.stdout.flush()
            os._exit(130)


# --- running the jobs ------------------------------------------------------------------------------
_WORKER: dict[str, Any] = {}


def _init_worker(stop, events) -> None:
    """A pool worker: Ctrl-C is the parent's to handle (it sets ``stop``)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from .training import set_stop_event

    set_stop_event(stop)
    _WORKER.update(stop=stop, events=events)


def _pool_job(job: dict) -> dict:
    if _WORKER["stop"].is_set():  # queued before Ctrl-C: not started
        return {"run_dir": job["out"], "not_started": True}
    _WORKER["events"].put(job["out"])
    from .training import train_job

    return train_job(job)


def _run_local(
    todo: list[dict], workers: int, progress: SweepProgress, ctrl_c: _CtrlC
) -> tuple[dict, dict]:
    """Train ``todo``: ({out: summary}, {out: exception})."""
    results: dict[str, dict] = {}
    errors: dict[str, BaseException] = {}
    if workers <= 1:  # in this process
        from . import training

        ctrl_c.event = stop = threading.Event()
        training.set_stop_event(stop)
        try:
            for job in todo:
                if stop.is_set():
                    break
                progress.start(job["out"])
                try:
                    results[job["out"]] = summary = training.train_job(job)
                except Exception as exc:  # noqa: BLE001 - reported, the other jobs go on
                    errors[job["out"]] = exc
                    progress.finish(job["out"], None, exc)
                    continue
                progress.finish(job["out"], summary)
        finally:
            training.set_stop_event(None)
        return results, errors
    ctx = get_context("spawn")
    stop, events = ctx.Event(), ctx.Queue()
    ctrl_c.event = stop
    pool = ProcessPoolExecutor(
        max_workers=workers, mp_context=ctx, initializer=_init_worker, initargs=(stop, events)
    )

    def kill() -> None:
        for proc in list(getattr(pool, "_processes", {}).values()):
            proc.kill()

    ctrl_c.kill = kill
    futures = {pool.submit(_pool_job, j): j for j in todo}
    pending, cancelled = set(futures), False
    try:
        while pending:
            done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            while True:
                try:
                    progress.start(events.get_nowait())
                except queue.Empty:
                    break
            for f in done:
                out = futures[f]["out"]
                if f.cancelled():
                    continue
                exc = f.exception()
                if exc is not None:
                    if not stop.is_set():
                        errors[out] = exc
                        progress.finish(out, None, exc)
                    continue
                summary = f.result()
                if summary.get("not_started"):
                    continue
                results[out] = summary
                progress.finish(out, summary)
            if stop.is_set() and not cancelled:
                for f in pending:
                    f.cancel()
                cancelled = True
            progress.tick()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        events.close()
    return results, errors


def _run_ray(
    todo: list[dict], address: str, progress: SweepProgress, ctrl_c: _CtrlC
) -> tuple[dict, dict]:
    try:
        import ray
    except ImportError:
        raise RuntimeError("--ray needs Ray (the 'ray' extra): pip install -e '.[ray]'") from None
    from .training import train_job

    ctrl_c.event = stop = threading.Event()
    ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
    results: dict[str, dict] = {}
    errors: dict[str, BaseException] = {}
    try:
        task = ray.remote(num_cpus=1)(train_job)
        refs = {task.remote(j): j["out"] for j in todo}
        pending, cancelled = list(refs), False
        while pending:
            done, pending = ray.wait(pending, num_returns=1, timeout=0.5)
            for ref in done:
                out = refs[ref]
                try:
                    results[out] = summary = ray.get(ref)
                except Exception as exc:  # noqa: BLE001 - a cancelled or failed task
                    if not stop.is_set():
                        errors[out] = exc
                        progress.finish(out, None, exc)
                    continue
                progress.finish(out, summary)
            if stop.is_set() and not cancelled:
                for (
                    ref
                ) in pending:  # a running task gets a KeyboardInterrupt: it saves a checkpoint
                    ray.cancel(ref, force=False)
                cancelled = True
        return results, errors
    finally:
        ray.shutdown()


def run_sweep(
    config: dict,
    ray_address: str | None = None,
    force: bool = False,
    log=print,
    bar: bool | None = None,
) -> dict:
    """Train every job (skipping finished ones, resuming interrupted ones), then evaluate;
    returns the sweep result. Raises :class:`SweepInterrupted` after Ctrl-C (no evaluation)."""
    all_jobs = jobs(config)
    states = {j["out"]: "new" if force else run_state(j["out"]) for j in all_jobs}
    todo = []
    for j in all_jobs:
        if states[j["out"]] == "resume":
            todo.append(dict(j, resume=j["out"]))
        elif states[j["out"]] == "new":
            todo.append(j)
    counts = {s: sum(v == s for v in states.values()) for s in ("done", "resume", "new")}
    workers = 1 if ray_address else int(config["workers"])
    log(f"sweep: {plural(len(all_jobs), 'job')} ({counts['done']} already done, {counts['resume']} to resume, {counts['new']} to start), on "
        f"{'Ray at ' + ray_address if ray_address else plural(int(config['workers']), 'local worker')}"
        + (f", {config['budget_min']} min each" if config.get("budget_min") is not None else ""))  # fmt: skip
    if todo:
        progress = SweepProgress(todo, len(todo) if ray_address else workers, log=log, bar=bar)
        with _CtrlC(log) as ctrl_c:
            try:
                if ray_address:
                    results, errors = _run_ray(todo, ray_address, progress, ctrl_c)
                else:
                    results, errors = _run_local(todo, workers, progress, ctrl_c)
            finally:
                progress.close()
            # a job stopped by a signal of its own (SIGTERM mapped to KeyboardInterrupt, as
            # `dahl-gym tune` does) saved its checkpoint and returned: the sweep did not finish
            stopped = any((s or {}).get("interrupted") for s in results.values())
            interrupted = ctrl_c.count > 0 or stopped
        if interrupted:
            left = [j["out"] for j in all_jobs if run_state(j["out"]) != "done"]
            log(f"sweep interrupted: {len(all_jobs) - len(left)} of {plural(len(all_jobs), 'job')} finished, {len(left)} left "
                f"(interrupted ones resume from their checkpoint); rerun the same command to continue")  # fmt: skip
            raise SweepInterrupted(f"{len(left)} job(s) left")
        if errors:
            raise RuntimeError(
                f"{len(errors)} job(s) failed: "
                + "; ".join(f"{Path(k).name}: {v}" for k, v in errors.items())
            )
    summaries = [
        json.loads((Path(j["out"]) / "summary.json").read_text()) | {"run_dir": j["out"]}
        for j in all_jobs
    ]
    out = Path(config["out"])
    out.mkdir(parents=True, exist_ok=True)
    result: dict[str, Any] = {"config": config, "runs": summaries}
    spec = config.get("evaluate")
    if spec:
        from .evaluation import (
            baseline_entries,
            evaluate,
            policy_entry,
            table_and_gaps,
            to_json,
            write_figures,
        )

        entries = baseline_entries(
            spec.get("baselines"), model=spec.get("model")
        )  # model: the baselines' (identified) model
        groups: dict[tuple, list[str]] = {}
        for j in all_jobs:
            groups.setdefault(
                (j["baseline"], j["algo"], j.get("variant", ""), j["scenario"]), []
            ).append(j["out"])
        for (baseline, algo, variant, scenario), runs in groups.items():
            label = f"{baseline} + {algo}" + (
                f" {variant}" if len(config.get("variants") or {}) > 1 else ""
            )
            label += "" if len(config["scenarios"]) == 1 else f" ({scenario})"
            entries.append(policy_entry(runs, label=label))
        evaluation = evaluate(
            entries, list(spec.get("scenarios", ["lab", "paper"])), int(spec.get("seeds", 5))
        )
        table, gaps = table_and_gaps(evaluation)
        (out / "evaluation.md").write_text(table)
        (out / "evaluation.json").write_text(to_json(evaluation | {"gap_closure": gaps}))
        write_figures(evaluation, out)
        result["table"] = table
        log(table)
    (out / "sweep.json").write_text(
        json.dumps({k: v for k, v in result.items() if k != "table"}, indent=2, default=str) + "\n"
    )
    return result
