"""The classical tuning (agents.tuning, dahl-gym tune-classical): the rule picks the best
feasible candidate on validation rows, never beyond the chatter budget."""

import json

import numpy as np
import pytest

from agents.tuning import ClassicalTuning, choose, tune_classical
from baselines import make_controller
from dahl_gym.identification.model_file import load_model, nominal_model
from dahl_gym_cli import main

TINY = {
    "rows": 2,
    "duration": 1.0,
    "bandwidths": (50.0, 280.0),
    "periods": (1, 10),
    "refine": 0,
    "progress": False,
}


def _candidate(l2t, ratio):
    return {
        "observer_bandwidth": 1.0,
        "filter_bandwidth": 1.0,
        "action_period": 1,
        "l2t": l2t,
        "dtau1_ratio": ratio,
    }


def test_choose_takes_the_lowest_feasible_l2t():
    table = [
        _candidate(0.010, 1.6),
        _candidate(0.020, 1.5),
        _candidate(0.015, 1.49),
        _candidate(float("inf"), 1.0),
    ]
    assert choose(table) is table[2]
    assert [c["feasible"] for c in table] == [False, True, True, False]
    assert choose(table, chatter_budget=2.0) is table[0]
    with pytest.raises(ValueError, match="no candidate keeps dtau1 within 1.0"):
        choose([_candidate(0.01, 1.2)], chatter_budget=1.0)


@pytest.fixture(scope="module")
def tiny_tuning():
    return tune_classical(**TINY)


def test_tuning_respects_the_budget_where_a_faster_observer_would_be_better(tiny_tuning):
    t = tiny_tuning
    feasible = [
        c for c in t.candidates if c["dtau1_ratio"] <= t.chatter_budget and np.isfinite(c["l2t"])
    ]
    assert t.dtau1_ratio <= t.chatter_budget
    assert t.validation_l2t == min(c["l2t"] for c in feasible)
    # K = 280 updated every sample is better on L2_T and beyond the budget: the check decides
    best_overall = min(t.candidates, key=lambda c: c["l2t"])
    assert best_overall["dtau1_ratio"] > t.chatter_budget and best_overall["l2t"] < t.validation_l2t
    assert t.validation_l2t <= t.default_l2t  # today's default is a candidate
    assert len(t.candidates) == 5 and t.validation["reference"] == "family-heldout"


def test_tuning_round_trips_and_builds_the_controller(tiny_tuning):
    again = ClassicalTuning.from_dict(json.loads(json.dumps(tiny_tuning.to_dict())))
    assert again == tiny_tuning
    dob = make_controller("pd-dahl+dob", **tiny_tuning.controller_options())
    assert (
        dob.dob_options()
        == tiny_tuning.controller_options()
        == tiny_tuning.make_controller().dob_options()
    )
    with pytest.raises(ValueError, match="unknown ClassicalTuning keys: bogus"):
        ClassicalTuning.from_dict({**tiny_tuning.to_dict(), "bogus": 1})


@pytest.mark.parametrize("kwargs, message", [
    ({"reference": "paper"}, "never the paper trajectory"),
    ({"periods": (3,)}, "periods must divide the 10-sample action period"),
    ({"rows": 0}, "rows must be a whole number >= 1"),
    ({"duration": 1.005}, "duration must be a positive whole number of 10 ms periods"),
    ({"base": "pd-dahl+dob"}, "unknown base controller"),
    ({"bandwidths": (-1.0,)}, "bandwidths must be numbers > 0"),
])  # fmt: skip
def test_tuning_rejects_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        tune_classical(**{**TINY, **kwargs})


CLI_TINY = [
    "--rows",
    "2",
    "--duration",
    "1",
    "--bandwidths",
    "50,280",
    "--periods",
    "1,10",
    "--refine",
    "0",
    "--no-progress",
]


def test_cli_writes_the_choice_into_the_model_file(tmp_path, capsys):
    out = tmp_path / "model.yaml"
    assert (
        main(
            [
                "tune-classical",
                "--model",
                "nominal",
                "--out",
                str(out),
                "--json",
                str(tmp_path / "t.json"),
                *CLI_TINY,
            ]
        )
        == 0
    )
    model = load_model(out)
    tuning = ClassicalTuning.from_dict(json.loads((tmp_path / "t.json").read_text()))
    assert {
        k: model.dob[k] for k in ("observer_bandwidth", "filter_bandwidth", "action_period")
    } == tuning.controller_options()
    assert (
        model.dob["tuning"]["validation_l2t"] == tuning.validation_l2t
        and len(model.dob["tuning"]["candidates"]) == 5
    )
    assert make_controller("pd-dahl+dob", model=out).dob_options() == tuning.controller_options()
    assert "chosen: K_O" in capsys.readouterr().out
    # a second run on that file rewrites its dob section in place, the rest kept
    assert main(["tune-classical", "--model", str(out), *CLI_TINY, "--chatter-budget", "100"]) == 0
    again = load_model(out)
    assert again.dob["observer_bandwidth"] == 280.0 and again.arm == model.arm


def test_cli_bad_input_writes_nothing(tmp_path, capsys):
    def fails(args, message):
        assert main(["tune-classical", *CLI_TINY, *args]) == 2
        assert message in capsys.readouterr().err

    out = tmp_path / "model.yaml"
    fails(["--model", "nominal"], "--model nominal: give --out")
    fails(["--model", str(tmp_path / "missing.yaml")], "no such model file")
    fails(["--model", "nominal", "--out", str(out), "--scenario", "nowhere"], "--scenario")
    fails(
        ["--model", "nominal", "--out", str(tmp_path / "x.txt")], "--out must be a .yaml model file"
    )
    fails(["--model", "nominal", "--out", str(out), "--rows", "0"], "rows must be a whole number")
    fails(
        ["--model", "nominal", "--out", str(out), "--bandwidths", "a,b"], "comma-separated numbers"
    )
    assert not out.exists()
    other = tmp_path / "other.yaml"
    other.write_text("name: a scenario, not a model\n")
    fails(["--model", "nominal", "--out", str(other)], "not a model file")
    assert other.read_text() == "name: a scenario, not a model\n"
    model = tmp_path / "m.yaml"
    model.write_text(nominal_model().to_yaml())
    fails(["--model", str(model), "--chatter-budget", "0.01"], "no candidate keeps dtau1")
    assert "dob" not in model.read_text()


def test_tuning_needs_no_torch():
    import subprocess
    import sys

    code = (
        "import sys, agents.tuning, dahl_gym_cli.tune_classical; sys.exit('torch' in sys.modules)"
    )
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
