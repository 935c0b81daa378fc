"""The batch-first environment core: one object that every env view steps.

:class:`ArmBatch` holds an arm of ``num_envs`` rows (any :class:`dahl_gym.arm.Arm`: by
default the simulated :class:`dahl_gym.rig.Rig` that :func:`dahl_gym.runner.run_trial`
steps, or a UDP link given by the caller), in residual mode the residual component
(:class:`dahl_gym.residual.ResidualControl`: baseline, held residual, observer, gate),
the reference tables and the bookkeeping (velocity-error history, integral of the
measured error, rewards, safety). The single env, the Gymnasium vector env and the SB3
VecEnv are thin views over it; no physics is written here.

Per 1 ms sample k the sequence is the one of ``run_trial``::

    m = arm.current                               # sample k (measured q, qdot)
    control.update(w_d(k), wdot_d(k), m.q, m.qdot)   # d_hat, baseline torque (residual mode)
    control.command(tau)                          # tau = baseline + held policy torque
    arm.apply(tau)                                # hold over [t_k, t_k+1)

and the metric and reward use the true velocity error ``w~(k) = w_d(k) - qdot(k)`` at
the samples k = 0..N, as ``run_trial`` does. The policy acts every ``action_period``
samples; its torque is held in between.
"""

from __future__ import annotations

import copy
import difflib
import inspect
import math
import textwrap
from dataclasses import dataclass, field, fields

import numpy as np
from numba import njit

from ..actuation import _all_finite
from ..arm import Arm
from ..arms import open_arm
from ..controller import AbstractController
from ..controller_registry import check_registered, make_registered
from ..defaults import ACTION_PERIOD, ENV_RESIDUAL_SCALE, TORQUE_LIMIT, VELOCITY_LIMIT
from ..disturbance import FILTER_BANDWIDTH, OBSERVER_BANDWIDTH
from ..metrics import l2t, peak_error_deg_s
from ..observation import (
    ACCELERATION_SCALE,
    ERROR_SCALE,
    INTEGRAL_SCALE,
    OBS_CLIP,
    VELOCITY_SCALE,
    _encode_extras,
    _encode_rows,
    obs_size,
    observation_table,
    preview_offsets,
)
from ..params import EPISODE_DURATION, SAMPLE_PERIOD
from ..residual import ResidualControl, _hold_rows
from ..rig import Rig
from . import references
from ._scenario import ScenarioAdapter

MODES = ("torque", "residual")

#: Observation normalisation (:mod:`dahl_gym.observation`, re-exported): value / scale, then clipped.
__all__ = [
    "ACCELERATION_SCALE",
    "ERROR_SCALE",
    "INTEGRAL_SCALE",
    "OBS_CLIP",
    "VELOCITY_SCALE",
    "ArmBatch",
    "EnvConfig",
    "OPTION_NAMES",
    "env_config",
    "forward_options",
    "option_names",
    "options_doc",
]

DEFAULT_TORQUE_LIMIT = TORQUE_LIMIT  # Nm, when a scenario sets none (dahl_gym.defaults)
DEFAULT_VELOCITY_LIMIT = VELOCITY_LIMIT  # rad/s, safety limit on the measured joint speed
DEFAULT_TORQUE_SAFETY = 5.0  # terminate when |commanded torque| > this x torque limit (baselines: at most 3.8x on 24 randomized draws)
DEFAULT_TORQUE_PENALTY = 1e-6  # (rad/s)^2 per unit squared normalised action


# Packed layouts, so that each compiled call takes few arguments (dispatch cost).
# cfg (18,) float64: the constants of a batch.
(
    CFG_DT,
    CFG_TORQUE_PENALTY,
    CFG_TERMINATION_PENALTY,
    CFG_LIMIT_COST,
    CFG_SAMPLES,
    CFG_HORIZON,
    CFG_LAST,
    CFG_WITH_BASE,
) = range(8)
CFG_VELOCITY_LIMIT, CFG_TORQUE_LIMIT, CFG_ACTION_SCALE, CFG_SAFE_TORQUE = 8, 10, 12, 14  # pairs
CFG_WITH_DISTURBANCE = 16  # 1.0: the residual observation ends with the disturbance estimate
CFG_GATE = 17  # residual_gate threshold (fraction of the residual bound); 0: no gate
CFG_ACTION_RATE_PENALTY = 18  # weight of ||a_k - a_(k-1)||^2 in the reward
CFG_SIZE = 19
# fstate (n, 14) float64 per row: measured error (2), its integral xi (2), clipped action (2),
# sum of ||w~||^2 over the current step, reward, the previous step's clipped action (2), the
# episode's sum of squared torque changes per joint (2), the last torque commanded (2).
F_ERR, F_XI, F_ACTION, F_SQ_SUM, F_REWARD = 0, 2, 4, 6, 7
F_PREV_ACTION, F_DTAU_SQ, F_TAU_LAST = 8, 10, 12
F_SIZE = 14
# istate (n, 2) int64: sample index k, policy steps. flags (n, 3) bool: unsafe, terminated, truncated.
I_K, I_STEPS = 0, 1
B_UNSAFE, B_TERMINATED, B_TRUNCATED = 0, 1, 2


@njit(cache=True)
def _begin_step(action, fstate, flags):
    """Book the clipped policy action (for the penalties; the previous one kept for the
    action-rate penalty) and clear the step sums.

    Returns False (and changes nothing) if an action entry is NaN or inf. The torque the
    action holds is :func:`dahl_gym.residual._hold_rows`' (the component's) business.
    """
    if not _all_finite(action):
        return False
    for i in range(action.shape[0]):
        for j in range(2):
            fstate[i, F_PREV_ACTION + j] = fstate[i, F_ACTION + j]
            fstate[i, F_ACTION + j] = min(max(action[i, j], -1.0), 1.0)
        fstate[i, F_SQ_SUM] = 0.0
        flags[i, B_UNSAFE] = False
    return True


# The kernels marked inline="always" are inlined where another kernel calls them
# (_record_end_step); ArmBatch calls them from Python too, each then compiled on its own.
@njit(cache=True, inline="always")
def _record(istate, ref_w, ref_wdot, qdot_true, qdot_meas, torque, cfg, w_now, wdot_now, fstate,
            err_hist, flags):  # fmt: skip
    """Advance every row to its next sample k + 1 and book it: reference, errors, history,
    reward sum, speed safety, the torque's change from the previous sample (the episode's
    smoothness), and (residual mode) the commanded torque just held against the
    torque-safety limit.

    ref tables: (1 or n, N + 1, 2). The integral xi first takes the previous sample's
    measured error (which entered the previous observation, like the controllers' xi).
    """
    shared = ref_w.shape[0] == 1
    last = ref_w.shape[1] - 1
    dt = cfg[CFG_DT]
    check_torque = cfg[CFG_WITH_BASE] != 0.0
    for i in range(w_now.shape[0]):
        r = 0 if shared else i
        if check_torque:
            for j in range(2):
                if abs(torque[i, j]) > cfg[CFG_SAFE_TORQUE + j]:
                    flags[i, B_UNSAFE] = True
        first = istate[i, I_K] == 0
        for j in range(2):
            if not first:
                d = torque[i, j] - fstate[i, F_TAU_LAST + j]
                fstate[i, F_DTAU_SQ + j] += d * d
            fstate[i, F_TAU_LAST + j] = torque[i, j]
        ki = istate[i, I_K] + 1
        istate[i, I_K] = ki
        kk = ki if ki <= last else last
        total = 0.0
        for j in range(2):
            fstate[i, F_XI + j] += dt * fstate[i, F_ERR + j]
            w = ref_w[r, kk, j]
            w_now[i, j] = w
            wdot_now[i, j] = ref_wdot[r, kk, j]
            fstate[i, F_ERR + j] = w - qdot_meas[i, j]
            e = w - qdot_true[i, j]
            if ki <= last:
                err_hist[i, ki, j] = e
            total += e * e
            if abs(qdot_meas[i, j]) > cfg[CFG_VELOCITY_LIMIT + j]:
                flags[i, B_UNSAFE] = True
        fstate[i, F_SQ_SUM] += total


@njit(cache=True)
def _start(rows, ref_w, ref_wdot, qdot_true, qdot_meas, w_now, wdot_now, fstate, err_hist):
    """Book sample 0 of the rows that start an episode (xi = 0, the history restarts)."""
    shared = ref_w.shape[0] == 1
    for i in range(w_now.shape[0]):
        if not rows[i]:
            continue
        r = 0 if shared else i
        for j in range(2):
            w = ref_w[r, 0, j]
            w_now[i, j] = w
            wdot_now[i, j] = ref_wdot[r, 0, j]
            fstate[i, F_ERR + j] = w - qdot_meas[i, j]
            fstate[i, F_XI + j] = 0.0
            fstate[i, F_DTAU_SQ + j] = 0.0
            err_hist[i, 0, j] = w - qdot_true[i, j]


@njit(cache=True, inline="always")
def _observe(q_meas, qdot_meas, w_now, wdot_now, base, dist, cfg, fstate, obs):
    """The observation rows (float32) by the shared encoder (:mod:`dahl_gym.observation`).

    dist: the disturbance estimate (n, 2) Nm, observed (in units of the residual bound)
    only when cfg[CFG_WITH_DISTURBANCE] is set.
    """
    _encode_rows(q_meas, qdot_meas, w_now, wdot_now, fstate[:, F_ERR : F_ERR + 2], fstate[:, F_XI : F_XI + 2], base, dist,
                 cfg[CFG_TORQUE_LIMIT : CFG_TORQUE_LIMIT + 2], cfg[CFG_ACTION_SCALE : CFG_ACTION_SCALE + 2],
                 cfg[CFG_WITH_BASE] != 0.0, cfg[CFG_WITH_DISTURBANCE] != 0.0, obs)  # fmt: skip


@njit(cache=True, inline="always")
def _end_step(q_meas, qdot_meas, w_now, wdot_now, base, dist, cfg, fstate, istate, flags, obs):
    """Observation, reward, termination and truncation of every row after a policy step."""
    _observe(q_meas, qdot_meas, w_now, wdot_now, base, dist, cfg, fstate, obs)
    samples = cfg[CFG_SAMPLES]
    penalty = cfg[CFG_TORQUE_PENALTY]
    rate_penalty = cfg[CFG_ACTION_RATE_PENALTY]
    fixed = cfg[CFG_TERMINATION_PENALTY]
    horizon = int(cfg[CFG_HORIZON])
    last = int(cfg[CFG_LAST])
    for i in range(obs.shape[0]):
        a2 = fstate[i, F_ACTION] ** 2 + fstate[i, F_ACTION + 1] ** 2
        r = -fstate[i, F_SQ_SUM] / samples - penalty * a2
        if rate_penalty != 0.0:
            d0 = fstate[i, F_ACTION] - fstate[i, F_PREV_ACTION]
            d1 = fstate[i, F_ACTION + 1] - fstate[i, F_PREV_ACTION + 1]
            r -= rate_penalty * (d0 * d0 + d1 * d1)
        steps = istate[i, I_STEPS] + 1
        istate[i, I_STEPS] = steps
        unsafe = flags[i, B_UNSAFE]
        flags[i, B_TERMINATED] = unsafe
        if unsafe:
            if fixed >= 0.0:
                r -= fixed
            else:  # the rest of the episode at the velocity-error safety limit
                r -= cfg[CFG_LIMIT_COST] * max(horizon - steps, 0)
        flags[i, B_TRUNCATED] = (istate[i, I_K] >= last) and not unsafe
        fstate[i, F_REWARD] = r


@njit(cache=True)
def _record_end_step(istate, ref_w, ref_wdot, qdot_true, q_meas, qdot_meas, torque, cfg, w_now, wdot_now, base, dist,
                     fstate, err_hist, flags, obs):  # fmt: skip
    """:func:`_record` of the last sample and :func:`_end_step` in one call (direct mode)."""
    _record(istate, ref_w, ref_wdot, qdot_true, qdot_meas, torque, cfg, w_now, wdot_now, fstate,
            err_hist, flags)  # fmt: skip
    _end_step(q_meas, qdot_meas, w_now, wdot_now, base, dist, cfg, fstate, istate, flags, obs)


def _pair(name: str, value, *, positive: bool = True) -> np.ndarray:
    try:
        arr = np.array(np.broadcast_to(np.asarray(value, dtype=np.float64), (2,)))
    except (TypeError, ValueError):
        raise ValueError(
            f"{name} must be a number or a pair (joint 1, joint 2), got {value!r}"
        ) from None
    if not np.all(np.isfinite(arr)) or (positive and np.any(arr <= 0)):
        raise ValueError(f"{name} must be finite{' and > 0' if positive else ''}, got {value!r}")
    return arr


def samples_per_action(action_period) -> int:
    """action_period in ms -> samples of 1 ms per policy step; a clear error otherwise."""
    if isinstance(action_period, bool) or not isinstance(
        action_period, (int, float, np.integer, np.floating)
    ):
        raise TypeError(f"action_period must be a number of milliseconds, got {action_period!r}")
    if not math.isfinite(action_period) or action_period <= 0:
        raise ValueError(f"action_period must be a positive number of ms, got {action_period!r}")
    samples = int(round(action_period))
    if abs(samples - action_period) > 1e-9:
        raise ValueError(
            f"action_period must be a whole multiple of the 1 ms control period, got {action_period!r} ms"
        )
    return samples


#: The residual env's baseline when none is given (the paper's PD+ with Dahl observer).
DEFAULT_BASELINE = "pd-dahl"
#: ms per policy step when none is given: the rig's 1 kHz (torque), ``defaults.ACTION_PERIOD``.
DEFAULT_ACTION_PERIOD = {"torque": 1, "residual": ACTION_PERIOD}
_RESIDUAL_ONLY = "(its policy corrects a baseline)"


def _option(default, doc: str, *, residual: bool = False):
    """A field of :class:`EnvConfig`: its default, its documentation (one Markdown item, with
    the unit) and whether only the residual env takes it."""
    return field(default=default, metadata={"doc": doc, "residual": residual})


@dataclass(frozen=True)
class EnvConfig:
    """The options of an arm environment, declared once: every env class (single and vector,
    torque and residual) takes them as keywords and forwards them here, and ``gym.make(id,
    **options)`` / ``gym.make_vec(id, num_envs, **options)`` pass them on. The direct-torque
    envs take the options not marked *residual*; an unknown keyword is a ``TypeError`` naming
    it, a bad value a ``ValueError`` naming the option. Construction validates and normalises
    (``action_period`` to samples of 1 ms, ``torque_limit`` to its (2,) array, ``scenario`` to
    its adapter, ``preview`` to its offsets); :func:`options_doc` renders the list for the
    envs' docstrings.
    """

    mode: str  # "torque" or "residual" (set by the env class)
    scenario: object = _option(
        "paper",
        '``scenario``: ``"paper"`` (default), ``"lab"``, ``"randomized"``, a YAML/TOML file path '
        "or a :class:`dahl_gym.scenarios.Scenario`.",
    )
    baseline: object = _option(
        None,
        '``baseline``: ``"id-static"``, ``"id-dahl"``, ``"pd-static"`` or ``"pd-dahl"`` (default; '
        "any name in :mod:`dahl_gym.controller_registry`), with ``baseline_kwargs`` overriding its "
        "gains as ``make_controller`` does, or a controller object (a "
        ":class:`dahl_gym.controller.AbstractController` such as a :class:`baselines.Controller`; "
        "each env uses its own copy).",
        residual=True,
    )
    baseline_kwargs: dict | None = _option(
        None, "``baseline_kwargs``: see ``baseline``.", residual=True
    )
    residual_scale: float = _option(
        ENV_RESIDUAL_SCALE,
        f"``residual_scale``: the residual bound as a fraction of the torque limit (default "
        f"{ENV_RESIDUAL_SCALE}).",
        residual=True,
    )
    action_period: object = _option(
        None,
        "``action_period``: ms per policy step, a whole number >= 1 (default "
        f"{DEFAULT_ACTION_PERIOD['torque']} in the torque env, {DEFAULT_ACTION_PERIOD['residual']} "
        "in the residual env); the policy's torque is held in between.",
    )
    reference: str = _option(
        "paper",
        '``reference``: ``"paper"`` (default), ``"family"``, ``"family-heldout"``, ``"sines"`` or '
        '``"sines-heldout"`` (:mod:`dahl_gym.envs.references`).',
    )
    duration: float = _option(
        EPISODE_DURATION,
        f"``duration``: the episode, s (default {EPISODE_DURATION:g}), a whole number of action "
        "periods.",
    )
    torque_limit: object = _option(
        None,
        "``torque_limit``: Nm, a number or a pair (joint 1, joint 2) that scales the action "
        f"(default the scenario's saturation, else {TORQUE_LIMIT[0]:g} / {TORQUE_LIMIT[1]:g} Nm).",
    )
    velocity_limit: object = _option(
        DEFAULT_VELOCITY_LIMIT,
        "``velocity_limit``: rad/s, a number or a pair: the safety limit on the measured joint "
        f"speed (default {DEFAULT_VELOCITY_LIMIT[0]:g} / {DEFAULT_VELOCITY_LIMIT[1]:g} rad/s).",
    )
    torque_safety: float = _option(
        DEFAULT_TORQUE_SAFETY,
        "``torque_safety``: the safety limit on the commanded torque, a multiple >= 1 of the "
        f"torque limit (default {DEFAULT_TORQUE_SAFETY:g}).",
    )
    torque_penalty: float = _option(
        DEFAULT_TORQUE_PENALTY,
        "``torque_penalty``: weight of ``||a||^2`` (the clipped action) in the reward, (rad/s)^2 "
        f"(default {DEFAULT_TORQUE_PENALTY:g}).",
    )
    termination_penalty: float | None = _option(
        None,
        "``termination_penalty``: what a safety termination costs, (rad/s)^2 (default None: the "
        "remaining policy steps times ``||velocity_limit||^2``).",
    )
    action_rate_penalty: float = _option(
        0.0,
        "``action_rate_penalty``: weight (rad/s)^2 of ``||a_k - a_(k-1)||^2`` in the reward, the "
        "change of the clipped action from the previous policy step (0 at an episode's first "
        "step: the residual starts at zero); default 0. A residual that steps at every action "
        "adds those steps to the torque's sample-to-sample change (chatter): this makes the "
        "policy pay for them.",
        residual=True,
    )
    backend: object = _option(
        "sim",
        '``backend``: ``"sim"`` (default, the simulated rig), ``"udp://HOST:PORT"`` (a real arm '
        "or its emulator behind ``dahl-gym serve``: one env; the server's scenario and safety "
        "rule, see docs/hardware.md; resolved by :func:`dahl_gym.arms.open_arm`) or any "
        ":class:`dahl_gym.arm.Arm` object with as many rows as envs. Same spaces, info and final "
        "L2_T.",
    )
    observe_disturbance: bool = _option(
        False,
        "``observe_disturbance``: append the disturbance estimate ``d_hat`` (2 entries, in units "
        "of the residual bound) to the observation (default False).",
        residual=True,
    )
    residual_gate: float | None = _option(
        None,
        "``residual_gate``: None (default) or a threshold as a fraction of the residual bound "
        "(e.g. 0.05): the residual is multiplied by a *mismatch gate* in [0, 1], evaluated at "
        "the first sample of each action period from the observer's envelope (``|d_hat|`` "
        "low-passed over 0.2 s): 0 while ``max_j envelope_j / (threshold * bound_j) <= 1``, "
        "1 from 2, linear between (:func:`dahl_gym.disturbance.mismatch_gate`). Where the "
        "baseline's model explains the motion the policy cannot change the baseline's torque; "
        "on ``paper`` (envelope <= 0.001 Nm against 0.075 / 0.02 Nm) the episode is the "
        "baseline's, bit for bit, whatever the actions. The reward's action penalty still sees "
        "the ungated action.",
        residual=True,
    )
    model: object = _option(
        None,
        "``model``: an identified model (a ``model.yaml`` path or an "
        ":class:`~dahl_gym.identification.IdentifiedModel`, docs/identification.md) for the "
        "baseline and the disturbance observer instead of the paper's; default: the scenario's "
        "``base_model`` if it names one, else the paper's.",
        residual=True,
    )
    preview: object = _option(
        0,
        "``preview``: a preview of the known reference (default 0, off): an int N (N offsets of "
        "P, 2P, ..., NP ms, P the action period) or a list of offsets in ms (e.g. "
        "``[5, 10, 20, 40]``); appends ``(w_d(t_k + m) - w_d(t_k)) / 5`` per offset and joint, "
        "the reference held at its last sample beyond the episode's end "
        "(:mod:`dahl_gym.observation`; :class:`agents.ResidualController` builds the same).",
        residual=True,
    )
    observe_previous_action: bool = _option(
        False,
        "``observe_previous_action``: append the residual held over the period just ended, in "
        "units of the bound (gate included; default False).",
        residual=True,
    )
    compensate_disturbance: bool = _option(
        False,
        "``compensate_disturbance``: the held residual adds the disturbance observer's "
        "``-d_hat`` (default False): action 0 is exactly ``<baseline>+dob`` "
        "(:class:`baselines.DisturbanceCompensated`) with the env's observer settings below (by "
        "default the earlier +dob, ``dahl_gym.defaults.LEGACY_DOB``: 50, 50, held 10 ms; give "
        "them to sit on +dob's tuned defaults or a model's) and the policy corrects what the "
        "observer leaves; the gate acts on the policy's part only "
        "(:class:`dahl_gym.residual.ResidualControl`).",
        residual=True,
    )
    residual_ramp: bool = _option(
        False,
        "``residual_ramp``: the applied residual ramps linearly from its last value to each new "
        "one over the action period, reaching it at the period's last sample (default False: it "
        "steps at the period's first sample); the observation's previous residual is the target.",
        residual=True,
    )
    observer_bandwidth: float | None = _option(
        None,
        "``observer_bandwidth``, ``filter_bandwidth``: the disturbance observer's K_O and K_F in "
        f"1/s (default None: {OBSERVER_BANDWIDTH:g} and {FILTER_BANDWIDTH:g}, "
        ":mod:`dahl_gym.disturbance`), for the observation and the compensation alike.",
        residual=True,
    )
    filter_bandwidth: float | None = _option(None, "", residual=True)  # documented with K_O
    compensation_period: object = _option(
        None,
        "``compensation_period``: with ``compensate_disturbance``, ms between refreshes of the "
        "observer's ``-d_hat`` compensation while the policy's own action is held for "
        "``action_period`` (default None: ``action_period``, the compensation held with the "
        "action); a divisor of ``action_period``. With ``compensation_period=P`` and the same "
        'bandwidths, action 0 is ``make_controller(baseline + "+dob", '
        "observer_bandwidth=K_O, filter_bandwidth=K_F, action_period=P)`` bit for bit "
        "(docs/classical.md).",
        residual=True,
    )
    velocity_lag: object = _option(
        None,
        "``velocity_lag``: (2,) s, the measured velocity's lag compensated from the reference "
        "for the baseline and the observer, ``qdot + (w_d - L(w_d))`` (default None: none; "
        ":class:`dahl_gym.residual.ResidualControl`); with it, action 0 of "
        '``compensate_disturbance`` is ``make_controller(baseline + "+dob", ..., '
        "velocity_lag=...)`` bit for bit. The policy's observation keeps the measured velocity.",
        residual=True,
    )

    def __post_init__(self) -> None:
        for name, value in _validated(self).items():
            object.__setattr__(self, name, value)  # frozen: normalised once, here

    @classmethod
    def build(cls, mode: str, **options) -> EnvConfig:
        """The validated options of a ``mode`` env (``"torque"`` or ``"residual"``)."""
        _refuse_unknown(options, OPTION_NAMES, "EnvConfig.build")
        return cls(mode=mode, **options)

    @property
    def horizon(self) -> int:
        """Policy steps per episode."""
        return int(round(self.duration / SAMPLE_PERIOD)) // self.action_period

    @property
    def action_scale(self) -> np.ndarray:
        """Nm per unit action, (2,)."""
        return self.torque_limit * (self.residual_scale if self.mode == "residual" else 1.0)

    def make_baseline(self) -> AbstractController:
        """A fresh baseline controller (a new one by name, or a copy of the given object)."""
        if isinstance(self.baseline, str):
            kwargs = dict(self.baseline_kwargs)
            if self.model is not None:
                kwargs["model"] = self.model
            return make_registered(self.baseline, **kwargs)
        if self.baseline_kwargs:
            raise ValueError("baseline_kwargs apply to a baseline given by name only")
        return copy.deepcopy(self.baseline)

    @property
    def baseline_name(self) -> str | None:
        if self.baseline is None or isinstance(self.baseline, str):
            return self.baseline
        return self.baseline.name

    @property
    def obs_size(self) -> int:
        return obs_size(
            self.mode == "residual",
            self.observe_disturbance,
            self.preview,
            self.observe_previous_action,
        )


_FIELDS = tuple(f for f in fields(EnvConfig) if "doc" in f.metadata)
#: Every option's name, in declaration order.
OPTION_NAMES: tuple[str, ...] = tuple(f.name for f in _FIELDS)


def option_names(mode: str) -> tuple[str, ...]:
    """The options the ``mode`` env takes: all of them (residual), the unmarked ones (torque)."""
    return tuple(f.name for f in _FIELDS if mode == "residual" or not f.metadata["residual"])


def options_doc(mode: str, indent: str = "    ") -> str:
    """The ``mode`` env's options as a Markdown list (for its docstring's Arguments)."""
    docs = [f.metadata["doc"] for f in _FIELDS if f.name in option_names(mode)]
    items = [textwrap.fill(d, 92, initial_indent="* ", subsequent_indent="  ") for d in docs if d]
    return textwrap.indent("\n".join(items), indent)


def _refuse_unknown(options: dict, known: tuple[str, ...], owner: str) -> None:
    """TypeError naming the first keyword of ``options`` not in ``known`` (and a near name)."""
    for name in options:
        if name in known:
            continue
        hint = ""
        if name in OPTION_NAMES:
            hint = " (an option of the residual env only)"
        elif close := difflib.get_close_matches(name, known, n=1):
            hint = f" (did you mean {close[0]!r}?)"
        raise TypeError(
            f"{owner} got an unexpected keyword argument {name!r}{hint}; "
            f"its options: {', '.join(known)}"
        )


def env_config(mode: str, options: dict, owner: str) -> EnvConfig:
    """The validated config of an env class ``owner`` of ``mode`` from its keyword ``options``."""
    _refuse_unknown(options, option_names(mode), owner)
    return EnvConfig(mode=mode, **options)


def forward_options(mode: str, *extra: inspect.Parameter):
    """Class decorator of an env class of ``mode`` whose ``__init__`` takes ``extra`` and
    ``**options`` (those of :class:`~dahl_gym.envs.arm_env.ArmEnv` and ``ArmVectorEnv``): its
    signature (``help``, ``inspect``) shows the options, and the ``{options}`` line of its
    docstring becomes their list (:func:`options_doc`), an ``{observations}`` line the table
    of the observation rows both envs share (:func:`dahl_gym.observation.observation_table`)."""

    def listed(indent: str) -> str:
        head = f"{indent}The options, declared once in :class:`{__name__}.EnvConfig`:\n\n"
        return head + options_doc(mode, indent)

    def decorate(cls):
        defaults = {f.name: f.default for f in _FIELDS}
        keyword = inspect.Parameter.KEYWORD_ONLY
        params = [inspect.Parameter(n, keyword, default=defaults[n]) for n in option_names(mode)]
        cls.__signature__ = inspect.Signature([*extra, *params])  # the class's: __init__ is shared
        lines = cls.__doc__.splitlines()
        for placeholder, text in (("{options}", listed), ("{observations}", observation_table)):
            for line in (line for line in lines if line.strip() == placeholder):
                indent = line[: len(line) - len(line.lstrip())]  # the docstring's (3.13 strips it)
                cls.__doc__ = cls.__doc__.replace(line, text(indent).rstrip("\n"), 1)
        return cls

    return decorate


# --- validation: one small function per option (or per coupled group) -----------------------
def _validated(raw: EnvConfig) -> dict:
    """The normalised value of every field of ``raw``; ValueError naming a bad option."""
    mode = _mode(raw.mode)
    out = {"mode": mode}
    for name in ("observe_previous_action", "residual_ramp", "compensate_disturbance",
                 "observe_disturbance"):  # fmt: skip
        out[name] = _residual_flag(name, getattr(raw, name), mode)
    out["residual_gate"] = _gate(raw.residual_gate, mode)
    out["backend"] = _backend(raw.backend)
    scenario = out["scenario"] = (
        raw.scenario if isinstance(raw.scenario, ScenarioAdapter) else ScenarioAdapter(raw.scenario)
    )
    out["baseline"] = _baseline(raw.baseline, mode)
    if mode == "residual":
        out["residual_scale"] = _positive("residual_scale", raw.residual_scale,
                                          "(fraction of the torque limit)")  # fmt: skip
    period = out["action_period"] = samples_per_action(
        DEFAULT_ACTION_PERIOD[mode] if raw.action_period is None else raw.action_period
    )
    out["observer_bandwidth"] = _bandwidth("observer_bandwidth", raw.observer_bandwidth,
                                           OBSERVER_BANDWIDTH, mode)  # fmt: skip
    out["filter_bandwidth"] = _bandwidth("filter_bandwidth", raw.filter_bandwidth,
                                         FILTER_BANDWIDTH, mode)  # fmt: skip
    out["compensation_period"] = _compensation_period(raw.compensation_period, period, out)
    out["velocity_lag"] = _velocity_lag(raw.velocity_lag, mode)
    out["preview"] = _preview(raw.preview, period, mode)
    out["reference"] = _reference(raw.reference)
    out["duration"] = _duration(raw.duration, period)
    out["torque_limit"] = _torque_limit(raw.torque_limit, scenario)
    out["velocity_limit"] = _pair("velocity_limit", raw.velocity_limit)
    out.update(_penalties(raw))
    out["baseline_kwargs"], out["model"] = _baseline_model(
        raw.baseline_kwargs, raw.model, out["baseline"], scenario
    )
    return out


def _residual_only(name: str, mode: str, why: str = _RESIDUAL_ONLY) -> None:
    if mode != "residual":
        raise ValueError(f"{name} is an option of the residual env {why}")


def _mode(mode) -> str:
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r}; valid modes: {', '.join(MODES)}")
    return mode


def _residual_flag(name: str, value, mode: str) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    if value:
        _residual_only(name, mode)
    return bool(value)


def _is_number(value) -> bool:
    return (
        not isinstance(value, bool)
        and isinstance(value, (int, float, np.integer, np.floating))
        and math.isfinite(value)
    )


def _positive(name: str, value, what: str) -> float:
    if not (_is_number(value) and value > 0):
        raise ValueError(f"{name} must be a number > 0 {what}, got {value!r}")
    return float(value)


def _gate(value, mode: str) -> float:
    gate = 0.0 if value is None else value
    if not (_is_number(gate) and gate >= 0):
        raise ValueError(
            f"residual_gate must be None or a number >= 0 (fraction of the residual bound), got {value!r}"
        )
    if gate:
        _residual_only("residual_gate", mode)
    return float(gate)


def _backend(backend):
    if isinstance(backend, Arm) or (
        isinstance(backend, str) and (backend == "sim" or backend.startswith("udp://"))
    ):
        return backend
    raise ValueError(
        f"backend must be 'sim', 'udp://HOST:PORT' or a dahl_gym.arm.Arm, got {backend!r}"
    )


def _baseline(baseline, mode: str):
    """A registered controller name or a controller object (residual mode); None (torque)."""
    if mode != "residual":
        if baseline is not None:
            raise ValueError(
                "the direct-torque env has no baseline; use the residual env for baseline=..."
            )
        return None
    baseline = DEFAULT_BASELINE if baseline is None else baseline
    if isinstance(baseline, str):
        check_registered(baseline)
    elif not isinstance(baseline, AbstractController):
        raise ValueError(
            "baseline must be a controller name or a dahl_gym.controller.AbstractController, "
            f"got {baseline!r}"
        )
    return baseline


def _bandwidth(name: str, value, default: float, mode: str) -> float:
    value = default if value is None else value
    if not (_is_number(value) and value > 0):
        raise ValueError(f"{name} must be None or a number > 0 (1/s), got {value!r}")
    if value != default:
        _residual_only(name, mode, "(its disturbance observer)")
    return float(value)


def _velocity_lag(value, mode: str) -> tuple[float, float] | None:
    """The compensated velocity lag (2,) s, or None."""
    if value is None:
        return None
    _residual_only("velocity_lag", mode, "(its baseline's measured velocity)")
    from ..residual import lag_alpha

    lag_alpha(value, 1e-3)  # checks it, naming the option
    return tuple(float(v) for v in np.ravel(value))


def _compensation_period(value, period: int, flags: dict) -> int | None:
    """Samples between refreshes of the observer's compensation; None: with the action."""
    if value is None:
        return None
    if not flags["compensate_disturbance"]:
        raise ValueError("compensation_period applies with compensate_disturbance=True only")
    samples = samples_per_action(value)
    if period % samples:
        raise ValueError(
            f"compensation_period ({samples} ms) must divide action_period ({period} ms)"
        )
    if flags["residual_ramp"] and samples != period:
        raise ValueError(
            "residual_ramp and a compensation_period shorter than action_period do not go together"
        )
    return samples


def _preview(preview, period: int, mode: str) -> tuple[int, ...]:
    offsets = preview_offsets(preview, period)
    if offsets:
        _residual_only("preview", mode)
    return offsets


def _reference(reference) -> str:
    if reference not in references.REFERENCES:
        raise ValueError(
            f"unknown reference {reference!r}; valid names: {', '.join(references.REFERENCES)}"
        )
    return reference


def _duration(duration, period: int) -> float:
    if not (_is_number(duration) and duration > 0):
        raise ValueError(f"duration must be a positive number of seconds, got {duration!r}")
    samples = int(round(duration / SAMPLE_PERIOD))
    if abs(samples * SAMPLE_PERIOD - duration) > 1e-9 or samples % period:
        raise ValueError(
            f"duration {duration} s must be a whole number of action periods ({period} ms)"
        )
    return float(duration)


def _torque_limit(value, scenario: ScenarioAdapter) -> np.ndarray:
    """(2,) Nm: the given one, else the scenario's saturation, else the motors' peak."""
    if value is not None:
        return _pair("torque_limit", value)
    limit = scenario.torque_limit()
    return np.array(DEFAULT_TORQUE_LIMIT) if limit is None else limit


def _penalties(raw: EnvConfig) -> dict:
    """torque_safety (x torque limit), torque_penalty, action_rate_penalty, termination_penalty."""
    out = {}
    for name in ("torque_safety", "torque_penalty", "action_rate_penalty"):
        value = getattr(raw, name)
        if not (_is_number(value) and value >= 0):
            raise ValueError(f"{name} must be a number >= 0, got {value!r}")
        out[name] = float(value)
    if out["torque_safety"] < 1.0:
        raise ValueError(
            f"torque_safety must be >= 1 (a multiple of the torque limit), got {raw.torque_safety!r}"
        )
    fixed = raw.termination_penalty
    if fixed is not None and not (_is_number(fixed) and fixed >= 0):
        raise ValueError(f"termination_penalty must be None or a number >= 0, got {fixed!r}")
    out["termination_penalty"] = None if fixed is None else float(fixed)
    return out


def _baseline_model(kwargs, model, baseline, scenario: ScenarioAdapter) -> tuple[dict, object]:
    """The baseline's keyword arguments and its identified model (None: the paper's): the given
    one, else the scenario's ``base_model`` for a baseline by name."""
    kwargs = dict(kwargs or {})
    if model is None and isinstance(baseline, str) and "model" not in kwargs:
        model = scenario.scenario.base_model  # a scenario around an identified arm
    if model is None:
        return kwargs, None
    if not isinstance(baseline, str):
        raise ValueError("model= applies to the residual env's baseline given by name")
    from ..identification.model_file import load_model

    if isinstance(model, str):
        load_model(model)  # a bad file fails here, naming the problem
        return kwargs, model
    return kwargs, model if isinstance(model, dict) else load_model(model)


class ArmBatch:
    """``num_envs`` environments stepped together (the core of every env view).

    After :meth:`reset` / :meth:`step` the results live in preallocated arrays:
    ``obs`` (n, D) float32, ``reward`` (n,) float64, ``terminated`` / ``truncated`` (n,)
    bool. Row i uses the random generator ``rngs[i]`` for its episode draws (reference,
    randomized scenario, sensor noise), so a row equals a single env seeded the same.
    """

    def __init__(self, config: EnvConfig, num_envs: int) -> None:
        if isinstance(num_envs, bool) or int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        n = self.num_envs = int(num_envs)
        self.config = config
        self.dt = SAMPLE_PERIOD
        self.period = config.action_period
        self.horizon = config.horizon
        self.last = self.horizon * self.period  # N, the final sample index
        # The arm: the scenario's simulated rig, or what the caller gave (a UDP link, an Arm).
        self.rig = (
            config.scenario.make_rig(n)
            if config.backend == "sim"
            else open_arm(config.backend, num_envs=n)
        )
        self.rngs: list[np.random.Generator] = [np.random.default_rng() for _ in range(n)]
        self.episode_seeds = np.zeros(n, dtype=np.int64)  # rig seed of each row's episode
        self._apply = self.rig.apply_into  # the unchecked fast path; torque buffers are the core's
        self.scale = config.action_scale
        self.velocity_limit = config.velocity_limit
        self.safe_torque = config.torque_safety * config.torque_limit
        self.termination_penalty = (
            -1.0 if config.termination_penalty is None else config.termination_penalty
        )
        self.limit_cost = float(np.sum(config.velocity_limit**2))
        # References: one shared table for the paper trajectory, else one per row.
        paper = references.paper_reference(config.duration, self.dt)
        if config.reference == "paper":
            self.ref_w, self.ref_wdot = paper[0][None].copy(), paper[1][None].copy()
        else:
            self.ref_w = np.zeros((n, self.last + 1, 2))
            self.ref_wdot = np.zeros((n, self.last + 1, 2))
        self.err_hist = np.zeros((n, self.last + 1, 2))  # true w~ at samples 0..N, rad/s
        self.cfg = np.zeros(CFG_SIZE)
        c = self.cfg
        c[CFG_DT], c[CFG_TORQUE_PENALTY], c[CFG_TERMINATION_PENALTY] = (
            self.dt,
            config.torque_penalty,
            self.termination_penalty,
        )
        c[CFG_LIMIT_COST], c[CFG_SAMPLES], c[CFG_HORIZON], c[CFG_LAST] = (
            self.limit_cost,
            self.period,
            self.horizon,
            self.last,
        )
        c[CFG_WITH_BASE] = float(config.mode == "residual")
        c[CFG_ACTION_RATE_PENALTY] = config.action_rate_penalty
        c[CFG_VELOCITY_LIMIT : CFG_VELOCITY_LIMIT + 2] = config.velocity_limit
        c[CFG_TORQUE_LIMIT : CFG_TORQUE_LIMIT + 2] = config.torque_limit
        c[CFG_ACTION_SCALE : CFG_ACTION_SCALE + 2] = self.scale
        c[CFG_SAFE_TORQUE : CFG_SAFE_TORQUE + 2] = self.safe_torque
        self.fstate = np.zeros((n, F_SIZE))
        self.istate = np.zeros((n, 2), dtype=np.int64)
        self.flags = np.zeros((n, 3), dtype=np.bool_)
        # Named views of the packed state (n,) / (n, 2):
        self.k = self.istate[:, I_K]  # current sample per row
        self.steps = self.istate[:, I_STEPS]  # policy steps per row
        self.err_meas = self.fstate[:, F_ERR : F_ERR + 2]  # measured velocity error, rad/s
        self.xi = self.fstate[:, F_XI : F_XI + 2]  # integral of the measured velocity error, rad
        self.action_clipped = self.fstate[:, F_ACTION : F_ACTION + 2]
        self.reward = self.fstate[:, F_REWARD]
        self.unsafe = self.flags[:, B_UNSAFE]
        self.terminated = self.flags[:, B_TERMINATED]
        self.truncated = self.flags[:, B_TRUNCATED]
        self.w_now = np.zeros((n, 2))
        self.wdot_now = np.zeros((n, 2))
        self.torque = np.zeros((n, 2))  # commanded torque, Nm
        self.action_in = np.zeros((n, 2))
        self.obs = np.zeros((n, config.obs_size), dtype=np.float32)
        self.q_meas = np.zeros((n, 2))
        self.qdot_meas = np.zeros((n, 2))
        self._all = np.ones(n, dtype=np.bool_)
        self._residual = config.mode == "residual"
        # Residual mode: the component (baseline, held residual, observer, gate) the
        # deployed controller and +dob also use. Direct mode: the policy torque is held.
        self.control = None
        if self._residual:
            c[CFG_WITH_DISTURBANCE] = float(config.observe_disturbance)
            c[CFG_GATE] = config.residual_gate
            self.control = ResidualControl(config.make_baseline(), self.scale, self.period, observer=config.observe_disturbance,
                                           gate=config.residual_gate, compensate=config.compensate_disturbance,
                                           ramp=config.residual_ramp, observer_bandwidth=config.observer_bandwidth,
                                           filter_bandwidth=config.filter_bandwidth,
                                           compensation_period=config.compensation_period,
                                           velocity_lag=config.velocity_lag, num_envs=n)  # fmt: skip
            self.base, self.held = (
                self.control.base,
                self.control.held,
            )  # Nm: the baseline's torque, the residual
            self.disturbance, self.envelope = (
                self.control.disturbance,
                self.control.envelope,
            )  # Nm (zeros if no observer)
        else:
            self.base = np.zeros((n, 2))  # no baseline
            self.held = np.zeros((n, 2))  # policy torque held over the action period, Nm
            self.disturbance = self.envelope = np.zeros((n, 2))
        self.controller = None if self.control is None else self.control.baseline
        self.observer = None if self.control is None else self.control.observer
        # The optional tail of the residual observation (preview, previous residual): one
        # more compiled call per step, only when asked for.
        self._extras = bool(config.preview) or config.observe_previous_action
        self._preview = np.asarray(config.preview, dtype=np.int64)
        self._extras_start = obs_size(True, config.observe_disturbance) if self._extras else 0

    def _bind_measurement(self) -> None:
        """Bind the arm's live measured q, qdot and scoring velocity (valid until its next reset)."""
        cur = self.rig.current
        self._q_live, self._qdot_live, self._qdot_score = cur.q, cur.qdot, cur.scoring_qdot

    # --- episodes -------------------------------------------------------------------
    def reset(self, rows: np.ndarray | None = None) -> None:
        """Start new episodes in ``rows`` ((n,) bool, default all) and observe sample 0.

        Row i draws from ``rngs[i]``: first its rig seed (scenario draws, sensor noise),
        then its reference (for the family references).
        """
        rows = self._all if rows is None else np.asarray(rows, dtype=np.bool_)
        cfg = self.config
        cfg.scenario.reset_rows(self.rig, rows, self.rngs, self.episode_seeds, periods=self.last)
        self._bind_measurement()
        if cfg.reference != "paper":
            for i in np.flatnonzero(rows):
                self.ref_w[i], self.ref_wdot[i] = references.draw_reference(
                    cfg.reference, self.rngs[i], cfg.duration, self.dt, cfg.torque_limit
                )
        self.k[rows] = 0
        self.steps[rows] = 0
        self.action_clipped[rows] = 0.0
        self.terminated[rows] = False
        self.truncated[rows] = False
        self.reward[rows] = 0.0
        q_meas, qdot_meas = (
            self._q_live,
            self._qdot_live,
        )  # the arm's own arrays: other rows unchanged
        self.q_meas, self.qdot_meas = q_meas, qdot_meas
        _start(rows, self.ref_w, self.ref_wdot, self._qdot_score, qdot_meas, self.w_now, self.wdot_now,
               self.fstate, self.err_hist)  # fmt: skip
        if (
            self.control is not None
        ):  # restart the reset rows at this sample: d_hat, baseline torque
            self.control.reset(mask=rows)
            self.control.update(self.w_now, self.wdot_now, q_meas, qdot_meas, rows=rows)
        else:
            self.held[rows] = 0.0
        _observe(
            q_meas,
            qdot_meas,
            self.w_now,
            self.wdot_now,
            self.base,
            self.disturbance,
            self.cfg,
            self.fstate,
            self.obs,
        )
        if self._extras:
            _encode_extras(self.ref_w, self.k, self._preview, self.held, self.scale, self._extras_start,
                           self.config.observe_previous_action, self.obs)  # fmt: skip

    # --- one policy step --------------------------------------------------------------
    def step(self, actions: np.ndarray) -> None:
        """Advance every row one action period with ``actions`` (n, 2) in [-1, 1] (clipped)."""
        cfg, fstate, istate, flags, held = self.cfg, self.fstate, self.istate, self.flags, self.held
        if not _begin_step(actions, fstate, flags):
            bad = np.argwhere(~np.isfinite(actions))
            raise ValueError(
                f"action contains NaN or inf (at {bad[:4].tolist()}); actions must be finite"
            )
        apply, q_meas, qdot_meas, qdot_score = (
            self._apply,
            self._q_live,
            self._qdot_live,
            self._qdot_score,
        )
        ref_w, ref_wdot, w_now, wdot_now, err_hist, base = (
            self.ref_w,
            self.ref_wdot,
            self.w_now,
            self.wdot_now,
            self.err_hist,
            self.base,
        )
        dist = self.disturbance
        if self._residual:
            control, torque = self.control, self.torque
            control.hold(actions)
            command, update = control.command, control.update
            for _ in range(self.period):
                command(torque)
                apply(torque)
                _record(istate, ref_w, ref_wdot, qdot_score, qdot_meas, torque, cfg, w_now, wdot_now,
                        fstate, err_hist, flags)  # fmt: skip
                update(
                    w_now, wdot_now, q_meas, qdot_meas
                )  # d_hat from the torque just held; the next baseline torque
            _end_step(
                q_meas, qdot_meas, w_now, wdot_now, base, dist, cfg, fstate, istate, flags, self.obs
            )
            if self._extras:
                _encode_extras(ref_w, self.k, self._preview, held, self.scale, self._extras_start,
                               self.config.observe_previous_action, self.obs)  # fmt: skip
        else:
            _hold_rows(actions, self._all, self.scale, 0.0, self.envelope, held)
            for _ in range(self.period - 1):
                apply(held)
                _record(istate, ref_w, ref_wdot, qdot_score, qdot_meas, held, cfg, w_now, wdot_now,
                        fstate, err_hist, flags)  # fmt: skip
            apply(held)
            _record_end_step(istate, ref_w, ref_wdot, qdot_score, q_meas, qdot_meas, held, cfg, w_now, wdot_now, base, dist,
                             fstate, err_hist, flags, self.obs)  # fmt: skip

    # --- episode results ----------------------------------------------------------------
    def episode_metrics(self, i: int) -> dict:
        """L2_T (rad/s), peak |w~| (deg/s) and the torque's smoothness of row i's episode so far.

        ``dtau_rms`` (2,) Nm per 1 ms sample: the RMS of the commanded torque's
        sample-to-sample change per joint (``agents.evaluation.torque_smoothness``'s
        ``dtau RMS``, here of the torque the env commands)."""
        k = int(min(self.k[i], self.last))
        history = self.err_hist[i, : k + 1][:, None, :]  # (k + 1, 1, 2), as Trial.velocity_error
        changes = max(int(self.k[i]) - 1, 1)  # k samples commanded, k - 1 changes
        return {
            "l2t": float(np.atleast_1d(l2t(history, dt=self.dt))[0]),
            "peak_error_deg_s": np.atleast_2d(peak_error_deg_s(history))[0],
            "dtau_rms": np.sqrt(self.fstate[i, F_DTAU_SQ : F_DTAU_SQ + 2] / changes),
            "episode_time": k * self.dt,
        }

    def final_info(self, i: int) -> dict:
        """The info of row i's last step: episode metrics and why it ended."""
        info = self.episode_metrics(i)
        info["terminated_by_safety"] = bool(self.terminated[i])
        return info

    def set_state(self, q=None, qdot=None, z=None, rows: np.ndarray | None = None) -> None:
        """Overwrite the plant state of ``rows`` (tests and what-if studies); (n, 2) or (2,).
        Only on a simulated rig (a real arm's state is not ours to set)."""
        rows = self._all if rows is None else np.asarray(rows, dtype=np.bool_)
        if not isinstance(self.rig, Rig):
            raise TypeError(f"set_state needs a simulated rig, not {type(self.rig).__name__}")
        plant = self.rig.plant
        for name, value in (("q", q), ("qdot", qdot), ("z", z)):
            if value is not None:
                getattr(plant, name)[rows] = np.broadcast_to(
                    np.asarray(value, dtype=np.float64), (self.num_envs, 2)
                )[rows]
