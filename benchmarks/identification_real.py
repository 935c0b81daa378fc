"""``python -m benchmarks.identification real``: identification on a real arm's logs.

The DFKI double_pendulum design A.0 records (``benchmarks/data/dfki_double_pendulum/``,
an excerpt with its BSD-3 licence; ``--data`` takes a folder of the same files, e.g. a
checkout's ``data/experiment_records/design_A.0``): a double pendulum on two AK80-6
motors with 6:1 gears. Development logs (every choice was made on them: the torque
column, the filter cutoff): trajectories 00, 01, 02 and the 20220812 records. Acceptance
logs (only reported): trajectories 03, 04, 05, 11, 12, 13.

1. :func:`dahl_gym.identification.fits.fit_logs` on all development logs together.
2. On each acceptance log, the torque predicted from its measured motion (inverse
   dynamics, the fit's filter) by the fitted model and by DFKI's published model
   (``model_parameters.yml``, its own friction ``b qdot + cf atan(100 qdot)``), RMS error
   per joint in % of the log's RMS torque.
3. The fitted base parameters beside DFKI's (mapped to the project's base parameters).
4. Each acceptance log fitted alone: is each base parameter inside every other log's 95 %
   interval (pairs that hold / pairs)?

Also printed: the development logs each predicted by the fit of the others, beside DFKI's
model on them; and, since DFKI's model was fitted on trajectories 00-13 (acceptance logs
included), ours fitted in-sample on all logs, for that comparison only.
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
#: The low-pass cutoff, Hz, chosen on the development logs by leave-one-log-out torque
#: prediction (RMS error in Nm, summed over the joints; 3, 5, 6, 8, 10, 12 Hz tried;
#: docs/results/identification.md).
CUTOFF = 6.0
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
    return 100.0 * np.sqrt(np.mean((pred - meas) ** 2, axis=0)) / np.sqrt(np.mean(meas**2, axis=0))


def real(
    data: Path = DATA,
    torque: str = "meas",
    cutoff: float = CUTOFF,
    bootstrap: int = fits.LOG_BOOTSTRAP,
) -> str:
    dev = [load(data, s, torque) for s in DEVELOPMENT]
    acc = [load(data, s, torque) for s in ACCEPTANCE]
    fit = fits.fit_logs([(lg.t, lg.q, lg.tau) for lg in dev], cutoff=cutoff, names=[s.split("/")[1] for s in DEVELOPMENT],
                        bootstrap=bootstrap)  # fmt: skip
    theta_d, fric_d = dfki_theta(_find_yaml(data))
    lines = [f"Fit: {len(dev)} development logs together, tau_{torque}, {cutoff:g} Hz, {fit.extra['rows']} rows at "
             f"{fits.LOG_RATE:g} Hz; rotor column {'kept' if fit.extra['rotor_column'] else 'dropped (not resolved)'}", ""]  # fmt: skip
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
        pred, meas = fits.predict_logs(fit.value, lg.t, lg.q, lg.tau, cutoff)
        pred_d, _ = dfki_prediction(theta_d, fric_d, lg, cutoff)
        ours, theirs = _relative(pred, meas), _relative(pred_d, meas)
        ours_all.append(np.sqrt(np.mean((pred - meas) ** 2, axis=0)))
        theirs_all.append(np.sqrt(np.mean((pred_d - meas) ** 2, axis=0)))
        rms = np.sqrt(np.mean(meas**2, axis=0))
        lines.append(
            f"| {stem.split('/')[1]} | {ours[0]:.1f} | {theirs[0]:.1f} | {ours[1]:.1f} | {theirs[1]:.1f} | {rms[0]:.3f}, {rms[1]:.3f} |"
        )
    o, t = (
        np.sqrt(np.mean(np.square(ours_all), axis=0)),
        np.sqrt(np.mean(np.square(theirs_all), axis=0)),
    )
    lines += [
        f"| all (RMS over logs, Nm) | {o[0]:.4f} | {t[0]:.4f} | {o[1]:.4f} | {t[1]:.4f} | |",
        "",
    ]
    # the development logs: each predicted by the fit of the others, beside DFKI's model
    loo, dfki_dev = [], []
    for i, lg in enumerate(dev):
        others = [(d.t, d.q, d.tau) for k, d in enumerate(dev) if k != i]
        f = fits.fit_logs(
            others,
            cutoff=cutoff,
            bootstrap=20,
            rotor=fit.extra["rotor_column"],
            check_excitation=False,
        )
        pred, meas = fits.predict_logs(f.value, lg.t, lg.q, lg.tau, cutoff)
        loo.append(np.sqrt(np.mean((pred - meas) ** 2, axis=0)))
        pred_d, _ = dfki_prediction(theta_d, fric_d, lg, cutoff)
        dfki_dev.append(np.sqrt(np.mean((pred_d - meas) ** 2, axis=0)))
    a, b = np.sqrt(np.mean(np.square(loo), axis=0)), np.sqrt(np.mean(np.square(dfki_dev), axis=0))
    lines += [f"Development logs, each predicted by the fit of the other {len(dev) - 1} (RMS over logs, Nm): joint 1 {a[0]:.4f}, "
              f"joint 2 {a[1]:.4f}; DFKI's model on the same logs: {b[0]:.4f}, {b[1]:.4f}", ""]  # fmt: skip
    # like for like with DFKI's model, which had the acceptance logs in its fit: ours fitted on
    # them too (in-sample; for this comparison only, no choice is made on it)
    both = fits.fit_logs([(lg.t, lg.q, lg.tau) for lg in dev + acc], cutoff=cutoff, bootstrap=20,
                         rotor=fit.extra["rotor_column"], check_excitation=False)  # fmt: skip
    inside = np.sqrt(np.mean([np.mean((lambda pm: (pm[0] - pm[1]) ** 2)(fits.predict_logs(both.value, lg.t, lg.q, lg.tau, cutoff)), axis=0)
                              for lg in acc], axis=0))  # fmt: skip
    lines += [f"In-sample, as DFKI's model is: fitted on the development and acceptance logs together, the acceptance logs' "
              f"error (RMS over logs, Nm): joint 1 {inside[0]:.4f}, joint 2 {inside[1]:.4f} (DFKI's: {t[0]:.4f}, {t[1]:.4f})", ""]  # fmt: skip
    # each acceptance log alone: do the intervals hold across logs?
    single, refused = [], []
    for stem, lg in zip(ACCEPTANCE, acc):
        try:
            single.append(fits.fit_logs([(lg.t, lg.q, lg.tau)], cutoff=cutoff, names=[stem.split("/")[1]],
                                        bootstrap=max(200, bootstrap // 2)))  # fmt: skip
        except fits.IdentificationError as exc:  # a non-physical fit is refused, not written
            single.append(None)
            refused.append(f"* {stem.split('/')[1]} alone is refused: {exc}")
    lines += ["Each acceptance log fitted alone (value, 95 % interval half-width), and the pairs (i, j) where log i's value "
              "lies inside log j's interval:", "", "| parameter | " + " | ".join(s.split("_")[1] for s in ACCEPTANCE) + " | pairs inside |",
              "|---|" + "---:|" * (len(ACCEPTANCE) + 1)]  # fmt: skip
    warnings = []
    kept = [f for f in single if f is not None]
    for i, name in enumerate(BASE):
        vals = np.array([f.value[i] for f in kept])
        half = np.array([1.96 * f.se[i] for f in kept])
        inside = sum(
            abs(vals[a] - vals[b]) <= half[b]
            for a in range(len(vals))
            for b in range(len(vals))
            if a != b
        )
        total = len(vals) * (len(vals) - 1)
        cells = [
            f"{f.value[i]:.4g} ± {1.96 * f.se[i]:.2g}" if f is not None else "refused"
            for f in single
        ]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {inside} / {total} |")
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
