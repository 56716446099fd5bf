"""The emulator process: one ``AxisPlant`` per axis behind a UDP port speaking ``hal.wire``.

Its command line is ``hydrotrack-emulator`` (``python -m plant_emulator``; ``plant_emulator/cli.py``),
the UDP face being the default ``--face udp``:

    hydrotrack-emulator serve [--face udp] [--config F] [--lockstep] [--plant-set K=V ...] [--axes x,y]
                        [--host 127.0.0.1] [--port 47100] [--watchdog-ms 20] [--seed N]
                        [--failsafe-current-mA 0] [--peer HOST:PORT]
    hydrotrack-emulator fault  --port P <kind> [--axis x] [args]     (inject a fault at run time)
    hydrotrack-emulator clear  --port P [--axis x] [--kind K]
    hydrotrack-emulator status --port P

Real time: the plant integrates on CLOCK_MONOTONIC with absolute 1-period deadlines; every period it
takes the newest COMMAND that arrived, steps every axis, samples the sensors and sends one SENSOR frame
to the peer (the last address that sent a COMMAND or HELLO, or ``--peer``).

Lockstep: every COMMAND advances the plant by exactly one period and is answered with the SENSOR
frame of the new instant; a HELLO is answered with the frame of the present instant.

Valve-amplifier watchdog (both modes, wall time): it arms on the first valid COMMAND (a fieldbus
amplifier's watchdog starts with the first telegram); after that, no valid COMMAND for
``--watchdog-ms`` forces every valve to the fail-safe current and sets ST_VALVE_FAILSAFE in every frame
until a valid COMMAND arrives. Real time detects it at the next tick (reaction <= watchdog + one
period + scheduling latency). Lockstep cannot advance without commands, so it sends one unsolicited
SENSOR frame of the same instant with the bit set, and the reply to the next command carries
ST_WATCHDOG_EXPIRED. Before the first command the valves hold the fail-safe current, bit cleared.

On start the process prints one JSON line to stdout, ``{"event": "listening", "port": ...}`` (so
``--port 0`` works), and exits cleanly on SIGTERM/SIGINT.
"""

from __future__ import annotations

import argparse
import gc
import json
import select
import signal
import socket
import sys
import time
from collections import deque
from collections.abc import Sequence
from typing import Any

from hal import wire
from plant_emulator import control_commands
from plant_emulator.cli_args import EXIT_UNREACHABLE, add_client_args, add_serve_args
from plant_emulator.faults import AXIS_KINDS, KINDS, FaultError, FaultState
from plant_emulator.model import AxisPlant
from plant_emulator.params import PlantParams, load_plant_params_or_report
from plant_emulator.realtime import add_realtime_args, setup_face_realtime

DEFAULT_PORT = 47100
DEFAULT_WATCHDOG_MS = 20.0
_MAX_WAIT_S = 0.05  # longest blocking wait, so SIGTERM is seen promptly


class EmulatorServer:
    """Owns the plants, the socket and the fault state. ``run()`` until ``stop()``."""

    def __init__(self, params: PlantParams, axes: Sequence[str] = ("x", "y"), host: str = "127.0.0.1",
                 port: int = DEFAULT_PORT, lockstep: bool = False, watchdog_ms: float = DEFAULT_WATCHDOG_MS,
                 seed: int | None = None, failsafe_current_A: float = 0.0,
                 peer: tuple[str, int] | None = None) -> None:
        if not axes or len(set(axes)) != len(axes):
            raise ValueError(f"axes must be distinct and non-empty, got {list(axes)}")
        self.axes = tuple(axes)
        n = self.n = len(self.axes)
        base_seed = params.seed if seed is None else int(seed)
        self.plants = [AxisPlant(params, seed=base_seed + i) for i in range(n)]
        self.period_s = params.sensors.sample_period_s
        self.period_ns = round(self.period_s * 1e9)
        self.lockstep = bool(lockstep)
        self.watchdog_ns = int(watchdog_ms * 1e6)
        self.failsafe_current_A = float(failsafe_current_A)
        # Plant-side fault hook: the supply pressure, read by the plant on every right-hand side.
        self._nominal_supply_Pa = [p.supply_pressure_Pa for p in self.plants]
        self.faults = FaultState(self.axes, base_seed)
        self._fault_gen = 0

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.host, self.port = self.sock.getsockname()[:2]
        self.peer: tuple[str, int] | None = peer
        self._cmd_addr: tuple[str, int] | None = None
        self._cmd_epoch: int | None = None  # the commanding client's session epoch
        self.subscribers: list[tuple[str, int]] = []

        self._rx = bytearray(wire.MAX_DATAGRAM)
        # This process's session epoch (hal/wire.py): a restarted emulator is a new session to the
        # daemon, which then re-synchronises instead of taking our seq 1 as older than the last one.
        self.epoch = wire.new_epoch()
        self._sw = wire.SensorWriter(n, self.epoch)
        self._tw = wire.TruthWriter(n)
        self._flags = wire.SF_LOCKSTEP if self.lockstep else 0
        # Latest valid command and what the valves actually get.
        self.cmd_current_A = [0.0] * n
        self.cmd_enable = [False] * n
        self.applied_A = [self.failsafe_current_A] * n
        self.last_cmd_seq: int | None = None
        self.cmd_echo = 0
        self.armed = False
        self.failsafe = False
        self._wd_latched = False
        self.last_cmd_ns = 0
        self.watchdog_tripped_ns: int | None = None  # when the watchdog last tripped (status, tests)
        # Last measurement per axis (raw, before the status's valve bits): pos, p_head, p_rod, status.
        self._pos = [0] * n
        self._ph = [0] * n
        self._pr = [0] * n
        self._st = [0] * n
        self._held_pos: list[int | None] = [None] * n  # dropout / stuck hold value
        self.frame_seq = 0
        self.step_count = 0
        self.t_ns = 0
        self._in_q: deque[tuple[int, bytes, tuple[str, int]]] = deque()
        self._out_q: deque[tuple[int, bytes, tuple[str, int]]] = deque()
        self.counters = {"rx_bad": 0, "rx_stale_command": 0, "rx_dropped_loss": 0, "tx_dropped_loss": 0,
                         "tx_errors": 0, "commands": 0, "frames": 0, "overruns": 0, "watchdog_trips": 0}
        self.running = False
        # The frame of the start instant (sent on HELLO).
        self.t_ns = 0 if self.lockstep else time.monotonic_ns()
        self._measure()
        self._pack_sensor()

    # -- per tick ------------------------------------------------------------------------------
    def _measure(self) -> None:
        faults = self.faults.axis
        for k, plant in enumerate(self.plants):
            m = plant.measure()
            pos = m.position_counts
            ph = m.p_head_counts
            pr = m.p_rod_counts
            st = ((wire.ST_POSITION_VALID if m.position_valid else 0)
                  | (wire.ST_P_HEAD_VALID if m.p_head_valid else 0)
                  | (wire.ST_P_ROD_VALID if m.p_rod_valid else 0))
            f = faults[k]
            if f.active:
                st |= wire.ST_FAULT_INJECTED
                if f.dropout or f.stuck:
                    held = self._held_pos[k]
                    if held is None:
                        held = f.stuck_counts if (f.stuck and f.stuck_counts is not None) else self._pos[k]
                        self._held_pos[k] = held
                    pos = held
                    if f.dropout:
                        st &= ~wire.ST_POSITION_VALID
                else:
                    self._held_pos[k] = None
                if f.spikes_counts and self.faults.rng.random() < f.spikes_probability:
                    pos += f.spikes_counts if self.faults.rng.random() < 0.5 else -f.spikes_counts
                if f.p_head_open:
                    ph = 0
                    st &= ~wire.ST_P_HEAD_VALID
                if f.p_rod_open:
                    pr = 0
                    st &= ~wire.ST_P_ROD_VALID
                if f.supply_lost:
                    st |= wire.ST_SUPPLY_LOST
                if f.valve_stuck:
                    st |= wire.ST_VALVE_STUCK
            else:
                self._held_pos[k] = None
            self._pos[k] = pos
            self._ph[k] = ph
            self._pr[k] = pr
            self._st[k] = st

    def _pack_sensor(self) -> memoryview:
        sw = self._sw
        common = ((wire.ST_VALVE_FAILSAFE if self.failsafe else 0)
                  | (wire.ST_WATCHDOG_EXPIRED if self._wd_latched else 0))
        self._wd_latched = False
        enable = self.cmd_enable
        for k in range(self.n):
            st = self._st[k] | common
            if self.armed and not enable[k]:
                st |= wire.ST_VALVE_DISABLED
            sw.axis(k, self._pos[k], self._ph[k], self._pr[k], st)
        return sw.head(self.frame_seq, self.t_ns, self.cmd_echo, self._flags)

    def _pack_truth(self) -> memoryview:
        tw = self._tw
        for k, p in enumerate(self.plants):
            tw.axis(k, p.position_m, p.velocity_m_per_s, p.acceleration_m_per_s2, p.friction_N, p.spool,
                    p.p_head_Pa, p.p_rod_Pa, self.applied_A[k])
        return tw.head(self.frame_seq, self.t_ns, self._flags)

    def _sync_plant_faults(self) -> None:
        self._fault_gen = self.faults.generation
        for k, f in enumerate(self.faults.axis):
            self.plants[k].supply_pressure_Pa = f.supply_pressure_Pa if f.supply_lost else self._nominal_supply_Pa[k]
            if f.valve_stuck and f.valve_stuck_current_A is None:
                f.valve_stuck_current_A = self.applied_A[k]

    def _check_watchdog(self, now_ns: int) -> bool:
        """Trip the watchdog if due; True when it tripped now."""
        if self.armed and not self.failsafe and now_ns - self.last_cmd_ns > self.watchdog_ns:
            self.failsafe = True
            self._wd_latched = True
            self.watchdog_tripped_ns = now_ns
            self.counters["watchdog_trips"] += 1
            return True
        return False

    def tick(self, now_ns: int) -> None:
        """Advance one period with the newest command, sample, send SENSOR (+ TRUTH)."""
        if self._fault_gen != self.faults.generation:
            self._sync_plant_faults()
        fs = self.failsafe_current_A
        run = self.armed and not self.failsafe
        faults = self.faults.axis
        dt = self.period_s
        for k, plant in enumerate(self.plants):
            f = faults[k]
            if f.valve_stuck and f.valve_stuck_current_A is not None:
                i = f.valve_stuck_current_A
            elif run and self.cmd_enable[k]:
                i = self.cmd_current_A[k]
            else:
                i = fs
            self.applied_A[k] = i
            plant.step(i, dt)
        self.step_count += 1
        self.frame_seq = (self.frame_seq + 1) & wire.U32_MASK
        self.t_ns = self.step_count * self.period_ns if self.lockstep else now_ns
        self._measure()
        self._emit()

    def _emit(self, truth: bool = True) -> None:
        if truth and self.subscribers:
            view = self._pack_truth()
            for addr in self.subscribers:
                try:
                    self.sock.sendto(view, addr)
                except OSError:
                    self.counters["tx_errors"] += 1
        view = self._pack_sensor()
        self.counters["frames"] += 1
        if self.peer is not None:
            self._send(view, self.peer)

    # -- I/O -----------------------------------------------------------------------------------
    def _send(self, view: memoryview | bytes, addr: tuple[str, int]) -> None:
        link = self.faults.link
        if link.active:
            if link.loss_fraction and self.faults.rng.random() < link.loss_fraction:
                self.counters["tx_dropped_loss"] += 1
                return
            if link.delay_ns:
                self._out_q.append((time.monotonic_ns() + link.delay_ns, bytes(view), addr))
                return
        try:
            self.sock.sendto(view, addr)
        except OSError:
            self.counters["tx_errors"] += 1

    def _flush_out(self, now_ns: int) -> None:
        q = self._out_q
        while q and q[0][0] <= now_ns:
            _, data, addr = q.popleft()
            try:
                self.sock.sendto(data, addr)
            except OSError:
                self.counters["tx_errors"] += 1

    def drain(self, now_ns: int) -> None:
        """Take every datagram waiting on the socket (never blocks), then the delayed ones now due."""
        rx = self._rx
        sock = self.sock
        while True:
            try:
                n, addr = sock.recvfrom_into(rx)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                continue  # ICMP error from a vanished client: keep serving
            try:
                mtype = wire.validate(rx, n)
            except wire.WireError:
                self.counters["rx_bad"] += 1
                continue
            if mtype == wire.CONTROL:
                self._on_control(rx, n, addr)
                continue
            link = self.faults.link
            if link.active and mtype in (wire.COMMAND, wire.HELLO):
                if link.loss_fraction and self.faults.rng.random() < link.loss_fraction:
                    self.counters["rx_dropped_loss"] += 1
                    continue
                if link.delay_ns:
                    # fresh clock: one drain may last several ticks in lockstep
                    self._in_q.append((time.monotonic_ns() + link.delay_ns, bytes(rx[:n]), addr))
                    continue
            self._dispatch(mtype, rx, n, addr, now_ns)
        q = self._in_q
        while q and q[0][0] <= now_ns:
            _, data, addr = q.popleft()
            self._dispatch(wire.validate(data), data, len(data), addr, now_ns)

    def _dispatch(self, mtype: int, buf: bytes | bytearray, n: int, addr: tuple[str, int], now_ns: int) -> None:
        if mtype == wire.COMMAND:
            self._on_command(buf, n, addr, now_ns)
        elif mtype == wire.HELLO:
            self.peer = addr
            self._cmd_addr = addr
            self._cmd_epoch = wire.HELLO_FRAME.unpack_from(buf, 0)[wire.HELLO_EPOCH]
            self.last_cmd_seq = None
            self._send(self._sw.view, addr)  # the frame of the present instant
        else:
            self.counters["rx_bad"] += 1  # SENSOR/TRUTH/CONTROL_REPLY are not for us

    def _on_command(self, buf: bytes | bytearray, n: int, addr: tuple[str, int], now_ns: int) -> None:
        _, _, _, na, hflags, seq, _t, epoch = wire.COMMAND_HEAD.unpack_from(buf, 0)
        if na != self.n:
            self.counters["rx_bad"] += 1
            return
        if addr != self._cmd_addr or epoch != self._cmd_epoch:  # a new (or restarted) client: its
            self._cmd_addr = addr                                 # sequence starts afresh
            self._cmd_epoch = epoch
            self.last_cmd_seq = None
        last = self.last_cmd_seq
        if last is not None and not wire.seq_newer(seq, last):
            self.counters["rx_stale_command"] += 1
            if self.lockstep and seq == last and not hflags & wire.CHF_LATCH_ONLY:
                self._send(self._sw.view, addr)  # retransmitted command: repeat the answer, do not advance
            return
        off = wire.COMMAND_HEAD.size
        size = wire.COMMAND_AXIS.size
        unpack = wire.COMMAND_AXIS.unpack_from
        for k in range(self.n):
            ua, flags = unpack(buf, off + size * k)
            self.cmd_current_A[k] = ua * 1e-6
            self.cmd_enable[k] = bool(flags & wire.CF_ENABLE)
        self.last_cmd_seq = seq
        self.cmd_echo = seq
        # Fresh clock, not the drain's start: in lockstep one drain can serve many commands in a row.
        self.last_cmd_ns = time.monotonic_ns()
        self.armed = True
        self.failsafe = False
        self.counters["commands"] += 1
        self.peer = addr
        if self.lockstep and not hflags & wire.CHF_LATCH_ONLY:
            self.tick(now_ns)

    def _on_control(self, buf: bytearray, n: int, addr: tuple[str, int]) -> None:
        rid = None
        try:
            req = wire.unpack_control(buf, n)
            rid = req.get("id")
            reply = self._control(req, addr)
            reply.update(id=rid, ok=True)
        except (wire.WireError, FaultError, ValueError, TypeError, KeyError) as err:
            self.counters["rx_bad"] += isinstance(err, wire.WireError)
            reply = {"id": rid, "ok": False, "error": str(err)}
        try:
            self.sock.sendto(wire.pack_control(reply, reply=True), addr)
        except OSError:
            self.counters["tx_errors"] += 1

    def info(self) -> dict[str, Any]:
        return {"axes": list(self.axes), "lockstep": self.lockstep, "period_s": self.period_s,
                "watchdog_ms": self.watchdog_ns / 1e6, "failsafe_current_A": self.failsafe_current_A,
                "wire_version": wire.WIRE_VERSION, "epoch": self.epoch}

    # -- the control commands (plant_emulator/control_commands.py) ------------------------------
    def _control(self, req: dict[str, Any], addr: tuple[str, int]) -> dict[str, Any]:
        return control_commands.dispatch(self, req, addr)

    def status(self) -> dict[str, Any]:
        return {**self.info(), "faults": self.faults.describe(), "counters": dict(self.counters),
                "watchdog": {"armed": self.armed, "failsafe": self.failsafe, "watchdog_ms": self.watchdog_ns / 1e6,
                             "last_command_ns": self.last_cmd_ns,
                             "tripped_ns": self.watchdog_tripped_ns},
                "cmd_enable": list(self.cmd_enable),
                "step_count": self.step_count, "frame_seq": self.frame_seq,
                "applied_current_A": list(self.applied_A), "subscribers": len(self.subscribers)}

    def send_truth(self, addr: tuple[str, int]) -> None:
        try:
            self.sock.sendto(self._pack_truth(), addr)
        except OSError:
            self.counters["tx_errors"] += 1

    def inject(self, kind: str, axis: str | None = None, device: str | None = None, **args: Any) -> None:
        """``device`` names nothing here: this face has one sensor and one valve per axis."""
        self.faults.inject(kind, axis, args)
        self._sync_plant_faults()

    def clear(self, axis: str | None = None, device: str | None = None, kind: str | None = None) -> None:
        self.faults.clear(axis, kind)
        self._sync_plant_faults()

    def describe_faults(self) -> Any:
        return self.faults.describe()

    def extra(self, cmd: object, req: dict[str, Any]) -> dict[str, Any] | None:
        return None  # no commands beyond the common ones

    # -- loops ---------------------------------------------------------------------------------
    def run(self) -> None:
        self.running = True
        gc.collect()
        gc.freeze()  # start-up objects out of the collector's way (as the daemon does: docs/architecture.md)
        try:
            if self.lockstep:
                self._run_lockstep()
            else:
                self._run_realtime()
        finally:
            self.running = False

    def stop(self, *_: object) -> None:
        self.running = False

    def _run_realtime(self) -> None:
        period = self.period_ns
        mono = time.monotonic_ns
        sleep = time.sleep
        next_ns = mono() + period
        while self.running:
            now = mono()
            wait = next_ns - now
            if wait > 0:
                sleep(wait * 1e-9)
                now = mono()
            self.drain(now)
            self._check_watchdog(now)
            # Stamp the sample with its scheduled instant, not the wake-up: after a stall the
            # steps that catch up are 1 ms of plant time each, and a sensor samples on its own
            # clock; stamping them all "now" would show the reader a burst of samples microseconds
            # apart with millimetres between them (an implausible jump).
            self.tick(next_ns)
            if self._out_q:
                self._flush_out(now)
            next_ns += period
            late = now - next_ns
            if late > 0:
                self.counters["overruns"] += 1
                if late > 20 * period:  # hopelessly behind (suspended?): resynchronise, do not burst
                    next_ns = now + period

    def _run_lockstep(self) -> None:
        mono = time.monotonic_ns
        sock = self.sock
        while self.running:
            now = mono()
            timeout = _MAX_WAIT_S
            if self.armed and not self.failsafe:
                timeout = min(timeout, (self.last_cmd_ns + self.watchdog_ns - now) * 1e-9 + 1e-4)
            for q in (self._in_q, self._out_q):
                if q:
                    timeout = min(timeout, (q[0][0] - now) * 1e-9)
            try:
                select.select([sock], [], [], max(timeout, 0.0))
            except InterruptedError:
                pass
            now = mono()
            self.drain(now)
            if self._check_watchdog(now):
                # Nothing advances without commands: tell the client at once, same instant.
                self.frame_seq = (self.frame_seq + 1) & wire.U32_MASK
                if self.peer is not None:
                    self._send(self._pack_sensor(), self.peer)
                self._wd_latched = True  # and again in the reply to the next command
            if self._out_q:
                self._flush_out(now)

    def close(self) -> None:
        self.sock.close()


# -- command line ----------------------------------------------------------------------------------
def _hostport(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    try:
        return host or "127.0.0.1", int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}") from None


def build_serve_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="hydrotrack-emulator serve", description="the plant emulator process, "
                                 "UDP face (hal.wire): real time on its own 1 ms clock, or --lockstep",
                                 epilog="example:\n  hydrotrack-emulator serve --port 0 --lockstep --axes x,y",
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_serve_args(ap, "advance one period per COMMAND (no clock of its own)", "UDP port (data and control)",
                   DEFAULT_PORT)
    ap.add_argument("--watchdog-ms", type=float, default=DEFAULT_WATCHDOG_MS, metavar="MS",
                    help=f"valve-amplifier watchdog: fail-safe after this long without a COMMAND, ms "
                         f"(default {DEFAULT_WATCHDOG_MS:g})")
    add_realtime_args(ap)
    ap.add_argument("--peer", type=_hostport, default=None, metavar="HOST:PORT",
                    help="send SENSOR frames here from the start")
    return ap


def build_fault_parser(prog: str = "hydrotrack-emulator fault") -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=prog, description="inject a fault into a running emulator (UDP face)",
                                 epilog="examples:\n  hydrotrack-emulator fault --port 47100 stuck --axis x\n"
                                        "  hydrotrack-emulator fault --port 47100 delay --ms 5",
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("kind", choices=[k.replace("_", "-") for k in KINDS] + list(KINDS) + ["clear"],
                    help="the fault (or clear)")
    _client_args(ap)
    ap.add_argument("--axis", default=None, help="axis name (default: every axis)")
    ap.add_argument("--value-counts", type=int, default=None, metavar="COUNTS",
                    help="stuck: position to freeze at, sensor counts")
    ap.add_argument("--amplitude-counts", type=int, default=None, metavar="COUNTS", help="spikes: +-N counts")
    ap.add_argument("--probability", type=float, default=None, metavar="P",
                    help="spikes: per-sample probability, 0..1")
    ap.add_argument("--which", choices=["head", "rod", "both"], default=None, help="open-circuit transducer")
    ap.add_argument("--pressure-pa", type=float, default=None, metavar="PA",
                    help="supply-loss: remaining supply pressure, Pa")
    ap.add_argument("--current-mA", type=float, default=None, metavar="MA", help="valve-stuck: frozen current, mA")
    ap.add_argument("--ms", type=float, default=None, metavar="MS", help="delay: one-way delay per direction, ms")
    ap.add_argument("--fraction", type=float, default=None, metavar="F", help="loss: drop probability, 0..1")
    ap.add_argument("--kind", dest="clear_kind", default=None, metavar="KIND", help="clear: only this kind")
    return ap


def _client_args(ap: argparse.ArgumentParser) -> None:
    add_client_args(ap, "its UDP port", DEFAULT_PORT)


def fault_main(argv: Sequence[str], clear: bool = False) -> int:
    from plant_emulator.control_channel import ControlError, request

    if clear:
        argv = ["clear", *argv]
    args = build_fault_parser().parse_args(argv)
    kind = args.kind.replace("-", "_")
    try:
        if kind == "clear":
            reply = request(args.host, args.port, "clear", args.timeout_s, axis=args.axis,
                            kind=args.clear_kind)
        else:
            fields: dict[str, Any] = {"kind": kind, "axis": args.axis if kind in AXIS_KINDS else None}
            for name, value in (("value_counts", args.value_counts), ("amplitude_counts", args.amplitude_counts),
                                ("probability", args.probability), ("which", args.which),
                                ("pressure_Pa", args.pressure_pa), ("ms", args.ms), ("fraction", args.fraction),
                                ("current_A", None if args.current_mA is None else args.current_mA * 1e-3)):
                if value is not None:
                    fields[name] = value
            reply = request(args.host, args.port, "fault", args.timeout_s, **fields)
    except ControlError as err:
        print(f"hydrotrack-emulator: {err}", file=sys.stderr)
        return EXIT_UNREACHABLE
    print(json.dumps(reply.get("faults", reply)))
    return 0


def status_main(argv: Sequence[str]) -> int:
    from plant_emulator.control_channel import ControlError, request

    ap = argparse.ArgumentParser(prog="hydrotrack-emulator status", description="a running emulator's state "
                                 "(axes, faults, counters) as JSON")
    _client_args(ap)
    args = ap.parse_args(argv)
    try:
        reply = request(args.host, args.port, "status", args.timeout_s)
    except ControlError as err:
        print(f"hydrotrack-emulator: {err}", file=sys.stderr)
        return EXIT_UNREACHABLE
    print(json.dumps(reply, indent=2))
    return 0


def serve_main(argv: Sequence[str]) -> int:
    args = build_serve_parser().parse_args(argv)
    params = load_plant_params_or_report(args.config, args.plant_set)
    if params is None:
        return 2
    try:
        server = EmulatorServer(params, args.axes, args.host, args.port, args.lockstep, args.watchdog_ms,
                                args.seed, args.failsafe_current_mA * 1e-3, args.peer)
    except (OSError, ValueError) as err:
        print(f"hydrotrack-emulator: cannot start: {err}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, server.stop)
    signal.signal(signal.SIGINT, server.stop)
    rt = setup_face_realtime(args.rt_priority, args.cpus, args.lockstep)
    print(json.dumps({"event": "listening", "host": server.host, "port": server.port, "rt": rt, **server.info()}),
          flush=True)
    try:
        server.run()
    finally:
        server.close()
        print(json.dumps({"event": "stopped", **server.counters}), file=sys.stderr, flush=True)
    return 0
