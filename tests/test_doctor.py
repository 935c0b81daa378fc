"""``dahl-gym doctor``: the bring-up check on emulated rigs, each fault injected in the
emulated wiring (not in the rig file), each caught with a message that names the fix."""

import itertools
import json
import re

import pytest

pytest.importorskip("can")

from dahl_gym.hardware.bringup import _open, check_socketcan, run_checks  # noqa: E402
from dahl_gym.hardware.drivers.rigfile import load_rig  # noqa: E402
from dahl_gym_cli import main  # noqa: E402

_channels = itertools.count()
MODEL = {"p_max": 12.5, "v_max": 10.0, "t_max": 15.0}


def rig_dict(driver="mit-can", timeout=0.2, **emulate):
    if driver == "mit-can":
        joints = [{"id": 1, "model": MODEL}, {"id": 2, "model": {**MODEL, "t_max": 4.0}}]
    else:
        joints = [{"id": 1, "torque_limit": 15.0}, {"id": 2, "torque_limit": 4.0}]
        emulate.setdefault("watchdog", False)
    return {
        "driver": driver,
        "bus": {"interface": "virtual", "channel": f"test-doctor-{next(_channels)}"},
        "reply_timeout": timeout,
        "emulate": {"scenario": "paper", **emulate},
        "joints": joints,
    }


def eyes(driver):
    """The user watching the arm: which joint turned and which way, from the emulated truth."""
    start = {}

    def observe(joint, phase):
        q = driver.emulator.truth()[0]
        if phase == "start":
            start["q"] = q
            return None
        dq = [q[k] - start["q"][k] for k in (0, 1)]
        k = max((0, 1), key=lambda i: abs(dq[i]))
        return "none" if abs(dq[k]) < 0.002 else f"{k + 1}{'+' if dq[k] > 0 else '-'}"

    return observe


class Checks(dict):
    """The report's checks by name; a check the run never reached names the whole report."""

    def __init__(self, report):
        super().__init__((c.name, c) for c in report.checks)
        self.report = report

    def __missing__(self, name):
        raise KeyError(f"{name!r} was not reached; the report:\n{self.report.format()}")


def doctor(rig_source, rounds=20):
    rig = load_rig(rig_source)
    try:
        driver = _open(rig, 0)
    except ValueError:  # refused: run_checks reports it
        report = run_checks(rig, confirm=lambda question: True, rounds=rounds)
        return Checks(report), report
    report = run_checks(
        rig, confirm=lambda question: True, observe=eyes(driver), driver=driver, rounds=rounds
    )
    return Checks(report), report


@pytest.mark.parametrize("driver", ["mit-can", "moteus"])
def test_a_healthy_rig_passes_every_check(driver):
    checks, report = doctor(rig_dict(driver))
    assert report.passed, report.format()
    assert {"motor ids", "round trip", "zero position", "joint 1 move", "joint 2 move"} <= set(
        checks
    )


@pytest.mark.parametrize("driver", ["mit-can", "moteus"])
def test_a_reversed_axis_names_the_direction_to_set(driver):
    checks, report = doctor(rig_dict(driver, direction=[1, -1]))
    assert checks["joint 1 move"].status == "ok" and checks["joint 2 move"].status == "FAIL"
    assert "set joints[1].direction: -1" in checks["joint 2 move"].fix


def test_swapped_joints_name_the_ids_to_exchange():
    checks, _ = doctor(rig_dict(ids=[2, 1]))
    assert "exchange joints[0].id (1) and joints[1].id (2)" in checks["joint 1 move"].fix


@pytest.mark.parametrize("driver", ["mit-can", "moteus"])
def test_a_missing_id_is_named(driver):
    checks, report = doctor(rig_dict(driver, ids=[1, 5]))
    assert (
        not report.passed
        and checks["motor ids"].status == "FAIL"
        and "id 2" in checks["motor ids"].message
    )
    if driver == "mit-can":  # the doctor scans the bus for the ids that do answer
        assert "set joints[1].id: 5" in checks["motor ids"].fix


def test_a_wrong_bitrate_is_named():
    checks, _ = doctor(rig_dict(bitrate=500_000))
    assert "bitrate is not bus.bitrate (1000000)" in checks["motor ids"].fix


def test_a_timeout_too_short_for_the_replies_names_the_wait_to_set():
    checks, _ = doctor(rig_dict(timeout=0.0006, latency=0.003))  # adapter latency 3 ms, wait 0.6 ms
    trip = checks["round trip"]
    assert (
        trip.status == "FAIL"
        and "reply_timeout is 600 us" in trip.message
        and re.search(r"set reply_timeout: 0\.\d+ in rig.yaml", trip.fix)
    )


def test_a_wait_below_the_wire_time_is_refused_with_the_numbers():
    checks, _ = doctor(rig_dict(timeout=0.0004))
    assert checks["timing"].status == "FAIL" and "540 us on the wire" in checks["timing"].message


def test_the_zero_position_names_the_offset():
    checks, _ = doctor(rig_dict(zero=[0.0, 0.3]))  # joint 2's encoder zero is 0.3 rad off
    zero = checks["zero position"]
    assert zero.status == "FAIL" and re.search(
        r"joints\[1\]\.zero_offset: \+0\.(29|30)", zero.fix
    ), zero.fix


def test_the_interface_check_reads_ip_link(tmp_path):
    rig = load_rig(
        {
            "driver": "moteus",
            "bus": {"interface": "socketcan", "channel": "can0"},
            "joints": [{"id": 1, "torque_limit": 4.0}, {"id": 2, "torque_limit": 4.0}],
        }
    )
    info = {
        "ifname": "can0",
        "flags": ["NOARP", "UP", "LOWER_UP", "ECHO"],
        "operstate": "UP",
        "linkinfo": {
            "info_kind": "can",
            "info_data": {
                "ctrlmode": ["FD"],
                "state": "ERROR-ACTIVE",
                "bittiming": {"bitrate": 1000000, "sample_point": "0.666"},
                "data_bittiming": {"bitrate": 5000000, "sample_point": "0.666"},
            },
        },
    }
    assert check_socketcan(info, rig)[0] == "ok"
    slow = json.loads(json.dumps(info))
    slow["linkinfo"]["info_data"]["bittiming"]["bitrate"] = 500000
    status, message, fix = check_socketcan(slow, rig)
    assert (
        status == "FAIL"
        and "500000" in message
        and "bitrate 1000000 dbitrate 5000000" in fix
        and "fd on" in fix
    )
    classic = json.loads(json.dumps(info))
    classic["linkinfo"]["info_data"]["ctrlmode"] = []
    assert "not in CAN FD mode" in check_socketcan(classic, rig)[1]


def test_the_cli_exits_0_on_a_healthy_rig_and_1_with_the_fix(tmp_path, capsys):
    import yaml

    good, bad = tmp_path / "good.yaml", tmp_path / "bad.yaml"
    good.write_text(yaml.safe_dump(rig_dict()))
    bad.write_text(yaml.safe_dump(rig_dict(ids=[1, 7])))
    assert main(["doctor", "--rig", str(good), "--yes", "--rounds", "10"]) == 0
    assert "all checks passed (1 skipped" in capsys.readouterr().out  # the virtual interface
    assert main(["doctor", "--rig", str(bad), "--yes", "--rounds", "10"]) == 1
    assert "set joints[1].id: 7" in capsys.readouterr().out
    assert main(["doctor", "--rig", str(tmp_path / "none.yaml")]) == 2


def test_the_cli_asks_before_each_move_and_takes_what_the_user_saw(tmp_path, capsys, monkeypatch):
    import io

    import yaml

    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(rig_dict()))
    monkeypatch.setattr(
        "sys.stdin", io.StringIO("y\n1+\ny\n2-\n")
    )  # the user saw joint 2 turn negative
    assert main(["doctor", "--rig", str(path), "--rounds", "10"]) == 1
    out = capsys.readouterr().out
    assert (
        "move joint 1 with +3.00 Nm" in out
        and "[y/N]" in out
        and "set joints[1].direction: -1" in out
    )
    monkeypatch.setattr(
        "sys.stdin", io.StringIO("n\nn\n")
    )  # no move confirmed: skipped, nothing moved
    assert main(["doctor", "--rig", str(path), "--rounds", "10"]) == 0
    out = capsys.readouterr().out
    assert "not confirmed" in out and "(3 skipped" in out
