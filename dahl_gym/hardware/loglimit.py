"""Rate-limited log lines: a flood of datagrams must not become a flood of log lines.

    log = RateLimitedLog(print)           # burst 5 lines per topic, then 1 per s
    log.line("session", "session 1a2b3c4d with 127.0.0.1:40000")
    log.flush()                           # "... 19994 more 'session' lines in the last 3.0 s"

Lines anyone can provoke (a HELLO takes an idle unkeyed session, a refused ARM, a
suspicious sequence number) go through :meth:`RateLimitedLog.line` with a topic: per topic
``burst`` lines pass at once, then ``rate`` per second; the rest are counted, and the count
is written (one summary line per topic) before the next line of that topic that passes, and
by :meth:`flush` (the server calls it at the end of an episode and at shutdown).
"""

from __future__ import annotations

import time


class RateLimitedLog:
    """Per-topic token buckets in front of ``write`` (a callable taking one line)."""

    def __init__(self, write, burst: int = 5, rate: float = 1.0, clock=time.monotonic_ns) -> None:
        self.write = write
        self.burst, self.rate, self.clock = float(burst), float(rate), clock
        self._tokens: dict[str, float] = {}
        self._stamp: dict[str, int] = {}
        self._suppressed: dict[str, int] = {}
        self._since: dict[str, int] = {}  # when the first suppressed line of the topic came, ns

    def line(self, topic: str, message: str) -> bool:
        """Write ``message`` unless its topic is over its rate; True if it was written."""
        now = self.clock()
        tokens = min(
            self.burst,
            self._tokens.get(topic, self.burst)
            + (now - self._stamp.get(topic, now)) * 1e-9 * self.rate,
        )
        self._stamp[topic] = now
        if tokens < 1.0:
            self._tokens[topic] = tokens
            if not self._suppressed.get(topic):
                self._since[topic] = now
            self._suppressed[topic] = self._suppressed.get(topic, 0) + 1
            return False
        self._tokens[topic] = tokens - 1.0
        self._summarise(topic, now)
        self.write(message)
        return True

    def suppressed(self, topic: str) -> int:
        """Lines of ``topic`` not written (yet summarised)."""
        return self._suppressed.get(topic, 0)

    def _summarise(self, topic: str, now: int) -> None:
        count = self._suppressed.pop(topic, 0)
        if count:
            seconds = (now - self._since.pop(topic, now)) / 1e9
            self.write(
                f"... {count} more '{topic}' line(s) not shown (rate limit) in the last {seconds:.1f} s"
            )

    def flush(self) -> None:
        """Write the summary of every topic with suppressed lines."""
        now = self.clock()
        for topic in list(self._suppressed):
            self._summarise(topic, now)
