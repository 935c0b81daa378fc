"""Start ``dahl-gym serve`` in a subprocess on loopback and wait until it listens.

    with ServerProcess(["--mode", "lockstep", "--scenario", "lab"]) as server:
        backend = UdpArm(server.uri)
        ...
    print(server.returncode, server.stderr)

Used by the tests and the timing benchmark; the server always binds 127.0.0.1 port 0 (a
free port, read back from its first line of output).
"""

from __future__ import annotations

import os
import re
import select
import signal
import subprocess
import sys
import tempfile
import time

LISTENING = re.compile(r"listening on (udp://\S+)")


class ServerProcess:
    """A ``dahl-gym serve --host 127.0.0.1 --port 0 ARGS`` subprocess.

    startup_timeout: s to wait for the listening line (numba may compile on a cold cache).
    ``prefix``: a command put before Python (e.g. ``["chrt", "-f", "50"]``).
    """

    def __init__(self, args=(), startup_timeout: float = 180.0, prefix=()) -> None:
        self.args = list(args)
        self.startup_timeout = startup_timeout
        self.prefix = list(prefix)
        self.proc: subprocess.Popen | None = None
        self.uri = ""
        self.address: tuple[str, int] = ("127.0.0.1", 0)
        self._stderr_file = tempfile.TemporaryFile(mode="w+")
        self.stdout = ""
        self._signalled = False

    def start(self) -> ServerProcess:
        cmd = [
            *self.prefix,
            sys.executable,
            "-m",
            "dahl_gym.hardware",
            "--host",
            "127.0.0.1",
            "--port",
            "0",
            *self.args,
        ]
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=self._stderr_file, text=True, env=env
        )
        deadline = time.monotonic() + self.startup_timeout
        line = ""
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                break
            ready = select.select([self.proc.stdout], [], [], 0.2)[0]
            if ready:
                line = self.proc.stdout.readline()
                self.stdout += line
                match = LISTENING.search(line)
                if match:
                    self.uri = match.group(1)
                    host, port = self.uri[len("udp://") :].rsplit(":", 1)
                    self.address = (host.strip("[]"), int(port))
                    return self
        self.stop(signal.SIGKILL)
        raise RuntimeError(
            f"dahl-gym serve did not start (output {self.stdout!r}, stderr {self.stderr!r})"
        )

    @property
    def stderr(self) -> str:
        self._stderr_file.flush()
        self._stderr_file.seek(0)
        return self._stderr_file.read()

    @property
    def returncode(self) -> int | None:
        return None if self.proc is None else self.proc.poll()

    def send_signal(self, sig: int = signal.SIGTERM) -> None:
        """Signal the server (SIGTERM, SIGINT: the clean zero-torque stop); ``stop`` then only waits."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(sig)
            self._signalled = True

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 20.0) -> int | None:
        """Send ``sig`` (unless already signalled), wait, kill if it hangs."""
        proc = self.proc
        if proc is None:
            return None
        if proc.poll() is None:
            if not self._signalled:
                proc.send_signal(sig)
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)
        if proc.stdout is not None:
            self.stdout += proc.stdout.read()
            proc.stdout.close()
        return proc.returncode

    def __enter__(self) -> ServerProcess:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
