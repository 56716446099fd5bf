"""Command-line options both emulator faces (UDP ``udp_face/server.py``, CAN ``can_face/server.py``) share,
the ``--face`` switch of ``hydrotrack-emulator`` and its exit codes."""

from __future__ import annotations

import argparse
from pathlib import Path

# The exit codes of every hydrotrack command (the table is daemon/exit_codes.py; the emulator
# never imports the daemon, so the values are repeated here and a test checks they agree).
EXIT_OK = 0
EXIT_FAILED = 1       # ran and did not succeed
EXIT_USAGE = 2        # bad command line or plant config (argparse's own 2)
EXIT_UNREACHABLE = 3  # no emulator answered on its control port


def axes_arg(text: str) -> list[str]:
    axes = [a.strip() for a in text.split(",") if a.strip()]
    if not axes:
        raise argparse.ArgumentTypeError("need at least one axis name")
    return axes


PLANT_CONFIG_HELP = "plant TOML (default: $HYDROTRACK_CONFIG_DIR/plant.toml, else the packaged plant.toml)"
PLANT_SET_HELP = "override a plant parameter by dotted path, SI units (friction.coulomb_N=180); repeatable"


def add_plant_config_args(ap: argparse.ArgumentParser) -> None:
    """Which plant: its TOML and the overrides (``params``, ``bench`` and both faces)."""
    ap.add_argument("--config", type=Path, default=None, metavar="FILE", help=PLANT_CONFIG_HELP)
    ap.add_argument("--plant-set", action="extend", nargs="+", default=[], metavar="KEY=VALUE", help=PLANT_SET_HELP)


def add_plant_args(ap: argparse.ArgumentParser, lockstep_help: str) -> None:
    """The plant (config, overrides, seed), its axes and the lockstep switch."""
    add_plant_config_args(ap)
    ap.add_argument("--lockstep", action="store_true", help=lockstep_help)
    ap.add_argument("--axes", type=axes_arg, default=["x", "y"], help="comma-separated axis names (default x,y)")
    ap.add_argument("--seed", type=int, default=None, help="axis i uses seed + i (default: the plant's)")


#: The emulator's faces: what ``--face`` picks (``plant_emulator/cli.py``).
FACES = ("udp", "can")
FACE_HELP = "udp: the hal.wire UDP face (default); can: CANopen devices on a socketcand/python-can bus"


def add_face_arg(ap: argparse.ArgumentParser) -> None:
    """``--face``, listed in each face's own parser (the dispatcher has already taken it off)."""
    ap.add_argument("--face", choices=FACES, default="udp", help=FACE_HELP)


def add_serve_args(ap: argparse.ArgumentParser, lockstep_help: str, port_help: str, default_port: int) -> None:
    """What both faces serve with: the plant, the face, where to listen and the valves' fail-safe."""
    add_face_arg(ap)
    add_plant_args(ap, lockstep_help)
    ap.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    ap.add_argument("--port", type=int, default=default_port,
                    help=f"{port_help} (0: ephemeral, printed; default {default_port})")
    ap.add_argument("--failsafe-current-mA", type=float, default=0.0, metavar="MA",
                    help="current of the valve's fail-safe spool position, mA (default 0)")


def add_client_args(ap: argparse.ArgumentParser, port_help: str, default_port: int | None) -> None:
    """How ``fault``/``clear``/``status`` reach a running emulator of either face."""
    add_face_arg(ap)
    ap.add_argument("--host", default="127.0.0.1", help="the emulator's address (default 127.0.0.1)")
    if default_port is None:
        ap.add_argument("--port", type=int, required=True, help=port_help)
    else:
        ap.add_argument("--port", type=int, default=default_port, help=f"{port_help} (default {default_port})")
    ap.add_argument("--timeout-s", type=float, default=1.0, metavar="S",
                    help="how long to wait for the reply, s (default 1)")
