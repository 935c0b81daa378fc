"""PD+ with a Dahl-model observer, eqs. (17)-(19) (reconstructed, see docs/physics.md).

    tau    = (28) with Fc sign(qdot) replaced by Sigma0 zhat                    (17)-(18)
    zhatdot = -Psi(qdot) zhat + qdot + K0 s,   s = w~ + Lambda xi,   K0 >= 0     (19)

With K0 > 0 the closed loop ``M sdot + (C + Kv) s + Sigma0 z~ = 0`` has the Lyapunov
function ``1/2 s'Ms + xi'Ki xi + 1/2 z~'Sigma0 K0^-1 z~``. The paper reports no gain for
this observer; K0 defaults to 0 (a plain copy of the Dahl model, stable as a cascade).

Sample ordering: zhat is advanced over one period with the current sample held
(exact exponential step), then used in the torque; then xi is integrated.
"""

from __future__ import annotations

from numba import njit

from dahl_gym.friction import _exact_relaxation

from .base import KernelController, _gain
from .pd_static import _pd_gains, _pd_plus_torque


@njit(cache=True)
def _pd_dahl_kernel(arm, fr, kv, ki, lam, k0, dt, state, w_d, wdot_d, q, qdot, out):
    for i in range(q.shape[0]):
        t1, t2 = _pd_plus_torque(arm, kv, ki, lam, state, w_d, wdot_d, q, qdot, i)
        for j in range(2):
            err = w_d[i, j] - qdot[i, j]
            a = (
                fr[j, 0] / (fr[j, 1] if qdot[i, j] >= 0.0 else fr[j, 3]) * abs(qdot[i, j])
            )  # fc± (DahlParams)
            u = qdot[i, j] + k0[j] * (err + lam[j] * state[i, j])
            state[i, 2 + j] = _exact_relaxation(state[i, 2 + j], u, a, dt)[0]
            state[i, j] += dt * err
        out[i, 0] = t1 + fr[0, 2] * qdot[i, 0] + fr[0, 0] * state[i, 2]
        out[i, 1] = t2 + fr[1, 2] * qdot[i, 1] + fr[1, 0] * state[i, 3]


class PDDahl(KernelController):
    """PD+ with Dahl observer (17)-(19).

    Args:
        kv: Kv, Nm s/rad (paper: 5, 4). ki: Ki, Nm/rad (paper: 10, 5).
        lam: Lambda, 1/s; default Kv^-1 Ki = (2, 1.25).
        k0: observer gain K0 (dimensionless here), default 0.
        arm, friction, dt: see :class:`baselines.base.Controller`.

    State columns: xi (rad), zhat (rad).
    """

    name = "pd-dahl"
    state_size = 4

    kernel = staticmethod(_pd_dahl_kernel)

    def __init__(self, kv=(5.0, 4.0), ki=(10.0, 5.0), lam=None, k0=(0.0, 0.0), **model) -> None:
        super().__init__({**_pd_gains(kv, ki, lam), "k0": _gain("k0", k0)}, **model)
