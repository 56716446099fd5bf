"""``hydrotrack`` command line. Each sub-command lives in a small function; heavy imports stay lazy
so ``hydrotrack check-config`` answers fast on a machine without a display or a bus."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from daemon.app import check_config
from daemon.config import ConfigError, DaemonConfig, load_config
from daemon.exit_codes import EPILOG, FAILED, OK, USAGE
from daemon.extras import MissingExtra
from daemon.runtime.cli import print_config_error

CONFIG_HELP = ("daemon config TOML (default: $HYDROTRACK_CONFIG, else /etc/hydrotrack/hydrotrack.toml if it "
               "exists, else the packaged default)")


class Parser(argparse.ArgumentParser):
    """Every parser and sub-parser of ``hydrotrack``: descriptions and examples keep their lines
    (sub-parsers are made with the parent's class, so they inherit this)."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", argparse.RawDescriptionHelpFormatter)
        super().__init__(*args, **kwargs)


def version() -> str:
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("hydrotrack")
    except PackageNotFoundError:  # a bare checkout on PYTHONPATH
        return "unknown (not installed)"


def _add_config(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, default=None, metavar="FILE", help=CONFIG_HELP)


def _add_plant(p: argparse.ArgumentParser) -> None:
    p.add_argument("--hal", default=None, metavar="BACKEND",
                   help="HAL backend: embedded (in-process plant, lockstep), emulator (the emulator process over "
                        "UDP), can (CANopen devices) or a plug-in's name (default: the config's hal.backend)")
    p.add_argument("--plant-set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a plant parameter of the emulated plant by dotted name, SI units "
                        "(friction.coulomb_N=180); repeatable")


def _config(args: argparse.Namespace) -> DaemonConfig:
    return load_config(args.config)


def cmd_check_config(args: argparse.Namespace) -> int:
    """Everything start-up checks before it opens anything: the config model (ranges, orderings,
    cross-field checks) and the HAL backend's own option validation (``HalBackend.validate_options``,
    the code the backend runs when it is created)."""
    try:
        cfg = check_config(load_config(args.file, args.set), str(args.file))
    except ConfigError as exc:
        return print_config_error(exc)
    print(f"{args.file}: OK ({len(cfg.axes)} axes: {', '.join(cfg.axes)}; HAL {cfg.hal.backend})")
    return OK


def cmd_tune(args: argparse.Namespace) -> int:
    from daemon.tune_report import format_proposal, format_tune, proposal_report, tune_report

    cfg = _config(args)
    if args.from_dir is not None:
        from daemon.experiments.commissioning import CommissioningError

        try:
            proposal = proposal_report(cfg, args.from_dir)
        except CommissioningError as exc:
            print(f"hydrotrack tune --from: {exc}", file=sys.stderr)
            return 2
        print(json.dumps(proposal, indent=2) if args.json else format_proposal(proposal))
        return 0
    report = tune_report(cfg, certificate=not args.no_certificate, stiffness=args.design)
    print(json.dumps(report, indent=2) if args.json else format_tune(report))
    if args.plot is not None:
        from daemon.tune_plots import MatplotlibMissing, loop_plots

        try:
            for path in loop_plots(cfg, args.plot):
                print(f"wrote {path}", file=sys.stderr)
        except MatplotlibMissing as exc:
            print(f"hydrotrack tune --plot: {exc}", file=sys.stderr)
            return 2
    return 0


def cmd_tune_search(args: argparse.Namespace) -> int:
    from daemon.control.controllers import ControllerKind
    from daemon.experiments.gain_search import search

    cfg = _config(args)
    kind = ControllerKind(args.kind)
    hal_name = args.hal or cfg.hal.backend

    from daemon.progress import TaskProgress

    bar = TaskProgress(f"{kind.value.upper()} gain search", None, "candidates")

    def progress(c) -> None:
        bar.advance(1, f"last: rms {c.rms_position_m * 1e3:.4f} mm")
        if not args.json and not c.certified:
            why = (f"pole |z| = {c.worst_radius:.4f} > 0.99" if c.lapless_ripple_m != c.lapless_ripple_m
                   else f"limit cycle {c.lapless_ripple_m * 1e3:.3f} mm p-p with lap = play = 0")
            print(f"  K1 {c.k1_mA_per_m:9.1f}  K2 {c.k2_mA_per_m_per_s:7.2f}  K3 {c.k3_mA_per_m_per_s2:6.3f}  "
                  f"rejected, not certified: {why}", flush=True)
        elif not args.json:
            flag = "" if c.settled else f"  (does not settle: {c.hold_ripple_m * 1e3:.3f} mm)"
            print(f"  K1 {c.k1_mA_per_m:9.1f}  K2 {c.k2_mA_per_m_per_s:7.2f}  K3 {c.k3_mA_per_m_per_s2:6.3f}  "
                  f"rms {c.rms_position_m * 1e3:8.4f} mm  lag {c.lag_s * 1e3:3.0f} ms{flag}", flush=True)

    if not args.json:
        print(f"searching {kind.value.upper()} gains on the compare move (HAL {hal_name}); "
              "K1 mA/m, K2 mA/(m/s), K3 mA/(m/s^2)")
    with bar:
        best, allc = search(cfg, kind, hal_name, args.plant_set, processes=args.processes, progress=progress)
        bar.done(f"{len(allc)} evaluated")
    if best.score == float("inf"):
        n_rej = sum(not c.certified for c in allc)
        print(f"no certified {kind.value.upper()} candidate that settles among {len(allc)} "
              f"({n_rej} not certified): `hydrotrack tune` shows why", file=sys.stderr)
        return FAILED
    result = {"kind": kind.value, "k1_mA_per_m": best.k1_mA_per_m, "k2_mA_per_m_per_s": best.k2_mA_per_m_per_s,
              "rms_position_m": best.rms_position_m, "lag_s": best.lag_s,
              "rms_velocity_m_per_s": best.rms_velocity_m_per_s, "evaluated": len(allc)}
    if kind is ControllerKind.AFC:
        result["k3_mA_per_m_per_s2"] = best.k3_mA_per_m_per_s2
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"\nbest {kind.value.upper()} of {len(allc)} evaluated: rms {best.rms_position_m * 1e3:.4f} mm "
          f"(lag {best.lag_s * 1e3:.0f} ms, velocity rms {best.rms_velocity_m_per_s * 1e3:.3f} mm/s)")
    print(f"\nfor the config ([axis_defaults.{kind.value}] or [axes.<name>.{kind.value}]):")
    print(f"k1_mA_per_m = {best.k1_mA_per_m:.1f}\nk2_mA_per_m_per_s = {best.k2_mA_per_m_per_s:.2f}")
    if kind is ControllerKind.AFC:
        print(f"k3_mA_per_m_per_s2 = {best.k3_mA_per_m_per_s2:.4f}")
    return 0


def cmd_latency_test(args: argparse.Namespace) -> int:
    from daemon.timing.latency_check import cli_main

    return cli_main(args.seconds, args.compare_cyclictest, args.json, busy_wait_s=args.busy_wait_us * 1e-6)


def cmd_config_path(args: argparse.Namespace) -> int:
    from daemon.config_locate import data_dir, locate_config

    if args.packaged:
        print(data_dir())
        return OK
    located = locate_config(args.config)
    print(located.path if args.quiet_origin else located.describe())
    return OK


def cmd_completion(args: argparse.Namespace) -> int:
    import shtab

    print(shtab.complete(build_parser(), shell=args.shell))
    return OK


def cmd_install_service(args: argparse.Namespace) -> int:
    from daemon.install_service import install

    return install(args.prefix, args.executable, example=args.example)


DESCRIPTION = """\
hydrotrack: the real-time controller of a two-axis electrohydraulic manipulator.

The config is the first of: --config FILE, $HYDROTRACK_CONFIG, /etc/hydrotrack/hydrotrack.toml,
the packaged default (the embedded plant). A running daemon is reached over Zenoh (the default) or
the local control socket: status, enable, disable, reset, controller, gains and target take
--via zenoh|socket."""

EXAMPLES = """\
examples:
  hydrotrack check-config /etc/hydrotrack/hydrotrack.toml
  hydrotrack experiment compare --out demo-out/compare
  hydrotrack run --config /etc/hydrotrack/hydrotrack.toml
  hydrotrack status --via socket
  hydrotrack completion bash > /etc/bash_completion.d/hydrotrack

"""


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="hydrotrack", description=DESCRIPTION, epilog=EXAMPLES + EPILOG)
    p.add_argument("--version", action="version", version=f"hydrotrack {version()}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    c = sub.add_parser("check-config", help="validate a config file; print every error with its field path",
                       description="Validate a daemon config TOML: every error as field.path: reason, exit 2.",
                       epilog="example:\n  hydrotrack check-config /etc/hydrotrack/hydrotrack.toml")
    c.add_argument("file", type=Path, help="the config TOML to check")
    c.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value first, as for run (hal.options.port=47111); repeatable")
    c.set_defaults(func=cmd_check_config)

    t = sub.add_parser("tune", help="gain design (Studenny + observer rules), like the paper's Table II",
                       description="The gains the config gives each axis and the rules behind them (the paper's "
                                   "Table II); with --from, proposals from commissioning summaries.",
                       epilog="examples:\n  hydrotrack tune\n  hydrotrack tune --from commissioning-out --json")
    _add_config(t)
    t.add_argument("--json", action="store_true", help="print the report as JSON (SI units) on stdout")
    t.add_argument("--from", dest="from_dir", type=Path, default=None, metavar="DIR",
                   help="propose i_th and the friction-observer gain from the quasistatic and convergence "
                        "summaries in DIR (written by `hydrotrack experiment ... --out DIR`)")
    t.add_argument("--plot", type=Path, default=None, metavar="DIR",
                   help="draw the open loop's Bode and Nyquist plots, margins marked, into DIR (matplotlib)")
    t.add_argument("--no-certificate", action="store_true",
                   help="leave out the stability certificate (linear loop model and lap-free hold run)")
    t.add_argument("--design", action="store_true",
                   help="also run the gain design on the certificate for both laws (stiffest certified K1 "
                        "over the (K3, K2) grid, on every plant variant; ~1-2 min): its tables and result")
    t.set_defaults(func=cmd_tune)

    for name, kind in (("tune-pd", "pd"), ("tune-afc", "afc")):
        tp = sub.add_parser(name, help=f"search the best {kind.upper()} gains for the plant on the compare move",
                            description=f"Grid, then coordinate search of the {kind.upper()} gains on the compare "
                                        "move in lockstep; prints each candidate and the best as config lines.",
                            epilog=f"example:\n  hydrotrack {name} --processes 2 --plant-set friction.coulomb_N=180")
        _add_config(tp)
        _add_plant(tp)
        tp.add_argument("--processes", type=int, default=2, metavar="N",
                        help="worker processes for the candidates (default 2)")
        tp.add_argument("--json", action="store_true", help="print only the best gains as JSON on stdout")
        tp.set_defaults(func=cmd_tune_search, kind=kind)

    lt = sub.add_parser("latency-test", help="run the 1 kHz loop with no hardware; print wake latency and compute time",
                        description="The daemon's 1 kHz loop with no HAL: wake latency and compute time "
                                    "percentiles (µs), optionally against cyclictest.",
                        epilog="example:\n  hydrotrack latency-test --seconds 30 --compare-cyclictest")
    lt.add_argument("--seconds", type=float, default=10.0, metavar="S", help="how long to run, s (default 10)")
    lt.add_argument("--compare-cyclictest", action="store_true",
                    help="alternate with cyclictest (Debian rt-tests) at the same period; print the ratios")
    lt.add_argument("--busy-wait-us", type=float, default=0.0, metavar="US",
                    help="spin this long before each deadline, µs (default 0)")
    lt.add_argument("--json", action="store_true", help="print the result as JSON on stdout")
    lt.set_defaults(func=cmd_latency_test)

    from daemon.app import add_run_parser
    from daemon.experiments.cli import add_experiment_parsers
    from daemon.net.cli import add_net_parsers
    from daemon.runtime.cli import add_ctl_parser

    add_experiment_parsers(sub, _add_config, _add_plant)
    add_run_parser(sub, _add_config)
    add_ctl_parser(sub, _add_config)
    add_net_parsers(sub, _add_config)

    cp = sub.add_parser("config-path", help="which config file the commands use, and where the packaged ones are",
                        description="The config file the commands (and `run`) would use, and why: --config, "
                                    "$HYDROTRACK_CONFIG, /etc/hydrotrack/hydrotrack.toml or the packaged default. "
                                    "--packaged prints the directory of the packaged files (default configs, "
                                    "EDS files, the systemd unit).",
                        epilog="examples:\n  hydrotrack config-path\n"
                               "  hydrotrack check-config "
                               "\"$(hydrotrack config-path --packaged)/hardware.example.toml\"")
    _add_config(cp)
    cp.add_argument("--packaged", action="store_true", help="print the packaged config directory instead")
    cp.add_argument("--path-only", dest="quiet_origin", action="store_true",
                    help="print only the path, not where it came from")
    cp.set_defaults(func=cmd_config_path)

    i = sub.add_parser("install-service", help="write the systemd unit, sysusers.d, tmpfiles.d and /etc config",
                       description="Install this hydrotrack as a systemd service: the unit (ExecStart this "
                                   "install's hydrotrack), the service user (sysusers.d), its runtime and state "
                                   "directories (tmpfiles.d), and /etc/hydrotrack/hydrotrack.toml from the packaged "
                                   "example, which is never overwritten. Prints the commands that follow.",
                       epilog="examples:\n  sudo hydrotrack install-service\n"
                              "  hydrotrack install-service --prefix /tmp/stage    # a staging tree, no root")
    i.add_argument("--prefix", type=Path, default=Path("/"), metavar="DIR",
                   help="root of the tree to write into (default /): DIR/etc/systemd/system/hydrotrack.service, ...")
    i.add_argument("--executable", type=Path, default=None, metavar="PATH",
                   help="the hydrotrack the unit runs (default: the one beside this Python)")
    i.add_argument("--example", choices=("hardware", "embedded"), default="hardware",
                   help="which packaged config becomes /etc/hydrotrack/hydrotrack.toml: hardware (the CAN "
                        "machine, hardware.example.toml; default) or embedded (the in-process plant)")
    i.set_defaults(func=cmd_install_service)

    comp = sub.add_parser("completion", help="print a shell completion script (bash, zsh, tcsh)",
                          description="A completion script for every command and option (shtab).",
                          epilog="examples:\n  hydrotrack completion bash > /etc/bash_completion.d/hydrotrack\n"
                                 "  hydrotrack completion zsh > \"${fpath[1]}/_hydrotrack\"")
    comp.add_argument("shell", choices=("bash", "zsh", "tcsh"), help="the shell")
    comp.set_defaults(func=cmd_completion)

    from daemon.recording.cli import add_recording_parsers
    from daemon.viz.cli import add_viz_parsers

    add_recording_parsers(sub)
    add_viz_parsers(sub, _add_config)
    return p


def main(argv: list[str] | None = None) -> int:
    from hal.errors import HalConfigError

    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(str(exc), file=sys.stderr)
        return USAGE
    except HalConfigError as exc:  # e.g. an unknown --hal name: the message lists every backend there is
        print(f"hydrotrack {args.command}: {exc}", file=sys.stderr)
        return USAGE
    except MissingExtra as exc:
        print(f"hydrotrack {args.command}: {exc}", file=sys.stderr)
        return USAGE
    except KeyboardInterrupt:
        print(f"hydrotrack {args.command}: interrupted", file=sys.stderr)
        return FAILED
    except BrokenPipeError:  # `hydrotrack tune | head`: the reader left; not an error of ours
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return OK


if __name__ == "__main__":
    sys.exit(main())
