"""Reference trajectories for the environments: the paper's w_d and a seeded training family.

A reference is a table of the desired velocity ``w_d`` (rad/s) and its derivative
``wdot_d`` (rad/s^2) at the samples ``t_k = k h``, k = 0..N, shape (N + 1, 2) each.
Every reference starts at rest, ``w_d(0) = wdot_d(0) = 0``, like the arm.

Names (the env's ``reference=`` argument):

* ``"paper"``: the paper's trajectory (Section 4), the evaluation default. Its table is
  computed exactly as :func:`dahl_gym.runner.run_trial` computes it, so the same
  samples are bit-identical.
* ``"family"``: a fresh draw per episode from the training family below; one episode in
  ``PAPER_FRACTION`` is the paper trajectory itself.
* ``"family-heldout"``: the family with the paper trajectory held out: never the paper
  trajectory, and any draw closer to it than ``HELDOUT_DISTANCE`` (relative RMS of the
  velocity difference) is redrawn.
* ``"sines"``: the paper trajectory's own form with every constant drawn (below): one
  sine per joint under the start-up envelope, the task class of the paper.
* ``"sines-heldout"``: the sines with the paper trajectory held out as for
  ``"family-heldout"`` (no draw within ``HELDOUT_DISTANCE`` of it).

The family, per joint j (position level, so that the arm stays where gravity is
bearable)::

    p_j(t)   = c_j + sum_m A_jm sin(w_jm t + phi_jm) + B_j sin(2 pi (f0_j t + k_j t^2 / 2) + psi_j)
    q_d,j(t) = (1 - e^{-2 t^3}) p_j(t)         (the paper's start-up envelope)

three sines with frequencies log-uniform in [0.05, 1.2] Hz (so some velocity zero
crossings are slow), plus a chirp sweeping from 0.03-0.2 Hz to 0.4-1.2 Hz over the
episode (reversals at every rate in one episode). The oscillating part and the offset
are shrunk by 15 % until the exact-tracking torque of the nominal model,
``M(q_d) wdot_d + C w_d + g(q_d) + Fv w_d + Fc sign(w_d)``, peaks below
``TORQUE_MARGIN`` of the torque limit and ``|w_d|`` below ``MAX_SPEED``.

The sines, per joint (the paper's q_d with c, A, w and a phase drawn; the paper:
c = (0.79, 1.05) rad, A = (0.7, 1.18) rad, f = (0.95, 0.48) Hz, phase 0)::

    q_d,j(t) = (1 - e^{-2 t^3}) (c_j + A_j sin(w_j t + phi_j))

with c_j in ``OFFSET_RANGE``, A_j uniform in ``SINE_AMPLITUDE_RANGE``, w_j / 2 pi
log-uniform in ``SINES_FREQUENCY_HZ``, phi_j uniform; shrunk to the same torque and speed
limits. Faster and larger than most family draws (whose swing is split over four
components): of 200 draws with the default torque limits, the paper's peak speeds (4.3
and 3.5 rad/s) are reached by 0 % / 7 % of the family's (shoulder / elbow) and 3 % / 38 %
of the sines' (the torque limit shrinks fast shoulder draws).
"""

from __future__ import annotations

import functools

import numpy as np

from ..dynamics import coriolis_matrix, gravity_torque, mass_matrix
from ..params import ArmParams, DahlParams
from ..trajectory import desired_acceleration, desired_velocity

REFERENCES = ("paper", "family", "family-heldout", "sines", "sines-heldout")
HELDOUT_REFERENCES = ("family-heldout", "sines-heldout")  # never the paper trajectory

PAPER_FRACTION = 0.1  # share of "family" episodes that are the paper trajectory
HELDOUT_DISTANCE = 0.5  # minimum relative RMS distance of a held-out draw from the paper's w_d
TORQUE_MARGIN = 0.8  # exact-tracking torque peak / torque limit
MAX_SPEED = 4.5  # rad/s, peak |w_d| of a family draw (the paper's peaks: 4.2, 3.5)
OFFSET_RANGE = ((-0.6, 0.9), (-0.8, 1.2))  # rad, offset c_j per joint
SWING_RANGE = ((0.3, 0.9), (0.4, 1.3))  # rad, total oscillation amplitude per joint
SINE_FREQUENCY_HZ = (0.05, 1.2)
CHIRP_START_HZ = (0.03, 0.2)
CHIRP_END_HZ = (0.4, 1.2)
SINE_AMPLITUDE_RANGE = ((0.3, 0.9), (0.4, 1.3))  # rad, A_j of the sines per joint
SINES_FREQUENCY_HZ = (0.3, 1.2)  # the sines' frequency range (log-uniform)


def sample_times(duration: float, dt: float) -> np.ndarray:
    """t_k = k dt, k = 0..N with N dt = duration; computed as run_trial does."""
    steps = int(round(duration / dt))
    return np.arange(steps + 1) * dt


@functools.lru_cache(maxsize=8)
def paper_reference(duration: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The paper's (w_d, wdot_d), each (N + 1, 2), read-only (cached)."""
    t = sample_times(duration, dt)
    w_d, wdot_d = desired_velocity(t), desired_acceleration(t)
    w_d.flags.writeable = False
    wdot_d.flags.writeable = False
    return w_d, wdot_d


def _envelope(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    e = np.exp(-2.0 * t**3)
    return 1.0 - e, 6.0 * t**2 * e, (12.0 * t - 36.0 * t**4) * e


def _family_member(t: np.ndarray, params: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q_d, w_d, wdot_d), each (N + 1, 2), of one family member."""
    tt = t[:, None]
    p = np.broadcast_to(params["offset"], (len(t), 2)).copy()
    dp = np.zeros_like(p)
    ddp = np.zeros_like(p)
    for amp, omega, phase in zip(
        params["amplitude"], params["omega"], params["phase"]
    ):  # sines, (2,) each
        arg = omega * tt + phase
        sine, cosine = np.sin(arg), np.cos(arg)
        p += amp * sine
        dp += amp * omega * cosine
        ddp -= amp * omega**2 * sine
    f0, rate, amp, phase = (
        params["chirp_f0"],
        params["chirp_rate"],
        params["chirp_amplitude"],
        params["chirp_phase"],
    )
    arg = 2.0 * np.pi * (f0 * tt + 0.5 * rate * tt**2) + phase
    omega = 2.0 * np.pi * (f0 + rate * tt)
    sine, cosine = np.sin(arg), np.cos(arg)
    p += amp * sine
    dp += amp * omega * cosine
    ddp += amp * (2.0 * np.pi * rate * cosine - omega**2 * sine)
    s, ds, dds = (x[:, None] for x in _envelope(t))
    return s * p, ds * p + s * dp, dds * p + 2.0 * ds * dp + s * ddp


def exact_tracking_torque(
    q_d, w_d, wdot_d, arm: ArmParams = ArmParams(), friction: DahlParams = DahlParams()
):
    """Torque that tracks (q_d, w_d, wdot_d) exactly on the nominal model with static friction, (N, 2) Nm."""
    m = mass_matrix(q_d, arm)
    c = coriolis_matrix(q_d, w_d, arm)
    torque = (
        np.einsum("nij,nj->ni", m, wdot_d)
        + np.einsum("nij,nj->ni", c, w_d)
        + gravity_torque(q_d, arm)
    )
    return torque + np.asarray(friction.viscous) * w_d + np.asarray(friction.coulomb) * np.sign(w_d)


def _draw_family_params(rng: np.random.Generator, duration: float) -> dict:
    lo, hi = np.log(SINE_FREQUENCY_HZ[0]), np.log(SINE_FREQUENCY_HZ[1])
    omega = 2.0 * np.pi * np.exp(rng.uniform(lo, hi, size=(3, 2)))
    weights = rng.uniform(0.2, 1.0, size=(4, 2))  # three sines and the chirp
    swing = np.array([rng.uniform(*SWING_RANGE[j]) for j in range(2)])
    weights *= swing / weights.sum(axis=0)
    f0 = rng.uniform(*CHIRP_START_HZ, size=2)
    f1 = rng.uniform(*CHIRP_END_HZ, size=2)
    return {
        "offset": np.array([rng.uniform(*OFFSET_RANGE[j]) for j in range(2)]),
        "amplitude": weights[:3],
        "omega": omega,
        "phase": rng.uniform(0.0, 2.0 * np.pi, size=(3, 2)),
        "chirp_amplitude": weights[3],
        "chirp_f0": f0,
        "chirp_rate": (f1 - f0) / duration,
        "chirp_phase": rng.uniform(0.0, 2.0 * np.pi, size=2),
    }


def _draw_sines_params(rng: np.random.Generator, duration: float) -> dict:
    lo, hi = np.log(SINES_FREQUENCY_HZ[0]), np.log(SINES_FREQUENCY_HZ[1])
    return {
        "offset": np.array([rng.uniform(*OFFSET_RANGE[j]) for j in range(2)]),
        "amplitude": np.array([[rng.uniform(*SINE_AMPLITUDE_RANGE[j]) for j in range(2)]]),  # (1, 2): one sine
        "omega": 2.0 * np.pi * np.exp(rng.uniform(lo, hi, size=(1, 2))),
        "phase": rng.uniform(0.0, 2.0 * np.pi, size=(1, 2)),
        "chirp_amplitude": np.zeros(2), "chirp_f0": np.zeros(2), "chirp_rate": np.zeros(2), "chirp_phase": np.zeros(2),
    }  # fmt: skip


def family_reference(
    rng: np.random.Generator,
    duration: float,
    dt: float,
    torque_limit,
    *,
    heldout: bool = False,
    arm: ArmParams = ArmParams(),
    friction: DahlParams = DahlParams(),
    kind: str = "family",
) -> tuple[np.ndarray, np.ndarray]:
    """One draw of the training family, (w_d, wdot_d) each (N + 1, 2), within the limits.

    torque_limit: (2,) Nm. heldout: redraw anything close to the paper trajectory.
    kind: ``"family"`` (sines and a chirp) or ``"sines"`` (one sine per joint).
    """
    draw = {"family": _draw_family_params, "sines": _draw_sines_params}[kind]
    t = sample_times(duration, dt)
    limit = TORQUE_MARGIN * np.asarray(torque_limit, dtype=np.float64)
    paper_w = paper_reference(duration, dt)[0] if heldout else None
    while True:
        params = draw(rng, duration)
        for _ in range(60):
            q_d, w_d, wdot_d = _family_member(t, params)
            torque = exact_tracking_torque(q_d, w_d, wdot_d, arm, friction)
            if np.all(np.max(np.abs(torque), axis=0) <= limit) and np.max(np.abs(w_d)) <= MAX_SPEED:
                break
            for key in ("offset", "amplitude", "chirp_amplitude"):
                params[key] = 0.85 * params[key]
        if paper_w is None:
            return w_d, wdot_d
        distance = np.sqrt(np.mean((w_d - paper_w) ** 2) / np.mean(paper_w**2))
        if distance >= HELDOUT_DISTANCE:
            return w_d, wdot_d


def draw_reference(
    name: str, rng: np.random.Generator, duration: float, dt: float, torque_limit
) -> tuple[np.ndarray, np.ndarray]:
    """(w_d, wdot_d) for one episode of reference ``name`` (see the module docstring)."""
    if name == "paper":
        return paper_reference(duration, dt)
    if name == "family":
        if rng.random() < PAPER_FRACTION:
            return paper_reference(duration, dt)
        return family_reference(rng, duration, dt, torque_limit)
    if name == "family-heldout":
        return family_reference(rng, duration, dt, torque_limit, heldout=True)
    if name in ("sines", "sines-heldout"):
        return family_reference(
            rng, duration, dt, torque_limit, heldout=name == "sines-heldout", kind="sines"
        )
    raise ValueError(f"unknown reference {name!r}; valid names: {', '.join(REFERENCES)}")
