"""Supervision of every device: heartbeat consumer, EMCY, PDO staleness, malformed frames.

Each condition is a fixed text built once at ``open()`` (``DeviceWatch``), so the tick never formats
a string. A device's ``fault`` is its first active condition, in this order: heartbeat lost or NMT
state left OPERATIONAL, EMCY active, TPDO stale, malformed frames. The backend copies the first
device fault of an axis into that axis's ``SensorSample.device_fault``.

Bounds (checked by ``tests/hal/canopen/test_can_faults.py``):

- heartbeat: no heartbeat for ``heartbeat_timeout_ms`` -> fault at the first ``read()`` after that;
- EMCY with a non-zero code: fault at the first ``read()`` after it arrives (EMCY 0x0000 clears it);
- per-SYNC TPDO: N consecutive SYNCs unanswered, N = ceil(pdo_timeout_ms / period) -> fault in the
  ``read()`` after the N-th (lockstep: exactly N ``write()``s; real time: N + 1 ticks, since a SYNC's
  answer window closes when the next SYNC goes out); a TPDO due every n-th SYNC (the valve's status,
  n = 10) is stale after n - 1 + N unanswered SYNCs; event-timer TPDO: none for ``pdo_timeout_ms`` ->
  fault at the next ``read()``;
- malformed frames (a device's COB-ID with the wrong length): ``bad_frame_limit`` within
  ``bad_frame_window_ms`` -> fault at the ``read()`` that received the last of them.
"""

from __future__ import annotations

from hal.canopen import protocol as P
from hal.canopen.options import DeviceSpec


class DeviceWatch:
    """The supervision state of one device (slots: updated in place on the tick)."""

    __slots__ = (
        "TEXT_BAD",
        "TEXT_BOOTUP",
        "TEXT_EMCY_OTHER",
        "TEXT_HB_LOST",
        "TEXT_NMT",
        "TEXT_STALE",
        "_emcy_texts",
        "axis_index",
        "bad",
        "bad_count",
        "bad_in_window",
        "bad_limit",
        "bad_window_s",
        "bad_window_start_s",
        "emcy_active",
        "emcy_code",
        "emcy_count",
        "emcy_register",
        "emcy_text",
        "event_timeout_s",
        "fault",
        "hb_lost",
        "hb_seen",
        "hb_timeout_s",
        "last_hb_s",
        "last_pdo_s",
        "max_gap",
        "missed",
        "nmt_bad",
        "nmt_state",
        "node_id",
        "op_seen",
        "pdo_count",
        "role",
        "rx_sync",
        "spec",
        "stale",
        "stale_cycles",
        "sync_every",
    )

    def __init__(self, spec: DeviceSpec, hb_timeout_s: float, stale_cycles: int, event_timeout_s: float,
                 bad_limit: int, bad_window_s: float) -> None:
        self.spec = spec
        self.node_id = spec.node_id
        self.axis_index = spec.axis_index
        self.role = spec.role
        self.hb_timeout_s = hb_timeout_s
        # Synchronous TPDO every n-th SYNC (n = sync_every), or event-driven (0): stale after n - 1 normal
        # gaps plus ``stale_cycles`` missed answers, or after ``event_timeout_s`` without one.
        self.sync_every = spec.sync_every
        self.max_gap = spec.sync_every - 1 + stale_cycles
        self.stale_cycles = stale_cycles
        self.event_timeout_s = event_timeout_s
        self.bad_limit = bad_limit
        self.bad_window_s = bad_window_s
        lab = spec.label
        self.TEXT_HB_LOST = f"{lab}: heartbeat lost (none for {hb_timeout_s * 1e3:.0f} ms)"
        self.TEXT_NMT = f"{lab}: left OPERATIONAL (NMT state in its heartbeat)"
        self.TEXT_BOOTUP = (f"{lab}: rebooted (boot-up message; its configuration is lost): the backend "
                            "configures it again (hal/canopen/reconfigure.py), then reset the axis")
        if spec.sync_every:
            self.TEXT_STALE = f"{lab}: TPDO 0x{spec.tpdo_cob_id:03X} missing for {self.max_gap} SYNC cycles"
        else:
            self.TEXT_STALE = f"{lab}: TPDO 0x{spec.tpdo_cob_id:03X} missing for {event_timeout_s * 1e3:.0f} ms"
        self.TEXT_BAD = f"{lab}: malformed frames ({bad_limit} within {bad_window_s * 1e3:.0f} ms)"
        self._emcy_texts = {key: f"{lab}: EMCY {P.emcy_description(key)}"
                            for key in [*P.EMCY_TEXT, *((c << 8) for c in P.EMCY_CLASS_TEXT)]}
        self.TEXT_EMCY_OTHER = f"{lab}: EMCY (unknown error class)"
        self.reset(0.0)

    def reset(self, now_s: float) -> None:
        self.last_hb_s = now_s
        self.hb_seen = False
        self.hb_lost = False
        self.nmt_state = -1
        self.nmt_bad = ""
        # A heartbeat sent before NMT start can arrive after it; the NMT state is judged only once the
        # device has shown it is OPERATIONAL (its heartbeat says so, or a TPDO: frames of a node stay
        # in order, and a TPDO only comes in OPERATIONAL).
        self.op_seen = False
        self.emcy_code = 0
        self.emcy_register = 0
        self.emcy_active = False
        self.emcy_text = ""
        self.emcy_count = 0
        self.rx_sync = -1
        self.missed = 0
        self.stale = False
        self.last_pdo_s = now_s
        self.pdo_count = 0
        self.bad_count = 0
        self.bad_window_start_s = now_s
        self.bad_in_window = 0
        self.bad = False
        self.fault = ""

    # -- events (called from the receive path) ---------------------------------------------------
    def on_heartbeat(self, state: int, now_s: float, running: bool) -> None:
        self.last_hb_s = now_s
        self.hb_seen = True
        self.hb_lost = False
        self.nmt_state = state
        if state == P.STATE_OPERATIONAL:
            self.op_seen = True
        if running and (self.op_seen or state == P.STATE_BOOTUP):
            if state == P.STATE_BOOTUP:
                # Latched: a rebooted device has lost its configuration. Cleared by ``reset()`` once the
                # backend has configured it again (CanBackend._step_reconfig), never by its heartbeats.
                self.nmt_bad = self.TEXT_BOOTUP
            elif state != P.STATE_OPERATIONAL and not self.nmt_bad:
                self.nmt_bad = self.TEXT_NMT
            elif state == P.STATE_OPERATIONAL and self.nmt_bad is self.TEXT_NMT:
                self.nmt_bad = ""

    def on_emcy(self, code: int, register: int) -> None:
        self.emcy_count += 1
        self.emcy_code = code
        self.emcy_register = register
        if code == P.EMCY_NO_ERROR:  # error reset: the device says it is healthy again
            self.emcy_active = False
            self.emcy_text = ""
            return
        self.emcy_active = True
        self.emcy_text = self._emcy_texts.get(P.emcy_class_key(code), self.TEXT_EMCY_OTHER)

    def on_pdo(self, sync_index: int, now_s: float) -> None:
        self.rx_sync = sync_index
        self.op_seen = True
        self.last_pdo_s = now_s
        self.pdo_count += 1
        self.missed = 0
        self.stale = False

    def on_bad_frame(self, now_s: float) -> None:
        self.bad_count += 1
        if now_s - self.bad_window_start_s > self.bad_window_s:
            self.bad_window_start_s = now_s
            self.bad_in_window = 0
        self.bad_in_window += 1
        if self.bad_in_window >= self.bad_limit:
            self.bad = True

    # -- periodic checks ---------------------------------------------------------------------------
    def on_window_closed(self, sync_index: int) -> None:
        """The answer window of SYNC ``sync_index`` is over (lockstep: the wait after it ended; real
        time: the next SYNC is about to go out). Count it if this device's TPDO did not come."""
        if self.sync_every:
            self.missed = sync_index - self.rx_sync
            if self.missed >= self.max_gap:
                self.stale = True

    def evaluate(self, now_s: float) -> str:
        if self.hb_timeout_s > 0 and now_s - self.last_hb_s > self.hb_timeout_s:
            self.hb_lost = True
        if not self.sync_every and now_s - self.last_pdo_s > self.event_timeout_s:
            self.stale = True
        if self.bad and now_s - self.bad_window_start_s > self.bad_window_s:
            self.bad = False  # a whole clean window
        if self.hb_lost:
            f = self.TEXT_HB_LOST
        elif self.nmt_bad:
            f = self.nmt_bad
        elif self.emcy_active:
            f = self.emcy_text
        elif self.stale:
            f = self.TEXT_STALE
        elif self.bad:
            f = self.TEXT_BAD
        else:
            f = ""
        self.fault = f
        return f

    def describe(self) -> dict:
        return {"label": self.spec.label, "node_id": self.node_id, "nmt_state": self.nmt_state,
                "heartbeat_lost": self.hb_lost, "emcy_code": self.emcy_code, "emcy_active": self.emcy_active,
                "emcy_count": self.emcy_count, "stale": self.stale, "missed": self.missed,
                "pdo_count": self.pdo_count, "bad_frames": self.bad_count, "fault": self.fault}
