"""Logs recorded elsewhere: a column map for a file's own names, non-uniform time.

``dahl-gym identify --log FILE [FILE ...] --columns t=time,q1=pos_meas1,...`` reads each
file with :func:`read_any_log`: the map names which of the file's columns is the time (s),
the joint positions (rad) and the joint torques (Nm) (``dq1``, ``dq2`` optional); a preset
name (:data:`COLUMN_PRESETS`, e.g. ``dfki`` for the DFKI double_pendulum records) stands for
a whole map. A log whose time steps are not uniform is resampled onto a uniform grid at its
median step by linear interpolation (the fits filter and differentiate, which needs one
step), and the note says so; a log with gaps or time going backwards is refused.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .experiments import Log
from .fits import IdentificationError

#: The project's own names, and what each one is.
FIELDS = {"t": "time, s", "q1": "joint 1 position, rad", "q2": "joint 2 position, rad", "tau1": "joint 1 torque, Nm",
          "tau2": "joint 2 torque, Nm", "dq1": "joint 1 velocity, rad/s (optional)", "dq2": "joint 2 velocity, rad/s (optional)"}  # fmt: skip
REQUIRED = ("t", "q1", "q2", "tau1", "tau2")
#: Named maps. ``dfki``: the DFKI double_pendulum records (``time, pos_meas1, ...,
#: tau_meas1``; the torque the motors report, which DFKI's own identification fits);
#: ``dfki-con``: the same with the commanded torque; ``dfki-short``: their older
#: ``time, pos1, pos2, vel1, vel2, tau1, tau2`` files.
COLUMN_PRESETS = {
    "dfki": "t=time,q1=pos_meas1,q2=pos_meas2,tau1=tau_meas1,tau2=tau_meas2",
    "dfki-con": "t=time,q1=pos_meas1,q2=pos_meas2,tau1=tau_con1,tau2=tau_con2",
    "dfki-short": "t=time,q1=pos1,q2=pos2,tau1=tau1,tau2=tau2",
}
#: A step further than this fraction from the median step makes the time non-uniform.
UNIFORM_TOLERANCE = 1e-6
#: A step longer than this many median steps is a gap: refused (interpolation would invent it).
MAX_GAP_STEPS = 5.0


def parse_columns(text: str | None) -> dict[str, str]:
    """``"t=time,q1=pos_meas1,..."`` or a preset name -> {our name: file column}. Names not
    given map to themselves. Errors name the bad entry."""
    if text is None:
        return {}
    text = COLUMN_PRESETS.get(text.strip(), text)
    out: dict[str, str] = {}
    for item in text.split(","):
        if not item.strip():
            continue
        key, eq, column = item.partition("=")
        key, column = key.strip(), column.strip()
        if not eq or not column:
            raise IdentificationError(f"--columns: {item.strip()!r} is not NAME=COLUMN (e.g. t=time,q1=pos_meas1); "
                                      f"presets: {', '.join(COLUMN_PRESETS)}")  # fmt: skip
        if key not in FIELDS:
            raise IdentificationError(
                f"--columns: unknown name {key!r}; the names are {', '.join(FIELDS)}"
            )
        if key in out:
            raise IdentificationError(f"--columns: {key} given twice")
        out[key] = column
    return out


def resample_uniform(t: np.ndarray, *series: np.ndarray, what: str = "log"):
    """(t_uniform (M,), series resampled (M, k) each, note or None): onto t0 + k h with h the
    median step, by linear interpolation, when the steps are not uniform; unchanged (note
    None) when they are. Refuses time that does not increase, or a gap of more than
    :data:`MAX_GAP_STEPS` steps, naming the row."""
    steps = np.diff(t)
    if len(steps) == 0:
        raise IdentificationError(f"{what}: no data rows")
    bad = np.flatnonzero(~(steps > 0))
    if bad.size:
        raise IdentificationError(
            f"{what}: time does not increase at row {bad[0] + 2} (t = {t[bad[0] + 1]:g} s after {t[bad[0]]:g} s)"
        )
    h = float(np.median(steps))
    off = np.abs(steps - h) > UNIFORM_TOLERANCE * h + 1e-12
    if not off.any():
        return t, series, None
    gap = np.flatnonzero(steps > MAX_GAP_STEPS * h)
    if gap.size:
        raise IdentificationError(f"{what}: a gap of {steps[gap[0]]:g} s at row {gap[0] + 2} ({steps[gap[0]] / h:.1f} median steps "
                                  f"of {h:g} s); cut the log there")  # fmt: skip
    n = int(np.floor((t[-1] - t[0]) / h + 1e-9)) + 1
    grid = t[0] + h * np.arange(n)
    out = tuple(
        np.column_stack([np.interp(grid, t, s[:, j]) for j in range(s.shape[1])]) for s in series
    )
    note = (f"time not uniform (median step {1e3 * h:.4g} ms, steps {1e3 * steps.min():.4g} to {1e3 * steps.max():.4g} ms, "
            f"{int(off.sum())} of {len(steps)} off by more than {UNIFORM_TOLERANCE:g}): resampled to a uniform {1e3 * h:.4g} ms "
            f"grid by linear interpolation of q and tau ({n} samples from {len(t)})")  # fmt: skip
    return grid, out, note


def read_any_log(path, name: str, columns: dict[str, str] | None = None) -> Log:
    """A log CSV with the file's own column names (``columns``: {our name: file column}, our
    names in :data:`FIELDS`); resampled to uniform time when needed. The returned log carries
    ``note`` (what was done: the columns used, any resampling) and ``source_columns``."""
    path = Path(path)
    if not path.is_file():
        raise IdentificationError(f"{path}: no such file")
    columns = dict(columns or {})
    import gzip

    with (
        gzip.open(path, "rt") if path.suffix == ".gz" else path.open()
    ) as fh:  # np.loadtxt reads .gz itself
        header = [h.strip() for h in fh.readline().strip().split(",")]
    mapping = {k: columns.get(k, k) for k in FIELDS}
    missing = [f"{k} (column {mapping[k]!r})" for k in REQUIRED if mapping[k] not in header]
    if missing:
        hint = (
            ""
            if columns
            else "; map the file's own names with --columns t=COL,q1=COL,q2=COL,tau1=COL,tau2=COL"
        )
        raise IdentificationError(f"{path}: missing {', '.join(missing)}; the file has {','.join(header)}{hint}"
                                  f" (presets: {', '.join(f'{k} = {v}' for k, v in COLUMN_PRESETS.items())})")  # fmt: skip
    try:
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except ValueError as exc:
        raise IdentificationError(f"{path}: a value is not a number ({exc})") from None
    if data.shape[1] != len(header):
        raise IdentificationError(
            f"{path}: rows have {data.shape[1]} values, the header {len(header)}"
        )
    col = lambda k: data[:, header.index(mapping[k])]  # noqa: E731
    t = col("t")
    q = np.column_stack([col("q1"), col("q2")])
    tau = np.column_stack([col("tau1"), col("tau2")])
    has_dq = mapping["dq1"] in header and mapping["dq2"] in header
    series = (q, tau) + ((np.column_stack([col("dq1"), col("dq2")]),) if has_dq else ())
    for label, arr in (("t", t[:, None]), ("q", q), ("tau", tau)):
        finite = np.isfinite(arr).all(axis=1)
        if not finite.all():
            raise IdentificationError(
                f"{path}: NaN or inf in {label} at row {int(np.flatnonzero(~finite)[0]) + 2}"
            )
    t_u, out, note = resample_uniform(t, *series, what=str(path))
    used = ", ".join(
        f"{k}={mapping[k]}" for k in FIELDS if mapping[k] in header and (k in REQUIRED or has_dq)
    )
    log = Log(name, t_u - t_u[0], tau=out[1], q=out[0], qdot=out[2] if has_dq else None)
    log.note = f"{path.name.removesuffix('.gz')}: columns {used}" + (
        f"; {note}" if note else "; time uniform"
    )  # type: ignore[attr-defined]
    log.source_columns = {k: mapping[k] for k in REQUIRED}  # type: ignore[attr-defined]
    log.resampled = note is not None  # type: ignore[attr-defined]
    log.extra = {}  # type: ignore[attr-defined]
    return log
