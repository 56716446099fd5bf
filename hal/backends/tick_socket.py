"""The tick's UDP I/O without releasing the GIL: ``recvmmsg`` and ``send`` through ``ctypes.PyDLL``.

Every ``socket`` method (and ``fcntl.ioctl``) releases the GIL around its syscall, and a thread
that releases the GIL hands it to any other thread waiting for it: the tick then waits until that
thread blocks or its switch interval (``loop.gil_switch_interval_s``, 100 us) runs out, at every
syscall. A function of a ``ctypes.PyDLL`` library is called with the GIL held, so a tick that
receives and sends through these keeps the GIL from its wake to its end: no other thread of the
process runs Python in between, whatever it is doing.

``receive()`` is one ``recvmmsg(MSG_DONTWAIT)`` into ``count`` preallocated buffers: every waiting
datagram up to ``count`` in one syscall, 0 (not an exception) when none waits, a zero-length
datagram as a length of 0. ``send()`` is one ``send(MSG_DONTWAIT)`` of a preallocated buffer.
Errors come back as ``OSError`` with the errno. Linux (glibc or musl); ``TickSocket.available()``
is False elsewhere, and the backend then uses its socket methods.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import os
import socket

_EMPTY = frozenset({errno.EAGAIN, errno.EWOULDBLOCK, errno.EINTR})


class _IoVec(ctypes.Structure):
    _fields_ = [("iov_base", ctypes.c_void_p), ("iov_len", ctypes.c_size_t)]


class _MsgHdr(ctypes.Structure):  # <sys/socket.h> struct msghdr
    _fields_ = [("msg_name", ctypes.c_void_p), ("msg_namelen", ctypes.c_uint32),
                ("msg_iov", ctypes.POINTER(_IoVec)), ("msg_iovlen", ctypes.c_size_t),
                ("msg_control", ctypes.c_void_p), ("msg_controllen", ctypes.c_size_t),
                ("msg_flags", ctypes.c_int)]


class _MMsgHdr(ctypes.Structure):  # struct mmsghdr
    _fields_ = [("msg_hdr", _MsgHdr), ("msg_len", ctypes.c_uint)]


def _libc():
    try:
        lib = ctypes.PyDLL(ctypes.util.find_library("c") or None, use_errno=True)
        recvmmsg, send = lib.recvmmsg, lib.send
    except (OSError, AttributeError):
        return None
    recvmmsg.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_uint, ctypes.c_int, ctypes.c_void_p]
    recvmmsg.restype = ctypes.c_int
    send.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
    send.restype = ctypes.c_ssize_t
    return recvmmsg, send


_LIBC = _libc() if hasattr(socket, "MSG_DONTWAIT") else None


class TickSocket:
    """GIL-holding non-blocking I/O on the connected datagram socket ``fd`` (owned by the caller)."""

    __slots__ = ("fd", "count", "buffers", "_lengths", "_msgs", "_iovs", "_views", "_msgs_addr", "_recvmmsg",
                 "_send", "_flags", "_tx")

    @staticmethod
    def available() -> bool:
        return _LIBC is not None

    def __init__(self, fd: int, count: int, size: int, tx: bytearray) -> None:
        if _LIBC is None:
            raise OSError("recvmmsg/send not reachable through ctypes")
        self._recvmmsg, self._send = _LIBC
        self.fd = fd
        self.count = count
        #: The receive buffers; ``receive()`` returns how many of them hold a datagram, in order.
        self.buffers = tuple(bytearray(size) for _ in range(count))
        self._views = tuple((ctypes.c_char * size).from_buffer(b) for b in self.buffers)
        self._iovs = (_IoVec * count)(*[_IoVec(ctypes.addressof(v), size) for v in self._views])
        self._msgs = (_MMsgHdr * count)()
        for i in range(count):
            self._msgs[i].msg_hdr.msg_iov = ctypes.pointer(self._iovs[i])
            self._msgs[i].msg_hdr.msg_iovlen = 1
        self._msgs_addr = ctypes.addressof(self._msgs)
        # One c_uint over each message's msg_len, made once: reading ``.value`` makes no new object
        # but the int (``self._msgs[i]`` would make a new Structure wrapper every time).
        off = _MMsgHdr.msg_len.offset
        self._lengths = tuple(ctypes.c_uint.from_buffer(self._msgs, i * ctypes.sizeof(_MMsgHdr) + off)
                              for i in range(count))
        self._flags = socket.MSG_DONTWAIT
        tx_view = (ctypes.c_char * len(tx)).from_buffer(tx)  # kept: it keeps ``tx`` exported (unresizable)
        self._tx = (ctypes.addressof(tx_view), len(tx), tx_view)

    def receive(self) -> int:
        """Every waiting datagram, up to ``count``, into ``buffers``: how many (0: none waited)."""
        n = self._recvmmsg(self.fd, self._msgs_addr, self.count, self._flags, None)
        if n >= 0:
            return n
        err = ctypes.get_errno()
        if err in _EMPTY:
            return 0
        raise OSError(err, os.strerror(err))

    def length(self, i: int) -> int:
        """The size of the datagram in ``buffers[i]`` (after ``receive()``)."""
        return self._lengths[i].value

    def send(self) -> None:
        """Send the whole transmit buffer given at construction as one datagram."""
        addr, size, _ = self._tx
        if self._send(self.fd, addr, size, self._flags) < 0:
            err = ctypes.get_errno()
            raise OSError(err, os.strerror(err))
