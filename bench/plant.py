"""Benchmarks of the plant model and of in-process plant-plus-controller stepping (issue 2 figures).

- ``integrator``: RMS position deviation of the fixed-step RK4 plant from scipy's Radau over a 2 s
  closed-loop run (the same twin-plant method as tests/plant_emulator/test_plant_reference.py).
- ``realtime_factor``: simulated seconds per wall second of the embedded backend stepping both
  axes with the acceleration-feedback controller in the loop (what experiments and the gain
  searches cost), and of one bare plant axis.
"""

from __future__ import annotations

import math
import time

import numpy as np

from bench import BenchOptions, benchmark


def integrator(seconds: float = 2.0) -> dict[str, float]:
    from scipy.integrate import solve_ivp

    from plant_emulator.model import AxisPlant
    from plant_emulator.params import load_plant_params

    dt = 1e-3
    atol = np.array([1e-10, 1e-8, 1.0, 1.0, 1e-9, 1e-6, 1e-12, 1.0, 1.0])
    params = load_plant_params()
    fixed, ref = AxisPlant(params, seed=7), AxisPlant(params, seed=7)
    kp = 10.0  # A/m (paper: 1e4 mA/m), on each integrator's own true position; no saturation
    x0 = fixed.position_m
    d = []
    for k in range(int(seconds / dt)):
        t = k * dt
        xd = x0 + 0.02 * math.sin(2 * math.pi * t) + (0.01 if t > 0.75 * seconds else 0.0)
        fixed.step(kp * (xd - fixed.position_m), dt)
        i_ref = kp * (xd - ref.position_m)
        ref.hold_current(i_ref)
        sol = solve_ivp(ref.derivatives, (ref.time_s, ref.time_s + dt), np.array(ref.state), method="Radau",
                        rtol=1e-8, atol=atol, args=(i_ref,))
        ref.set_state(sol.y[:, -1])
        ref.finish_sample(dt)
        d.append(fixed.position_m - ref.position_m)
    rms_um = float(np.sqrt(np.mean(np.square(d))) * 1e6)
    return {"closed_loop_seconds": seconds, "rms_position_deviation_um": rms_um,
            "max_position_deviation_um": float(np.max(np.abs(d)) * 1e6)}


def realtime_factor(seconds: float = 5.0) -> dict[str, float]:
    from bench._loop import enabled_plant_loop
    from daemon.config import load_config
    from plant_emulator.model import AxisPlant
    from plant_emulator.params import load_plant_params

    cfg = load_config()

    # The in-process plant, driven by the daemon's own tick (supervision and telemetry included).
    with enabled_plant_loop(cfg) as (loop, clock):
        t0 = loop.t_s
        # Not strict: the first two axes get a target; any further configured axis stays where it is.
        for slot, x in zip(loop.slots, (0.2, 0.1), strict=False):
            slot.ctrl.follow(slot.ctrl.plan(x, t0 + cfg.sample_period_s))
        t_end = t0 + seconds
        n = 0
        ctrl_ns = 0
        w0 = time.perf_counter()
        while loop.t_s < t_end:
            t = clock.wait_next()
            c0 = time.perf_counter_ns()
            loop.tick(t)  # read, supervise, control, write (the plant steps in write), telemetry
            ctrl_ns += time.perf_counter_ns() - c0
            n += 1
        wall = time.perf_counter() - w0
        if any(s.fault_code for s in loop.slots):
            raise RuntimeError("an axis faulted during the benchmark")
    plant = AxisPlant(load_plant_params(), seed=1)
    w1 = time.perf_counter()
    for _ in range(int(seconds / 1e-3)):
        plant.step(0.005 * math.sin(plant.time_s * 6.0), 1e-3)
    wall_plant = time.perf_counter() - w1
    return {"simulated_s": seconds, "two_axes_plant_plus_controller_rt_factor": seconds / wall,
            "one_axis_plant_only_rt_factor": seconds / wall_plant,
            "tick_with_plant_two_axes_mean_us": ctrl_ns / n / 1e3}


def run() -> dict[str, dict[str, float]]:
    return {"integrator": integrator(), "realtime_factor": realtime_factor()}


def format_report(r: dict[str, dict[str, float]]) -> str:
    i, f = r["integrator"], r["realtime_factor"]
    return "\n".join([
        "plant integrator vs Radau (rtol 1e-8), 2 s closed loop:",
        f"  RMS position deviation   {i['rms_position_deviation_um']:.4f} um",
        f"  max position deviation   {i['max_position_deviation_um']:.4f} um",
        "in-process stepping (the in-process plant, lockstep, the daemon's tick):",
        f"  two axes, plant + the loop's tick   {f['two_axes_plant_plus_controller_rt_factor']:.1f}x real time",
        f"  one axis, plant only               {f['one_axis_plant_only_rt_factor']:.1f}x real time",
        f"  loop tick incl. plant, two axes (mean) {f['tick_with_plant_two_axes_mean_us']:.1f} us",
    ])


@benchmark("plant")
def plant_bench(opts: BenchOptions) -> dict:
    r = run()
    if not opts.as_json:
        print(format_report(r), flush=True)
    return r


if __name__ == "__main__":
    print(format_report(run()))
