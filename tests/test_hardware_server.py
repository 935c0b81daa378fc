"""The arm-side server in a subprocess on loopback (port 0), driven through UDP.

Lockstep runs are exact and fast; real-time runs use lenient bounds and a long watchdog
(timing quality lives in benchmarks/hardware_timing.py, not here).
"""

import csv
import json
import math
import signal
import socket
import subprocess
import sys
import time
from functools import partial

import numpy as np
import pytest

from baselines import make_controller
from dahl_gym.hardware import ArmError, ArmFault, UdpArm
from dahl_gym.hardware import protocol as P
from dahl_gym.hardware.launch import ServerProcess
from dahl_gym.hardware.proxy import FaultProxy
from dahl_gym.rig import Rig
from dahl_gym.runner import run_trial
from dahl_gym.trajectory import desired_acceleration, desired_velocity
from dahl_gym_cli.run import find_policy_loader

#: A loaded CI machine is no real-time host: a watchdog of 1 s and no miss-ratio limit there.
LENIENT = ("--watchdog", "1000", "--miss-ratio-limit", "off")
PATIENT = (
    "--lockstep-timeout",
    "30",
)  # lockstep's watchdog: generous, a loaded machine may pause the client
KEY_HEX = "00112233445566778899aabbccddeeff0123456789abcdef0123456789abcdef"


@pytest.fixture(scope="module")
def lockstep(tmp_path_factory):
    logs = tmp_path_factory.mktemp("lockstep-logs")
    with ServerProcess(["--mode", "lockstep", "--log-dir", str(logs), *PATIENT]) as server:
        server.log_dir = logs
        yield server
    assert server.returncode == 0, server.stderr


@pytest.fixture(scope="module")
def realtime(tmp_path_factory):
    """A real-time emulator with a watchdog of 1 s: robust on a loaded machine."""
    logs = tmp_path_factory.mktemp("realtime-logs")
    with ServerProcess(["--log-dir", str(logs), *LENIENT]) as server:
        server.log_dir = logs
        yield server
    assert server.returncode == 0, server.stderr


def read_log(path):
    with open(path) as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def latest_log(log_dir):
    logs = sorted(log_dir.glob("episode-*.csv"))
    assert logs, f"no episode log in {log_dir}"
    return read_log(logs[-1])


# --- lockstep: exact agreement with the simulator -------------------------------------
@pytest.mark.parametrize("controller, duration", [("pd-dahl", 10.0), ("id-dahl", 2.0)])
def test_lockstep_udp_equals_simulator_backend_and_run_trial(lockstep, controller, duration):
    with UdpArm(lockstep.uri, timeout=20) as arm:
        udp = run_trial(make_controller(controller), arm, duration=duration)
    sim = run_trial(make_controller(controller), Rig("paper"), duration=duration)
    ref = run_trial(make_controller(controller), "paper", duration=duration)
    assert udp.scored_on == "truth" and udp.missing == 0
    assert udp.l2t()[0] == sim.l2t()[0] == ref.l2t()[0]
    np.testing.assert_array_equal(udp.qdot, ref.qdot)
    np.testing.assert_array_equal(udp.torque, ref.torque)
    np.testing.assert_array_equal(sim.z, ref.z)
    assert udp.stats["periods"] == round(duration / 1e-3) and udp.stats["deadline_misses"] == 0


def test_lockstep_lab_scenario_with_seed_equals_run_trial():
    with (
        ServerProcess(["--mode", "lockstep", "--scenario", "lab", *PATIENT]) as server,
        UdpArm(server.uri, timeout=20) as arm,
    ):
        udp = run_trial(make_controller("pd-static"), arm, duration=1.0, seed=7)
    ref = run_trial(make_controller("pd-static"), "lab", duration=1.0, seed=7)
    assert udp.l2t()[0] == ref.l2t()[0]
    np.testing.assert_array_equal(
        udp.q_measured, ref.q_measured
    )  # quantised encoders, difference velocity


def test_lockstep_is_exact_under_packet_loss_and_duplication(lockstep):
    with FaultProxy(
        lockstep.address, drop=0.05, duplicate=0.03, delay=1e-4, jitter=3e-4, seed=11
    ) as proxy:
        with UdpArm(proxy.uri, timeout=20) as arm:
            lossy = run_trial(make_controller("pd-dahl"), arm, duration=0.6)
    ref = run_trial(make_controller("pd-dahl"), "paper", duration=0.6)
    assert lossy.l2t()[0] == ref.l2t()[0]
    assert proxy.counts["dropped"] > 0 and proxy.counts["duplicated"] > 0
    stats = lossy.stats
    assert (
        stats["retransmissions"] + stats["dropped"].get("replayed", 0) > 0
    )  # the losses were counted and recovered
    assert stats["client"]["duplicates"] > 0


def test_a_first_measurement_later_than_the_resend_interval_is_waited_for(lockstep):
    """Right after ARM there is no command to re-send; a starved server (here: every measurement
    delayed 80 ms, longer than RESEND_INTERVAL) must be waited for, not crash the client."""
    with FaultProxy(lockstep.address, delay=0.08, kinds=(P.Kind.MEASUREMENT,)) as proxy:
        with UdpArm(proxy.uri, timeout=20) as arm:
            late = run_trial(make_controller("pd-dahl"), arm, duration=0.005)
    ref = run_trial(make_controller("pd-dahl"), "paper", duration=0.005)
    assert late.l2t()[0] == ref.l2t()[0]


def test_ten_times_the_torque_limit_applies_the_limit(lockstep):
    with UdpArm(lockstep.uri, timeout=20) as arm:
        arm.reset()
        limit = np.array(arm.last_status.torque_limit)
        for sign in (1, -1, 1):
            applied = arm.apply(sign * 10 * limit[None])
            assert np.array_equal(applied, sign * limit[None])
            assert arm.measure().flags[0] & P.MEAS_LIMITED
        stats = arm.disarm()
    assert stats["limited"] == 3
    log = latest_log(lockstep.log_dir)
    assert np.all(np.abs(log["tau1"]) <= limit[0]) and np.all(np.abs(log["tau2"]) <= limit[1])
    assert np.all(log["flags"].astype(int) & 2)


def test_estop_latches_until_cleared_then_rearms(lockstep):
    with UdpArm(lockstep.uri, timeout=20) as arm:
        arm.reset()
        arm.apply(np.array([[1.0, 0.5]]))
        arm.estop()
        assert arm.status().fault == P.Fault.ESTOP
        with pytest.raises(ArmError, match="refused ARM"):
            arm.reset()
        assert arm.clear_fault()
        m = arm.reset()
        assert m.sample[0] == 0 and m.state[0] == P.State.ARMED
        arm.disarm()


def test_server_log_replays_with_simulate(lockstep, tmp_path):
    with UdpArm(lockstep.uri, timeout=20) as arm:
        run_trial(make_controller("pd-static"), arm, duration=0.3)
    log_path = sorted(lockstep.log_dir.glob("episode-*.csv"))[-1]
    out = tmp_path / "replay.csv"
    done = subprocess.run([sys.executable, "-m", "dahl_gym_cli", "simulate", "--torque", str(log_path), "--out", str(out)],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    replay, log = read_log(out), read_log(log_path)
    np.testing.assert_allclose(replay["q1"][:-1], log["true_q1"][1:], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(replay["dq2"][:-1], log["true_dq2"][1:], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("env_id", ["DahlArmResidual-v0", "DahlArmTorque-v0"])
def test_env_with_udp_backend_equals_the_simulated_env(lockstep, env_id):
    """gym.make(..., backend="udp://...") gives the simulated episode's rewards and L2_T exactly."""
    import gymnasium as gym

    kwargs = {"baseline": "pd-dahl"} if "Residual" in env_id else {}
    actions = np.random.default_rng(0).uniform(-0.5, 0.5, size=(600, 2))

    def episode(**backend):
        env = gym.make(env_id, duration=0.5, **kwargs, **backend)
        obs, _ = env.reset(seed=3)
        rewards, done, k = [], False, 0
        while not done:
            obs, reward, terminated, truncated, info = env.step(
                actions[k] if "Torque" in env_id else np.zeros(2)
            )
            rewards.append(reward)
            done, k = terminated or truncated, k + 1
        env.close()  # ends the UDP session: the server takes the next client
        return info["l2t"], rewards, obs

    simulated = episode()
    over_udp = episode(backend=lockstep.uri)
    assert over_udp[0] == simulated[0]
    assert over_udp[1] == simulated[1]
    np.testing.assert_array_equal(over_udp[2], simulated[2])


def test_env_backend_must_be_sim_or_udp():
    import gymnasium as gym

    with pytest.raises(
        ValueError, match="backend must be 'sim', 'udp://HOST:PORT' or a dahl_gym.arm.Arm"
    ):
        gym.make("DahlArmResidual-v0", backend="tcp://127.0.0.1:1")


def test_rig_reset_with_a_seed_equals_a_rig_built_with_it():
    """What the emulator and the runner rely on: ``reset(seed=s)`` on any rig gives the rig
    that ``Rig(rng=s)`` builds, sample for sample (no state survives a reset)."""
    from dahl_gym.rig import Rig

    used, fresh = Rig("randomized", num_envs=3, rng=5), Rig("randomized", num_envs=3, rng=9)
    for k in range(40):
        used.apply(np.full((3, 2), np.sin(k)))
    used.reset(seed=9)
    for k in range(30):
        torque = np.full((3, 2), np.cos(k))
        np.testing.assert_array_equal(used.apply(torque), fresh.apply(torque))
        a, b = used.measure(), fresh.measure()
        for name in ("sample", "time", "q", "qdot", "true_q", "true_qdot", "counts"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


# --- bad input: dropped, counted, never moving the arm --------------------------------
def test_garbage_replays_and_forgeries_are_dropped_and_counted(lockstep):
    """A raw socket sends everything that must be dropped; the server keeps running."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(5)
    sock.connect(lockstep.address)

    def receive(kind, reply_to=None):
        while True:
            packet = P.decode(sock.recv(P.RECEIVE_BUFFER))
            if packet.kind == kind and (reply_to is None or packet.body.reply_to == reply_to):
                return packet

    sock.send(P.encode(P.Kind.CONTROL, 0, 99, P.ControlBody(P.Op.HELLO)))
    session = receive(P.Kind.STATUS).session
    sock.send(P.encode(P.Kind.CONTROL, session, 1, P.ControlBody(P.Op.ARM, P.CTRL_RESET)))
    receive(P.Kind.STATUS)
    m0 = receive(P.Kind.MEASUREMENT)
    good = P.encode(P.Kind.COMMAND, session, m0.seq, P.CommandBody((0.5, 0.1)))
    sock.send(good)
    m1 = receive(P.Kind.MEASUREMENT)
    bad = [
        b"",
        b"\x00" * 7,
        good[:40],
        good + b"!",
        b"\xff" * 3000,  # truncated, truncated, truncated, trailing, oversized
        b"HACK" + good[4:],
        good[:4] + b"\x07" + good[5:],
        good[:5] + b"\x0b" + good[6:],  # magic, version, kind
        P.encode(
            P.Kind.COMMAND, session, m1.seq, P.CommandBody((0.5, 0.1)), bytes(32)
        ),  # signed, but no key here
        P.encode(P.Kind.COMMAND, session, m1.seq, P.CommandBody((math.nan, 0.0))),  # NaN torque
        P.encode(P.Kind.COMMAND, session ^ 1, m1.seq, P.CommandBody((9.0, 9.0))),  # wrong session
        good,  # replayed (seq m0, already taken)
        P.encode(
            P.Kind.COMMAND, session, m1.seq + 5, P.CommandBody((9.0, 9.0))
        ),  # a command for the future
        P.encode(
            P.Kind.CONTROL, session, 1, P.ControlBody(P.Op.DISARM)
        ),  # replayed control seq (an ESTOP would act)
        P.encode(P.Kind.MEASUREMENT, session, 1, m0.body),  # a kind the server never takes
    ]
    for data in bad:
        sock.send(data)
    sock.send(P.encode(P.Kind.CONTROL, session, 2, P.ControlBody(P.Op.STATUS)))
    status = receive(
        P.Kind.STATUS, reply_to=2
    ).body  # (the replayed control's seq 1 got its old answer again)
    dropped = dict(zip([d.name.lower() for d in P.Drop], status.dropped))
    assert dropped["truncated"] >= 3 and dropped["oversized"] == 1 and dropped["bad_length"] == 1
    assert dropped["bad_magic"] == 1 and dropped["bad_version"] == 1 and dropped["bad_kind"] == 1
    assert (
        dropped["auth_unexpected"] == 1
        and dropped["bad_value"] == 1
        and dropped["wrong_session"] == 1
    )
    assert dropped["replayed"] == 2 and dropped["out_of_order"] == 1 and dropped["unexpected"] == 1
    assert status.state == P.State.ARMED and status.periods == 1  # nothing moved the arm
    sock.send(P.encode(P.Kind.COMMAND, session, m1.seq, P.CommandBody((0.0, 0.0))))
    assert receive(P.Kind.MEASUREMENT).body.applied == (
        0.0,
        0.0,
    )  # the legitimate command still works
    sock.send(P.encode(P.Kind.CONTROL, session, 3, P.ControlBody(P.Op.BYE)))
    receive(P.Kind.STATUS)
    sock.close()
    assert lockstep.returncode is None


def test_hmac_key_required_and_checked(tmp_path):
    key_file = tmp_path / "arm.key"
    key_file.write_text(KEY_HEX)
    key_file.chmod(0o600)  # private, as ssh wants of a key (a group/other-readable one is refused)
    key = bytes.fromhex(KEY_HEX)
    with ServerProcess(["--mode", "lockstep", "--key-file", str(key_file), *PATIENT]) as server:
        with UdpArm(server.uri, key=key, timeout=20) as arm:
            signed = run_trial(make_controller("pd-dahl"), arm, duration=0.2)
        assert (
            signed.l2t()[0] == run_trial(make_controller("pd-dahl"), "paper", duration=0.2).l2t()[0]
        )
        with pytest.raises(ArmError, match="no answer"):
            UdpArm(server.uri, timeout=0.5)  # unsigned: dropped
        with pytest.raises(ArmError, match="no answer"):
            UdpArm(server.uri, key=b"\x01" * 32, timeout=0.5)  # wrong key: dropped
        with UdpArm(server.uri, key=key, timeout=20) as arm:
            dropped = arm.status().dropped
    assert dropped[P.Drop.AUTH_MISSING] >= 1 and dropped[P.Drop.AUTH_FAILED] >= 1


def test_velocity_trip_zeroes_torque_and_latches():
    with (
        ServerProcess(["--mode", "lockstep", "--velocity-limit", "0.5,0.5", *PATIENT]) as server,
        UdpArm(server.uri, timeout=20) as arm,
    ):
        with pytest.raises(ArmFault) as fault:
            run_trial(make_controller("pd-dahl"), arm, duration=2.0)
        assert fault.value.fault == P.Fault.VELOCITY
        status = arm.status()
        assert status.state == P.State.FAULT and status.fault == P.Fault.VELOCITY


# --- real time ------------------------------------------------------------------------
def test_realtime_trial_is_correct_with_lenient_bounds(realtime):
    with UdpArm(realtime.uri, timeout=20) as arm:
        result = run_trial(make_controller("pd-dahl"), arm, duration=1.0)
    stats = result.stats
    assert stats["mode"] == "realtime" and stats["fault"] == "none" and stats["periods"] == 1000
    assert stats["deadline_miss_percent"] < 50 and result.missing < 500
    assert (
        stats["jitter_p50_us"] is not None
        and stats["jitter_max_us"] >= stats["jitter_p99_us"] >= stats["jitter_p50_us"]
    )
    assert (
        np.isfinite(result.l2t()[0]) and result.l2t()[0] < 0.1
    )  # pd-dahl with some held samples still tracks
    log = latest_log(realtime.log_dir)
    assert np.all(np.diff(log["sample"]) == 1) and np.all(np.diff(log["wall"]) > 0)
    assert np.allclose(log["t"], log["sample"] * 1e-3)


def test_realtime_loss_and_delay_are_counted_and_never_unsafe(realtime):
    with FaultProxy(realtime.address, drop=0.1, delay=1e-4, jitter=4e-4, seed=5) as proxy:
        with UdpArm(proxy.uri, timeout=20) as arm:
            limit = np.array(arm.last_status.torque_limit)
            ctrl = make_controller("pd-dahl")
            ctrl.step(
                np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 2))
            )  # warm up
            ctrl.reset(1)
            m = arm.reset(periods=800)
            try:
                while m.sample[0] < 800:
                    k = int(m.sample[0])
                    torque = ctrl.step(
                        desired_velocity(k * 1e-3)[None],
                        desired_acceleration(k * 1e-3)[None],
                        m.q,
                        m.qdot,
                    )
                    if k % 50 == 0:
                        torque = (
                            10 * limit[None] * (-1) ** (k // 50)
                        )  # now and then ten times the limit
                    arm.apply(torque)
                    m = arm.measure()
            except (
                ArmFault
            ) as exc:  # many held samples on a loaded machine may trip a limit: also safe
                assert exc.fault in (P.Fault.VELOCITY, P.Fault.JOINT_RANGE)
            stats = arm.disarm()
    assert proxy.counts["dropped"] > 0 and proxy.counts["delayed"] > 0
    assert (
        stats["deadline_misses"] >= proxy.counts["dropped"] // 4
    )  # every lost command is a miss (replies lost too)
    log = latest_log(realtime.log_dir)
    assert np.all(np.abs(log["tau1"]) <= limit[0]) and np.all(np.abs(log["tau2"]) <= limit[1])
    held = log["flags"].astype(int) & 1 == 1
    assert held.sum() == stats["deadline_misses"]
    assert np.array_equal(
        log["tau1"][1:][held[1:]], log["tau1"][:-1][held[1:]]
    )  # a miss holds the previous torque


KILLABLE_CLIENT = """
import sys, numpy as np
from baselines import make_controller
from dahl_gym.hardware import UdpArm
arm = UdpArm(sys.argv[1], timeout=20)
ctrl = make_controller("pd-dahl")
ctrl.step(np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 2)))  # warm up
ctrl.reset(1)
m = arm.reset()
told = False
while True:
    arm.apply(ctrl.step(np.zeros((1, 2)), np.zeros((1, 2)), m.q, m.qdot) + 0.5)
    m = arm.measure()
    if m.sample[0] >= 100 and not told:
        print("running", flush=True)
        told = True
"""


def test_killed_client_zero_torque_within_watchdog_and_latched_fault(tmp_path):
    watchdog = 50
    with ServerProcess(
        ["--watchdog", str(watchdog), "--miss-ratio-limit", "off", "--log-dir", str(tmp_path)]
    ) as server:
        client = subprocess.Popen(
            [sys.executable, "-c", KILLABLE_CLIENT, server.uri], stdout=subprocess.PIPE, text=True
        )
        try:
            assert client.stdout.readline().strip() == "running"
            time.sleep(0.2)
        finally:
            client.kill()
            client.wait(10)
        deadline = time.monotonic() + 30
        while not list(tmp_path.glob("episode-*.csv")) and time.monotonic() < deadline:
            time.sleep(0.05)
        with UdpArm(
            server.uri, timeout=20
        ) as arm:  # a new client may connect, and sees the latched fault
            status = arm.status()
            assert status.state == P.State.FAULT and status.fault == P.Fault.WATCHDOG
            with pytest.raises(ArmError, match="refused ARM"):
                arm.reset()
            assert arm.clear_fault()  # the explicit re-arm
            assert arm.reset().state[0] == P.State.ARMED
            arm.disarm()
    log = read_log(sorted(tmp_path.glob("episode-*.csv"))[0])
    flags = log["flags"].astype(int)
    fresh = np.flatnonzero(flags & 5 == 0)  # periods with a fresh command in time
    last = fresh[-1]
    assert (
        flags[-1] & 4 and log["tau1"][-1] == 0.0 and log["tau2"][-1] == 0.0
    )  # ends with zero torque, fault
    assert (
        len(log["t"]) - 1 - last <= watchdog
    )  # ... within the watchdog period after the last valid command
    assert np.all(flags[last + 1 : -1] & 1)  # held in between


def test_sigterm_while_armed_stops_at_zero_torque(tmp_path):
    server = ServerProcess([*LENIENT, "--log-dir", str(tmp_path)]).start()
    try:
        arm = UdpArm(server.uri, timeout=20)
        m = arm.reset()
        for _ in range(50):
            arm.apply(np.array([[2.0, 0.5]]))
        server.send_signal(signal.SIGTERM)
        with pytest.raises(ArmFault) as fault:
            for _ in range(20_000):
                arm.apply(np.array([[2.0, 0.5]]))
        assert fault.value.fault == P.Fault.SHUTDOWN
        arm.sock.close()
    finally:
        code = server.stop()
    assert code == 0, server.stderr
    assert "zero torque" in server.stdout
    log = read_log(tmp_path / "episode-0001.csv")
    last = {k: v[-3:] for k, v in log.items()}
    assert log["tau1"][-1] == 0.0 and log["tau2"][-1] == 0.0 and int(log["flags"][-1]) & 4, (
        last,
        server.stderr,
    )
    assert (
        m.state[0] == P.State.ARMED
    )  # (its sample may be > 0: in real time a slow client gets the newest)


# --- the command line ------------------------------------------------------------------
def test_run_through_lockstep_server_prints_the_reproduce_table(lockstep):
    from baselines import CONTROLLERS
    from baselines.compare import Comparison, format_table
    from dahl_gym.scenarios import get_scenario

    done = subprocess.run([sys.executable, "-m", "dahl_gym_cli", "run", "--backend", lockstep.uri, "--duration", "1", "--timeout", "20"],
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    trials = {n: run_trial(make_controller(n), "paper", duration=1.0) for n in CONTROLLERS}
    expected = format_table(Comparison(scenario=get_scenario("paper"), trials=trials))
    assert done.stdout.startswith(expected)
    assert "| pd-dahl | lockstep | 1000 | 0 | 0.000 |" in done.stdout


def zero_residual_policy(path, baseline="pd-dahl", hidden=64):
    """An exported residual policy whose action is exactly 0 (last layer zero): baseline + 0."""
    from agents.policy_io import NumpyPolicy

    rng = np.random.default_rng(0)
    weights = [
        rng.normal(size=(hidden, 18)) * 0.1,
        rng.normal(size=(hidden, hidden)) * 0.1,
        np.zeros((2, hidden)),
    ]
    biases = [np.zeros(hidden), np.zeros(hidden), np.zeros(2)]
    meta = {"algo": "sac", "baseline": baseline, "baseline_gains": {}, "action_period": 10, "residual_scale": 0.1,
            "torque_limit": [15.0, 4.0], "observe_disturbance": True, "residual_gate": 0.05}  # fmt: skip
    return NumpyPolicy(weights, biases, "relu", "tanh", metadata=meta).save(path)


@pytest.mark.skipif(
    find_policy_loader() is None, reason="agents has no ResidualController in this tree"
)
def test_run_with_an_exported_policy_through_udp(lockstep, tmp_path):
    policy = zero_residual_policy(tmp_path / "policy.npz")
    done = subprocess.run([sys.executable, "-m", "dahl_gym_cli", "run", "--backend", lockstep.uri, "--policy", str(policy),
                           "--duration", "0.5", "--timeout", "20"], capture_output=True, text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    baseline = float(run_trial(make_controller("pd-dahl"), "paper", duration=0.5).l2t()[0])
    row = next(line for line in done.stdout.splitlines() if line.startswith("| pd-dahl+"))
    assert row.split("|")[2].strip() == f"{baseline:.5f}"  # a zero residual is the baseline exactly


@pytest.mark.slow
def test_run_full_trial_reproduces_the_simulator_table(lockstep):
    """The issue's 'done when': serve (lockstep) + run gives reproduce's table, 10 s, four controllers."""
    from baselines.compare import compare_baselines, format_table

    done = subprocess.run([sys.executable, "-m", "dahl_gym_cli", "run", "--backend", lockstep.uri, "--timeout", "20"],
                          capture_output=True, text=True, timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith(format_table(compare_baselines("paper")))


def dahl_gym(*args):
    """``python -m dahl_gym_cli ARGS`` in a subprocess (its exit code, stdout and stderr)."""
    return subprocess.run(
        [sys.executable, "-m", "dahl_gym_cli", *args], capture_output=True, text=True, timeout=120
    )


def test_run_errors_are_clear(lockstep):
    run = partial(dahl_gym, "run")
    policy = run("--backend", lockstep.uri, "--policy", "no-such-policy.npz")
    assert policy.returncode == 2 and "--policy" in policy.stderr
    if find_policy_loader() is None:
        assert "agents" in policy.stderr and "ResidualController" in policy.stderr
    else:
        assert "no such file" in policy.stderr
    scenario = run("--backend", lockstep.uri, "--scenario", "lab")
    assert scenario.returncode == 2 and "dahl-gym serve --scenario" in scenario.stderr
    nobody = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    nobody.bind(("127.0.0.1", 0))
    port = nobody.getsockname()[1]
    nobody.close()  # nothing listens there now
    absent = run(
        "--backend", f"udp://127.0.0.1:{port}", "--timeout", "1", "--controller", "pd-dahl"
    )
    assert absent.returncode == 1 and "error" in absent.stderr
    bad = run("--backend", "tcp://127.0.0.1:1")
    assert bad.returncode == 2 and "udp://HOST:PORT" in bad.stderr


def test_serve_refuses_bad_options():
    serve = partial(dahl_gym, "serve")
    driver = serve("--driver", "nonexistent.module:Driver", "--port", "0")
    assert driver.returncode == 2 and "cannot load driver" in driver.stderr
    limit = serve("--torque-limit", "0,4", "--port", "0")
    assert limit.returncode == 2 and "torque_limit" in limit.stderr


def test_run_out_writes_a_replayable_client_log(tmp_path):
    import json

    from dahl_gym_cli import main

    assert (
        main(
            [
                "run",
                "--backend",
                "sim",
                "--controller",
                "pd-static",
                "--duration",
                "0.2",
                "--out",
                str(tmp_path),
            ]
        )
        == 0
    )
    results = json.loads((tmp_path / "results.json").read_text())
    assert results["controllers"]["pd-static"]["scored_on"] == "truth"
    assert (
        main(
            [
                "simulate",
                "--torque",
                str(tmp_path / "pd-static.csv"),
                "--out",
                str(tmp_path / "replay.csv"),
            ]
        )
        == 0
    )
    log, replay = read_log(tmp_path / "pd-static.csv"), read_log(tmp_path / "replay.csv")
    assert len(log["t"]) == 200
    np.testing.assert_allclose(replay["q1"][:-1], log["q1"][1:], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(replay["dq2"][:-1], log["dq2"][1:], rtol=1e-9, atol=1e-12)


@pytest.mark.slow
def test_evaluate_over_the_udp_link_equals_the_simulated_rows(lockstep, tmp_path):
    done = subprocess.run([sys.executable, "-m", "dahl_gym_cli", "evaluate", "--baselines", "pd-dahl", "--scenarios", "paper",
                           "--seeds", "1", "--backend", lockstep.uri, "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    result = json.loads((tmp_path / "evaluation.json").read_text())["scenarios"]
    (arm_rows,) = [rows for name, rows in result.items() if name.startswith("udp://")]
    assert arm_rows["pd-dahl"]["l2t"] == result["paper"]["pd-dahl"]["l2t"]
