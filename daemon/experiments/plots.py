"""PNG plots in the manner of the paper's Figs. 16-19 (matplotlib, Agg backend, off-line only).

matplotlib is the ``[plots]`` extra: without it every plot function returns no files and the
experiment's CSV and JSON are written all the same (one line on stderr says how to get the plots)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from daemon.experiments.controller_run import ControllerRun, velocity_of

if TYPE_CHECKING:
    from daemon.config import DaemonConfig


def _plt():
    """matplotlib.pyplot on the Agg backend, or None when the ``[plots]`` extra is not installed."""
    from daemon.extras import optional

    matplotlib = optional("matplotlib", "plots", "the experiment's PNG plots")
    if matplotlib is None:
        return None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _shift(sig: np.ndarray, k: int) -> np.ndarray:
    return sig if k == 0 else np.concatenate([np.full(k, sig[0]), sig[:-k]])


def compare_plots(runs: dict, cfg: DaemonConfig, out: Path) -> list[Path]:
    plt = _plt()
    if plt is None:
        return []
    dt = cfg.sample_period_s
    paths: list[Path] = []
    names = {"pd": "PD (no friction compensation)", "afc": "acceleration feedback (friction compensated)"}
    figno = {"pd": 16, "afc": 17}
    for kind, run in runs.items():
        r: ControllerRun = run
        rec = r.recording
        t = rec["t"] - rec["t"][0]
        v = velocity_of(rec, dt)
        fig, axs = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
        axs[0].plot(t, rec["x_d"] * 1e3, "--", label="desired")
        axs[0].plot(t, rec["x"] * 1e3, label="measured")
        axs[0].set_ylabel("position [mm]")
        axs[0].legend()
        axs[1].plot(t, rec["v_d"] * 1e3, "--", label="desired")
        axs[1].plot(t, v * 1e3, label="actual")
        axs[1].plot(t, rec["v_hat"] * 1e3, ":", label="estimated")
        axs[1].set_ylabel("velocity [mm/s]")
        axs[1].legend()
        axs[2].plot(t, rec["current"] * 1e3)
        axs[2].set_ylabel("valve current [mA]")
        axs[2].set_xlabel("time [s]")
        fig.suptitle(f"Fig. {figno[kind.value]} style: position tracking, {names[kind.value]}")
        fig.tight_layout()
        p = out / f"fig{figno[kind.value]}_tracking_{kind.value}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)

    for fig_no, title, key in ((18, "position tracking error (lag-compensated)", "x"),
                               (19, "velocity tracking error (same shift)", "v")):
        fig, ax = plt.subplots(figsize=(7, 4))
        for kind, run in runs.items():
            rec, m = run.recording, run.metrics
            k = int(round(m.lag_s / dt))
            t = rec["t"] - rec["t"][0]
            if key == "x":
                e = (rec["x"] - _shift(rec["x_d"], k)) * 1e3
                rms = m.rms_position_m * 1e3
                unit = "mm"
            else:
                e = (velocity_of(rec, dt) - _shift(rec["v_d"], k)) * 1e3
                rms = m.rms_velocity_m_per_s * 1e3
                unit = "mm/s"
            ax.plot(t, e, label=f"{kind.value.upper()}  rms {rms:.4f} {unit}, lag {m.lag_s * 1e3:.0f} ms")
        ax.set_xlabel("time [s]")
        ax.set_ylabel(f"error [{unit}]")
        ax.set_title(f"Fig. {fig_no} style: {title}")
        ax.legend()
        fig.tight_layout()
        p = out / f"fig{fig_no}_{'position' if key == 'x' else 'velocity'}_error.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths


# -- the commissioning experiments (paper section V, Figs. 7-13, and Fig. 20) ---------------------

def _save(fig, path: Path) -> Path:
    plt = _plt()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _truth_style() -> dict:
    return {"color": "0.55", "lw": 0.9, "alpha": 0.8}


def _friction_velocity_axes(ax, ylabel: str, title: str) -> None:
    """Figs. 8 and 11 drawn alike: friction against velocity in mm/s, with the v = 0 line it flips sign at."""
    ax.axvline(0.0, color="k", lw=0.5)
    ax.set_xlabel("velocity [mm/s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)


def quasistatic_plots(r, der: dict, summary: Mapping[str, Any], out: Path) -> list[Path]:
    """Figs. 7 (response), 8 (friction-velocity) and 9 (inertial vs applied force)."""
    plt = _plt()
    if plt is None:
        return []
    sig = r.signals
    t = sig["t"]
    paths: list[Path] = []

    fig, axs = plt.subplots(4, 1, figsize=(7.5, 9), sharex=True)
    axs[0].plot(t, sig["current"] * 1e3)
    axs[0].set_ylabel("valve current [mA]")
    axs[1].plot(t, sig["x"] * 1e3, label="measured")
    axs[1].set_ylabel("position [mm]")
    axs[2].plot(t, der["v"] * 1e3, label="off-line (delay-free filter)")
    axs[3].plot(t, sig["f_applied"], lw=0.5, alpha=0.6, label="F_a = p_h A_h - p_r A_r")
    axs[3].plot(t, der["f_applied_smooth"], label="smoothed")
    if r.has_truth:
        axs[2].plot(t, sig["true_v"] * 1e3, label="true", **_truth_style())
        axs[3].plot(t, sig["true_friction"], label="true friction", **_truth_style())
    for d in summary["directions"]:
        m = d["measured"]
        if m.get("threshold_current_A") is not None:
            ts, th = m["motion_start_s"], m["threshold_current_A"] * d["sign"]
            axs[0].plot([ts], [th * 1e3], "o", color="C3")
            axs[0].annotate(f" i_th {abs(th) * 1e3:.2f} mA", (ts, th * 1e3), color="C3", fontsize=8)
            axs[1].axvline(ts, color="C3", lw=0.6, ls=":")
            tp, ip = m["motion_stop_s"], m["stop_current_A"] * d["sign"]
            axs[0].plot([tp], [ip * 1e3], "o", mfc="none", color="C2")
            axs[0].annotate(f" stops {abs(ip) * 1e3:.2f} mA", (tp, ip * 1e3), color="C2", fontsize=8)
            tb, fb = m["breakaway_at_s"], m["breakaway_N"] * d["sign"]
            axs[3].plot([tb], [fb], "v", color="C3")
            axs[3].annotate(f" breakaway {abs(fb):.0f} N", (tb, fb), color="C3", fontsize=8)
    axs[2].set_ylabel("velocity [mm/s]")
    axs[2].legend(fontsize=8)
    axs[3].set_ylabel("applied force [N]")
    axs[3].set_xlabel("time [s]")
    axs[3].legend(fontsize=8)
    fig.suptitle(f"Fig. 7 style: quasi-static sinusoidal response of the open-loop axis {r.axis} "
                 f"({r.settings.amplitude_mA:g} mA, {r.settings.period_s:g} s)", fontsize=10)
    paths.append(_save(fig, out / f"fig07_quasistatic_response_{r.axis}.png"))

    fig, ax = plt.subplots(figsize=(7, 5))
    moving = np.abs(der["v"]) > 0.0
    if r.has_truth:
        ax.plot(der["true_v_smooth"] * 1e3, der["true_friction_smooth"], label="true (same filters)", **_truth_style())
    ax.plot(der["v"][moving] * 1e3, der["friction"][moving], lw=0.8, label="F_a - M a, off-line velocity")
    for d in summary["directions"]:
        m = d["measured"]
        if m.get("sliding_friction_N") is not None:
            s = d["sign"]
            ax.axhline(s * m["sliding_friction_N"], color="C2", ls="--", lw=0.8)
            ax.axhline(s * m["breakaway_N"], color="C3", ls=":", lw=0.8)
    ax.plot([], [], "C2--", label="sliding level")
    ax.plot([], [], "C3:", label="breakaway")
    _friction_velocity_axes(ax, "friction force [N]",
                            "Fig. 8 style: friction-velocity characteristic at low velocities")
    paths.append(_save(fig, out / f"fig08_friction_velocity_{r.axis}.png"))

    fig, axs = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    axs[0].plot(t, der["f_applied_smooth"], label="applied force F_a")
    axs[0].plot(t, der["inertial"], label="inertial force M a (off-line)")
    axs[0].set_ylabel("force [N]")
    axs[0].legend(fontsize=8)
    axs[1].plot(t, der["inertial"], color="C1")
    axs[1].set_ylabel("M a, own scale [N]")
    axs[1].set_xlabel("time [s]")
    ratio = summary["inertial_to_applied_force_rms_ratio"]
    fig.suptitle(f"Fig. 9 style: inertial force in the quasi-static test (RMS of M a / RMS of F_a = {ratio:.2g})",
                 fontsize=10)
    paths.append(_save(fig, out / f"fig09_inertial_force_{r.axis}.png"))
    return paths


def observer_offline_plots(r, est: dict, summary: Mapping[str, Any], out: Path) -> list[Path]:
    """Figs. 10 (Coulomb friction estimate over time) and 11 (against velocity)."""
    plt = _plt()
    if plt is None:
        return []
    sig = r.signals
    t = sig["t"]
    o = r.observer
    paths: list[Path] = []
    fig, axs = plt.subplots(3, 1, figsize=(7.5, 8), sharex=True)
    axs[0].plot(t, sig["x_d"] * 1e3, "--", label="desired")
    axs[0].plot(t, sig["x"] * 1e3, label="measured")
    axs[0].set_ylabel("position [mm]")
    axs[0].legend(fontsize=7, loc="upper right", framealpha=0.9)
    axs[1].plot(t, sig["v_d"] * 1e3, "--", label="desired")
    axs[1].plot(t, est["v"] * 1e3, label="off-line (delay-free filter)")
    axs[1].set_ylabel("velocity [mm/s]")
    axs[1].legend(fontsize=7, loc="upper right", framealpha=0.9)
    if r.has_truth:
        axs[2].plot(t, sig["true_friction"], label="true friction", **_truth_style())
    axs[2].plot(t, est["f_coulomb"], lw=0.9, label="Friedland-Park estimate a^ sgn v")
    axs[2].set_ylabel("Coulomb friction [N]")
    axs[2].set_xlabel("time [s]")
    axs[2].legend(fontsize=7, loc="upper right", framealpha=0.9)
    fig.suptitle(f"Fig. 10 style: off-line Friedland-Park estimate of Coulomb friction, axis {r.axis} "
                 f"(mu = {o.friction_exponent:g}, k = {o.friction_gain:.4g})", fontsize=10)
    paths.append(_save(fig, out / f"fig10_coulomb_estimate_{r.axis}.png"))

    fig, ax = plt.subplots(figsize=(7, 5))
    sel = slice(r.move_start_index, r.move_end_index)
    if r.has_truth:
        ax.plot(sig["true_v"][sel] * 1e3, sig["true_friction"][sel], label="true friction", **_truth_style())
    ax.plot(est["v"][sel] * 1e3, est["f_coulomb"][sel], lw=0.9, label="Friedland-Park estimate")
    ax.plot(est["v"][sel] * 1e3, est["friction"][sel], lw=0.6, alpha=0.7, label="F_a - M a (model-free)")
    vmax = float(np.max(np.abs(est["v"][sel]))) if sig.n else 0.0
    for sign, name in ((1, "positive"), (-1, "negative")):
        fit = summary["sliding_fits"].get(name)
        if fit:
            vv = np.linspace(fit["min_speed_m_per_s"], vmax, 20)
            ax.plot(sign * vv * 1e3, sign * (fit["coulomb_N"] + fit["viscous_N_s_per_m"] * vv), "k--", lw=1.0)
    ax.plot([], [], "k--", label="fit F_c + sigma2 |v|")
    _friction_velocity_axes(ax, "friction [N]",
                            "Fig. 11 style: estimated dynamic friction as a function of velocity")
    paths.append(_save(fig, out / f"fig11_friction_vs_velocity_{r.axis}.png"))
    return paths


def convergence_plots(r, c: dict, summary: Mapping[str, Any], out: Path) -> list[Path]:
    """Fig. 12: the estimate after its reset against the un-reset one, and the decay against eq. 12."""
    plt = _plt()
    if plt is None:
        return []
    sig = r.signals
    t = sig["t"]
    k = r.reset_index
    t_reset = t[k]
    t_meas = summary["measured_time_to_fraction_s"]
    t_pred = summary["predicted_time_to_fraction_s"]
    span = 2.5 * max(t_meas or 0.0, t_pred or 0.0, 0.02)
    w = (t >= t_reset - 0.3 * span) & (t <= t_reset + span)
    fig, axs = plt.subplots(2, 1, figsize=(7.5, 7))
    if r.has_truth:
        sliding = np.abs(sig["true_v"]) >= r.observer.threshold_velocity_m_per_s
        axs[0].plot(t[w], np.where(sliding, np.abs(sig["true_friction"]), np.nan)[w],
                    label="true |friction| while sliding (|v| >= D_v)", **_truth_style())
    axs[0].plot(t[w], sig["coulomb_param_ref"][w], label="estimate a^, never reset")
    axs[0].plot(t[w], sig["coulomb_param_hat"][w], label=f"estimate a^, reset to {r.reset_value_N:g} N")
    axs[0].axvline(t_reset, color="k", lw=0.6, ls=":")
    axs[0].set_ylabel("Coulomb parameter a^ [N]")
    axs[0].set_xlabel("time [s]")
    axs[0].legend(fontsize=8)
    tt = c["t"] * 1e3
    axs[1].semilogy(tt, np.abs(c["ratio"]), label="measured |e / e0|")
    axs[1].semilogy(tt, c["pred_desired"], "--", label="eq. 12, desired velocity (eq. 21)")
    axs[1].semilogy(tt, c["pred_live"], ":", label="eq. 12, live velocity estimate")
    frac = summary["fraction"]
    axs[1].axhline(frac, color="C3", lw=0.8)
    axs[1].annotate(f"{100 * frac:.2f} %", (0, frac), color="C3", fontsize=8, va="bottom")
    for tv, name, col, y in ((t_meas, "measured", "C0", 0.3), (t_pred, "predicted", "C1", 0.08)):
        if tv is not None:
            axs[1].axvline(tv * 1e3, color=col, lw=0.8, ls="-.")
            axs[1].annotate(f" {name} {tv * 1e3:.1f} ms", (tv * 1e3, y), color=col, fontsize=8)
    axs[1].set_xlim(0, span * 1e3)
    axs[1].set_ylim(max(frac / 30.0, 1e-6), 1.5)
    axs[1].set_xlabel("time since the reset [ms]")
    axs[1].set_ylabel("estimation error / initial error")
    axs[1].legend(fontsize=8)
    fig.suptitle(f"Fig. 12 style: convergence of the Friedland-Park observer, axis {r.axis} "
                 f"(eq. 14 pole {summary['eq14_pole_rad_s']:.0f} rad/s)", fontsize=10)
    return [_save(fig, out / f"fig12_convergence_{r.axis}.png")]


def observer_online_plots(r, off: dict, summary: Mapping[str, Any], out: Path) -> list[Path]:
    """Fig. 13: live (modified observer) velocity and friction against the off-line ones and the truth,
    over the run (left) and around one reversal (right), where the chattering of sgn(v) shows."""
    plt = _plt()
    if plt is None:
        return []
    sig = r.signals
    t = sig["t"]
    o = r.observer
    period = r.settings.period_s
    t_rev = period if r.settings.cycles > 1 else 0.5 * period  # a reversal well after the start
    zoom = (t >= t_rev - 0.12) & (t <= t_rev + 0.12)
    fig, axs = plt.subplots(2, 2, figsize=(10, 7), gridspec_kw={"width_ratios": [1.6, 1.0]})
    for col, sel in ((0, slice(None)), (1, zoom)):
        a_v, a_f = axs[0, col], axs[1, col]
        if r.has_truth:
            a_v.plot(t[sel], sig["true_v"][sel] * 1e3, label="true", **_truth_style())
            a_f.plot(t[sel], sig["true_friction"][sel], label="true friction", **_truth_style())
        a_v.plot(t[sel], sig["v_hat"][sel] * 1e3, lw=0.7, color="C1",
                 label=f"on-line, k_v = {o.velocity_gain_rad_s:.0f} rad/s")
        a_v.plot(t[sel], off["v"][sel] * 1e3, "--", lw=0.9, color="C0", label="off-line")
        a_f.plot(t[sel], sig["f_coulomb_hat"][sel], lw=0.7, color="C1", label="on-line (modified observer)")
        a_f.plot(t[sel], off["f_coulomb"][sel], "--", lw=0.9, color="C0", label="off-line Friedland-Park")
        a_f.set_xlabel("time [s]")
    axs[0, 0].set_ylabel("velocity [mm/s]")
    axs[1, 0].set_ylabel("Coulomb friction [N]")
    axs[0, 0].legend(fontsize=7, loc="upper right", framealpha=0.9)
    axs[1, 0].legend(fontsize=7, loc="upper right", framealpha=0.9)
    axs[0, 1].set_title(f"around the reversal at {t_rev:g} s", fontsize=9)
    fig.suptitle(f"Fig. 13 style: on-line estimation with the modified observer, axis {r.axis} "
                 f"(mu = {o.friction_exponent:g}, k = {o.friction_gain:.4g}, k_v = {o.velocity_gain_rad_s:.0f})",
                 fontsize=10)
    return [_save(fig, out / f"fig13_online_estimates_{r.axis}.png")]


def near_limit_plots(runs: dict, axis_cfg, axis_name: str, dt_s: float, summary: Mapping[str, Any],
                     out: Path) -> list[Path]:
    """Fig. 20: both controllers on a move that comes within approach_m of both soft limits."""
    plt = _plt()
    if plt is None:
        return []
    lim = axis_cfg.limits
    mv = summary["move"]
    fig = plt.figure(figsize=(8, 9))
    gs = fig.add_gridspec(3, 2, height_ratios=[1.3, 1.0, 1.0])
    ax_full = fig.add_subplot(gs[0, :])
    ax_lo, ax_hi = fig.add_subplot(gs[1, 0]), fig.add_subplot(gs[1, 1])
    ax_err = fig.add_subplot(gs[2, :])
    first = next(iter(runs.values())).recording
    t = first["t"] - first["t"][0]
    for a in (ax_full, ax_lo, ax_hi):
        a.plot(t, first["x_d"] * 1e3, "k--", lw=1.0, label="desired")
        for y in (lim.soft_min_m, lim.soft_max_m):
            a.axhline(y * 1e3, color="C3", lw=0.8, ls=":")
    for kind, r in runs.items():
        rec, m = r.recording, r.metrics
        tt = rec["t"] - rec["t"][0]
        for a in (ax_full, ax_lo, ax_hi):
            a.plot(tt, rec["x"] * 1e3, lw=0.9, label=kind.value.upper())
        k = int(round(m.lag_s / dt_s))
        e = (rec["x"] - _shift(rec["x_d"], k)) * 1e3
        ax_err.plot(tt, e, lw=0.8, label=f"{kind.value.upper()}  rms {m.rms_position_m * 1e3:.4f} mm, "
                                           f"lag {m.lag_s * 1e3:.0f} ms")
    ax_full.plot([], [], color="C3", ls=":", label="soft limits")
    ax_full.set_ylabel("position [mm]")
    ax_full.legend(fontsize=8, loc="center right")
    t_move0 = summary["settings"]["hold_before_s"]
    t_move1 = t_move0 + mv["duration_s"]
    pad = 0.08 * mv["duration_s"]
    band = max(3.0 * summary["settings"]["approach_m"] * 1e3, 2.0)
    ax_lo.set_xlim(t[0], t_move0 + 2 * pad)
    ax_lo.set_ylim(lim.soft_min_m * 1e3 - 0.5, lim.soft_min_m * 1e3 + band)
    ax_lo.set_title("near the lower limit", fontsize=9)
    ax_hi.set_xlim(t_move1 - 2 * pad, t[-1])
    ax_hi.set_ylim(lim.soft_max_m * 1e3 - band, lim.soft_max_m * 1e3 + 0.5)
    ax_hi.set_title("near the upper limit", fontsize=9)
    for a in (ax_lo, ax_hi):
        a.set_xlabel("time [s]")
    ax_lo.set_ylabel("position [mm]")
    ax_err.set_ylabel("position error, lag-compensated [mm]")
    ax_err.set_xlabel("time [s]")
    ax_err.legend(fontsize=8)
    fig.suptitle(f"Fig. 20 style: tracking a move to within {summary['settings']['approach_m'] * 1e3:.2f} mm of the "
                 f"soft limits, axis {axis_name} ({mv['duration_s']:.2f} s transition)", fontsize=10)
    return [_save(fig, out / f"fig20_near_limit_{axis_name}.png")]
