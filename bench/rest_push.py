"""How long the rest push takes to move a free rod a count: what the rest guard's ``rest_verify_s`` waits.

``python -m bench rest-push`` (by name only). Lockstep, the axis step (``AxisControl``) on the
nonlinear plant of each robustness variant, the rest guard off (so the push acts as long as the law
keeps it): 20 targets 2-30 mm from mid-stroke each. Every time the reading changes by a count while
the rest push acts at rest (and the breakaway ramp does not), the time the reading had stood still
before it: how long a push takes to move a rod it does move. A probe sooner than that would stop a
healthy push; ``rest_verify_s`` (30 ms) must sit above it. Behaviour of the simulation, not timing.
"""

from __future__ import annotations

import numpy as np

from bench import BenchOptions, benchmark

TARGETS = 20


def _waits_ms(cfg, plant_params, rng) -> list[float]:
    from daemon.control.axis import AxisControl
    from hal import SensorSample
    from plant_emulator.embedded import fill_sample
    from plant_emulator.model import AxisPlant

    dt = cfg.sample_period_s
    waits = []
    for j in range(TARGETS):
        x1 = round(0.15 + rng.choice([-1, 1]) * rng.uniform(2e-3, 30e-3), 6)
        ctl = AxisControl("x", cfg.axes["x"], dt, in_position_tolerance_m=cfg.targets.in_position_tolerance_m)
        plant = AxisPlant(plant_params, seed=j, initial_position_m=0.15)
        s = SensorSample(axis="x")
        x_ref, still_s, pushed = None, 0.0, False
        for k in range(900):
            fill_sample(plant, s)
            if k == 0:
                ctl.start(s, 0.0)
            if k == 200:
                ctl.move_to(x1, k * dt)
            plant.step(ctl.step(s, k * dt))
            if s.position_m != x_ref:
                if pushed and x_ref is not None:
                    waits.append(still_s * 1e3)
                x_ref, still_s = s.position_m, 0.0
            else:
                still_s += dt
            pushed = (k > 200 and k * dt >= ctl.trajectory.t_end_s and ctl.controller.deadband_term_A != 0.0
                      and ctl.stick.extra_A == 0.0)
    return waits


@benchmark("rest-push", default=False)
def rest_push(opts: BenchOptions) -> dict:
    from daemon.config import load_config
    from daemon.control.certificate import plant_params_for
    from plant_emulator.variants import robustness_variants

    cfg = load_config(overrides=["axis_defaults.controller.rest_verify_s=0"])
    verify_ms = load_config().axes["x"].controller.rest_verify_s * 1e3
    rng = np.random.default_rng(3)
    result = {}
    for v in robustness_variants(plant_params_for(cfg)):
        w = np.array(_waits_ms(cfg, plant_params_for(cfg, v.plant_set), rng))
        result[v.name] = {"pushed_counts": int(w.size), "p50_ms": float(np.median(w)) if w.size else 0.0,
                          "max_ms": float(w.max()) if w.size else 0.0,
                          "over_verify": int(np.count_nonzero(w >= verify_ms))}
    if not opts.as_json:
        print(f"a count under the rest push: the wait before it (rest_verify_s {verify_ms:.0f} ms)")
        for name, r in result.items():
            print(f"  {name:14s} {r['pushed_counts']:3d} counts: p50 {r['p50_ms']:4.0f} ms, max {r['max_ms']:4.0f} ms, "
                  f"{r['over_verify']} at or over rest_verify_s", flush=True)
    return result
