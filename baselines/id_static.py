"""Inverse dynamics with static Coulomb + viscous compensation, eqs. (26)-(27).

    tau   = M(q)[wdot_d + Kv w~ + Ki xi] + C(q, qdot) qdot + g(q) + Fv qdot + Fc sign(qdot)   (26)
    xidot = w~                                                                               (27)

xi is integrated forward after the torque of the sample is formed.
"""

from __future__ import annotations

import math

from numba import njit

from .base import KernelController, _gain, _model_torque


@njit(cache=True, inline="always")
def _sign(x):
    return math.copysign(1.0, x) if x != 0.0 else 0.0


@njit(cache=True, inline="always")
def _coulomb(fr, j, qdot):
    """``fc± sign(qdot)`` of joint j: fc+ (column 1) forward, fc- (column 3) back, 0 at rest."""
    if qdot > 0.0:
        return fr[j, 1]
    if qdot < 0.0:
        return -fr[j, 3]
    return 0.0


@njit(cache=True)
def _id_static_kernel(arm, fr, kv, ki, dt, state, w_d, wdot_d, q, qdot, out):
    for i in range(q.shape[0]):
        e1, e2 = w_d[i, 0] - qdot[i, 0], w_d[i, 1] - qdot[i, 1]
        acc1 = wdot_d[i, 0] + kv[0] * e1 + ki[0] * state[i, 0]
        acc2 = wdot_d[i, 1] + kv[1] * e2 + ki[1] * state[i, 1]
        t1, t2 = _model_torque(
            arm, q[i, 0], q[i, 1], qdot[i, 0], qdot[i, 1], acc1, acc2, qdot[i, 0], qdot[i, 1]
        )
        out[i, 0] = t1 + fr[0, 2] * qdot[i, 0] + _coulomb(fr, 0, qdot[i, 0])
        out[i, 1] = t2 + fr[1, 2] * qdot[i, 1] + _coulomb(fr, 1, qdot[i, 1])
        state[i, 0] += dt * e1
        state[i, 1] += dt * e2


class IDStatic(KernelController):
    """Inverse dynamics + static friction compensation (26)-(27).

    Args:
        kv: Kv, 1/s (paper: 60, 60). ki: Ki, 1/s^2 (paper: 900, 900).
        arm, friction, dt: see :class:`baselines.base.Controller`.

    State columns: xi (rad).
    """

    name = "id-static"
    state_size = 2

    kernel = staticmethod(_id_static_kernel)

    def __init__(self, kv=(60.0, 60.0), ki=(900.0, 900.0), **model) -> None:
        super().__init__({"kv": _gain("kv", kv, positive=True), "ki": _gain("ki", ki)}, **model)
