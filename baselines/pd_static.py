"""PD+ with static Coulomb + viscous compensation, eqs. (28)-(29).

    tau   = M(q)[wdot_d + Lambda w~] + C(q, qdot)[w_d + Lambda xi] + g(q) + Kv w~ + Ki xi
            + Fv qdot + Fc sign(qdot)                                                 (28)
    xidot = w~                                                                        (29)

Lambda defaults to Kv^-1 Ki as in the paper. xi is integrated after the torque.
"""

from __future__ import annotations

from numba import njit

from .base import KernelController, _gain, _model_torque
from .id_static import _coulomb


@njit(cache=True, inline="always")
def _pd_plus_torque(arm, kv, ki, lam, state, w_d, wdot_d, q, qdot, i):
    """Rigid-body and PD part of (28)/(17), without friction compensation, Nm."""
    e1, e2 = w_d[i, 0] - qdot[i, 0], w_d[i, 1] - qdot[i, 1]
    xi1, xi2 = state[i, 0], state[i, 1]
    t1, t2 = _model_torque(
        arm,
        q[i, 0],
        q[i, 1],
        qdot[i, 0],
        qdot[i, 1],
        wdot_d[i, 0] + lam[0] * e1,
        wdot_d[i, 1] + lam[1] * e2,
        w_d[i, 0] + lam[0] * xi1,
        w_d[i, 1] + lam[1] * xi2,
    )
    return t1 + kv[0] * e1 + ki[0] * xi1, t2 + kv[1] * e2 + ki[1] * xi2


@njit(cache=True)
def _pd_static_kernel(arm, fr, kv, ki, lam, dt, state, w_d, wdot_d, q, qdot, out):
    for i in range(q.shape[0]):
        t1, t2 = _pd_plus_torque(arm, kv, ki, lam, state, w_d, wdot_d, q, qdot, i)
        out[i, 0] = t1 + fr[0, 2] * qdot[i, 0] + _coulomb(fr, 0, qdot[i, 0])
        out[i, 1] = t2 + fr[1, 2] * qdot[i, 1] + _coulomb(fr, 1, qdot[i, 1])
        state[i, 0] += dt * (w_d[i, 0] - qdot[i, 0])
        state[i, 1] += dt * (w_d[i, 1] - qdot[i, 1])


def _pd_gains(kv, ki, lam) -> dict:
    """Kv, Ki and Lambda of the PD+ laws, validated; Lambda defaults to Kv^-1 Ki."""
    kv, ki = _gain("kv", kv, positive=True), _gain("ki", ki)
    return {"kv": kv, "ki": ki, "lam": ki / kv if lam is None else _gain("lam", lam)}


class PDStatic(KernelController):
    """PD+ with static friction compensation (28)-(29).

    Args:
        kv: Kv, Nm s/rad (paper: 5, 4). ki: Ki, Nm/rad (paper: 10, 5).
        lam: Lambda, 1/s; default Kv^-1 Ki = (2, 1.25) as in the paper.
        arm, friction, dt: see :class:`baselines.base.Controller`.

    State columns: xi (rad).
    """

    name = "pd-static"
    state_size = 2

    kernel = staticmethod(_pd_static_kernel)

    def __init__(self, kv=(5.0, 4.0), ki=(10.0, 5.0), lam=None, **model) -> None:
        super().__init__(_pd_gains(kv, ki, lam), **model)
