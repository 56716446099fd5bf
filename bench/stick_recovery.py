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

import numpy as np

from bench import BenchOptions, benchmark

HOLD_S = 1.35


def _run(cfg, variant) -> dict:
    from daemon.experiments.stroke import run_moves, settle_moves
    from daemon.runtime.events import TickEvent

    mid_m, moves = settle_moves(cfg)
    run = run_moves(cfg, variant.plant_set, moves, {"x": mid_m, "y": mid_m}, HOLD_S)
    recs, starts, t = run.events, run.starts_s, run.col("t_s")
    out = {"stops": 0, "in_position": 0, "faults": sum(1 for r in recs if r[0] == TickEvent.FAULT),
           "worst_time_to_in_position_ms": 0.0, "most_steps": 0, "worst_final_error_um": 0.0,
           "worst_hold_pp_counts": 0.0, "peak_rest_current_mA": 0.0}
    for ai, axis in enumerate(cfg.axes):
        q_m = run.resolution_m[axis]
        x = run.col(f"{axis}.position_m")
        v_d = run.col(f"{axis}.desired_velocity_m_per_s")
        i_A = run.col(f"{axis}.current_A")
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
    from daemon.systemd.logging import configure_logging
    from plant_emulator.variants import robustness_variants

    configure_logging("warning")  # the runs' script steps are not figures
    result: dict[str, dict] = {}
    for label, sets in (("ramp", ()), ("off", ("axis_defaults.controller.breakaway_ramp_mA_per_s=0",))):
        cfg = load_config(overrides=sets)
        for variant in robustness_variants(plant_params_for(cfg)):
            result[f"{variant.name}/{label}"] = _run(cfg, variant)
    if not opts.as_json:
        print(f"{'variant/ramp':22s} {'in pos':>7s} {'t_in ms':>8s} {'steps':>6s} {'final um':>9s} "
              f"{'hold pp':>8s} {'i_rest mA':>9s} {'faults':>6s}")
        for name, r in result.items():
            print(f"{name:22s} {r['in_position']:>3d}/{r['stops']:<3d} {r['worst_time_to_in_position_ms']:8.0f} "
                  f"{r['most_steps']:6d} {r['worst_final_error_um']:9.0f} {r['worst_hold_pp_counts']:8.0f} "
                  f"{r['peak_rest_current_mA']:9.2f} {r['faults']:6d}", flush=True)
    return result
