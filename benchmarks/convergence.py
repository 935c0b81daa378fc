"""Convergence study of the plant sub-stepping (issue: simulator core).

For each sub-step count N, every controller's L2_T on the paper's trial is compared
with a run at 16 N sub-steps. Prints a Markdown table; run with

    python -m benchmarks.convergence [--substeps 1 2 3 4 6 8]
"""

from __future__ import annotations

import argparse

from baselines import CONTROLLERS, make_controller
from dahl_gym.params import PlantParams
from dahl_gym.rollout import run_trial


def convergence_table(substeps=(1, 2, 3, 4, 6, 8), params: PlantParams = PlantParams(), duration: float = 10.0) -> str:
    lines = [
        "| sub-steps per 1 ms | " + " | ".join(f"{n} L2_T err vs 16x" for n in CONTROLLERS) + " |",
        "|---:|" + "---:|" * len(CONTROLLERS),
    ]
    for n in substeps:
        cells = []
        for name in CONTROLLERS:
            coarse = run_trial(make_controller(name), params, duration=duration, substeps=n).l2t()[0]
            fine = run_trial(make_controller(name), params, duration=duration, substeps=16 * n).l2t()[0]
            cells.append(f"{100 * (coarse / fine - 1):+.3f} %")
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--substeps", type=int, nargs="+", default=[1, 2, 3, 4, 6, 8])
    parser.add_argument("--duration", type=float, default=10.0, help="trial length in s (default 10)")
    args = parser.parse_args(argv)
    print(convergence_table(args.substeps, duration=args.duration))


if __name__ == "__main__":
    main()
