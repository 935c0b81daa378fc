"""The actor: the 1 kHz loop on the arm, in a process of its own (numpy only, no torch).

Per sample it runs the deployed controller, :class:`agents.ResidualController` (baseline +
held residual + disturbance observer + mismatch gate, :class:`dahl_gym.residual.ResidualControl`),
with a :class:`LivePolicy` in place of the exported one: the same network, its weights
read from shared memory at action boundaries when the learner has published new ones,
and (in training episodes) SAC's own exploration, ``tanh(mu + std * eps)``. At the action
period it writes the transition (obs, action, reward, next obs, flags) to the shared table
and never waits for the learner (real time); in lockstep mode it waits at fixed barriers
so that a run is reproducible bit for bit.

The session is one armed episode of the arm side from the first reset (the arm at rest
at the start pose) to the end: training episodes on the training references, an
evaluation episode every ``eval_every`` s and one last one before the budget runs out (on
a fixed validation reference, a held-out family draw no training episode uses, or on the
paper trajectory; deterministic actions, the weights of its start held throughout), and
between any two a homing move back to the start pose
(:class:`dahl_gym.hardware.homing.Homing`, under the baseline controller) until the arm
is at rest. Nothing teleports; every sample is arm time. The weights of the evaluation
episode with the lowest L2_T so far are copied to the shared ``best`` block (the learner
keeps them as the fine-tuned policy with ``keep="best"``).

The safety envelope: a training episode whose measured velocity error exceeds
``velocity_envelope`` (rad/s, either joint) or whose commanded torque exceeds
``torque_envelope`` x the torque limit is cut at that sample: its last transition is
terminal with the cost of the rest of the episode at the envelope, flagged ``cut``, and
the arm is homed. The residual bound and the gate are the controller's, unchanged.
"""

from __future__ import annotations

import math
import signal
import time
import traceback

import numpy as np

from baselines import make_controller
from dahl_gym.arm import MEAS_HELD, ArmFault
from dahl_gym.arms import open_arm
from dahl_gym.envs.references import draw_reference, paper_reference
from dahl_gym.hardware.homing import TABLE_ROWS, Homing, HomingLimits
from dahl_gym.metrics import l2t
from dahl_gym.runner import LoopCallback, run_loop

from ..controller import ResidualController
from . import shared as S

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0  # SB3's clamp of the squashed Gaussian's log-std
VALIDATION_SEED = (
    20261217  # the fixed draw of the validation reference (the same for every session and seed)
)


def _activation(name: str):
    if name == "relu":
        return lambda x: np.maximum(x, 0.0, out=x)
    if name == "tanh":
        return lambda x: np.tanh(x, out=x)
    raise ValueError(f"fine-tuning supports relu or tanh actors, got {name!r}")


class LivePolicy:
    """A squashed-Gaussian MLP actor (SAC/TQC) in float32 numpy whose weights can change.

    shapes: the dense layers (out, in): the hidden ones, then the mean head, then the
    log-std head (each from the last hidden layer). ``flat`` holds them all
    (:func:`agents.finetune.shared.actor_layout`); :meth:`load` swaps in new ones.
    ``explore``: sample ``tanh(mu + exp(log_std) eps)``, else the deterministic ``tanh(mu)``.
    After each :meth:`act`, ``obs`` and ``action`` hold what was seen and done and
    ``calls`` has grown by one.
    """

    def __init__(self, shapes, activation: str, metadata: dict, seed: int, obs_mean=None, obs_var=None,
                 obs_epsilon: float = 1e-8, obs_clip: float = 10.0) -> None:  # fmt: skip
        self.shapes = [tuple(int(v) for v in s) for s in shapes]
        self.metadata = dict(metadata)
        self.flat = np.zeros(S.actor_layout(self.shapes), dtype=np.float32)
        self._staging = np.zeros_like(self.flat)
        self.layers = []
        at = 0
        for o, i in self.shapes:
            w = self.flat[at : at + o * i].reshape(o, i)
            at += o * i
            b = self.flat[at : at + o]
            at += o
            self.layers.append((w, b))
        self._act = _activation(activation)
        self.obs_mean = None if obs_mean is None else np.asarray(obs_mean, dtype=np.float64)
        self.obs_var = None if obs_var is None else np.asarray(obs_var, dtype=np.float64)
        self.obs_epsilon, self.obs_clip = obs_epsilon, obs_clip
        self.rng = np.random.default_rng(seed)
        self.explore = True
        self.obs = np.zeros((1, self.obs_size), dtype=np.float32)
        self.action = np.zeros((1, 2), dtype=np.float32)
        self.calls = 0
        self.version = -1

    @property
    def obs_size(self) -> int:
        return self.shapes[0][1]

    def load(self, flat: np.ndarray, version: int) -> bool:
        """Take new weights (validated: all finite); False (weights unchanged) otherwise."""
        if flat.shape != self.flat.shape or not np.all(np.isfinite(flat)):
            return False
        np.copyto(self.flat, flat)
        self.version = version
        return True

    def act(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32).reshape(1, -1)
        self.obs[...] = x
        if self.obs_mean is not None:
            x = np.clip(
                (x - self.obs_mean) / np.sqrt(self.obs_var + self.obs_epsilon),
                -self.obs_clip,
                self.obs_clip,
            ).astype(np.float32)
        hidden = self.layers[:-2]
        for w, b in hidden:
            x = self._act(x @ w.T + b)
        w, b = self.layers[-2]
        mu = x @ w.T + b
        if self.explore:
            w, b = self.layers[-1]
            log_std = np.clip(x @ w.T + b, LOG_STD_MIN, LOG_STD_MAX)
            mu = mu + np.exp(log_std) * self.rng.standard_normal((1, 2)).astype(np.float32)
        a = np.tanh(mu)
        self.action[...] = a
        self.calls += 1
        return a


class Actor:
    """The loop of one fine-tuning session (see the module docstring); ``config`` is the
    dict :func:`agents.finetune.learner.actor_config` builds."""

    def __init__(self, config: dict, shared: S.SharedState) -> None:
        self.cfg = config
        self.shared = shared
        self.control = shared.control
        meta = config["metadata"]
        self.policy = LivePolicy(config["shapes"], config["activation"], meta, config["seed"], config.get("obs_mean"),
                                 config.get("obs_var"), config.get("obs_epsilon", 1e-8), config.get("obs_clip", 10.0))  # fmt: skip
        self.controller = ResidualController(self.policy)
        self.homing_controller = make_controller(meta["baseline"], **meta["baseline_gains"])
        self.period = self.controller.action_period
        self.dt = self.controller.dt
        self.homing = Homing(HomingLimits(**config.get("homing", {})), self.dt)
        self.torque_limit = np.asarray(meta["torque_limit"], dtype=np.float64)
        self.torque_envelope = float(config["torque_envelope"]) * self.torque_limit
        self.velocity_envelope = float(config["velocity_envelope"])
        self.duration = float(config["episode_duration"])
        self.steps = int(round(self.duration / self.dt))
        self.horizon = self.steps // self.period
        self.torque_penalty = float(config["torque_penalty"])
        self.action_rate_penalty = float(config.get("action_rate_penalty", 0.0))
        self.reference_rng = np.random.default_rng([config["seed"], 1])
        self.start_pose = np.asarray(config["start_pose"], dtype=np.float64)
        self.budget = int(round(config["arm_seconds"] / self.dt))
        self.eval_every = (
            int(round(config["eval_every"] / self.dt)) if config.get("eval_every") else 0
        )
        self.eval_reference = config.get("eval_reference", "paper")
        self.validation_seed = int(config["validation_seed"])
        self.best_l2t = math.inf
        self.sync_every = int(config.get("sync_every") or 0)
        self.cols = shared.layout.columns()
        self.row = np.zeros(shared.layout.t_width)
        self.out = np.zeros((1, 2))
        self.last_sample = -1
        self.synced = -1
        self.episode_index = 0
        self.next_eval = 0
        self._seen_version = -1
        self.sync = False
        self._homing = _ActorHoming(self)

    # --- bookkeeping ---------------------------------------------------------------------
    def _book(self, cur) -> int:
        """Deadline misses of the period before this sample, booked by what the learner does."""
        c = self.control
        s = int(cur.sample[0])
        if (
            s == self.last_sample
        ):  # the same sample again (an episode starts where the homing stopped)
            return 0
        gap = (
            s - self.last_sample - 1 if self.last_sample >= 0 else 0
        )  # measurements passed over (real time)
        self.last_sample = s
        held = 1 if cur.flags[0] & MEAS_HELD else 0
        state = c[S.C_LEARNER]
        slot = (
            S.C_PERIODS_LEARNING
            if state == S.LEARNER_TRAINING
            else (S.C_PERIODS_QUIET if state == S.LEARNER_QUIET else S.C_PERIODS_OTHER)
        )
        c[slot] += 1 + gap
        if held or gap:
            c[slot + 1] += held + gap
            c[S.C_SKIPPED] += gap
        c[S.C_ARM_SAMPLE] = s
        return held + gap

    def _load_weights(self) -> None:
        c = self.control
        version = int(c[S.C_VERSION])
        if version == self._seen_version or version & 1:
            return
        got = self.shared.read_weights(self.policy._staging)
        if got < 0:
            return
        self._seen_version = (
            got  # a refused set is not read again: the last good weights keep acting
        )
        if not self.policy.load(self.policy._staging, got):
            c[S.C_REJECTED_WEIGHTS] += 1

    def _barrier(self) -> None:
        """Lockstep: at every ``sync_every``-th transition wait for the learner's update of
        exactly the transitions so far, then take its weights (the reproducible schedule)."""
        c = self.control
        count = int(c[S.C_TRANSITIONS])
        if count == 0 or count % self.sync_every or count == self.synced:
            return
        barrier = count // self.sync_every
        while c[S.C_ACK] < barrier:
            if c[S.C_STOP]:
                return
            time.sleep(0.0002)
        self.synced = count
        self._load_weights()

    def _stopping(self) -> bool:
        return bool(self.control[S.C_STOP])

    def _write_transition(self, terminated: bool, cut: bool, sample: int) -> None:
        c, col, row = self.control, self.cols, self.row
        i = int(c[S.C_TRANSITIONS])
        if i >= self.shared.layout.capacity:
            raise RuntimeError(f"the transition table is full ({i} rows)")
        row[col["terminated"]] = 1.0 if terminated else 0.0
        row[col["cut"]] = 1.0 if cut else 0.0
        row[col["episode"]] = self.episode_index
        row[col["sample"]] = sample
        row[col["version"]] = self.policy.version
        self.shared.transitions[i] = row
        c[S.C_TRANSITIONS] = i + 1  # after the row: the learner reads below the counter

    def _action_cost(self, action, previous) -> float:
        """The env's action penalties of one step: ``torque_penalty ||a||^2`` and
        ``action_rate_penalty ||a - a_prev||^2`` (a clipped to [-1, 1], as the env's;
        ``previous`` already clipped). Plain floats: nothing allocated in the loop."""
        a0, a1 = min(max(float(action[0]), -1.0), 1.0), min(max(float(action[1]), -1.0), 1.0)
        cost = self.torque_penalty * (a0 * a0 + a1 * a1)
        if self.action_rate_penalty:
            d0, d1 = a0 - previous[0], a1 - previous[1]
            cost += self.action_rate_penalty * (d0 * d0 + d1 * d1)
        return cost

    # --- one episode ---------------------------------------------------------------------
    def episode(self, arm, evaluation: bool) -> None:
        ctrl, pol = self.controller, self.policy
        if evaluation:
            w_tab, wdot_tab = self.validation if self.eval_reference == "validation" else self.paper
            if not self.sync:
                self._load_weights()  # the newest weights, held for the whole evaluation
        else:
            w_tab, wdot_tab = self.references[self.train_episodes % len(self.references)]
            self.train_episodes += 1
        ctrl.set_reference(w_tab)
        ctrl.reset(1)
        pol.explore = not evaluation
        start = int(arm.current.sample[0])
        episode = _Episode(self, w_tab, wdot_tab, evaluation, arm.current.true_qdot is not None)
        run_loop(ctrl, arm, w_tab, wdot_tab, episode, self.steps, self.out)
        end, k = int(arm.current.sample[0]), episode.k
        value = float(l2t(episode.errors[: k + 1], dt=self.dt)) if k > 0 else math.nan
        # a whole evaluation, the best so far: keep its weights
        if evaluation and k >= self.steps and value < self.best_l2t:
            self.best_l2t = value
            np.copyto(self.shared.best, pol.flat)
            self.control[S.C_BEST_EPISODE] = self.episode_index + 1
        homing = 0 if self._stopping() else self.home(arm)
        kind = S.EPISODE_EVAL if evaluation else S.EPISODE_TRAIN
        self._write_episode(kind, start, end, value, episode.cut, homing, episode.misses)

    def home(self, arm) -> int:
        """Bring the arm back to the start pose and wait until it is at rest; samples taken."""
        homing, ctrl = self.homing, self.homing_controller
        ctrl.reset(1)
        homing.start(arm.current.q[0], self.start_pose)
        run_loop(ctrl, arm, *homing.tables, self._homing, TABLE_ROWS - 1, self.out)
        self.control[S.C_HOMING_SAMPLES] += homing.samples
        if homing.done and not homing.settled:
            self.control[S.C_UNSETTLED] += 1
        return homing.samples

    def _write_episode(self, kind, start, end, value, cut, homing, misses) -> None:
        c = self.control
        i = int(c[S.C_EPISODES])
        if i < self.shared.layout.episode_capacity:
            self.shared.episodes[i] = (
                kind,
                start,
                end,
                value,
                1.0 if cut else 0.0,
                homing,
                misses,
                self.policy.version,
            )
            c[S.C_EPISODES] = i + 1
        self.episode_index += 1

    def _draw_references(self) -> None:
        """Every reference of the session, before arming: a training draw costs ~7 ms, which
        must not fall between two samples. One per episode the budget holds; if cut episodes
        use them up, they are used again in order."""
        # writable copies, all alike: a read-only table (paper_reference's) would make the compiled
        # observation kernel specialise again, ~7 ms, at the first episode of the other kind
        table = lambda a: np.array(a, dtype=np.float64)[:, None, :].copy()  # noqa: E731
        self.paper = tuple(table(a) for a in paper_reference(self.duration, self.dt))
        rng = np.random.default_rng(
            [self.validation_seed, 2]
        )  # not the training stream ([seed, 1])
        self.validation = tuple(
            table(a)
            for a in draw_reference(
                self.cfg["reference"], rng, self.duration, self.dt, self.torque_limit
            )
        )
        count = int(math.ceil(self.budget * self.dt / self.duration)) + 1
        self.references = [
            tuple(
                table(a)
                for a in draw_reference(
                    self.cfg["reference"],
                    self.reference_rng,
                    self.duration,
                    self.dt,
                    self.torque_limit,
                )
            )
            for _ in range(count)
        ]
        self.train_episodes = 0

    def _warm_up(self) -> None:
        """One step of each controller before arming: compiled code loads now, not at the
        first deadline (a cold numba cache costs seconds, which the watchdog would not wait)."""
        zeros, out = np.zeros((1, 2)), np.zeros((1, 2))
        self.controller.set_reference(
            self.paper[0]
        )  # the tables the episodes use (their array type)
        for ctrl in (self.controller, self.homing_controller):
            ctrl.reset(1)
            ctrl.step_into(zeros, zeros, zeros, zeros, out)
        self.controller.action(zeros, zeros, zeros, zeros)
        self.controller.held_period(zeros)
        self.homing.start(np.zeros(2), self.start_pose)
        self.homing.reference(zeros, zeros)
        l2t(np.zeros((3, 2)), dt=self.dt)
        self.policy.calls = 0

    # --- the session ---------------------------------------------------------------------
    def run(self) -> dict:
        c = self.control
        cfg = self.cfg
        backend = cfg["backend"]
        options = (
            {"timeout": cfg.get("timeout", 2.0)}
            if isinstance(backend, str) and backend.startswith("udp://")
            else {}
        )
        arm = open_arm(backend, **options)  # udp://... (or, for tests, any Arm: a simulated rig)
        stats: dict = {}
        report: dict = {"fault": None}
        try:
            c[S.C_MODE] = S.MODE_LOCKSTEP if arm.lockstep else S.MODE_REALTIME
            self.sync = arm.lockstep and self.sync_every > 0
            self._load_weights()
            while (
                self.policy.version < 0
            ):  # the learner publishes the starting weights before it starts us
                time.sleep(0.001)
                self._load_weights()
            self._draw_references()
            self._warm_up()
            arm.reset(
                q0=self.start_pose, seed=cfg.get("arm_seed", 0)
            )  # the one reset: power on at rest at the start pose
            c[S.C_ACTOR_STATE] = S.ACTOR_RUNNING
            origin = int(arm.current.sample[0])
            self.home(
                arm
            )  # at rest at the start pose before the first episode (a real arm may not be)
            # the last evaluation starts when one episode and its homing no longer fit: the final
            # weights are evaluated too, within the budget
            last_call = (
                self.budget - self.steps - int(round(self.cfg["homing_allowance"] / self.dt))
            )
            while not self._stopping() and int(arm.current.sample[0]) - origin < self.budget:
                elapsed = int(arm.current.sample[0]) - origin
                final = self.eval_every > 0 and elapsed >= last_call
                evaluation = final or (self.eval_every > 0 and elapsed >= self.next_eval)
                if evaluation:
                    self.next_eval = (
                        elapsed + self.eval_every
                    )  # from this one's start: evaluations never chain
                self.episode(arm, evaluation)
                if final:
                    break
            report["interrupted"] = self._stopping()
        except ArmFault as exc:
            report["fault"] = exc.fault_name.lower()
            report["error"] = str(exc)
        finally:
            try:
                stats = arm.disarm() if arm.armed else arm.episode_stats()
            except Exception as exc:  # noqa: BLE001 - the session is over either way; say why
                report.setdefault("error", f"disarm: {exc}")
            arm.close()
        report["arm_stats"] = stats
        report["arm_samples"] = int(c[S.C_ARM_SAMPLE])
        return report


class _Episode(LoopCallback):
    """One episode of the :class:`Actor` on the one loop (:func:`dahl_gym.runner.run_loop`).

    Per sample (:meth:`_on_step`): book the misses, record the true velocity error, take
    new weights when an action is due; the final sample's observation closes the last
    transition. Per command (:meth:`_on_command`): close the transition an action ends and
    open the next; stop when told; cut a training episode at the safety envelope (the
    torque is not applied). Plain floats and the actor's own arrays: nothing allocated per
    sample beyond what numpy's scalars cost.
    """

    def __init__(self, actor: Actor, w_tab, wdot_tab, evaluation: bool, truth: bool) -> None:
        self.actor, self.controller, self.policy = actor, actor.controller, actor.policy
        self.control = actor.controller.control
        self.row, self.cols = actor.row, actor.cols
        self.w_tab, self.wdot_tab, self.evaluation, self.truth = w_tab, wdot_tab, evaluation, truth
        self.steps, self.period = actor.steps, actor.period
        self.errors = np.zeros((actor.steps + 1, 2))
        self.is_open, self.sq, self.n_sq = False, 0.0, 0
        self.previous = np.zeros(2)  # the previous step's clipped action (the residual starts at 0)
        self.cut = False
        self.misses = 0
        self.k = self.s = self.calls = 0
        self.cur = None

    def _on_step(self, k: int, cur) -> bool:
        actor, w_tab = self.actor, self.w_tab
        self.cur = cur
        self.s = int(cur.sample[0])
        self.misses += actor._book(cur)
        k = self.k = min(k, self.steps)
        vel = cur.true_qdot if self.truth else cur.qdot
        e0 = w_tab[k, 0, 0] - vel[0, 0]
        e1 = w_tab[k, 0, 1] - vel[0, 1]
        self.errors[k, 0], self.errors[k, 1] = e0, e1
        if k > 0:
            self.sq += e0 * e0 + e1 * e1
            self.n_sq += 1
        if self.control.count[0] % self.period == 0:  # an action is due: take new weights first
            if not self.evaluation:  # an evaluation keeps the weights it started with
                if actor.sync:
                    actor._barrier()
                else:
                    actor._load_weights()
        self.calls = self.policy.calls
        if k < self.steps:
            return True
        # the final sample (the loop commands no more): its observation, for the last transition
        self.controller.step_into(w_tab[k], self.wdot_tab[k], cur.q, cur.qdot, actor.out)
        if self.policy.calls == self.calls:
            self.controller.action(w_tab[k], self.wdot_tab[k], cur.q, cur.qdot)
        self._close_transition()
        return False

    def _close_transition(self) -> bool:
        """Close the open transition if the policy acted at this sample; whether it acted."""
        pol, row, col = self.policy, self.row, self.cols
        acted = pol.calls != self.calls
        if acted and self.is_open and not self.evaluation:
            cost = self.actor._action_cost(row[col["action"]], self.previous)
            row[col["reward"]] = -self.sq / max(self.n_sq, 1) - cost
            row[col["next_obs"]] = pol.obs[0]
            self.actor._write_transition(False, False, self.s)
            self.is_open = False
        return acted

    def _on_command(self, k: int, out: np.ndarray) -> bool:
        actor, pol, row, col = self.actor, self.policy, self.row, self.cols
        acted = self._close_transition()
        if actor._stopping():
            return False
        if acted:
            if k > 0:  # the action of the step that just ended (the episode's first: zero)
                np.clip(row[col["action"]], -1.0, 1.0, out=self.previous)
            row[col["obs"]] = pol.obs[0]
            row[col["action"]] = pol.action[0]
            self.is_open, self.sq, self.n_sq = True, 0.0, 0
        if not self.evaluation:
            velocity_envelope = actor.velocity_envelope
            meas_e = np.abs(self.w_tab[k, 0] - self.cur.qdot[0])
            if meas_e.max() > velocity_envelope or np.any(np.abs(out[0]) > actor.torque_envelope):
                self.cut = True
                if self.is_open:
                    remaining = max(actor.horizon - (k // self.period), 0)
                    cost = actor._action_cost(row[col["action"]], self.previous)
                    row[col["reward"]] = (-self.sq / max(self.n_sq, 1) - cost
                                          - remaining * velocity_envelope**2)  # fmt: skip
                    row[col["next_obs"]] = pol.obs[0]
                    actor._write_transition(True, True, self.s)
                actor.control[S.C_CUTS] += 1
                return False
        return True


class _ActorHoming(LoopCallback):
    """The actor's homing on the one loop: book the misses, stop when told, else :class:`Homing`."""

    def __init__(self, actor: Actor) -> None:
        self.actor = actor

    def _on_step(self, k: int, cur) -> bool:
        if self.actor._stopping():
            return False
        self.actor._book(cur)
        return self.actor.homing.on_step(k, cur)


def place_process(cpus, rt_priority) -> dict:
    """Pin this process to ``cpus`` and put it at SCHED_FIFO ``rt_priority`` (either None:
    left as it is), best effort: the run still works unpinned or unprivileged. Returns what
    could not be set, ``{"cpus" | "rt_priority": message}``."""
    import os

    problems: dict = {}
    if cpus:
        try:
            os.sched_setaffinity(0, set(cpus))
        except (OSError, ValueError) as exc:
            problems["cpus"] = str(exc)
    if rt_priority is not None:
        from dahl_gym.hardware.placement import set_realtime_priority

        problem = set_realtime_priority(int(rt_priority))
        if problem:
            problems["rt_priority"] = problem
    return problems


def run_actor(config: dict, layout: S.Layout, names: dict, conn) -> None:
    """The actor process's entry point: Ctrl-C is the learner's to handle (it tells us to
    stop through shared memory, and we end the session at zero torque)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    problems = place_process(
        config.get("cpus"), config.get("rt_priority")
    )  # SCHED_FIFO: the loop before anything but the server
    if "rt_priority" in problems:
        print(f"dahl-gym finetune: warning: actor: {problems['rt_priority']}", flush=True)
    shared = S.SharedState.attach(layout, names)
    report: dict = {}
    try:
        report = Actor(config, shared).run()
        shared.control[S.C_ACTOR_STATE] = S.ACTOR_FAILED if report.get("fault") else S.ACTOR_DONE
    except BaseException as exc:  # noqa: BLE001 - reported to the learner, which ends the run cleanly
        report = {
            "error": f"{type(exc).__name__}: {exc}",
            "traceback": traceback.format_exc(),
            "fault": None,
        }
        shared.control[S.C_ACTOR_STATE] = S.ACTOR_FAILED
    finally:
        try:
            conn.send(report)
            conn.close()
        finally:
            shared.close()
