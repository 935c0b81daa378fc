"""The velocity estimate's lag from a log that has both the encoder and the reported velocity.

A drive that reports a velocity usually differentiates its encoder and low-passes the
result. With the rig's sensing model (dahl_gym/sensing.py: backward difference
``d[k] = (q[k] - q[k-1]) / h``, first-order low-pass ``v[k] = v[k-1] + a (d[k] - v[k-1])``,
``a = 1 - exp(-h / tau)``, then white noise), the reported velocity ``m`` is ``v`` plus noise,
so the time constant ``tau`` is the one whose filtered difference of the logged ``q`` is
closest to ``m`` in least squares (a bounded 1-D search over tau; the filter starts at the
segment's first reported velocity), and the RMS of what is left is the velocity noise.

The identification's own logs (``DIR/identification/data/*.csv``: ``t, q1, q2, dq1, dq2``)
carry both. numpy and scipy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..extras import needs
from ..params import SAMPLE_PERIOD

#: The search interval of tau, s (0 = no filter: the reported velocity is the difference).
TAU_BOUNDS = (0.0, 0.02)


@dataclass(frozen=True)
class VelocityLag:
    """Per joint: the low-pass time constant ``tau`` (2,) s and the RMS velocity noise left
    after it ``noise`` (2,) rad/s; ``unfiltered_noise`` (2,) rad/s, the RMS difference to the
    unfiltered encoder difference (how much better the filter model explains the log)."""

    tau: tuple[float, float]
    noise: tuple[float, float]
    unfiltered_noise: tuple[float, float]


def _segments(t: np.ndarray) -> list[np.ndarray]:
    """Index runs of ``t`` between restarts (several experiments in one file)."""
    starts = np.flatnonzero(np.diff(t) <= 0) + 1
    return [s for s in np.split(np.arange(len(t)), starts) if len(s) >= 3]


def fit_velocity_lag(t, q, dq, dt: float = SAMPLE_PERIOD) -> VelocityLag:
    """Fit the lag of the reported velocity ``dq`` behind the encoder ``q``.

    t: (N,) s (restarts where it steps back); q: (N, 2) rad; dq: (N, 2) rad/s, sampled
    every ``dt`` s. Raises ValueError for bad shapes, NaN or a log shorter than 3 samples.
    """
    with needs("the sensing-lag fit needs scipy", "identify"):
        from scipy.optimize import minimize_scalar
        from scipy.signal import lfilter

    t, q, dq = (np.asarray(a, dtype=np.float64) for a in (t, q, dq))
    if t.ndim != 1 or q.shape != (len(t), 2) or dq.shape != (len(t), 2):
        raise ValueError(f"t (N,), q and dq (N, 2) expected, got {t.shape}, {q.shape}, {dq.shape}")
    if not (np.isfinite(t).all() and np.isfinite(q).all() and np.isfinite(dq).all()):
        raise ValueError("the log holds NaN or inf in t, q or dq")
    segments = _segments(t)
    if not segments:
        raise ValueError("the log is shorter than 3 samples")

    def residuals(tau: float, j: int) -> np.ndarray:
        a = 1.0 - np.exp(-dt / tau) if tau > 0 else 1.0
        out = []
        for s in segments:
            d = np.diff(q[s, j]) / dt
            v = lfilter([a], [1.0, a - 1.0], d, zi=[(1.0 - a) * dq[s[0], j]])[0]
            out.append(dq[s[1:], j] - v)
        return np.concatenate(out)

    tau, noise, raw = [], [], []
    for j in range(2):
        fit = minimize_scalar(lambda x: float(np.mean(residuals(x, j) ** 2)), bounds=TAU_BOUNDS,
                              method="bounded", options={"xatol": 1e-7})  # fmt: skip
        best = float(fit.x) if fit.fun < np.mean(residuals(0.0, j) ** 2) else 0.0
        tau.append(best)
        noise.append(float(np.sqrt(np.mean(residuals(best, j) ** 2))))
        raw.append(float(np.sqrt(np.mean(residuals(0.0, j) ** 2))))
    return VelocityLag(tuple(tau), tuple(noise), tuple(raw))


def fit_velocity_lag_file(path) -> VelocityLag:
    """:func:`fit_velocity_lag` of a CSV with columns ``t, q1, q2, dq1, dq2`` (an
    identification data file); a missing column is named."""
    data = np.genfromtxt(path, delimiter=",", names=True)
    names = data.dtype.names or ()
    missing = [c for c in ("t", "q1", "q2", "dq1", "dq2") if c not in names]
    if missing:
        raise ValueError(f"{path}: missing column(s) {', '.join(missing)}")
    q = np.column_stack([data["q1"], data["q2"]])
    dq = np.column_stack([data["dq1"], data["dq2"]])
    return fit_velocity_lag(data["t"], q, dq)


def fit_velocity_lag_folder(folder) -> VelocityLag:
    """:func:`fit_velocity_lag_file` of every ``*.csv`` in ``folder`` (an identification's
    ``data/``), tau and noise averaged over the files per joint. FileNotFoundError when the
    folder holds none."""
    from pathlib import Path

    files = sorted(Path(folder).glob("*.csv"))
    if not files:
        raise FileNotFoundError(f"{folder}: no *.csv log to fit the velocity lag from")
    fits = [fit_velocity_lag_file(f) for f in files]

    def mean(name: str) -> tuple[float, float]:
        return tuple(float(np.mean([getattr(f, name)[j] for f in fits])) for j in range(2))

    return VelocityLag(mean("tau"), mean("noise"), mean("unfiltered_noise"))
