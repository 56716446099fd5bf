"""``hydrotrack`` command line. Each sub-command lives in a small function; heavy imports stay lazy
so ``hydrotrack check-config`` answers fast on a machine without a display or a bus."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from daemon.config import ConfigError, DaemonConfig, load_config


def _add_config(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, default=None, help="daemon config TOML (default: config/hydrotrack.toml)")


def _add_plant(p: argparse.ArgumentParser) -> None:
    p.add_argument("--hal", default=None, help="HAL backend (default: the config's hal.backend)")
    p.add_argument("--plant-set", action="append", default=[], metavar="K=V",
                   help="override a plant parameter, dotted name (friction.coulomb_N=180); repeatable")


def _config(args: argparse.Namespace) -> DaemonConfig:
    return load_config(args.config)


def cmd_check_config(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(args.file)
    except ConfigError as exc:
        print(f"{exc.source}: INVALID", file=sys.stderr)
        for path, reason in exc.errors:
            print(f"  {path}: {reason}", file=sys.stderr)
        return 2
    print(f"{args.file}: OK ({len(cfg.axes)} axes: {', '.join(cfg.axes)}; HAL {cfg.hal.backend})")
    return 0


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
    report = tune_report(cfg, certificate=not args.no_certificate)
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

    def progress(c) -> None:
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
    best, allc = search(cfg, kind, hal_name, args.plant_set, processes=args.processes, progress=progress)
    if best.score == float("inf"):
        n_rej = sum(not c.certified for c in allc)
        print(f"no certified {kind.value.upper()} candidate that settles among {len(allc)} "
              f"({n_rej} not certified): `hydrotrack tune` shows why", file=sys.stderr)
        return 1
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
    from daemon.loop.latency_test import cli_main

    return cli_main(args.seconds, args.compare_cyclictest, args.json, busy_wait_s=args.busy_wait_us * 1e-6)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hydrotrack", description="electrohydraulic axis controller")
    sub = p.add_subparsers(dest="command", required=True)

    c = sub.add_parser("check-config", help="validate a config file; print every error with its field path")
    c.add_argument("file", type=Path)
    c.set_defaults(func=cmd_check_config)

    t = sub.add_parser("tune", help="gain design (Studenny + observer rules), like the paper's Table II")
    _add_config(t)
    t.add_argument("--json", action="store_true")
    t.add_argument("--from", dest="from_dir", type=Path, default=None, metavar="DIR",
                   help="propose i_th and the friction-observer gain from the quasistatic and convergence "
                        "summaries in DIR (written by `hydrotrack experiment ... --out DIR`)")
    t.add_argument("--plot", type=Path, default=None, metavar="DIR",
                   help="draw the open loop's Bode and Nyquist plots, margins marked, into DIR (matplotlib)")
    t.add_argument("--no-certificate", action="store_true",
                   help="leave out the stability certificate (linear loop model and lap-free hold run)")
    t.set_defaults(func=cmd_tune)

    for name, kind in (("tune-pd", "pd"), ("tune-afc", "afc")):
        tp = sub.add_parser(name, help=f"search the best {kind.upper()} gains for the plant on the compare move")
        _add_config(tp)
        _add_plant(tp)
        tp.add_argument("--processes", type=int, default=2)
        tp.add_argument("--json", action="store_true")
        tp.set_defaults(func=cmd_tune_search, kind=kind)

    lt = sub.add_parser("latency-test", help="run the 1 kHz loop with no hardware; print wake latency and compute time")
    lt.add_argument("--seconds", type=float, default=10.0)
    lt.add_argument("--compare-cyclictest", action="store_true",
                    help="alternate with cyclictest (Debian rt-tests) at the same period; print the ratios")
    lt.add_argument("--busy-wait-us", type=float, default=0.0, help="spin this long before each deadline")
    lt.add_argument("--json", action="store_true")
    lt.set_defaults(func=cmd_latency_test)

    from daemon.experiments.cli import add_experiment_parsers
    from daemon.runtime.cli import add_runtime_parsers

    from daemon.net.cli import add_net_parsers

    add_experiment_parsers(sub, _add_config, _add_plant)
    add_runtime_parsers(sub, _add_config)
    add_net_parsers(sub, _add_config)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(str(exc), file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
