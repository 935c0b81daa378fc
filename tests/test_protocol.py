"""The training protocol: model selection on the validation set (randomized rigs with fixed
seeds, held-out family references) whose seeds are disjoint from the training rows' and
from `dahl-gym evaluate`'s test samples; report scenarios (test rigs) recorded but never
used for the choice; the +dob level on the validation rows."""

from __future__ import annotations

import json

import numpy as np
import pytest
from tiny_runs import tiny_hp  # tests/tiny_runs.py

pytest.importorskip("stable_baselines3")
torch = pytest.importorskip("torch")

from agents.evaluation import EVAL_SEED_BASE  # noqa: E402
from agents.training import (  # noqa: E402
    EVAL_REFERENCE,
    EVAL_SEED,
    REPORT_SEED,
    VALIDATION_SCENARIO,
    Trainer,
    make_venv,
)
from baselines import make_controller  # noqa: E402
from dahl_gym.envs._scenario import _SEED_BOUND  # noqa: E402
from dahl_gym.runner import run_trial  # noqa: E402

torch.set_num_threads(1)

TINY = tiny_hp(eval_freq=100, eval_episodes=2, checkpoint_freq=1000)


def _train(out, report=None, seed=0, steps=300):
    return Trainer(out=out, algo="sac", steps=steps, seed=seed, hp=TINY, report_scenarios=report, progress=False,
                   quiet=True).run()  # fmt: skip


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("protocol")
    return {"plain": _train(root / "plain"), "report": _train(root / "report", report=["lab"])}


def test_validation_is_the_default_and_its_seeds_are_disjoint_from_training_and_test():
    assert VALIDATION_SCENARIO == "randomized" and EVAL_REFERENCE == "family-heldout"
    assert Trainer(out="unused", hp=TINY).eval_scenario == "randomized"
    assert REPORT_SEED == EVAL_SEED_BASE
    # An env row seeded r draws its episodes' rig seeds from default_rng(r); the validation
    # rows are r = EVAL_SEED + i, first episode only. Training rows: r = seed + i (SB3).
    rows = 64
    validation = {
        int(np.random.default_rng(EVAL_SEED + i).integers(_SEED_BOUND)) for i in range(rows)
    }
    venv = make_venv("pd-dahl", "randomized", EVAL_REFERENCE, 4, {"duration": 1.0})
    venv.seed(EVAL_SEED)
    venv.reset()
    assert (
        set(int(s) for s in venv.core.episode_seeds) <= validation
    )  # what the eval rows really draw
    training = set()
    for seed in range(10):  # training seeds 0..9, up to 32 rows, the first 300 episodes of each row
        for i in range(32):
            assert seed + i < EVAL_SEED  # the rows' generators differ from the validation rows'
            training.update(
                int(v) for v in np.random.default_rng(seed + i).integers(_SEED_BOUND, size=300)
            )
    test = set(
        range(EVAL_SEED_BASE, EVAL_SEED_BASE + 1000)
    )  # evaluate: default_rng(EVAL_SEED_BASE + i) as the rig's generator
    assert not validation & training and not validation & test and not training & test
    assert not set(range(EVAL_SEED, EVAL_SEED + rows)) & test


def test_report_scenarios_never_change_the_model_choice(runs):
    plain, report = runs["plain"], runs["report"]
    ep = json.loads((plain.run_dir / "evaluations.json").read_text())
    er = json.loads((report.run_dir / "evaluations.json").read_text())
    assert [e["l2t"] for e in ep] == [e["l2t"] for e in er] and len(ep) >= 4
    assert plain.best_l2t == report.best_l2t
    assert all("report" not in e for e in ep) and all(set(e["report"]) == {"lab"} for e in er)
    from stable_baselines3 import SAC

    pa = SAC.load(plain.run_dir / "best_model.zip", device="cpu").policy.state_dict()
    pr = SAC.load(report.run_dir / "best_model.zip", device="cpu").policy.state_dict()
    for k in pa:
        np.testing.assert_array_equal(pa[k].numpy(), pr[k].numpy())
    config = json.loads((report.run_dir / "config.json").read_text())
    assert config["report_scenarios"] == ["lab"] and config["eval_scenario"] == "randomized"
    assert (
        er[-1]["overhead_s"] > 0 and ep[-1]["overhead_s"] > 0
    )  # the +dob levels (both), the reports (one)


def test_levels_are_the_classical_references_on_the_same_rows(runs):
    er = json.loads((runs["report"].run_dir / "evaluations.json").read_text())
    first = er[0]
    assert first["steps"] == 0 and first["dob"] == "pd-dahl+dob"
    # The fresh policy is pd-dahl; report: the whole paper trajectory on lab, as `dahl-gym evaluate`.
    assert first["report"]["lab"] == run_trial(make_controller("pd-dahl"), "lab").l2t()[0]
    assert first["report_dob"]["lab"] == run_trial(make_controller("pd-dahl+dob"), "lab").l2t()[0]
    # +dob on the validation rows: run_trial of pd-dahl+dob on each row's rig and reference.
    venv = make_venv("pd-dahl", "randomized", EVAL_REFERENCE, 2, {"duration": 1.0})
    venv.seed(EVAL_SEED)
    venv.reset()
    core = venv.core
    for i in range(2):
        trial = run_trial(make_controller("pd-dahl+dob"), "randomized", duration=1.0,
                          seed=np.random.default_rng(int(core.episode_seeds[i])), reference=(core.ref_w[i], core.ref_wdot[i]))  # fmt: skip
        base = run_trial(make_controller("pd-dahl"), "randomized", duration=1.0,
                         seed=np.random.default_rng(int(core.episode_seeds[i])), reference=(core.ref_w[i], core.ref_wdot[i]))  # fmt: skip
        assert first["dob_l2t_rows"][i] == pytest.approx(trial.l2t()[0], rel=1e-12)
        assert first["l2t_rows"][i] == pytest.approx(base.l2t()[0], rel=1e-12)
    assert first["dob_l2t"] < first["l2t"]  # randomized rigs: the observer helps
    summary = json.loads((runs["report"].run_dir / "summary.json").read_text())
    assert summary["dob_validation_l2t"] == first["dob_l2t"] and set(summary["report_last"]) == {
        "lab"
    }


def test_a_bad_report_scenario_is_a_clear_error():
    from dahl_gym.params import ParameterError

    with pytest.raises(ParameterError, match="unknown scenario 'labb'"):
        Trainer(out="unused", hp=TINY, report_scenarios="lab,labb")
