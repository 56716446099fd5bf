"""Target put -> the first tick that uses it, while 10 000 bad targets a second are refused.

``python -m bench target-latency [--seconds S]``: the real-time emulator, ``hydrotrack run`` with
Zenoh on 127.0.0.1 (its network face in the companion process, the loop alone in the real-time
process: docs/architecture.md, "Processes"), a flooder process putting 10 000 bad targets/s on
the targets key for the whole run, and this process putting good targets at 50 Hz (small
alternating moves) as the vision computer would, first 3 s without the flood (the reference), then
with it. Under the flood most good puts never reach Python: the targets subscriber's Zenoh ring
(32 messages) and its worker's ingress budget drop the excess whatever it is (daemon/net/workers.py),
so ``applied`` says on how many the figures stand. Latency = the ``accepted`` event's
``t_apply_mono_s`` (CLOCK_MONOTONIC of the first tick that follows the move) - the time of the put
(same host, same clock). It includes ``loop.target_apply_margin_s`` (the move is planned that far
ahead so that it starts on a tick boundary); ``beyond_margin`` takes it out.
At the end: faults (must be none) and the loop's own timing summary over the run.
"""

from __future__ import annotations

import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from bench import BenchOptions, benchmark
from bench.net import _finish, _peer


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
    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp, \
            emulator_process(["x", "y"], seed=5, lockstep=False, watchdog_ms=20.0) as emu:
        sets = ["--set", "hal.backend=emulator", "--set", f"hal.options.port={emu.port}",
                "--set", f'zenoh.listen=["{ep}"]', "--set", f"loop.summary_interval_s={seconds + 2:g}",
                "--set", "targets.max_rate_hz=100"]
        with daemon_process(default_config_path(), Path(tmp) / "ctl.sock", extra=sets), \
                DaemonClient(cfg, connect=[ep]) as c:
            assert c.alive(10.0) and c.command("enable")["ok"]
            applied: dict[str, float] = {}
            lock = threading.Lock()

            def on_event(ev: dict) -> None:
                if ev.get("kind") == "accepted" and ev.get("data", {}).get("t_apply_mono_s"):
                    with lock:
                        applied[str(ev["target_id"])] = ev["data"]["t_apply_mono_s"]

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
            put_targets("flood", int(flood_s * rate_hz))
            flooded = _finish(flood, flood_s + 30)
            time.sleep(0.5)
            sub.undeclare()
            pub.undeclare()
            st = c.status()
    out = {"target_apply_margin_ms": margin_s * 1e3,
           "flooder": {k: flooded[k] for k in ("sent", "rate_hz") if k in flooded},
           "faults": st.get("faults"), "overruns": st.get("loop", {}).get("overruns"),
           "ticks": st.get("loop", {}).get("ticks"),
           "wake_p99_us": st.get("loop", {}).get("wake_latency_us", {}).get("p99_us")}
    for phase, puts in put_t.items():
        lat = np.array([applied[t] - puts[t] for t in puts if t in applied])
        out[phase] = {"sent": len(puts), "applied": int(lat.size)}
        if lat.size:
            out[phase].update(p50_ms=float(np.percentile(lat, 50) * 1e3), p99_ms=float(np.percentile(lat, 99) * 1e3),
                              max_ms=float(lat.max() * 1e3),
                              beyond_margin_p99_ms=float((np.percentile(lat, 99) - margin_s) * 1e3))
    if not opts.as_json:
        for phase in ("quiet", "flood"):
            r = out[phase]
            figs = (f"p50 {r['p50_ms']:.2f} ms, p99 {r['p99_ms']:.2f} ms, max {r['max_ms']:.2f} ms, p99 beyond the "
                    f"margin {r['beyond_margin_p99_ms']:.2f} ms" if r["applied"] else "none applied")
            print(f"target put -> first tick, {phase}: {r['applied']}/{r['sent']} applied; {figs}", flush=True)
        print(f"flooder {out['flooder']}; margin {out['target_apply_margin_ms']:.1f} ms; loop: {out['overruns']} "
              f"overruns in {out['ticks']} ticks, wake p99 {out['wake_p99_us']} us; faults {out['faults']}", flush=True)
    return out
