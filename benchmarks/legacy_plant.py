"""The previous plant kernel (commit 3845189), kept to compare before and after.

Classical RK4 sub-steps in which every stage takes the bristle from the exact solution
of ``zdot = -a z + qdot`` with the *stage velocity held* from the start of the sub-step,
and the bristle is advanced after the sub-step with its mean velocity. Four sub-steps
per 1 ms were needed for 0.5 % L2_T (error falling as N^-2). ``python -m benchmarks``
times it beside the current kernel, and ``benchmarks.convergence`` uses it at 256
sub-steps as an independent converged reference.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dahl_gym import params as P  # the friction row's column indices
from dahl_gym.dynamics import _coriolis_times, _gravity, _inertia
from dahl_gym.friction import _exact_relaxation
from dahl_gym.plant import ArmPlant

#: The previous default.
LEGACY_SUBSTEPS = 4


@njit(cache=True, inline="always")
def _bristle(fr, j, q, v, z0, dt):
    """Bristle state of joint j after ``dt`` with velocity ``v`` held: (z, zdot).

    LuGre form ``zdot = v - sigma0 |v| / level(v, q) z``; with the default
    parameters level = fc and this is Dahl's eq. (2).
    """
    coulomb = fr[j, P.FRICTION_COULOMB_POS] if v >= 0.0 else fr[j, P.FRICTION_COULOMB_NEG]
    amplitude = fr[j, P.FRICTION_POSITION_AMPLITUDE]
    if amplitude != 0.0:
        coulomb *= 1.0 + amplitude * math.sin(
            fr[j, P.FRICTION_POSITION_PERIODS] * q + fr[j, P.FRICTION_POSITION_PHASE]
        )
    ratio = fr[j, P.FRICTION_STATIC_RATIO]
    if ratio != 1.0:
        x = v / fr[j, P.FRICTION_STRIBECK_VELOCITY]
        coulomb *= 1.0 + (ratio - 1.0) * math.exp(-x * x)
    a = fr[j, P.FRICTION_SIGMA0] * abs(v) / coulomb
    return _exact_relaxation(z0, v, a, dt)


@njit(cache=True, inline="always")
def _joint_torque(fr, j, q, v, z0, dt):
    """Friction plus ripple torque opposing the motor at joint j, Nm."""
    z, zdot = _bristle(fr, j, q, v, z0, dt)
    torque = (
        fr[j, P.FRICTION_SIGMA0] * z
        + fr[j, P.FRICTION_SIGMA1] * zdot
        + fr[j, P.FRICTION_VISCOUS] * v
    )
    ripple = fr[j, P.FRICTION_RIPPLE_AMPLITUDE]
    if ripple != 0.0:
        torque += ripple * math.sin(fr[j, P.FRICTION_RIPPLE_PERIODS] * q)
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


class LegacyArmPlant(ArmPlant):
    """:class:`dahl_gym.ArmPlant` stepped by the previous kernel (same API)."""

    def __init__(self, *args, substeps: int = LEGACY_SUBSTEPS, **kwargs) -> None:
        super().__init__(*args, substeps=substeps, **kwargs)

    def step(self, torque) -> None:
        torque = np.ascontiguousarray(
            np.broadcast_to(np.asarray(torque, dtype=np.float64), (self.num_envs, 2))
        )
        _advance(self._arm, self._fric, self.q, self.qdot, self.z, torque, self.dt, self.substeps)

    def rollout(self, torques):
        """Open-loop run of ``torques`` (T, n, 2) Nm; returns q, qdot, z, each (T, n, 2)."""
        torques = np.asarray(torques, dtype=np.float64).reshape(-1, self.num_envs, 2)
        out = np.empty((3, *torques.shape))
        for t, torque in enumerate(torques):
            self.step(torque)
            out[:, t] = self.q, self.qdot, self.z
        return out[0], out[1], out[2]
