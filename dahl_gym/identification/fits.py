"""The fits: steady friction curve, presliding stiffness, rigid-body base parameters.

Each fit takes plain arrays (a log: t (N,) s, q (N, 2) rad, tau (N, 2) Nm, the torque
held over the period that starts at t), so a log recorded elsewhere and the experiments
run here go through the same code. Every estimate comes with its standard error and a
95 % interval from Student's t (``scipy.stats``); docs/identification.md gives the
models and why each uncertainty is computed as it is.

* Velocity and acceleration: q through a zero-phase 4th-order Butterworth low-pass
  (``scipy.signal.butter`` + ``filtfilt``, :data:`FILTER_CUTOFF` Hz), then central
  differences. The torque goes through the same filter, so both sides of the dynamics
  see the same (zero) phase and the same attenuation.
* Rigid body: ``tau - f(q path) = Y(q, qdot, qddot) theta``, theta = (inertia_11,
  inertia_22, coupling, gravity_moment_1, gravity_moment_2), weighted least squares
  (weights 1/sigma_j^2 per joint from a first ordinary fit, then a soft-l1 robust loss),
  covariance by Newey-West (the filtered residuals are correlated in time), on samples
  decimated to 100 Hz; each joint's rows slower than 2 vs left out; nuisance columns for a
  position-dependent Coulomb level, a Coulomb and a viscous correction.
* Friction: per plateau the mean of ``tau - Y theta`` on its steady part (standard error
  by batch means), then ``f(v) = fc± (1 + (r - 1) exp(-(v/vs)^2)) sgn v + fv v`` by
  weighted least squares (``scipy.optimize.least_squares``); Stribeck (r, vs) only when
  an F-test says the data show it. Errors scaled by the Birge ratio when chi^2/dof > 1.
* Presliding: ``tau - Y theta = sigma0 z + sigma1 zdot + fv qdot``, z the Dahl bristle along
  the measured displacement (exact in displacement form) with the identified fc±; sigma0,
  sigma1 and the initial bristle z0 by ``least_squares``, Newey-West covariance; sigma1
  is reported only when resolved (its 95 % interval excludes 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from ..extras import needs
from ..friction import _bristle_relaxed
from ..params import SAMPLE_PERIOD

#: Zero-phase low-pass of q and tau for the rigid-body fit, Hz (the excitation reaches 3 Hz).
FILTER_CUTOFF = 10.0
#: Newey-West lags on the 100 Hz decimated residuals (0.3 s).
HAC_LAGS = 30
#: Travel discarded at the start of each plateau so the bristle is saturated, rad.
SETTLE_TRAVEL = 0.008
#: A plateau's smoothed velocity stays within this fraction (+ 0.003 rad/s) of its level.
PLATEAU_TOLERANCE = 0.08
#: At least this many plateaus per joint and direction.
MIN_PLATEAUS = 12
#: Shortest steady part kept, s.
MIN_STEADY = 0.2
#: Zero-phase low-pass of the presliding fit, Hz (above the elbow's ~75 Hz bristle resonance, so both sides keep it).
PRESLIDING_CUTOFF = 100.0
#: A presliding log whose joint travelled more than this (rad) slid: not presliding.
PRESLIDING_MAX_TRAVEL = 0.005
#: Stribeck is kept when the F-test p-value is below this.
STRIBECK_P = 1e-3


class IdentificationError(ValueError):
    """Data the fits cannot use (too few plateaus, a joint that never slid, ...); names the problem."""


def _scipy():
    with needs("identification needs scipy", "identify"):
        import scipy.optimize
        import scipy.signal
        import scipy.stats
    return scipy


@dataclass(frozen=True)
class Fit:
    """Estimates of one fit: names, values, standard errors, 95 % intervals, degrees of freedom."""

    names: tuple[str, ...]
    value: np.ndarray
    se: np.ndarray
    dof: int
    extra: dict = field(default_factory=dict)

    @property
    def ci95(self) -> np.ndarray:
        """(p, 2) intervals ``value ± t_0.975(dof) se``."""
        t = float(_scipy().stats.t.ppf(0.975, max(self.dof, 1)))
        return np.column_stack([self.value - t * self.se, self.value + t * self.se])

    def __getitem__(self, name: str) -> float:
        return float(self.value[self.names.index(name)])


def _summary(names, theta, cov, dof, **extra) -> Fit:
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    return Fit(tuple(names), np.asarray(theta, dtype=np.float64), se, int(dof), extra)


def newey_west(scores: np.ndarray, lags: int) -> np.ndarray:
    """Newey-West (Bartlett) estimate of ``sum_t,s g_t g_s'`` from per-sample scores (N, p)."""
    meat = scores.T @ scores
    for lag in range(1, min(lags, scores.shape[0] - 1) + 1):
        gamma = scores[lag:].T @ scores[:-lag]
        meat += (1.0 - lag / (lags + 1.0)) * (gamma + gamma.T)
    return meat


# --- signals ---------------------------------------------------------------------------
def filtered_motion(q: np.ndarray, tau: np.ndarray, dt: float, cutoff: float = FILTER_CUTOFF):
    """q (N, 2) rad, tau (N, 2) Nm -> q_f, qdot, qddot, tau_f, each (N, 2): zero-phase filtered.

    4th-order Butterworth at ``cutoff`` Hz forward and back (``filtfilt``), then central
    differences (``np.gradient``) for the velocity and acceleration.
    """
    sp = _scipy()
    b, a = sp.signal.butter(4, cutoff, fs=1.0 / dt)
    q_f = sp.signal.filtfilt(b, a, q, axis=0)
    tau_f = sp.signal.filtfilt(b, a, tau, axis=0)
    qdot = np.gradient(q_f, dt, axis=0)
    qddot = np.gradient(qdot, dt, axis=0)
    # the torque of row k is held over [t_k, t_k + h): compare it with the motion at the
    # middle of that period (at 2 rad/s half a period is 1 mrad, 0.01 Nm of shoulder gravity)
    q_f, qdot, qddot = (
        np.concatenate([0.5 * (x[:-1] + x[1:]), x[-1:]]) for x in (q_f, qdot, qddot)
    )
    return q_f, qdot, qddot, tau_f


def regressor(
    q: np.ndarray, qdot: np.ndarray, qddot: np.ndarray, gravity: float = 9.81
) -> np.ndarray:
    """Y (N, 2, 5) with ``M qddot + C qdot + g = Y theta``, theta = (inertia_11, inertia_22,
    coupling, gravity_moment_1, gravity_moment_2) (the ArmParams model, docs/physics.md)."""
    c2, s2 = np.cos(q[:, 1]), np.sin(q[:, 1])
    s1, s12 = np.sin(q[:, 0]), np.sin(q[:, 0] + q[:, 1])
    a1, a2 = qddot[:, 0], qddot[:, 1]
    v1, v2 = qdot[:, 0], qdot[:, 1]
    y = np.zeros((q.shape[0], 2, 5))
    y[:, 0, 0] = a1
    y[:, 0, 1] = a2
    y[:, 0, 2] = c2 * (2 * a1 + a2) - s2 * v2 * (2 * v1 + v2)
    y[:, 0, 3] = gravity * s1
    y[:, 0, 4] = gravity * s12
    y[:, 1, 1] = a1 + a2
    y[:, 1, 2] = c2 * a1 + s2 * v1 * v1
    y[:, 1, 4] = gravity * s12
    return y


@njit(cache=True)
def _bristle_path(q, sigma0, fc_pos, fc_neg, z0, level, out):
    """Dahl bristle (rad) along the sampled path q (N,): each sample's displacement is taken
    as monotone (exact displacement form, docs/physics.md), bound fc±/sigma0 by direction
    times ``level[k]`` (the Stribeck factor at the sample's velocity; 1 for Dahl)."""
    z = z0
    out[0] = z
    for k in range(1, q.shape[0]):
        move = q[k] - q[k - 1]
        bound = (fc_pos if move >= 0.0 else fc_neg) * level[k] / sigma0
        z = _bristle_relaxed(z, move, bound, 1.0 / bound)
        out[k] = z


def bristle_path(
    q: np.ndarray, sigma0: float, fc_pos: float, fc_neg: float, z0: float = 0.0, level=None
) -> np.ndarray:
    """The Dahl (LuGre, with ``level`` (N,) the Stribeck factor) bristle state (N,) rad along
    joint positions q (N,) rad."""
    out = np.empty(q.shape[0])
    level = np.ones(q.shape[0]) if level is None else np.ascontiguousarray(level, dtype=np.float64)
    _bristle_path(
        np.ascontiguousarray(q, dtype=np.float64),
        float(sigma0),
        float(fc_pos),
        float(fc_neg),
        float(z0),
        level,
        out,
    )
    return out


def stribeck_level(f: dict, v: np.ndarray) -> np.ndarray | None:
    """``1 + (r - 1) exp(-(v/vs)^2)`` of an identified Stribeck curve, or None without one."""
    if f.get("static_ratio", 1.0) <= 1.0:
        return None
    return 1.0 + (f["static_ratio"] - 1.0) * np.exp(-((v / f["stribeck_velocity"]) ** 2))


def friction_along_path(
    q_path: np.ndarray, qdot: np.ndarray, friction: list[dict], dt: float = SAMPLE_PERIOD
) -> np.ndarray:
    """Model friction torque (N, 2) Nm along a measured path: ``sigma0 z + sigma1 zdot + fv
    qdot`` with the bristle z along the positions ``q_path``, its bound fc±/sigma0 by
    direction times the Stribeck factor at the (filtered) velocity ``qdot`` when identified
    (LuGre's level), sigma1 when resolved."""
    out = np.empty_like(qdot)
    for j in range(2):
        f = friction[j]
        z = bristle_path(
            q_path[:, j],
            f["sigma0"],
            f["coulomb_positive"],
            f["coulomb_negative"],
            level=stribeck_level(f, qdot[:, j]),
        )
        out[:, j] = f["sigma0"] * z + f["viscous"] * qdot[:, j]
        if f.get("bristle_damping", 0.0):
            out[:, j] += f["bristle_damping"] * np.gradient(z, dt)
    return out


def check_log(t: np.ndarray, q: np.ndarray, tau: np.ndarray, what: str = "log") -> float:
    """Check a log's arrays; return its period (s). Raises IdentificationError naming the problem."""
    for name, arr in (("t", t), ("q", q), ("tau", tau)):
        if not np.all(np.isfinite(arr)):
            bad = int(
                np.flatnonzero((~np.isfinite(np.asarray(arr).reshape(len(t), -1))).any(axis=1))[0]
            )
            raise IdentificationError(
                f"{what}: NaN or inf in {name} at row {bad + 1} (t = {t[bad] if np.isfinite(t[bad]) else 'NaN'})"
            )
    if len(t) < 100:
        raise IdentificationError(f"{what}: only {len(t)} samples")
    steps = np.diff(t)
    dt = float(np.median(steps))
    if dt <= 0 or np.max(np.abs(steps - dt)) > 1e-6 * dt + 1e-12:
        k = int(np.argmax(np.abs(steps - dt)))
        raise IdentificationError(
            f"{what}: time is not uniform (median step {dt:g} s, step {steps[k]:g} s at row {k + 2}); resample the log first"
        )
    return dt


# --- rigid body ------------------------------------------------------------------------
RIGID_NAMES = ("inertia_11", "inertia_22", "coupling", "gravity_moment_1", "gravity_moment_2")


def play(q: np.ndarray, width: float) -> np.ndarray:
    """The play (backlash) operator of ``width`` rad on each column of q (N, k): ignores
    reversals smaller than the width (encoder jitter), follows larger motion."""
    out = np.array(q, dtype=np.float64, copy=True)
    half = 0.5 * width
    for k in range(1, out.shape[0]):
        out[k] = np.minimum(np.maximum(out[k - 1], q[k] - half), q[k] + half)
    return out


def _mid(q: np.ndarray) -> np.ndarray:
    """Positions at the middle of each held period (the last row repeated)."""
    return np.concatenate([0.5 * (q[:-1] + q[1:]), q[-1:]])


def rigid_body_data(
    t, q, tau, friction, gravity=9.81, edge=0.5, decimate=10, path_play: float = 0.0
):
    """(Y (M, 2, 5), y (M, 2)) of the rigid-body fit: filtered signals, friction removed,
    filter edges cut, decimated to ``1/(decimate dt)``.

    The friction is ``sigma0 z + fv qdot`` with z along the raw encoder path at the middle of
    each period (a low-passed path rounds the reversals, where z moves fastest), through a
    play operator of ``path_play`` rad when given (the sensitivity to encoder jitter)."""
    dt = check_log(t, q, tau, "rigid-body log")
    q_f, qdot, qddot, _ = filtered_motion(q, tau, dt)
    sp = _scipy()
    b, a = sp.signal.butter(4, FILTER_CUTOFF, fs=1.0 / dt)
    path = _mid(q) if path_play <= 0 else play(_mid(q), path_play)
    # friction along the path, then the same zero-phase filter as the torque
    tau_rigid = sp.signal.filtfilt(b, a, tau - friction_along_path(path, qdot, friction), axis=0)
    keep = slice(int(edge / dt), len(t) - int(edge / dt), decimate)
    Y = regressor(q_f[keep], qdot[keep], qddot[keep], gravity)
    weight = np.ones((len(t), 2))
    if SLOW_EXCLUDE > 0:
        for j in range(2):
            vs = (
                friction[j].get("stribeck_velocity", 0.0)
                if friction[j].get("static_ratio", 1.0) > 1.0
                else 0.0
            )
            v_min = SLOW_EXCLUDE * max(vs, SLOW_FLOOR)
            # that joint's equation is left out (its row zeroed) near each reversal
            slow = np.abs(qdot[:, j]) < v_min
            weight[slow, j] = 0.0
    Y = Y * weight[keep][:, :, None]
    y_out = tau_rigid[keep] * weight[keep]
    if not POSITION_HARMONICS:
        return Y, y_out
    # nuisance: a Coulomb level that varies with position, (z / z_ss) (a sin kq + b cos kq),
    # k = 1..POSITION_HARMONICS per joint, through the same filter
    cols = []
    for j in range(2):
        f = friction[j]
        shape = (
            f["sigma0"]
            * bristle_path(path[:, j], f["sigma0"], f["coulomb_positive"], f["coulomb_negative"])
            / (0.5 * (f["coulomb_positive"] + f["coulomb_negative"]))
        )
        for k in range(1, POSITION_HARMONICS + 1):
            for trig in (np.sin, np.cos):
                col = np.zeros((len(t), 2))
                col[:, j] = shape * trig(k * q_f[:, j])
                cols.append(sp.signal.filtfilt(b, a, col, axis=0)[keep])
        if FRICTION_REFIT:
            for c in (shape, qdot[:, j]):
                col = np.zeros((len(t), 2))
                col[:, j] = c
                cols.append(sp.signal.filtfilt(b, a, col, axis=0)[keep])
    X = np.stack(cols, axis=-1) * weight[keep][:, :, None]
    return np.concatenate([Y, X], axis=-1), y_out


#: Harmonics per revolution of the position-dependent Coulomb level the rigid-body fit
#: absorbs as a nuisance (0: none).
POSITION_HARMONICS = 4
#: The rigid-body fit also carries, per joint, a Coulomb level and a viscous coefficient
#: correction (the bristle shape z/z_ss and qdot, through the same filter): the plateaus'
#: friction, measured near q = 0 and at a different time of the warm-up, is not exactly
#: the friction along the excitation. The viscous correction, with its standard error, is
#: combined with the plateaus' fv (report.fit_all).
FRICTION_REFIT = True
#: The rigid-body fit leaves out each joint's rows where its (filtered) speed is below
#: SLOW_EXCLUDE x its Stribeck velocity (SLOW_FLOOR rad/s when none was identified): near a
#: reversal the friction removal is least certain (the Stribeck transition, the bristle
#: damping, presliding), and at 2 vs the Stribeck factor exp(-(v/vs)^2) is below 2 %.
SLOW_EXCLUDE = 2.0
SLOW_FLOOR = 0.02
#: Robust loss of the weighted rigid-body fit (soft-l1, as scipy.optimize.least_squares
#: names it, solved by reweighted least squares) and its scale in units of each joint's
#: residual sigma (1.5: about Huber's usual 1.345); the outliers are the spikes the
#: friction removal leaves where its model is wrong. None: plain weighted least squares.
ROBUST_LOSS = "soft_l1"
ROBUST_SCALE = 1.5


#: Width of the play operator of the path-sensitivity refit, in encoder counts (estimated
#: from the log: the smallest position step).
PATH_PLAY_COUNTS = 2.0


def encoder_step(q: np.ndarray) -> float:
    """The smallest nonzero position step in a log (the encoder's resolution), rad."""
    d = np.abs(np.diff(q, axis=0)).ravel()
    d = d[d > 1e-12]
    return float(np.quantile(d, 0.01)) if d.size else 0.0


def fit_rigid_body_log(t, q, tau, friction, gravity: float = 9.81) -> Fit:
    """The rigid-body fit of a log with its systematic term: the fit is repeated with the
    bristle path through a play of :data:`PATH_PLAY_COUNTS` encoder counts; half the change
    of each estimate is added to its standard error in quadrature (the friction removal is
    uncertain at the encoder's resolution, and periodic excitation repeats that error)."""
    Y, y = rigid_body_data(t, q, tau, friction, gravity)
    fit = fit_rigid_body(Y, y)
    width = PATH_PLAY_COUNTS * encoder_step(q)
    if width <= 0:
        return fit
    Y2, y2 = rigid_body_data(t, q, tau, friction, gravity, path_play=width)
    other = fit_rigid_body(Y2, y2)
    systematic = 0.5 * np.abs(other.value - fit.value)
    se = np.sqrt(fit.se**2 + systematic**2)
    return Fit(
        fit.names,
        fit.value,
        se,
        fit.dof,
        {**fit.extra, "path_systematic_se": systematic.tolist(), "path_play_rad": width},
    )


def _robust_lstsq(
    X: np.ndarray, b: np.ndarray, theta: np.ndarray, iterations: int = 50
) -> np.ndarray:
    """The soft-l1 M-estimate (``scipy.optimize.least_squares``'s ``loss="soft_l1"``: rho(s) =
    2 (sqrt(1 + s) - 1) of s = (r/c)^2, c = :data:`ROBUST_SCALE`) of ``X theta = b``, by
    iteratively reweighted least squares (weights 1/sqrt(1 + (r/c)^2)) from ``theta``; the
    rows are already scaled to unit residual sigma."""
    for _ in range(iterations):
        r = X @ theta - b
        w = np.sqrt(1.0 / np.sqrt(1.0 + (r / ROBUST_SCALE) ** 2))
        new = np.linalg.lstsq(X * w[:, None], b * w, rcond=None)[0]
        done = np.all(np.abs(new - theta) <= 1e-9 * (np.abs(theta) + 1e-12))
        theta = new
        if done:
            break
    return theta


def fit_rigid_body(Y: np.ndarray, y: np.ndarray, lags: int = HAC_LAGS) -> Fit:
    """Weighted least squares of ``y = Y theta`` (both joints' rows; soft-l1 robust with
    :data:`ROBUST_LOSS`), Newey-West covariance (the sandwich at the robust estimate)."""
    n, p = Y.shape[0], Y.shape[2]
    if n < 50:
        raise IdentificationError(f"rigid-body log: only {n} usable samples after filtering")
    X, b = Y.reshape(-1, p), y.reshape(-1)
    theta0 = np.linalg.lstsq(X, b, rcond=None)[0]
    resid0 = y - Y @ theta0
    sigma = np.sqrt(np.mean(resid0**2, axis=0)) + 1e-12
    w = 1.0 / sigma**2  # per joint
    Xw = (Y * np.sqrt(w)[None, :, None]).reshape(-1, p)
    bw = (y * np.sqrt(w)[None, :]).reshape(-1)
    if np.linalg.matrix_rank(Xw[:, :5]) < 5:
        raise IdentificationError(
            "rigid-body log: the motion does not excite all five base parameters (rank-deficient regressor)"
        )
    theta = np.linalg.lstsq(Xw, bw, rcond=None)[0]
    if ROBUST_LOSS:
        theta = _robust_lstsq(Xw, bw, theta)
    resid = y - Y @ theta
    bread = np.linalg.pinv(Xw.T @ Xw)
    scores = np.einsum("njp,nj->np", Y * w[None, :, None], resid)  # per time sample
    cov = bread @ newey_west(scores, lags) @ bread * (2 * n) / (2 * n - p)
    return _summary(RIGID_NAMES, theta[:5], cov[:5, :5], n - p, rms=np.sqrt(np.mean(resid**2, axis=0)).tolist(),
                    weights_sigma=sigma.tolist(), nuisance=theta[5:].tolist(),
                    nuisance_se=np.sqrt(np.maximum(np.diag(cov)[5:], 0.0)).tolist())  # fmt: skip


# --- friction plateaus -----------------------------------------------------------------
@dataclass(frozen=True)
class Plateau:
    """The steady part of one constant-velocity plateau of ``joint`` (0 or 1)."""

    joint: int
    start: int  # sample indices of the steady part [start, stop)
    stop: int
    velocity: float  # rad/s, mean (travel / time)
    torque: float = math.nan  # Nm, mean friction torque (rigid-body terms removed)
    se: float = math.nan  # Nm, its standard error (batch means)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of the True runs of a boolean array."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return list(zip(edges[::2], edges[1::2]))


def find_plateaus(
    t, q, tau, settle_travel: float = SETTLE_TRAVEL, min_steady: float = MIN_STEADY
) -> list[Plateau]:
    """Constant-velocity plateaus of each joint (the other joint still) in a friction log.

    A plateau: a stretch of one-signed motion where the smoothed velocity stays within
    8 % (+ 0.003 rad/s) of one level (the longest such stretch) for at least 0.3 s; its steady part starts after
    ``settle_travel`` rad of travel (and 0.1 s) and ends 0.05 s before the plateau does.
    """
    dt = check_log(t, q, tau, "friction log")
    q_f, qdot, _, _ = filtered_motion(q, tau, dt, cutoff=5.0)
    out = []
    for j in range(2):
        v, other = qdot[:, j], np.abs(qdot[:, 1 - j])
        for sign in (1.0, -1.0):
            moving = (sign * v > 1e-3) & (other < 0.05 + 0.1 * np.abs(v))
            for a, b in _runs(moving):
                if (b - a) * dt < 0.3:
                    continue
                seg = sign * v[a:b]
                # the plateau: the level (among the run's quantiles) held longest within
                # PLATEAU_TOLERANCE + 0.003 rad/s (a move merged into the run is never flat that long)
                best = (0, 0)
                for level in np.quantile(seg, np.linspace(0.05, 0.95, 19)):
                    for s, e in _runs(np.abs(seg - level) <= PLATEAU_TOLERANCE * level + 0.003):
                        if e - s > best[1] - best[0]:
                            best = (s, e)
                runs = [(a + best[0], a + best[1])] if (best[1] - best[0]) * dt >= 0.3 else []
                for s, e in runs:
                    travel = np.abs(q[s:e, j] - q[s, j])
                    first = s + max(int(np.searchsorted(travel, settle_travel)), int(0.1 / dt))
                    last = e - int(0.05 / dt)
                    if (last - first) * dt < min_steady:
                        continue
                    vel = (q[last - 1, j] - q[first, j]) / ((last - 1 - first) * dt)
                    out.append(Plateau(j, first, last, float(vel)))
    return out


def plateau_means(
    plateaus: list[Plateau],
    t,
    q,
    tau,
    arm_theta: np.ndarray,
    gravity: float = 9.81,
    batches: int = 10,
):
    """Each plateau with its mean friction torque: ``tau`` minus the rigid-body terms (Y theta
    with the given base parameters) averaged over the steady part; SE by batch means."""
    dt = float(t[1] - t[0])
    # No low-pass here (its ringing after the plan's corners would leak into the means):
    # gravity and Coriolis at the middle of each held period from the raw encoder, the
    # inertia term from the plateau's mean acceleration (its velocity change over its time).
    q_mid = np.concatenate([0.5 * (q[:-1] + q[1:]), q[-1:]])
    qdot = np.concatenate([np.diff(q, axis=0) / dt, np.zeros((1, 2))])
    Y = regressor(q_mid, qdot, np.zeros_like(q), gravity)
    out = []
    for p in plateaus:
        edge = max(1, min(50, (p.stop - p.start) // 10))
        v_start = (q[p.start + edge] - q[p.start]) / (edge * dt)
        v_end = (q[p.stop - 1] - q[p.stop - 1 - edge]) / (edge * dt)
        acc = (v_end - v_start) / ((p.stop - p.start - edge) * dt)
        middle = (p.start + p.stop) // 2
        at = q_mid[middle : middle + 1]
        inertia = (regressor(at, np.zeros((1, 2)), acc[None, :], gravity) - regressor(at, np.zeros((1, 2)), np.zeros((1, 2)), gravity))[
            0, p.joint] @ arm_theta  # fmt: skip
        r = tau[p.start : p.stop, p.joint] - Y[p.start : p.stop, p.joint] @ arm_theta - inertia
        chunks = np.array_split(r, batches)
        means = np.array([c.mean() for c in chunks])
        se = float(means.std(ddof=1) / math.sqrt(batches))
        # floor: the DAC / numerical resolution of a mean torque (a noise-free simulator
        # gives plateaus that are exactly constant)
        out.append(Plateau(p.joint, p.start, p.stop, p.velocity, float(r.mean()), max(se, 1e-5)))
    return out


FRICTION_NAMES = ("coulomb_positive", "coulomb_negative", "viscous")
STRIBECK_NAMES = ("static_ratio", "stribeck_velocity")


def _friction_model(theta, v):
    fc_pos, fc_neg, fv = theta[:3]
    level = np.where(v > 0, fc_pos, fc_neg)
    if len(theta) > 3:
        ratio, vs = theta[3], theta[4]
        level = level * (1.0 + (ratio - 1.0) * np.exp(-((v / vs) ** 2)))
    return np.sign(v) * level + fv * v


def fit_friction_curve(plateaus: list[Plateau], joint: int, stribeck: bool | None = None) -> Fit:
    """Fit fc+, fc-, fv (and Stribeck r, vs when the data show them) for ``joint`` (0/1).

    stribeck: None = decide by an F-test (p < :data:`STRIBECK_P`, r > 1 by more than two
    standard errors, vs within the measured speeds); True/False = force.
    """
    sp = _scipy()
    mine = [p for p in plateaus if p.joint == joint]
    n_pos = sum(p.velocity > 0 for p in mine)
    n_neg = sum(p.velocity < 0 for p in mine)
    speeds = np.array([abs(p.velocity) for p in mine])
    if n_pos < MIN_PLATEAUS or n_neg < MIN_PLATEAUS:
        if not mine:
            raise IdentificationError(
                f"friction log: joint {joint + 1} never left presliding (no plateau of steady sliding found)"
            )
        raise IdentificationError(
            f"friction log: too few plateaus for joint {joint + 1}: {n_pos} forward, {n_neg} backward (need >= {MIN_PLATEAUS} each; "
            f"found at |v| = {', '.join(f'{abs(p.velocity):.3g}' for p in sorted(mine, key=lambda p: (p.velocity < 0, abs(p.velocity))))} rad/s). "
            "A plateau is lost when its velocity is not steady (stick-slip where the Stribeck curve falls steeply, a torque or "
            "speed limit): record more speeds, or a stiffer velocity loop"
        )
    v = np.array([p.velocity for p in mine])
    f = np.array([p.torque for p in mine])
    se = np.array([p.se for p in mine])
    X = np.column_stack([(v > 0).astype(float), -(v < 0).astype(float), v])
    theta_lin = np.linalg.lstsq(X / se[:, None], f / se, rcond=None)[0]

    def residual(theta):
        return (_friction_model(theta, v) - f) / se

    def solve(theta0, bounds):
        res = sp.optimize.least_squares(
            residual, theta0, bounds=bounds, x_scale="jac", method="trf"
        )
        return res.x, res.jac, float(np.sum(res.fun**2))

    lin_bounds = ([1e-6, 1e-6, 0.0], [np.inf, np.inf, np.inf])
    th3, J3, rss3 = solve(np.maximum(theta_lin, 1e-3), lin_bounds)
    n = len(v)
    choice, theta, J, rss = "coulomb-viscous", th3, J3, rss3
    p_value = None
    if stribeck is not False:
        vmin, vmax = speeds.min(), speeds.max()
        st_bounds = ([1e-6, 1e-6, 0.0, 1.0, vmin / 4], [np.inf, np.inf, np.inf, 5.0, vmax])
        start = np.clip(np.concatenate([th3 * [0.9, 0.9, 1.0], [1.3, max(3 * vmin, 0.02)]]),
                        np.array(st_bounds[0]) + 1e-9, np.array(st_bounds[1]) - 1e-9)  # fmt: skip
        th5, J5, rss5 = solve(start, st_bounds)
        F = ((rss3 - rss5) / 2) / max(rss5 / (n - 5), 1e-300)
        p_value = float(sp.stats.f.sf(F, 2, n - 5))
        cov5 = np.linalg.pinv(J5.T @ J5) * max(1.0, rss5 / (n - 5))
        ratio_se = math.sqrt(max(cov5[3, 3], 0.0))
        shows = p_value < STRIBECK_P and th5[3] - 1.0 > 2 * ratio_se and vmin / 2 < th5[4] < vmax
        if stribeck or (stribeck is None and shows):
            choice, theta, J, rss = "coulomb-viscous-stribeck", th5, J5, rss5
    p = len(theta)
    chi2 = rss / (n - p)
    cov = np.linalg.pinv(J.T @ J) * max(1.0, chi2)  # Birge ratio: model error widens the intervals
    names = FRICTION_NAMES + (STRIBECK_NAMES if p == 5 else ())
    return _summary(names, theta, cov, n - p, model=choice, chi2_per_dof=chi2, stribeck_p_value=p_value,
                    plateaus=n, forward=n_pos, backward=n_neg)  # fmt: skip


# --- presliding ------------------------------------------------------------------------
def fit_presliding(
    t, q, tau, joint: int, arm_theta, friction: dict, gravity: float = 9.81, lags: int = 100
) -> Fit:
    """sigma0 (and sigma1 when resolved) of ``joint`` from a presliding log.

    The joint's torque minus its rigid-body terms is fitted by ``sigma0 z + sigma1 zdot +
    fv qdot`` with z the Dahl bristle along the measured displacement (fc± from the
    friction fit, the Stribeck level if identified), z0 a nuisance parameter.
    """
    sp = _scipy()
    dt = check_log(t, q, tau, "presliding log")
    # torque and motion through the same zero-phase filter; the bristle from the filtered
    # path too (encoder jitter of a count would otherwise walk a Dahl bristle towards 0)
    q_f, qdot, qddot, tau_f = filtered_motion(q, tau, dt, cutoff=PRESLIDING_CUTOFF)
    Y = regressor(q_f, qdot, qddot, gravity)
    r = tau_f[:, joint] - Y[:, joint] @ arm_theta - friction["viscous"] * qdot[:, joint]
    qj = q_f[:, joint]
    ratio = friction.get("static_ratio", 1.0)  # presliding is at v << vs: the level is fs = r fc
    fc_pos, fc_neg = friction["coulomb_positive"] * ratio, friction["coulomb_negative"] * ratio
    travel = qj.max() - qj.min()
    if travel < 2e-6:
        raise IdentificationError(
            f"presliding log: joint {joint + 1} did not move (travel {travel:.2g} rad)"
        )
    if travel > PRESLIDING_MAX_TRAVEL:
        raise IdentificationError(
            f"presliding log: joint {joint + 1} slid ({travel:.3g} rad of travel): the torque exceeded breakaway; use smaller amplitudes"
        )
    edge = int(0.05 / dt)
    sl = slice(edge, len(t) - edge)

    def residual(theta):
        sigma0, sigma1, z0 = theta
        z = bristle_path(qj, sigma0, fc_pos, fc_neg, z0)
        zdot = np.gradient(z, dt)
        return (sigma0 * z + sigma1 * zdot - r)[sl]

    sigma0_start = np.std(r) / max(np.std(qj - qj.mean()), 1e-9)
    sigma0_start = float(np.clip(sigma0_start, 10.0, 1e7)) if np.isfinite(sigma0_start) else 1000.0
    res = sp.optimize.least_squares(residual, [sigma0_start, 0.0, 0.0], x_scale=[sigma0_start, 1.0, 1e-4],
                                    bounds=([1.0, -np.inf, -np.inf], [np.inf, np.inf, np.inf]))  # fmt: skip
    J, e = res.jac, res.fun
    m = len(e)
    step = 10  # decimate the scores like the rigid-body fit; the lags cover the correlation
    bread = np.linalg.pinv(J.T @ J)
    scores = (J * e[:, None]).reshape(-1, 3)
    block = scores[: (m // step) * step].reshape(-1, step, 3).sum(axis=1)
    cov = bread @ newey_west(block, lags // step + 1) @ bread * m / (m - 3)
    fit = _summary(("sigma0", "bristle_damping", "bristle_start"), res.x, cov, m // step - 3,
                   rms=float(np.sqrt(np.mean(e**2))), travel=float(travel))  # fmt: skip
    return fit


# --- motor ripple (cogging): a nuisance the rigid-body fit must not absorb ----------------
RIPPLE_PERIODS = (
    8,
    128,
)  # candidate periods per revolution (lower orders alias gravity and position-dependent friction)
RIPPLE_P = 1e-3
#: Low-pass of the acceleration whose inertia torque is removed before the cogging search, Hz
#: (the presliding fit's filter).
RIPPLE_ACCEL_CUTOFF = PRESLIDING_CUTOFF
#: Each plateau's residual loses its own straight line in q as well as its offset: a Coulomb
#: level varying slowly with position otherwise leaks into the lowest candidates (k = 8 was
#: picked on rig-a's elbow, whose level varies twice per revolution).
RIPPLE_DETREND = True


def fit_ripple(
    plateaus: list[Plateau],
    t,
    q,
    tau,
    arm_theta,
    friction_fits,
    gravity: float = 9.81,
    min_speed: float = 0.3,
) -> list:
    """Per joint the cogging ``a sin(k q) + b cos(k q)`` (Nm, k periods per revolution) in the
    plateau residuals (torque minus gravity and the fitted friction curve) of the plateaus
    faster than ``min_speed`` (enough travel to see it); None where the data show none.

    The residual is the torque minus the rigid-body terms with the measured acceleration
    (zero-phase low-pass at :data:`RIPPLE_ACCEL_CUTOFF` Hz: the stiff loop's response to the
    cogging, whose frequency k v / 2 pi reaches 15 Hz at 2 rad/s, is the arm's own inertia
    torque). Each plateau's own offset is removed from the residual *and* from the sin/cos
    columns (Frisch-Waugh; demeaning only the residual biases the search over k), and so is
    its straight line in q (:data:`RIPPLE_DETREND`). k is the candidate in
    :data:`RIPPLE_PERIODS` that explains most of the remaining variance; it is kept when
    an F-test against no ripple gives p < :data:`RIPPLE_P` (Bonferroni over the candidates).
    """
    sp = _scipy()
    dt = float(t[1] - t[0])
    q_mid = _mid(q)
    qdot = np.concatenate([np.diff(q, axis=0) / dt, np.zeros((1, 2))])
    if RIPPLE_ACCEL_CUTOFF:
        # the loop's response to the cogging: the arm's own inertia torque at the cogging
        # frequencies (k v / 2 pi reaches 15 Hz at 2 rad/s, near the stiff loop's resonance)
        _, _, qddot, _ = filtered_motion(q, tau, dt, cutoff=RIPPLE_ACCEL_CUTOFF)
    else:
        qddot = np.zeros_like(q)
    Y = regressor(q_mid, qdot, qddot, gravity)
    out = []
    for j in range(2):
        fit = friction_fits[j]
        rows = [p for p in plateaus if p.joint == j and abs(p.velocity) >= min_speed]
        if fit is None or len(rows) < 2:
            out.append(None)
            continue
        idx = np.concatenate([np.arange(p.start, p.stop) for p in rows])
        r = np.concatenate([tau[p.start : p.stop, j] - Y[p.start : p.stop, j] @ arm_theta - _friction_model(fit.value, np.array([p.velocity]))[0]
                            for p in rows])  # fmt: skip
        offsets = np.concatenate([np.full(p.stop - p.start, i) for i, p in enumerate(rows)])
        angle = q_mid[idx, j]
        step = 5
        angle, r, offsets = angle[::step], r[::step], offsets[::step]
        counts = np.bincount(offsets)

        groups = [np.flatnonzero(offsets == i) for i in range(len(counts))]

        def demean(x):  # each plateau's own offset (and, with RIPPLE_DETREND, slope in q) removed
            x = np.array(x, dtype=np.float64).reshape(len(offsets), -1)
            for g in groups:
                basis = np.ones((len(g), 1))
                if RIPPLE_DETREND:
                    basis = np.column_stack([basis, angle[g] - angle[g].mean()])
                coef, *_ = np.linalg.lstsq(basis, x[g], rcond=None)
                x[g] -= basis @ coef
            return x

        r = demean(r)[:, 0]
        rss0 = float(r @ r)
        dof0 = len(r) - len(counts) * (2 if RIPPLE_DETREND else 1)
        best = None
        for k in range(RIPPLE_PERIODS[0], RIPPLE_PERIODS[1] + 1):
            X = demean(np.column_stack([np.sin(k * angle), np.cos(k * angle)]))
            coef, *_ = np.linalg.lstsq(X, r, rcond=None)
            rss = float(np.sum((r - X @ coef) ** 2))
            if best is None or rss < best[1]:
                best = (k, rss, coef)
        k, rss, coef = best
        F = ((rss0 - rss) / 2) / (rss / (dof0 - 2))
        # a search over the candidates: Bonferroni over their number
        p_value = min(
            1.0, float(sp.stats.f.sf(F, 2, dof0 - 2)) * (RIPPLE_PERIODS[1] - RIPPLE_PERIODS[0] + 1)
        )
        if p_value >= RIPPLE_P:
            out.append(None)
            continue
        out.append(
            {
                "periods": int(k),
                "sin": float(coef[0]),
                "cos": float(coef[1]),
                "amplitude": float(np.hypot(*coef)),
                "p_value": p_value,
            }
        )
    return out


def ripple_torque(q: np.ndarray, ripple: list) -> np.ndarray:
    """The fitted cogging torque (N, 2) Nm at positions q (N, 2) (zeros where none)."""
    out = np.zeros_like(q)
    for j, r in enumerate(ripple or [None, None]):
        if r is not None:
            out[:, j] = r["sin"] * np.sin(r["periods"] * q[:, j]) + r["cos"] * np.cos(
                r["periods"] * q[:, j]
            )
    return out


# --- rigid body from a lab's own logs (no friction experiment) ----------------------------
#: The parameters of :func:`fit_logs`: the five base parameters, the elbow's reflected rotor
#: inertia (M22 beyond M12's constant term; joint 1's is part of inertia_11), and per joint
#: the Coulomb levels per direction and the viscous coefficient.
LOG_FRICTION_NAMES = tuple(f"joint{j}.{k}" for j in (1, 2) for k in FRICTION_NAMES)
LOG_NAMES = RIGID_NAMES + ("rotor_inertia_2",) + LOG_FRICTION_NAMES
#: The optional constant torque per joint (a torque reading's offset, Nm) of
#: ``fit_logs(..., bias=True)``, after :data:`LOG_NAMES`.
BIAS_NAMES = ("joint1.torque_bias", "joint2.torque_bias")
#: Bristle deflection fc/sigma0 (rad) assumed for the Coulomb term of a log without a
#: presliding experiment: the paper's (1.29 / 1757 and 0.965 / 2764 Nm/rad); the bristle
#: runs along the low-passed path, so the sign change takes this much travel.
ASSUMED_DEFLECTION = (1.29 / 1757.0, 0.965 / 2764.0)
#: Rows per second of the fit (the filtered signals decimated).
LOG_RATE = 100.0
#: Moving-block bootstrap of :func:`fit_logs`: block length (s), replicates, the seed.
LOG_BLOCK_SECONDS = 1.0
LOG_BOOTSTRAP = 1000
LOG_BOOTSTRAP_SEED = 0
#: A log "does not excite" a parameter when its own fit's relative standard error
#: (bootstrap) exceeds this: the 95 % interval is wider than about +-20 %.
EXCITATION_RELATIVE_SE = 0.10
#: An isolated torque sample further than this many robust sigmas from its neighbours'
#: median is a spike (a bus glitch in a motor's reported torque) and is replaced by it.
DESPIKE_SIGMAS = 6.0
DESPIKE_FLOOR = 0.3


def despike(
    tau: np.ndarray, width: int = 5, sigmas: float = DESPIKE_SIGMAS
) -> tuple[np.ndarray, int]:
    """tau (N, 2) Nm with single-sample spikes replaced by the running median of ``width``
    samples; returns (cleaned, number replaced). A spike: further from the median than
    ``sigmas`` robust standard deviations (1.4826 MAD of tau minus its running median) and
    than :data:`DESPIKE_FLOOR` of the joint's standard deviation."""
    sp = _scipy()
    med = sp.signal.medfilt(tau, kernel_size=(width, 1))
    dev = tau - med
    mad = 1.4826 * np.median(np.abs(dev - np.median(dev, axis=0)), axis=0)
    # floor: a quantised torque (a few counts) has a MAD near 0; a spike is also large
    # against the signal (DESPIKE_FLOOR of the joint's standard deviation)
    limit = np.maximum(sigmas * mad, DESPIKE_FLOOR * np.std(tau, axis=0)) + 1e-12
    spike = np.abs(dev) > limit
    return np.where(spike, med, tau), int(spike.sum())


def log_rows(
    t,
    q,
    tau,
    cutoff: float = FILTER_CUTOFF,
    gravity: float = 9.81,
    rotor: bool = True,
    edge: float = 0.5,
    delay: float = 0.0,
    bias: bool = False,
):
    """(X (M, 2, p), y (M, 2)) of :func:`fit_logs` for one log (uniform t (N,) s, q (N, 2) rad,
    tau (N, 2) Nm): q and tau through the zero-phase low-pass at ``cutoff`` Hz (central
    differences for qdot, qddot), the Coulomb columns from the Dahl bristle along the
    filtered path (:data:`ASSUMED_DEFLECTION`) split by sign, the filter's edges cut,
    decimated to :data:`LOG_RATE`. Columns in :data:`LOG_NAMES` order (without the rotor
    column when ``rotor`` is False).

    ``delay`` (s): the time alignment of torque and motion: the motion at t is paired with
    the torque logged at ``t + delay`` (linear interpolation; negative: the torque is
    logged ahead of the motion it causes). Must be under ``edge`` in magnitude (the rows
    it would shift in from beyond the log are cut with the filter's edges); 0 leaves the
    torque as logged. ``bias``: a constant column per joint after those (:data:`BIAS_NAMES`)."""
    dt = check_log(t, q, tau, "rigid-body log")
    if delay:
        if not abs(delay) < edge:
            raise IdentificationError(
                f"rigid-body log: delay {delay:g} s must be shorter than the cut edge {edge:g} s"
            )
        tau = np.stack([np.interp(t + delay, t, tau[:, j]) for j in range(2)], axis=1)
    q_f, qdot, qddot, tau_f = filtered_motion(q, tau, dt, cutoff)
    sp = _scipy()
    b, a = sp.signal.butter(4, cutoff, fs=1.0 / dt)
    n = len(t)
    cols = [regressor(q_f, qdot, qddot, gravity)]
    if rotor:
        col = np.zeros((n, 2, 1))
        col[:, 1, 0] = qddot[:, 1]
        cols.append(col)
    for j in range(2):
        s = bristle_path(q_f[:, j], 1.0 / ASSUMED_DEFLECTION[j], 1.0, 1.0) / ASSUMED_DEFLECTION[j]
        s = sp.signal.filtfilt(b, a, s)
        for c in (np.maximum(s, 0.0), np.minimum(s, 0.0), qdot[:, j]):
            col = np.zeros((n, 2, 1))
            col[:, j, 0] = c
            cols.append(col)
    for j in range(2) if bias else ():
        col = np.zeros((n, 2, 1))
        col[:, j, 0] = 1.0
        cols.append(col)
    step = max(1, int(round(1.0 / (LOG_RATE * dt))))
    keep = slice(int(edge / dt), n - int(edge / dt), step)
    return np.concatenate(cols, axis=-1)[keep], tau_f[keep]


def _stack(rows: list, weights: list | None):
    """The rows of several logs stacked, each log's scaled by its weight (None: as they are)."""
    if weights is None:
        return np.concatenate([r[0] for r in rows]), np.concatenate([r[1] for r in rows])
    X = np.concatenate([r[0] * w for r, w in zip(rows, weights)])
    return X, np.concatenate([r[1] * w for r, w in zip(rows, weights)])


def log_weights(rows: list) -> list[float]:
    """Per-log row weights (one scalar each) that give every log the same total weight in a
    joint fit: sqrt(mean rows / rows of the log) (a 75 s log counts as much as a 10 s one)."""
    m = np.array([len(r[1]) for r in rows], dtype=np.float64)
    return [float(w) for w in np.sqrt(m.mean() / m)]


def _weighted(X: np.ndarray, y: np.ndarray):
    """Rows scaled by 1/sigma_j per joint (sigma from an ordinary fit): (Xw (M, 2, p), yw (M, 2), sigma (2,))."""
    p = X.shape[2]
    theta0 = np.linalg.lstsq(X.reshape(-1, p), y.reshape(-1), rcond=None)[0]
    sigma = np.sqrt(np.mean((y - X @ theta0) ** 2, axis=0)) + 1e-12
    return X / sigma[None, :, None], y / sigma[None, :], sigma


def fit_logs(parts: list, cutoff: float = FILTER_CUTOFF, gravity: float = 9.81, rotor: bool | None = None,
             names: list[str] | None = None, bootstrap: int = LOG_BOOTSTRAP, seed: int = LOG_BOOTSTRAP_SEED,
             check_excitation: bool = True, delay: float = 0.0, weight_logs: bool = False,
             between_se=None, bias: bool = False) -> Fit:  # fmt: skip
    """Rigid body, elbow rotor inertia and Coulomb/viscous friction from one or several logs
    ``parts`` [(t, q, tau), ...] fitted together (weighted least squares, the rows of every
    log stacked).

    Uncertainty (the residuals are correlated in time and the friction model is not exact,
    so ``(X'X)^-1 sigma^2`` would be far too narrow): a moving-block bootstrap over
    :data:`LOG_BLOCK_SECONDS` s blocks of every log (the blocks keep the correlation), and
    with several logs the leave-one-log-out jackknife too (the spread between logs, where
    each excites the parameters differently); each standard error is the larger of the
    two; intervals ``value +- 1.96 se``. ``rotor``: None = with several logs, keep the
    rotor column when the leave-one-log-out torque prediction is better with it; with one
    log, when its interval excludes 0 (else refit without it: rotor_inertia_2 = 0);
    True/False = force.

    ``extra``: ``excitation`` per log (its own fit's relative standard error and the
    variance inflation factor per parameter), ``warnings`` (a log that does not pin a
    parameter down: relative se > :data:`EXCITATION_RELATIVE_SE`), ``rms`` per joint.

    ``delay`` (s): the torque-motion alignment of :func:`log_rows` (the recording's, one
    for every log). ``weight_logs``: every log the same total weight (:func:`log_weights`)
    instead of every row. ``between_se`` (6,) in the units of the base parameters and
    rotor_inertia_2: a between-log standard deviation (the model error that differs
    between excitations, which no resampling within the logs fitted can see, estimated
    elsewhere, e.g. by :func:`between_log_se` on other logs of the arm), added in
    quadrature to those six standard errors; ``extra["se_between"]`` records it. ``bias``:
    fit a constant torque per joint too (a torque reading's offset; :data:`BIAS_NAMES`,
    after :data:`LOG_NAMES` in ``names``).
    """
    names = names or [f"log {i + 1}" for i in range(len(parts))]
    rows = [
        log_rows(t, q, tau, cutoff, gravity, rotor=True, delay=delay, bias=bias)
        for t, q, tau in parts
    ]
    weights = log_weights(rows) if weight_logs else None
    k_rotor = LOG_NAMES.index("rotor_inertia_2")
    without = [(np.delete(X, k_rotor, axis=2), y) for X, y in rows]
    choice, auto = None, rotor is None
    if rotor is None and len(rows) > 1:
        # several logs: keep the rotor column when it predicts the left-out logs better
        loo_on, loo_off = _leave_one_out(rows, weights), _leave_one_out(without, weights)
        rotor, choice = (
            bool(loo_on < loo_off),
            {"leave_one_log_out_rms_nm": {"with": loo_on, "without": loo_off}},
        )
    use_rotor = rotor is not False
    if not use_rotor:
        rows = without
    fit = _fit_rows(rows, bootstrap, seed, jackknife=len(rows) > 1, weights=weights)
    all_names = LOG_NAMES + (BIAS_NAMES if bias else ())
    col_names = all_names if use_rotor else tuple(n for n in all_names if n != "rotor_inertia_2")
    physical = _physical(fit["theta"], use_rotor, gravity)
    if auto and use_rotor:
        # kept only when the rigid body with it is physical (M positive definite, rotor >= 0)
        # and, from one log, when its interval excludes 0
        unresolved = len(rows) == 1 and abs(fit["theta"][k_rotor]) <= 1.96 * fit["se"][k_rotor]
        if physical or unresolved:
            out = fit_logs(parts, cutoff, gravity, False, names, bootstrap, seed, check_excitation,
                           delay, weight_logs, between_se, bias)  # fmt: skip
            out.extra["rotor_choice"] = choice
            out.extra["rotor_dropped"] = (f"with it the rigid body is not physical ({physical})" if physical
                                          else "its interval included 0")  # fmt: skip
            return out
    if physical:
        raise IdentificationError(f"rigid-body logs: the fitted rigid body is not physical ({physical}); the logs do not "
                                  "excite it enough (see the excitation warnings of each log alone), or the model misses "
                                  "what they hold")  # fmt: skip
    theta, se = fit["theta"], fit["se"]
    if not use_rotor:
        k = LOG_NAMES.index("rotor_inertia_2")
        theta, se = np.insert(theta, k, 0.0), np.insert(se, k, 0.0)
    if between_se is not None:
        between = np.asarray(between_se, dtype=np.float64)
        if between.shape != (6,) or not np.all(np.isfinite(between)) or np.any(between < 0):
            raise IdentificationError(f"between_se: need 6 finite standard deviations >= 0 (the base parameters and "
                                      f"rotor_inertia_2), got {between_se!r}")  # fmt: skip
        se = se.copy()
        se[:6] = np.sqrt(se[:6] ** 2 + between**2)
        if not use_rotor:
            se[k_rotor] = 0.0  # not fitted: rotor_inertia_2 = 0 is a choice, not an estimate
    excitation, warnings = [], []
    for name, r in zip(names, rows if check_excitation else []):
        own = _fit_rows([r], max(200, bootstrap // 5), seed, jackknife=False)
        rel = {}
        for i, pname in enumerate(col_names[: 6 if use_rotor else 5]):
            rel_se = float(own["se"][i] / max(abs(own["theta"][i]), 1e-12))
            rel[pname] = {
                "value": float(own["theta"][i]),
                "relative_se": rel_se,
                "vif": float(own["vif"][i]),
            }
            if rel_se > EXCITATION_RELATIVE_SE:
                warnings.append(f"{name} does not excite {pname}: its own fit gives {own['theta'][i]:.4g} with a relative "
                                f"standard error of {100 * rel_se:.0f} % (variance inflation {own['vif'][i]:.0f}: the "
                                f"column is {100 * (1 - 1 / max(own['vif'][i], 1)):.0f} % explained by the others)")  # fmt: skip
        excitation.append({"log": name, "parameters": rel})
    return _summary(all_names, theta, np.diag(se**2), int(sum(len(r[1]) for r in rows) * 2 - len(col_names)),
                    rms=fit["rms"], cutoff_hz=cutoff, rotor_column=use_rotor, excitation=excitation, warnings=warnings,
                    se_bootstrap=fit["se_boot"].tolist(), se_jackknife=None if fit["se_jack"] is None else fit["se_jack"].tolist(),
                    logs=names, rows=[int(len(r[1])) for r in rows], rotor_choice=choice, delay_s=delay,
                    weight_logs=weight_logs, bias=bias, se_between=None if between_se is None else np.asarray(between_se).tolist())  # fmt: skip


def between_log_se(single: list) -> np.ndarray:
    """The between-log standard deviation tau (6,) of the base parameters and
    rotor_inertia_2, from fits of single logs of one arm (:func:`fit_logs` of one log each,
    at least 3): per parameter the DerSimonian-Laird random-effects estimate, the spread of
    the single-log values beyond what their own standard errors explain, with weights
    ``w_i = 1/se_i^2``: ``tau^2 = max(0, (Q - (k - 1)) / (sum w - sum w^2 / sum w))``, ``Q =
    sum w_i (value_i - weighted mean)^2``. (The unweighted ``var - mean se^2`` would let
    one poorly excited log's large se hide the spread of the well-excited ones.) For
    ``fit_logs(..., between_se=...)`` of other logs."""
    return _random_effects_sd(single, 3, "between-log spread: need at least 3 single-log fits")


def between_session_se(per_session: list) -> np.ndarray:
    """The between-session (between-day) standard deviation (6,) of the base parameters and
    rotor_inertia_2: the same DerSimonian-Laird estimate as :func:`between_log_se`, over
    fits of each recording session's logs together (:func:`fit_logs`, at least 2; their
    standard errors include the spread between a session's logs). With two sessions it is
    ``tau^2 = max(0, (d^2 - se_1^2 - se_2^2) / 2)``, d the difference of their values: the
    variance a fit of one session cannot see, what another day would give (a motor's
    torque constant or the arm's mounting changing between days). Added in quadrature to a
    single log's errors, with the between-log term, that log's interval allows for what a
    fit on another day would give."""
    return _random_effects_sd(
        per_session, 2, "between-session spread: need fits of at least 2 sessions"
    )


def _random_effects_sd(fits_: list, minimum: int, message: str) -> np.ndarray:
    if len(fits_) < minimum:
        raise IdentificationError(f"{message}, got {len(fits_)}")
    values = np.array([f.value[:6] for f in fits_])
    se = np.array([f.se[:6] for f in fits_])
    w = 1.0 / np.maximum(se, 1e-12) ** 2
    mean = np.sum(w * values, axis=0) / np.sum(w, axis=0)
    q = np.sum(w * (values - mean) ** 2, axis=0)
    denom = np.sum(w, axis=0) - np.sum(w**2, axis=0) / np.sum(w, axis=0)
    return np.sqrt(np.maximum(0.0, (q - (len(fits_) - 1)) / np.maximum(denom, 1e-300)))


def _physical(theta: np.ndarray, rotor: bool, gravity: float) -> str:
    """'' when the fitted rigid body is a valid :class:`ArmParams` (positive inertias, M
    positive definite, rotor >= 0), else the problem."""
    from ..params import ArmParams

    values = dict(zip(RIGID_NAMES, (float(v) for v in theta[:5])))
    try:
        ArmParams(**values, gravity=gravity, rotor_inertia_2=float(theta[5]) if rotor else 0.0)
    except ValueError as exc:
        return (
            f"{exc}: "
            + ", ".join(f"{k} {v:.4g}" for k, v in values.items())
            + (f", rotor_inertia_2 {theta[5]:.4g}" if rotor else "")
        )
    return ""


def _leave_one_out(rows: list, weights: list | None = None) -> float:
    """The torque error (Nm, RMS over the samples, summed over both joints) of each log
    predicted by the weighted fit of the others (each log's rows scaled by ``weights``)."""
    err = []
    for i in range(len(rows)):
        keep = [k for k in range(len(rows)) if k != i]
        X, y = _stack(
            [rows[k] for k in keep], None if weights is None else [weights[k] for k in keep]
        )
        Xw, yw, _ = _weighted(X, y)
        theta = np.linalg.lstsq(Xw.reshape(-1, X.shape[2]), yw.reshape(-1), rcond=None)[0]
        err.append(rows[i][1] - rows[i][0] @ theta)
    return float(np.sum(np.sqrt(np.mean(np.concatenate(err) ** 2, axis=0))))


def _fit_rows(
    rows: list, bootstrap: int, seed: int, jackknife: bool, weights: list | None = None
) -> dict:
    """Weighted LS over the stacked rows of several logs (each log's scaled by ``weights``),
    with the block-bootstrap (and leave-one-log-out jackknife) standard errors of
    :func:`fit_logs`."""
    raw = rows
    if weights is not None:
        rows = [(r[0] * w, r[1] * w) for r, w in zip(rows, weights)]
    X = np.concatenate([r[0] for r in rows])
    y = np.concatenate([r[1] for r in rows])
    p = X.shape[2]
    if X.shape[0] < 2 * p:
        raise IdentificationError(
            f"rigid-body logs: only {X.shape[0]} usable samples after filtering"
        )
    Xw, yw, sigma = _weighted(X, y)
    A = Xw.reshape(-1, p)
    if np.linalg.matrix_rank(A) < p:
        raise IdentificationError(
            "rigid-body logs: the motion does not excite every parameter (rank-deficient regressor)"
        )
    theta = np.linalg.lstsq(A, yw.reshape(-1), rcond=None)[0]
    # the residual of the rows as logged (not as weighted)
    resid = (
        np.concatenate([r[1] - r[0] @ theta for r in raw]) if weights is not None else y - X @ theta
    )
    # moving blocks: each log cut into LOG_BLOCK_SECONDS blocks, resampled with replacement
    length = max(2, int(round(LOG_BLOCK_SECONDS * LOG_RATE)))
    grams, moments, start = [], [], 0
    for r in rows:
        m = len(r[1])
        for a in range(0, m - length // 2, length):
            Xb = Xw[start + a : start + min(a + length, m)].reshape(-1, p)
            yb = yw[start + a : start + min(a + length, m)].reshape(-1)
            grams.append(Xb.T @ Xb)
            moments.append(Xb.T @ yb)
        start += m
    grams, moments = np.array(grams), np.array(moments)
    rng = np.random.default_rng(seed)
    nb = len(grams)
    reps = []
    for _ in range(bootstrap):
        counts = np.bincount(rng.integers(0, nb, nb), minlength=nb).astype(np.float64)
        G = np.tensordot(counts, grams, axes=1)
        try:
            reps.append(np.linalg.solve(G, counts @ moments))
        except np.linalg.LinAlgError:
            continue
    se_boot = np.std(np.array(reps), axis=0, ddof=1)
    se_jack = None
    if jackknife and len(rows) > 1:
        loo = []
        for i in range(len(rows)):
            Xi = np.concatenate([r[0] for k, r in enumerate(rows) if k != i])
            yi = np.concatenate([r[1] for k, r in enumerate(rows) if k != i])
            Xiw, yiw, _ = _weighted(Xi, yi)
            loo.append(np.linalg.lstsq(Xiw.reshape(-1, p), yiw.reshape(-1), rcond=None)[0])
        loo = np.array(loo)
        k = len(rows)
        se_jack = np.sqrt((k - 1) / k * np.sum((loo - loo.mean(axis=0)) ** 2, axis=0))
    se = se_boot if se_jack is None else np.maximum(se_boot, se_jack)
    # variance inflation per column (scaled columns): 1 / (1 - R^2 of it on the others)
    vif = np.diag(np.linalg.pinv(_unit(A).T @ _unit(A)))
    return {"theta": theta, "se": se, "se_boot": se_boot, "se_jack": se_jack, "vif": vif,
            "rms": np.sqrt(np.mean(resid**2, axis=0)).tolist(), "sigma": sigma.tolist()}  # fmt: skip


def _unit(A: np.ndarray) -> np.ndarray:
    """Columns scaled to unit norm (not centred: the regressor has no intercept)."""
    return A / (np.linalg.norm(A, axis=0) + 1e-300)


def predict_logs(
    theta: np.ndarray,
    t,
    q,
    tau,
    cutoff: float = FILTER_CUTOFF,
    gravity: float = 9.81,
    delay: float = 0.0,
):
    """(predicted, measured) torque (M, 2) Nm on a log, with :data:`LOG_NAMES` parameters
    ``theta`` (and :data:`BIAS_NAMES` after them: a fit with ``bias``), through the rows of
    :func:`log_rows` (the same filter and ``delay`` as the fit)."""
    theta = np.asarray(theta, dtype=np.float64)
    X, y = log_rows(t, q, tau, cutoff, gravity, delay=delay, bias=len(theta) == len(LOG_NAMES) + 2)
    return X @ np.asarray(theta, dtype=np.float64), y
