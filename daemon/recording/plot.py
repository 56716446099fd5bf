"""``hydrotrack plot F.mcap|F.csv [--out F.png]``: a recording drawn the way ``make demo`` draws its
run (desired against measured position per axis, following error), from either format."""

from __future__ import annotations

from pathlib import Path

from daemon.recording.reader import RecordingData


def plot_run(data: RecordingData, path: Path, targets: list[dict] | None = None, title: str | None = None) -> Path:
    try:
        import matplotlib
    except ImportError as exc:
        raise RuntimeError("plotting needs matplotlib: pip install 'hydrotrack[plots]'") from exc
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    axes = list(data.axes)
    fig, axs = plt.subplots(len(axes) + 1, 1, figsize=(12, 3 * (len(axes) + 1)), sharex=True, squeeze=False)
    axs = axs[:, 0]
    for ax, a in zip(axs[:-1], axes, strict=True):
        d = data.axes[a]
        ax.plot(d["t_s"], d["desired_position_m"] * 1e3, "k--", lw=0.8, label="desired")
        ax.plot(d["t_s"], d["position_m"] * 1e3, lw=0.9, label="measured")
        ax.set_ylabel(f"{a} (mm)")
        ax.legend(loc="upper right")
        ax.grid(alpha=0.3)
    for a in axes:
        d = data.axes[a]
        axs[-1].plot(d["t_s"], (d["desired_position_m"] - d["position_m"]) * 1e3, lw=0.7, label=f"{a} error")
    axs[-1].set_ylabel("following error (mm)")
    axs[-1].set_xlabel("loop time (s)")
    axs[-1].legend(loc="upper right")
    axs[-1].grid(alpha=0.3)
    if title is None:
        title = f"hydrotrack recording {data.path.name if data.path else ''}"
        if targets is not None:
            n_in = sum(r.get("time_to_in_position_s") is not None for r in targets)
            title += f": {len(targets)} targets, {n_in} in position"
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
