"""No net allocation per period in the armed loop, server and client (tracemalloc).

The server (lockstep, in a thread of this process) and the client (:class:`UdpArm`) run
one episode; after a warm-up, the memory traced by tracemalloc must not grow with the
number of periods: whatever a period allocates it frees again (the collector is off while
armed, so a leak per period would add up). A count of periods, never a time.
"""

import threading
import tracemalloc

import numpy as np
import pytest

from dahl_gym.hardware import ArmServer, SafetyLimits, UdpArm
from dahl_gym.hardware.drivers import EmulatorDriver

WARM_UP, MEASURED = 500, 3000


def drivers():
    yield "emulator", lambda: EmulatorDriver("paper")
    try:
        import can  # noqa: F401
    except ImportError:
        return
    from dahl_gym.hardware.drivers.mit_can import MitCanDriver
    from dahl_gym.hardware.drivers.rigfile import load_rig

    rig = {"bus": {"interface": "virtual", "channel": "allocations"}, "reply_timeout": 0.2, "emulate": {"scenario": "paper"},
           "joints": [{"id": 1, "model": {"p_max": 12.5, "v_max": 10, "t_max": 15}}, {"id": 2, "model": {"p_max": 12.5, "v_max": 10, "t_max": 4}}]}  # fmt: skip
    yield "mit-can", lambda: MitCanDriver(load_rig(rig))


@pytest.mark.parametrize("name, make", list(drivers()), ids=[n for n, _ in drivers()])
def test_no_net_allocation_per_period_after_warm_up(name, make):
    server = ArmServer(
        make(), mode="lockstep", limits=SafetyLimits(lockstep_timeout=30.0), log=lambda msg: None
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    torque = np.array([[0.2, 0.05]])
    try:
        with UdpArm(server.uri, timeout=20) as arm:
            arm.reset(periods=WARM_UP + 2 * MEASURED + 10)
            for _ in range(WARM_UP):
                arm.apply(torque)
            tracemalloc.start()
            try:
                for _ in range(MEASURED):  # the allocator's own caches settle here
                    arm.apply(torque)
                start = tracemalloc.get_traced_memory()[0]
                for _ in range(MEASURED):
                    arm.apply(torque)
                growth = tracemalloc.get_traced_memory()[0] - start
            finally:
                tracemalloc.stop()
            arm.disarm()
    finally:
        server.request_stop()
        thread.join(10)
    # One object kept per period would be >= 50 B x MEASURED (150 KB; the leak this guards
    # against was 112 B/period); a few hundred bytes are one-off (the bus's threads, dict
    # resizes) and were seen once in CI (356 B), so the bound is 4 KB in all.
    assert growth < 4096, (
        f"{name}: {growth} bytes more after {MEASURED} periods ({growth / MEASURED:.2f} B/period)"
    )
