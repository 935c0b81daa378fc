"""The whole identification: run the experiments (or read logs), fit, validate, write.

:func:`identify` is what ``dahl-gym identify`` calls. The output folder is staged in a
temporary folder beside it and renamed into place only when everything succeeded, so an
error never leaves a half-written ``my_arm/``::

    my_arm/model.yaml            the model file (docs/identification.md)
    my_arm/report.md             the fits, the validation errors, the settings
    my_arm/data/*.csv            the raw experiment logs (t, tau1, tau2, q1, q2, dq1, dq2[, joint, validation])
    my_arm/figures/*.png         friction curves, presliding loops, validation torque
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..params import ArmParams, DahlParams
from . import fits
from .experiments import (
    EXPERIMENTS,
    FRICTION_SPEEDS,
    ExperimentLimits,
    Log,
    friction_plan,
    lost_speeds,
    presliding_plan,
    read_log,
    replacement_speeds,
    rigid_body_plan,
    run_plan,
)
from .fits import IdentificationError
from .model_file import ARM_UNITS, FRICTION_UNITS, Estimate, IdentifiedModel

#: The rigid-body fallback: when the identified rigid body predicts the held-out validation
#: torque worse than the nominal one (with the same identified friction) on both joints
#: (relative RMS error), the model keeps the nominal rigid body. Both: the elbow's error
#: is mostly its friction model's, and alone it is no verdict on the rigid body (it
#: overruled a good fit of a payload-carrying development draw, randomized@103).
RIGID_FALLBACK = True
#: A joint whose validation torque is more than this share friction (RMS) gets the
#: report's note that its open-loop replay is ill-conditioned (issue 34: lab's elbow).
FRICTION_DOMINATED = 0.8
DATA_FILES = {
    "friction": "friction.csv",
    "presliding": "presliding.csv",
    "rigid-body": "rigid_body.csv",
}
_NOMINAL_THETA = np.array([getattr(ArmParams(), k) for k in fits.RIGID_NAMES])


def _say(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


# --- logs: joining the per-joint runs, CSV with the optional columns ---------------------
def _join(
    logs: list[Log], name: str, joints: list[int | None], validation: list[np.ndarray | None]
) -> Log:
    t0, parts = 0.0, []
    for log in logs:
        parts.append(log.t - log.t[0] + t0)
        t0 = parts[-1][-1] + (log.t[1] - log.t[0])
    joined = Log(name, np.concatenate(parts), np.concatenate([lg.tau for lg in logs]), np.concatenate([lg.q for lg in logs]),
                 np.concatenate([lg.qdot for lg in logs]) if all(lg.qdot is not None for lg in logs) else None)  # fmt: skip
    joined.extra = {}  # type: ignore[attr-defined]
    if any(j is not None for j in joints):
        joined.extra["joint"] = np.concatenate(
            [np.full(len(lg.t), (j or 0) + 1) for lg, j in zip(logs, joints)]
        )  # type: ignore[attr-defined]
    if any(v is not None for v in validation):
        joined.extra["validation"] = np.concatenate(
            [v if v is not None else np.zeros(len(lg.t)) for lg, v in zip(logs, validation)]
        )  # type: ignore[attr-defined]
    return joined


def _csv(log: Log) -> str:
    extra = getattr(log, "extra", {}) or {}
    cols = [log.t, log.tau[:, 0], log.tau[:, 1], log.q[:, 0], log.q[:, 1]]
    header = ["t", "tau1", "tau2", "q1", "q2"]
    if log.qdot is not None:
        cols += [log.qdot[:, 0], log.qdot[:, 1]]
        header += ["dq1", "dq2"]
    for key, values in extra.items():
        cols.append(values)
        header.append(key)
    rows = np.column_stack(cols)
    return (
        ",".join(header) + "\n" + "\n".join(",".join(f"{v:.12g}" for v in r) for r in rows) + "\n"
    )


def load_log(path, experiment: str) -> Log:
    """A log file for ``experiment`` with the optional ``joint`` / ``validation`` columns."""
    log = read_log(path, experiment)
    header = [h.strip() for h in Path(path).read_text().split("\n", 1)[0].split(",")]
    log.extra = {}  # type: ignore[attr-defined]
    if "joint" in header or "validation" in header:
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        for key in ("joint", "validation"):
            if key in header:
                log.extra[key] = data[:, header.index(key)]  # type: ignore[attr-defined]
    return log


# --- the fits ----------------------------------------------------------------------------
@dataclass
class Fits:
    """Every fit's result; ``None`` where the experiment was not available."""

    rigid: fits.Fit | None = None
    friction: list = field(default_factory=lambda: [None, None])
    plateaus: list = field(default_factory=list)
    presliding: list = field(default_factory=lambda: [None, None])
    ripple: list = field(default_factory=lambda: [None, None])
    seconds: float = 0.0


def _friction_dicts(result: Fits) -> list[dict]:
    """Per joint the friction numbers the other fits use (identified, else the paper's)."""
    nominal = DahlParams()
    out = []
    for j in range(2):
        d = {"sigma0": nominal.sigma0[j], "coulomb_positive": nominal.coulomb[j], "coulomb_negative": nominal.coulomb[j],
             "viscous": nominal.viscous[j]}  # fmt: skip
        fr = result.friction[j]
        if fr is not None:
            d.update({k: fr[k] for k in fr.names})
        pr = result.presliding[j]
        if pr is not None:
            d["sigma0"] = pr["sigma0"]
        out.append(d)
    return out


def _presliding_parts(log: Log, joint: int) -> slice | np.ndarray:
    extra = getattr(log, "extra", {}) or {}
    if "joint" in extra:
        mask = extra["joint"] == joint + 1
        if not mask.any():
            raise IdentificationError(f"presliding log: no rows with joint = {joint + 1}")
        idx = np.flatnonzero(mask)
        return slice(idx[0], idx[-1] + 1)
    return slice(0, len(log.t))


def _rigid_parts(log: Log) -> tuple[slice, slice | None]:
    extra = getattr(log, "extra", {}) or {}
    n = len(log.t)
    if "validation" in extra:
        idx = np.flatnonzero(extra["validation"] > 0.5)
        if len(idx) and idx[0] > 0:
            # the pause between the two segments is in neither
            fit_end = int(np.flatnonzero(extra["validation"] < 0.5)[-1] + 1) if idx[0] > 0 else 0
            return slice(0, min(fit_end, idx[0])), slice(idx[0], idx[-1] + 1)
    cut = int(0.75 * n)
    return slice(0, cut), slice(cut, n)


def fit_all(logs: dict[str, Log]) -> Fits:
    """Fit every available experiment; two passes, since the friction means use the rigid
    body (gravity) and the rigid-body fit removes the friction."""
    start = time.process_time()
    result = Fits()
    theta = _NOMINAL_THETA.copy()
    fric_plateaus = None
    if "friction" in logs:
        log = logs["friction"]
        fric_plateaus = fits.find_plateaus(log.t, log.q, log.tau)
    rigid_fit_part = None
    if "rigid-body" in logs:
        rigid_fit_part, _ = _rigid_parts(logs["rigid-body"])

    def motor(log: Log) -> np.ndarray:  # the torque with the identified cogging removed
        return log.tau - fits.ripple_torque(log.q, result.ripple)

    for _ in range(2):
        if fric_plateaus is not None:
            log = logs["friction"]
            result.plateaus = fits.plateau_means(fric_plateaus, log.t, log.q, motor(log), theta)
            result.friction = [fits.fit_friction_curve(result.plateaus, j) for j in range(2)]
            if all(r is None for r in result.ripple):
                result.ripple = fits.fit_ripple(
                    result.plateaus, log.t, log.q, log.tau, theta, result.friction
                )
                if any(
                    r is not None for r in result.ripple
                ):  # the means again, without the cogging
                    result.plateaus = fits.plateau_means(
                        fric_plateaus, log.t, log.q, motor(log), theta
                    )
                    result.friction = [
                        fits.fit_friction_curve(result.plateaus, j) for j in range(2)
                    ]
        if "presliding" in logs:
            log = logs["presliding"]
            fr = _friction_dicts(result)
            result.presliding = []
            tau = motor(log)
            for j in range(2):
                part = _presliding_parts(log, j)
                result.presliding.append(
                    fits.fit_presliding(log.t[part], log.q[part], tau[part], j, theta, fr[j])
                )
        if "rigid-body" in logs:
            log = logs["rigid-body"]
            sl = rigid_fit_part
            result.rigid = fits.fit_rigid_body_log(
                log.t[sl], log.q[sl], motor(log)[sl], _friction_dicts(result)
            )
            theta = result.rigid.value
        if "rigid-body" not in logs:
            break
    if (
        result.rigid is not None
        and fits.FRICTION_REFIT
        and all(fr is not None for fr in result.friction)
    ):
        result.friction = [_combined_viscous(result.friction[j], result.rigid, j) for j in range(2)]
    result.seconds = time.process_time() - start
    return result


def _combined_viscous(fr: fits.Fit, rigid: fits.Fit, joint: int) -> fits.Fit:
    """The plateaus' fv and the excitation's (the plateaus' plus the rigid-body fit's viscous
    correction, with its Newey-West standard error) combined by inverse-variance weighting:
    two measurements of the same coefficient, the second along the range and speeds the
    controllers use (the plateaus' is biased where the level varies with position or drifts
    over the experiment, both correlated there with speed)."""
    block = 2 * fits.POSITION_HARMONICS + 2
    i = joint * block + block - 1
    delta, delta_se = rigid.extra["nuisance"][i], rigid.extra["nuisance_se"][i]
    k = fr.names.index("viscous")
    a, sa = fr.value[k], fr.se[k]
    b, sb = a + delta, delta_se
    if not (sa > 0 and sb > 0):
        return fr
    wa, wb = 1.0 / sa**2, 1.0 / sb**2
    value, se = fr.value.copy(), fr.se.copy()
    value[k] = max((wa * a + wb * b) / (wa + wb), 0.0)
    se[k] = (wa + wb) ** -0.5
    return fits.Fit(fr.names, value, se, fr.dof, {**fr.extra, "viscous_plateaus": [float(a), float(sa)],
                                                 "viscous_excitation": [float(b), float(sb)]})  # fmt: skip


def build_model(result: Fits, settings: dict, validation: dict, source: dict) -> IdentifiedModel:
    """The :class:`IdentifiedModel` of the fits (the paper's values where not identified)."""
    nominal_arm, nominal_fr = ArmParams(), DahlParams()

    def est(fit: fits.Fit | None, name: str, unit: str, default: float) -> Estimate:
        if fit is None or name not in fit.names:
            return Estimate(float(default), unit, source="nominal")
        i = fit.names.index(name)
        return Estimate(
            float(fit.value[i]), unit, float(fit.se[i]), tuple(float(v) for v in fit.ci95[i])
        )

    arm = {k: est(result.rigid, k, ARM_UNITS[k], getattr(nominal_arm, k)) for k in fits.RIGID_NAMES}
    arm["gravity"] = Estimate(nominal_arm.gravity, "m/s^2", source="fixed")
    friction = []
    for j in range(2):
        fr, pr = result.friction[j], result.presliding[j]
        entries = {
            "sigma0": est(pr, "sigma0", FRICTION_UNITS["sigma0"], nominal_fr.sigma0[j]),
            "coulomb_positive": est(fr, "coulomb_positive", "Nm", nominal_fr.coulomb[j]),
            "coulomb_negative": est(fr, "coulomb_negative", "Nm", nominal_fr.coulomb[j]),
            "viscous": est(fr, "viscous", "Nm s/rad", nominal_fr.viscous[j]),
        }
        if fr is not None and "static_ratio" in fr.names:
            entries["static_ratio"] = est(fr, "static_ratio", "fs/fc", 1.0)
            entries["stribeck_velocity"] = est(fr, "stribeck_velocity", "rad/s", 0.01)
        if pr is not None:
            lo, hi = pr.ci95[pr.names.index("bristle_damping")]
            if lo > 0:  # resolved: its 95 % interval excludes 0
                entries["bristle_damping"] = est(pr, "bristle_damping", "Nm s/rad", 0.0)
        friction.append(entries)
    from .. import __version__

    software = {"dahl_gym": __version__, "numpy": np.__version__}
    try:
        import scipy

        software["scipy"] = scipy.__version__
    except ImportError:  # pragma: no cover
        pass
    return IdentifiedModel(arm=arm, friction=(friction[0], friction[1]), experiments=settings, validation=validation,
                           source=source, software=software)  # fmt: skip


# --- validation ----------------------------------------------------------------------------
def validate(model: IdentifiedModel, log: Log, part: slice) -> dict:
    """Torque prediction (inverse dynamics on the measured motion) and open-loop velocity
    prediction (the identified plant replaying the measured torque) on ``part``."""
    from ..plant import ArmPlant

    t, q, tau = log.t[part], log.q[part], log.tau[part]
    dt = float(t[1] - t[0])
    q_f, qdot, qddot, tau_f = fits.filtered_motion(q, tau, dt)
    fr = [{k: e.value for k, e in f.items()} for f in model.friction]
    theta = np.array([model.arm[k].value for k in fits.RIGID_NAMES])
    sp = fits._scipy()
    b, a = sp.signal.butter(4, fits.FILTER_CUTOFF, fs=1.0 / dt)
    predicted = fits.regressor(q_f, qdot, qddot, model.arm["gravity"].value) @ theta
    friction_torque = sp.signal.filtfilt(
        b, a, fits.friction_along_path(fits._mid(q), qdot, fr), axis=0
    )
    predicted += friction_torque
    edge = int(0.5 / dt)
    keep = slice(edge, len(t) - edge)
    torque_rms = np.sqrt(np.mean((predicted[keep] - tau_f[keep]) ** 2, axis=0))
    # open loop: from the measured state at the segment's start, the measured torque held
    plant = ArmPlant(model.plant_params(), dt=dt)
    k0 = edge
    z0 = [
        fits.bristle_path(
            q[: k0 + 1, j], fr[j]["sigma0"], fr[j]["coulomb_positive"], fr[j]["coulomb_negative"]
        )[-1]
        for j in range(2)
    ]
    plant.reset(q=q_f[k0], qdot=qdot[k0], z=np.array(z0))
    q_sim, qdot_sim, _ = plant.rollout(tau[k0:-1])
    v_err = qdot_sim[:, 0] - qdot[k0 + 1 :]
    q_err = q_sim[:, 0] - q_f[k0 + 1 :]
    return {
        "segment_s": [float(t[0]), float(t[-1])],
        "torque_rms_nm": torque_rms.tolist(),
        "torque_rms_relative": (torque_rms / np.sqrt(np.mean(tau_f[keep] ** 2, axis=0))).tolist(),
        "open_loop_velocity_rms_rad_s": np.sqrt(np.mean(v_err**2, axis=0)).tolist(),
        "open_loop_velocity_rms_relative": (np.sqrt(np.mean(v_err**2, axis=0)) / np.sqrt(np.mean(qdot[k0 + 1 :] ** 2, axis=0))).tolist(),
        "open_loop_position_rms_rad": np.sqrt(np.mean(q_err**2, axis=0)).tolist(),
        # the model's friction torque over the measured torque (RMS): near 1, the open-loop
        # replay is ill-conditioned (FRICTION_DOMINATED)
        "friction_share": (np.sqrt(np.mean(friction_torque[keep] ** 2, axis=0)) / np.sqrt(np.mean(tau_f[keep] ** 2, axis=0))).tolist(),
        "_series": {"t": t[keep], "measured": tau_f[keep], "predicted": predicted[keep], "t_ol": t[k0 + 1 :],
                    "qdot": qdot[k0 + 1 :], "qdot_sim": qdot_sim[:, 0]},
    }  # fmt: skip


# --- figures ---------------------------------------------------------------------------------
def _figures(
    result: Fits,
    model: IdentifiedModel,
    logs: dict[str, Log],
    validation: dict | None,
    folder: Path,
) -> list[str]:
    from ..figures import _pyplot

    plt = _pyplot()
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    if result.plateaus:
        for j in range(2):
            fig, axes = plt.subplots(1, 2, figsize=(10, 4))
            fr = result.friction[j]
            for ax, sign, label in (
                (axes[0], 1, "forward (qdot > 0)"),
                (axes[1], -1, "backward (qdot < 0)"),
            ):
                pts = [p for p in result.plateaus if p.joint == j and np.sign(p.velocity) == sign]
                v = np.array([abs(p.velocity) for p in pts])
                f = np.array([sign * p.torque for p in pts])
                se = np.array([p.se for p in pts])
                ax.errorbar(
                    v, f, yerr=1.96 * se, fmt="o", ms=4, capsize=3, label="plateau mean ± 95 %"
                )
                grid = np.geomspace(v.min() * 0.8, v.max() * 1.2, 200)
                ax.plot(
                    grid,
                    sign * fits._friction_model(fr.value, sign * grid),
                    "-",
                    label=f"fit ({fr.extra['model']})",
                )
                ax.set_xscale("log")
                ax.set_xlabel("|velocity| (rad/s)")
                ax.set_ylabel("|friction torque| (Nm)")
                ax.set_title(f"joint {j + 1}, {label}")
                ax.grid(True, which="both", alpha=0.3)
                ax.legend(fontsize=8)
            fig.tight_layout()
            path = folder / f"friction_joint{j + 1}.png"
            fig.savefig(path, dpi=110)
            plt.close(fig)
            written.append(path.name)
    if "presliding" in logs and result.presliding[0] is not None:
        log = logs["presliding"]
        fig, axes = plt.subplots(1, 2, figsize=(10, 4))
        for j, ax in enumerate(axes):
            part = _presliding_parts(log, j)
            q, tau = log.q[part, j], log.tau[part, j]
            theta = result.rigid.value if result.rigid is not None else _NOMINAL_THETA
            q_f, qd, qdd, _ = fits.filtered_motion(
                log.q[part],
                log.tau[part],
                float(log.t[1] - log.t[0]),
                cutoff=fits.PRESLIDING_CUTOFF,
            )
            r = tau - fits.regressor(q_f, qd, qdd)[:, j] @ theta
            ax.plot(
                1e3 * (q - q[0]), r, ".", ms=1, alpha=0.4, label="measured (rigid body removed)"
            )
            pr = result.presliding[j]
            fr = _friction_dicts(result)[j]
            ratio = fr.get("static_ratio", 1.0)
            z = fits.bristle_path(
                q,
                pr["sigma0"],
                fr["coulomb_positive"] * ratio,
                fr["coulomb_negative"] * ratio,
                pr["bristle_start"],
            )
            ax.plot(
                1e3 * (q - q[0]),
                pr["sigma0"] * z + fr["viscous"] * qd[:, j],
                "-",
                lw=0.8,
                label=f"Dahl, sigma0 = {pr['sigma0']:.0f} Nm/rad",
            )
            ax.set_xlabel("displacement (mrad)")
            ax.set_ylabel("friction torque (Nm)")
            ax.set_title(f"presliding loop, joint {j + 1}")
            ax.legend(fontsize=8)
            ax.grid(True, alpha=0.3)
        fig.tight_layout()
        path = folder / "presliding.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path.name)
    if validation is not None:
        s = validation["_series"]
        fig, axes = plt.subplots(2, 2, figsize=(11, 6), sharex="col")
        for j in range(2):
            ax = axes[j, 0]
            ax.plot(s["t"], s["measured"][:, j], label="measured (filtered)")
            ax.plot(s["t"], s["predicted"][:, j], "--", label="identified model")
            ax.set_ylabel(f"tau{j + 1} (Nm)")
            ax.set_title(
                f"joint {j + 1}: torque, RMS error {validation['torque_rms_nm'][j]:.3g} Nm",
                fontsize=9,
            )
            ax.legend(fontsize=8)
            ax = axes[j, 1]
            ax.plot(s["t_ol"], s["qdot"][:, j], label="measured")
            ax.plot(s["t_ol"], s["qdot_sim"][:, j], "--", label="open-loop replay")
            ax.set_ylabel(f"qdot{j + 1} (rad/s)")
            note = ""
            if validation.get("friction_share", [0, 0])[j] > FRICTION_DOMINATED:
                note = f"\n(torque {100 * validation['friction_share'][j]:.0f} % friction: replay ill-conditioned, see report)"
            ax.set_title(
                f"joint {j + 1}: velocity, RMS error {validation['open_loop_velocity_rms_rad_s'][j]:.3g} rad/s{note}",
                fontsize=9,
            )
            ax.legend(fontsize=8)
        axes[1, 0].set_xlabel("t (s)")
        axes[1, 1].set_xlabel("t (s)")
        fig.suptitle("validation segment (not used by the fit)")
        fig.tight_layout()
        path = folder / "validation.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path.name)
    return written


def format_report(model: IdentifiedModel, result: Fits) -> str:
    lines = [
        "# Identified model",
        "",
        "| parameter | value | unit | standard error | 95 % interval | source |",
        "|---|---:|---|---:|---|---|",
    ]
    for key, e in model.estimates().items():
        ci = "" if e.ci95 is None else f"[{e.ci95[0]:.6g}, {e.ci95[1]:.6g}]"
        lines.append(
            f"| {key} | {e.value:.6g} | {e.unit} | {'' if e.se is None else f'{e.se:.3g}'} | {ci} | {e.source} |"
        )
    v = model.validation
    if v:
        lines += ["", "## Validation (held-out segment)", "",
                  f"* torque prediction RMS error: {v['torque_rms_nm'][0]:.4g} / {v['torque_rms_nm'][1]:.4g} Nm "
                  f"({100 * v['torque_rms_relative'][0]:.2f} / {100 * v['torque_rms_relative'][1]:.2f} % of the RMS torque)",
                  f"* open-loop velocity prediction RMS error: {v['open_loop_velocity_rms_rad_s'][0]:.4g} / "
                  f"{v['open_loop_velocity_rms_rad_s'][1]:.4g} rad/s ({100 * v['open_loop_velocity_rms_relative'][0]:.2f} / "
                  f"{100 * v['open_loop_velocity_rms_relative'][1]:.2f} % of the RMS velocity)"]  # fmt: skip
        for j, share in enumerate(v.get("friction_share", [])):
            if share > FRICTION_DOMINATED:
                lines.append(f"* joint {j + 1}: its torque on this segment is {100 * share:.0f} % friction (RMS), so the "
                             "open-loop replay sticks or slides on a few per cent of friction error, and of noise or delay in "
                             "the logged torque (on `lab` even the true plant's replay of joint 2 has 97 % error and sticks "
                             "38 % of the time): its open-loop error measures that sensitivity, not the fit; the torque "
                             "prediction is the check of the model")  # fmt: skip
    lines += ["", f"Fit compute: {result.seconds:.2f} s CPU.", ""]
    for j, fr in enumerate(result.friction):
        if fr is not None:
            p = fr.extra.get("stribeck_p_value")
            lines.append(f"* friction joint {j + 1}: {fr.extra['plateaus']} plateaus, model {fr.extra['model']}, chi2/dof "
                         f"{fr.extra['chi2_per_dof']:.3g}, Stribeck F-test p = {'n/a' if p is None else f'{p:.3g}'}")  # fmt: skip
    return "\n".join(lines) + "\n"


# --- the command -----------------------------------------------------------------------------
def check_out_folder(out: Path) -> None:
    """Refuse an ``out`` that identification must not replace: an existing file, or a
    non-empty folder without an earlier identification's ``model.yaml`` (every finished
    identification writes one; a failed one leaves nothing). An empty folder or an earlier
    identification is fine (it is replaced as a whole)."""
    out = Path(out)
    if out.is_file() or (out.exists() and not out.is_dir()):
        raise IdentificationError(
            f"--out {out}: is a file, not a folder; give a folder for the model (e.g. my_arm/)"
        )
    if out.is_dir() and any(out.iterdir()) and not (out / "model.yaml").is_file():
        raise IdentificationError(f"--out {out}: the folder holds other files and no earlier identification "
                                  "(model.yaml); it would be replaced: give a new or empty folder")  # fmt: skip


def _atomic_folder(out: Path, write) -> None:
    """``write(staging)`` into a temporary folder beside ``out``, then rename it into place
    (replacing an earlier identification there; :func:`check_out_folder` refuses the rest)."""
    out = Path(out)
    check_out_folder(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.staging-"))
    try:
        write(staging)
        if out.exists():
            old = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.old-"))
            os.rmdir(old)
            os.replace(out, old)
            os.replace(staging, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise


def run_experiments(arm, only: str | None = None, seed: int = 0, limits: ExperimentLimits = ExperimentLimits(),
                    progress: bool = True, coulomb_min: float | None = None) -> dict[str, Log]:  # fmt: skip
    """Run the experiments (all, or ``only`` one) on ``arm``; the logs by experiment name."""
    model_arm, model_fr = ArmParams(), DahlParams()
    names = EXPERIMENTS if only is None else (only,)
    fc_min = coulomb_min if coulomb_min is not None else min(model_fr.coulomb)
    plans = {}
    if "friction" in names:
        plans["friction"] = [friction_plan(j, limits=limits) for j in range(2)]
    if "presliding" in names:
        plans["presliding"] = [presliding_plan(j, fc_min) for j in range(2)]
    if "rigid-body" in names:
        plans["rigid-body"] = [rigid_body_plan(model_arm, model_fr, limits)]
    total = sum(p.duration for ps in plans.values() for p in ps)
    parts = ", ".join(f"{k} {sum(p.duration for p in ps):.1f} s" for k, ps in plans.items())
    _say(f"identify: {parts}: {total:.0f} s of arm time ({total / 60:.1f} min) on {getattr(arm, 'name', 'arm')}; "
         f"limits |q| <= {limits.joint_range} rad, |qdot| <= {limits.velocity} rad/s, torque <= {limits.torque} Nm")  # fmt: skip
    logs = {}
    for i, (name, ps) in enumerate(plans.items()):
        runs = [run_plan(p, arm, model_arm, model_fr, limits, seed=None if seed is None else seed * 1000 + 10 * i + k, progress=progress)
                for k, p in enumerate(ps)]  # fmt: skip
        if name == "friction":
            ps, runs, replaced = _replace_lost_plateaus(
                ps, runs, arm, model_arm, model_fr, limits, seed, progress
            )
            logs[name] = _join(runs, name, [p.joint for p in ps], [None] * len(ps))
            logs[name].replacement_speeds = replaced  # type: ignore[attr-defined]
        elif name == "presliding":
            logs[name] = _join(runs, name, [p.joint for p in ps], [None] * len(ps))
        else:
            plan = ps[0]
            flag = np.zeros(len(runs[0].t))
            a, b = plan.segments["validation"]
            flag[a:b] = 1.0
            logs[name] = _join(runs, name, [None], [flag])
            logs[name].extra.pop("joint", None)  # type: ignore[attr-defined]
        _say(f"identify: {name} done")
    return logs


def _replace_lost_plateaus(plans, runs, arm, model_arm, model_fr, limits, seed, progress):
    """A second round of friction plateaus for each joint that lost some (stick-slip on a
    steep Stribeck curve), at :func:`~.experiments.replacement_speeds`; the plans and runs
    with the new ones appended (the plateaus are found in the joined log as before)."""
    joined = _join(runs, "friction", [p.joint for p in plans], [None] * len(plans))
    found = fits.find_plateaus(joined.t, joined.q, joined.tau)
    plans, runs = list(plans), list(runs)
    replaced = {}
    for j in range(2):
        speeds = replacement_speeds([abs(p.velocity) for p in found if p.joint == j and p.velocity > 0],
                                    [abs(p.velocity) for p in found if p.joint == j and p.velocity < 0])  # fmt: skip
        if not speeds:
            continue
        plan = friction_plan(j, speeds=tuple(speeds), limits=limits)
        lost = {label: ", ".join(f"{v:.3g}" for v in lost_speeds([abs(p.velocity) for p in found if p.joint == j and sign * p.velocity > 0]))
                for label, sign in (("forward", 1), ("backward", -1))}  # fmt: skip
        _say(f"identify: friction joint {j + 1}: plateaus not steady (stick-slip?) forward at {lost['forward'] or 'none'}, "
             f"backward at {lost['backward'] or 'none'} rad/s; {len(speeds)} more at {', '.join(f'{v:.3g}' for v in speeds)} rad/s, "
             f"{plan.duration:.1f} s of arm time")  # fmt: skip
        runs.append(
            run_plan(
                plan,
                arm,
                model_arm,
                model_fr,
                limits,
                seed=None if seed is None else seed * 1000 + 5 + j,
                progress=progress,
            )
        )
        plans.append(plan)
        replaced[f"joint{j + 1}"] = [float(v) for v in speeds]
    return plans, runs, replaced


def identify(arm=None, out="my_arm", only: str | None = None, seed: int = 0, logs: dict[str, Log] | None = None,
             source: dict | None = None, progress: bool = True, limits: ExperimentLimits = ExperimentLimits()) -> IdentifiedModel:  # fmt: skip
    """Run (or take ``logs``), fit, validate and write ``out`` atomically; return the model.

    arm: an :class:`~dahl_gym.arm.Arm` (None with ``logs``). only: rerun one experiment; the
    others' logs are read from ``out/data`` (an error if missing).
    """
    out = Path(out)
    check_out_folder(out)  # before any arm time is spent
    logs = dict(logs or {})
    settings: dict = {}
    if arm is not None:
        if only is not None:
            for name in EXPERIMENTS:
                path = out / "data" / DATA_FILES[name]
                if name != only:
                    if not path.is_file():
                        raise IdentificationError(
                            f"--only {only}: {path} is missing (run the whole identification once first)"
                        )
                    logs[name] = load_log(path, name)
        fc_min = None
        if only == "presliding" and "friction" in logs:
            pre = fit_all({"friction": logs["friction"]})
            fc_min = min(
                min(pre.friction[j]["coulomb_positive"], pre.friction[j]["coulomb_negative"])
                for j in range(2)
            )
        logs.update(
            run_experiments(
                arm, only=only, seed=seed, limits=limits, progress=progress, coulomb_min=fc_min
            )
        )
    if not logs:
        raise IdentificationError("nothing to fit: no experiment was run and no log was given")
    result = fit_all(logs)
    for name in logs:
        settings[name] = {"data": f"data/{DATA_FILES[name]}"}
    settings.setdefault("friction", {}).update({"speeds_rad_s": [float(v) for v in FRICTION_SPEEDS],
                                                "settle_travel_rad": fits.SETTLE_TRAVEL, "min_plateaus_per_direction": fits.MIN_PLATEAUS})  # fmt: skip
    if getattr(logs.get("friction"), "replacement_speeds", None):
        settings["friction"]["replacement_speeds_rad_s"] = logs[
            "friction"
        ].replacement_speeds  # lost plateaus run again nearby
    settings.setdefault("rigid-body", {}).update({"filter": f"Butterworth 4th order, zero-phase (filtfilt), {fits.FILTER_CUTOFF:g} Hz, "
                                                  "central differences; torque through the same filter",
                                                  "covariance": f"Newey-West, {fits.HAC_LAGS} lags at 100 Hz"})  # fmt: skip
    settings["fit_compute_s"] = round(result.seconds, 3)
    settings["ripple"] = {
        f"joint{j + 1}": r for j, r in enumerate(result.ripple)
    }  # cogging nuisance (removed, not a model parameter)
    validation = {}
    model = build_model(result, settings, {}, source or {})
    if "rigid-body" in logs:
        _, val = _rigid_parts(logs["rigid-body"])
        validation = validate(model, logs["rigid-body"], val)
        if result.rigid is not None and RIGID_FALLBACK:
            nominal = validate(
                build_model(dataclasses.replace(result, rigid=None), settings, {}, source or {}),
                logs["rigid-body"],
                val,
            )
            check = {"identified_torque_rms_relative": validation["torque_rms_relative"],
                     "nominal_torque_rms_relative": nominal["torque_rms_relative"], "used": "identified"}  # fmt: skip
            if np.all(
                np.asarray(nominal["torque_rms_relative"])
                < np.asarray(validation["torque_rms_relative"])
            ):
                _say("identify: the identified rigid body predicts the validation torque worse than the nominal one; "
                     "the model keeps the nominal rigid body (source: nominal)")  # fmt: skip
                result, validation, check["used"] = (
                    dataclasses.replace(result, rigid=None),
                    nominal,
                    "nominal",
                )
            validation["rigid_body_check"] = check
        model = build_model(
            result,
            settings,
            {k: v for k, v in validation.items() if not k.startswith("_")},
            source or {},
        )

    def write(stage: Path) -> None:
        (stage / "data").mkdir()
        for name, log in logs.items():
            (stage / "data" / DATA_FILES[name]).write_text(_csv(log))
        _figures(result, model, logs, validation or None, stage / "figures")
        (stage / "model.yaml").write_text(model.to_yaml())
        (stage / "report.md").write_text(format_report(model, result))

    _atomic_folder(out, write)
    object.__setattr__(model, "path", str(out / "model.yaml"))
    _say(format_report(model, result))
    return model


# --- logs recorded elsewhere: rigid body + friction from rigid-body logs alone ---------------
#: The share of each log held out for validation (its end), as for a single rigid-body log.
LOG_VALIDATION_FRACTION = 0.25


def log_model(fit: fits.Fit, settings: dict, validation: dict, source: dict) -> IdentifiedModel:
    """The model of :func:`fits.fit_logs`: the rigid body with the elbow rotor inertia as
    fitted, and the friction *fitted from the logs* (Coulomb per direction, viscous), each
    with its interval; sigma0 is not identified without a presliding experiment and is
    written as the assumed bristle deflection gives it, marked ``assumed``."""

    def est(name: str, unit: str, source: str = "identified") -> Estimate:
        i = fit.names.index(name)
        value, se = float(fit.value[i]), float(fit.se[i])
        return Estimate(value, unit, se, (value - 1.96 * se, value + 1.96 * se), source)

    arm = {k: est(k, ARM_UNITS[k]) for k in fits.RIGID_NAMES}
    arm["gravity"] = Estimate(ArmParams().gravity, "m/s^2", source="fixed")
    arm["rotor_inertia_1"] = Estimate(
        0.0,
        "kg m^2",
        source="not identifiable apart from inertia_11 (it adds to M11 only); included there",
    )
    choice = fit.extra.get("rotor_choice")
    if fit.extra["rotor_column"]:
        arm["rotor_inertia_2"] = est("rotor_inertia_2", "kg m^2")
    elif fit.extra.get("rotor_dropped"):
        arm["rotor_inertia_2"] = Estimate(
            0.0, "kg m^2", source=f"not kept: {fit.extra['rotor_dropped']}; 0"
        )
    elif choice:
        loo = choice["leave_one_log_out_rms_nm"]
        arm["rotor_inertia_2"] = Estimate(0.0, "kg m^2", source=f"not kept: the left-out logs' torque is predicted better without it "
                                          f"({loo['without']:.4g} against {loo['with']:.4g} Nm); 0")  # fmt: skip
    else:
        arm["rotor_inertia_2"] = Estimate(
            0.0, "kg m^2", source="not resolved by this log (its interval included 0); 0"
        )
    friction = []
    for j in range(2):
        entries = {}
        for k in fits.FRICTION_NAMES:
            e = est(
                f"joint{j + 1}.{k}",
                FRICTION_UNITS[k],
                source="rigid-body logs (fitted with the rigid body)",
            )
            if e.value <= 0 and k.startswith("coulomb"):  # a level the logs did not resolve above 0
                e = Estimate(
                    1e-6,
                    "Nm",
                    e.se,
                    e.ci95,
                    source=f"rigid-body logs: fitted {e.value:.3g} Nm, not above 0; 1e-6",
                )
            elif e.value < 0:
                e = Estimate(
                    0.0,
                    e.unit,
                    e.se,
                    e.ci95,
                    source=f"rigid-body logs: fitted {e.value:.3g}, below 0; 0",
                )
            entries[k] = e
        level = 0.5 * (entries["coulomb_positive"].value + entries["coulomb_negative"].value)
        entries = {"sigma0": Estimate(level / fits.ASSUMED_DEFLECTION[j], "Nm/rad",
                                      source=f"assumed, not identified (no presliding log): fc / {fits.ASSUMED_DEFLECTION[j]:.3g} rad"),
                   **entries}  # fmt: skip
        friction.append(entries)
    from .. import __version__

    return IdentifiedModel(arm=arm, friction=(friction[0], friction[1]), experiments=settings, validation=validation,
                           source=source, software={"dahl_gym": __version__, "numpy": np.__version__})  # fmt: skip


def validate_logs(fit: fits.Fit, parts: list, names: list[str]) -> dict:
    """Torque prediction (inverse dynamics on the measured motion, the fit's filter) on each
    held-out part: RMS error per joint (Nm and % of that joint's RMS torque)."""
    out = []
    for name, (t, q, tau) in zip(names, parts):
        pred, meas = fits.predict_logs(fit.value, t, q, tau, fit.extra["cutoff_hz"])
        err = np.sqrt(np.mean((pred - meas) ** 2, axis=0))
        out.append({"log": name, "segment_s": [float(t[0]), float(t[-1])], "torque_rms_nm": err.tolist(),
                    "torque_rms_relative": (err / np.sqrt(np.mean(meas**2, axis=0))).tolist(),
                    "_series": {"measured": meas, "predicted": pred}})  # fmt: skip
    return {
        "logs": out,
        "torque_rms_relative_mean": np.mean(
            [v["torque_rms_relative"] for v in out], axis=0
        ).tolist(),
    }


def identify_logs(logs: list[Log], out="my_arm", cutoff: float = fits.FILTER_CUTOFF, source: dict | None = None,
                  despike: bool = False) -> IdentifiedModel:  # fmt: skip
    """Rigid-body logs recorded elsewhere (one or several, fitted together): fit the first
    75 % of each with :func:`fits.fit_logs`, validate on the rest, write ``out`` atomically.
    Each log's ``note`` (columns, resampling) goes to the report."""
    out = Path(out)
    check_out_folder(out)
    names = [getattr(lg, "note", lg.name).split(":")[0] for lg in logs]
    fit_parts, val_parts, notes = [], [], []
    for name, lg in zip(names, logs):
        tau = lg.tau
        note = getattr(lg, "note", f"{name}: columns t, q1, q2, tau1, tau2")
        if despike:
            tau, count = fits.despike(lg.tau)
            note += f"; {count} torque spike(s) replaced by the 5-sample median"
        notes.append(note)
        cut = int((1.0 - LOG_VALIDATION_FRACTION) * len(lg.t))
        fit_parts.append((lg.t[:cut], lg.q[:cut], tau[:cut]))
        val_parts.append((lg.t[cut:], lg.q[cut:], tau[cut:]))
    start = time.process_time()
    fit = fits.fit_logs(fit_parts, cutoff=cutoff, names=names)
    seconds = time.process_time() - start
    validation = validate_logs(fit, val_parts, names)
    settings = {"rigid-body": {"data": [f"data/rigid_body_{i + 1}.csv" for i in range(len(logs))], "logs": notes,
                               "torque_columns": [getattr(lg, "source_columns", {}).get("tau1", "tau1") + ", " +
                                                  getattr(lg, "source_columns", {}).get("tau2", "tau2") for lg in logs],
                               "filter": f"Butterworth 4th order, zero-phase (filtfilt), {cutoff:g} Hz, central differences; "
                                         "torque through the same filter",
                               "friction": "Coulomb per direction (Dahl bristle along the filtered path, assumed deflection "
                                           f"{', '.join(f'{v:.3g}' for v in fits.ASSUMED_DEFLECTION)} rad) and viscous, "
                                           "fitted with the rigid body",
                               "covariance": f"moving-block bootstrap ({fits.LOG_BLOCK_SECONDS:g} s blocks, {fits.LOG_BOOTSTRAP} "
                                             "replicates)" + ("; the larger of it and the leave-one-log-out jackknife"
                                                              if len(logs) > 1 else ""),
                               "validation": f"the last {100 * LOG_VALIDATION_FRACTION:.0f} % of each log"},
                "fit_compute_s": round(seconds, 3), "excitation_warnings": list(fit.extra["warnings"])}  # fmt: skip
    public = {"logs": [{k: v for k, v in e.items() if not k.startswith("_")} for e in validation["logs"]],
              "torque_rms_relative_mean": validation["torque_rms_relative_mean"]}  # fmt: skip
    model = log_model(fit, settings, public, source or {})
    for w in fit.extra["warnings"]:
        _say(f"identify: warning: {w}")

    def write(stage: Path) -> None:
        (stage / "data").mkdir()
        for i, lg in enumerate(logs):
            (stage / "data" / f"rigid_body_{i + 1}.csv").write_text(_csv(lg))
        _log_figure(validation, stage / "figures")
        (stage / "model.yaml").write_text(model.to_yaml())
        (stage / "report.md").write_text(format_log_report(model, fit, notes, validation, seconds))

    _atomic_folder(out, write)
    object.__setattr__(model, "path", str(out / "model.yaml"))
    _say(format_log_report(model, fit, notes, validation, seconds))
    return model


def _log_figure(validation: dict, folder: Path) -> None:
    from ..figures import _pyplot

    plt = _pyplot()
    folder.mkdir(parents=True, exist_ok=True)
    logs = validation["logs"]
    fig, axes = plt.subplots(len(logs), 2, figsize=(11, 2.4 * len(logs) + 0.6), squeeze=False)
    for row, v in zip(axes, logs):
        s = v["_series"]
        x = np.arange(len(s["measured"])) / fits.LOG_RATE
        for j, ax in enumerate(row):
            ax.plot(x, s["measured"][:, j], label="measured (filtered)")
            ax.plot(x, s["predicted"][:, j], "--", label="identified model")
            ax.set_title(
                f"{v['log']}, joint {j + 1}: RMS error {100 * v['torque_rms_relative'][j]:.1f} % of RMS torque",
                fontsize=9,
            )
            ax.set_ylabel(f"tau{j + 1} (Nm)")
            ax.legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("t in the held-out part (s)")
    fig.tight_layout()
    fig.savefig(folder / "validation.png", dpi=100)
    plt.close(fig)


def format_log_report(
    model: IdentifiedModel, fit: fits.Fit, notes: list[str], validation: dict, seconds: float
) -> str:
    lines = ["# Identified model (rigid-body logs)", "", "Logs:", ""] + [f"* {n}" for n in notes]
    lines += ["", f"Fit: {fit.extra['cutoff_hz']:g} Hz zero-phase low-pass; friction fitted with the rigid body "
              "(Coulomb per direction and viscous; sigma0 assumed, not identified); intervals from a moving-block "
              f"bootstrap{' and the leave-one-log-out jackknife (the larger)' if len(notes) > 1 else ''}.", "",
              "| parameter | value | unit | standard error | 95 % interval | source |", "|---|---:|---|---:|---|---|"]  # fmt: skip
    for key, e in model.estimates().items():
        ci = "" if e.ci95 is None else f"[{e.ci95[0]:.6g}, {e.ci95[1]:.6g}]"
        lines.append(
            f"| {key} | {e.value:.6g} | {e.unit} | {'' if e.se is None else f'{e.se:.3g}'} | {ci} | {e.source} |"
        )
    if fit.extra["warnings"]:
        lines += ["", "## Excitation warnings", ""] + [f"* {w}" for w in fit.extra["warnings"]]
    lines += ["", "## Validation (held-out end of each log): torque prediction", "", "| log | joint 1 RMS error | joint 2 RMS error |",
              "|---|---:|---:|"]  # fmt: skip
    for v in validation["logs"]:
        e, r = v["torque_rms_nm"], v["torque_rms_relative"]
        lines.append(
            f"| {v['log']} | {e[0]:.4g} Nm ({100 * r[0]:.1f} %) | {e[1]:.4g} Nm ({100 * r[1]:.1f} %) |"
        )
    lines += ["", f"Fit compute: {seconds:.2f} s CPU.", ""]
    return "\n".join(lines) + "\n"
