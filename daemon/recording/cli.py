"""``hydrotrack plot F.mcap|F.csv [--out F.png]`` and ``hydrotrack recording-info F.mcap``.

Exit codes: 0 done; 2 the file is not a recording (missing, wrong format, not closed properly) or
a library the command needs is not installed.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def add_recording_parsers(sub) -> None:
    p = sub.add_parser("plot", help="draw a recording (MCAP or CSV) like `make demo` draws its run",
                       description="Desired against measured position of every axis and the following error, "
                                   "from a recording of `hydrotrack run --record`, `hydrotrack record` or an "
                                   "experiment. Example: hydrotrack plot demo-out/telemetry.mcap --out run.png")
    p.add_argument("file", type=Path, metavar="FILE.mcap|FILE.csv", help="the recording to draw (MCAP or CSV)")
    p.add_argument("--out", type=Path, default=None, metavar="FILE.png", help="output PNG (default: FILE with .png)")
    p.add_argument("--title", default=None, help="figure title (default: the file name)")
    p.set_defaults(func=cmd_plot)

    i = sub.add_parser("recording-info", help="channels, schemas and message counts of an MCAP recording "
                                              "(what `mcap info` lists)")
    i.add_argument("file", type=Path, metavar="FILE.mcap", help="the MCAP recording to summarise")
    i.add_argument("--json", action="store_true", help="machine-readable")
    i.set_defaults(func=cmd_info)


def cmd_plot(args: argparse.Namespace) -> int:
    from daemon.recording.plot import plot_run
    from daemon.recording.reader import RecordingError, load

    try:
        data = load(args.file)
        out = plot_run(data, args.out or args.file.with_suffix(".png"), title=args.title)
    except (RecordingError, RuntimeError) as exc:
        print(f"hydrotrack plot: {exc}", file=sys.stderr)
        return 2
    n = {a: len(d["t_s"]) for a, d in data.axes.items()}
    print(f"wrote {out} ({', '.join(f'{a}: {k} samples' for a, k in n.items())})")
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    from daemon.recording.reader import RecordingError, format_summary, mcap_summary

    try:
        s = mcap_summary(args.file)
    except ImportError:
        print("hydrotrack recording-info: needs the 'mcap' package: pip install 'hydrotrack[viz]'", file=sys.stderr)
        return 2
    except (RecordingError, OSError, Exception) as exc:  # noqa: BLE001 - the mcap package's errors vary
        print(f"hydrotrack recording-info: {args.file}: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(s, indent=2) if args.json else format_summary(args.file, s))
    return 0
