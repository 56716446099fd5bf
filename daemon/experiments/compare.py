"""The paper's experiment (section VII): the same quintic move with the PD and the acceleration-
feedback controller, compared with eq. 33.

Velocity error: on a backend with ground truth (an emulated plant, in lockstep) against the plant's
true velocity; otherwise against an off-line, delay-free differentiator of the measured position, as
the paper did. Both moves run through the daemon's control loop (``runner.run_move``), with its full
supervision: a fault aborts the run (``ExperimentAborted``).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TypedDict

from daemon.config import DaemonConfig
from daemon.control.controllers import ControlGains, ControllerKind
from daemon.control.metrics import TrackingMetrics, tracking_metrics
from daemon.experiments.controller_run import ControllerRun, velocity_of
from daemon.experiments.plots import compare_plots
from daemon.experiments.record import Recording
from daemon.experiments.runner import MovePlan, run_move
from daemon.experiments.session import experiment_session


def metrics_of(rec: Recording, cfg: DaemonConfig, plan: MovePlan) -> TrackingMetrics:
    e = cfg.experiments.compare
    t = rec["t"]
    t_move = t[0] + plan.hold_before_s
    window = (t_move, t_move + plan.duration_s + e.settle_window_s)
    return tracking_metrics(t, rec["x"], rec["x_d"], velocity_of(rec, cfg.sample_period_s), rec["v_d"],
                            rec["current"], window, e.max_lag_s)


def run_one(cfg: DaemonConfig, kind: ControllerKind, hal_name: str, plant_set: Sequence[str] = (),
            gains: ControlGains | None = None, plan: MovePlan | None = None, realtime: bool = False) -> ControllerRun:
    """One controller on the move, from a freshly opened backend (its emulator started for the run if
    it needs one), through the daemon's control loop."""
    e = cfg.experiments.compare
    plan = plan or MovePlan.from_experiment(e)
    with experiment_session(cfg, hal_name, e.axis, plant_set=plant_set, seed=e.seed, start_m=plan.start_m,
                            keep_configured_start=False, kind=kind, realtime=realtime) as ses:
        rec = run_move(ses, plan, gains, fresh_sample_first=False)
    return ControllerRun(kind, rec, metrics_of(rec, cfg, plan))


def compare(cfg: DaemonConfig, hal_name: str, plant_set: Sequence[str] = (),
            realtime: bool = False) -> dict[ControllerKind, ControllerRun]:
    """Both controllers on the same move, each from a freshly opened backend with the same seed."""
    return {k: run_one(cfg, k, hal_name, plant_set, realtime=realtime) for k in (ControllerKind.PD, ControllerKind.AFC)}


class CompareSummary(TypedDict):
    """The JSON summary of ``experiment compare``: each controller's TrackingMetrics and the ratios."""
    pd: dict[str, float]
    afc: dict[str, float]
    ratio_pos: float  # PD / AFC, eq. 33's RMS position error
    ratio_vel: float


def summary(runs: dict[ControllerKind, ControllerRun]) -> CompareSummary:
    pd, afc = runs[ControllerKind.PD].metrics, runs[ControllerKind.AFC].metrics
    return {
        "pd": pd.as_dict(),
        "afc": afc.as_dict(),
        "ratio_pos": pd.rms_position_m / afc.rms_position_m,
        "ratio_vel": pd.rms_velocity_m_per_s / afc.rms_velocity_m_per_s,
    }


def format_table(s: CompareSummary) -> str:
    rows = [
        ("RMS position error, lag-compensated (eq. 33)", "rms_position_m", 1e3, "mm"),
        ("  lag found", "lag_s", 1e3, "ms"),
        ("RMS velocity error, same shift", "rms_velocity_m_per_s", 1e3, "mm/s"),
        ("RMS position error, unshifted", "rms_position_unshifted_m", 1e3, "mm"),
        ("RMS velocity error, unshifted", "rms_velocity_unshifted_m_per_s", 1e3, "mm/s"),
        ("peak |position error|, unshifted", "max_abs_position_error_m", 1e3, "mm"),
        ("peak |current|", "peak_current_A", 1e3, "mA"),
    ]
    pd, afc = s["pd"], s["afc"]
    out = [f"{'':48s}{'PD':>12s}{'AFC':>12s}   unit"]
    for label, key, scale, unit in rows:
        out.append(f"{label:48s}{pd[key] * scale:12.4f}{afc[key] * scale:12.4f}   {unit}")
    out.append(f"{'ratio PD/AFC, position (paper: 1.69)':48s}{s['ratio_pos']:12.3f}")
    out.append(f"{'ratio PD/AFC, velocity (paper: 2.36)':48s}{s['ratio_vel']:12.3f}")
    return "\n".join(out)


def write_recordings(runs: dict[ControllerKind, ControllerRun], out: Path, stem: str) -> list[Path]:
    """Each controller's recording as ``<stem>_<kind>.csv`` and ``.mcap`` in ``out`` (created if missing)."""
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for kind, run in runs.items():
        paths += run.recording.write_csv(out / f"{stem}_{kind.value}.csv")
    return paths


def write_outputs(runs: dict[ControllerKind, ControllerRun], cfg: DaemonConfig, out: Path) -> list[Path]:

    paths = write_recordings(runs, out, "compare")
    paths += compare_plots(runs, cfg, out)
    return paths
