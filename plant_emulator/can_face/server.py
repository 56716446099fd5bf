"""The emulator process with a CAN face: ``hydrotrack-emulator serve --face can ...``.

Its command line is ``hydrotrack-emulator`` (``python -m plant_emulator``; ``plant_emulator/cli.py``):

    hydrotrack-emulator serve --face can [--config F] [--plant-set K=V ...] [--lockstep] [--axes x,y]
                            [--host 127.0.0.1] [--port 29536] [--channel can0] [--control-port 0]
                            [--interface socketcand] [--seed N] [--failsafe-current-mA 0]
                            [--position-step-nm N] [--master-node-id 127]
    hydrotrack-emulator fault  --face can --port CONTROL_PORT KIND [--axis x] [--device valve] [args]
    hydrotrack-emulator clear  --face can --port CONTROL_PORT [--axis x] [--device d] [--kind K]
    hydrotrack-emulator status --face can --port CONTROL_PORT

``--interface socketcand`` (default) serves the bus itself on ``--host``/``--port`` (TCP) for
python-can's ``socketcand`` interface; any other python-can interface (``socketcan`` with
``--channel vcan0``, a real adapter) puts the devices on that bus instead. The control channel is UDP
on ``--control-port`` with ``hal.wire`` CONTROL frames (the UDP emulator's protocol): ping, info,
status, node (``node_id``: one device in detail), fault, clear, subscribe_truth / unsubscribe_truth
(TRUTH frames at every sample instant, the experiments' ground truth). Fault kinds: the plant's
(dropout, stuck, spikes, open_circuit, supply_loss, valve_stuck) and the bus's (heartbeat_stop,
pdo_stop, emcy, valve_fault, garbage, bus_errors, bus_silent, bus_off), see
``plant_emulator/can_face/face.py``.

On start the process prints one JSON line, ``{"event": "listening", "port": ..., "control_port": ...}``
(so ``--port 0`` works), and exits cleanly on SIGTERM/SIGINT.
"""

from __future__ import annotations

import argparse
import gc
import json
import signal
import socket
import sys
from collections.abc import Sequence
from typing import Any

from hal import wire
from plant_emulator import control_commands
from plant_emulator.can_face.face import CAN_KINDS, KINDS, ROLES, CanFace
from plant_emulator.can_face.loop import serve
from plant_emulator.can_face.transport import PythonCanPort, SocketcandServer
from plant_emulator.cli_args import EXIT_UNREACHABLE, add_client_args, add_serve_args
from plant_emulator.faults import FaultError
from plant_emulator.params import load_plant_params_or_report
from plant_emulator.realtime import add_realtime_args, setup_face_realtime

DEFAULT_PORT = 29536  # socketcand's usual port


class CanEmulatorProcess:
    """The face, its bus endpoint, the control socket and the truth subscribers."""

    def __init__(self, face: CanFace, port: Any, control_host: str, control_port: int) -> None:
        self.face = face
        self.port = port
        self.ctrl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.ctrl.bind((control_host, control_port))
        self.ctrl.setblocking(False)
        self.control_port = self.ctrl.getsockname()[1]
        self.subscribers: list[tuple[str, int]] = []
        self._rx = bytearray(wire.MAX_DATAGRAM)
        self._tw = wire.TruthWriter(len(face.axes))
        self.running = False
        face.on_sample = self._on_sample

    def _on_sample(self, seq: int, t_ns: int) -> None:
        if not self.subscribers:
            return
        view = self._pack_truth(seq, t_ns)
        for addr in self.subscribers:
            try:
                self.ctrl.sendto(view, addr)
            except OSError:
                pass

    def _pack_truth(self, seq: int, t_ns: int) -> memoryview:
        tw = self._tw
        for k, a in enumerate(self.face.ax):
            p = a.plant
            tw.axis(k, p.position_m, p.velocity_m_per_s, p.acceleration_m_per_s2, p.friction_N, p.spool,
                    p.p_head_Pa, p.p_rod_Pa, self.face.applied_A[k])
        return tw.head(seq, t_ns, wire.SF_LOCKSTEP if self.face.lockstep else 0)

    def info(self) -> dict[str, Any]:
        f = self.face
        d: dict[str, Any] = {"axes": list(f.axes), "lockstep": f.lockstep, "period_s": f.period_s,
                             "nodes": f.node_ids, "master_node_id": f.master_node_id,
                             "control_port": self.control_port}
        if isinstance(self.port, SocketcandServer):
            d.update(interface="socketcand", host=self.port.host, port=self.port.port, channel=self.port.channel)
        else:
            d.update(interface=type(self.port.bus).__name__, channel=str(self.port.bus.channel_info))
        return d

    # -- the control commands (plant_emulator/control_commands.py) ------------------------------
    def _control(self, req: dict[str, Any], addr: tuple[str, int]) -> dict[str, Any]:
        return control_commands.dispatch(self, req, addr)

    def status(self) -> dict[str, Any]:
        out = {**self.info(), **self.face.status()}
        if isinstance(self.port, SocketcandServer):
            out["bus"] = dict(self.port.counters, connected=len(self.port.clients))
        return out

    def send_truth(self, addr: tuple[str, int]) -> None:
        f = self.face
        self.ctrl.sendto(self._pack_truth(f.sample_seq, f.t_ns), addr)

    def inject(self, kind: str, axis: str | None = None, device: str | None = None, **args: Any) -> None:
        self.face.inject(kind, axis, device, **args)

    def clear(self, axis: str | None = None, device: str | None = None, kind: str | None = None) -> None:
        self.face.clear(axis, device, kind)

    def describe_faults(self) -> Any:
        return self.face.describe_faults()

    def extra(self, cmd: object, req: dict[str, Any]) -> dict[str, Any] | None:
        if cmd != "node":
            return None
        node = self.face.by_id.get(int(req.get("node_id", -1)))
        if node is None:
            raise ValueError(f"no node {req.get('node_id')!r}; nodes: {sorted(self.face.by_id)}")
        return node.describe()

    def poll_control(self, *_: object) -> None:
        while True:
            try:
                n, addr = self.ctrl.recvfrom_into(self._rx)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue
            rid = None
            try:
                if wire.validate(self._rx, n) != wire.CONTROL:
                    continue
                req = wire.unpack_control(self._rx, n)
                rid = req.get("id")
                reply = self._control(req, addr)
                reply.update(id=rid, ok=True)
            except (wire.WireError, FaultError, ValueError, TypeError, KeyError) as err:
                reply = {"id": rid, "ok": False, "error": str(err)}
            try:
                payload = wire.pack_control(reply, reply=True)
            except wire.WireError as err:
                payload = wire.pack_control({"id": rid, "ok": False, "error": str(err)}, reply=True)
            try:
                self.ctrl.sendto(payload, addr)
            except OSError:
                pass

    def run(self) -> None:
        self.running = True
        gc.collect()
        gc.freeze()
        selectable = isinstance(self.port, SocketcandServer)
        serve(self.face, self.port, lambda: self.running, extra=[self.ctrl] if selectable else (),
              on_extra=self.poll_control, between=None if selectable else self.poll_control)

    def stop(self, *_: object) -> None:
        self.running = False

    def close(self) -> None:
        self.ctrl.close()
        self.port.close()


# -- command line ----------------------------------------------------------------------------------
def build_serve_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="hydrotrack-emulator serve --face can",
                                 description="plant emulator with a CANopen face: the valve (CiA 408), position "
                                 "(CiA 406) and pressure (CiA 404) devices of every axis on one bus; fault, clear "
                                 "and status --face can reach it on its --control-port",
                                 epilog="examples:\n  hydrotrack-emulator serve --face can --port 29536 --lockstep\n"
                                        "  hydrotrack-emulator fault --face can --port CONTROL_PORT pdo-stop --axis x "
                                        "--device position",
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_serve_args(ap, "each SYNC advances the plant one period (no clock of its own)", "socketcand TCP port",
                   DEFAULT_PORT)
    ap.add_argument("--interface", default="socketcand",
                    help="socketcand: serve the bus on --host/--port (default); else a python-can interface to join")
    ap.add_argument("--channel", default="can0", help="bus name clients open (socketcand) or python-can channel "
                                                      "(default can0)")
    ap.add_argument("--control-port", type=int, default=0, help="UDP control channel (0: ephemeral, printed)")
    ap.add_argument("--position-step-nm", type=int, default=None, metavar="NM",
                    help="0x6005.01 position step, nm (default: the plant's resolution)")
    ap.add_argument("--master-node-id", type=int, default=127, metavar="ID",
                    help="whose heartbeat the valves consume (default 127)")
    add_realtime_args(ap)
    return ap


def serve_main(argv: Sequence[str]) -> int:
    args = build_serve_parser().parse_args(argv)
    params = load_plant_params_or_report(args.config, args.plant_set)
    if params is None:
        return 2
    try:
        face = CanFace(params, args.axes, lockstep=args.lockstep, seed=args.seed,
                       failsafe_current_A=args.failsafe_current_mA * 1e-3, position_step_nm=args.position_step_nm,
                       master_node_id=args.master_node_id)
        if args.interface == "socketcand":
            port: Any = SocketcandServer(args.host, args.port, args.channel)
        else:
            import can

            port = PythonCanPort(can.Bus(interface=args.interface, channel=args.channel))
        proc = CanEmulatorProcess(face, port, args.host, args.control_port)
    except (OSError, ValueError, ImportError) as err:
        print(f"hydrotrack-emulator serve --face can: cannot start: {err}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, proc.stop)
    signal.signal(signal.SIGINT, proc.stop)
    rt = setup_face_realtime(args.rt_priority, args.cpus, args.lockstep)
    print(json.dumps({"event": "listening", "rt": rt, **proc.info()}), flush=True)
    try:
        proc.run()
    finally:
        proc.close()
        print(json.dumps({"event": "stopped", **face.counters}), file=sys.stderr, flush=True)
    return 0


def build_fault_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="hydrotrack-emulator fault --face can",
                                 description="inject a fault into the CAN face")
    ap.add_argument("kind", choices=sorted(set(KINDS) | {k.replace("_", "-") for k in KINDS}), help="the fault")
    _client_args(ap)
    ap.add_argument("--axis", default=None, help="axis name (default: every axis)")
    ap.add_argument("--device", choices=ROLES, default=None,
                    help="heartbeat_stop, pdo_stop, emcy, garbage: which device")
    ap.add_argument("--code", type=_int_auto, default=None, help="emcy/valve_fault: EMCY error code (e.g. 0x5000)")
    ap.add_argument("--what", choices=["wrong_length", "foreign"], default=None, help="garbage: which kind")
    ap.add_argument("--per-sync", type=int, default=None, metavar="N",
                    help="garbage foreign / bus_errors: frames per SYNC")
    ap.add_argument("--value-counts", type=int, default=None, metavar="COUNTS",
                    help="stuck: position to freeze at, sensor counts")
    ap.add_argument("--amplitude-counts", type=int, default=None, metavar="COUNTS", help="spikes: +-N counts")
    ap.add_argument("--probability", type=float, default=None, metavar="P", help="spikes: per-sample probability, 0..1")
    ap.add_argument("--which", choices=["head", "rod", "both"], default=None, help="open-circuit transducer")
    ap.add_argument("--pressure-pa", type=float, default=None, metavar="PA",
                    help="supply-loss: remaining supply pressure, Pa")
    ap.add_argument("--current-mA", type=float, default=None, metavar="MA", help="valve-stuck: frozen current, mA")
    return ap


def _int_auto(text: str) -> int:
    """An integer in any base Python reads (0x5000); a clean usage error otherwise."""
    try:
        return int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None


def _client_args(ap: argparse.ArgumentParser) -> None:
    add_client_args(ap, "the control port the emulator printed (control_port)", None)


def client_main(argv: Sequence[str], cmd: str) -> int:
    """``fault``, ``clear`` or ``status`` (``cmd``) against a running CAN face."""
    from plant_emulator.control_channel import ControlError, request

    if cmd == "fault":
        a = build_fault_parser().parse_args(argv)
        fields: dict[str, Any] = {"kind": a.kind.replace("-", "_"), "axis": a.axis, "device": a.device}
        for name, value in (("code", a.code), ("what", a.what), ("per_sync", a.per_sync),
                            ("value_counts", a.value_counts), ("amplitude_counts", a.amplitude_counts),
                            ("probability", a.probability), ("which", a.which), ("pressure_Pa", a.pressure_pa),
                            ("current_A", None if a.current_mA is None else a.current_mA * 1e-3)):
            if value is not None:
                fields[name] = value
    else:
        ap = argparse.ArgumentParser(prog=f"hydrotrack-emulator {cmd} --face can",
                                     description="clear injected faults" if cmd == "clear" else
                                     "the CAN face's state (devices, faults, counters) as JSON")
        _client_args(ap)
        if cmd == "clear":
            ap.add_argument("--axis", default=None, help="only this axis (default: every axis)")
            ap.add_argument("--device", choices=ROLES, default=None, help="only this device")
            ap.add_argument("--kind", default=None, help="only this fault kind")
        a = ap.parse_args(argv)
        fields = {k: getattr(a, k) for k in ("axis", "device", "kind") if cmd == "clear"}
    try:
        reply = request(a.host, a.port, cmd, a.timeout_s, **fields)
    except ControlError as err:
        print(f"hydrotrack-emulator {cmd} --face can: {err}", file=sys.stderr)
        return EXIT_UNREACHABLE
    print(json.dumps(reply.get("faults", reply) if cmd != "status" else reply, indent=None if cmd != "status" else 2))
    return 0


__all__ = ["CAN_KINDS", "CanEmulatorProcess", "client_main", "serve_main"]
