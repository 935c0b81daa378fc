"""Where a real-time process runs: its scheduling priority, shared by both ends of the loop.

The arm side (``dahl-gym serve``), the client of ``dahl-gym run --rt-priority`` and
fine-tuning's actor all put themselves at SCHED_FIFO with :func:`set_realtime_priority`;
this small module lets the client side do so without importing the arm-side server.
"""

from __future__ import annotations

import os


def set_realtime_priority(priority: int) -> str | None:
    """SCHED_FIFO at ``priority`` for this process; returns an error message or None."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError, ValueError) as exc:
        return f"could not set SCHED_FIFO priority {priority}: {exc}"
    return None
