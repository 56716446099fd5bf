"""The real-time process's side of the network face: spawn, supervise and serve the companion.

``hydrotrack run`` keeps the loop, the HAL and the planner hand-over in its own process and runs
the network face (Zenoh, the control socket: ``python -m daemon.companion``) in a child process,
so no Zenoh callback, publisher or socket thread shares the loop's GIL. They meet in shared
memory (``daemon/runtime/shm.py``):

====================  ===============  =========================================================
segment               direction        what
====================  ===============  =========================================================
``<base>-tel``        loop -> face     the telemetry ring the tick writes (``shm_telemetry``)
``<base>-g<n>-req``   face -> daemon   requests: a checked target, a command, status (JSON)
``<base>-g<n>-rep``   daemon -> face   the replies, by request id
``<base>-g<n>-ev``    daemon -> face   events (JSON), lossy: the reader counts what it lost
====================  ===============  =========================================================

The telemetry ring lives as long as the daemon; the three others are made fresh for every
companion generation ``n``, so a respawned companion never reads a dead one's leftovers. A
socketpair carries one byte per message as a wake-up (no payload) and tells each side at once
when the other is gone (end of file).

``FaceLink`` runs one thread, ``hydrotrack-face``: it sleeps in ``select`` on that socket, takes
requests off the queue, runs them on the daemon's thread-safe handle (``submit_target`` plans here
and hands the move to the tick's mailbox; the tick never waits for it) and writes the replies.
It also supervises: when the companion exits or its socket closes, the face is **lost** (logged,
in ``status()["face"]`` and systemd's STATUS line): the axes keep doing what they did (a holding
axis holds, a move in progress finishes its planned trajectory), nothing new can arrive since
every request came through the face, and the requests still queued from the dead companion are
dropped unexecuted (their callers are gone). It is respawned after a back-off (0.2 s doubling to
5 s; back to 0.2 s once a companion has stayed up 10 s).
"""

from __future__ import annotations

import json
import os
import re
import secrets
import select
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from daemon.runtime.api import Event, TargetRequest, TargetResult
from daemon.runtime.shm import MessageQueue, MessageRing

BACKOFF_FIRST_S = 0.2
BACKOFF_MAX_S = 5.0
STABLE_S = 10.0              # a companion up this long resets the back-off
READY_TIMEOUT_S = 30.0       # a companion that is not ready by then is killed and respawned
HEARTBEAT_S = 1.0            # the companion says "alive" this often (daemon/companion/main.py)
UNRESPONSIVE_S = 5.0         # silent this long while up (hung, stopped): killed and respawned
# Sizes: a request or reply (the config is the largest, ~10 kB) in one slot; more slots than the
# face has threads that call (each waits for its reply); events are a few hundred bytes.
REQUEST_SLOTS, REQUEST_SLOT_BYTES = 16, 65536
EVENT_SLOTS, EVENT_SLOT_BYTES = 1024, 2048
SHM_DIR = Path("/dev/shm")
_SEGMENT_NAME = re.compile(r"^hydrotrack-(\d+)-[0-9a-f]{8}-")

# -- the wire format of the queues (JSON: the face thread and the companion, never the tick) -------


def target_to_json(req: TargetRequest) -> dict[str, Any]:
    return {"id": req.target_id, "positions_m": dict(req.positions_m), "move_time_s": req.move_time_s,
            "max_velocity_m_per_s": req.max_velocity_m_per_s, "arrival_ns": req.arrival_ns}


def target_from_json(obj: Mapping[str, Any]) -> TargetRequest:
    positions = {str(k): v for k, v in obj["positions_m"].items()}  # as sent: the re-check judges the types
    return TargetRequest(target_id=str(obj["id"]), positions_m=positions,
                         move_time_s=obj.get("move_time_s"), max_velocity_m_per_s=obj.get("max_velocity_m_per_s"),
                         arrival_ns=obj.get("arrival_ns"))


def result_to_json(r: TargetResult) -> dict[str, Any]:
    return {"accepted": r.accepted, "reason": r.reason, "replanned": r.replanned,
            "planned_duration_s": r.planned_duration_s, "superseded": r.superseded}


def result_from_json(obj: Mapping[str, Any]) -> TargetResult:
    return TargetResult(bool(obj["accepted"]), str(obj.get("reason", "")), bool(obj.get("replanned", False)),
                        float(obj.get("planned_duration_s", 0.0)), bool(obj.get("superseded", False)))


def event_to_json(ev: Event) -> dict[str, Any]:
    return {"kind": ev.kind, "t_s": ev.t_s, "target_id": ev.target_id, "axis": ev.axis, "data": ev.data}


def event_from_json(obj: Mapping[str, Any]) -> Event:
    return Event(obj["kind"], float(obj["t_s"]), obj.get("target_id"), obj.get("axis"), dict(obj.get("data") or {}))


def encode(obj: Any) -> bytes:
    return json.dumps(obj, separators=(",", ":"), default=str).encode()


class Channel:
    """The three per-generation segments, on the daemon's side (it creates and unlinks them)."""

    def __init__(self, base: str, generation: int) -> None:
        self.names = {k: f"{base}-g{generation}-{k}" for k in ("req", "rep", "ev")}
        self.requests = MessageQueue(self.names["req"], create=True, slots=REQUEST_SLOTS,
                                     slot_bytes=REQUEST_SLOT_BYTES)
        self.replies = MessageQueue(self.names["rep"], create=True, slots=REQUEST_SLOTS,
                                    slot_bytes=REQUEST_SLOT_BYTES)
        self.events = MessageRing(self.names["ev"], create=True, slots=EVENT_SLOTS, slot_bytes=EVENT_SLOT_BYTES)

    def close(self) -> None:
        for seg in (self.requests, self.replies, self.events):
            seg.close()


def new_base_name() -> str:
    """A segment name prefix unique to this daemon (pid and a random token: no guessable name)."""
    return f"hydrotrack-{os.getpid()}-{secrets.token_hex(4)}"


def sweep_stale_segments(shm_dir: Path = SHM_DIR) -> list[str]:
    """Remove the segments of hydrotrack daemons that are gone (killed with SIGKILL: no clean-up ran;
    under systemd ``RemoveIPC=yes`` does this too). A name carries its daemon's pid; a live pid's
    segments (another daemon on this computer) are left alone, and so is anything not ours to remove."""
    removed: list[str] = []
    try:
        names = os.listdir(shm_dir)
    except OSError:
        return removed
    for name in names:
        m = _SEGMENT_NAME.match(name)
        if m is None or _pid_alive(int(m.group(1))):
            continue
        try:
            (shm_dir / name).unlink()
        except OSError:
            continue
        removed.append(name)
    return removed


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # another user's live process
    return True


class FaceLink:
    """Spawns ``python -m daemon.companion`` and serves it; see the module docstring.

    ``argv(channel_names, fd)`` builds the companion's command line; ``config_json`` goes to its
    stdin. ``handle``: the daemon (``submit_target``, ``command``, ``status``)."""

    def __init__(self, handle, base: str, tel_name: str, argv: Callable[[dict[str, str], int], Sequence[str]],
                 config_json: bytes, log, *, env: Mapping[str, str] | None = None, telemetry=None,
                 validator=None, ready_timeout_s: float = READY_TIMEOUT_S) -> None:
        self.handle = handle
        self.base = base
        self.tel_name = tel_name
        self._argv = argv
        self._config_json = config_json
        self.log = log
        self._env = dict(env) if env is not None else None
        self.ready_timeout_s = ready_timeout_s
        self.telemetry = telemetry   # the SharedTelemetryRing: a dead reader's cursor is cleared
        # A TargetValidator: every target from the companion is checked again here (types, finite,
        # soft limits less the margin) before it is planned. The companion checked it already, but
        # shared memory is writable by any process of the service's user, and a bug there must not
        # reach the valves: the process that moves the axes trusts no other.
        self.validator = validator
        self.respawn = True          # False once the daemon stops: a face lost then stays lost
        self.state = "starting"      # starting | up | lost | stopped
        self.generation = 0
        self.lost_total = 0
        self.last_loss: dict[str, Any] | None = None
        self.up_since_mono_s: float | None = None
        self.first_failure: str | None = None  # the first companion's own reason it could not start
        self.dropped_requests = 0    # left in a dead companion's queue, never executed
        self.dropped_replies = 0
        self.refused_targets = 0     # targets the companion passed and the re-check here refused
        self.event_overflow = 0
        self._proc: subprocess.Popen | None = None
        self._sock: socket.socket | None = None
        self._chan: Channel | None = None
        self._backoff_s = BACKOFF_FIRST_S
        self._last_heard = 0.0       # CLOCK_MONOTONIC of the companion's last message
        self._kill_reason = ""       # why we killed it ourselves (hung, not ready): in last_loss
        self._next_spawn = 0.0
        self._ready_deadline = 0.0
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._ended = threading.Event()  # the first companion ended before it was ready
        self._thread: threading.Thread | None = None
        self._close_timeout_s = 3.0
        self._ev_lock = threading.Lock()  # event producers: the supervisor thread only, but cheap insurance

    # -- the handle's view ---------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        """What ``Daemon.status()`` reports as ``face``."""
        proc = self._proc
        return {"state": self.state, "lost": self.state == "lost", "pid": proc.pid if proc is not None else None,
                "generation": self.generation, "restarts": max(self.generation - 1, 0), "lost_total": self.lost_total,
                "last_loss": self.last_loss, "dropped_requests": self.dropped_requests,
                "dropped_replies": self.dropped_replies, "events_overflow": self.event_overflow,
                "refused_targets": self.refused_targets,
                "up_s": None if self.up_since_mono_s is None else round(time.monotonic() - self.up_since_mono_s, 3)}

    @property
    def up(self) -> bool:
        return self.state == "up"

    def on_event(self, ev: Event) -> None:
        """A daemon event listener (the supervisor's thread): into the companion's event ring."""
        chan, sock = self._chan, self._sock
        if chan is None or sock is None or self.state != "up":
            return
        data = encode(event_to_json(ev))
        if len(data) > chan.events.max_message_bytes:
            self.event_overflow += 1
            data = encode(event_to_json(Event(ev.kind, ev.t_s, ev.target_id, ev.axis,
                                              {"truncated": True, "bytes": len(data)})))
        try:
            with self._ev_lock:
                chan.events.put(data)
        except (ValueError, TypeError):  # the face thread released a dead companion's ring meanwhile
            return
        _wake(sock)

    # -- life cycle ----------------------------------------------------------------------------------
    def start(self) -> FaceLink:
        self._thread = threading.Thread(target=self._run, name="hydrotrack-face", daemon=True)
        self._thread.start()
        return self

    def wait_first(self, timeout_s: float) -> bool:
        """Until the first companion is ready (True) or ended/failed before (False)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._ready.is_set():
                return True
            if self._ended.is_set():
                return False
            time.sleep(0.01)
        return self._ready.is_set()

    def close(self, timeout_s: float = 3.0) -> None:
        """Tell the companion to go (end of file on its socket), wait, then kill; free the segments.

        The face thread does it: the companion's ``PR_SET_PDEATHSIG`` fires when the *thread* that
        spawned it ends, so that thread must outlive the companion's own clean-up (its socket file)."""
        self._close_timeout_s = timeout_s
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s + 7.0)
        else:
            self._end_companion(timeout_s)
        self.state = "stopped"

    def _end_companion(self, timeout_s: float) -> None:
        proc, sock, chan = self._proc, self._sock, self._chan
        self._sock = None
        if sock is not None:
            sock.close()
        if proc is not None:
            try:
                proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5.0)
        self._chan = None
        if chan is not None:
            chan.close()

    # -- the thread ----------------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self._step()
            except Exception:  # the face thread must outlive a bug: the companion dies with it
                self.log.exception("network face thread error")
                self._stop.wait(0.1)
        self._end_companion(self._close_timeout_s)

    def _step(self) -> None:
        now = time.monotonic()
        if self._proc is None:
            if self.respawn and now >= self._next_spawn:
                self._spawn()
            else:
                self._stop.wait(min(max(self._next_spawn - now, 0.0), 0.05) if self.respawn else 0.05)
            return
        sock = self._sock
        assert sock is not None
        try:
            readable, _, _ = select.select([sock], [], [], 0.05)
        except (OSError, ValueError):
            readable = []
        eof = False
        if readable:
            try:
                eof = not sock.recv(4096)
            except OSError:
                eof = True
        self._serve()
        rc = self._proc.poll()
        if eof or rc is not None:
            self._lost(rc)
        elif self.state == "starting" and now > self._ready_deadline:
            self.log.error("network face not ready", pid=self._proc.pid, timeout_s=self.ready_timeout_s,
                           action="killed, to be respawned")
            self._kill_reason = f"not ready within {self.ready_timeout_s:g} s"
            self._proc.kill()
        elif self.state == "up" and now - self._last_heard > UNRESPONSIVE_S and not self._kill_reason:
            self.log.error("network face unresponsive", pid=self._proc.pid, silent_s=round(now - self._last_heard, 3),
                           action="killed, to be respawned")
            self._kill_reason = f"unresponsive for {UNRESPONSIVE_S:g} s"
            self._proc.kill()
        elif self.state == "up" and self.up_since_mono_s is not None and now - self.up_since_mono_s > STABLE_S:
            self._backoff_s = BACKOFF_FIRST_S

    def _spawn(self) -> None:
        self.generation += 1
        chan = Channel(self.base, self.generation)
        parent, child = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        names = {"tel": self.tel_name, **chan.names}
        try:
            proc = subprocess.Popen(list(self._argv(names, child.fileno())), stdin=subprocess.PIPE,
                                    pass_fds=(child.fileno(),), env=self._env, close_fds=True)
        except OSError as err:
            child.close()
            parent.close()
            chan.close()
            self.log.error("network face could not be started", error=str(err))
            self._schedule_respawn()
            return
        finally:
            child.close()
        assert proc.stdin is not None
        try:
            proc.stdin.write(self._config_json)
            proc.stdin.close()
        except OSError:
            pass  # it died at once: noticed below as an exit
        self._proc, self._sock, self._chan = proc, parent, chan
        self.state = "starting"
        self._ready_deadline = time.monotonic() + self.ready_timeout_s
        self.log.info("network face starting", pid=proc.pid, generation=self.generation)

    def _schedule_respawn(self) -> None:
        self._next_spawn = time.monotonic() + self._backoff_s
        self._backoff_s = min(self._backoff_s * 2.0, BACKOFF_MAX_S)

    def _lost(self, rc: int | None) -> None:
        proc = self._proc
        assert proc is not None
        if rc is None:
            try:
                rc = proc.wait(1.0)  # its socket closed: it is on its way out
            except subprocess.TimeoutExpired:
                proc.kill()
                rc = proc.wait(5.0)
        how = f"killed by signal {-rc}" if rc < 0 else f"exit code {rc}"
        if self._kill_reason:
            how = f"{how} (by the daemon: {self._kill_reason})"
            self._kill_reason = ""
        was = self.state
        chan = self._chan
        if chan is not None:
            while chan.requests.get() is not None:  # its callers are gone: never executed
                self.dropped_requests += 1
        if self._sock is not None:
            self._sock.close()
        self._sock = self._proc = None
        self._chan = None
        if chan is not None:
            chan.close()
        self.up_since_mono_s = None
        if self.telemetry is not None:
            self.telemetry.clear_remote()  # lockstep: a dead publisher must not hold the loop back
        if self._stop.is_set():
            return
        if self.generation == 1 and was == "starting":
            self._ended.set()
            if self.first_failure is None:
                self.first_failure = f"the network face exited before it was ready ({how})"
        self.state = "lost"
        self.lost_total += 1
        self.last_loss = {"how": how, "was": was, "generation": self.generation, "pid": proc.pid,
                          "at_utc_ns": time.time_ns()}
        self._schedule_respawn()
        self.log.error("network face lost", how=how, pid=proc.pid, generation=self.generation,
                       respawn_in_s=round(self._next_spawn - time.monotonic(), 3),
                       axes="holding or finishing their moves; no new targets until it is back")

    # -- requests ------------------------------------------------------------------------------------
    def _serve(self) -> None:
        chan, sock = self._chan, self._sock
        if chan is None or sock is None:
            return
        while True:
            raw = chan.requests.get()
            if raw is None:
                return
            self._last_heard = time.monotonic()
            try:
                msg = json.loads(raw)
                rid = msg.get("id", 0)
                result = self._handle(msg)
            except Exception as err:  # noqa: BLE001 - one bad request must not stop the face thread
                rid, result = 0, {"error": f"{type(err).__name__}: {err}"}
            if rid:
                data = encode({"id": rid, **result})
                if len(data) > chan.replies.max_message_bytes:
                    data = encode({"id": rid, "error": f"reply of {len(data)} bytes too large for the mailbox"})
                if chan.replies.put(data):
                    _wake(sock)
                else:
                    self.dropped_replies += 1

    def _handle(self, msg: Mapping[str, Any]) -> dict[str, Any]:
        op = msg.get("op")
        h = self.handle
        if op == "target":
            req = target_from_json(msg["target"])
            refused = self._recheck(req)
            if refused:
                self.refused_targets += 1
                return {"result": result_to_json(TargetResult(False, f"refused by the control process: {refused}"))}
            return {"result": result_to_json(h.submit_target(req))}
        if op == "command":
            return {"result": h.command(str(msg["name"]), msg.get("args"))}
        if op == "status":
            return {"result": h.status()}
        if op == "alive":
            return {}
        if op == "ready":
            self._became_ready(msg)
            return {}
        if op == "failed":
            if self.generation == 1 and self.first_failure is None:
                self.first_failure = str(msg.get("error", "unknown"))
            return {}
        return {"error": f"unknown op {op!r}"}

    def _recheck(self, req: TargetRequest) -> str:
        """"" if the validator passes ``req`` as the companion should have, else the reason."""
        if self.validator is None:
            return ""
        obj: dict[str, Any] = {"id": req.target_id, **{f"{a}_m": v for a, v in req.positions_m.items()}}
        if req.move_time_s is not None:
            obj["move_time_s"] = req.move_time_s
        if req.max_velocity_m_per_s is not None:
            obj["max_velocity_m_per_s"] = req.max_velocity_m_per_s
        checked = self.validator.check(req.target_id, obj)
        return checked if isinstance(checked, str) else ""

    def _became_ready(self, msg: Mapping[str, Any]) -> None:
        back = self.lost_total > 0
        self.state = "up"
        self.up_since_mono_s = time.monotonic()
        self._ready.set()
        proc = self._proc
        (self.log.warning if back else self.log.info)(
            "network face back" if back else "network face up", pid=proc.pid if proc else None,
            generation=self.generation, zenoh=msg.get("zenoh"), control_socket=msg.get("control_socket"))


def _wake(sock: socket.socket) -> None:
    try:
        sock.send(b"\x01", socket.MSG_DONTWAIT)
    except OSError:
        pass  # full (it has wake-ups pending anyway) or gone (noticed by the face thread)


def companion_argv(names: Mapping[str, str], fd: int, socket_path: str, log_level: str, json_lines: bool | None,
                   journal: bool | None) -> list[str]:
    """The companion's command line: the daemon's log settings, so its lines look like the daemon's."""
    argv = [sys.executable, "-m", "daemon.companion", "--fd", str(fd), "--parent-pid", str(os.getpid()),
            "--socket", socket_path, "--log-level", log_level,
            "--journal", {True: "on", False: "off", None: "auto"}[journal]]
    if json_lines is not None:
        argv.append("--json-lines" if json_lines else "--no-json-lines")
    for key in ("tel", "req", "rep", "ev"):
        argv += [f"--{key}", names[key]]
    return argv
