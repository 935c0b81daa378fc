"""The identification experiments, run through the sample interface (:class:`dahl_gym.arm.Arm`).

Each experiment is a plan (reference arrays, sample by sample) tracked by a small
controller, :class:`ExperimentLoop`, through the one closed loop
(:func:`dahl_gym.runner.run_trial`), so it runs unchanged on the simulated rig, the
emulator behind ``dahl-gym serve`` and a real arm. What the fits get is a log: sample
time, the torque the arm reports as applied, the measured q (docs/identification.md).

* ``friction``: per joint, constant-velocity plateaus forward and back at
  :data:`FRICTION_SPEEDS` (15 log-spaced speeds 0.005..2 rad/s; 12 per direction are
  needed), the other joint held at 0; each plateau is placed so that its steady part is
  centred on q = 0 (the gravity terms then average out to first order) and lasts
  :data:`HOLD_TIME` s after ``SETTLE_TRAVEL`` of travel. Plateaus lost to stick-slip are
  replaced at nearby speeds in a second round (:func:`replacement_speeds`).
* ``presliding``: per joint, open-loop torque sinusoids (1 Hz, 0.25 and 0.5 of the lower
  Coulomb level) and steps (0.4) about gravity compensation at q = 0, the other joint held.
* ``rigid-body``: both joints on a finite Fourier series (base period 5 s, 15 harmonics,
  three periods), the coefficients chosen among fixed candidates for the smallest worst
  relative standard error of the base parameters (:func:`excitation_score`) within the
  limits; a second series (one period, other coefficients) is the validation segment.

Limits (:class:`ExperimentLimits`): every plan is checked against the joint range, the
speed limit and the torque budget before it runs; during the run the loop stops the
experiment (zero torque, an error) if a measurement leaves the range or exceeds the speed.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field

import numpy as np

from ..controller import AbstractController
from ..defaults import TORQUE_LIMIT
from ..params import SAMPLE_PERIOD, ArmParams, DahlParams
from .fits import SETTLE_TRAVEL, IdentificationError

#: How far from the plan's start (q = 0) the arm may be at its first sample, rad.
START_TOLERANCE = 0.05
#: Plateau speeds per direction, rad/s (log-spaced, 15: the fit needs 12 per direction, so
#: up to three plateaus per direction may be lost to stick-slip where a steep Stribeck
#: curve falls faster than the loop's damping).
FRICTION_SPEEDS = tuple(float(v) for v in np.geomspace(0.005, 2.0, 15))
#: Steady time kept on each plateau after the settle travel, s.
HOLD_TIME = 0.6
#: Plateau ramps, rad/s^2.
RAMP_ACCELERATION = 8.0
#: Excitation: base period (s), harmonics, periods fitted, periods of validation.
EXCITATION_PERIOD = 5.0
EXCITATION_HARMONICS = 15
EXCITATION_PERIODS = 3
#: Candidate spectra: velocity amplitude of harmonic l ~ l^-tilt (0.5: the first design's).
EXCITATION_TILTS = (0.5, 0.0, -0.5)
#: How the candidates are ranked: "relative-se" (:func:`excitation_score`, friction
#: nuisances in) or "condition" (the first design's condition number of Y alone).
EXCITATION_CRITERION = "relative-se"
#: The fixed design seed of the excitation candidates (the noise seed is the rig's).
EXCITATION_DESIGN_SEED = 2003

EXPERIMENTS = ("friction", "presliding", "rigid-body")

#: Loop gains per joint (kp Nm/rad, kd Nm s/rad, ki Nm/(rad s)). The plateaus need a stiff
#: loop: below the Stribeck velocity the friction curve falls, and sliding is stable only
#: with more damping than that slope (stick-slip otherwise; seen on a `randomized` draw).
#: The excitation and the held joint of presliding take soft gains (less quantisation
#: noise from the velocity term in the torque the rigid-body fit sees).
STIFF_GAINS = ((1000.0, 300.0), (30.0, 4.0), (10000.0, 3000.0))
SOFT_GAINS = ((300.0, 40.0), (20.0, 1.2), (600.0, 80.0))
LOG_COLUMNS = ("t", "tau1", "tau2", "q1", "q2", "dq1", "dq2")


@dataclass(frozen=True)
class ExperimentLimits:
    """What every experiment stays inside: joint range (rad), speed (rad/s), the fraction of
    the torque limit (Nm) the plans may use. The torque is also clipped at the limit."""

    joint_range: tuple[float, float] = (1.0, 1.0)  # |q_j| <= this, rad
    velocity: tuple[float, float] = (2.5, 2.5)  # rad/s
    torque: tuple[float, float] = TORQUE_LIMIT  # Nm
    torque_fraction: float = 0.8


@dataclass
class Plan:
    """One experiment's reference, (T+1, 2) each: q_ref rad, w_ref rad/s, a_ref rad/s^2,
    open_loop (T+1, 2) bool (that joint gets gravity compensation + ``torque_ff`` only),
    torque_ff (T+1, 2) Nm; ``segments`` names spans (validation) as sample ranges."""

    name: str
    q_ref: np.ndarray
    w_ref: np.ndarray
    a_ref: np.ndarray
    open_loop: np.ndarray
    torque_ff: np.ndarray
    joint: int | None = None
    segments: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)

    @property
    def duration(self) -> float:
        return (self.q_ref.shape[0] - 1) * SAMPLE_PERIOD


# --- the loop --------------------------------------------------------------------------
def _gravity(arm: ArmParams, q: np.ndarray) -> np.ndarray:
    s1, s12 = math.sin(q[0]), math.sin(q[0] + q[1])
    return np.array(
        [
            arm.gravity * (arm.gravity_moment_1 * s1 + arm.gravity_moment_2 * s12),
            arm.gravity * arm.gravity_moment_2 * s12,
        ]
    )


def _inertia_times(arm: ArmParams, q: np.ndarray, a: np.ndarray) -> np.ndarray:
    c2 = math.cos(q[1])
    m11, m12, m22 = (
        arm.inertia_11 + 2 * arm.coupling * c2,
        arm.inertia_22 + arm.coupling * c2,
        arm.inertia_22,
    )
    return np.array([m11 * a[0] + m12 * a[1], m12 * a[0] + m22 * a[1]])


class ExperimentLoop(AbstractController):
    """Tracks a :class:`Plan` on one arm: per joint PID on the position reference with
    model feed-forward (gravity, inertia, the friction model), or open-loop torque.

    Gains per joint: kp Nm/rad, kd Nm s/rad, ki Nm/(rad s). It sees only the measured q,
    qdot; it stops the experiment (raises) outside the limits.
    """

    def __init__(self, plan: Plan, arm: ArmParams, friction: DahlParams, limits: ExperimentLimits,
                 kp=None, kd=None, ki=None, progress=None) -> None:  # fmt: skip
        self.plan, self.arm, self.friction, self.limits = plan, arm, friction, limits
        gains = STIFF_GAINS if plan.name == "friction" else SOFT_GAINS
        self.kp, self.kd, self.ki = (
            np.asarray(g if g is not None else d, dtype=np.float64)
            for g, d in zip((kp, kd, ki), gains)
        )
        self.progress = progress
        self.reset(1)

    def reset(self, num_envs: int = 1) -> None:
        if num_envs != 1:
            raise ValueError("an experiment runs on one arm")
        self.k, self.integral = 0, np.zeros(2)

    def step(self, w_d, wdot_d, q, qdot) -> np.ndarray:
        q, qdot = np.asarray(q, dtype=np.float64)[0], np.asarray(qdot, dtype=np.float64)[0]
        p, k, lim = self.plan, min(self.k, self.plan.q_ref.shape[0] - 1), self.limits
        if k == 0 and np.any(np.abs(q - p.q_ref[0]) > START_TOLERANCE):
            raise IdentificationError(
                f"{p.name} experiment: the arm is at q = ({q[0]:.3f}, {q[1]:.3f}) rad; every plan starts at rest at "
                f"q = 0 (hanging down): bring it there (within {START_TOLERANCE} rad) first"
            )
        for j in range(2):
            if abs(q[j]) > lim.joint_range[j] + 0.05 or abs(qdot[j]) > lim.velocity[j] * 1.5:
                raise IdentificationError(
                    f"{p.name} experiment stopped at t = {k * SAMPLE_PERIOD:.3f} s: joint {j + 1} at q = {q[j]:.3f} rad, "
                    f"qdot = {qdot[j]:.3f} rad/s, outside the limits (|q| <= {lim.joint_range[j]}, |qdot| <= {lim.velocity[j]})"
                )
        err = p.q_ref[k] - q
        fc_pos, fc_neg = self.friction.coulomb_levels
        w = p.w_ref[k]
        fric = np.array([(fc_pos[j] if w[j] > 0 else -fc_neg[j] if w[j] < 0 else 0.0) + self.friction.viscous[j] * w[j]
                         for j in range(2)])  # fmt: skip
        tau = _gravity(self.arm, q) + _inertia_times(self.arm, q, p.a_ref[k]) + fric
        tau += self.kp * err + self.kd * (w - qdot) + self.ki * self.integral
        open_loop = p.open_loop[k]
        tau = np.where(open_loop, _gravity(self.arm, q) + p.torque_ff[k], tau)
        self.integral = np.where(open_loop, 0.0, self.integral + SAMPLE_PERIOD * err)
        self.k += 1
        if self.progress is not None and self.k % 250 == 0:
            self.progress.update(250)
        limit = np.asarray(lim.torque, dtype=np.float64)
        return np.clip(tau, -limit, limit).reshape(1, 2)


# --- plans -----------------------------------------------------------------------------
class _Builder:
    """Appends velocity pieces of one joint (the other held at 0) sample by sample."""

    def __init__(self, joint: int, dt: float = SAMPLE_PERIOD) -> None:
        self.joint, self.dt = joint, dt
        self.w: list[float] = [0.0]
        self.a: list[float] = [0.0]
        self.position = 0.0
        self.spans: list[tuple[int, int, float]] = []

    def _add(self, w: np.ndarray, a: np.ndarray, move: float) -> None:
        self.w.extend(w.tolist())
        self.a.extend(a.tolist())
        self.position += move

    def pause(self, duration: float) -> None:
        n = int(round(duration / self.dt))
        self._add(np.zeros(n), np.zeros(n), 0.0)

    def move_to(self, target: float) -> None:
        """Minimum-jerk move from the current position to ``target``, at rest at both ends."""
        d = target - self.position
        if abs(d) < 1e-12:
            return
        T = max(0.3, 1.2 * math.sqrt(abs(d)))
        n = int(math.ceil(T / self.dt))
        s = np.arange(1, n + 1) * self.dt / (n * self.dt)
        Tn = n * self.dt
        w = d / Tn * (30 * s**2 - 60 * s**3 + 30 * s**4)
        a = d / Tn**2 * (60 * s - 180 * s**2 + 120 * s**3)
        self._add(w, a, d)

    def plateau(self, v: float, hold: float, accel: float) -> None:
        """Ramp to v, hold ``hold`` s, ramp down; records the hold span."""
        n_ramp = max(1, int(math.ceil(abs(v) / accel / self.dt)))
        ramp = np.arange(1, n_ramp + 1) / n_ramp
        acc = np.full(n_ramp, v / (n_ramp * self.dt))
        n_hold = int(round(hold / self.dt))
        start = len(self.w) + n_ramp
        self._add(v * ramp, acc, 0.0)
        self._add(np.full(n_hold, v), np.zeros(n_hold), 0.0)
        self._add(v * ramp[::-1] - v / n_ramp, -acc, 0.0)
        ramp_travel = v * n_ramp * self.dt  # both ramps together, trapezoid
        self.position += ramp_travel + v * n_hold * self.dt
        self.spans.append((start, start + n_hold, v))

    def arrays(self):
        w = np.asarray(self.w)
        a = np.asarray(self.a)
        q = np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) * self.dt)])
        out = [np.zeros((len(w), 2)) for _ in range(3)]
        out[0][:, self.joint], out[1][:, self.joint], out[2][:, self.joint] = q, w, a
        return out


def friction_plan(joint: int, speeds=FRICTION_SPEEDS, hold: float = HOLD_TIME, settle: float = SETTLE_TRAVEL,
                  accel: float = RAMP_ACCELERATION, limits: ExperimentLimits = ExperimentLimits()) -> Plan:  # fmt: skip
    """Plateaus of ``joint`` at every speed, forward then back, steady parts centred on 0."""
    b = _Builder(joint)
    b.pause(0.3)
    reach = limits.joint_range[joint] * 0.95
    for v in speeds:
        if v > limits.velocity[joint]:
            raise IdentificationError(
                f"friction plan: speed {v} rad/s above the limit {limits.velocity[joint]}"
            )
        settle_time = max(0.1, settle / v)
        ramp_travel = v * v / accel / 2.0
        steady = min(hold, max(0.2, 2.0 * (reach - ramp_travel - 1.5 * v * settle_time) / v))
        for sign in (1.0, -1.0):
            # the steady part (after the ramp and the settle travel) centred on q = 0
            start = -sign * (ramp_travel + 1.5 * v * settle_time + v * steady / 2.0)
            b.move_to(start)
            b.pause(0.1)
            # 1.5 x the settle time: the loop lags while the bristle deflects at the slow speeds
            b.plateau(sign * v, 1.5 * settle_time + steady + 0.05, accel)
            b.pause(0.1)
    b.move_to(0.0)
    b.pause(0.3)
    q, w, a = b.arrays()
    n = q.shape[0]
    plan = Plan("friction", q, w, a, np.zeros((n, 2), bool), np.zeros((n, 2)), joint=joint,
                settings={"speeds_rad_s": list(speeds), "hold_s": hold, "settle_travel_rad": settle, "ramp_rad_s2": accel})  # fmt: skip
    _check_plan(plan, limits)
    return plan


#: A lost plateau (stick-slip, a limit) is replaced by one at a nearby speed, at most this
#: many per joint (each costs about 3 s of arm time).
MAX_REPLACEMENTS = 6


def lost_speeds(found: list[float], planned=FRICTION_SPEEDS) -> list[float]:
    """The planned speeds (rad/s) with no plateau found within 20 % of them; ``found`` the
    |velocity| of one joint and direction's plateaus."""
    found_arr = np.asarray(found, dtype=np.float64)
    return [v for v in planned if not np.any(np.abs(found_arr / v - 1.0) <= 0.2)]


def replacement_speeds(found_forward: list[float], found_backward: list[float], planned=FRICTION_SPEEDS,
                       limit: int = MAX_REPLACEMENTS) -> list[float]:  # fmt: skip
    """Speeds (rad/s) for a second round of plateaus after some were lost.

    The rule: one new speed per plateau lost in the worse direction (at most ``limit``),
    each at the geometric midpoint of two neighbouring planned speeds that both held in
    both directions, nearest (in log speed) to the lost ones first. Stick-slip loses a
    band of speeds around the Stribeck velocity, where the friction curve falls faster
    than the loop damps; the midpoints beside that band are where it did not happen,
    and still near where the Stribeck curve is.
    """
    lost_f, lost_b = lost_speeds(found_forward, planned), lost_speeds(found_backward, planned)
    count = min(max(len(lost_f), len(lost_b)), limit)
    if count == 0:
        return []
    held = [v for v in planned if v not in lost_f and v not in lost_b]
    lost = np.log(np.asarray(sorted(set(lost_f) | set(lost_b))))
    pairs = [(lo, hi) for lo, hi in zip(planned[:-1], planned[1:]) if lo in held and hi in held]
    mids = [math.sqrt(lo * hi) for lo, hi in pairs]
    mids.sort(key=lambda v: float(np.min(np.abs(lost - math.log(v)))))
    return sorted(mids[:count])


def presliding_plan(joint: int, coulomb_min: float, fractions=(0.25, 0.5), step_fraction: float = 0.4,
                    frequency: float = 1.0, cycles: int = 3) -> Plan:  # fmt: skip
    """Open-loop torque on ``joint`` below breakaway (fractions of the lower Coulomb level)."""
    dt = SAMPLE_PERIOD
    pieces = [np.zeros(int(0.5 / dt))]
    for frac in fractions:
        t = np.arange(int(round(cycles / frequency / dt))) * dt
        pieces.append(frac * coulomb_min * np.sin(2 * np.pi * frequency * t))
    for level in (step_fraction, 0.0, -step_fraction, 0.0):
        pieces.append(np.full(int(0.5 / dt), level * coulomb_min))
    u = np.concatenate(pieces + [np.zeros(1)])
    n = len(u)
    ff = np.zeros((n, 2))
    ff[:, joint] = u
    open_loop = np.zeros((n, 2), bool)
    open_loop[:, joint] = True
    zeros = np.zeros((n, 2))
    return Plan("presliding", zeros, zeros.copy(), zeros.copy(), open_loop, ff, joint=joint,
                settings={"sine_fractions_of_fc": list(fractions), "step_fraction_of_fc": step_fraction, "frequency_hz": frequency,
                          "cycles": cycles, "coulomb_min_nm": coulomb_min})  # fmt: skip


def _fourier(coef_a, coef_b, t, omega):
    """q, qdot, qddot (len(t), 2) of sum_l a_l/(l w) sin(l w t) - b_l/(l w) (cos(l w t) - 1)."""
    q = np.zeros((len(t), 2))
    w = np.zeros_like(q)
    acc = np.zeros_like(q)
    for j in range(2):
        for l in range(coef_a.shape[1]):
            lw = (l + 1) * omega
            s, c = np.sin(lw * t), np.cos(lw * t)
            q[:, j] += coef_a[j, l] / lw * s - coef_b[j, l] / lw * (c - 1.0)
            w[:, j] += coef_a[j, l] * c + coef_b[j, l] * s
            acc[:, j] += -coef_a[j, l] * lw * s + coef_b[j, l] * lw * c
    return q, w, acc


def excitation_candidates(
    count: int = 96, seed: int = EXCITATION_DESIGN_SEED, harmonics: int = EXCITATION_HARMONICS
):
    """Fourier coefficient sets (a, b), each (2, harmonics), starting at rest at q = 0 with
    zero acceleration (sum a_l = 0, sum l b_l = 0); the velocity amplitudes fall as
    l^-tilt, tilt cycling through :data:`EXCITATION_TILTS` (more or less acceleration)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        tilt = EXCITATION_TILTS[i % len(EXCITATION_TILTS)]
        a = rng.normal(size=(2, harmonics)) / np.arange(1, harmonics + 1) ** tilt
        b = rng.normal(size=(2, harmonics)) / np.arange(1, harmonics + 1) ** tilt
        a[:, 0] -= a.sum(axis=1)
        b[:, 0] -= (b * np.arange(1, harmonics + 1)).sum(axis=1)
        out.append((a, b))
    return out


def excitation_score(
    q: np.ndarray, w: np.ndarray, acc: np.ndarray, arm: ArmParams, friction: DahlParams
) -> float:
    """The worst relative standard error, max_i se(theta_i) / theta_i, of the five base
    parameters under unit white torque noise per Coulomb level (the friction model's
    errors scale with it), with each joint's Coulomb and viscous columns in the regressor
    as the fit has them (nuisances): what an excitation is chosen by. Arrays (T, 2)."""
    from .fits import regressor

    step = 10  # 100 Hz, as the fit
    q, w, acc = q[::step], w[::step], acc[::step]
    Y = regressor(q, w, acc, arm.gravity)
    cols = [Y]
    for j in range(2):
        for c in (np.sign(w[:, j]), w[:, j]):
            col = np.zeros((len(q), 2, 1))
            col[:, j, 0] = c
            cols.append(col)
    X = np.concatenate(cols, axis=-1) / np.asarray(friction.coulomb)[None, :, None]
    X = X.reshape(-1, X.shape[-1])
    theta = np.array(
        [arm.inertia_11, arm.inertia_22, arm.coupling, arm.gravity_moment_1, arm.gravity_moment_2]
    )
    try:
        cov = np.linalg.inv(X.T @ X)
    except np.linalg.LinAlgError:
        return math.inf
    return float(np.max(np.sqrt(np.maximum(np.diag(cov)[:5], 0.0)) / theta))


def _scaled(a, b, arm: ArmParams, friction: DahlParams, limits: ExperimentLimits, period: float):
    """Scale (a, b) per joint to the joint range, then down to the speed and torque budget."""
    omega = 2 * np.pi / period
    t = np.arange(int(round(period / SAMPLE_PERIOD)) + 1) * SAMPLE_PERIOD
    q, w, acc = _fourier(a, b, t, omega)
    scale = np.array([0.85 * limits.joint_range[j] / np.abs(q[:, j]).max() for j in range(2)])
    for _ in range(30):
        q, w, acc = _fourier(a * scale[:, None], b * scale[:, None], t, omega)
        from .fits import regressor

        theta = np.array(
            [
                arm.inertia_11,
                arm.inertia_22,
                arm.coupling,
                arm.gravity_moment_1,
                arm.gravity_moment_2,
            ]
        )
        tau = regressor(q, w, acc, arm.gravity) @ theta
        tau += (
            np.asarray(friction.coulomb) * 1.4 * np.sign(w) + np.asarray(friction.viscous) * 1.3 * w
        )  # margin for the unknown
        budget = limits.torque_fraction * np.asarray(limits.torque)
        ratio = np.maximum(
            np.abs(tau).max(axis=0) / budget, np.abs(w).max(axis=0) / np.asarray(limits.velocity)
        )
        if np.all(ratio <= 1.0):
            return a * scale[:, None], b * scale[:, None], q, w, acc
        scale = scale / np.maximum(ratio, 1.0) ** 0.5 * np.where(ratio > 1.0, 0.98, 1.0)
    return None


def rigid_body_plan(arm: ArmParams, friction: DahlParams, limits: ExperimentLimits = ExperimentLimits(),
                    period: float = EXCITATION_PERIOD, periods: int = EXCITATION_PERIODS, validation_periods: int = 1) -> Plan:  # fmt: skip
    """The Fourier excitation (``periods`` periods) followed by the validation series."""
    from .fits import regressor

    omega = 2 * np.pi / period
    scored = []
    for a, b in excitation_candidates():
        got = _scaled(a, b, arm, friction, limits, period)
        if got is None:
            continue
        a_s, b_s, q, w, acc = got
        if EXCITATION_CRITERION == "relative-se":
            score = excitation_score(q, w, acc, arm, friction)
        else:
            Y = regressor(q, w, acc, arm.gravity).reshape(-1, 5)
            score = float(np.linalg.cond(Y / np.linalg.norm(Y, axis=0)))
        scored.append((score, a_s, b_s))
    if len(scored) < 2:
        raise IdentificationError(
            "rigid-body plan: no excitation fits the limits (torque budget too small?)"
        )
    scored.sort(key=lambda s: s[0])
    (cond, a_fit, b_fit), (_, a_val, b_val) = scored[0], scored[len(scored) // 2]
    dt = SAMPLE_PERIOD
    n_fit = int(round(periods * period / dt))
    n_val = int(round(validation_periods * period / dt))
    t_fit = np.arange(n_fit) * dt
    t_val = np.arange(n_val + 1) * dt
    q1, w1, a1 = _fourier(a_fit, b_fit, t_fit, omega)
    q2, w2, a2 = _fourier(a_val, b_val, t_val, omega)
    pause = int(0.5 / dt)
    z = np.zeros((pause, 2))
    q = np.concatenate([q1, z, q2])
    w = np.concatenate([w1, z, w2])
    a = np.concatenate([a1, z, a2])
    n = q.shape[0]
    plan = Plan("rigid-body", q, w, a, np.zeros((n, 2), bool), np.zeros((n, 2)),
                segments={"fit": (0, n_fit), "validation": (n_fit + pause, n)},
                settings={"period_s": period, "harmonics": EXCITATION_HARMONICS, "periods": periods, "validation_periods": validation_periods,
                          "design_seed": EXCITATION_DESIGN_SEED, "criterion": EXCITATION_CRITERION, "score": cond, "filter": "Butterworth 4th order, "
                          "zero-phase (filtfilt), 10 Hz; central differences"})  # fmt: skip
    _check_plan(plan, limits)
    return plan


def _check_plan(plan: Plan, limits: ExperimentLimits) -> None:
    for j in range(2):
        if np.abs(plan.q_ref[:, j]).max() > limits.joint_range[j] + 1e-9:
            raise IdentificationError(
                f"{plan.name} plan leaves joint {j + 1}'s range ({np.abs(plan.q_ref[:, j]).max():.3f} rad)"
            )
        if np.abs(plan.w_ref[:, j]).max() > limits.velocity[j] + 1e-9:
            raise IdentificationError(f"{plan.name} plan exceeds joint {j + 1}'s speed limit")


# --- running ---------------------------------------------------------------------------
@dataclass
class Log:
    """One experiment's record: t (N,) s, tau (N, 2) Nm applied over [t, t + h), q (N, 2) rad,
    qdot (N, 2) rad/s (measured), and the plan it came from (None for a log from elsewhere)."""

    name: str
    t: np.ndarray
    tau: np.ndarray
    q: np.ndarray
    qdot: np.ndarray | None = None
    joint: int | None = None
    plan: Plan | None = None

    def csv(self) -> str:
        cols = [self.t, self.tau[:, 0], self.tau[:, 1], self.q[:, 0], self.q[:, 1]]
        header = list(LOG_COLUMNS[:5])
        if self.qdot is not None:
            cols += [self.qdot[:, 0], self.qdot[:, 1]]
            header += ["dq1", "dq2"]
        rows = np.column_stack(cols)
        return (
            ",".join(header)
            + "\n"
            + "\n".join(",".join(f"{v:.10g}" for v in r) for r in rows)
            + "\n"
        )


def read_log(path, name: str) -> Log:
    """A log CSV (columns t, tau1, tau2, q1, q2, optional dq1, dq2); errors name the problem."""
    from pathlib import Path

    path = Path(path)
    if not path.is_file():
        raise IdentificationError(f"{path}: no such file")
    lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
    if len(lines) < 2:
        raise IdentificationError(f"{path}: no data rows")
    header = [h.strip() for h in lines[0].split(",")]
    missing = [c for c in LOG_COLUMNS[:5] if c not in header]
    if missing:
        raise IdentificationError(
            f"{path}: missing column(s) {', '.join(missing)} (need t,tau1,tau2,q1,q2[,dq1,dq2]; got {','.join(header)})"
        )
    try:
        data = np.array([[float(c) for c in ln.split(",")] for ln in lines[1:]])
    except ValueError:
        raise IdentificationError(f"{path}: a value is not a number") from None
    if data.ndim != 2 or data.shape[1] != len(header):
        raise IdentificationError(f"{path}: rows do not all have {len(header)} values")
    col = {h: data[:, i] for i, h in enumerate(header)}
    qdot = np.column_stack([col["dq1"], col["dq2"]]) if "dq1" in col and "dq2" in col else None
    log = Log(
        name,
        col["t"],
        np.column_stack([col["tau1"], col["tau2"]]),
        np.column_stack([col["q1"], col["q2"]]),
        qdot,
    )
    from .fits import check_log

    check_log(log.t, log.q, log.tau, str(path))
    return log


def run_plan(plan: Plan, arm, model_arm: ArmParams, model_friction: DahlParams, limits: ExperimentLimits, seed=None,
             progress: bool = True) -> Log:  # fmt: skip
    """Run one plan on ``arm`` (an :class:`~dahl_gym.arm.Arm`) through ``run_trial``; return its log."""
    from ..runner import run_trial

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=plan.q_ref.shape[0] - 1, desc=f"{plan.name}" + (f" joint {plan.joint + 1}" if plan.joint is not None else ""),
                   unit="ms", file=sys.stderr, leave=False, mininterval=0.5)  # fmt: skip
    loop = ExperimentLoop(plan, model_arm, model_friction, limits, progress=bar)
    try:
        trial = run_trial(loop, arm, duration=(plan.q_ref.shape[0] - 1) * arm.dt, seed=seed,
                          reference=(plan.w_ref, plan.a_ref))  # fmt: skip
    finally:
        if bar is not None:
            bar.close()
    steps = trial.torque.shape[0]
    return Log(plan.name, trial.t[:steps], trial.torque[:, 0].copy(), trial.q_measured[:steps, 0].copy(),
               trial.qdot_measured[:steps, 0].copy(), plan.joint, plan)  # fmt: skip
