"""The law on every robustness variant: certificate and current headroom, as one table.

``python -m bench variants`` (by name only; about a minute): for each plant of
``robustness_variants`` (plant_emulator/variants.py), the breakaway current i_th the plant predicts
per direction, the worst pole radius at 0-2 samples of delay of Table II's PD (plain eq. 35, as
tests/plant_emulator/test_plant_calibration.py runs it), of the shipped PD and of the shipped AFC
(gains and the controller's model unchanged), and the peak current of a full-stroke move out and
back at the planning limits (daemon/experiments/stroke.py). docs/plant.md has the table.
"""

from __future__ import annotations

from bench import BenchOptions, benchmark


@benchmark("variants", default=False)
def variants(opts: BenchOptions) -> dict:
    from daemon.config import load_config
    from daemon.control.certificate import plant_params_for
    from daemon.control.controllers import ControllerKind
    from daemon.control.gains import control_gains, table_ii_pd
    from daemon.experiments.limit_cycle import certify
    from daemon.experiments.stroke import full_stroke
    from daemon.systemd.logging import configure_logging
    from plant_emulator.deadband import threshold_current_A
    from plant_emulator.variants import robustness_variants

    configure_logging("warning")  # the stroke runs' script steps are not figures
    cfg = load_config()
    axis = cfg.axes["x"]
    pd = control_gains(axis, ControllerKind.PD, cfg.sample_period_s)
    laws = {"table_ii_pd": table_ii_pd(axis, cfg.sample_period_s),
            "pd": pd, "afc": control_gains(axis, ControllerKind.AFC, cfg.sample_period_s)}
    out: dict = {}
    if not opts.as_json:
        print(f"planning limit {axis.limits.velocity_m_per_s} m/s, {axis.limits.accel_m_per_s2} m/s^2; worst |z| "
              f"at 0-2 samples of delay (certified: <= 0.99); peak current of a full stroke out and back "
              f"under the service's law ({axis.controller.kind.name})")
        print(f"{'variant':16s} {'i_th + / - mA':>14s} {'TableII PD':>11s} {'PD':>7s} {'AFC':>7s} "
              f"{'stroke peak mA':>15s} {'of rated':>9s} faults")
    for v in robustness_variants(plant_params_for(cfg)):
        p = plant_params_for(cfg, v.plant_set)
        ith = [threshold_current_A(p, p.friction.static_N, s) for s in (1, -1)]
        radii = {k: certify(cfg, "x", g, plant_set=v.plant_set, with_margins=False).worst.radius
                 for k, g in laws.items()}
        run = full_stroke(cfg, v.plant_set)
        peak = max(a.peak_current_A for a in run.axes.values())
        frac = max(a.peak_fraction for a in run.axes.values())
        out[v.name] = {"threshold_current_A": ith, "worst_radius": radii, "stroke_peak_current_A": peak,
                       "stroke_peak_fraction": frac, "stroke_faults": len(run.faults)}
        if not opts.as_json:
            print(f"{v.name:16s} {ith[0] * 1e3:6.2f} / {ith[1] * 1e3:5.2f} {radii['table_ii_pd']:11.3f} "
                  f"{radii['pd']:7.3f} {radii['afc']:7.3f} {peak * 1e3:15.1f} {frac:9.0%} {len(run.faults)}",
                  flush=True)
    return out
