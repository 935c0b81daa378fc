"""The project's hardware and learning defaults, in one place that every layer reads.

The envs, the ``+dob`` reference, the arm side's safety limits, the emulator's encoders
and the residual policies' training defaults all take their values from here, so that a
change is made once. SI units.
"""

from __future__ import annotations

#: Motor peak torques per joint, Nm (the paper's direct-drive motors, docs/physics.md):
#: the torque limit when a scenario sets none, the arm side's clip, the +dob bound's base.
TORQUE_LIMIT: tuple[float, float] = (15.0, 4.0)

#: Encoder resolution per joint, counts per revolution (the motors' encoders).
ENCODER_COUNTS: tuple[int, int] = (655_360, 655_360)

#: Residual bound, fraction of the torque limit: the residual policies' training default
#: (``agents/hyperparams/sac.yml`` reads no value of its own) and the bound of ``+dob``.
RESIDUAL_SCALE: float = 0.2

#: The residual envs' own bound when none is given (``gym.make("DahlArmResidual-v0")``,
#: ``EnvConfig.build``), fraction of the torque limit: half the trained one, as registered
#: since v0 (training, sweeps and ``+dob`` pass :data:`RESIDUAL_SCALE` explicitly).
ENV_RESIDUAL_SCALE: float = 0.1

#: Samples of 1 ms between residual-policy actions (and +dob updates).
ACTION_PERIOD: int = 10

#: Joint-speed safety limit of the envs and the arm side's trip, rad/s.
VELOCITY_LIMIT: tuple[float, float] = (10.0, 10.0)

#: Seed of the first validation row (row i: this + i): the residual policies' validation set
#: (``agents.training.EVAL_SEED``) and the classical tuning's (``agents.tuning``), never a
#: training seed (small) nor a test sample's (``agents.evaluation.EVAL_SEED_BASE``, 20000 + i).
VALIDATION_SEED: int = 1_000_003

#: The classical reference ``+dob``'s defaults (:class:`baselines.DisturbanceCompensated`):
#: observer bandwidth K_O and filter bandwidth K_F in 1/s, and the correction's update period
#: P in samples of 1 ms. Chosen by the classical tuning rule (docs/classical.md) on the
#: project's validation set (8 rows of ``randomized``, family-heldout references, the paper's
#: model): ``dahl-gym tune-classical --model nominal --out nominal.yaml``; validation L2_T
#: 0.0241 rad/s against 0.0389 with the earlier (50, 50, 10), dtau1 1.48 x pd-dahl's.
DOB_OBSERVER_BANDWIDTH: float = 140.0
DOB_FILTER_BANDWIDTH: float = 166.5
DOB_ACTION_PERIOD: int = 2
#: The earlier ``+dob`` (K_O, K_F, P) = (50 /s, 50 /s, 10 samples), before the tuning: the
#: continuity setting (``make_controller("pd-dahl+dob", **LEGACY_DOB)``) and what the residual
#: env's observer and ``compensate_disturbance`` still use by default (so runs and exported
#: policies behave as trained).
LEGACY_DOB: dict = {"observer_bandwidth": 50.0, "filter_bandwidth": 50.0, "action_period": 10}
