"""The paper's comparison: the four controllers on one setup, one table.

Used by ``dahl-gym reproduce``; importable for notebooks::

    from baselines.compare import compare_baselines, format_table
    results = compare_baselines()
    print(format_table(results))
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dahl_gym.metrics import improvement_percent
from dahl_gym.params import PlantParams
from dahl_gym.plant import DEFAULT_SUBSTEPS
from dahl_gym.rollout import Trial, run_trial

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
    """Results of the four controllers on one plant."""

    scenario: str
    trials: dict[str, Trial]

    def l2t(self, name: str) -> float:
        return float(self.trials[name].l2t()[0])

    def peaks(self, name: str) -> list[float]:
        return self.trials[name].peaks_deg_s()[0].tolist()

    def improvement(self, structure: str) -> float:
        """Percent by which ``{structure}-dahl`` has lower L2_T than ``{structure}-static``."""
        return improvement_percent(self.l2t(f"{structure}-static"), self.l2t(f"{structure}-dahl"))

    def to_dict(self) -> dict:
        return {
            "scenario": self.scenario,
            "controllers": {n: {"l2t": self.l2t(n), "peak_deg_s": self.peaks(n)} for n in self.trials},
            "improvement_percent": {s: self.improvement(s) for s in ("id", "pd")},
        }


def compare_baselines(
    params: PlantParams = PlantParams(), scenario: str = "paper", substeps: int = DEFAULT_SUBSTEPS
) -> Comparison:
    """Run the four controllers (paper gains) on ``params`` for the paper's 10 s trial."""
    trials = {name: run_trial(make_controller(name), params, substeps=substeps) for name in CONTROLLERS}
    return Comparison(scenario=scenario, trials=trials)


def format_table(result: Comparison) -> str:
    """Markdown table: L2_T, peaks beside the paper's hardware peaks, improvements."""
    lines = [
        f"Scenario: {result.scenario}",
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
        lines.append(f"| {label} | {result.improvement(structure):.1f} % | {PAPER_IMPROVEMENT_PERCENT[structure]} % |")
    return "\n".join(lines)


def torque_ramp_response(duration: float = 4.0, slope: float = 0.5) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray]:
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
    steps = int(round(duration / 1e-3))
    t = np.arange(1, steps + 1) * 1e-3
    torque = np.zeros((steps, 1, 2))
    torque[:, 0, 1] = slope * (t - 1e-3)
    velocities = {}
    for label, params, substeps in (("Dahl model", dahl, DEFAULT_SUBSTEPS), ("static model (Coulomb + viscous)", rigid, 64)):
        plant = ArmPlant(params, substeps=substeps)
        _, qdot, _ = plant.rollout(torque)
        velocities[label] = qdot[:, 0, 1]
    return t, velocities, torque[:, 0, 1]
