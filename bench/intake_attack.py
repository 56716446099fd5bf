"""Issue 10's intake attacks, replayed against ``hydrotrack run`` and the real-time emulator on
loopback (``python -m bench intake-attack``; by name only, ~15 s): prints what each answered.

* defect 2: targets with ``max_velocity_m_per_s`` 5e-324 (once: NaN plan, the loop died), 1e-9
  (once: an 18,750,000 s move), 0.002 over 0.13 m (a 122 s move); the daemon must stay up;
* defect 7: ``controller afc`` during an x move (once: y switched behind ``ok: false``); with x
  in FAULT, ``enable`` and a y-only target (once: y enabled and moved in machine state FAULT);
* defect 9: 10,000 valid distinct puts, then a legitimate target by query (once: stale flood
  targets drained from the ring and replaced it); the final desired x and the counters;
* the cost of the tick's finite-output guard (``ControlLoop._guard_outputs``), in-process.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
import timeit
from pathlib import Path

from bench import BenchOptions, benchmark

LEGIT_X_M = 0.2231


def _emulator_fault(port: int, *args: str) -> None:
    exe = Path(sys.executable).with_name("hydrotrack-emulator")
    subprocess.run([str(exe), "fault", "--port", str(port), *args], check=True, capture_output=True, timeout=10)


def _guard_cost_us() -> float:
    from daemon.config import load_config
    from daemon.runtime.daemon import Daemon

    cfg = load_config()
    d = Daemon(cfg)
    d.open()
    try:
        loop = d.loop
        for _ in range(3):
            loop.tick(loop.clock.wait_next())
        n = 200_000
        return timeit.timeit(lambda: loop._guard_outputs(loop.t_s), number=n) / n * 1e6
    finally:
        d.close()


@benchmark("intake-attack", default=False)
def intake_attack(opts: BenchOptions) -> dict:
    from daemon.config import default_config_path, load_config
    from daemon.demo.run import free_tcp_port
    from daemon.net.client import DaemonClient
    from daemon.runtime.process import daemon_process
    from plant_emulator.process import emulator_process

    out: dict = {"guard_us_per_tick": _guard_cost_us()}
    tmp = Path(tempfile.mkdtemp(prefix="intake-attack-"))
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    cfg = load_config()
    with emulator_process(list(cfg.axes), seed=4, lockstep=False, watchdog_ms=100.0) as emu:
        sets = ["--set", "hal.backend=emulator", "--set", f"hal.options.port={emu.port}",
                "--set", f'zenoh.listen=["{ep}"]']
        with daemon_process(default_config_path(), tmp / "ctl.sock", extra=sets) as d, \
                DaemonClient(cfg, connect=[ep], timeout_s=3.0) as c:
            assert c.alive(10.0), "the daemon did not come up"
            assert c.command("enable")["ok"]
            time.sleep(0.3)
            d2 = []
            for i, (x, v) in enumerate(((0.17, 5e-324), (0.17, 1e-9), (0.28, 0.002))):
                time.sleep(0.05)  # apart: not the rate limit's business
                a = c.send_target({"id": f"d2-{i}", "x_m": x, "max_velocity_m_per_s": v})
                d2.append({"max_velocity_m_per_s": v, "accepted": a["accepted"], "code": a["code"],
                           "reason": a["reason"], "planned_duration_s": a["planned_duration_s"]})
            out["defect2"] = {"answers": d2, "daemon_alive": d.proc.poll() is None, "state": c.status()["state"]}

            assert c.send_target({"id": "d7-move", "x_m": 0.27})["accepted"]
            time.sleep(0.05)
            before = {a: s["controller"] for a, s in c.status()["axes"].items()}
            reply = c.command("controller", {"kind": "afc"})
            after = {a: s["controller"] for a, s in c.status()["axes"].items()}
            d7 = {"controller_during_move": {"reply": reply, "before": before, "after": after}}
            time.sleep(2.0)
            _emulator_fault(emu.port, "dropout", "--axis", "x")
            time.sleep(0.3)
            d7["with_x_in_fault"] = {"enable": c.command("enable"),
                                     "y_only_target": c.send_target({"id": "d7-y", "y_m": 0.12})}
            time.sleep(0.3)
            st = c.status()
            d7["with_x_in_fault"]["after"] = {"machine": st["state"],
                                              "axes": {a: s["state"] for a, s in st["axes"].items()}}
            out["defect7"] = d7
            _emulator_fault(emu.port, "clear")
            time.sleep(0.3)
            assert c.command("reset")["ok"] and c.command("enable")["ok"]
            time.sleep(0.3)

            pub = c.session.declare_publisher(c.keys.targets)
            t0 = time.monotonic()
            for k in range(10_000):
                pub.put(json.dumps({"id": f"flood-{k}", "x_m": 0.14 + k * 2e-6}))
            flood_s = time.monotonic() - t0
            legit, retries = None, 0
            for retries in range(200):  # the flood may hold the rate's token
                a = c.send_target({"id": f"legit-{retries}", "x_m": LEGIT_X_M})
                if a["accepted"]:
                    legit = a["id"]
                    break
                time.sleep(0.01)
            time.sleep(1.5)
            st = c.status()
            out["defect9"] = {"flood_puts": 10_000, "flood_s": flood_s, "legit_id": legit, "legit_retries": retries,
                              "legit_x_m": LEGIT_X_M, "final_desired_x_m": st["axes"]["x"]["desired_position_m"],
                              "newest_accepted": st.get("targets"),
                              "intake_rejected": st["net"]["targets"]["rejected"],
                              "rejections_suppressed_total": st["net"]["events"]["rejections_suppressed"]}
            out["daemon_alive_at_end"] = d.proc.poll() is None
    if not opts.as_json:
        print(f"finite-output guard: {out['guard_us_per_tick']:.2f} us per tick (2 axes)")
        for a in out["defect2"]["answers"]:
            print(f"defect 2: max_velocity_m_per_s={a['max_velocity_m_per_s']:g}: accepted={a['accepted']} "
                  f"code={a['code']!r} {a['reason']}")
        print(f"defect 2: daemon alive {out['defect2']['daemon_alive']}, state {out['defect2']['state']}")
        cm = out["defect7"]["controller_during_move"]
        print(f"defect 7: controller afc during a move: ok={cm['reply']['ok']} axes={cm['reply'].get('axes')} "
              f"controllers {cm['before']} -> {cm['after']}")
        wf = out["defect7"]["with_x_in_fault"]
        print(f"defect 7: x in FAULT: enable ok={wf['enable']['ok']} ({wf['enable'].get('error')}); y-only target "
              f"accepted={wf['y_only_target']['accepted']} ({wf['y_only_target']['reason']}); after: {wf['after']}")
        d9 = out["defect9"]
        print(f"defect 9: {d9['flood_puts']} puts in {d9['flood_s']:.2f} s, then {d9['legit_id']} (after "
              f"{d9['legit_retries']} rate refusals): final desired x {d9['final_desired_x_m']:.4f} m "
              f"(legit {d9['legit_x_m']} m); superseded {d9['intake_rejected'].get('superseded')}, "
              f"rate {d9['intake_rejected'].get('rate')}, rejection events suppressed (counted) "
              f"{d9['rejections_suppressed_total']}")
        print(f"daemon alive at the end: {out['daemon_alive_at_end']}", flush=True)
    return out
