"""Helpers shared by the CAN driver tests (test_hardware_mit_can.py, test_hardware_moteus.py,
test_hardware_can_timeouts.py)."""

from __future__ import annotations

import contextlib

from dahl_gym.hardware.drivers import DriverError


@contextlib.contextmanager
def enabled(driver):
    """``driver`` reset and enabled; afterwards disabled (a test may have faulted it, so a
    refused disable is fine) and closed, also when the reset or the enable raised."""
    try:
        driver.reset()
        driver.enable()
        yield driver
    finally:
        try:
            driver.disable()
        except DriverError:
            pass
        driver.close()
