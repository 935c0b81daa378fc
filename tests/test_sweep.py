"""`dahl-gym sweep` as a user runs it: Ctrl-C, a second Ctrl-C, the rerun that resumes,
progress lines, and the finished runs' replay buffers (real subprocesses, tiny runs)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from tiny_runs import tiny_hp  # tests/tiny_runs.py

pytest.importorskip("stable_baselines3")
yaml = pytest.importorskip("yaml")

#: Tiny SAC (1 s episodes, checkpoints every 100 steps).
TINY = tiny_hp(eval_freq=400)


def _config(tmp_path: Path, name: str, **kw) -> Path:
    cfg = {"out": str(tmp_path / name), "seeds": [0, 1, 2], "baselines": ["pd-dahl"], "algos": ["sac"],
           "scenarios": ["randomized"], "steps": 2000, "hp": TINY, "workers": 2, **kw}  # fmt: skip
    path = tmp_path / f"{name}.yml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def _start(config: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    # A session of its own: killpg sends SIGINT to the parent and its workers, as a terminal's Ctrl-C does.
    return subprocess.Popen([sys.executable, "-m", "dahl_gym_cli", "sweep", str(config)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, start_new_session=True)  # fmt: skip


def _wait_for(predicate, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    end = time.monotonic() + timeout
    while not predicate():
        if proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"sweep ended early ({proc.returncode}):\n{out[-2000:]}\n{err[-3000:]}")
        if time.monotonic() > end:
            os.killpg(proc.pid, signal.SIGKILL)
            pytest.fail("timed out")
        time.sleep(0.05)


def _latest(run: Path) -> dict | None:
    path = run / "checkpoints" / "latest.json"
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


@pytest.mark.slow
def test_ctrl_c_stops_the_sweep_and_a_rerun_resumes_it(tmp_path):
    config = _config(tmp_path, "sweep")
    runs = [tmp_path / "sweep" / f"pd-dahl-sac-randomized-s{s}" for s in range(3)]
    proc = _start(config)
    _wait_for(lambda: all((_latest(r) or {}).get("steps", 0) >= 200 for r in runs[:2]), proc)
    t0 = time.monotonic()
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    stopped_in = time.monotonic() - t0
    assert proc.returncode == 130, err[-3000:]
    assert stopped_in < 20, stopped_in  # promptly: a checkpoint each, no 40-s wait
    assert "Traceback" not in err and "stopping the sweep" in err
    assert "sweep interrupted" in out and "rerun the same command" in out
    assert not runs[2].exists()  # no new job started after Ctrl-C
    interrupted_at = {}
    for run in runs[:2]:
        summary = json.loads((run / "summary.json").read_text())
        assert (
            summary["interrupted"]
            and not summary["finished"]
            and summary["stopped_by"] == "interrupt"
        )
        latest = _latest(run)
        assert latest["steps"] == summary["steps"] < 2000 and latest["elapsed_s"] > 0
        assert (run / "checkpoints" / latest["checkpoint"]).is_file()
        assert (
            run / "checkpoints" / f"ckpt_replay_buffer_{latest['steps']}_steps.pkl"
        ).is_file()  # kept: resumable
        interrupted_at[run.name] = latest
    assert (
        out.count("start pd-dahl-sac-randomized") == 2
        and out.count("interrupted pd-dahl-sac-randomized") == 2
    )

    # The same command again: the two interrupted runs resume, the third starts, all end at 2000 steps.
    proc = subprocess.run(
        [sys.executable, "-m", "dahl_gym_cli", "sweep", str(config)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "0 already done, 2 to resume, 1 to start" in proc.stdout
    assert (
        proc.stdout.count("resuming at step") == 2
        and proc.stdout.count("] done pd-dahl-sac-randomized") == 3
    )
    assert "ETA" in proc.stdout
    for run in runs:
        summary = json.loads((run / "summary.json").read_text())
        assert summary["steps"] == 2000 and summary["finished"] and not summary["interrupted"]
        before = interrupted_at.get(run.name)
        if (
            before is not None
        ):  # resumed: this session trained only the rest, the wall clock adds up
            assert summary["steps_this_session"] == 2000 - before["steps"]
            assert summary["wall_s_total"] == pytest.approx(
                before["elapsed_s"] + summary["wall_s"], abs=0.05
            )
        # finished: the replay buffers are gone, the model zips stay
        assert not list((run / "checkpoints").glob("*replay_buffer*")) and list(
            (run / "checkpoints").glob("ckpt_*_steps.zip")
        )
        steps = [e["steps"] for e in json.loads((run / "evaluations.json").read_text())]
        assert steps == sorted(steps) and steps[0] == 0 and steps[-1] == 2000
    proc = subprocess.run(
        [sys.executable, "-m", "dahl_gym_cli", "sweep", str(config)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0 and "3 already done, 0 to resume, 0 to start" in proc.stdout


@pytest.mark.slow
def test_a_second_ctrl_c_exits_at_once_without_a_traceback(tmp_path):
    config = _config(tmp_path, "twice", steps=10**6)
    run = tmp_path / "twice" / "pd-dahl-sac-randomized-s0"
    proc = _start(config)
    _wait_for(lambda: (_latest(run) or {}).get("steps", 0) >= 100, proc)
    os.killpg(proc.pid, signal.SIGINT)
    time.sleep(0.05)
    t0 = time.monotonic()
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 130
    assert time.monotonic() - t0 < 5
    assert "Traceback" not in err and "KeyboardInterrupt" not in err and "quitting now" in err


def test_budget_is_a_total_over_sessions_and_a_finished_run_drops_its_buffer(tmp_path):
    """In one process (fast): an interrupted run resumed with the rest of its budget; a
    finished run's replay buffers deleted unless keep_buffer."""
    import threading

    from agents import training

    stop = threading.Event()
    calls = {"n": 0}
    original = training.StopCallback._on_step

    def interrupt_at_150(self):
        calls["n"] += 1
        if self.num_timesteps >= 150:
            stop.set()
        return original(self)

    run = tmp_path / "run"
    training.set_stop_event(stop)
    training.StopCallback._on_step = interrupt_at_150
    try:
        first = training.Trainer(
            out=run, steps=10**6, hp=TINY, budget_min=0.05, progress=False, quiet=True
        ).run()
    finally:
        training.StopCallback._on_step = original
        training.set_stop_event(None)
    assert (
        first.interrupted and first.summary["interrupted"] and first.summary["replay_buffer_kept"]
    )
    assert list((run / "checkpoints").glob("ckpt_replay_buffer_*_steps.pkl"))
    spent = json.loads((run / "checkpoints" / "latest.json").read_text())["elapsed_s"]
    assert spent == pytest.approx(first.wall_s, abs=0.5)
    second = training.Trainer(
        out=run, steps=10**6, hp=TINY, budget_min=0.05, resume=run, progress=False, quiet=True
    ).run()
    assert second.stopped_by == "budget" and not second.interrupted
    assert second.summary["wall_s_total"] == pytest.approx(
        3.0, abs=1.0
    )  # 0.05 min over both sessions
    assert second.wall_s < 3.0 - spent + 1.0
    assert not list((run / "checkpoints").glob("*replay_buffer*")) and list(
        (run / "checkpoints").glob("ckpt_*_steps.zip")
    )
    assert not second.summary["replay_buffer_kept"]
    kept = training.Trainer(
        out=tmp_path / "kept", steps=200, hp=TINY, keep_buffer=True, progress=False, quiet=True
    ).run()
    assert kept.summary["replay_buffer_kept"] and list(
        (tmp_path / "kept" / "checkpoints").glob("ckpt_replay_buffer_200_steps.pkl")
    )
    # A fresh start over it (--overwrite, a sweep's --force) drops the old checkpoints, which would outrank the new.
    training.Trainer(out=tmp_path / "kept", steps=100, hp=TINY, progress=False, quiet=True).run()
    assert sorted(p.name for p in (tmp_path / "kept" / "checkpoints").iterdir()) == [
        "ckpt_100_steps.zip",
        "latest.json",
    ]


def test_summary_names_the_validation_set(tmp_path):
    from agents.training import Trainer

    result = Trainer(out=tmp_path / "r", steps=100, hp=TINY, progress=False, quiet=True).run()
    s = result.summary
    label = "eval scenario randomized, 1 rows seeded 1000003+i, 1 held-out family trajectories (family-heldout)"
    assert s["validation_set"] == label
    assert (
        s["baseline_validation_l2t"] == s["baseline_eval_l2t"]
        and s["best_validation_l2t"] == s["best_eval_l2t"]
    )
    assert f"on the validation set ({label}): best L2_T" in result.line()


def test_eta_from_budgets_and_from_measured_steps_per_s(tmp_path):
    from agents.sweep import SweepProgress

    budget = [
        {"out": str(tmp_path / f"b{i}"), "algo": "sac", "hp": {}, "steps": None, "budget_min": 10}
        for i in range(5)
    ]
    lines = []
    p = SweepProgress(budget, workers=2, log=lines.append, bar=False)
    assert p.eta() == pytest.approx(3 * 600, abs=1)  # 5 jobs of 10 min on 2 workers: 3 rounds
    steps = [
        {"out": str(tmp_path / f"s{i}"), "algo": "sac", "hp": {}, "steps": 1000, "budget_min": None}
        for i in range(2)
    ]
    p = SweepProgress(steps, workers=1, log=lines.append, bar=False)
    assert p.eta() is None  # nothing measured yet
    p.start(steps[0]["out"])
    p.finish(steps[0]["out"], {"steps": 1000, "steps_this_session": 1000, "wall_s": 10.0, "agent_steps_per_s": 100.0,
                               "stopped_by": "steps", "best_validation_l2t": 0.05, "baseline_validation_l2t": 0.1})  # fmt: skip
    assert p.eta() == pytest.approx(10.0, abs=1.0)
    assert (
        "[1/2] done s0: 1000 steps" in lines[-1]
        and "(-50.0 %)" in lines[-1]
        and "ETA 0:00:1" in lines[-1]
    )


def test_variants_and_report_scenarios_make_one_job_each(tmp_path):
    from agents.sweep import jobs, load_config

    cfg = tmp_path / "s.yml"
    cfg.write_text(
        "out: OUT\nseeds: [0, 1]\nalgos: [sac, tqc]\nhp: {learning_rate: 1.0e-4}\n"
        "variants: {base: {}, preview: {preview: [5, 10], learning_rate: 3.0e-4}}\nreport_scenarios: lab\n"
    )
    config = load_config(cfg)
    assert config["eval_scenario"] == "randomized" and config["scenarios"] == [
        "randomized"
    ]  # lab is a test rig
    js = jobs(config)
    assert len(js) == 2 * 2 * 2
    names = [Path(j["out"]).name for j in js]
    assert names[:4] == [
        "pd-dahl-sac-base-randomized-s0",
        "pd-dahl-sac-base-randomized-s1",
        "pd-dahl-sac-preview-randomized-s0",
        "pd-dahl-sac-preview-randomized-s1",
    ]
    preview = js[2]
    assert (
        preview["hp"] == {"learning_rate": 3.0e-4, "preview": [5, 10]}
        and preview["variant"] == "preview"
    )
    assert js[0]["hp"] == {"learning_rate": 1.0e-4} and all(
        j["report_scenarios"] == ["lab"] for j in js
    )
    cfg.write_text(
        "algos: [sac, ppo]\nvariants: {base: {}, slow: {learning_rate: 1.0e-4, only: [ppo]}}\n"
    )
    assert [Path(j["out"]).name for j in jobs(load_config(cfg))] == [
        "pd-dahl-sac-base-randomized-s0",
        "pd-dahl-ppo-base-randomized-s0",
        "pd-dahl-ppo-slow-randomized-s0",
    ]
    assert "only" not in jobs(load_config(cfg))[2]["hp"]
    cfg.write_text("variants: {nominal: {}, identified: {model: my_arm/model.yaml}}\n")
    nominal, identified = jobs(load_config(cfg))
    assert "baseline_kwargs" not in nominal and identified["baseline_kwargs"] == {
        "model": "my_arm/model.yaml"
    }
    assert identified["hp"] == {}


@pytest.mark.parametrize(
    "text, message",
    [
        ("variants: {x: {only: [dqn]}}\n", "only must be a list of algorithms"),
        ("variants: [a, b]\n", "variants must be a mapping"),
    ],
)
def test_bad_variants_are_refused_by_name(tmp_path, text, message):
    from agents.sweep import SweepConfigError, load_config

    cfg = tmp_path / "sweep.yaml"
    cfg.write_text(text)
    with pytest.raises(SweepConfigError, match=message):
        load_config(cfg)


@pytest.mark.slow
def test_a_job_stopped_by_sigterm_stops_the_sweep_instead_of_counting_as_done(tmp_path):
    """`dahl-gym tune` maps SIGTERM to KeyboardInterrupt; a one-worker sweep runs its job in
    the process, whose training catches it, saves a checkpoint and returns. The sweep must then
    raise SweepInterrupted (the tune stops with the arm at zero torque), not return the half
    run as finished (the pipeline went on to fine-tune the arm after a `kill`)."""
    import threading

    from agents.sweep import SweepInterrupted, load_config, run_sweep

    config = load_config(_config(tmp_path, "one", seeds=[0], workers=1))
    run = tmp_path / "one" / "pd-dahl-sac-randomized-s0"

    def kill_when_checkpointed():
        end = time.monotonic() + 120
        while (_latest(run) or {}).get("steps", 0) < 200 and time.monotonic() < end:
            time.sleep(0.05)
        os.kill(os.getpid(), signal.SIGTERM)

    previous = signal.signal(signal.SIGTERM, signal.default_int_handler)
    threading.Thread(target=kill_when_checkpointed, daemon=True).start()
    try:
        with pytest.raises(SweepInterrupted):
            run_sweep(config, log=lambda *a: None, bar=False)
    finally:
        signal.signal(signal.SIGTERM, previous)
    summary = json.loads((run / "summary.json").read_text())
    assert summary["interrupted"] and summary["steps"] < 2000
