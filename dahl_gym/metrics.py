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


SMOOTHING_WINDOW = 21  # samples: the arm score's velocity estimate (21 ms at 1 ms; docs/tune.md)
SMOOTHING_ORDER = 3


def smoothing_weights(window: int = SMOOTHING_WINDOW, order: int = SMOOTHING_ORDER) -> np.ndarray:
    """(window,) weights whose dot product with ``window`` positions, divided by the sample
    period, is the slope at the centre of their least-squares polynomial of ``order``
    (Savitzky-Golay differentiation)."""
    if window < order + 2 or window % 2 == 0:
        raise ValueError(
            f"the smoothing window must be odd and >= order + 2, got {window} (order {order})"
        )
    x = np.arange(window, dtype=np.float64) - window // 2
    return np.linalg.pinv(np.vander(x, order + 1, increasing=True))[1]


def smoothed_velocity(q, dt: float = SAMPLE_PERIOD, window: int = SMOOTHING_WINDOW,
                      order: int = SMOOTHING_ORDER) -> np.ndarray:  # fmt: skip
    """Zero-phase velocity estimate from sampled positions: (T, ...) rad -> (T - window + 1, ...)
    rad/s, the samples ``window // 2 .. T - 1 - window // 2`` (:func:`smoothing_weights`).

    Offline, from the encoder alone: no lag, and the quantisation noise that a 1 ms finite
    difference amplifies is averaged out over ``window`` samples."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape[0] < window:
        raise ValueError(f"smoothed_velocity needs at least {window} samples, got {q.shape[0]}")
    frames = np.lib.stride_tricks.sliding_window_view(
        q, window, axis=0
    )  # (T - window + 1, ..., window)
    return frames @ smoothing_weights(window, order) / dt


def arm_l2t(w_d, q_measured, dt: float = SAMPLE_PERIOD, window: int = SMOOTHING_WINDOW):
    """The score an arm can compute from its own encoders: eq. (30) on ``w_d - v``, with ``v`` the
    :func:`smoothed_velocity` of the measured positions, over the samples it covers.

    w_d, q_measured: (T, 2) or (T, n, 2), rad/s and rad. Returns a float or (n,) rad/s.
    The measured velocity (a 1 ms difference of the quantised encoder) can carry more noise
    than the controllers' difference in error; this estimate averages it out, and scored on
    the same samples its ratios between controllers follow the true ones (docs/tune.md)."""
    w_d = np.asarray(w_d, dtype=np.float64)
    half = window // 2
    v = smoothed_velocity(q_measured, dt, window)
    return l2t(w_d[half : len(w_d) - half] - v, dt)
