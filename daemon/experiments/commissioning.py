"""Commissioning outputs: where each experiment's summary lives, and the proposal made from them.

Every commissioning experiment writes ``<experiment>_<axis>_summary.json`` (SI values, units in the
key names) next to its CSV and PNGs. ``hydrotrack tune --from DIR`` reads the quasi-static and
convergence summaries of each axis found in DIR and proposes:

- i_th of eq. 34: the quasi-static threshold current that starts motion (mean of both directions,
  the paper's single value; the per-direction values are shown beside it);
- the friction-observer gain k of eq. 8: eq. 14 solved for k so that the observer's pole sits
  ``observer_speed_factor`` times faster than the closed loop on the design move (eq. 30-31, as
  ``hydrotrack tune`` designs it), corrected by what the convergence test measured: eq. 21
  replaces the true velocity by the desired one, and the measured time to 0.67 % against eq. 12's
  prediction from the desired velocity says how optimistic that is on this axis (tracking lag,
  dwell at reversals). k is scaled by measured/predicted, then capped so that the Euler step's gain
  k*mu*|v|^(mu-1)/M*dt stays at or below 1 at the design move's peak speed (beyond it the
  discrete observer is deadbeat and eq. 12 no longer describes it).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, NotRequired, TypedDict

from daemon.config import DaemonConfig
from daemon.experiments.outputs import SUMMARY_SUFFIX, summary_path


class CommissioningError(Exception):
    """``tune --from``: the directory lacks a summary it needs, or a summary is unusable."""


def load_summary(directory: Path, experiment: str, axis: str) -> dict[str, Any] | None:
    """The summary of ``experiment`` on ``axis`` in ``directory`` (None: not there), as read: JSON
    from disk, checked only for its experiment and axis, so its values are untyped (``Any``)."""
    p = summary_path(directory, experiment, axis)
    if not p.exists():
        return None
    try:
        data = json.loads(p.read_text())
    except json.JSONDecodeError as err:
        raise CommissioningError(f"{p}: not valid JSON ({err})") from None
    if not isinstance(data, dict) or data.get("experiment") != experiment or data.get("axis") != axis:
        raise CommissioningError(f"{p}: not a {experiment} summary of axis {axis}")
    return data


class ThresholdProposal(TypedDict):
    proposed_mA: float | None  # None: the test found no motion
    by_direction_mA: dict[str, float | None]
    in_use_mA: float
    complete: bool
    note: str | None


class FrictionGainProposal(TypedDict):
    proposed: float
    eq14_design: float
    designed_by_tune: float
    in_use: float
    measured_over_predicted: float
    euler_cap: float
    capped: bool
    target_pole_rad_s: float
    friction_exponent: float
    convergence_run_gain: float
    measured_time_to_fraction_s: float
    predicted_time_to_fraction_s: float
    fraction: float | None


class AxisProposal(TypedDict):
    """One axis of ``hydrotrack tune --from DIR --json``: what each summary found proposes."""
    sources: dict[str, str]  # experiment -> the summary file read
    threshold_current: NotRequired[ThresholdProposal]  # from a quasistatic summary
    friction_gain: NotRequired[FrictionGainProposal]  # from a convergence summary


def propose(cfg: DaemonConfig, directory: Path) -> dict[str, AxisProposal]:
    """The proposal for every configured axis that has summaries in ``directory``."""
    from daemon.control.gains import design, design_move_speeds

    if not directory.is_dir():
        raise CommissioningError(f"{directory}: no such directory")
    out: dict[str, AxisProposal] = {}
    for name, axis in cfg.axes.items():
        qs = load_summary(directory, "quasistatic", name)
        cv = load_summary(directory, "convergence", name)
        if qs is None and cv is None:
            continue
        entry: AxisProposal = {"sources": {}}
        dg = design(axis, cfg.sample_period_s)
        if qs is not None:
            entry["sources"]["quasistatic"] = str(summary_path(directory, "quasistatic", name))
            th = qs.get("threshold_current_A")
            entry["threshold_current"] = {
                "proposed_mA": None if th is None else th * 1e3,
                "by_direction_mA": {k: (None if v is None else v * 1e3)
                                    for k, v in (qs.get("threshold_current_by_direction_A") or {}).items()},
                "in_use_mA": axis.controller.threshold_current_mA,
                "complete": bool(qs.get("complete")),
                "note": None if th is not None else "the quasi-static test found no motion: raise its amplitude",
            }
        if cv is not None:
            entry["sources"]["convergence"] = str(summary_path(directory, "convergence", name))
            mu = float(cv["observer"]["friction_exponent"])
            k_run = float(cv["observer"]["friction_gain"])
            t_meas = cv.get("measured_time_to_fraction_s")
            t_pred = cv.get("predicted_time_to_fraction_s")
            if not t_meas or not t_pred:
                raise CommissioningError(f"{summary_path(directory, 'convergence', name)}: the estimate did not "
                                         "converge within the run (no measured time to the fraction); "
                                         "rerun with a longer run or a larger friction_gain")
            ratio = float(t_meas) / float(t_pred)  # > 1: slower than eq. 21's desired-velocity prediction
            speeds = design_move_speeds(axis, cfg.sample_period_s)
            target_pole = axis.design.observer_speed_factor * axis.design.natural_frequency_rad_s
            mean_pow = math.fsum(s ** (mu - 1.0) for s in speeds) / len(speeds)
            k_eq14 = target_pole * axis.mechanics.mass_kg / (mu * mean_pow)  # eq. 14 solved for k
            k_corr = k_eq14 * ratio
            v_peak = max(speeds)
            k_cap = axis.mechanics.mass_kg / (mu * v_peak ** (mu - 1.0) * cfg.sample_period_s)
            k_prop = min(k_corr, k_cap)
            entry["friction_gain"] = {
                "proposed": k_prop,
                "eq14_design": k_eq14,
                "designed_by_tune": dg.friction_gain,
                "in_use": axis.observer.friction_gain if axis.observer.friction_gain is not None else dg.friction_gain,
                "measured_over_predicted": ratio,
                "euler_cap": k_cap,
                "capped": k_corr > k_cap,
                "target_pole_rad_s": target_pole,
                "friction_exponent": mu,
                "convergence_run_gain": k_run,
                "measured_time_to_fraction_s": t_meas,
                "predicted_time_to_fraction_s": t_pred,
                "fraction": cv.get("settings", {}).get("fraction"),
            }
        out[name] = entry
    if not out:
        raise CommissioningError(
            f"{directory}: no quasistatic_<axis>{SUMMARY_SUFFIX} or convergence_<axis>{SUMMARY_SUFFIX} for the "
            f"configured axes ({', '.join(cfg.axes)}); run `hydrotrack experiment quasistatic` and "
            "`hydrotrack experiment convergence` with --out DIR first")
    return out
