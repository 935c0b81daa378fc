"""The one residual-control component: baseline + held residual + observer + gate.

:class:`ResidualControl` is what sits between a residual policy and the arm, in one
object with named state, used unchanged by the residual env's batch core
(:class:`dahl_gym.envs.core.ArmBatch`), by the deployable controller
(:class:`agents.ResidualController`) and by the classical reference ``+dob``
(:class:`baselines.DisturbanceCompensated`, whose "policy" returns ``-d_hat``). So the
three agree by construction. Per 1 ms sample k, in this order::

    control.update(w_d, wdot_d, q, qdot)   # d_hat from the torque held over k-1; baseline torque
    if control.due().any():                # every action_period samples (k = 0, P, 2P, ...)
        control.hold(action)               # action in [-1, 1]: held = clip(a) * bound * gate
    control.command(out)                   # out = baseline + held; the observer's next tau_prev

With ``compensate=True`` the residual sits on top of the observer's compensation:
``held = clip(clip(a) * gate - d_hat / bound, -1, 1) * bound``, so action 0 is exactly
``+dob`` (:class:`baselines.DisturbanceCompensated`, gain 1) and the policy learns what
the observer leaves; the gate acts on the policy's part only.

``compensation_period`` (samples; default: ``action_period``, the held compensation of
the policies trained so far) sets how often the observer's part is refreshed: with
``compensation_period=1`` the compensation follows ``d_hat`` every 1 ms sample while the
policy's own action is still held for ``action_period`` samples,
``held = clip(policy - d_hat_k / bound, -1, 1) * bound`` at every sample k that is a
multiple of ``compensation_period`` (``policy = clip(a) * gate``, kept from the last
action). It must divide ``action_period``, so action 0 is exactly
``make_controller("pd-dahl+dob", action_period=compensation_period)`` with the same
observer bandwidths (tested).

With ``ramp=True`` the torque does not step to a new held residual: over the period after
each action it moves linearly from the residual applied at the last sample to the new one,
``applied = start + (m + 1) / P * (held - start)`` at the period's sample m, so it
reaches ``held`` at the period's last sample (a first-order hold; the sample-to-sample
change is 1/P of the step, against the whole step once per period).

The bound is ``action_scale`` (n.b. residual_scale x torque limit, Nm per unit action).
The gate (``gate > 0``) is :func:`dahl_gym.disturbance.mismatch_gate` of the observer's
envelope: 0 while the model explains the plant, so the residual cannot act there.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .defaults import ACTION_PERIOD
from .disturbance import FILTER_BANDWIDTH, OBSERVER_BANDWIDTH, DisturbanceObserver, _gate


@njit(cache=True)
def _finite_rows(action, rows):
    """True if every entry of action (n, 2) in rows[i] is finite."""
    for i in range(action.shape[0]):
        if rows[i]:
            for j in range(2):
                if not math.isfinite(action[i, j]):
                    return False
    return True


@njit(cache=True, inline="always")
def _hold(action, rows, scale, threshold, envelope, compensate, disturbance, policy, held):
    """The held residual of rows[i] from clip(action[i], -1, 1) and gate_i; False (nothing
    changed) if an action entry of those rows is NaN or inf. See the two callers below."""
    if not _finite_rows(action, rows):
        return False
    for i in range(action.shape[0]):
        if not rows[i]:
            continue
        gate = _gate(envelope, i, threshold, scale)
        for j in range(2):
            a = min(max(action[i, j], -1.0), 1.0)
            if compensate:
                p = a * gate
                policy[i, j] = p
                a = p + (-disturbance[i, j]) / scale[j]
                held[i, j] = min(max(a, -1.0), 1.0) * scale[j]
            else:
                held[i, j] = a * scale[j] * gate
    return True


@njit(cache=True)
def _hold_rows(action, rows, scale, threshold, envelope, held):
    """held[i] = clip(action[i], -1, 1) * scale * gate_i for rows[i]; False (nothing changed)
    if an action entry of those rows is NaN or inf. action, envelope, held (n, 2); scale (2,)."""
    return _hold(action, rows, scale, threshold, envelope, False, held, held, held)


@njit(cache=True)
def _hold_compensated_rows(action, rows, scale, threshold, envelope, disturbance, policy, held):
    """held[i] = clip(clip(action[i], -1, 1) * gate_i - d_hat[i] / scale, -1, 1) * scale for
    rows[i]: the residual on top of the observer's compensation (``+dob``'s ``-d_hat``, ungated);
    with action 0 exactly ``+dob``'s held correction. ``policy[i]`` keeps the policy's part
    ``clip(action[i]) * gate_i`` (units of the bound) for :func:`_command_compensated_rows`.
    False if an action entry of those rows is NaN or inf. action, envelope, disturbance,
    policy, held (n, 2); scale (2,)."""
    return _hold(action, rows, scale, threshold, envelope, True, disturbance, policy, held)


@njit(cache=True)
def _command_compensated_rows(base, policy, disturbance, scale, period, held, previous, count, out):
    """The compensation refreshed every ``period`` samples while the policy's part is held:
    where count % period == 0, held = clip(policy - d_hat / scale, -1, 1) * scale (the same
    arithmetic as :func:`_hold_compensated_rows`); then out = base + held; previous = out;
    count += 1. base, policy, disturbance, held, previous, out (n, 2); scale (2,); count (n,)."""
    for i in range(out.shape[0]):
        refresh = count[i] % period == 0
        for j in range(2):
            if refresh:
                a = policy[i, j] + (-disturbance[i, j]) / scale[j]
                held[i, j] = min(max(a, -1.0), 1.0) * scale[j]
            t = base[i, j] + held[i, j]
            out[i, j] = t
            previous[i, j] = t
        count[i] += 1


@njit(cache=True)
def _ramp_start(rows, applied, start):
    """start[i] = applied[i] for rows[i]: where a ramp to the new held residual begins."""
    for i in range(rows.shape[0]):
        if rows[i]:
            for j in range(2):
                start[i, j] = applied[i, j]


@njit(cache=True)
def _command_ramp_rows(base, held, start, applied, period, previous, count, out):
    """The linear ramp: applied = start + (m + 1) / P * (held - start), m = count % P the
    sample within the period (so it reaches held at the period's last sample);
    out = base + applied; previous = out; count += 1."""
    for i in range(out.shape[0]):
        frac = (count[i] % period + 1) / period
        for j in range(2):
            r = start[i, j] + frac * (held[i, j] - start[i, j])
            applied[i, j] = r
            t = base[i, j] + r
            out[i, j] = t
            previous[i, j] = t
        count[i] += 1


@njit(cache=True)
def _command_rows(base, held, previous, count, out):
    """out = base + held; previous = out (the observer's next input); count += 1."""
    for i in range(out.shape[0]):
        for j in range(2):
            t = base[i, j] + held[i, j]
            out[i, j] = t
            previous[i, j] = t
        count[i] += 1


@njit(cache=True)
def _lag_corrected(w_d, qdot, alpha, count, every, rows, previous, lagged, out):
    """``out = qdot + (w_d - L(w_d))`` for the rows of ``rows`` (all with ``every``): L is
    half a sample's delay, then ``lagged += alpha (delayed - lagged)`` per joint; a row's
    first sample since reset (count 0) starts L at w_d. Other rows: out = qdot."""
    for i in range(w_d.shape[0]):
        if not (every or rows[i]):
            out[i, 0], out[i, 1] = qdot[i, 0], qdot[i, 1]
            continue
        for j in range(2):
            w = w_d[i, j]
            if count[i] == 0:
                previous[i, j] = w
                lagged[i, j] = w
            lagged[i, j] += alpha[j] * (0.5 * (previous[i, j] + w) - lagged[i, j])
            previous[i, j] = w
            out[i, j] = qdot[i, j] + (w - lagged[i, j])


def lag_alpha(velocity_lag, dt: float) -> np.ndarray:
    """The per-sample gain ``1 - exp(-dt / tau)`` (2,) of the velocity lag ``tau`` (2,) s
    (1 where tau is 0: only the backward difference's half sample). ValueError names a bad
    lag."""
    tau = np.asarray(velocity_lag, dtype=np.float64)
    if tau.shape != (2,) or not np.all(np.isfinite(tau)) or np.any(tau < 0) or np.any(tau > 1):
        raise ValueError(
            f"velocity_lag must be two time constants in [0, 1] s, got {velocity_lag!r}"
        )
    return np.where(tau > 0, -np.expm1(-dt / np.maximum(tau, 1e-300)), 1.0)


class ResidualControl:
    """A baseline with a held, bounded, optionally gated residual (see the module docstring).

    Args:
        baseline: the controller corrected (a :class:`baselines.Controller`; its model
            feeds the observer).
        action_scale: Nm per unit action, (2,) or a number: the residual bound.
        action_period: samples between actions (default :data:`dahl_gym.defaults.ACTION_PERIOD`).
        observer: run the disturbance observer (always on when ``gate > 0``).
        gate: mismatch-gate threshold, a fraction of the bound (0: no gate).
        compensate: add the observer's ``-d_hat`` to the held residual (the ``+dob``
            correction; the observer always runs then), see the module docstring.
        ramp: ramp the applied residual linearly to each new held value over the period
            (default False: a step), see the module docstring.
        observer_bandwidth, filter_bandwidth: the observer's K_O and K_F, 1/s (defaults
            :data:`dahl_gym.disturbance.OBSERVER_BANDWIDTH`, ``FILTER_BANDWIDTH``).
        compensation_period: with ``compensate``, samples between refreshes of the
            observer's ``-d_hat`` compensation (default None: ``action_period``, the
            compensation held with the action); a divisor of ``action_period``.
        velocity_lag: (2,) s, the measured velocity's lag (the arm's first-order velocity
            filter, fitted by :mod:`dahl_gym.identification.sensing_lag`), or None (default:
            none). The baseline and the observer then see ``qdot + (w_d - L(w_d))``, L the
            sensing chain's lag on the reference (half a sample of the backward difference,
            then that filter): where the arm tracks, the velocity the filter delays, so the
            feedback compares like with like; it adds no noise (L acts on the reference).
        num_envs: rows n.

    State (each (n, 2) Nm unless said): ``base`` (the baseline torque of the current
    sample), ``held`` (the residual; with ``ramp`` its target, ``applied`` the value of the
    last sample and ``start`` where the ramp began), ``previous`` (the torque commanded at
    the previous sample), ``count`` ((n,) int64, samples commanded since reset); ``disturbance`` and
    ``envelope`` are the observer's ``d_hat`` and mismatch envelope (zeros without one).
    """

    def __init__(self, baseline, action_scale, action_period: int = ACTION_PERIOD, *, observer: bool = False,
                 gate: float = 0.0, compensate: bool = False, ramp: bool = False,
                 observer_bandwidth: float = OBSERVER_BANDWIDTH, filter_bandwidth: float = FILTER_BANDWIDTH,
                 compensation_period: int | None = None, velocity_lag=None, num_envs: int = 1) -> None:  # fmt: skip
        self.velocity_lag = (
            None if velocity_lag is None else tuple(float(v) for v in np.ravel(velocity_lag))
        )
        self._alpha = None if velocity_lag is None else lag_alpha(velocity_lag, baseline.dt)
        scale = np.array(np.broadcast_to(np.asarray(action_scale, dtype=np.float64), (2,)))
        if not np.all(np.isfinite(scale) & (scale > 0)):
            raise ValueError(
                f"action_scale must be finite and > 0 (Nm per unit action), got {action_scale!r}"
            )
        if (
            isinstance(action_period, bool)
            or int(action_period) != action_period
            or action_period < 1
        ):
            raise ValueError(
                f"action_period must be a whole number of samples >= 1, got {action_period!r}"
            )
        if not (math.isfinite(gate) and gate >= 0):
            raise ValueError(
                f"gate must be a number >= 0 (fraction of the residual bound), got {gate!r}"
            )
        period = int(action_period) if compensation_period is None else compensation_period
        if (
            isinstance(period, bool)
            or int(period) != period
            or period < 1
            or int(action_period) % int(period)
        ):
            raise ValueError(f"compensation_period must be a whole number of samples >= 1 that divides action_period "
                             f"({int(action_period)}), got {compensation_period!r}")  # fmt: skip
        if ramp and compensate and int(period) != int(action_period):
            raise ValueError(
                "residual_ramp and a compensation_period shorter than the action period do not go together"
            )
        self.baseline = baseline
        self.action_scale = scale
        self.action_period = int(action_period)
        self.compensation_period = int(period)
        # the compensation refreshed between actions (else it is held with the action, as before)
        self._refresh = bool(compensate) and self.compensation_period != self.action_period
        self.gate = float(gate)
        self.compensate = bool(compensate)
        self.ramp = bool(ramp)
        self.observer = (DisturbanceObserver(baseline.arm, baseline.friction, observer_bandwidth, filter_bandwidth,
                                             dt=baseline.dt)
                         if observer or gate > 0 or compensate else None)  # fmt: skip
        self.num_envs = 0
        self.reset(num_envs)

    def reset(self, num_envs: int | None = None, mask=None) -> None:
        """All rows (at a new size ``num_envs`` if it differs), or only the rows of ``mask`` (n,)."""
        if num_envs is not None and num_envs != self.num_envs:
            n = self.num_envs = int(num_envs)
            self.base, self.held, self.previous = (
                np.zeros((n, 2)),
                np.zeros((n, 2)),
                np.zeros((n, 2)),
            )
            self.start, self.applied = (
                np.zeros((n, 2)),
                np.zeros((n, 2)),
            )  # the ramp's (held itself without one)
            self.policy = np.zeros(
                (n, 2)
            )  # compensate: the policy's part of held, units of the bound
            self.count = np.zeros(n, dtype=np.int64)
            self._all = np.ones(n, dtype=np.bool_)
            self._lag = (
                np.zeros((n, 2)),
                np.zeros((n, 2)),
                np.zeros((n, 2)),
            )  # previous, lagged, qdot seen
            self.baseline.reset(n)
            if self.observer is not None:
                self.observer.reset(n)
            else:
                self._zeros = np.zeros((n, 2))
            return
        rows = slice(None) if mask is None else np.asarray(mask, dtype=bool)
        for array in (
            self.base,
            self.held,
            self.previous,
            self.count,
            self.start,
            self.applied,
            self.policy,
        ):
            array[rows] = 0
        self.baseline.reset(mask=None if mask is None else rows)
        if self.observer is not None:
            self.observer.reset(mask=None if mask is None else rows)

    @property
    def disturbance(self) -> np.ndarray:
        """d_hat, (n, 2) Nm: the torque the baseline's model does not explain (zeros without observer)."""
        return self._zeros if self.observer is None else self.observer.estimate

    @property
    def envelope(self) -> np.ndarray:
        """The observer's mismatch envelope, (n, 2) Nm (zeros without observer)."""
        return self._zeros if self.observer is None else self.observer.envelope

    def held_period(self, applied_torque, rows=None) -> None:
        """The arm held an older command over the previous sample (a missed period on a
        real-time link, flag ``MEAS_HELD``): the observer's next :meth:`update` takes the
        torque actually applied there, ``applied_torque`` (n, 2) Nm (the measurement's),
        instead of the one commanded, so a miss is not read as a model error and cannot
        open the gate. Call it before :meth:`update`; rows: (n,) bool, default all."""
        if rows is None:
            self.previous[...] = applied_torque
        else:
            self.previous[rows] = np.asarray(applied_torque)[rows]

    def update(self, w_d, wdot_d, q, qdot, rows=None) -> None:
        """Take sample k's measurement: advance the observer with the torque commanded at
        k - 1, and compute the baseline torque into ``base``. Inputs: float64 (n, 2)
        (w_d rad/s, wdot_d rad/s^2, measured q rad, qdot rad/s); rows: (n,) bool, only
        those rows (the others' state untouched), default all. With ``velocity_lag`` both
        see the lag-corrected velocity (class docstring)."""
        if self._alpha is not None:
            previous, lagged, seen = self._lag
            every = rows is None
            _lag_corrected(w_d, qdot, self._alpha, self.count, every, self._all if every else rows, previous, lagged,
                           seen)  # fmt: skip
            qdot = seen
        if self.observer is not None:
            self.observer._update(q, qdot, self.previous, rows)
        if rows is None or rows.all():
            self.baseline.step_into(w_d, wdot_d, q, qdot, self.base)
            return
        ctrl = self.baseline
        full = ctrl.state
        sub = full[rows]
        out = np.empty((sub.shape[0], 2))
        ctrl.state = sub  # Controller.step_into advances exactly self.state (its contract)
        try:
            ctrl.step_into(*(np.ascontiguousarray(a[rows]) for a in (w_d, wdot_d, q, qdot)), out)
        finally:
            ctrl.state = full
        full[rows] = sub
        self.base[rows] = out

    def due(self) -> np.ndarray:
        """Rows whose residual is due at this sample (k a multiple of action_period), (n,) bool."""
        return self.count % self.action_period == 0

    def hold(self, action, rows=None) -> None:
        """Hold ``clip(action, -1, 1) * action_scale * gate`` from now on, for ``rows`` (default
        all). action: (n, 2) float64. ValueError if an entry of those rows is NaN or inf."""
        rows = self._all if rows is None else rows
        if self.compensate:
            ok = _hold_compensated_rows(action, rows, self.action_scale, self.gate, self.envelope, self.disturbance,
                                        self.policy, self.held)  # fmt: skip
        else:
            ok = _hold_rows(action, rows, self.action_scale, self.gate, self.envelope, self.held)
        if not ok:
            bad = np.argwhere(~np.isfinite(action))
            raise ValueError(
                f"action contains NaN or inf (at {bad[:4].tolist()}); actions must be finite"
            )
        if self.ramp:  # the ramp to the new held value starts from the residual applied last
            _ramp_start(rows, self.applied, self.start)

    def command(self, out: np.ndarray) -> np.ndarray:
        """The torque of this sample, ``base + held`` (``base + applied`` with the ramp), into
        ``out`` (n, 2) Nm; the sample ends."""
        if self.ramp:
            _command_ramp_rows(
                self.base,
                self.held,
                self.start,
                self.applied,
                self.action_period,
                self.previous,
                self.count,
                out,
            )
            return out
        if self._refresh:
            _command_compensated_rows(self.base, self.policy, self.disturbance, self.action_scale, self.compensation_period,
                                      self.held, self.previous, self.count, out)  # fmt: skip
            return out
        _command_rows(self.base, self.held, self.previous, self.count, out)
        return out

    def __repr__(self) -> str:
        dob = ("" if self.observer is None else
               f", K_O={self.observer.observer_bandwidth:g}, K_F={self.observer.filter_bandwidth:g}")  # fmt: skip
        comp = f", compensation_period={self.compensation_period}" if self._refresh else ""
        if self.velocity_lag is not None:
            comp += f", velocity_lag={list(self.velocity_lag)}"
        return (f"ResidualControl({self.baseline!r}, bound={self.action_scale.tolist()} Nm, period={self.action_period}, "
                f"observer={self.observer is not None}{dob}{comp}, gate={self.gate}{', compensate' if self.compensate else ''}{', ramp' if self.ramp else ''})")  # fmt: skip
