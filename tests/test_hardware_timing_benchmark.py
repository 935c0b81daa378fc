"""benchmarks.hardware_timing reads cyclictest's histogram right (no timing here)."""

from benchmarks.hardware_timing import DEADLINE_US, cyclictest_summary


class FakeProc:
    def __init__(self, text: str, returncode: int = 0) -> None:
        self.text, self.returncode = text, returncode

    def communicate(self):
        return self.text, None


def histogram(counts: dict[int, int], overflows: int = 0, peak: int = 0) -> str:
    lines = ["# /dev/cpu_dma_latency set to 0us", "# Histogram"]
    lines += [f"{us:06d} {counts.get(us, 0):06d}" for us in range(2000)]
    lines += [
        f"# Total: {sum(counts.values()):09d}",
        f"# Max Latencies: {peak:05d}",
        f"# Histogram Overflows: {overflows:05d}",
    ]
    return "\n".join(lines) + "\n"


def test_p99_and_the_share_later_than_the_deadline():
    counts = {20: 980, 50: 10, DEADLINE_US: 5, DEADLINE_US + 1: 3}
    summary = cyclictest_summary(FakeProc(histogram(counts, overflows=2, peak=4471)))
    assert summary["wakeups"] == 1000
    assert summary["p99"] == 50  # 990 of 1000 at or below 50 us
    assert (
        summary["late_percent"] == 100.0 * (3 + 2) / 1000
    )  # strictly later than the deadline, overflows included
    assert summary["max"] == 4471


def test_a_failed_cyclictest_is_reported_not_parsed():
    assert "error" in cyclictest_summary(FakeProc("cyclictest: unable to set priority\n", 1))
    assert cyclictest_summary(None) is None


def test_the_null_loop_runs_its_three_processes_and_prints_its_misses(capsys):
    """benchmarks.loop_floor (the rehearsal's shape without its work) runs a few periods at
    normal priority and prints one row; no timing is asserted."""
    import re

    from benchmarks.loop_floor import main

    assert main(["--duration", "0.2", "--client-us", "10", "--motors-us", "10"]) == 0
    out = capsys.readouterr().out
    assert "null loop (client + server + motors), 200 periods" in out
    row = re.search(r"^\| ([\d.]+) \| (\d+) \| (\d+) \| ([\d.]+|nan) \|", out, re.M)
    assert row is not None and 0.0 <= float(row.group(1)) <= 100.0
