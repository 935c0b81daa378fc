"""An armed episode of the arm side (from ARM to disarm, fault or stop): its timing
statistics and its log, one CSV per episode (``episode-0001.csv``...) replayable by
``dahl-gym simulate``. Rows are streamed to a ``.csv.tmp`` (the file object's buffer bounds
the memory), moved into place when the episode ends; a full disk ends the log, not the
episode."""

from __future__ import annotations

import math
import os
from pathlib import Path

from .drivers import Reading
from .timing import TimingStats

LOG_COLUMNS = (
    "t",
    "tau1",
    "tau2",
    "q1",
    "q2",
    "dq1",
    "dq2",
    "cmd1",
    "cmd2",
    "sample",
    "wall",
    "flags",
)
TRUTH_COLUMNS = ("true_q1", "true_q2", "true_dq1", "true_dq2")
LOG_FLAG_HELD, LOG_FLAG_LIMITED, LOG_FLAG_FAULT = 1, 2, 4


class Episode:
    """Bookkeeping of one armed episode: timing, retransmissions, its log file.

    Args:
        index: 1, 2, ... (the log's name). dt: period, s. truth: the driver reports the true
        state too (an emulator): the log gets :data:`TRUTH_COLUMNS`.
    """

    def __init__(self, index: int, dt: float, truth: bool) -> None:
        self.index = index
        self.stats = TimingStats(dt)
        self.log_file = None  # the episode's CSV (a .tmp until the episode ends)
        self.log_path: Path | None = None
        self.rows = 0  # rows written to log_file
        self.retransmissions = 0
        self.truth = truth
        self.start_ns = 0
        self.limited = 0

    def open_log(self, log_dir: Path | None, log) -> None:
        """Start the episode's CSV in ``log_dir`` (none if None); ``log`` says why it cannot."""
        if log_dir is None:
            return
        try:
            log_dir.mkdir(parents=True, exist_ok=True)
            self.log_path = log_dir / f"episode-{self.index:04d}.csv"
            self.log_file = open(self.log_path.with_suffix(".csv.tmp"), "w", buffering=1 << 16)  # noqa: SIM115
            self.log_file.write(
                ",".join(LOG_COLUMNS + (TRUTH_COLUMNS if self.truth else ())) + "\n"
            )
        except OSError as exc:
            log(f"cannot write the episode log: {exc}")
            self.log_file = None

    def record(self, reading: Reading, t: float, wall: float, command, applied, sample: int,
               flags: int, log) -> None:  # fmt: skip
        """One log row: t s, applied torque Nm, q rad, qdot rad/s, the command Nm (NaN if
        none), the sample, the wall clock s since the first sample, the LOG_FLAG_* bits."""
        if self.log_file is None:
            return
        cmd = command if command is not None else (math.nan, math.nan)
        row = (t, applied[0], applied[1], reading.q[0], reading.q[1], reading.qdot[0], reading.qdot[1], cmd[0], cmd[1],
               sample, wall, flags)  # fmt: skip
        if self.truth:
            row += (
                reading.true_q[0],
                reading.true_q[1],
                reading.true_qdot[0],
                reading.true_qdot[1],
            )
        try:
            self.log_file.write(
                ",".join(repr(v) if isinstance(v, float) else str(v) for v in row) + "\n"
            )
        except OSError as exc:  # a full disk ends the log, not the episode
            log(f"episode log stopped: {exc}")
            self.log_file.close()
            self.log_file = None
            return
        self.rows += 1

    def close_log(self, log) -> None:
        """Close the episode's CSV and move it into place (none if no period ran)."""
        fh, self.log_file = self.log_file, None
        if fh is None:
            return
        tmp = self.log_path.with_suffix(".csv.tmp")
        try:
            fh.close()
            if self.rows:
                os.replace(tmp, self.log_path)
                log(f"wrote {self.log_path}")
            else:
                tmp.unlink()
        except OSError as exc:
            log(f"cannot write the episode log: {exc}")

    def summary(self, dropped: dict, kernel_drops: int, rate_limited: int) -> str:
        """The line the server logs when the episode ends."""
        s = self.stats
        p50, p99, peak = s.jitter_ns()
        jitter = (
            "n/a (lockstep)"
            if p50 < 0
            else f"jitter p50/p99/max {p50 / 1e3:.0f}/{p99 / 1e3:.0f}/{peak / 1e3:.0f} us"
        )
        return (
            f"episode {self.index}: {s.periods} periods, {s.deadline_misses} deadline misses, "
            f"{s.late_commands} late, {s.overruns} overruns, {jitter}, dropped {dropped or 0}"
            + (
                f", {kernel_drops} dropped by the kernel so far (receive buffer full)"
                if kernel_drops
                else ""
            )
            + (f", {rate_limited} replies rate-limited so far" if rate_limited else "")
            + (f", longest run of misses {s.longest_miss_run}" if s.deadline_misses else "")
        )
