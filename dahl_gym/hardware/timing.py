"""Timing statistics of the arm side's 1 ms loop: period jitter, deadline misses, overruns.

Jitter is ``|t_k - t_{k-1} - h|``, the deviation of each measured period (time between
two consecutive ticks of the loop, read on the monotonic clock) from the nominal h.
It is kept in a 1 us histogram, so the percentiles are exact to 1 us and the memory is
bounded however long the run.
"""

from __future__ import annotations

import numpy as np

BIN_NS = 1_000  # 1 us
BINS = 20_001  # up to 20 ms; longer deviations land in the last bin (the max stays exact)


class TimingStats:
    """Per-episode timing of the real-time loop (counts, histogram, max)."""

    def __init__(self, dt: float) -> None:
        self.dt_ns = int(round(dt * 1e9))
        self.histogram = np.zeros(BINS, dtype=np.int64)
        self.reset()

    def reset(self) -> None:
        self.histogram[:] = 0
        self.periods = 0  # periods run in the episode (real time: ticks; lockstep: commands)
        self.measured = 0  # periods with a measured length (real-time mode only)
        self.max_ns = 0
        self.deadline_misses = 0  # periods without a valid command by the deadline
        self.late_commands = 0  # commands that arrived after their deadline
        self.overruns = 0  # ticks that started more than one period late (schedule re-anchored)
        self.miss_run = 0  # consecutive deadline misses up to now
        self.longest_miss_run = 0  # the longest such run in the episode
        self._jitter: tuple[int, tuple[int, int, int]] = (
            0,
            (-1, -1, -1),
        )  # (measured, value) of the last jitter_ns

    def miss(self) -> None:
        """Book one deadline miss (and the run of consecutive misses it extends)."""
        self.deadline_misses += 1
        self.miss_run += 1
        if self.miss_run > self.longest_miss_run:
            self.longest_miss_run = self.miss_run

    def add_period(self, period_ns: int) -> None:
        """Book one measured period (ns between two ticks)."""
        dev = abs(period_ns - self.dt_ns)
        if dev > self.max_ns:
            self.max_ns = dev
        self.histogram[min(dev // BIN_NS, BINS - 1)] += 1
        self.measured += 1

    def percentile_ns(self, p: float) -> int:
        """The p-th percentile of the jitter, ns (upper edge of its 1 us bin); -1 if none."""
        if self.measured == 0:
            return -1
        top = min(self.max_ns // BIN_NS, BINS - 1) + 1  # no bin above the max's is filled
        cumulative = np.cumsum(self.histogram[:top])
        index = int(np.searchsorted(cumulative, np.ceil(p / 100.0 * self.measured)))
        return min((index + 1) * BIN_NS, self.max_ns) if index < BINS - 1 else self.max_ns

    def jitter_ns(self) -> tuple[int, int, int]:
        """(p50, p99, max) of the jitter in ns; (-1, -1, -1) when nothing was measured.

        Cached until the next measured period: a status asked for many times within one
        period (a burst of STATUS controls) costs the histogram pass once.
        """
        if self.measured == 0:
            return (-1, -1, -1)
        if self._jitter[0] != self.measured:
            self._jitter = (
                self.measured,
                (self.percentile_ns(50), self.percentile_ns(99), self.max_ns),
            )
        return self._jitter[1]


def timing_summary(
    periods: int, misses: int, late: int, overruns: int, jitter_ns, dropped: dict, **extra
) -> dict:
    """The timing dict put in episode info and printed by ``dahl-gym run``."""
    p50, p99, peak = jitter_ns
    us = lambda ns: None if ns < 0 else ns / 1e3  # noqa: E731
    return {
        "periods": int(periods),
        "deadline_misses": int(misses),
        "deadline_miss_percent": 100.0 * misses / periods if periods else 0.0,
        "late_commands": int(late),
        "overruns": int(overruns),
        "jitter_p50_us": us(p50),
        "jitter_p99_us": us(p99),
        "jitter_max_us": us(peak),
        "dropped": dict(dropped),
        **extra,
    }
