"""The learned feed-forward (baselines/feedforward.py) and the tune stage that fits it on the arm
(agents/tune/feedforward.py), and the acceptance of several candidates."""

import numpy as np
import pytest

from agents.tune.acceptance import acceptance_references, run_acceptance
from agents.tune.feedforward import (
    choose_model,
    choose_ridge,
    coverage_cells,
    disturbance_targets,
    feedforward_references,
    fit_weights,
    learn_feedforward,
)
from baselines import make_controller
from baselines.feedforward import (
    HARMONICS,
    NUM_FEATURES,
    FeedForward,
    features,
    load_feedforward,
    num_features,
    position_block,
    position_harmonics,
    positions,
    save_feedforward,
    with_position_block,
)
from dahl_gym.arms import open_arm
from dahl_gym.runner import run_trial


def _features_by_hand(q, w, wdot, z, w_ahead, w_far):
    """One row's features written out term by term (the documented list, not the vectorised code)."""
    c2, s2 = np.cos(q[1]), np.sin(q[1])
    f = [1.0, wdot[0], wdot[1], c2 * wdot[0], c2 * wdot[1], s2 * w[0] ** 2, s2 * w[1] ** 2, s2 * w[0] * w[1],
         np.sin(q[0]), np.cos(q[0]), np.sin(q[0] + q[1]), np.cos(q[0] + q[1]), w[0], w[1], z[0], z[1]]  # fmt: skip
    for j in range(2):
        for eps in (0.003, 0.01, 0.03, 0.1, 0.3):
            f += [np.tanh(w[j] / eps), np.tanh(w_ahead[j] / eps)]
    for h in range(3):  # 10, 20, 40 samples ahead
        for j in range(2):
            f += [np.tanh(w_far[h][j] / eps) for eps in (0.01, 0.03, 0.1)]
    return np.array(f)


def test_the_features_of_each_row_are_the_documented_terms():
    rng = np.random.default_rng(1)
    q, w, wdot, z, ahead = (rng.normal(size=(3, 2)) for _ in range(5))
    far = rng.normal(size=(3, 3, 2))
    got = features(q, w, wdot, z, ahead, far)
    assert got.shape == (3, NUM_FEATURES) == (3, 54)
    for i in range(3):
        np.testing.assert_allclose(
            got[i], _features_by_hand(q[i], w[i], wdot[i], z[i], ahead[i], far[i]), rtol=1e-14
        )


def test_zero_weights_are_the_tuned_dob_bit_for_bit_on_every_row():
    dob = make_controller("pd-dahl+dob", observer_bandwidth=120.0, action_period=1)
    ff = make_controller("pd-dahl+dob", observer_bandwidth=120.0, action_period=1,
                         feedforward=np.zeros((NUM_FEATURES, 2)))  # fmt: skip
    assert isinstance(ff, FeedForward) and ff.name == "pd-dahl+dob+ff"
    a = run_trial(dob, "lab", duration=1.0, num_envs=2, seed=3)
    b = run_trial(ff, "lab", duration=1.0, num_envs=2, seed=3)
    np.testing.assert_array_equal(a.commanded_torque, b.commanded_torque)


def test_the_feed_forward_adds_features_at_weights_to_the_dob_torque():
    rng = np.random.default_rng(2)
    weights = rng.normal(scale=0.1, size=(NUM_FEATURES, 2))
    dob, ff = make_controller("pd-dahl+dob"), make_controller("pd-dahl+dob", feedforward=weights)
    w_d, wdot_d = np.full((2001, 1, 2), 0.3), np.zeros((2001, 1, 2))
    w_d[7:] = -0.2  # the reference AHEAD (5) samples later differs from the one now,
    w_d[25:] = 0.5  # and the one 10-40 samples ahead from both
    ff.set_reference(w_d, wdot_d)
    dob.reset(1), ff.reset(1)
    q, qdot = np.array([[0.1, -0.2]]), np.array([[0.05, 0.0]])
    for k in range(
        3
    ):  # the same inputs: the observer states stay equal, the torques differ by x @ W
        z = ff.control.observer.state[:, 6:8].copy()
        x = features(q, w_d[k], wdot_d[k], z, w_d[k + 5], w_d[[k + 10, k + 20, k + 40], 0][None])
        np.testing.assert_allclose(ff.step(w_d[k], wdot_d[k], q, qdot) - dob.step(w_d[k], wdot_d[k], q, qdot),
                                   x @ weights, atol=1e-12)  # fmt: skip


def test_the_compiled_1ms_path_writes_the_features_into_one_buffer_on_every_row():
    """The per-sample path (numba, a buffer reused): the same features as :func:`features`
    for every row, in one (n, 54) array kept from sample to sample; with ``record`` a copy a
    sample, each equal to the documented features."""
    rng = np.random.default_rng(7)
    weights = rng.normal(scale=0.1, size=(NUM_FEATURES, 2))
    ff = FeedForward(make_controller("pd-dahl"), weights=weights)
    rec = FeedForward(make_controller("pd-dahl"), weights=weights, record=True)
    ff.reset(3), rec.reset(3)
    buffers = []
    for _ in range(3):
        q, w, wdot, qdot = (rng.normal(size=(3, 2)) for _ in range(4))
        z = ff.control.observer.state[:, 6:8].copy()
        u_ff, u_rec = ff.step(w, wdot, q, qdot), rec.step(w, wdot, q, qdot)
        np.testing.assert_allclose(ff._x, features(q, w, wdot, z, w), rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(rec.recorded[-1], ff._x, rtol=0, atol=0)
        np.testing.assert_array_equal(u_ff, u_rec)
        buffers.append(ff._x)
    assert all(b is buffers[0] for b in buffers) and len({id(x) for x in rec.recorded}) == 3


def test_bad_feed_forward_input_is_refused_by_name(tmp_path):
    with pytest.raises(TypeError, match="feedforward applies to a '\\+dob' controller"):
        make_controller("pd-dahl", feedforward=np.zeros((NUM_FEATURES, 2)))
    with pytest.raises(ValueError, match="no such file"):
        make_controller("pd-dahl+dob", feedforward=tmp_path / "missing.npz")
    with pytest.raises(
        ValueError, match=r"must have shape \(54, 2\) or \(342, 2\).*got \(35, 2\)$"
    ):
        make_controller("pd-dahl+dob", feedforward=np.zeros((35, 2)))
    bad = np.zeros((NUM_FEATURES, 2))
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="weights must be finite; got 1 NaN or inf$"):
        make_controller("pd-dahl+dob", feedforward=bad)
    with pytest.raises(ValueError, match="finite"):
        save_feedforward(tmp_path / "nan.npz", np.full((NUM_FEATURES, 2), np.nan))
    assert not (tmp_path / "nan.npz").exists()
    other = tmp_path / "other.npz"
    np.savez(other, weights=np.zeros((NUM_FEATURES, 2)))
    with pytest.raises(ValueError, match="not a dahl-gym feed-forward file"):
        load_feedforward(other)
    (tmp_path / "text.npz").write_text("hello")
    with pytest.raises(ValueError, match="not readable"):
        load_feedforward(tmp_path / "text.npz")


def test_the_file_round_trip_is_bit_for_bit(tmp_path):
    w = np.random.default_rng(3).normal(size=(NUM_FEATURES, 2))
    save_feedforward(tmp_path / "ff.npz", w, ridge=0.01, references=[{"first": 0.02}])
    got, meta = load_feedforward(tmp_path / "ff.npz")
    np.testing.assert_array_equal(got, w)
    assert meta == {"ridge": 0.01, "references": [{"first": 0.02}]}


def _make(table=None, weights=None, record=False, **dob):
    return FeedForward(
        make_controller("pd-dahl"), table=table, weights=weights, record=record, **dob
    )


def test_the_observer_takes_the_feed_forward_as_the_low_passed_disturbance_the_fit_removes():
    """On ``paper`` (the plant is the model) the only disturbance the observer sees is the
    feed-forward itself, added after it: d_hat is then that torque, one sample late, through
    the observer's two low-passes (:func:`observer_lowpass`), to the sampling error; so the
    stage's targets ``d_hat - L(u_ff)`` are zero."""
    rng = np.random.default_rng(12)
    weights = rng.normal(scale=0.02, size=(num_features(HARMONICS), 2))
    dob = {"observer_bandwidth": 150.0, "filter_bandwidth": 120.0, "action_period": 1}
    ctrl = _make(weights=weights, record=True, **dob)
    ref = acceptance_references(1, duration=2.0, seed=3)[0]
    run_trial(ctrl, "paper", duration=2.0, reference=ref)
    x = ctrl.recorded_features(2000)[:, 0]
    applied = with_position_block(x, HARMONICS) @ weights
    trial = {"disturbance": ctrl.recorded_disturbance(2000)[:, 0], "applied": applied}
    lowpass = (150.0, 120.0, 1e-3)
    assert np.sqrt(np.mean(trial["disturbance"] ** 2)) > 0.05  # the feed-forward is seen
    residual = disturbance_targets(trial, lowpass)
    assert np.sqrt(np.mean(residual**2)) < 0.003, np.sqrt(np.mean(residual**2))


def test_the_fitted_feed_forward_lowers_the_true_error_of_a_reference_it_never_tracked():
    """On ``lab`` (friction and payload the model misses), the stage's fit from two training
    references lowers the true L2_T of a third, unseen one against the tuned +dob (its zero)."""
    arm = open_arm("lab")
    dob = {"observer_bandwidth": 140.0, "filter_bandwidth": 140.0, "action_period": 2}
    make = lambda **kw: _make(**kw, **dob)  # noqa: E731
    refs = acceptance_references(3, duration=3.0, seed=21)
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        got = learn_feedforward(arm, make, refs[:2], 1, (140.0, 140.0, 1e-3), Path(tmp))
    base = run_trial(make(table=np.zeros((3000, 2))), arm, duration=3.0, reference=refs[2]).l2t()[0]
    ff = run_trial(make(weights=got["weights"]), arm, duration=3.0, reference=refs[2]).l2t()[0]
    assert got["kept_round"] == 1 and ff < 0.9 * base, (ff, base)


def test_the_ridge_is_chosen_by_leave_one_reference_out_and_the_fit_recovers_weights():
    rng = np.random.default_rng(4)
    w = rng.normal(size=(NUM_FEATURES, 2))
    rows = [
        np.column_stack([np.ones(800), rng.normal(size=(800, NUM_FEATURES - 1))]) for _ in range(3)
    ]
    tables = [x @ w + 0.01 * rng.normal(size=(800, 2)) for x in rows]
    ridge, errors = choose_ridge(tables, rows, ridges=(1e-6, 1.0))
    assert ridge == 1e-6 and errors[1e-6] < errors[1.0]
    np.testing.assert_allclose(fit_weights(tables, rows, 1e-9), w, atol=2e-3)
    with pytest.raises(ValueError, match="at least 2 references"):
        choose_ridge(tables[:1], rows[:1])


def _reference_rows(rng, count=3, steps=1500):
    """Feature rows of ``count`` references that sweep the joints over +-1 rad (their true
    features, so positions() recovers q), and q itself."""
    out = []
    for _ in range(count):
        t = np.arange(steps) * 1e-3
        q = np.stack(
            [np.sin(2 * t + rng.uniform(0, 6)), 0.9 * np.sin(3 * t + rng.uniform(0, 6))], 1
        )
        w, wdot, z, ahead = (rng.normal(size=(steps, 2)) for _ in range(4))
        out.append((features(q, w, wdot, z, ahead), q))
    return out


def test_the_fit_takes_position_harmonics_only_where_they_predict_the_tables_better():
    """A 22-per-revolution elbow ripple in the tables: the model with harmonics wins the
    leave-one-reference-out error; tables without one keep the 54 features."""
    rng = np.random.default_rng(8)
    data = _reference_rows(rng)
    rows = [x for x, _ in data]
    w = rng.normal(scale=0.05, size=(NUM_FEATURES, 2))
    plain = [x @ w + 0.01 * rng.normal(size=(len(x), 2)) for x in rows]
    ripple = [
        t + 0.1 * np.sin(22 * q[:, 1:2]) * np.array([[0.0, 1.0]]) for t, (_, q) in zip(plain, data)
    ]
    np.testing.assert_allclose(position_harmonics(positions(rows[0]), 2)[:, 4:6],
                               position_harmonics(data[0][1], 2)[:, 4:6], atol=1e-12)  # fmt: skip
    got = choose_model(ripple, rows, ridges=(1e-6, 1e-4), skip=0)
    assert got["harmonics"] == HARMONICS and got["weights"].shape == (num_features(HARMONICS), 2)
    assert min(got["errors"][HARMONICS].values()) < 0.5 * min(got["errors"][0].values())
    assert choose_model(plain, rows, ridges=(1e-6, 1e-4), skip=0)["harmonics"] == 0


def test_the_compiled_path_adds_the_position_harmonics_of_the_weights():
    rng = np.random.default_rng(9)
    weights = rng.normal(scale=0.01, size=(num_features(HARMONICS), 2))
    ff = FeedForward(make_controller("pd-dahl"), weights=weights)
    ff.reset(2)
    q, w, wdot, qdot = (rng.normal(size=(2, 2)) for _ in range(4))
    ff.step(w, wdot, q, qdot)
    want = np.hstack([features(q, w, wdot, np.zeros((2, 2)), w), position_block(q, w, HARMONICS)])
    np.testing.assert_allclose(ff._x, want, atol=1e-12)  # the bristle starts at zero
    with pytest.raises(ValueError, match="position harmonics"):
        FeedForward(make_controller("pd-dahl"), weights=np.zeros((NUM_FEATURES + 4, 2)))


def test_learn_feedforward_saves_each_trial_and_a_rerun_reuses_them(tmp_path):
    arm = open_arm("lab")
    refs = acceptance_references(2, duration=1.0, seed=6)
    trials = []
    lowpass = (50.0, 50.0, 1e-3)
    first = learn_feedforward(arm, _make, refs, 1, lowpass, tmp_path, on_trial=trials.append)
    assert trials == [1.0] * 4  # round 0 (the classical controller) and round 1, each reference
    assert sorted(p.name for p in tmp_path.glob("round-*.npz")) == [
        "round-0-ref-1.npz", "round-0-ref-2.npz", "round-1-ref-1.npz", "round-1-ref-2.npz"
    ]  # fmt: skip
    again = learn_feedforward(arm, _make, refs, 1, lowpass, tmp_path, on_trial=trials.append)
    assert len(trials) == 4  # nothing ran on the arm again
    np.testing.assert_array_equal(first["weights"], again["weights"])
    assert first["weights"].shape in ((NUM_FEATURES, 2), (num_features(HARMONICS), 2))
    assert [len(r["levels"]) for r in first["rounds"]] == [2, 2]
    assert first["kept_round"] == int(np.argmin([r["mean"] for r in first["rounds"]]))
    other = acceptance_references(
        2, duration=1.0, seed=7
    )  # a trial of another reference or weights is not reused
    learn_feedforward(arm, _make, [refs[0], other[1]], 1, lowpass, tmp_path, on_trial=trials.append)
    assert len(trials) == 7  # round 0 of reference 1 reused; round 1 has other weights


def test_the_training_references_are_chosen_to_cover_the_workspace():
    plain = feedforward_references(4, duration=4.0, pool=1)
    chosen = feedforward_references(4, duration=4.0, pool=6)
    pool = acceptance_references(24, seed=36_000_012, duration=4.0)
    for a, b in zip(plain, pool[:4]):  # pool 1: the first draws of the family
        np.testing.assert_array_equal(a[0], b[0])
    cells = [coverage_cells(r) for r in pool]
    np.testing.assert_array_equal(chosen[0][0], pool[int(np.argmax([len(c) for c in cells]))][0])
    covered = lambda refs: len(set().union(*[coverage_cells(r) for r in refs]))  # noqa: E731
    assert covered(chosen) > 1.2 * covered(plain)
    fastest = lambda refs: np.max([np.abs(r[0]).max() for r in refs])  # noqa: E731
    assert fastest(chosen) >= fastest(plain)
    q_d = np.cumsum(pool[0][0], axis=0) * 1e-3  # a cell is (joint, position cell, velocity cell)
    assert (0, int(np.floor(q_d[-1, 0] / 0.1)), int(np.floor(pool[0][0][-1, 0] / 0.25))) in cells[0]


def test_position_block_is_the_harmonics_then_the_signed_ones():
    rng = np.random.default_rng(2)
    q, w = rng.normal(size=(4, 2)), rng.normal(scale=0.02, size=(4, 2))
    got = position_block(q, w, 3)
    assert got.shape == (4, 4 * 3 + 4 * 3)
    np.testing.assert_array_equal(got[:, :12], position_harmonics(q, 3))
    sign = np.tanh(w[:, 1] / 0.01)
    np.testing.assert_allclose(got[:, 12 + 6 + 2], sign * np.sin(2 * q[:, 1]), rtol=1e-14)
    np.testing.assert_allclose(
        got[:, 12 + 1], np.tanh(w[:, 0] / 0.01) * np.cos(q[:, 0]), rtol=1e-14
    )


def test_the_acceptance_of_several_candidates_tests_each_at_the_bonferroni_level():
    """The tuned +dob against the earlier (50, 50, 10): clearly better on every reference; a copy
    of the classical controller is never better. The better one is chosen."""
    arm = open_arm("lab")
    refs = acceptance_references(4, duration=2.0)
    classical = make_controller(
        "pd-dahl+dob", observer_bandwidth=50.0, filter_bandwidth=50.0, action_period=10
    )
    same = make_controller(
        "pd-dahl+dob", observer_bandwidth=50.0, filter_bandwidth=50.0, action_period=10
    )
    result = run_acceptance(
        arm, {"tuned": make_controller("pd-dahl+dob"), "same": same}, classical, refs
    )
    assert result["trials"] == 12 and result["arm_s"] == pytest.approx(24.0)
    tests = {n: c["test"] for n, c in result["candidates"].items()}
    assert tests["tuned"]["confidence"] == tests["same"]["confidence"] == pytest.approx(0.975)
    assert tests["tuned"]["better"] and not tests["same"]["better"]
    assert result["candidates"]["same"]["scores"] == result["classical"]
    assert result["chosen"] == "tuned" and result["test"] is tests["tuned"]
    # scored by the arm score (the encoder alone); the simulated arm's truth only reported beside
    again = run_trial(classical, arm, duration=2.0, reference=refs[0])
    assert result["classical"][0] == pytest.approx(again.arm_l2t()[0], rel=1e-12)
    assert result["truth"]["classical"][0] == pytest.approx(again.l2t()[0], rel=1e-12)
    assert result["truth"]["classical"][0] != result["classical"][0]
    with pytest.raises(ValueError, match="without 'classical'"):
        run_acceptance(arm, {"classical": same}, classical, refs)


def test_dahl_gym_run_deploys_a_feedforward_file_and_refuses_a_bad_one(tmp_path, capsys):
    from dahl_gym_cli import main

    save_feedforward(tmp_path / "zero.npz", np.zeros((NUM_FEATURES, 2)))
    args = ["run", "--controller", "pd-dahl+dob", "--scenario", "lab", "--duration", "1"]
    assert main(args) == 0
    plain = capsys.readouterr().out
    assert main([*args, "--feedforward", str(tmp_path / "zero.npz")]) == 0
    with_ff = capsys.readouterr().out
    row = lambda text: next(line for line in text.splitlines() if line.startswith("| pd-dahl+dob"))  # noqa: E731
    assert row(plain).split("|")[2] == row(with_ff).split("|")[2]  # zero weights: the same L2_T
    (tmp_path / "bad.npz").write_text("not a file of weights")
    assert main([*args, "--feedforward", str(tmp_path / "bad.npz")]) == 2
    assert "--feedforward" in capsys.readouterr().err
    assert (
        main(
            [
                "run",
                "--controller",
                "pd-dahl",
                "--scenario",
                "lab",
                "--feedforward",
                str(tmp_path / "zero.npz"),
            ]
        )
        == 2
    )
    assert "apply to a NAME+dob" in capsys.readouterr().err


def _skipping_rig(scenario, skip_at):
    """A rig that, like a real-time arm behind a late client, lets two periods pass on the
    commands of samples ``skip_at`` (the torque held over both): the loop then sees the
    sample index jump."""
    from dahl_gym.rig import Rig

    class SkippingRig(Rig):
        def apply_into(self, torque):
            k = int(self.current.sample[0])
            out = super().apply_into(torque)
            return super().apply_into(torque) if k in skip_at else out

    return SkippingRig(scenario, rng=0)


def test_a_skipped_sample_reads_the_table_and_the_features_at_the_arm_s_sample():
    """Real time: samples 301 and 502 are never commanded (their periods held). The table's row
    and the recorded features follow the arm's sample, not the count of steps; a skipped
    sample's features are the one's before (so a fit's rows stay aligned with its table)."""
    steps = 600
    table = np.zeros((steps, 2))
    arm = _skipping_rig("lab", skip_at=(300, 501))
    arm.reset()
    ctrl = FeedForward(make_controller("pd-dahl"), table=table, record=True)
    trial = run_trial(ctrl, arm, duration=steps * 1e-3)
    seen = sorted(set(range(steps)) - {301, 502})
    # the sample each step read its table row at (self.k) is the arm's, skipping 301 and 502
    assert ctrl.recorded_k == seen and ctrl.k == steps and trial.missing == 2
    assert ctrl.control.count[0] == steps  # the observer's refresh phase follows the arm too
    rows = ctrl.recorded_features(steps)
    assert rows.shape == (steps, 1, NUM_FEATURES)
    np.testing.assert_array_equal(rows[301], rows[300])
    np.testing.assert_array_equal(rows[503], ctrl.recorded[seen.index(503)])
    assert not np.array_equal(rows[503], rows[504])
