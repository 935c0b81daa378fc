"""The paper's comparison: the four controllers on one rig, one table.

Used by ``dahl-gym reproduce``; importable for notebooks::

    from baselines.compare import compare_baselines, format_table
    results = compare_baselines("lab")          # any scenario name, file or Scenario
    print(format_table(results))

The controllers keep the paper's nominal model and gains in every scenario; only the
rig changes. L2_T and peaks are on the true velocity error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dahl_gym.metrics import improvement_percent
from dahl_gym.params import SAMPLE_PERIOD, PlantParams
from dahl_gym.plant import DEFAULT_SUBSTEPS
from dahl_gym.rig import Rig
from dahl_gym.runner import Trial, run_trial
from dahl_gym.scenarios import Scenario

from . import CONTROLLERS, make_controller

#: The paper's hardware results (Section 4): peak |w~| in deg/s, and L2_T improvements.
PAPER_PEAKS_DEG_S = {
    "id-static": (5.55, 42.2),
    "id-dahl": (5.12, 27.24),
    "pd-static": (9.6, 17.3),
    "pd-dahl": (5.92, 11.33),
}
PAPER_IMPROVEMENT_PERCENT = {"id": 27.3, "pd": 11.6}


@dataclass(frozen=True)
class Comparison:
    """Results of the four controllers on one rig (one draw of a randomized scenario)."""

    scenario: Scenario
    trials: dict[str, Trial]
    seed: int | None = 0
    truth: PlantParams | None = None

    def l2t(self, name: str) -> float:
        return float(self.trials[name].l2t()[0])

    def peaks(self, name: str) -> list[float]:
        return self.trials[name].peaks_deg_s()[0].tolist()

    def improvement(self, structure: str) -> float:
        """Percent by which ``{structure}-dahl`` has lower L2_T than ``{structure}-static``."""
        return improvement_percent(self.l2t(f"{structure}-static"), self.l2t(f"{structure}-dahl"))

    def to_dict(self) -> dict:
        """results.json: scenario name, its full parameter set, the truth plant, the results."""
        return {
            "scenario": self.scenario.name,
            "scenario_parameters": self.scenario.to_dict(),
            "seed": self.seed,
            "truth_plant": _plant_dict(self.truth) if self.truth is not None else None,
            "controllers": {
                n: {"l2t": self.l2t(n), "peak_deg_s": self.peaks(n)} for n in self.trials
            },
            "improvement_percent": {s: self.improvement(s) for s in ("id", "pd")},
            "paper_hardware": {
                "peak_deg_s": {k: list(v) for k, v in PAPER_PEAKS_DEG_S.items()},
                "improvement_percent": PAPER_IMPROVEMENT_PERCENT,
            },
        }


def _plant_dict(params: PlantParams) -> dict:
    """PlantParams as plain nested values (absolute SI values of the truth plant at t = 0)."""
    from dataclasses import asdict

    return asdict(params)


def compare_baselines(
    scenario: Scenario | str | PlantParams = "paper",
    substeps: int = DEFAULT_SUBSTEPS,
    seed: int | None = 0,
    model=None,
) -> Comparison:
    """Run the four controllers (paper gains, paper model) on ``scenario`` for the 10 s trial.

    scenario: a Scenario, a registered name, a scenario file, or a PlantParams (ideal
    sensing and actuation). seed: randomized draws and noise; every controller gets the
    same seed, so the same rig. Raises ParameterError (a ValueError) for a bad scenario.
    model: the controllers' model (a ``model.yaml`` path or an IdentifiedModel,
    docs/identification.md); default the scenario's ``base_model``, else the paper's.
    """
    rig = Rig(
        scenario, num_envs=1, substeps=substeps, rng=seed
    )  # resolves the scenario and its draw
    rig_scenario = scenario if isinstance(scenario, PlantParams) else rig.scenario
    if model is None:
        model = rig.scenario.base_model
    trials = {
        name: run_trial(
            make_controller(name, model=model), rig_scenario, substeps=substeps, seed=seed
        )
        for name in CONTROLLERS
    }
    return Comparison(scenario=rig.scenario, trials=trials, seed=seed, truth=rig.truth_params(0))


def format_table(result: Comparison) -> str:
    """Markdown table: L2_T, peaks beside the paper's hardware peaks, improvements."""
    lines = [
        f"Scenario: {result.scenario.name}"
        + (f" (seed {result.seed})" if result.scenario.randomized else ""),
        "",
        "| controller | L2_T (rad/s) | peak w~1 (deg/s) | peak w~2 (deg/s) | paper peak w~1 | paper peak w~2 |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for name in result.trials:
        p1, p2 = result.peaks(name)
        h1, h2 = PAPER_PEAKS_DEG_S[name]
        lines.append(f"| {name} | {result.l2t(name):.5f} | {p1:.3f} | {p2:.3f} | {h1} | {h2} |")
    lines += [
        "",
        "| L2_T improvement of Dahl over static | simulated | paper (hardware) |",
        "|---|---:|---:|",
    ]
    for structure, label in (("id", "inverse dynamics"), ("pd", "PD+")):
        lines.append(
            f"| {label} | {result.improvement(structure):.1f} % | {PAPER_IMPROVEMENT_PERCENT[structure]} % |"
        )
    return "\n".join(lines)


def torque_ramp_response(
    duration: float = 4.0, slope: float = 0.5
) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray]:
    """Velocity of the elbow joint under ``tau = slope t`` (paper Fig. 1), Dahl vs static.

    The elbow is isolated (no coupling, no gravity: the motor on the bench). The
    static Coulomb + viscous model with stiction is the Dahl model in the limit of
    a rigid bristle, so it is simulated by the same plant with sigma0 = 1e6 Nm/rad.
    Returns t (T,) s, {model: velocity (T,) rad/s}, torque (T,) Nm.
    """
    from dataclasses import replace

    from dahl_gym.params import ArmParams
    from dahl_gym.plant import ArmPlant

    bench = ArmParams(coupling=0.0, gravity=0.0)
    dahl = PlantParams(arm=bench)
    rigid = PlantParams(arm=bench, friction=replace(dahl.friction, sigma0=(1e6, 1e6)))
    steps = int(round(duration / SAMPLE_PERIOD))
    t = np.arange(1, steps + 1) * SAMPLE_PERIOD
    torque = np.zeros((steps, 1, 2))
    torque[:, 0, 1] = slope * (t - SAMPLE_PERIOD)
    velocities = {}
    for label, params, substeps in (
        ("Dahl model", dahl, DEFAULT_SUBSTEPS),
        ("static model (Coulomb + viscous)", rigid, 64),
    ):
        plant = ArmPlant(params, substeps=substeps)
        _, qdot, _ = plant.rollout(torque)
        velocities[label] = qdot[:, 0, 1]
    return t, velocities, torque[:, 0, 1]
