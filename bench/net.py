"""Zenoh interface figures: target latency, and what a flood of bad targets costs the loop.

``zenoh-targets``: a separate process (``bench/_net_peer.py``, as the vision computer is) puts
1000 valid targets at 100 Hz to a ``ZenohService`` over loopback; each id carries its send time
(CLOCK_MONOTONIC is shared by the processes of one host), and the handle's ``submit_target``
takes the difference: put -> ``submit_target`` latency, p50/p99 (``max_rate_hz`` raised to 200
so that 1000 targets take 10 s, not 20; the rest of the config as shipped). Then 200 targets as queries:
the round trip to the accepted reply, seen by the sender. The handle here only records: the
runtime's own planning and the wait for the tick come on top (the runtime measures those).

``zenoh-flood``: a stand-in 1 kHz tick (the loop's real-time clock, one telemetry row written
per tick, 20 us of spinning as compute) runs beside the service with the telemetry streaming to
a subscriber process; slices alternate without and with a second process flooding the targets
key with bad targets at 10k msg/s, and (the control) the same flood process sending to a key
nobody subscribes to: what the flood's traffic and the flooding process cost this 2-core machine
by themselves, apart from our handling of it. Per kind: wake latency p50/p99/p99.9 of the tick, CPU of the
process and of its threads (the tick, the network's Python workers, Zenoh's own runtime threads,
from /proc/self/task), targets handled and rejected, ``submit_target`` calls (must stay 0), and
telemetry completeness at the subscriber. The GIL switch interval is the daemon's
(``loop.gil_switch_interval_s``), and the tick asks for SCHED_FIFO like the daemon's loop.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from bench import BenchOptions, benchmark

_REPO = Path(__file__).resolve().parents[1]


class _RecordingHandle:
    """The least ``RuntimeHandle`` that lets the service run: records, accepts, emits nothing."""

    def __init__(self, machine: str, axes, ring_rows: int = 16384) -> None:
        from daemon.runtime.telemetry import TelemetryRing

        self.machine = machine
        self.axes = tuple(axes)
        self.telemetry = TelemetryRing(self.axes, ring_rows)
        self.latencies_ns: list[int] = []
        self.submits = 0

    def submit_target(self, request):
        from daemon.runtime.api import TargetResult

        now = time.monotonic_ns()
        self.submits += 1
        tid = request.target_id
        if tid.startswith("L"):
            self.latencies_ns.append(now - int(tid.split("-", 1)[1]))
        return TargetResult(True, planned_duration_s=0.2)

    def command(self, name, args=None):
        return {"ok": True}

    def status(self):
        return {"machine": self.machine, "state": "ENABLED"}

    def add_event_listener(self, cb) -> None:
        pass


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cfg(port: int, targets: dict | None = None, zenoh: dict | None = None):
    from daemon.config import parse_config

    return parse_config({"machine": "bench", "zenoh": {"listen": [f"tcp/127.0.0.1:{port}"], **(zenoh or {})},
                         "targets": targets or {}})


def _peer(*args: str, stdin=subprocess.DEVNULL) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(_REPO))
    return subprocess.Popen([sys.executable, "-m", "bench._net_peer", *args], cwd=_REPO, env=env, stdin=stdin,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _finish(proc: subprocess.Popen, timeout_s: float, stdin: str | None = None) -> dict:
    try:
        out, err = proc.communicate(input=stdin, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        raise RuntimeError(f"bench peer timed out: {err[-2000:]}") from None
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"bench peer failed ({proc.returncode}): {err[-2000:]}")
    return json.loads(lines[-1])


@benchmark("zenoh-targets")
def zenoh_targets(opts: BenchOptions) -> dict:
    from daemon.net.service import ZenohService
    from daemon.systemd.logging import configure_logging

    configure_logging("warning")  # the figures, not the service's info lines

    port = _free_port()
    cfg = _cfg(port, {"max_rate_hz": 200.0})  # above the sending rate; everything else as shipped
    handle = _RecordingHandle("bench", cfg.axes)
    with ZenohService(handle, cfg) as svc:
        peer = _peer("latency", "--connect", f"tcp/127.0.0.1:{port}", "--machine", "bench", "--n", "1000",
                     "--rate-hz", "100")
        sender = _finish(peer, 60.0)
    lat = np.asarray(handle.latencies_ns) * 1e-6
    result = {"targets_sent": sender["sent"], "targets_received": int(lat.size),
              "put_to_submit_ms": {"p50": round(float(np.percentile(lat, 50)), 3),
                                   "p99": round(float(np.percentile(lat, 99)), 3),
                                   "max": round(float(lat.max()), 3)} if lat.size else {},
              "query_round_trip": sender["query_round_trip"],
              "rejected_by_code": {k: v for k, v in svc.intake.counters.rejected.items() if v}}
    if not opts.as_json:
        p = result["put_to_submit_ms"]
        q = result["query_round_trip"]
        print(f"put -> submit_target over {result['targets_received']}/{result['targets_sent']} targets: "
              f"p50 {p.get('p50')} ms, p99 {p.get('p99')} ms, max {p.get('max')} ms")
        print(f"query -> accepted reply over {q.get('n')} targets: p50 {q.get('p50_ms')} ms, "
              f"p99 {q.get('p99_ms')} ms; rejected {result['rejected_by_code'] or 'none'}", flush=True)
    return result


def _thread_cpu_s() -> dict[int, tuple[str, float]]:
    """{tid: (name, user+system CPU s)} for every thread of this process."""
    tick = os.sysconf("SC_CLK_TCK")
    out = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/stat") as f:
                stat = f.read()
        except OSError:
            continue
        name = stat[stat.index("(") + 1: stat.rindex(")")]
        fields = stat[stat.rindex(")") + 2:].split()
        out[int(tid)] = (name, (int(fields[11]) + int(fields[12])) / tick)
    return out


class _Tick(threading.Thread):
    """A stand-in for the loop thread: real-time clock, one telemetry row per tick, some compute."""

    def __init__(self, ring, compute_s: float = 20e-6) -> None:
        super().__init__(name="bench-tick", daemon=True)
        from daemon.timing.clock import RealTimeClock

        self.ring = ring
        self.clock = RealTimeClock(0.001)
        self.compute_ns = int(compute_s * 1e9)
        self.stop_event = threading.Event()
        self.rt = None

    def run(self) -> None:
        from daemon.timing.rt import setup_realtime

        self.rt = setup_realtime(priority=80, lock_memory=False, gc_freeze=False)
        clock, ring = self.clock, self.ring
        buf, row_len = ring.buffer, ring.row_len
        clock.start()
        while not self.stop_event.is_set():
            t_s = clock.wait_next()
            off = ring.row_offset()
            buf[off] = float(clock.tick_index)
            buf[off + 1] = t_s
            for j in range(2, row_len):
                buf[off + j] = t_s
            ring.commit()
            end = time.monotonic_ns() + self.compute_ns
            while time.monotonic_ns() < end:
                pass
            clock.end_compute()


def _measure(tick: _Tick, svc, slice_s: float) -> dict:
    """One slice: the tick's wake latency and the CPU of this process's threads, by group."""
    workers = {w.native_id for w in svc._workers} if svc is not None else set()
    before_bins = tick.clock.wake_latency.bins_copy()
    cpu0, t0 = _thread_cpu_s(), time.monotonic()
    rx0 = svc.intake.counters.received if svc is not None else 0
    time.sleep(slice_s)
    cpu1, t1 = _thread_cpu_s(), time.monotonic()
    hist = tick.clock.wake_latency.since(before_bins)
    wall = t1 - t0
    groups = {"tick": 0.0, "net_python_workers": 0.0, "zenoh_runtime_and_other": 0.0}
    for tid, (name, c) in cpu1.items():
        d = c - cpu0.get(tid, (name, 0.0))[1]
        key = "tick" if tid == tick.native_id else "net_python_workers" if tid in workers else "zenoh_runtime_and_other"
        groups[key] += d
    return {"hist": hist, "wall_s": wall, "cpu_pct": {k: 100.0 * v / wall for k, v in groups.items()},
            "targets_handled": (svc.intake.counters.received if svc is not None else 0) - rx0}


def _summary(entries: list[dict]) -> dict:
    from daemon.timing.histogram import LatencyHistogram

    h = LatencyHistogram(entries[0]["hist"].bin_ns, entries[0]["hist"].range_ns)
    for e in entries:
        h.merge(e["hist"])
    wall = sum(e["wall_s"] for e in entries)
    r = {"wake_latency_us": {"p50": h.percentile(50) / 1e3, "p99": h.percentile(99) / 1e3,
                             "p99.9": h.percentile(99.9) / 1e3, "max": h.max_ns / 1e3},
         "overruns": h.count_above_ns(1_000_000), "ticks": h.count,
         "cpu_pct_of_one_core": {k: round(sum(e["cpu_pct"][k] * e["wall_s"] for e in entries) / wall, 2)
                                 for k in entries[0]["cpu_pct"]},
         "targets_handled_per_s": round(sum(e["targets_handled"] for e in entries) / wall, 1)}
    floods = [e["flood"] for e in entries if "flood" in e]
    if floods:
        r["flood_sent_per_s"] = round(sum(f["sent"] for f in floods) / sum(f["seconds"] for f in floods), 1)
    return r


@benchmark("zenoh-flood")
def zenoh_flood(opts: BenchOptions) -> dict:
    from daemon.net.service import ZenohService
    from daemon.systemd.logging import configure_logging

    configure_logging("warning")

    port = _free_port()
    cfg = _cfg(port)
    switch = getattr(getattr(cfg, "loop", None), "gil_switch_interval_s", None)
    old_switch = sys.getswitchinterval()
    if switch:
        sys.setswitchinterval(switch)
    handle = _RecordingHandle("bench", cfg.axes)
    slice_s = max(2.0, opts.seconds / 8)
    endpoint = f"tcp/127.0.0.1:{port}"
    kinds: dict[str, list] = {"bare": [], "telemetry": [], "flood": [], "control": []}
    tick = _Tick(handle.telemetry)
    svc = sink = None
    try:
        tick.start()
        time.sleep(1.0)
        kinds["bare"].append(_measure(tick, None, slice_s))
        svc = ZenohService(handle, cfg).start()
        sink = _peer("sink", "--connect", endpoint, "--machine", "bench", stdin=subprocess.PIPE)
        assert sink.stdout.readline().strip().startswith("{"), "telemetry sink did not start"
        time.sleep(1.0)  # sessions and routes settle
        for kind in ("telemetry", "flood", "control") * 2:
            flood = None
            if kind != "telemetry":
                key = [] if kind == "flood" else ["--key", "bench-control/nobody/listens"]
                flood = _peer("flood", "--connect", endpoint, "--machine", "bench", "--seconds", f"{slice_s + 1.0}",
                              "--rate-hz", "10000", *key)
                time.sleep(0.8)  # its session is open and flooding
            entry = _measure(tick, svc, slice_s)
            if flood is not None:
                entry["flood"] = _finish(flood, slice_s + 20.0)
            kinds[kind].append(entry)
        telemetry = _finish(sink, 10.0, stdin="")
        sink = None
        svc.close()
        time.sleep(0.5)
        kinds["bare"].append(_measure(tick, None, slice_s))
    finally:
        tick.stop_event.set()
        tick.join(2.0)
        if sink is not None:
            sink.kill()
            sink.communicate()
        if svc is not None:
            svc.close()
        sys.setswitchinterval(old_switch)

    result: dict = {"slice_s": slice_s, "gil_switch_interval_s": switch or old_switch,
                    "tick_rt": [f"{i.name}: {'granted' if i.granted else 'refused'}" for i in tick.rt.items]
                    if tick.rt else None}
    for kind, entries in kinds.items():
        result[kind] = _summary(entries)
    bare_p99 = max(1e-9, result["bare"]["wake_latency_us"]["p99"])
    for kind in ("telemetry", "flood", "control"):
        result[f"p99_ratio_{kind}_vs_bare"] = round(result[kind]["wake_latency_us"]["p99"] / bare_p99, 3)
    result["submit_target_calls"] = handle.submits
    result["rejected_by_code"] = {k: v for k, v in svc.intake.counters.rejected.items() if v}
    result["telemetry_at_subscriber"] = telemetry
    result["network_worker_cpu_s_total"] = round(svc.cpu_s(), 3)
    if not opts.as_json:
        for kind in kinds:
            r = result[kind]
            w = r["wake_latency_us"]
            extra = f", flood {r['flood_sent_per_s']:.0f} msg/s" if "flood_sent_per_s" in r else ""
            print(f"{kind:9s}: wake p50 {w['p50']:.0f} us  p99 {w['p99']:.0f} us  p99.9 {w['p99.9']:.0f} us  "
                  f"max {w['max']:.0f} us  overruns {r['overruns']}/{r['ticks']}; CPU % of a core "
                  f"{r['cpu_pct_of_one_core']}; targets handled {r['targets_handled_per_s']}/s{extra}")
        print("p99 ratios vs bare: " + ", ".join(f"{k} {result[f'p99_ratio_{k}_vs_bare']}"
                                                  for k in ("telemetry", "flood", "control")))
        print(f"submit_target calls {result['submit_target_calls']}; rejected {result['rejected_by_code']}")
        print(f"telemetry at the subscriber: {telemetry}", flush=True)
    return result
