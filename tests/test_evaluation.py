"""Batched evaluation: all seeds of an entry as one trial, each row exactly its own trial."""

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("scipy")

from agents.evaluation import EVAL_SEED_BASE, Entry, baseline_entries, score, score_entry  # noqa: E402
from agents.policy_io import NumpyPolicy  # noqa: E402
from dahl_gym.scenarios import get_scenario  # noqa: E402


def _policy(seed: int) -> NumpyPolicy:
    rng = np.random.default_rng(seed)
    meta = {"algo": "sac", "baseline": "pd-dahl", "baseline_gains": {}, "action_period": 10, "residual_scale": 0.2,
            "torque_limit": [15.0, 4.0], "observe_disturbance": True, "residual_gate": 0.05}  # fmt: skip
    w = [
        rng.normal(size=(8, 18)).astype(np.float32) / 4,
        rng.normal(size=(2, 8)).astype(np.float32),
    ]
    return NumpyPolicy(
        w, [np.zeros(8, np.float32), np.zeros(2, np.float32)], "relu", "tanh", metadata=meta
    )


@pytest.mark.parametrize("scenario", ["randomized", "lab"])
def test_batched_samples_equal_one_trial_per_seed(scenario):
    entries = baseline_entries(["pd-static", "pd-dahl+dob"]) + [
        Entry("pd-dahl + sac", "pd-dahl", [_policy(1), _policy(2)])
    ]
    sc = get_scenario(scenario)
    for entry in entries:
        batched = score_entry(entry, sc, 3)
        alone = [score(entry.controller(i), sc, EVAL_SEED_BASE + i) for i in range(3)]
        for b, a in zip(batched, alone):
            assert (
                b["l2t"] == a["l2t"]
                and b["peak_deg_s"] == a["peak_deg_s"]
                and b["rms_torque"] == a["rms_torque"]
            )
            assert (
                b["torque_step_rms"] == a["torque_step_rms"]
                and b["torque_hf_share"] == a["torque_hf_share"]
            )
            np.testing.assert_array_equal(b["velocity_error"], a["velocity_error"])
    if scenario == "randomized":  # the rows are different rigs
        assert len({s["l2t"] for s in score_entry(entries[0], sc, 3)}) == 3


def test_runs_with_different_metadata_fall_back_to_one_trial_each():
    other = _policy(3)
    other.metadata = {**other.metadata, "residual_gate": 0.0}
    entry = Entry("pd-dahl + sac", "pd-dahl", [_policy(1), other])
    assert entry.batch_controller(2) is None
    samples = score_entry(entry, get_scenario("lab"), 2)
    assert [s["l2t"] for s in samples] == [
        score(entry.controller(i), get_scenario("lab"), EVAL_SEED_BASE + i)["l2t"] for i in range(2)
    ]


def test_evaluate_on_an_arm_equals_the_simulated_scenario():
    """evaluate takes an Arm (here the simulated rig built by open_arm; a UDP link the same
    way): one trial per seed on it, the scenario's numbers exactly."""
    from agents.evaluation import evaluate
    from dahl_gym import open_arm

    entries = baseline_entries(["pd-dahl", "pd-dahl+dob"])
    arm = open_arm("lab")
    result = evaluate(entries, ["lab", arm], seeds=2, keep_histories=False)
    on_arm, on_lab = result["scenarios"][arm.name], result["scenarios"]["lab"]
    for label in ("pd-dahl", "pd-dahl+dob"):
        assert on_arm[label]["l2t"] == on_lab[label]["l2t"]


# --- torque smoothness, scenario names, figures, bad policy files ---------------------------------
def test_torque_smoothness_per_joint():
    from agents.evaluation import torque_smoothness

    t = np.arange(1000) * 1e-3
    torque = np.column_stack([np.full_like(t, 2.0), 0.5 * np.sin(2 * np.pi * 100 * t)])
    step, hf = torque_smoothness(torque, 1e-3)
    assert step[0] == 0.0 and hf[0] == 0.0  # constant: no change, no power
    assert step[1] == pytest.approx(
        0.5 * np.sqrt(2) * np.sin(np.pi * 100e-3), rel=1e-3
    )  # RMS of 2 sin(pi f dt) * A cos
    assert hf[1] == pytest.approx(1.0)  # all of a 100 Hz tone is above 50 Hz
    slow = np.column_stack([np.sin(2 * np.pi * 5 * t), t])
    assert max(torque_smoothness(slow, 1e-3)[1]) < 0.01


def test_evaluate_cli_with_a_scenario_file_names_outputs_by_the_scenario_name(tmp_path, capsys):
    """`--scenarios lab,/path/to/my_rig.yaml` wrote fig10_l2t_/path/to/my_rig.yaml.png (a crash)."""
    import json
    import shutil
    from pathlib import Path

    import dahl_gym
    from dahl_gym_cli import main

    rig = tmp_path / "rigs" / "my_rig.yaml"
    rig.parent.mkdir()
    shutil.copy(Path(dahl_gym.__file__).parent / "data" / "scenarios" / "rig-a.yaml", rig)
    text = rig.read_text().replace("name: rig-a", "name: my_rig")
    rig.write_text(text)
    out = tmp_path / "ev"
    assert (
        main(
            [
                "evaluate",
                "--scenarios",
                f"lab,{rig}",
                "--seeds",
                "1",
                "--baselines",
                "pd-dahl,pd-dahl+dob",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    table = capsys.readouterr().out
    assert "Scenario: my_rig" in table and "dtau1 RMS (Nm/sample)" in table
    result = json.loads((out / "evaluation.json").read_text())
    assert list(result["scenarios"]) == ["lab", "my_rig"]
    row = result["scenarios"]["my_rig"]["pd-dahl+dob"]
    assert len(row["torque_step_rms_mean"]) == 2 and all(v > 0 for v in row["torque_step_rms_mean"])
    assert all(0 <= v <= 1 for v in row["torque_hf_share_mean"])
    for name in (
        "fig10_l2t_lab",
        "fig10_l2t_my_rig",
        "errors_lab",
        "errors_my_rig",
        "reversals_lab",
        "reversals_my_rig",
    ):
        assert (out / f"{name}.png").stat().st_size > 1000


def test_reversal_windows_are_the_worst_zero_crossings_of_w_d():
    from agents.evaluation import reversal_windows
    from dahl_gym.trajectory import desired_velocity

    t = np.arange(10001) * 1e-3
    w2 = desired_velocity(t)[:, 1]
    crossings = t[np.flatnonzero(np.sign(w2[1:]) * np.sign(w2[:-1]) < 0) + 1]
    assert len(crossings) >= 4
    err = np.zeros((t.size, 2))
    for tc, size in zip(
        crossings[:4], (0.01, 0.05, 0.03, 0.08)
    ):  # a spike at each of the first four reversals
        err[np.argmin(np.abs(t - tc)), 1] = size
    windows = reversal_windows(t, err, count=3)
    assert [round(0.5 * (lo + hi), 3) for lo, hi in windows] == [
        round(c, 3) for c in crossings[1:4]
    ]
    assert all(abs(hi - lo - 0.3) < 1e-9 for lo, hi in windows)


def test_scenario_names_stay_unique():
    from agents.evaluation import evaluate

    result = evaluate(
        baseline_entries(["pd-dahl"]), ["paper", "paper"], seeds=1, keep_histories=False
    )
    assert list(result["scenarios"]) == ["paper", "paper#2"]


def _not_a_policy(path: Path, kind: str) -> None:
    if kind == "readme":
        path.write_text("# not a policy\n")
    elif kind == "no-metadata":
        np.savez(path, x=np.arange(3))
    else:  # a pickled object where the metadata string belongs
        np.savez(path, metadata=np.array([{"format": "x"}], dtype=object))


@pytest.mark.parametrize(
    "kind, says, never_says",
    [
        ("readme", ("not a policy export", "dahl-gym export", "run folder"), "pickle"),
        ("no-metadata", ("no 'metadata'",), None),
        ("pickled", ("never loads",), "allow_pickle"),
    ],
)
def test_evaluate_cli_says_a_file_is_not_a_policy(tmp_path, capsys, kind, says, never_says):
    """Exit 2 with a message naming the problem, nothing written, and nothing unpickled."""
    from dahl_gym_cli import main

    path = tmp_path / ("README.md" if kind == "readme" else "p.npz")
    _not_a_policy(path, kind)
    out = tmp_path / "ev"
    assert (
        main(["evaluate", str(path), "--scenarios", "paper", "--seeds", "1", "--out", str(out)])
        == 2
    )
    err = capsys.readouterr().err
    assert all(s in err for s in says), err
    assert never_says is None or never_says not in err.lower()
    assert not out.exists()


def test_one_colour_per_controller_and_honest_labels():
    from agents.evaluation import spread_label
    from dahl_gym.figures import CONTROLLER_COLORS, _pyplot, bars, controller_colors

    a = controller_colors(["pd-dahl", "pd-dahl+dob", "pd-dahl + sac"])
    b = controller_colors(["pd-dahl + sac", "id-static", "pd-dahl+dob"])
    assert a["pd-dahl+dob"] == b["pd-dahl+dob"] == CONTROLLER_COLORS["pd-dahl+dob"]
    assert (
        a["pd-dahl + sac"] == b["pd-dahl + sac"]
        and a["pd-dahl + sac"] not in CONTROLLER_COLORS.values()
    )
    assert len(set(controller_colors(["pd-dahl + sac", "pd-dahl + td3"]).values())) == 2
    assert (
        spread_label(5, [0.0, 0.0]) == "5 seeds, all equal: no spread (deterministic), no interval"
    )
    assert spread_label(1, [0.0]) == "1 seed, no interval"
    assert spread_label(5, [0.01, 0.0]).startswith("mean ± 95 % CI over 5 seeds; bars without one")
    plt = _pyplot()
    fig, ax = plt.subplots()
    try:
        assert bars(ax, ["id-static", "pd-dahl+dob"], [2.6, 0.043], colors=a)  # 60x: a log axis
        assert ax.get_yscale() == "log" and [t.get_text() for t in ax.texts] == ["2.600", "0.04300"]
        ax.clear()
        assert not bars(ax, ["pd-dahl", "pd-dahl+dob"], [0.11, 0.043])
    finally:
        plt.close(fig)


def _in(inner, outer, slack=0.5) -> bool:
    return (inner.x0 >= outer.x0 - slack and inner.x1 <= outer.x1 + slack
            and inner.y0 >= outer.y0 - slack and inner.y1 <= outer.y1 + slack)  # fmt: skip


def test_bar_figures_show_every_bar_label_and_title_and_no_cap_without_spread(
    tmp_path, monkeypatch
):
    """As on `randomized`: a bar whose 95 % interval reaches above every mean stays inside
    the axis with its label; bars without spread (lab's identical seeds, whose std rounds to
    ~1e-17) get no error-bar cap; a long title wraps inside the figure."""
    from matplotlib.container import ErrorbarContainer

    from agents.evaluation import mean_ci, write_figures

    assert (
        np.std([0.2384512924455229] * 5, ddof=1) > 0
    )  # lab's five equal seeds: the std rounds to 3e-17
    assert mean_ci([0.2384512924455229] * 5)[1] == 0.0  # exactly no spread, so no cap
    means, cis = [0.2062, 0.1692, 0.1572, 0.1596], [0.0837, 0.0737, 0.0, 0.0817]
    labels = ["id-static", "id-dahl", "pd-static", "pd-dahl"]
    result = {"seeds": 5, "scenarios": {"randomized-with-a-long-name": {k: {"l2t_mean": m, "l2t_ci95": c}
                                                                      for k, m, c in zip(labels, means, cis)}}}  # fmt: skip
    import matplotlib.pyplot as plt

    figures = []
    monkeypatch.setattr(plt, "close", figures.append)  # keep the figure to measure it
    (path,) = write_figures(result, tmp_path)
    assert path.stat().st_size > 1000
    fig = figures[0]
    ax = fig.axes[0]
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    top = ax.get_ylim()[1]
    assert top > max(m + c for m, c in zip(means, cis))  # every interval inside the axis
    assert [t.get_text() for t in ax.texts] == [f"{m:#.4g}" for m in means]
    for text in ax.texts:  # every value readable inside the axis
        assert _in(text.get_window_extent(renderer), ax.get_window_extent(renderer)), (
            text.get_text()
        )
    assert _in(ax.title.get_window_extent(renderer), fig.bbox), ax.title.get_text()
    (container,) = [c for c in ax.containers if isinstance(c, ErrorbarContainer)]
    assert len(container.lines[2][0].get_segments()) == 3  # pd-static has no spread: no bar, no cap


def test_one_seed_is_printed_without_an_interval_and_counts_in_the_singular():
    from agents.curves import _minutes_text
    from agents.evaluation import evaluate, format_table
    from dahl_gym.text import plural

    entries = baseline_entries(["pd-dahl", "pd-dahl+dob"])
    one = format_table(evaluate(entries, ["paper"], seeds=1, keep_histories=False))
    assert "1 seed, no interval" in one and "±" not in one and "seeds" not in one
    two = format_table(evaluate(entries, ["paper"], seeds=2, keep_histories=False))
    assert "2 seeds, mean ± 95 % CI" in two and "± 0.00000" in two  # paper: no spread, said as such
    assert [plural(n, "seed") for n in (0, 1, 2)] == ["0 seeds", "1 seed", "2 seeds"]
    assert _minutes_text([None]) == "not reached (0/1 seed)" and _minutes_text(
        [2.0, None]
    ).endswith("1/2 seeds")
