"""Wake-latency test of the real-time clock with no hardware, judged beside cyclictest.

Absolute figures on these (virtual, noisy) machines mean little, so the loop is measured as a
ratio against Debian's ``cyclictest`` (package rt-tests) run on the same machine, in alternating
slices so that both see the same background load (docs/architecture.md, "Measuring the loop").

Definitions, identical for both tools:
  * wake latency = actual wake time - deadline, binned at 1 us (cyclictest reports whole us);
    percentiles use ``LatencyHistogram.percentile`` for both (inverted CDF on bin lower edges).
  * an *overrun* is a sample whose wake latency in whole us exceeds the period in us: the tick
    woke at or after the next deadline. cyclictest does not count overruns, this is read off its
    histogram; for our loop the same count is read off ours. (``clock_overruns`` and
    ``skipped_deadlines`` are the clock's own counts: they also include late *compute*.)

cyclictest runs with one thread, the same interval, ``-m`` (mlockall), ``-p`` (SCHED_FIFO) when
allowed, and ``--default-system`` so that it does not lower /dev/cpu_dma_latency for itself only
(our slices would not get that help, and the ratio would be skewed). With ``cpu`` it is pinned
there (``-a``): where our loop thread is pinned (``loop.cpus``), so both wake on the same CPU.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import time
from collections.abc import Callable

from daemon.timing.clock import RealTimeClock
from daemon.timing.histogram import US, LatencyHistogram

CYCLICTEST_HIST_US = 20_000  # same range as our histogram
OVERRUN_DEFINITION = "samples whose wake latency in whole us exceeds the period in us"
_FIGURES = ("p50_us", "p99_us", "p99_9_us", "max_us")


def spin_compute(duration_s: float) -> Callable[[float], None]:
    """A stand-in for controller work: spin for ``duration_s`` each tick (holds the GIL like it)."""
    duration_ns = int(duration_s * 1e9)

    def compute(_t_s: float) -> None:
        end = time.monotonic_ns() + duration_ns
        while time.monotonic_ns() < end:
            pass

    return compute


# -- our loop ------------------------------------------------------------------------------------
def _run_clock(seconds: float, period_s: float, busy_wait_s: float, compute) -> RealTimeClock:
    clock = RealTimeClock(period_s, busy_wait_s)
    last = max(1, int(round(seconds / period_s)))  # deadline index: a fixed duration, skips or not
    wait, end = clock.wait_next, clock.end_compute
    clock.start()
    if compute is None:
        while clock.tick_index < last:
            wait()
            end()
    else:
        while clock.tick_index < last:
            compute(wait())
            end()
    return clock


def _loop_result(wake: LatencyHistogram, compute: LatencyHistogram, period_s: float, busy_wait_s: float,
                 seconds: float, clock_overruns: int, skipped: int) -> dict:
    return {
        "tool": "hydrotrack",
        "seconds": seconds,
        "period_us": period_s * 1e6,
        "busy_wait_us": busy_wait_s * 1e6,
        "ticks": wake.count,
        "wake_latency_us": wake.snapshot(),
        "compute_time_us": compute.snapshot(),
        "overruns": wake.count_above_ns(int(round(period_s * 1e9))),
        "overrun_definition": OVERRUN_DEFINITION,
        "clock_overruns": clock_overruns,
        "skipped_deadlines": skipped,
    }


def run_latency_test(seconds: float, period_s: float = 0.001, busy_wait_s: float = 0.0,
                     compute: Callable[[float], None] | None = None) -> dict:
    """Run the real-time clock loop for ``seconds``; figures in us (JSON-serialisable)."""
    c = _run_clock(seconds, period_s, busy_wait_s, compute)
    return _loop_result(c.wake_latency, c.compute_time, period_s, busy_wait_s, seconds, c.overruns,
                        c.skipped_deadlines)


# -- cyclictest ----------------------------------------------------------------------------------
def cyclictest_available() -> bool:
    return shutil.which("cyclictest") is not None


def parse_cyclictest_histogram(text: str) -> LatencyHistogram:
    """cyclictest ``-q -h N`` stdout (one thread) -> histogram with its count, min, mean and max.

    Lines ``000123 000045`` are (latency us, count); ``# Total`` counts in-range samples only and
    ``# Histogram Overflows`` the rest, which go in our overflow bin (their values are unknown
    beyond ``# Max Latencies``).
    """
    hist = LatencyHistogram(range_ns=CYCLICTEST_HIST_US * US)
    meta = {}
    for line in text.splitlines():
        line = line.strip()
        if line.startswith("#"):
            key, _, value = line[1:].partition(":")
            fields = value.split()
            if fields and fields[0].isdigit():
                meta[key.strip()] = int(fields[0])
            continue
        fields = line.split()
        if len(fields) >= 2 and fields[0].isdigit() and fields[1].isdigit():
            n = int(fields[1])
            if n:
                hist.record_ns(int(fields[0]) * US, n)
    if "Max Latencies" not in meta:
        raise ValueError("not cyclictest histogram output (no '# Max Latencies' line)")
    overflows = meta.get("Histogram Overflows", 0)
    if overflows:
        hist.record_ns(hist.range_ns, overflows)
    if hist.count:
        hist.min_ns = meta.get("Min Latencies", hist.min_ns // US) * US
        hist.max_ns = meta["Max Latencies"] * US
        if "Avg Latencies" in meta:
            hist.sum_ns = meta["Avg Latencies"] * US * hist.count
    return hist


def _cyclictest_hist(seconds: float, period_us: int, priority: int | None,
                     cpu: int | None = None) -> tuple[LatencyHistogram, dict] | None:
    if not cyclictest_available():
        return None
    loops = max(1, int(round(seconds * 1e6 / period_us)))
    base = ["cyclictest", "-t1", f"-i{period_us}", f"-l{loops}", "-m", "-q", f"-h{CYCLICTEST_HIST_US}",
            "--default-system"] + ([f"-a{cpu}"] if cpu is not None else [])
    tries = ([base + [f"-p{priority}"]] if priority else []) + [base]
    notes: list[str] = []
    for cmd in tries:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds * 3 + 30)
        if proc.returncode == 0:
            return parse_cyclictest_histogram(proc.stdout), {"command": " ".join(cmd), "notes": notes}
        notes.append(f"{' '.join(cmd)}: rc {proc.returncode}: {proc.stderr.strip()[-200:]}")
    raise RuntimeError("cyclictest failed: " + " | ".join(notes))


def _cyclictest_result(hist: LatencyHistogram, period_us: int, seconds: float, info: dict) -> dict:
    return {
        "tool": "cyclictest",
        "seconds": seconds,
        "period_us": period_us,
        "ticks": hist.count,
        "wake_latency_us": hist.snapshot(),
        "overruns": hist.count_above_ns(period_us * US),
        "overrun_definition": OVERRUN_DEFINITION,
        **info,
    }


def run_cyclictest(seconds: float, period_us: int = 1000, priority: int | None = 80) -> dict | None:
    """Run cyclictest for ``seconds``; None when it is not installed (apt-get install rt-tests)."""
    got = _cyclictest_hist(seconds, period_us, priority)
    if got is None:
        return None
    return _cyclictest_result(got[0], period_us, seconds, got[1])


# -- comparison ----------------------------------------------------------------------------------
def _ratio(ours: float, theirs: float) -> float | None:
    return round(ours / theirs, 3) if theirs else None


def compare_with_cyclictest(seconds: float, period_s: float = 0.001, rounds: int = 4, busy_wait_s: float = 0.0,
                            compute=None, priority: int | None = 80, run_slice=None, cpu: int | None = None) -> dict:
    """Alternate our loop and cyclictest in ``rounds`` x 2 slices of seconds / (2 rounds) each, who
    goes first alternating, so the total wall time is ``seconds`` and each tool gets half of it.

    ``run_slice(slice_s)`` replaces our bare clock loop (e.g. the whole daemon loop through a HAL);
    it returns anything with a clock's ``wake_latency``, ``compute_time``, ``overruns`` and
    ``skipped_deadlines``. ``cpu``: cyclictest's CPU (``-a``), the one our loop thread is pinned to."""
    slice_s = seconds / (2 * rounds)
    period_us = int(round(period_s * 1e6))
    wake, comp = LatencyHistogram(), LatencyHistogram()
    cyc = LatencyHistogram(range_ns=CYCLICTEST_HIST_US * US)
    clock_overruns = skipped = 0
    info: dict | None = None
    have_cyclictest = cyclictest_available()
    for r in range(rounds):
        for who in (("ours", "cyc") if r % 2 == 0 else ("cyc", "ours")):
            if who == "ours":
                c = run_slice(slice_s) if run_slice else _run_clock(slice_s, period_s, busy_wait_s, compute)
                wake.merge(c.wake_latency)
                comp.merge(c.compute_time)
                clock_overruns += c.overruns
                skipped += c.skipped_deadlines
            elif have_cyclictest:
                got = _cyclictest_hist(slice_s, period_us, priority, cpu)
                if got is None:
                    raise RuntimeError("cyclictest is no longer installed")
                h, info = got
                cyc.merge(h)
    ours = _loop_result(wake, comp, period_s, busy_wait_s, seconds / 2, clock_overruns, skipped)
    result = {"kind": "comparison", "seconds": seconds, "rounds": rounds, "slice_s": slice_s,
              "period_us": period_us, "overrun_definition": OVERRUN_DEFINITION, "ours": ours,
              "cyclictest": None, "ratios": None}
    if not have_cyclictest:
        result["note"] = "cyclictest not installed (Debian package rt-tests): no comparison"
        return result
    theirs = _cyclictest_result(cyc, period_us, seconds / 2, info or {})
    result["cyclictest"] = theirs
    ow, tw = ours["wake_latency_us"], theirs["wake_latency_us"]
    ratios: dict[str, float | str | None] = {k.removesuffix("_us"): _ratio(ow[k], tw[k]) for k in _FIGURES}
    o_n, t_n = ours["overruns"], theirs["overruns"]
    # Rates, not counts: the two sample counts differ (our skipped deadlines are not samples).
    rate_o, rate_t = o_n / max(1, ours["ticks"]), t_n / max(1, theirs["ticks"])
    ratios["overruns"] = round(rate_o / rate_t, 3) if t_n else None
    ratios["overruns_note"] = (f"ours {o_n} in {ours['ticks']}, cyclictest {t_n} in {theirs['ticks']}"
                               + ("" if t_n else " (ratio undefined: cyclictest had none)"))
    result["ratios"] = ratios
    return result


# -- reporting -----------------------------------------------------------------------------------
def _line(name: str, r: dict) -> str:
    w = r["wake_latency_us"]
    return (f"  {name:<11} p50 {w['p50_us']:8.0f}  p99 {w['p99_us']:8.0f}  p99.9 {w['p99_9_us']:8.0f}  "
            f"max {w['max_us']:8.0f} us   overruns {r['overruns']} / {r['ticks']}")


def format_report(result: dict) -> str:
    """Human-readable summary of a ``run_latency_test`` or ``compare_with_cyclictest`` result."""
    out = []
    comparison = result.get("kind") == "comparison"
    ours = result["ours"] if comparison else result
    rounds = f" in {result['rounds']} alternating rounds" if comparison else ""
    out.append(f"latency test: period {ours['period_us']:.0f} us, busy-wait tail {ours['busy_wait_us']:.0f} us, "
               f"{ours['seconds']:.1f} s per tool{rounds}")
    out.append("wake latency (us):")
    out.append(_line("hydrotrack", ours))
    if comparison and result["cyclictest"]:
        out.append(_line("cyclictest", result["cyclictest"]))
        q = result["ratios"]
        fmt = lambda v: "n/a" if v is None else f"{v:.2f}"  # noqa: E731
        out.append(f"  ours/cyclictest: p50 {fmt(q['p50'])}  p99 {fmt(q['p99'])}  p99.9 {fmt(q['p99_9'])}  "
                   f"max {fmt(q['max'])}  overrun rate {fmt(q['overruns'])} ({q['overruns_note']})")
    elif comparison:
        out.append(f"  {result.get('note', 'no cyclictest')}")
    c = ours["compute_time_us"]
    out.append(f"compute time (us): p50 {c['p50_us']:.0f}  p99 {c['p99_us']:.0f}  p99.9 {c['p99_9_us']:.0f}  "
               f"max {c['max_us']:.0f}")
    out.append(f"clock: {ours['clock_overruns']} overruns, {ours['skipped_deadlines']} skipped deadlines")
    out.append(f"overrun = {OVERRUN_DEFINITION}")
    if "rt" in result:
        out.append("real-time setup:")
        def granted(i: dict) -> str:
            return "granted" if i["granted"] else ("REFUSED" if i["requested"] else "not asked")

        out.extend(f"  {i['name']:<12} {granted(i):<9} {i['detail']}" for i in result["rt"]["items"])
    return "\n".join(out)


def cli_main(seconds: float, compare_cyclictest: bool, as_json: bool, busy_wait_s: float = 0.0) -> int:
    """``hydrotrack latency-test``: real-time setup, run, print (text or JSON). 0 on success."""
    from daemon.timing.rt import setup_realtime

    rt = setup_realtime()
    if compare_cyclictest:
        result = compare_with_cyclictest(seconds, 0.001, busy_wait_s=busy_wait_s)
    else:
        result = run_latency_test(seconds, 0.001, busy_wait_s)
    result["rt"] = rt.as_dict()
    print(json.dumps(result, indent=2) if as_json else format_report(result))
    return 0
