"""Inverse dynamics with the Dahl-model observer, paper eqs. (5)-(8).

    tau   = M(q)[wdot_d + Kv w~ + Ki xi] + C(q, qdot) qdot + g(q) + Fv qdot + Sigma0 zhat   (5)
    xidot = w~                                                                             (6)
    xdot  = -Psi(qdot)[x + K0 w~] + qdot + K0[Kv w~ + Ki xi]                               (7)
    zhat  = x + K0 w~                                                                      (8)

Sample ordering (docs/physics.md, fact 2): at sample k the observer state x is first
advanced over one period with the *current* sample (qdot_k, w~_k, xi_k held, exact
exponential step), then zhat_k = x_k + K0 w~_k enters the torque, then xi is
integrated. Forming zhat from the previous sample's x makes the loop diverge at 1 ms
with the paper's K0.
"""

from __future__ import annotations

from numba import njit

from dahl_gym.friction import _exact_relaxation

from .base import KernelController, _gain, _model_torque


@njit(cache=True, inline="always")
def _observe_joint(fr, kv, ki, k0, dt, state, w_d, wdot_d, qdot, i, j):
    """Advance joint j's observer (7) with the current sample, then form zhat (8).

    Returns (zhat, the acceleration command of (5)); updates x and xi in ``state``.
    """
    err = w_d[i, j] - qdot[i, j]
    xi = state[i, j]
    a = (
        fr[j, 0] / (fr[j, 1] if qdot[i, j] >= 0.0 else fr[j, 3]) * abs(qdot[i, j])
    )  # fc± (DahlParams)
    u = qdot[i, j] - a * k0[j] * err + k0[j] * (kv[j] * err + ki[j] * xi)
    x = _exact_relaxation(state[i, 2 + j], u, a, dt)[0]
    state[i, 2 + j] = x
    state[i, j] = xi + dt * err
    return x + k0[j] * err, wdot_d[i, j] + kv[j] * err + ki[j] * xi


@njit(cache=True)
def _id_dahl_kernel(arm, fr, kv, ki, k0, dt, state, w_d, wdot_d, q, qdot, out):
    for i in range(q.shape[0]):
        zhat1, acc1 = _observe_joint(fr, kv, ki, k0, dt, state, w_d, wdot_d, qdot, i, 0)
        zhat2, acc2 = _observe_joint(fr, kv, ki, k0, dt, state, w_d, wdot_d, qdot, i, 1)
        t1, t2 = _model_torque(
            arm, q[i, 0], q[i, 1], qdot[i, 0], qdot[i, 1], acc1, acc2, qdot[i, 0], qdot[i, 1]
        )
        out[i, 0] = t1 + fr[0, 2] * qdot[i, 0] + fr[0, 0] * zhat1
        out[i, 1] = t2 + fr[1, 2] * qdot[i, 1] + fr[1, 0] * zhat2


class IDDahl(KernelController):
    """Inverse dynamics + Dahl observer (5)-(8).

    Args:
        kv: Kv, 1/s (paper: 60, 60). ki: Ki, 1/s^2 (paper: 900, 900).
        k0: observer gain K0, s (paper: 0.0045, 0.0045).
        arm, friction, dt: see :class:`baselines.base.Controller`.

    State columns: xi (rad), observer x (rad).
    """

    name = "id-dahl"
    state_size = 4

    kernel = staticmethod(_id_dahl_kernel)

    def __init__(self, kv=(60.0, 60.0), ki=(900.0, 900.0), k0=(0.0045, 0.0045), **model) -> None:
        gains = {"kv": _gain("kv", kv, positive=True), "ki": _gain("ki", ki), "k0": _gain("k0", k0)}
        super().__init__(gains, **model)
