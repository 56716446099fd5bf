"""The tracking comparison on a move that nearly spans the allowed travel (paper section VII, Fig. 20).

"With the new desired trajectory, the piston reaches within 1.27 mm of the limits of the motion. A
longer transition time has been used in this experiment, to prevent exceeding the maximum achievable
speed." Here: a rest-to-rest quintic from ``approach_m`` above the lower soft limit to ``approach_m``
below the upper one, with the transition time the axis's velocity and acceleration limits require
(a quintic over D in T peaks at 1.875 D/T, so T >= 1.875 D / v_max), and never shorter than the
compare move's. Both controllers run it from a freshly opened backend with the same seed, through
``runner.run_move`` (the daemon's control loop, as for the compare experiment), and are compared
with eq. 33.

Near the ends one chamber's oil column is short and stiff and the other long, so the hydraulic
natural frequency and the valve's pressure drops differ most from mid-stroke: the "increased
nonlinear behaviour" the paper wanted to see.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, TypedDict

import numpy as np

from daemon.config import DaemonConfig, NearLimitExperiment
from daemon.control.controllers import ControllerKind
from daemon.control.trajectory import rest_to_rest_duration_s
from daemon.experiments.compare import ControllerRun, metrics_of, write_recordings
from daemon.experiments.runner import MovePlan, run_move
from daemon.experiments.session import ExperimentRefused, Progress, experiment_session, require_inside


def plan(cfg: DaemonConfig, s: NearLimitExperiment) -> tuple[MovePlan, dict[str, float]]:
    """The move, or ``ExperimentRefused`` when it cannot be run inside the axis's limits."""
    if s.axis not in cfg.axes:
        raise ExperimentRefused(f"axis {s.axis!r} is not configured (axes: {', '.join(cfg.axes)})")
    axis = cfg.axes[s.axis]
    lim = axis.limits
    start, target = lim.soft_min_m + s.approach_m, lim.soft_max_m - s.approach_m
    if not target > start:
        raise ExperimentRefused(f"axis {s.axis}: approach_m {s.approach_m * 1e3:.2f} mm leaves no travel between the "
                                f"soft limits [{lim.soft_min_m * 1e3:.2f}, {lim.soft_max_m * 1e3:.2f}] mm")
    require_inside(s.axis, axis, start, target, "the near-limit move")
    t_min = rest_to_rest_duration_s(target - start, lim.velocity_m_per_s, lim.accel_m_per_s2)
    base = cfg.experiments.compare.duration_s
    if s.duration_s is not None and s.duration_s < t_min:
        raise ExperimentRefused(
            f"axis {s.axis}: a {(target - start) * 1e3:.1f} mm move in {s.duration_s:.3f} s would peak at "
            f"{1.875 * (target - start) / s.duration_s:.3f} m/s, above the velocity limit {lim.velocity_m_per_s} m/s "
            f"(or the acceleration limit {lim.accel_m_per_s2} m/s^2); it needs at least {t_min:.3f} s")
    duration = s.duration_s if s.duration_s is not None else max(t_min, base)
    info = {"start_m": start, "target_m": target, "distance_m": target - start, "duration_s": duration,
            "shortest_duration_s": t_min, "compare_duration_s": base,
            "peak_velocity_m_per_s": 1.875 * (target - start) / duration}
    return MovePlan(start, target, duration, s.hold_before_s, s.hold_after_s), info


def _cfg_for(cfg: DaemonConfig, s: NearLimitExperiment) -> DaemonConfig:
    """The config with the compare section pointed at this experiment's axis, seed and metric window
    (``runner``/``compare`` read those from there)."""
    c = cfg.experiments.compare.model_copy(update={"axis": s.axis, "seed": s.seed,
                                                   "settle_window_s": s.settle_window_s, "max_lag_s": s.max_lag_s})
    return cfg.model_copy(update={"experiments": cfg.experiments.model_copy(update={"compare": c})})


def run(cfg: DaemonConfig, s: NearLimitExperiment, hal_name: str, plant_set: Sequence[str] = (),
        quiet: bool = False, realtime: bool = False
        ) -> tuple[dict[ControllerKind, ControllerRun], MovePlan, dict[str, float]]:
    mplan, info = plan(cfg, s)
    ncfg = _cfg_for(cfg, s)
    runs: dict[ControllerKind, ControllerRun] = {}
    for kind in (ControllerKind.PD, ControllerKind.AFC):
        progress = Progress(f"near-limit {s.axis} {kind.value.upper()}", mplan.total_s, quiet)
        progress(0.0, f"{info['start_m'] * 1e3:.2f} -> {info['target_m'] * 1e3:.2f} mm in {mplan.duration_s:.3f} s",
                 force=True)
        with experiment_session(ncfg, hal_name, s.axis, plant_set=plant_set, seed=s.seed,
                                start_m=mplan.start_m, kind=kind, realtime=realtime) as ses:
            rec = run_move(ses, mplan)
        runs[kind] = ControllerRun(kind, rec, metrics_of(rec, ncfg, mplan))
        m = runs[kind].metrics
        progress.done(f"eq. 33 RMS {m.rms_position_m * 1e3:.4f} mm, lag {m.lag_s * 1e3:.0f} ms")
    return runs, mplan, info


class NearLimitSummary(TypedDict):
    """The JSON summary of ``experiment near-limit`` (keys in the order written)."""
    experiment: str
    axis: str
    hal: str
    settings: dict[str, Any]
    move: dict[str, float]  # plan()'s info
    pd: dict[str, float]  # TrackingMetrics and how near the limits it came (left_soft_limits: a bool)
    afc: dict[str, float]
    ratio_pos: float
    ratio_vel: float


def summary(cfg: DaemonConfig, s: NearLimitExperiment, hal_name: str, runs: dict[ControllerKind, ControllerRun],
            info: dict[str, float]) -> NearLimitSummary:
    axis = cfg.axes[s.axis]
    lim = axis.limits
    by_kind: dict[str, dict[str, float]] = {}
    for kind, r in runs.items():
        x = r.recording["x"]
        d = r.metrics.as_dict()
        d.update(closest_to_lower_soft_limit_m=float(x.min() - lim.soft_min_m),
                 closest_to_upper_soft_limit_m=float(lim.soft_max_m - x.max()),
                 closest_to_stroke_ends_m=float(min(x.min(), axis.mechanics.stroke_m - x.max())),
                 left_soft_limits=bool(x.min() < lim.soft_min_m or x.max() > lim.soft_max_m),
                 saturated_fraction=float(np.mean(np.abs(r.recording["current"]) >=
                                                  0.999 * axis.valve.rated_current_mA * 1e-3)))
        by_kind[kind.value] = d
    pd, afc = runs[ControllerKind.PD].metrics, runs[ControllerKind.AFC].metrics
    return {"experiment": "near-limit", "axis": s.axis, "hal": hal_name, "settings": s.model_dump(), "move": info,
            "pd": by_kind["pd"], "afc": by_kind["afc"],  # run() runs PD first, so the order is as before
            "ratio_pos": pd.rms_position_m / afc.rms_position_m,
            "ratio_vel": pd.rms_velocity_m_per_s / afc.rms_velocity_m_per_s}


def format_summary(sm: NearLimitSummary) -> str:
    from daemon.experiments.compare import format_table

    mv = sm["move"]
    lines = [f"near-limit, axis {sm['axis']} (HAL {sm['hal']}): quintic {mv['start_m'] * 1e3:.2f} -> "
             f"{mv['target_m'] * 1e3:.2f} mm in {mv['duration_s']:.3f} s (the compare move takes "
             f"{mv['compare_duration_s']:.3f} s; the limits need >= {mv['shortest_duration_s']:.3f} s), "
             f"peak {mv['peak_velocity_m_per_s']:.3f} m/s",
             format_table({"pd": sm["pd"], "afc": sm["afc"],
                           "ratio_pos": sm["ratio_pos"], "ratio_vel": sm["ratio_vel"]})]
    for k in ("pd", "afc"):
        d = sm[k]
        lines.append(f"  {k.upper()}: closest to the soft limits {d['closest_to_lower_soft_limit_m'] * 1e3:.3f} / "
                     f"{d['closest_to_upper_soft_limit_m'] * 1e3:.3f} mm "
                     f"(stroke ends {d['closest_to_stroke_ends_m'] * 1e3:.2f} mm)"
                     f"{'  ** left the soft limits' if d['left_soft_limits'] else ''}, current at its limit "
                     f"{100 * d['saturated_fraction']:.1f} % of the time")
    return "\n".join(lines)


def write_outputs(cfg: DaemonConfig, s: NearLimitExperiment, runs: dict[ControllerKind, ControllerRun],
                  sm: NearLimitSummary, out: Path) -> list[Path]:
    from daemon.experiments import plots
    from daemon.experiments.outputs import write_summary

    paths = write_recordings(runs, out, f"near-limit_{s.axis}")
    paths += plots.near_limit_plots(runs, cfg.axes[s.axis], s.axis, cfg.sample_period_s, sm, out)
    paths.append(write_summary(sm, out, "near-limit", s.axis, paths))
    return paths
