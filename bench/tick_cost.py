"""``python -m bench tick-cost``: what one tick costs, part by part, and what it leaves behind.

* ``receive``: the syscalls a real-time receive can be made of, on a connected loopback UDP pair:
  FIONREAD (what ``EmulatorBackend._drain`` asks before each receive), ``recv_into`` with a datagram
  waiting, ``recv_into`` on an empty socket (it raises ``BlockingIOError``: what the drain paid per
  tick before), one ``recvmmsg`` through ctypes (one syscall for every waiting datagram). Best of
  20 x 200 calls each, in us.
* ``sections``: the tick on the emulator backend in real-time mode, stepped by hand
  (``bench/_tick_rig.py``: hot caches, no sleeping, no second thread): ``read`` (drain + decode),
  ``control`` (both axes' step and supervision), ``write``, ``record`` (the telemetry row) and the
  whole ``tick``; median and p99 of the quietest of 5 rounds of 2000 ticks (the smallest median:
  the VM's other load only ever adds). The real loop wakes with cold caches after a 1 ms sleep:
  ``loop-emulator``'s compute time is what it pays there.
* ``gil``: in how many of 200 ticks a thread that waits for the GIL got it inside the tick
  (``tick_gil_handoffs``), through ``TickSocket`` and through the socket methods.
* ``allocation``: ``tick_allocations`` over 10 000 ticks (net blocks left allocated by the tick's
  code and by all code, exact: see its docstring; the transient high-water mark of one tick;
  objects left in reference cycles) and ``tick_exceptions``
  over 1000 ticks, every fourth without a frame.
"""

from __future__ import annotations

import statistics
import time

from bench import BenchOptions, benchmark


def _receive_figures(calls: int = 200, repeats: int = 20) -> dict[str, float]:
    import array
    import fcntl
    import socket
    import termios

    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        a.bind(("127.0.0.1", 0))
        b.bind(("127.0.0.1", 0))
        b.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        a.connect(b.getsockname())
        b.connect(a.getsockname())
        a.setblocking(False)
        b.setblocking(False)
        frame = bytes(46)  # a two-axis SENSOR frame's size
        rx = bytearray(2048)
        fd = b.fileno()
        pending = array.array("i", [0])

        def fill() -> None:
            for _ in range(calls):
                a.send(frame)

        def empty() -> None:
            while True:
                try:
                    b.recv_into(rx)
                except BlockingIOError:
                    return

        def best_us(op, prefill: bool) -> float:
            best = float("inf")
            for _ in range(repeats):
                if prefill:
                    fill()
                t0 = time.perf_counter_ns()
                for _ in range(calls):
                    op()
                best = min(best, (time.perf_counter_ns() - t0) / calls / 1e3)
                empty()
            return round(best, 3)

        def raising() -> None:
            try:
                b.recv_into(rx)
            except BlockingIOError:
                pass

        out = {"fionread_us": best_us(lambda: fcntl.ioctl(fd, termios.FIONREAD, pending), True),
               "recv_into_us": best_us(lambda: b.recv_into(rx), True),
               "recv_into_empty_raises_us": best_us(raising, False)}
        mm = _recvmmsg(fd)
        if mm is not None:
            out["recvmmsg_ctypes_us"] = best_us(mm, True)
        return out
    finally:
        a.close()
        b.close()


def _recvmmsg(fd: int):
    """One ``recvmmsg(fd, 8 buffers, MSG_DONTWAIT)`` through ctypes (PyDLL: the GIL held), or None
    where libc has none. The measured alternative to FIONREAD + ``recv_into``."""
    import ctypes
    import ctypes.util
    import socket

    try:
        libc = ctypes.PyDLL(ctypes.util.find_library("c"), use_errno=True)
        fn = libc.recvmmsg
    except (OSError, AttributeError):
        return None

    class IoVec(ctypes.Structure):
        _fields_ = [("iov_base", ctypes.c_void_p), ("iov_len", ctypes.c_size_t)]

    class MsgHdr(ctypes.Structure):
        _fields_ = [("msg_name", ctypes.c_void_p), ("msg_namelen", ctypes.c_uint32),
                    ("msg_iov", ctypes.POINTER(IoVec)), ("msg_iovlen", ctypes.c_size_t),
                    ("msg_control", ctypes.c_void_p), ("msg_controllen", ctypes.c_size_t),
                    ("msg_flags", ctypes.c_int)]

    class MMsgHdr(ctypes.Structure):
        _fields_ = [("msg_hdr", MsgHdr), ("msg_len", ctypes.c_uint)]

    k = 8
    bufs = [(ctypes.c_char * 2048)() for _ in range(k)]
    iovs = (IoVec * k)(*[IoVec(ctypes.addressof(x), 2048) for x in bufs])
    msgs = (MMsgHdr * k)()
    for i in range(k):
        msgs[i].msg_hdr.msg_iov = ctypes.pointer(iovs[i])
        msgs[i].msg_hdr.msg_iovlen = 1
    fn.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_uint, ctypes.c_int, ctypes.c_void_p]
    fn.restype = ctypes.c_int
    addr, flags = ctypes.addressof(msgs), socket.MSG_DONTWAIT

    def call(_keep=(bufs, iovs, msgs)) -> int:  # the default keeps the buffers alive with the closure
        return fn(fd, addr, 1, flags, None)

    return call


def _sections(rig, rounds: int = 5, ticks: int = 2000) -> dict[str, dict[str, float]]:
    loop, b = rig.loop, rig.backend
    pc = time.perf_counter_ns
    names = ("read", "control", "write", "record", "tick")
    samples: dict[str, list[int]] = {}

    def timed(name, fn):
        def wrapper(*args):
            t0 = pc()
            r = fn(*args)
            samples[name].append(pc() - t0)
            return r
        return wrapper

    originals = {"read": (b, "read"), "write": (b, "write"), "control": (loop, "_control"),
                 "record": (loop, "_record"), "tick": (loop, "tick")}
    for name, (obj, attr) in originals.items():
        setattr(obj, attr, timed(name, getattr(obj, attr)))
    best: dict[str, dict[str, float]] = {}
    try:
        for _ in range(rounds):
            for n in names:
                samples[n] = []
            for _ in range(ticks):
                rig.step()
            for n in names:
                v = sorted(samples[n])
                fig = {"median_us": round(statistics.median(v) / 1e3, 2),
                       "p99_us": round(v[int(0.99 * (len(v) - 1))] / 1e3, 2)}
                if n not in best or fig["median_us"] < best[n]["median_us"]:
                    best[n] = fig
    finally:
        for obj, attr in originals.values():
            delattr(obj, attr)  # the instance's wrapper off: the class's method again
    return best


def run() -> dict:
    from bench._tick_rig import TickRig, tick_allocations, tick_exceptions, tick_gil_handoffs

    out: dict = {"receive": _receive_figures()}
    with TickRig(tick_socket=True) as rig:
        rig.enable()
        rig.move([0.18, 0.12], duration_s=8.0)
        out["sections"] = _sections(rig)
        alloc = tick_allocations(rig, 10_000, move=False)
        moving = tick_allocations(rig, 10_000, move=True)
        rig.move([0.16, 0.14])
        exc = tick_exceptions(rig, 1000, no_frame_every=4)
        out["allocation"] = {"ticks": alloc["ticks"], "net_blocks": alloc["net_blocks"],
                             "total_blocks": alloc["total_blocks"],
                             "blocks_per_tick": alloc["net_blocks"] / alloc["ticks"],
                             "lines_moved": alloc["moved"][:3], "unreachable": alloc["unreachable"],
                             "moving_net_blocks": moving["net_blocks"], "moving_total_blocks": moving["total_blocks"],
                             "moving_lines_moved": moving["moved"][:3],
                             "transient_peak_bytes": max(alloc["peak_bytes"], moving["peak_bytes"]),
                             "exceptions_in_1000_ticks": len(exc),
                             "faults": rig.faults()}
        out["gil_handoffs_in_200_ticks"] = {"tick_socket": tick_gil_handoffs(rig, 200)}
    with TickRig(tick_socket=False) as rig:  # the socket methods: FIONREAD + recv_into, send
        rig.enable()
        out["sections_socket_methods"] = _sections(rig, rounds=3)
        out["gil_handoffs_in_200_ticks"]["socket_methods"] = tick_gil_handoffs(rig, 200)
    return out


def format_report(r: dict) -> str:
    rx = r["receive"]
    lines = ["receive syscalls, loopback UDP, best of 20 x 200 (us): "
             + "  ".join(f"{k.removesuffix('_us')} {v:.2f}" for k, v in rx.items())]
    lines.append("tick sections, emulator backend real-time, hot (quietest of 5 x 2000 ticks; TickSocket, "
                 "and in brackets the socket methods, quietest of 3):")
    other = r["sections_socket_methods"]
    for name, fig in r["sections"].items():
        o = other[name]
        lines.append(f"  {name:<8} median {fig['median_us']:6.2f} us ({o['median_us']:6.2f})   "
                     f"p99 {fig['p99_us']:7.2f} us ({o['p99_us']:7.2f})")
    g = r["gil_handoffs_in_200_ticks"]
    lines.append(f"ticks in which a thread waiting for the GIL got it (of 200): TickSocket {g['tick_socket']}, "
                 f"socket methods {g['socket_methods']}")
    a = r["allocation"]
    lines.append(f"allocation over {a['ticks']} holding ticks: net {a['net_blocks']} blocks by daemon/ and hal/ "
                 f"({a['total_blocks']} by all code; {a['blocks_per_tick']:.4f} per tick), cycles {a['unreachable']}; "
                 f"with a move away and back: {a['moving_net_blocks']} ({a['moving_total_blocks']} by all code); "
                 f"one tick's transient peak {a['transient_peak_bytes']} B; "
                 f"exceptions in 1000 ticks (every 4th without a frame): {a['exceptions_in_1000_ticks']}")
    for key, what in (("lines_moved", "holding"), ("moving_lines_moved", "moving")):
        if a[key]:
            lines.append(f"  {what}, lines whose count changed (a float off a free list keeps its first line): "
                         + ", ".join(f"{w.rsplit('/', 1)[-1]} {n:+d}" for w, n, _ in a[key]))
    return "\n".join(lines)


@benchmark("tick-cost")
def tick_cost(opts: BenchOptions) -> dict:
    r = run()
    if not opts.as_json:
        print(format_report(r), flush=True)
    return r
