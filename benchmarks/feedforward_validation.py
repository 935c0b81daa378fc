"""How ``dahl-gym tune``'s feed-forward stage was chosen: the stage on validation rigs, each as a lab's arm.

    python -m benchmarks.feedforward_validation RUN [--rows 0,1,2] [--references 8]
        [--iterations 2] [--harmonics loo|0|64] [--test 4] [--duration 10]

RUN is a ``dahl-gym tune`` folder, finished or stopped after its classical stage
(``--stop-after classical``): its tuned classical controller (the classical choice of
``summary.json`` or ``tune.json``, ``model.yaml`` with the ``dob:`` section) and its validation rigs
(``scenario.yaml``, drawn around the identified model). Each row is one draw of those rigs
(seed ``ROW_SEED + row``; never the run's own rig, never the paper trajectory), treated as
the lab's arm: the stage itself (:func:`agents.tune.feedforward.learn_feedforward`: its
training references, rounds and fit) runs on it, then the tuned +dob and the +dob with the
learned feed-forward track ``--test`` references of the training family (``sines-heldout``,
a seed of their own) and as many of the other family (``family-heldout``), which the stage
never saw. Printed per row: the fit's choices and the geometric-mean ratio of the true L2_T
(feed-forward / tuned +dob) per family. ``--harmonics 0`` or ``64`` forces the feature set
instead of the stage's leave-one-reference-out choice. numpy only; a row costs about
``(iterations + 1) x references + 4 x test`` trials of 10 s (~1 s each on a quiet core).
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np

from . import cli_parser

ROW_SEED = 7000  # the rows' draws of the run's scenario.yaml
TEST_SEEDS = {
    "sines-heldout": 36_000_777,
    "family-heldout": 36_000_778,
    "sines-wide": 36_000_779,
}  # not the stage's, not the acceptance's


def fixed_rig(scenario, seed: int):
    """A simulated rig of ``scenario`` whose every reset draws the same row (``seed``)."""
    from dahl_gym.rig import Rig

    class FixedRig(Rig):
        def reset(self, *args, seed=None, **kwargs):  # noqa: ARG002 - the row's draw, always
            return super().reset(*args, seed=self.row_seed, **kwargs)

    FixedRig.row_seed = int(seed)
    return FixedRig(scenario)


def run_factory(run: Path):
    """``(make(table=, weights=, record=), lowpass)`` of RUN's tuned classical controller, as
    the pipeline's stage builds them."""
    from agents.tune.classical import classical_controller
    from baselines.feedforward import FeedForward

    state = run / ("summary.json" if (run / "summary.json").is_file() else "tune.json")
    choice, model = (
        json.loads(state.read_text())["stages"]["classical"]["choice"],
        str(run / "model.yaml"),
    )

    def make(table=None, weights=None, record=False):
        c = classical_controller(choice, model)
        return FeedForward(c.baseline, table=table, weights=weights, record=record, gain=c.gain,
                           residual_scale=c.residual_scale, torque_limit=c.torque_limit, **c.dob_options())  # fmt: skip

    c = classical_controller(choice, model)
    return make, (c.observer_bandwidth, c.filter_bandwidth, c.baseline.dt)


def validate_row(arm, make, lowpass, train, tests: dict, iterations: int, harmonics=None) -> dict:
    """The stage on ``arm`` from ``train`` references, then per family in ``tests`` the ratios
    (feed-forward / tuned +dob) of the true L2_T on its references. ``harmonics``: None (the
    stage's choice) or a tuple of feature sets to offer. Returns ``fit`` (the stage's record
    without the weights) and ``ratios`` {family: [ratio per reference]}."""
    from agents.tune.feedforward import learn_feedforward
    from dahl_gym.runner import run_trial

    with tempfile.TemporaryDirectory() as tmp:
        fit = learn_feedforward(
            arm, make, train, iterations, lowpass, Path(tmp), harmonics=harmonics
        )
    ratios = {}
    for family, refs in tests.items():
        ratios[family] = []
        for w_d, wdot_d in refs:
            steps, ref = len(w_d) - 1, (w_d, wdot_d)
            base = run_trial(
                make(table=np.zeros((steps, 2))), arm, duration=steps * arm.dt, reference=ref
            )
            ff = run_trial(
                make(weights=fit["weights"]), arm, duration=steps * arm.dt, reference=ref
            )
            ratios[family].append(float(ff.l2t()[0] / base.l2t()[0]))
    return {"fit": {k: v for k, v in fit.items() if k != "weights"}, "ratios": ratios}


def main(argv=None) -> int:
    from agents.tune.acceptance import acceptance_references
    from agents.tune.feedforward import ITERATIONS, POOL, REFERENCES, feedforward_references
    from dahl_gym.envs.references import HELDOUT_REFERENCES

    p = cli_parser("benchmarks.feedforward_validation", __doc__)
    p.add_argument("run", type=Path, help="a dahl-gym tune folder")
    p.add_argument(
        "--rows", default="0,1,2", help="validation rows, comma-separated (default 0,1,2)"
    )
    p.add_argument(
        "--references",
        type=int,
        default=REFERENCES,
        help=f"training references (default {REFERENCES})",
    )
    p.add_argument(
        "--iterations", type=int, default=ITERATIONS, help=f"fits (default {ITERATIONS})"
    )
    p.add_argument("--harmonics", choices=("loo", "0", "64"), default="loo",
                   help="the feature set: the stage's choice (loo) or forced")  # fmt: skip
    p.add_argument("--pool", type=int, default=POOL,
                   help=f"draws per training reference of the coverage choice (1: plain draws; default {POOL})")  # fmt: skip
    p.add_argument("--test", type=int, default=4, help="test references per family (default 4)")
    p.add_argument(
        "--duration", type=float, default=10.0, help="seconds per reference (default 10)"
    )
    args = p.parse_args(argv)
    missing = [f for f in ("model.yaml", "scenario.yaml") if not (args.run / f).is_file()]
    if not any((args.run / f).is_file() for f in ("summary.json", "tune.json")):
        missing.append("summary.json or tune.json")
    if missing:
        p.error(f"{args.run}: not a dahl-gym tune folder (no {', '.join(missing)})")
    try:
        make, lowpass = run_factory(args.run)
    except KeyError:
        p.error(
            f"{args.run}: its classical stage has not run (dahl-gym tune ... --stop-after classical)"
        )
    try:
        rows = [int(r) for r in args.rows.split(",")]
    except ValueError:
        p.error(f"--rows must be comma-separated whole numbers, got {args.rows!r}")
    train = feedforward_references(args.references, duration=args.duration, pool=args.pool)
    tests = {
        f: acceptance_references(args.test, f, seed=s, duration=args.duration)
        for f, s in TEST_SEEDS.items()
        if f in HELDOUT_REFERENCES
    }
    # the workspace's corners: the coverage choice of --test of 8 x --test sines-heldout draws
    tests["sines-wide"] = feedforward_references(
        args.test, seed=TEST_SEEDS["sines-wide"], duration=args.duration
    )
    harmonics = None if args.harmonics == "loo" else (int(args.harmonics),)
    print(f"{args.run.name}: {args.references} training references (pool {args.pool}), {args.iterations} fits, "
          f"harmonics {args.harmonics}; true L2_T ratio feed-forward / tuned +dob (geometric mean)")  # fmt: skip
    print("| row | kept round | harmonics | ridge | " + " | ".join(tests) + " |")
    print("|---:|---:|---:|---:|" + "---:|" * len(tests))
    for row in rows:
        arm = fixed_rig(str(args.run / "scenario.yaml"), ROW_SEED + row)
        got = validate_row(arm, make, lowpass, train, tests, args.iterations, harmonics)
        fit, ratios = got["fit"], got["ratios"]
        cells = [f"{np.exp(np.mean(np.log(ratios[f]))):.3f}" for f in tests]
        print(f"| {row} | {fit['kept_round']} | {fit['harmonics']} | {fit['ridge']} | " + " | ".join(cells) + " |",
              flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
