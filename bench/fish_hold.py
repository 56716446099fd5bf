"""The fish-target run of issue 14: the service's tick in real time against the emulator process, a
new target for both axes every 0.5-1 s, and every hold judged for a limit cycle.

``python -m bench fish-hold-pd --seconds 600`` (and ``fish-hold-afc``; by name only: too long for
``make bench``). The daemon's own loop (``ControlLoop`` through an ``experiment_session`` on the
``emulator`` backend, real time, the emulator process started for the run) runs the config's gains
for the law named; targets come through the loop's planner like a vision computer's. Targets: each
axis a step of 2-30 mm (random sign, seeded) inside [80, 220] mm, so that every move (planned at
the axis's limits, <= 0.24 s) leaves a hold of at least 0.26 s before the next target.

Per hold, over its last ``WINDOW_S`` (the move ended at least 60 ms before, settled): the position's
peak to peak in sensor counts, the valve current's peak to peak in mA, and the error at the hold's
end (x - target) in counts. Pass: p-p <= 2 counts and <= 1 mA, final error <= 2 counts (50 um), in
every hold of both axes. Figures, not asserts: they depend on the machine's load.

The loop's stale time-out is 100 ms here, not the service's 20 ms (``STALE_TIMEOUT_S``): this run is
about holds and limit cycles, and on the 2-core development VM the emulator process's samples
stopped for 21 and 33 ms once in each ten-minute run on a quiet machine, which ended both in
``sensor_stale`` 4-6 minutes in (2026-12-16). The tests whose subject is not staleness do the same
(tests/support/hil.py). The longest sample gap of the run is printed.
"""

from __future__ import annotations

import random
import time

import numpy as np

from bench import BenchOptions, benchmark

WINDOW_S = 0.1
MAX_PP_COUNTS = 2.0
MAX_PP_mA = 1.0
MAX_FINAL_COUNTS = 2.0
LO_M, HI_M = 0.08, 0.22
STALE_TIMEOUT_S = 0.1  # the module docstring says why
COUNT_M = 25e-6  # the position sensor's resolution (config/plant.toml [sensors])


def _targets(rng: random.Random, pos: dict[str, float]) -> dict[str, float]:
    out = {}
    for name, x in pos.items():
        step = rng.uniform(2e-3, 30e-3) * rng.choice((-1.0, 1.0))
        if not LO_M <= x + step <= HI_M:
            step = -step
        out[name] = round(x + step, 6)
    return out


def fish_hold(kind_name: str, opts: BenchOptions, hal_name: str = "emulator", seed: int = 11) -> dict:
    from daemon.config import load_config
    from daemon.control.controllers import ControllerKind
    from daemon.experiments.session import experiment_session
    from daemon.runtime.api import TargetRequest
    from daemon.runtime.faults import fault_message
    from daemon.runtime.mailbox import ApplyMove
    from daemon.runtime.states import AxisState
    from daemon.runtime.telemetry import HEAD_PIN, axis_column

    cfg = load_config(overrides=[f"axis_defaults.safety.stale_timeout_s={STALE_TIMEOUT_S}"])
    kind = ControllerKind(kind_name)
    axes = list(cfg.axes)
    rng = random.Random(seed)
    cols = [HEAD_PIN["t_s"]] + [axis_column(i, f) for i in range(len(axes)) for f in ("position_m", "current_A")]
    cols.append(axis_column(0, "observer_dt_s"))  # the interval between the samples a tick used
    chunks: list[np.ndarray] = []
    holds: list[tuple[float, float, dict[str, float]]] = []  # (t_end of move, t of next apply, target)
    refused: list[str] = []
    with experiment_session(cfg, hal_name, axes[0], seed=seed, start_m=0.15, kind=kind, realtime=True) as ses:
        ses.preflight()
        ring = ses.loop.telemetry
        pos = dict.fromkeys(axes, 0.15)  # every axis to the middle first
        pm = ses.planner.plan_target(TargetRequest("fish-0", pos), ses.clock.now_s() + 0.05, 0)
        assert isinstance(pm, ApplyMove), pm
        ses.post(pm)
        time.sleep(2.0)
        cursor = ring.written
        t0 = time.monotonic()
        k = 0
        last_end = None
        last_target = pos
        while time.monotonic() - t0 < opts.seconds:
            k += 1
            target = _targets(rng, last_target)
            t_apply = ses.clock.now_s() + cfg.loop.target_apply_margin_s
            pm = ses.planner.plan_target(TargetRequest(f"fish-{k}", target), t_apply, k)
            if not isinstance(pm, ApplyMove):
                refused.append(str(pm))
                time.sleep(0.5)
                continue
            ses.post(pm)
            wait_until = time.monotonic() + rng.uniform(0.5, 1.0)
            while time.monotonic() < wait_until:
                rows, cursor, lost = ring.read(cursor)
                if lost:
                    refused.append(f"{lost} telemetry rows lost")
                chunks.append(rows[:, cols].copy())
                time.sleep(0.05)
            if not (pm.done and pm.ok):  # not taken (late under load, refused): the axes hold the last target
                refused.append(f"fish-{k}: {pm.reason if pm.done else 'not served'}")
                continue
            if last_end is not None:
                holds.append((last_end, pm.t_apply_s, last_target))
            last_end = max(tr.t_end_s for tr in pm.trajectories)
            last_target = target
            if any(int(s.state) == int(AxisState.FAULT) for s in ses.loop.slots):
                break
        time.sleep(0.3)
        rows, cursor, _ = ring.read(cursor)
        chunks.append(rows[:, cols].copy())
        faults = [f"{s.name}: {fault_message(s.fault_code, s.fault_a, s.fault_b, s.fault_detail)}"
                  for s in ses.loop.slots
                  if int(s.state) == int(AxisState.FAULT)]
    data = np.concatenate(chunks)
    t = data[:, 0]
    per_axis = {}
    for i, name in enumerate(axes):
        x, cur = data[:, 1 + 2 * i], data[:, 2 + 2 * i]
        pp_c, pp_mA, fin_c = [], [], []
        failing: list[dict[str, float]] = []  # what a failed hold's window held, to say why
        skipped = 0
        for t_end, t_next, tgt in holds:
            lo = t_next - WINDOW_S
            if lo < t_end + 0.06:
                skipped += 1
                continue
            m = (t >= lo) & (t < t_next)
            if m.sum() < 0.5 * WINDOW_S / cfg.sample_period_s:
                skipped += 1
                continue
            pp_c.append((x[m].max() - x[m].min()) / COUNT_M)
            pp_mA.append((cur[m].max() - cur[m].min()) * 1e3)
            fin_c.append(abs(x[m][-1] - tgt[name]) / COUNT_M)
            if (pp_c[-1] > MAX_PP_COUNTS + 1e-6 or pp_mA[-1] > MAX_PP_mA or fin_c[-1] > MAX_FINAL_COUNTS + 1e-6) \
                    and len(failing) < 5:
                failing.append({"t_s": float(lo), "pp_counts": pp_c[-1], "pp_mA": pp_mA[-1], "final_counts": fin_c[-1],
                                "i_min_mA": float(cur[m].min() * 1e3), "i_max_mA": float(cur[m].max() * 1e3),
                                "ticks_at_0_mA": int(np.count_nonzero(cur[m] == 0.0))})
        if not pp_c:
            per_axis[name] = {"holds": 0, "skipped": skipped, "holds_passing": 0}
            continue
        a = np.array(pp_c), np.array(pp_mA), np.array(fin_c)
        ok = (a[0] <= MAX_PP_COUNTS + 1e-6) & (a[1] <= MAX_PP_mA) & (a[2] <= MAX_FINAL_COUNTS + 1e-6)
        per_axis[name] = {
            "holds": int(len(a[0])), "skipped": skipped, "holds_passing": int(ok.sum()),
            "pp_counts_max": float(a[0].max()), "pp_counts_p99": float(np.percentile(a[0], 99)),
            "pp_mA_max": float(a[1].max()), "pp_mA_p99": float(np.percentile(a[1], 99)),
            "final_error_counts_max": float(a[2].max()), "final_error_counts_mean": float(a[2].mean()),
            "failing": failing,
        }
    result = {"law": kind.value, "seconds": opts.seconds, "targets": len(holds) + 1, "refused": refused,
              "faults": faults, "axes": per_axis, "stale_timeout_s": STALE_TIMEOUT_S,
              "run_s": float(t[-1] - t[0]) if t.size else 0.0,
              "longest_sample_interval_s": float(data[:, -1].max()) if t.size else 0.0,
              "pass": all(0 < v["holds_passing"] == v["holds"] for v in per_axis.values()) and not faults}
    if not opts.as_json:
        print(f"fish-hold {kind.value.upper()}, {result['run_s']:.0f} of {opts.seconds:.0f} s real time, "
              f"{len(holds) + 1} targets, faults {faults}, refused {len(refused)}: "
              f"{'PASS' if result['pass'] else 'FAIL'}; longest sample interval "
              f"{result['longest_sample_interval_s'] * 1e3:.1f} ms (stale time-out {STALE_TIMEOUT_S * 1e3:.0f} ms)")
        for name, v in per_axis.items():
            if not v["holds"]:
                print(f"  {name}: no hold to judge")
                continue
            print(f"  {name}: {v['holds_passing']}/{v['holds']} holds pass; hold p-p max {v['pp_counts_max']:.0f} "
                  f"counts (p99 {v['pp_counts_p99']:.0f}), current p-p max {v['pp_mA_max']:.2f} mA "
                  f"(p99 {v['pp_mA_p99']:.2f}); final error max {v['final_error_counts_max']:.0f} counts "
                  f"(mean {v['final_error_counts_mean']:.2f})", flush=True)
            for f in v["failing"]:
                print(f"    failed at t {f['t_s']:.2f} s: p-p {f['pp_counts']:.0f} counts, {f['pp_mA']:.2f} mA "
                      f"(current {f['i_min_mA']:.2f}..{f['i_max_mA']:.2f} mA; {f['ticks_at_0_mA']} ticks at "
                      f"exactly 0 mA, where the rest guard probes), final {f['final_counts']:.0f} counts")
    return result


@benchmark("fish-hold-pd", default=False)
def fish_hold_pd(opts: BenchOptions) -> dict:
    return fish_hold("pd", opts)


@benchmark("fish-hold-afc", default=False)
def fish_hold_afc(opts: BenchOptions) -> dict:
    return fish_hold("afc", opts)
