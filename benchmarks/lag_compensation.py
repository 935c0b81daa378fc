"""A probe: the tuned classical reference with its velocity lag compensated from the reference.

    python -m benchmarks.lag_compensation runs/tune/rig-h-s0 [runs/tune/rig-i-s0 ...]

``python -m agents.tune.limits`` finds the rig's velocity filter the largest single share of
the tuned ``pd-dahl+dob``'s error on its validation rows (docs/results/tune.md). This probe
asks whether a classical controller can take that share back without more chatter:

1. the filter's time constant tau and the velocity noise per joint are fitted from the
   run's own identification logs (``DIR/identification/data/*.csv``,
   :func:`dahl_gym.identification.sensing_lag.fit_velocity_lag`), no truth read;
2. ``+dob`` with ``velocity_lag`` set to the fitted lag
   (:class:`dahl_gym.residual.ResidualControl`) sees ``qdot_meas + (w_d - L(w_d))``, L the
   sensing chain's lag applied to the reference (half a sample of the backward difference,
   then the fitted first-order filter): where the arm tracks, that is the velocity the
   filter delays, so the feedback and the observer compare like with like; it adds no
   noise (L acts on the reference only);
3. both controllers (without and with the lag, whatever the run's ``dob:`` section says),
   with the run's tuned K_O, K_F and P unchanged, on validation rows:
   ``--rows`` rigs of the run's ``scenario.yaml`` (its draws around the identified model)
   with the filter and the velocity noise pinned to the fitted values, seeds
   ``VALIDATION_SEED + i``, a ``sines-heldout`` reference of the row's own seed, 10 s; and,
   for reporting only, on the paper trajectory of the rig (``--backend sim`` runs).

Prints L2_T (rad/s), the ratio and dtau1 against pd-dahl's on the same rows. numpy and
scipy only. The probe that led to ``velocity_lag``; ``dahl-gym tune`` now fits the lag and
lets its classical tuning choose the compensation (docs/classical.md).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from dahl_gym.cli_options import add_number
from dahl_gym.params import SAMPLE_PERIOD


def identified_lag(run: Path):
    """The fitted lag of the run's identification logs (:func:`fit_velocity_lag_folder`)."""
    from dahl_gym.identification.sensing_lag import fit_velocity_lag_folder

    return fit_velocity_lag_folder(run / "identification" / "data")


def _dtau1(trial) -> np.ndarray:
    return np.sqrt(np.mean(np.diff(trial.commanded_torque[:, :, 0], axis=0) ** 2, axis=0))


def validation(run: Path, lag, rows: int) -> dict:
    """Mean L2_T and dtau1 of pd-dahl, the tuned +dob and the lag-compensated one on the
    validation rows (module docstring)."""
    from agents.tune.limits import pin
    from baselines import make_controller
    from dahl_gym.defaults import VALIDATION_SEED
    from dahl_gym.envs.references import draw_reference
    from dahl_gym.runner import run_trial
    from dahl_gym.scenarios import get_scenario

    model = str(run / "model.yaml")
    around = pin(get_scenario(str(run / "scenario.yaml")),
                 {"sensing.velocity_filter_time_constant": float(np.mean(lag.tau)),
                  "sensing.velocity_noise": tuple(lag.noise)})  # fmt: skip
    seeds = [VALIDATION_SEED + i for i in range(rows)]
    refs = [draw_reference("sines-heldout", np.random.default_rng(s), 10.0, SAMPLE_PERIOD,
                           around.actuation.torque_limit) for s in seeds]  # fmt: skip
    reference = (np.stack([r[0] for r in refs], axis=1), np.stack([r[1] for r in refs], axis=1))
    out = {}
    for name, controller in (
        ("pd-dahl", make_controller("pd-dahl", model=model)),
        ("tuned +dob", make_controller("pd-dahl+dob", model=model, velocity_lag=None)),
        ("+ lag compensation", make_controller("pd-dahl+dob", model=model, velocity_lag=lag.tau)),
    ):
        trial = run_trial(
            controller, around, seed=seeds, num_envs=rows, reference=reference, duration=10.0
        )
        out[name] = {"l2t": float(np.mean(trial.l2t())), "dtau1": float(np.mean(_dtau1(trial)))}
    return out


def test_trajectory(run: Path, lag, seeds: int) -> dict:
    """L2_T of the tuned +dob and the lag-compensated one on the rig's paper trajectory."""
    from agents.tune.targets import score
    from baselines import make_controller

    summary = json.loads((run / "summary.json").read_text())
    if summary["backend"] != "sim":
        return {}
    model = str(run / "model.yaml")
    tuned = make_controller("pd-dahl+dob", model=model, velocity_lag=None)
    compensated = make_controller("pd-dahl+dob", model=model, velocity_lag=lag.tau)
    return {
        "tuned +dob": score(tuned, summary["scenario"], seeds)[0],
        "+ lag compensation": score(compensated, summary["scenario"], seeds)[0],
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.lag_compensation", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("runs", nargs="+", help="dahl-gym tune run folders")
    add_number(parser, "--rows", 8, "validation rows")
    add_number(parser, "--seeds", 3, "noise seeds on the paper trajectory (sim runs)")
    args = parser.parse_args(argv)
    print("| run | fitted tau (ms) | fitted noise (rad/s) | validation: tuned +dob | + lag compensation | ratio "
          "| dtau1 / pd-dahl's, tuned | with lag comp. | paper: tuned +dob | + lag comp. | ratio |")  # fmt: skip
    print("|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for run in map(Path, args.runs):
        try:
            lag = identified_lag(run)
            v = validation(run, lag, args.rows)
            p = test_trajectory(run, lag, args.seeds)
        except (ValueError, FileNotFoundError, KeyError) as exc:
            parser.error(str(exc))
        base = v["pd-dahl"]["dtau1"]
        tuned, comp = v["tuned +dob"], v["+ lag compensation"]
        paper = (f"{p['tuned +dob']:.4f} | {p['+ lag compensation']:.4f} | {p['+ lag compensation'] / p['tuned +dob']:.2f}"
                 if p else "n/a | n/a | n/a")  # fmt: skip
        print(f"| {run.name} | {lag.tau[0] * 1e3:.2f}, {lag.tau[1] * 1e3:.2f} | {lag.noise[0]:.4f}, {lag.noise[1]:.4f} "
              f"| {tuned['l2t']:.4f} | {comp['l2t']:.4f} | {comp['l2t'] / tuned['l2t']:.2f} | {tuned['dtau1'] / base:.2f} "
              f"| {comp['dtau1'] / base:.2f} | {paper} |", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
