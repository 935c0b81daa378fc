"""The sanity suite for any registered arm env id (``dahl-gym check`` and pytest).

    from dahl_gym.envs.checks import assert_env_ok, run_checks
    assert_env_ok("DahlArmResidual-v0", scenario="lab")      # raises AssertionError with a report
    results = run_checks(["DahlArmTorque-v0"])               # list of CheckResult

Each check passes, fails with a message, is skipped with the reason when it could not run
(a missing optional dependency, or an env that never reaches what the check measures), or
does not apply to the id (``n/a``, e.g. residual checks on the direct-torque env). A skip
is not a pass: ``dahl-gym check`` exits 1 on a skip unless ``--allow-skip`` is given, and
:func:`assert_env_ok` raises on one unless ``allow_skip=True``.

Checks:

1. ``gymnasium_check_env``: :func:`gymnasium.utils.env_checker.check_env` on the unwrapped
   env, every warning an error.
2. ``sb3_check_env``: stable-baselines3's ``check_env`` (skipped if SB3 is not installed).
3. ``determinism``: two envs seeded alike, the same actions, bit-identical outputs,
   across an episode boundary.
4. ``single_vs_vector``: row i of ``gym.make_vec(id, num_envs=3)`` reset with seed s
   equals ``gym.make(id)`` reset with seed s + i, step for step, across autoresets, in
   both autoreset modes (``next_step``, the default, and ``same_step``).
5. ``zero_residual_is_baseline``: the residual env with zero action over the paper
   trajectory gives exactly the L2_T and peaks of ``run_trial`` (as ``reproduce``) for the
   scenario and the same rig seed (direct-torque ids: skipped, no baseline).
6. ``finite_random_actions``: random, out-of-range and extreme actions give finite
   observations (inside the observation space) and rewards.
7. ``return_is_l2t``: with no torque or termination penalty the episode return R of N
   policy steps maps to the last info's ``l2t``: ``l2t = sqrt(-R / N)`` (docs/envs.md,
   Rewards: the reward is minus the mean squared *true* velocity error over the step's
   samples, ``w~(0) = 0``), for the zero action and for seeded random actions; on a
   scenario with ideal sensing (``paper``, where measured = true) also on ``lab-sensing``.
8. ``seeding``: ``reset(seed=s)`` on two fresh envs, and again on a used one, gives the
   same episode; seeds s and s + 1 give different ones wherever something is drawn (the
   scenario's randomization or sensor noise, or a family reference). When the paper
   reference is used, the check also runs with ``reference="family-heldout"``, so an env on
   a scenario with nothing random (``paper``, ``lab``) still has to honour the seed (not
   ``"family"``: one of its episodes in ten is the paper trajectory, so an env that ignored
   the seed passed whenever its three resets all drew it, one run in a thousand).
9. ``episode_length``: zero-action episodes truncate exactly at the horizon
   ``round(duration / 1 ms) // action_period`` policy steps, never earlier or later, and
   do not terminate: ``gym.make`` (with its TimeLimit), the bare env (its own
   truncation) and ``gym.make_vec`` (every row).
10. ``residual_bound``: at a 1 ms action period (every sample observable), with random,
    full and out-of-range actions, the commanded torque minus the baseline's torque of
    the same sample stays within ``residual_scale x torque_limit`` per joint, and reaches
    it at full action when there is no gate (direct-torque ids: n/a).
11. ``observation_responds``: the observation follows the state: after steps with a
    non-zero action (+-half the action bound) it differs from the reset observation, and
    two different measured states give different observations (two envs reset alike,
    pushed in opposite directions, compared at the same sample; and along one episode).
"""

from __future__ import annotations

import math
import time
import traceback
import warnings
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

SHORT_EPISODE = 0.05  # s: episodes this short make the boundary checks cheap


STATUSES = ("pass", "fail", "skip", "n/a")


@dataclass(frozen=True)
class CheckResult:
    """Outcome of one check: ``status`` is one of :data:`STATUSES`."""

    env_id: str
    name: str
    status: str
    message: str = ""
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        """Not failed (a skip is ok here; :func:`suite_passed` decides about skips)."""
        return self.status != "fail"


class Skip(Exception):
    """Raised inside a check that could not run, with the reason."""


class NotApplicable(Exception):
    """Raised inside a check that does not apply to the env id, with the reason."""


def suite_passed(results: list[CheckResult], allow_skip: bool = False) -> bool:
    """No check failed, and none was skipped unless ``allow_skip``."""
    return all(r.status != "fail" and (allow_skip or r.status != "skip") for r in results)


def _same(a, b, what: str) -> None:
    if isinstance(a, dict):
        if set(a) != set(b):
            raise AssertionError(f"{what}: info keys differ: {sorted(a)} vs {sorted(b)}")
        for key in a:
            _same(a[key], b[key], f"{what}[{key!r}]")
        return
    a_arr, b_arr = np.asarray(a), np.asarray(b)
    if a_arr.dtype == object or b_arr.dtype == object:
        if a_arr.shape != b_arr.shape:
            raise AssertionError(f"{what}: shapes differ {a_arr.shape} vs {b_arr.shape}")
        for x, y in zip(a_arr.ravel(), b_arr.ravel()):
            if x is None or y is None:
                if not (x is None and y is None):
                    raise AssertionError(f"{what}: {x!r} vs {y!r}")
            else:
                _same(x, y, what)
        return
    if a_arr.shape != b_arr.shape or a_arr.dtype != b_arr.dtype or not np.array_equal(a_arr, b_arr):
        raise AssertionError(f"{what}: not bit-identical: {a!r} vs {b!r}")


def _actions(seed: int, count: int, shape=(2,)) -> np.ndarray:
    """Random actions, some beyond [-1, 1] (they are clipped)."""
    return np.random.default_rng(seed).uniform(-1.5, 1.5, size=(count, *shape)).astype(np.float32)


# --- the checks ---------------------------------------------------------------------------
def check_gymnasium(env_id: str, kwargs: dict) -> str:
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(env_id, **kwargs)
        try:
            check_env(env.unwrapped)
        finally:
            env.close()
    return "no warnings"


def check_sb3(env_id: str, kwargs: dict) -> str:
    try:
        from stable_baselines3.common.env_checker import check_env
    except ImportError:
        raise Skip("stable-baselines3 is not installed (pip install -e '.[rl]')") from None
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(env_id, **kwargs)
        try:
            check_env(env, warn=True)
        finally:
            env.close()
    return "no warnings"


def _rollout(env_id: str, kwargs: dict, seed: int, actions: np.ndarray) -> list:
    env = gym.make(env_id, **kwargs)
    out = [env.reset(seed=seed)]
    for a in actions:
        step = env.step(a)
        out.append(step)
        if step[2] or step[3]:
            out.append(env.reset())
    env.close()
    return out


def _episode_steps(env_id: str, short: dict) -> int:
    """Steps covering two and a half short episodes (at least 40)."""
    env = gym.make(env_id, **short)
    horizon = env.unwrapped.core.horizon
    env.close()
    return max(40, int(2.5 * horizon))


def check_determinism(env_id: str, kwargs: dict, steps: int | None = None) -> str:
    short = {**kwargs, "duration": SHORT_EPISODE}
    steps = steps or _episode_steps(env_id, short)
    actions = _actions(11, steps)
    first, second = _rollout(env_id, short, 123, actions), _rollout(env_id, short, 123, actions)
    for t, (a, b) in enumerate(zip(first, second)):
        for name, x, y in zip(("obs", "reward", "terminated", "truncated", "info"), a, b):
            _same(x, y, f"call {t} {name}")
    resets = sum(1 for x in first if len(x) == 2) - 1
    return f"{len(first)} calls bit-identical across {resets} resets"


def check_single_vs_vector(
    env_id: str, kwargs: dict, num_envs: int = 3, steps: int | None = None
) -> str:
    short = {**kwargs, "duration": SHORT_EPISODE}
    steps = steps or _episode_steps(env_id, short)
    notes = []
    for mode in ("next_step", "same_step"):
        autoresets = _single_vs_vector(env_id, short, num_envs, steps, mode)
        notes.append(f"{mode}: {autoresets} autoresets")
    return f"{num_envs} rows x {steps} steps equal in both autoreset modes ({', '.join(notes)})"


def _single_vs_vector(env_id: str, short: dict, num_envs: int, steps: int, mode: str) -> int:
    """Row i of the vector env in autoreset ``mode`` against a single env seeded s + i."""
    venv = gym.make_vec(env_id, num_envs=num_envs, autoreset_mode=mode, **short)
    singles = [gym.make(env_id, **short) for _ in range(num_envs)]
    seed = 2024
    v_obs, _ = venv.reset(seed=seed)
    s_obs = [env.reset(seed=seed + i)[0] for i, env in enumerate(singles)]
    for i in range(num_envs):
        _same(v_obs[i], s_obs[i], f"{mode}: reset row {i} obs")
    actions = _actions(5, steps, (num_envs, 2))
    pending = [False] * num_envs  # next_step: the row's episode ended at the previous step
    autoresets = 0
    for t, a in enumerate(actions):
        v_obs, v_rew, v_term, v_trunc, v_info = venv.step(a)
        where = f"{mode}: step {t} row"
        for i, env in enumerate(singles):
            if pending[i]:  # reset by this vector step, its action ignored
                obs, _ = env.reset()
                rew, term, trunc = 0.0, False, False
                pending[i] = False
            else:
                obs, rew, term, trunc, info = env.step(a[i])
            _same(np.float64(rew), np.float64(v_rew[i]), f"{where} {i} reward")
            _same(term, bool(v_term[i]), f"{where} {i} terminated")
            _same(trunc, bool(v_trunc[i]), f"{where} {i} truncated")
            if term or trunc:
                autoresets += 1
                if mode == "same_step":
                    _same(obs, v_info["final_obs"][i], f"{where} {i} final obs")
                    for key, value in info.items():
                        _same(value, v_info["final_info"][key][i], f"{where} {i} final info {key}")
                    obs, _ = env.reset()
                else:
                    for key, value in info.items():
                        _same(value, v_info[key][i], f"{where} {i} info {key}")
                    pending[i] = True
            _same(obs, v_obs[i], f"{where} {i} obs")
    venv.close()
    for env in singles:
        env.close()
    return autoresets


def check_zero_residual(env_id: str, kwargs: dict) -> str:
    env = gym.make(env_id, **{**kwargs, "reference": "paper"})
    core = env.unwrapped.core
    if core.config.mode != "residual":
        env.close()
        raise NotApplicable("direct-torque env: there is no baseline to compare with")
    env.reset(seed=99)
    zero = np.zeros(2, dtype=np.float32)
    while True:
        _, _, terminated, truncated, info = env.step(zero)
        if terminated or truncated:
            break
    cfg = core.config
    trial = cfg.scenario.trial(cfg.make_baseline(), cfg.duration, core.episode_seeds[0])
    env.close()
    if terminated:  # the baseline alone hit a safety limit: compare the samples up to there
        from ..metrics import l2t, peak_error_deg_s

        k = int(round(info["episode_time"] / core.dt))
        prefix = trial.velocity_error[: k + 1]
        expected, peaks = (
            float(np.atleast_1d(l2t(prefix, dt=core.dt))[0]),
            np.atleast_2d(peak_error_deg_s(prefix))[0],
        )
        note = (
            f" over the {info['episode_time']:.3f} s before the baseline alone hit a safety limit"
        )
    else:
        expected, peaks, note = float(trial.l2t()[0]), trial.peaks_deg_s()[0], ""
    got = info["l2t"]
    if got != expected:
        raise AssertionError(
            f"L2_T {got!r} != run_trial's {expected!r}{note} (baseline {cfg.baseline_name}, scenario {cfg.scenario.name})"
        )
    _same(info["peak_error_deg_s"], peaks, "peak errors")
    return f"L2_T = {got:.6g} rad/s = run_trial({cfg.baseline_name}, {cfg.scenario.name!r}) exactly{note}"


def check_finite(env_id: str, kwargs: dict, steps: int = 200) -> str:
    env = gym.make(env_id, **kwargs)
    space = env.observation_space
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(3)
    extremes = np.array([[1e6, -1e6], [-1e30, 1e30], [1.0, -1.0], [0.0, 0.0]], dtype=np.float64)
    for t in range(steps):
        a = extremes[t % 4] if t % 5 == 0 else rng.uniform(-3.0, 3.0, size=2)
        obs, reward, terminated, truncated, _ = env.step(a)
        if not (np.all(np.isfinite(obs)) and np.isfinite(reward)):
            raise AssertionError(f"step {t}: non-finite output obs={obs} reward={reward}")
        if not space.contains(obs):
            raise AssertionError(f"step {t}: observation outside the observation space: {obs}")
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()
    return f"{steps} random/extreme actions, all outputs finite"


# --- checks of the env's documented contract, on the user's scenario -----------------------
def _config(env: gym.Env):
    return env.unwrapped.core.config


def _run_episode(
    env: gym.Env, seed: int, actions=None, max_steps: int | None = None
) -> tuple[list, bool, bool, dict]:
    """One episode from ``reset(seed)``: the zero action, or ``actions[t % len]``.

    Returns (rewards, terminated, truncated, last info); stops after ``max_steps`` steps
    (then both flags are False)."""
    env.reset(seed=seed)
    zero = np.zeros(2, dtype=np.float32)
    rewards, t = [], 0
    while max_steps is None or t < max_steps:
        action = zero if actions is None else actions[t % len(actions)]
        _, reward, terminated, truncated, info = env.step(action)
        rewards.append(float(reward))
        t += 1
        if terminated or truncated:
            return rewards, bool(terminated), bool(truncated), info
    return rewards, False, False, {}


def check_return_is_l2t(env_id: str, kwargs: dict) -> str:
    unpenalised = {**kwargs, "torque_penalty": 0.0, "termination_penalty": 0.0}
    # random actions too: a direct-torque env at rest under the zero action measures its
    # velocity exactly, so only motion tells the true velocity error from the measured one
    runs = [("zero action", None, unpenalised), ("random actions", _actions(17, 1000), unpenalised)]
    probe = gym.make(env_id, **unpenalised)
    try:
        ideal = _ideal_sensing(probe)
    finally:
        probe.close()
    if ideal:  # measured = true there, so a reward on the measured error would pass: also where they differ
        runs.append((f"random actions on {SENSING_SCENARIO} (measured != true)", _actions(17, 1000),
                     {**unpenalised, "scenario": SENSING_SCENARIO}))  # fmt: skip
    notes = []
    for label, actions, arguments in runs:
        env = gym.make(env_id, **arguments)
        try:
            limit = (
                2 * _expected_horizon(env) + 2
            )  # an env that never ends fails instead of hanging
            rewards, terminated, truncated, info = _run_episode(
                env, seed=21, actions=actions, max_steps=limit
            )
        finally:
            env.close()
        if not (terminated or truncated):
            raise AssertionError(f"{label}: the episode did not end within {limit} steps")
        from_return = math.sqrt(max(-sum(rewards) / len(rewards), 0.0))
        if not math.isclose(from_return, info["l2t"], rel_tol=1e-9, abs_tol=1e-15):
            raise AssertionError(
                f"{label}: sqrt(-return / {len(rewards)} steps) = {from_return!r} but info['l2t'] = {info['l2t']!r} "
                "(the reward must be minus the mean squared true velocity error of the step's samples)"
            )
        notes.append(
            f"{label}: {len(rewards)} steps{' (terminated)' if terminated else ''}, L2_T {info['l2t']:.6g}"
        )
    return "sqrt(-return / steps) = info['l2t'] to 1e-9; " + "; ".join(notes)


#: Where the return check also runs when the user's scenario senses ideally: the model plant
#: behind lab's encoders, differenced velocity and delay (measurement != truth).
SENSING_SCENARIO = "lab-sensing"


def _ideal_sensing(env: gym.Env) -> bool:
    """Whether the env's scenario measures the true state exactly (default sensing)."""
    from ..sensing import SensingParams

    cfg = _config(env)
    scenario = getattr(cfg.scenario, "scenario", cfg.scenario)
    return scenario.sensing == SensingParams()


def _has_randomness(env: gym.Env) -> bool:
    """Whether an episode draws anything: a non-paper reference, scenario draws or sensor noise."""
    cfg = _config(env)
    scenario = getattr(cfg.scenario, "scenario", cfg.scenario)  # the env's adapter, or a Scenario
    noisy = any(
        np.any(np.asarray(getattr(scenario.sensing, f)) > 0)
        for f in ("position_noise", "velocity_noise")
    )
    return cfg.reference != "paper" or bool(scenario.randomized) or noisy


def _seeded_run(env: gym.Env, seed: int, actions: np.ndarray) -> list:
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, reward, terminated, truncated, _ = env.step(a)
        out += [obs, np.float64(reward)]
        if terminated or truncated:
            break
    return out


def check_seeding(env_id: str, kwargs: dict) -> str:
    variants = [kwargs]
    if kwargs.get("reference", "paper") == "paper":
        variants.append({**kwargs, "reference": "family-heldout"})
    notes = []
    for variant in variants:
        actions = _actions(31, 30) * 0.3  # the first 30 steps of an episode of the user's length
        first, second = gym.make(env_id, **variant), gym.make(env_id, **variant)
        try:
            random = _has_randomness(first)
            run = _seeded_run(first, 7, actions)
            label = f"reference={variant.get('reference', 'paper')!r}"
            for t, (a, b) in enumerate(zip(run, _seeded_run(second, 7, actions))):
                _same(a, b, f"{label}: two envs reset with seed 7, output {t}")
            for t, (a, b) in enumerate(zip(run, _seeded_run(first, 7, actions))):
                _same(a, b, f"{label}: the same env reset again with seed 7, output {t}")
            other = _seeded_run(second, 8, actions)
            differ = len(other) != len(run) or any(
                not np.array_equal(a, b) for a, b in zip(run, other)
            )
        finally:
            first.close()
            second.close()
        if random and not differ:
            raise AssertionError(f"{label}: seeds 7 and 8 give the same episode, but the episode draws "
                                 "(a reference, scenario draws or sensor noise): reset ignores the seed")  # fmt: skip
        notes.append(f"{label}: seed 7 twice equal" + ((", 7 vs 8 differ" if differ else " (7 vs 8 differ?!)") if random
                                                        else (", nothing drawn" + (", 7 vs 8 differ" if differ else ""))))  # fmt: skip
    return "; ".join(notes)


def _expected_horizon(env: gym.Env) -> int:
    """Policy steps per episode from the env's arguments: round(duration / 1 ms) // action period."""
    from ..params import SAMPLE_PERIOD

    cfg = _config(env)
    return int(round(cfg.duration / SAMPLE_PERIOD)) // int(cfg.action_period)


def _steps_to_truncation(env: gym.Env, horizon: int, seed: int) -> tuple[int, bool]:
    """Zero-action steps until the episode ends (at most horizon + 2); (steps, terminated)."""
    rewards, terminated, truncated, _ = _run_episode(env, seed, max_steps=horizon + 2)
    return len(rewards), terminated


def check_episode_length(env_id: str, kwargs: dict) -> str:
    seeds = (
        5,
        6,
        7,
    )  # a zero-action episode that hits a safety limit measures nothing: try another
    for label, make in (
        ("gym.make", lambda: gym.make(env_id, **kwargs)),
        ("bare env", lambda: gym.make(env_id, **kwargs).unwrapped),
    ):
        env = make()
        try:
            horizon = _expected_horizon(env)
            for seed in seeds:
                steps, terminated = _steps_to_truncation(env, horizon, seed)
                if not terminated:
                    break
            else:
                raise Skip(
                    f"{label}: zero-action episodes hit a safety limit for seeds {seeds}; the horizon is not reached"
                )
        finally:
            env.close()
        if steps != horizon:
            when = "early" if steps < horizon else "late (or never, within horizon + 2)"
            raise AssertionError(
                f"{label}: the episode ended after {steps} steps, the horizon is {horizon}: truncation {when}"
            )
    venv = gym.make_vec(env_id, num_envs=2, **kwargs)
    try:
        venv.reset(seed=list(seeds[:2]))
        zero = np.zeros((2, 2), dtype=np.float32)
        for t in range(1, horizon + 3):
            _, _, terminated, truncated, _ = venv.step(zero)
            if terminated.any():
                raise Skip(
                    f"make_vec: a zero-action row hit a safety limit at step {t}; the horizon is not reached"
                )
            if truncated.any():
                break
        if t != horizon or not truncated.all():
            raise AssertionError(f"make_vec: rows {np.flatnonzero(truncated).tolist()} truncated after {t} steps, "
                                 f"the horizon is {horizon}")  # fmt: skip
    finally:
        venv.close()
    return f"gym.make, bare env and make_vec (2 rows) truncate at exactly {horizon} steps"


def check_residual_bound(env_id: str, kwargs: dict, steps: int = 400) -> str:
    env = gym.make(env_id, **{**kwargs, "action_period": 1}).unwrapped
    try:
        cfg = _config(env)
        if cfg.mode != "residual":
            raise NotApplicable(
                "direct-torque env: there is no baseline torque to bound a residual against"
            )
        bound = float(cfg.residual_scale) * np.asarray(cfg.torque_limit, dtype=np.float64)
        gated = bool(cfg.residual_gate)
        core = env.core
        actions = _actions(41, steps)
        actions[::7] = np.sign(actions[::7]) * 4.0  # beyond the action space: clipped to full
        env.reset(seed=3)
        largest = np.zeros(2)
        for t, a in enumerate(actions):
            baseline = np.array(
                core.base[0], dtype=np.float64
            )  # the baseline torque of the coming sample
            _, _, terminated, truncated, _ = env.step(a)
            residual = np.abs(np.asarray(core.torque[0], dtype=np.float64) - baseline)
            if np.any(residual > bound * (1 + 1e-9) + 1e-12):
                raise AssertionError(f"step {t}: |applied - baseline| = {residual} Nm exceeds the residual bound "
                                     f"residual_scale x torque_limit = {bound} Nm (action {a})")  # fmt: skip
            largest = np.maximum(largest, residual)
            if terminated or truncated:
                env.reset()
    finally:
        env.close()
    if not gated and not np.allclose(largest, bound, rtol=1e-9, atol=1e-12):
        raise AssertionError(
            f"full actions gave at most {largest} Nm of residual, the bound is {bound} Nm"
        )
    return f"|applied - baseline| <= {bound.tolist()} Nm over {steps} samples" + (
        " (gated)" if gated else ", reached at full action"
    )


def _pushed_run(env: gym.Env, seed: int, action: np.ndarray, steps: int) -> list:
    """[(obs, measured q, measured qdot)] from ``reset(seed)`` and ``steps`` steps of ``action``."""
    obs, _ = env.reset(seed=seed)
    core = env.unwrapped.core
    out = [(np.array(obs), np.array(core.q_meas[0]), np.array(core.qdot_meas[0]))]
    for _ in range(steps):
        obs, _, terminated, truncated, _ = env.step(action)
        out.append((np.array(obs), np.array(core.q_meas[0]), np.array(core.qdot_meas[0])))
        if terminated or truncated:
            break
    return out


def check_observation_responds(env_id: str, kwargs: dict, steps: int = 20) -> str:
    envs = [gym.make(env_id, **kwargs) for _ in range(2)]
    try:
        space = envs[0].action_space
        push = (0.5 * np.asarray(space.high, dtype=np.float64)).astype(space.dtype)
        runs = [_pushed_run(env, 13, sign * push, steps) for env, sign in zip(envs, (1, -1))]
    finally:
        for env in envs:
            env.close()

    def state_differs(a, b) -> bool:
        return not (np.array_equal(a[1], b[1]) and np.array_equal(a[2], b[2]))

    first = runs[0]
    moved = [t for t, row in enumerate(first) if state_differs(row, first[0])]
    if not moved:
        raise Skip(
            f"the measured state never left its reset value in {len(first) - 1} steps of action {push.tolist()}"
        )
    if all(np.array_equal(row[0], first[0][0]) for row in first[1:]):
        raise AssertionError(f"after {len(first) - 1} steps of action {push.tolist()} the measured state changed "
                             f"(q {first[-1][1].tolist()} rad) but the observation is still the reset one")  # fmt: skip
    # different measured states at the same sample (same reference), and along the episode
    pairs = [
        (f"step {t}: action +{push.tolist()} vs -{push.tolist()}", a, b)
        for t, (a, b) in enumerate(zip(*runs))
    ]
    pairs += [
        (f"steps {t - 1} and {t} of one episode", first[t - 1], first[t])
        for t in range(1, len(first))
    ]
    compared = 0
    for label, a, b in pairs:
        if state_differs(a, b):
            compared += 1
            if np.array_equal(a[0], b[0]):
                raise AssertionError(f"{label}: different measured states (q {a[1].tolist()} vs {b[1].tolist()} rad, "
                                     f"qdot {a[2].tolist()} vs {b[2].tolist()} rad/s) give the same observation {a[0].tolist()}")  # fmt: skip
    return (
        f"the observation left the reset one under action +-{push.tolist()}; {compared} pairs of different "
        "measured states, all observed differently"
    )


CHECKS = {
    "gymnasium_check_env": check_gymnasium,
    "sb3_check_env": check_sb3,
    "determinism": check_determinism,
    "single_vs_vector": check_single_vs_vector,
    "zero_residual_is_baseline": check_zero_residual,
    "finite_random_actions": check_finite,
    "return_is_l2t": check_return_is_l2t,
    "seeding": check_seeding,
    "episode_length": check_episode_length,
    "residual_bound": check_residual_bound,
    "observation_responds": check_observation_responds,
}


def run_checks(env_ids=None, checks=None, **kwargs) -> list[CheckResult]:
    """Run ``checks`` (names, default all) on ``env_ids`` (default every id in ENV_IDS).

    kwargs: env arguments for every id (e.g. ``scenario="lab"``).
    """
    from .registration import ENV_IDS

    env_ids = list(ENV_IDS) if env_ids is None else list(env_ids)
    names = list(CHECKS) if checks is None else list(checks)
    unknown = [n for n in names if n not in CHECKS]
    if unknown:
        raise ValueError(f"unknown check {unknown[0]!r}; valid names: {', '.join(CHECKS)}")
    results = []
    for env_id in env_ids:
        if env_id not in gym.registry:
            raise ValueError(f"unknown env id {env_id!r}; registered arm ids: {', '.join(ENV_IDS)}")
        for name in names:
            start = time.perf_counter()
            try:
                message = CHECKS[name](env_id, dict(kwargs))
                status = "pass"
            except Skip as exc:
                status, message = "skip", str(exc)
            except NotApplicable as exc:
                status, message = "n/a", str(exc)
            except Exception as exc:  # noqa: BLE001 - the report names it
                status = "fail"
                where = traceback.extract_tb(exc.__traceback__)[-1]
                message = f"{type(exc).__name__}: {exc} ({where.filename.rsplit('/', 1)[-1]}:{where.lineno})"
            results.append(CheckResult(env_id, name, status, message, time.perf_counter() - start))
    return results


def format_report(results: list[CheckResult]) -> str:
    """A readable table of the results and a summary line."""
    lines = []
    for r in results:
        mark = {"pass": "PASS", "fail": "FAIL", "skip": "SKIP", "n/a": "N/A "}[r.status]
        lines.append(f"{mark}  {r.env_id:24s} {r.name:26s} {r.seconds:6.2f} s  {r.message}")
    counts = {s: sum(r.status == s for r in results) for s in STATUSES}
    lines.append("")
    summary = f"{counts['pass']} passed, {counts['fail']} failed, {counts['skip']} skipped, {counts['n/a']} not applicable"
    for status, word in (("fail", "failed"), ("skip", "skipped")):
        named = [f"{r.env_id}/{r.name}" for r in results if r.status == status]
        if named:
            summary += f"; {word}: {', '.join(named)}"
    lines.append(summary)
    return "\n".join(lines)


def assert_env_ok(
    env_id: str, checks=None, allow_skip: bool = False, **kwargs
) -> list[CheckResult]:
    """Run the suite on one id; raise ``AssertionError`` with the report if a check fails
    (or was skipped, unless ``allow_skip``)."""
    results = run_checks([env_id], checks=checks, **kwargs)
    if not suite_passed(results, allow_skip=allow_skip):
        raise AssertionError("arm env sanity checks failed:\n" + format_report(results))
    return results
