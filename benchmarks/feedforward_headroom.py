"""How much can a learned feed-forward add on top of the tuned +dob? Validation rows only.

    python -m benchmarks.feedforward_headroom [--rows 4] [--train-refs 8] [--iterations 8]

Two measurements on the validation rows of the classical tuning (``randomized`` rigs,
held-out family references, rows seeded ``VALIDATION_SEED + i``; never a test rig or the
paper trajectory), with the paper's model and the tuned ``pd-dahl+dob`` (its defaults):

1. **The feed-forward bound** (non-causal, trajectory-specific): iterative learning control
   on each row's own reference, as ``dahl-gym tune``'s stage 4 does it on the arm
   (:mod:`agents.tune.feedforward`'s gain, lead and smoothing): a torque table ``u(k)`` added
   on top of the tuned +dob, updated after each 10 s trial by ``u += smooth(alpha Kv e(k + lead))``
   (``e`` the velocity error the controller *measured*, ``--error true`` for the truth; ``Kv``
   pd-dahl's gains, a zero-phase moving average), the table of the trial with the lowest such
   error kept. Its true L2_T is the best a feed-forward along that reference can do with the
   same observer underneath: the headroom of a residual that anticipates perfectly.
2. **A learned peer that is not RL** (causal, per rig): the ILC tables of ``--train-refs``
   *other* references of the same rig (seeds disjoint from the validation ones) regressed
   by ridge on the 54 features of the measured position, the reference, the reference 5 ms
   and 10-40 ms ahead and the observer's model bristle (:func:`baselines.feedforward.features`),
   with or without 64 position harmonics per joint and the ridge chosen by leave-one-reference-out
   prediction of the tables (the fit and rule of
   ``dahl-gym tune``'s feed-forward stage), then ``features @ W`` added on top of the tuned
   +dob every sample on the row's own (unseen) reference. This is what a lab can fit from a
   few minutes of its own arm's data: the supervised compensator the tune pipeline's learned
   residual has to beat.

``--weight-ilc N`` adds a third, measured against the second: ILC of the weights on all
training references at once (:func:`weight_ilc`). ``--cache DIR`` keeps every ILC's table,
so that a rerun repeats only the fits and the peers' trials.

Prints the tables; numpy only (no torch). One row costs about ``(iterations + 2) x
(train_refs + 1)`` trials of 10 s (~1 s each on a quiet core).
"""

from __future__ import annotations

import numpy as np

from agents.tune.feedforward import (
    RIDGES,
    SKIP,
    choose_model,
    choose_ridge,
    fit_weights,
)  # the pipeline's fit
from baselines import make_controller
from baselines.feedforward import NUM_FEATURES, FeedForward
from benchmarks.classical_headroom import dtau1, trial, validation_rows
from dahl_gym.defaults import VALIDATION_SEED
from dahl_gym.params import SAMPLE_PERIOD

from . import cli_parser

KV = np.array([5.0, 4.0])  # pd-dahl's Kv, Nm s/rad: the ILC's update gain per rad/s of error
REF_SEED = VALIDATION_SEED + 500  # the training references (disjoint from the validation rows)
#: the ILC's gain, lead (samples) and smoothing width (samples), chosen on the validation rows
#: (docs/results/classical-reference.md)
ALPHA, LEAD, WIDTH = 0.7, 2, 15


def smooth(x: np.ndarray, width: int) -> np.ndarray:
    """Zero-phase moving average (forward and backward) of (T, 2) over ``width`` samples."""
    if width <= 1:
        return x
    kernel = np.ones(width) / width
    return np.stack([np.convolve(np.convolve(x[:, j], kernel, "same")[::-1], kernel, "same")[::-1]
                     for j in range(x.shape[1])], axis=1)  # fmt: skip


def WithFeedForward(table=None, weights=None, **dob) -> FeedForward:
    """The tuned +dob (its defaults, the paper's model) plus a feed-forward (table or weights),
    recording its features: :class:`baselines.feedforward.FeedForward`."""
    return FeedForward(make_controller("pd-dahl"), table=table, weights=weights, record=True, **dob)


def learn_feedforward(scenario, row, duration, iterations, alpha=ALPHA, lead=LEAD, width=WIDTH,
                      error="measured"):  # fmt: skip
    """ILC on one row (the module docstring): updated from the ``error`` the controller measured (or the ``"true"`` one), the table of
    the trial with the lowest such error kept. Returns (table (T, 2) Nm, its trial's features
    (T, 54), the true L2_T per trial (iterations + 1,), the kept trial's index and dtau1,
    Nm/sample)."""
    steps = int(round(duration / SAMPLE_PERIOD))
    table = np.zeros((steps, 2))
    levels, best = [], None
    for i in range(iterations + 1):
        ctrl = WithFeedForward(table=table)
        t = trial(ctrl, scenario, row, duration)
        levels.append(float(t.l2t()[0]))
        e = (t.measured_velocity_error if error == "measured" else t.velocity_error)[
            :, 0
        ]  # (T + 1, 2)
        seen = float(np.sqrt(np.mean(e[1:] ** 2)))
        if best is None or seen < best[0]:
            best = (seen, table, ctrl.recorded_features(steps)[:, 0], i, dtau1(t))
        if i == iterations:
            return best[1], best[2], np.array(levels), best[3], best[4]
        table = table + smooth(alpha * KV * e[np.minimum(np.arange(steps) + lead, steps)], width)


def cached(learn, folder, args, row: int):
    """``learn`` (:func:`learn_feedforward`) whose result is kept in ``folder`` (None: no
    cache) per row and reference, under a name of every setting that changes it, so that a
    study of the fit reruns only the fit and the peers' trials."""
    from pathlib import Path

    if folder is None:
        return lambda name, *a, **kw: learn(*a, **kw)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    key = (f"{args.scenario}-d{args.duration:g}-it{args.iterations}-a{args.alpha:g}-w{args.width}"
           f"-{args.error}-row{row}")  # fmt: skip

    def run(name, *a, **kw):
        path = folder / f"{key}-{name}.npz"
        if path.is_file():
            with np.load(path) as d:
                return d["table"], d["features"], d["levels"], int(d["kept"]), float(d["chatter"])
        table, feats, levels, kept, chatter = learn(*a, **kw)
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, table=table, features=feats, levels=levels, kept=kept, chatter=chatter)
        tmp.replace(path)
        return table, feats, levels, kept, chatter

    return run


def weight_ilc(run, make_controller, references: list, iterations: int, kv, ridges=RIDGES,
               alpha: float = ALPHA, lead: int = LEAD, width: int = WIDTH, skip: int = SKIP) -> dict:  # fmt: skip
    """Iterative learning control of the *weights* (54 features) on all ``references`` at
    once: the alternative to the stage's fit of per-reference ILC tables, measured here.

    Each iteration tracks every reference with ``u = features @ W`` (``make_controller(W)``;
    ``run(controller, reference)`` returns its trial), forms each reference's ILC step
    ``smooth(alpha Kv e(k + lead))`` from the error the controller measured, and moves ``W``
    by the ridge fit of those steps on the trials' own features (the ridge chosen by
    leave-one-reference-out prediction of the steps): what the features cannot represent is
    measured again and corrected in the next trials. The weights kept are those of the
    iteration with the lowest mean measured L2_T over the (training) references; the first
    are zero. Returns ``weights`` (54, 2) and ``levels`` ((iterations + 1, refs), rad/s),
    ``best`` (the kept iteration)."""
    weights, levels, best = np.zeros((NUM_FEATURES, 2)), [], None
    for i in range(iterations + 1):
        rows, steps_u, level = [], [], []
        for reference in references:
            steps = len(reference[0]) - 1
            ctrl = make_controller(weights)
            e = run(ctrl, reference).measured_velocity_error[:, 0]  # (T + 1, 2) rad/s
            level.append(float(np.sqrt(np.mean(e[1:] ** 2))))
            rows.append(ctrl.recorded_features(steps)[:, 0])
            steps_u.append(
                smooth(alpha * kv * e[np.minimum(np.arange(steps) + lead, steps)], width)
            )
        levels.append(level)
        if best is None or np.mean(level) < np.mean(levels[best[0]]):
            best = (i, weights)
        if i < iterations:
            ridge, _ = choose_ridge(steps_u, rows, ridges, skip)
            weights = weights + fit_weights(steps_u, rows, ridge, skip)
    return {"weights": best[1], "best": best[0], "levels": np.array(levels)}


def cached_weight_ilc(args, row_index: int, iterations: int, row, refs) -> np.ndarray:
    """The weights of :func:`weight_ilc` (54 features, from zero) on
    the training references ``refs`` of ``row``'s rig, kept in ``--cache`` as the ILC is."""
    from pathlib import Path

    path = None
    if args.cache is not None:
        path = Path(args.cache) / (f"{args.scenario}-d{args.duration:g}-a{args.alpha:g}-w{args.width}-"
                                   f"row{row_index}-weight-ilc{iterations}-refs{len(refs)}.npz")  # fmt: skip
        if path.is_file():
            with np.load(path) as d:
                return d["weights"]

    def run(ctrl, reference):
        return trial(ctrl, args.scenario, (row[0], *reference), args.duration)

    got = weight_ilc(run, lambda weights: WithFeedForward(weights=weights), [(r[1], r[2]) for r in refs],
                     iterations, KV, alpha=args.alpha, width=args.width)  # fmt: skip
    print(f"  row {row_index}: weight ILC mean measured L2_T per iteration "
          f"{np.round(got['levels'].mean(axis=1), 5).tolist()}, kept {got['best']}", flush=True)  # fmt: skip
    if path is not None:
        np.savez(path.with_suffix(".tmp.npz"), weights=got["weights"])
        path.with_suffix(".tmp.npz").replace(path)
    return got["weights"]


def main(argv=None) -> int:
    p = cli_parser("benchmarks.feedforward_headroom", __doc__)
    p.add_argument("--rows", type=int, default=4)
    p.add_argument("--train-refs", type=int, default=8)
    p.add_argument("--iterations", type=int, default=8)
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument(
        "--ridge",
        type=float,
        nargs="*",
        default=[],
        help="fixed ridges to print beside the one leave-one-reference-out chooses",
    )
    p.add_argument(
        "--error",
        choices=("measured", "true"),
        default="measured",
        help="the error the ILC learns from: what the controller measured (as tune) or the truth",
    )
    p.add_argument("--alpha", type=float, default=ALPHA)
    p.add_argument("--width", type=int, default=WIDTH)
    p.add_argument("--scenario", default="randomized")
    p.add_argument("--weight-ilc", type=int, nargs="*", default=[], metavar="N",
                   help="also the weights learned by N iterations of ILC on all training references at once")  # fmt: skip
    p.add_argument("--cache", default=None, metavar="DIR",
                   help="keep each ILC's table in DIR and reuse it on a rerun (a study of the fit)")  # fmt: skip
    args = p.parse_args(argv)
    rows = validation_rows(args.scenario, args.rows, args.duration, VALIDATION_SEED)
    refs = validation_rows(args.scenario, args.train_refs, args.duration, REF_SEED)
    print(f"validation rows: {args.rows} x {args.scenario}, family-heldout, {args.duration:g} s, "
          f"paper's model; {args.iterations} ILC iterations; {args.train_refs} training references per rig")  # fmt: skip
    print("\n| row | pd-dahl | tuned +dob (dtau1 / pd-dahl's) | ILC bound (dtau1) | bound / +dob | model (LOO) |"
          + " learned, LOO ridge (/ +dob, dtau1) |" + "".join(f" learned, ridge {r:g} |" for r in args.ridge)
          + "".join(f" weight ILC, {n} iterations |" for n in args.weight_ilc))  # fmt: skip
    print(
        "|---|---:|---:|---:|---:|---:|---:|" + "---:|" * (len(args.ridge) + len(args.weight_ilc))
    )
    results = []
    for i, row in enumerate(rows):
        pd = trial(make_controller("pd-dahl"), args.scenario, row, args.duration)
        base = trial(make_controller("pd-dahl+dob"), args.scenario, row, args.duration)
        ilc = dict(alpha=args.alpha, width=args.width, error=args.error)
        learn = cached(learn_feedforward, args.cache, args, i)
        _, _, levels, kept, chatter = learn(
            "own", args.scenario, row, args.duration, args.iterations, **ilc
        )
        # the same rig (row[0] draws it), other references
        learned = [learn(f"ref{j}", args.scenario, (row[0], r[1], r[2]), args.duration, args.iterations, **ilc)
                   for j, r in enumerate(refs)]  # fmt: skip
        tables, feats = [x[0] for x in learned], [x[1] for x in learned]
        model = choose_model(tables, feats)  # the pipeline's rule: harmonics or not, ridge
        chosen = f"{model['ridge']:g}" + (
            f", {model['harmonics']} harmonics" if model["harmonics"] else ""
        )
        peers = [
            trial(WithFeedForward(weights=model["weights"]), args.scenario, row, args.duration)
        ]
        for ridge in args.ridge:  # the 54 features at a fixed ridge
            weights = fit_weights(tables, feats, ridge)
            peers.append(trial(WithFeedForward(weights=weights), args.scenario, row, args.duration))
        for n in args.weight_ilc:  # the weights learned by ILC on all training references at once
            weights = cached_weight_ilc(args, i, n, row, refs)
            peers.append(trial(WithFeedForward(weights=weights), args.scenario, row, args.duration))
        ref = dtau1(pd)
        result = [pd.l2t()[0], base.l2t()[0], levels[kept], *[t.l2t()[0] for t in peers]]
        results.append(result)
        print(f"| {i} | {result[0]:.5f} | {result[1]:.5f} ({dtau1(base) / ref:.2f}) | {result[2]:.5f} "
              f"({chatter / ref:.2f}) | {result[2] / result[1]:.3f} | {chosen} |"
              + "".join(f" {t.l2t()[0]:.5f} ({t.l2t()[0] / result[1]:.3f}, {dtau1(t) / ref:.2f}) |" for t in peers),
              flush=True)  # fmt: skip
    m = np.mean(results, axis=0)
    print(f"| mean | {m[0]:.5f} | {m[1]:.5f} | {m[2]:.5f} | {m[2] / m[1]:.3f} | |"
          + "".join(f" {x:.5f} ({x / m[1]:.3f} x) |" for x in m[3:]))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
