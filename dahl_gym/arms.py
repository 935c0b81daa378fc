"""The resolver of arm specs: which :class:`~dahl_gym.arm.Arm` implementation a spec names.

It lives beside the implementations (the simulated :class:`~dahl_gym.rig.Rig`, the UDP link
:class:`~dahl_gym.hardware.client.UdpArm`), so the interface module :mod:`dahl_gym.arm`
imports none of them. ``from dahl_gym import open_arm`` is the short way in.
"""

from __future__ import annotations

from .arm import Arm
from .rig import Rig


def open_arm(spec="paper", num_envs: int = 1, **kwargs) -> Arm:
    """The arm a spec names; the one place that knows the schemes.

    * an :class:`Arm`: returned as is (``num_envs`` must match);
    * ``"udp://HOST:PORT"``: :class:`~dahl_gym.hardware.client.UdpArm`, one arm behind
      ``dahl-gym serve`` (kwargs: ``key``, ``timeout``; the scenario is the server's);
    * ``"sim"`` (with ``scenario=`` in kwargs, default ``paper``), a scenario name, a
      scenario file, a :class:`~dahl_gym.scenarios.Scenario` or a
      :class:`~dahl_gym.params.PlantParams`: a simulated :class:`~dahl_gym.rig.Rig` of
      ``num_envs`` rows (kwargs: ``dt``, ``substeps``, ``rng``).
    """
    if isinstance(spec, Arm):
        if spec.num_envs != num_envs:
            raise ValueError(f"the arm has {spec.num_envs} rows, {num_envs} were asked for")
        if kwargs:
            raise ValueError(f"an Arm object takes no options, got {', '.join(kwargs)}")
        return spec
    if isinstance(spec, str) and spec.startswith("udp://"):
        from .hardware.client import UdpArm  # here: the hardware package loads only when asked

        if num_envs != 1:
            raise ValueError(f"a UDP arm is one arm: num_envs must be 1, got {num_envs}")
        kwargs.pop("scenario", None)
        return UdpArm(spec, **kwargs)
    if isinstance(spec, str) and "://" in spec:
        raise ValueError(
            f"unknown arm scheme in {spec!r}; valid: udp://HOST:PORT, sim, or a scenario"
        )
    scenario = kwargs.pop("scenario", "paper") if spec == "sim" else spec
    kwargs.setdefault("rng", 0)
    return Rig(scenario, num_envs=num_envs, **kwargs)
