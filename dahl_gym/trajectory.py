"""The paper's desired trajectory (Section 4), analytic and batch-aware.

``q_d(t) = (1 - e^{-2 t^3}) (c + A sin(w t))`` per joint with
c = (pi/4, pi/3) rad, A = (0.7, 1.1816) rad, w = (6, 3) rad/s. The paper prints its
derivative ``w_d``; ``w_d(0) = wdot_d(0) = 0``.
"""

from __future__ import annotations

import numpy as np

OFFSET = np.array([np.pi / 4, np.pi / 3])  # rad
AMPLITUDE = np.array([0.7, 1.1816])  # rad
FREQUENCY = np.array([6.0, 3.0])  # rad/s


def _parts(t):
    t = np.asarray(t, dtype=np.float64)[..., None]
    envelope = np.exp(-2.0 * t**3)
    phase = FREQUENCY * t
    return t, envelope, OFFSET + AMPLITUDE * np.sin(phase), AMPLITUDE * FREQUENCY, phase


def desired_position(t) -> np.ndarray:
    """q_d(t), rad. t: any shape (s) -> shape + (2,)."""
    _, envelope, p, _, _ = _parts(t)
    return (1.0 - envelope) * p


def desired_velocity(t) -> np.ndarray:
    """w_d(t), rad/s, the paper's printed desired velocity. t: any shape -> shape + (2,)."""
    t, envelope, p, aw, phase = _parts(t)
    return 6.0 * t**2 * envelope * p + (1.0 - envelope) * aw * np.cos(phase)


def desired_acceleration(t) -> np.ndarray:
    """wdot_d(t), rad/s^2, analytic derivative of w_d. t: any shape -> shape + (2,)."""
    t, envelope, p, aw, phase = _parts(t)
    dp = aw * np.cos(phase)
    ddp = -aw * FREQUENCY * np.sin(phase)
    return (
        (12.0 * t - 36.0 * t**4) * envelope * p
        + 12.0 * t**2 * envelope * dp
        + (1.0 - envelope) * ddp
    )
