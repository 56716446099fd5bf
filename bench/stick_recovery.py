"""Coming to rest in position on every robustness variant, with and without the breakaway ramp.

``python -m bench stick-recovery`` (by name only). Lockstep, embedded plant, the config's gains and
controller model (nominal) on each plant of ``plant_emulator.variants``: both axes make moves of
several sizes both ways (x: half stroke out, full stroke back, 2 mm out; y: 20 mm out, 2 mm back,
18 mm back), each followed by a hold. Per variant, over the six stops, with the ramp as configured
and with it off (``breakaway_ramp_mA_per_s = 0``): how many reached IN_POSITION, the worst time to
it from the end of the reference, the most one-count steps the rod took from the end of the
reference to in position (a rod freed by the ramp creeps a count at a time), the worst final error,
the worst p-p over the last 0.5 s of the hold (counts) and the highest current at rest (mA).
Behaviour figures of the simulation, not of the machine's timing.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from bench import BenchOptions, benchmark

HOLD_S = 1.35


def _run(cfg, variant, workdir: Path) -> dict:
    import hal
    from daemon.control.trajectory import rest_to_rest_duration_s
    from daemon.runtime.daemon import Daemon
    from daemon.runtime.events import TickEvent
    from daemon.runtime.script import ScriptRunner, load_script
    from daemon.systemd.logging import get_logger

    lim = cfg.axes["x"].limits
    margin_m = cfg.targets.soft_limit_margin_m + 0.005
    lo_m, hi_m = lim.soft_min_m + margin_m, lim.soft_max_m - margin_m
    mid_m = 0.5 * (lo_m + hi_m)
    moves = [{"x": hi_m, "y": mid_m + 0.02}, {"x": lo_m, "y": mid_m + 0.018}, {"x": lo_m + 0.002, "y": mid_m}]
    text = '[[step]]\nt_s = 0.01\ncmd = "enable"\n'
    t_s, prev, starts = 0.05, {"x": mid_m, "y": mid_m}, []
    for k, mv in enumerate(moves):
        text += f'[[step]]\nt_s = {t_s}\ncmd = "move"\nid = "m{k}"\npositions_m = {{ x = {mv["x"]}, y = {mv["y"]} }}\n'
        starts.append(t_s)
        t_s += max(rest_to_rest_duration_s(abs(mv[a] - prev[a]), lim.velocity_m_per_s, lim.accel_m_per_s2)
                   for a in mv) + HOLD_S
        prev = mv
    starts.append(t_s)
    path = workdir / f"{variant.name}.toml"
    path.write_text(text)
    backend = hal.open_backend("embedded", list(cfg.axes), {"plant_set": list(variant.plant_set)}, cfg.sample_period_s)
    d = Daemon(cfg, backend)
    d.open()
    runner = ScriptRunner(load_script(path), d, get_logger("bench"))
    try:
        runner.arm()
        runner.start()
        d.start_loop(until_s=t_s)
        d._thread.join(120)
        rows, _, _ = d.loop.telemetry.read(0)
        recs, _, _ = d.loop.events.drain(0)
    finally:
        runner.close()
        d.close()
    cols = d.loop.telemetry.columns
    t = rows[:, cols.index("t_s")]
    out = {"stops": 0, "in_position": 0, "faults": sum(1 for r in recs if r[0] == TickEvent.FAULT),
           "worst_time_to_in_position_ms": 0.0, "most_steps": 0, "worst_final_error_um": 0.0,
           "worst_hold_pp_counts": 0.0, "peak_rest_current_mA": 0.0}
    for ai, axis in enumerate(cfg.axes):
        q_m = backend.calibration(axis).position_resolution_m
        x = rows[:, cols.index(f"{axis}.position_m")]
        v_d = rows[:, cols.index(f"{axis}.desired_velocity_m_per_s")]
        i_A = rows[:, cols.index(f"{axis}.current_A")]
        for k, mv in enumerate(moves):
            out["stops"] += 1
            w = np.nonzero((t >= starts[k]) & (t < starts[k + 1]))[0]
            moving = w[np.abs(v_d[w]) > 0.0]
            k_end = int(moving[-1]) + 1 if moving.size else int(w[0])
            out["worst_final_error_um"] = max(out["worst_final_error_um"], abs(mv[axis] - x[w[-1]]) * 1e6)
            i_rest_mA = float(np.max(np.abs(i_A[k_end:w[-1]]))) * 1e3
            out["peak_rest_current_mA"] = max(out["peak_rest_current_mA"], i_rest_mA)
            tail = x[w[-1] - int(0.5 / cfg.sample_period_s):w[-1] + 1]
            out["worst_hold_pp_counts"] = max(out["worst_hold_pp_counts"], float(np.ptp(tail)) / q_m)
            ip = [r for r in recs
                  if r[0] == TickEvent.AXIS_IN_POSITION and r[2] == ai and starts[k] <= r[1] < starts[k + 1]]
            if not ip:
                continue
            out["in_position"] += 1
            k_in = int(np.searchsorted(t, ip[0][1]))
            out["worst_time_to_in_position_ms"] = max(out["worst_time_to_in_position_ms"], float(ip[0][6]) * 1e3)
            steps = int(np.count_nonzero(np.diff(np.round(x[k_end:k_in + 1] / q_m))))
            out["most_steps"] = max(out["most_steps"], steps)
    return out


@benchmark("stick-recovery", default=False)
def stick_recovery(opts: BenchOptions) -> dict:
    from daemon.config import load_config
    from daemon.control.certificate import plant_params_for
    from plant_emulator.variants import robustness_variants

    result: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, sets in (("ramp", ()), ("off", ("axis_defaults.controller.breakaway_ramp_mA_per_s=0",))):
            cfg = load_config(overrides=sets)
            for variant in robustness_variants(plant_params_for(cfg)):
                result[f"{variant.name}/{label}"] = _run(cfg, variant, Path(tmp))
    if not opts.as_json:
        print(f"{'variant/ramp':22s} {'in pos':>7s} {'t_in ms':>8s} {'steps':>6s} {'final um':>9s} "
              f"{'hold pp':>8s} {'i_rest mA':>9s} {'faults':>6s}")
        for name, r in result.items():
            print(f"{name:22s} {r['in_position']:>3d}/{r['stops']:<3d} {r['worst_time_to_in_position_ms']:8.0f} "
                  f"{r['most_steps']:6d} {r['worst_final_error_um']:9.0f} {r['worst_hold_pp_counts']:8.0f} "
                  f"{r['peak_rest_current_mA']:9.2f} {r['faults']:6d}", flush=True)
    return result
