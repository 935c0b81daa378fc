"""The one closed loop (:func:`dahl_gym.runner.run_loop`) and its per-sample hook."""

import numpy as np

from baselines import make_controller
from dahl_gym.hardware.homing import Homing
from dahl_gym.rig import Rig
from dahl_gym.runner import LoopCallback, run_loop, run_trial


class Stop(LoopCallback):
    """Records what the loop shows it; stops at sample ``at`` (before or after its command)."""

    def __init__(self, at: int, before_command: bool) -> None:
        self.at, self.before_command = at, before_command
        self.seen, self.commands = [], []

    def _on_step(self, k, measurement):
        self.seen.append((k, int(measurement.sample[0])))
        return not (self.before_command and k == self.at)

    def _on_command(self, k, torque):
        self.commands.append(torque.copy())
        return self.before_command or k != self.at


def test_the_loop_shows_every_sample_to_the_callback_and_stops_where_it_says():
    full = run_trial(make_controller("pd-dahl"), "lab", duration=0.02)
    for before in (True, False):
        rig = Rig("lab", rng=0)
        callback = Stop(7, before)
        trial = run_trial(make_controller("pd-dahl"), rig, duration=0.02, callback=callback)
        assert callback.seen == [(k, k) for k in range(8)] and callback.n_calls == 8
        assert len(callback.commands) == (7 if before else 8)
        commands = np.array(callback.commands)[:, 0]
        np.testing.assert_array_equal(commands, full.commanded_torque[: len(commands), 0])
        assert int(rig.current.sample[0]) == 7  # a command the callback refused is never applied
        np.testing.assert_array_equal(trial.qdot[:8], full.qdot[:8])


def test_a_trial_runs_its_whole_length_with_a_callback_that_goes_on():
    callback = LoopCallback()
    options = dict(duration=0.05, num_envs=2, seed=4)
    trial = run_trial(make_controller("id-dahl"), "randomized", callback=callback, **options)
    assert callback.n_calls == 51 and trial.missing == 0
    alone = run_trial(make_controller("id-dahl"), "randomized", **options)
    np.testing.assert_array_equal(trial.l2t(), alone.l2t())


def test_homing_is_a_callback_of_the_loop_that_ends_it_at_rest():
    rig = Rig("paper", rng=0)
    rig.reset(q0=(0.3, -0.2))
    homing = Homing()
    controller = make_controller("pd-dahl")
    homing.start(rig.current.q[0], (0.0, 0.0))
    last = run_loop(controller, rig, *homing.tables, homing, 10**6)
    assert homing.done and homing.settled and last == homing.samples == int(rig.current.sample[0])
    assert np.all(np.abs(rig.current.q[0]) <= homing.limits.position_tolerance)


def test_the_loop_and_its_hooks_allocate_nothing_per_sample_net():
    """After a warm-up the traced memory does not grow with the samples run (the armed loop's
    rule): the loop, a homing callback and a pd-dahl+dob controller on a simulated rig."""
    import tracemalloc

    rig = Rig("lab", rng=0)
    rig.reset(q0=(0.2, -0.1))
    controller = make_controller("pd-dahl+dob")
    controller.reset(1)
    homing = Homing()
    # never done: never at rest, no limit-cycle rule, a minute to settle
    homing.limits = type(homing.limits)(settle_timeout=60.0, rest_velocity=1e-12, hold_window=0.0)
    homing.start(rig.current.q[0], (0.0, 0.0))
    out = np.zeros((1, 2))
    run_loop(controller, rig, *homing.tables, homing, 2000, out)  # warm-up: caches settle
    tracemalloc.start()
    try:
        run_loop(controller, rig, *homing.tables, homing, 2000, out)
        start = tracemalloc.get_traced_memory()[0]
        run_loop(controller, rig, *homing.tables, homing, 3000, out)
        growth = tracemalloc.get_traced_memory()[0] - start
    finally:
        tracemalloc.stop()
    assert not homing.done
    assert growth < 4096, f"{growth} bytes more after 3000 samples"


class ArmedAllocations(Rig):
    """A simulated rig that counts the memory the client allocates once it is armed
    (``reset``), until its first command: a real-time arm side runs its clock from then."""

    watching, after_arming = False, None  # watching: set once built (its constructor resets)

    def reset(self, *args, **kwargs):
        import tracemalloc

        out = super().reset(*args, **kwargs)
        if self.watching:
            tracemalloc.start()
        return out

    def apply_into(self, torque):
        import tracemalloc

        if self.watching and self.after_arming is None:
            self.after_arming = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
        return super().apply_into(torque)


def test_a_trial_allocates_its_record_before_arming():
    """The first period's deadline must not pay for the trial's record: its (steps + 1, n, 2)
    arrays (~0.1 s to fill for 10**6 samples here, the soak's first run of 68-76 misses)
    exist before ``reset`` arms the arm; between arming and the first command the client
    allocates a few KiB, not the 10**4-sample record's 1.1 MB."""
    arm = ArmedAllocations("paper", rng=0)
    arm.watching = True
    trial = run_trial(make_controller("pd-dahl"), arm, duration=10.0)
    assert arm.after_arming < 64 * 1024, f"{arm.after_arming} bytes between arming and command 0"
    reference = run_trial(make_controller("pd-dahl"), "paper", duration=10.0)
    assert trial.scored_on == reference.scored_on
    np.testing.assert_array_equal(trial.q, reference.q)
    np.testing.assert_array_equal(trial.z, reference.z)
