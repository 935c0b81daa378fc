"""Momentum disturbance observer: the joint torque the nominal model does not explain.

For the arm ``M(q) qddot + C(q, qdot) qdot + g(q) + f = tau + d`` (``f`` the friction,
``d`` everything the model misses), the generalised momentum ``p = M(q) qdot`` obeys
``pdot = tau + d + C(q, qdot)^T qdot - g(q) - f`` (``Mdot = C + C^T``). The observer of
De Luca & Mattone (2003),

    r(t) = K_O [ p(t) - p(0) - int_0^t ( tau + C^T qdot - g - f_hat + r ) ds ],

has ``rdot = K_O (d - r)``: ``r`` is the disturbance through a first-order low-pass of
bandwidth ``K_O`` (1/s), with no acceleration measurement. A second first-order low-pass
(bandwidth ``K_F``) gives the estimate ``d_hat`` (Nm). The second filter matters on a
real rig: ``p`` carries the velocity quantisation of the encoder (655360 counts and a
backward difference give 0.0096 rad/s steps); through ``r`` alone it would be tenths of
a Nm of noise, through both filters it is about a hundredth.

Here ``M``, ``C``, ``g`` are the controllers' rigid-body model (:mod:`dahl_gym.dynamics`)
and ``f_hat = sigma0 z_hat + fv qdot`` the Dahl model driven by the *measured position*:
over each sample the model bristle moves exactly as Dahl's eq. (2) in displacement form
(``dz/dq = 1 - z sgn(dq) / z_ss``) says for the measured displacement, as the plant's
bristle does, and ``int f_hat dt`` is ``sigma0`` times the trapezoid of ``z_hat`` plus
``fv`` times the displacement (exact). So on the ``paper`` plant, which *is* that model,
``d_hat`` is only the sampling error: 0.00016 / 0.00008 Nm RMS with pd-dahl over the
10 s trial (with the bristle advanced from the sampled velocity instead it would be
0.006 Nm, enough for a policy leaning on it to spoil paper's L2_T); on ``lab`` it carries
the payload, the rigid-body errors and the friction the model misses (0.76 / 0.34 Nm RMS).

Discrete form, per 1 ms sample k, from the measured ``q_k``, ``qdot_k`` and the torque
``tau_{k-1}`` commanded over the previous sample (held, so its integral is exact)::

    z_k   = z_{k-1} + (sgn(dq) z_ss - z_{k-1}) (1 - e^{-|dq| / z_ss}),  dq = q_k - q_{k-1}
    F_k   = sigma0 h (z_{k-1} + z_k) / 2 + fv dq                  (int f_hat dt over the sample)
    psi_k = C(q_k, qdot_k)^T qdot_k - g(q_k)
    S_k   = S_{k-1} + h (tau_{k-1} + r_{k-1}) + h/2 (psi_{k-1} + psi_k) - F_k   (S_0 = p_0)
    r_k   = K_O (p_k - S_k)                                                    (r_0 = 0)
    d_hat_k = d_hat_{k-1} + (1 - e^{-K_F h}) (r_k - d_hat_{k-1})               (d_hat_0 = 0)

It is used as an observation of the residual env (``observe_disturbance=True``) and by
:class:`agents.ResidualController`, through this one kernel.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .dynamics import _coriolis_transpose_times, _gravity, _inertia, as_batch
from .friction import _bristle_relaxed
from .params import SAMPLE_PERIOD, ArmParams, DahlParams

#: Default bandwidths, 1/s: the momentum observer K_O and the second low-pass K_F.
OBSERVER_BANDWIDTH = 50.0
FILTER_BANDWIDTH = 50.0
#: Time constant of the mismatch envelope (low-passed |d_hat|), s.
ENVELOPE_TIME_CONSTANT = 0.2

# State columns per row.
S_SUM, S_R, S_DHAT, S_Z, S_PSI, S_QPREV, S_ENV, S_READY = 0, 2, 4, 6, 8, 10, 12, 14
STATE_SIZE = 15


@njit(cache=True)
def _observer_update(
    arm, fr, k_obs, k_filt, beta, dt, state, rows, q, qdot, tau_prev, out, envelope
):
    """Advance the rows with ``rows[i]`` True to the current sample; write ``d_hat`` to ``out``.

    A row whose ready flag is 0 (just reset) starts there: S = p, r = 0, d_hat = 0, the
    model bristle relaxed. arm/fr: packed model; beta = 1 - e^{-h / T_env}; state (n, 15);
    rows (n,) bool; q, qdot, tau_prev, out (d_hat), envelope (n, 2).
    """
    alpha = 1.0 - math.exp(-k_filt * dt)
    for i in range(q.shape[0]):
        if not rows[i]:
            continue
        q1, q2, v1, v2 = q[i, 0], q[i, 1], qdot[i, 0], qdot[i, 1]
        m11, m12, m22 = _inertia(arm, q2)
        p1 = m11 * v1 + m12 * v2
        p2 = m12 * v1 + m22 * v2
        ct1, ct2 = _coriolis_transpose_times(arm, q2, v1, v2, v1, v2)
        g1, g2 = _gravity(arm, q1, q2)
        psi1, psi2 = ct1 - g1, ct2 - g2
        if state[i, S_READY] == 0.0:
            state[i, S_SUM], state[i, S_SUM + 1] = p1, p2
            for j in range(2):
                state[i, S_R + j] = 0.0
                state[i, S_DHAT + j] = 0.0
                state[i, S_Z + j] = 0.0
                state[i, S_ENV + j] = 0.0
            state[i, S_READY] = 1.0
        else:
            psi = (psi1, psi2)
            p = (p1, p2)
            for j in range(2):
                # model friction over the sample, from the measured displacement: the bristle
                # exactly (Dahl's eq. 2 in displacement form), its integral by the trapezoid,
                # the viscous part exactly (fv times the displacement)
                move = q[i, j] - state[i, S_QPREV + j]
                bound = (fr[j, 1] if move >= 0.0 else fr[j, 3]) / fr[j, 0]  # fc+ forward, fc- back
                z0 = state[i, S_Z + j]
                z1 = _bristle_relaxed(z0, move, bound, 1.0 / bound)
                state[i, S_Z + j] = z1
                friction = fr[j, 0] * 0.5 * dt * (z0 + z1) + fr[j, 2] * move
                state[i, S_SUM + j] += (dt * (tau_prev[i, j] + state[i, S_R + j]) + 0.5 * dt * (state[i, S_PSI + j] + psi[j])
                                        - friction)  # fmt: skip
                state[i, S_R + j] = k_obs * (p[j] - state[i, S_SUM + j])
                state[i, S_DHAT + j] += alpha * (state[i, S_R + j] - state[i, S_DHAT + j])
                state[i, S_ENV + j] += beta * (abs(state[i, S_DHAT + j]) - state[i, S_ENV + j])
        state[i, S_PSI], state[i, S_PSI + 1] = psi1, psi2
        for j in range(2):
            state[i, S_QPREV + j] = q[i, j]
            out[i, j] = state[i, S_DHAT + j]
            envelope[i, j] = state[i, S_ENV + j]


class DisturbanceObserver:
    """Batched momentum disturbance observer (see the module docstring).

    Args:
        arm, friction: the nominal model (default the paper's, as the controllers').
        observer_bandwidth: K_O, 1/s (default 50). filter_bandwidth: K_F, 1/s (default 50).
        dt: sample period, s (default 1 ms).
        num_envs: rows.

    ``update(q, qdot, tau_prev)`` once per sample returns ``d_hat`` (n, 2) Nm; ``reset``
    (all rows or a mask) restarts rows at their next update. ``envelope`` (n, 2) Nm is
    ``|d_hat|`` low-passed with a 0.2 s time constant: how wrong the model has been lately
    (what :func:`mismatch_gate` opens on).
    """

    def __init__(
        self,
        arm: ArmParams = ArmParams(),
        friction: DahlParams = DahlParams(),
        observer_bandwidth: float = OBSERVER_BANDWIDTH,
        filter_bandwidth: float = FILTER_BANDWIDTH,
        dt: float = SAMPLE_PERIOD,
        num_envs: int = 1,
    ) -> None:
        for name, value in (
            ("observer_bandwidth", observer_bandwidth),
            ("filter_bandwidth", filter_bandwidth),
            ("dt", dt),
        ):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a number > 0, got {value!r}")
        self.arm, self.friction = arm, friction
        self._arm, self._friction = arm.as_array(), friction.as_array()
        self.observer_bandwidth, self.filter_bandwidth, self.dt = (
            float(observer_bandwidth),
            float(filter_bandwidth),
            float(dt),
        )
        self._beta = 1.0 - math.exp(-self.dt / ENVELOPE_TIME_CONSTANT)
        self.reset(num_envs)

    def reset(self, num_envs: int | None = None, mask=None) -> None:
        """All rows (optionally a new ``num_envs``), or only the rows of ``mask`` ((n,) bool)."""
        if num_envs is not None:
            if isinstance(num_envs, bool) or int(num_envs) != num_envs or num_envs < 1:
                raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
            self.num_envs = int(num_envs)
            self.state = np.zeros((self.num_envs, STATE_SIZE))
            self.estimate = np.zeros((self.num_envs, 2))
            self.envelope = np.zeros((self.num_envs, 2))
            self._all = np.ones(self.num_envs, dtype=np.bool_)
        if mask is None:
            self.state[:] = 0.0
            self.estimate[:] = 0.0
            self.envelope[:] = 0.0
        else:
            mask = np.asarray(mask, dtype=np.bool_)
            if mask.shape != (self.num_envs,):
                raise ValueError(f"mask must have shape ({self.num_envs},), got {mask.shape}")
            self.state[mask] = 0.0
            self.estimate[mask] = 0.0
            self.envelope[mask] = 0.0

    def reset_like(self, num_envs: int, mask=None) -> None:
        """Follow a controller's ``reset(num_envs, mask)``: all rows at a new size, else the mask's."""
        if num_envs != self.num_envs:
            self.reset(num_envs)
        else:
            self.reset(mask=mask)

    def _update(self, q, qdot, tau_prev, rows=None) -> np.ndarray:
        """Unchecked :meth:`update` on float64 (n, 2) arrays, C or strided views (the fast path)."""
        _observer_update(self._arm, self._friction, self.observer_bandwidth, self.filter_bandwidth, self._beta, self.dt,
                         self.state, self._all if rows is None else rows, q, qdot, tau_prev, self.estimate,
                         self.envelope)  # fmt: skip
        return self.estimate

    def update(self, q, qdot, tau_prev) -> np.ndarray:
        """Advance one sample. q (rad), qdot (rad/s): measured, (n, 2); tau_prev (Nm, (n, 2)):
        the torque commanded over the previous sample (ignored at a row's first sample).
        Returns d_hat, (n, 2) Nm (a copy)."""
        args = [as_batch(x, name) for x, name in ((q, "q"), (qdot, "qdot"), (tau_prev, "tau_prev"))]
        if any(a.shape[0] != self.num_envs for a in args):
            raise ValueError(f"q, qdot and tau_prev must have shape ({self.num_envs}, 2)")
        return self._update(*args).copy()


@njit(cache=True, inline="always")
def _gate(envelope, i, threshold, scale):
    """The mismatch gate of row i (see :func:`mismatch_gate`); 1 when ``threshold`` <= 0."""
    if threshold <= 0.0:
        return 1.0
    ratio = max(envelope[i, 0] / (threshold * scale[0]), envelope[i, 1] / (threshold * scale[1]))
    return min(max(ratio - 1.0, 0.0), 1.0)


@njit(cache=True)
def _gate_rows(envelope, threshold, scale, out):
    for i in range(envelope.shape[0]):
        out[i] = _gate(envelope, i, threshold, scale)


def mismatch_gate(envelope, threshold: float, scale) -> np.ndarray:
    """Gate in [0, 1] per row on the evidence that the model is wrong.

    ``ratio = max_j envelope_j / (threshold * scale_j)``; the gate is 0 up to ratio 1, rises
    linearly and is 1 from ratio 2. envelope: (n, 2) Nm (:attr:`DisturbanceObserver.envelope`);
    threshold: fraction of ``scale`` (the residual bound, (2,) Nm). Returns (n,).
    ``threshold <= 0`` gives an open gate (ones).
    """
    env = np.ascontiguousarray(envelope, dtype=np.float64).reshape(-1, 2)
    out = np.empty(env.shape[0])
    _gate_rows(env, float(threshold), np.ascontiguousarray(scale, dtype=np.float64).reshape(2), out)
    return out
