"""The paper's performance metric, eq. (30), and the figures derived from it.

All functions are pure and batch-aware: the velocity-error history has shape
(T, 2) for one run or (T, n, 2) for n runs (time first), in rad/s.
"""

from __future__ import annotations

import numpy as np

from .params import SAMPLE_PERIOD


def _history(velocity_error) -> np.ndarray:
    err = np.asarray(velocity_error, dtype=np.float64)
    if err.ndim not in (2, 3) or err.shape[-1] != 2:
        raise ValueError(f"velocity_error must have shape (T, 2) or (T, n, 2), got {err.shape}")
    if err.shape[0] == 0:
        raise ValueError("velocity_error is empty")
    if not np.all(np.isfinite(err)):
        raise ValueError("velocity_error contains NaN or inf")
    return err


def l2t(velocity_error, dt: float = SAMPLE_PERIOD, duration: float | None = None):
    """Discrete L2_T norm, eq. (30): ``sqrt((1/T) sum_k ||w~(k h)||^2 h)`` in rad/s.

    velocity_error: (T, 2) or (T, n, 2) rad/s, samples at t = k h, k = 0..T-1.
    duration: T in s; defaults to (number of samples - 1) * dt, i.e. the samples
    k = 0..i with i h = T as printed in the paper.
    Returns a float, or (n,) for a batch.
    """
    err = _history(velocity_error)
    if duration is None:
        duration = max(err.shape[0] - 1, 1) * dt
    if not duration > 0:
        raise ValueError(f"duration must be > 0 s, got {duration}")
    value = np.sqrt(np.sum(err**2, axis=(0, -1)) * dt / duration)
    return float(value) if np.ndim(value) == 0 else value


def peak_error_deg_s(velocity_error) -> np.ndarray:
    """Peak |w~_i| per joint in deg/s: (T, 2) -> (2,), (T, n, 2) -> (n, 2)."""
    return np.degrees(np.max(np.abs(_history(velocity_error)), axis=0))


def improvement_percent(reference, candidate):
    """How much lower ``candidate`` is than ``reference``, in percent of ``reference``.

    The paper's "Dahl-based is 27.3 % lower than static": ``100 (ref - cand) / ref``.
    """
    reference = np.asarray(reference, dtype=np.float64)
    candidate = np.asarray(candidate, dtype=np.float64)
    if np.any(reference <= 0):
        raise ValueError("reference must be > 0 to express an improvement in percent")
    value = 100.0 * (reference - candidate) / reference
    return float(value) if np.ndim(value) == 0 else value
