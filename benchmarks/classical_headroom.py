"""What could a residual add on top of the tuned +dob? A study on validation rows only.

    python -m benchmarks.classical_headroom [--rows 4] [--duration 10]

On the validation rows of the classical tuning (``randomized`` rigs, held-out family
references, rows seeded ``VALIDATION_SEED + i``; never a test rig or the paper trajectory),
with the paper's model:

1. **Levels**: pd-dahl, the earlier +dob (50, 50, 10) and today's +dob (its tuned defaults).
2. **Where the error is**: the share of the tuned +dob's squared velocity error within
   +-40 ms of a velocity reversal of w_d (per joint), against the share of time there.
3. **Observer lag** (an upper bound, non-causal): record the tuned +dob's ``d_hat`` over the
   episode, then replay it as a feed-forward ``-d_hat(k + L)`` on pd-dahl (clipped to +dob's
   bound), for leads L. L = 0 is the observer's own timing; the best L shows what knowing the
   observer's estimate L ms early (what a policy that sees the reference ahead could learn)
   is worth, and the replay plus the live observer's correction of what is left
   (``-d_hat_replay(k + L) - (d_hat_live(k) - d_hat_replay(k))``) is the feedback version.
4. **Learned peer** (causal, not RL): ridge regression of the observer's lead
   ``d_hat(k + L) - d_hat(k)`` on state and reference (with the reference ahead), fitted on
   training rows (seeds disjoint from validation), applied on top of the tuned +dob every
   sample: ``correction = -(d_hat(k) + f(x_k))``.

Prints one table; figures are not written. numpy only (no torch).
"""

from __future__ import annotations

import numpy as np

from baselines import make_controller
from baselines.base import Controller
from baselines.dob import DisturbanceCompensated
from dahl_gym.defaults import LEGACY_DOB, RESIDUAL_SCALE, TORQUE_LIMIT, VALIDATION_SEED
from dahl_gym.runner import run_trial

from . import cli_parser

WINDOW = 0.040  # s, either side of a reversal
LEADS = (0, 5, 10, 15, 20, 30)  # ms
PREVIEW = (5, 10, 20, 40)  # ms ahead of the reference, the learned peer's features
TRAIN_SEED = 7_000_000  # the peer's training rows (disjoint from validation and test seeds)


def validation_rows(scenario: str, rows: int, duration: float, seed: int):
    """(rig generator seed, w_d (T+1, 2), wdot_d (T+1, 2)) per row, as the tuning's rows."""
    from gymnasium.utils import seeding

    from dahl_gym.envs.core import ArmBatch, EnvConfig

    config = EnvConfig.build("residual", scenario=scenario, baseline="pd-dahl", residual_scale=RESIDUAL_SCALE,
                             action_period=10, reference="family-heldout", duration=duration)  # fmt: skip
    core = ArmBatch(config, rows)
    core.rngs = [seeding.np_random(seed + i)[0] for i in range(rows)]
    core.reset()
    return [
        (int(core.episode_seeds[i]), core.ref_w[i].copy(), core.ref_wdot[i].copy())
        for i in range(rows)
    ]


def trial(controller, scenario, row, duration):
    seed, w, wdot = row
    return run_trial(
        controller,
        scenario,
        duration=duration,
        seed=np.random.default_rng(seed),
        reference=(w, wdot),
    )


class Recording(DisturbanceCompensated):
    """The tuned +dob that records its d_hat and what it measured at every sample (n = 1)."""

    def reset(self, num_envs=None, mask=None):
        super().reset(num_envs, mask)
        self.record, self.seen = [], []

    def _step(self, w_d, wdot_d, q, qdot, out):
        super()._step(w_d, wdot_d, q, qdot, out)
        self.record.append(self.control.disturbance[0].copy())
        self.seen.append((q[0].copy(), qdot[0].copy(), wdot_d[0].copy()))


class Replay(Controller):
    """pd-dahl + the feed-forward ``-d_rec(k + lead)`` (clipped to the bound); with ``live``, a
    tuned observer corrects the replay's error: ``- d_rec(k + lead) - (d_live(k) - d_rec(k))``."""

    name = "replay"
    state_size = 1

    def __init__(self, table, lead, live=None):
        self.table, self.lead, self.live = np.asarray(table), int(lead), live
        self.base = make_controller("pd-dahl")
        self.bound = RESIDUAL_SCALE * np.asarray(TORQUE_LIMIT)
        super().__init__()

    def reset(self, num_envs=None, mask=None):
        super().reset(num_envs, mask)
        self.base.reset(self.num_envs)
        self.k = 0
        if self.live is not None:
            self.live.reset(self.num_envs)

    def _step(self, w_d, wdot_d, q, qdot, out):
        self.base.step_into(w_d, wdot_d, q, qdot, out)
        k = min(self.k + self.lead, len(self.table) - 1)
        correction = -self.table[k]
        if self.live is not None:
            dob = np.empty((1, 2))
            self.live.step_into(
                w_d, wdot_d, q, qdot, dob
            )  # its own torque is discarded: only its d_hat is used
            correction = correction - (
                self.live.control.disturbance[0] - self.table[min(self.k, len(self.table) - 1)]
            )
        out[0] += np.clip(correction, -self.bound, self.bound)
        self.k += 1


def features(w_table, k, q, qdot, wdot):
    """(F,) features of sample k: the position, the reference and the reference ahead (PREVIEW
    ms). The measured velocity is left out on purpose: through it (quantised, noisy) the
    correction would feed back on itself; q is smooth and the reference is noise-free."""
    last = len(w_table) - 1
    w = w_table[k]
    ahead = [w_table[min(k + m, last)] - w for m in PREVIEW]
    signs = [np.tanh(w_table[min(k + m, last)] / 0.05) - np.tanh(w / 0.05) for m in PREVIEW]
    return np.concatenate(
        [np.ones(1), w, wdot, np.tanh(w / 0.05), np.sin(q), np.cos(q), *ahead, *signs]
    )


class LearnedLead(DisturbanceCompensated):
    """The tuned +dob plus a ridge-regressed lead of its estimate: correction
    ``-(d_hat(k) + x_k W)`` every sample (n = 1); W (F, 2) from :func:`fit_lead`."""

    def __init__(self, weights, **dob):
        super().__init__(make_controller("pd-dahl"), **dob)
        self.weights = np.asarray(weights)
        self._w_table = None

    def set_reference(self, w_d, wdot_d=None):
        self._w_table = np.asarray(w_d).reshape(len(w_d), -1, 2)[:, 0]
        self._k = 0

    def reset(self, num_envs=None, mask=None):
        super().reset(num_envs, mask)
        self._k = 0

    def _action(self, w_d, wdot_d, q, qdot):
        x = features(self._w_table, self._k, q[0], qdot[0], wdot_d[0])
        self._k += self.action_period  # _action runs at the due samples only
        return -(self.control.disturbance + (x @ self.weights)[None]) / self.action_scale


def fit_lead(scenario, rows, duration, lead, ridge=1e-3):
    """Ridge fit of d_hat(k + lead) - d_hat(k) on the features, from the tuned +dob on ``rows``."""
    xs, ys = [], []
    for row in rows:
        rec = Recording(make_controller("pd-dahl"))
        trial(rec, scenario, row, duration)
        d = np.array(rec.record)  # samples 0..T-1 (run_trial resets after its warm-up step)
        for k in range(0, len(d) - lead, 2):
            q, qdot, wdot = rec.seen[k]
            xs.append(features(row[1], k, q, qdot, wdot))
            ys.append(d[k + lead] - d[k])
    x, y = np.array(xs), np.array(ys)
    scale = np.maximum(x.std(axis=0), 1e-9)
    scale[0] = 1.0
    xn = x / scale
    weights = np.linalg.solve(xn.T @ xn + ridge * len(xn) * np.eye(xn.shape[1]), xn.T @ y)
    return weights / scale[:, None]


def dtau1(t) -> float:
    """RMS of joint 1's applied torque change per sample, Nm (evaluate's dtau1)."""
    return float(np.sqrt(np.mean(np.diff(t.torque[:, 0, 0]) ** 2)))


def reversal_share(t, w, err):
    """(share of sum w~^2 within +-WINDOW of a reversal of w_d, share of time) per joint."""
    out = []
    for j in range(2):
        flips = np.flatnonzero(np.diff(np.sign(w[:, j])) != 0)
        near = np.zeros(len(t), dtype=bool)
        for f in flips:
            near |= np.abs(t - t[f]) <= WINDOW
        e2 = err[:, j] ** 2
        out.append((float(e2[near].sum() / max(e2.sum(), 1e-30)), float(near.mean())))
    return out


def main(argv=None) -> int:
    p = cli_parser("benchmarks.classical_headroom", __doc__)
    p.add_argument("--rows", type=int, default=4)
    p.add_argument("--train-rows", type=int, default=6)
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--scenario", default="randomized")
    args = p.parse_args(argv)
    rows = validation_rows(args.scenario, args.rows, args.duration, VALIDATION_SEED)
    mean = lambda xs: float(np.mean(xs))  # noqa: E731
    levels = {
        "pd-dahl": [
            trial(make_controller("pd-dahl"), args.scenario, r, args.duration).l2t()[0]
            for r in rows
        ],
        "+dob 50/50/10 (earlier)": [
            trial(
                make_controller("pd-dahl+dob", **LEGACY_DOB), args.scenario, r, args.duration
            ).l2t()[0]
            for r in rows
        ],  # fmt: skip
    }
    tuned, records, shares, chatter = [], [], [], []
    base_chatter = [
        dtau1(trial(make_controller("pd-dahl"), args.scenario, r, args.duration)) for r in rows
    ]
    for r in rows:
        rec = Recording(make_controller("pd-dahl"))
        t = trial(rec, args.scenario, r, args.duration)
        tuned.append(t.l2t()[0])
        chatter.append(dtau1(t))
        records.append(np.array(rec.record))
        shares.append(reversal_share(t.t, r[1][: len(t.t)], t.velocity_error[:, 0]))
    levels["+dob tuned default (140/166.5/2)"] = tuned
    print(
        f"validation rows: {args.rows} x {args.scenario}, family-heldout, {args.duration:g} s, paper's model"
    )
    print("| controller | mean L2_T (rad/s) |\n|---|---:|")
    for k, v in levels.items():
        print(f"| {k} | {mean(v):.5f} |")
    print(
        f"tuned +dob dtau1 / pd-dahl's: {mean(np.array(chatter) / np.array(base_chatter)):.2f} (mean over rows)"
    )
    s = np.array(shares)  # (rows, joint, 2)
    print(f"\nreversals (+-{1000 * WINDOW:.0f} ms): share of the tuned +dob's sum w~^2 there, joint 1 "
          f"{100 * s[:, 0, 0].mean():.0f} % (time {100 * s[:, 0, 1].mean():.0f} %), joint 2 {100 * s[:, 1, 0].mean():.0f} % "
          f"(time {100 * s[:, 1, 1].mean():.0f} %)")  # fmt: skip
    print(
        "\n| d_hat replayed with lead L (ms) | feed-forward only | + live observer |\n|---:|---:|---:|"
    )
    for lead in LEADS:
        ff = [
            trial(Replay(rec, lead), args.scenario, r, args.duration).l2t()[0]
            for rec, r in zip(records, rows)
        ]
        fb = [trial(Replay(rec, lead, make_controller("pd-dahl+dob")), args.scenario, r, args.duration).l2t()[0]
              for rec, r in zip(records, rows)]  # fmt: skip
        print(f"| {lead} | {mean(ff):.5f} | {mean(fb):.5f} |", flush=True)
    train = validation_rows(args.scenario, args.train_rows, args.duration, TRAIN_SEED)
    print(
        "\n| learned peer (ridge, lead L) | validation mean L2_T | dtau1 / pd-dahl's |\n|---:|---:|---:|"
    )
    for lead in (2, 5, 10):
        weights = fit_lead(args.scenario, train, args.duration, lead)
        peer = [trial(LearnedLead(weights), args.scenario, r, args.duration) for r in rows]
        ratio = mean([dtau1(t) / b for t, b in zip(peer, base_chatter)])
        print(f"| {lead} | {mean([t.l2t()[0] for t in peer]):.5f} | {ratio:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
