"""``make demo``: emulator, daemon and the stand-in vision computer as three processes on loopback.

1. the plant emulator in real time (its own 1 ms clock, UDP on an ephemeral 127.0.0.1 port);
2. ``hydrotrack run`` with the ``emulator`` backend, Zenoh listening on a free 127.0.0.1 port, and
   ``--record`` of every tick;
3. ``python -m daemon.demo.vision``: fish targets at the line's pace over Zenoh, a table per target.

Then the daemon gets SIGTERM (controlled stop, exit 0), the emulator is stopped, and a PNG of the
run is written from the recording (``demo-out/demo_run.png``). Exit status: the vision computer's
(0 when every target reached in_position) or the daemon's, whichever failed.
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
from pathlib import Path

from daemon.config import default_config_path


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def plot(out: Path, telemetry_csv: Path, targets_json: Path) -> Path | None:
    """The run as a PNG, or None (after one line on stderr) without the ``[plots]`` extra."""
    from daemon.extras import optional

    matplotlib = optional("matplotlib", "plots", "the demo's plot")
    if matplotlib is None:
        return None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    d = np.genfromtxt(telemetry_csv, delimiter=",", names=True)
    targets = json.loads(targets_json.read_text())["targets"] if targets_json.exists() else []
    t = d["t_s"]
    fig, axs = plt.subplots(3, 1, figsize=(12, 9), sharex=True)
    for ax, a in zip(axs[:2], ("x", "y")):
        ax.plot(t, d[f"{a}desired_position_m"] * 1e3, "k--", lw=0.8, label="desired")
        ax.plot(t, d[f"{a}position_m"] * 1e3, lw=0.9, label="measured")
        ax.set_ylabel(f"{a} (mm)")
        ax.legend(loc="upper right")
        ax.grid(alpha=0.3)
    for a in ("x", "y"):
        axs[2].plot(t, (d[f"{a}desired_position_m"] - d[f"{a}position_m"]) * 1e3, lw=0.7, label=f"{a} error")
    axs[2].set_ylabel("following error (mm)")
    axs[2].set_xlabel("loop time (s)")
    axs[2].legend(loc="upper right")
    axs[2].grid(alpha=0.3)
    n_in = sum(r["time_to_in_position_s"] is not None for r in targets)
    fig.suptitle(f"hydrotrack demo: {len(targets)} fish targets over Zenoh, {n_in} in position "
                 "(emulator, daemon and vision as separate processes)")
    fig.tight_layout()
    path = out / "demo_run.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m daemon.demo.run", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("demo-out"))
    ap.add_argument("--count", type=int, default=24)
    ap.add_argument("--pace-s", type=float, default=0.8)
    ap.add_argument("--config", type=Path, default=None)
    args = ap.parse_args(argv)
    from daemon.experiments.emulator_process import emulator_process
    from daemon.runtime.process import daemon_process

    args.out.mkdir(parents=True, exist_ok=True)
    zport = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    telemetry = args.out / "telemetry.csv"
    config = args.config or default_config_path()
    print(f"demo: emulator (real time), daemon (Zenoh {endpoint}), vision ({args.count} fish, one every "
          f"{args.pace_s} s)", flush=True)
    with emulator_process(["x", "y"], seed=1, lockstep=False, watchdog_ms=20.0) as emu:
        sets = ["--set", "hal.backend=emulator", "--set", f"hal.options.port={emu.port}",
                "--set", f'zenoh.listen=["{endpoint}"]', "--record", str(telemetry)]
        with daemon_process(config, args.out / "ctl.sock", extra=sets) as d:
            print(f"demo: daemon ready (pid {d.pid}), emulator pid {emu.pid}", flush=True)
            vision = subprocess.run([sys.executable, "-m", "daemon.demo.vision", "--config", str(config),
                                     "--connect", endpoint, "--count", str(args.count), "--pace-s", str(args.pace_s),
                                     "--out", str(args.out)], timeout=args.count * args.pace_s * 3 + 60)
            rc_daemon = d.stop(15.0)
            (args.out / "daemon.log").write_text("\n".join(d.raw) + "\n")
    png = plot(args.out, telemetry, args.out / "targets.json")
    print(f"demo: daemon exit {rc_daemon}; wrote {telemetry}, {args.out / 'targets.json'}, {png or '(no plot)'}, "
          f"{args.out / 'daemon.log'}", flush=True)
    return vision.returncode or rc_daemon


if __name__ == "__main__":
    sys.exit(main())
