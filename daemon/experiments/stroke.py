"""A full-stroke move out and back at the config's planning limits, on a given plant (lockstep).

What the planning limits must leave: a move planned at ``limits.velocity_m_per_s`` needs a
feed-forward current of about v/K_v plus friction and load terms; the rest up to the rated current
is all the feedback has. Run on every plant the law is certified for (``robustness_variants``) it
says how much current the worst of them leaves (tests/daemon/runtime/test_planning_headroom.py
checks it, ``python -m bench variants`` prints it).
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import hal
from daemon.config import DaemonConfig
from daemon.control.certificate import configured_plant_set
from daemon.runtime.daemon import Daemon
from daemon.runtime.events import TickEvent
from daemon.runtime.script import ScriptRunner, load_script
from daemon.systemd.logging import get_logger

# A quintic move peaks at 1.875 times its mean speed, so it lasts 1.875 * distance / v_max.
QUINTIC_PEAK_SPEED_RATIO = 1.875
SETTLE_S = 0.4
EDGE_MARGIN_M = 0.005  # inside the targets' soft-limit margin


@dataclass(frozen=True, slots=True)
class AxisStroke:
    peak_current_A: float
    rated_current_A: float
    travel_m: float
    final_error_m: float

    @property
    def peak_fraction(self) -> float:
        return self.peak_current_A / self.rated_current_A


@dataclass(frozen=True, slots=True)
class StrokeRun:
    lo_m: float
    hi_m: float
    axes: dict[str, AxisStroke]
    faults: list[tuple]
    in_position: int  # targets that came in position (of 2)
    script_ok: bool
    rows_lost: int


def _script(path: Path, lo_m: float, hi_m: float, t_out_s: float, t_back_s: float):
    path.write_text('[[step]]\nt_s = 0.01\ncmd = "enable"\n'
                    f'[[step]]\nt_s = {t_out_s}\ncmd = "move"\nid = "out"\n'
                    f'positions_m = {{ x = {hi_m}, y = {hi_m} }}\n'
                    f'[[step]]\nt_s = {t_back_s}\ncmd = "move"\nid = "back"\n'
                    f'positions_m = {{ x = {lo_m}, y = {lo_m} }}\n')
    return load_script(path)


def full_stroke(cfg: DaemonConfig, plant_set: Sequence[str] = ()) -> StrokeRun:
    """From mid-stroke out to the upper edge, then back over the whole stroke, on the embedded plant
    with ``plant_set`` (every axis), each move given its planned time and a settle."""
    lim = cfg.axes[next(iter(cfg.axes))].limits
    margin_m = cfg.targets.soft_limit_margin_m + EDGE_MARGIN_M
    lo_m, hi_m = lim.soft_min_m + margin_m, lim.soft_max_m - margin_m
    v_max = lim.velocity_m_per_s
    t_out = 0.05
    t_back = t_out + QUINTIC_PEAK_SPEED_RATIO * (hi_m - 0.5 * (lo_m + hi_m)) / v_max + SETTLE_S
    t_end = t_back + QUINTIC_PEAK_SPEED_RATIO * (hi_m - lo_m) / v_max + SETTLE_S
    options = {**cfg.hal.options, "plant_set": configured_plant_set(cfg) + list(plant_set)}
    run_cfg = cfg.model_copy(update={"hal": cfg.hal.model_copy(update={"backend": hal.in_process_plant(),
                                                                        "options": options})})
    d = Daemon(run_cfg)
    d.open()  # through hal.open_backend, as every caller
    loop = d.loop
    assert loop is not None  # open() made it
    with tempfile.TemporaryDirectory() as tmp:
        runner = ScriptRunner(_script(Path(tmp) / "stroke.toml", lo_m, hi_m, t_out, t_back), d,
                              get_logger("stroke"))
        try:
            runner.arm()
            runner.start()
            d.start_loop(until_s=t_end)
            deadline = time.monotonic() + 120.0  # lockstep runs ~10x real time; a hung loop must not hang us
            while d.loop_alive and time.monotonic() < deadline:
                time.sleep(0.01)
            rows, _, lost = loop.telemetry.read(0)
            recs, _, _ = loop.events.drain(0)
            cols = loop.telemetry.columns
        finally:
            runner.close()
            d.close()
    axes = {}
    for name, axis in cfg.axes.items():
        xd = rows[:, cols.index(f"{name}.desired_position_m")]
        x = rows[:, cols.index(f"{name}.position_m")]
        axes[name] = AxisStroke(peak_current_A=float(np.max(np.abs(rows[:, cols.index(f"{name}.current_A")]))),
                                rated_current_A=axis.valve.rated_current_mA * 1e-3,
                                travel_m=float(np.ptp(x)), final_error_m=float(xd[-1] - x[-1]))
    return StrokeRun(lo_m, hi_m, axes, [r for r in recs if r[0] == TickEvent.FAULT],
                     sum(1 for r in recs if r[0] == TickEvent.IN_POSITION),
                     all(r["ok"] for r in runner.results), lost)
