"""PNG plots in the manner of the paper's Figs. 16-19 (matplotlib, Agg backend, off-line only)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from daemon.config import DaemonConfig
    from daemon.experiments.compare import ControllerRun


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _shift(sig: np.ndarray, k: int) -> np.ndarray:
    return sig if k == 0 else np.concatenate([np.full(k, sig[0]), sig[:-k]])


def compare_plots(runs: dict, cfg: DaemonConfig, out: Path) -> list[Path]:
    from daemon.experiments.compare import velocity_of

    plt = _plt()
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
