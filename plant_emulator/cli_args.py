"""Command-line options both emulator faces (UDP ``udp_face/server.py``, CAN ``can_face/server.py``) share,
and the exit codes of ``hydrotrack-emulator``."""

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
