"""The hardware backend: the same controllers, policies and envs on a real arm at 1 kHz.

The sample interface itself (:class:`~dahl_gym.arm.Arm`, :class:`~dahl_gym.arm.Measurement`)
lives in :mod:`dahl_gym.arm`, its resolver :func:`~dahl_gym.arms.open_arm` in
:mod:`dahl_gym.arms`; the closed loop in :mod:`dahl_gym.runner`. This package is the arm side
and the link:

* :mod:`~dahl_gym.hardware.client`: :class:`UdpArm`, the client of the arm side (an ``Arm``).
* :mod:`~dahl_gym.hardware.server`: :class:`ArmServer`, the arm side (``dahl-gym serve``):
  timing, safety, one pluggable driver.
* :mod:`~dahl_gym.hardware.drivers` (a package): the :class:`Driver` interface, the
  :class:`EmulatorDriver` (any scenario, real time or lockstep), :class:`EncoderDriver`
  (the base of a real arm's driver), and the CAN motor drivers behind optional extras:
  ``mit-can`` (MIT mini-cheetah protocol on python-can) and ``moteus``, each with
  emulated motors on python-can's virtual bus (``--rig rig.yaml``).
* :mod:`~dahl_gym.hardware.protocol`: the packets (``docs/protocol.md``).
* :mod:`~dahl_gym.hardware.safety`, :mod:`~dahl_gym.hardware.timing`: limits, watchdog,
  latched faults; jitter and deadline statistics.
* :mod:`~dahl_gym.hardware.proxy`: a loopback UDP proxy that drops, delays and
  duplicates packets, to rehearse a bad network.
* :mod:`~dahl_gym.hardware.recording`, :mod:`~dahl_gym.hardware.faults`: a driver that
  records every call and injects faults, a raw attacking client and a flooder (the
  fault-injection tests and ``python -m benchmarks.faults``).

Standard library + numpy only (python-can and moteus only inside their drivers, when
built); nothing here is imported by ``import dahl_gym``.
"""

from ..arm import ArmError, ArmFault, Measurement
from .client import UdpArm
from .drivers import Driver, DriverError, EmulatorDriver, EncoderDriver, Reading
from .protocol import Drop, Fault, Mode, State
from .safety import SafetyLimits
from .server import ArmServer

__all__ = [
    "ArmError",
    "ArmFault",
    "ArmServer",
    "Drop",
    "Driver",
    "DriverError",
    "EmulatorDriver",
    "EncoderDriver",
    "Fault",
    "Measurement",
    "Mode",
    "Reading",
    "SafetyLimits",
    "State",
    "UdpArm",
]
