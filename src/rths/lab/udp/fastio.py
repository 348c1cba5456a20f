"""Compiled datagram I/O of the UDP link's per-sample path: libc ``recv``/``recvfrom``/
``ppoll`` called from numba (no interpreter, no Python objects per datagram, the GIL
released while waiting).

Each kernel handles the ordinary case of its side's exchange and hands anything else back
to the Python code of :mod:`rths.lab.udp.host` / :mod:`rths.lab.udp.server`, which keeps
every rule of ``docs/protocol.md`` (loss, duplicates, reordering, other messages, other
peers, malformed datagrams): the datagram stays in the receive buffer and its size (and
sender) is returned, so nothing is read twice or lost.

Timestamps are ``CLOCK_MONOTONIC`` nanoseconds, the clock of ``time.perf_counter_ns`` on
Linux. The kernels call libc by symbol name (numba external functions) and are cached
like every rths kernel; :func:`available` says whether this platform has them.
"""

from __future__ import annotations

import sys

import numpy as np

# the link's own plumbing (rths.lab.udp.host, rths.lab.udp.server), not a public API
__all__: list[str] = []

#: the expected datagram is in (host: the sample; server: the command, or no more data)
RX_OK = 0
#: nothing came before the deadline
RX_NONE = 1
#: another datagram is in the buffer for the Python path (its size in ``meta[0]``)
RX_DATAGRAM = 2
#: the peer's port is closed (``ECONNREFUSED``: ICMP port unreachable)
RX_GONE = 3

_MSG_DONTWAIT = 0x40
_EAGAIN = 11
_EINTR = 4
_ECONNREFUSED = 111
_CLOCK_MONOTONIC = 1
_MAGIC = int.from_bytes(b"RTHS", "little")
_VERSION = 1
_SAMPLE = 7
_COMMAND = 8


def _bind():
    """libc's functions as numba external functions (resolved by name in this process, so
    the kernels that call them are cached like any rths kernel); None off Linux."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        from numba import types as t
    except ImportError:
        return None
    i32, ip, vp = t.int32, t.intp, t.voidptr
    return (
        t.ExternalFunction("recv", ip(i32, vp, t.uintp, i32)),
        t.ExternalFunction("recvfrom", ip(i32, vp, t.uintp, i32, vp, vp)),
        t.ExternalFunction("ppoll", i32(vp, t.uint64, vp, t.uintp)),  # sigmask NULL
        t.ExternalFunction("clock_gettime", i32(i32, vp)),
        t.ExternalFunction("__errno_location", t.CPointer(i32)()),
    )


_LIBC = _bind()


def available() -> bool:
    """Whether the compiled I/O runs here (Linux with glibc or musl and numba)."""
    return _LIBC is not None


def rx_buffers(size: int) -> tuple:
    """The arrays a kernel works on, as one bundle: the receive buffer (``size`` bytes),
    its ``uint16``/``uint32``/``int64``/``float64`` views, a ``pollfd``, a ``timespec``, a
    ``sockaddr`` buffer and its length."""
    buf = np.zeros(size + (-size) % 8, np.uint8)
    return (
        buf,
        buf.view(np.uint16),
        buf.view(np.uint32),
        buf.view(np.int64),
        buf.view(np.float64),
        np.zeros(2, np.int32),  # pollfd: fd, then events (POLLIN = 1) | revents << 16
        np.zeros(2, np.int64),  # timespec
        np.zeros(128, np.uint8),  # sockaddr
        np.zeros(1, np.uint32),  # its length
    )


if _LIBC is not None:
    import numba

    from rths.jit import njit

    _recv, _recvfrom, _ppoll, _gettime, _errno_at = _LIBC

    @njit(nogil=True)
    def _now(ts):  # pragma: no cover - compiled
        _gettime(_CLOCK_MONOTONIC, ts.ctypes)
        return ts[0] * 1_000_000_000 + ts[1]

    @njit(nogil=True)
    def _errno():  # pragma: no cover - compiled
        return numba.carray(_errno_at(), 1)[0]

    @njit(nogil=True)
    def _wait_readable(fd, pfd, ts, deadline_ns):  # pragma: no cover - compiled
        """Block until ``fd`` is readable or ``deadline_ns``; False at the deadline."""
        left = deadline_ns - _now(ts)
        if left <= 0:
            return False
        pfd[0] = fd
        pfd[1] = 1
        ts[0] = left // 1_000_000_000
        ts[1] = left % 1_000_000_000
        _ppoll(pfd.ctypes, 1, ts.ctypes, 0)
        return True

    @njit(nogil=True)
    def host_receive_sample(
        fd, rx, k, session, n_values, deadline_ns, values, meta
    ):  # pragma: no cover - compiled
        """Receive (``rx``: :func:`rx_buffers`) on the host's connected socket until
        ``SAMPLE k`` of ``session`` with ``n_values`` values is in (:data:`RX_OK`:
        ``values`` filled, ``meta`` = status, controller time, arrival time),
        ``deadline_ns`` passes (:data:`RX_NONE`), another datagram is in the buffer
        (:data:`RX_DATAGRAM`, ``meta[0]`` its size) or the
        controller's port is closed (:data:`RX_GONE`)."""
        buf, u16, u32, i64, f64, pfd, ts = rx[0], rx[1], rx[2], rx[3], rx[4], rx[5], rx[6]
        size = 48 + 8 * n_values
        while True:
            n = _recv(fd, buf.ctypes, buf.shape[0], _MSG_DONTWAIT)
            if n < 0:
                e = _errno()
                if e == _EAGAIN or e == _EINTR:
                    if not _wait_readable(fd, pfd, ts, deadline_ns):
                        return RX_NONE
                    continue
                if e == _ECONNREFUSED:
                    return RX_GONE
                meta[0] = 0
                return RX_DATAGRAM
            if (
                n == size
                and u32[0] == _MAGIC
                and u16[2] == _VERSION
                and u16[3] == _SAMPLE
                and u32[11] == session
                and i64[2] == k
                and u32[10] == n_values
            ):
                values[:] = f64[6 : 6 + n_values]
                meta[0] = u32[3]
                meta[1] = i64[4]
                meta[2] = _now(ts)
                return RX_OK
            meta[0] = n
            return RX_DATAGRAM

    @njit(nogil=True)
    def server_receive_commands(
        fd,
        rx,
        peer,
        peer_len,
        session,
        need,
        last,
        n_in,
        grace_end_ns,
        wait,
        fresh,
        meta,
        counts,
    ):  # pragma: no cover - compiled
        """Receive the server's ``COMMAND`` datagrams of ``session`` from ``peer`` (a
        ``sockaddr`` of ``peer_len`` bytes): the one answering sample ``need`` goes into
        ``fresh[0]`` (``meta[1]`` = 1, ``meta[2]`` its host time), the others are counted in
        ``counts`` (commands, duplicate, late, out of order, as the Python tick); the newest
        late one (answering a sample after ``last`` and before ``need``) goes into
        ``fresh[1]``, its sample into ``meta[3]`` (the controller's predictor fits it; the
        caller sets ``meta[3] = -1`` before). Returns
        :data:`RX_OK` when nothing more is there and either the command is in, ``wait`` is
        false or ``grace_end_ns`` passed; :data:`RX_DATAGRAM` with another datagram in
        the buffer (size ``meta[0]``, sender in the ``sockaddr`` of ``rx``) for the Python
        path."""
        buf, u16, u32, i64, f64, pfd, ts = rx[0], rx[1], rx[2], rx[3], rx[4], rx[5], rx[6]
        addr, addrlen = rx[7], rx[8]
        size = 48 + 8 * n_in
        while True:
            addrlen[0] = addr.shape[0]
            n = _recvfrom(fd, buf.ctypes, buf.shape[0], _MSG_DONTWAIT, addr.ctypes, addrlen.ctypes)
            if n < 0:
                e = _errno()
                if e != _EAGAIN and e != _EINTR:
                    return RX_OK  # e.g. a host's port unreachable: the Python tick goes on
                if meta[1] == 1 or not wait:
                    return RX_OK
                if not _wait_readable(fd, pfd, ts, grace_end_ns):
                    return RX_OK
                continue
            ours = (
                n == size
                and u32[0] == _MAGIC
                and u16[2] == _VERSION
                and u16[3] == _COMMAND
                and u32[11] == session
                and u32[10] == n_in
                and addrlen[0] == peer_len
            )
            if ours:
                for j in range(peer_len):
                    if addr[j] != peer[j]:
                        ours = False
                        break
            if ours:
                for j in range(n_in):
                    if not np.isfinite(f64[6 + j]):
                        ours = False
                        break
            if not ours:
                meta[0] = n
                return RX_DATAGRAM
            s = i64[2]
            counts[0] += 1
            if s == need and meta[1] == 0:
                fresh[0, :] = f64[6 : 6 + n_in]
                meta[1] = 1
                meta[2] = i64[3]
            elif s == need or s == last:
                counts[1] += 1
            elif s < need:
                if s > last:
                    counts[2] += 1
                    if s > meta[3]:
                        fresh[1, :] = f64[6 : 6 + n_in]
                        meta[3] = s
                else:
                    counts[3] += 1
            else:
                counts[0] -= 1  # a command from the future is not counted as received
                counts[3] += 1

else:  # pragma: no cover - not Linux

    def host_receive_sample(*args):
        raise RuntimeError("compiled UDP I/O is not available on this platform")

    server_receive_commands = host_receive_sample
