"""The residual policies' observation encoder, shared by the env and the deployed controller.

One compiled kernel turns a sample's measurement, reference, baseline torque and
disturbance estimate into the normalised float32 rows a policy sees; the residual env
(:mod:`dahl_gym.envs.core`) and :class:`agents.ResidualController` (numpy only, on the
hardware) both call it, so what a policy saw in training is what it sees deployed.

Row layout (normalised by the scales below, then clipped to [-OBS_CLIP, OBS_CLIP]):

=========  ===============================================  =====================
index      meaning                                          scale
=========  ===============================================  =====================
0-3        sin q1, cos q1, sin q2, cos q2 (measured q)       -
4-5        measured qdot                                    VELOCITY_SCALE rad/s
6-7        w_d                                              VELOCITY_SCALE rad/s
8-9        wdot_d                                           ACCELERATION_SCALE
10-11      measured velocity error w_d - qdot               ERROR_SCALE rad/s
12-13      its integral xi                                  INTEGRAL_SCALE rad
14-15      baseline torque (residual mode)                  the torque limit, Nm
16-17      disturbance estimate d_hat (observe_disturbance)  the residual bound, Nm
next 2P    reference preview (``preview``, P offsets m_p):   VELOCITY_SCALE rad/s
           w_d(k + m_p) - w_d(k), joint 1 then joint 2,
           per offset in the given order
last 2     previous residual (observe_previous_action):     the residual bound, Nm
           the residual held over the period just ended
=========  ===============================================  =====================

The optional blocks come in that order after the base rows: d_hat (at 16-17 when on),
then the preview (at 16 or 18 + 2p, 2p + 1 for offset p), then the previous residual.
The preview reads the episode's reference table at sample k + m_p (in samples of 1 ms),
held at its last sample beyond the end, the same way in the env and in
:class:`agents.ResidualController` (:func:`encode_extras`, one kernel for both).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

VELOCITY_SCALE = 5.0  # rad/s
ACCELERATION_SCALE = 50.0  # rad/s^2
ERROR_SCALE = 0.1  # rad/s
INTEGRAL_SCALE = 0.01  # rad
OBS_CLIP = 10.0  # every normalised entry is clipped to [-OBS_CLIP, OBS_CLIP]

#: The rows 0-13 both envs observe: (indices, meaning, unit, scale, min) (max = OBS_CLIP).
MEASURED_ROWS = (
    ("0, 1", "sin, cos of measured q1", "-", 1, -1),
    ("2, 3", "sin, cos of measured q2", "-", 1, -1),
    ("4, 5", "measured joint velocity qdot1, qdot2", "rad/s", VELOCITY_SCALE, -OBS_CLIP),
    ("6, 7", "desired velocity w_d1, w_d2", "rad/s", VELOCITY_SCALE, -OBS_CLIP),
    ("8, 9", "desired acceleration wdot_d1, wdot_d2", "rad/s^2", ACCELERATION_SCALE, -OBS_CLIP),
    ("10, 11", "measured velocity error w_d - qdot", "rad/s", ERROR_SCALE, -OBS_CLIP),
    ("12, 13", "integral of the measured velocity error", "rad", INTEGRAL_SCALE, -OBS_CLIP),
)


def observation_table(indent: str = "") -> str:
    """The Markdown table of :data:`MEASURED_ROWS` (header included), one line each, for the
    envs' docstrings; the residual env's docstring continues it with its own rows."""
    lines = ["| index | observation | unit | scale | min | max |", "|---|---|---|---|---|---|"]
    for index, meaning, unit, scale, low in MEASURED_ROWS:
        high = 1 if low == -1 else OBS_CLIP
        lines.append(f"| {index} | {meaning} | {unit} | {scale:g} | {low:g} | {high:g} |")
    return "".join(f"{indent}{line}\n" for line in lines)


def obs_size(
    residual: bool, observe_disturbance: bool = False, preview=(), previous_action: bool = False
) -> int:
    """Entries per row: 14 (direct torque), 16 (residual), 18 (residual + d_hat), plus 2
    per preview offset (``preview``: the offsets, or their number) and 2 for the previous
    residual."""
    if not residual:
        return 14
    count = preview if isinstance(preview, (int, np.integer)) else len(preview)
    return (18 if observe_disturbance else 16) + 2 * int(count) + (2 if previous_action else 0)


def preview_offsets(preview, action_period: int = 1) -> tuple[int, ...]:
    """The preview offsets in samples (1 ms) from the option's forms: 0 / None / [] (off),
    an int N (N offsets evenly up to N action periods: P, 2P, ..., NP samples), or a list of
    offsets in ms (whole numbers >= 1, e.g. ``[5, 10, 20, 40]``). ValueError otherwise."""
    if preview is None or preview is False:
        return ()
    if isinstance(preview, bool):
        raise ValueError(
            f"preview must be 0, a number of offsets or a list of offsets in ms, got {preview!r}"
        )
    if isinstance(preview, (int, np.integer)):
        if preview < 0:
            raise ValueError(f"preview must be >= 0 (a number of offsets), got {preview!r}")
        return tuple(int(action_period) * (p + 1) for p in range(int(preview)))
    if isinstance(preview, (str, bytes)) or not hasattr(preview, "__iter__"):
        raise ValueError(
            f"preview must be 0, a number of offsets or a list of offsets in ms, got {preview!r}"
        )
    out = []
    for v in preview:
        ok = (
            isinstance(v, (int, float, np.integer, np.floating))
            and not isinstance(v, bool)
            and math.isfinite(v)
        )
        if not ok or v != int(v) or v < 1:
            raise ValueError(
                f"preview offsets must be whole numbers of ms >= 1, got {v!r} in {list(preview)!r}"
            )
        out.append(int(v))
    return tuple(out)


@njit(cache=True, inline="always")
def _clip(v):
    if not (v <= OBS_CLIP):  # also maps NaN to the bound
        return OBS_CLIP
    if v < -OBS_CLIP:
        return -OBS_CLIP
    return v


# inlined into the env's kernels; observe() calls it from Python (then compiled on its own)
@njit(cache=True, inline="always")
def _encode_rows(
    q,
    qdot,
    w_d,
    wdot_d,
    error,
    integral,
    base,
    dist,
    torque_limit,
    action_scale,
    with_base,
    with_dist,
    obs,
):
    """Fill ``obs`` (n, 14/16/18) float32 (see the module docstring). Every input (n, 2)
    (``error``, ``integral`` may be strided views); torque_limit, action_scale (2,) Nm."""
    for i in range(obs.shape[0]):
        for j in range(2):
            obs[i, 2 * j] = math.sin(q[i, j])
            obs[i, 2 * j + 1] = math.cos(q[i, j])
            obs[i, 4 + j] = _clip(qdot[i, j] / VELOCITY_SCALE)
            obs[i, 6 + j] = _clip(w_d[i, j] / VELOCITY_SCALE)
            obs[i, 8 + j] = _clip(wdot_d[i, j] / ACCELERATION_SCALE)
            obs[i, 10 + j] = _clip(error[i, j] / ERROR_SCALE)
            obs[i, 12 + j] = _clip(integral[i, j] / INTEGRAL_SCALE)
            if with_base:
                obs[i, 14 + j] = _clip(base[i, j] / torque_limit[j])
            if with_dist:
                obs[i, 16 + j] = _clip(dist[i, j] / action_scale[j])


@njit(cache=True)
def _encode_extras(ref_w, k, offsets, held, action_scale, start, with_previous, obs):
    """The optional tail of the residual rows (see the module docstring), from ``start``.

    ref_w: the reference tables (1 or n, N + 1, 2) rad/s (one shared, or one per row); k:
    (n,) the rows' sample index; offsets: (P,) int64 samples; held: (n, 2) Nm, the residual
    held over the period just ended; action_scale (2,) Nm per unit action.
    """
    shared = ref_w.shape[0] == 1
    last = ref_w.shape[1] - 1
    p_count = offsets.shape[0]
    for i in range(obs.shape[0]):
        r = 0 if shared else i
        ki = k[i]
        k0 = ki if ki <= last else last
        for p in range(p_count):
            kp = ki + offsets[p]
            if kp > last:
                kp = last
            for j in range(2):
                obs[i, start + 2 * p + j] = _clip(
                    (ref_w[r, kp, j] - ref_w[r, k0, j]) / VELOCITY_SCALE
                )
        if with_previous:
            for j in range(2):
                obs[i, start + 2 * p_count + j] = _clip(held[i, j] / action_scale[j])


def encode_extras(
    ref_w, k, offsets, held, action_scale, start: int, with_previous: bool, obs
) -> None:
    """:func:`_encode_extras` with its inputs made contiguous where needed (the deployed controller's path)."""
    _encode_extras(np.ascontiguousarray(ref_w, dtype=np.float64), np.ascontiguousarray(k, dtype=np.int64),
                   np.ascontiguousarray(offsets, dtype=np.int64), np.ascontiguousarray(held, dtype=np.float64),
                   np.ascontiguousarray(action_scale, dtype=np.float64).reshape(2), int(start), bool(with_previous),
                   obs)  # fmt: skip


def observe(q_meas, qdot_meas, w_d, wdot_d, base_torque, velocity_error, error_integral, torque_limit, out=None,
            disturbance=None, action_scale=None) -> np.ndarray:  # fmt: skip
    """The residual observation rows, for a policy run outside the env.

    q_meas (rad), qdot_meas (rad/s), w_d (rad/s), wdot_d (rad/s^2), base_torque (Nm),
    velocity_error = w_d - qdot_meas (rad/s), error_integral (rad), each (n, 2);
    torque_limit (2,) Nm. With ``disturbance`` (n, 2) Nm (the estimate of
    :class:`dahl_gym.disturbance.DisturbanceObserver`) and ``action_scale`` (2,) Nm per unit
    action, the rows have 18 entries (``observe_disturbance=True``), else 16. Returns
    (n, 16 or 18) float32 (``out`` if given), exactly as the residual env's.
    """
    n = np.shape(q_meas)[0]
    with_dist = disturbance is not None
    if with_dist and action_scale is None:
        raise ValueError(
            "observe: a disturbance estimate needs the action_scale (Nm per unit action)"
        )
    out = np.zeros((n, obs_size(True, with_dist)), dtype=np.float32) if out is None else out
    f64 = [np.ascontiguousarray(a, dtype=np.float64) for a in (q_meas, qdot_meas, w_d, wdot_d, velocity_error,
                                                                 error_integral, base_torque)]  # fmt: skip
    dist = np.ascontiguousarray(disturbance, dtype=np.float64) if with_dist else np.zeros((n, 2))
    scale = (
        np.zeros(2)
        if action_scale is None
        else np.ascontiguousarray(action_scale, dtype=np.float64).reshape(2)
    )
    _encode_rows(
        *f64,
        dist,
        np.ascontiguousarray(torque_limit, dtype=np.float64).reshape(2),
        scale,
        True,
        with_dist,
        out,
    )
    return out
