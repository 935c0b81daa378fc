"""Rigid-body dynamics of the arm: M(q), C(q, qdot), g(q) (paper, Section 4).

The scalar ``_``-prefixed functions are compiled (numba) and are the single source
of these formulas: the plant kernel and the controllers call them. The public
functions are batch-first wrappers for analysis and tests.

``arm`` is the packed array of :meth:`dahl_gym.params.ArmParams.as_array`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .params import (
    ARM_COUPLING,
    ARM_G,
    ARM_GRAVITY_1,
    ARM_GRAVITY_2,
    ARM_INERTIA_11,
    ARM_INERTIA_22,
    ARM_ROTOR_1,
    ARM_ROTOR_2,
    ArmParams,
)


@njit(cache=True, inline="always")
def _inertia_trig(arm, cos2):
    """M(q) entries (m11, m12, m22), kg m^2, from cos q2; the reflected rotor inertias on the
    diagonal (adding 0.0 leaves the direct-drive arm's values bit for bit)."""
    c = arm[ARM_COUPLING] * cos2
    return (
        (arm[ARM_INERTIA_11] + 2.0 * c) + arm[ARM_ROTOR_1],
        arm[ARM_INERTIA_22] + c,
        arm[ARM_INERTIA_22] + arm[ARM_ROTOR_2],
    )


@njit(cache=True, inline="always")
def _coriolis_times_trig(arm, sin2, v1, v2, w1, w2):
    """C(q, v) @ w, Nm, with the paper's C (C22 = 0), from sin q2."""
    s = arm[ARM_COUPLING] * sin2
    return -s * (v2 * w1 + (v1 + v2) * w2), s * v1 * w1


@njit(cache=True, inline="always")
def _gravity_trig(arm, sin1, sin12):
    """g(q), Nm, from sin q1 and sin(q1 + q2)."""
    s12 = arm[ARM_GRAVITY_2] * sin12
    return arm[ARM_G] * (arm[ARM_GRAVITY_1] * sin1 + s12), arm[ARM_G] * s12


# The same formulas on angles: the controllers' and the batch wrappers' entry points.
@njit(cache=True, inline="always")
def _inertia(arm, q2):
    """M(q) entries (m11, m12, m22), kg m^2."""
    return _inertia_trig(arm, math.cos(q2))


@njit(cache=True, inline="always")
def _coriolis_times(arm, q2, v1, v2, w1, w2):
    """C(q, v) @ w, Nm."""
    return _coriolis_times_trig(arm, math.sin(q2), v1, v2, w1, w2)


@njit(cache=True, inline="always")
def _coriolis_transpose_times(arm, q2, v1, v2, w1, w2):
    """C(q, v)^T @ w, Nm, the transpose of :func:`_coriolis_times_trig`'s C
    (C11 = -s v2, C12 = -s (v1 + v2), C21 = s v1, C22 = 0 with s = coupling sin q2)."""
    s = arm[ARM_COUPLING] * math.sin(q2)
    return -s * v2 * w1 + s * v1 * w2, -s * (v1 + v2) * w1


@njit(cache=True, inline="always")
def _gravity(arm, q1, q2):
    """g(q), Nm."""
    return _gravity_trig(arm, math.sin(q1), math.sin(q1 + q2))


@njit(cache=True)
def _mass_matrix_batch(arm, q, out):
    for i in range(q.shape[0]):
        m11, m12, m22 = _inertia(arm, q[i, 1])
        out[i, 0, 0] = m11
        out[i, 0, 1] = m12
        out[i, 1, 0] = m12
        out[i, 1, 1] = m22


@njit(cache=True)
def _coriolis_matrix_batch(arm, q, qdot, out):
    for i in range(q.shape[0]):
        s = arm[ARM_COUPLING] * math.sin(q[i, 1])
        out[i, 0, 0] = -s * qdot[i, 1]
        out[i, 0, 1] = -s * (qdot[i, 0] + qdot[i, 1])
        out[i, 1, 0] = s * qdot[i, 0]
        out[i, 1, 1] = 0.0


@njit(cache=True)
def _gravity_batch(arm, q, out):
    for i in range(q.shape[0]):
        out[i, 0], out[i, 1] = _gravity(arm, q[i, 0], q[i, 1])


def as_batch(x, name: str) -> np.ndarray:
    """Return ``x`` as a C-contiguous float64 array of shape (n, 2).

    A single (2,) vector becomes (1, 2). Raises ``ValueError`` naming ``name`` on a
    wrong shape or non-finite entries.
    """
    arr = np.ascontiguousarray(x, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr.reshape(1, -1)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape (num_envs, 2), got {np.shape(x)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf")
    return arr


def mass_matrix(q, arm: ArmParams = ArmParams()) -> np.ndarray:
    """Inertia matrix M(q). q: (n, 2) rad -> (n, 2, 2) kg m^2."""
    q = as_batch(q, "q")
    out = np.empty((q.shape[0], 2, 2))
    _mass_matrix_batch(arm.as_array(), q, out)
    return out


def coriolis_matrix(q, qdot, arm: ArmParams = ArmParams()) -> np.ndarray:
    """Centripetal/Coriolis matrix C(q, qdot). q: (n, 2) rad, qdot: (n, 2) rad/s -> (n, 2, 2) kg m^2/s."""
    q, qdot = as_batch(q, "q"), as_batch(qdot, "qdot")
    out = np.empty((q.shape[0], 2, 2))
    _coriolis_matrix_batch(arm.as_array(), q, qdot, out)
    return out


def gravity_torque(q, arm: ArmParams = ArmParams()) -> np.ndarray:
    """Gravity torque g(q). q: (n, 2) rad -> (n, 2) Nm."""
    q = as_batch(q, "q")
    out = np.empty_like(q)
    _gravity_batch(arm.as_array(), q, out)
    return out


def potential_energy(q, arm: ArmParams = ArmParams()) -> np.ndarray:
    """Gravitational potential U(q) with U(0) = 0 and dU/dq = g(q). (n, 2) rad -> (n,) J."""
    q = as_batch(q, "q")
    return arm.gravity * (
        arm.gravity_moment_1 * (1.0 - np.cos(q[:, 0]))
        + arm.gravity_moment_2 * (1.0 - np.cos(q[:, 0] + q[:, 1]))
    )


def total_energy(q, qdot, arm: ArmParams = ArmParams()) -> np.ndarray:
    """Kinetic plus potential energy, (n,) J."""
    qdot = as_batch(qdot, "qdot")
    m = mass_matrix(q, arm)
    kinetic = 0.5 * np.einsum("ni,nij,nj->n", qdot, m, qdot)
    return kinetic + potential_energy(q, arm)
