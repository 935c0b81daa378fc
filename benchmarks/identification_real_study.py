"""``python -m benchmarks.identification_real_study``: the model-class choices of
``python -m benchmarks.identification real``, on the development logs only (the DFKI
trajectories 00-02 and the 20220812 records; no acceptance log is read).

Each development log is predicted by the fit of the other logs of its session (the
benchmark's pooling choice) and the torque error is the RMS over logs per joint, summed
over the joints (the benchmark's statistic). The grid: cutoff (4-10 Hz), torque-motion
delay (0 to -12 ms), the Coulomb column (the Dahl bristle along the filtered path, as
:func:`fits.log_rows`; or ``atan(k qdot)``, DFKI's shape, k = 100 or 20), the elbow rotor
column on/off, row weights or equal log weights; then, at the chosen settings, the torque
through its own cutoff instead of the motion's. About 5 min on 2 busy cores.
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy import signal

from benchmarks import identification_real as real
from dahl_gym.identification import fits


def rows(lg, cutoff: float, delay: float, friction: str, rotor: bool, torque_cutoff=None):
    """(X, y) as :func:`fits.log_rows`, with the alternatives of the study."""
    if friction == "dahl" and torque_cutoff is None:
        X, y = fits.log_rows(lg.t, lg.q, lg.tau, cutoff, delay=delay)
        k = fits.LOG_NAMES.index("rotor_inertia_2")
        return (X, y) if rotor else (np.delete(X, k, axis=2), y)
    t, q, tau = lg.t, lg.q, lg.tau
    dt = float(t[1] - t[0])
    if delay:
        tau = np.stack([np.interp(t + delay, t, tau[:, j]) for j in range(2)], axis=1)
    q_f, qdot, qddot, tau_f = fits.filtered_motion(q, tau, dt, cutoff)
    b, a = signal.butter(4, cutoff, fs=1.0 / dt)
    if torque_cutoff is not None:
        bt, at = signal.butter(4, torque_cutoff, fs=1.0 / dt)
        tau_f = signal.filtfilt(bt, at, tau, axis=0)
    n = len(t)
    cols = [fits.regressor(q_f, qdot, qddot)]
    if rotor:
        col = np.zeros((n, 2, 1))
        col[:, 1, 0] = qddot[:, 1]
        cols.append(col)
    for j in range(2):
        if friction == "dahl":
            d = fits.ASSUMED_DEFLECTION[j]
            s = signal.filtfilt(b, a, fits.bristle_path(q_f[:, j], 1.0 / d, 1.0, 1.0) / d)
        else:
            s = np.arctan(float(friction[4:]) * qdot[:, j]) / (np.pi / 2)
        for c in (np.maximum(s, 0.0), np.minimum(s, 0.0), qdot[:, j]):
            col = np.zeros((n, 2, 1))
            col[:, j, 0] = c
            cols.append(col)
    step = max(1, int(round(1.0 / (fits.LOG_RATE * dt))))
    keep = slice(int(0.5 / dt), n - int(0.5 / dt), step)
    return np.concatenate(cols, axis=-1)[keep], tau_f[keep]


def main(argv=None) -> int:
    import argparse

    argparse.ArgumentParser(
        prog="python -m benchmarks.identification_real_study",
        description="The model-class grid on the DFKI development logs (leave-one-log-out; about 10 min).",
    ).parse_args(argv)
    dev = [real.load(real.DATA, s) for s in real.DEVELOPMENT]
    sessions = [s.split("/", 1)[0] for s in real.DEVELOPMENT]
    out = []
    for cutoff, delay, friction, rotor, weights in itertools.product(
        (4.0, 5.0, 6.0, 8.0, 10.0),
        real.DELAYS,
        ("dahl", "atan100", "atan20"),
        (True, False),
        (False, True),
    ):
        r = [rows(lg, cutoff, delay, friction, rotor) for lg in dev]
        e = np.sqrt(np.mean(np.square(real.loo_by_log(r, sessions, weights)), axis=0))
        out.append((float(e.sum()), cutoff, delay, friction, rotor, weights, e))
    out.sort(key=lambda o: o[0])
    print(
        "| sum (Nm) | cutoff (Hz) | delay (ms) | Coulomb column | rotor | log weights | joint 1 | joint 2 |"
    )
    print("|---:|---:|---:|---|---|---|---:|---:|")
    for o in out[:12]:
        print(
            f"| {o[0]:.4f} | {o[1]:g} | {1e3 * o[2]:g} | {o[3]} | {o[4]} | {o[5]} | {o[6][0]:.4f} | {o[6][1]:.4f} |"
        )
    print(f"\n({len(out)} settings; the best 12)\n")
    best = out[0]
    for tc in (None, 3.0, 4.0, 8.0, 10.0):
        r = [rows(lg, best[1], best[2], best[3], best[4], tc) for lg in dev]
        e = np.sqrt(np.mean(np.square(real.loo_by_log(r, sessions, best[5])), axis=0))
        print(
            f"torque cutoff {'= motion' if tc is None else f'{tc:g} Hz'}: {e[0]:.4f} / {e[1]:.4f} (sum {e.sum():.4f})"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
