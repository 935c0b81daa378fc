"""Residual torque on top of one of the paper's controllers."""

from __future__ import annotations

from .arm_env import RENDER_MODE, ArmEnv
from .core import DEFAULT_ACTION_PERIOD, forward_options

RESIDUAL_ACTION_PERIOD = DEFAULT_ACTION_PERIOD["residual"]  # ms


@forward_options("residual", RENDER_MODE)
class DahlArmResidualEnv(ArmEnv):
    """
    ## Description

    Velocity tracking on the 2-DOF direct-drive arm of Moreno, Kelly & Campa (2003) with
    strong Dahl joint friction, where a baseline controller (``baseline``, default the
    paper's PD+ with Dahl observer ``"pd-dahl"``) runs at 1 kHz and the policy adds a
    bounded torque correction: ``tau = tau_baseline + residual``. The baseline runs at
    every 1 ms sample with exactly what a real rig measures; the policy acts every
    ``action_period`` ms (default 10) and its residual is held in between. With a zero
    action the env is the baseline's closed loop, sample for sample: the episode's
    ``l2t`` equals ``run_trial(make_controller(baseline), ...)`` / ``dahl-gym reproduce``
    for the scenario, exactly.

    ## Action Space

    ``Box(-1, 1, (2,), float32)``: the residual torque of joints 1 and 2 as a fraction of
    ``residual_scale * torque_limit`` (default 0.1 x 15 / 4 Nm = 1.5 / 0.4 Nm). Actions
    outside [-1, 1] are clipped; a NaN or inf action raises ``ValueError``.

    ## Observation Space

    ``Box(float32, (16,))`` (``(18,)`` with ``observe_disturbance=True``, 2 more per
    ``preview`` offset and 2 more with ``observe_previous_action``), everything from
    what a real rig measures (never the bristle state), normalised and clipped to [-10, 10]:

    {observations}
    | 14, 15 | baseline torque at this sample | Nm | torque limit | -10 | 10 |
    | 16, 17 | disturbance estimate d_hat (only with ``observe_disturbance``) | Nm | residual bound | -10 | 10 |
    | next 2P | preview: w_d(k + m_p) - w_d(k) per offset m_p, joints 1, 2 (only with ``preview``) | rad/s | 5 | -10 | 10 |
    | last 2 | residual held over the period just ended (only with ``observe_previous_action``) | Nm | residual bound | -10 | 10 |

    Each entry is ``value / scale``. The observation is that of the first sample of the
    coming action period; the baseline torque shown is the one about to be applied.
    ``d_hat`` is the momentum disturbance observer of :mod:`dahl_gym.disturbance` (the
    baseline's model, bandwidths 50 + 50 1/s, advanced at every 1 ms sample with the
    measured q, qdot and the torque commanded over the previous sample): the torque the
    model does not explain: with pd-dahl over the 10 s trial 0.00016 / 0.00008 Nm RMS on
    ``paper`` and 0.76 / 0.34 Nm on ``lab``.
    In units of the residual bound, ``-d_hat`` is the residual that would cancel it.

    ## Rewards

    Per policy step: ``-mean_k ||w~(t_k)||^2 - torque_penalty ||a||^2`` over the step's
    1 ms samples, with the *true* velocity error ``w~ = w_d - qdot`` (rad/s) after each
    sample and ``a`` the clipped action. Without the penalty the episode return is
    ``-(N / P) L2_T^2`` (N samples, P samples per action; ``w~(0) = 0``), so
    ``L2_T = sqrt(-mean reward)``; a zero action costs nothing. ``torque_penalty``
    defaults to 1e-6 (rad/s)^2. With ``action_rate_penalty`` c > 0 each step also costs
    ``c ||a_k - a_(k-1)||^2`` (a_(-1) = 0).

    ## Starting State

    At rest at q = 0 (hanging straight down), bristles relaxed, the baseline's integrators
    and observer at zero, as in the paper (the scenario may draw its own variations).

    ## Episode End

    * Truncation: after ``duration`` (10 s), i.e. ``max_episode_steps`` = 1000 policy steps
      at the default 10 ms (registered). The env also truncates at the end of its
      reference itself, so changing ``action_period`` keeps 10 s episodes (pass
      ``max_episode_steps=duration / action_period`` to ``gym.make`` for the TimeLimit).
    * Termination (safety): a measured joint speed above ``velocity_limit`` (10 rad/s) at
      any 1 ms sample, or a commanded torque (baseline + residual) above ``torque_safety``
      (5) times the torque limit: far more than the amplifier can give, the loop has lost
      control (the baselines stay below 4x, 3.8x at most over 24 ``randomized`` draws). The last reward
      then also carries the termination penalty: by default the remaining policy steps
      times ``||velocity_limit||^2`` (``termination_penalty`` overrides it).
    * The info of the last step holds ``l2t`` (rad/s, eq. 30) and ``peak_error_deg_s``
      (2,), computed by :mod:`dahl_gym.metrics` (the same functions as ``reproduce``),
      ``dtau_rms`` (2,) Nm per sample (the RMS of the commanded torque's sample-to-sample
      change per joint: its smoothness), ``episode_time`` (s) and ``terminated_by_safety``.

    ## Arguments

    ``gym.make("DahlArmResidual-v0", scenario="paper", baseline="pd-dahl", residual_scale=0.1, action_period=10, reference="paper", ...)``;
    and ``render_mode``: ``"rgb_array"`` or ``"human"``.

    {options}

    ## Version History

    * v0: initial version.

    ## References

    M. Moreno, R. Kelly, R. Campa, "Manipulator velocity control using friction
    compensation", IEE Proc. Control Theory Appl. 150(2), 2003.
    """

    mode = "residual"
