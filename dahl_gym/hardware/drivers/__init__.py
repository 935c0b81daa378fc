"""Drivers: what the arm-side server reads from and writes to (``docs/hardware.md``).

The server calls a driver from its 1 ms loop only, through five methods (:class:`Driver`):
``enable()``, ``disable()``, ``reset(q0, seed)``, ``read() -> Reading`` and
``write(torque) -> applied``.

=================  ===========================================  ==========================
name (``--driver``) class                                       needs
=================  ===========================================  ==========================
``emulator``       :class:`EmulatorDriver` (the simulated rig)   nothing
``mit-can``        :class:`~.mit_can.MitCanDriver`: T-Motor AK,  ``pip install -e ".[can]"``
                   CubeMars, mini-cheetah motors on CAN          and ``--rig rig.yaml``
``moteus``         :class:`~.moteus_driver.MoteusDriver`          ``pip install -e ".[moteus]"``
                                                                and ``--rig rig.yaml``
``module:Class``   any :class:`Driver` (built with no arguments) your module
=================  ===========================================  ==========================

:class:`EncoderDriver` is the base of a driver for encoders + amplifiers in torque mode.
``import dahl_gym.hardware.drivers`` imports neither python-can nor moteus: the CAN
drivers import their library when they are built and fail with a message naming the extra.
"""

from __future__ import annotations

from .base import (
    DEFAULT_COUNTS_PER_REVOLUTION,
    Driver,
    DriverError,
    EmulatorDriver,
    EncoderDriver,
    Pair,
    Reading,
)

__all__ = [
    "DEFAULT_COUNTS_PER_REVOLUTION",
    "DRIVERS",
    "Driver",
    "DriverError",
    "EmulatorDriver",
    "EncoderDriver",
    "Pair",
    "Reading",
    "load_driver",
    "release",
]

#: Drivers selectable by name with ``dahl-gym serve --driver NAME``; the CAN ones need
#: ``--rig FILE`` (``docs/hardware.md``, "Bring up your arm"). Any other driver by
#: ``--driver package.module:ClassName`` (constructed with no arguments).
DRIVERS = {
    "emulator": "EmulatorDriver (the simulated rig of --scenario)",
    "mit-can": "MitCanDriver (MIT mini-cheetah protocol on python-can; needs --rig)",
    "moteus": "MoteusDriver (mjbots moteus library; needs --rig)",
}


def release(driver: Driver) -> None:
    """Disable ``driver`` (one that faulted may refuse with DriverError: fine at the end of
    its use), then close it."""
    try:
        driver.disable()
    except DriverError:
        pass
    driver.close()


def load_driver(spec: str, scenario="paper", seed: int = 0, rig: str | None = None) -> Driver:
    """``emulator`` (with ``scenario``, ``seed``), ``mit-can`` / ``moteus`` (with the rig
    file ``rig``), or ``module:Class`` (no arguments). Raises ValueError with the reason."""
    if spec == "emulator":
        if rig is not None:
            raise ValueError(
                "--rig is for the CAN drivers (mit-can, moteus); the emulator takes --scenario"
            )
        return EmulatorDriver(scenario, seed=seed)
    if spec in ("mit-can", "moteus"):
        if rig is None:
            raise ValueError(
                f"--driver {spec} needs --rig FILE (the rig file: bus, motor ids, models; docs/hardware.md)"
            )
        from .rigfile import load_rig

        config = load_rig(rig)
        if spec == "mit-can":
            from .mit_can import MitCanDriver

            return MitCanDriver(config, seed=seed)
        from .moteus_driver import MoteusDriver

        return MoteusDriver(config, seed=seed)
    if ":" not in spec:
        raise ValueError(
            f"unknown driver {spec!r}; valid: {', '.join(DRIVERS)} or package.module:ClassName"
        )
    import importlib

    module_name, _, attr = spec.partition(":")
    try:
        cls = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"cannot load driver {spec!r}: {exc}") from None
    driver = cls()
    if not isinstance(driver, Driver):
        raise ValueError(f"{spec!r} is not a dahl_gym.hardware.Driver")
    return driver
