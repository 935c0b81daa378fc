"""Batched evaluation: all seeds of an entry as one trial, each row exactly its own trial."""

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
    w = [rng.normal(size=(8, 18)).astype(np.float32) / 4, rng.normal(size=(2, 8)).astype(np.float32)]
    return NumpyPolicy(w, [np.zeros(8, np.float32), np.zeros(2, np.float32)], "relu", "tanh", metadata=meta)


@pytest.mark.parametrize("scenario", ["randomized", "lab"])
def test_batched_samples_equal_one_trial_per_seed(scenario):
    entries = baseline_entries(["pd-static", "pd-dahl+dob"]) + [Entry("pd-dahl + sac", "pd-dahl", [_policy(1), _policy(2)])]
    sc = get_scenario(scenario)
    for entry in entries:
        batched = score_entry(entry, sc, 3)
        alone = [score(entry.controller(i), sc, EVAL_SEED_BASE + i) for i in range(3)]
        for b, a in zip(batched, alone):
            assert b["l2t"] == a["l2t"] and b["peak_deg_s"] == a["peak_deg_s"] and b["rms_torque"] == a["rms_torque"]
            np.testing.assert_array_equal(b["velocity_error"], a["velocity_error"])
    if scenario == "randomized":  # the rows are different rigs
        assert len({s["l2t"] for s in score_entry(entries[0], sc, 3)}) == 3


def test_runs_with_different_metadata_fall_back_to_one_trial_each():
    other = _policy(3)
    other.metadata = {**other.metadata, "residual_gate": 0.0}
    entry = Entry("pd-dahl + sac", "pd-dahl", [_policy(1), other])
    assert entry.batch_controller(2) is None
    samples = score_entry(entry, get_scenario("lab"), 2)
    assert [s["l2t"] for s in samples] == [score(entry.controller(i), get_scenario("lab"), EVAL_SEED_BASE + i)["l2t"] for i in range(2)]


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
