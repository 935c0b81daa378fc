import json
import subprocess
import sys

import numpy as np
import pytest

from dahl_gym_cli import main


def test_help_lists_commands(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "reproduce" in out and "simulate" in out


def test_reproduce_writes_results_and_figures(tmp_path, capsys):
    assert main(["reproduce", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "| id-dahl |" in out and "paper peak" in out
    results = json.loads((tmp_path / "results.json").read_text())
    assert results["scenario"] == "paper"
    assert set(results["controllers"]) == {"id-static", "id-dahl", "pd-static", "pd-dahl"}
    for entry in results["controllers"].values():
        assert entry["l2t"] > 0 and len(entry["peak_deg_s"]) == 2
    for name in (
        "fig1_torque_ramp",
        "fig5_desired_velocity",
        "fig6_id_static",
        "fig9_pd_dahl",
        "fig10_l2t",
    ):
        assert (tmp_path / f"{name}.png").stat().st_size > 1000
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def _write(path, text):
    path.write_text(text)
    return path


def test_simulate_roundtrip_matches_plant(tmp_path):
    from dahl_gym.plant import ArmPlant

    t = np.arange(50) * 1e-3
    tau = np.column_stack([2.0 * np.sin(t * 20), 0.5 * np.ones_like(t)])
    src = _write(
        tmp_path / "in.csv",
        "t,tau1,tau2\n" + "\n".join(f"{a},{b},{c}" for a, b, c in zip(t, *tau.T)),
    )
    out = tmp_path / "out.csv"
    assert main(["simulate", "--torque", str(src), "--out", str(out), "--q0", "0.1,-0.2"]) == 0
    lines = out.read_text().splitlines()
    assert lines[0] == "t,q1,q2,dq1,dq2,z1,z2"
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert data.shape == (50, 7)
    plant = ArmPlant()
    plant.reset(q=[0.1, -0.2])
    q, qdot, z = plant.rollout(tau)
    np.testing.assert_allclose(data[:, 1:3], q[:, 0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(data[:, 5:7], z[:, 0], rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize(
    "content, message",
    [
        ("", "empty"),
        ("t,tau1\n0,1\n", "missing column"),
        ("t,tau1,tau2\n", "no data rows"),
        ("t,tau1,tau2\n0,1,nan\n0.001,1,1\n", "NaN"),
        ("t,tau1,tau2\n0,1,x\n", "non-numeric"),
        ("t,tau1,tau2\n0,1,1\n0.001,1,1\n0.003,1,1\n", "uniform"),
    ],
)
def test_simulate_bad_input_exit_2_no_output(tmp_path, capsys, content, message):
    src = _write(tmp_path / "in.csv", content)
    out = tmp_path / "out.csv"
    assert main(["simulate", "--torque", str(src), "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_console_script_exit_code(tmp_path):
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "dahl_gym_cli",
            "simulate",
            "--torque",
            str(tmp_path / "nope.csv"),
            "--out",
            str(tmp_path / "o.csv"),
        ],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2
    assert "no such file" in result.stderr


def test_import_dahl_gym_does_not_import_torch_or_sb3():
    code = "import sys, dahl_gym, baselines; assert 'torch' not in sys.modules and 'stable_baselines3' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_reproduce_figures_name_the_scenario_and_share_the_controller_colours(
    tmp_path, monkeypatch
):
    """reproduce's Fig. 10 said "paper Fig. 10" for the lab run too."""
    from dahl_gym import figures

    seen = {}
    bar, err = figures.l2t_bar_figure, figures.velocity_error_figure

    def spy_bar(names, values, path, errors=None, title="", colors=None):
        seen["bar"] = title
        return bar(names, values, path, errors, title, colors)

    def spy_err(t, e, title, path, color=None):
        seen.setdefault("colors", {})[title] = color
        return err(t, e, title, path, color)

    monkeypatch.setattr(figures, "l2t_bar_figure", spy_bar)
    monkeypatch.setattr(figures, "velocity_error_figure", spy_err)
    assert main(["reproduce", "--scenario", "lab", "--out", str(tmp_path)]) == 0
    assert "on lab" in seen["bar"] and "as paper Fig. 10" in seen["bar"]
    assert seen["colors"]["Velocity error, pd-dahl on lab"] == figures.CONTROLLER_COLORS["pd-dahl"]
    assert (tmp_path / "fig10_l2t.png").stat().st_size > 1000


# --- what a newcomer hit (issue 34) ---------------------------------------------------------------
def _subparser(name: str):
    from dahl_gym_cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    return sub.choices[name]


def _help_of(command: str, dest: str) -> str:
    return next(a.help for a in _subparser(command)._actions if a.dest == dest)


def test_shipped_rigs_resolve_by_name_in_every_command(tmp_path, monkeypatch, capsys):
    """rig-a ... ship as files beside lab; get_scenario resolves them by name, so reproduce,
    run, evaluate, identify, serve and train take `--scenario rig-a`, and the --scenario
    helps of reproduce and serve list the same names."""
    from dahl_gym.hardware.drivers import load_driver
    from dahl_gym.scenarios import SCENARIO_DATA, get_scenario, load_scenario, scenario_names

    rigs = sorted(p.stem for p in SCENARIO_DATA.glob("rig-*.yaml"))
    assert rigs and set(rigs) <= set(scenario_names())
    for name in rigs:
        assert get_scenario(name) == load_scenario(SCENARIO_DATA / f"{name}.yaml")
    for command in ("reproduce", "serve"):
        text = " ".join(_help_of(command, "scenario").split())
        assert all(name in text for name in scenario_names()), (command, text)
    import baselines.compare

    seen = []

    def compared(
        scenario, **kwargs
    ):  # the trials themselves: test_reproduce_writes_results_and_figures
        seen.append(scenario.name)
        raise ValueError("enough: the scenario resolved")

    monkeypatch.setattr(baselines.compare, "compare_baselines", compared)
    assert main(
        ["reproduce", "--scenario", "rig-a", "--out", str(tmp_path / "rep")]
    ) == 2 and seen == ["rig-a"]
    assert main(["run", "--scenario", "rig-b", "--controller", "pd-dahl", "--duration", "0.2"]) == 0
    assert "Scenario: rig-b" in capsys.readouterr().out
    assert (
        main(
            [
                "evaluate",
                "--scenarios",
                "rig-c",
                "--seeds",
                "1",
                "--baselines",
                "pd-dahl",
                "--out",
                str(tmp_path / "ev"),
            ]
        )
        == 0
    )
    assert "rig-c" in json.loads((tmp_path / "ev" / "evaluation.json").read_text())["scenarios"]
    assert load_driver("emulator", scenario="rig-d").scenario.name == "rig-d"  # what serve runs
    import dahl_gym.identification.report as report

    monkeypatch.setattr(report, "identify", lambda arm, **kw: seen.append(arm.scenario.name))
    assert (
        main(["identify", "--scenario", "rig-e", "--out", str(tmp_path / "id"), "--no-progress"])
        == 0
    )
    assert seen == ["rig-a", "rig-e"]
    pytest.importorskip("stable_baselines3")
    from agents.training import Trainer

    Trainer(
        out=tmp_path / "tr",
        scenario="rig-f:2,rig-g:2",
        eval_scenario="rig-a",
        steps=10,
        progress=False,
        quiet=True,
    )
    assert not (tmp_path / "tr").exists()


def test_reproduce_with_a_model_and_no_out_writes_a_fresh_folder_and_says_which(
    tmp_path, monkeypatch, capsys
):
    from pathlib import Path

    model = Path(__file__).parents[1] / "agents" / "sweeps" / "lab-identified-model.yaml"
    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs" / "reproduce").mkdir(parents=True)
    (tmp_path / "runs" / "reproduce" / "results.json").write_text("the paper model's\n")
    (
        tmp_path / "runs" / "reproduce-lab-identified-model"
    ).mkdir()  # an earlier --model run: kept too
    assert main(["reproduce", "--model", str(model)]) == 0
    out = capsys.readouterr().out
    assert "writing to runs/reproduce-lab-identified-model-2/" in out
    assert (tmp_path / "runs" / "reproduce" / "results.json").read_text() == "the paper model's\n"
    assert not list((tmp_path / "runs" / "reproduce-lab-identified-model").iterdir())
    assert (
        json.loads(
            (tmp_path / "runs" / "reproduce-lab-identified-model-2" / "results.json").read_text()
        )["scenario"]
        == "paper"
    )


@pytest.mark.parametrize("argv, message", [
    (["--hp", "learning_rat=1e-3"], "unknown hyperparameter 'learning_rat' (did you mean 'learning_rate'?)"),
    (["--scenario", "nowhere"], "scenario: unknown scenario 'nowhere'"),
    (["--scenario", "lab:x"], "scenario: unknown scenario 'lab:x'"),
    (["--scenario", "lab:2,nowhere:2"], "scenario: unknown scenario 'nowhere'"),
    (["--eval-scenario", "nowhere"], "eval_scenario: unknown scenario 'nowhere'"),
])  # fmt: skip
def test_train_refuses_unknown_keys_and_scenarios_by_name_before_writing_anything(
    tmp_path, capsys, argv, message
):
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "run"
    code = main(["train", "--steps", "10", "--no-progress", "--out", str(out), *argv])
    assert not out.exists()  # no empty --out left behind
    assert code == 2 and message in capsys.readouterr().err


def test_run_takes_the_dob_baselines_as_evaluate_does(capsys):
    assert main(["run", "--controller", "pd-dahl+dob", "--duration", "0.2"]) == 0
    assert "| pd-dahl+dob |" in capsys.readouterr().out
    assert main(["run", "--controller", "pd-dahl+bob", "--duration", "0.2"]) == 2
    assert "pd-dahl+bob" in capsys.readouterr().err


def test_help_texts_say_what_happens(capsys):
    """curves --help prints its percent sign once; check --help names the exit codes check returns."""
    for argv in (["curves", "--help"], ["check", "--help"]):
        with pytest.raises(SystemExit):
            main(argv)
    out = " ".join(capsys.readouterr().out.split())
    assert "-70 % on the report scenarios" in out and "%%" not in out
    assert (
        "exit code 0 when every check passed, 1 if any check fails" in out
        and "2 on bad input (an unknown id" in out
    )
    assert main(["check", "NoSuchEnv-v0"]) == 2 and main(["check", "--only", "vibes"]) == 2


def test_no_help_text_prints_a_doubled_percent_sign(capsys):
    """argparse %-expands help strings but not descriptions: a "%%" in a description prints as is."""
    from dahl_gym_cli import build_parser

    commands = next(a for a in build_parser()._actions if a.choices).choices
    for name in commands:
        with pytest.raises(SystemExit):
            main([name, "--help"])
        assert "%%" not in capsys.readouterr().out, name
