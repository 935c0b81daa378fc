"""Helpers shared by the CAN driver tests (test_hardware_mit_can.py, test_hardware_moteus.py,
test_hardware_can_timeouts.py)."""

from __future__ import annotations

import contextlib

from dahl_gym.hardware.drivers import release


@contextlib.contextmanager
def enabled(driver):
    """``driver`` reset and enabled; afterwards disabled (a test may have faulted it, so a
    refused disable is fine) and closed, also when the reset or the enable raised."""
    try:
        driver.reset()
        driver.enable()
        yield driver
    finally:
        release(driver)


def lockstep_trials(driver: str, rig: dict, tmp_path) -> dict:
    """The paper trial of every controller over ``dahl-gym serve --mode lockstep --driver
    DRIVER --rig`` (``rig`` written to tmp_path) and in the simulator: {name: (over the
    driver, simulated)}, each trial over the driver scored on the truth with no sample
    missing; the server exited 0."""
    import yaml

    from baselines import CONTROLLERS, make_controller
    from dahl_gym.hardware import UdpArm
    from dahl_gym.hardware.launch import ServerProcess
    from dahl_gym.runner import run_trial

    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(rig))
    args = [
        "--mode",
        "lockstep",
        "--driver",
        driver,
        "--rig",
        str(path),
        "--lockstep-timeout",
        "30",
    ]
    trials = {}
    with ServerProcess(args) as server:
        for name in CONTROLLERS:
            with UdpArm(server.uri, timeout=20) as arm:
                over = run_trial(make_controller(name), arm)
            assert over.scored_on == "truth" and over.missing == 0, name
            trials[name] = (over, run_trial(make_controller(name), "paper"))
    assert server.returncode == 0, server.stderr
    return trials
