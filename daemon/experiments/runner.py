"""Run one quintic move on one axis through a lockstep HAL backend and record it.

This is the experiments' own lockstep loop: read, step, write, once per sample period, with the
trajectory evaluated on the backend's (simulated) clock. Other configured axes are held where they
are, so a multi-axis backend is exercised the way the daemon will drive it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import hal
from hal import HalBackend, ValveCommand

from daemon.config import CompareExperiment, DaemonConfig
from daemon.control.axis import AxisControl
from daemon.control.controllers import ControlGains, ControllerKind
from daemon.experiments.record import Recording


@dataclass(frozen=True, slots=True)
class MovePlan:
    start_m: float
    target_m: float
    duration_s: float
    hold_before_s: float
    hold_after_s: float

    @property
    def total_s(self) -> float:
        return self.hold_before_s + self.duration_s + self.hold_after_s

    @classmethod
    def from_experiment(cls, e: CompareExperiment) -> MovePlan:
        return cls(e.start_m, e.start_m + e.distance_m, e.duration_s, e.hold_before_s, e.hold_after_s)


def hal_options(cfg: DaemonConfig, backend: str, plant_set: Sequence[str], seed: int,
                start_m: float | None) -> dict[str, Any]:
    opts: dict[str, Any] = dict(cfg.hal.options) if backend == cfg.hal.backend else {}
    if plant_set:
        opts["plant_set"] = list(opts.get("plant_set", [])) + list(plant_set)
    opts["seed"] = seed
    if start_m is not None:
        opts["initial_position_m"] = start_m
    return opts


def open_backend(cfg: DaemonConfig, backend: str, options: Mapping[str, Any]) -> HalBackend:
    b = hal.create(backend, list(cfg.axes), options, cfg.sample_period_s)
    b.open()
    return b


def truth_of(backend: HalBackend, index: int):
    """A callable returning the plant's ground truth (x, v, a, friction, spool), or None.

    The embedded backend exposes its plants (``.plants``); the emulator backend has none, but its
    ``subscribe_truth()`` returns per-axis ``TruthSample`` objects that ``read()`` (and a lockstep
    ``write()``) update in place with the TRUTH frame of the same instant as the SENSOR frame.
    """
    plants = getattr(backend, "plants", None)
    if plants is None:
        subscribe = getattr(backend, "subscribe_truth", None)
        if subscribe is None:
            return None
        plants = subscribe()
        if not plants:
            return None
    p = plants[index]
    return lambda: (p.position_m, p.velocity_m_per_s, p.acceleration_m_per_s2, p.friction_N, p.spool)


def run_move(cfg: DaemonConfig, axis_name: str, kind: ControllerKind, plan: MovePlan, backend: HalBackend,
             gains: ControlGains | None = None, settle_s: float = 0.3) -> Recording:
    """Hold at the start, move, hold; every axis other than ``axis_name`` holds its position.

    Before recording, the axis is brought to ``plan.start_m`` (if the backend does not start it
    there) and left ``settle_s`` to come to rest, so both controllers start from the same state.
    """
    if not backend.lockstep:
        raise hal.HalConfigError(f"experiments need a lockstep backend; {backend.name!r} is not")
    dt = cfg.sample_period_s
    axes = [AxisControl(name, cfg.axes[name], dt, kind) for name in cfg.axes]
    idx = list(cfg.axes).index(axis_name)
    ax = axes[idx]
    if gains is not None:
        ax.set_gains(gains)
    commands = [ValveCommand(name) for name in cfg.axes]
    samples = backend.read()
    for a, s in zip(axes, samples):
        a.start(s, s.t_s)

    def tick() -> None:
        ss = backend.read()
        for a, s, c in zip(axes, ss, commands):
            c.current_A = a.step(s, s.t_s)
            c.seq += 1
        backend.write(commands)

    # Approach and settle (not recorded).
    t0 = samples[idx].t_s
    if abs(samples[idx].position_m - plan.start_m) > 1e-4:
        seg = ax.move_to(plan.start_m, t0)
        t0 = seg.t_end_s
    while backend.read()[idx].t_s < t0 + settle_s:
        tick()
    n = int(round(plan.total_s / dt)) + 1
    rec = Recording(n)
    t_move = backend.read()[idx].t_s + plan.hold_before_s
    moved = False
    truth = truth_of(backend, idx)
    for _ in range(n):
        s = backend.read()[idx]
        if not moved and s.t_s >= t_move - 0.5 * dt:
            ax.move_to(plan.target_m, s.t_s, plan.duration_s)
            moved = True
        tv = truth() if truth is not None else None  # the plant at the sample instant
        p_h, p_r = s.p_head_Pa, s.p_rod_Pa
        tick()
        # What the controller saw and commanded at that tick.
        rec.add(ax.t_s, ax, p_h, p_r, tv)
    return rec
