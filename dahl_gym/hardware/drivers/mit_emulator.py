"""Two emulated MIT-protocol motors on python-can's ``virtual`` bus, driven by the simulated plant.

Each motor answers in the protocol's real byte format (:mod:`.mit_can`, the firmware's
truncating encoding), so :class:`~.mit_can.MitCanDriver` runs against them exactly as
against a real arm, without hardware (CI, rehearsals: ``emulate:`` in the rig file).

The plant is a :class:`dahl_gym.rig.Rig` of a scenario (joint coordinates); the rig
file's direction, zero offset and gear ratio map it to each motor's output shaft, its
torque constant maps the torque to the reply's field. A command is the MIT law
``t = kp (p_des - p) + kd (v_des - v) + t_ff`` (clipped to ``t_max``) at the motor. The
plant advances one period when both motors have their command of the round, and both
then reply with the state after it (lockstep by construction: one round, one period).

Fault injection, per joint (index 0, 1), set from a test or a benchmark: ``drop[j]``
replies to drop, ``delay[j]`` s before replying (late), ``wrong_id[j]`` (reply under
another id), ``error[j]`` (an 8-byte reply with this error code), ``reverse`` (joint 2
replies first), ``unplugged`` (nothing is received or answered: a pulled cable).

CAN timeout, as Ben Katz's mini-cheetah firmware has it (``bgkatz/motorcontrol``,
``Core/Src/fsm.c``: in motor mode, ``if (CAN_TIMEOUT > 0 && controller.timeout >
CAN_TIMEOUT) zero_commands(...)``; the counter restarts with every command frame; the
setup menu's ``t``, in commutation cycles, 0 = none): ``can_timeout`` s (None: none, the
firmware's 0). A motor in motor mode that receives no command for longer than that zeroes
its command (``timed_out[j]``, counted in ``timeouts[j]``; the torque it applies and reports
is zero) and stays in motor mode: the next command frame is applied again.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from .mit_can import ENTER_MOTOR_MODE, EXIT_MOTOR_MODE, SET_ZERO, pack_reply, require_can, unpack_command
from .emulated_plant import EmulatedPlant
from .rigfile import RigConfig


class EmulatedMitMotors(EmulatedPlant):
    """The two motors of ``rig`` answering on its virtual bus (see the module docstring)."""

    def __init__(self, rig: RigConfig, scenario="paper", seed: int = 0, temperature: int | None = None,
                 can_timeout: float | None = None) -> None:  # fmt: skip
        can = require_can()
        from ...rig import Rig
        from ...scenarios import get_scenario

        if rig.interface != "virtual":
            raise ValueError("emulated motors need bus.interface: virtual")
        self._can = can
        self._rig_type = Rig
        self.rig_config = rig
        self.joints = rig.joints
        self.ids = (rig.joints[0].id, rig.joints[1].id)
        self.scenario = get_scenario(scenario) if isinstance(scenario, str) else scenario
        self.seed = int(seed)
        self.temperature = temperature  # None: 6-byte replies; a number: 8 bytes with temperature and error
        self.bus = can.Bus(interface="virtual", channel=rig.channel, receive_own_messages=False)
        self.drop = [0, 0]
        self.delay = [0.0, 0.0]
        self.wrong_id: list[int | None] = [None, None]
        self.error = [0, 0]
        self.reverse = False
        self.unplugged = False
        self.motor_mode = [False, False]
        if can_timeout is not None and not (can_timeout > 0 and can_timeout < float("inf")):
            raise ValueError(f"can_timeout must be > 0 s (or None: none), got {can_timeout!r}")
        self.can_timeout = can_timeout
        self.timed_out = [False, False]
        self.timeouts = [0, 0]
        self._last_frame = [0.0, 0.0]  # monotonic time of each motor's last command frame (or motor-mode entry), s
        self.zero = [0.0, 0.0]  # motor-side offsets set by SET_ZERO, rad
        self.commands_received = [0, 0]
        self.periods = 0
        self.last_torque = np.zeros((1, 2))  # joint torque applied over the last period, Nm
        self.motor_torque = [0.0, 0.0]  # the same at each motor's output, Nm
        self._pending: list[tuple | None] = [None, None]
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self.reset()
        self.rig.apply(np.zeros((1, 2)))  # compile / load the plant's kernels now, not inside a bounded wait
        self.reset()

    # --- the plant --------------------------------------------------------------------

    def motor_state(self, j: int) -> tuple[float, float]:
        """(position rad, velocity rad/s) of motor j's output shaft."""
        joint = self.joints[j]
        q, v = self.rig.plant.q[0, j], self.rig.plant.qdot[0, j]
        p = joint.direction * (q - joint.zero_offset) * joint.gear_ratio - self.zero[j]
        return float(p), float(joint.direction * v * joint.gear_ratio)

    # --- the bus ----------------------------------------------------------------------
    def start(self) -> "EmulatedMitMotors":
        self._thread = threading.Thread(target=self._serve, name="emulated-mit-motors", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        self.bus.shutdown()

    def __enter__(self) -> "EmulatedMitMotors":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _serve(self) -> None:
        poll = 0.05 if self.can_timeout is None else min(0.05, self.can_timeout / 4)
        while not self._stop.is_set():
            msg = self.bus.recv(poll)
            with self._lock:
                if msg is not None and not self.unplugged:
                    self._handle(msg)
                self._check_timeout(time.monotonic())

    def _check_timeout(self, now: float) -> None:
        """The firmware's CAN timeout: a motor in motor mode without a command frame for
        longer than ``can_timeout`` zeroes its command (and stays in motor mode)."""
        if self.can_timeout is None:
            return
        for j in (0, 1):
            if self.motor_mode[j] and not self.timed_out[j] and now - self._last_frame[j] > self.can_timeout:
                self.timed_out[j] = True
                self.timeouts[j] += 1
                self.motor_torque[j] = 0.0
                self.last_torque[0, j] = 0.0

    def _reply(self, j: int, motor_torque: float = 0.0) -> None:
        if self.drop[j] > 0:
            self.drop[j] -= 1
            return
        if self.delay[j] > 0:
            time.sleep(self.delay[j])
        joint = self.joints[j]
        p, v = self.motor_state(j)
        motor_id = self.ids[j] if self.wrong_id[j] is None else self.wrong_id[j]
        temperature = self.temperature if self.temperature is not None or not self.error[j] else 40
        data = pack_reply(joint.model, motor_id, p, v, motor_torque / joint.torque_constant, temperature, self.error[j])
        self.bus.send(self._can.Message(arbitration_id=0, data=data, is_extended_id=False))

    def _handle(self, msg) -> None:
        if msg.arbitration_id not in self.ids or msg.dlc != 8:
            return  # not addressed to these motors
        j = self.ids.index(msg.arbitration_id)
        data = bytes(msg.data)
        if data in (ENTER_MOTOR_MODE, EXIT_MOTOR_MODE, SET_ZERO):
            if data == ENTER_MOTOR_MODE:
                self.motor_mode[j] = True
                self._last_frame[j], self.timed_out[j] = time.monotonic(), False
            elif data == EXIT_MOTOR_MODE:
                self.motor_mode[j] = False
            elif not self.motor_mode[j]:
                self.zero[j] += self.motor_state(j)[0]
            self._reply(j)
            return
        self.commands_received[j] += 1
        self._last_frame[j], self.timed_out[j] = time.monotonic(), False
        self._pending[j] = unpack_command(self.joints[j].model, data)
        if self._pending[0] is None or self._pending[1] is None:
            return
        motor_torque = [0.0, 0.0]
        joint_torque = self.last_torque
        for k in (0, 1):
            joint = self.joints[k]
            p_des, v_des, kp, kd, t_ff = self._pending[k]
            p, v = self.motor_state(k)
            t = kp * (p_des - p) + kd * (v_des - v) + t_ff if self.motor_mode[k] else 0.0
            t_max = joint.model.t_max
            t = t_max if t > t_max else (-t_max if t < -t_max else t)
            motor_torque[k] = t
            joint_torque[0, k] = joint.direction * joint.gear_ratio * t
        self._pending = [None, None]
        self.motor_torque = motor_torque
        self.rig.apply(joint_torque)
        self.periods += 1
        for k in ((1, 0) if self.reverse else (0, 1)):
            self._reply(k, motor_torque[k])
