"""The rig file (``rig.yaml``): the bus and the two motors of a real arm, for the CAN drivers.

::

    driver: mit-can                  # or moteus (the same shape)
    bus:
      interface: socketcan           # any python-can interface (virtual: no hardware)
      channel: can0
      bitrate: 1000000               # bit/s (default 1000000), passed to python-can; the timing's
      # data_bitrate: 5000000        # moteus: the CAN FD data phase (default 5000000), fd: true
    # reply_timeout: 0.00074         # s, bounded wait for both replies; default: the exchange's
                                     # wire time (bus.bitrate) + the firmware's and adapter's latency
    max_lost_replies: 5              # consecutive periods without a joint's reply -> fault
    joints:                          # joint 1 (shoulder), joint 2 (elbow)
      - id: 1
        model: AK80-6                # a name of MIT_MODELS, or a mapping of the ranges
        direction: 1                 # +1 / -1: the motor's positive sense is the joint's?
        zero_offset: 0.0             # rad: the joint angle where the motor reads 0
        gear_ratio: 1.0              # motor output turns per joint turn (1: direct drive)
        torque_constant: 1.0         # Nm at the motor output per unit of the reply's torque field
        torque_limit: 6.0            # Nm at the joint: the driver never commands more
      - id: 2
        model: AK80-6
        ...
    emulate:                         # optional: emulated motors on a virtual bus (rehearsal)
      scenario: paper
      process: true                  # optional: in a process of their own (real time; default
                                     # false: a thread of the server, with fault injection)
      process_priority: 50           # optional: that process at SCHED_FIFO 50 (0: SCHED_OTHER;
                                     # default: the server's policy, inherited; below the
                                     # server's it may miss the first disable, docs/hardware.md)
      process_cpus: [1]              # optional: pinned to these CPUs (default: the server's)
      can_timeout: 0.025             # s, optional (MIT): the firmware CAN timeout (default 25 ms; 0: none)
      watchdog: true                 # optional (moteus): emulate the boards' watchdog (on by default)
      default_timeout: 0.1           # s, optional (moteus): servo.default_timeout_s

Joint angle ``q = sign * position / gear_ratio + zero_offset`` (rad), velocity
``qdot = sign * velocity / gear_ratio``, joint torque ``tau = sign * gear_ratio
* torque_constant * field`` where ``field`` is the reply's torque/current field; the
command is ``t_ff = sign * tau / gear_ratio`` (Nm at the motor output). ``sign`` is
``direction`` times the model's ``axis_direction`` (-1 for the firmwares canmotorlib
flips: AK80-6 V1 and V1.1, AK10-9), so ``direction: 1`` means the same on every model.

Everything is validated here, before a driver opens the bus: a rig file with a wrong
field fails with a message naming it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from ...params import SAMPLE_PERIOD


@dataclass(frozen=True)
class MitModel:
    """The value ranges of one MIT-protocol firmware: each field maps ``[-max, max]`` onto its
    unsigned integer (position 16 bits, velocity, kp, kd, torque 12 bits).

    p_max rad, v_max rad/s, t_max Nm (command's feed-forward torque), kp_max Nm/rad,
    kd_max Nm s/rad, reply_max: the range of the reply's third field (the firmware's
    current or torque; default ``t_max``, i.e. reported in Nm). axis_direction: the
    firmware's sense of rotation against the other models' (canmotorlib's
    ``AXIS_DIRECTION``, -1 for AK80-6 V1/V1.1 and AK10-9): the driver multiplies it into
    the joint's ``direction``, as canmotorlib does. reply_bytes: the length of the
    firmware's status reply (6, 7 with the bus voltage, 8 with temperature and error).
    """

    name: str
    p_max: float  # rad
    v_max: float  # rad/s
    t_max: float  # Nm
    kp_max: float = 500.0  # Nm/rad
    kd_max: float = 5.0  # Nm s/rad
    reply_max: float | None = None  # unit of the reply field (A or Nm); None: t_max
    axis_direction: int = 1
    reply_bytes: int = 6

    def __post_init__(self) -> None:
        if self.axis_direction not in (1, -1):
            raise ValueError(
                f"motor model {self.name!r}: axis_direction must be 1 or -1, got {self.axis_direction!r}"
            )
        if self.reply_bytes not in (6, 7, 8):
            raise ValueError(
                f"motor model {self.name!r}: reply_bytes must be 6, 7 or 8, got {self.reply_bytes!r}"
            )
        for name in ("p_max", "v_max", "t_max", "kp_max", "kd_max"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(
                    f"motor model {self.name!r}: {name} must be a number > 0, got {value!r}"
                )
        if self.reply_max is None:
            object.__setattr__(self, "reply_max", float(self.t_max))
        elif not (math.isfinite(self.reply_max) and self.reply_max > 0):
            raise ValueError(
                f"motor model {self.name!r}: reply_max must be > 0, got {self.reply_max!r}"
            )


#: Firmware ranges, from dfki-ric-underactuated-lab/mini-cheetah-tmotor-python-can,
#: src/motor_driver/canmotorlib.py (the DFKI double pendulum's AK80-6 driver; line numbers
#: of commit 0ef9f89), which maps the reply's third field with the torque range (T_MIN,
#: T_MAX): reply_max = t_max. It reads 6-byte replies (canmotorlib.py:14
#: ``can_frame_fmt_recv = "=IB3x6s"``) except from the AK10-9, which adds temperature and
#: an error code (canmotorlib.py:206-209). ``AK80-6`` is the V2 firmware (T-Motor's
#: current one), as canmotorlib's ``AK80_6_V2``.
MIT_MODELS: dict[str, MitModel] = {
    m.name: m
    for m in (
        MitModel(
            "AK80-6-V1", p_max=95.5, v_max=45.0, t_max=18.0, axis_direction=-1
        ),  # canmotorlib.py:31-43
        MitModel("AK80-6-V1.1", p_max=12.5, v_max=22.5, t_max=12.0, axis_direction=-1),  # :46-58
        MitModel("AK80-6", p_max=12.5, v_max=76.0, t_max=12.0),  # V2 firmware, :61-73
        MitModel("AK80-9-V1.1", p_max=12.5, v_max=22.5, t_max=18.0),  # :76-88
        MitModel("AK80-9", p_max=12.5, v_max=25.64, t_max=18.0),  # V2 firmware, :91-103
        MitModel("AK70-10", p_max=12.5, v_max=50.0, t_max=24.0),  # V1.1, :106-118
        MitModel(
            "AK10-9", p_max=12.5, v_max=50.0, t_max=65.0, axis_direction=-1, reply_bytes=8
        ),  # V1.1, :121-133
    )
}


@dataclass(frozen=True)
class JointConfig:
    """One joint's motor (see the module docstring for the conversions)."""

    id: int
    model: MitModel | None = None  # MIT only
    direction: int = 1
    zero_offset: float = 0.0  # rad
    gear_ratio: float = 1.0
    torque_constant: float = 1.0  # Nm per unit of the reply field, at the motor output
    torque_limit: float | None = None  # Nm at the joint; None: the model's t_max * gear_ratio

    def __post_init__(self) -> None:
        if isinstance(self.id, bool) or not isinstance(self.id, int) or not 0 <= self.id <= 0x7FF:
            raise ValueError(f"joint id must be an integer in [0, 2047], got {self.id!r}")
        if self.direction not in (1, -1):
            raise ValueError(f"joint {self.id}: direction must be 1 or -1, got {self.direction!r}")
        for name in ("zero_offset", "gear_ratio", "torque_constant"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise ValueError(f"joint {self.id}: {name} must be a finite number, got {value!r}")
        if self.gear_ratio <= 0 or self.torque_constant <= 0:
            raise ValueError(f"joint {self.id}: gear_ratio and torque_constant must be > 0")
        peak = None if self.model is None else self.model.t_max * self.gear_ratio
        limit = peak if self.torque_limit is None else float(self.torque_limit)
        if limit is None or not (math.isfinite(limit) and limit > 0):
            raise ValueError(
                f"joint {self.id}: torque_limit must be a number > 0 Nm, got {self.torque_limit!r}"
            )
        if peak is not None and limit > peak:
            raise ValueError(
                f"joint {self.id}: torque_limit {limit} Nm exceeds what {self.model.name} can be commanded ({peak:g} Nm at the joint)"
            )
        object.__setattr__(self, "torque_limit", limit)

    @property
    def sign(self) -> int:
        """The motor's sense against the joint's: ``direction`` times the firmware's
        ``axis_direction`` (the user's ``direction: 1`` is canmotorlib's corrected axis)."""
        return self.direction * (1 if self.model is None else self.model.axis_direction)


@dataclass(frozen=True)
class RigConfig:
    """A parsed rig file (:func:`load_rig`)."""

    driver: str
    joints: tuple[JointConfig, JointConfig]
    interface: str = "socketcan"
    channel: str = "can0"
    bus_options: dict = field(
        default_factory=dict
    )  # passed on to python-can / the moteus transport
    reply_timeout: float | None = (
        None  # s; None: derived from the bus (the driver's default_timeout)
    )
    max_lost_replies: int = 5
    bitrate: float = 1_000_000.0  # bit/s, the nominal (arbitration) bitrate
    data_bitrate: float = 5_000_000.0  # bit/s, CAN FD's data phase (moteus)
    fd: bool = False  # CAN FD frames (moteus: true)
    period: float = SAMPLE_PERIOD  # s, the loop's period the exchange must fit
    emulate: dict | None = None  # {"scenario": ...}: emulated motors on a virtual bus
    source: str = "<dict>"

    def __post_init__(self) -> None:
        for name in ("bitrate", "data_bitrate", "period"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (
                isinstance(value, (int, float)) and math.isfinite(value) and value > 0
            ):
                raise ValueError(f"{name} must be a number > 0, got {value!r}")
        if self.reply_timeout is not None and not (
            math.isfinite(self.reply_timeout) and 0 < self.reply_timeout < 1
        ):
            raise ValueError(f"reply_timeout must be in (0, 1) s, got {self.reply_timeout!r}")
        if (
            isinstance(self.max_lost_replies, bool)
            or not isinstance(self.max_lost_replies, int)
            or self.max_lost_replies < 1
        ):
            raise ValueError(
                f"max_lost_replies must be a positive integer, got {self.max_lost_replies!r}"
            )
        if self.joints[0].id == self.joints[1].id:
            raise ValueError(
                f"the two joints need different motor ids, both are {self.joints[0].id}"
            )
        if self.emulate is not None and self.interface != "virtual":
            raise ValueError(
                "emulate: needs bus.interface: virtual (emulated motors live on python-can's virtual bus)"
            )

    @property
    def torque_limit(self) -> tuple[float, float]:
        return (self.joints[0].torque_limit, self.joints[1].torque_limit)


def _model(spec, where: str) -> MitModel:
    if isinstance(spec, str):
        if spec not in MIT_MODELS:
            raise ValueError(
                f"{where}: unknown motor model {spec!r}; known: {', '.join(MIT_MODELS)} (or give the ranges as a mapping)"
            )
        return MIT_MODELS[spec]
    if isinstance(spec, dict):
        allowed = {
            "name",
            "p_max",
            "v_max",
            "t_max",
            "kp_max",
            "kd_max",
            "reply_max",
            "axis_direction",
            "reply_bytes",
        }
        unknown = set(spec) - allowed
        if unknown:
            raise ValueError(
                f"{where}: unknown model field(s) {sorted(unknown)}; allowed: {sorted(allowed)}"
            )
        return MitModel(**{"name": "custom", **spec})
    raise ValueError(f"{where}: model must be a name or a mapping of ranges, got {spec!r}")


def load_rig(source) -> RigConfig:
    """Parse a rig file (a path to YAML, or the mapping itself)."""
    import yaml

    from ...yamlio import yaml_loader

    where = "<dict>"
    if not isinstance(source, dict):
        where = str(source)
        try:
            source = yaml.load(Path(source).read_text(), Loader=yaml_loader())  # noqa: S506
        except OSError as exc:
            raise ValueError(f"cannot read the rig file {where}: {exc}") from None
        except yaml.YAMLError as exc:
            raise ValueError(f"rig file {where} is not valid YAML: {exc}") from None
    if not isinstance(source, dict):
        raise ValueError(f"rig file {where}: expected a mapping at the top")
    allowed = {"driver", "bus", "reply_timeout", "max_lost_replies", "joints", "emulate"}
    unknown = set(source) - allowed
    if unknown:
        raise ValueError(
            f"rig file {where}: unknown key(s) {sorted(unknown)}; allowed: {sorted(allowed)}"
        )
    driver = source.get("driver", "mit-can")
    if driver not in ("mit-can", "moteus"):
        raise ValueError(f"rig file {where}: driver must be mit-can or moteus, got {driver!r}")
    bus = dict(source.get("bus") or {})
    timing = {
        "bitrate": bus.get("bitrate", 1_000_000), "data_bitrate": bus.get("data_bitrate", 5_000_000),
        "fd": bus.get("fd", driver == "moteus"),
    }  # fmt: skip
    if not isinstance(timing["fd"], bool):
        raise ValueError(f"rig file {where}: bus.fd must be true or false, got {timing['fd']!r}")
    joints = source.get("joints")
    if not isinstance(joints, list) or len(joints) != 2:
        raise ValueError(
            f"rig file {where}: joints must be a list of two motors (joint 1, joint 2)"
        )
    parsed = []
    joint_fields = {
        "id",
        "model",
        "direction",
        "zero_offset",
        "gear_ratio",
        "torque_constant",
        "torque_limit",
        "name",
    }
    for j, entry in enumerate(joints):
        place = f"rig file {where}, joint {j + 1}"
        if not isinstance(entry, dict):
            raise ValueError(f"{place}: expected a mapping")
        unknown = set(entry) - joint_fields
        if unknown:
            raise ValueError(
                f"{place}: unknown key(s) {sorted(unknown)}; allowed: {sorted(joint_fields)}"
            )
        entry = {k: v for k, v in entry.items() if k != "name"}
        if driver == "mit-can":
            if "model" not in entry:
                raise ValueError(f"{place}: the MIT driver needs a model (its value ranges)")
            entry["model"] = _model(entry["model"], place)
        elif "model" in entry:
            entry.pop("model")  # moteus reports SI units: no ranges to configure
        try:
            parsed.append(JointConfig(**entry))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{place}: {exc}") from None
    emulate = source.get("emulate")
    if emulate is not None and not isinstance(emulate, dict):
        raise ValueError(f"rig file {where}: emulate must be a mapping (e.g. {{scenario: paper}})")
    try:
        return RigConfig(
            driver=driver, joints=(parsed[0], parsed[1]), interface=str(bus.pop("interface", "socketcan")),
            channel=str(bus.pop("channel", "can0")), bus_options=bus,
            reply_timeout=None if source.get("reply_timeout") is None else float(source["reply_timeout"]),
            max_lost_replies=source.get("max_lost_replies", 5), emulate=emulate, source=where, **timing,
        )  # fmt: skip
    except (TypeError, ValueError) as exc:
        raise ValueError(f"rig file {where}: {exc}") from None
