"""Dahl (and LuGre) bristle friction, eqs. (2)-(3).

The bristle equation ``zdot = -a z + u`` is stiff: ``a = sigma0/fc |qdot|`` reaches
1e4 1/s on the paper's trajectory, so explicit Euler diverges at 1 ms. Every update of
a bristle state here (plant and observers alike) uses the exact solution over a step
with ``a`` and ``u`` held, which is stable for any step size::

    z(h) = z + (u - a z) (1 - e^{-a h}) / a        (= z + u h when a = 0)

Dahl's model is also rate-independent: ``zdot = qdot (1 - sgn(qdot) z / z_ss)`` with
``z_ss = fc / sigma0``, so along a motion in one direction the bristle is an exact
function of the displacement d, whatever the velocity profile::

    z(d) = z + (sgn(d) z_ss - z) (1 - e^{-|d| / z_ss})

The plant integrator uses this form (:func:`_bristle_relaxed`; for a LuGre level that
varies along the path, :func:`_bristle_after_displacement`); it is a convex combination
of z and the bound ``sgn(d) z_ss``, so ``|z| <= z_ss`` is kept exactly.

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


@njit(cache=True, inline="always")
def _one_minus_exp(x):
    """``1 - e^{-x}`` for x >= 0, to rounding.

    Below x = 1/8, where ``1 - exp(-x)`` would cancel, its Taylor polynomial to x^10
    (truncation < 3e-17 relative) in Estrin's form (short dependency chains); above, one
    ``exp`` (cheaper than ``expm1``).
    """
    if x > 0.125:
        return 1.0 - math.exp(-x)
    x2 = x * x
    x4 = x2 * x2
    low = (1.0 - x * (1.0 / 2.0)) + x2 * ((1.0 / 6.0) - x * (1.0 / 24.0))
    mid = ((1.0 / 120.0) - x * (1.0 / 720.0)) + x2 * ((1.0 / 5040.0) - x * (1.0 / 40320.0))
    high = (1.0 / 362880.0) - x * (1.0 / 3628800.0)
    return x * (low + x4 * (mid + x4 * high))


@njit(cache=True, inline="always")
def _bristle_relaxed(z, displacement, bound, rate):
    """Bristle state (rad) after a monotone ``displacement`` (rad) from ``z`` with a
    constant bound ``z_ss`` (rad) and ``rate = 1 / z_ss``: the exact solution of Dahl's
    eq. (2) divided by qdot, ``z + (sgn(d) z_ss - z) (1 - e^{-|d| / z_ss})``."""
    if displacement == 0.0:
        return z
    target = bound if displacement > 0.0 else -bound
    return z + (target - z) * _one_minus_exp(abs(displacement) * rate)


@njit(cache=True, inline="always")
def _bristle_after_displacement(z, displacement, steady_start, steady_end):
    """Bristle state (rad) after a monotone ``displacement`` (rad) from ``z``.

    Solves ``dz/du = (sgn(d) z_ss(u) - z) / z_ss`` along the path u = |q - q0| (Dahl's
    eq. 2, or LuGre, divided by |qdot|), with the bound ``z_ss`` (rad, > 0) going linearly
    from ``steady_start`` to ``steady_end`` and the rate at its mean. Exact for a constant
    bound (:func:`_bristle_relaxed`), where the result is a convex combination of z and
    ``sgn(d) z_ss``, so ``|z| <= z_ss`` holds exactly; second order in the change of the
    bound otherwise, and right in the stiff limit (z lagging the moving bound).
    """
    if displacement == 0.0:
        return z
    mean = 0.5 * (steady_start + steady_end)
    x = abs(displacement) / mean
    z = _bristle_relaxed(z, displacement, steady_start, 1.0 / mean)
    change = steady_end - steady_start
    if change != 0.0:
        sign = 1.0 if displacement > 0.0 else -1.0
        z += sign * change * (1.0 - _one_minus_exp(x) / x)
    return z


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
