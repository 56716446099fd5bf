"""The motion-plausibility check (``position_motion_mismatch``): its cost per tick and its margin.

* cost: ``check_motion`` and the whole per-axis supervision (``check_sensors`` + ``check_control``)
  on synthetic samples of a moving axis, ns per call (the tick runs it once per axis);
* false-trip margin: normal moves with both controllers and heavier payloads, on the lockstep
  plant (deterministic) and through the emulator process in real time; for each, the worst
  ratio of the frozen check's statistic to its threshold (``min(travel / frozen_travel,
  still time / frozen_time_s)``: the fault at 1), the travel ratio alone, and the longest end-stop
  pattern (the fault at ``end_stop_pattern_time_s``).
"""

from __future__ import annotations

import time

from bench import BenchOptions, benchmark

# Each axis to within 1 mm of a soft limit and across the whole stroke, small steps, mid moves.
MOVES = [{"x": 0.17, "y": 0.12}, {"x": 0.011, "y": 0.289}, {"x": 0.289, "y": 0.011}, {"x": 0.2865, "y": 0.0135},
         {"x": 0.1505, "y": 0.1495}, {"x": 0.152}, {"x": 0.150, "y": 0.150}]
PAYLOADS = [(), ("load.moving_mass_kg=40",), ("load.moving_mass_kg=60", "friction.coulomb_N=250")]


def _cost() -> dict:
    from daemon.config import load_config
    from daemon.control.axis import AxisControl
    from daemon.runtime.safety import AxisSafety
    from hal import AxisCalibration, SensorSample

    cfg = load_config()
    sf = AxisSafety(cfg.axes["x"], AxisCalibration(), cfg.sample_period_s)
    ctrl = AxisControl("x", cfg.axes["x"], cfg.sample_period_s,
                       in_position_tolerance_m=cfg.targets.in_position_tolerance_m)
    s = SensorSample("x", 0, 0.0, 6000, 1600, 1900, 0.15, 3.2e6, 3.8e6, True, True, True)
    ctrl.start(s, 0.0)
    n = 100_000
    perf = time.perf_counter_ns

    def feed(fn) -> float:
        t0 = perf()
        for k in range(n):
            s.seq += 1
            s.t_s += 0.001
            s.position_m += 25e-6 if k % 8 == 0 else 0.0  # 3 mm/s: counts move, the travel restarts
            fn(k * 0.001)
        return (perf() - t0) / n

    base = feed(lambda t: None)
    motion = feed(lambda t: sf.check_motion(s, 0.005)) - base
    full = feed(lambda t: (sf.check_sensors(s, t), sf.check_control(s, ctrl, t))) - base
    return {"check_motion_ns": motion, "check_sensors_plus_control_ns": full}


def _session(d, moves, kind: str, hold_s: float) -> list[dict]:
    from daemon.runtime.api import TargetRequest
    from daemon.runtime.states import AxisState

    loop = d.loop
    t_end = time.monotonic() + 10.0
    while loop.t_s < 0.05 and time.monotonic() < t_end:
        time.sleep(0.005)
    d.command("controller", {"kind": kind})
    d.command("enable")
    for tg in moves:
        r = d.submit_target(TargetRequest("m", tg))
        if not r.accepted:
            break
        t_end = loop.t_s + r.planned_duration_s + hold_s
        deadline = time.monotonic() + 30.0
        while loop.t_s < t_end and time.monotonic() < deadline and all(s.state != AxisState.FAULT for s in loop.slots):
            time.sleep(0.002)
    return [{"axis": sl.name, "fault": d.active_faults() and [f["code"] for f in d.active_faults()] or [],
             "trip_ratio": sl.safety.peak_trip_ratio, "travel_ratio": sl.safety.peak_travel_ratio,
             "pattern_ms": sl.safety.peak_pattern_s * 1e3} for sl in loop.slots]


def _run_daemon(cfg, kind: str) -> list[dict]:
    """The daemon on ``cfg``, its loop started, the moves run; always closed."""
    from daemon.runtime.daemon import Daemon

    d = Daemon(cfg)
    d.open()
    try:
        d.start_loop()
        return _session(d, MOVES, kind, 0.5)
    finally:
        d.close()


def _lockstep(kind: str, plant_set) -> list[dict]:
    from daemon.config import load_config

    sets = [f"hal.options.plant_set={list(plant_set)!r}".replace("'", '"')] if plant_set else []
    return _run_daemon(load_config(None, sets), kind)


def _realtime(kind: str, plant_set) -> list[dict]:
    from daemon.config import load_config
    from plant_emulator.process import emulator_process

    with emulator_process(["x", "y"], seed=1, lockstep=False, watchdog_ms=100.0, plant_set=plant_set,
                          initial_position_m=0.15) as emu:
        cfg = load_config(None, ["hal.backend=emulator", f"hal.options.port={emu.port}", "hal.options.timeout_ms=100"])
        return _run_daemon(cfg, kind)


@benchmark("supervision")
def supervision(opts: BenchOptions) -> dict:
    out: dict = {"cost": _cost(), "lockstep": {}, "realtime": {}}
    c = out["cost"]
    if not opts.as_json:
        print(f"supervision per axis and tick: check_motion {c['check_motion_ns']:.0f} ns, check_sensors + "
              f"check_control (motion included) {c['check_sensors_plus_control_ns']:.0f} ns", flush=True)
    runs = [("lockstep", k, p) for k in ("pd", "afc") for p in PAYLOADS]
    runs += [("realtime", k, p) for k in ("pd", "afc") for p in (PAYLOADS[0], PAYLOADS[2])]
    for where, kind, plant_set in runs:
        rows = (_lockstep if where == "lockstep" else _realtime)(kind, plant_set)
        key = f"{kind} {' '.join(plant_set) or 'nominal plant'}"
        out[where][key] = rows
        if not opts.as_json:
            for r in rows:
                print(f"  {where:8s} {key:55s} {r['axis']}: frozen check {r['trip_ratio']:.2f} of its threshold "
                      f"(travel alone {r['travel_ratio']:.2f}), end-stop pattern {r['pattern_ms']:.1f} ms"
                      f"{'  FAULTS ' + str(r['fault']) if r['fault'] else ''}", flush=True)
    return out
