"""Fine-tuning on the arm (agents.finetune, dahl_gym.hardware.homing): homing without teleport,
the loop that never waits for the learner, the safety envelope, lockstep reproducibility,
a stalled learner against the real-time watchdog, Ctrl-C."""

from __future__ import annotations

import csv
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from baselines import make_controller
from dahl_gym import Arm, open_arm
from dahl_gym.hardware.homing import Homing, HomingError, HomingLimits, home, minimum_jerk
from dahl_gym.scenarios import SCENARIO_DATA, get_scenario

RIG_C = SCENARIO_DATA / "rig-c.yaml"
ROOT = Path(__file__).parents[1]


# --- the rigs ----------------------------------------------------------------------------------
@pytest.mark.parametrize("rig", ["rig-c", "rig-d", "rig-e", "rig-f", "rig-g", "rig-h", "rig-i"])
def test_fine_tuning_rigs_lie_inside_the_randomized_ranges_with_their_own_values(rig):
    """rig-c to rig-i (rig-h and rig-i: the targets of `dahl-gym tune`): every randomizable value inside randomized's range, and every
    friction and rigid-body value unlike lab's, rig-a's, rig-b's and the other fine-tuning rigs'."""
    from dahl_gym.scenarios import PARAMETERS

    values = get_scenario(SCENARIO_DATA / f"{rig}.yaml").parameters()
    for key, r in get_scenario("randomized").ranges.items():
        assert r.contains(values[key]), key
    rigs = [
        o
        for o in ("rig-a", "rig-b", "rig-c", "rig-d", "rig-e", "rig-f", "rig-g", "rig-h", "rig-i")
        if o != rig
    ]
    others = [get_scenario("lab").parameters()] + [
        get_scenario(SCENARIO_DATA / f"{o}.yaml").parameters() for o in rigs
    ]
    for key in PARAMETERS:
        if key.split(".")[0] in ("friction", "ripple", "mismatch"):
            for other in others:
                assert not np.array_equal(np.asarray(values[key]), np.asarray(other[key])), key


# --- homing ------------------------------------------------------------------------------------
def test_minimum_jerk_moves_from_rest_to_rest():
    q, w, wdot = minimum_jerk((0.5, -0.2), (0.0, 0.3), 1.2, 1e-3)
    np.testing.assert_allclose(q[0], (0.5, -0.2))
    np.testing.assert_allclose(q[-1], (0.0, 0.3))
    np.testing.assert_allclose(w[[0, -1]], 0.0, atol=1e-12)
    np.testing.assert_allclose(wdot[[0, -1]], 0.0, atol=1e-9)
    assert np.max(np.abs(w[:, 0])) == pytest.approx(1.875 * 0.5 / 1.2, rel=1e-3)


@pytest.mark.parametrize(
    "field", ["max_velocity", "max_acceleration", "position_tolerance", "settle_timeout"]
)
def test_homing_limits_refuse_non_positive_values(field):
    with pytest.raises(ValueError, match=field):
        HomingLimits(**{field: 0.0})


@pytest.mark.parametrize("start", [(0.8, -0.6), (-0.4, 1.1)])
def test_homing_brings_a_displaced_arm_to_rest_at_the_start_pose_within_the_limits(start):
    arm = open_arm(str(RIG_C))
    arm.reset(q0=start, seed=0)
    limits = HomingLimits()
    result = home(arm, make_controller("pd-dahl"), (0.0, 0.0), limits)
    assert np.all(np.abs(result.q) <= limits.position_tolerance)
    assert np.all(
        result.peak_velocity <= 1.3 * limits.max_velocity
    )  # the trajectory's peak plus tracking error
    assert np.all(
        result.peak_torque <= np.asarray(get_scenario(RIG_C).parameters()["actuation.torque_limit"])
    )
    move = limits.duration(np.asarray(start)) / arm.dt
    assert move <= result.samples <= move + (limits.settle_timeout / arm.dt)
    assert int(arm.current.sample[0]) == result.samples  # every sample of the move is arm time


def test_homing_that_ends_within_the_position_tolerance_but_not_still_ends_unsettled_at_the_timeout():
    """A limit cycle of a few mrad around the pose (here: a rest velocity no arm meets)
    does not end the session: the homing stops at the settle timeout, flagged."""
    arm = open_arm(str(RIG_C))
    arm.reset(q0=(0.3, 0.0), seed=0)
    limits = HomingLimits(rest_velocity=1e-12, position_tolerance=0.05, settle_timeout=0.3)
    result = home(arm, make_controller("pd-dahl"), (0.0, 0.0), limits)
    assert not result.settled
    assert np.all(np.abs(result.q) <= 0.05)
    move = int(round(limits.duration((0.3, 0.0)) / arm.dt))
    assert result.samples == pytest.approx(move + 300, abs=2)
    settled = home(arm, make_controller("pd-dahl"), (0.0, 0.0))
    assert settled.settled


def _hold(amplitude, limits=HomingLimits(), seconds=6.0):
    """Feed a Homing at rest at 0 a 2 Hz oscillation of the shoulder of ``amplitude(t)`` rad
    (t in s after the move) and return it when done."""
    homing = Homing(limits, 1e-3)
    homing.start((0.0, 0.0), (0.0, 0.0))
    move = homing._move
    for k in range(int(seconds * 1000) + move):
        t = max(k - move, 0) * 1e-3
        a, w = amplitude(t), 2 * np.pi * 2.0
        homing.reference((a * np.sin(w * t), 0.0), (a * w * np.cos(w * t), 0.0))
        if homing.done:
            break
    return homing


def test_the_limit_cycle_rule_ends_a_steady_cycle_inside_the_tolerance_but_waits_for_an_arm_still_converging():
    steady = _hold(lambda t: 0.004)  # +-4 mrad at 0.05 rad/s: never "at rest", never shrinking
    assert steady.done and steady.holding and not steady.settled
    assert (
        steady.samples == steady._move + 999
    )  # two 0.5 s windows (the sample that ends it is not commanded)
    converging = _hold(
        lambda t: 0.008 * 0.5 ** (t / 0.5)
    )  # inside the tolerance, halving every window
    assert converging.done and converging.settled and not converging.holding
    assert converging.samples > steady.samples
    outside = _hold(
        lambda t: 0.012 if t < 2.0 else 0.004
    )  # outside the tolerance first: held until inside for a whole window
    assert outside.holding and outside.samples == outside._move + 2999
    off = _hold(
        lambda t: 0.004, HomingLimits(hold_window=0.0)
    )  # no rule: the settle timeout ends it
    assert off.done and not off.holding and not off.settled and off.samples == off._move + 5000


@pytest.mark.parametrize(
    "changes", [{"hold_ratio": 0.0}, {"hold_ratio": 1.5}, {"hold_window": -0.5}]
)
def test_homing_limits_refuse_a_bad_limit_cycle_rule(changes):
    with pytest.raises(ValueError, match=next(iter(changes))):
        HomingLimits(**changes)


@pytest.mark.parametrize("rig", ["rig-c", "rig-d"])
def test_the_limit_cycle_rule_leaves_the_homing_of_an_arm_that_comes_to_rest_unchanged(rig):
    results = []
    for limits in (HomingLimits(), HomingLimits(hold_window=0.0)):
        arm = open_arm(str(SCENARIO_DATA / f"{rig}.yaml"))
        arm.reset(q0=(0.4, -0.3), seed=0)
        results.append(home(arm, make_controller("pd-dahl"), (0.0, 0.0), limits))
    assert results[0].settled and results[1].settled
    assert results[0].samples == results[1].samples
    np.testing.assert_array_equal(results[0].q, results[1].q)


def test_the_limit_cycle_rule_ends_the_homing_of_a_rig_that_never_holds_still(tiny_run):
    """rig-e's shoulder hunts +-4 mrad under pd-dahl for as long as it is held: the rule ends
    each homing 1-3 s after the move, where the settle timeout alone waited 5 s; without
    the rule (--hold-window 0) --settle-timeout (FinetuneConfig.settle_timeout, the actor's
    HomingLimits) sets what a homing costs."""
    from agents.finetune import shared as S
    from agents.finetune.learner import FinetuneConfig, FinetuneError

    rig_e = SCENARIO_DATA / "rig-e.yaml"
    limits = HomingLimits()
    for start in ((0.4, -0.3), (-0.6, 0.5)):
        arm = open_arm(str(rig_e))
        arm.reset(q0=start, seed=0)
        result = home(arm, make_controller("pd-dahl"), (0.0, 0.0), limits)
        move = int(round(limits.duration(start) / arm.dt))
        assert not result.settled and np.all(np.abs(result.q) <= limits.position_tolerance)
        assert move + 1000 <= result.samples <= move + 3500  # at 5 s, the timeout's: move + 5000
    homing = {}
    for timeout, window in (
        (1.0, 0.0),
        (5.0, 0.0),
        (5.0, 0.5),
    ):  # the same seeded session, up to the end of the first homing
        report, control, _, episodes, _ = _actor(tiny_run, RecordingArm(rig_e), minutes=0.25, episode_duration=0.5, eval_every=0,
                                                 keep="last", settle_timeout=timeout, hold_window=window, homing_allowance=6.0)  # fmt: skip
        assert (
            report["fault"] is None and int(control[S.C_UNSETTLED]) == len(episodes) + 1
        )  # every homing, the first one's too
        homing[timeout, window] = episodes[0, S.E_HOMING]  # samples of 1 ms
    assert (
        homing[5.0, 0.0] - homing[1.0, 0.0] == 4000
    )  # unsettled both times: the timeout is the whole difference
    assert (
        homing[5.0, 0.5] <= homing[5.0, 0.0] - 2000
    )  # the rule gives at least 2 s of each homing back
    for name, value in (("settle_timeout", 0.0), ("hold_window", -1.0)):
        with pytest.raises(FinetuneError, match="--" + name.replace("_", "-")):
            FinetuneConfig(
                source=str(tiny_run),
                backend="udp://127.0.0.1:1",
                minutes=1.0,
                out="unused",
                **{name: value},
            ).validate()


def test_homing_that_cannot_settle_raises():
    arm = open_arm(str(RIG_C))
    arm.reset(q0=(0.3, 0.0), seed=0)
    with pytest.raises(HomingError, match="did not settle"):
        home(
            arm,
            make_controller("pd-dahl"),
            (0.0, 0.0),
            HomingLimits(position_tolerance=1e-9, settle_timeout=0.2),
        )


# --- the actor, in process, on a simulated rig -----------------------------------------------------
class RecordingArm(Arm):
    """A simulated rig that records every measured q and counts resets."""

    def __init__(self, scenario) -> None:
        self.rig = open_arm(str(scenario))
        self.dt, self.num_envs, self.knows_truth = self.rig.dt, 1, True
        self.resets = 0
        self.q: list[np.ndarray] = []

    @property
    def current(self):
        return self.rig.current

    def reset(self, q0=None, seed=None, mask=None, periods=None):
        self.resets += 1
        m = self.rig.reset(q0=q0, seed=seed)
        self.q.append(m.true_q[0].copy())
        return m

    def apply(self, torque):
        applied = self.rig.apply(torque)
        self.q.append(self.rig.current.true_q[0].copy())
        return applied


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A tiny SAC run (the tests' hyperparameters: 1 s episodes, a 16 x 16 network)."""
    pytest.importorskip("stable_baselines3")
    sys.path.insert(0, str(Path(__file__).parent))
    from tiny_runs import tiny_hp

    from agents.training import Trainer

    out = tmp_path_factory.mktemp("finetune") / "sac"
    Trainer(out=out, algo="sac", steps=300, seed=3, hp=tiny_hp(), progress=False, quiet=True).run()
    return out


def _actor(run, arm, minutes=0.05, actor_class=None, actor_changes=None, **changes):
    """Run the actor in this process on ``arm`` with the run's weights and no learner; return
    (report, control, transitions, episodes, layout)."""
    from agents.finetune import shared as S
    from agents.finetune.actor import Actor
    from agents.finetune.learner import (
        FinetuneConfig,
        actor_config,
        actor_shapes,
        flatten,
        layout_for,
    )
    from agents.training import ALGO_CLASSES, load_run_policy

    model = ALGO_CLASSES["sac"].load(run / "best_model.zip", device="cpu")
    layers, shapes, activation = actor_shapes(model)
    meta = load_run_policy(run).metadata
    changes.setdefault(
        "reference", "family-heldout"
    )  # what Finetuner resolves for the tiny run (trained on the family)
    cfg = FinetuneConfig(
        source=str(run), backend="udp://127.0.0.1:1", minutes=minutes, out="unused", **changes
    )
    config = actor_config(cfg, meta, shapes, activation)
    config.update(actor_changes or {})
    config["backend"] = arm
    layout = layout_for(
        cfg, int(model.observation_space.shape[0]), shapes, int(meta["action_period"])
    )
    shared = S.SharedState.create(layout)
    try:
        shared.publish(flatten(layers))
        report = (actor_class or Actor)(config, shared).run()
        report["best"] = shared.best.copy() if shared.control[S.C_BEST_EPISODE] else None
        n = int(shared.control[S.C_TRANSITIONS])
        return (
            report,
            shared.control.copy(),
            shared.transitions[:n].copy(),
            shared.episodes[: int(shared.control[S.C_EPISODES])].copy(),
            layout,
        )
    finally:
        shared.close()


def test_episodes_follow_each_other_through_homing_without_teleport_and_never_wait_for_a_learner(
    tiny_run,
):
    """No learner at all: the loop still runs its whole budget (it never waits in real-time
    mode); one reset for the session, the arm's path continuous across episodes, each
    episode followed by a homing move, every transition's reward the velocity error's."""
    from agents.finetune import shared as S

    arm = RecordingArm(RIG_C)
    report, control, transitions, episodes, layout = _actor(
        tiny_run, arm, minutes=0.2, episode_duration=2.0, eval_every=6.0
    )
    assert report["fault"] is None and "error" not in report
    assert arm.resets == 1
    path = np.array(arm.q)
    # the budget, in arm samples: up to the last evaluation, started when an episode and a homing (4 s) no longer fit
    assert (0.2 * 60 - 2.0 - 4.0) / arm.dt <= len(path) - 1 <= 0.2 * 60 / arm.dt + 100
    assert episodes[-1, S.E_KIND] == S.EPISODE_EVAL
    assert (
        np.max(np.abs(np.diff(path, axis=0))) < 5.0 * arm.dt
    )  # |qdot| < 5 rad/s: no jump anywhere
    assert len(episodes) >= 3 and np.all(episodes[:, S.E_HOMING] > 0)
    assert set(episodes[:, S.E_KIND]) == {S.EPISODE_TRAIN, S.EPISODE_EVAL}
    assert int(control[S.C_HOMING_SAMPLES]) > int(
        episodes[:, S.E_HOMING].sum()
    )  # and the homing before the first
    train_steps = (episodes[:, S.E_KIND] == S.EPISODE_TRAIN).sum() * 2.0 / 0.01
    assert len(transitions) == pytest.approx(train_steps, abs=2 * len(episodes))
    col = layout.columns()
    assert np.all(transitions[:, col["reward"]] <= 0) and np.all(
        transitions[:, col["terminated"]] == 0
    )
    assert np.all(np.abs(transitions[:, col["action"]]) <= 1)


def test_the_actor_charges_the_runs_action_rate_penalty_as_the_env_does(tiny_run):
    """With the run's ``action_rate_penalty`` c the actor's rewards are those without it less
    c ||a_k - a_(k-1)||^2, a_(-1) = 0 at each episode's first transition (the env's rule)."""
    col = None
    rewards, actions, episodes = [], None, None
    for c in (0.0, 0.3):
        _, _, transitions, _, layout = _actor(tiny_run, RecordingArm(RIG_C), minutes=0.2, episode_duration=1.0, eval_every=0,
                                              actor_changes={"action_rate_penalty": c})  # fmt: skip
        col = layout.columns()
        rewards.append(transitions[:, col["reward"]])
        if actions is None:
            actions, episodes = transitions[:, col["action"]], transitions[:, col["episode"]]
        else:
            np.testing.assert_array_equal(
                transitions[:, col["action"]], actions
            )  # the same run, seeded
    assert len(set(episodes)) >= 2
    previous = np.zeros_like(actions)
    same = np.r_[False, episodes[1:] == episodes[:-1]]
    previous[same] = actions[:-1][same[1:]]
    change = np.clip(actions, -1, 1) - previous
    np.testing.assert_allclose(
        rewards[1] - rewards[0], -0.3 * np.sum(change**2, axis=1), rtol=1e-9, atol=1e-15
    )


def test_the_safety_envelope_cuts_the_episode_marks_the_transition_and_homes_the_arm(tiny_run):
    from agents.finetune import shared as S

    arm = RecordingArm(RIG_C)
    report, control, transitions, episodes, layout = _actor(tiny_run, arm, minutes=0.05, episode_duration=2.0, eval_every=0,
                                                            velocity_envelope=0.02)  # fmt: skip
    col = layout.columns()
    cut = transitions[:, col["cut"]] == 1
    assert report["fault"] is None
    assert int(control[S.C_CUTS]) == len(episodes) >= 1 and np.all(episodes[:, S.E_CUT] == 1)
    assert cut.sum() == len(episodes)
    assert np.all(transitions[cut, col["terminated"]] == 1) and np.all(
        transitions[~cut, col["terminated"]] == 0
    )
    assert np.all(
        transitions[cut, col["reward"]] < -100 * 0.02**2
    )  # the rest of the episode (200 steps) at the envelope
    assert np.all(episodes[:, S.E_END] - episodes[:, S.E_START] < 2.0 / arm.dt)  # cut short
    assert np.all(episodes[:, S.E_HOMING] > 0)
    assert np.all(np.abs(arm.rig.current.true_q[0]) < 0.05)  # homed


def test_weights_are_taken_at_action_boundaries_and_non_finite_ones_refused(tiny_run):
    from agents.finetune import shared as S
    from agents.finetune.actor import Actor, LivePolicy

    class PublishingActor(Actor):
        """The learner's publications at fixed transitions, from the loop's own thread (no timing)."""

        def _write_transition(self, *args) -> None:
            super()._write_transition(*args)
            n = int(self.control[S.C_TRANSITIONS])
            if n == 1:
                self.good = self.shared.weights.copy()
            elif n == 20:
                self.shared.publish(self.good * 0.5)
            elif n == 60:
                bad = self.good.copy()
                bad[3] = np.nan
                self.shared.publish(bad)

    report, control, transitions, _, layout = _actor(tiny_run, RecordingArm(RIG_C), minutes=0.08, actor_class=PublishingActor,
                                                     episode_duration=1.0, eval_every=0)  # fmt: skip
    versions = transitions[:, layout.columns()["version"]]
    assert int(control[S.C_REJECTED_WEIGHTS]) == 1
    assert (
        set(np.unique(versions)) <= {2.0, 4.0} and 4.0 in versions
    )  # the NaN version (6) never acted
    assert np.all(np.isfinite(transitions))
    assert LivePolicy  # the class the actor acts with


def test_evaluations_hold_their_weights_run_on_the_validation_reference_and_the_best_is_kept(
    tiny_run,
):
    """Weights published in the middle of an evaluation act only from the next training
    episode; every evaluation tracks the same fixed validation reference (not the paper
    trajectory); the last episode is an evaluation of the final weights; the ``best`` block
    holds the weights of the evaluation with the lowest L2_T."""
    from agents.finetune import shared as S
    from agents.finetune.actor import Actor

    class MidEvaluationPublisher(Actor):
        """Publishes a new (scaled) set 300 samples into every evaluation, from the loop's thread."""

        def episode(self, arm, evaluation):
            self.in_eval, self.k, self.tracked = evaluation, 0, None
            if evaluation:
                self.tracked = (
                    self.validation if self.eval_reference == "validation" else self.paper
                )
                self.seen.append(self.tracked[0].copy())
            super().episode(arm, evaluation)

        def _book(self, cur):
            if getattr(self, "in_eval", False):
                self.k += 1
                if self.k == 300:
                    flat = self.published[0] * (0.5 + 0.25 * len(self.published))
                    self.published.append(flat)
                    self.weights_of[self.shared.publish(flat)] = flat
            return super()._book(cur)

    (
        MidEvaluationPublisher.seen,
        MidEvaluationPublisher.published,
        MidEvaluationPublisher.weights_of,
    ) = [], [], {}
    run_model = (
        __import__("agents.training", fromlist=["ALGO_CLASSES"])
        .ALGO_CLASSES["sac"]
        .load(tiny_run / "best_model.zip")
    )
    with __import__("torch").no_grad():
        run_model.policy.actor.mu.weight.normal_()  # a policy that acts, so that the scaled sets differ
    from agents.finetune.learner import actor_shapes, flatten

    start = flatten(actor_shapes(run_model)[0])
    MidEvaluationPublisher.published.append(start)
    MidEvaluationPublisher.weights_of[2] = start

    class Publisher(MidEvaluationPublisher):
        def run(self):
            self.shared.publish(start)  # version 2: the acting policy from the start
            return super().run()

    report, control, transitions, episodes, layout = _actor(tiny_run, RecordingArm(RIG_C), minutes=0.25, actor_class=Publisher,
                                                            episode_duration=1.0, eval_every=2.5, homing_allowance=1.0)  # fmt: skip
    assert report["fault"] is None and "error" not in report
    evals = np.flatnonzero(episodes[:, S.E_KIND] == S.EPISODE_EVAL)
    assert (
        len(evals) >= 3 and evals[-1] == len(episodes) - 1
    )  # the final weights are evaluated, last
    seen = Publisher.seen
    assert all(np.array_equal(seen[0], x) for x in seen)  # one fixed reference
    from dahl_gym.envs.references import paper_reference

    assert not np.allclose(
        seen[0][:, 0, :], paper_reference(1.0, 1e-3)[0]
    )  # and not the paper trajectory
    versions = transitions[:, layout.columns()["version"]]
    for i in evals[:-1]:  # the set published inside evaluation i acts only after it
        published = int(episodes[i, S.E_VERSION]) + 2
        assert published in Publisher.weights_of
        assert (
            int(episodes[i + 1, S.E_VERSION]) == published
        )  # the next episode acts with it (an evaluation too)
        if episodes[i + 1, S.E_KIND] == S.EPISODE_TRAIN:
            assert published in versions
    best = evals[np.argmin(episodes[evals, S.E_L2T])]
    assert int(control[S.C_BEST_EPISODE]) == best + 1
    np.testing.assert_array_equal(
        report["best"], Publisher.weights_of[int(episodes[best, S.E_VERSION])]
    )


def test_the_live_policy_is_the_exported_policy_when_deterministic(tiny_run):
    from agents.finetune.actor import LivePolicy
    from agents.finetune.learner import actor_shapes, flatten
    from agents.training import ALGO_CLASSES, load_run_policy

    model = ALGO_CLASSES["sac"].load(tiny_run / "best_model.zip", device="cpu")
    with __import__("torch").no_grad():
        model.policy.actor.mu.weight.normal_()  # a policy that acts (a fresh one is all zeros)
    layers, shapes, activation = actor_shapes(model)
    exported = load_run_policy(tiny_run)
    live = LivePolicy(shapes, activation, exported.metadata, seed=0)
    assert live.load(flatten(layers), 2)
    obs = np.random.default_rng(0).normal(size=(50, live.obs_size)).astype(np.float32)
    live.explore = False
    got = np.concatenate([live.act(o[None]) for o in obs])
    expected, _ = model.predict(obs, deterministic=True)
    np.testing.assert_allclose(got, expected, atol=2e-6)
    live.explore = True
    assert not np.allclose(np.concatenate([live.act(o[None]) for o in obs]), expected)


# --- inputs ------------------------------------------------------------------------------------
ARM = "--backend udp://127.0.0.1:5005 --minutes 1"  # an arm and a budget: the rest is what is bad


@pytest.mark.parametrize(
    "argv, message",
    [
        ("no/such/run " + ARM, "no such run folder"),
        ("{run} --backend udp://127.0.0.1:5005 --minutes 0", "--minutes"),
        ("{run} --backend sim --minutes 1", "--backend must be udp://"),
        ("{run} " + ARM + " --quiet-for 200", "--quiet-for"),
        ("{run} " + ARM + " --baselines pd-nothing", "unknown controller"),
        ("{run} " + ARM + " --eval-every 0", "--keep best chooses among"),
        ("{run} " + ARM + " --eval-reference paper", "the test"),
        ("{run} " + ARM + " --actor-rt-priority 0", "SCHED_FIFO priority 1-99"),
        ("{run} " + ARM + " --learner-duty 0", "--learner-duty must be a share"),
        ("{run} " + ARM + " --learner-duty nan", "--learner-duty must be a share"),
        ("{run} " + ARM + " --reference paper", "never trains on the paper trajectory"),
    ],
)
def test_bad_input_exits_2_with_a_clear_message(argv, message, tiny_run, tmp_path, capsys):
    from dahl_gym_cli import main

    argv = [a.replace("{run}", str(tiny_run)) for a in argv.split()]
    assert main(["finetune", *argv, "--out", str(tmp_path / "ft")]) == 2
    assert message in capsys.readouterr().err


class _FakeTime:
    """A clock that only the fake model's gradient steps move (4 ms each), and sleeps recorded."""

    def __init__(self) -> None:
        self.now, self.sleeps = 0.0, []

    def perf_counter(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)


@pytest.mark.parametrize("duty, interval, calls, sleep", [(1.0, 1, [16], None), (0.8, 1, [1] * 16, 0.001), (0.5, 1, [1] * 16, 0.004),
                                                          (0.5, 4, [4] * 4, 0.016)])  # fmt: skip
def test_the_learner_duty_takes_the_same_gradient_steps_with_a_short_sleep_after_each(
    duty, interval, calls, sleep, monkeypatch
):
    """Under --learner-duty D the chunk's steps run one at a time (or the target network's
    update interval at a time: SB3 counts it within a call), each followed by a sleep of
    (1 - D) / D of its own length; at D = 1 the chunk is one call with no sleep."""
    from types import SimpleNamespace

    from agents.finetune import learner as L

    clock = _FakeTime()
    monkeypatch.setattr(L, "time", clock)

    class Model:
        target_update_interval = interval

        def __init__(self) -> None:
            self.calls = []

        def train(self, gradient_steps, batch_size):
            self.calls.append(gradient_steps)
            clock.now += 0.004 * gradient_steps

    model = Model()
    L.Finetuner._train(SimpleNamespace(cfg=SimpleNamespace(learner_duty=duty)), model, 16, 256)
    assert model.calls == calls
    if sleep is None:
        assert clock.sleeps == []
    else:
        assert clock.sleeps == pytest.approx([sleep] * len(calls))
        assert sum(clock.sleeps) == pytest.approx(
            clock.now * (1 - duty) / duty
        )  # the learner computed a share D of the time


def _model_with_a_filled_buffer(run):
    """The run's SAC model with a silent logger and a replay buffer of 300 random transitions
    (one arm, as the learner's)."""
    from stable_baselines3.common.buffers import ReplayBuffer
    from stable_baselines3.common.logger import configure

    from agents.training import ALGO_CLASSES

    model = ALGO_CLASSES["sac"].load(run / "best_model.zip", device="cpu")
    model.set_logger(configure(None, []))
    model.replay_buffer = ReplayBuffer(1000, model.observation_space, model.action_space, device="cpu", n_envs=1,
                                       handle_timeout_termination=False)  # fmt: skip
    rng = np.random.default_rng(0)
    obs_n, act_n = model.observation_space.shape[0], model.action_space.shape[0]
    for _ in range(300):
        model.replay_buffer.add(rng.normal(size=(1, obs_n)).astype(np.float32), rng.normal(size=(1, obs_n)).astype(np.float32),
                                rng.uniform(-1, 1, size=(1, act_n)).astype(np.float32), rng.normal(size=1), np.array([False]), [{}])  # fmt: skip
    return model


def test_the_learning_rate_override_reaches_every_optimizer_without_a_deprecation_warning(tiny_run):
    """--learning-rate: actor, critics and entropy coefficient all step at the new rate (the
    run's own is 1e-4), and setting it warns of nothing deprecated."""
    import warnings
    from types import SimpleNamespace

    from agents.finetune import learner as L

    model = _model_with_a_filled_buffer(tiny_run)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        L.set_learning_rate(model, 7e-4)
    L.Finetuner._train(SimpleNamespace(cfg=SimpleNamespace(learner_duty=1.0)), model, 2, 32)
    optimizers = [model.actor.optimizer, model.critic.optimizer, model.ent_coef_optimizer]
    assert [g["lr"] for o in optimizers for g in o.param_groups] == [7e-4] * sum(
        len(o.param_groups) for o in optimizers
    )


def test_the_learner_duty_changes_no_update_bit_for_bit(tiny_run, monkeypatch):
    """SAC's gradient steps one call at a time are the chunk's steps in one call: the same
    weights, critics and entropy coefficient, bit for bit (only the timing differs)."""
    from types import SimpleNamespace

    import torch

    from agents.finetune import learner as L
    from agents.training import ALGO_CLASSES

    monkeypatch.setattr(L, "time", _FakeTime())
    models = []
    for duty in (1.0, 0.5):
        model = _model_with_a_filled_buffer(tiny_run)
        np.random.seed(1)
        torch.manual_seed(1)
        L.Finetuner._train(SimpleNamespace(cfg=SimpleNamespace(learner_duty=duty)), model, 12, 32)
        models.append(model)
    a, b = (m.policy.state_dict() for m in models)
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)
    assert torch.equal(models[0].log_ent_coef, models[1].log_ent_coef)
    start = ALGO_CLASSES["sac"].load(tiny_run / "best_model.zip", device="cpu").policy.state_dict()
    assert any(not torch.equal(start[k], a[k]) for k in a)  # they did learn


def test_fine_tuning_trains_on_the_runs_own_family_held_out_and_never_on_the_paper_trajectory(
    tiny_run, tmp_path
):
    """A run trained on the sines is validated on sines-heldout and fine-tuned on them (its
    validation reference a sines draw); the family's runs keep family-heldout; an explicit
    reference must be a held-out family."""
    import json

    from tiny_runs import tiny_hp

    from agents.finetune.learner import FinetuneConfig, FinetuneError, Finetuner
    from agents.training import Trainer, eval_reference_for

    assert [eval_reference_for(r) for r in ("paper", "family", "family-heldout", "sines", "sines-heldout")] == [
        "family-heldout", "family-heldout", "family-heldout", "sines-heldout", "sines-heldout"]  # fmt: skip
    sines = tmp_path / "sines"
    Trainer(
        out=sines,
        algo="sac",
        steps=200,
        seed=1,
        reference="sines",
        hp=tiny_hp(),
        progress=False,
        quiet=True,
    ).run()
    assert json.loads((sines / "config.json").read_text())["eval_reference"] == "sines-heldout"
    common = {"backend": "udp://127.0.0.1:1", "minutes": 1.0, "out": str(tmp_path / "ft")}
    assert Finetuner(FinetuneConfig(source=str(sines), **common)).cfg.reference == "sines-heldout"
    assert (
        Finetuner(FinetuneConfig(source=str(tiny_run), **common)).cfg.reference == "family-heldout"
    )
    assert (
        Finetuner(
            FinetuneConfig(source=str(tiny_run), reference="sines-heldout", **common)
        ).cfg.reference
        == "sines-heldout"
    )
    for bad in ("paper", "sines", "family"):
        with pytest.raises(FinetuneError, match="never trains on the paper trajectory"):
            FinetuneConfig(source=str(tiny_run), reference=bad, **common).validate()


def test_the_actor_side_imports_no_torch():
    code = "import sys, agents.finetune.actor, agents.finetune.shared; sys.exit('torch' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], cwd=ROOT).returncode == 0


# --- through dahl-gym serve (slow) ---------------------------------------------------------------------
def _status(uri):
    from dahl_gym.hardware.client import UdpArm
    from dahl_gym.hardware.protocol import Fault, State

    with UdpArm(uri, timeout=10) as arm:
        s = arm.status()
        return State(s.state), Fault(s.fault)


@pytest.mark.slow
def test_homing_on_the_realtime_emulator_moves_the_arm_back_without_teleport():
    from dahl_gym.hardware.client import UdpArm
    from dahl_gym.hardware.launch import ServerProcess

    homing, ctrl, out = Homing(HomingLimits(), 1e-3), make_controller("pd-dahl"), np.zeros((1, 2))
    ctrl.reset(1)
    ctrl.step_into(out, out, out, out, np.zeros((1, 2)))  # compiled code loads now, not while armed
    ctrl.reset(1)
    with (
        ServerProcess(
            ["--scenario", str(RIG_C), "--watchdog", "200", "--miss-ratio-limit", "off"]
        ) as server,
        UdpArm(server.uri, timeout=10) as arm,
    ):
        arm.reset(q0=(0.6, -0.4), seed=0)
        cur = arm.current
        homing.start(cur.q[0], (0.0, 0.0))
        path, samples = [cur.true_q[0].copy()], [int(cur.sample[0])]
        while not homing.done:
            w_d, wdot_d = homing.reference(cur.q, cur.qdot)
            if homing.done:
                break
            ctrl.step_into(w_d, wdot_d, cur.q, cur.qdot, out)
            arm.apply(out)
            cur = arm.current
            path.append(cur.true_q[0].copy())
            samples.append(int(cur.sample[0]))
        stats = arm.disarm()
    path = np.array(path)
    steps = np.diff(samples)
    assert np.all(
        np.abs(np.diff(path, axis=0)) <= 2.0 * arm.dt * steps[:, None]
    )  # continuous: |qdot| < 2 rad/s
    assert np.all(np.abs(path[-1]) < 0.02)
    assert samples[-1] == stats["periods"]  # the arm time the move took


def _finetune(run, uri, out, **kw):
    from agents.finetune import finetune

    return finetune(
        source=str(run), backend=uri, out=str(out), progress=False, evaluate=False, **kw
    )


@pytest.mark.slow
def test_lockstep_fine_tuning_is_bit_for_bit_reproducible_under_a_seed(tiny_run, tmp_path):
    from agents.policy_io import load_policy
    from agents.training import ALGO_CLASSES
    from dahl_gym.hardware.launch import ServerProcess

    runs = []
    with ServerProcess(
        ["--mode", "lockstep", "--scenario", str(RIG_C), "--lockstep-timeout", "60"]
    ) as server:
        for name in ("a", "b"):
            s = _finetune(tiny_run, server.uri, tmp_path / name, minutes=0.15, seed=5, learning_starts=50, eval_every=3.0,
                          episode_duration=1.0, sync_every=10, timeout=30.0, homing_allowance=1.0)  # fmt: skip
            assert (
                s["fault"] is None
                and s["error"] is None
                and s["mode"] == "lockstep"
                and s["gradient_steps"] > 0
            )
            runs.append(s)
    assert (
        runs[0]["transitions"] == runs[1]["transitions"]
        and runs[0]["gradient_steps"] == runs[1]["gradient_steps"]
    )
    a, b = (load_policy(tmp_path / n / "policy.npz") for n in ("a", "b"))
    for x, y in zip(a.weights + a.biases, b.weights + b.biases):
        np.testing.assert_array_equal(x, y)
    ma, mb = (
        ALGO_CLASSES["sac"].load(tmp_path / n / "final_model.zip", device="cpu") for n in ("a", "b")
    )
    for x, y in zip(ma.policy.state_dict().values(), mb.policy.state_dict().values()):
        np.testing.assert_array_equal(x.numpy(), y.numpy())  # the critics too
    assert (tmp_path / "a" / "episodes.csv").read_text() == (
        tmp_path / "b" / "episodes.csv"
    ).read_text()
    start = load_policy(tmp_path / "a" / "policy_start.npz")
    last = load_policy(tmp_path / "a" / "policy_last.npz")
    assert any(
        not np.array_equal(x, y) for x, y in zip(last.weights, start.weights)
    )  # it did learn
    # the kept policy: the weights of the best evaluation episode (validation reference), the last ones beside it
    kept = runs[0]["kept"]
    evals = [
        e for e in csv.DictReader(open(tmp_path / "a" / "episodes.csv")) if e["kind"] == "eval"
    ]
    assert kept["rule"] == "best" and kept["reference"] == "validation"
    assert (
        kept["l2t"] == min(float(e["l2t"]) for e in evals)
        and a.metadata["finetune"]["kept"]["episode"] == kept["episode"]
    )
    model_actor = ma.policy.actor.mu.weight.detach().numpy()
    np.testing.assert_array_equal(
        last.weights[-1], model_actor
    )  # policy_last = final_model.zip's actor
    if not kept["is_last_evaluation"]:
        assert any(not np.array_equal(x, y) for x, y in zip(a.weights, last.weights))


def test_a_jax_run_without_the_jax_extra_is_a_clear_error_before_anything_is_written(
    tmp_path, monkeypatch
):
    """Fine-tuning converts a jax run with SBX: without sbx-rl, the source is refused at once
    (Finetuner's constructor), naming the extra, not with a traceback after --out was made."""
    from agents.finetune.learner import FinetuneError, resolve_source

    (tmp_path / "config.json").write_text(
        json.dumps({"algo": "sac", "training": {"backend": "jax"}})
    )
    monkeypatch.setitem(
        sys.modules, "agents.jax_backend", None
    )  # import fails as without the extra
    with pytest.raises(FinetuneError, match="a run of the JAX backend"):
        resolve_source(str(tmp_path))


@pytest.mark.slow
def test_a_jax_run_fine_tunes_on_the_lockstep_emulator_as_its_sb3_conversion(tmp_path):
    """A tiny SAC run of the JAX backend (SBX) fine-tunes like a torch run: the learner
    starts from its SB3 conversion (policy_start.npz is the jax run's own export, bit for
    bit), takes gradient steps on the arm's transitions, and saves an SB3 model."""
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("sbx", reason="the JAX backend needs the 'jax' extra (sbx-rl)")
    sys.path.insert(0, str(Path(__file__).parent))
    from tiny_runs import tiny_hp

    from agents.policy_io import load_policy
    from agents.training import ALGO_CLASSES, Trainer, load_run_policy
    from dahl_gym.hardware.launch import ServerProcess

    run = tmp_path / "sac-jax"
    Trainer(out=run, algo="sac", steps=300, seed=3, hp=tiny_hp(backend="jax"), progress=False, quiet=True).run()  # fmt: skip
    with ServerProcess(
        ["--mode", "lockstep", "--scenario", str(RIG_C), "--lockstep-timeout", "60"]
    ) as server:
        s = _finetune(run, server.uri, tmp_path / "ft", minutes=0.1, seed=5, learning_starts=50, eval_every=3.0,
                      episode_duration=1.0, sync_every=10, timeout=30.0, homing_allowance=1.0)  # fmt: skip
    assert s["fault"] is None and s["error"] is None and s["gradient_steps"] > 0
    exported, start = (
        load_run_policy(run, "best"),
        load_policy(tmp_path / "ft" / "policy_start.npz"),
    )
    for x, y in zip(exported.weights + exported.biases, start.weights + start.biases, strict=True):
        np.testing.assert_array_equal(x, y)
    config = json.loads((tmp_path / "ft" / "config.json").read_text())
    assert config["source_backend"] == "jax"
    final = ALGO_CLASSES["sac"].load(tmp_path / "ft" / "final_model.zip", device="cpu")  # torch SB3
    last = load_policy(tmp_path / "ft" / "policy_last.npz")
    np.testing.assert_array_equal(last.weights[-1], final.policy.actor.mu.weight.detach().numpy())
    assert any(not np.array_equal(x, y) for x, y in zip(last.weights, start.weights))  # it learned


@pytest.mark.slow
def test_a_learner_that_stalls_for_1_s_does_not_trip_the_realtime_arm(tiny_run, tmp_path):
    """The server's watchdog is 100 periods (0.1 s, loose for a loaded test machine, 10x
    shorter than the stall): a loop that waited for the learner would trip it."""
    from dahl_gym.hardware.launch import ServerProcess

    with ServerProcess(
        ["--scenario", str(RIG_C), "--watchdog", "100", "--miss-ratio-limit", "off"]
    ) as server:
        s = _finetune(tiny_run, server.uri, tmp_path / "ft", minutes=0.12, learning_starts=50, eval_every=0, keep="last", episode_duration=1.0,
                      pause=(2.0, 1.0), quiet_for=0.0, timeout=10.0)  # fmt: skip
        state, fault = _status(server.uri)
    assert s["fault"] is None and s["error"] is None, s
    assert s["gradient_steps"] > 0
    train_s = s["arm_minutes"] * 60 - s["homing_minutes"] * 60
    assert (
        s["transitions"] >= 0.8 * train_s / 0.01
    )  # the transitions of the stall were streamed too
    assert fault.name == "NONE" and state.name == "DISARMED"


@pytest.mark.slow
def test_a_homing_error_on_the_realtime_emulator_leaves_the_arm_disarmed_at_zero_torque(tiny_run):
    """A homing that cannot settle (here a tolerance no arm meets) ends the session through
    the actor's finally: the arm side is disarmed (zero torque), not tripped or faulted."""
    from dahl_gym.hardware.launch import ServerProcess

    with ServerProcess(
        ["--scenario", str(RIG_C), "--watchdog", "100", "--miss-ratio-limit", "off"]
    ) as server:
        with pytest.raises(HomingError, match="did not settle"):
            _actor(tiny_run, server.uri, minutes=0.2, episode_duration=0.5, eval_every=0, keep="last", timeout=10.0,
                   actor_changes={"homing": {"position_tolerance": 1e-9, "settle_timeout": 0.2}})  # fmt: skip
        state, fault = _status(server.uri)
    assert state.name == "DISARMED" and fault.name == "NONE"


@pytest.mark.slow
def test_ctrl_c_leaves_the_arm_at_zero_torque_and_a_usable_checkpoint(tiny_run, tmp_path):
    from agents import ResidualController
    from agents.training import ALGO_CLASSES
    from dahl_gym.hardware.launch import ServerProcess
    from dahl_gym.runner import run_trial

    out = tmp_path / "ft"
    with ServerProcess(
        ["--scenario", str(RIG_C), "--watchdog", "100", "--miss-ratio-limit", "off"]
    ) as server:
        cmd = [sys.executable, "-m", "dahl_gym_cli", "finetune", str(tiny_run), "--backend", server.uri, "--minutes", "5",
               "--out", str(out), "--no-evaluate", "--no-progress", "--learning-starts", "50", "--timeout", "10", "--eval-every", "0",
               "--keep", "last"]  # fmt: skip
        proc = subprocess.Popen(
            cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        deadline = time.monotonic() + 120
        while "session" not in server.stderr and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(4.0)  # episodes, homing, some learning
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
        state, fault = _status(server.uri)
    assert proc.returncode == 130, (stdout, stderr)
    assert (
        state.name == "DISARMED" and fault.name == "NONE"
    )  # disarmed by the actor: zero torque, no fault
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] and summary["transitions"] > 0
    ALGO_CLASSES["sac"].load(out / "final_model.zip", device="cpu")
    trial = run_trial(
        ResidualController(str(out / "policy.npz")), get_scenario(RIG_C), duration=1.0
    )
    assert np.isfinite(trial.l2t()).all()


def test_ctrl_c_during_a_standard_trial_leaves_the_arm_disarmed_without_a_fault(tmp_path):
    """The trials' child ends its trial at once and at zero torque on Ctrl-C, also when only
    the parent got the signal (it forwards it): the episode cut short, the arm disarmed, no
    watchdog trip (1 s here, waited out)."""
    from dahl_gym.hardware.launch import ServerProcess

    cpu = min(os.sched_getaffinity(0))
    logs = tmp_path / "logs"
    args = [
        "--scenario",
        str(RIG_C),
        "--watchdog",
        "1000",
        "--miss-ratio-limit",
        "off",
        "--log-dir",
        str(logs),
    ]
    with ServerProcess(args) as server:
        script = ("from baselines import make_controller\nfrom agents.finetune.learner import evaluate_controllers\n"
                  f"evaluate_controllers({{'pd-dahl': make_controller('pd-dahl')}}, {server.uri!r}, timeout=10.0, cpus=[{cpu}])")  # fmt: skip
        proc = subprocess.Popen(
            [sys.executable, "-c", script],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        deadline = (
            time.monotonic() + 60
        )  # the episode has begun when its log is opened (a loaded host may take seconds)
        while not list(logs.glob("episode-0001.csv*")) and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(1.0)  # inside the 10 s trial
        proc.send_signal(signal.SIGINT)  # the parent only
        _, stderr = proc.communicate(timeout=60)
        time.sleep(1.5)  # a child killed without disarming would have tripped the watchdog by now
        state, fault = _status(server.uri)
        log = server.stderr
    assert proc.returncode != 0 and "KeyboardInterrupt" in stderr
    assert state.name == "DISARMED" and fault.name == "NONE"
    periods = re.search(r"episode 1: (\d+) periods", log)
    assert periods and int(periods.group(1)) < 10000, (
        log
    )  # the trial was cut short, not driven to its end


# --- the report --------------------------------------------------------------------------------
def test_the_standard_trials_run_where_the_loop_runs_and_score_as_in_process():
    """With the actor's CPUs the trials on the arm run in a child pinned to them: on a
    lockstep emulator (timing-free) the same L2_T as in this process, bit for bit, and a
    child that fails names the arm and the error."""
    from agents.finetune.learner import evaluate_controllers
    from dahl_gym.hardware.launch import ServerProcess

    cpu = min(os.sched_getaffinity(0))
    with ServerProcess(
        ["--mode", "lockstep", "--scenario", str(RIG_C), "--lockstep-timeout", "30"]
    ) as server:
        here = evaluate_controllers(
            {"pd-dahl": make_controller("pd-dahl")}, server.uri, timeout=10.0
        )
        there = evaluate_controllers(
            {"pd-dahl": make_controller("pd-dahl")}, server.uri, timeout=10.0, cpus=[cpu]
        )
    assert there["pd-dahl"]["l2t"] == here["pd-dahl"]["l2t"] and 0.05 < here["pd-dahl"]["l2t"] < 1.0
    assert (
        there["pd-dahl"]["loop"]["cpus"] == [cpu]
        and there["pd-dahl"]["loop"]["pid"] != os.getpid()
        and "loop" not in here["pd-dahl"]
    )
    with pytest.raises(RuntimeError, match=r"trials on udp://127\.0\.0\.1:9: .*"):
        evaluate_controllers(
            {"pd-dahl": make_controller("pd-dahl")}, "udp://127.0.0.1:9", timeout=0.3, cpus=[cpu]
        )


def test_the_miss_ratio_interval_is_the_exact_binomial_one_on_the_conditional_count():
    from scipy.stats import binomtest

    from agents.finetune.report import rate_ratio_interval

    ratio, lo, hi = rate_ratio_interval(188, 797698, 10, 95089)
    assert ratio == pytest.approx((188 / 797698) / (10 / 95089))
    ci = binomtest(188, 198).proportion_ci(0.95, method="exact")  # p = r n1 / (r n1 + n2)
    to_ratio = lambda p: p * 95089 / ((1 - p) * 797698)  # noqa: E731
    assert (lo, hi) == pytest.approx((to_ratio(ci.low), to_ratio(ci.high)), rel=1e-9)
    assert lo < 1.5 < ratio < hi  # 10 quiet misses cannot tell 2.2x from 1.5x
    _, lo10, hi10 = rate_ratio_interval(
        1880, 797698, 100, 95089
    )  # ten times the counts: narrower around the same ratio
    assert lo < lo10 < ratio < hi10 < hi
    assert (
        rate_ratio_interval(5, 100, 0, 100)[2] == math.inf
        and rate_ratio_interval(0, 100, 5, 100)[1] == 0.0
    )
    assert all(v != v for v in rate_ratio_interval(0, 100, 0, 100))
    with pytest.raises(ValueError, match="trials > 0"):
        rate_ratio_interval(1, 0, 1, 10)


def test_the_report_table_pools_the_misses_of_several_runs(tmp_path):
    from agents.finetune.report import rate_ratio_interval, table

    runs = []
    for i, (kl, kq) in enumerate(((36, 2), (10, 4))):
        run = tmp_path / f"sac-s{i}"
        run.mkdir()
        misses = {
            "learning": {"periods": 800000, "misses": kl, "percent": kl / 8000},
            "quiet": {"periods": 100000, "misses": kq, "percent": kq / 1000},
        }
        summary = {"before": {"policy": {"l2t": 0.05, "sim_l2t": 0.05}, "pd-dahl": {"l2t": 0.17, "sim_l2t": 0.17}},
                   "after": {"policy": {"l2t": 0.035, "sim_l2t": 0.034}}, "arm_minutes": 15.0, "homing_minutes": 2.0,
                   "transitions": 66000, "gradient_steps": 60000, "cuts": 0, "fault": None, "deadline_misses": misses}  # fmt: skip
        (run / "summary.json").write_text(json.dumps(summary))
        runs.append(run)
    lines = table(runs).splitlines()
    assert "-30.0 %" in lines[2] and "2.25 [" in lines[2]  # (36 / 8e5) / (2 / 1e5)
    assert (
        "| 36 / 2 (0.0045 / 0.0020 %) |" in lines[2]
        and "| 46 / 6 (0.0029 / 0.0030 %) |" in lines[4]
    )  # counts, and rates fine enough for a quiet host
    r, lo, hi = rate_ratio_interval(46, 1600000, 6, 200000)
    assert lines[4].startswith("| pooled (2 runs)") and f"{r:.2f} [{lo:.2f}, {hi:.2f}]" in lines[4]
    assert "| pd-dahl | 0.17000 | 0.17000 |" in lines
    assert "pooled" not in table(runs[:1])


def test_the_validation_table_reads_the_evaluation_episodes_and_averages_each_setting_over_its_seeds(
    tmp_path, capsys
):
    from agents.finetune.report import main, validation_table

    runs = []
    for name, evals in (
        ("lr1e-4-s0", (0.04, 0.03, 0.035)),
        ("lr1e-4-s1", (0.05, 0.045, 0.04)),
        ("lr3e-4-s0", (0.04, 0.02, 0.03)),
    ):
        run = tmp_path / name
        run.mkdir()
        (run / "summary.json").write_text(
            json.dumps({"gradient_steps": 123, "kept": {"reference": "validation"}})
        )
        rows = ["kind,start_min,end_min,l2t,cut,homing_s,misses,version"]
        rows += [f"eval,{i},{i + 0.2},{v},False,1.7,0,{2 * i + 2}" for i, v in enumerate(evals)]
        rows.insert(2, "train,0.3,0.5,0.9,False,1.7,0,2")  # training episodes are not evaluations
        (run / "episodes.csv").write_text("\n".join(rows) + "\n")
        runs.append(run)
    lines = validation_table(runs).splitlines()
    assert (
        lines[2]
        == "| lr1e-4-s0 | validation | 0.0400 | 0.0300 | -25.0 % | 0.0350 | -12.5 % | 123 |"
    )
    assert (
        lines[3]
        == "| lr1e-4-s1 | validation | 0.0500 | 0.0400 | -20.0 % | 0.0400 | -20.0 % | 123 |"
    )
    assert "| lr1e-4 | 2 | -22.5 % | -16.2 % |" in lines and not any(
        line.startswith("| lr3e-4 |") for line in lines
    )  # one seed: no mean
    (runs[2] / "episodes.csv").write_text(
        "kind,start_min,end_min,l2t,cut,homing_s,misses,version\neval,0,0.2,0.04,False,1.7,0,2\n"
    )
    assert main(["--validation", *map(str, runs)]) == 2
    assert "lr3e-4-s0: fewer than 2 evaluation episodes" in capsys.readouterr().err


def test_the_report_compares_the_misses_with_a_control_session_and_refuses_a_learning_run_as_one(
    tmp_path, capsys
):
    from agents.finetune.report import control_table, main, rate_ratio_interval

    def write(name, misses, steps):
        run = tmp_path / name
        run.mkdir()
        dm = {w: {"periods": n, "misses": k} for w, (k, n) in misses.items()}
        (run / "summary.json").write_text(
            json.dumps({"gradient_steps": steps, "deadline_misses": dm})
        )
        return run

    a = write("a", {"learning": (30, 800000), "quiet": (2, 100000)}, 60000)
    b = write("b", {"learning": (20, 800000), "quiet": (3, 100000)}, 60000)
    control = write("control", {"learning": (0, 0), "quiet": (4, 100000), "other": (16, 800000)}, 0)
    lines = control_table([a, b], control).splitlines()
    r, lo, hi = rate_ratio_interval(50, 1600000, 20, 900000)
    assert (
        lines[2]
        == f"| 2 learning runs, learning windows (pooled) | 50 of 1600000 | {100 * 50 / 1600000:.4f} | {r:.2f} [{lo:.2f}, {hi:.2f}] |"
    )
    assert (
        "quiet windows" in lines[3]
        and lines[4].startswith("| control control, learner idle")
        and "20 of 900000" in lines[4]
    )
    assert (
        main([str(a), "--control", str(b)]) == 2
    )  # a learning run is no control: nothing but the error
    out = capsys.readouterr()
    assert out.out == "" and "not a control session" in out.err


def test_summary_json_is_strict_json_and_the_report_prints_no_nan_without_a_simulated_rig(
    tmp_path, capsys
):
    """summary.json holds null where a number is missing (no NaN: that is not JSON); the
    report of runs without --sim-scenario has no sim columns and no nan cell."""
    from agents.finetune.learner import write_summary
    from agents.finetune.report import main as report_main

    run = tmp_path / "ft-s0"
    run.mkdir()
    misses = {
        "learning": {"periods": 0, "misses": 0, "percent": math.nan},
        "quiet": {"periods": 0, "misses": 0},
    }
    summary = {"before": {"policy": {"l2t": 0.05}, "pd-dahl": {"l2t": 0.17}}, "after": {"policy": {"l2t": np.float64(0.04)}},
               "arm_minutes": 1.0, "homing_minutes": math.inf, "transitions": np.int64(10), "gradient_steps": 5, "cuts": 0,
               "fault": None, "deadline_misses": misses, "kept": {"episode": 3, "arm_minutes": 0.5},
               "change_percent": [np.float64(math.nan)]}  # fmt: skip
    write_summary(run / "summary.json", summary)
    text = (run / "summary.json").read_text()
    loaded = json.loads(text, parse_constant=lambda c: pytest.fail(f"not JSON: {c}"))
    assert (
        loaded["homing_minutes"] is None
        and loaded["deadline_misses"]["learning"]["percent"] is None
    )
    assert loaded["change_percent"] == [None] and loaded["transitions"] == 10
    assert report_main([str(run)]) == 0
    out = capsys.readouterr().out
    assert "nan" not in out.lower() and "sim before" not in out, out
    assert "| ft-s0 | 0.05000 | 0.04000 | -20.0 % | 0.50 (n/a) | 1.00 (n/a) |" in out, out
    assert "| pd-dahl | 0.17000 |" in out


def test_the_progress_bar_names_the_evaluation_episodes_reference():
    from types import SimpleNamespace

    from agents.finetune import shared as S
    from agents.finetune.learner import Finetuner

    control = np.zeros(64)
    for eval_reference in ("validation", "paper"):
        me = SimpleNamespace(cfg=SimpleNamespace(eval_reference=eval_reference), _miss_rates=Finetuner._miss_rates,
                             _last_l2t=lambda shared: 0.0123)  # fmt: skip
        text = Finetuner._postfix(
            me, SimpleNamespace(control=control), SimpleNamespace(added=1, gradient_steps=2)
        )
        assert text.endswith(f", {eval_reference} L2_T 0.0123") and "nan" not in text, text
        assert "misses n/a learning / n/a quiet" in text  # no period counted yet
    assert S.C_CUTS < 64
