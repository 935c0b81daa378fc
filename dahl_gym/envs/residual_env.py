"""Residual torque on top of one of the paper's controllers."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..arm import Arm

from ..defaults import ENV_RESIDUAL_SCALE
from .arm_env import ArmEnv
from .core import (
    DEFAULT_TORQUE_PENALTY,
    DEFAULT_TORQUE_SAFETY,
    DEFAULT_VELOCITY_LIMIT,
    EnvConfig,
)

RESIDUAL_ACTION_PERIOD = 10  # ms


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

    | index | observation | unit | scale | min | max |
    |---|---|---|---|---|---|
    | 0, 1 | sin, cos of measured q1 | - | 1 | -1 | 1 |
    | 2, 3 | sin, cos of measured q2 | - | 1 | -1 | 1 |
    | 4, 5 | measured joint velocity qdot1, qdot2 | rad/s | 5 | -10 | 10 |
    | 6, 7 | desired velocity w_d1, w_d2 | rad/s | 5 | -10 | 10 |
    | 8, 9 | desired acceleration wdot_d1, wdot_d2 | rad/s^2 | 50 | -10 | 10 |
    | 10, 11 | measured velocity error w_d - qdot | rad/s | 0.1 | -10 | 10 |
    | 12, 13 | integral of the measured velocity error | rad | 0.01 | -10 | 10 |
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

    ``gym.make("DahlArmResidual-v0", scenario="paper", baseline="pd-dahl", residual_scale=0.1, action_period=10, reference="paper", ...)``

    * ``scenario``: ``"paper"``, ``"lab"``, ``"randomized"`` or a YAML/TOML file path.
    * ``baseline``: ``"id-static"``, ``"id-dahl"``, ``"pd-static"`` or ``"pd-dahl"``
      (``baseline_kwargs`` overrides its gains, as ``make_controller``), or a controller
      object (a :class:`baselines.Controller`; each env uses its own copy).
    * ``residual_scale``: residual bound as a fraction of the torque limit (0.1).
    * ``action_period``: ms per policy step, a whole number >= 1 (default 10).
    * ``reference``: ``"paper"`` (default), ``"family"``, ``"family-heldout"``, ``"sines"`` or ``"sines-heldout"``
      (:mod:`dahl_gym.envs.references`).
    * ``duration`` (s, 10), ``torque_limit`` (Nm pair), ``velocity_limit`` (rad/s pair),
      ``torque_safety``, ``torque_penalty``, ``termination_penalty``, ``render_mode``
      (``"rgb_array"`` or ``"human"``).
    * ``model``: an identified model (a ``model.yaml`` path or an
      :class:`~dahl_gym.identification.IdentifiedModel`, docs/identification.md) for the
      baseline and the disturbance observer instead of the paper's; default: the
      scenario's ``base_model`` if it names one, else the paper's.
    * ``observe_disturbance``: append ``d_hat`` to the observation (default False).
    * ``preview``: a preview of the known reference (default 0, off): an int N (N offsets
      of P, 2P, ..., NP ms, P the action period) or a list of offsets in ms (e.g.
      ``[5, 10, 20, 40]``); appends ``(w_d(t_k + m) - w_d(t_k)) / 5`` per offset and
      joint, the reference held at its last sample beyond the episode's end
      (:mod:`dahl_gym.observation`; :class:`agents.ResidualController` builds the same).
    * ``observe_previous_action``: append the residual held over the period just ended,
      in units of the bound (gate included; default False).
    * ``compensate_disturbance``: the held residual adds the disturbance observer's
      ``-d_hat`` (default False): action 0 is exactly ``<baseline>+dob``
      (:class:`baselines.DisturbanceCompensated`) with the env's observer settings below (by
      default the earlier +dob, ``dahl_gym.defaults.LEGACY_DOB``: 50, 50, held 10 ms; give
      them to sit on +dob's tuned defaults or a model's) and the policy corrects what the observer
      leaves; the gate acts on the policy's part only (:class:`dahl_gym.residual.ResidualControl`).
    * ``observer_bandwidth``, ``filter_bandwidth``: the disturbance observer's K_O and K_F
      in 1/s (default None: 50 and 50, :mod:`dahl_gym.disturbance`), for the observation
      and the compensation alike.
    * ``compensation_period``: with ``compensate_disturbance``, ms between refreshes of the
      observer's ``-d_hat`` compensation while the policy's own action is held for
      ``action_period`` (default None: ``action_period``, the compensation held with the
      action, as before); a divisor of ``action_period``. With ``compensation_period=P``
      and the same bandwidths, action 0 is ``make_controller(baseline + "+dob",
      observer_bandwidth=K_O, filter_bandwidth=K_F, action_period=P)`` bit for bit
      (docs/classical.md).
    * ``residual_ramp``: the applied residual ramps linearly from its last value to each
      new one over the action period, reaching it at the period's last sample (default
      False: it steps at the period's first sample); the observation's previous residual is
      the target.
    * ``action_rate_penalty``: weight (rad/s)^2 of ``||a_k - a_(k-1)||^2`` in the reward,
      the change of the clipped action from the previous policy step (0 at an episode's
      first step: the residual starts at zero); default 0. A residual that steps at every
      action adds those steps to the torque's sample-to-sample change (chatter): this
      makes the policy pay for them.
    * ``residual_gate``: None (default) or a threshold as a fraction of the residual bound
      (e.g. 0.05): the residual is multiplied by a *mismatch gate* in [0, 1], evaluated at
      the first sample of each action period from the observer's envelope (``|d_hat|``
      low-passed over 0.2 s): 0 while ``max_j envelope_j / (threshold * bound_j) <= 1``,
      1 from 2, linear between (:func:`dahl_gym.disturbance.mismatch_gate`). Where the
      baseline's model explains the motion the policy cannot change the baseline's torque;
      on ``paper`` (envelope <= 0.001 Nm against 0.075 / 0.02 Nm) the episode is the
      baseline's, bit for bit, whatever the actions. The reward's action penalty still
      sees the ungated action.
    * ``backend``: ``"sim"`` (default, the simulated rig), ``"udp://HOST:PORT"`` (a
      real arm or its emulator behind ``dahl-gym serve``: one env; the server's scenario
      and safety rule, see docs/hardware.md; resolved by :func:`dahl_gym.arms.open_arm`) or
      any :class:`dahl_gym.arm.Arm` object with as many rows as envs. Same spaces, info
      and final L2_T.

    ## Version History

    * v0: initial version.

    ## References

    M. Moreno, R. Kelly, R. Campa, "Manipulator velocity control using friction
    compensation", IEE Proc. Control Theory Appl. 150(2), 2003.
    """

    def __init__(
        self,
        scenario="paper",
        baseline="pd-dahl",
        baseline_kwargs: dict | None = None,
        residual_scale: float = ENV_RESIDUAL_SCALE,
        action_period=RESIDUAL_ACTION_PERIOD,
        reference: str = "paper",
        duration: float = 10.0,
        torque_limit=None,
        velocity_limit=DEFAULT_VELOCITY_LIMIT,
        torque_safety: float = DEFAULT_TORQUE_SAFETY,
        torque_penalty: float = DEFAULT_TORQUE_PENALTY,
        termination_penalty: float | None = None,
        backend: str | Arm = "sim",
        observe_disturbance: bool = False,
        residual_gate: float | None = None,
        model=None,
        preview=0,
        observe_previous_action: bool = False,
        compensate_disturbance: bool = False,
        residual_ramp: bool = False,
        action_rate_penalty: float = 0.0,
        observer_bandwidth: float | None = None,
        filter_bandwidth: float | None = None,
        compensation_period=None,
        render_mode: str | None = None,
    ) -> None:
        config = EnvConfig.build(
            "residual",
            scenario=scenario,
            baseline=baseline,
            baseline_kwargs=baseline_kwargs,
            residual_scale=residual_scale,
            action_period=action_period,
            reference=reference,
            duration=duration,
            torque_limit=torque_limit,
            velocity_limit=velocity_limit,
            torque_safety=torque_safety,
            torque_penalty=torque_penalty,
            termination_penalty=termination_penalty,
            backend=backend,
            observe_disturbance=observe_disturbance,
            residual_gate=residual_gate,
            model=model,
            preview=preview,
            observe_previous_action=observe_previous_action,
            compensate_disturbance=compensate_disturbance,
            residual_ramp=residual_ramp,
            action_rate_penalty=action_rate_penalty,
            observer_bandwidth=observer_bandwidth,
            filter_bandwidth=filter_bandwidth,
            compensation_period=compensation_period,
        )
        super().__init__(config, render_mode=render_mode)
