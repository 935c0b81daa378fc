"""`dahl-gym curves`: learning curves from tiny real training runs (validation and report
figures, one line per algorithm), times to reach a level by the model chosen on
validation, and clear errors for folders that are not runs."""

from __future__ import annotations

import json

import numpy as np
import pytest
from tiny_runs import tiny_hp  # tests/tiny_runs.py

pytest.importorskip("stable_baselines3")
torch = pytest.importorskip("torch")

from agents.curves import CurvesError, band, curves, find_runs, load_run  # noqa: E402
from agents.training import Trainer  # noqa: E402
from dahl_gym_cli import main  # noqa: E402

torch.set_num_threads(1)

TINY = tiny_hp(eval_freq=100, eval_episodes=2, checkpoint_freq=1000)


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    root = tmp_path_factory.mktemp("curves")
    for algo, seed in (("sac", 0), ("sac", 1), ("td3", 0)):
        Trainer(out=root / f"{algo}-s{seed}", algo=algo, steps=300, seed=seed, hp=TINY, report_scenarios=["lab"],
                progress=False, quiet=True).run()  # fmt: skip
    return root


def test_curves_of_tiny_runs_one_line_per_algorithm(sweep, tmp_path):
    result = curves([sweep / "sac-s0", sweep / "sac-s1", sweep / "td3-s0"], tmp_path / "fig.png")
    assert [f.name for f in result.figures] == ["fig.png", "fig_report_lab.png"]
    assert all(f.stat().st_size > 10_000 for f in result.figures)
    text = "\n".join(result.lines)
    assert "validation set: pd-dahl" in text and "pd-dahl+dob" in text and "report lab" in text
    assert set(result.table["validation"]) == {"sac", "td3"} and set(
        result.table["report"]["lab"]
    ) == {"sac", "td3"}
    assert len(result.table["report"]["lab"]["sac"]["minutes_to_target"]) == 2
    run = load_run(sweep / "sac-s0")
    evals = json.loads((sweep / "sac-s0" / "evaluations.json").read_text())
    assert (
        len(run.l2t) == len(evals) >= 4
        and run.dob == evals[0]["dob_l2t"]
        and run.report_dob["lab"] == evals[0]["report_dob"]["lab"]
    )
    np.testing.assert_allclose(run.minutes * 60, [e["train_s"] for e in evals])
    assert (
        np.all(np.diff(run.minutes) > 0) and run.minutes[-1] * 60 < evals[-1]["time_s"]
    )  # the overhead is taken off
    # A folder of runs (a sweep's out) stands for them; the CLI prints the same lines.
    assert len(find_runs([sweep])) == 3
    assert main(["curves", str(sweep), "--out", str(tmp_path / "cli.png")]) == 0
    assert (tmp_path / "cli.png").is_file() and (tmp_path / "cli_report_lab.png").is_file()


def _fake_run(path, l2t, lab, minutes, algo="sac", seed=0):
    path.mkdir(parents=True)
    (path / "config.json").write_text(
        json.dumps(
            {"algo": algo, "seed": seed, "baseline": "pd-dahl", "eval_scenario": "randomized"}
        )
    )
    evals = [{"steps": 100 * i, "time_s": 60.0 * m + 5, "train_s": 60.0 * m, "l2t": v, "report": {"lab": r}}
             for i, (v, r, m) in enumerate(zip(l2t, lab, minutes))]  # fmt: skip
    evals[0].update(dob_l2t=0.6, report_dob={"lab": 0.5})
    (path / "evaluations.json").write_text(json.dumps(evals))
    return path


def test_time_to_reach_uses_the_model_chosen_on_validation_never_the_test_value(tmp_path):
    # Evaluation 2's lab value is the best, but validation got worse there: the chosen model
    # stays evaluation 1's until evaluation 3 improves validation.
    run = load_run(
        _fake_run(
            tmp_path / "a",
            l2t=[1.0, 0.7, 0.9, 0.5],
            lab=[1.0, 0.6, 0.2, 0.25],
            minutes=[0, 1, 2, 3],
        )
    )
    assert run.chosen().tolist() == [0, 1, 1, 3]
    assert run.minutes_to(0.3, "lab") == 3.0  # not 2.0: the lab number never picks the model
    assert run.minutes_to(0.5, "lab") == 3.0 and run.minutes_to(0.6, "lab") == 1.0
    assert run.minutes_to(0.7) == 1.0 and run.minutes_to(0.6) == 3.0 and run.minutes_to(0.1) is None
    _fake_run(
        tmp_path / "b",
        l2t=[1.0, 0.5, 0.4, 0.3],
        lab=[1.0, 0.4, 0.3, 0.2],
        minutes=[0, 1.5, 2.5, 3.5],
        seed=1,
    )
    result = curves([tmp_path / "a", tmp_path / "b"], tmp_path / "f.png")
    sac = result.table["report"]["lab"]["sac"]
    assert sac["minutes_to_dob"] == [3.0, 1.5] and sac["minutes_to_target"] == [
        3.0,
        2.5,
    ]  # -70 %: 0.3 x 1.0
    assert any("+dob level at 2.2 min (1.5-3.0), 2/2 seeds" in line for line in result.lines)


def test_band_is_min_max_for_two_seeds_and_a_t_interval_from_three():
    x = [np.array([0.0, 1.0, 2.0])] * 3
    ys = [np.array([1.0, 1.0, 1.0]), np.array([2.0, 2.0, 2.0]), np.array([3.0, 3.0, 3.0])]
    grid, mean, low, high, label = band(x[:2], ys[:2])
    assert (
        label == "min-max, 2 seeds"
        and np.allclose(low, 1)
        and np.allclose(high, 2)
        and np.allclose(mean, 1.5)
    )
    grid, mean, low, high, label = band(x, ys)
    assert (
        label.startswith("95 % CI, 3 seeds")
        and np.allclose(mean, 2)
        and np.allclose(high - mean, 4.302652729911275 * 1 / np.sqrt(3))
    )
    assert band(x[:1], ys[:1])[2] is None


def test_folders_that_are_not_runs_are_clear_errors(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    with pytest.raises(
        CurvesError, match="not a training run \\(no config.json\\) and no run folders inside it"
    ):
        curves([tmp_path / "empty"])
    with pytest.raises(CurvesError, match="no such folder"):
        curves([tmp_path / "nowhere"])
    (tmp_path / "file.txt").write_text("x")
    with pytest.raises(CurvesError, match="not a training run folder \\(a file"):
        curves([tmp_path / "file.txt"])
    run = tmp_path / "fresh"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"algo": "sac"}))
    with pytest.raises(
        CurvesError, match="no evaluations.json \\(the run has not been evaluated yet\\)"
    ):
        curves([run])
    (run / "evaluations.json").write_text("{not json")
    with pytest.raises(CurvesError, match="not valid JSON"):
        curves([run])
    (run / "evaluations.json").write_text("[]")
    with pytest.raises(CurvesError, match="no evaluations"):
        curves([run])
    assert main(["curves", str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err
    assert "dahl-gym curves: error:" in err and "Traceback" not in err


def test_runs_on_top_of_dob_name_the_fresh_policy_as_the_dob_level(tmp_path):
    """compensate_disturbance runs: the fresh policy is pd-dahl+dob, so no separate +dob line
    and no -70 % target (which is against pd-dahl, a level those runs do not record)."""
    path = _fake_run(tmp_path / "r", [0.5, 0.4, 0.3], [0.4, 0.45, 0.5], [0.0, 1.0, 2.0])
    config = json.loads((path / "config.json").read_text())
    (path / "config.json").write_text(
        json.dumps({**config, "env": {"compensate_disturbance": True}})
    )
    text = "\n".join(curves([path], tmp_path / "fig.png").lines)
    assert "validation set: pd-dahl+dob (the fresh policy) 0.50000 rad/s" in text
    assert "-70 %" not in text and "+dob level" not in text
    assert (
        "the chosen model at the end 0.50000" in text
    )  # lab of the model best on validation (the last)


def test_runs_of_one_algorithm_on_different_training_scenarios_are_two_lines(tmp_path):
    """Wide and tight ranges around a model (agents/sweeps/identified-tight-*.yml) are both
    TQC: their seeds are two groups with their own colours, never pooled."""
    from agents.curves import _colors, group_runs

    paths = []
    for i, scenario in enumerate(["rigs/x-wide.yaml", "rigs/x-wide.yaml", "rigs/x-tight.yaml"]):
        path = _fake_run(
            tmp_path / f"r{i}",
            l2t=[1.0, 0.8 - 0.1 * i],
            lab=[1.0, 0.9],
            minutes=[0, 1],
            algo="tqc",
            seed=i,
        )
        config = json.loads((path / "config.json").read_text()) | {"scenario": scenario}
        (path / "config.json").write_text(json.dumps(config))
        paths.append(path)
    _fake_run(tmp_path / "s", l2t=[1.0, 0.5], lab=[1.0, 0.9], minutes=[0, 1], algo="sac")
    groups = group_runs([load_run(p) for p in [*paths, tmp_path / "s"]])
    assert list(groups) == ["sac", "tqc (x-tight)", "tqc (x-wide)"]
    assert [r.seed for r in groups["tqc (x-wide)"]] == [0, 1] and [
        r.seed for r in groups["tqc (x-tight)"]
    ] == [2]
    colors = _colors(groups)
    assert (
        colors["sac"] == "tab:blue"
        and colors["tqc (x-tight)"] == "tab:purple"
        and len(set(colors.values())) == 3
    )
    result = curves([tmp_path], tmp_path / "f.png")
    assert set(result.table["validation"]) == {"sac", "tqc (x-tight)", "tqc (x-wide)"}
    assert result.table["validation"]["tqc (x-wide)"]["chosen_l2t"] == pytest.approx([0.8, 0.7])
    # One algorithm on one scenario keeps the plain name.
    assert list(group_runs([load_run(paths[0]), load_run(paths[1])])) == ["tqc"]
