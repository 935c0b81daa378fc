"""What the actor (the 1 kHz loop) and the learner share: plain arrays in shared memory.

No queue and no pickling on the loop's side: the actor writes a transition row, then
bumps a counter; the learner reads the rows below the counter. The policy's weights go
the other way under a sequence lock (the version is odd while the learner writes them).

Layouts (float64 unless said):

* ``transitions`` (capacity, T_WIDTH): obs, action, reward (unscaled), next_obs,
  terminated, cut (the safety envelope ended the episode here), episode index, arm
  sample at the end of the step, the policy version that acted.
* ``episodes`` (capacity, E_WIDTH): kind (0 training, 1 evaluation: on the validation
  reference or the paper trajectory, weights fixed), arm samples at start and end, L2_T
  (rad/s, on the truth if the arm knows it), cut, homing samples after it, deadline misses
  in it, the policy version at its end (an evaluation's: the one it ran).
* ``control`` (C_SIZE,) int64: counters and flags (the ``C_*`` indices).
* ``weights`` (n,) float32: the actor's parameters, flattened (:func:`actor_layout`).
* ``best`` (n,) float32: the weights of the best evaluation episode so far (lowest L2_T;
  written by the actor at that episode's end, ``control[C_BEST_EPISODE]`` names it).
"""

from __future__ import annotations

from dataclasses import dataclass
from multiprocessing import shared_memory

import numpy as np

# control indices
C_TRANSITIONS, C_EPISODES, C_ARM_SAMPLE, C_ACTOR_STATE, C_STOP, C_VERSION, C_LEARNER, C_ACK = range(
    8
)
(
    C_PERIODS_LEARNING,
    C_MISSES_LEARNING,
    C_PERIODS_QUIET,
    C_MISSES_QUIET,
    C_PERIODS_OTHER,
    C_MISSES_OTHER,
) = range(8, 14)
C_CUTS, C_HOMING_SAMPLES, C_FAULT, C_MODE, C_REJECTED_WEIGHTS, C_SKIPPED = range(14, 20)
C_BEST_EPISODE, C_UNSETTLED = (
    20,
    21,
)  # C_BEST_EPISODE: 1 + the index of the evaluation episode whose weights ``best`` holds (0: none yet); C_UNSETTLED: homings ended unsettled
C_SIZE = 24

# actor states
ACTOR_STARTING, ACTOR_RUNNING, ACTOR_DONE, ACTOR_FAILED = 0, 1, 2, 3
# learner flags (C_LEARNER): the deadline-miss bins the actor books each period into
LEARNER_IDLE, LEARNER_TRAINING, LEARNER_QUIET = 0, 1, 2
# modes (C_MODE)
MODE_UNKNOWN, MODE_REALTIME, MODE_LOCKSTEP = 0, 1, 2

EPISODE_TRAIN, EPISODE_EVAL = 0, 1


@dataclass(frozen=True)
class Layout:
    obs_size: int
    n_weights: int
    capacity: int  # transitions
    episode_capacity: int

    @property
    def t_width(self) -> int:
        return 2 * self.obs_size + 2 + 6

    def columns(self) -> dict[str, slice | int]:
        o = self.obs_size
        return {
            "obs": slice(0, o), "action": slice(o, o + 2), "reward": o + 2, "next_obs": slice(o + 3, 2 * o + 3),
            "terminated": 2 * o + 3, "cut": 2 * o + 4, "episode": 2 * o + 5, "sample": 2 * o + 6, "version": 2 * o + 7,
        }  # fmt: skip


E_KIND, E_START, E_END, E_L2T, E_CUT, E_HOMING, E_MISSES, E_VERSION = range(8)
E_WIDTH = 8


class SharedState:
    """The shared arrays of one fine-tuning run; ``create`` in the learner, ``attach`` in the actor."""

    def __init__(
        self, layout: Layout, blocks: dict[str, shared_memory.SharedMemory], owner: bool
    ) -> None:
        self.layout = layout
        self._blocks = blocks
        self._owner = owner
        self.control = np.ndarray((C_SIZE,), dtype=np.int64, buffer=blocks["control"].buf)
        self.weights = np.ndarray(
            (layout.n_weights,), dtype=np.float32, buffer=blocks["weights"].buf
        )
        self.best = np.ndarray((layout.n_weights,), dtype=np.float32, buffer=blocks["best"].buf)
        self.transitions = np.ndarray(
            (layout.capacity, layout.t_width), dtype=np.float64, buffer=blocks["transitions"].buf
        )
        self.episodes = np.ndarray(
            (layout.episode_capacity, E_WIDTH), dtype=np.float64, buffer=blocks["episodes"].buf
        )

    @classmethod
    def create(cls, layout: Layout) -> SharedState:
        sizes = {
            "control": C_SIZE * 8, "weights": max(layout.n_weights, 1) * 4, "best": max(layout.n_weights, 1) * 4,
            "transitions": layout.capacity * layout.t_width * 8, "episodes": layout.episode_capacity * E_WIDTH * 8,
        }  # fmt: skip
        blocks = {}
        try:
            for name, size in sizes.items():
                blocks[name] = shared_memory.SharedMemory(create=True, size=size)
        except BaseException:
            for b in blocks.values():
                b.close()
                b.unlink()
            raise
        state = cls(layout, blocks, owner=True)
        state.control[:] = 0
        return state

    @property
    def names(self) -> dict[str, str]:
        return {k: b.name for k, b in self._blocks.items()}

    @classmethod
    def attach(cls, layout: Layout, names: dict[str, str]) -> SharedState:
        blocks = {k: shared_memory.SharedMemory(name=n) for k, n in names.items()}
        return cls(layout, blocks, owner=False)

    # --- weights: a sequence lock --------------------------------------------------------
    def publish(self, flat: np.ndarray) -> int:
        """Write new weights (learner side); returns the new (even) version."""
        c = self.control
        c[C_VERSION] += 1  # odd: being written
        self.weights[:] = flat
        c[C_VERSION] += 1
        return int(c[C_VERSION])

    def read_weights(self, out: np.ndarray) -> int:
        """Copy the weights into ``out`` (actor side); their version, or -1 if they were
        being written (try again at the next action)."""
        c = self.control
        before = int(c[C_VERSION])
        if before & 1:
            return -1
        np.copyto(out, self.weights)
        return before if int(c[C_VERSION]) == before else -1

    def close(self) -> None:
        for name in ("control", "weights", "best", "transitions", "episodes"):
            setattr(self, name, None)
        for b in self._blocks.values():
            b.close()
            if self._owner:
                try:
                    b.unlink()
                except FileNotFoundError:
                    pass
        self._blocks = {}


def actor_layout(shapes: list[tuple[int, int]]) -> int:
    """Parameters of an actor whose dense layers are ``shapes`` [(out, in), ...]: weights
    (row-major) then bias, layer after layer."""
    return sum(o * i + o for o, i in shapes)
