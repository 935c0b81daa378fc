"""Speed measurements behind ``python -m benchmarks``; each returns a rate or a time.

Rates are control steps (1 ms of simulated time, one env) per second of this process's
CPU time (``time.process_time``), the best of ``repeat`` runs: the plant kernel is
single-threaded, so this is the rate per core, and it is less disturbed than wall time
by other jobs on a shared machine. Every implementation is timed in the same run.

Workloads for the plant core (:func:`plant_workload`):

* ``paper``: the torques of the paper's pd-static trial from t = 1 s on, replayed open
  loop from the trial's state at 1 s, each env's torque scaled by its own factor
  1 + 0.1 N(0, 1) so that envs differ: mostly sliding, a velocity reversal of each joint
  every few hundred ms.
* ``random``: i.i.d. N(0, (3, 1)) Nm torques each period: the arm jitters in
  presliding, about a third of the periods contain a velocity reversal (the kernel's
  worst case: those periods are integrated in two pieces).
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from functools import cache
from pathlib import Path

import numpy as np

from dahl_gym.params import SAMPLE_PERIOD

WORKLOADS = ("paper", "random")


def best_rate(run: Callable[[], int], repeat: int = 3) -> float:
    """Best of ``repeat`` calls of ``run()`` (which returns the number of steps it took),
    in steps per CPU second."""
    best = 0.0
    for _ in range(repeat):
        start = time.process_time()
        steps = run()
        elapsed = time.process_time() - start
        best = max(best, steps / max(elapsed, 1e-9))
    return best


#: Start of the paper workload in the pd-static trial (s): past the slow start-up.
PAPER_WORKLOAD_START = 1.0


@cache
def _paper_trial(duration: float):
    from baselines import make_controller
    from dahl_gym.runner import run_trial

    return run_trial(make_controller("pd-static"), duration=duration)


def plant_workload(
    kind: str, num_envs: int, steps: int, seed: int = 0
) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
    """Initial state (q, qdot, z), each (num_envs, 2), and torques (steps, num_envs, 2) Nm
    of a plant benchmark (module docstring)."""
    rng = np.random.default_rng(seed)
    if kind == "random":
        rest = np.zeros((num_envs, 2))
        return (rest, rest, rest), rng.normal(scale=(3.0, 1.0), size=(steps, num_envs, 2))
    if kind == "paper":
        first = int(round(PAPER_WORKLOAD_START * 1e3))
        trial = _paper_trial(round((first + steps) * SAMPLE_PERIOD, 3))
        state = tuple(np.repeat(x[first], num_envs, axis=0) for x in (trial.q, trial.qdot, trial.z))
        scale = 1.0 + 0.1 * rng.normal(size=(1, num_envs, 1))
        return state, np.ascontiguousarray(trial.torque[first : first + steps] * scale)
    raise ValueError(f"unknown workload {kind!r}; valid: {', '.join(WORKLOADS)}")


def plant_rate(
    make_plant: Callable[[int], object], num_envs: int, steps: int, workload: str, repeat: int = 3
) -> float:
    """Control steps per CPU second of ``make_plant(num_envs).step`` on a workload
    (``steps * num_envs`` per run), each run from the workload's initial state."""
    state, torques = plant_workload(workload, num_envs, steps)
    plant = make_plant(num_envs)
    plant.step(torques[0])  # compile / warm up

    def run() -> int:
        plant.q[...], plant.qdot[...], plant.z[...] = state
        for torque in torques:
            plant.step(torque)
        return steps * num_envs

    return best_rate(run, repeat)


def rollout_rate(num_envs: int, steps: int, workload: str, repeat: int = 3) -> float:
    """Control steps per CPU second of one compiled :meth:`ArmPlant.rollout` call."""
    from dahl_gym.plant import ArmPlant

    state, torques = plant_workload(workload, num_envs, steps)
    plant = ArmPlant(num_envs=num_envs)
    plant.rollout(torques[:1])

    def run() -> int:
        plant.reset(*state)
        plant.rollout(torques)
        return steps * num_envs

    return best_rate(run, repeat)


def solve_ivp_rate(steps: int, workload: str, repeat: int = 3, method: str = "RK45") -> float:
    """Control steps per CPU second of ``scipy.integrate.solve_ivp`` called once per
    period with the torque held: what a user would write for one env (see scipy_plant)."""
    from .scipy_plant import ScipyArmPlant

    return plant_rate(lambda n: ScipyArmPlant(method=method), 1, steps, workload, repeat)


# --- Gymnasium -----------------------------------------------------------------------
def seeded_actions(env, count: int) -> list:
    """``count`` random actions of ``env`` (a single or a vector env), drawn before timing:
    the env reset with seed 0, its action space seeded 0, one warm-up step taken."""
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(count)]
    env.step(actions[0])
    return actions


def gym_env_rate(env_id: str, steps: int, repeat: int = 3, **kwargs) -> float:
    """``env.step`` per CPU second of ``gym.make(env_id)`` with random actions (drawn
    before timing, seeded), resetting at the end of each episode."""
    import gymnasium as gym

    env = gym.make(env_id, **kwargs)
    actions = seeded_actions(env, min(steps, 1000))

    def run() -> int:
        for k in range(steps):
            _, _, terminated, truncated, _ = env.step(actions[k % len(actions)])
            if terminated or truncated:
                env.reset()
        return steps

    try:
        return best_rate(run, repeat)
    finally:
        env.close()


def gym_vector_rate(env_id: str, num_envs: int, steps: int, repeat: int = 3) -> float:
    """Per-env steps per CPU second of ``gym.make_vec(env_id, num_envs)`` (the id's
    vector entry point; autoreset inside), random actions drawn before timing."""
    import gymnasium as gym

    envs = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point")
    actions = seeded_actions(envs, min(steps, 200))

    def run() -> int:
        for k in range(steps):
            envs.step(actions[k % len(actions)])
        return steps * num_envs

    try:
        return best_rate(run, repeat)
    finally:
        envs.close()


def dahl_env_ids() -> dict[str, str]:
    """``{"direct": id, "residual": id}`` of the registered dahl-gym envs.

    Raises ImportError / LookupError (with the reason) when they are not available.
    """
    import dahl_gym

    ids = tuple(getattr(dahl_gym, "ENV_IDS", ()))
    if not ids:
        raise LookupError("dahl_gym.ENV_IDS is empty or missing")
    residual = [i for i in ids if "residual" in i.lower()]
    direct = [i for i in ids if "residual" not in i.lower()]
    if not residual or not direct:
        raise LookupError(f"need a direct and a residual id, got {ids}")
    return {"direct": direct[0], "residual": residual[0]}


# --- reproduce -----------------------------------------------------------------------
def command_time(args: list[str], cache_dir: Path, cwd: Path | None = None) -> tuple[float, float]:
    """(wall s, CPU s) of ``python args...`` in a subprocess with ``NUMBA_CACHE_DIR=cache_dir``.

    A fresh ``cache_dir`` makes numba compile everything (cold); a second run with the
    same one loads the cache (warm). Raises RuntimeError with the end of stderr on failure.
    """
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache_dir))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run([sys.executable, *args], env=env, cwd=cwd, capture_output=True, text=True)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise RuntimeError(
            f"exit code {done.returncode}: {done.stderr.strip().splitlines()[-1:] or ''}"
        )
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def reproduce_times(quick: bool = False) -> dict[str, tuple[float, float]]:
    """``{"cold": (wall, cpu), "warm": (wall, cpu)}`` of ``dahl-gym reproduce`` (into a
    temporary folder, with a fresh numba cache for the cold run). ``quick`` times
    ``dahl-gym --help`` instead (the same machinery, no trials)."""
    with tempfile.TemporaryDirectory(prefix="dahl-gym-bench-") as tmp:
        tmp = Path(tmp)
        args = (
            ["-m", "dahl_gym_cli", "--help"]
            if quick
            else ["-m", "dahl_gym_cli", "reproduce", "--out", str(tmp / "out")]
        )
        cold = command_time(args, tmp / "numba-cache")
        warm = command_time(args, tmp / "numba-cache")
    return {"cold": cold, "warm": warm}


def evaluation_times(entries: int, seeds: int, scenario: str = "lab") -> dict[str, float]:
    """CPU seconds of ``dahl-gym evaluate``'s scoring of the baselines ``entries`` on
    ``scenario`` for ``seeds`` seeds: one trial per seed (the previous way) and one batched
    trial (the way it runs now), same results bit for bit (tests/test_evaluation.py)."""
    from agents.evaluation import EVAL_SEED_BASE, baseline_entries, score, score_entry
    from dahl_gym.scenarios import get_scenario

    chosen = baseline_entries(
        ["id-static", "id-dahl", "pd-static", "pd-dahl", "pd-dahl+dob"][:entries]
    )
    sc = get_scenario(scenario)
    score_entry(chosen[0], sc, 1)  # compile / warm up
    start = time.process_time()
    for entry in chosen:
        [score(entry.controller(i), sc, EVAL_SEED_BASE + i) for i in range(seeds)]
    serial = time.process_time() - start
    start = time.process_time()
    for entry in chosen:
        score_entry(entry, sc, seeds)
    return {"serial": serial, "batched": time.process_time() - start}
