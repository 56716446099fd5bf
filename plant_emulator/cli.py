"""``hydrotrack-emulator`` (also ``python -m plant_emulator``): the plant emulator's one command line.

    hydrotrack-emulator [serve] [--face udp|can] [options]       the emulator process (UDP face by default)
    hydrotrack-emulator fault|clear|status [--face udp|can] --port P ...   talk to a running emulator
    hydrotrack-emulator params [--config F] [--plant-set K=V ...]   (also: --print-params)
    hydrotrack-emulator bench SECONDS                              (also: --bench SECONDS)

Both faces take the same sub-commands and the same plant, listening and fail-safe options
(``plant_emulator/cli_args.py``); each face adds its own (the UDP face's watchdog and peer, the
CAN face's bus, channel and control port). Each sub-command parses its own options
(``hydrotrack-emulator serve --face can --help``). Options with no sub-command serve.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

from plant_emulator.cli_args import EXIT_OK, EXIT_USAGE, FACES, add_plant_config_args
from plant_emulator.params import load_plant_params_or_report

SUBCOMMANDS = {
    "serve": "run the emulator process: --face udp (hal.wire, the default) or --face can (CANopen devices "
             "on a socketcand/python-can bus); the default when no sub-command is given",
    "fault": "inject a fault into a running emulator of either face (stuck, spikes, supply-loss, ...; UDP: "
             "delay, loss; CAN: pdo-stop, emcy, bus-off, ...)",
    "clear": "clear injected faults of a running emulator of either face",
    "status": "a running emulator's state as JSON (either face)",
    "params": "validate the plant parameters and print them as JSON (also: --print-params)",
    "bench": "real-time factor of one axis: simulated seconds per wall second (also: --bench SECONDS)",
}

EPILOG = """\
examples:
  hydrotrack-emulator --port 0 --lockstep             # serve, an ephemeral port (printed)
  hydrotrack-emulator fault --port 47100 stuck --axis x
  hydrotrack-emulator serve --face can --port 29536
  hydrotrack-emulator status --face can --port CONTROL_PORT
  hydrotrack-emulator params --plant-set friction.coulomb_N=180
  hydrotrack-emulator completion bash > /etc/bash_completion.d/hydrotrack-emulator

exit codes (as every hydrotrack command):
  0 done; 1 failed; 2 usage (bad option, invalid plant config); 3 no emulator answered"""


def version() -> str:
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("hydrotrack")
    except PackageNotFoundError:
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser: the sub-commands for --help and completion; each parses its own options."""
    ap = argparse.ArgumentParser(prog="hydrotrack-emulator", description="hydrotrack plant emulator: the "
                                 "two-axis electrohydraulic machine in a process, for the daemon's HAL",
                                 epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--version", action="version", version=f"hydrotrack-emulator {version()}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    for name, text in SUBCOMMANDS.items():
        sub.add_parser(name, help=text, add_help=False)
    c = sub.add_parser("completion", help="print a shell completion script (bash, zsh, tcsh)")
    c.add_argument("shell", choices=("bash", "zsh", "tcsh"), help="the shell")
    return ap


def build_params_parser(prog: str = "hydrotrack-emulator params") -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=prog, description=SUBCOMMANDS["params"],
                                 epilog="example:\n  hydrotrack-emulator params --plant-set friction.coulomb_N=180",
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_plant_config_args(ap)
    return ap


def build_bench_parser(prog: str = "hydrotrack-emulator bench") -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=prog, description=SUBCOMMANDS["bench"] + " (a figure, not a test)",
                                 epilog="example:\n  hydrotrack-emulator bench 10",
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("seconds", type=float, metavar="SECONDS", help="simulated time to step one axis, s")
    add_plant_config_args(ap)
    return ap


def build_legacy_parser() -> argparse.ArgumentParser:
    """``--print-params`` / ``--bench SECONDS``: the spellings before the sub-commands."""
    ap = argparse.ArgumentParser(prog="hydrotrack-emulator", description="(old spelling of params and bench)")
    add_plant_config_args(ap)
    ap.add_argument("--print-params", action="store_true", help="print the validated parameters as JSON")
    ap.add_argument("--bench", type=float, default=None, metavar="SECONDS",
                    help="step one axis for SECONDS of simulated time and print the real-time factor")
    return ap


def bench(params, sim_s: float) -> float:
    """Simulated seconds per wall second for one axis (step + measure each sample)."""
    import math
    import time

    from plant_emulator.model import AxisPlant

    plant = AxisPlant(params)
    n = max(1, int(sim_s / params.sensors.sample_period_s))
    t0 = time.perf_counter()
    for k in range(n):
        plant.step(0.010 * math.sin(2 * math.pi * 0.5 * k * 1e-3))
        plant.measure()
    return n * params.sensors.sample_period_s / (time.perf_counter() - t0)


def _params_and_bench(config, plant_set, print_params: bool, bench_s: float | None) -> int:
    params = load_plant_params_or_report(config, plant_set)
    if params is None:
        return EXIT_USAGE
    if print_params:
        print(json.dumps(params.model_dump(mode="json"), indent=2))
    if bench_s is not None:
        rtf = bench(params, bench_s)
        print(f"real-time factor, one axis, {params.integration.substeps_per_sample} RK4 sub-steps: "
              f"{rtf:.1f} simulated s per wall s")
    return EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    try:
        return _main(argv)
    except BrokenPipeError:  # `hydrotrack-emulator params | head`: the reader left; not an error of ours
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK


def _main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    head = argv[0] if argv else None
    if head in ("-h", "--help", "--version"):
        build_parser().parse_args(argv)  # prints and exits
        return EXIT_OK
    if head == "completion":
        import shtab

        args = build_parser().parse_args(argv)
        print(shtab.complete(build_parser(), shell=args.shell))
        return EXIT_OK
    if head == "params":
        a = build_params_parser().parse_args(argv[1:])
        return _params_and_bench(a.config, a.plant_set, True, None)
    if head == "bench":
        a = build_bench_parser().parse_args(argv[1:])
        return _params_and_bench(a.config, a.plant_set, False, a.seconds)
    if "--print-params" in argv or any(x == "--bench" or x.startswith("--bench=") for x in argv):
        a = build_legacy_parser().parse_args(argv)
        return _params_and_bench(a.config, a.plant_set, a.print_params, a.bench)
    # serve (also with no sub-command: options alone, or no arguments at all), fault, clear, status
    cmd = head if head in FACE_COMMANDS else "serve"
    rest = argv[1:] if head in FACE_COMMANDS else argv
    face = face_of(rest)
    if face is None:
        print(f"hydrotrack-emulator {cmd}: --face must be one of {', '.join(FACES)}", file=sys.stderr)
        return EXIT_USAGE
    if face == "can":
        from plant_emulator.can_face import server as can_server

        return can_server.serve_main(rest) if cmd == "serve" else can_server.client_main(rest, cmd)
    from plant_emulator.udp_face import server as udp_server

    if cmd == "serve":
        return udp_server.serve_main(rest)
    if cmd == "status":
        return udp_server.status_main(rest)
    return udp_server.fault_main(rest, clear=cmd == "clear")


#: The sub-commands each face serves itself (the rest are the emulator's own).
FACE_COMMANDS = ("serve", "fault", "clear", "status")


def face_of(argv: Sequence[str]) -> str | None:
    """The ``--face`` of a face command (the last given; default udp), None when it names no face.
    The face's own parser reads it again (it lists it in its --help)."""
    face = "udp"
    for i, a in enumerate(argv):
        if a == "--face":
            face = argv[i + 1] if i + 1 < len(argv) else ""
        elif a.startswith("--face="):
            face = a.split("=", 1)[1]
    return face if face in FACES else None


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
