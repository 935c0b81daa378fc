"""The simulated arm: rigid body (paper eq. 1) with bristle friction per joint.

Integration (see ``docs/physics.md``): the torque is held over the control period
``dt`` (zero-order hold) and the plant is sub-stepped ``substeps`` times inside it.
Each sub-step is a classical RK4 step for (q, qdot) in which every stage takes the
bristle state from the *exact* solution of ``zdot = -a z + qdot`` from the start of
the sub-step, with the stage velocity held (so no stage ever integrates the stiff
bristle explicitly). At the end of the sub-step the bristle is advanced exactly with
the sub-step's mean velocity ``(q_new - q)/h``, which keeps presliding (z tracking the
displacement) exact in the small-motion limit. The scheme is stable for any ``a h``.

State is batch-first: q, qdot, z each (num_envs, 2), in rad, rad/s, rad.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numba import njit

from .dynamics import _coriolis_times, _gravity, _inertia, as_batch
from .friction import _exact_relaxation
from .params import (
    FRICTION_COULOMB_NEG,
    FRICTION_COULOMB_POS,
    FRICTION_POSITION_AMPLITUDE,
    FRICTION_POSITION_PERIODS,
    FRICTION_POSITION_PHASE,
    FRICTION_RIPPLE_AMPLITUDE,
    FRICTION_RIPPLE_PERIODS,
    FRICTION_SIGMA0,
    FRICTION_SIGMA1,
    FRICTION_STATIC_RATIO,
    FRICTION_STRIBECK_VELOCITY,
    FRICTION_VISCOUS,
    SAMPLE_PERIOD,
    PlantParams,
)

#: Sub-steps per 1 ms control period; chosen by the convergence study in
#: docs/physics.md (every controller's L2_T within 0.5 % of a 16x finer run).
DEFAULT_SUBSTEPS = 4


@njit(cache=True, inline="always")
def _bristle(fr, j, q, v, z0, dt):
    """Bristle state of joint j after ``dt`` with velocity ``v`` held: (z, zdot).

    LuGre form ``zdot = v - sigma0 |v| / level(v, q) z``; with the default
    parameters level = fc and this is Dahl's eq. (2).
    """
    coulomb = fr[j, FRICTION_COULOMB_POS] if v >= 0.0 else fr[j, FRICTION_COULOMB_NEG]
    amplitude = fr[j, FRICTION_POSITION_AMPLITUDE]
    if amplitude != 0.0:
        coulomb *= 1.0 + amplitude * math.sin(fr[j, FRICTION_POSITION_PERIODS] * q + fr[j, FRICTION_POSITION_PHASE])
    ratio = fr[j, FRICTION_STATIC_RATIO]
    if ratio != 1.0:
        x = v / fr[j, FRICTION_STRIBECK_VELOCITY]
        coulomb *= 1.0 + (ratio - 1.0) * math.exp(-x * x)
    a = fr[j, FRICTION_SIGMA0] * abs(v) / coulomb
    return _exact_relaxation(z0, v, a, dt)


@njit(cache=True, inline="always")
def _joint_torque(fr, j, q, v, z0, dt):
    """Friction plus ripple torque opposing the motor at joint j, Nm."""
    z, zdot = _bristle(fr, j, q, v, z0, dt)
    torque = fr[j, FRICTION_SIGMA0] * z + fr[j, FRICTION_SIGMA1] * zdot + fr[j, FRICTION_VISCOUS] * v
    ripple = fr[j, FRICTION_RIPPLE_AMPLITUDE]
    if ripple != 0.0:
        torque += ripple * math.sin(fr[j, FRICTION_RIPPLE_PERIODS] * q)
    return torque


@njit(cache=True, inline="always")
def _acceleration(arm, fr, q1, q2, v1, v2, z1, z2, tau1, tau2, dt):
    """qddot from eq. (1) at a stage ``dt`` into the sub-step (bristles from z1, z2)."""
    f1 = _joint_torque(fr, 0, q1, v1, z1, dt)
    f2 = _joint_torque(fr, 1, q2, v2, z2, dt)
    m11, m12, m22 = _inertia(arm, q2)
    c1, c2 = _coriolis_times(arm, q2, v1, v2, v1, v2)
    g1, g2 = _gravity(arm, q1, q2)
    r1 = tau1 - c1 - g1 - f1
    r2 = tau2 - c2 - g2 - f2
    inv_det = 1.0 / (m11 * m22 - m12 * m12)
    return (m22 * r1 - m12 * r2) * inv_det, (m11 * r2 - m12 * r1) * inv_det


@njit(cache=True)
def _advance(arm, fric, q, qdot, z, tau, dt, substeps):
    """Advance every env one control period in place. arm (p, 6), fric (p, 2, K), p in {1, n}."""
    n = q.shape[0]
    per_env = arm.shape[0] > 1
    h = dt / substeps
    hh = 0.5 * h
    for i in range(n):
        k = i if per_env else 0
        a_ = arm[k]
        fr = fric[k]
        q1, q2 = q[i, 0], q[i, 1]
        v1, v2 = qdot[i, 0], qdot[i, 1]
        z1, z2 = z[i, 0], z[i, 1]
        t1, t2 = tau[i, 0], tau[i, 1]
        for _ in range(substeps):
            a11, a12 = _acceleration(a_, fr, q1, q2, v1, v2, z1, z2, t1, t2, 0.0)
            p1, p2 = v1 + hh * a11, v2 + hh * a12
            a21, a22 = _acceleration(a_, fr, q1 + hh * v1, q2 + hh * v2, p1, p2, z1, z2, t1, t2, hh)
            r1, r2 = v1 + hh * a21, v2 + hh * a22
            a31, a32 = _acceleration(a_, fr, q1 + hh * p1, q2 + hh * p2, r1, r2, z1, z2, t1, t2, hh)
            s1, s2 = v1 + h * a31, v2 + h * a32
            a41, a42 = _acceleration(a_, fr, q1 + h * r1, q2 + h * r2, s1, s2, z1, z2, t1, t2, h)
            dq1 = h / 6.0 * (v1 + 2.0 * p1 + 2.0 * r1 + s1)
            dq2 = h / 6.0 * (v2 + 2.0 * p2 + 2.0 * r2 + s2)
            z1 = _bristle(fr, 0, q1 + 0.5 * dq1, dq1 / h, z1, h)[0]
            z2 = _bristle(fr, 1, q2 + 0.5 * dq2, dq2 / h, z2, h)[0]
            q1 += dq1
            q2 += dq2
            v1 += h / 6.0 * (a11 + 2.0 * a21 + 2.0 * a31 + a41)
            v2 += h / 6.0 * (a12 + 2.0 * a22 + 2.0 * a32 + a42)
        q[i, 0], q[i, 1] = q1, q2
        qdot[i, 0], qdot[i, 1] = v1, v2
        z[i, 0], z[i, 1] = z1, z2


@njit(cache=True)
def _rollout(arm, fric, q, qdot, z, torques, dt, substeps, q_out, qdot_out, z_out):
    """Open-loop run over ``torques`` (T, n, 2); writes the state after each period."""
    for t in range(torques.shape[0]):
        _advance(arm, fric, q, qdot, z, torques[t], dt, substeps)
        q_out[t] = q
        qdot_out[t] = qdot
        z_out[t] = z


def pack_params(params: PlantParams | Sequence[PlantParams]) -> tuple[np.ndarray, np.ndarray]:
    """Packed (arm (p, 6), friction (p, 2, K)) arrays for one or p parameter sets."""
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

    State arrays ``q`` (rad), ``qdot`` (rad/s), ``z`` (rad) have shape (n, 2) and are
    updated in place by :meth:`step`. Start: at rest at q = 0 with relaxed bristles.
    """

    def __init__(
        self,
        params: PlantParams | Sequence[PlantParams] = PlantParams(),
        num_envs: int = 1,
        dt: float = SAMPLE_PERIOD,
        substeps: int = DEFAULT_SUBSTEPS,
    ) -> None:
        if int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs}")
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt}")
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps}")
        self.num_envs = int(num_envs)
        self.dt = float(dt)
        self.substeps = int(substeps)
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

    def reset(self, q=None, qdot=None, z=None) -> None:
        """Set the state; each argument (n, 2) or (2,), default zeros."""
        for name, value in (("q", q), ("qdot", qdot), ("z", z)):
            arr = np.zeros((self.num_envs, 2)) if value is None else as_batch(value, name)
            getattr(self, name)[...] = np.broadcast_to(arr, (self.num_envs, 2))

    def step(self, torque) -> None:
        """Hold ``torque`` (n, 2) Nm for one control period and advance the state."""
        torque = np.asarray(torque, dtype=np.float64)
        if torque.shape != (self.num_envs, 2):
            torque = as_batch(torque, "torque")
            torque = np.ascontiguousarray(np.broadcast_to(torque, (self.num_envs, 2)))
        _advance(self._arm, self._fric, self.q, self.qdot, self.z, torque, self.dt, self.substeps)

    def rollout(self, torques) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Open-loop run of a torque sequence in one compiled call.

        torques: (T, n, 2) Nm, or (T, 2) for n = 1. Returns q, qdot, z of shape
        (T, n, 2): the state after each period's torque was held.
        """
        torques = np.ascontiguousarray(torques, dtype=np.float64)
        if torques.ndim == 2 and self.num_envs == 1:
            torques = torques[:, None, :]
        if torques.ndim != 3 or torques.shape[1:] != (self.num_envs, 2):
            raise ValueError(f"torques must have shape (T, {self.num_envs}, 2), got {torques.shape}")
        if not np.all(np.isfinite(torques)):
            raise ValueError("torques contain NaN or inf")
        out = [np.empty_like(torques) for _ in range(3)]
        _rollout(self._arm, self._fric, self.q, self.qdot, self.z, torques, self.dt, self.substeps, *out)
        return out[0], out[1], out[2]
