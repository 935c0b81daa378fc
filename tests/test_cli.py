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
    for name in ("fig1_torque_ramp", "fig5_desired_velocity", "fig6_id_static", "fig9_pd_dahl", "fig10_l2t"):
        assert (tmp_path / f"{name}.png").stat().st_size > 1000
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def _write(path, text):
    path.write_text(text)
    return path


def test_simulate_roundtrip_matches_plant(tmp_path):
    from dahl_gym.plant import ArmPlant

    t = np.arange(50) * 1e-3
    tau = np.column_stack([2.0 * np.sin(t * 20), 0.5 * np.ones_like(t)])
    src = _write(tmp_path / "in.csv", "t,tau1,tau2\n" + "\n".join(f"{a},{b},{c}" for a, b, c in zip(t, *tau.T)))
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
        [sys.executable, "-m", "dahl_gym_cli", "simulate", "--torque", str(tmp_path / "nope.csv"), "--out", str(tmp_path / "o.csv")],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2
    assert "no such file" in result.stderr


def test_import_dahl_gym_does_not_import_torch_or_sb3():
    code = "import sys, dahl_gym, baselines; assert 'torch' not in sys.modules and 'stable_baselines3' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_reproduce_figures_name_the_scenario_and_share_the_controller_colours(tmp_path, monkeypatch):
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
