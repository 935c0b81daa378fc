"""The +dob options on the command line (run, evaluate): issue 36's tunable classical reference."""

import json

import pytest
from tiny_runs import dob_model_file  # tests/tiny_runs.py

from dahl_gym_cli import main


def test_run_takes_dob_options_and_a_model_dob_section(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["run", "--backend", "sim", "--scenario", "lab", "--duration", "0.5", "--out", str(out)]
    assert main([*args, "--controller", "pd-dahl+dob"]) == 0
    default = json.loads((out / "results.json").read_text())["controllers"]["pd-dahl+dob"]["l2t"]
    assert main([*args, "--controller", "pd-dahl+dob", "--observer-bandwidth", "150", "--filter-bandwidth", "150",
                 "--action-period", "1"]) == 0  # fmt: skip
    tuned = json.loads((out / "results.json").read_text())["controllers"]["pd-dahl+dob"]["l2t"]
    model = dob_model_file(tmp_path / "model.yaml", 150, 150, 1)
    assert main([*args, "--controller", "pd-dahl+dob", "--model", str(model)]) == 0
    from_model = json.loads((out / "results.json").read_text())["controllers"]["pd-dahl+dob"]["l2t"]
    assert tuned == from_model != default


@pytest.mark.parametrize("extra, message", [
    (["--controller", "pd-dahl+dob", "--observer-bandwidth", "-5"], "--observer-bandwidth must be > 0"),
    (["--controller", "pd-dahl+dob", "--action-period", "0"], "--action-period must be > 0"),
    (["--controller", "pd-dahl", "--filter-bandwidth", "100"], "apply to a NAME+dob --controller"),
    (["--controller", "pd-dahl+dobb"], "--controller: unknown pd-dahl+dobb"),
])  # fmt: skip
def test_run_rejects_bad_dob_options(tmp_path, capsys, extra, message):
    out = tmp_path / "run"
    assert main(["run", "--backend", "sim", "--duration", "0.2", "--out", str(out), *extra]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_evaluate_labels_the_tuned_dob(tmp_path, capsys):
    out = tmp_path / "ev"
    assert main(["evaluate", "--baselines", "pd-dahl,pd-dahl+dob", "--scenarios", "paper", "--seeds", "1",
                 "--observer-bandwidth", "150", "--action-period", "1", "--out", str(out)]) == 0  # fmt: skip
    table = (out / "evaluation.md").read_text()
    assert "pd-dahl+dob (K_O 150, K_F 166.5, P 1)" in table
    assert main(["evaluate", "--baselines", "pd-dahl+dob", "--scenarios", "paper", "--seeds", "1",
                 "--filter-bandwidth", "nan", "--out", str(tmp_path / "bad")]) == 2  # fmt: skip
    assert "--filter-bandwidth must be > 0" in capsys.readouterr().err


def test_evaluate_names_a_dob_setting_inline():
    from agents.evaluation import baseline_entries
    from dahl_gym.defaults import LEGACY_DOB

    legacy, default = baseline_entries(["pd-dahl+dob@50/50/10", "pd-dahl+dob"])
    assert legacy.label == "pd-dahl+dob (K_O 50, K_F 50, P 10)" and default.label == "pd-dahl+dob"
    assert legacy.controller(0).dob_options() == LEGACY_DOB and legacy.base == "pd-dahl"
    for bad in ("pd-dahl+dob@50/50", "pd-dahl@50/50/10", "pd-dahl+dob@a/b/c"):
        with pytest.raises(ValueError, match="NAME\\+dob@K_O/K_F/P"):
            baseline_entries([bad])
