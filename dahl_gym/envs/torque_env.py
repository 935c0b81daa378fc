"""Direct torque control of the 2-DOF direct-drive arm with joint friction."""

from __future__ import annotations

from .arm_env import RENDER_MODE, ArmEnv
from .core import DEFAULT_ACTION_PERIOD, forward_options

TORQUE_ACTION_PERIOD = DEFAULT_ACTION_PERIOD["torque"]  # ms, the policy acts at the rig's 1 kHz


@forward_options("torque", RENDER_MODE)
class DahlArmTorqueEnv(ArmEnv):
    """
    ## Description

    Velocity tracking on the 2-DOF direct-drive arm of Moreno, Kelly & Campa (2003), whose
    joints have strong Dahl (bristle) friction: the policy outputs the whole motor torque.
    The arm must follow a desired joint velocity ``w_d(t)`` (the paper's trajectory by
    default). The plant, sensing and actuation are :class:`dahl_gym.rig.Rig` for the
    chosen scenario, stepped at 1 ms; the policy acts every ``action_period`` ms and its
    torque is held in between.

    ## Action Space

    ``Box(-1, 1, (2,), float32)``: torque of joint 1 and joint 2 as a fraction of the
    torque limit (``torque_limit``, default the scenario's saturation or 15 / 4 Nm).
    Actions outside [-1, 1] are clipped; a NaN or inf action raises ``ValueError``.

    ## Observation Space

    ``Box(float32, (14,))``, everything from what a real rig measures (never the bristle
    state), normalised and clipped to [-10, 10]:

    {observations}

    Each entry is ``value / scale``. The integral advances once per 1 ms sample after the
    sample's error is observed (like the controllers' xi).

    ## Rewards

    Per policy step: ``-mean_k ||w~(t_k)||^2 - torque_penalty ||a||^2`` over the step's
    1 ms samples, with the *true* velocity error ``w~ = w_d - qdot`` (rad/s) after each
    sample and ``a`` the clipped action. Without the penalty the episode return is
    ``-(N / P) L2_T^2`` (N samples, P samples per action; ``w~(0) = 0``), so
    ``L2_T = sqrt(-mean reward)``. ``torque_penalty`` defaults to 1e-6 (rad/s)^2.

    ## Starting State

    At rest at q = 0 (hanging straight down), bristles relaxed, as in the paper (the
    scenario may draw its own variations per episode).

    ## Episode End

    * Truncation: after ``duration`` (10 s), i.e. ``max_episode_steps`` = 10 000 policy
      steps at the default 1 ms (registered). The env also truncates at the end of its
      reference itself, so changing ``action_period`` keeps 10 s episodes (pass
      ``max_episode_steps=duration / action_period`` to ``gym.make`` for the TimeLimit).
    * Termination (safety): a measured joint speed above ``velocity_limit`` (10 rad/s) at
      any 1 ms sample, or a commanded torque above ``torque_safety`` (5) times the torque
      limit (never here: the action is scaled to the limit; the check is shared with the
      residual env). The last reward then also carries the termination penalty: by default the
      remaining policy steps times ``||velocity_limit||^2``, the return as if the error sat
      at the safety limit for the rest of the episode (``termination_penalty`` overrides it).
    * The info of the last step holds ``l2t`` (rad/s, eq. 30) and ``peak_error_deg_s``
      (2,), computed by :mod:`dahl_gym.metrics` (the same functions as ``reproduce``),
      ``episode_time`` (s) and ``terminated_by_safety``.

    ## Arguments

    ``gym.make("DahlArmTorque-v0", scenario="paper", action_period=1, reference="paper", ...)``;
    and ``render_mode``: ``"rgb_array"`` or ``"human"``.

    {options}

    ## Version History

    * v0: initial version.

    ## References

    M. Moreno, R. Kelly, R. Campa, "Manipulator velocity control using friction
    compensation", IEE Proc. Control Theory Appl. 150(2), 2003.
    """

    mode = "torque"
