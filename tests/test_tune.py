"""``dahl-gym tune`` (agents.tune): the range rule, the acceptance test, bad input before the
arm moves, and (slow) a tiny run end to end in lockstep, resume after an interrupt, and the
acceptance deploying the classical controller where the candidate is not better."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from dahl_gym.identification.model_file import Estimate, load_model
from dahl_gym.scenarios import get_scenario

ROOT = Path(__file__).parents[1]
MODEL = (
    ROOT / "agents" / "sweeps" / "rig-a-identified-model.yaml"
)  # a committed identification of rig-a


def _with(model, key: str, **changes):
    """``model`` with the estimate at the flat key ``arm.X`` or ``friction.jointJ.X`` changed."""
    parts = key.split(".")
    if parts[0] == "arm":
        arm = dict(model.arm)
        arm[parts[1]] = dataclasses.replace(arm[parts[1]], **changes)
        return dataclasses.replace(model, arm=arm)
    j = int(parts[1][-1]) - 1
    friction = [dict(f) for f in model.friction]
    friction[j][parts[2]] = dataclasses.replace(friction[j][parts[2]], **changes)
    return dataclasses.replace(model, friction=tuple(friction))


def _ci(estimate: Estimate, relative: float) -> tuple[float, float]:
    v = estimate.value
    return (v * (1 - relative), v * (1 + relative))


def _range(model, key: str):
    from agents.tune.ranges import ranges_from_identification

    _randomize, rows = ranges_from_identification(model)
    return {r["key"]: r for r in rows}[key]


# --- the range rule --------------------------------------------------------------------------
@pytest.mark.parametrize("key, model_key, relatives", [
    ("mismatch.coulomb[1]", "friction.joint1.coulomb_positive", (0.06, 0.08, 0.1)),  # fc-'s own interval: 0.055
    ("mismatch.viscous[2]", "friction.joint2.viscous", (0.045, 0.06, 0.07)),  # above the 0.15 floor, below the 0.3 cap
    ("mismatch.inertia_22", "arm.inertia_22", (0.02, 0.03, 0.035)),
])  # fmt: skip
def test_a_wider_interval_gives_a_wider_range(key, model_key, relatives):
    model = load_model(MODEL)
    e = model.estimates()[model_key]
    widths = []
    for relative in relatives:
        m = _with(model, model_key, ci95=_ci(e, relative), se=e.value * relative / 2)
        lo, hi = _range(m, key)["range"]
        widths.append(hi - lo)
    assert widths[0] < widths[1] < widths[2], widths


def test_the_floor_holds_where_the_fit_is_tight_and_the_validation_residual_small():
    from agents.tune.ranges import FLOOR_FRICTION, FLOOR_RIGID

    model = load_model(MODEL)
    model = dataclasses.replace(
        model, validation={**model.validation, "torque_rms_relative": [0.001, 0.001]}
    )
    assert _range(model, "mismatch.inertia_11") == {
        **_range(model, "mismatch.inertia_11"),
        "range": [-FLOOR_RIGID, FLOOR_RIGID],
        "rule": "floor",
    }
    assert _range(model, "mismatch.sigma0[1]")["range"] == [-FLOOR_FRICTION, FLOOR_FRICTION]


def test_a_large_held_out_residual_widens_the_ranges_of_its_joint():
    model = load_model(MODEL)
    small = dataclasses.replace(
        model, validation={**model.validation, "torque_rms_relative": [0.01, 0.01]}
    )
    large = dataclasses.replace(
        model, validation={**model.validation, "torque_rms_relative": [0.01, 0.3]}
    )
    assert _range(large, "mismatch.sigma0[2]")["range"] == [-0.3, 0.3]
    assert _range(large, "mismatch.sigma0[2]")["rule"] == "residual"
    assert (
        _range(large, "mismatch.sigma0[1]")["range"] == _range(small, "mismatch.sigma0[1]")["range"]
    )


@pytest.mark.parametrize("how", ["nominal", "not excited"])
def test_a_parameter_the_experiment_does_not_pin_down_gets_the_randomized_range(how):
    model = load_model(MODEL)
    e = model.estimates()["friction.joint2.viscous"]
    if how == "nominal":
        m = _with(model, "friction.joint2.viscous", se=None, ci95=None, source="nominal")
    else:
        m = _with(model, "friction.joint2.viscous", ci95=_ci(e, 0.8), se=e.value * 0.4)
    wide = get_scenario("randomized").ranges["mismatch.viscous"]
    row = _range(m, "mismatch.viscous[2]")
    assert row["rule"] == "not pinned down"
    assert row["range"] == [wide.low[1], wide.high[1]]


def test_the_payload_is_drawn_only_when_the_rigid_body_was_not_identified():
    model = load_model(MODEL)
    assert _range(model, "mismatch.payload")["range"] == [0.0, 0.0]
    nominal = model
    for k in ("arm.inertia_11", "arm.inertia_22", "arm.coupling"):
        nominal = _with(nominal, k, se=None, ci95=None, source="nominal")
    assert _range(nominal, "mismatch.payload")["range"] == list(
        get_scenario("randomized").ranges["mismatch.payload"].to_plain()
    )


def test_the_scenario_file_loads_around_the_model_and_stays_inside_the_randomized_ranges(tmp_path):
    from agents.tune.ranges import scenario_around

    shutil.copyfile(MODEL, tmp_path / "model.yaml")
    data, _ = scenario_around("model.yaml", tmp_path / "model.yaml")
    (tmp_path / "scenario.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
    scenario = get_scenario(tmp_path / "scenario.yaml")
    assert Path(scenario.base_model).resolve() == (tmp_path / "model.yaml").resolve()
    wide = get_scenario("randomized").ranges
    for key, r in scenario.ranges.items():
        assert np.all(np.asarray(r.low) >= np.asarray(wide[key].low) - 1e-12), key
        assert np.all(np.asarray(r.high) <= np.asarray(wide[key].high) + 1e-12), key


# --- the acceptance test ---------------------------------------------------------------------
def test_paired_test_accepts_only_a_candidate_better_with_95_percent_confidence():
    from agents.tune.acceptance import paired_test

    reference = [0.020, 0.025, 0.030, 0.022, 0.028, 0.024]
    assert not paired_test(reference, reference)["better"]  # the same controller: never better
    assert paired_test(
        [0.7 * r * (1 + 0.02 * (-1) ** i) for i, r in enumerate(reference)], reference
    )["better"]
    assert not paired_test([1.1 * r for r in reference], reference)["better"]
    # better on average but too noisy for 95 % on six references
    noisy = paired_test(
        [r * f for r, f in zip(reference, (0.6, 1.3, 0.7, 1.25, 0.8, 1.1))], reference
    )
    assert noisy["ratio"] < 1 and not noisy["better"]
    assert not paired_test([0.5 * r for r in reference[:-1]] + [float("inf")], reference)["better"]


def test_paired_test_bound_is_the_one_sided_student_t_bound():
    from scipy import stats

    from agents.tune.acceptance import paired_test

    c, r = [0.018, 0.022, 0.02, 0.025], [0.02, 0.024, 0.021, 0.026]
    d = np.log(np.asarray(c) / np.asarray(r))
    expected = d.mean() + stats.t.ppf(0.95, 3) * d.std(ddof=1) / 2
    assert paired_test(c, r)["upper_bound"] == pytest.approx(expected)


def test_acceptance_references_are_held_out_and_not_the_fine_tuning_validation_draw():
    from agents.finetune.actor import VALIDATION_SEED
    from agents.tune.acceptance import acceptance_references
    from dahl_gym.envs.references import draw_reference, paper_reference

    refs = acceptance_references(3)
    paper = paper_reference(10.0, 1e-3)[0]
    validation = draw_reference(
        "sines-heldout", np.random.default_rng([VALIDATION_SEED, 2]), 10.0, 1e-3, (15.0, 4.0)
    )[0]
    for w_d, _ in refs:
        assert not np.allclose(w_d, paper) and not np.allclose(w_d, validation)
    with pytest.raises(ValueError, match="held-out"):
        acceptance_references(2, family="paper")


# --- bad input: a clear message, exit 2, nothing written, the arm never moved --------------------
def _tune(capsys, *args):
    """``dahl-gym tune ARGS`` in this process: (exit code, stderr)."""
    from dahl_gym_cli import main

    code = main(["tune", *args, "--no-progress"])
    return code, capsys.readouterr().err


@pytest.mark.parametrize("args, message", [
    (["--backend", "sim"], "needs --scenario"),
    (["--backend", "sim", "--scenario", "no/such/rig.yaml"], "--scenario"),
    (["--backend", "udp://127.0.0.1:9", "--timeout", "0.3"], "does not answer"),
    (["--backend", "tcp://x"], "--backend must be"),
    (["--backend", "sim", "--scenario", "lab", "--arm-minutes", "3"], "alone need"),
    (["--backend", "sim", "--scenario", "lab", "--stop-after", "lunch"], "--stop-after"),
])  # fmt: skip
def test_bad_input_stops_before_the_arm_moves_and_writes_nothing(tmp_path, capsys, args, message):
    out = tmp_path / "run"
    code, err = _tune(capsys, *args, "--out", str(out))
    assert code == 2, err
    assert message in err
    assert not out.exists()


def test_a_scenario_file_with_errors_is_refused(tmp_path, capsys):
    bad = tmp_path / "rig.yaml"
    bad.write_text("name: bad\nfriction:\n  static_ratio: [1.3, 1.3]\n  no_such_key: 1\n")
    code, err = _tune(
        capsys, "--backend", "sim", "--scenario", str(bad), "--out", str(tmp_path / "run")
    )
    assert code == 2 and "no_such_key" in err
    assert not (tmp_path / "run").exists()


def test_an_out_folder_holding_something_else_is_refused(tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("mine")
    code, err = _tune(
        capsys, "--backend", "udp://127.0.0.1:9", "--timeout", "0.3", "--out", str(tmp_path)
    )
    assert code == 2 and "no tune run" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


def test_a_run_folder_of_another_rig_is_not_continued(tmp_path):
    from agents.tune.pipeline import TuneConfig, TuneError, Tuner, write_json

    state = {"format": "dahl-gym-tune/1", "config": {"key": TuneConfig("sim", str(tmp_path), "lab").key()}, "stages": {},
             "arm_s": 0.0, "wall_s": 0.0}  # fmt: skip
    write_json(tmp_path / "tune.json", state)
    with pytest.raises(TuneError, match="holds a tune run"):
        Tuner(TuneConfig("sim", str(tmp_path), "dahl_gym/data/scenarios/rig-c.yaml"))


def test_the_arm_stages_run_placed_and_the_process_is_put_back_for_the_others(
    tmp_path, monkeypatch
):
    """--client-cpus / --client-rt-priority: identify, feedforward and accept run pinned and at
    SCHED_FIFO; ranges, classical, train (whose workers would inherit it) and outputs do not;
    fine-tuning gets them as its actor's placement."""
    import os

    from agents.tune.pipeline import STAGES, TuneConfig, TuneError, Tuner
    from dahl_gym.hardware.placement import placed

    before = (os.sched_getaffinity(0), os.sched_getscheduler(0))
    cpu = min(before[0])
    seen = {}
    tuner = Tuner(
        TuneConfig("sim", str(tmp_path), "lab", client_cpus=(cpu,), client_rt_priority=3),
        log=lambda m: None,
    )
    monkeypatch.setattr(tuner, "_start_backend", lambda: None)
    monkeypatch.setattr(tuner, "_stop_backend", lambda: None)
    for stage in STAGES:

        def record(stage=stage):
            seen[stage] = (os.sched_getaffinity(0), os.sched_getscheduler(0))
            return {"deployed": "pd-dahl+dob"} if stage == "outputs" else {}

        monkeypatch.setattr(tuner, f"_stage_{stage}", record)
    with placed(None, 3) as problems:  # can this process use SCHED_FIFO at all?
        if problems:
            pytest.skip(f"no privilege for SCHED_FIFO here ({problems[0]})")
    assert tuner.run() == 0
    for stage in ("identify", "feedforward", "accept"):
        assert seen[stage] == ({cpu}, os.SCHED_FIFO), stage
    for stage in ("ranges", "classical", "train", "finetune", "outputs"):
        assert seen[stage] == before, stage
    assert (os.sched_getaffinity(0), os.sched_getscheduler(0)) == before
    with pytest.raises(TuneError, match="--client-rt-priority must be a SCHED_FIFO priority 1-99"):
        TuneConfig("sim", str(tmp_path / "x"), "lab", client_rt_priority=0).validate()
    with pytest.raises(TuneError, match="--client-cpus must be CPU numbers"):
        TuneConfig("sim", str(tmp_path / "x"), "lab", client_cpus=(-1,)).validate()


# --- slow: the pipeline on the lockstep emulator --------------------------------------------------
def _tiny_config(out, **changes):
    from tiny_runs import tiny_hp  # tests/tiny_runs.py

    from agents.tune.pipeline import TuneConfig

    base = {"backend": "sim", "scenario": "dahl_gym/data/scenarios/rig-c.yaml", "out": str(out), "arm_minutes": 5.4, "sim_steps": 200,
                "feedforward_references": 2, "feedforward_iterations": 1,
                "seeds": 2, "workers": 2, "acceptance_count": 2, "hp": tiny_hp(),
                "finetune": {"learning_starts": 50, "batch_size": 32, "episode_duration": 2.0, "eval_every": 10.0}, "progress": False}  # fmt: skip
    return TuneConfig(**{**base, **changes})


@pytest.mark.slow
def test_tiny_run_end_to_end_in_lockstep_interrupted_after_a_stage_and_by_ctrl_c_then_resumed(
    tmp_path, monkeypatch
):
    """Stop after the ranges (--stop-after), rerun: identification is not redone; Ctrl-C in
    fine-tuning's place (a KeyboardInterrupt from the stage): exit 130, state saved; rerun:
    it continues there and finishes with every output."""
    from agents.tune import pipeline
    from agents.tune.pipeline import Tuner

    out = tmp_path / "run"
    logs: list[str] = []
    assert Tuner(_tiny_config(out, stop_after="ranges"), log=logs.append).run() == 0
    state = json.loads((out / "tune.json").read_text())
    assert set(state["stages"]) == {"identify", "ranges"}
    assert (out / "model.yaml").is_file() and (out / "scenario.yaml").is_file()
    identified = (out / "identification" / "model.yaml").stat().st_mtime_ns

    original = pipeline.Tuner._stage_finetune

    def interrupted(self):
        raise KeyboardInterrupt

    monkeypatch.setattr(pipeline.Tuner, "_stage_finetune", interrupted)
    assert Tuner(_tiny_config(out), log=logs.append).run() == 130
    state = json.loads((out / "tune.json").read_text())
    assert set(state["stages"]) == {"identify", "ranges", "classical", "feedforward", "train"}
    monkeypatch.setattr(pipeline.Tuner, "_stage_finetune", original)
    logs.clear()
    assert Tuner(_tiny_config(out), log=logs.append).run() == 0
    assert any("identify: done earlier, kept" in line for line in logs)
    assert any("train: done earlier, kept" in line for line in logs)
    assert (out / "identification" / "model.yaml").stat().st_mtime_ns == identified
    summary = json.loads(
        (out / "summary.json").read_text()
    )  # strict JSON: json rejects no NaN here, so check the text
    assert (
        "NaN" not in (out / "summary.json").read_text()
        and "Infinity" not in (out / "summary.json").read_text()
    )
    assert summary["deployed"] == "policy" or summary["deployed"]["controller"] == "pd-dahl+dob"
    assert (out / "policy.npz").is_file() == (summary["deployed"] == "policy")
    assert summary["arm_minutes"] <= 5.4
    assert set(summary["stages"]) == set(pipeline.STAGES) - {"outputs"}
    ff = summary["stages"]["feedforward"]
    assert len(ff["references"]) == 2 and (out / "feedforward.npz").is_file()
    assert set(summary["stages"]["accept"]["candidates"]) == {"policy", "feedforward"}
    assert load_model(out / "model.yaml").dob  # the tuned classical reference, in the model file
    report = (out / "report.md").read_text()
    assert "dahl-gym run --backend sim" in report and summary["command"] in report
    for name in ("classical", "feedforward", "train", "finetune", "acceptance"):
        assert (out / "figures" / f"{name}.png").is_file(), name


def _bad(policy_path: Path, out: Path, scale: float) -> Path:
    """The policy at ``policy_path`` with its last layer's bias set to ``scale`` (0: untrained =
    the classical controller; large: a residual pinned at its bound, deliberately bad)."""
    from agents.policy_io import load_policy

    policy = load_policy(policy_path)
    policy.weights[-1] = np.zeros_like(policy.weights[-1])
    policy.biases[-1] = np.full_like(policy.biases[-1], scale)
    return policy.save(out)


@pytest.mark.slow
@pytest.mark.parametrize("scale", [0.0, 3.0], ids=["untrained", "bad"])
def test_the_acceptance_deploys_the_classical_controller_when_the_candidate_is_not_better(
    tmp_path, scale
):
    """Stages 1-6 recorded as done with candidates (the policy and the feed-forward) that are
    the classical controller itself (an untrained residual, zero feed-forward weights) or
    deliberately bad; the command runs the acceptance on the arm and deploys the tuned
    classical controller, with no policy.npz."""
    from tiny_runs import tiny_hp  # tests/tiny_runs.py

    from agents.training import Trainer
    from agents.tune.pipeline import Tuner, write_json
    from baselines.feedforward import NUM_FEATURES, save_feedforward

    out = tmp_path / "run"
    out.mkdir()
    shutil.copyfile(MODEL, out / "model.yaml")
    choice = {"controller": "pd-dahl+dob", "options": {"observer_bandwidth": 140.0, "filter_bandwidth": 140.0, "action_period": 2},
              "cli": {}, "method": "test", "validation": {"l2t": 0.02}, "default_validation": {"l2t": 0.03}, "candidates": []}  # fmt: skip
    run = Trainer(out=tmp_path / "train", steps=10, hp={**tiny_hp(), "compensate_disturbance": True, "observer_bandwidth": 140.0,
                  "filter_bandwidth": 140.0, "compensation_period": 2}, baseline_kwargs={"model": str(out / "model.yaml")},
                  progress=False, quiet=True).run()  # fmt: skip
    from agents.training import load_run_policy

    load_run_policy(run.run_dir, "best").save(tmp_path / "trained.npz")
    candidate = _bad(tmp_path / "trained.npz", out / "candidate.npz", scale)
    config = _tiny_config(out, arm_minutes=20.0)
    done = {"done": True, "arm_s": 0.0, "wall_s": 0.0}
    weights = np.zeros((NUM_FEATURES, 2))
    weights[0] = [scale, scale / 3]  # a constant torque, Nm: deliberately bad when not 0
    save_feedforward(out / "feedforward.npz", weights)
    stages = {"identify": {**done, "validation": {"torque_rms_relative": [0.02, 0.05]}, "identified_parameters": 16},
              "ranges": {**done, "rows": []}, "classical": {**done, "choice": choice},
              "feedforward": {**done, "file": "feedforward.npz", "references": [], "ridge": 1e-4, "ridge_errors": {},
                              "rule": "test", "iterations": 1, "references_count": 0},
              "train": {**done, "runs": [], "chosen": {"seed": 0, "run": str(run.run_dir)}, "rule": "test"},
              "finetune": {**done, "parts": [], "skipped": "test", "candidate": str(candidate)}}  # fmt: skip
    from dataclasses import asdict

    write_json(out / "tune.json", {"format": "dahl-gym-tune/1", "config": {**asdict(config), "key": config.key()},
                                   "stages": stages, "arm_s": 0.0, "wall_s": 0.0})  # fmt: skip
    assert Tuner(config, log=lambda m: None).run() == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["deployed"] == {
        "controller": "pd-dahl+dob",
        "options": choice["options"],
        "model": "model.yaml",
    }
    assert not (out / "policy.npz").exists()
    accept = summary["stages"]["accept"]
    assert set(accept["candidates"]) == {"policy", "feedforward"}
    for name, cand in accept["candidates"].items():
        test = cand["test"]
        assert not test["better"] and test["confidence"] == pytest.approx(0.975), (
            name
        )  # Bonferroni, 2
        if scale == 0.0:  # the same controller: the same L2_T on every reference, bit for bit
            assert cand["scores"] == accept["classical"], name
        else:
            assert test["ratio"] > 1.0, name
    assert (
        "not better with 97.5 % confidence" in summary["reason"]
        or "ended early" in summary["reason"]
    )
    assert "--controller pd-dahl+dob" in summary["command"]


def test_a_rerun_continues_after_the_last_finished_stage_without_redoing_any(tmp_path, monkeypatch):
    """Stages 1-6 recorded as finished: a rerun runs only the outputs (each earlier stage
    would fail the test if called) and writes summary.json, report.md and no policy."""
    from dataclasses import asdict

    from agents.tune import pipeline
    from agents.tune.acceptance import paired_test
    from agents.tune.pipeline import STAGES, Tuner, write_json

    for stage in STAGES[:-1]:
        monkeypatch.setattr(
            pipeline.Tuner, f"_stage_{stage}", lambda self, s=stage: pytest.fail(f"{s} was redone")
        )
    out = tmp_path / "run"
    out.mkdir()
    shutil.copyfile(MODEL, out / "model.yaml")
    config = _tiny_config(out)
    done = {"done": True, "arm_s": 1.0, "wall_s": 1.0}
    choice = {"controller": "pd-dahl+dob", "options": {"observer_bandwidth": 100.0, "filter_bandwidth": 100.0, "action_period": 1},
              "cli": {}, "method": "test", "validation": {"l2t": 0.02}, "default_validation": {"l2t": 0.03}, "candidates": []}  # fmt: skip
    classical, candidate = [0.02, 0.03], [0.021, 0.029]
    stages = {"identify": {**done, "validation": {"torque_rms_relative": [0.02, 0.05]}, "identified_parameters": 16},
              "ranges": {**done, "rows": []}, "classical": {**done, "choice": choice},
              "feedforward": {**done, "skipped": "test"},
              "train": {**done, "runs": [], "chosen": {"seed": 0, "run": "none"}, "rule": "test"},
              "finetune": {**done, "parts": [], "skipped": "test", "candidate": "none.npz"},
              "accept": {**done, "classical": classical, "candidate": candidate, "test": paired_test(candidate, classical),
                         "deployed": "classical"}}  # fmt: skip
    write_json(out / "tune.json", {"format": "dahl-gym-tune/1", "config": {**asdict(config), "key": config.key()},
                                   "stages": stages, "arm_s": 6.0, "wall_s": 6.0})  # fmt: skip
    logs: list[str] = []
    assert Tuner(config, log=logs.append).run() == 0
    assert sum("done earlier, kept" in line for line in logs) == 7
    summary = json.loads((out / "summary.json").read_text())
    assert summary["deployed"]["controller"] == "pd-dahl+dob" and not (out / "policy.npz").exists()
    assert "--controller pd-dahl+dob --model" in (out / "report.md").read_text()


def test_an_arm_fault_during_a_stage_exits_with_1(tmp_path, capsys, monkeypatch):
    from agents.tune import pipeline
    from dahl_gym.arm import ArmError

    def fault(self):
        raise ArmError("watchdog trip (test)")

    monkeypatch.setattr(pipeline.Tuner, "run", fault)
    code, err = _tune(
        capsys, "--backend", "sim", "--scenario", "lab", "--out", str(tmp_path / "run")
    )
    assert code == 1 and "arm error: watchdog trip" in err


def _children(pid: int) -> list[int]:
    """The live processes whose parent is ``pid`` (from /proc), zombies left out."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            found.append(int(stat.parent.name))
    return found


@pytest.mark.slow
@pytest.mark.parametrize("sigint_ignored", [False, True], ids=["foreground", "background-job"])
def test_sigterm_takes_the_ctrl_c_path_and_leaves_no_process_behind(tmp_path, sigint_ignored):
    """A scheduler's SIGTERM: exit 130, the state saved, the emulator child stopped (it was
    orphaned before, still running the lockstep server); also when started as a background
    job, which inherits SIGINT ignored (SIGTERM was lost then)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "dahl_gym_cli", "tune", "--backend", "sim", "--scenario", "paper",
           "--out", str(out), "--no-progress"]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    if sigint_ignored:  # as `cmd &` starts it; by the shell, not preexec_fn (no Python after fork)
        cmd = ["sh", "-c", 'trap "" INT; exec "$@"', "sh", *cmd]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stderr=subprocess.PIPE, text=True)
    lines = []
    for line in proc.stderr:  # until the identification has started on the emulator
        lines.append(line)
        if "stage 1/8 identify" in line:
            break
    time.sleep(2.0)
    children = _children(proc.pid)
    assert children, "".join(lines)  # the lockstep emulator runs as a child
    proc.send_signal(signal.SIGTERM)
    rest = proc.communicate(timeout=120)[1]
    assert proc.returncode == 130, "".join(lines) + rest
    assert "interrupted" in rest and (out / "tune.json").is_file()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(Path(f"/proc/{c}").exists() for c in children):
        time.sleep(0.1)
    alive = [c for c in children if Path(f"/proc/{c}/stat").exists()
             and Path(f"/proc/{c}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"]  # fmt: skip
    assert not alive, f"left running: {alive}"


@pytest.mark.slow
def test_tiny_run_end_to_end_on_the_udp_backend(tmp_path):
    """``--backend udp://HOST:PORT``: the same pipeline against a `dahl-gym serve` the user
    started (here in lockstep on rig-c, so the test is not bound to the wall clock); it ends
    with every output and the server left running, disarmed, for the user to stop."""
    from agents.tune.pipeline import Tuner
    from dahl_gym.hardware.launch import ServerProcess

    out = tmp_path / "run"
    server = ServerProcess(["--mode", "lockstep", "--scenario", "dahl_gym/data/scenarios/rig-c.yaml",
                            "--lockstep-timeout", "120", "--seed", "0"]).start()  # fmt: skip
    try:
        logs: list[str] = []
        config = _tiny_config(out, backend=server.uri, scenario=None)
        assert Tuner(config, log=logs.append).run() == 0, "\n".join(logs)
        summary = json.loads((out / "summary.json").read_text())
        assert summary["backend"] == server.uri
        assert (out / "model.yaml").is_file() and (out / "report.md").is_file()
        assert summary["deployed"] == "policy" or summary["deployed"]["controller"] == "pd-dahl+dob"
        assert server.returncode is None  # the user's server still runs
    finally:
        server.stop()


def test_the_outputs_deploy_the_feedforward_when_it_is_the_accepted_candidate(tmp_path):
    """Stages 1-7 recorded, the feed-forward accepted: summary.json names it, the deploy command
    carries --feedforward, report.md has the feed-forward section and both candidates' rows."""
    from dataclasses import asdict

    from agents.tune.acceptance import paired_test
    from agents.tune.pipeline import Tuner, write_json
    from baselines.feedforward import NUM_FEATURES, save_feedforward

    out = tmp_path / "run"
    out.mkdir()
    shutil.copyfile(MODEL, out / "model.yaml")
    save_feedforward(out / "feedforward.npz", np.zeros((NUM_FEATURES, 2)))
    config = _tiny_config(out)
    done = {"done": True, "arm_s": 1.0, "wall_s": 1.0}
    choice = {"controller": "pd-dahl+dob", "options": {"observer_bandwidth": 100.0, "filter_bandwidth": 100.0, "action_period": 1},
              "cli": {}, "method": "test", "validation": {"l2t": 0.02}, "default_validation": {"l2t": 0.03}, "candidates": []}  # fmt: skip
    classical = [0.020, 0.030, 0.025, 0.022]
    policy, ff = [0.0201, 0.0299, 0.0252, 0.0221], [0.015, 0.022, 0.019, 0.016]
    tests = {
        "policy": paired_test(policy, classical, 0.975),
        "feedforward": paired_test(ff, classical, 0.975),
    }
    assert tests["feedforward"]["better"] and not tests["policy"]["better"]
    refs = [{"first": 0.02, "kept": 0.014}] * 2
    rounds = [{"levels": [0.02, 0.02], "mean": 0.02}, {"levels": [0.014, 0.014], "mean": 0.014}]
    stages = {"identify": {**done, "validation": {"torque_rms_relative": [0.02, 0.05]}, "identified_parameters": 16},
              "ranges": {**done, "rows": []}, "classical": {**done, "choice": choice},
              "feedforward": {**done, "file": "feedforward.npz", "references": refs, "rounds": rounds, "kept_round": 1,
                              "ridge": 0.01, "harmonics": 0, "model_errors": {"0": {"0.01": 1e-3}}, "rule": "test",
                              "iterations": 1, "references_count": 2},
              "train": {**done, "runs": [], "chosen": {"seed": 0, "run": "none"}, "rule": "test"},
              "finetune": {**done, "parts": [], "skipped": "test", "candidate": "none.npz"},
              "accept": {**done, "classical": classical, "candidate": ff, "test": tests["feedforward"], "chosen": "feedforward",
                         "candidates": {n: {"scores": s, "test": tests[n]} for n, s in (("policy", policy), ("feedforward", ff))},
                         "deployed": "feedforward"}}  # fmt: skip
    write_json(out / "tune.json", {"format": "dahl-gym-tune/1", "config": {**asdict(config), "key": config.key()},
                                   "stages": stages, "arm_s": 7.0, "wall_s": 7.0})  # fmt: skip
    assert Tuner(config, log=lambda m: None).run() == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["deployed"] == {"controller": "pd-dahl+dob", "options": choice["options"], "model": "model.yaml",
                                   "feedforward": "feedforward.npz"}  # fmt: skip
    assert f"--feedforward {out / 'feedforward.npz'}" in summary["command"]
    assert not (out / "policy.npz").exists()
    report = (out / "report.md").read_text()
    assert (
        "## 4. Feed-forward learned on the arm" in report
        and "learned feed-forward (feedforward.npz)" in report
    )
    assert "policy score" in report and "feedforward score" in report and "97.5 %" in report
    assert (
        "| mean | 0.02000 | 0.01400 |" in report and "Kept: round 1. Arm score" in report
    )  # the rounds on the arm
    assert (out / "figures" / "feedforward.png").is_file() and (
        out / "figures" / "acceptance.png"
    ).is_file()
    assert not summary["figures"]["errors"].get("feedforward") and not summary["figures"][
        "errors"
    ].get("acceptance")


def test_the_targets_table_refuses_a_udp_run_without_its_rig_and_a_sim_run_of_another(
    tmp_path, capsys
):
    from agents.tune.targets import main

    udp, sim = tmp_path / "udp", tmp_path / "sim"
    for folder, summary in ((udp, {"backend": "udp://127.0.0.1:5005", "scenario": None}),
                            (sim, {"backend": "sim", "scenario": "rig-h"})):  # fmt: skip
        folder.mkdir()
        (folder / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(SystemExit) as exc:
        main([str(udp)])
    assert exc.value.code == 2 and "give --scenario RIG for a udp:// run" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main([str(sim), "--scenario", "rig-g"])
    assert (
        exc.value.code == 2
        and "a --backend sim run of rig-h, not of --scenario rig-g" in capsys.readouterr().err
    )


def test_the_targets_table_scores_a_run_stopped_after_its_feedforward_stage(tmp_path, capsys):
    """A run stopped after its feed-forward (tune.json, no summary.json) gets its own table:
    zero weights are the tuned reference itself (ratio 1.000); a run not past the stage is refused."""
    from agents.tune.targets import main
    from baselines.feedforward import NUM_FEATURES, save_feedforward

    run = tmp_path / "lab-s1"
    run.mkdir()
    shutil.copy("agents/sweeps/lab-identified-model.yaml", run / "model.yaml")
    save_feedforward(run / "feedforward.npz", np.zeros((NUM_FEATURES, 2)))
    state = {
        "config": {"backend": "sim", "scenario": "lab"},
        "stages": {"feedforward": {}},
        "arm_s": 390.0,
    }
    (run / "tune.json").write_text(json.dumps(state))
    assert main([str(run), "--seeds", "1"]) == 0
    out = capsys.readouterr().out
    row = [line for line in out.splitlines() if line.startswith("| lab-s1 |")]
    assert (
        len(row) == 1
        and row[0].split("|")[5].strip() == "1.000"
        and row[0].split("|")[7].strip() == "6.5"
    ), out
    state["stages"] = {"identify": {}}
    (run / "tune.json").write_text(json.dumps(state))
    with pytest.raises(SystemExit):
        main([str(run)])
    assert "neither finished" in capsys.readouterr().err


# --- what limits the tuned reference (agents/tune/limits.py) ---------------------------------
def test_a_pinned_parameter_leaves_every_other_draw_of_a_validation_row_where_it_was():
    from agents.tune.limits import pin

    around = get_scenario("randomized")
    pinned = pin(
        around, {"sensing.velocity_filter_time_constant": 0.0, "mismatch.coulomb": (0.0, 0.0)}
    )
    a, b = around.sample(np.random.default_rng(7), 4), pinned.sample(np.random.default_rng(7), 4)
    assert np.all(b["sensing.velocity_filter_time_constant"] == 0.0)
    assert np.all(b["mismatch.coulomb"] == 0.0) and np.any(a["mismatch.coulomb"] != 0.0)
    for key in a:
        if key not in ("sensing.velocity_filter_time_constant", "mismatch.coulomb"):
            assert np.array_equal(a[key], b[key]), key


def test_plant_equals_model_makes_the_truth_the_identified_model_and_keeps_the_sensing():
    from agents.tune.limits import variant

    rig = get_scenario("rig-h")
    model = load_model(MODEL)
    plant = variant(rig, "plant = model", str(MODEL))
    truth = plant.truth_params()
    assert truth.arm == model.arm_params()
    dahl = model.dahl_params()
    assert dataclasses.replace(truth.friction, coulomb_negative=dahl.coulomb_negative) == dahl
    assert np.allclose(truth.coulomb_negative, dahl.coulomb_negative)
    assert truth.static_ratio == (1.0, 1.0) and truth.ripple_amplitude == (0.0, 0.0)
    assert plant.sensing == rig.sensing and plant.actuation == rig.actuation
    seen = variant(rig, "plant = model, true velocity", str(MODEL)).sensing
    assert (seen.velocity, seen.velocity_filter_time_constant, seen.velocity_noise) == (
        "ideal",
        0.0,
        (0.0, 0.0),
    )
    assert seen.encoder_counts == rig.sensing.encoder_counts
    with pytest.raises(ValueError, match="unknown variant 'no noise'; valid: as is"):
        variant(rig, "no noise", str(MODEL))
    from agents.tune.limits import VARIANTS, removes_filter

    # a lag-compensating reference drops its compensation exactly where the filter is gone
    assert [removes_filter(n) for n in VARIANTS] == [False, False, True, True, True]
