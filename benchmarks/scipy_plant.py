"""The plant as a user would write it with SciPy: ``solve_ivp`` over each control period.

The state (q, qdot, z) of one env, the paper's equations (eqs. 1-3, Dahl friction) as
the right-hand side, the torque held over the period, the solver restarted every period
(as in a closed loop). Default method RK45 with SciPy's default tolerances: on 1 s of the
paper's pd-static torques its velocity stays within about 0.002 % (RMS) of the converged
plant; LSODA at rtol 1e-6 is about as fast, Radau and BDF slower.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from dahl_gym.params import SAMPLE_PERIOD, PlantParams


class ScipyArmPlant:
    """One arm; ``q``, ``qdot``, ``z`` (1, 2); ``step(torque)`` like :class:`dahl_gym.ArmPlant`."""

    def __init__(
        self,
        params: PlantParams = PlantParams(),
        dt: float = SAMPLE_PERIOD,
        method: str = "RK45",
        **options,
    ):
        if params != PlantParams(arm=params.arm, friction=params.friction):
            raise ValueError("ScipyArmPlant models the paper's Dahl plant only")
        self.arm, self.friction = params.arm, params.friction
        self.dt, self.method, self.options = float(dt), method, options
        self.num_envs = 1
        self.q, self.qdot, self.z = np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 2))

    def rhs(self, t, y, tau1, tau2):
        """d/dt of y = (q1, q2, qdot1, qdot2, z1, z2): eqs. (1)-(3)."""
        q1, q2, v1, v2, z1, z2 = y
        a, f = self.arm, self.friction
        m11 = a.inertia_11 + 2 * a.coupling * np.cos(q2)
        m12 = a.inertia_22 + a.coupling * np.cos(q2)
        m22 = a.inertia_22
        s = a.coupling * np.sin(q2)
        g12 = a.gravity * a.gravity_moment_2 * np.sin(q1 + q2)
        g1 = a.gravity * a.gravity_moment_1 * np.sin(q1) + g12
        zdot1 = v1 - f.sigma0[0] / f.coulomb[0] * abs(v1) * z1
        zdot2 = v2 - f.sigma0[1] / f.coulomb[1] * abs(v2) * z2
        r1 = tau1 + s * (v2 * v1 + (v1 + v2) * v2) - g1 - f.sigma0[0] * z1 - f.viscous[0] * v1
        r2 = tau2 - s * v1 * v1 - g12 - f.sigma0[1] * z2 - f.viscous[1] * v2
        det = m11 * m22 - m12 * m12
        return [v1, v2, (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det, zdot1, zdot2]

    def step(self, torque) -> None:
        """Hold ``torque`` (1, 2) or (2,) Nm for one period."""
        tau = np.asarray(torque, dtype=np.float64).reshape(2)
        y0 = np.concatenate([self.q[0], self.qdot[0], self.z[0]])
        sol = solve_ivp(
            self.rhs, (0.0, self.dt), y0, method=self.method, args=(tau[0], tau[1]), **self.options
        )
        y = sol.y[:, -1]
        self.q[0], self.qdot[0], self.z[0] = y[0:2], y[2:4], y[4:6]
