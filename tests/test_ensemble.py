"""Ensembles of policies (the members' mean action) and `dahl-gym validate` (a policy's
L2_T on the validation set its runs chose on)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from agents import EnsemblePolicy, NumpyPolicy, PolicyFileError, ResidualController, load_policy
from dahl_gym.runner import run_trial

META = {"algo": "sac", "baseline": "pd-dahl", "baseline_gains": {}, "action_period": 10, "residual_scale": 0.2,
        "torque_limit": [15.0, 4.0], "observe_disturbance": True, "residual_gate": 0.0}  # fmt: skip


def _policy(seed: int, **meta) -> NumpyPolicy:
    """A random 18-input MLP (the observation with the disturbance estimate), output scaled so
    its residual is visible but inside the bound."""
    rng = np.random.default_rng(seed)
    weights = [rng.normal(size=(16, 18)) / 4, rng.normal(size=(2, 16)) / 2]
    biases = [rng.normal(size=16) / 4, rng.normal(size=2) / 4]
    return NumpyPolicy(
        weights,
        biases,
        "relu",
        "tanh",
        metadata={**META, "seed": seed, "run": f"runs/x-s{seed}", **meta},
    )


def test_ensemble_acts_with_the_members_mean_and_survives_its_file(tmp_path):
    members = [_policy(s) for s in range(3)]
    ens = EnsemblePolicy(members)
    obs = np.random.default_rng(9).normal(size=(5, 18)).astype(np.float32)
    expected = np.mean([m.act(obs).astype(np.float64) for m in members], axis=0)
    np.testing.assert_allclose(ens.act(obs), expected, rtol=0, atol=1e-7)
    assert ens.act(obs).shape == (5, 2) and np.all(np.abs(ens.act(obs)) <= 1)
    assert ens.metadata["algo"] == "sac x3" and ens.metadata["ensemble"] == 3
    assert [m["seed"] for m in ens.metadata["members"]] == [0, 1, 2]
    path = ens.save(tmp_path / "ens.npz")
    back = load_policy(path)
    assert isinstance(back, EnsemblePolicy) and len(back.members) == 3
    np.testing.assert_array_equal(back.act(obs), ens.act(obs))
    with np.load(path, allow_pickle=False) as data:  # plain arrays only, members under m<k>.
        assert {"metadata", "m0.metadata", "m0.w0", "m2.b1"} <= set(data.files)
    # a single policy's file is read as before
    members[0].save(tmp_path / "one.npz")
    assert isinstance(load_policy(tmp_path / "one.npz"), NumpyPolicy)


def test_ensemble_of_identical_members_is_that_policy_bit_for_bit():
    policy = _policy(4)
    alone = run_trial(ResidualController(policy), "paper", duration=1.0)
    twice = run_trial(
        ResidualController(EnsemblePolicy([policy, _policy(4)])), "paper", duration=1.0
    )
    assert np.any(
        alone.torque != run_trial(make_baseline(), "paper", duration=1.0).torque
    )  # the residual acts
    np.testing.assert_array_equal(twice.torque, alone.torque)
    np.testing.assert_array_equal(twice.velocity_error, alone.velocity_error)


def make_baseline():
    from baselines import make_controller

    return make_controller("pd-dahl")


def test_ensembles_refuse_members_that_would_not_run_as_one(tmp_path):
    with pytest.raises(PolicyFileError, match="at least 2"):
        EnsemblePolicy([_policy(0)])
    with pytest.raises(PolicyFileError, match="differ in action_period"):
        EnsemblePolicy([_policy(0), _policy(1, action_period=5)])
    with pytest.raises(PolicyFileError, match="differ in baseline"):
        EnsemblePolicy([_policy(0), _policy(1, baseline="pd-static")])
    with pytest.raises(PolicyFileError, match="cannot be a member"):
        EnsemblePolicy([EnsemblePolicy([_policy(0), _policy(1)]), _policy(2)])
    # a file that says 3 members and holds 2
    path = EnsemblePolicy([_policy(0), _policy(1)]).save(tmp_path / "ens.npz")
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    meta = json.loads(str(arrays["metadata"][()]))
    arrays["metadata"] = np.array(json.dumps(dict(meta, ensemble=3)))
    np.savez(tmp_path / "short.npz", **arrays)
    with pytest.raises(PolicyFileError, match="member 2 is missing"):
        load_policy(tmp_path / "short.npz")


# --- with real (tiny) runs: export, evaluate, validate, finetune's refusal --------------------------
@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    pytest.importorskip("stable_baselines3")
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from tiny_runs import tiny_hp

    from agents.training import Trainer

    base = tmp_path_factory.mktemp("ensemble")
    runs = []
    for seed in (1, 2):
        out = base / f"sac-s{seed}"
        Trainer(out=out, algo="sac", steps=300, seed=seed, hp=tiny_hp(eval_freq=100, eval_episodes=2), progress=False,
                quiet=True).run()  # fmt: skip
        runs.append(out)
    return runs


def test_validate_scores_a_run_as_its_training_did(two_runs, tmp_path, capsys):
    from agents.validation import load_entry, validate
    from dahl_gym_cli import main

    for run in two_runs:
        evals = json.loads((run / "evaluations.json").read_text())
        best = min(evals, key=lambda e: e["l2t"])
        result = validate(load_entry(str(run)))
        assert result["setup"]["rows"] == 2 and result["setup"]["scenario"] == "randomized"
        np.testing.assert_allclose(result["l2t_rows"], best["l2t_rows"], rtol=1e-6)
        np.testing.assert_allclose(
            result["baseline_rows"], evals[0]["l2t_rows"], rtol=1e-12
        )  # the fresh policy = baseline
    out = tmp_path / "v.json"
    assert (
        main(
            [
                "validate",
                str(two_runs[0]),
                "--ensemble",
                ",".join(map(str, two_runs)),
                "--out",
                str(out),
            ]
        )
        == 0
    )
    table = capsys.readouterr().out
    assert "| pd-dahl (zero residual) |" in table and "| ensemble of 2 (sac x2) |" in table
    rows = json.loads(out.read_text())
    assert [r["policy"] for r in rows] == [str(two_runs[0]), "ensemble of 2 (sac x2)"]
    assert main(["validate"]) == 2 and "nothing to validate" in capsys.readouterr().err


def test_export_of_several_runs_is_an_ensemble_every_command_takes(two_runs, tmp_path, capsys):
    from agents.finetune.learner import FinetuneError, resolve_source
    from agents.validation import validate
    from dahl_gym_cli import main

    ens_path = tmp_path / "ens.npz"
    assert main(["export", *map(str, two_runs), "--out", str(ens_path)]) == 0
    assert "an ensemble of 2 (sac x2)" in capsys.readouterr().out
    ens = load_policy(ens_path)
    assert isinstance(ens, EnsemblePolicy) and [m["seed"] for m in ens.metadata["members"]] == [
        1,
        2,
    ]
    assert validate(ens)["setup"]["rows"] == 2  # its members' validation set, from their runs
    ev = tmp_path / "ev"
    assert main(["evaluate", str(ens_path), "--scenarios", "paper", "--seeds", "1", "--baselines", "pd-dahl",
                 "--out", str(ev)]) == 0  # fmt: skip
    assert "pd-dahl + sac x2" in capsys.readouterr().out
    # refused with a message and no file: a run twice, an ensemble of an ensemble, a missing run
    for bad in (
        [str(two_runs[0]), str(two_runs[0])],
        [str(ens_path), str(two_runs[0])],
        [str(two_runs[0]), str(tmp_path / "nope")],
    ):
        assert main(["export", *bad, "--out", str(tmp_path / "bad.npz")]) == 2
        assert not (tmp_path / "bad.npz").exists()
    assert "each run once" in capsys.readouterr().err
    with pytest.raises(
        FinetuneError, match="an ensemble of 2 policies; fine-tuning takes one of its runs"
    ):
        resolve_source(str(ens_path))
