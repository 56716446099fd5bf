"""Scripted moves on a given plant (lockstep, the embedded plant): the runs behind the variant checks.

``run_moves`` runs the daemon itself (``Daemon``, the one tick, the planner, supervision) through
a timed script of moves on the embedded plant with ``plant_set`` on every axis, each move given its
planned duration and a dwell, and returns every telemetry row and event. Two uses:

- ``full_stroke``: out to the upper edge and back over the whole stroke at the config's planning
  limits. A move planned at ``limits.velocity_m_per_s`` needs a feed-forward current of about
  v/K_v plus friction and load terms; the rest up to the rated current is all the feedback has.
  Run on every plant the law is certified for (``robustness_variants``) it says how much current
  the worst of them leaves (tests/daemon/runtime/test_planning_headroom.py checks it, ``python -m
  bench variants`` prints it).
- the in-position checks after moves of several sizes (tests/daemon/runtime/test_holds_in_position.py,
  ``python -m bench stick-recovery``).
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import hal
from daemon.config import DaemonConfig
from daemon.control.certificate import configured_plant_set
from daemon.control.trajectory import rest_to_rest_duration_s
from daemon.runtime.daemon import Daemon
from daemon.runtime.events import TickEvent
from daemon.runtime.script import ScriptRunner, load_script
from daemon.systemd.logging import get_logger

EDGE_MARGIN_M = 0.005  # inside the targets' soft-limit margin
STROKE_SETTLE_S = 0.4
_T0_S = 0.05  # the first move's start (the axes are enabled at 0.01 s)


@dataclass(frozen=True, slots=True)
class MovesRun:
    rows: np.ndarray  # every tick's telemetry row
    columns: tuple[str, ...]
    events: list[tuple]
    starts_s: list[float]  # each move's start on the loop's clock; the last entry is the run's end
    lost: int  # telemetry rows lost (0 in lockstep unless the ring is too small)
    script_ok: bool
    resolution_m: dict[str, float]  # each axis's sensor count

    def col(self, name: str) -> np.ndarray:
        return self.rows[:, self.columns.index(name)]

    def of_kind(self, kind: TickEvent) -> list[tuple]:
        return [r for r in self.events if r[0] == kind]


def stroke_edges_m(cfg: DaemonConfig) -> tuple[float, float]:
    """The lowest and highest target a move may take, a little inside the soft-limit margin."""
    lim = cfg.axes[next(iter(cfg.axes))].limits
    margin_m = cfg.targets.soft_limit_margin_m + EDGE_MARGIN_M
    return lim.soft_min_m + margin_m, lim.soft_max_m - margin_m


def settle_moves(cfg: DaemonConfig) -> tuple[float, list[dict[str, float]]]:
    """Mid-stroke, and moves of several sizes both ways: on x half stroke out, full stroke back,
    2 mm out; on y 20 mm out, 2 mm back, 18 mm back (each followed by a hold)."""
    lo_m, hi_m = stroke_edges_m(cfg)
    mid_m = 0.5 * (lo_m + hi_m)
    return mid_m, [{"x": hi_m, "y": mid_m + 0.02}, {"x": lo_m, "y": mid_m + 0.018}, {"x": lo_m + 0.002, "y": mid_m}]


def run_moves(cfg: DaemonConfig, plant_set: Sequence[str], moves: Sequence[Mapping[str, float]],
              start_m: Mapping[str, float], dwell_s: float) -> MovesRun:
    """Enable, then each move of ``moves`` (axis -> target) from ``start_m``, each given the planned
    duration of its longest axis plus ``dwell_s``, on the embedded plant with ``plant_set``."""
    lim = cfg.axes[next(iter(cfg.axes))].limits
    text = '[[step]]\nt_s = 0.01\ncmd = "enable"\n'
    t_s, prev, starts = _T0_S, dict(start_m), []
    for k, mv in enumerate(moves):
        pos = ", ".join(f"{a} = {x!r}" for a, x in mv.items())
        text += f'[[step]]\nt_s = {t_s!r}\ncmd = "move"\nid = "m{k}"\npositions_m = {{ {pos} }}\n'
        starts.append(t_s)
        t_s += max(rest_to_rest_duration_s(mv[a] - prev[a], lim.velocity_m_per_s, lim.accel_m_per_s2)
                   for a in mv) + dwell_s
        prev.update(mv)
    starts.append(t_s)
    options = {**cfg.hal.options, "plant_set": configured_plant_set(cfg) + list(plant_set)}
    run_cfg = cfg.model_copy(update={"hal": cfg.hal.model_copy(update={"backend": hal.in_process_plant(),
                                                                        "options": options})})
    d = Daemon(run_cfg)
    d.open()  # through hal.open_backend, as every caller
    loop = d.loop
    assert loop is not None  # open() made it
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "moves.toml"
        path.write_text(text)
        runner = ScriptRunner(load_script(path), d, get_logger("moves"))
        try:
            runner.arm()
            runner.start()
            d.start_loop(until_s=t_s)
            deadline = time.monotonic() + 120.0  # lockstep runs ~10x real time; a hung loop must not hang us
            while d.loop_alive and time.monotonic() < deadline:
                time.sleep(0.01)
            rows, _, lost = loop.telemetry.read(0)
            recs, _, _ = loop.events.drain(0)
            resolution = {a: loop.backend.calibration(a).position_resolution_m for a in cfg.axes}
        finally:
            runner.close()
            d.close()
    return MovesRun(rows, tuple(loop.telemetry.columns), recs, starts, lost,
                    all(r["ok"] for r in runner.results), resolution)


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


def full_stroke(cfg: DaemonConfig, plant_set: Sequence[str] = ()) -> StrokeRun:
    """From mid-stroke out to the upper edge, then back over the whole stroke, every axis."""
    lo_m, hi_m = stroke_edges_m(cfg)
    mid_m = 0.5 * (lo_m + hi_m)
    run = run_moves(cfg, plant_set, [dict.fromkeys(cfg.axes, hi_m), dict.fromkeys(cfg.axes, lo_m)],
                    dict.fromkeys(cfg.axes, mid_m), STROKE_SETTLE_S)
    axes = {}
    for name, axis in cfg.axes.items():
        xd, x = run.col(f"{name}.desired_position_m"), run.col(f"{name}.position_m")
        axes[name] = AxisStroke(peak_current_A=float(np.max(np.abs(run.col(f"{name}.current_A")))),
                                rated_current_A=axis.valve.rated_current_mA * 1e-3,
                                travel_m=float(np.ptp(x)), final_error_m=float(xd[-1] - x[-1]))
    return StrokeRun(lo_m, hi_m, axes, run.of_kind(TickEvent.FAULT), len(run.of_kind(TickEvent.IN_POSITION)),
                     run.script_ok, run.lost)
