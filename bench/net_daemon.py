"""Zenoh against the real daemon (issue 4's judged figures), one run:

1. target put -> the first tick that follows it: 1000 targets put from this process (as the
   vision computer would) at 50 Hz, small alternating moves; latency = the ``accepted`` event's
   ``t_apply_mono_s`` (CLOCK_MONOTONIC of that tick) - the time of the put (same host, same clock);
2. 60 s with a separate telemetry subscriber process (sequence-checked) while a separate flooder
   process sends 10k bad targets/s in three 10 s windows; the loop's wake-latency p99 is read from
   the daemon's own 5 s timing summaries, flood windows against quiet windows;
3. at the end: no fault, the axes holding where they were.
"""

from __future__ import annotations

import tempfile
import threading
import time
from datetime import datetime
from pathlib import Path

import numpy as np

from bench import BenchOptions, benchmark
from bench.net import _finish, _peer


def _summary_time(line: dict) -> float:
    return datetime.fromisoformat(line["timestamp"].replace("Z", "+00:00")).timestamp()


@benchmark("zenoh-daemon")
def zenoh_daemon(opts: BenchOptions, n_targets: int = 1000, rate_hz: float = 50.0, window_s: float = 10.0) -> dict:
    from daemon.config import default_config_path, load_config
    from daemon.demo.run import free_tcp_port
    from daemon.net.client import DaemonClient
    from daemon.runtime.process import daemon_process
    from plant_emulator.process import emulator_process

    cfg = load_config()
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp, \
            emulator_process(["x", "y"], seed=5, lockstep=False, watchdog_ms=20.0) as emu:
        sets = ["--set", "hal.backend=emulator", "--set", f"hal.options.port={emu.port}",
                "--set", f'zenoh.listen=["{ep}"]', "--set", "loop.summary_interval_s=5",
                "--set", "targets.max_rate_hz=100"]
        with daemon_process(default_config_path(), Path(tmp) / "ctl.sock", extra=sets) as d, \
                DaemonClient(cfg, connect=[ep]) as c:
            assert c.alive(10.0) and c.command("enable")["ok"]
            # -- 1. target put -> first tick ---------------------------------------------------------
            applied: dict[str, float] = {}
            refused: dict[str, int] = {}
            lock = threading.Lock()

            def on_event(ev: dict) -> None:
                if ev.get("kind") == "accepted" and ev.get("data", {}).get("t_apply_mono_s"):
                    with lock:
                        applied[ev["target_id"]] = ev["data"]["t_apply_mono_s"]
                elif ev.get("kind") == "rejected":
                    why = str(ev.get("data", {}).get("reason"))[:60]
                    with lock:
                        refused[why] = refused.get(why, 0) + 1

            sub = c.subscribe_events(on_event)
            put_t: dict[str, float] = {}
            pub = c.session.declare_publisher(c.keys.targets)
            t0 = time.monotonic()
            for k in range(n_targets):
                time.sleep(max(0.0, t0 + k / rate_hz - time.monotonic()))
                tid = f"lat-{k}"
                payload = f'{{"id": "{tid}", "x_m": {0.150 + 0.002 * (k % 2)}, "y_m": {0.150 - 0.002 * (k % 2)}}}'
                put_t[tid] = time.monotonic()
                pub.put(payload)
            time.sleep(0.5)
            sub.undeclare()
            pub.undeclare()
            lat = np.array([applied[t] - put_t[t] for t in put_t if t in applied])
            out["target_to_tick"] = {"sent": n_targets, "applied": int(len(lat)),
                                     "p50_ms": float(np.percentile(lat, 50) * 1e3),
                                     "p99_ms": float(np.percentile(lat, 99) * 1e3),
                                     "max_ms": float(lat.max() * 1e3), "refused": refused,
                                     "note": "includes loop.target_apply_margin_s (3 ms): the move is planned "
                                             "that far ahead so it starts on a tick boundary"}
            if not opts.as_json:
                t = out["target_to_tick"]
                print(f"target put -> first tick: {t['applied']}/{n_targets} applied, p50 {t['p50_ms']:.2f} ms, "
                      f"p99 {t['p99_ms']:.2f} ms, max {t['max_ms']:.2f} ms; refused {t['refused']}", flush=True)
            time.sleep(1.0)
            hold = c.status()["axes"]
            # -- 2. 60 s: telemetry subscriber throughout, flood in windows 2, 4, 6 ------------------
            sink = _peer("sink", "--connect", ep, "--machine", cfg.machine, stdin=__import__("subprocess").PIPE)
            sink.stdout.readline()  # {"ready": true}
            windows = []
            for w in range(6):
                start = time.time()
                if w % 2 == 1:
                    fl = _peer("flood", "--connect", ep, "--machine", cfg.machine, "--seconds", str(window_s),
                               "--rate-hz", "10000")
                    flood = _finish(fl, window_s + 30)
                    out.setdefault("flood", []).append(flood)
                else:
                    time.sleep(window_s)
                windows.append((start, time.time(), w % 2 == 1))
            telemetry = _finish(sink, 30, stdin="\n")
            time.sleep(5.5)  # the last summary
            summaries = [(_summary_time(s), s) for s in d.events("timing summary")]
            p99 = {True: [], False: []}
            for ts, s in summaries:
                for a, b, flooded in windows:
                    if a <= ts - 5.0 and ts <= b:
                        p99[flooded].append(s["wake_p99_us"])
            st = c.status()
    quiet, flooded = np.mean(p99[False]) if p99[False] else None, np.mean(p99[True]) if p99[True] else None
    out["telemetry_60s"] = telemetry
    out["wake_p99_us"] = {"quiet_windows": p99[False], "flood_windows": p99[True],
                          "ratio_flood_over_quiet": (flooded / quiet) if quiet and flooded else None}
    out["end"] = {"faults": st["faults"], "state": st["state"],
                  "drift_m": {a: st["axes"][a]["position_m"] - hold[a]["position_m"] for a in hold}}
    if not opts.as_json:
        r = out["wake_p99_us"]
        print(f"telemetry 60 s at a separate subscriber: {telemetry}", flush=True)
        print(f"loop wake p99 (us), 5 s summaries: quiet {r['quiet_windows']}, flood {r['flood_windows']}; "
              f"ratio {r['ratio_flood_over_quiet']}", flush=True)
        print(f"flood: {[{k: f[k] for k in ('sent', 'rate_hz') if k in f} for f in out.get('flood', [])]}")
        print(f"end: state {st['state']}, faults {st['faults']}, drift {out['end']['drift_m']}", flush=True)
    return out
