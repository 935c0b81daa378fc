"""``python -m benchmarks.identification real``: identification on a real arm's logs.

The DFKI double_pendulum design A.0 records (``benchmarks/data/dfki_double_pendulum/``,
an excerpt with its BSD-3 licence; ``--data`` takes a folder of the same files, e.g. a
checkout's ``data/experiment_records/design_A.0``): a double pendulum on two AK80-6
motors with 6:1 gears. Development logs (every choice was made on them): trajectories 00,
01, 02 (session 20220815) and the 20220812 records. Acceptance logs (only reported):
trajectories 03, 04, 05, 11, 12, 13 (session 20220815).

0. :func:`choose`, on the development logs by leave-one-log-out torque prediction: pool
   both sessions or fit a log's own session only; the torque-motion delay per session;
   equal log weights or row weights (the model-class grid: ``identification_real_study``).
1. :func:`dahl_gym.identification.fits.fit_logs` on the development logs chosen, together.
2. On each acceptance log, the torque predicted from its measured motion (inverse
   dynamics, the fit's filter) by the fitted model and by DFKI's published model
   (``model_parameters.yml``, its own friction ``b qdot + cf atan(100 qdot)``), RMS error
   per joint in % of the log's RMS torque.
3. The fitted base parameters beside DFKI's (mapped to the project's base parameters).
4. Each acceptance log fitted alone, its intervals widened by the between-log spread of
   the development logs fitted alone (:func:`fits.between_log_se`): is each base
   parameter inside every other log's 95 % interval (pairs that hold / pairs)?

Also printed: the development logs each predicted by the fit of the others, beside DFKI's
model on them; and, since DFKI's model was fitted on trajectories 00-13 (acceptance logs
included), ours fitted in-sample on them too, for that comparison only.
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
#: The low-pass cutoff, Hz, chosen on the development logs by leave-one-log-out torque
#: prediction (RMS error in Nm, summed over the joints; 3-12 Hz tried, and the torque
#: through a different cutoff than the motion: docs/results/identification.md).
CUTOFF = 6.0
#: Torque-motion delays tried (s), per session, by its leave-one-log-out prediction.
DELAYS = (0.0, -0.004, -0.008, -0.012)
#: Every log the same weight in a joint fit (chosen on the development logs: the
#: leave-one-log-out prediction with and without; printed by :func:`real`).
WEIGHT_LOGS = True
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


def dfki_prediction(theta: np.ndarray, friction: dict, log, cutoff: float = CUTOFF):
    """(predicted, measured) torque (M, 2) of DFKI's model on ``log``: the rigid body on the
    rows of :func:`fits.log_rows`, its friction on the same filtered velocity, through the
    same filter."""
    from scipy import signal

    X, y = fits.log_rows(log.t, log.q, log.tau, cutoff)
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


def loo_by_log(rows: list, groups: list, weight_logs: bool) -> np.ndarray:
    """(n, 2) Nm: each log's RMS torque error predicted by the weighted LS fit of the other
    logs of its group (``groups[i]``, e.g. its session; one group = pooled)."""
    out = []
    for i in range(len(rows)):
        keep = [k for k in range(len(rows)) if k != i and groups[k] == groups[i]]
        sub = [rows[k] for k in keep]
        theta = _wls(sub, fits.log_weights(sub) if weight_logs else None)
        out.append(np.sqrt(np.mean((rows[i][1] - rows[i][0] @ theta) ** 2, axis=0)))
    return np.array(out)


def _over_logs(err: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(np.square(err), axis=0))


def choose(dev: list, cutoff: float = CUTOFF) -> tuple[bool, dict, list[str]]:
    """The choices made on the development logs, each by leave-one-log-out torque prediction
    (RMS over logs per joint, summed over the joints): which logs a fit pools (every
    development log, or those of the predicted log's session), the torque-motion delay
    (of each session, or one for all when pooled), and equal log weights or row weights.
    Returns (pooled, {session: delay}, lines of the table)."""
    sessions = [_session(s) for s in DEVELOPMENT]
    rows0 = [fits.log_rows(lg.t, lg.q, lg.tau, cutoff) for lg in dev]
    pooled = _over_logs(loo_by_log(rows0, [0] * len(dev), False))
    within = _over_logs(loo_by_log(rows0, sessions, False))
    pool = bool(pooled.sum() <= within.sum())
    lines = ["Choices on the development logs (each log predicted by the fit of others; RMS over logs, Nm, joint 1 / joint 2):", "",
             f"* pool both sessions: {pooled[0]:.4f} / {pooled[1]:.4f}; the predicted log's session only: {within[0]:.4f} / "
             f"{within[1]:.4f} -> {'pooled' if pool else 'session only'}"]  # fmt: skip
    groups = {"all": list(SESSIONS)} if pool else {name: [name] for name in SESSIONS}
    delays, errs = {}, {}
    for group, members in groups.items():
        idx = [i for i, s in enumerate(sessions) if s in members]
        scores = {}
        for d in DELAYS:
            rows = [fits.log_rows(dev[i].t, dev[i].q, dev[i].tau, cutoff, delay=d) for i in idx]
            for w in (False, True):
                errs[(group, d, w)] = loo_by_log(rows, [0] * len(rows), w)
            scores[d] = _over_logs(errs[(group, d, WEIGHT_LOGS)])
        best = min(DELAYS, key=lambda d: scores[d].sum())
        delays.update({name: best for name in members})
        lines.append(f"* delay, {group} ({len(idx)} logs): " + ", ".join(f"{1e3 * d:g} ms {v[0]:.4f} / {v[1]:.4f}"
                     for d, v in scores.items()) + f" -> {1e3 * best:g} ms")  # fmt: skip
    for w in (False, True):
        both = _over_logs(np.concatenate([errs[(g, delays[m[0]], w)] for g, m in groups.items()]))
        lines.append(f"* {'equal log weights' if w else 'row weights'} (at the delay chosen): "
                     f"{both[0]:.4f} / {both[1]:.4f}")  # fmt: skip
    return pool, delays, lines + [""]


def _rotor_reason(extra: dict) -> str:
    choice = (extra.get("rotor_choice") or {}).get("leave_one_log_out_rms_nm")
    if extra.get("rotor_dropped"):
        return extra["rotor_dropped"]
    if choice:
        return f"the left-out logs' prediction is better without it ({choice['without']:.4f} against {choice['with']:.4f} Nm)"
    return "not resolved"


def real(
    data: Path = DATA,
    torque: str = "meas",
    cutoff: float = CUTOFF,
    bootstrap: int = fits.LOG_BOOTSTRAP,
) -> str:
    dev = [load(data, s, torque) for s in DEVELOPMENT]
    acc = [load(data, s, torque) for s in ACCEPTANCE]
    pool, delays, lines = choose(dev, cutoff)
    # the acceptance logs are of the 20220815 session: fitted on its development logs (or on
    # every development log when the choice above pools them)
    target = _session(ACCEPTANCE[0])
    assert all(_session(s) == target for s in ACCEPTANCE)
    delay = delays[target]
    fitted = DEVELOPMENT if pool else SESSIONS[target]
    own = [dev[DEVELOPMENT.index(s)] for s in fitted]
    opts = {"cutoff": cutoff, "delay": delay, "weight_logs": WEIGHT_LOGS}
    fit = fits.fit_logs([(lg.t, lg.q, lg.tau) for lg in own], names=[s.split("/")[1] for s in fitted],
                        bootstrap=bootstrap, **opts)  # fmt: skip
    theta_d, fric_d = dfki_theta(_find_yaml(data))
    lines += [f"Fit: {len(own)} development logs ({'both sessions' if pool else 'the ' + target + ' session'}) together, tau_{torque}, {cutoff:g} Hz, delay "
              f"{1e3 * delay:g} ms, {fit.extra['rows']} rows at {fits.LOG_RATE:g} Hz; rotor column "
              f"{'kept' if fit.extra['rotor_column'] else 'dropped: ' + _rotor_reason(fit.extra)}", ""]  # fmt: skip
    lines += [
        "| parameter | fitted (dev logs) | 95 % interval | DFKI model_2.0 | fitted / DFKI |",
        "|---|---:|---|---:|---:|",
    ]
    for i, name in enumerate(BASE):
        v, se = fit.value[i], fit.se[i]
        lines.append(
            f"| {name} | {v:.4g} | [{v - 1.96 * se:.4g}, {v + 1.96 * se:.4g}] | {theta_d[i]:.4g} | {v / theta_d[i]:.3f} |"
        )
    for j in range(2):
        names = [f"joint{j + 1}.{k}" for k in fits.FRICTION_NAMES]
        vals = ", ".join(
            f"{n.split('.')[1]} {fit[n]:.3g} ± {1.96 * fit.se[fit.names.index(n)]:.2g}"
            for n in names
        )
        lines.append(f"| friction joint {j + 1} | {vals} | | b {fric_d['b'][j]:g}, cf {fric_d['cf'][j]:g} (x pi/2 = "
                     f"{fric_d['cf'][j] * math.pi / 2:.3g} Nm level) | |")  # fmt: skip
    lines += ["", "Torque prediction on the acceptance logs (not fitted), RMS error in % of the log's RMS torque:", "",
              "| log | joint 1: fitted | joint 1: DFKI | joint 2: fitted | joint 2: DFKI | RMS torque (Nm) |", "|---|---:|---:|---:|---:|---|"]  # fmt: skip
    ours_all, theirs_all = [], []
    for stem, lg in zip(ACCEPTANCE, acc):
        pred, meas = fits.predict_logs(fit.value, lg.t, lg.q, lg.tau, cutoff, delay=delay)
        pred_d, meas_d = dfki_prediction(theta_d, fric_d, lg, cutoff)
        ours, theirs = _relative(pred, meas), _relative(pred_d, meas_d)
        ours_all.append(np.sqrt(np.mean((pred - meas) ** 2, axis=0)))
        theirs_all.append(np.sqrt(np.mean((pred_d - meas_d) ** 2, axis=0)))
        rms = np.sqrt(np.mean(meas**2, axis=0))
        lines.append(
            f"| {stem.split('/')[1]} | {ours[0]:.1f} | {theirs[0]:.1f} | {ours[1]:.1f} | {theirs[1]:.1f} | {rms[0]:.3f}, {rms[1]:.3f} |"
        )
    o, t = _over_logs(np.array(ours_all)), _over_logs(np.array(theirs_all))
    lines += [
        f"| all (RMS over logs, Nm) | {o[0]:.4f} | {t[0]:.4f} | {o[1]:.4f} | {t[1]:.4f} | |",
        "",
    ]
    # the development logs: each predicted by the fit of the other logs of its session
    loo, dfki_dev = [], []
    for i, (stem, lg) in enumerate(zip(DEVELOPMENT, dev)):
        mates = [
            k
            for k, s in enumerate(DEVELOPMENT)
            if k != i and (pool or _session(s) == _session(stem))
        ]
        d = delays[_session(stem)]
        f = fits.fit_logs([(dev[k].t, dev[k].q, dev[k].tau) for k in mates], cutoff=cutoff, bootstrap=20, delay=d,
                          weight_logs=WEIGHT_LOGS, check_excitation=False)  # fmt: skip
        pred, meas = fits.predict_logs(f.value, lg.t, lg.q, lg.tau, cutoff, delay=d)
        loo.append(np.sqrt(np.mean((pred - meas) ** 2, axis=0)))
        pred_d, meas_d = dfki_prediction(theta_d, fric_d, lg, cutoff)
        dfki_dev.append(np.sqrt(np.mean((pred_d - meas_d) ** 2, axis=0)))
    for name in SESSIONS:
        k = [i for i, s in enumerate(DEVELOPMENT) if _session(s) == name]
        a, b = _over_logs(np.array(loo)[k]), _over_logs(np.array(dfki_dev)[k])
        lines.append(f"Development logs of {name}, each predicted by the fit of the other {len(DEVELOPMENT) - 1 if pool else len(k) - 1} (RMS over logs, Nm): "
                     f"joint 1 {a[0]:.4f}, joint 2 {a[1]:.4f}; DFKI's model on the same logs: {b[0]:.4f}, {b[1]:.4f}")  # fmt: skip
    lines.append("")
    # like for like with DFKI's model, which had the acceptance logs in its fit: ours fitted on
    # them too (in-sample; for this comparison only, no choice is made on it)
    both = fits.fit_logs([(lg.t, lg.q, lg.tau) for lg in own + acc], bootstrap=20, rotor=fit.extra["rotor_column"],
                         check_excitation=False, **opts)  # fmt: skip
    inside = _over_logs(np.array([np.sqrt(np.mean((lambda pm: (pm[0] - pm[1]) ** 2)(
        fits.predict_logs(both.value, lg.t, lg.q, lg.tau, cutoff, delay=delay)), axis=0)) for lg in acc]))  # fmt: skip
    lines += [f"In-sample, as DFKI's model is: fitted on the same development logs and the acceptance logs together, the acceptance "
              f"logs' error (RMS over logs, Nm): joint 1 {inside[0]:.4f}, joint 2 {inside[1]:.4f} (DFKI's: {t[0]:.4f}, {t[1]:.4f})", ""]  # fmt: skip
    # the between-log spread of single-log fits, on the development logs (each at its session's delay)
    dev_single, dev_refused = [], []
    for stem, lg in zip(DEVELOPMENT, dev):
        try:
            dev_single.append(fits.fit_logs([(lg.t, lg.q, lg.tau)], cutoff=cutoff, bootstrap=max(200, bootstrap // 2),
                                            rotor=True, check_excitation=False, delay=delays[_session(stem)]))  # fmt: skip
        except fits.IdentificationError:
            dev_refused.append(stem.split("/")[1])
    between = fits.between_log_se(dev_single)
    lines += [f"Between-log standard deviation of single-log fits, from the {len(dev_single)} development logs fitted alone "
              f"(rotor column kept; {', '.join(dev_refused) or 'none'} refused as not physical): "
              + ", ".join(f"{n} {b:.3g}" for n, b in zip(BASE, between)), ""]  # fmt: skip
    # each acceptance log alone: do the intervals hold across logs?
    single, refused = [], []
    for stem, lg in zip(ACCEPTANCE, acc):
        try:
            single.append(fits.fit_logs([(lg.t, lg.q, lg.tau)], names=[stem.split("/")[1]],
                                        bootstrap=max(200, bootstrap // 2), rotor=True, between_se=between, **opts))  # fmt: skip
        except fits.IdentificationError as exc:  # a non-physical fit is refused, not written
            single.append(None)
            refused.append(f"* {stem.split('/')[1]} alone is refused: {exc}")
    lines += ["Each acceptance log fitted alone (value, 95 % interval half-width with the between-log term), and the pairs "
              "(i, j) where log i's value lies inside log j's interval, with the term and with the bootstrap alone:", "",
              "| parameter | " + " | ".join(s.split("_")[1] for s in ACCEPTANCE) + " | pairs inside | bootstrap alone |",
              "|---|" + "---:|" * (len(ACCEPTANCE) + 2)]  # fmt: skip
    warnings = []
    kept = [f for f in single if f is not None]
    for i, name in enumerate(BASE):
        vals = np.array([f.value[i] for f in kept])
        counts = []
        for half in (np.array([1.96 * f.se[i] for f in kept]),
                     np.array([1.96 * math.sqrt(max(0.0, f.se[i] ** 2 - between[i] ** 2)) for f in kept])):  # fmt: skip
            counts.append(sum(abs(vals[a] - vals[b]) <= half[b] for a in range(len(vals))
                              for b in range(len(vals)) if a != b))  # fmt: skip
        total = len(vals) * (len(vals) - 1)
        cells = [
            f"{f.value[i]:.4g} ± {1.96 * f.se[i]:.2g}" if f is not None else "refused"
            for f in single
        ]
        lines.append(
            f"| {name} | "
            + " | ".join(cells)
            + f" | {counts[0]} / {total} | {counts[1]} / {total} |"
        )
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
