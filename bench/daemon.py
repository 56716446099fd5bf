"""The daemon's own loop, timed beside cyclictest, and the 10-minute soak run.

* ``loop-idle``: the real-time clock with the service's two-axis tick as its compute
  (``ControlLoop.tick`` on the ``emulator`` backend, fed by a hand-stepped emulator:
  ``bench/_tick_rig.py``), alternating with cyclictest; nothing else runs.
* ``loop-emulator``: the whole daemon loop (``ControlLoop`` through the ``emulator`` backend, two
  axes enabled and holding) with the plant emulator process running in real time beside it,
  alternating with cyclictest while that emulator keeps running (so both see its load). Placed as
  docs/realtime.md says, best effort: on a machine with two CPUs or more the loop thread is pinned
  to the last one (``loop.cpus``; the daemon's other threads are moved off it), the emulator to the
  others, and cyclictest runs on the loop's CPU (``-a``); ``--no-placement`` leaves every thread
  where the scheduler puts it (the figures before issue 13). Ends with the issue's goals. On the
  shared 2-CPU VM the emulator, pinned alone to CPU 0, was starved into ``sensor_stale`` in 3 of 6
  placed runs (docs/realtime.md, figures): a fault in a slice is printed, not hidden. The
  comparison and the goals take each slice's steady part, from a fifth of the slice (both axes
  enabled and holding) to its end; the whole slices, start-up ticks included (the first ticks after
  ``open()``, INIT, the enable), are printed beside them, and the garbage collections of the run.
  The busy-wait tail and the tick I/O path are the service's unless asked otherwise.
* ``soak`` (by name only, ``--seconds 600``): daemon and emulator as processes, a move every
  second, RSS at start and end, faults, lost samples.
"""

from __future__ import annotations

import sys
import time

from bench import BenchOptions, benchmark


def _report(result: dict, opts: BenchOptions, title: str) -> dict:
    from daemon.timing.latency_check import format_report

    if not opts.as_json:
        print(title, flush=True)
        print(format_report(result), flush=True)
    return result


@benchmark("loop-idle")
def loop_idle(opts: BenchOptions) -> dict:
    from bench._tick_rig import TickRig
    from daemon.timing.latency_check import compare_with_cyclictest
    from daemon.timing.rt import setup_realtime

    # The compute is the service's own tick (``ControlLoop.tick`` through the ``emulator`` backend's
    # receive and send, both axes enabled and holding, supervision and the telemetry row), fed one
    # SENSOR frame per wake-up by the rig's hand-stepped emulator: no copy of the tick's work here.
    with TickRig() as rig:
        rig.enable()
        rt = setup_realtime()
        result = compare_with_cyclictest(opts.seconds, rig.cfg.sample_period_s, busy_wait_s=opts.busy_wait(),
                                         compute=lambda _t_s: rig.step())
    result["rt"] = rt.as_dict()
    return _report(result, opts, "the service's two-axis tick (ControlLoop.tick) as the compute, machine idle")


def placement(cpus: set[int]) -> tuple[int, list[int]] | None:
    """(the loop's CPU, everyone else's) on a machine with CPUs to spare: the last CPU for the loop
    (CPU 0 takes most interrupts and housekeeping where nothing is isolated), the rest for the
    others. None with a single CPU."""
    if len(cpus) < 2:
        return None
    loop_cpu = max(cpus)
    return loop_cpu, sorted(cpus - {loop_cpu})


def goals(result: dict) -> dict:
    """Issue 13's goals for this run: wake p99 / cyclictest's <= 1.05, overrun rate no worse than
    cyclictest's, compute p99 <= 100 us (two axes, UDP backend)."""
    q = result.get("ratios") or {}
    ours = result["ours"]
    return {"wake_p99_ratio": q.get("p99"), "wake_p99_ratio_goal": 1.05,
            "overrun_rate_ours": ours["overruns"] / max(1, ours["ticks"]),
            "overrun_rate_cyclictest": (result["cyclictest"]["overruns"] / max(1, result["cyclictest"]["ticks"])
                                        if result.get("cyclictest") else None),
            "compute_p99_us": ours["compute_time_us"]["p99_us"], "compute_p99_goal_us": 100.0}


def _format_goals(g: dict) -> str:
    def fmt(v, spec):
        return "n/a" if v is None else format(v, spec)

    ok = lambda good: "met" if good else "NOT met"  # noqa: E731
    r, c = g["wake_p99_ratio"], g["overrun_rate_cyclictest"]
    return (f"goals: wake p99 / cyclictest p99 {fmt(r, '.2f')} (<= 1.05: {ok(r is not None and r <= 1.05)}); "
            f"overrun rate {fmt(g['overrun_rate_ours'], '.4f')} vs cyclictest {fmt(c, '.4f')} "
            f"({ok(c is not None and g['overrun_rate_ours'] <= c)}); compute p99 {g['compute_p99_us']:.0f} us "
            f"(<= 100: {ok(g['compute_p99_us'] <= 100.0)})")


@benchmark("loop-emulator")
def loop_emulator(opts: BenchOptions) -> dict:
    import os
    from types import SimpleNamespace

    from daemon.config import load_config
    from daemon.runtime.daemon import Daemon
    from daemon.runtime.supervisor import PERIOD_S as SUPERVISOR_PERIOD_S
    from daemon.timing.gcwatch import GcWatch
    from daemon.timing.histogram import LatencyHistogram
    from daemon.timing.latency_check import compare_with_cyclictest
    from daemon.timing.rt import setup_helper_threads
    from hal.backends.emulator import EmulatorBackend
    from plant_emulator.process import emulator_process

    if opts.tick_socket is not None:
        EmulatorBackend.use_tick_socket = opts.tick_socket  # this process's backends only
    busy_wait_s = opts.busy_wait()
    setup_helper_threads(1)  # as `hydrotrack run` does for its own helper threads
    place = placement(set(os.sched_getaffinity(0))) if opts.placement else None
    loop_cpu, others = place if place is not None else (None, None)
    rt_reports: list = []
    blocks = {"blocks": 0, "ticks": 0}
    # The whole slices' histograms (start-up included: the first ticks after open, INIT, the
    # enable), beside the steady part each slice hands to the comparison.
    whole = {"wake": LatencyHistogram(), "compute": LatencyHistogram(), "overruns": 0, "faulted_slices": 0}
    with emulator_process(["x", "y"], seed=1, lockstep=False, watchdog_ms=20.0, cpus=others) as emu:
        def run_slice(slice_s: float):
            sets = ["hal.backend=emulator", f"hal.options.port={emu.port}", f"loop.busy_wait_s={busy_wait_s}"]
            if loop_cpu is not None:
                sets.append(f"loop.cpus=[{loop_cpu}]")
            cfg = load_config(None, sets)
            d = Daemon(cfg)
            d.open()
            try:
                d.start_loop(until_s=slice_s)
                rt_reports.append(d.rt_report)
                t_end = time.monotonic() + slice_s + 5.0
                while d.loop.t_s < 0.05 and time.monotonic() < t_end:
                    time.sleep(0.005)
                d.command("enable")
                # The steady part, from a fifth of the slice (both axes enabled and holding) to its
                # end; blocks the process holds over its middle: the loop thread is the only one
                # that runs (this thread sleeps, the emulator is another process).
                while d.loop.t_s < 0.2 * slice_s and time.monotonic() < t_end:
                    time.sleep(0.005)
                clock = d.loop.clock
                w0, c0 = clock.wake_latency.bins_copy(), clock.compute_time.bins_copy()
                o0, s0 = clock.overruns, clock.skipped_deadlines
                b0, k0 = sys.getallocatedblocks(), d.loop.tick_count
                while d.loop.t_s < 0.8 * slice_s and time.monotonic() < t_end:
                    time.sleep(SUPERVISOR_PERIOD_S)  # the service's main thread wakes as often
                b1, k1 = sys.getallocatedblocks(), d.loop.tick_count
                blocks["blocks"] += b1 - b0
                blocks["ticks"] += k1 - k0
                d._thread.join(slice_s + 5.0)
                faults = d.active_faults()
                if faults:
                    whole["faulted_slices"] += 1
                    print(f"  (faults in this slice: {[f['code'] for f in faults]})", flush=True)
                whole["wake"].merge(clock.wake_latency)
                whole["compute"].merge(clock.compute_time)
                whole["overruns"] += clock.overruns
                return SimpleNamespace(wake_latency=clock.wake_latency.since(w0),
                                       compute_time=clock.compute_time.since(c0),
                                       overruns=clock.overruns - o0, skipped_deadlines=clock.skipped_deadlines - s0)
            finally:
                d.close()

        gc_watch = GcWatch().install()  # every collection in the process, whichever thread ran it
        try:
            result = compare_with_cyclictest(opts.seconds, 1e-3, busy_wait_s=busy_wait_s, run_slice=run_slice,
                                             cpu=loop_cpu)
        finally:
            gc_watch.remove()
        result["gc"] = gc_watch.take()
        result["emulator"] = {"rt": emu.info.get("rt")}
    result["allocated_blocks"] = dict(blocks, per_tick=blocks["blocks"] / max(1, blocks["ticks"]))
    w, c = whole["wake"], whole["compute"]
    result["whole_slices"] = {"ticks": c.count, "overruns_clock": whole["overruns"],
                              "faulted_slices": whole["faulted_slices"],
                              "wake_p99_us": w.percentile(99) / 1e3, "compute_p50_us": c.percentile(50) / 1e3,
                              "compute_p99_us": c.percentile(99) / 1e3, "compute_p99_9_us": c.percentile(99.9) / 1e3}
    if rt_reports and rt_reports[-1] is not None:
        result["rt"] = rt_reports[-1].as_dict()  # the loop thread's set-up in the last slice
    result["placement"] = ({"loop_cpu": loop_cpu, "emulator_and_other_threads_cpus": others}
                           if place is not None else None)
    result["goals"] = goals(result)
    where = (f"loop on CPU {loop_cpu}, emulator and the other threads on {others}, cyclictest on {loop_cpu}"
             if place is not None else "no placement")
    _report(result, opts, "the daemon loop (2 axes enabled, emulator backend), emulator process in real time "
                          f"beside; {where}")
    if not opts.as_json:
        a = result["allocated_blocks"]
        print(f"allocated blocks (sys.getallocatedblocks, the middle 60 % of each slice): {a['blocks']:+d} over "
              f"{a['ticks']} ticks, {a['per_tick']:.4f} per tick (goal 0)", flush=True)
        ws = result["whole_slices"]
        print(f"whole slices (start-up ticks included, {ws['ticks']} ticks, {ws['faulted_slices']} of 4 "
              "slices faulted): "
              f"wake p99 {ws['wake_p99_us']:.0f} us, compute p50 {ws['compute_p50_us']:.0f} p99 "
              f"{ws['compute_p99_us']:.0f} p99.9 {ws['compute_p99_9_us']:.0f} us", flush=True)
        g = result["gc"]
        print("garbage collections in the run (count, longest ms) by generation: "
              + ", ".join(f"{g[f'gc{i}_count']} / {g[f'gc{i}_max_ms']}" for i in range(3)), flush=True)
        print(_format_goals(result["goals"]) + " (the steady part: axes enabled, from a fifth of each slice)",
              flush=True)
    return result


def _rss_kib(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return -1


@benchmark("soak", default=False)
def soak(opts: BenchOptions) -> dict:
    import tempfile
    from pathlib import Path

    from daemon.config import default_config_path
    from daemon.runtime.process import daemon_process
    from plant_emulator.process import emulator_process

    seconds = opts.seconds
    targets = [{"x": 0.17, "y": 0.12}, {"x": 0.13, "y": 0.16}, {"x": 0.20, "y": 0.10}, {"x": 0.11, "y": 0.19}]
    with tempfile.TemporaryDirectory() as tmp, \
            emulator_process(["x", "y"], seed=7, lockstep=False, watchdog_ms=20.0) as emu:
        sets = ["--set", "hal.backend=emulator", "--set", f"hal.options.port={emu.port}",
                "--set", "loop.summary_interval_s=60"]
        with daemon_process(default_config_path(), Path(tmp) / "ctl.sock", extra=sets) as d:
            assert d.request("enable")["ok"]
            time.sleep(1.0)
            rss_start = _rss_kib(d.pid)
            from daemon.progress import TaskProgress

            bar = TaskProgress(f"soak {seconds:.0f} s", seconds, "s")  # a bar on a terminal only
            t0 = time.monotonic()
            sent = refused = 0
            k = 0
            while time.monotonic() - t0 < seconds:
                r = d.request("move", id=f"soak-{k}", positions_m=targets[k % len(targets)])
                sent += 1
                refused += not r["ok"]
                k += 1
                bar.update(min(seconds, time.monotonic() - t0), f"{sent} moves, {refused} refused")
                next_t = t0 + k * 1.0
                time.sleep(max(0.0, next_t - time.monotonic()))
                if k % 60 == 0 and not opts.as_json:
                    st = d.request("status")
                    print(f"  {k:4d} s: {st['state']}, RSS {_rss_kib(d.pid)} KiB, overruns {st['loop']['overruns']}",
                          flush=True)
            bar.done()
            time.sleep(1.0)
            st = d.request("status")
            rss_end = _rss_kib(d.pid)
            in_pos = len(d.events("in_position"))
            faults = d.events("fault")
        emu_status = None
    result = {
        "seconds": seconds, "moves_sent": sent, "moves_refused": refused, "in_position": in_pos,
        "faults": [f.get("code") for f in faults], "state_at_end": st["state"],
        "rss_start_kib": rss_start, "rss_end_kib": rss_end,
        "ticks": st["loop"]["ticks"], "overruns": st["loop"]["overruns"],
        "skipped_deadlines": st["loop"]["skipped_deadlines"], "hal_counters": st["hal"].get("counters"),
        "wake_latency_us": st["loop"]["wake_latency_us"], "compute_time_us": st["loop"]["compute_time_us"],
        "emulator": emu_status,
    }
    if not opts.as_json:
        w, c = result["wake_latency_us"], result["compute_time_us"]
        print(f"soak {seconds:.0f} s: {sent} moves, {in_pos} in position, {refused} refused, "
              f"faults {result['faults']}, end state {st['state']}\n  RSS {rss_start} -> {rss_end} KiB\n"
              f"  ticks {result['ticks']}, overruns {result['overruns']}, "
              f"skipped deadlines {result['skipped_deadlines']}, HAL {result['hal_counters']}\n"
              f"  wake p50 {w['p50_us']} p99 {w['p99_us']} p99.9 {w['p99_9_us']} max {w['max_us']} us; "
              f"compute p50 {c['p50_us']} p99 {c['p99_us']} max {c['max_us']} us", flush=True)
    return result
