"""Target put -> the first tick that uses it, while 10 000 bad targets a second are refused.

``python -m bench target-latency [--seconds S]``: the real-time emulator, ``hydrotrack run`` with
Zenoh on 127.0.0.1 (its network face in the companion process, the loop alone in the real-time
process: docs/architecture.md, "Processes"), a flooder process putting 10 000 bad targets/s on
the targets key for the whole run, and this process putting good targets at 50 Hz (small
alternating moves, so every target after the first replans a running move) as the vision
computer would, first 3 s without the flood (the reference), then with it. ``applied`` says how
many good puts made it through (under the flood the targets worker must turn over every message:
a good one dropped in Zenoh's ring is lost with the bad; docs/zenoh.md, "Ingress under a flood").

Latency = the ``accepted`` event's ``t_apply_mono_s`` (CLOCK_MONOTONIC of the tick that applied
the move) - the time of the put (same host, same clock). It includes
``loop.target_apply_margin_s`` (the move is planned that far ahead so that it starts on a tick
boundary); ``beyond the margin`` takes it out. Two hops from the same event: put -> planning
starts (Zenoh, the companion's worker and intake, the shared-memory mailbox, the face thread) and
planning -> the tick (planning, the hand-over, the tick that takes it); ``late`` counts the moves
whose plan reached the tick after its planned start.

The companion's CPU over the flood (``/proc``, its whole process: Zenoh's threads too) and the
targets worker's own (``thread_time``), per message it turned over. At the end: faults (must be
none) and the loop's own timing summary over the run.
"""

from __future__ import annotations

import os
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from bench import BenchOptions, benchmark
from bench.net import _finish, _peer


def _proc_cpu_s(pid: int | None) -> float:
    """utime + stime of a process (all its threads), from /proc; 0 if unknown."""
    if not pid:
        return 0.0
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _targets_worker(st: dict) -> dict:
    return st.get("net", {}).get("workers", {}).get("zenoh-targets-put", {})


def _pct(a: np.ndarray) -> str:
    return f"{np.percentile(a, 50) * 1e3:.2f}/{np.percentile(a, 99) * 1e3:.2f}"


@benchmark("target-latency")
def target_latency(opts: BenchOptions, rate_hz: float = 50.0, flood_hz: float = 10000.0, quiet_s: float = 3.0) -> dict:
    from daemon.config import default_config_path, load_config
    from daemon.demo.run import free_tcp_port
    from daemon.net.client import DaemonClient
    from daemon.runtime.process import daemon_process
    from plant_emulator.process import emulator_process

    cfg = load_config()
    margin_s = cfg.loop.target_apply_margin_s
    seconds = max(5.0, opts.seconds)
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    with tempfile.TemporaryDirectory() as tmp, \
            emulator_process(["x", "y"], seed=5, lockstep=False, watchdog_ms=20.0) as emu:
        sets = ["--set", "hal.backend=emulator", "--set", f"hal.options.port={emu.port}",
                "--set", f'zenoh.listen=["{ep}"]', "--set", f"loop.summary_interval_s={seconds + 2:g}",
                "--set", "targets.max_rate_hz=100"]
        with daemon_process(default_config_path(), Path(tmp) / "ctl.sock", extra=sets), \
                DaemonClient(cfg, connect=[ep]) as c:
            assert c.alive(10.0) and c.command("enable")["ok"]
            applied: dict[str, dict] = {}
            lock = threading.Lock()

            def on_event(ev: dict) -> None:
                if ev.get("kind") == "accepted" and ev.get("data", {}).get("t_apply_mono_s"):
                    with lock:
                        applied[str(ev["target_id"])] = ev["data"]

            sub = c.subscribe_events(on_event)
            pub = c.session.declare_publisher(c.keys.targets)
            put_t: dict[str, dict[str, float]] = {"quiet": {}, "flood": {}}

            def put_targets(phase: str, n: int) -> None:
                t0 = time.monotonic()
                for k in range(n):
                    time.sleep(max(0.0, t0 + k / rate_hz - time.monotonic()))
                    tid = f"{phase}-{k}"
                    put_t[phase][tid] = time.monotonic()
                    pub.put(f'{{"id": "{tid}", "x_m": {0.150 + 0.002 * (k % 2)}, "y_m": {0.150 - 0.002 * (k % 2)}}}')

            put_targets("quiet", int(quiet_s * rate_hz))  # the reference: the same puts without the flood
            flood_s = max(seconds - quiet_s, 3.0)
            flood = _peer("flood", "--connect", ep, "--machine", cfg.machine, "--seconds", f"{flood_s + 1:g}",
                          "--rate-hz", f"{flood_hz:g}")
            time.sleep(1.0)  # the flood is on before the first good target
            st0 = c.status()
            pid = st0.get("face", {}).get("pid")
            cpu0, w0, t_flood0 = _proc_cpu_s(pid), _targets_worker(st0), time.monotonic()
            put_targets("flood", int(flood_s * rate_hz))
            st1 = c.status()
            cpu1, w1, t_flood1 = _proc_cpu_s(pid), _targets_worker(st1), time.monotonic()
            flooded = _finish(flood, flood_s + 30)
            time.sleep(0.5)
            sub.undeclare()
            pub.undeclare()
            st = c.status()
    span_s = t_flood1 - t_flood0
    items = w1.get("items", 0) - w0.get("items", 0)
    worker_cpu_s = w1.get("cpu_s", 0.0) - w0.get("cpu_s", 0.0)
    out: dict = {"target_apply_margin_ms": margin_s * 1e3,
                 "flooder": {k: flooded[k] for k in ("sent", "rate_hz") if k in flooded},
                 "companion": {"cpu_pct": round(100 * (cpu1 - cpu0) / span_s, 1),
                               "targets_worker_cpu_pct": round(100 * worker_cpu_s / span_s, 1),
                               "targets_worker_msgs_per_s": round(items / span_s),
                               "us_per_msg": round(worker_cpu_s / items * 1e6, 1) if items else None,
                               "throttled_s": round(w1.get("throttled_s", 0.0) - w0.get("throttled_s", 0.0), 3),
                               "rejected": sum(st.get("net", {}).get("targets", {}).get("rejected", {}).values())},
                 "faults": st.get("faults"), "overruns": st.get("loop", {}).get("overruns"),
                 "ticks": st.get("loop", {}).get("ticks"),
                 "wake_p99_us": st.get("loop", {}).get("wake_latency_us", {}).get("p99_us")}
    for phase, puts in put_t.items():
        got = [(puts[t], applied[t]) for t in puts if t in applied]
        lat = np.array([d["t_apply_mono_s"] - p for p, d in got])
        out[phase] = {"sent": len(puts), "applied": int(lat.size)}
        if lat.size:
            to_plan = np.array([d["t_plan_mono_s"] - p for p, d in got])
            out[phase].update(p50_ms=float(np.percentile(lat, 50) * 1e3), p99_ms=float(np.percentile(lat, 99) * 1e3),
                              max_ms=float(lat.max() * 1e3),
                              beyond_margin_p99_ms=float((np.percentile(lat, 99) - margin_s) * 1e3),
                              put_to_plan_ms=_pct(to_plan), plan_to_tick_ms=_pct(lat - to_plan),
                              late=sum(1 for _, d in got if d.get("late_ms", 0.0) > 0.5))
    if not opts.as_json:
        for phase in ("quiet", "flood"):
            r = out[phase]
            figs = (f"p50 {r['p50_ms']:.2f} ms, p99 {r['p99_ms']:.2f} ms, max {r['max_ms']:.2f} ms, p99 beyond the "
                    f"margin {r['beyond_margin_p99_ms']:.2f} ms" if r["applied"] else "none applied")
            print(f"target put -> first tick, {phase}: {r['applied']}/{r['sent']} applied; {figs}", flush=True)
            if r["applied"]:
                print(f"  hops p50/p99: put -> planning starts {r['put_to_plan_ms']} ms, planning -> the tick "
                      f"{r['plan_to_tick_ms']} ms; {r['late']} reached the tick late", flush=True)
        co = out["companion"]
        print(f"companion under the flood: {co['cpu_pct']} % of a core (targets worker "
              f"{co['targets_worker_cpu_pct']} %: {co['targets_worker_msgs_per_s']} msg/s, {co['us_per_msg']} us each, "
              f"throttled {co['throttled_s']} s); flooder {out['flooder']}", flush=True)
        print(f"loop: {out['overruns']} overruns in {out['ticks']} ticks, wake p99 {out['wake_p99_us']} us; "
              f"margin {out['target_apply_margin_ms']:.1f} ms; faults {out['faults']}", flush=True)
    return out


@benchmark("intake-reject", default=False)
def intake_reject(opts: BenchOptions, n: int = 20000) -> dict:
    """``python -m bench intake-reject``: CPU per refused message, each kind of the flood's bad
    targets, in-process: ``TargetIntake.handle`` alone, then the whole ``ZenohService._on_target_put``
    on real Zenoh samples (the Zenoh API, the intake, the rate-limited rejection event)."""
    import zenoh

    from bench._net_peer import BAD_PAYLOADS
    from daemon.config import parse_config
    from daemon.demo.run import free_tcp_port
    from daemon.net.service import ZenohService
    from daemon.runtime.api import TargetResult
    from daemon.runtime.targets import TargetIntake

    cfg = parse_config({"zenoh": {"listen": [f"tcp/127.0.0.1:{free_tcp_port()}"], "multicast_scouting": False}})
    out: dict = {"intake_us": {}}
    intake = TargetIntake.from_config(cfg)
    accept = lambda _r: TargetResult(True)  # noqa: E731 - never reached: every payload is bad
    for p in BAD_PAYLOADS:
        msgs = [p % i for i in range(n)]
        t0 = time.thread_time()
        for m in msgs:
            intake.handle(len(m), lambda m=m: m, accept, 1)
        out["intake_us"][p[:28].decode(errors="replace")] = round((time.thread_time() - t0) / n * 1e6, 2)

    class _Quiet:  # the handle the service is built on; the benchmark never submits (every payload is bad)
        machine, axes = cfg.machine, tuple(cfg.axes)

        def __init__(self) -> None:
            from daemon.runtime.telemetry import TelemetryRing

            self.telemetry = TelemetryRing(self.axes, 64)

        def submit_target(self, request):
            raise AssertionError("a bad target reached submit_target")

    from daemon.net.session import daemon_config, open_session

    svc = ZenohService(_Quiet(), cfg)  # not started: its callback is driven here, on this thread
    s = open_session(daemon_config(cfg.zenoh), "daemon")  # timestamping on, as the daemon's
    try:
        sub = s.declare_subscriber(svc.keys.targets, zenoh.handlers.RingChannel(n + 1))
        pub = s.declare_publisher(svc.keys.targets)
        for i in range(n):
            pub.put(BAD_PAYLOADS[i % len(BAD_PAYLOADS)] % i)
        time.sleep(0.5)
        samples = []
        while (x := sub.handler.try_recv()) is not None:
            samples.append(x)
        t0 = time.thread_time()
        for smp in samples:
            svc._on_target_put(smp)
        out["on_target_put_us"] = round((time.thread_time() - t0) / max(len(samples), 1) * 1e6, 2)
        out["samples"] = len(samples)
        sub.undeclare()
    finally:
        s.close()
    intake_us = out["intake_us"]
    out["intake_mean_us"] = round(sum(intake_us.values()) / len(intake_us), 2)
    if not opts.as_json:
        for k, v in intake_us.items():
            print(f"  intake {v:6.2f} us  {k}", flush=True)
        print(f"refused message, CPU each: intake alone {out['intake_mean_us']} us (mean of the kinds), "
              f"_on_target_put on Zenoh samples {out['on_target_put_us']} us ({out['samples']} samples, "
              "the flood's mix)", flush=True)
    return out
