"""``hydrotrack tune --plot DIR``: Bode and Nyquist plots of the open loop, margins marked.

One figure pair per axis and control law: the return ratio L (loop cut at the valve input, see
``daemon.control.loop_model``) at mid-stroke for every certificate speed, 0-2 samples of delay.
matplotlib is imported here only, so the rest of ``hydrotrack`` runs without it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from daemon.config import DaemonConfig


class MatplotlibMissing(RuntimeError):
    pass


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise MatplotlibMissing("matplotlib is not installed (pip install matplotlib); "
                                "the certificate table needs no plots") from None
    return plt


def loop_plots(cfg: DaemonConfig, out: Path) -> list[Path]:
    plt = _pyplot()
    import hal
    from daemon.control.certificate import DELAYS, SPEEDS_M_PER_S, plant_params_for, positions_m
    from daemon.control.controllers import ControllerKind
    from daemon.control.gains import control_gains, observer_params
    from daemon.control.loop_model import frequency_grid, loop_model, margins

    linearise = hal.plant_model().linearise

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    params = plant_params_for(cfg)
    dt = cfg.sample_period_s
    f = frequency_grid(dt)
    paths: list[Path] = []
    for name, axis in cfg.axes.items():
        obs = observer_params(axis, dt)
        x_mid = positions_m(axis)[1]
        plants = [linearise(params, x_mid, v) for v in SPEEDS_M_PER_S]
        for kind in ControllerKind:
            gains = control_gains(axis, kind, dt)
            fig_b, (ax_m, ax_p) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
            fig_n, ax_n = plt.subplots(figsize=(7, 7))
            for plant in plants:
                for d in DELAYS:
                    lm = loop_model(plant, gains, obs, axis.mechanics.head_area_m2, axis.mechanics.rod_area_m2, d)
                    L = lm.return_ratio(f)
                    mg = margins(f, L)
                    label = (f"v {plant.op.velocity_m_per_s:.2f} m/s, d {d}: GM {mg.gain_margin_dB:.1f} dB, "
                             f"PM {mg.phase_margin_deg:.0f} deg")
                    line, = ax_m.semilogx(f, 20 * np.log10(np.abs(L)), lw=1, label=label)
                    ax_p.semilogx(f, np.degrees(np.unwrap(np.angle(L))), lw=1, color=line.get_color())
                    ax_n.plot(L.real, L.imag, lw=1, color=line.get_color(), label=label)
                    if math.isfinite(mg.gain_margin_dB):
                        ax_m.plot([mg.gain_crossing_Hz], [-mg.gain_margin_dB], "v", color=line.get_color())
                    if math.isfinite(mg.phase_margin_deg):
                        ax_m.plot([mg.phase_crossing_Hz], [0.0], "o", color=line.get_color(), mfc="none")
            ax_m.axhline(0.0, color="k", lw=0.6)
            ax_m.set_ylabel("|L| dB")
            ax_m.set_ylim(-60, 60)
            ax_m.legend(fontsize=6, loc="lower left")
            ax_p.set_ylabel("arg L deg")
            ax_p.set_xlabel("frequency Hz")
            for k in range(-5, 2):
                ax_p.axhline(-180 + 360 * k, color="k", lw=0.4, ls=":")
            ax_m.set_title(f"axis {name}, {kind.value.upper()}: open loop at x = {x_mid:.3f} m "
                           "(v: GM at the triangle, PM at the circle)")
            th = np.linspace(0, 2 * math.pi, 200)
            ax_n.plot(np.cos(th), np.sin(th), "k:", lw=0.6)
            ax_n.plot([-1], [0], "k+", ms=12)
            ax_n.set_xlim(-3, 2)
            ax_n.set_ylim(-2.5, 2.5)
            ax_n.set_aspect("equal")
            ax_n.set_title(f"axis {name}, {kind.value.upper()}: Nyquist of L (-1 marked)")
            ax_n.legend(fontsize=6, loc="lower left")
            for fig, stem in ((fig_b, "bode"), (fig_n, "nyquist")):
                p = out / f"{stem}_{name}_{kind.value}.png"
                fig.tight_layout()
                fig.savefig(p, dpi=110)
                plt.close(fig)
                paths.append(p)
    return paths
