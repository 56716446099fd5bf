"""The CAN face's event loop, for the emulator process and for in-process tests (``FaceThread``).

Lockstep: wait for frames (at most 1 ms, so the devices' wall-time watchdogs and heartbeats keep a
1 ms resolution); every SYNC advances the plant. Real time: the plant steps on absolute 1 ms
deadlines; between them the loop waits for frames and answers a SYNC at once. After each batch of
input the devices' frames go out in one write.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

from hal.canopen import protocol as P
from plant_emulator.can_face.face import CanFace

LOCKSTEP_WAIT_S = 0.001


def serve(face: CanFace, port: Any, running: Callable[[], bool], extra: Sequence = (),
          on_extra: Callable[[list], None] | None = None, between: Callable[[], None] | None = None) -> None:
    mono = time.monotonic
    period = face.period_s
    next_tick = mono() + period
    while running():
        now = mono()
        timeout = LOCKSTEP_WAIT_S if face.lockstep else min(LOCKSTEP_WAIT_S, next_tick - now)
        frames, ready = port.receive(timeout, extra)
        now = mono()
        for cid, data in frames:
            face.on_frame(cid, data, now)
        if not face.lockstep and now >= next_tick:
            face.tick(now)
            next_tick += period
            if now - next_tick > 20 * period:  # hopelessly behind (suspended?): resynchronise
                face.counters["overruns"] += 1
                next_tick = now + period
        face.timers(now)
        if face.bus_off_pending:
            face.bus_off_pending = False
            out = face.take_output()
            if out:
                port.transmit(out)
            port.transmit_error(P.CAN_ERR_BUSOFF)
            face.silent = True
        port.silent = face.silent
        out = face.take_output()
        if out:
            port.transmit(out)
        if face.error_outbox:
            for error_class in face.error_outbox:
                port.transmit_error(error_class)
            face.error_outbox.clear()
        if ready and on_extra is not None:
            on_extra(ready)
        if between is not None:
            between()


class FaceThread:
    """Run a face on a port in a background thread; ``call(fn)`` runs ``fn(face)`` inside the loop."""

    def __init__(self, face: CanFace, port: Any) -> None:
        self.face = face
        self.port = port
        self._run = True
        self._calls: queue.Queue = queue.Queue()
        self._thread = threading.Thread(target=self._main, name="can-face", daemon=True)
        self.error: BaseException | None = None

    def _main(self) -> None:
        try:
            serve(self.face, self.port, lambda: self._run, between=self._do_calls)
        except BaseException as err:  # noqa: BLE001 - kept for stop()/call(), which re-raise it
            self.error = err

    def _do_calls(self) -> None:
        while True:
            try:
                fn, done, box = self._calls.get_nowait()
            except queue.Empty:
                return
            try:
                box.append(fn(self.face))
            except BaseException as err:  # noqa: BLE001 - handed to call(), which re-raises it
                box.append(err)
            done.set()

    def call(self, fn: Callable[[CanFace], Any], timeout_s: float = 5.0) -> Any:
        done = threading.Event()
        box: list = []
        self._calls.put((fn, done, box))
        if not done.wait(timeout_s):
            raise TimeoutError("the CAN face loop did not run the call")
        out = box[0]
        if isinstance(out, BaseException):
            raise out
        return out

    def start(self) -> FaceThread:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._run = False
        self._thread.join(5.0)
        self.port.close()
        if self.error is not None:
            raise self.error

    def __enter__(self) -> FaceThread:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
