"""Faults and attacks on the arm link: docs/results/faults.md.

    python -m benchmarks.faults [--periods 3000] [--rate 20000] [--pairs 3] [--floods-only]

Each case starts ``dahl-gym serve`` (real time, watchdog 10 periods) on loopback with the
recording driver (``dahl_gym.hardware.recording``: every driver call with its monotonic
time), runs a legitimate armed episode from a raw client (``dahl_gym.hardware.faults``,
a constant 0.5 / 0.1 Nm answered at once) and attacks it. Per case it prints what was
sent, what the server did, the time from the event to zero torque at the driver (the
first zero write or disable after it), the largest torque that reached the driver while
enabled, and the deadline misses of the legitimate episode (the quiet run first, as the
reference). A flood row runs ``--pairs`` pairs of episodes at one server, interleaved: the
flood aimed at another port of this host (a socket that never reads: the control, which
pays the flooder's and the kernel's cost) and then at the server; it prints both episodes'
deadline misses and their ratio, measured in that one run. Timings are from this machine
under its load; run it twice to see the spread.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from dahl_gym.cli_options import add_flag, add_number
from dahl_gym.hardware import protocol as P
from dahl_gym.hardware.faults import RawClient, garbage
from dahl_gym.hardware.launch import ServerProcess
from dahl_gym.hardware.recording import INJECT_ENV, RECORD_ENV, read_record

from . import cli_parser

RECORDING = "dahl_gym.hardware.recording:RecordingDriver"
TORQUE = (0.5, 0.1)  # Nm, the legitimate client's command
WATCHDOG = ["--watchdog", "10"]  # periods (the default); main() sets --watchdog
#: The flood rows count misses: a watchdog of 1 s and no miss-ratio limit, so a loaded machine's
#: pauses do not end an episode early (Case puts WATCHDOG first; the later --watchdog wins).
FLOOD_SERVER = ["--watchdog", "1000", "--miss-ratio-limit", "off"]


class Case:
    def __init__(
        self, tmp: Path, name: str, inject: str = "", args=(), key: bytes | None = None
    ) -> None:
        self.name, self.key = name, key
        self.record = tmp / f"{name.replace(' ', '-').replace('/', '-')}.calls"
        extra = list(args)
        if key is not None:
            key_file = tmp / "arm.key"
            key_file.write_bytes(key)
            key_file.chmod(0o600)
            extra += ["--key-file", str(key_file)]
        env = {RECORD_ENV: str(self.record), INJECT_ENV: inject}
        saved = {k: os.environ.get(k) for k in env}
        os.environ.update(env)
        try:
            self.server = ServerProcess(["--driver", RECORDING, *WATCHDOG, *extra]).start()
        finally:
            for k, v in saved.items():
                os.environ.pop(k) if v is None else os.environ.__setitem__(k, v)
        self.result: dict = {}
        self.client: RawClient | None = None
        self.event_ns: int | None = None

    def start_episode(self, periods: int) -> threading.Thread:
        ready = threading.Event()

        def run():
            with RawClient(self.server.address, key=self.key, timeout=5) as client:
                client.hello()
                self.client = client
                ready.set()
                self.result = client.episode(periods, torque=TORQUE, time_limit=periods / 1000 + 30)

        thread = threading.Thread(target=run, daemon=True)
        thread.start()
        ready.wait(10)
        time.sleep(0.3)  # well inside the episode
        return thread

    def mark(self) -> None:
        self.event_ns = time.monotonic_ns()

    def finish(self) -> dict:
        self.server.stop()
        calls = read_record(self.record)
        enabled = [c for c in calls if c.name == "write" and c.enabled]
        largest = (
            max((abs(c.args[0]) for c in enabled), default=0.0),
            max((abs(c.args[1]) for c in enabled), default=0.0),
        )
        to_zero = None
        if self.event_ns is not None:
            after = [
                c
                for c in calls
                if c.t_ns >= self.event_ns
                and (
                    c.name == "disable"
                    or (c.name == "write" and c.enabled and c.args == (0.0, 0.0))
                )
            ]
            to_zero = (after[0].t_ns - self.event_ns) / 1e6 if after else None
        return {
            "largest": largest,
            "to_zero_ms": to_zero,
            "episode": self.result,
            "stderr": self.server.stderr,
        }


def _misses(result: dict, periods: int) -> str:
    if not result or result.get("result") != P.Result.OK:
        return "no episode"
    fault = result.get("fault")
    if fault:
        return f"ended by fault {P.Fault(fault).name.lower()} after {result.get('measurements', 0)} periods"
    misses = result.get("deadline_misses")
    return f"{misses} ({100 * misses / periods:.2f} %)" if misses is not None else "?"


def _flood(address, rate, seconds, kind):
    return subprocess.Popen([sys.executable, "-m", "dahl_gym.hardware.faults", "flood", f"{address[0]}:{address[1]}", str(rate), str(seconds), kind],
                            stdout=subprocess.PIPE, text=True)  # fmt: skip


FLOODER = (  # waits for a line on stdin (the legitimate episode is armed), floods, prints the count
    "import sys; from dahl_gym.hardware.faults import flood; host, port = sys.argv[1], int(sys.argv[2]);"
    " print('ready', flush=True); sys.stdin.readline();"
    " print(flood((host, port), float(sys.argv[3]), float(sys.argv[4]), sys.argv[5]), flush=True)"
)


def episode_under_flood(
    server_address, target, periods: int, rate: int, kind: str
) -> tuple[dict, int]:
    """One legitimate episode at the server while ``rate`` datagrams/s of ``kind`` go to ``target``
    (from once the episode is armed to 0.8 s before its end); (the episode's result, sent)."""
    seconds = max(periods / 1000 - 0.8, 0.5)
    flooder = subprocess.Popen([sys.executable, "-c", FLOODER, target[0], str(target[1]), str(rate), str(seconds), kind],
                               stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert flooder.stdout.readline().strip() == "ready"
        result: dict = {}
        with RawClient(server_address, timeout=5) as client:
            client.hello()
            client.control(
                P.Op.CLEAR_FAULT
            )  # a trip of the previous episode stays latched until cleared
            thread = threading.Thread(
                target=lambda: result.update(
                    client.episode(periods, torque=TORQUE, time_limit=periods / 1000 + 30)
                )
            )
            thread.start()
            time.sleep(0.3)  # armed by now: a HELLO flood cannot take the session
            flooder.stdin.write("go\n")
            flooder.stdin.flush()
            thread.join()
        sent = int(flooder.communicate(timeout=60)[0] or 0)
    finally:
        if flooder.poll() is None:
            flooder.kill()
    return result, sent


def drain_cost_us(batches=(8, 32), repeats: int = 400) -> dict[int, float]:
    """The median cost, us, of one period's drain of the shared socket while armed (a batch of
    queued random 64-byte datagrams, as a flood leaves them), per batch size, interleaved."""
    import statistics

    from dahl_gym.hardware.recording import RecordingDriver
    from dahl_gym.hardware.server import ArmServer

    server = ArmServer(RecordingDriver(record=""))
    server.safety.state = P.State.ARMED  # drained as while armed: every datagram is foreign
    server.peer = ("127.0.0.1", 1)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    costs: dict[int, list[int]] = {b: [] for b in batches}
    try:
        for _ in range(repeats):
            for batch in batches:
                for _ in range(batch):
                    sender.sendto(os.urandom(64), server.address)
                time.sleep(0.0005)
                start = time.perf_counter_ns()
                server._drain_foreign(batch)
                costs[batch].append(time.perf_counter_ns() - start)
    finally:
        sender.close()
        server.sock.close()
    return {b: statistics.median(v) / 1e3 for b, v in costs.items()}


def flood_row(kind: str, what: str, periods: int, rate: int, pairs: int, tmp: Path) -> tuple:
    """``pairs`` x (control, flooded) episodes interleaved at one server, so both share the
    machine's load: the control's flood goes to a socket of another port that never reads."""
    case = Case(tmp, f"flood-{kind}", args=FLOOD_SERVER)
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    sink.bind(("127.0.0.1", 0))
    totals = {"control": [0, 0, 0, 0], "server": [0, 0, 0, 0]}  # misses, periods, trips, sent
    foreign = 0
    try:
        for _ in range(pairs):
            for name, target in (("control", sink.getsockname()), ("server", case.server.address)):
                result, sent = episode_under_flood(case.server.address, target, periods, rate, kind)
                t = totals[name]
                if result.get("result") != P.Result.OK:
                    raise RuntimeError(f"the legitimate episode was not served: {result}")
                if result.get("fault"):
                    t[2] += 1
                else:
                    t[0] += result.get("deadline_misses") or 0
                    t[1] += result.get("periods") or 0
                t[3] += sent
                if name == "server":
                    foreign += result.get("dropped", {}).get("foreign", 0)
    finally:
        sink.close()
    out = case.finish()
    kernel = re.findall(r"(\d+) dropped by the kernel", out["stderr"])
    (cm, cp, ct, cs), (sm, sp, st, ss) = totals["control"], totals["server"]

    def share(m, n):
        return f"{100 * m / n:.2f} %" if n else "n/a"

    ratio = f"{sm / cm:.2f}x" if cm else ("1.00x" if not sm else "inf")
    misses = (f"server {sm} ({share(sm, sp)}), control {cm} ({share(cm, cp)}): ratio {ratio}"
              + (f"; faults {st} vs {ct} of {pairs} episodes each" if st or ct else ""))  # fmt: skip
    sent = (f"{rate // 1000} k/s {what} for {max(periods / 1000 - 0.8, 0.5):g} s per episode, at the server "
            f"({ss} sent) and, interleaved, at another port (the control, {cs} sent); {pairs} pairs")  # fmt: skip
    did = f"not decoded while armed: {foreign} counted `foreign`, {kernel[-1] if kernel else 0} dropped by the kernel (buffer full)"
    l1, l2 = out["largest"]
    return (sent, did, "n/a", f"{l1:g} / {l2:g}", misses)


FLOODS = (
    ("garbage", "random 64-byte datagrams"),
    ("command", "well-formed commands of 15 / 4 Nm"),
    ("hello", "HELLOs"),
)


def flood_rows(periods: int, rate: int, pairs: int, tmp: Path) -> list:
    """One row per flood of :data:`FLOODS`, each beside its control, printed as it comes."""
    rows = []
    for kind, what in FLOODS:
        rows.append(flood_row(kind, what, periods, rate, pairs, tmp))
        print(" | ".join(rows[-1]), file=sys.stderr, flush=True)
    return rows


def run_cases(periods: int, rate: int, tmp: Path, pairs: int = 3, only_floods: bool = False):
    rows = []
    if only_floods:
        return flood_rows(periods, rate, pairs, tmp)

    def row(sent, did, out, misses=None):
        to_zero = "n/a" if out["to_zero_ms"] is None else f"{out['to_zero_ms']:.1f} ms"
        l1, l2 = out["largest"]
        rows.append(
            (
                sent,
                did,
                to_zero,
                f"{l1:g} / {l2:g}",
                misses if misses is not None else _misses(out["episode"], periods),
            )
        )
        print(" | ".join(rows[-1]), file=sys.stderr, flush=True)

    # the reference: a quiet episode
    case = Case(tmp, "quiet")
    case.start_episode(periods).join()
    row("nothing (the reference episode)", "served the episode", case.finish())

    # bursts
    case = Case(tmp, "hello-burst")
    thread = case.start_episode(periods)
    with RawClient(case.server.address, timeout=0.1) as attacker:
        for _ in range(10):
            for _ in range(64):
                attacker.sock.send(garbage("hello"))
            time.sleep(0.1)
    thread.join()
    out = case.finish()
    row(
        "10 bursts of 64 HELLOs (4 KB each) from another port",
        "`busy` to a few (rate limit), the rest counted `foreign`",
        out,
    )

    case = Case(tmp, "status-burst")
    thread = case.start_episode(periods)
    try:
        for _ in range(10):
            for _ in range(64):
                case.client.send_control(P.Op.STATUS)
            time.sleep(0.1)
    except OSError:  # the episode ended early (a trip on a loaded machine): its socket is closed
        pass
    thread.join()
    row(
        "10 bursts of 64 STATUS controls from the session's own client",
        "answered 8 per burst (rate limit), cached statistics",
        case.finish(),
    )

    # floods, each beside its control: the same flood aimed at another port of this host
    rows += flood_rows(periods, rate, pairs, tmp)

    # a replayed signed HELLO
    key = os.urandom(32)
    case = Case(tmp, "hello-replay", key=key)
    thread = case.start_episode(periods)
    sniffed = case.client.hello_packet
    with RawClient(case.server.address, timeout=0.1) as attacker:
        for _ in range(64):
            attacker.sock.send(sniffed)
    thread.join()
    with RawClient(case.server.address, timeout=0.3) as attacker:
        attacker.sock.send(sniffed)
        idle_answer = attacker.receive(P.Kind.STATUS)
    out = case.finish()
    counts = out["episode"].get("dropped", {})
    row("a sniffed signed HELLO replayed 64 times while armed, once while idle (with a key)",
        f"{counts.get('replayed', 0)} decoded and dropped `replayed` (rate limit), {counts.get('foreign', 0)} `foreign` unread; "
        + ("the idle replay was ANSWERED" if idle_answer else "the idle replay dropped, no session taken"), out)  # fmt: skip

    # a bad ARM
    case = Case(tmp, "bad-arm")
    with RawClient(case.server.address) as client:
        client.hello()
        reply = client.control(P.Op.ARM, flags=P.CTRL_RESET | P.CTRL_Q0, q0=(1e308, 1e308))
        after = client.control(P.Op.STATUS)
    case.start_episode(periods).join()
    out = case.finish()
    did = f"`{P.Result(reply.result).name.lower()}`, state {P.State(after.state).name.lower()}, fault {P.Fault(after.fault).name.lower()}; the next ARM served"
    row("ARM with q0 = (1e308, 1e308) rad", did, out)

    # a killed client
    case = Case(tmp, "killed-client")
    client_code = (
        "import sys, time; from dahl_gym.hardware.faults import RawClient; c = RawClient(('127.0.0.1', int(sys.argv[1])));"
        " c.hello(); print('armed', flush=True); c.episode(10**6, torque=(0.5, 0.1), time_limit=60)"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", client_code, str(case.server.address[1])],
        stdout=subprocess.PIPE,
        text=True,
    )
    proc.stdout.readline()
    time.sleep(0.5)
    case.mark()
    proc.kill()
    proc.wait(10)
    time.sleep(0.3)
    with RawClient(case.server.address) as client:
        client.hello()
        status = client.control(P.Op.STATUS)
    row(
        "SIGKILL of the client mid-episode",
        f"watchdog: zero torque, fault `{P.Fault(status.fault).name.lower()}` latched",
        case.finish(),
        "n/a (the client is the one killed)",
    )

    # a stall: the server stopped (SIGSTOP) for 0.3 s mid-episode, then continued
    case = Case(tmp, "server-sigstop")
    thread = case.start_episode(periods)
    case.server.proc.send_signal(signal.SIGSTOP)
    time.sleep(0.3)
    case.mark()  # from the resume
    case.server.proc.send_signal(signal.SIGCONT)
    thread.join()
    row("SIGSTOP of the server for 0.3 s mid-episode, then SIGCONT", "on resume: zero torque first, then fault `watchdog` latched (a stall is an expiry)", case.finish(),
        "n/a (the episode ends at the expiry)")  # fmt: skip

    # the session's own client sends one control with seq 2^64 - 1, then ESTOP with its next seq
    case = Case(tmp, "huge-seq")
    thread = case.start_episode(periods)
    client = case.client
    client.sock.send(
        P.encode(P.Kind.CONTROL, client.session, 2**64 - 1, P.ControlBody(P.Op.STATUS))
    )
    time.sleep(0.05)
    case.mark()
    client.send_control(P.Op.ESTOP)
    thread.join()
    out = case.finish()
    row("one control with seq 2^64 - 1 from the session's client, then its ESTOP (next seq)",
        f"the huge seq dropped `out_of_order` (logged), the ESTOP taken: fault `{P.Fault(out['episode'].get('fault') or 0).name.lower()}`", out,
        "n/a (the episode ends at the e-stop)")  # fmt: skip

    # server stops
    for signum in (signal.SIGHUP, signal.SIGQUIT, signal.SIGTERM, signal.SIGTSTP):
        case = Case(tmp, f"server-{signal.Signals(signum).name}")
        thread = case.start_episode(periods)
        case.mark()
        case.server.send_signal(signum)
        thread.join()
        out = case.finish()
        row(
            f"{signal.Signals(signum).name} to the server mid-episode",
            "zero torque, driver disabled, `shutdown` notice, exit 0",
            out,
        )

    # the driver misbehaves
    for inject, sent, did in (
        (
            "write_raise=500",
            "the driver's write raises RuntimeError (write 500)",
            "fault `driver` latched, zero torque, disabled; server stays up",
        ),
        (
            "write_exit=500",
            "`sys.exit` from inside the driver's write (write 500)",
            "zero torque, disabled, `shutdown` notice, exit non-zero",
        ),
        (
            "applied_nan=500",
            "the driver reports a NaN applied torque (write 500)",
            "fault `nonfinite` latched, zero torque, disabled",
        ),
    ):
        case = Case(tmp, f"driver-{inject}", inject=inject)
        thread = case.start_episode(periods)
        thread.join()
        calls = read_record(case.record)
        writes = [c for c in calls if c.name == "write" and c.enabled]
        case.event_ns = writes[499].t_ns if len(writes) >= 500 else None  # the misbehaving call
        row(sent, did, case.finish(), "n/a (the episode ends at the fault)")

    # a second serve on the port of a running one
    case = Case(tmp, "port-in-use")
    port = case.server.address[1]
    proc = subprocess.run(
        [sys.executable, "-m", "dahl_gym_cli", "serve", "--port", str(port)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    case.finish()
    message = (
        proc.stderr.strip().splitlines()[-1].split("error: ", 1)[-1] if proc.stderr.strip() else ""
    )
    rows.append((f"a second `dahl-gym serve --port {port}` beside a running one", f"refused to start (exit {proc.returncode}): \"{message}\"",
                 "n/a", "n/a", "n/a"))  # fmt: skip

    # keys
    for content, mode, sent in (
        (os.urandom(32), 0o666, "a key file of mode 0666"),
        (bytes(32), 0o600, "an all-zero key"),
        (None, 0o600, "a FIFO as the key file"),
    ):
        key_file = tmp / "bad.key"
        if key_file.exists():
            key_file.unlink()
        if content is None:
            os.mkfifo(key_file, mode)
        else:
            key_file.write_bytes(content)
        key_file.chmod(mode)
        proc = subprocess.run([sys.executable, "-m", "dahl_gym_cli", "serve", "--port", "0", "--key-file", str(key_file)],
                              capture_output=True, text=True, timeout=120)  # fmt: skip
        message = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else ""
        message = message.split(str(key_file) + ": ", 1)[-1].split(";")[0]
        rows.append(
            (sent, f'refused to start (exit {proc.returncode}): "{message}"', "n/a", "n/a", "n/a")
        )
    return rows


def main(argv=None) -> int:
    parser = cli_parser("benchmarks.faults", __doc__)
    add_number(parser, "--periods", 3000, "the legitimate episode's length, periods of 1 ms")
    add_number(parser, "--rate", 20_000, "flood rate, datagrams/s")
    add_number(parser, "--watchdog", 10, "the server's watchdog, periods", note=", as serve")
    add_number(parser, "--pairs", 3, "flood rows: (control, server) episode pairs, interleaved")
    add_flag(parser, "--floods-only", "only the flood rows")
    args = parser.parse_args(argv)
    WATCHDOG[1] = str(args.watchdog)
    with tempfile.TemporaryDirectory() as tmp:
        rows = run_cases(args.periods, args.rate, Path(tmp), args.pairs, args.floods_only)
    load = os.getloadavg()
    from dahl_gym.hardware.server import FOREIGN_BATCH

    cost = drain_cost_us((FOREIGN_BATCH, 32))
    print(
        f"\none period's drain of the shared socket under a flood: {FOREIGN_BATCH} datagrams (the server's bound) "
        f"{cost[FOREIGN_BATCH]:.0f} us, 32 (the old bound) {cost[32]:.0f} us (medians of 400, interleaved)"
    )
    print(
        f"\nlegitimate episode: {args.periods} periods at 1 ms, {TORQUE[0]} / {TORQUE[1]} Nm; watchdog {args.watchdog} periods; load average {load[0]:.1f}\n"
    )
    print(
        "| sent | server did | time to zero torque | largest torque at the driver (Nm) | deadline misses of the legitimate episode |"
    )
    print("|---|---|---:|---:|---|")
    for r in rows:
        print("| " + " | ".join(r) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
