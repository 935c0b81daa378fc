"""The simulated arm: rigid body (paper eq. 1) with bristle friction per joint.

Integration (see ``docs/physics.md``, "Integration"): the torque is held over the control
period ``dt`` (zero-order hold) and the plant takes ``substeps`` sub-steps inside it
(default 1). A sub-step is one classical RK4 step for (q, qdot) in which the stiff
bristle is never integrated in time. Dahl's model is rate-independent, so along a motion
in one direction the bristle is an exact function of the displacement
(:func:`dahl_gym.friction._bristle_after_displacement`), and every RK4 stage takes z
from its own displacement from the start of the sub-step. Presliding (z follows the
displacement: a spring of stiffness sigma0) and sliding (z at its bound) are then
smooth functions of q, and RK4 keeps its order. The one kink is a velocity reversal,
where the bristle's memory restarts: a sub-step is split at the reversal time predicted
from its first stage, ``t = -qdot / qddot``, so that each piece moves one way. The
scheme is stable for any bristle stiffness and keeps ``|z| <= fc / sigma0`` exactly.

A Stribeck level makes the bristle rate-dependent, steeply so for |qdot| near the
Stribeck velocity vs: on a row with a Stribeck effect, a period in which a Stribeck
joint moves slower than ``STRIBECK_BAND`` vs (or reverses) takes ``STRIBECK_REFINE``
times the sub-steps. Rows without Stribeck (the paper plant) are unchanged, bit for bit.

State is batch-first: q, qdot, z each (num_envs, 2), in rad, rad/s, rad.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numba import njit

from .dynamics import _coriolis_times_trig, _gravity_trig, _inertia_trig, as_batch
from .friction import _bristle_after_displacement, _bristle_relaxed
from .params import (
    ARM_SIZE,
    FRICTION_COULOMB_NEG,
    FRICTION_COULOMB_POS,
    FRICTION_POSITION_AMPLITUDE,
    FRICTION_POSITION_PERIODS,
    FRICTION_POSITION_PHASE,
    FRICTION_RIPPLE_AMPLITUDE,
    FRICTION_RIPPLE_PERIODS,
    FRICTION_SIGMA0,
    FRICTION_SIGMA1,
    FRICTION_SIZE,
    FRICTION_STATIC_RATIO,
    FRICTION_STRIBECK_VELOCITY,
    FRICTION_VISCOUS,
    SAMPLE_PERIOD,
    PlantParams,
)

#: Sub-steps per 1 ms control period; chosen by the convergence study in
#: docs/physics.md (every controller's L2_T within 0.5 % of a 16x finer run).
DEFAULT_SUBSTEPS = 1

#: A period of a row with a Stribeck effect is integrated with this many times the
#: sub-steps when a Stribeck joint's velocity is within :data:`STRIBECK_BAND` Stribeck
#: velocities of zero at its start or end, or changes sign in it: there the level
#: ``exp(-(v/vs)^2)`` is steep and the bristle rate-dependent, and one sub-step is not
#: converged on every rig (docs/physics.md, "Convergence study"). Rows without Stribeck
#: (the paper plant) never refine.
STRIBECK_REFINE = 4
#: Half-width of the refined velocity band, in Stribeck velocities (exp(-9) ~ 1e-4).
STRIBECK_BAND = 3.0

#: At most this many pieces per sub-step: a reversal of each joint, then the rest.
_MAX_PIECES = 3
#: A reversal predicted within this fraction of the sub-step from the start of a piece is
#: not split off (the motion before it is negligible).
_SHORTEST_PIECE = 1e-3
#: Largest stage angle increment (rad) for which sin/cos are shifted by a polynomial
#: instead of recomputed.
_MAX_SHIFT = 0.05

#: Fused multiply-add only: no reassociation and no finite-math assumptions, so the
#: kernel stays deterministic (an env's result does not depend on the batch).
_CONTRACT = {"contract"}

# The kernel reads parameter rows into tuples (below): array views inside the env loop
# cost atomic reference counts, which were half of the kernel's time.
assert ARM_SIZE == 8 and FRICTION_SIZE == 12, "update _arm_row/_joint_row for the new layout"
#: Derived entries appended to a joint's tuple: the bristle bounds fc± / sigma0 (rad) and
#: their inverses, so that the Dahl stages need no division.
_BOUND_POS, _BOUND_NEG, _RATE_POS, _RATE_NEG = range(FRICTION_SIZE, FRICTION_SIZE + 4)


@njit(cache=True, inline="always", fastmath=_CONTRACT)
def _arm_row(arm, k):
    """Row k of the packed arm array (p, ARM_SIZE) as a tuple, ``ARM_*`` order."""
    return (arm[k, 0], arm[k, 1], arm[k, 2], arm[k, 3], arm[k, 4], arm[k, 5], arm[k, 6], arm[k, 7])


@njit(cache=True, inline="always", fastmath=_CONTRACT)
def _joint_row(fric, k, j):
    """Joint j of row k of the packed friction array (p, 2, FRICTION_SIZE) as a tuple,
    ``FRICTION_*`` order, then ``_BOUND_POS``, ``_BOUND_NEG``, ``_RATE_POS``, ``_RATE_NEG``."""
    bound_pos = fric[k, j, FRICTION_COULOMB_POS] / fric[k, j, FRICTION_SIGMA0]
    bound_neg = fric[k, j, FRICTION_COULOMB_NEG] / fric[k, j, FRICTION_SIGMA0]
    return (
        fric[k, j, 0], fric[k, j, 1], fric[k, j, 2], fric[k, j, 3], fric[k, j, 4], fric[k, j, 5],
        fric[k, j, 6], fric[k, j, 7], fric[k, j, 8], fric[k, j, 9], fric[k, j, 10], fric[k, j, 11],
        bound_pos, bound_neg, 1.0 / bound_pos, 1.0 / bound_neg,
    )  # fmt: skip


@njit(cache=True, inline="always", fastmath=_CONTRACT)
def _shifted_sin_cos(angle, sin_angle, cos_angle, delta):
    """(sin, cos) of ``angle + delta`` from those of ``angle``.

    Angle addition with Taylor polynomials of sin/cos delta (truncation < 1e-17 for
    |delta| <= _MAX_SHIFT); recomputed directly for larger increments.
    """
    if abs(delta) > _MAX_SHIFT:
        return math.sin(angle + delta), math.cos(angle + delta)
    d2 = delta * delta
    sin_d = delta * (1.0 - d2 * (1.0 / 6.0) * (1.0 - d2 * (1.0 / 20.0) * (1.0 - d2 * (1.0 / 42.0))))
    cos_d = 1.0 - d2 * 0.5 * (
        1.0 - d2 * (1.0 / 12.0) * (1.0 - d2 * (1.0 / 30.0) * (1.0 - d2 * (1.0 / 56.0)))
    )
    return sin_angle * cos_d + cos_angle * sin_d, cos_angle * cos_d - sin_angle * sin_d


# The LuGre/Stribeck/position terms (inert in the paper's plant) are separate compiled
# functions, called only when active: inlining them into every stage made the kernel
# several times slower to compile.
@njit(cache=True, fastmath=_CONTRACT)
def _lugre_bound(joint, q, bound, speed):
    """The Dahl bound fc±/sigma0 (rad) times the LuGre level factors at angle q (rad) and
    ``speed`` (rad/s): ``(1 + A sin(k q + phi)) (1 + (fs/fc - 1) exp(-(v/vs)^2))``."""
    amplitude, ratio = joint[FRICTION_POSITION_AMPLITUDE], joint[FRICTION_STATIC_RATIO]
    if amplitude != 0.0:
        bound *= 1.0 + amplitude * math.sin(
            joint[FRICTION_POSITION_PERIODS] * q + joint[FRICTION_POSITION_PHASE]
        )
    if ratio != 1.0:
        x = speed / joint[FRICTION_STRIBECK_VELOCITY]
        bound *= 1.0 + (ratio - 1.0) * math.exp(-x * x)
    return bound


@njit(cache=True, inline="always", fastmath=_CONTRACT)
def _steady_state(joint, q, forward, speed):
    """Bristle bound ``z_ss = level / sigma0`` (rad) of one joint at angle q (rad), moving
    forward (bool: qdot >= 0) or back at ``speed`` (rad/s), and its inverse.

    With the default parameters the level is fc and ``zdot = v - |v| z / z_ss`` is Dahl's
    eq. (2); otherwise :func:`_lugre_bound`.
    """
    if forward:
        bound, rate = joint[_BOUND_POS], joint[_RATE_POS]
    else:
        bound, rate = joint[_BOUND_NEG], joint[_RATE_NEG]
    if joint[FRICTION_POSITION_AMPLITUDE] != 0.0 or joint[FRICTION_STATIC_RATIO] != 1.0:
        bound = _lugre_bound(joint, q, bound, speed)
        rate = 1.0 / bound
    return bound, rate


@njit(cache=True, fastmath=_CONTRACT)
def _bristle_position_dependent(joint, q0, z0, displacement, speed):
    """:func:`_bristle_along` when the bound depends on q: taken at both ends of the path."""
    forward = displacement > 0.0
    start, _ = _steady_state(joint, q0, forward, speed)
    end, _ = _steady_state(joint, q0 + displacement, forward, speed)
    return _bristle_after_displacement(z0, displacement, start, end)


@njit(cache=True, inline="always", fastmath=_CONTRACT)
def _bristle_along(joint, q0, z0, displacement, v):
    """Bristle state (rad) after a monotone ``displacement`` (rad) from (q0, z0), in the
    direction of the displacement, with the Stribeck level at speed |v| (rad/s)."""
    if displacement == 0.0:
        return z0
    if joint[FRICTION_POSITION_AMPLITUDE] != 0.0:
        return _bristle_position_dependent(joint, q0, z0, displacement, abs(v))
    bound, rate = _steady_state(joint, q0, displacement > 0.0, abs(v))
    return _bristle_relaxed(z0, displacement, bound, rate)


@njit(cache=True, fastmath=_CONTRACT)
def _bristle_damping(joint, q, v, z):
    """LuGre's ``sigma1 zdot`` (Nm) at angle q, velocity v, bristle z."""
    rate = _steady_state(joint, q, v >= 0.0, abs(v))[1]
    return joint[FRICTION_SIGMA1] * (v - abs(v) * rate * z)


@njit(cache=True, inline="always", fastmath=_CONTRACT)
def _friction_torque(joint, q0, z0, displacement, v):
    """Friction plus ripple torque (Nm) opposing the motor at one joint, at a stage
    ``displacement`` (rad) from the sub-step start (q0, z0), stage velocity v.

    ``sigma0 z + sigma1 zdot + fv v`` (eq. 3; sigma1 = 0 for Dahl), z after the displacement.
    """
    q = q0 + displacement
    z = _bristle_along(joint, q0, z0, displacement, v)
    torque = joint[FRICTION_SIGMA0] * z + joint[FRICTION_VISCOUS] * v
    if joint[FRICTION_SIGMA1] != 0.0:
        torque += _bristle_damping(joint, q, v, z)
    ripple = joint[FRICTION_RIPPLE_AMPLITUDE]
    if ripple != 0.0:
        torque += ripple * math.sin(joint[FRICTION_RIPPLE_PERIODS] * q)
    return torque


@njit(cache=True, inline="always", fastmath=_CONTRACT)
def _acceleration(arm, joint1, joint2, start, trig, d1, d2, v1, v2, tau1, tau2):
    """qddot (rad/s^2) from eq. (1) at a stage displaced (d1, d2) from the sub-step start,
    with stage velocity (v1, v2).

    start = (q1, q2, z1, z2) and trig = (sin q1, cos q1, sin q2, cos q2) at the start.
    M, C qdot and g come from :mod:`dahl_gym.dynamics` (its sin/cos forms), the single
    source of those formulas.
    """
    q1, q2, z1, z2 = start
    sin1, cos1 = _shifted_sin_cos(q1, trig[0], trig[1], d1)
    sin2, cos2 = _shifted_sin_cos(q2, trig[2], trig[3], d2)
    f1 = _friction_torque(joint1, q1, z1, d1, v1)
    f2 = _friction_torque(joint2, q2, z2, d2, v2)
    m11, m12, m22 = _inertia_trig(arm, cos2)
    c1, c2 = _coriolis_times_trig(arm, sin2, v1, v2, v1, v2)
    g1, g2 = _gravity_trig(arm, sin1, sin1 * cos2 + cos1 * sin2)  # sin(q1 + q2)
    r1 = tau1 - c1 - g1 - f1
    r2 = tau2 - c2 - g2 - f2
    inv_det = 1.0 / (m11 * m22 - m12 * m12)
    return (m22 * r1 - m12 * r2) * inv_det, (m11 * r2 - m12 * r1) * inv_det


@njit(cache=True, inline="always", fastmath=_CONTRACT)
def _until_reversal(v, acc, step, shortest):
    """``step``, or the sooner predicted time ``-v / acc`` at which v crosses zero."""
    if v * acc < 0.0:
        crossing = -v / acc
        if shortest < crossing < step:
            return crossing
    return step


@njit(cache=True, inline="always", fastmath=_CONTRACT)
def _rk4_piece(arm, joint1, joint2, q1, q2, v1, v2, z1, z2, tau1, tau2, left, split, shortest):
    """One RK4 step from (q, qdot, z) over ``left`` s or, if ``split``, up to the first
    velocity reversal predicted from the first stage (if later than ``shortest``).

    Stages take z from their displacement; the bristles end at the step's displacement.
    Returns (q1, q2, v1, v2, z1, z2, step length).
    """
    trig = (math.sin(q1), math.cos(q1), math.sin(q2), math.cos(q2))
    start = (q1, q2, z1, z2)
    h = left
    sum_v1 = sum_v2 = sum_a1 = sum_a2 = 0.0  # v + 2 p + 2 r + w and the same of qddot
    moving1, moving2 = v1, v2  # the velocity that displaces the next stage
    a1 = a2 = 0.0
    for stage in range(4):  # at 0, h/2, h/2, h; one loop keeps the compiled code small
        c = 0.0 if stage == 0 else (h if stage == 3 else 0.5 * h)
        weight = 2.0 if stage == 1 or stage == 2 else 1.0
        s1, s2 = v1 + c * a1, v2 + c * a2
        a1, a2 = _acceleration(
            arm, joint1, joint2, start, trig, c * moving1, c * moving2, s1, s2, tau1, tau2
        )
        if stage == 0 and split:
            h = _until_reversal(v1, a1, h, shortest)
            h = _until_reversal(v2, a2, h, shortest)
        sum_v1 += weight * s1
        sum_v2 += weight * s2
        sum_a1 += weight * a1
        sum_a2 += weight * a2
        moving1, moving2 = s1, s2
    sixth = h * (1.0 / 6.0)
    dq1, dq2 = sixth * sum_v1, sixth * sum_v2
    z1 = _bristle_along(joint1, q1, z1, dq1, dq1 / h)  # Stribeck level at the mean velocity
    z2 = _bristle_along(joint2, q2, z2, dq2, dq2 / h)
    return q1 + dq1, q2 + dq2, v1 + sixth * sum_a1, v2 + sixth * sum_a2, z1, z2, h


@njit(cache=True, inline="always", fastmath=_CONTRACT)
def _substeps(arm_k, joint1, joint2, q1, q2, v1, v2, z1, z2, tau1, tau2, dt, substeps):
    """One control period of ``dt`` s at ``substeps`` RK4 sub-steps from (q, qdot, z), each
    split at a predicted velocity reversal (:func:`_rk4_piece`). Returns (q1, q2, v1, v2, z1, z2)."""
    h = dt / substeps
    shortest = _SHORTEST_PIECE * h
    for _ in range(substeps):
        left = h
        for piece in range(_MAX_PIECES):
            q1, q2, v1, v2, z1, z2, step = _rk4_piece(
                arm_k,
                joint1,
                joint2,
                q1,
                q2,
                v1,
                v2,
                z1,
                z2,
                tau1,
                tau2,
                left,
                piece < _MAX_PIECES - 1,
                shortest,
            )
            left -= step
            if left <= 0.0:
                break
    return q1, q2, v1, v2, z1, z2


@njit(cache=True, fastmath=_CONTRACT)
def _refined_period(arm_k, joint1, joint2, q1, q2, v1, v2, z1, z2, tau1, tau2, dt, substeps):
    """:func:`_substeps` compiled once more, not inlined, for the refined Stribeck periods
    (so that the paper plant's loop in :func:`_advance` stays as small as it was)."""
    return _substeps(arm_k, joint1, joint2, q1, q2, v1, v2, z1, z2, tau1, tau2, dt, substeps)


@njit(cache=True, inline="always", fastmath=_CONTRACT)
def _near_stribeck(joint, start, end):
    """Whether a joint with a Stribeck effect has |v| within STRIBECK_BAND vs at the
    start or ``end`` velocity (rad/s) of a period, or changes direction in it."""
    if joint[FRICTION_STATIC_RATIO] == 1.0:
        return False
    band = STRIBECK_BAND * joint[FRICTION_STRIBECK_VELOCITY]
    return start * end <= 0.0 or abs(start) < band or abs(end) < band


@njit(cache=True, fastmath=_CONTRACT)
def _advance(arm, fric, q, qdot, z, tau, dt, substeps, refine):
    """Advance every env one control period in place. arm (p, ARM_SIZE), fric (p, 2, K), p in {1, n}.

    A row with a Stribeck effect takes ``refine`` times the sub-steps in the periods
    where a Stribeck joint's velocity is near zero (:func:`_near_stribeck`): decided from
    the start velocity, else the period is integrated as usual and redone, refined, if
    its end velocity is near zero or of the other sign.
    """
    n = q.shape[0]
    per_env = arm.shape[0] > 1
    refined = substeps * refine
    for i in range(n):
        k = i if per_env else 0
        arm_k = _arm_row(arm, k)
        joint1, joint2 = _joint_row(fric, k, 0), _joint_row(fric, k, 1)
        q1, q2 = q[i, 0], q[i, 1]
        v1, v2 = qdot[i, 0], qdot[i, 1]
        z1, z2 = z[i, 0], z[i, 1]
        tau1, tau2 = tau[i, 0], tau[i, 1]
        stribeck = refine > 1 and (
            joint1[FRICTION_STATIC_RATIO] != 1.0 or joint2[FRICTION_STATIC_RATIO] != 1.0
        )
        if stribeck and (_near_stribeck(joint1, v1, v1) or _near_stribeck(joint2, v2, v2)):
            q1, q2, v1, v2, z1, z2 = _refined_period(
                arm_k, joint1, joint2, q1, q2, v1, v2, z1, z2, tau1, tau2, dt, refined
            )
            q[i, 0], q[i, 1] = q1, q2
            qdot[i, 0], qdot[i, 1] = v1, v2
            z[i, 0], z[i, 1] = z1, z2
            continue
        q1, q2, v1, v2, z1, z2 = _substeps(
            arm_k, joint1, joint2, q1, q2, v1, v2, z1, z2, tau1, tau2, dt, substeps
        )
        if stribeck and (
            _near_stribeck(joint1, qdot[i, 0], v1) or _near_stribeck(joint2, qdot[i, 1], v2)
        ):
            q1, q2, v1, v2, z1, z2 = _refined_period(
                arm_k,
                joint1,
                joint2,
                q[i, 0],
                q[i, 1],
                qdot[i, 0],
                qdot[i, 1],
                z[i, 0],
                z[i, 1],
                tau1,
                tau2,
                dt,
                refined,
            )
        q[i, 0], q[i, 1] = q1, q2
        qdot[i, 0], qdot[i, 1] = v1, v2
        z[i, 0], z[i, 1] = z1, z2


@njit(cache=True)
def _rollout(arm, fric, q, qdot, z, torques, dt, substeps, refine, q_out, qdot_out, z_out):
    """Open-loop run over ``torques`` (T, n, 2); writes the state after each period."""
    for t in range(torques.shape[0]):
        _advance(arm, fric, q, qdot, z, torques[t], dt, substeps, refine)
        q_out[t] = q
        qdot_out[t] = qdot
        z_out[t] = z


def pack_params(params: PlantParams | Sequence[PlantParams]) -> tuple[np.ndarray, np.ndarray]:
    """Packed (arm (p, ARM_SIZE), friction (p, 2, K)) arrays for one or p parameter sets."""
    plist = [params] if isinstance(params, PlantParams) else list(params)
    if not plist or not all(isinstance(p, PlantParams) for p in plist):
        raise TypeError("params must be a PlantParams or a non-empty sequence of them")
    arm = np.stack([p.arm.as_array() for p in plist])
    fric = np.stack([p.friction_array() for p in plist])
    return arm, fric


class ArmPlant:
    """A batch of ``num_envs`` simulated arms sharing one compiled step.

    Args:
        params: one :class:`PlantParams` for all envs, or one per env.
        num_envs: batch size n.
        dt: control period in s (torque held over it); the paper's 1 ms by default.
        substeps: plant sub-steps per control period (default from the convergence study).
        stribeck_refine: sub-steps multiplier in the periods where a joint with a
            Stribeck effect moves slower than STRIBECK_BAND Stribeck velocities (default
            STRIBECK_REFINE; 1 = never refine, the scheme before the study covered lab).
            Inert on rows without Stribeck, such as the paper plant.

    State arrays ``q`` (rad), ``qdot`` (rad/s), ``z`` (rad) have shape (n, 2) and are
    updated in place by :meth:`step`. Start: at rest at q = 0 with relaxed bristles.
    """

    def __init__(
        self,
        params: PlantParams | Sequence[PlantParams] = PlantParams(),
        num_envs: int = 1,
        dt: float = SAMPLE_PERIOD,
        substeps: int = DEFAULT_SUBSTEPS,
        stribeck_refine: int = STRIBECK_REFINE,
    ) -> None:
        if int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs}")
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt}")
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps}")
        if int(stribeck_refine) != stribeck_refine or stribeck_refine < 1:
            raise ValueError(f"stribeck_refine must be a positive integer, got {stribeck_refine}")
        self.num_envs = int(num_envs)
        self.dt = float(dt)
        self.substeps = int(substeps)
        self.stribeck_refine = int(stribeck_refine)
        self.set_params(params)
        self.q = np.zeros((self.num_envs, 2))
        self.qdot = np.zeros((self.num_envs, 2))
        self.z = np.zeros((self.num_envs, 2))

    def set_params(self, params: PlantParams | Sequence[PlantParams]) -> None:
        """Replace the plant parameters (one set, or one per env)."""
        arm, fric = pack_params(params)
        if arm.shape[0] not in (1, self.num_envs):
            raise ValueError(f"got {arm.shape[0]} parameter sets for {self.num_envs} envs")
        self._arm, self._fric = arm, fric

    def set_packed_params(self, arm: np.ndarray, friction: np.ndarray) -> None:
        """Replace the parameters with packed arrays, without building PlantParams.

        arm: (p, ARM_SIZE), friction: (p, 2, FRICTION_SIZE), in the ``ARM_*`` /
        ``FRICTION_*`` column layout of :mod:`dahl_gym.params`, p in {1, num_envs}. For
        callers that change parameters every sample (the rig's friction drift) or draw
        them vectorised (randomized scenarios); the values are not re-validated.
        """
        arm = np.ascontiguousarray(arm, dtype=np.float64)
        friction = np.ascontiguousarray(friction, dtype=np.float64)
        if (
            arm.ndim != 2
            or arm.shape[1] != ARM_SIZE
            or friction.shape != (arm.shape[0], 2, FRICTION_SIZE)
        ):
            raise ValueError(
                f"packed params must be (p, {ARM_SIZE}) and (p, 2, {FRICTION_SIZE}), got {arm.shape}, {friction.shape}"
            )
        if arm.shape[0] not in (1, self.num_envs):
            raise ValueError(f"got {arm.shape[0]} parameter sets for {self.num_envs} envs")
        self._arm, self._fric = arm, friction

    def reset(self, q=None, qdot=None, z=None) -> None:
        """Set the state; each argument (n, 2) or (2,), default zeros."""
        for name, value in (("q", q), ("qdot", qdot), ("z", z)):
            arr = np.zeros((self.num_envs, 2)) if value is None else as_batch(value, name)
            getattr(self, name)[...] = np.broadcast_to(arr, (self.num_envs, 2))

    def step(self, torque) -> None:
        """Hold ``torque`` (n, 2) Nm for one control period and advance the state."""
        torque = np.asarray(torque, dtype=np.float64)
        if torque.shape != (self.num_envs, 2):
            torque = np.broadcast_to(as_batch(torque, "torque"), (self.num_envs, 2))
        if not (torque.flags.c_contiguous and torque.flags.writeable):
            torque = np.array(torque, order="C")  # one compiled variant of the kernel, not three
        _advance(
            self._arm,
            self._fric,
            self.q,
            self.qdot,
            self.z,
            torque,
            self.dt,
            self.substeps,
            self.stribeck_refine,
        )

    def rollout(self, torques) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Open-loop run of a torque sequence in one compiled call.

        torques: (T, n, 2) Nm, or (T, 2) for n = 1. Returns q, qdot, z of shape
        (T, n, 2): the state after each period's torque was held.
        """
        torques = np.array(torques, dtype=np.float64, order="C")  # writable: one compiled variant
        if torques.ndim == 2 and self.num_envs == 1:
            torques = torques[:, None, :]
        if torques.ndim != 3 or torques.shape[1:] != (self.num_envs, 2):
            raise ValueError(
                f"torques must have shape (T, {self.num_envs}, 2), got {torques.shape}"
            )
        if not np.all(np.isfinite(torques)):
            raise ValueError("torques contain NaN or inf")
        out = [np.empty_like(torques) for _ in range(3)]
        _rollout(
            self._arm,
            self._fric,
            self.q,
            self.qdot,
            self.z,
            torques,
            self.dt,
            self.substeps,
            self.stribeck_refine,
            *out,
        )
        return out[0], out[1], out[2]
