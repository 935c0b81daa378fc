"""benchmarks.coupling: its table, its refusals and (slow) a short real-time run."""

import os

import pytest

from agents.finetune.report import rate_ratio_interval
from benchmarks import coupling


def test_the_table_gives_each_load_its_ratio_to_idle_with_the_exact_interval():
    counts = {
        "idle": {"slices": 4, "periods": 20000, "misses": 4, "steal": 3},
        "spin": {"slices": 4, "periods": 20000, "misses": 12, "steal": 150},
        "torch": {"slices": 3, "periods": 15000, "misses": 0, "steal": 0},
    }
    table = coupling.format_table(counts).splitlines()
    assert table[2].startswith("| idle | 4 | 20000 | 4 | 0.0200 | 1 | 0.03 |")
    r, lo, hi = rate_ratio_interval(12, 20000, 4, 20000)
    assert table[3] == f"| spin | 4 | 20000 | 12 | 0.0600 | {r:.2f} [{lo:.2f}, {hi:.2f}] | 1.50 |"
    assert r == pytest.approx(3.0) and lo < 1.5 < 3.0 < hi
    assert table[4].startswith("| torch | 3 | 15000 | 0 | 0.0000 | 0.00 [0.00, ")


@pytest.mark.parametrize("argv, message", [
    (["--load", "spin,gpu"], "unknown load 'gpu'"),
    (["--load", "spin@0"], "the duty must be in (0, 1]"),
    (["--load", "spin,spin"], "names a load twice"),
    (["--minutes", "0"], "--minutes must be > 0"),
    (["--slice", "0.0005"], "--slice must be a whole number of ms"),
    (["--loop-cpu", "0", "--load-cpu", "0"], "must differ"),
    (["--loop-cpu", "4096"], "is not one of this process's CPUs"),
])  # fmt: skip
def test_bad_arguments_are_refused_before_anything_runs(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        coupling.main(argv)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_a_load_that_dies_before_it_is_ready_is_named_with_its_error():
    with pytest.raises(
        RuntimeError, match=r"the 'torch' load did not start: ImportError: no torch here"
    ):
        coupling.start_load("torch", 0, code="raise ImportError('no torch here')")


@pytest.mark.slow
@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_a_short_run_books_every_period_to_one_condition_and_leaves_no_load_behind():
    cpus = sorted(os.sched_getaffinity(0))
    before = os.sched_getaffinity(0), os.sched_getscheduler(0)
    counts, stats, notes = coupling.run(
        0.05, 0.5, ["spin"], cpus[0], cpus[1], 60, 50, progress=False
    )
    assert set(counts) == {"idle", "spin"}, notes
    # 3 s in 0.5 s slices, alternating; sample 3000, the last, opens a seventh (idle) slice
    assert counts["idle"]["slices"] == 4 and counts["spin"]["slices"] == 3
    assert sum(c["periods"] for c in counts.values()) == 3001  # samples 0..3000, each booked once
    assert stats["periods"] == 3000 and 0 <= sum(c["misses"] for c in counts.values()) <= 3000
    assert stats["fault"] in (None, "none")
    assert (
        os.sched_getaffinity(0),
        os.sched_getscheduler(0),
    ) == before  # the test process is as it was
    assert (
        "sched_setaffinity" not in os.popen(f"ps -o args= --ppid {os.getpid()}").read()
    )  # the load was killed
