"""The stand-in vision computer: sends each fish's cut target over Zenoh at the line's pace and
waits for the daemon's per-target events.

``python examples/vision_computer --connect tcp/127.0.0.1:P [--count 24] [--pace-s 0.8] [--out DIR]``

An example of a client, not part of the daemon: it uses only the daemon's public client
(``daemon.net.client.DaemonClient``) and its config loader, as a real vision computer would.

Every target goes as a Zenoh query on ``hydrotrack/<machine>/targets`` (the reply says accepted or
rejected, with the reason); ``in_position`` / ``aborted`` / ``fault`` events come on ``events``.
A target counts as done when its ``in_position`` arrives; the per-target results go to
``DIR/targets.json`` and a table on stdout. Exit 0 only if every target reached in_position.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path

from fish import fish_line  # beside this file: run as a directory, it is on sys.path

from daemon.config import load_config


class Results:
    def __init__(self) -> None:
        self.by_id: dict[str, dict] = {}
        self.faults: list[dict] = []
        self.cond = threading.Condition()

    def on_event(self, ev: dict) -> None:
        with self.cond:
            tid = ev.get("target_id")
            kind = ev.get("kind")
            if kind == "fault":
                self.faults.append(ev)
            if tid in self.by_id and kind in ("in_position", "aborted", "rejected"):
                r = self.by_id[tid]
                r.setdefault("events", []).append(kind)
                if kind == "in_position":
                    r["t_in_position_mono"] = time.monotonic()
                    r["in_position"] = ev.get("data", {})
            self.cond.notify_all()

    def wait_done(self, tid: str, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while "in_position" not in self.by_id[tid] and not self.faults:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.cond.wait(left)
            return "in_position" in self.by_id[tid]


def row(r: dict) -> dict:
    ip = r.get("in_position") or {}
    axes = ip.get("axes", {})
    return {
        "id": r["id"], "x_m": r["x_m"], "y_m": r["y_m"], "accepted": r["accepted"], "reason": r.get("reason"),
        "time_to_in_position_s": ip.get("time_to_in_position_s"),
        "latency_to_in_position_s": (r["t_in_position_mono"] - r["t_sent_mono"]) if "t_in_position_mono" in r else None,
        "final_error_m": max((abs(a["final_error_m"]) for a in axes.values()), default=None),
        "peak_following_error_m": max((a["peak_following_error_m"] for a in axes.values()), default=None),
    }


def format_table(rows: list[dict]) -> str:
    out = ["target      x mm    y mm  accepted  in position after   final error  peak following error",
           "                                     (daemon)  (sent)      (max axis)    (max axis)"]
    for r in rows:
        t = r["time_to_in_position_s"]
        lat = r["latency_to_in_position_s"]
        fe, pe = r["final_error_m"], r["peak_following_error_m"]
        out.append(f"{r['id']:<9} {r['x_m'] * 1e3:7.1f} {r['y_m'] * 1e3:7.1f}  {'yes' if r['accepted'] else 'NO':<8}  "
                   + (f"{t:6.3f} s {lat:6.3f} s" if t is not None else "    --        --  ")
                   + (f"   {fe * 1e6:7.0f} um    {pe * 1e3:7.3f} mm" if fe is not None else "        --             --")
                   + ("" if r["accepted"] else f"   ({r['reason']})"))
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python examples/vision_computer", description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, default=None)
    ap.add_argument("--connect", action="append", default=None, help="the daemon's Zenoh endpoint")
    ap.add_argument("--count", type=int, default=24)
    ap.add_argument("--pace-s", type=float, default=0.8, help="one fish every this many seconds")
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    from daemon.net.client import DaemonClient

    cfg = load_config(args.config)
    fish = fish_line(args.count, args.seed)
    res = Results()
    with DaemonClient(cfg, connect=args.connect, timeout_s=3.0) as client:
        if not client.alive(10.0):
            print("vision: no daemon on Zenoh", file=sys.stderr)
            return 1
        sub = client.subscribe_events(res.on_event)
        try:
            r = client.command("enable")
            if not r.get("ok"):
                print(f"vision: enable refused: {r}", file=sys.stderr)
                return 1
            time.sleep(0.1)
            t0 = time.monotonic()
            for k, f in enumerate(fish):
                time.sleep(max(0.0, t0 + k * args.pace_s - time.monotonic()))
                with res.cond:
                    res.by_id[f.target_id] = {"id": f.target_id, "x_m": f.x_m, "y_m": f.y_m,
                                              "t_sent_mono": time.monotonic()}
                reply = client.send_target(f.payload())
                with res.cond:
                    res.by_id[f.target_id].update(accepted=bool(reply.get("accepted")), reason=reply.get("reason"))
                if reply.get("accepted"):
                    res.wait_done(f.target_id, args.pace_s * 2)
                if res.faults:
                    break
            time.sleep(0.3)
        finally:
            sub.undeclare()
    rows = [row(res.by_id[f.target_id]) for f in fish if f.target_id in res.by_id]
    print(format_table(rows), flush=True)
    done = sum(r["time_to_in_position_s"] is not None for r in rows)
    codes = [e["data"].get("code") for e in res.faults]
    print(f"\n{done} of {len(fish)} targets in position; faults: {codes or 'none'}")
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "targets.json").write_text(json.dumps({"targets": rows, "faults": res.faults}, indent=2))
    return 0 if done == len(fish) and not res.faults else 1


if __name__ == "__main__":
    sys.exit(main())
