"""A held period (a real-time miss, flag MEAS_HELD) is not a model error for the observer.

A simulated rig that misses bursts of commands the way the arm side does (it holds the
previous torque and says so in the measurement's flags): with the flag, ``run_trial``
tells the residual controller's observer the torque actually applied, so on the paper's
plant (the model is exact) the disturbance estimate stays where it is without misses;
a rig that misses without saying so shows what the observer saw before.
"""

import numpy as np

from baselines import make_controller
from dahl_gym.arm import MEAS_HELD, MEAS_TRUTH
from dahl_gym.rig import Rig
from dahl_gym.runner import run_trial


class MissingRig(Rig):
    """``burst`` consecutive commands of every ``every`` are not applied: the last applied
    torque is held instead (the bursts a pause of the client makes)."""

    def __init__(
        self, *args, every: int = 200, burst: int = 5, flag: bool = True, **kwargs
    ) -> None:
        self.every, self.burst, self.flag, self.count = every, burst, flag, 0
        self.held = np.zeros((1, 2))
        self.estimates = []
        self.controller = None
        super().__init__(*args, **kwargs)

    def apply_into(self, torque):
        self.count += 1
        if self.controller is not None:
            self.estimates.append(self.controller.control.disturbance[0].copy())
        missed = self.count % self.every < self.burst and self.count > self.every
        applied = super().apply_into(self.held.copy() if missed else torque)
        self.held[...] = applied
        self._current.flags[0] = MEAS_TRUTH | (MEAS_HELD if missed and self.flag else 0)
        return applied


def estimates(flag: bool | None):
    controller = make_controller("pd-dahl+dob")
    rig = Rig("paper") if flag is None else MissingRig("paper", flag=flag)
    if flag is None:
        record = []
        original = rig.apply_into

        def _apply(torque):
            record.append(controller.control.disturbance[0].copy())
            return original(torque)

        rig.apply_into = _apply
    else:
        rig.controller = controller
        record = rig.estimates
    run_trial(controller, rig, duration=2.0)
    return np.abs(np.array(record)).max(axis=0)


def test_the_observer_is_told_of_held_periods():
    clean, told, untold = estimates(None), estimates(True), estimates(False)
    # measured: |d_hat| peaks 0.0010 / 0.00055 Nm clean, 0.0137 / 0.0016 untold, 0.00096 / 0.00054 told
    assert np.all(untold > 2.5 * clean)  # the misses looked like a disturbance
    assert np.all(told < 1.2 * clean)  # with the flag they do not


def test_a_simulated_rig_never_flags_a_held_period():
    rig = Rig("lab")
    rig.apply(np.array([[20.0, 9.0]]))  # saturated, delayed: still no held period
    assert not rig.current.flags[0] & MEAS_HELD


def test_the_flag_is_the_protocols():
    from dahl_gym.hardware import protocol

    assert MEAS_HELD == protocol.MEAS_HELD
