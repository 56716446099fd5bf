"""``ZenohService``: the daemon's network face. Targets in, events, telemetry and status out,
commands as queryables, a liveliness token. Built against ``daemon.runtime.api.RuntimeHandle``.

Threads (all ordinary Python threads; the tick never calls Zenoh and never waits on these):

==================  ============================================================================
zenoh-targets-put   drains the targets subscriber (RingChannel, 256), budgeted (``workers``)
zenoh-targets-get   drains the targets queryable, replies with the answer
zenoh-cmd           drains the ``cmd/*`` queryable
zenoh-status-get    drains the ``status`` queryable (a fresh ``status()``)
zenoh-schema-get    drains the ``telemetry/schema`` queryable
zenoh-events        publishes events from the runtime's listener and the network's own
zenoh-status        publishes ``status`` at ``status_rate_hz``
zenoh-telemetry     publishes telemetry every ``telemetry_batch_s`` (``telemetry_pub``)
==================  ============================================================================

Under ``hydrotrack run`` this runs in the companion process, which shares no GIL with the tick;
there the workers, and Zenoh's runtime threads, run at ``zenoh.worker_priority`` (``priority``:
0, SCHED_OTHER, by default; above 0 SCHED_FIFO, why and why not: ``workers.set_fifo`` and the
config's comment), and the ingress budget bounds what a flood can make the workers take; Zenoh's
threads cost what the network's rate makes them.

Calls into the runtime are only its thread-safe methods: ``submit_target`` (which may wait a few
ms for the tick's answer, on our thread), ``command``, ``status``. The event listener only
enqueues (``put_nowait`` into a bounded queue; a full queue drops and counts), so the runtime's
event thread never waits for the network.

Safety rules kept here: a target or a command runs only for a message on its exact key (a put or
a query on a wildcard that happens to match is ignored, never executed); a DELETE sample on the
targets key is ignored; every rejection is answered (query) or published as an event (put),
rate-limited to ``_REJECT_EVENTS_HZ``; a suppressed one is counted, and the count is never lost:
the next published rejection carries ``suppressed`` (since the last) and ``suppressed_total``,
and ``status.net.events.rejections_suppressed`` is the running total, so a put's sender whose
answer was suppressed can see that it was.

Order: the session runs Zenoh's hybrid logical clock (``timestamping`` on, ``session.py``), so
every put is stamped when the daemon's Zenoh receives it, before it waits in the ring; a query is
stamped from the same clock when its worker takes it, and so is a target the daemon stamps
itself (control socket, script: ``Daemon.add_arrival_clock``). The stamp is the target's ``arrival_ns``:
a target that queued in a ring while a newer one was accepted is refused ``superseded``
(``targets.TargetIntake``, ``Daemon.submit_target``), never applied after it.
"""

from __future__ import annotations

import queue
import time
from typing import Any

import zenoh

from daemon.net import commands
from daemon.net.keys import KeySpace
from daemon.net.messages import dumps, event_json
from daemon.net.session import daemon_config, open_session
from daemon.net.telemetry_codec import schema as telemetry_schema
from daemon.net.telemetry_pub import TelemetryPublisher
from daemon.net.workers import DrainWorker, PeriodicWorker, QueueWorker, fifo_while, log
from daemon.runtime.api import Event, RuntimeHandle
from daemon.runtime.targets import SCHEMA, TargetAnswer, TargetIntake, TokenBucket
from daemon.runtime.telemetry import HEAD_PIN

_RING_CAPACITY = 32          # messages a channel holds for its worker; older ones dropped inside Zenoh
# The targets subscriber's ring: 25 ms of a 10 000/s flood, so a worker held up a few ms (the
# machine's other FIFO work, a GIL holder) loses nothing; it drains a backlog at ~40 000/s, so a
# good target queued behind a full ring waits ~6 ms at most; one queued behind a newer accepted
# target is refused superseded. Bigger would only lengthen that wait (docs/zenoh.md).
_TARGETS_RING_CAPACITY = 256
_REJECT_EVENTS_HZ = 20.0     # network-side rejection events published at most this often (burst as many)
JSON = zenoh.Encoding.APPLICATION_JSON


class ZenohService:
    """``start()`` opens the session and declares everything; ``close()`` undoes it all.

    Open it after any fork (docs/architecture.md, "Forks and Zenoh sessions"). Usable as a context manager.
    """

    def __init__(self, handle: RuntimeHandle, cfg, *, clock=time.monotonic, priority: int = 0) -> None:
        self.handle = handle
        self.priority = priority  # > 0: SCHED_FIFO for every worker (the companion: workers.set_fifo)
        self.cfg = cfg
        self.zc = cfg.zenoh
        self.keys = KeySpace(getattr(handle, "machine", None) or cfg.machine)
        self.axes = tuple(handle.axes)
        if set(self.axes) != set(cfg.axes):
            raise ValueError(f"runtime axes {self.axes} differ from the config's {tuple(cfg.axes)}")
        self.intake = TargetIntake.from_config(cfg, clock=clock)
        self.session: zenoh.Session | None = None
        self._events: queue.Queue = queue.Queue(maxsize=self.zc.event_queue_size)
        self._event_seq = 0
        self.events_dropped = 0
        self.events_published = 0
        self._reject_bucket = TokenBucket(_REJECT_EVENTS_HZ, int(_REJECT_EVENTS_HZ))
        self._reject_suppressed = 0        # since the last published rejection
        self._reject_suppressed_total = 0  # since start: in every status
        self.ignored = {"wildcard": 0, "delete": 0}
        self._status_seq = 0
        self._workers: list = []
        self._declared: list = []
        self._token: zenoh.LivelinessToken | None = None
        self._telemetry: TelemetryPublisher | None = None
        self._listening = False
        self._closed = False

    # -- life cycle -------------------------------------------------------------------------------
    def start(self) -> ZenohService:
        if self.session is not None:
            raise RuntimeError("ZenohService already started")
        # Zenoh's runtime threads are created with the session and inherit the creating thread's
        # policy: with ``priority`` they run SCHED_FIFO like the workers, the caller is restored.
        with fifo_while(self.priority):
            s = self.session = open_session(daemon_config(self.zc), "daemon")
            try:
                self._declare(s)
            except BaseException:
                self.close()
                raise
        log.info("zenoh interface up", prefix=self.keys.prefix, zid=str(s.zid()),
                 listen=self.zc.listen if not self.zc.config_file else self.zc.config_file)
        return self

    def _declare(self, s: zenoh.Session) -> None:
        k, budget, prio = self.keys, self.zc.ingress_budget_per_s, self.priority
        self._events_pub = s.declare_publisher(k.events, encoding=JSON,
                                               congestion_control=zenoh.CongestionControl.BLOCK,
                                               priority=zenoh.Priority.INTERACTIVE_HIGH, express=True)
        self._status_pub = s.declare_publisher(k.status, encoding=JSON, congestion_control=zenoh.CongestionControl.DROP,
                                               priority=zenoh.Priority.DATA)
        self._declared += [self._events_pub, self._status_pub]

        def drain(name: str, entity, fn, finish=None) -> None:
            self._declared.append(entity)
            self._workers.append(DrainWorker(name, entity.handler, fn, budget, finish, prio))

        ring = zenoh.handlers.RingChannel
        drain("zenoh-targets-put", s.declare_subscriber(k.targets, ring(_TARGETS_RING_CAPACITY)), self._on_target_put)
        drain("zenoh-targets-get", s.declare_queryable(k.targets, ring(_RING_CAPACITY)), self._on_target_query,
              _drop_query)
        drain("zenoh-cmd", s.declare_queryable(k.cmd_all, ring(_RING_CAPACITY)), self._on_command, _drop_query)
        drain("zenoh-status-get", s.declare_queryable(k.status, ring(_RING_CAPACITY)), self._on_status_query,
              _drop_query)
        drain("zenoh-schema-get", s.declare_queryable(k.telemetry_schema, ring(_RING_CAPACITY)),
              self._on_schema_query, _drop_query)

        self._workers.append(QueueWorker("zenoh-events", self._events, self._publish_event, prio))
        self._workers.append(PeriodicWorker("zenoh-status", 1.0 / self.zc.status_rate_hz, self._publish_status,
                                            priority=prio))
        self._telemetry = TelemetryPublisher(s, k, self.handle.telemetry, self.axes, self.zc.telemetry_json_rate_hz)
        self._workers.append(PeriodicWorker("zenoh-telemetry", self.zc.telemetry_batch_s, self._telemetry.run_once,
                                            priority=prio))
        for w in self._workers:
            w.start()
        if not self._listening:
            self.handle.add_event_listener(self._on_event)
            self._listening = True
        add_clock = getattr(self.handle, "add_arrival_clock", None)  # the Daemon's; a fake may lack it
        if add_clock is not None:
            add_clock(self._hlc_now_ns)
        self._token = s.liveliness().declare_token(k.alive)

    def close(self, timeout_s: float = 2.0) -> None:
        """Undeclare, stop and join every worker, close the session. Idempotent."""
        if self._closed:
            return
        self._closed = True  # the event listener stays registered (the contract has no remove): it goes quiet
        remove_clock = getattr(self.handle, "remove_arrival_clock", None)
        if remove_clock is not None:
            remove_clock(self._hlc_now_ns)
        if self._token is not None:
            _quiet(self._token.undeclare)
        for w in self._workers:
            w.stop()
        publishers = self._declared[:2]  # events and status: until their workers have stopped
        for e in self._declared[2:]:  # subscribers and queryables: closes the ring channels, so
            _quiet(e.undeclare)       # the drain workers leave recv()
        deadline = time.monotonic() + timeout_s
        for w in self._workers:
            w.join(max(0.0, deadline - time.monotonic()))
        if self._telemetry is not None:
            self._telemetry.close()
        for e in publishers:
            _quiet(e.undeclare)
        if self.session is not None:
            _quiet(self.session.close)
        alive = [w.name for w in self._workers if w.is_alive()]
        if alive:
            log.warning("zenoh workers did not stop in time", workers=alive)
        log.info("zenoh interface closed", prefix=self.keys.prefix)

    def __enter__(self) -> ZenohService:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # -- targets ----------------------------------------------------------------------------------
    def _on_target_put(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            self.ignored["delete"] += 1
            return
        if str(sample.key_expr) != self.keys.targets:
            self.ignored["wildcard"] += 1
            self._announce(self.intake.refuse(SCHEMA, f"a target must be put on exactly {self.keys.targets}, "
                                                      f"not {sample.key_expr}"), "put")
            return
        payload = sample.payload
        answer = self.intake.handle(len(payload), payload.to_bytes, self.handle.submit_target,
                                    self._arrival_ns(sample.timestamp))
        if not answer.submitted:
            self._announce(answer, "put")

    def _on_target_query(self, query: zenoh.Query) -> None:
        if str(query.key_expr) != self.keys.targets:
            self.ignored["wildcard"] += 1  # e.g. a get on hydrotrack/** browsing: never a target
            return
        payload = query.payload
        if payload is None:
            answer = self.intake.refuse(SCHEMA, "a targets query must carry the target JSON as its payload")
        else:
            answer = self.intake.handle(len(payload), payload.to_bytes, self.handle.submit_target,
                                        self._arrival_ns(None))
        query.reply(self.keys.targets, dumps(answer.to_json()), encoding=JSON)
        if not answer.submitted:
            self._announce(answer, "query")

    def _hlc_now_ns(self) -> int:
        return self._arrival_ns(None)

    def _arrival_ns(self, ts) -> int:
        """A put's Zenoh timestamp (given on receipt; NTP64 since the UNIX epoch) in wall-clock ns;
        without one (a query, or a session without timestamping), a stamp from the same clock now."""
        if ts is None and self.session is not None:
            ts = self.session.new_timestamp()
        if ts is None:
            return time.time_ns()
        return ts.get_time_as_ntp64().as_nanos()

    def _announce(self, answer: TargetAnswer, via: str) -> None:
        """A network-side answer (rejection, duplicate) as an event, rate-limited; a suppressed
        one is counted (module docstring)."""
        if not self._reject_bucket.allow():
            self._reject_suppressed += 1
            self._reject_suppressed_total += 1
            return
        data = answer.to_json()
        data.pop("id", None)
        data["via"] = via
        if self._reject_suppressed:
            data["suppressed"] = self._reject_suppressed
            self._reject_suppressed = 0
        if self._reject_suppressed_total:
            data["suppressed_total"] = self._reject_suppressed_total
        kind = "accepted" if answer.accepted else "rejected"
        self._enqueue(Event(kind, self._loop_time_s(), answer.target_id, None, data), "net")

    def _loop_time_s(self) -> float:
        """t_s of the newest telemetry row: the loop's clock, so net events sort with the runtime's."""
        ring = self.handle.telemetry
        n = ring.written
        if n == 0:
            return 0.0
        return ring.buffer[((n - 1) % ring.capacity) * ring.row_len + HEAD_PIN["t_s"]]

    # -- commands and reads -----------------------------------------------------------------------
    def _on_command(self, query: zenoh.Query) -> None:
        key = str(query.key_expr)
        name = self.keys.command_of(key)
        if name is None:  # cmd/* or cmd/** : never run a command for a wildcard
            self.ignored["wildcard"] += 1
            return
        payload = query.payload
        try:
            args = commands.parse_args(name, payload.to_bytes() if payload is not None else None,
                                       # zenoh's stub types Parameters.__iter__ as a list, not an
                                       # iterator; it yields the (key, value) pairs
                                       list(query.parameters),  # type: ignore[call-overload]
                                       self.axes)
        except commands.CommandError as exc:
            reply = {"ok": False, "error": str(exc)}
        else:
            reply = commands.run(self.handle, name, args)
        query.reply(key, dumps(reply), encoding=JSON)

    def _on_status_query(self, query: zenoh.Query) -> None:
        query.reply(self.keys.status, dumps(self._status_payload()), encoding=JSON)

    def _on_schema_query(self, query: zenoh.Query) -> None:
        query.reply(self.keys.telemetry_schema, dumps(telemetry_schema(self.axes, self.cfg.sample_period_s)),
                    encoding=JSON)

    # -- events -----------------------------------------------------------------------------------
    def _on_event(self, ev: Event) -> None:
        """The runtime's listener: enqueue only, never block."""
        if self._closed:
            return
        self._enqueue(ev, "runtime")

    def _enqueue(self, ev: Event, source: str) -> None:
        try:
            self._events.put_nowait((ev, source))
        except queue.Full:
            self.events_dropped += 1

    def _publish_event(self, item: tuple[Event, str]) -> None:
        ev, source = item
        self._event_seq += 1
        self._events_pub.put(dumps(event_json(ev, self._event_seq, source, self.handle.telemetry.anchor)))
        self.events_published += 1

    # -- status -----------------------------------------------------------------------------------
    def _status_payload(self) -> dict[str, Any]:
        try:
            st = dict(self.handle.status())
        except Exception as exc:  # noqa: BLE001 - status goes out even when the runtime's part fails
            st = {"error": f"the runtime's status() failed: {exc!r}"}
        st.setdefault("machine", self.keys.machine)
        if self.session is not None:  # what a client pins (--daemon-id); it checks replies against it
            st["zenoh_id"] = str(self.session.zid())
        st["net"] = self.stats()
        return st

    def _publish_status(self) -> None:
        self._status_seq += 1
        st = self._status_payload()
        st["seq"] = self._status_seq
        self._status_pub.put(dumps(st))

    def stats(self) -> dict[str, Any]:
        """Counters and CPU time of the network threads (also in every status message)."""
        return {"targets": self.intake.counters.as_dict(), "ignored": dict(self.ignored),
                "events": {"published": self.events_published, "dropped": self.events_dropped,
                           "rejections_suppressed": self._reject_suppressed_total,
                           "rejections_suppressed_unannounced": self._reject_suppressed},
                "telemetry": self._telemetry.stats() if self._telemetry else {},
                "workers": {w.name: w.stats() for w in self._workers}}

    def cpu_s(self) -> float:
        """CPU seconds all network Python threads have used (the Zenoh runtime's own threads excluded)."""
        return sum(w.cpu_s for w in self._workers)


def _drop_query(query: zenoh.Query) -> None:
    query.drop()


def _quiet(fn) -> None:
    """Teardown: an entity already gone with its session is not an error worth more than a debug line."""
    try:
        fn()
    except Exception as exc:  # noqa: BLE001
        log.debug("zenoh teardown", error=repr(exc))
