"""``python -m benchmarks.identification_real_sessions``: the model class of
``python -m benchmarks.identification real`` chosen by leave-one-session-out, on the
development logs only (DFKI trajectories 00-02 of 20220815 and the 20220812 records; no
acceptance log is read).

The scheme, fixed before any score of it was seen: fit on one recording day's development
logs, predict every development log of the other day (its RMS torque error per joint, the
RMS over that day's logs), both ways; the score is the RMS of the two directions per joint
(each day counts once, whatever its number of logs), summed over the joints. It mirrors
what the model is for, predicting logs it was not fitted on, possibly of another day,
better than leave-one-log-out within a day, which only tests interpolation between a day's
similar logs (the rule that scheme chose did worst on the acceptance logs, an earlier
round; docs/results/identification.md).

The grid (:data:`GRID`): the low-pass cutoff, one torque-motion delay for every log, the
Coulomb column's shape (the Dahl bristle along the filtered path; ``tanh(qdot / w)`` at a
width w; ``atan(100 qdot)``, DFKI's), a Stribeck term (``exp(-(qdot / vs)^2)`` times the
smoothed sign) or none, the elbow rotor column on or off, every row or every log the same
weight; then, at the best, a constant torque bias per joint and the encoder-offset
columns (:data:`EXTRAS`); and the torque column fitted (``tau_con`` instead of
``tau_meas`` on the trajectory files, always scored on ``tau_meas``). About 4 min on 2 busy
cores.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, replace

import numpy as np
from scipy import signal

from benchmarks import identification_real as real
from dahl_gym.identification import fits

#: The settings tried. Coulomb shapes: "dahl", "tanh:W" (W rad/s), "atan100".
GRID = {
    "cutoff": (4.0, 5.0, 6.0, 7.0, 8.0, 10.0, 15.0),
    "delay": (0.0, -0.004, -0.008, -0.012, -0.016),
    "coulomb": ("dahl", "tanh:0.01", "tanh:0.03", "tanh:0.1", "tanh:0.3", "atan100"),
    "stribeck": (None, 0.05, 0.2),
    "rotor": (True, False),
    "weight_logs": (False, True),
}

#: Calibration terms tried at the grid's best: a torque bias per joint, encoder offsets, both.
EXTRAS = ({"bias": True}, {"offset": True}, {"bias": True, "offset": True})


@dataclass(frozen=True)
class Setting:
    """One model class: low-pass cutoff (Hz), torque-motion delay (s, as :func:`fits.log_rows`),
    Coulomb column shape, Stribeck velocity (rad/s, None: no Stribeck term), elbow rotor
    column, equal log weights; ``bias``: a constant torque per joint (a torque sensor's
    offset); ``offset``: the gravity columns' cosine partners (``g cos q1``, ``g cos(q1 +
    q2)``: a joint encoder's zero set off by a small angle)."""

    cutoff: float = real.CUTOFF
    delay: float = 0.0
    coulomb: str = "dahl"
    stribeck: float | None = None
    rotor: bool = True
    weight_logs: bool = True
    bias: bool = False
    offset: bool = False

    def label(self) -> str:
        return (f"{self.cutoff:g} Hz, {1e3 * self.delay:g} ms, {self.coulomb}, Stribeck "
                f"{'off' if self.stribeck is None else f'{self.stribeck:g} rad/s'}, rotor "
                f"{'on' if self.rotor else 'off'}, {'log' if self.weight_logs else 'row'} weights"
                + (", torque bias" if self.bias else "") + (", encoder offsets" if self.offset else ""))  # fmt: skip


_MOTION: dict = {}
_BRISTLE: dict = {}


def _motion(lg, cutoff: float, delay: float):
    key = (id(lg), cutoff, delay)
    if key not in _MOTION:
        t, q, tau = lg.t, lg.q, lg.tau
        dt = float(t[1] - t[0])
        if delay:
            tau = np.stack([np.interp(t + delay, t, tau[:, j]) for j in range(2)], axis=1)
        q_f, qdot, qddot, tau_f = fits.filtered_motion(q, tau, dt, cutoff)
        _MOTION[key] = (dt, q_f, qdot, qddot, tau_f)
    return _MOTION[key]


def sign_column(lg, s: Setting, j: int) -> np.ndarray:
    """The smoothed sign (N,) of joint j's velocity for the Coulomb columns of ``s``."""
    dt, q_f, qdot, _, _ = _motion(lg, s.cutoff, s.delay)
    if s.coulomb == "dahl":
        key = (id(lg), s.cutoff, s.delay, j)
        if key in _BRISTLE:
            return _BRISTLE[key]
        d = fits.ASSUMED_DEFLECTION[j]
        b, a = signal.butter(4, s.cutoff, fs=1.0 / dt)
        _BRISTLE[key] = signal.filtfilt(b, a, fits.bristle_path(q_f[:, j], 1.0 / d, 1.0, 1.0) / d)
        return _BRISTLE[key]
    if s.coulomb.startswith("tanh:"):
        return np.tanh(qdot[:, j] / float(s.coulomb[5:]))
    if s.coulomb == "atan100":
        return np.arctan(100.0 * qdot[:, j]) / (np.pi / 2)
    raise ValueError(f"unknown Coulomb shape {s.coulomb!r}")


def rows(lg, s: Setting):
    """(X (M, 2, p), y (M, 2)) of one log for the model class ``s``: the columns of
    :func:`fits.log_rows` in its order (base parameters, rotor if on, per joint Coulomb +/-
    and viscous) with the Coulomb shape of ``s``, then a Stribeck column per joint, the
    bias and the encoder-offset columns if on."""
    dt, q_f, qdot, qddot, tau_f = _motion(lg, s.cutoff, s.delay)
    n = len(lg.t)
    cols = [fits.regressor(q_f, qdot, qddot)]
    if s.rotor:
        col = np.zeros((n, 2, 1))
        col[:, 1, 0] = qddot[:, 1]
        cols.append(col)
    signs = [sign_column(lg, s, j) for j in range(2)]
    for j in range(2):
        for c in (np.maximum(signs[j], 0.0), np.minimum(signs[j], 0.0), qdot[:, j]):
            col = np.zeros((n, 2, 1))
            col[:, j, 0] = c
            cols.append(col)
    if s.stribeck is not None:
        for j in range(2):
            col = np.zeros((n, 2, 1))
            col[:, j, 0] = signs[j] * np.exp(-((qdot[:, j] / s.stribeck) ** 2))
            cols.append(col)
    if s.bias:
        for j in range(2):
            col = np.zeros((n, 2, 1))
            col[:, j, 0] = 1.0
            cols.append(col)
    if s.offset:
        c1, c12 = (9.81 * np.cos(x) for x in (q_f[:, 0], q_f[:, 0] + q_f[:, 1]))
        cols.append(np.stack([c1, np.zeros(n)], axis=1)[:, :, None])
        cols.append(np.stack([c12, c12], axis=1)[:, :, None])
    step = max(1, int(round(1.0 / (fits.LOG_RATE * dt))))
    keep = slice(int(0.5 / dt), n - int(0.5 / dt), step)
    return np.concatenate(cols, axis=-1)[keep], tau_f[keep]


def leave_one_session_out(
    rows_: list, sessions: list, weight_logs: bool, targets: list | None = None
) -> tuple[np.ndarray, dict]:
    """The leave-one-session-out score: for each session, the weighted LS fit of every
    other session's logs predicts its logs; (2,) Nm = per joint the RMS over sessions of
    the RMS over that session's logs of each log's RMS torque error; and {session: (2,)}.
    ``targets``: the rows predicted, when not the rows fitted (the same logs with another
    torque column fitted, e.g. the commanded torque, scored on the measured one)."""
    targets = rows_ if targets is None else targets
    per = {}
    for name in dict.fromkeys(sessions):
        train = [r for r, g in zip(rows_, sessions) if g != name]
        if not train:
            raise ValueError("leave-one-session-out needs at least two sessions")
        theta = real._wls(train, fits.log_weights(train) if weight_logs else None)
        err = [np.sqrt(np.mean((r[1] - r[0] @ theta) ** 2, axis=0))
               for r, g in zip(targets, sessions) if g == name]  # fmt: skip
        per[name] = real._over_logs(np.array(err))
    return real._over_logs(np.array(list(per.values()))), per


def study(dev: list, sessions: list, grid: dict | list = GRID) -> list:
    """Every setting of ``grid`` ({field: values}, or a list of such grids, e.g. from
    :func:`around`) scored by :func:`leave_one_session_out` on ``dev``: [(sum over joints,
    Setting, (2,), {session: (2,)})], best first (ties: the earlier setting)."""
    out = []
    grids = [grid] if isinstance(grid, dict) else grid
    settings = [dict(zip(g, v)) for g in grids for v in itertools.product(*g.values())]
    for fields in settings:
        s = Setting(**fields)
        score, per = leave_one_session_out([rows(lg, s) for lg in dev], sessions, s.weight_logs)
        out.append((float(score.sum()), s, score, per))
    out.sort(key=lambda o: o[0])
    return out


def around(best: Setting, grid: dict = GRID, fixed: tuple = ()) -> dict:
    """The settings of ``grid`` one factor away from ``best`` (and ``best``), as a grid of
    one-value-per-factor rows for :func:`study`: {field: values} per variation, merged as
    a list of single-setting grids. ``fixed``: factors kept at ``best``'s value."""
    out = [{f: (getattr(best, f),) for f in grid}]
    for field, values in grid.items():
        if field in fixed:
            continue
        for v in values:
            if v != getattr(best, field):
                out.append({**out[0], field: (v,)})
    return out


def main(argv=None) -> int:
    import argparse

    argparse.ArgumentParser(
        prog="python -m benchmarks.identification_real_sessions",
        description="The model-class grid on the DFKI development logs, leave-one-session-out (about 4 min).",
    ).parse_args(argv)
    dev = [real.load(real.DATA, s) for s in real.DEVELOPMENT]
    sessions = [real._session(s) for s in real.DEVELOPMENT]
    out = study(dev, sessions)
    print(
        "| sum (Nm) | setting | joint 1 | joint 2 | 20220812 -> 20220815 | 20220815 -> 20220812 |"
    )
    print("|---:|---|---:|---:|---|---|")
    for o in out[:15]:
        a, b = o[3]["20220815"], o[3]["20220812"]
        print(f"| {o[0]:.4f} | {o[1].label()} | {o[2][0]:.4f} | {o[2][1]:.4f} | {a[0]:.4f} / {a[1]:.4f} | {b[0]:.4f} / {b[1]:.4f} |")  # fmt: skip
    print(f"\n({len(out)} settings; the best 15)\n")
    # each factor at its best against the best setting with it changed
    best = out[0][1]
    for field, values in GRID.items():
        cells = []
        for v in values:
            match = [o for o in out if getattr(o[1], field) == v and all(
                getattr(o[1], f) == getattr(best, f) for f in GRID if f != field)]  # fmt: skip
            cells.append(f"{v}: {match[0][0]:.4f}")
        print(f"* {field} (others at the best): " + ", ".join(cells))
    # calibration terms, at the best (not in the grid: each adds columns to every setting)
    for extra in EXTRAS:
        score, _ = leave_one_session_out([rows(lg, replace(best, **extra)) for lg in dev], sessions,
                                         best.weight_logs)  # fmt: skip
        print(
            f"* at the best, {', '.join(extra)}: {score[0]:.4f} / {score[1]:.4f} (sum {score.sum():.4f})"
        )
        if score.sum() < out[0][0]:
            out.insert(0, (float(score.sum()), replace(best, **extra), score, None))
    chosen = out[0][1]
    print(
        f"\nchosen (the lowest sum of the grid and of its best with each calibration term): {chosen.label()}"
    )
    # the torque column fitted: the trajectory files' commanded torque instead of the
    # measured one (the 20220812 records have one column), always scored on tau_meas
    con = [real.load(real.DATA, x, "con") for x in real.DEVELOPMENT]
    for s in (chosen, replace(chosen, rotor=not chosen.rotor)):
        meas_rows = [rows(lg, s) for lg in dev]
        for column, fitted in (("tau_meas", meas_rows), ("tau_con", [rows(lg, s) for lg in con])):
            score, _ = leave_one_session_out(fitted, sessions, s.weight_logs, targets=meas_rows)
            print(f"* {s.label()}, {column} fitted (scored on tau_meas): {score[0]:.4f} / {score[1]:.4f} "
                  f"(sum {score.sum():.4f})")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
