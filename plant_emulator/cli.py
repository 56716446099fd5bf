"""``hydrotrack-emulator``: for now, load and validate the plant parameters and print them.

    hydrotrack-emulator [--config plant.toml] [--plant-set friction.coulomb_N=180 ...] --print-params
    hydrotrack-emulator --bench 10     # real-time factor of one axis (a figure, not a test)
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from plant_emulator.params import load_plant_params_or_report


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="hydrotrack-emulator", description="hydrotrack plant emulator")
    ap.add_argument("--config", type=Path, default=None, help="plant TOML (default: config/plant.toml)")
    ap.add_argument("--plant-set", action="extend", nargs="+", default=[], metavar="KEY=VALUE",
                    help="override a parameter by dotted path, e.g. friction.coulomb_N=180")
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


def main(argv: Sequence[str] | None = None) -> int:
    """``--print-params`` and ``--bench`` are handled here; everything else runs the emulator
    process (``plant_emulator.server``: serve, fault, clear, status)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--print-params" not in argv and "--bench" not in argv:
        from plant_emulator.server import main as server_main

        return server_main(argv)
    args = build_parser().parse_args(argv)
    params = load_plant_params_or_report(args.config, args.plant_set)
    if params is None:
        return 2
    if args.print_params:
        print(json.dumps(params.model_dump(mode="json"), indent=2))
    if args.bench is not None:
        rtf = bench(params, args.bench)
        print(f"real-time factor, one axis, {params.integration.substeps_per_sample} RK4 sub-steps: "
              f"{rtf:.1f} simulated s per wall s")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
