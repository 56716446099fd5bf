"""``hydrotrack tune``: the designed and effective gains per axis, as a table like the paper's Table II."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, NotRequired, TypedDict

from daemon.config import DaemonConfig
from daemon.control.gains import PoleReport, pole_report

if TYPE_CHECKING:
    from daemon.experiments.commissioning import AxisProposal

# What the paper's Table II and section VI state (docs/mathematics.md, "Gain design"); None where the paper gives none.
PAPER = {
    "pd_k1": 1.0e4, "pd_k2": 110.0, "wn": 100.0, "zeta": 0.7, "kv": 500.0, "k": 1200.0, "mu": 1.5, "dv": 0.02,
}


class LaplessHold(TypedDict):
    position_pp_m: float
    position_pp_counts: float
    current_pp_A: float
    settled: bool
    fault: NotRequired[str]  # the loop stopped the hold (no figure): why


class CertificateReport(TypedDict):
    """One control law's certificate in ``hydrotrack tune --json``."""
    certified: bool
    linear_ok: bool
    radius_limit: float
    worst: dict[str, Any]  # asdict(PointResult)
    by_speed_and_delay: list[dict[str, Any]]
    points: list[dict[str, Any]]
    lapless_hold: LaplessHold | None  # None: the run was not made
    skipped: list[str]


class FeedForwardReport(TypedDict):
    """The feed-forward and i_c design (``daemon.control.feedforward``): designed and in use (SI)."""
    designed: dict[str, float]  # FeedForwardDesign.as_dict
    in_use: dict[str, float]
    band: dict[str, Any]  # step 4: the narrowest certified ramp band of i_c for the AFC in use


class AxisTuneReport(PoleReport):
    design_inputs: dict[str, Any]
    certificate: NotRequired[dict[str, CertificateReport]]  # by control law; absent with --no-certificate
    feedforward: NotRequired[FeedForwardReport]  # absent with --no-certificate (it needs the plant model)
    stiffness_design: NotRequired[dict[str, dict[str, Any]]]  # by law, with --design


def tune_report(cfg: DaemonConfig, certificate: bool = True, stiffness: bool = False) -> dict[str, AxisTuneReport]:
    out: dict[str, AxisTuneReport] = {}
    done: dict[str, dict[str, dict[str, Any]]] = {}  # axes configured alike are designed once
    for name, axis in cfg.axes.items():
        r: AxisTuneReport = {**pole_report(axis, cfg.sample_period_s), "design_inputs": axis.design.model_dump()}
        if certificate:
            r["certificate"] = certificate_report(cfg, name)
            r["feedforward"] = feedforward_report(cfg, name)
        if stiffness:
            key = axis.model_dump_json()
            if key not in done:
                done[key] = stiffness_report(cfg, name)
            r["stiffness_design"] = done[key]
        out[name] = r
    return out


def stiffness_report(cfg: DaemonConfig, axis_name: str) -> dict[str, dict[str, Any]]:
    """``daemon.control.stiffness_design`` for both laws, with the config's feed-forward and i_c."""
    from dataclasses import asdict

    from daemon.control.certificate import variant_plants
    from daemon.control.controllers import ControllerKind
    from daemon.control.gains import control_gains
    from daemon.control.stiffness_design import design_stiffness

    axis = cfg.axes[axis_name]
    plants = variant_plants(cfg, axis_name)
    out = {}
    for kind in ControllerKind:
        d = design_stiffness(cfg, axis_name, control_gains(axis, kind, cfg.sample_period_s), plants)
        out[kind.value] = {**asdict(d), "kind": kind.value}
    return out


def format_stiffness(name: str, sd: dict[str, dict[str, Any]],
                     cfg_gains: dict[str, tuple[float, float, float]]) -> list[str]:
    from daemon.control.stiffness_design import HOLD_PP_A, MARGIN

    lines = [f"axis {name}: gain design on the certificate (daemon/control/stiffness_design.py): for each (K3, K2), "
             "the largest K1 certified on the nominal plant and every robustness variant (bisection); K1 = "
             f"{MARGIN} K1_max; the stiffest whose one-count hold dither (K1 + 2 K2 k_v) q <= {HOLD_PP_A * 1e3:g} mA"]
    for kind, d in sd.items():
        lines.append(f"  {kind.upper()} ({d['evaluations']} certificate evaluations): K1_max (mA/m) by K3 (rows, "
                     "mA/(m/s^2)) and K2 (mA/(m/s)):")
        k3s = sorted({r[0] for r in d["table"]})
        for k3 in k3s:
            row = [r for r in d["table"] if r[0] == k3]
            cells = "  ".join(f"K2 {r[1]:5.1f}: {r[2]:6.0f}" for r in row)
            lines.append(f"    K3 {k3:4.2f}  {cells}")
        used = cfg_gains.get(kind)
        lines.append(f"    designed: K1 {d['k1_mA_per_m']:.0f} (K1_max {d['k1_max_mA_per_m']:.0f}), K2 "
                     f"{d['k2_mA_per_m_per_s']:.2f}, K3 {d['k3_mA_per_m_per_s2']:.2f}; worst |z| {d['radius']:.4f}"
                     + (f"; in use K1 {used[0]:.0f}, K2 {used[1]:.2f}, K3 {used[2]:.2f}" if used else ""))
    lines.append("")
    return lines


def certificate_report(cfg: DaemonConfig, axis_name: str) -> dict[str, CertificateReport]:
    """Both laws' certificates (``daemon.control.certificate``) with the gains in use, as plain data."""
    from dataclasses import asdict

    from daemon.control.certificate import DELAYS, RADIUS_LIMIT, SPEEDS_M_PER_S
    from daemon.control.controllers import ControllerKind
    from daemon.control.gains import control_gains
    from daemon.experiments.limit_cycle import certify

    out: dict[str, CertificateReport] = {}
    for kind in ControllerKind:
        cert = certify(cfg, axis_name, control_gains(cfg.axes[axis_name], kind, cfg.sample_period_s))
        rip = cert.ripple
        hold: LaplessHold | None = None
        if rip is not None:
            hold = {"position_pp_m": rip.position_pp_m, "position_pp_counts": rip.position_pp_counts,
                    "current_pp_A": rip.current_pp_A, "settled": rip.settled}
            if rip.fault:
                hold["fault"] = rip.fault
        out[kind.value] = {
            "certified": cert.ok, "linear_ok": cert.linear_ok, "radius_limit": RADIUS_LIMIT,
            "worst": asdict(cert.worst),
            "by_speed_and_delay": [asdict(cert.summary(v, d)) for v in SPEEDS_M_PER_S for d in DELAYS],
            "points": [asdict(r) for r in cert.rows],
            "lapless_hold": hold,
            "skipped": list(cert.skipped),
        }
    return out


def feedforward_report(cfg: DaemonConfig, axis_name: str) -> FeedForwardReport:
    from dataclasses import replace

    from daemon.control.certificate import plant_params_for
    from daemon.control.controllers import ControllerKind
    from daemon.control.feedforward import design_band, design_feedforward
    from daemon.control.gains import control_gains

    axis = cfg.axes[axis_name]
    ff = design_feedforward(axis, plant_params_for(cfg), cfg.sample_period_s)
    g = control_gains(axis, ControllerKind.AFC, cfg.sample_period_s)
    # the band of eq. 34's error mode (in the desired-velocity mode i_c is no loop term at all)
    band, tried = design_band(cfg, axis_name, replace(g, threshold_current_A=ff.threshold_current_A,
                                                      deadband_on_error=True))
    return {
        "designed": ff.as_dict(),
        "in_use": {"velocity_ff_A_per_m_per_s": g.velocity_ff_A_per_m_per_s,
                   "accel_ff_A_per_m_per_s2": g.accel_ff_A_per_m_per_s2, "friction_ff_A_per_N": g.friction_ff_A_per_N,
                   "threshold_current_A": g.threshold_current_A, "deadband_error_band_m": g.deadband_error_band_m,
                   "deadband_on_error": float(g.deadband_on_error)},
        "band": {"designed_m": band,
                 "tried": [{"band_m": b, "worst_radius": r, "certified": ok} for b, r, ok in tried]},
    }


def format_feedforward(name: str, f: FeedForwardReport) -> list[str]:
    d, u = f["designed"], f["in_use"]
    lines = [f"axis {name}: feed-forward and deadband correction, designed from the plant's linearisation "
             "(daemon/control/feedforward.py)",
             f"  1. K_v = G_v(0), current -> velocity at {d['design_speed_m_per_s']:.2f} m/s mid-stroke (valve, "
             f"cylinder, oil, friction; eqs. 2-4): {d['velocity_gain_m_per_s_per_A']:.3f} (m/s)/A",
             f"  2. tau_v = -G_v'(0)/G_v(0) + dt/2 (spool, oil spring, zero-order hold): "
             f"{d['velocity_lag_s'] * 1e3:.3f} ms",
             f"  3. A K_p, blocked-rod force per ampere at null (null pressure gain K_q/K_c times the area): "
             f"{d['force_gain_N_per_A']:.4g} N/A",
             "  4. i_th of eq. 34 = breakaway F_s against the null pressure gain + the current that passes no flow",
             f"     (lap + play), the plant model's per direction: extending {d['threshold_extend_A'] * 1e3:.3f}, "
             f"retracting {d['threshold_retract_A'] * 1e3:.3f}, mean {d['threshold_current_A'] * 1e3:.3f} mA",
             "     eq. 34 on the error (sgn(x_d - x) ramped over a band) is loop stiffness i_th/band; the narrowest",
             "     band that keeps the AFC in use certified on the nominal plant (desired-velocity mode: none):"]
    for t in f["band"]["tried"]:
        k_ic = d["threshold_current_A"] / t["band_m"]
        lines.append(f"       band {t['band_m'] * 1e3:.3f} mm: i_th/band {k_ic:.1f} A/m, "
                     f"worst |z| {t['worst_radius']:.4f} -> {'certified' if t['certified'] else 'no'}")
    b = f["band"]["designed_m"]
    lines.append(f"     designed band: {'none certifies' if b is None else format(b * 1e3, '.3f') + ' mm'}; in use: "
                 f"{'eq. 34 on the error' if u.get('deadband_on_error', True) else 'i_th on the desired direction'}")
    rows = [("1/K_v            velocity feed-forward", "velocity_ff_A_per_m_per_s", 1e3, "mA/(m/s)"),
            ("tau_v/K_v + M/(A K_p)  accel. feed-forward", "accel_ff_A_per_m_per_s2", 1e3, "mA/(m/s^2)"),
            ("1/(A K_p)        friction feed-forward", "friction_ff_A_per_N", 1e3, "mA/N"),
            ("i_th (eq. 34)", "threshold_current_A", 1e3, "mA")]
    lines.append(f"  {'':44s}{'designed':>12s}{'in use':>12s}")
    for label, key, scale, unit in rows:
        lines.append(f"  {label:44s}{d[key] * scale:12.5g}{u[key] * scale:12.5g}  {unit}")
    lines.append(f"  {'i_c ramp band':44s}{'-' if b is None else format(b * 1e3, '12.3f'):>12s}"
                 f"{u['deadband_error_band_m'] * 1e3:12.3f}  mm")
    lines.append("  (i_ff = v_d/K_v + tau_v a_d/K_v + (M a_d + a_hat sgn v_d)/(A K_p): the same for PD and AFC; the")
    lines.append("   AFC's K3 a_d is part of the a_d term, so its configured a_d feed-forward is the design less K3)")
    lines.append("")
    return lines


def format_certificate(name: str, cert: dict[str, CertificateReport]) -> list[str]:
    lines = [f"axis {name}: stability certificate (linear loop model: no lap, no play, no saturation; "
             "worst over soft limits and mid-stroke, both directions)"]
    for kind, c in cert.items():
        verdict = "CERTIFIED" if c["certified"] else "NOT CERTIFIED"
        lines.append(f"  {kind.upper()}: {verdict} (every pole |z| <= {c['radius_limit']} at 0-2 samples of delay, "
                     "and no limit cycle with lap = play = 0)")
        lines.append(f"    {'|v| m/s':>8s} {'delay':>5s} {'worst |z|':>10s} {'at Hz':>6s} {'x m':>6s} "
                     f"{'GM dB':>7s} {'PM deg':>7s}  {'p-level |z|':>11s}")
        for r in c["by_speed_and_delay"]:
            flag = ("" if r["radius"] <= c["radius_limit"]
                    else "  <-- unstable" if r["radius"] >= 1.0 else "  <-- no margin")
            lvl = r["pressure_level_radius"]
            lines.append(f"    {abs(r['velocity_m_per_s']):8.2f} {r['delay_samples']:5d} {r['radius']:10.4f} "
                         f"{r['pole_Hz']:6.0f} {r['position_m']:6.3f} {r['gain_margin_dB']:7.1f} "
                         f"{r['phase_margin_deg']:7.0f}  {'-' if lvl != lvl else format(lvl, '.4f'):>11s}{flag}")
        h = c["lapless_hold"]
        if h is not None and "fault" in h:
            lines.append(f"    lap = play = 0, step and hold: no figure, {h['fault']} -> LIMIT CYCLE or worse")
        elif h is not None:
            lines.append(f"    lap = play = 0, step and hold: {h['position_pp_m'] * 1e3:.3f} mm "
                         f"({h['position_pp_counts']:.0f} counts), {h['current_pp_A'] * 1e3:.2f} mA peak to peak "
                         f"-> {'settles' if h['settled'] else 'LIMIT CYCLE'}")
        for s in c["skipped"]:
            lines.append(f"    skipped: {s}")
    lines.append("    GM/PM: the smallest gain (either way) or phase change that puts the open loop through -1, over")
    lines.append("    the three positions; p-level: the force-free pressure mode no loop moves (must be < 1)")
    lines.append("")
    return lines


def _fmt(v: float | None, spec: str = ".4g") -> str:
    return "-" if v is None else format(v, spec)


def format_tune(report: dict[str, AxisTuneReport]) -> str:
    lines: list[str] = []
    for name, r in report.items():
        d, afc, pd, obs, poles = r["designed"], r["afc"], r["pd"], r["observer"], r["poles"]
        di = r["design_inputs"]
        rows = [
            ("PD", "K1 proportional gain", "mA/m", PAPER["pd_k1"], None, pd["k1_A_per_m"] * 1e3),
            ("PD", "K2 derivative gain", "mA/(m/s)", PAPER["pd_k2"], None, pd["k2_A_per_m_per_s"] * 1e3),
            ("AFC", "omega_n", "rad/s", PAPER["wn"], di["natural_frequency_rad_s"], None),
            ("AFC", "zeta", "-", PAPER["zeta"], di["damping_ratio"], None),
            ("AFC", "K1 (eq. 27)", "mA/m", None, d["k1_A_per_m"] * 1e3, afc["k1_A_per_m"] * 1e3),
            ("AFC", "K2 (eq. 27)", "mA/(m/s)", None, d["k2_A_per_m_per_s"] * 1e3, afc["k2_A_per_m_per_s"] * 1e3),
            ("AFC", "K3 (eq. 28)", "mA/(m/s^2)", None, d["k3_A_per_m_per_s2"] * 1e3, afc["k3_A_per_m_per_s2"] * 1e3),
            ("OBS", "k_v velocity filter", "rad/s", PAPER["kv"], d["velocity_gain_rad_s"], obs["velocity_gain_rad_s"]),
            ("OBS", "k friction (eq. 14/31)", "N(s/m)^mu", PAPER["k"], d["friction_gain"], obs["friction_gain"]),
            ("OBS", "mu", "-", PAPER["mu"], d["friction_exponent"], obs["friction_exponent"]),
            ("OBS", "D_v threshold velocity", "m/s", PAPER["dv"], d["threshold_velocity_m_per_s"],
             obs["threshold_velocity_m_per_s"]),
            ("DB", "i_th (eq. 34)", "mA", None, None, r["threshold_current_A"] * 1e3),
        ]
        lines.append(f"axis {name}: parameters of the two controllers (cf. paper Table II)")
        lines.append(f"  {'':4s}{'parameter':26s}{'unit':12s}{'paper':>10s}{'designed':>12s}{'in use':>12s}")
        for grp, label, unit, paper, designed, used in rows:
            lines.append(f"  {grp:4s}{label:26s}{unit:12s}{_fmt(paper):>10s}{_fmt(designed):>12s}{_fmt(used):>12s}")
        (p1r, p1i), (p2r, p2i) = poles["closed_loop_rad_s"]
        lines.append("  poles (rad/s):")
        lines.append(f"    closed loop, K3 s^2 + K2 s + K1 = 0 (eq. 30): {p1r:.1f} {p1i:+.1f}j, {p2r:.1f} {p2i:+.1f}j")
        lines.append(f"    velocity observer:                           {poles['velocity_observer_rad_s']:.1f}")
        lines.append(f"    friction observer (eq. 14, design move):     {poles['friction_observer_rad_s']:.1f}"
                     f"   (mean |v_d|^(mu-1) = {d['mean_speed_pow']:.4f})")
        for key, note in (("afc", afc["note"]), ("pd", pd["note"])):
            if note:
                lines.append(f"  note ({key}): {note}")
        lines.append("")
        if "certificate" in r:
            lines += format_certificate(name, r["certificate"])
        if "feedforward" in r:
            lines += format_feedforward(name, r["feedforward"])
        if "stiffness_design" in r:
            in_use = {"pd": (pd["k1_A_per_m"] * 1e3, pd["k2_A_per_m_per_s"] * 1e3, 0.0),
                      "afc": (afc["k1_A_per_m"] * 1e3, afc["k2_A_per_m_per_s"] * 1e3, afc["k3_A_per_m_per_s2"] * 1e3)}
            lines += format_stiffness(name, r["stiffness_design"], in_use)
    return "\n".join(lines)


# -- hydrotrack tune --from DIR: from the commissioning measurements to gains ------------------------

def proposal_report(cfg: DaemonConfig, directory) -> dict[str, AxisProposal]:
    """i_th (eq. 34) and the friction-observer gain k (eqs. 12-14) proposed from the quasi-static and
    convergence summaries in ``directory`` (``daemon.experiments.commissioning.propose``)."""
    from pathlib import Path

    from daemon.experiments.commissioning import propose

    return propose(cfg, Path(directory))


def format_proposal(report: dict[str, AxisProposal]) -> str:
    lines: list[str] = []
    for name, r in report.items():
        lines.append(f"axis {name}: proposal from the commissioning measurements")
        th = r.get("threshold_current")
        if th is not None:
            by = th["by_direction_mA"]
            lines.append(f"  i_th (eq. 34), quasi-static test ({r['sources']['quasistatic']}):")
            if th["proposed_mA"] is None:
                lines.append(f"    not found: {th['note']}")
            else:
                dirs = ", ".join(f"{k} {v:.3f} mA" for k, v in by.items() if v is not None)
                lines.append(f"    measured threshold {dirs}; proposed {th['proposed_mA']:.3f} mA "
                             f"(in use {th['in_use_mA']:.3f} mA)")
            if not th["complete"]:
                lines.append("    note: that test was stopped by its guard; the values come from the part that ran")
        k = r.get("friction_gain")
        if k is not None:
            lines.append(f"  friction observer gain k (eq. 8), convergence test ({r['sources']['convergence']}):")
            lines.append(f"    measured {k['measured_time_to_fraction_s'] * 1e3:.1f} ms to "
                         f"{100 * (k['fraction'] or 0.0067):.2f} % against eq. 12's "
                         f"{k['predicted_time_to_fraction_s'] * 1e3:.1f} ms "
                         f"(desired velocity, eq. 21): x{k['measured_over_predicted']:.3f}")
            lines.append(f"    eq. 14 for a pole of {k['target_pole_rad_s']:.0f} rad/s on the design move: "
                         f"k = {k['eq14_design']:.5g}; corrected by the measured ratio: "
                         f"{k['eq14_design'] * k['measured_over_predicted']:.5g}"
                         + (f"; capped at {k['euler_cap']:.5g} (Euler step gain 1 at the design move's peak speed)"
                            if k["capped"] else ""))
            lines.append(f"    proposed k = {k['proposed']:.5g} (in use {k['in_use']:.5g}, "
                         f"mu {k['friction_exponent']:g})")
        lines.append(f"  for the config ([axes.{name}.*] or [axis_defaults.*]):")
        if th is not None and th["proposed_mA"] is not None:
            lines.append(f"    [axes.{name}.controller]\n    threshold_current_mA = {th['proposed_mA']:.3f}")
        if k is not None:
            lines.append(f"    [axes.{name}.observer]\n    friction_gain = {k['proposed']:.1f}")
        lines.append("  Check the result with `hydrotrack experiment compare`: with a stiff loop the deadband "
                     "correction can limit-cycle (see the note on i_th in config/hydrotrack.toml).")
        lines.append("")
    return "\n".join(lines)
