"""Dahl (and LuGre) bristle friction, eqs. (2)-(3).

The bristle equation ``zdot = -a z + u`` is stiff: ``a = sigma0/fc |qdot|`` reaches
1e4 1/s on the paper's trajectory, so explicit Euler diverges at 1 ms. Every update of
a bristle state here (plant and observers alike) uses the exact solution over a step
with ``a`` and ``u`` held, which is stable for any step size::

    z(h) = z + (u - a z) (1 - e^{-a h}) / a        (= z + u h when a = 0)

The compiled scalar functions are the single source; the batch wrappers are for users
and tests.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .dynamics import as_batch
from .params import DahlParams


@njit(cache=True, inline="always")
def _exact_relaxation(z, u, a, dt):
    """Exact solution of ``zdot = -a z + u`` after ``dt`` with a >= 0, u held.

    Returns (z(dt), zdot(dt)). Stable for any ``a dt``; exact in the limit a -> 0.
    """
    rate = u - a * z
    if a * dt < 1e-12:
        return z + rate * dt, rate
    decay = -math.expm1(-a * dt)  # 1 - e^{-a dt}, accurate for small a dt
    return z + rate * decay / a, rate * (1.0 - decay)


@njit(cache=True)
def _bristle_step_batch(z, qdot, sigma0, coulomb, dt, out):
    for i in range(z.shape[0]):
        for j in range(2):
            a = sigma0[j] / coulomb[j] * abs(qdot[i, j])
            out[i, j] = _exact_relaxation(z[i, j], qdot[i, j], a, dt)[0]


def bristle_step(z, qdot, dt: float, friction: DahlParams = DahlParams()) -> np.ndarray:
    """Advance the Dahl bristle state by ``dt`` (s) with ``qdot`` held, exactly.

    z: (n, 2) rad, qdot: (n, 2) rad/s -> z after dt, (n, 2) rad.
    """
    z, qdot = as_batch(z, "z"), as_batch(qdot, "qdot")
    if z.shape != qdot.shape:
        raise ValueError(f"z {z.shape} and qdot {qdot.shape} must have the same shape")
    if not dt >= 0:
        raise ValueError(f"dt must be >= 0 s, got {dt}")
    out = np.empty_like(z)
    fa = friction.as_array()
    _bristle_step_batch(z, qdot, fa[:, 0].copy(), fa[:, 1].copy(), float(dt), out)
    return out


def dahl_friction_torque(z, qdot, friction: DahlParams = DahlParams()) -> np.ndarray:
    """Dahl friction torque, eq. (3): ``f = sigma0 z + fv qdot``. (n, 2) -> (n, 2) Nm."""
    z, qdot = as_batch(z, "z"), as_batch(qdot, "qdot")
    return np.asarray(friction.sigma0) * z + np.asarray(friction.viscous) * qdot


def static_friction_torque(qdot, friction: DahlParams = DahlParams()) -> np.ndarray:
    """Static Coulomb + viscous friction, eq. (25): ``Fv qdot + Fc sign(qdot)``. (n, 2) -> (n, 2) Nm."""
    qdot = as_batch(qdot, "qdot")
    return np.asarray(friction.viscous) * qdot + np.asarray(friction.coulomb) * np.sign(qdot)
