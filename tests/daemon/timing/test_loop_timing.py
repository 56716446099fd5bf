"""Loop timing: histogram maths, clock semantics (absolute deadlines, skip-not-burst), cyclictest
parsing and real-time setup. Behaviour only: timing *figures* belong to ``python -m bench``; the
real-clock checks here use loose bounds that a noisy 2-core VM passes."""

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from daemon.timing import rt
from daemon.timing.clock import LockstepClock, RealTimeClock
from daemon.timing.histogram import US, LatencyHistogram
from daemon.timing.latency_check import parse_cyclictest_histogram, run_latency_test

# Captured verbatim from `cyclictest -t1 -i 1000 -m -p 80 -q -h 50 -D 2 --default-system`
# (rt-tests 2.4, this VM): 50 one-us bins, 133 samples beyond 50 us in the overflow count.
CYCLICTEST_SAMPLE = """\
# Histogram
000000 000000
000001 000000
000002 000000
000003 000000
000004 000000
000005 000000
000006 000000
000007 000000
000008 000000
000009 000000
000010 000001
000011 000000
000012 000000
000013 000000
000014 000000
000015 000000
000016 000000
000017 000000
000018 000000
000019 000000
000020 000000
000021 000001
000022 000001
000023 000002
000024 000001
000025 000002
000026 000005
000027 000004
000028 000015
000029 000032
000030 000051
000031 000049
000032 000033
000033 000045
000034 000072
000035 000158
000036 000270
000037 000248
000038 000279
000039 000176
000040 000122
000041 000088
000042 000065
000043 000038
000044 000030
000045 000028
000046 000022
000047 000009
000048 000008
000049 000011
# Total: 000001866
# Min Latencies: 00010
# Avg Latencies: 00043
# Max Latencies: 01585
# Histogram Overflows: 00133
# Histogram Overflow at cycle number:
# Thread 0: 00032 00061 00079 00092 00101 00108 00109 00110 00111 00112 00113 00131 00207 00259 00260 00282 00283 00284 00345 00347 00381 00382 00387 00401 00441 00531 00535 00541 00547 00577 00581 00601 00608 00621 00676 00699 00757 00758 00821 00834 00850 00858 00895 00921 00961 00984 01087 01121 01171 01204 # 00083 others

"""  # noqa: E501 - cyclictest's own output, verbatim


pytestmark = pytest.mark.timeout(60)


class FakeTime:
    """Monotonic ns clock whose sleep() advances it exactly (plus an optional oversleep); each read
    advances it by ``read_ns`` so that a busy-wait spin terminates."""

    def __init__(self, oversleep_ns=0, read_ns=0):
        self.t = 1_000_000_000
        self.oversleep_ns = oversleep_ns
        self.read_ns = read_ns

    def time_ns(self):
        self.t += self.read_ns
        return self.t

    def sleep(self, s):
        self.t += int(round(s * 1e9)) + self.oversleep_ns


# -- histogram -----------------------------------------------------------------------------------
@pytest.mark.parametrize("p", [0, 1, 50, 90, 99, 99.9, 100])
def test_percentiles_match_numpy_inverted_cdf_on_bin_edges(p):
    rng = np.random.default_rng(7)
    # n * p / 100 never an integer here: numpy's float rank (0.999 * 20000 = 19979.999...) would
    # otherwise pick the next sample where the histogram's exact integer rank does not.
    data_ns = (np.round(rng.lognormal(np.log(80), 0.8, 12_345)) * US).astype(np.int64)
    h = LatencyHistogram()
    for v in data_ns:
        h.record_ns(int(v))
    assert h.count == len(data_ns) and h.max_ns == data_ns.max()
    assert h.percentile(p) == np.percentile(data_ns, p, method="inverted_cdf")


def test_percentiles_off_bin_edges_are_at_most_one_bin_low_and_overflow_reports_max():
    rng = np.random.default_rng(3)
    data_ns = rng.integers(0, 3_000_000, 5_000)
    h = LatencyHistogram()
    for v in data_ns:
        h.record_ns(int(v))
    for p in (50, 99, 99.9):
        exact = np.percentile(data_ns, p, method="inverted_cdf")
        assert exact - US < h.percentile(p) <= exact
    h.record_ns(-5)  # a clock that woke early lands in bin 0 and is counted
    assert h.negatives == 1
    over = LatencyHistogram(range_ns=1000 * US)
    for v in (10 * US, 20 * US, 5_000 * US, 7_000 * US):
        over.record_ns(v)
    assert over.overflow == 2 and over.percentile(99) == 7_000 * US and over.percentile(50) == 20 * US


def test_merge_equals_recording_everything_and_reset_empties():
    a, b, whole = LatencyHistogram(), LatencyHistogram(), LatencyHistogram()
    for i, v in enumerate(range(0, 3_000_000, 777)):
        (a if i % 3 else b).record_ns(v)
        whole.record_ns(v)
    a.merge(b)
    assert a.snapshot(include_bins=True) == whole.snapshot(include_bins=True)
    json.dumps(a.snapshot(include_bins=True))
    a.reset()
    assert a.count == 0 and a.percentile(99) == 0 and a.max_ns == 0 and a.overflow == 0
    with pytest.raises(ValueError):
        a.merge(LatencyHistogram(bin_ns=10 * US))


def test_count_above_period_is_whole_microseconds_above():
    h = LatencyHistogram()
    for v_us in (999, 1000, 1000.9, 1001, 1500, 30_000):
        h.record_ns(int(v_us * US))
    assert h.count_above_ns(1000 * US) == 3  # 1001, 1500 and the overflow; 1000.9 us is 1000 whole us


# -- clocks --------------------------------------------------------------------------------------
def test_lockstep_clock_advances_exactly_one_period_per_tick():
    c = LockstepClock(0.001)
    assert c.now_s() == 0.0 and c.tick_index == 0
    ts = [c.wait_next() for _ in range(10_000)]
    c.end_compute()
    assert ts[0] == 0.001 and ts[-1] == 10.0 and c.now_s() == 10.0  # k * period, no summed drift
    assert c.tick_index == c.ticks == 10_000
    assert c.overruns == 0 and c.skipped_deadlines == 0 and c.compute_time.count == 1


def test_realtime_clock_on_fake_time_keeps_absolute_deadlines_and_skips_missed_ones():
    ft = FakeTime(oversleep_ns=30_000)  # every sleep wakes 30 us late: must not accumulate
    c = RealTimeClock(0.001, time_ns=ft.time_ns, sleep=ft.sleep)
    c.start()
    t0 = ft.t
    for k in range(1, 101):
        c.wait_next()
        c.end_compute()
        assert ft.t == t0 + k * 1_000_000 + 30_000
    assert c.overruns == 0 and c.wake_latency.percentile(100) == 30 * US
    # A 5.2 ms stall in tick 100: deadlines 101..105 are past, 106 is ahead.
    ft.t += 5_200_000
    c.end_compute()
    c.wait_next()
    assert (c.overruns, c.skipped_deadlines, c.tick_index, c.ticks) == (1, 5, 106, 101)
    assert ft.t == t0 + 106 * 1_000_000 + 30_000
    c.wait_next()
    assert c.tick_index == 107 and c.skipped_deadlines == 5


def test_busy_wait_tail_wakes_on_the_deadline_on_fake_time():
    ft = FakeTime(oversleep_ns=60_000, read_ns=100)  # sleep wakes 60 us late, inside a 100 us tail
    c = RealTimeClock(0.001, busy_wait_s=100e-6, time_ns=ft.time_ns, sleep=ft.sleep)
    c.start()
    for _ in range(5):
        c.wait_next()
    assert 0 <= c.wake_latency.max_ns < 1 * US and c.overruns == 0  # spun onto the deadline


def test_realtime_clock_mean_period_and_skip_after_stall_on_the_real_clock():
    period_s = 0.001
    c = RealTimeClock(period_s)
    wakes, ks = [], []
    c.start()
    for _ in range(200):
        wakes.append(c.wait_next())
        ks.append(c.tick_index)
        c.end_compute()
    # Absolute deadlines: every wake is at or after deadline k (never early), and typically close to
    # it (median, robust to the multi-ms stalls of a loaded VM). Timing figures belong in bench.
    lateness = sorted(w - k * period_s for w, k in zip(wakes, ks, strict=True))
    assert lateness[0] >= -1e-6
    assert lateness[len(lateness) // 2] < period_s
    # Stall inside a tick until 5.2 ms past its deadline: deadlines k+1..k+5 are lost.
    stall_end_ns = c._t0_ns + c.tick_index * c.period_ns + 5_200_000
    while time.monotonic_ns() < stall_end_ns:
        pass
    c.end_compute()
    k, skipped = c.tick_index, c.skipped_deadlines
    first = c.wait_next()
    lost = c.skipped_deadlines - skipped
    assert lost >= 5  # 5 exactly unless the VM stalled us again right then (exact case: fake clock test)
    assert c.tick_index - k == lost + 1  # the deadline index jumped over them: no replay
    # No burst: the first wake after the stall waited for a future deadline (>= 0.8 ms here).
    assert first - (stall_end_ns - c._t0_ns) * 1e-9 >= period_s / 2
    for _ in range(3):  # afterwards one deadline per tick, plus whatever the VM made us skip
        before_k, before_skipped = c.tick_index, c.skipped_deadlines
        c.wait_next()
        assert c.tick_index - before_k == 1 + c.skipped_deadlines - before_skipped
    assert c.wake_latency.negatives == 0  # never woke before a deadline


def test_run_latency_test_returns_json_serialisable_figures():
    r = run_latency_test(0.05, compute=lambda t: None)
    json.dumps(r)
    assert r["ticks"] >= 10 and r["wake_latency_us"]["count"] == r["ticks"]
    assert set(r["wake_latency_us"]) >= {"p50_us", "p99_us", "p99_9_us", "max_us"}


# -- cyclictest ----------------------------------------------------------------------------------
def test_cyclictest_histogram_parsing_on_captured_output():
    h = parse_cyclictest_histogram(CYCLICTEST_SAMPLE)
    assert h.count == 1866 + 133 and h.overflow == 133
    assert h.min_ns == 10 * US and h.max_ns == 1585 * US
    assert h.percentile(50) == 38 * US
    assert h.percentile(99) == 1585 * US  # in the overflow bin: the reported max
    assert h.count_above_ns(40 * US) == 432  # bins 41..49 (299) + overflow (133)
    with pytest.raises(ValueError):
        parse_cyclictest_histogram("no histogram here\n")


# -- real-time setup -----------------------------------------------------------------------------
def test_rt_setup_never_raises_and_reports_every_item():
    # In a child: SCHED_FIFO and mlockall must not stick to the pytest process.
    code = ("import json; from daemon.timing.rt import setup_realtime;"
            "print(json.dumps(setup_realtime(cpus={0}).as_dict()))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    items = json.loads(out.stdout)["items"]
    assert [i["name"] for i in items] == ["sched_fifo", "affinity", "isolation", "mlockall", "timer_slack", "gc"]
    assert all(i["detail"] for i in items)


_PLACEMENT_CHILD = """
import json, os, threading, time
from daemon.timing.rt import setup_realtime
cpus = sorted(os.sched_getaffinity(0))
loop_cpu, rest = cpus[-1], set(cpus[:-1])
started, stop = threading.Event(), threading.Event()
later = {}
def helper():  # alive before the loop's set-up; it starts a thread after it
    started.set()
    stop.wait(10)
    t = threading.Thread(target=lambda: later.update(cpus=sorted(os.sched_getaffinity(0))))
    t.start(); t.join()
h = threading.Thread(target=helper); h.start(); started.wait(10)
out = {}
def loop():
    r = setup_realtime(0, {loop_cpu}, lock_memory=False, gc_freeze=False, timer_slack=False)
    out.update(items={i.name: (i.granted, i.detail) for i in r.items}, loop=sorted(os.sched_getaffinity(0)))
t = threading.Thread(target=loop); t.start(); t.join()
out["helper"] = sorted(os.sched_getaffinity(h.native_id))
out["main"] = sorted(os.sched_getaffinity(0))
stop.set(); h.join()
out.update(later=later["cpus"], loop_cpu=loop_cpu, rest=sorted(rest))
print(json.dumps(out))
"""


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="placement needs two CPUs")
def test_the_loop_is_pinned_and_every_other_thread_kept_off_its_cpu():
    out = json.loads(subprocess.run([sys.executable, "-c", _PLACEMENT_CHILD], capture_output=True, text=True,
                                    timeout=60, check=True).stdout)
    assert out["items"]["affinity"][0] and out["loop"] == [out["loop_cpu"]]
    assert out["items"]["isolation"][0], out["items"]["isolation"]
    # the main thread, a helper alive before, and a thread that helper starts afterwards
    assert out["main"] == out["helper"] == out["later"] == out["rest"]


def test_isolation_with_no_cpu_left_says_so(monkeypatch):
    monkeypatch.setattr(rt.os, "sched_setaffinity", lambda pid, cpus: None)
    monkeypatch.setattr(rt.os, "sched_getaffinity", lambda pid: {0})
    report = rt.setup_realtime(0, {0}, lock_memory=False, gc_freeze=False, timer_slack=False)
    by = {i.name: i for i in report.items}
    assert by["affinity"].granted and not by["isolation"].granted and by["isolation"].requested
    assert "no CPU left for the other threads" in by["isolation"].detail
    assert rt.helper_cpu_set({1}, None, {0, 1, 2}) == {0, 2} and rt.helper_cpu_set({1}, [1, 3]) == {3}


def test_rt_refusals_are_reported_with_errno_text(monkeypatch):
    def refuse(*a):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(rt.os, "sched_setscheduler", refuse)
    monkeypatch.setattr(rt.os, "sched_setaffinity", refuse)
    monkeypatch.setattr(rt, "_libc", lambda: (_ for _ in ()).throw(OSError("no libc")))
    report = rt.setup_realtime(cpus={0}, gc_freeze=False)
    by = {i.name: i for i in report.items}
    assert not by["sched_fifo"].granted and "errno 1" in by["sched_fifo"].detail
    assert not by["affinity"].granted and "Operation not permitted" in by["affinity"].detail
    assert not by["mlockall"].granted and not by["timer_slack"].granted
    assert not by["gc"].requested
    assert "REFUSED" in report.format()


def test_histogram_since_gives_the_interval_only():
    from daemon.timing.histogram import LatencyHistogram

    h = LatencyHistogram()
    for v in (10_000, 20_000, 150_000_000):  # 10 us, 20 us, and one beyond the 20 ms range
        h.record_ns(v)
    mark = h.bins_copy()
    for v in (3_000, 4_000, 5_000):
        h.record_ns(v)
    interval = h.since(mark)
    assert interval.count == 3 and interval.max_ns == 5_000 and interval.percentile(50) == 4_000
    whole = h.since(None)
    assert whole.count == 6 and whole.max_ns == h.range_ns  # overflow: "at least the range"
