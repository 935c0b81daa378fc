"""Where a real-time process runs: its scheduling priority, CPUs, memory and timer slack.

The arm side (``dahl-gym serve``), the client of ``dahl-gym run --rt-priority`` and
fine-tuning's actor all put themselves at SCHED_FIFO with :func:`set_realtime_priority`;
this small module lets the client side do so without importing the arm-side server.
Each function is best effort and returns an error message (or None) instead of raising.
"""

from __future__ import annotations

import contextlib
import os
import sys


def set_realtime_priority(priority: int) -> str | None:
    """SCHED_FIFO at ``priority`` for this process; returns an error message or None."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError, ValueError) as exc:
        return f"could not set SCHED_FIFO priority {priority}: {exc}"
    return None


def set_cpu_affinity(cpus) -> str | None:
    """Pin this process to ``cpus`` (a set of CPU numbers); an error message or None."""
    try:
        os.sched_setaffinity(0, set(cpus))
    except (AttributeError, OSError, ValueError) as exc:
        return f"could not pin to CPU(s) {sorted(cpus)}: {exc}"
    return None


def lock_memory() -> str | None:
    """``mlockall(MCL_CURRENT | MCL_FUTURE)``: no page of the server is swapped out or
    faulted in lazily mid-period; returns an error message (not permitted here) or None."""
    if not sys.platform.startswith("linux"):
        return "mlockall: Linux only"
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        if libc.mlockall(1 | 2) != 0:  # MCL_CURRENT | MCL_FUTURE
            return f"mlockall refused: {os.strerror(ctypes.get_errno())} (needs CAP_IPC_LOCK or a large RLIMIT_MEMLOCK)"
    except (OSError, AttributeError) as exc:  # pragma: no cover
        return f"mlockall unavailable: {exc}"
    return None


def set_timer_slack(ns: int = 1) -> None:
    """Ask Linux for 1 ns timer slack (sleeps wake closer to their deadline); best effort."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL(None).prctl(29, ns, 0, 0, 0)  # PR_SET_TIMERSLACK
        except (OSError, AttributeError):  # pragma: no cover
            pass


@contextlib.contextmanager
def placed(cpus=None, rt_priority: int | None = None):
    """Run the ``with`` body pinned to ``cpus`` and at SCHED_FIFO ``rt_priority`` (either
    None: left as it is), then put this process back as it was (its CPUs, scheduler and
    priority), so that what it starts afterwards (training workers) does not inherit the
    placement. Yields the list of what could not be set (messages); best effort."""
    problems: list[str] = []
    saved_cpus = os.sched_getaffinity(0) if cpus else None
    saved_policy = None
    if rt_priority is not None:
        saved_policy = (os.sched_getscheduler(0), os.sched_getparam(0))
    try:
        if cpus:
            problems += [p for p in [set_cpu_affinity(cpus)] if p]
        if rt_priority is not None:
            problems += [p for p in [set_realtime_priority(int(rt_priority))] if p]
        yield problems
    finally:
        if saved_policy is not None:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, *saved_policy)
        if saved_cpus is not None:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, saved_cpus)
