"""How much can a learned feed-forward add on top of the tuned +dob? Validation rows only.

    python -m benchmarks.feedforward_headroom [--rows 4] [--train-refs 4] [--iterations 15]

Two measurements on the validation rows of the classical tuning (``randomized`` rigs,
held-out family references, rows seeded ``VALIDATION_SEED + i``; never a test rig or the
paper trajectory), with the paper's model and the tuned ``pd-dahl+dob`` (its defaults):

1. **The feed-forward bound** (non-causal, trajectory-specific): iterative learning control
   on each row's own reference. A torque table ``u(k)`` is added on top of the tuned +dob and
   updated after each 10 s trial by ``u += smooth(alpha Kv e(k + lead))`` (``e = w_d - w``
   the true velocity error, ``Kv`` pd-dahl's gains, a zero-phase moving average). What it
   converges to is the best any feed-forward along that reference can do with the same
   observer underneath: the headroom of a residual that anticipates perfectly. It keeps the
   same torque chatter (dtau1 is printed beside it).
2. **A learned peer that is not RL** (causal, per rig): the ILC tables of ``--train-refs``
   *other* references of the same rig (seeds disjoint from the validation ones) regressed
   by ridge on features of the measured position, the reference, the reference 5 ms ahead
   and the observer's model bristle (:func:`features`), then ``features @ W`` added on top of
   the tuned +dob every sample on the row's own (unseen) reference. This is what a lab can
   fit from a few minutes of its own arm's data: it stands for the supervised compensator
   the tune pipeline's learned residual has to beat.

Prints the tables; numpy only (no torch). One row costs about ``(iterations + 2) x
(train_refs + 1)`` trials of 10 s (~1 s each on a quiet core).
"""

from __future__ import annotations

import argparse

import numpy as np

from baselines import make_controller
from baselines.dob import DisturbanceCompensated
from benchmarks.classical_headroom import dtau1, trial, validation_rows
from dahl_gym.defaults import VALIDATION_SEED
from dahl_gym.disturbance import S_Z
from dahl_gym.params import SAMPLE_PERIOD

KV = np.array([5.0, 4.0])  # pd-dahl's Kv, Nm s/rad: the ILC's update gain per rad/s of error
REF_SEED = VALIDATION_SEED + 500  # the training references (disjoint from the validation rows)
AHEAD = 5  # samples: the reference ahead, a feature
SIGNS = (0.003, 0.01, 0.03, 0.1, 0.3)  # rad/s: widths of the smoothed signs tanh(w / eps)


def features(q, w, wdot, z, w_ahead) -> np.ndarray:
    """(36,) features of one sample: the rigid body's shape (reference acceleration times the
    inertia's cos q2, sin q2 times velocity products, gravity's sines and cosines), the
    reference velocity, the observer's model bristle ``z`` (rad, from the measured position)
    and smoothed signs of the reference now and ``AHEAD`` samples ahead. No measured
    velocity: through it the quantisation noise would be fed back."""
    c2, s2 = np.cos(q[1]), np.sin(q[1])
    f = [1.0, wdot[0], wdot[1], c2 * wdot[0], c2 * wdot[1], s2 * w[0] ** 2, s2 * w[1] ** 2,
         s2 * w[0] * w[1], np.sin(q[0]), np.cos(q[0]), np.sin(q[0] + q[1]), np.cos(q[0] + q[1]),
         w[0], w[1], z[0], z[1]]  # fmt: skip
    for j in range(2):
        for eps in SIGNS:
            f += [np.tanh(w[j] / eps), np.tanh(w_ahead[j] / eps)]
    return np.array(f)


class WithFeedForward(DisturbanceCompensated):
    """The tuned +dob plus a feed-forward torque (Nm) every sample: a table ``u`` (T, 2) read at
    sample k, or ``features @ weights`` (weights (36, 2)); records the features (``rows``)."""

    def __init__(self, table=None, weights=None, **dob) -> None:
        super().__init__(make_controller("pd-dahl"), **dob)
        self.table, self.weights = table, weights
        self._w = None

    def set_reference(self, w_d, wdot_d=None) -> None:
        self._w = np.asarray(w_d).reshape(len(w_d), -1, 2)[:, 0]

    def reset(self, num_envs=None, mask=None) -> None:
        super().reset(num_envs, mask)
        self.k, self.rows = 0, []

    def _step(self, w_d, wdot_d, q, qdot, out) -> None:
        k = self.k
        z = self.control.observer.state[0, S_Z : S_Z + 2]
        x = features(q[0], w_d[0], wdot_d[0], z, self._w[min(k + AHEAD, len(self._w) - 1)])
        self.rows.append(x)
        super()._step(w_d, wdot_d, q, qdot, out)
        if self.table is not None:
            out[0] += self.table[min(k, len(self.table) - 1)]
        elif self.weights is not None:
            out[0] += x @ self.weights
        self.k += 1


def smooth(x: np.ndarray, width: int) -> np.ndarray:
    """Zero-phase moving average (forward and backward) of (T, 2) over ``width`` samples."""
    if width <= 1:
        return x
    kernel = np.ones(width) / width
    return np.stack([np.convolve(np.convolve(x[:, j], kernel, "same")[::-1], kernel, "same")[::-1]
                     for j in range(x.shape[1])], axis=1)  # fmt: skip


def learn_feedforward(scenario, row, duration, iterations, alpha=0.5, lead=2, width=5):
    """ILC on one row: returns (table (T, 2) Nm, features (T, 36), L2_T per trial (iterations + 1,),
    dtau1 of the last trial, Nm/sample)."""
    steps = int(round(duration / SAMPLE_PERIOD))
    table = np.zeros((steps, 2))
    levels = []
    for i in range(iterations + 1):
        ctrl = WithFeedForward(table=table)
        t = trial(ctrl, scenario, row, duration)
        levels.append(float(t.l2t()[0]))
        if i == iterations:
            return table, np.array(ctrl.rows)[:steps], np.array(levels), dtau1(t)
        e = t.velocity_error[:, 0]  # (T + 1, 2), rad/s, the truth
        table = table + smooth(alpha * KV * e[np.minimum(np.arange(steps) + lead, steps)], width)


def fit_weights(tables, rows, ridge, skip=100):
    """Ridge fit of the ILC tables on their features (the first ``skip`` samples left out)."""
    u = np.concatenate([t[skip:] for t in tables])
    x = np.concatenate([r[skip:] for r in rows])
    scale = np.maximum(x.std(axis=0), 1e-9)
    scale[0] = 1.0
    xn = x / scale
    w = np.linalg.solve(xn.T @ xn + ridge * len(xn) * np.eye(xn.shape[1]), xn.T @ u)
    return w / scale[:, None]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rows", type=int, default=4)
    p.add_argument("--train-refs", type=int, default=4)
    p.add_argument("--iterations", type=int, default=15)
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--ridge", type=float, nargs="+", default=[1e-3, 1e-2, 1e-1])
    p.add_argument("--scenario", default="randomized")
    args = p.parse_args(argv)
    rows = validation_rows(args.scenario, args.rows, args.duration, VALIDATION_SEED)
    refs = validation_rows(args.scenario, args.train_refs, args.duration, REF_SEED)
    print(f"validation rows: {args.rows} x {args.scenario}, family-heldout, {args.duration:g} s, "
          f"paper's model; {args.iterations} ILC iterations; {args.train_refs} training references per rig")  # fmt: skip
    print("\n| row | pd-dahl | tuned +dob (dtau1 / pd-dahl's) | ILC bound (dtau1) | bound / +dob |"
          + "".join(f" learned, ridge {r:g} |" for r in args.ridge))  # fmt: skip
    print("|---|---:|---:|---:|---:|" + "---:|" * len(args.ridge))
    results = []
    for i, row in enumerate(rows):
        pd = trial(make_controller("pd-dahl"), args.scenario, row, args.duration)
        base = trial(make_controller("pd-dahl+dob"), args.scenario, row, args.duration)
        _, _, levels, chatter = learn_feedforward(
            args.scenario, row, args.duration, args.iterations
        )
        # the same rig (row[0] draws it), other references
        learned = [learn_feedforward(args.scenario, (row[0], r[1], r[2]), args.duration, args.iterations)
                   for r in refs]  # fmt: skip
        peers = []
        for ridge in args.ridge:
            weights = fit_weights([x[0] for x in learned], [x[1] for x in learned], ridge)
            peers.append(trial(WithFeedForward(weights=weights), args.scenario, row, args.duration))
        ref = dtau1(pd)
        result = [pd.l2t()[0], base.l2t()[0], levels.min(), *[t.l2t()[0] for t in peers]]
        results.append(result)
        print(f"| {i} | {result[0]:.5f} | {result[1]:.5f} ({dtau1(base) / ref:.2f}) | {result[2]:.5f} "
              f"({chatter / ref:.2f}) | {result[2] / result[1]:.3f} |"
              + "".join(f" {t.l2t()[0]:.5f} ({dtau1(t) / ref:.2f}) |" for t in peers), flush=True)  # fmt: skip
    m = np.mean(results, axis=0)
    print(f"| mean | {m[0]:.5f} | {m[1]:.5f} | {m[2]:.5f} | {m[2] / m[1]:.3f} |"
          + "".join(f" {x:.5f} ({x / m[1]:.3f} x) |" for x in m[3:]))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
