"""The sanity suite for any registered arm env id (``dahl-gym check`` and pytest).

    from dahl_gym.envs.checks import assert_env_ok, run_checks
    assert_env_ok("DahlArmResidual-v0", scenario="lab")      # raises AssertionError with a report
    results = run_checks(["DahlArmTorque-v0"])               # list of CheckResult

Checks (each passes, fails with a message, or is skipped with the reason):

1. ``gymnasium_check_env``: :func:`gymnasium.utils.env_checker.check_env` on the unwrapped
   env, every warning an error.
2. ``sb3_check_env``: stable-baselines3's ``check_env`` (skipped if SB3 is not installed).
3. ``determinism``: two envs seeded alike, the same actions, bit-identical outputs,
   across an episode boundary.
4. ``single_vs_vector``: row i of ``gym.make_vec(id, num_envs=3)`` reset with seed s
   equals ``gym.make(id)`` reset with seed s + i, step for step, across autoresets.
5. ``zero_residual_is_baseline``: the residual env with zero action over the paper
   trajectory gives exactly the L2_T and peaks of ``run_trial`` (as ``reproduce``) for the
   scenario and the same rig seed (direct-torque ids: skipped, no baseline).
6. ``finite_random_actions``: random, out-of-range and extreme actions give finite
   observations (inside the observation space) and rewards.
"""

from __future__ import annotations

import time
import traceback
import warnings
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

SHORT_EPISODE = 0.05  # s: episodes this short make the boundary checks cheap


@dataclass(frozen=True)
class CheckResult:
    """Outcome of one check: ``status`` is ``"pass"``, ``"fail"`` or ``"skip"``."""

    env_id: str
    name: str
    status: str
    message: str = ""
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return self.status != "fail"


class Skip(Exception):
    """Raised inside a check to skip it with a reason."""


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


def check_single_vs_vector(env_id: str, kwargs: dict, num_envs: int = 3, steps: int | None = None) -> str:
    short = {**kwargs, "duration": SHORT_EPISODE}
    steps = steps or _episode_steps(env_id, short)
    venv = gym.make_vec(env_id, num_envs=num_envs, **short)
    singles = [gym.make(env_id, **short) for _ in range(num_envs)]
    seed = 2024
    v_obs, _ = venv.reset(seed=seed)
    s_obs = [env.reset(seed=seed + i)[0] for i, env in enumerate(singles)]
    for i in range(num_envs):
        _same(v_obs[i], s_obs[i], f"reset row {i} obs")
    actions = _actions(5, steps, (num_envs, 2))
    autoresets = 0
    for t, a in enumerate(actions):
        v_obs, v_rew, v_term, v_trunc, v_info = venv.step(a)
        for i, env in enumerate(singles):
            obs, rew, term, trunc, info = env.step(a[i])
            _same(np.float64(rew), np.float64(v_rew[i]), f"step {t} row {i} reward")
            _same(term, bool(v_term[i]), f"step {t} row {i} terminated")
            _same(trunc, bool(v_trunc[i]), f"step {t} row {i} truncated")
            if term or trunc:
                _same(obs, v_info["final_obs"][i], f"step {t} row {i} final obs")
                for key, value in info.items():
                    _same(value, v_info["final_info"][key][i], f"step {t} row {i} final info {key}")
                obs, _ = env.reset()
                autoresets += 1
            _same(obs, v_obs[i], f"step {t} row {i} obs")
    venv.close()
    for env in singles:
        env.close()
    return f"{num_envs} rows x {steps} steps equal, {autoresets} autoresets"


def check_zero_residual(env_id: str, kwargs: dict) -> str:
    env = gym.make(env_id, **{**kwargs, "reference": "paper"})
    core = env.unwrapped.core
    if core.config.mode != "residual":
        env.close()
        raise Skip("direct-torque env: there is no baseline to compare with")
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
        expected, peaks = float(np.atleast_1d(l2t(prefix, dt=core.dt))[0]), np.atleast_2d(peak_error_deg_s(prefix))[0]
        note = f" over the {info['episode_time']:.3f} s before the baseline alone hit a safety limit"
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


CHECKS = {
    "gymnasium_check_env": check_gymnasium,
    "sb3_check_env": check_sb3,
    "determinism": check_determinism,
    "single_vs_vector": check_single_vs_vector,
    "zero_residual_is_baseline": check_zero_residual,
    "finite_random_actions": check_finite,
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
        mark = {"pass": "PASS", "fail": "FAIL", "skip": "SKIP"}[r.status]
        lines.append(f"{mark}  {r.env_id:24s} {r.name:26s} {r.seconds:6.2f} s  {r.message}")
    failed = [r for r in results if r.status == "fail"]
    counts = {s: sum(r.status == s for r in results) for s in ("pass", "fail", "skip")}
    lines.append("")
    lines.append(
        f"{counts['pass']} passed, {counts['fail']} failed, {counts['skip']} skipped"
        + (f"; failed: {', '.join(f'{r.env_id}/{r.name}' for r in failed)}" if failed else "")
    )
    return "\n".join(lines)


def assert_env_ok(env_id: str, checks=None, **kwargs) -> list[CheckResult]:
    """Run the suite on one id; raise ``AssertionError`` with the report if a check fails."""
    results = run_checks([env_id], checks=checks, **kwargs)
    if not all(r.ok for r in results):
        raise AssertionError("arm env sanity checks failed:\n" + format_report(results))
    return results
