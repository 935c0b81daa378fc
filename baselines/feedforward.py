"""A learned feed-forward on top of the tuned ``+dob``: the supervised peer of the residual policies.

``tau = tau_dob + u_ff`` every 1 ms sample, with ``u_ff`` either a table along one reference
(``table``: iterative learning control, ``benchmarks.feedforward_headroom``) or a linear
model ``u_ff = features(...) @ weights`` of the measured position, the reference now,
:data:`AHEAD` samples ahead and 10-40 ms ahead (:data:`FAR`), and the observer's model
bristle (:func:`features`), optionally with the :func:`position_block` (ripple, friction that
varies with the angle). The weights are what ``dahl-gym tune`` fits from the arm's own
observer (its ``d_hat`` regressed on these features; :mod:`agents.tune.feedforward`,
docs/tune.md) and writes to ``DIR/feedforward.npz``; ``make_controller("pd-dahl+dob",
model=FILE, feedforward="DIR/feedforward.npz")`` and ``dahl-gym run --feedforward`` deploy it.

The feed-forward is added after the observer's command, so the observer does not take it as
a known input: it sees ``u_ff`` as part of the disturbance, so with ``u_ff`` = minus the
disturbance's model it estimates only what the model leaves, and acts on that as before.
With ``record=True`` the controller keeps each sample's features and ``d_hat``
(:meth:`FeedForward.recorded_features`, :meth:`FeedForward.recorded_disturbance`), the data of
the fit. With zero weights the controller is the tuned +dob bit for bit (tested). numpy only.

>>> from baselines import make_controller
>>> ctrl = make_controller("pd-dahl+dob", model="runs/tune/arm/model.yaml",
...                        feedforward="runs/tune/arm/feedforward.npz")
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numba import njit

from dahl_gym.disturbance import S_Z

from .dob import DisturbanceCompensated

FORMAT = "dahl-gym-feedforward/3"
AHEAD = 5  # samples: the reference ahead, a feature
SIGNS = (0.003, 0.01, 0.03, 0.1, 0.3)  # rad/s: widths of the smoothed signs tanh(w / eps)
#: samples: the reference further ahead (10-40 ms), its smoothed signs with widths FAR_SIGNS
#: (rad/s): what lets the fit act before a reversal; chosen on the validation rows (docs/tune.md)
FAR = (10, 20, 40)
FAR_SIGNS = (0.01, 0.03, 0.1)
NUM_FEATURES = 16 + 2 * 2 * len(SIGNS) + len(FAR) * 2 * len(FAR_SIGNS)
#: position harmonics a fit may add (sin, cos of n q_j, n = 1..64 per joint): the ripple and
#: position-dependent friction a rig has at 8-64 periods per revolution; the tune stage takes
#: them only where they predict the arm's own data better (leave-one-reference-out)
HARMONICS = 64
#: the first harmonics again, times the smoothed sign tanh(w_j / SIGNED_WIDTH) of the
#: reference: a Coulomb level that varies with the angle (1-4 periods per revolution on the
#: ``randomized`` rigs) flips with the direction, which plain harmonics cannot express
SIGNED_HARMONICS = 8
SIGNED_WIDTH = 0.01  # rad/s


def block_width(harmonics: int) -> int:
    """Columns of the position block with ``harmonics`` H: 4 H plain, 4 min(H, 8) signed."""
    return 4 * int(harmonics) + 4 * min(int(harmonics), SIGNED_HARMONICS)


def num_features(harmonics: int = 0) -> int:
    """Rows of the weights with ``harmonics`` position harmonics: 54 + :func:`block_width`."""
    return NUM_FEATURES + block_width(harmonics)


def harmonics_of(weights) -> int:
    """The number of position harmonics (0 or :data:`HARMONICS`) a weights array was fitted with."""
    return 0 if check_weights(weights).shape[0] == NUM_FEATURES else HARMONICS


def check_weights(weights, what: str = "feed-forward weights") -> np.ndarray:
    """``weights`` as a float64 (54, 2) or (:func:`num_features` (H), 2) array (H = :data:`HARMONICS`), all
    finite; a ValueError naming the problem (``what`` leads the message) for anything else."""
    weights = np.asarray(weights, dtype=np.float64)
    shapes = ((num_features(0), 2), (num_features(HARMONICS), 2))
    if weights.shape not in shapes:
        raise ValueError(
            f"{what} must have shape {shapes[0]} or {shapes[1]} (with {HARMONICS} position "
            f"harmonics); got {weights.shape}"
        )
    if not np.all(np.isfinite(weights)):
        raise ValueError(f"{what} must be finite; got {np.sum(~np.isfinite(weights))} NaN or inf")
    return weights


def positions(x) -> np.ndarray:
    """(n, 2) joint positions (rad, modulo 2 pi) from (n, 54) features (their sines and cosines)."""
    x = np.asarray(x)
    q1 = np.arctan2(x[:, 8], x[:, 9])
    return np.stack([q1, np.arctan2(x[:, 10], x[:, 11]) - q1], axis=1)


def position_harmonics(q, harmonics: int) -> np.ndarray:
    """(n, 4 H) columns: per joint j and n = 1..H, sin(n q_j) and cos(n q_j); q (n, 2) rad."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    n = np.arange(1, int(harmonics) + 1)
    out = np.empty((q.shape[0], 2, int(harmonics), 2))
    for j in range(2):
        out[:, j, :, 0] = np.sin(q[:, j, None] * n)
        out[:, j, :, 1] = np.cos(q[:, j, None] * n)
    return out.reshape(q.shape[0], -1)


def position_block(q, w, harmonics: int) -> np.ndarray:
    """(n, :func:`block_width` (H)) columns the weights' position block multiplies: the
    :func:`position_harmonics` of q (n, 2) rad, then per joint j and n = 1..min(H, 8)
    tanh(w_j / SIGNED_WIDTH) sin(n q_j) and ... cos(n q_j), w (n, 2) the reference, rad/s."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    if not harmonics:
        return np.empty((q.shape[0], 0))
    hs = min(int(harmonics), SIGNED_HARMONICS)
    sign = np.tanh(np.atleast_2d(np.asarray(w, dtype=np.float64)) / SIGNED_WIDTH)
    signed = position_harmonics(q, hs).reshape(q.shape[0], 2, 2 * hs) * sign[:, :, None]
    return np.hstack([position_harmonics(q, harmonics), signed.reshape(q.shape[0], -1)])


def with_position_block(x, harmonics: int) -> np.ndarray:
    """The features the weights multiply, (n, :func:`num_features` (H)), from (n, 54)
    :func:`features` (their positions and reference velocity, columns 12-13): ``x`` and its
    :func:`position_block` (none for H = 0)."""
    x = np.atleast_2d(np.asarray(x, dtype=np.float64))
    if not harmonics:
        return x
    return np.hstack([x, position_block(positions(x), x[:, 12:14], harmonics)])


def features(q, w, wdot, z, w_ahead, w_far=None) -> np.ndarray:
    """(n, 54) features of one sample of n rows, from (n, 2) arrays: q measured position (rad),
    w and wdot the reference velocity and acceleration (rad/s, rad/s^2), z the observer's
    model bristle (rad), w_ahead the reference velocity ``AHEAD`` samples ahead, and w_far
    (n, 3, 2) the reference velocity :data:`FAR` samples ahead (None: w stands in).

    Columns: 1, the rigid body's shape (wdot, cos q2 wdot, sin q2 times velocity products,
    gravity's sines and cosines), w, z, then per joint and width eps in :data:`SIGNS` the
    smoothed signs tanh(w / eps) and tanh(w_ahead / eps), then per horizon in :data:`FAR`,
    joint and width in :data:`FAR_SIGNS` tanh(w_far / eps). No measured velocity: through it
    the encoder's quantisation noise would be fed back."""
    q, w, wdot, z, w_ahead = (
        np.atleast_2d(np.asarray(a, dtype=np.float64)) for a in (q, w, wdot, z, w_ahead)
    )
    n = q.shape[0]
    if w_far is None:
        w_far = np.repeat(w[:, None, :], len(FAR), axis=1)
    w_far = np.asarray(w_far, dtype=np.float64).reshape(n, len(FAR), 2)
    # the kernel reads the reference h samples ahead at row h of ref: w_ahead, then w_far
    ref = np.concatenate([w[None], w_ahead[None], w_far.transpose(1, 0, 2)])
    out = np.empty((n, NUM_FEATURES))
    _features_into(q, w, wdot, z, ref, 0, _ROWS_AHEAD, _INV_SIGNS, _INV_FAR_SIGNS, out)
    return out


_INV_SIGNS, _INV_FAR_SIGNS = 1.0 / np.array(SIGNS), 1.0 / np.array(FAR_SIGNS)
_HORIZONS = np.array((AHEAD, *FAR), dtype=np.int64)
_ROWS_AHEAD = np.arange(1, 2 + len(FAR), dtype=np.int64)  # features(): rows of its ref


@njit(cache=True)
def _features_into(q, w, wdot, z, ref, k, horizons, inv_signs, inv_far, x):  # pragma: no cover
    """:func:`features` written into the preallocated ``x`` (n, 54): the 1 ms path, no
    allocation. ``ref`` (L, m, 2) the reference velocity (m = 1 or n rows), read at
    ``min(k + h, L - 1)`` for h in ``horizons`` (AHEAD, then FAR)."""
    last = ref.shape[0] - 1
    for i in range(q.shape[0]):
        r = i if ref.shape[1] > 1 else 0
        ka = min(k + horizons[0], last)
        c2, s2 = np.cos(q[i, 1]), np.sin(q[i, 1])
        x[i, 0] = 1.0
        for j in range(2):
            x[i, 1 + j] = wdot[i, j]
            x[i, 3 + j] = c2 * wdot[i, j]
            x[i, 5 + j] = s2 * w[i, j] * w[i, j]
            x[i, 12 + j] = w[i, j]
            x[i, 14 + j] = z[i, j]
        x[i, 7] = s2 * w[i, 0] * w[i, 1]
        q12 = q[i, 0] + q[i, 1]
        x[i, 8], x[i, 9] = np.sin(q[i, 0]), np.cos(q[i, 0])
        x[i, 10], x[i, 11] = np.sin(q12), np.cos(q12)
        col = 16
        for j in range(2):
            for e in range(inv_signs.shape[0]):
                x[i, col] = np.tanh(w[i, j] * inv_signs[e])
                x[i, col + 1] = np.tanh(ref[ka, r, j] * inv_signs[e])
                col += 2
        for h in range(1, horizons.shape[0]):
            kh = min(k + horizons[h], last)
            for j in range(2):
                for e in range(inv_far.shape[0]):
                    x[i, col] = np.tanh(ref[kh, r, j] * inv_far[e])
                    col += 1


@njit(cache=True)
def _harmonics_into(q, w, harmonics, signed, inv_width, x, col0):  # pragma: no cover - numba
    """:func:`position_block` into ``x[:, col0:]`` (``signed`` = min(H, 8)), by the
    angle-sum recurrence."""
    for i in range(q.shape[0]):
        col = col0
        scol = col0 + 4 * harmonics
        for j in range(2):
            sign = np.tanh(w[i, j] * inv_width)
            s1, c1 = np.sin(q[i, j]), np.cos(q[i, j])
            s, c = s1, c1
            for n in range(harmonics):
                x[i, col], x[i, col + 1] = s, c
                if n < signed:
                    x[i, scol], x[i, scol + 1] = sign * s, sign * c
                    scol += 2
                s, c = s * c1 + c * s1, c * c1 - s * s1
                col += 2


@njit(cache=True)
def _add_product(x, weights, out):  # pragma: no cover - numba
    """``out += x @ weights`` for (n, 54) x, (54, 2) weights, (n, 2) out, in place."""
    for i in range(x.shape[0]):
        for j in range(2):
            acc = 0.0
            for f in range(x.shape[1]):
                acc += x[i, f] * weights[f, j]
            out[i, j] += acc


class FeedForward(DisturbanceCompensated):
    """A ``+dob`` controller plus a feed-forward torque (Nm) every sample (module docstring).

    Args:
        base: the controller under the observer (as :class:`DisturbanceCompensated`).
        weights: (54, 2) or (342, 2) Nm per feature (without or with the position block):
            ``u_ff = features(...) @ weights``; or
        table: (T, 2) or (T, n, 2) Nm, read at sample k (the last row after the end).
        record: keep each sample's features for a fit (:meth:`recorded_features`).
        **dob: :class:`DisturbanceCompensated`'s options (gain, K_O, K_F, action_period, ...).

    The reference ahead comes from :meth:`set_reference` (``run_trial`` calls it); without
    it the reference now stands in for the one ahead.
    """

    def __init__(self, base, weights=None, table=None, record: bool = False, **dob) -> None:
        if (weights is None) == (table is None):
            raise ValueError("FeedForward: give exactly one of weights= (54, 2) or table= (T, 2)")
        if weights is not None:
            weights = check_weights(weights).copy()
        if table is not None:
            table = np.array(table, dtype=np.float64)
            if table.ndim not in (2, 3) or table.shape[-1] != 2 or not np.all(np.isfinite(table)):
                raise ValueError(
                    f"feed-forward table must be finite, shape (T, 2) or (T, n, 2); got {table.shape}"
                )
        super().__init__(base, **dob)
        self.weights, self.table, self.record = weights, table, bool(record)
        self.harmonics = 0 if weights is None else harmonics_of(weights)
        self.name = base.name + "+dob+ff"
        self._ahead = None
        self._x = None  # (n, 54) the features of the sample, reused
        self.k = 0
        self.recorded: list = []  # (n, 54) per step, at the samples self.recorded_k
        self.recorded_d: list = []  # (n, 2) Nm, the observer's d_hat at those samples
        self.recorded_k: list = []

    def set_reference(self, w_d, wdot_d=None) -> None:
        w = np.asarray(w_d, dtype=np.float64)
        self._ahead = w.reshape(len(w), -1, 2)

    def reset(self, num_envs=None, mask=None) -> None:
        super().reset(num_envs, mask)
        if mask is None or np.all(mask):
            self.k, self.recorded, self.recorded_k, self.recorded_d = 0, [], [], []

    def skip_to(self, k: int) -> None:
        """The loop skipped samples: the table row and the reference ahead are read at ``k``
        (and the observer's counter follows, :meth:`ResidualBaseline.skip_to`)."""
        super().skip_to(k)
        self.k = int(k)

    def recorded_features(self, steps: int) -> np.ndarray:
        """(steps, n, 54) the features of samples 0..steps - 1 as recorded (``record``), a
        sample the loop skipped (real time) filled with the one before, as a trial fills it;
        the rows of a fit, aligned with a table of ``steps`` samples."""
        return self._filled(self.recorded, steps, "features")

    def recorded_disturbance(self, steps: int) -> np.ndarray:
        """(steps, n, 2) Nm the observer's d_hat at samples 0..steps - 1 (``record``), aligned
        with :meth:`recorded_features` (a skipped sample filled with the one before)."""
        return self._filled(self.recorded_d, steps, "disturbance")

    def _filled(self, recorded: list, steps: int, what: str) -> np.ndarray:
        if not recorded:
            raise ValueError(
                f"no {what} recorded: build the controller with record=True and run it"
            )
        out = np.empty((steps, *recorded[0].shape))
        ks = np.asarray(self.recorded_k)
        index = np.searchsorted(ks, np.arange(steps), side="right") - 1  # the last sample <= k
        if index[0] < 0:
            raise ValueError(f"the {what} start at sample {ks[0]}, not 0")
        out[:] = np.asarray(recorded)[index]
        return out

    def _step(self, w_d, wdot_d, q, qdot, out) -> None:
        """One 1 ms sample of n rows ((n, 2) arrays, ``out`` the torque, Nm): the features go
        into a preallocated (n, 54) buffer by a compiled kernel (no allocation per sample
        unless ``record``), then ``out += features @ weights`` or the table's row k."""
        k = self.k
        x = None
        if self.weights is not None or self.record:
            if self.record or self._x is None or self._x.shape[0] != len(q):
                # a new row set, or per sample with record (the features of the fit: the 54)
                self._x = np.empty((len(q), num_features(self.harmonics)))
            x = self._x
            ref, kk = (w_d[None], 0) if self._ahead is None else (self._ahead, k)
            z = self.control.observer.state[:, S_Z : S_Z + 2]
            _features_into(q, w_d, wdot_d, z, ref, kk, _HORIZONS, _INV_SIGNS, _INV_FAR_SIGNS, x)
            if self.harmonics:
                _harmonics_into(q, w_d, self.harmonics, min(self.harmonics, SIGNED_HARMONICS), 1.0 / SIGNED_WIDTH, x,
                                NUM_FEATURES)  # fmt: skip
            if self.record:
                self.recorded.append(x[:, :NUM_FEATURES])
                self.recorded_k.append(k)
        super()._step(w_d, wdot_d, q, qdot, out)
        if self.record:  # the observer's d_hat of this sample (it has just taken q, qdot)
            self.recorded_d.append(self.control.disturbance.copy())
        if self.table is not None:
            out += self.table[min(k, len(self.table) - 1)]
        else:
            _add_product(x, self.weights, out)
        self.k = k + 1

    def __repr__(self) -> str:
        kind = "weights" if self.weights is not None else f"table of {len(self.table)} samples"
        return f"FeedForward({super().__repr__()}, {kind})"


def save_feedforward(path, weights, **meta) -> Path:
    """Write ``weights`` (54, 2) and JSON-able ``meta`` (how they were fitted) to ``path``
    (.npz), atomically."""
    import json
    import os
    import tempfile

    weights = check_weights(weights)
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".npz")
    os.close(fd)
    np.savez(tmp, weights=weights, format=np.array(FORMAT), ahead=np.array(AHEAD), signs=np.array(SIGNS),
             far=np.array(FAR), far_signs=np.array(FAR_SIGNS), meta=np.array(json.dumps(meta)))  # fmt: skip
    os.replace(tmp, path)
    return path


def load_feedforward(path) -> tuple[np.ndarray, dict]:
    """(weights (54, 2), meta) of a :func:`save_feedforward` file; a clear error for anything else."""
    import json

    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: np.array(data[k]) for k in data.files}
    except FileNotFoundError:
        raise ValueError(f"feed-forward file {path}: no such file") from None
    except (OSError, ValueError, EOFError) as exc:
        raise ValueError(f"feed-forward file {path}: not readable as .npz ({exc})") from None
    fmt = str(arrays["format"]) if "format" in arrays else None
    if fmt != FORMAT:
        raise ValueError(
            f"{path}: not a dahl-gym feed-forward file (format {fmt!r}, expected {FORMAT!r})"
        )
    missing = [
        k for k in ("weights", "ahead", "signs", "far", "far_signs", "meta") if k not in arrays
    ]
    if missing:
        raise ValueError(f"{path}: a feed-forward file without {', '.join(missing)}")
    written = (int(arrays["ahead"]), tuple(arrays["signs"].tolist()), tuple(arrays["far"].tolist()),
               tuple(arrays["far_signs"].tolist()))  # fmt: skip
    if written != (AHEAD, SIGNS, FAR, FAR_SIGNS):
        raise ValueError(f"{path}: written for other features (ahead {written[0]}, signs {list(written[1])}, "
                         f"far {list(written[2])}, far signs {list(written[3])}); refit it with this version")  # fmt: skip
    weights = check_weights(arrays["weights"], f"{path}: weights")
    return weights, json.loads(str(arrays["meta"]))
