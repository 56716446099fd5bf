"""``make demo``: emulator, daemon and the stand-in vision computer as three processes on loopback.

1. the plant emulator in real time (its own 1 ms clock, UDP on an ephemeral 127.0.0.1 port);
2. ``hydrotrack run`` with the ``emulator`` backend, Zenoh listening on a free 127.0.0.1 port, and
   ``--record`` of every tick to MCAP (``demo-out/telemetry.mcap``);
3. ``hydrotrack viz`` beside them (unless ``--no-viz``): the operator page on http://127.0.0.1:8766
   and Foxglove on ws://127.0.0.1:8765 (other free ports when those are taken), URLs printed;
4. ``python examples/vision_computer``: the stand-in vision computer (a client, kept outside the
   package), fish targets at the line's pace over Zenoh, a table per target.

Then the daemon gets SIGTERM (controlled stop, exit 0), the emulator is stopped, and a PNG of the
run is written from the recording (``demo-out/demo_run.png``). Exit status: the vision computer's
(0 when every target reached in_position) or the daemon's, whichever failed.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import socket
import subprocess
import sys
import time
from pathlib import Path

from daemon.config import default_config_path

# The demo runs from a checkout (``make demo``): the example client is not in the installed package.
VISION_COMPUTER = Path(__file__).resolve().parents[2] / "examples" / "vision_computer"


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def plot(out: Path, telemetry: Path, targets_json: Path) -> Path | None:
    """The run's PNG from its recording (MCAP or CSV): ``daemon.recording.plot``, the same drawing as
    ``hydrotrack plot``; None (after one line on stderr) without the ``[plots]`` extra."""
    from daemon.extras import optional

    if optional("matplotlib", "plots", "the demo's plot") is None:
        return None
    from daemon.recording.plot import plot_run
    from daemon.recording.reader import load

    targets = json.loads(targets_json.read_text())["targets"] if targets_json.exists() else []
    n_in = sum(r["time_to_in_position_s"] is not None for r in targets)
    return plot_run(load(telemetry), out / "demo_run.png", targets,
                    title=f"hydrotrack demo: {len(targets)} fish targets over Zenoh, {n_in} in position "
                          "(emulator, daemon and vision as separate processes)")


def port_or_free(port: int) -> int:
    """``port`` when it is free on 127.0.0.1, else any free one (a second demo, or a viz already up)."""
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
            return port
        except OSError:
            return free_tcp_port()


@contextlib.contextmanager
def maybe_viz(enabled: bool, config: Path, endpoint: str, log: Path):
    """``hydrotrack viz`` beside the demo (a side process), or nothing when disabled or its extra is missing."""
    if not enabled:
        yield None
        return
    try:
        import aiohttp  # noqa: F401
        import foxglove  # noqa: F401
    except ImportError:
        print("demo: live view skipped: pip install '.[viz]' for hydrotrack viz", flush=True)
        yield None
        return
    from daemon.viz.process import viz_process

    with log.open("w") as f, viz_process(config, endpoint, http_port=port_or_free(8766),
                                         foxglove_port=port_or_free(8765), stderr=f) as v:
        yield v


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m daemon.demo.run", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("demo-out"))
    ap.add_argument("--count", type=int, default=24)
    ap.add_argument("--pace-s", type=float, default=0.8)
    ap.add_argument("--config", type=Path, default=None)
    ap.add_argument("--no-viz", action="store_true", help="do not start the live view (hydrotrack viz) beside it")
    ap.add_argument("--linger-s", type=float, default=0.0,
                    help="keep everything running this long after the last fish, s (to look at the live view)")
    args = ap.parse_args(argv)
    if not (VISION_COMPUTER / "__main__.py").is_file():
        ap.error(f"the stand-in vision computer is not at {VISION_COMPUTER}: run the demo from a checkout "
                 "of the repository (make demo)")
    import hal
    from daemon.runtime.process import daemon_process

    args.out.mkdir(parents=True, exist_ok=True)
    zport = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    telemetry = args.out / "telemetry.mcap"
    config = args.config or default_config_path()
    print(f"demo: emulator (real time), daemon (Zenoh {endpoint}), vision ({args.count} fish, one every "
          f"{args.pace_s} s)", flush=True)
    # The emulator in its own process, in real time, with the amplifier's real 20 ms valve watchdog.
    reach, stop_emulator = hal.spawn_emulator("emulator", ["x", "y"], {"seed": 1},
                                              {"lockstep": False, "watchdog_ms": 20.0}, 1e-3)
    with contextlib.ExitStack() as stack:
        stack.callback(stop_emulator)
        sets = ["--set", "hal.backend=emulator", "--set", f"hal.options.port={reach['port']}",
                "--set", f'zenoh.listen=["{endpoint}"]', "--record", str(telemetry)]
        with daemon_process(config, args.out / "ctl.sock", extra=sets) as d, \
                maybe_viz(not args.no_viz, config, endpoint, args.out / "viz.log") as viz:
            print(f"demo: daemon ready (pid {d.pid}), emulator on 127.0.0.1:{reach['port']}", flush=True)
            if viz is not None:
                print(f"demo: live view (hydrotrack viz, pid {viz.pid}): operator page {viz.page_url}  "
                      f"Foxglove {viz.foxglove_url} (layout config/foxglove-layout.json)", flush=True)
            vision = subprocess.run([sys.executable, str(VISION_COMPUTER), "--config", str(config),
                                     "--connect", endpoint, "--count", str(args.count), "--pace-s", str(args.pace_s),
                                     "--out", str(args.out)], timeout=args.count * args.pace_s * 3 + 60)
            if args.linger_s > 0:
                time.sleep(args.linger_s)
            rc_daemon = d.stop(15.0)
            (args.out / "daemon.log").write_text("\n".join(d.raw) + "\n")
    png = plot(args.out, telemetry, args.out / "targets.json")
    print(f"demo: daemon exit {rc_daemon}; wrote {telemetry}, {args.out / 'targets.json'}, {png or '(no plot)'}, "
          f"{args.out / 'daemon.log'}", flush=True)
    from daemon.recording.reader import format_summary, mcap_summary

    print(format_summary(telemetry, mcap_summary(telemetry)), flush=True)
    return vision.returncode or rc_daemon


if __name__ == "__main__":
    sys.exit(main())
