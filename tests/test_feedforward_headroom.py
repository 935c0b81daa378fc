"""The feed-forward headroom study (benchmarks/feedforward_headroom.py) measures what it says."""

import numpy as np
import pytest

from baselines import make_controller
from baselines.feedforward import NUM_FEATURES
from benchmarks.classical_headroom import trial, validation_rows
from benchmarks.feedforward_headroom import WithFeedForward, fit_weights, learn_feedforward
from dahl_gym.defaults import VALIDATION_SEED


def _row(duration=1.0):
    return validation_rows("randomized", 1, duration, VALIDATION_SEED)[0]


def test_a_zero_feed_forward_is_the_tuned_dob_bit_for_bit():
    row = _row()
    base = trial(make_controller("pd-dahl+dob"), "randomized", row, 1.0)
    zero = trial(WithFeedForward(table=np.zeros((1000, 2))), "randomized", row, 1.0)
    np.testing.assert_array_equal(base.torque, zero.torque)


def test_iterative_learning_lowers_the_error_on_its_own_reference():
    _, rows, levels, kept, _ = learn_feedforward("randomized", _row(), 1.0, iterations=2)
    assert levels.shape == (3,) and rows.shape == (1000, NUM_FEATURES)
    assert kept > 0 and levels[kept] < 0.9 * levels[0]  # the +dob's own level is levels[0]


def test_the_ridge_fit_recovers_weights_that_made_the_table():
    rng = np.random.default_rng(0)
    x = np.column_stack([np.ones(3000), rng.normal(size=(3000, 35))])
    w = rng.normal(size=(36, 2))
    got = fit_weights([x @ w], [x], ridge=1e-9, skip=0)
    np.testing.assert_allclose(got, w, atol=1e-6)


def test_weight_ilc_lowers_the_mean_measured_error_of_its_references_and_keeps_the_best():
    """The alternative the study measures: ILC of the 54 weights on two references at once."""
    from benchmarks.feedforward_headroom import KV, weight_ilc

    rows = validation_rows("randomized", 2, 1.0, VALIDATION_SEED + 500)
    seed = _row()[0]

    def run(ctrl, reference):
        return trial(ctrl, "randomized", (seed, *reference), 1.0)

    got = weight_ilc(run, lambda w: WithFeedForward(weights=w), [(r[1], r[2]) for r in rows], 2, KV)
    means = got["levels"].mean(axis=1)
    assert got["levels"].shape == (3, 2) and got["weights"].shape == (NUM_FEATURES, 2)
    assert got["best"] > 0 and means[got["best"]] == means.min() < 0.95 * means[0]


@pytest.mark.slow  # ~15 s: the stage's rounds and four scored trials
def test_the_feedforward_validation_runs_the_stage_on_a_fixed_row_and_scores_unseen_references(
    tmp_path, capsys
):
    """benchmarks.feedforward_validation on a tune-like folder (lab's identified model, rigs
    around it): every reset of a row's rig draws the same rig, and the printed table has a
    row per validation row with a ratio per family."""
    import json
    import shutil

    from benchmarks.feedforward_validation import fixed_rig, main

    shutil.copy("agents/sweeps/lab-identified-model.yaml", tmp_path / "model.yaml")
    (tmp_path / "scenario.yaml").write_text(
        "name: around\nbase: lab\nbase_model: model.yaml\nrandomize:\n  mismatch:\n    coulomb: [-0.2, 0.2]\n"
    )
    choice = {"controller": "pd-dahl+dob", "options": {"observer_bandwidth": 140.0, "filter_bandwidth": 140.0,
                                                       "action_period": 2}}  # fmt: skip
    (tmp_path / "summary.json").write_text(
        json.dumps({"stages": {"classical": {"choice": choice}}})
    )
    rig = fixed_rig(str(tmp_path / "scenario.yaml"), 7001)
    rig.reset(seed=1)
    first = {k: np.array(v) for k, v in rig.values.items()}
    rig.reset(seed=2)
    assert all(np.array_equal(first[k], rig.values[k]) for k in first)  # the same row's draw
    assert first["mismatch.coulomb"].any()  # a draw, not the base
    assert (
        main(
            [str(tmp_path), "--rows", "0", "--references", "2", "--iterations", "1", "--test", "1"]
        )
        == 0
    )
    out = capsys.readouterr().out
    row = [line for line in out.splitlines() if line.startswith("| 0 |")]
    assert len(row) == 1 and len(row[0].split("|")) == 9, out  # row, kept, H, ridge, three families
    with pytest.raises(SystemExit):
        main([str(tmp_path / "missing")])
    (tmp_path / "summary.json").unlink()  # a run stopped before its classical stage
    (tmp_path / "tune.json").write_text(json.dumps({"stages": {"identify": {}}}))
    with pytest.raises(SystemExit):
        main([str(tmp_path)])
    assert "classical stage has not run" in capsys.readouterr().err
