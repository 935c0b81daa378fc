"""The envs' one contact point with :mod:`dahl_gym.scenarios` and :class:`dahl_gym.rig.Rig`.

Everything the environments need from the rig and the scenarios goes through
:class:`ScenarioAdapter`, so a change there is absorbed here.

Random streams. Each env row owns a generator (the single env's ``np_random``). At every
reset a row draws one 63-bit seed from it; the rig's generator for that row's scenario
draws and sensor noise is ``default_rng(seed)``. So the row's own stream advances by a
fixed amount per episode whatever the rig consumes, and a zero-residual episode can be
replayed exactly by ``run_trial(..., seed=default_rng(seed))``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..rig import Rig
from ..scenarios import Scenario, get_scenario

_SEED_BOUND = 2**63


class ScenarioAdapter:
    """A resolved scenario: builds rigs, resets rows with per-row draws, replays trials.

    scenario: a registered name (``"paper"``, ``"lab"``, ``"randomized"``), a path to a
    ``.yaml``/``.toml`` scenario file, or a :class:`dahl_gym.scenarios.Scenario`.
    Unknown names and bad files raise ``ValueError`` naming the problem.
    """

    def __init__(self, scenario: str | Scenario = "paper") -> None:
        if not isinstance(scenario, (str, Scenario)) and not hasattr(scenario, "__fspath__"):
            raise ValueError(
                f"scenario must be a name, a scenario file path or a Scenario, got {scenario!r}"
            )
        self.scenario = get_scenario(scenario)
        self.name = self.scenario.name

    def __repr__(self) -> str:
        return f"ScenarioAdapter({self.name!r})"

    def torque_limit(self) -> np.ndarray | None:
        """The scenario's (nominal) saturation per joint (2,) Nm, or None when unlimited."""
        limit = self.scenario.actuation.torque_limit
        return None if limit is None else np.asarray(limit, dtype=np.float64)

    def make_rig(self, num_envs: int) -> Rig:
        """The scenario's simulated rig of ``num_envs`` rows (an :class:`~dahl_gym.arm.Arm`)."""
        return Rig(self.scenario, num_envs=num_envs, rng=0)

    def reset_rows(self, arm, rows: np.ndarray, rngs: Sequence[np.random.Generator], seeds: np.ndarray,
                   periods: int | None = None) -> None:  # fmt: skip
        """Reset ``rows`` of ``arm`` at rest at q = 0; ``seeds[i]`` gets row i's new rig seed.

        Each reset row's scenario draws and sensor-noise key come from its own
        ``default_rng(seeds[i])`` only (the rig's per-row seeds), so a batch row equals a
        single env whatever the rest of the batch does. periods: the episode's length (a
        real-time arm side ends the episode by itself there).
        """
        index = np.flatnonzero(rows)
        for i in index:
            seeds[i] = rngs[i].integers(_SEED_BOUND)
        if len(index):
            arm.reset(mask=rows, seed=[int(seeds[i]) for i in index], periods=periods)

    def trial(self, controller, duration: float, seed: int):
        """``run_trial`` of ``controller`` on this scenario and the paper trajectory, rig seed ``seed``."""
        from ..runner import run_trial

        return run_trial(
            controller, self.scenario, duration=duration, seed=np.random.default_rng(int(seed))
        )
