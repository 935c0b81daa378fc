"""What both CAN drivers take from drivers.base.CanDriver, on each: the MIT driver and
moteus's two exchange paths (the direct one and moteus's cycle), emulated motors."""

import math

import pytest

pytest.importorskip("can")
pytest.importorskip("moteus")

from driver_helpers import enabled  # noqa: E402 (tests/driver_helpers.py)
from test_hardware_mit_can import rig_dict as mit_rig  # noqa: E402
from test_hardware_moteus import rig_dict as moteus_rig  # noqa: E402

from dahl_gym.hardware.drivers import DriverError  # noqa: E402
from dahl_gym.hardware.drivers.mit_can import MitCanDriver  # noqa: E402
from dahl_gym.hardware.drivers.moteus_driver import MoteusDriver  # noqa: E402
from dahl_gym.hardware.drivers.rigfile import load_rig  # noqa: E402

DRIVERS = {
    "mit-can": lambda: MitCanDriver(load_rig(mit_rig())),
    "moteus-direct": lambda: MoteusDriver(load_rig(moteus_rig()), direct=True),
    "moteus-library": lambda: MoteusDriver(load_rig(moteus_rig()), direct=False),
}


@pytest.fixture(params=list(DRIVERS))
def driver(request):
    with enabled(DRIVERS[request.param]()) as d:
        yield d


@pytest.mark.parametrize(
    ("torque", "message"),
    [
        ((math.nan, 0.0), "joint 1: non-finite torque nan"),
        ((0.5, -math.inf), "joint 2: non-finite torque -inf"),
    ],
)
def test_a_non_finite_torque_is_refused_before_a_command_is_sent(driver, torque, message):
    rounds = driver.rounds
    with pytest.raises(DriverError, match=message):
        driver.write(torque)
    assert driver.rounds == rounds and not driver._open_round


def test_the_torque_is_clipped_to_each_joints_limit(driver):
    limits = [joint.torque_limit for joint in driver.joints]
    # the MIT frame's 12-bit torque field: within one step
    assert driver.write((1e3, -1e3)) == pytest.approx((limits[0], -limits[1]), abs=15 / 4095)
