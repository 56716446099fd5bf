"""``hydrotrack experiment ...``: the experiment sub-commands (parsers and handlers)."""

from __future__ import annotations

import argparse
import json
import sys
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from daemon.config import DaemonConfig, load_config
from daemon.exit_codes import FAILED, UNREACHABLE, USAGE

#: Where the commissioning experiments write when --out is not given (``hydrotrack tune --from`` reads it).
DEFAULT_OUT = Path("commissioning-out")
#: Exit status of an experiment that refused to start or stopped on a fault (the message says why):
#: the table's "refused or failed" (daemon/exit_codes.py), as a target the daemon rejects.
EXIT_REFUSED = FAILED
REALTIME_HELP = ("run in real time: the emulator started for the run is in real time and the daemon's loop "
                 "ticks on its own thread at the sample rate (default: lockstep, where one is possible)")


def cmd_experiment_compare(args: argparse.Namespace) -> int:
    from daemon.experiments import compare as cmp
    from daemon.experiments import compare_moves as moves
    from daemon.experiments.session import ExperimentAborted, ExperimentRefused
    from daemon.progress import TaskProgress
    from hal import HalError

    cfg = load_config(args.config)
    hal_name = args.hal or cfg.hal.backend
    try:
        plan = moves.move_plan(cfg, args.move)
        with TaskProgress(f"compare ({args.move} move): AFC, equal-effort PD, Table II PD through HAL {hal_name}",
                          None, "") as bar:
            runs = cmp.compare(cfg, hal_name, args.plant_set, realtime=args.realtime, plan=plan)
            bar.done()
    except (ExperimentRefused, ExperimentAborted) as exc:
        print(f"hydrotrack experiment compare: {exc}", file=sys.stderr)
        return EXIT_REFUSED
    except HalError as exc:  # the HAL, or the emulator process started for the run
        print(f"hydrotrack experiment compare: HAL {hal_name}: {exc}", file=sys.stderr)
        return UNREACHABLE
    s = cmp.summary(runs, plan, args.move, cfg.sample_period_s, moves.ideal_response_rms_m(cfg, plan))
    if args.json:
        print(json.dumps(s, indent=2))
    else:
        e = cfg.experiments.compare
        print(f"compare ({args.move} move): axis {e.axis}, quintic {plan.start_m * 1e3:.1f} -> "
              f"{plan.target_m * 1e3:.1f} mm in {plan.duration_s:.3f} s, HAL {hal_name}, seed {e.seed}"
              f"{', real time' if args.realtime else ''}; ideal eq. 32 response "
              f"{float(s['move']['ideal_eq32_rms_position_m']) * 1e3:.4f} mm by eq. 33")
        print(cmp.format_table(s))
    if args.out:
        paths = cmp.write_outputs(runs, cfg, args.out, args.move)
        if not args.json:
            for p in paths:
                print(f"wrote {p}")
    return 0



# -- the commissioning experiments (paper section V and Fig. 20) ---------------------------------------

@dataclass(frozen=True)
class _Spec:
    """One commissioning experiment: its config table and the module that runs and analyses it."""

    table: str  # the [experiments.<table>] it takes its settings from
    module: str
    help: str


SPECS: dict[str, _Spec] = {
    "quasistatic": _Spec("quasistatic", "daemon.experiments.quasistatic",
                         "open-loop quasi-static friction test: deadband, breakaway, i_th, hysteresis (Figs. 7-9)"),
    "observer-offline": _Spec("observer", "daemon.experiments.observer_offline",
                              "P control on a sinusoid, Friedland-Park observer off-line: "
                              "Coulomb friction (Figs. 10-11)"),
    "convergence": _Spec("convergence", "daemon.experiments.convergence",
                         "reset the friction estimate mid-run; decay against eq. 12, pole of eq. 14 (Fig. 12)"),
    "observer-online": _Spec("observer", "daemon.experiments.observer_online",
                             "the modified observer live in the loop against off-line and true values (Fig. 13)"),
    "near-limit": _Spec("near_limit", "daemon.experiments.near_limit",
                        "the tracking comparison on a move within approach_m of both soft limits (Fig. 20)"),
}


class UsageError(Exception):
    """A bad ``--set``: the message names the field."""


def _parse_value(text: str) -> Any:
    """A TOML value (number, bool, string in quotes); a bare word is taken as a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def experiment_settings(cfg: DaemonConfig, name: str, axis: str | None, sets: list[str]) -> BaseModel:
    """The experiment's config table with ``--axis`` and every ``--set FIELD=VALUE`` applied, validated."""
    spec = SPECS[name]
    base: BaseModel = getattr(cfg.experiments, spec.table)
    data = base.model_dump()
    for item in sets:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise UsageError(f"--set {item!r}: expected FIELD=VALUE")
        if key not in type(base).model_fields:
            raise UsageError(f"--set {key}: no such field in [experiments.{spec.table}] "
                             f"(fields: {', '.join(type(base).model_fields)})")
        data[key] = _parse_value(value.strip())
    if axis is not None:
        data["axis"] = axis
    try:
        return type(base).model_validate(data)
    except ValidationError as exc:
        msgs = "; ".join(f"experiments.{spec.table}.{'.'.join(str(p) for p in e['loc'])}: {e['msg']}"
                         for e in exc.errors())
        raise UsageError(msgs) from None


def run_experiment(cfg: DaemonConfig, name: str, settings: BaseModel, hal_name: str, plant_set: list[str],
                   out: Path | None, quiet: bool = False,
                   realtime: bool = False) -> tuple[dict[str, object], str, list[Path]]:
    """Run, analyse and (with ``out``) write one experiment: (summary, printable table, files)."""
    import importlib

    mod = importlib.import_module(SPECS[name].module)
    if name == "near-limit":
        runs, _plan, info = mod.run(cfg, settings, hal_name, plant_set, quiet=quiet, realtime=realtime)
        summary = mod.summary(cfg, settings, hal_name, runs, info)
        paths = mod.write_outputs(cfg, settings, runs, summary, out) if out is not None else []
        return summary, mod.format_summary(summary), paths
    r = mod.run(cfg, settings, hal_name, plant_set, quiet=quiet, realtime=realtime)
    summary = mod.analyse(r)
    paths = mod.write_outputs(r, summary, out) if out is not None else []
    return summary, mod.format_summary(summary), paths


def cmd_experiment_commissioning(args: argparse.Namespace) -> int:
    from daemon.experiments.outputs import dumps
    from daemon.experiments.session import ExperimentAborted, ExperimentRefused
    from hal import HalError

    cfg = load_config(args.config)
    name = args.experiment
    try:
        settings = experiment_settings(cfg, name, args.axis, args.set)
    except UsageError as exc:
        print(f"hydrotrack experiment {name}: {exc}", file=sys.stderr)
        return USAGE
    hal_name = args.hal or cfg.hal.backend
    out = None if args.no_out else args.out
    try:
        summary, table, paths = run_experiment(cfg, name, settings, hal_name, args.plant_set, out, quiet=args.quiet,
                                               realtime=args.realtime)
    except ExperimentRefused as exc:
        print(f"hydrotrack experiment {name}: refused: {exc}", file=sys.stderr)
        return EXIT_REFUSED
    except ExperimentAborted as exc:
        print(f"hydrotrack experiment {name}: aborted: {exc}", file=sys.stderr)
        return EXIT_REFUSED
    except HalError as exc:  # the HAL, or the emulator process started for the run
        print(f"hydrotrack experiment {name}: HAL {hal_name}: {exc}", file=sys.stderr)
        return UNREACHABLE
    if args.json:
        print(dumps(summary))
    else:
        print(table)
        for p in paths:
            print(f"wrote {p}")
    return 0


COMPARE_DESCRIPTION = """\
The paper's experiment (section VII): the same quintic move ([experiments.compare] of the config)
under PD and under acceleration feedback (AFC), through the HAL backend; prints the table of RMS
position and velocity error and lag, and with --out writes each run's CSV and the PNG plots
(Figs. 16-19; the plots need the [plots] extra)."""

#: An example for each experiment's --help.
EXAMPLES = {
    "quasistatic": "hydrotrack experiment quasistatic --axis x --set period_s=20 --out commissioning-out",
    "observer-offline": "hydrotrack experiment observer-offline --set cycles=4 --json",
    "convergence": "hydrotrack experiment convergence --axis y --out commissioning-out",
    "observer-online": "hydrotrack experiment observer-online --hal emulator --no-out",
    "near-limit": "hydrotrack experiment near-limit --out commissioning-out",
}


def add_experiment_parsers(sub, add_config: Callable[[argparse.ArgumentParser], None],
                           add_plant: Callable[[argparse.ArgumentParser], None]) -> None:
    e = sub.add_parser("experiment", help="run an experiment through a HAL backend",
                       description="The paper's tracking comparison and the commissioning experiments of an axis "
                                   "(section V), each through a HAL backend, lockstep where it can.",
                       epilog="examples:\n  hydrotrack experiment compare --json\n"
                              "  hydrotrack experiment quasistatic --axis x --out commissioning-out\n"
                              "  hydrotrack tune --from commissioning-out")
    esub = e.add_subparsers(dest="experiment", required=True, metavar="EXPERIMENT")
    ec = esub.add_parser("compare", help="PD vs acceleration feedback on the same quintic move (paper section VII)",
                         description=COMPARE_DESCRIPTION,
                         epilog="examples:\n  hydrotrack experiment compare --out demo-out/compare\n"
                                "  hydrotrack experiment compare --hal can --json")
    add_config(ec)
    add_plant(ec)
    ec.add_argument("--out", type=Path, default=None, metavar="DIR", help="write CSVs and PNG plots here")
    ec.add_argument("--json", action="store_true", help="print the summary as JSON (SI units) on stdout")
    ec.add_argument("--realtime", action="store_true", help=REALTIME_HELP)
    ec.add_argument("--move", choices=("paper", "demanding", "near-limit"), default="paper",
                    help="paper: [experiments.compare]; demanding: 150 mm back whose ideal eq. 32 response has "
                         "the paper's 0.047 mm; near-limit: the Fig. 20 move (default paper)")
    ec.set_defaults(func=cmd_experiment_compare)
    for name, spec in SPECS.items():
        p = esub.add_parser(name, help=spec.help,
                            description=f"{spec.help}.\nSettings: [experiments.{spec.table}] of the config; "
                                        "--set overrides one field for this run.\nProgress goes to stderr "
                                        "(on a terminal only).",
                            epilog=f"example:\n  {EXAMPLES[name]}")
        add_config(p)
        add_plant(p)
        p.add_argument("--axis", default=None, metavar="AXIS",
                       help=f"axis to run on (default: experiments.{spec.table}.axis)")
        p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                       help=f"override a field of [experiments.{spec.table}], its unit in its name "
                            "(e.g. period_s=20); repeatable")
        p.add_argument("--out", type=Path, default=DEFAULT_OUT, metavar="DIR",
                       help=f"write the CSV, PNG plots and JSON summary here (default: {DEFAULT_OUT}/)")
        p.add_argument("--no-out", action="store_true", help="write nothing; print only")
        p.add_argument("--json", action="store_true", help="print the summary as JSON (SI units) on stdout")
        p.add_argument("--quiet", action="store_true", help="no progress on stderr")
        p.add_argument("--realtime", action="store_true", help=REALTIME_HELP)
        p.set_defaults(func=cmd_experiment_commissioning)
