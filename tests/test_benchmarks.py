"""The benchmarks run (tiny sizes, no timing assertions) and their references are right."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/ is not installed

from baselines import CONTROLLERS, make_controller  # noqa: E402
from benchmarks import speed  # noqa: E402
from benchmarks.__main__ import main  # noqa: E402
from benchmarks.convergence import (  # noqa: E402
    accuracy_table,
    convergence_table,
    open_loop_error,
    open_loop_table,
    paper_l2t,
)
from benchmarks.legacy_plant import LegacyArmPlant  # noqa: E402
from benchmarks.numpy_plant import NumpyArmPlant  # noqa: E402
from benchmarks.scipy_plant import ScipyArmPlant  # noqa: E402
from dahl_gym.dynamics import coriolis_matrix, gravity_torque, mass_matrix  # noqa: E402
from dahl_gym.params import DahlParams, PlantParams  # noqa: E402
from dahl_gym.plant import ArmPlant  # noqa: E402
from dahl_gym.runner import run_trial  # noqa: E402


def test_quick_benchmark_prints_every_table(capsys):
    main(["--quick"])
    out = capsys.readouterr().out
    for title in (
        "## Plant core",
        "## Through the Gymnasium API",
        "## Reproduce the paper",
        "## Accuracy beside speed",
        "## Learner",
    ):
        assert title in out
    for row in (
        "`ArmPlant.step`",
        "numpy batched reference",
        "solve_ivp",
        "previous kernel",
        "Acrobot-v1",
        "cold:",
        "warm:",
    ):
        assert row in out
    assert "failed" not in out
    if "learner | not available" not in out:  # the rl extra: both settings trained, a ratio printed
        assert (
            "| before fast_learner" in out
            and "| current defaults" in out
            and "learner ratio now / issue 32" in out
        )


def test_only_prints_the_named_tables_and_refuses_unknown_ones(capsys):
    main(["--quick", "--only", "evaluation"])
    out = capsys.readouterr().out
    assert "## Evaluation" in out and "## Plant core" not in out and "## Learner" not in out
    with pytest.raises(SystemExit) as exc:
        main(["--quick", "--only", "learnr"])
    assert exc.value.code == 2 and "unknown table(s) learnr" in capsys.readouterr().err


def test_convergence_and_accuracy_tables_run():
    assert convergence_table((1,), duration=0.02).count("\n") == 2
    assert "check: previous scheme, 256 sub-steps" in accuracy_table(duration=0.02)
    assert "paper (Dahl), random" in open_loop_table(num_envs=2, steps=5)


@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_paper_l2t_is_run_trial_on_the_paper_scenario(name):
    assert (
        paper_l2t(name, ArmPlant(), duration=0.2)
        == run_trial(make_controller(name), duration=0.2).l2t()[0]
    )


@pytest.mark.parametrize("substeps", [1, 3])
def test_numpy_reference_is_the_kernel(substeps):
    """An independent transcription of the scheme: agrees to rounding, through reversals."""
    rng = np.random.default_rng(4)
    kernel, reference = (
        ArmPlant(num_envs=16, substeps=substeps),
        NumpyArmPlant(num_envs=16, substeps=substeps),
    )
    q0, v0 = rng.uniform(-2.0, 2.0, (16, 2)), rng.normal(size=(16, 2))
    kernel.reset(q=q0, qdot=v0)
    reference.q[...], reference.qdot[...] = q0, v0
    for _ in range(200):
        torque = rng.normal(scale=(3.0, 1.0), size=(16, 2))
        kernel.step(torque)
        reference.step(torque)
    np.testing.assert_allclose(reference.q, kernel.q, rtol=0, atol=1e-11)
    np.testing.assert_allclose(reference.qdot, kernel.qdot, rtol=0, atol=1e-9)
    np.testing.assert_allclose(reference.z, kernel.z, rtol=0, atol=1e-13)
    assert np.any(kernel.z != 0)


def test_default_stays_accurate_in_presliding_jitter():
    """Random torque each period (a reversal in a third of them): the regime the paper run
    barely visits. The default keeps within 0.2 % RMS velocity of the converged plant and
    beats the previous default (0.27 %); without the reversal split it would be ~3 %."""
    default = open_loop_error(lambda n: ArmPlant(num_envs=n), PlantParams(), "random", 8, 500)
    previous = open_loop_error(
        lambda n: LegacyArmPlant(num_envs=n), PlantParams(), "random", 8, 500
    )
    assert default < 0.002 and default < previous


def test_numpy_reference_equations_are_dahl_gym_dynamics(q_grid):
    rng = np.random.default_rng(5)
    v, z, tau = (rng.normal(scale=s, size=q_grid.shape) for s in (2.0, 3e-4, 3.0))
    friction = DahlParams()
    residual = tau - np.einsum("nij,nj->ni", coriolis_matrix(q_grid, v), v) - gravity_torque(q_grid)
    residual -= np.array(friction.sigma0) * z + np.array(friction.viscous) * v
    expected = np.linalg.solve(mass_matrix(q_grid), residual[..., None])[..., 0]
    np.testing.assert_allclose(
        NumpyArmPlant(num_envs=len(q_grid)).acceleration(q_grid, v, z, tau),
        expected,
        rtol=1e-10,
        atol=1e-10,
    )


def test_references_model_only_the_dahl_plant():
    for cls in (NumpyArmPlant, ScipyArmPlant):
        with pytest.raises(ValueError, match="Dahl plant only"):
            cls(PlantParams(static_ratio=(1.5, 1.5)))


@pytest.mark.parametrize("workload", speed.WORKLOADS)
def test_scipy_and_previous_kernel_agree_with_the_plant(workload):
    """Three integrations of the same equations land together (a converged plant as judge)."""
    state, torques = speed.plant_workload(workload, 1, 50)
    plants = {
        "converged": ArmPlant(substeps=64),
        "scipy": ScipyArmPlant(rtol=1e-9, atol=1e-12),
        "previous": LegacyArmPlant(substeps=64),
    }
    for plant in plants.values():
        plant.q[...], plant.qdot[...], plant.z[...] = state
        for torque in torques:
            plant.step(torque)
    scale = np.max(np.abs(plants["converged"].qdot)) + 1e-3
    for name in ("scipy", "previous"):
        np.testing.assert_allclose(
            plants[name].qdot, plants["converged"].qdot, atol=1e-4 * scale, err_msg=name
        )


def test_workloads_have_the_documented_shapes():
    state, torques = speed.plant_workload("paper", 3, 10)
    assert torques.shape == (10, 3, 2) and all(x.shape == (3, 2) for x in state)
    assert np.any(state[1] != 0)  # starts in motion, mid-trial
    with pytest.raises(ValueError, match="valid: paper, random"):
        speed.plant_workload("sine", 1, 1)


@pytest.mark.slow
def test_reproduce_cold_and_warm_run():
    times = speed.reproduce_times(quick=False)
    assert set(times) == {"cold", "warm"}


def test_steal_table_puts_the_host_steal_time_in_the_episodes_that_missed(tmp_path, capsys):
    """benchmarks.steal: a synthetic steal log and run folder (checkpoints every 10 arm s),
    40 ms of steal inside the one episode with a miss burst."""
    import json
    import os

    from benchmarks import steal

    run = tmp_path / "ft" / "s0"
    (run / "checkpoints").mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"checkpoint_every": 10.0}))
    start = 1_000_000.0
    for k in (1, 2, 3):
        f = run / "checkpoints" / f"ft_{k}_steps.zip"
        f.write_text("")
        os.utime(f, (start + 10.0 * k, start + 10.0 * k))
    rows = ["kind,start_min,end_min,l2t,cut,homing_s,misses,version"]
    rows += [
        f"train,{a / 60},{(a + 8) / 60},0.1,False,1.0,{m},2" for a, m in ((0, 2), (10, 90), (20, 1))
    ]
    (run / "episodes.csv").write_text("\n".join(rows) + "\n")
    lines, ticks = [], 0
    for i in range(40):
        ticks += 4 if i == 14 else 0  # 4 ticks (40 ms) in the second that ends at arm s 14
        lines.append(f"{start + i} cpu0 {ticks} 0 cpu1 0 0")
    (tmp_path / "steal.log").write_text("\n".join(lines) + "\n")
    assert steal.main(["finetune", str(run), "--log", str(tmp_path / "steal.log")]) == 0
    row = capsys.readouterr().out.strip().splitlines()[-1]
    assert row == "| ft/s0 | 1 | 40.0 | 2 | 0.0 | 0.04 |"
    assert (
        steal.main(["finetune", str(run), "--log", str(tmp_path / "steal.log"), "--cpu", "3"]) == 2
    )


def test_learning_speed_table_reads_cpu_time_to_a_level(tmp_path):
    """benchmarks.learning_speed: per sweep variant, the env steps and CPU time to a validation level."""
    import json

    from benchmarks.learning_speed import load_runs, table

    def run(variant, l2ts, cpu_per_eval):
        d = tmp_path / f"pd-dahl-sac-{variant}-randomized-s0"
        d.mkdir()
        hp = {
            "policy_kwargs": {"net_arch": [64, 64]},
            "batch_size": 256,
            "gradient_steps": 1,
            "train_freq": 1,
        }
        config = {"baseline": "pd-dahl", "algo": "sac", "scenario": "randomized", "seed": 0, "hyperparams": hp,
                  "training": {"backend": "jax", "n_envs": 4}}  # fmt: skip
        (d / "config.json").write_text(json.dumps(config))
        evals = [
            {"steps": 5000 * k, "cpu_s": cpu_per_eval * k, "l2t": v} for k, v in enumerate(l2ts)
        ]
        (d / "evaluations.json").write_text(json.dumps(evals))

    run("old", [0.08, 0.05, 0.04], 100.0)  # reaches its best 0.04 at 10 000 steps, 200 CPU s
    run("new", [0.08, 0.04, 0.03, 0.02], 25.0)  # 0.04 at 5000 steps, 25 CPU s: 8x sooner
    text, level = table(load_runs(tmp_path), "old")
    assert level == 0.04
    rows = {line.split(" | ")[0].strip("| "): line for line in text.splitlines()[2:]}
    assert "| 10000 | 3.33 | 1.00x |" in rows["old"] and "| 5000 | 0.42 | 8.00x |" in rows["new"]
    assert "0.25 updates/agent step" in rows["new"]
    cut, _ = table(
        load_runs(tmp_path, max_steps=5000), "old", level=0.04
    )  # old never reaches it by 5000 steps
    assert "0/1 seeds reach it" in cut


def test_env_step_ab_times_every_env_case_in_both_trees_and_refuses_a_bad_revision(capsys):
    from benchmarks import env_step_ab

    env_step_ab.main([str(env_step_ab.ROOT), "--quick", "--blocks", "1"])
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| Dahl")]
    assert [row.split(" | ")[0][2:] for row in rows] == list(env_step_ab.CASES)
    for row in rows:
        other, this, ratio = (float(cell) for cell in row.strip(" |").split(" | ")[1:])
        assert other > 0 and this > 0 and ratio == pytest.approx(this / other, rel=0.01)
    with pytest.raises(SystemExit, match="neither a folder nor a git revision"):
        env_step_ab.main(["no-such-revision-xyz"])


def test_the_learner_command_times_settings_side_by_side_and_refuses_bad_ones(capsys):
    pytest.importorskip("stable_baselines3")
    from benchmarks import learner

    tiny = [f"{k}={v}" for k, v in learner.QUICK_OVERRIDES.items()]
    learner.main(["--seconds", "0.4", "--slices", "2", "--setting", "plain", "fast_learner=false", *tiny,
                  "--setting", "fast", *tiny, "--setting", "fast-again", "vs=fast", *tiny])  # fmt: skip
    out = capsys.readouterr().out
    assert (
        "1.00x plain / plain |" in out
        and "x fast / plain |" in out
        and "x fast-again / fast |" in out
    )
    assert "load average" in out
    for bad, message in ((["--setting", "a", "vs=b"], "vs=b names no setting"),
                         (["--setting", "a=1"], "a new NAME first")):  # fmt: skip
        with pytest.raises(SystemExit) as exc:
            learner.main(bad)
        assert exc.value.code == 2 and message in capsys.readouterr().err
