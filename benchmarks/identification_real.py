"""``python -m benchmarks.identification real``: identification on a real arm's logs.

The DFKI double_pendulum design A.0 records (``benchmarks/data/dfki_double_pendulum/``,
an excerpt with its BSD-3 licence; ``--data`` takes a folder of the same files, e.g. a
checkout's ``data/experiment_records/design_A.0``): a double pendulum on two AK80-6
motors with 6:1 gears. Development logs (every choice was made on them): trajectories 00,
01, 02 (session 20220815) and the 20220812 records. Acceptance logs (only reported):
trajectories 03, 04, 05, 11, 12, 13 (session 20220815).

0. :func:`choose`, on the development logs by leave-one-session-out (fit one recording
   day, predict the other day's logs; the grid: ``identification_real_sessions``): the
   cutoff, one torque-motion delay, the Coulomb shape, a Stribeck term, the rotor column,
   log or row weights, a torque bias, encoder offsets.
1. :func:`dahl_gym.identification.fits.fit_logs` on every development log of both days
   together, in the model class chosen.
2. On each acceptance log, the torque predicted from its measured motion (inverse
   dynamics, the fit's filter) by the fitted model and by DFKI's published model
   (``model_parameters.yml``, its own friction ``b qdot + cf atan(100 qdot)``), RMS error
   per joint in % of the log's RMS torque.
3. The fitted base parameters beside DFKI's (mapped to the project's base parameters).
4. Each acceptance log fitted alone, its intervals widened by the between-log spread
   within a day and the between-day spread, both from the development logs
   (:func:`between_terms`): is each base parameter inside every other log's 95 %
   interval (pairs that hold / pairs)?

Also printed: DFKI's model on the development logs (its torque-motion alignment chosen
there, as ours); and, since DFKI's model was fitted on trajectories 00-13 (acceptance logs
included) and DFKI reports its fit's error in-sample (``sys_id.py``), ours fitted
in-sample on them too, for that comparison only.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from dahl_gym.identification import fits
from dahl_gym.identification.logfile import parse_columns, read_any_log

DATA = Path(__file__).resolve().parent / "data" / "dfki_double_pendulum"
DEVELOPMENT = ["20220815/trajectory_00", "20220815/trajectory_01", "20220815/trajectory_02"] + [
    f"20220812/20220812-{s}-PM_measured"
    for s in (
        "055032",
        "055640",
        "055903",
        "060143",
        "060245",
        "060329",
        "060440",
        "061157",
        "061705",
    )
]
ACCEPTANCE = [f"20220815/trajectory_{k}" for k in ("03", "04", "05", "11", "12", "13")]
#: The recording sessions of the development logs (one arm, two days).
SESSIONS = {
    "20220815": [s for s in DEVELOPMENT if s.startswith("20220815")],
    "20220812": [s for s in DEVELOPMENT if s.startswith("20220812")],
}
#: The model class, chosen on the development logs by leave-one-session-out (fit on one
#: recording day, predict the other day's logs; ``benchmarks.identification_real_sessions``,
#: a grid of 2520 settings): the low-pass cutoff (Hz), one torque-motion delay for every
#: log (s; the torque logged 8 ms ahead of the motion it causes), the elbow rotor column
#: off, every log the same weight, a constant torque bias per joint (the one calibration
#: term tried at the grid's best that scored better); the Coulomb column is
#: :func:`fits.log_rows`' Dahl bristle, no Stribeck term.
CUTOFF = 5.0
DELAY = -0.008
ROTOR = False
WEIGHT_LOGS = True
BIAS = True
BASE = fits.RIGID_NAMES + ("rotor_inertia_2",)


def _find(folder: Path, stem: str) -> Path:
    for candidate in (
        folder / f"{stem}.csv.gz",
        folder / f"{stem}.csv",
        folder / stem.split("/", 1)[0] / "sys_id" / f"{stem.split('/', 1)[1]}.csv",
    ):
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(
        f"{stem}: not in {folder} (need {stem}.csv[.gz] or <date>/sys_id/<name>.csv)"
    )


def load(folder: Path, stem: str, torque: str = "meas"):
    """One DFKI record as a log (the trajectory files' tau_meas or tau_con; the 20220812
    files have one torque column)."""
    path = _find(folder, stem)
    preset = (
        "dfki-short"
        if stem.startswith("20220812")
        else ("dfki" if torque == "meas" else "dfki-con")
    )
    return read_any_log(path, stem, parse_columns(preset))


def dfki_theta(path: Path) -> tuple[np.ndarray, dict]:
    """DFKI's model (``model_parameters.yml``) as the project's base parameters (+ rotor_inertia_2)
    and its friction {b, cf} per joint. M11 = I1 + I2 + m2 l1^2 + (gr^2 + 1) Ir + 2 m2 l1 r2 c2,
    M12 = I2 - gr Ir + m2 l1 r2 c2, M22 = I2 + gr^2 Ir (their UnderactuatedLecture form)."""
    from dahl_gym.yamlio import load_yaml

    p = load_yaml(Path(path))  # the one loader (a missing or bad file: YamlError naming it)
    gr, ir = p["gr"], p["Ir"]
    theta = np.array([
        p["I1"] + p["I2"] + p["m2"] * p["l1"] ** 2 + (gr * gr + 1.0) * ir,
        p["I2"] - gr * ir,
        p["m2"] * p["l1"] * p["r2"],
        p["m1"] * p["r1"] + p["m2"] * p["l1"],
        p["m2"] * p["r2"],
        gr * gr * ir + gr * ir,
    ])  # fmt: skip
    return theta, {"b": (p["b1"], p["b2"]), "cf": (p["cf1"], p["cf2"])}


def dfki_prediction(
    theta: np.ndarray, friction: dict, log, cutoff: float = CUTOFF, delay: float = 0.0
):
    """(predicted, measured) torque (M, 2) of DFKI's model on ``log``: the rigid body on the
    rows of :func:`fits.log_rows` (``delay`` as there), its friction ``b qdot + cf atan(100
    qdot)`` on the same filtered velocity, through the same filter."""
    from scipy import signal

    X, y = fits.log_rows(log.t, log.q, log.tau, cutoff, delay=delay)
    dt = float(log.t[1] - log.t[0])
    _, qdot, _, _ = fits.filtered_motion(log.q, log.tau, dt, cutoff)
    b, a = signal.butter(4, cutoff, fs=1.0 / dt)
    f = np.asarray(friction["b"]) * qdot + np.asarray(friction["cf"]) * np.arctan(100.0 * qdot)
    f = signal.filtfilt(b, a, f, axis=0)
    step = max(1, int(round(1.0 / (fits.LOG_RATE * dt))))
    keep = slice(int(0.5 / dt), len(log.t) - int(0.5 / dt), step)
    return X[:, :, : len(BASE)] @ theta + f[keep], y


def _relative(pred, meas) -> np.ndarray:
    """RMS error in % of the RMS torque per joint (nan on a joint whose torque is all 0, e.g.
    the commanded torque of a pendubot's passive joint)."""
    rms = np.sqrt(np.mean(meas**2, axis=0))
    err = np.sqrt(np.mean((pred - meas) ** 2, axis=0))
    return np.where(rms > 0, 100.0 * err / np.where(rms > 0, rms, 1.0), np.nan)


def _session(stem: str) -> str:
    return stem.split("/", 1)[0]


def _wls(rows: list, weights: list | None) -> np.ndarray:
    Xs, ys = fits._stack(rows, weights)
    Xw, yw, _ = fits._weighted(Xs, ys)
    return np.linalg.lstsq(Xw.reshape(-1, Xs.shape[2]), yw.reshape(-1), rcond=None)[0]


def _over_logs(err: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(np.square(err), axis=0))


def _rms(pm) -> np.ndarray:
    return np.sqrt(np.mean((pm[0] - pm[1]) ** 2, axis=0))


def choose(dev: list, sessions: list, cutoff: float | None = None):
    """The model class on the development logs by leave-one-session-out
    (``identification_real_sessions``): the setting of :data:`CUTOFF`, :data:`DELAY`,
    :data:`ROTOR`, :data:`WEIGHT_LOGS` (the best of that module's whole grid), every
    setting one factor away from it on the grid, and the grid's best with each calibration
    term of :data:`~benchmarks.identification_real_sessions.EXTRAS` (:data:`BIAS`); the
    best kept (``cutoff``: force one). Returns (Setting, lines of the table)."""
    from dataclasses import replace

    from benchmarks import identification_real_sessions as ses

    base = ses.Setting(cutoff=cutoff or CUTOFF, delay=DELAY, rotor=ROTOR, weight_logs=WEIGHT_LOGS)
    grid = ses.around(base, fixed=("cutoff",) if cutoff else ())
    grid += [{f: (getattr(replace(base, **extra), f),) for f in grid[0]} | {k: (v,) for k, v in extra.items()}
             for extra in ses.EXTRAS]  # fmt: skip
    out = ses.study(dev, sessions, grid)
    lines = ["Model class on the development logs, leave-one-session-out (fit one day, predict the other day's logs; "
             "RMS over logs, then over the two days, Nm, joint 1 / joint 2; each factor varied from the chosen "
             "setting, the full grid: python -m benchmarks.identification_real_sessions):", ""]  # fmt: skip
    lines += [f"* {o[1].label()}: {o[2][0]:.4f} / {o[2][1]:.4f} (sum {o[0]:.4f})" for o in out]
    lines += ["", f"-> {out[0][1].label()}", ""]
    return out[0][1], lines


def _fit(parts, s, **kw):
    """:func:`fits.fit_logs` of the model class ``s`` (its Dahl Coulomb column; a Stribeck
    term, another Coulomb shape or encoder offsets are the study's only)."""
    if s.coulomb != "dahl" or s.stribeck is not None or s.offset:
        raise NotImplementedError(f"fit_logs has no such model class: {s.label()}")
    return fits.fit_logs(parts, cutoff=s.cutoff, delay=s.delay, rotor=s.rotor,
                         weight_logs=s.weight_logs, bias=s.bias, **kw)  # fmt: skip


def between_terms(
    dev: list, sessions: list, s, bootstrap: int, names: list | None = None
) -> tuple[np.ndarray, np.ndarray, list]:
    """The two variance components a single-log fit cannot see, from the development logs
    at the model class ``s``: the between-log standard deviation within a day (the
    DerSimonian-Laird estimate :func:`fits.between_log_se` of each day's logs fitted
    alone, its variance averaged over the days) and the between-day one
    (:func:`fits.between_session_se` of each day's logs fitted together). ``dev``: logs
    (``.t``, ``.q``, ``.tau``), ``sessions`` their day, ``names`` (default the
    development logs' file names) for the refused. Returns (within (6,), between days (6,),
    logs refused as not physical)."""
    names = names or [x.split("/")[1] for x in DEVELOPMENT]
    within, refused, per_day = [], [], []
    for name in dict.fromkeys(sessions):
        idx = [i for i, g in enumerate(sessions) if g == name]
        single = []
        for i in idx:
            try:
                single.append(_fit([(dev[i].t, dev[i].q, dev[i].tau)], s, bootstrap=bootstrap,
                                   check_excitation=False))  # fmt: skip
            except fits.IdentificationError:
                refused.append(names[i])
        within.append(fits.between_log_se(single) ** 2)
        per_day.append(_fit([(dev[i].t, dev[i].q, dev[i].tau) for i in idx], s, bootstrap=bootstrap,
                            check_excitation=False))  # fmt: skip
    return np.sqrt(np.mean(within, axis=0)), fits.between_session_se(per_day), refused


def real(
    data: Path = DATA,
    torque: str = "meas",
    cutoff: float | None = None,
    bootstrap: int = fits.LOG_BOOTSTRAP,
) -> str:
    dev = [load(data, s, torque) for s in DEVELOPMENT]
    acc = [load(data, s, torque) for s in ACCEPTANCE]
    sessions = [_session(s) for s in DEVELOPMENT]
    s, lines = choose(dev, sessions, cutoff)
    cutoff, delay = s.cutoff, s.delay
    # the model is for logs it was not fitted on, possibly of another day (the scheme that
    # chose it): fitted on every development log of both days
    fit = _fit([(lg.t, lg.q, lg.tau) for lg in dev], s, names=[x.split("/")[1] for x in DEVELOPMENT],
               bootstrap=bootstrap)  # fmt: skip
    theta_d, fric_d = dfki_theta(_find_yaml(data))
    lines += [f"Fit: the {len(dev)} development logs (both days) together, tau_{torque}, {s.label()}, "
              f"{sum(fit.extra['rows'])} rows at {fits.LOG_RATE:g} Hz", ""]  # fmt: skip
    lines += [
        "| parameter | fitted (dev logs) | 95 % interval | DFKI model_2.0 | fitted / DFKI |",
        "|---|---:|---|---:|---:|",
    ]
    for i, name in enumerate(BASE):
        v, se = fit.value[i], fit.se[i]
        interval = f"[{v - 1.96 * se:.4g}, {v + 1.96 * se:.4g}]" if se > 0 else "not fitted"
        lines.append(f"| {name} | {v:.4g} | {interval} | {theta_d[i]:.4g} | {v / theta_d[i]:.3f} |")
    for j in range(2):
        names = [f"joint{j + 1}.{k}" for k in fits.FRICTION_NAMES]
        vals = ", ".join(
            f"{n.split('.')[1]} {fit[n]:.3g} ± {1.96 * fit.se[fit.names.index(n)]:.2g}"
            for n in names
        )
        lines.append(f"| friction joint {j + 1} | {vals} | | b {fric_d['b'][j]:g}, cf {fric_d['cf'][j]:g} (x pi/2 = "
                     f"{fric_d['cf'][j] * math.pi / 2:.3g} Nm level) | |")  # fmt: skip
    # DFKI's model as fitted (torque and motion aligned as logged) and at our delay: the
    # stronger of the two on the development logs is its row (the strongest baseline)
    dfki_dev = {d: _over_logs(np.array([_rms(dfki_prediction(theta_d, fric_d, lg, cutoff, d)) for lg in dev]))
                for d in (0.0, delay)}  # fmt: skip
    d_dfki = min(dfki_dev, key=lambda d: dfki_dev[d].sum())
    lines += ["", f"DFKI's model on the development logs (RMS over logs, Nm): as logged {dfki_dev[0.0][0]:.4f} / {dfki_dev[0.0][1]:.4f}, "
              f"torque at {1e3 * delay:g} ms {dfki_dev[delay][0]:.4f} / {dfki_dev[delay][1]:.4f} -> its rows below at "
              f"{1e3 * d_dfki:g} ms", ""]  # fmt: skip
    lines += ["Torque prediction on the acceptance logs (not fitted), RMS error in % of the log's RMS torque:", "",
              "| log | joint 1: fitted | joint 1: DFKI | joint 2: fitted | joint 2: DFKI | RMS torque (Nm) |", "|---|---:|---:|---:|---:|---|"]  # fmt: skip
    ours_all, theirs_all = [], []
    for stem, lg in zip(ACCEPTANCE, acc):
        pred, meas = fits.predict_logs(fit.value, lg.t, lg.q, lg.tau, cutoff, delay=delay)
        pred_d, meas_d = dfki_prediction(theta_d, fric_d, lg, cutoff, d_dfki)
        ours, theirs = _relative(pred, meas), _relative(pred_d, meas_d)
        ours_all.append(_rms((pred, meas)))
        theirs_all.append(_rms((pred_d, meas_d)))
        rms = np.sqrt(np.mean(meas**2, axis=0))
        lines.append(
            f"| {stem.split('/')[1]} | {ours[0]:.1f} | {theirs[0]:.1f} | {ours[1]:.1f} | {theirs[1]:.1f} | {rms[0]:.3f}, {rms[1]:.3f} |"
        )
    o, t = _over_logs(np.array(ours_all)), _over_logs(np.array(theirs_all))
    lines += [
        f"| all (RMS over logs, Nm) | {o[0]:.4f} | {t[0]:.4f} | {o[1]:.4f} | {t[1]:.4f} | |",
        "",
    ]
    for d in sorted({0.0, delay} - {d_dfki}):  # the other alignment, only reported
        other = _over_logs(
            np.array([_rms(dfki_prediction(theta_d, fric_d, lg, cutoff, d)) for lg in acc])
        )
        lines += [f"DFKI's model on the acceptance logs with the torque at {1e3 * d:g} ms instead (RMS over logs, Nm): "
                  f"{other[0]:.4f} / {other[1]:.4f}", ""]  # fmt: skip
    # like for like with DFKI's model, which had the acceptance logs in its fit (and DFKI
    # reports its fit's error in-sample, sys_id.py): ours fitted on them too (in-sample;
    # for this comparison only, no choice is made on it)
    both = _fit([(lg.t, lg.q, lg.tau) for lg in dev + acc], s, bootstrap=20, check_excitation=False)
    inside = _over_logs(np.array([_rms(fits.predict_logs(both.value, lg.t, lg.q, lg.tau, cutoff, delay=delay))
                                  for lg in acc]))  # fmt: skip
    lines += [f"In-sample, as DFKI's model is: fitted on the development and the acceptance logs together, the acceptance "
              f"logs' error (RMS over logs, Nm): joint 1 {inside[0]:.4f}, joint 2 {inside[1]:.4f} (DFKI's: {t[0]:.4f}, {t[1]:.4f})", ""]  # fmt: skip
    # the variance components single-log fits cannot see, from the development logs
    within, days, dev_refused = between_terms(dev, sessions, s, max(200, bootstrap // 2))
    total = np.sqrt(within**2 + days**2)
    lines += [f"Between-log standard deviation within a day, from the development logs fitted alone ({', '.join(dev_refused) or 'none'} "
              "refused as not physical): " + ", ".join(f"{n} {b:.3g}" for n, b in zip(BASE, within)),
              "Between-day standard deviation (the two days' development logs each fitted together): "
              + ", ".join(f"{n} {b:.3g}" for n, b in zip(BASE, days)), ""]  # fmt: skip
    # each acceptance log alone: do the intervals hold across logs?
    single, refused = [], []
    for stem, lg in zip(ACCEPTANCE, acc):
        try:
            single.append(_fit([(lg.t, lg.q, lg.tau)], s, names=[stem.split("/")[1]], bootstrap=max(200, bootstrap // 2),
                               between_se=total))  # fmt: skip
        except fits.IdentificationError as exc:  # a non-physical fit is refused, not written
            single.append(None)
            refused.append(f"* {stem.split('/')[1]} alone is refused: {exc}")
    lines += ["Each acceptance log fitted alone (value, 95 % interval half-width with both terms), and the pairs (i, j) "
              "where log i's value lies inside log j's interval: with both terms, with the within-day term only, with "
              "the bootstrap alone:", "",
              "| parameter | " + " | ".join(x.split("_")[1] for x in ACCEPTANCE) + " | pairs inside | within-day term only | bootstrap alone |",
              "|---|" + "---:|" * (len(ACCEPTANCE) + 3)]  # fmt: skip
    warnings = []
    kept = [f for f in single if f is not None]
    rows_base = [i for i, name in enumerate(BASE) if s.rotor or name != "rotor_inertia_2"]
    for i in rows_base:
        vals = np.array([f.value[i] for f in kept])
        boot = np.array([math.sqrt(max(0.0, f.se[i] ** 2 - total[i] ** 2)) for f in kept])
        counts = []
        for extra in (total[i], within[i], 0.0):
            half = 1.96 * np.sqrt(boot**2 + extra**2)
            counts.append(sum(abs(vals[a] - vals[b]) <= half[b] for a in range(len(vals))
                              for b in range(len(vals)) if a != b))  # fmt: skip
        n_pairs = len(vals) * (len(vals) - 1)
        cells = [
            f"{f.value[i]:.4g} ± {1.96 * f.se[i]:.2g}" if f is not None else "refused"
            for f in single
        ]
        lines.append(f"| {BASE[i]} | " + " | ".join(cells) + " | "
                     + " | ".join(f"{c} / {n_pairs}" for c in counts) + " |")  # fmt: skip
    for f in kept:
        warnings += f.extra["warnings"]
    lines += [""] + refused
    lines += ["", f"Excitation warnings on the acceptance logs alone ({len(warnings)}):"] + [
        f"* {w}" for w in warnings
    ]
    return "\n".join(lines)


def _find_yaml(folder: Path) -> Path:
    for candidate in (folder / "model_parameters.yml", DATA / "model_parameters.yml"):
        if candidate.is_file():
            return candidate
    raise FileNotFoundError("model_parameters.yml (DFKI design_A.0 model_2.0)")
