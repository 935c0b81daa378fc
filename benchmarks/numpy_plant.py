"""The naive reference: the plant's equations and integrator in plain batched numpy.

Same model (paper eqs. 1-3: M, C, g of Section 4, Dahl friction per joint) and the same
scheme as the compiled kernel in :mod:`dahl_gym.plant` (RK4 sub-steps, every stage
taking the bristle from its displacement, sub-steps split at predicted velocity
reversals), written the way one would in numpy: each line an operation over all envs,
no compilation. It is the speed baseline of ``python -m benchmarks`` and, because it is
an independent transcription, a check of the kernel (``tests/test_benchmarks.py``).

Only the paper's Dahl plant: the LuGre/Stribeck, asymmetry, position and ripple terms of
:class:`~dahl_gym.params.PlantParams` must be inert.
"""

from __future__ import annotations

import numpy as np

from dahl_gym.params import SAMPLE_PERIOD, PlantParams
from dahl_gym.plant import DEFAULT_SUBSTEPS

MAX_PIECES = 3  # as dahl_gym.plant: a reversal of each joint, then the rest
SHORTEST_PIECE = 1e-3  # fraction of the sub-step


class NumpyArmPlant:
    """``num_envs`` arms as (n, 2) numpy arrays; ``step(torque)`` like :class:`dahl_gym.ArmPlant`."""

    def __init__(
        self,
        params: PlantParams = PlantParams(),
        num_envs: int = 1,
        dt: float = SAMPLE_PERIOD,
        substeps: int = DEFAULT_SUBSTEPS,
    ):
        if params != PlantParams(arm=params.arm, friction=params.friction):
            raise ValueError(
                "NumpyArmPlant models the paper's Dahl plant only (no LuGre/Stribeck/ripple terms)"
            )
        self.arm = params.arm
        self.sigma0 = np.array(params.friction.sigma0)  # Nm/rad
        self.steady_state = np.array(params.friction.coulomb) / self.sigma0  # fc / sigma0, rad
        self.viscous = np.array(params.friction.viscous)  # Nm s/rad
        self.num_envs, self.dt, self.substeps = int(num_envs), float(dt), int(substeps)
        self.q = np.zeros((self.num_envs, 2))
        self.qdot = np.zeros((self.num_envs, 2))
        self.z = np.zeros((self.num_envs, 2))

    def bristle(self, z, displacement):
        """Dahl bristle after a monotone displacement (n, 2) rad (dahl_gym.friction)."""
        bound = np.where(displacement > 0, self.steady_state, -self.steady_state)
        return z + (bound - z) * -np.expm1(-np.abs(displacement) / self.steady_state)

    def acceleration(self, q, v, z, tau):
        """qddot (n, 2) from eq. (1) with friction sigma0 z + fv v (eq. 3)."""
        a = self.arm
        cos2, sin2 = np.cos(q[:, 1]), np.sin(q[:, 1])
        m11 = a.inertia_11 + 2 * a.coupling * cos2
        m12 = a.inertia_22 + a.coupling * cos2
        m22 = a.inertia_22
        s = a.coupling * sin2
        v1, v2 = v[:, 0], v[:, 1]
        g12 = a.gravity * a.gravity_moment_2 * np.sin(q[:, 0] + q[:, 1])
        g1 = a.gravity * a.gravity_moment_1 * np.sin(q[:, 0]) + g12
        f = self.sigma0 * z + self.viscous * v
        r1 = tau[:, 0] + s * (v2 * v1 + (v1 + v2) * v2) - g1 - f[:, 0]
        r2 = tau[:, 1] - s * v1 * v1 - g12 - f[:, 1]
        det = m11 * m22 - m12 * m12
        return np.stack([(m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det], axis=1)

    def rk4_piece(self, q, v, z, tau, acc, h):
        """One RK4 step of per-env length h (n, 1) s; stages take z from their displacement."""
        p = v + h / 2 * acc
        b = self.acceleration(q + h / 2 * v, p, self.bristle(z, h / 2 * v), tau)
        r = v + h / 2 * b
        c = self.acceleration(q + h / 2 * p, r, self.bristle(z, h / 2 * p), tau)
        w = v + h * c
        e = self.acceleration(q + h * r, w, self.bristle(z, h * r), tau)
        dq = h / 6 * (v + 2 * p + 2 * r + w)
        return q + dq, v + h / 6 * (acc + 2 * b + 2 * c + e), self.bristle(z, dq)

    def step(self, torque) -> None:
        """Hold ``torque`` (n, 2) Nm for one control period."""
        tau = np.broadcast_to(np.asarray(torque, dtype=np.float64), (self.num_envs, 2))
        h = self.dt / self.substeps
        q, v, z = self.q, self.qdot, self.z
        for _ in range(self.substeps):
            left = np.full((self.num_envs, 1), h)
            for piece in range(MAX_PIECES):
                acc = self.acceleration(q, v, z, tau)
                step = left.copy()
                if piece < MAX_PIECES - 1:  # split at the first predicted reversal
                    with np.errstate(divide="ignore", invalid="ignore"):
                        crossing = np.where(v * acc < 0, -v / acc, np.inf)
                    crossing = np.where(
                        (crossing > SHORTEST_PIECE * h) & (crossing < left), crossing, np.inf
                    )
                    step = np.minimum(step, crossing.min(axis=1, keepdims=True))
                q, v, z = self.rk4_piece(q, v, z, tau, acc, step)
                left = left - step
                if not np.any(left > 0):
                    break
        self.q[...], self.qdot[...], self.z[...] = q, v, z
