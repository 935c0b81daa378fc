"""Convergence and accuracy of the plant integrator on the paper's trial, on every rig.

The studies run the four controllers (paper gains) for the paper's 10 s trial:

* :func:`convergence_table`: L2_T at N sub-steps against a run at 16 N sub-steps on the
  paper plant (ideal sensing).
* :func:`rig_table`: the criterion of ``docs/physics.md`` on every rig of :data:`RIGS`
  (``paper``, ``lab``, randomized draws, ``rig-a``, ``rig-b``, each with its own sensing
  and actuation): L2_T at the default against a 16x finer run, every controller within
  0.5 %, beside the previous default (no sub-stepping in the Stribeck band).
* :func:`accuracy_table`: the L2_T error of each integrator setting in :data:`SETTINGS`
  against a converged reference (the current scheme at 64 sub-steps), with the previous
  scheme at 256 sub-steps as an independent check of the reference;
  :func:`rig_accuracy` does the same on the rigs (``python -m benchmarks`` prints it
  beside each setting's speed).

:func:`open_loop_table` adds regimes the paper run does not cover: open-loop torque
sequences (the two workloads of :mod:`benchmarks.speed`) on the paper's plant and on the
``lab`` scenario's truth plant (LuGre/Stribeck friction, position dependence, ripple).

Run with::

    python -m benchmarks.convergence [--substeps 1 2 3 4 6 8] [--duration 10] [--rigs] [--accuracy] [--open-loop]
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from baselines import CONTROLLERS, make_controller
from dahl_gym.arm import MEAS_TRUTH, Arm, Measurement
from dahl_gym.cli_options import add_flag, add_number
from dahl_gym.params import EPISODE_DURATION, PlantParams
from dahl_gym.plant import DEFAULT_SUBSTEPS, STRIBECK_REFINE, ArmPlant
from dahl_gym.rig import Rig
from dahl_gym.runner import run_trial
from dahl_gym.scenarios import SCENARIO_DATA

from . import cli_parser
from .legacy_plant import LEGACY_SUBSTEPS, LegacyArmPlant

#: Sub-steps of the converged reference (the current scheme; 64 and 256 agree to 1e-10).
REFERENCE_SUBSTEPS = 64

#: The integrator settings offered, by label: plant factories ``make(num_envs)`` (paper
#: params; ``set_params`` gives another plant). The previous default (one sub-step
#: everywhere) and more sub-steps everywhere are the alternatives to the default's
#: sub-stepping in the Stribeck band; the previous scheme for comparison.
SETTINGS: dict[str, Callable[[int], ArmPlant]] = {
    f"{DEFAULT_SUBSTEPS} sub-step per 1 ms, {STRIBECK_REFINE}x in the Stribeck band (default)": lambda n: (
        ArmPlant(num_envs=n)
    ),
    f"{DEFAULT_SUBSTEPS} sub-step per 1 ms everywhere (previous default)": lambda n: ArmPlant(
        num_envs=n, stribeck_refine=1
    ),
    "2 sub-steps per 1 ms everywhere": lambda n: ArmPlant(
        num_envs=n, substeps=2, stribeck_refine=1
    ),
    "4 sub-steps per 1 ms everywhere": lambda n: ArmPlant(
        num_envs=n, substeps=4, stribeck_refine=1
    ),
    f"previous scheme, {LEGACY_SUBSTEPS} sub-steps (old default)": lambda n: LegacyArmPlant(
        num_envs=n, substeps=LEGACY_SUBSTEPS
    ),
}

#: Seeds of the randomized draws in the rig study. Seed 4 draws a strong, wide Stribeck
#: effect at the shoulder (fs/fc 1.75, vs 0.2 rad/s): with one sub-step everywhere, the
#: worst of seeds 0-17 (id-static +0.51 %).
RANDOMIZED_SEEDS = (0, 1, 2, 3, 4, 5)

#: The rigs of the study, by label: (scenario, seed of its draws and noise).
RIGS: dict[str, tuple] = {
    "paper": ("paper", 0),
    "lab": ("lab", 0),
    **{f"randomized, seed {seed}": ("randomized", seed) for seed in RANDOMIZED_SEEDS},
    "rig-a": (SCENARIO_DATA / "rig-a.yaml", 0),
    "rig-b": (SCENARIO_DATA / "rig-b.yaml", 0),
}


class PlantArm(Arm):
    """One plant object (an :class:`ArmPlant`, or anything with its ``q``, ``qdot``, ``z`` and
    ``step``) as an :class:`~dahl_gym.arm.Arm` with ideal sensing: the measurement is the
    plant's state, the applied torque the command (no actuation)."""

    knows_truth = True

    def __init__(self, plant: ArmPlant) -> None:
        self.plant, self.dt, self.num_envs = plant, plant.dt, plant.num_envs
        self.name = type(plant).__name__
        n = plant.num_envs
        self._applied = np.zeros((n, 2))
        ints = lambda value: np.full(n, value, dtype=np.int64)  # noqa: E731
        self.current = Measurement(
            sample=ints(0),
            time=np.zeros(n),
            q=plant.q,
            qdot=plant.qdot,
            applied_torque=self._applied,
            state=ints(1),
            fault=ints(0),
            flags=ints(MEAS_TRUTH),
            true_q=plant.q,
            true_qdot=plant.qdot,
        )

    def reset(self, q0=None, seed=None, mask=None, periods=None) -> Measurement:
        """At rest at ``q0`` (default 0), sample 0 (seed: ideal sensing draws nothing)."""
        self.plant.q[...] = 0.0 if q0 is None else q0
        self.plant.qdot[...] = 0.0
        self.plant.z[...] = 0.0
        self._applied[...] = 0.0
        self.current.sample[...] = 0
        self.current.time[...] = 0.0
        return self.measure()

    def apply(self, torque) -> np.ndarray:
        self._applied[...] = torque
        self.plant.step(self._applied)
        self.current.sample[...] += 1
        self.current.time[...] = self.current.sample * self.dt
        return self._applied.copy()


def paper_l2t(controller: str, plant: ArmPlant, duration: float = EPISODE_DURATION) -> float:
    """L2_T (rad/s, eq. 30) of ``controller`` (paper gains) on ``plant`` (1 env, put at rest
    at q = 0) with ideal sensing: :func:`dahl_gym.runner.run_trial` on :class:`PlantArm`, for
    any plant object with ``step`` (tested to give the L2_T of the ``paper`` scenario)."""
    trial = run_trial(make_controller(controller), PlantArm(plant), duration=duration)
    return float(trial.l2t()[0])


def rig_l2t(
    controller: str,
    scenario,
    seed: int = 0,
    substeps: int = DEFAULT_SUBSTEPS,
    stribeck_refine: int = STRIBECK_REFINE,
    duration: float = EPISODE_DURATION,
) -> float:
    """L2_T (rad/s) of ``controller`` on one rig of ``scenario`` (its sensing, actuation
    and draws from ``seed``) with the plant at ``substeps`` and ``stribeck_refine``."""
    rig = Rig(scenario, num_envs=1, substeps=substeps, rng=seed)
    rig.plant.stribeck_refine = stribeck_refine
    return float(run_trial(make_controller(controller), rig, duration=duration, seed=seed).l2t()[0])


def rig_convergence(
    rigs: dict[str, tuple] = RIGS,
    substeps: int = DEFAULT_SUBSTEPS,
    stribeck_refine: int = STRIBECK_REFINE,
    duration: float = EPISODE_DURATION,
) -> dict[str, dict[str, float]]:
    """``{rig: {controller: L2_T at substeps / L2_T at 16 substeps - 1}}`` (fractions);
    both runs with the same ``stribeck_refine``: the criterion of docs/physics.md."""
    return {
        label: {
            name: rig_l2t(name, scenario, seed, substeps, stribeck_refine, duration)
            / rig_l2t(name, scenario, seed, 16 * substeps, stribeck_refine, duration)
            - 1.0
            for name in CONTROLLERS
        }
        for label, (scenario, seed) in rigs.items()
    }


def rig_table(rigs: dict[str, tuple] = RIGS, duration: float = EPISODE_DURATION) -> str:
    """Markdown: per rig, every controller's L2_T at the default against a 16x finer run,
    beside the previous default (one sub-step everywhere, ``stribeck_refine=1``)."""
    settings = {"previous default": 1, "default": STRIBECK_REFINE}
    errors = {
        label: rig_convergence(rigs, DEFAULT_SUBSTEPS, refine, duration)
        for label, refine in settings.items()
    }
    lines = [
        f"| rig | plant setting | {' | '.join(CONTROLLERS)} | worst |",
        "|---|---|" + "---:|" * (len(CONTROLLERS) + 1),
    ]
    for rig in rigs:
        for label in settings:
            row = errors[label][rig]
            cells = " | ".join(f"{100 * row[name]:+.3f} %" for name in CONTROLLERS)
            lines.append(
                f"| {rig} | {label} | {cells} | {100 * max(map(abs, row.values())):.3f} % |"
            )
    return "\n".join(lines)


def rig_accuracy(
    settings: dict[str, Callable[[int], ArmPlant]] = SETTINGS,
    rigs: dict[str, tuple] = RIGS,
    duration: float = EPISODE_DURATION,
) -> dict[str, dict[str, float | None]]:
    """``{setting: {rig: worst |relative L2_T error| over the controllers}}`` against the
    default scheme at :data:`REFERENCE_SUBSTEPS` on the same rig; None for a setting that
    is not an :class:`ArmPlant` (the previous scheme cannot run a lab rig)."""
    reference = {
        rig: {
            name: rig_l2t(name, scenario, seed, REFERENCE_SUBSTEPS, STRIBECK_REFINE, duration)
            for name in CONTROLLERS
        }
        for rig, (scenario, seed) in rigs.items()
    }
    out: dict[str, dict[str, float | None]] = {}
    for label, make in settings.items():
        plant = make(1)
        out[label] = {}
        for rig, (scenario, seed) in rigs.items():
            if not isinstance(plant, ArmPlant):
                out[label][rig] = None
                continue
            out[label][rig] = max(
                abs(
                    rig_l2t(name, scenario, seed, plant.substeps, plant.stribeck_refine, duration)
                    / reference[rig][name]
                    - 1.0
                )
                for name in CONTROLLERS
            )
    return out


def reference_l2t(duration: float = EPISODE_DURATION) -> dict[str, float]:
    """Converged L2_T per controller: the current scheme at :data:`REFERENCE_SUBSTEPS`."""
    return {
        name: paper_l2t(name, ArmPlant(substeps=REFERENCE_SUBSTEPS), duration)
        for name in CONTROLLERS
    }


def accuracy(
    settings: dict[str, Callable[[int], ArmPlant]] = SETTINGS, duration: float = EPISODE_DURATION
) -> dict[str, dict[str, float]]:
    """``{setting: {controller: relative L2_T error against the reference}}``, as fractions."""
    reference = reference_l2t(duration)
    return {
        label: {
            name: paper_l2t(name, make(1), duration) / reference[name] - 1.0 for name in CONTROLLERS
        }
        for label, make in settings.items()
    }


def accuracy_table(duration: float = EPISODE_DURATION) -> str:
    """Markdown: each setting's L2_T error per controller, against the converged reference,
    and the previous scheme at 256 sub-steps as a check of the reference."""
    settings = dict(SETTINGS)
    settings["check: previous scheme, 256 sub-steps"] = lambda n: LegacyArmPlant(
        num_envs=n, substeps=256
    )
    errors = accuracy(settings, duration)
    lines = [
        f"| integrator setting | {' | '.join(CONTROLLERS)} | worst |",
        "|---|" + "---:|" * (len(CONTROLLERS) + 1),
    ]
    for label, row in errors.items():
        cells = [f"{100 * row[name]:+.3f} %" for name in CONTROLLERS]
        lines.append(
            f"| {label} | {' | '.join(cells)} | {100 * max(map(abs, row.values())):.3f} % |"
        )
    return "\n".join(lines)


def open_loop_error(
    make: Callable[[int], ArmPlant], params: PlantParams, workload: str, num_envs: int, steps: int
) -> float:
    """RMS velocity error over an open-loop run, relative to the RMS velocity, against the
    current scheme at :data:`REFERENCE_SUBSTEPS` (a fraction)."""
    from .speed import plant_workload

    state, torques = plant_workload(workload, num_envs, steps)
    runs = []
    for plant in (make(num_envs), ArmPlant(num_envs=num_envs, substeps=REFERENCE_SUBSTEPS)):
        plant.set_params(params)
        plant.q[...], plant.qdot[...], plant.z[...] = state
        qdot = np.empty_like(torques)
        for t, torque in enumerate(torques):
            plant.step(torque)
            qdot[t] = plant.qdot
        runs.append(qdot)
    return float(np.sqrt(np.mean((runs[0] - runs[1]) ** 2) / np.mean(runs[1] ** 2)))


def open_loop_table(num_envs: int = 32, steps: int = 2000) -> str:
    """Markdown: :func:`open_loop_error` of each setting, per plant and workload."""
    from .speed import WORKLOADS

    plants = {"paper (Dahl)": PlantParams()}
    try:
        from dahl_gym.scenarios import get_scenario

        plants["lab truth (LuGre, Stribeck, ripple)"] = get_scenario("lab").truth_params()
        plants["rig-a truth (strong, wide Stribeck)"] = get_scenario(
            SCENARIO_DATA / "rig-a.yaml"
        ).truth_params()
    except Exception as exc:  # the scenarios are written elsewhere
        print(f"(lab scenario not available: {exc})")
    lines = [f"| plant, torques | {' | '.join(SETTINGS)} |", "|---|" + "---:|" * len(SETTINGS)]
    for label, params in plants.items():
        for workload in WORKLOADS:
            cells = [
                f"{100 * open_loop_error(make, params, workload, num_envs, steps):.3f} %"
                for make in SETTINGS.values()
            ]
            lines.append(f"| {label}, {workload} | {' | '.join(cells)} |")
    return "\n".join(lines)


def convergence_table(
    substeps=(1, 2, 3, 4, 6, 8),
    params: PlantParams = PlantParams(),
    duration: float = EPISODE_DURATION,
) -> str:
    """Markdown: every controller's L2_T at N sub-steps relative to 16 N (run_trial)."""
    lines = [
        "| sub-steps per 1 ms | " + " | ".join(f"{n} L2_T err vs 16x" for n in CONTROLLERS) + " |",
        "|---:|" + "---:|" * len(CONTROLLERS),
    ]
    for n in substeps:
        cells = []
        for name in CONTROLLERS:
            coarse = run_trial(make_controller(name), params, duration=duration, substeps=n).l2t()[
                0
            ]
            fine = run_trial(
                make_controller(name), params, duration=duration, substeps=16 * n
            ).l2t()[0]
            cells.append(f"{100 * (coarse / fine - 1):+.4f} %")
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = cli_parser("benchmarks.convergence", __doc__)
    parser.add_argument("--substeps", type=int, nargs="+", default=[1, 2, 3, 4, 6, 8])
    add_number(parser, "--duration", EPISODE_DURATION, "trial length in s")
    add_flag(
        parser, "--rigs", "also print the criterion on every rig (lab, randomized, rig-a, rig-b)"
    )
    add_flag(parser, "--accuracy", "also print the errors against the converged reference")
    add_flag(parser, "--open-loop", "also print open-loop velocity errors (paper and lab plants)")
    args = parser.parse_args(argv)
    print(convergence_table(args.substeps, duration=args.duration))
    if args.rigs:
        print()
        print(rig_table(duration=args.duration))
    if args.accuracy:
        print()
        print(accuracy_table(args.duration))
    if args.open_loop:
        print()
        print(open_loop_table())


if __name__ == "__main__":
    main()
