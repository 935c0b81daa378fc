"""dahl-gym: a 2-DOF direct-drive arm with Dahl joint friction, after Moreno, Kelly &
Campa, "Manipulator velocity control using friction compensation" (IEE Proc. CTA, 2003).

Core: :mod:`dahl_gym.params` (parameters), :mod:`dahl_gym.dynamics` (M, C, g),
:mod:`dahl_gym.friction` (bristle model), :mod:`dahl_gym.plant` (batched, compiled
plant), :mod:`dahl_gym.trajectory` (w_d), :mod:`dahl_gym.metrics` (L2_T, eq. 30).
The three seams the rest is built on, one file each: :mod:`dahl_gym.arm` (the sample
interface every arm implements: the simulated :class:`Rig`, the UDP link, drivers),
:mod:`dahl_gym.runner` (the one closed loop, :func:`run_trial`) and
:mod:`dahl_gym.residual` (baseline + held residual + disturbance observer + gate).
"""

from .arm import Arm, ArmError, ArmFault, Measurement
from .arms import open_arm
from .metrics import improvement_percent, l2t, peak_error_deg_s
from .params import EPISODE_DURATION, SAMPLE_PERIOD, ArmParams, DahlParams, PlantParams
from .plant import DEFAULT_SUBSTEPS, ArmPlant
from .rig import Rig
from .runner import Trial, run_trial
from .trajectory import desired_acceleration, desired_position, desired_velocity

__version__ = "0.1.0"

__all__ = [
    "Arm",
    "ArmError",
    "ArmFault",
    "Measurement",
    "Rig",
    "open_arm",
    "DEFAULT_SUBSTEPS",
    "EPISODE_DURATION",
    "SAMPLE_PERIOD",
    "ArmParams",
    "ArmPlant",
    "DahlParams",
    "PlantParams",
    "Trial",
    "desired_acceleration",
    "desired_position",
    "desired_velocity",
    "improvement_percent",
    "l2t",
    "peak_error_deg_s",
    "run_trial",
]

# Gymnasium ids (entry_point + vector_entry_point); no torch / SB3 / matplotlib here.
from .envs import ENV_IDS, register_envs  # noqa: E402

register_envs()
__all__ += ["ENV_IDS"]
