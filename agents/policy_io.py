"""The exported policy file: plain arrays plus a JSON metadata string, in one ``.npz``.

Numpy only (no torch): this is what the hardware backend loads.

Layout of ``policy.npz`` (read with ``np.load(path, allow_pickle=False)``):

=================  ===========================================================
key                content
=================  ===========================================================
``metadata``       0-d unicode array: a JSON object (see :data:`REQUIRED_METADATA`)
``w0``, ``b0``...  the actor's dense layers, ``w_i`` (out, in) float32, ``b_i`` (out,)
``obs_mean``       (obs_size,) float64, observation normalisation (if ``obs_norm``)
``obs_var``        (obs_size,) float64
=================  ===========================================================

The deterministic action is ``out(W_L h_{L-1} + b_L)``, ``h_i = act(W_i h_{i-1} + b_i)``,
``h_0 = clip((obs - mean) / sqrt(var + eps), -clip, clip)`` (when normalised); ``act``
is ``metadata["activation"]`` and ``out`` is ``"tanh"`` (SAC, TD3) or ``"clip"`` to
[-1, 1] (PPO, whose mean SB3 clips to the action space).

An **ensemble** (``dahl-gym export RUN RUN ... --out ens.npz``, :class:`EnsemblePolicy`)
acts with the mean of its members' deterministic actions. Its file holds the members'
arrays under ``m<k>.`` (``m0.metadata``, ``m0.w0``, ``m0.b0``, ... as above) and a
top-level ``metadata`` with ``ensemble`` (the number of members) and the entries every
member shares (:data:`SHARED_METADATA`: what the controller is built from).
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "dahl-gym-residual-policy"
FORMAT_VERSION = 1
ACTIVATIONS = ("relu", "tanh", "elu", "leaky_relu", "silu")
OUTPUTS = ("tanh", "clip")
REQUIRED_METADATA = (
    "format", "format_version", "algo", "baseline", "baseline_gains", "action_period", "residual_scale",
    "torque_limit", "obs_size", "activation", "output", "num_layers", "obs_norm",
)  # fmt: skip
#: What the controller and the env are built from: the members of an ensemble must agree on these.
SHARED_METADATA = (
    "baseline", "baseline_gains", "action_period", "residual_scale", "torque_limit", "observe_disturbance",
    "residual_gate", "preview", "observe_previous_action", "compensate_disturbance", "residual_ramp", "duration",
    "observer_bandwidth", "filter_bandwidth", "compensation_period", "velocity_lag",
)  # fmt: skip


class PolicyFileError(ValueError):
    """A file that is not a readable dahl-gym policy export (the message says why)."""


def _activate(name: str, x: np.ndarray) -> np.ndarray:
    if name == "relu":
        return np.maximum(x, 0.0, dtype=np.float32)
    if name == "tanh":
        return np.tanh(x)
    if name == "elu":
        return np.where(x > 0, x, np.expm1(np.minimum(x, 0))).astype(np.float32)
    if name == "leaky_relu":
        return np.where(x > 0, x, np.float32(0.01) * x).astype(np.float32)
    if name == "silu":
        return (x / (1.0 + np.exp(-x))).astype(np.float32)
    raise PolicyFileError(f"unknown activation {name!r}; valid: {', '.join(ACTIVATIONS)}")


@dataclass
class NumpyPolicy:
    """A deterministic MLP actor in float32 numpy, as exported.

    weights / biases: per dense layer, (out, in) and (out,) float32.
    obs_mean / obs_var: observation normalisation (None: the env's observation as is).
    metadata: the JSON metadata (baseline, action period, scaling, versions...).
    """

    weights: list[np.ndarray]
    biases: list[np.ndarray]
    activation: str
    output: str
    metadata: dict[str, Any] = field(default_factory=dict)
    obs_mean: np.ndarray | None = None
    obs_var: np.ndarray | None = None
    obs_epsilon: float = 1e-8
    obs_clip: float = 10.0

    def __post_init__(self) -> None:
        if self.activation not in ACTIVATIONS:
            raise PolicyFileError(
                f"unknown activation {self.activation!r}; valid: {', '.join(ACTIVATIONS)}"
            )
        if self.output not in OUTPUTS:
            raise PolicyFileError(
                f"unknown output transform {self.output!r}; valid: {', '.join(OUTPUTS)}"
            )
        if not self.weights or len(self.weights) != len(self.biases):
            raise PolicyFileError(
                "a policy needs as many biases as weight matrices, at least one layer"
            )
        self.weights = [np.ascontiguousarray(w, dtype=np.float32) for w in self.weights]
        self.biases = [np.ascontiguousarray(b, dtype=np.float32) for b in self.biases]
        size = self.weights[0].shape[1]
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            if w.ndim != 2 or b.shape != (w.shape[0],) or w.shape[1] != size:
                raise PolicyFileError(
                    f"layer {i}: weight {w.shape} and bias {b.shape} do not chain (input {size})"
                )
            if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
                raise PolicyFileError(f"layer {i}: non-finite weights")
            size = w.shape[0]
        if size != 2:
            raise PolicyFileError(f"the last layer must give 2 actions, gives {size}")
        if (self.obs_mean is None) != (self.obs_var is None):
            raise PolicyFileError("obs_mean and obs_var come together")
        if self.obs_mean is not None:
            self.obs_mean = np.asarray(self.obs_mean, dtype=np.float64)
            self.obs_var = np.asarray(self.obs_var, dtype=np.float64)
            if self.obs_mean.shape != (self.obs_size,) or self.obs_var.shape != (self.obs_size,):
                raise PolicyFileError(f"obs_mean/obs_var must have shape ({self.obs_size},)")

    @property
    def obs_size(self) -> int:
        return int(self.weights[0].shape[1])

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """The observation the network sees, (n, obs_size) float32."""
        if self.obs_mean is None:
            return np.asarray(obs, dtype=np.float32)
        x = (np.asarray(obs, dtype=np.float32) - self.obs_mean) / np.sqrt(
            self.obs_var + self.obs_epsilon
        )
        return np.clip(x, -self.obs_clip, self.obs_clip).astype(np.float32)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic actions (n, 2) in [-1, 1] for observations (n, obs_size)."""
        x = self.normalize(np.atleast_2d(obs))
        if x.shape[1] != self.obs_size:
            raise ValueError(f"observation must have {self.obs_size} entries, got {x.shape[1]}")
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = x @ w.T + b
            if i < last:
                x = _activate(self.activation, x)
        return np.tanh(x) if self.output == "tanh" else np.clip(x, -1.0, 1.0)

    # --- files ------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write the ``.npz`` (no pickled objects); returns the path."""
        meta, arrays = self._arrays()
        _write_npz(path, arrays)
        self.metadata = meta
        return Path(path)

    def _arrays(self) -> tuple[dict, dict[str, np.ndarray]]:
        """(the full metadata, the file's arrays) of this policy."""
        meta = dict(self.metadata)
        meta.update(
            format=FORMAT,
            format_version=FORMAT_VERSION,
            activation=self.activation,
            output=self.output,
            num_layers=len(self.weights),
            obs_size=self.obs_size,
            obs_norm=None
            if self.obs_mean is None
            else {"epsilon": self.obs_epsilon, "clip": self.obs_clip},
        )
        missing = [k for k in REQUIRED_METADATA if k not in meta]
        if missing:
            raise ValueError(f"policy metadata lacks {', '.join(missing)}")
        arrays: dict[str, np.ndarray] = {"metadata": np.array(json.dumps(meta, sort_keys=True))}
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            arrays[f"w{i}"], arrays[f"b{i}"] = w, b
        if self.obs_mean is not None:
            arrays["obs_mean"], arrays["obs_var"] = self.obs_mean, self.obs_var
        return meta, arrays


class EnsemblePolicy:
    """The mean of several policies' deterministic actions: an ensemble of training seeds.

    members: two or more :class:`NumpyPolicy` with one observation size and the same
    :data:`SHARED_METADATA` (baseline and gains, action period, residual bound, what the
    policy observes...; :class:`PolicyFileError` naming the first entry that differs).
    ``act`` (n, obs_size) -> (n, 2) in [-1, 1], as a :class:`NumpyPolicy`; ``metadata``:
    the shared entries, ``algo`` (e.g. ``"sac x5"``), ``ensemble`` (the number of members)
    and ``members`` (each member's run, algo, seed and steps). Works wherever a policy
    does (``ResidualController``, ``dahl-gym evaluate``/``run``/``serve``); fine-tuning
    takes one of its runs instead.
    """

    def __init__(self, members: list[NumpyPolicy]) -> None:
        members = list(members)
        if len(members) < 2:
            raise PolicyFileError(f"an ensemble needs at least 2 policies, got {len(members)}")
        if any(not isinstance(m, NumpyPolicy) for m in members):
            raise PolicyFileError(
                "an ensemble's members are single policies (an ensemble cannot be a member)"
            )
        sizes = sorted({m.obs_size for m in members})
        if len(sizes) > 1:
            raise PolicyFileError(f"ensemble members observe different sizes {sizes}")
        first = members[0].metadata
        for key in SHARED_METADATA:
            values = [m.metadata.get(key) for m in members]
            if any(v != values[0] for v in values):
                raise PolicyFileError(f"ensemble members differ in {key}: {values}")
        self.members = members
        algos = sorted({str(m.metadata.get("algo", "policy")) for m in members})
        self.metadata: dict[str, Any] = {k: first[k] for k in SHARED_METADATA if k in first}
        self.metadata.update(
            algo=f"{'+'.join(algos)} x{len(members)}",
            ensemble=len(members),
            members=[
                {k: m.metadata.get(k) for k in ("run", "algo", "seed", "steps", "model_file")}
                for m in members
            ],
        )

    @property
    def obs_size(self) -> int:
        return self.members[0].obs_size

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The members' mean deterministic action, (n, 2) in [-1, 1], for (n, obs_size) observations."""
        total = self.members[0].act(obs).astype(np.float64)
        for m in self.members[1:]:
            total += m.act(obs)
        return (total / len(self.members)).astype(np.float32)

    def save(self, path: str | Path) -> Path:
        """Write the ensemble's ``.npz`` (no pickled objects; layout in the module docstring)."""
        arrays: dict[str, np.ndarray] = {}
        for k, m in enumerate(self.members):
            meta, member = m._arrays()
            missing = [key for key in REQUIRED_METADATA if key not in meta]
            if missing:
                raise ValueError(f"member {k}: policy metadata lacks {', '.join(missing)}")
            arrays.update({f"m{k}.{name}": a for name, a in member.items()})
            arrays[f"m{k}.metadata"] = np.array(json.dumps(meta, sort_keys=True))
        top = dict(self.metadata, format=FORMAT, format_version=FORMAT_VERSION)
        arrays["metadata"] = np.array(json.dumps(top, sort_keys=True))
        _write_npz(path, arrays)
        self.metadata = top
        return Path(path)


def _write_npz(path: str | Path, arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` to ``path`` whole or not at all (a temporary file, then a rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
    tmp.replace(path)


def load_policy(path: str | Path) -> NumpyPolicy | EnsemblePolicy:
    """Read an exported policy (or ensemble); :class:`PolicyFileError` naming the problem otherwise."""
    path = Path(path)
    if not path.is_file():
        raise PolicyFileError(f"{path}: no such file")
    with open(path, "rb") as fh:
        magic = fh.read(4)
    if (
        magic != b"PK\x03\x04"
    ):  # not a zip archive, so no .npz (README.md, a .npy, a .zip model is one though)
        raise PolicyFileError(
            f"{path}: not a policy export (a .npz written by `dahl-gym export RUN --out POLICY.npz`) or a training run folder"
        )
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        raise PolicyFileError(f"{path}: not a readable .npz file ({exc})") from None
    except ValueError:  # pickled object arrays, refused: a policy export holds plain arrays only
        raise PolicyFileError(
            f"{path}: not a plain-array .npz policy file: it holds pickled objects, which dahl-gym never loads "
            "(a policy export from `dahl-gym export` has none)"
        ) from None
    if not isinstance(arrays, dict) or "metadata" not in arrays:
        raise PolicyFileError(f"{path}: not a dahl-gym policy file (no 'metadata' entry)")
    try:
        meta = json.loads(str(arrays["metadata"][()]))
    except (json.JSONDecodeError, TypeError, ValueError) as exc:
        raise PolicyFileError(f"{path}: metadata is not valid JSON ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise PolicyFileError(
            f"{path}: not a dahl-gym policy file (format {meta.get('format') if isinstance(meta, dict) else None!r}, expected {FORMAT!r})"
        )
    if meta.get("format_version") != FORMAT_VERSION:
        raise PolicyFileError(
            f"{path}: policy format version {meta.get('format_version')!r}, this dahl-gym reads {FORMAT_VERSION}"
        )
    if "ensemble" in meta:
        return _load_ensemble(path, arrays, meta)
    return _policy_from_arrays(path, arrays, meta)


def _load_ensemble(path: Path, arrays: dict[str, np.ndarray], meta: dict) -> EnsemblePolicy:
    try:
        count = int(meta["ensemble"])
    except (TypeError, ValueError):
        raise PolicyFileError(
            f"{path}: ensemble must be a number of members, got {meta['ensemble']!r}"
        ) from None
    members = []
    for k in range(count):
        prefix = f"m{k}."
        sub = {name[len(prefix) :]: a for name, a in arrays.items() if name.startswith(prefix)}
        if "metadata" not in sub:
            raise PolicyFileError(
                f"{path}: ensemble of {count} but member {k} is missing ({prefix}metadata)"
            )
        try:
            member_meta = json.loads(str(sub["metadata"][()]))
        except (json.JSONDecodeError, TypeError, ValueError) as exc:
            raise PolicyFileError(
                f"{path}: member {k}'s metadata is not valid JSON ({exc})"
            ) from None
        if not isinstance(member_meta, dict):
            raise PolicyFileError(f"{path}: member {k}'s metadata is not a JSON object")
        members.append(_policy_from_arrays(Path(f"{path} (member {k})"), sub, member_meta))
    try:
        ensemble = EnsemblePolicy(members)
    except PolicyFileError as exc:
        raise PolicyFileError(f"{path}: {exc}") from None
    ensemble.metadata = {**meta, **{k: v for k, v in ensemble.metadata.items() if k not in meta}}
    return ensemble


def _policy_from_arrays(path: Path, arrays: dict[str, np.ndarray], meta: dict) -> NumpyPolicy:
    missing = [k for k in REQUIRED_METADATA if k not in meta]
    if missing:
        raise PolicyFileError(f"{path}: metadata lacks {', '.join(missing)}")
    layers = int(meta["num_layers"])
    names = [f"{p}{i}" for i in range(layers) for p in ("w", "b")]
    absent = [n for n in names if n not in arrays]
    if absent:
        raise PolicyFileError(f"{path}: missing arrays {', '.join(absent)}")
    norm = meta["obs_norm"]
    if norm is not None and ("obs_mean" not in arrays or "obs_var" not in arrays):
        raise PolicyFileError(
            f"{path}: metadata says the observation is normalised but obs_mean/obs_var are missing"
        )
    try:
        return NumpyPolicy(
            weights=[arrays[f"w{i}"] for i in range(layers)],
            biases=[arrays[f"b{i}"] for i in range(layers)],
            activation=meta["activation"],
            output=meta["output"],
            metadata=meta,
            obs_mean=arrays.get("obs_mean") if norm is not None else None,
            obs_var=arrays.get("obs_var") if norm is not None else None,
            obs_epsilon=float(norm["epsilon"]) if norm is not None else 1e-8,
            obs_clip=float(norm["clip"]) if norm is not None else 10.0,
        )
    except PolicyFileError as exc:
        raise PolicyFileError(f"{path}: {exc}") from None
