"""The hardware backend: the same controllers, policies and envs on a real arm at 1 kHz.

* :mod:`~dahl_gym.hardware.backend`: the :class:`Backend` interface (reset / measure /
  apply / close, returning a :class:`Measurement`), the :class:`SimulatorBackend` and
  :func:`open_backend` (``"sim"`` or ``"udp://HOST:PORT"``).
* :mod:`~dahl_gym.hardware.client`: :class:`UdpBackend`, the client of the arm side.
* :mod:`~dahl_gym.hardware.server`: :class:`ArmServer`, the arm side (``dahl-gym serve``):
  timing, safety, one pluggable driver.
* :mod:`~dahl_gym.hardware.drivers`: the :class:`Driver` interface, the
  :class:`EmulatorDriver` (any scenario, real time or lockstep) and :class:`EncoderDriver`,
  the base of a real arm's driver.
* :mod:`~dahl_gym.hardware.protocol`: the packets (``docs/protocol.md``).
* :mod:`~dahl_gym.hardware.safety`, :mod:`~dahl_gym.hardware.timing`: limits, watchdog,
  latched faults; jitter and deadline statistics.
* :mod:`~dahl_gym.hardware.loop`: the paper's trial on any backend (``dahl-gym run``).
* :mod:`~dahl_gym.hardware.rig_view`: :class:`BackendRig`, a backend behind the Rig's
  sample interface (what the envs step).
* :mod:`~dahl_gym.hardware.proxy`: a loopback UDP proxy that drops, delays and
  duplicates packets, to rehearse a bad network.

Standard library + numpy only; nothing here is imported by ``import dahl_gym``.
"""

from .backend import ArmFault, Backend, BackendError, Measurement, SimulatorBackend, open_backend
from .client import UdpBackend
from .drivers import Driver, DriverError, EmulatorDriver, EncoderDriver, Reading
from .loop import BackendTrial, run_backend_trial
from .protocol import Drop, Fault, Mode, State
from .rig_view import BackendRig
from .safety import SafetyLimits
from .server import ArmServer

__all__ = [
    "ArmFault",
    "ArmServer",
    "Backend",
    "BackendError",
    "BackendRig",
    "BackendTrial",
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
    "SimulatorBackend",
    "State",
    "UdpBackend",
    "open_backend",
    "run_backend_trial",
]
