"""The paper's experiment (section VII): the same quintic move with the PD and the acceleration-
feedback controller, compared with eq. 33.

Three laws run each move (issue 14, "a fair comparison"):

- ``afc``: the service's acceleration-feedback law, as configured ([axis_defaults.afc]);
- ``pd``: the best certified PD of equal search effort ([axis_defaults.pd]), given the *same*
  feed-forward and the same i_c: the controller section's feed-forward, plus the AFC's own a_d
  term K3*a_d as acceleration feed-forward (K3 (a_d - acc_hat) is feed-forward and feedback at once;
  only the feedback half is the AFC's to claim);
- ``pd_table2``: the paper's Table II PD (K1 1e4 mA/m, K2 110 mA/(m/s)) with that same feed-forward.

Moves (``compare_moves``): ``paper`` ([experiments.compare]), ``demanding`` (a second, longer move the
other way whose ideal eq. 32 response, omega_n 100 rad/s and zeta 0.7, has the paper's 0.047 mm by
eq. 33) and ``near-limit`` (``near_limit.plan``, the paper's Fig. 20 move).

Velocity error: on a backend with ground truth (an emulated plant, in lockstep) against the plant's
true velocity; otherwise against an off-line, delay-free differentiator of the measured position, as
the paper did. Every move runs through the daemon's control loop (``runner.run_move``), with its full
supervision: a fault aborts the run (``ExperimentAborted``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import TypedDict

from daemon.config import DaemonConfig
from daemon.control.controllers import ControlGains, ControllerKind
from daemon.control.gains import control_gains
from daemon.control.metrics import TrackingMetrics, time_to_in_position, tracking_metrics
from daemon.experiments.controller_run import ControllerRun, velocity_of
from daemon.experiments.plots import compare_plots
from daemon.experiments.record import Recording
from daemon.experiments.runner import MovePlan, run_move
from daemon.experiments.session import experiment_session

#: The laws every compare runs, in the order of the table.
LAWS = ("afc", "pd", "pd_table2")
#: Paper Table II PD, mA/m and mA/(m/s).
TABLE2_PD_mA = (1.0e4, 110.0)
#: "In position" for the compare's settling time: 0.1 mm (issue 14), four 25 um sensor counts.
IN_POSITION_TOLERANCE_M = 1.0e-4
SENSOR_COUNT_M = 25.0e-6  # the position sensor's resolution (paper: Temposonics, 0.025 mm)


def law_gains(cfg: DaemonConfig, law: str, axis_name: str | None = None) -> tuple[ControllerKind, ControlGains]:
    """The kind and the gains one law of the compare runs (see the module note)."""
    axis = cfg.axes[axis_name or cfg.experiments.compare.axis]
    dt = cfg.sample_period_s
    afc = control_gains(axis, ControllerKind.AFC, dt)
    if law == "afc":
        return ControllerKind.AFC, afc
    pd = control_gains(axis, ControllerKind.PD, dt)
    pd = replace(pd, accel_ff_A_per_m_per_s2=pd.accel_ff_A_per_m_per_s2 + afc.k3_A_per_m_per_s2)
    if law == "pd":
        return ControllerKind.PD, pd
    if law == "pd_table2":
        k1, k2 = TABLE2_PD_mA
        return ControllerKind.PD, replace(pd, k1_A_per_m=k1 * 1e-3, k2_A_per_m_per_s=k2 * 1e-3)
    raise ValueError(f"unknown law {law!r} (laws: {', '.join(LAWS)})")


def metrics_of(rec: Recording, cfg: DaemonConfig, plan: MovePlan) -> TrackingMetrics:
    e = cfg.experiments.compare
    t = rec["t"]
    t_move = t[0] + plan.hold_before_s
    window = (t_move, t_move + plan.duration_s + e.settle_window_s)
    m = tracking_metrics(t, rec["x"], rec["x_d"], velocity_of(rec, cfg.sample_period_s), rec["v_d"],
                         rec["current"], window, e.max_lag_s)
    return replace(m, time_to_in_position_s=time_to_in_position(t, rec["x"], plan.target_m, t_move + plan.duration_s,
                                                                IN_POSITION_TOLERANCE_M))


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


def compare(cfg: DaemonConfig, hal_name: str, plant_set: Sequence[str] = (), realtime: bool = False,
            plan: MovePlan | None = None, laws: Sequence[str] = LAWS) -> dict[str, ControllerRun]:
    """Every law on the same move (default the paper's; others: ``compare_moves.move_plan``), each from
    a freshly opened backend with the same seed."""
    plan = plan or MovePlan.from_experiment(cfg.experiments.compare)
    out = {}
    for law in laws:
        kind, gains = law_gains(cfg, law)
        out[law] = run_one(cfg, kind, hal_name, plant_set, gains=gains, plan=plan, realtime=realtime)
    return out


class CompareSummary(TypedDict):
    """The JSON summary of ``experiment compare``: each law's TrackingMetrics (and in sensor counts),
    the move, and the ratios against the AFC."""
    move: dict[str, float | str]
    afc: dict[str, float]
    pd: dict[str, float]
    pd_table2: dict[str, float]
    ratio_pos: float  # equal-effort PD / AFC, eq. 33's RMS position error
    ratio_vel: float
    ratio_pos_table2: float  # Table II PD / AFC
    ratio_vel_table2: float


def _with_counts(m: TrackingMetrics, dt_s: float) -> dict[str, float]:
    d = m.as_dict()
    for k in ("rms_position_m", "rms_position_unshifted_m", "max_abs_position_error_m"):
        d[k.removesuffix("_m") + "_counts"] = d[k] / SENSOR_COUNT_M
    for k in ("rms_velocity_m_per_s", "rms_velocity_unshifted_m_per_s"):  # counts per sample
        d[k.removesuffix("_m_per_s") + "_counts_per_sample"] = d[k] * dt_s / SENSOR_COUNT_M
    d["lag_samples"] = d["lag_s"] / dt_s
    return d


def _ratio(a: float, b: float) -> float:
    return a / b if b > 0 else math.nan


def summary(runs: dict[str, ControllerRun], plan: MovePlan | None = None, move: str = "paper",
            dt_s: float = 1e-3, ideal_rms_m: float = math.nan) -> CompareSummary:
    m = {k: r.metrics for k, r in runs.items()}
    mv: dict[str, float | str] = {"name": move, "ideal_eq32_rms_position_m": ideal_rms_m,
                                  "in_position_tolerance_m": IN_POSITION_TOLERANCE_M}
    if plan is not None:
        mv.update(start_m=plan.start_m, target_m=plan.target_m, duration_s=plan.duration_s,
                  peak_velocity_m_per_s=1.875 * abs(plan.target_m - plan.start_m) / plan.duration_s)
    afc = m["afc"]
    pt = m.get("pd_table2")
    nan = math.nan
    return {
        "move": mv,
        "afc": _with_counts(afc, dt_s),
        "pd": _with_counts(m["pd"], dt_s),
        "pd_table2": _with_counts(pt, dt_s) if pt is not None else {},
        "ratio_pos": _ratio(m["pd"].rms_position_m, afc.rms_position_m),
        "ratio_vel": _ratio(m["pd"].rms_velocity_m_per_s, afc.rms_velocity_m_per_s),
        "ratio_pos_table2": _ratio(pt.rms_position_m, afc.rms_position_m) if pt is not None else nan,
        "ratio_vel_table2": _ratio(pt.rms_velocity_m_per_s, afc.rms_velocity_m_per_s) if pt is not None else nan,
    }


def format_table(s) -> str:
    """The table of a summary (``pd`` and ``afc`` at least; ``pd_table2`` when present)."""
    rows = [
        ("RMS position error, lag-compensated (eq. 33)", "rms_position_m", 1e3, "mm", "rms_position_counts"),
        ("  lag found", "lag_s", 1e3, "ms", "lag_samples"),
        ("RMS velocity error, same shift", "rms_velocity_m_per_s", 1e3, "mm/s", "rms_velocity_counts_per_sample"),
        ("RMS position error, unshifted", "rms_position_unshifted_m", 1e3, "mm", "rms_position_unshifted_counts"),
        ("RMS velocity error, unshifted", "rms_velocity_unshifted_m_per_s", 1e3, "mm/s",
         "rms_velocity_unshifted_counts_per_sample"),
        ("peak |position error|, unshifted", "max_abs_position_error_m", 1e3, "mm", "max_abs_position_error_counts"),
        ("time to in position (0.1 mm) after the move", "time_to_in_position_s", 1e3, "ms", None),
        ("peak |current|", "peak_current_A", 1e3, "mA", None),
    ]
    cols = [k for k in ("pd", "pd_table2", "afc") if s.get(k)]
    head = {"pd": "PD (equal)", "pd_table2": "PD Tab. II", "afc": "AFC"}
    out = [f"{'':46s}" + "".join(f"{head[k]:>12s}" for k in cols) + "   unit  (in sensor counts / samples)"]
    for label, key, scale, unit, ckey in rows:
        vals = "".join(f"{s[k][key] * scale:12.4f}" for k in cols)
        counts = ("  (" + ", ".join(f"{s[k][ckey]:.2f}" for k in cols) + ")") if ckey and all(
            ckey in s[k] for k in cols) else ""
        out.append(f"{label:46s}{vals}   {unit}{counts}")
    out.append(f"{'ratio PD(equal)/AFC, position (paper: 1.69)':46s}{s['ratio_pos']:12.3f}")
    out.append(f"{'ratio PD(equal)/AFC, velocity (paper: 2.36)':46s}{s['ratio_vel']:12.3f}")
    if s.get("pd_table2"):
        out.append(f"{'ratio PD(Table II)/AFC, position':46s}{s['ratio_pos_table2']:12.3f}")
        out.append(f"{'ratio PD(Table II)/AFC, velocity':46s}{s['ratio_vel_table2']:12.3f}")
    return "\n".join(out)


def write_recordings(runs: dict, out: Path, stem: str) -> list[Path]:
    """Each run's recording as ``<stem>_<name>.csv`` and ``.mcap`` in ``out`` (created if missing);
    ``runs`` is keyed by ControllerKind (near-limit) or by law name (compare)."""
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for key, run in runs.items():
        paths += run.recording.write_csv(out / f"{stem}_{getattr(key, 'value', key)}.csv")
    return paths


def write_outputs(runs: dict[str, ControllerRun], cfg: DaemonConfig, out: Path, move: str = "paper") -> list[Path]:
    stem = "compare" if move == "paper" else f"compare-{move}"
    paths = write_recordings(runs, out, stem)
    if move == "paper":  # the paper's figures 16-19: its two laws, the equal-effort PD standing for "PD"
        paths += compare_plots({ControllerKind.PD: runs["pd"], ControllerKind.AFC: runs["afc"]}, cfg, out)
    return paths
