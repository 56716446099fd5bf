"""The paper's experiment (section VII): the same quintic move with the PD and the acceleration-
feedback controller, compared with eq. 33.

Velocity error: on a backend with ground truth (the emulator) against the plant's true velocity;
otherwise against an off-line, delay-free differentiator of the measured position, as the paper did.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from daemon.config import DaemonConfig
from daemon.control.controllers import ControlGains, ControllerKind
from daemon.control.metrics import TrackingMetrics, tracking_metrics
from daemon.experiments.offline import zero_phase_derivative
from daemon.experiments.record import Recording
from daemon.experiments.runner import MovePlan, hal_options, open_backend, run_move


@dataclass(frozen=True, slots=True)
class ControllerRun:
    kind: ControllerKind
    recording: Recording
    metrics: TrackingMetrics


def velocity_of(rec: Recording, dt_s: float) -> np.ndarray:
    v = rec["true_v"]
    return v if np.all(np.isfinite(v)) else zero_phase_derivative(rec["x"], dt_s)


def metrics_of(rec: Recording, cfg: DaemonConfig, plan: MovePlan) -> TrackingMetrics:
    e = cfg.experiments.compare
    t = rec["t"]
    t_move = t[0] + plan.hold_before_s
    window = (t_move, t_move + plan.duration_s + e.settle_window_s)
    return tracking_metrics(t, rec["x"], rec["x_d"], velocity_of(rec, cfg.sample_period_s), rec["v_d"],
                            rec["current"], window, e.max_lag_s)


def run_one(cfg: DaemonConfig, kind: ControllerKind, hal_name: str, plant_set: Sequence[str] = (),
            gains: ControlGains | None = None, plan: MovePlan | None = None) -> ControllerRun:
    e = cfg.experiments.compare
    plan = plan or MovePlan.from_experiment(e)
    if hal_name == "can":  # the can backend <-> the emulator's CAN face, in lockstep (can_process.py)
        from daemon.experiments.can_process import run_can_move

        rec = run_can_move(cfg, kind, plant_set, gains, plan)
    elif hal_name == "emulator":
        rec = _run_emulator(cfg, kind, plant_set, gains, plan)
    else:
        backend = open_backend(cfg, hal_name, hal_options(cfg, hal_name, plant_set, e.seed, plan.start_m))
        try:
            rec = run_move(cfg, e.axis, kind, plan, backend, gains)
        finally:
            backend.close()
    return ControllerRun(kind, rec, metrics_of(rec, cfg, plan))


def _run_emulator(cfg: DaemonConfig, kind: ControllerKind, plant_set: Sequence[str],
                  gains: ControlGains | None, plan: MovePlan) -> Recording:
    """The move through the emulator process, in lockstep, with ground truth over TRUTH frames.

    With ``host``/``port`` in the config's emulator options, that (already running) emulator is
    used: its plant's seed and initial position are its own, and the approach-and-settle phase of
    ``run_move`` brings the axis to the start. Otherwise an emulator process is started on
    loopback with the plant the ``embedded`` backend would build from the same options (seed,
    plant config and overrides, initial position), and always stopped afterwards.
    """
    from daemon.experiments.emulator_process import PLANT_OPTIONS, emulator_process

    e = cfg.experiments.compare
    opts = {k: v for k, v in hal_options(cfg, "emulator", plant_set, e.seed, plan.start_m).items()
            if k not in PLANT_OPTIONS}
    opts.setdefault("lockstep", True)
    opts.setdefault("timeout_ms", 2000.0)  # lockstep reply time-out: generous on a loaded machine
    if "host" in opts or "port" in opts:
        return _run_on(cfg, kind, plan, opts, gains)
    plant = hal_options(cfg, "embedded", plant_set, e.seed, plan.start_m)
    with emulator_process(list(cfg.axes), seed=plant.get("seed"), plant_set=plant.get("plant_set", ()),
                          plant_config=plant.get("plant_config"),
                          initial_position_m=plant.get("initial_position_m"),
                          lockstep=bool(opts["lockstep"])) as proc:
        opts.update(host=proc.host, port=proc.port)
        return _run_on(cfg, kind, plan, opts, gains)


def _run_on(cfg: DaemonConfig, kind: ControllerKind, plan: MovePlan, opts: dict,
            gains: ControlGains | None) -> Recording:
    backend = open_backend(cfg, "emulator", opts)
    try:
        rec = run_move(cfg, cfg.experiments.compare.axis, kind, plan, backend, gains)
        status = backend.control("status")  # type: ignore[attr-defined]
    finally:
        backend.close()
    trips = status.get("counters", {}).get("watchdog_trips", 0)
    if trips:
        raise RuntimeError(f"emulator valve watchdog tripped {trips} time(s) during the move "
                           "(client stalled in wall time): the recording is not the commanded one")
    return rec


def compare(cfg: DaemonConfig, hal_name: str, plant_set: Sequence[str] = ()) -> dict[ControllerKind, ControllerRun]:
    """Both controllers on the same move, each from a freshly opened backend with the same seed."""
    return {k: run_one(cfg, k, hal_name, plant_set) for k in (ControllerKind.PD, ControllerKind.AFC)}


def summary(runs: dict[ControllerKind, ControllerRun]) -> dict[str, object]:
    pd, afc = runs[ControllerKind.PD].metrics, runs[ControllerKind.AFC].metrics
    return {
        "pd": pd.as_dict(),
        "afc": afc.as_dict(),
        "ratio_pos": pd.rms_position_m / afc.rms_position_m,
        "ratio_vel": pd.rms_velocity_m_per_s / afc.rms_velocity_m_per_s,
    }


def format_table(s: dict[str, object]) -> str:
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
    from daemon.experiments.plots import compare_plots

    paths = write_recordings(runs, out, "compare")
    paths += compare_plots(runs, cfg, out)
    return paths
