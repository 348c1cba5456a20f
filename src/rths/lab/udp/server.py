"""A lab controller in Python: any backend served behind the UDP protocol on its own clock.

:class:`LabServer` is what ``rths lab-server`` runs (the virtual lab of a config), so the
whole RTHS path runs over real sockets: it owns the rig's clock the way a real-time
controller does (``docs/protocol.md``; the C reference is ``lab-kit/``).

States
------
``idle`` (no host) → ``HELLO`` → ``connected`` (a session; the rig holds its last command)
→ ``START k0`` → ``armed`` (sample ``k0`` sent; the clock starts when the command answering
it arrives, so a host loading code costs no deadlines) → ``exchanging`` → ``STOP`` →
``connected``. ``ramping``: the controller brings every input to zero along a half cosine
over ``ramp_s`` on its own clock and then holds neutral; it starts when

- the host sends ``ABORT`` (it gave up after a fault), or ``BYE`` with the table displaced;
- the watchdog trips: no command for ``watchdog_s`` of its own clock while exchanging
  (``watchdog_s · fs`` consecutive ticks without one: the host is dead, stalled or cut off;
  a stall of the controller's own process is one late tick, not the host's silence; in
  lockstep, ``watchdog_s`` of wall time);
- a connected session sends nothing for ``session_timeout_s`` with the table displaced;
- the served rig's state goes non-finite (``RIG_FAULT``), or the server is asked to stop.

Per tick ``k`` (at ``t0 + (k − k0 − 1)/fs``; a tick that starts later than the command's
grace restarts the schedule a period after itself, so the clock never bursts through ticks
the host has had no time to answer): the datagrams that came in are handled; the
command answering sample ``k − 1`` is used if it is there (the tick waits up to
``command_grace`` of a period for it); else the tick rides through (``commands_missed``;
one that comes later is ``commands_late``): it applies the command extrapolated from the
last ones received (:mod:`rths.lab.udp.predictor`, ``commands_predicted``), for at most
``predict_ticks`` samples past the newest received, then holds the last one applied, until
the watchdog ramps the table to neutral; the served backend's ``write_sample`` /
``read_sample`` advance the rig one interval; the ``SAMPLE`` of tick ``k`` goes out with
the outputs, the truth values and the counters. Every state change is an event
(:attr:`LabServer.events`, ``STATUS`` replies, the ``log`` callback).
"""

from __future__ import annotations

import collections
import gc
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rths.errors import BackendError
from rths.lab.backend import Backend
from rths.lab.udp import fastio
from rths.lab.udp.predictor import CommandPredictor
from rths.lab.udp.protocol import (
    CONTROLLER_COUNTERS,
    HEADER,
    HEADER_SIZE,
    MAGIC,
    MAX_DATAGRAM,
    VERSION,
    ChannelTable,
    Msg,
    Status,
    boot_id,
    json_datagram,
    pack_header,
    parse_header,
    parse_json,
)

__all__ = ["LabServer", "ServerSettings"]


@dataclass(frozen=True)
class ServerSettings:
    """How the lab server keeps its clock and guards the rig.

    Attributes
    ----------
    watchdog_s : no command this long while exchanging → ramp to neutral (s): as
        ``watchdog_s · fs`` consecutive ticks without a command (in lockstep: wall time)
    ramp_s : duration of the controller's own ramp to neutral (s)
    session_timeout_s : a connected host that sends nothing this long is dropped (s)
    start_timeout_s : after ``START``, wait this long for the first command (s)
    command_grace : a tick waits up to this fraction of a period for a late command
    spin_s : the clock sleeps until this long before a tick, then busy-waits (s)
    truth : ``(name, length)`` of the served backend's :meth:`truth` values sent with
        each sample (missing ones are zeros)
    lockstep : the rig's clock follows the host: each tick waits (up to ``watchdog_s``)
        for the command answering the previous sample, as in a slow (pseudo-dynamic)
        hybrid test; a simulated rig then gives the same run however late the host is
    compiled_io : the commands of an IPv4 session are received by compiled code
        (:func:`rths.lab.udp.fastio.server_receive_commands`, where the platform has it)
    predict_ticks : a tick without its command applies one extrapolated from the last
        received, for at most this many samples past the newest received one, then holds
        (None: 10 ms of samples; 0: always hold; never in lockstep, where a tick waits for
        its command)
    predict_order : degree of the least-squares polynomial
        (:class:`~rths.lab.udp.predictor.CommandPredictor`)
    predict_window : how many of the last received commands it fits (None: 16 ms of
        samples, at least ``predict_order + 1``)
    """

    watchdog_s: float = 0.1
    ramp_s: float = 1.0
    session_timeout_s: float = 2.0
    start_timeout_s: float = 10.0
    command_grace: float = 0.25
    spin_s: float = 3e-4
    truth: tuple[tuple[str, int], ...] = (("pose", 6),)
    lockstep: bool = False
    compiled_io: bool = True
    predict_ticks: int | None = None
    predict_order: int = 2
    predict_window: int | None = None

    def __post_init__(self):
        for name in ("watchdog_s", "ramp_s", "session_timeout_s", "start_timeout_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise BackendError(f"{name} must be positive, got {v}", where="lab-server")
        if not 0 <= self.command_grace < 1 or not 0 <= self.spin_s < 0.1:
            raise BackendError(
                "command_grace must be in [0, 1), spin_s in [0, 0.1) s", where="lab-server"
            )
        ticks = 0 if self.predict_ticks is None else self.predict_ticks
        window = 256 if self.predict_window is None else self.predict_window
        order = self.predict_order
        if not (0 <= ticks <= 10_000 and 0 <= order <= 3 and order + 1 <= window <= 256):
            raise BackendError(
                "predict_ticks must be in [0, 10000], predict_order in [0, 3], predict_window "
                f"in [predict_order + 1, 256]; got {self.predict_ticks}, {self.predict_order}, "
                f"{self.predict_window}",
                where="lab-server",
            )


class LabServer:
    """Serve ``backend`` (opened here) on ``host:port`` (port 0: any free port).

    Parameters
    ----------
    backend : Backend
        The rig; it must have the closed-loop exchange (the virtual lab has).
    host, port : the address to bind
    settings : ServerSettings
    name : what the controller calls itself in ``WELCOME``
    log : callable, optional
        ``log(event)`` for every event (a dict: ``time_s``, ``kind``, ``message``, ``sample``).
    """

    def __init__(
        self,
        backend: Backend,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        settings: ServerSettings | None = None,
        name: str = "rths lab-server",
        log: Callable[[dict], None] | None = None,
    ):
        self.backend = backend
        self.settings = settings or ServerSettings()
        s = self.settings
        fs, n_in = float(backend.fs), len(backend.inputs)
        window = s.predict_window or max(s.predict_order + 1, min(256, round(0.016 * fs)))
        ticks = round(0.01 * fs) if s.predict_ticks is None else s.predict_ticks
        self._predictor = CommandPredictor(
            n_in,
            order=s.predict_order,
            window=window,
            max_ticks=0 if s.lockstep else ticks,
            limits=np.array([np.inf if c.limit is None else c.limit for c in backend.inputs]),
        )
        self.table = ChannelTable.of_backend(
            backend,
            truth=s.truth,
            watchdog_s=s.watchdog_s,
            ramp_s=s.ramp_s,
            session_timeout_s=s.session_timeout_s,
            controller=name,
            clock={"name": "monotonic", "boot_id": boot_id(), "lockstep": s.lockstep},
            ride_through={
                "predict_ticks": self._predictor.max_ticks,
                "order": s.predict_order,
                "window": self._predictor.window,
            },
        )
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            self.sock.bind((host, int(port)))
        except OSError as exc:
            self.sock.close()
            raise BackendError(
                f"cannot listen on {host}:{port} ({exc})", where="lab-server"
            ) from None
        self.log = log
        self.events: collections.deque = collections.deque(maxlen=500)
        self.state = "idle"
        self.counters = dict.fromkeys(CONTROLLER_COUNTERS, 0.0)
        self.stale = 0
        self.malformed = 0
        self._t_origin = time.perf_counter_ns()
        n_in, n_out = len(self.table.inputs), len(self.table.outputs)
        self.dt_ns = 1e9 / self.table.fs
        self.cmd = np.zeros(n_in)
        # row 0: the command answering the sample a tick needs; row 1: the newest late one
        self._fresh2 = np.zeros((2, n_in))
        self._fresh = self._fresh2[0]
        self._predicted = np.zeros(n_in)
        self._y = np.zeros(n_out)
        # the receive buffer, shared with the compiled receive (rths.lab.udp.fastio)
        self._rx = fastio.rx_buffers(MAX_DATAGRAM)
        self._rbuf = self._rx[0]
        self._pending: tuple | None = None
        self._fast = bool(s.compiled_io and fastio.available() and family == socket.AF_INET)
        self._peer_raw = np.zeros(16, np.uint8)
        self._fmeta = np.zeros(4, np.int64)
        self._fcounts = np.zeros(4, np.int64)
        self._sbuf = bytearray(HEADER_SIZE + 8 * self.table.sample_values)
        self._svals = np.frombuffer(self._sbuf, "<f8", self.table.sample_values, HEADER_SIZE)
        self._lateness = np.zeros(1 << 20, np.float32)
        self._n_ticks = 0
        self._session = 0
        self._peer = None
        self._seq = 0
        self._status_bits = 0
        self._stop = threading.Event()
        #: set once :meth:`serve` has primed the rig and answers datagrams
        self.ready = threading.Event()
        self.k = self.k0 = 0
        self._heard_ns = self._armed_ns = self._last_cmd_ns = 0
        self._silent_ticks = 0  # consecutive ticks without their command
        self._last_cmd_sample = -1
        self._last_host_ns = 0
        self._schedule_from(0)

    # -- public ---------------------------------------------------------------------------
    @property
    def address(self) -> tuple[str, int]:
        """The bound ``(host, port)``."""
        return self.sock.getsockname()[:2]

    def stop(self) -> None:
        """Ask :meth:`serve` to return (after bringing the rig to neutral)."""
        self._stop.set()

    def serve(self, stop: threading.Event | None = None) -> None:
        """Serve until :meth:`stop` (or ``stop`` is set); a displaced rig is ramped to
        neutral first, then the backend and the socket are closed."""
        if stop is not None:
            self._stop = stop
        self.backend.open()
        self._prime()
        if self._fast:  # load (or compile) the kernel now, not when a tick is due
            self._fast_commands(0, True, 0)
        # no garbage collection while serving: a full collection stalls the clock for tens
        # of ms; what is alive now is frozen, and a tick allocates nothing cyclic
        gc_was_on = gc.isenabled()
        gc.freeze()
        gc.disable()
        self.ready.set()
        self._event(
            "listen",
            f"serving {self.table.controller} at "
            f"{self.address[0]}:{self.address[1]}, {self.table.fs:g} Hz",
        )
        try:
            while True:
                if self._stop.is_set():
                    if self.state in ("exchanging", "armed") or (
                        self.state != "ramping" and np.any(self.cmd != 0)
                    ):
                        self._begin_ramp("the server is stopping", 0)
                    elif self.state != "ramping":
                        break
                if self.state in ("exchanging", "ramping"):
                    self._tick()
                else:
                    self._wait_idle()
        finally:
            self._event("stop", "the server stops")
            gc.unfreeze()
            if gc_was_on:
                gc.enable()
            try:
                self.backend.close()
            finally:
                self.sock.close()

    def _prime(self) -> None:
        """One exchange at rest before serving: the backend loads its compiled code now,
        not when the host's first sample is due."""
        try:
            self.backend.write_sample(np.zeros(len(self.table.inputs)))
            self.backend.read_sample()
            self.backend.end_exchange()
        except BackendError:
            pass  # a rig that cannot exchange fails at the host's START, with the reason

    def status(self) -> dict:
        """The controller's state: session, counters, its clock's lateness, the commands
        and outputs now, the recent events (what ``STATUS`` replies)."""
        n = min(self._n_ticks, self._lateness.shape[0])
        lat = None
        if n and self.state not in ("exchanging", "ramping"):  # percentiles cost time
            a = self._lateness[:n]
            lat = {
                q: float(np.percentile(a, p)) for q, p in (("p50", 50), ("p99", 99), ("p999", 99.9))
            } | {"max": float(a.max())}
        return {
            "state": self.state,
            "session": self._session,
            "peer": None if self._peer is None else f"{self._peer[0]}:{self._peer[1]}",
            "sample": int(self.k),
            "status": int(self._status_bits),
            "commands_now": self.cmd.tolist(),
            "outputs_now": [float(v) if np.isfinite(v) else None for v in self._y],
            "neutral": bool(np.all(self.cmd == 0)),
            "counters": {k: float(v) for k, v in self.counters.items()},
            "ticks": self._n_ticks,
            "lateness_us": lat,
            "stale": self.stale,
            "malformed": self.malformed,
            "events": list(self.events)[-50:],
        }

    # -- plumbing -------------------------------------------------------------------------
    def _now_s(self) -> float:
        return (time.perf_counter_ns() - self._t_origin) / 1e9

    def _event(self, kind: str, message: str, sample: int | None = None) -> None:
        ev = {"time_s": round(self._now_s(), 6), "kind": kind, "message": message, "sample": sample}
        self.events.append(ev)
        if self.log is not None:
            try:
                self.log(ev)
            except Exception:
                self.log = None

    def _send(self, data, addr=None) -> None:
        addr = addr or self._peer
        if addr is None:
            return
        try:
            self.sock.sendto(data, addr)
        except OSError:
            pass  # the host finds out (or is gone: the watchdog guards the rig)

    def _reply_json(self, msg: int, payload: dict, addr, session: int = 0) -> None:
        self._send(json_datagram(msg, payload, session=session, seq=self._next_seq()), addr)

    def _next_seq(self) -> int:
        s = self._seq
        self._seq = (s + 1) & 0xFFFFFFFF
        return s

    def _header(self, msg: int, **fields) -> bytes:
        buf = bytearray(HEADER_SIZE)
        pack_header(
            buf,
            msg,
            seq=self._next_seq(),
            session=self._session,
            status=self._status_word(),
            **fields,
        )
        return bytes(buf)

    def _status_word(self) -> int:
        bits = self._status_bits
        if self.state == "exchanging":
            bits |= Status.EXCHANGING
        if self.state == "ramping":
            bits |= Status.RAMPING
        if np.all(self.cmd == 0):
            bits |= Status.NEUTRAL
        return int(bits)

    def _recv(self, timeout_s: float):
        """One datagram within ``timeout_s`` (0: only if one is there): ``(h, n, addr)``,
        or None. Datagrams that are not ours are counted and dropped; a version we do not
        speak is refused."""
        if self._pending is not None:  # left in the buffer by the compiled receive
            (n, addr), self._pending = self._pending, None
        else:
            self.sock.settimeout(timeout_s if timeout_s > 0 else 0.0)
            try:
                n, addr = self.sock.recvfrom_into(self._rbuf)
            except (TimeoutError, BlockingIOError, ConnectionRefusedError):
                return None
        h, why = parse_header(self._rbuf, n)
        if h is None:
            self.malformed += 1
            return None
        if why is not None:
            self._reply_json(
                Msg.REFUSE,
                {
                    "error": f"protocol {why} is not supported (this "
                    f"controller speaks version {VERSION})"
                },
                addr,
            )
            return None
        return h, n, addr

    def _fast_commands(self, need: int, have: bool, grace_end: int) -> tuple[bool, bool]:
        """The tick's commands received by compiled code: ``(have, more)``, ``more`` when
        another datagram waits for :meth:`_recv` (left in the buffer, sender parsed)."""
        rx, meta, counts = self._rx, self._fmeta, self._fcounts
        meta[1] = int(have)
        meta[3] = -1
        counts[:] = 0
        code = fastio.server_receive_commands(
            self.sock.fileno(), rx, self._peer_raw, 16 if self._peer is not None else -1,
            self._session, need, self._last_cmd_sample, len(self.table.inputs), grace_end,
            self.state == "exchanging", self._fresh2, meta, counts,
        )  # fmt: skip
        if meta[3] >= 0:  # a late command: too late to apply, not to predict from
            self._predictor.received(int(meta[3]), self._fresh2[1])
        if counts[0] or counts[3]:
            c = self.counters
            c["commands"] += int(counts[0])
            c["commands_duplicate"] += int(counts[1])
            c["commands_late"] += int(counts[2])
            c["commands_out_of_order"] += int(counts[3])
            self._heard_ns = time.perf_counter_ns()
        if meta[1] and not have:
            self._last_host_ns = int(meta[2])
            have = True
        if code != fastio.RX_DATAGRAM:
            return have, False
        a = bytes(rx[7][:16])
        addr = (socket.inet_ntoa(a[4:8]), int.from_bytes(a[2:4], "big"))
        self._pending = (int(meta[0]), addr)
        return have, True

    def _set_peer(self, addr) -> None:
        """The session's peer, and its ``sockaddr_in`` for the compiled receive."""
        self._peer = addr
        if addr is not None and self._fast:
            raw = (
                socket.AF_INET.to_bytes(2, "little")
                + int(addr[1]).to_bytes(2, "big")
                + socket.inet_aton(addr[0])
            )
            self._peer_raw[:] = 0
            self._peer_raw[:8] = np.frombuffer(raw, np.uint8)

    # -- idle: handshake, requests ---------------------------------------------------------
    def _wait_idle(self) -> None:
        got = self._recv(0.05)
        now = time.perf_counter_ns()
        if got is not None:
            self._handle(*got)
        if self.state == "armed" and now - self._armed_ns > self.settings.start_timeout_s * 1e9:
            self._event(
                "start_timeout",
                f"no first command within {self.settings.start_timeout_s:g} s; back to holding",
                self.k,
            )
            self.state = "connected"
        if (
            self.state in ("connected", "armed")
            and now - self._heard_ns > self.settings.session_timeout_s * 1e9
        ):
            self._event(
                "session_timeout",
                f"the host sent nothing for {self.settings.session_timeout_s:g} s; session dropped",
            )
            if np.any(self.cmd != 0):
                self._begin_ramp("session timed out with the table displaced", 0)
            else:
                self.state = "idle"
            self._session, self._peer = 0, None

    def _ours(self, h, addr) -> bool:
        if self._session and h.session == self._session and addr == self._peer:
            self._heard_ns = time.perf_counter_ns()
            return True
        self.stale += 1
        return False

    def _handle(self, h, n: int, addr) -> None:
        t = h.type
        if t == Msg.DESCRIBE:
            self._reply_json(Msg.WELCOME, self.table.to_dict(), addr)
        elif t == Msg.STATUS:
            self._reply_json(Msg.STATUS_REPLY, self.status(), addr, h.session)
        elif t == Msg.HELLO:
            self._hello(h, n, addr)
        elif not self._ours(h, addr):
            return
        elif t == Msg.PING:
            buf = bytearray(HEADER_SIZE)
            pack_header(
                buf,
                Msg.PONG,
                seq=self._next_seq(),
                session=self._session,
                host_ns=h.host_ns,
                ctrl_ns=time.perf_counter_ns(),
            )
            self._send(buf)
        elif t == Msg.START:
            self._start(h.sample)
        elif t == Msg.COMMAND:
            self._command_while_idle(h, n)
        elif t == Msg.STOP:
            if self.state in ("exchanging", "armed"):
                self._event("stop", "the host ended the exchange; holding", self.k)
                self.state = "connected"
            self._send(self._header(Msg.HEARTBEAT, sample=self.k))
        elif t == Msg.ABORT:
            try:
                reason = parse_json(self._rbuf, n, h, "ABORT").get("reason", "")
            except BackendError:
                reason = ""
            if self.state != "ramping":
                self._status_bits |= Status.ABORTED
                self._begin_ramp(f"the host aborted: {reason}", self.k)
        elif t == Msg.BYE:
            self._event("bye", "the host closed the session")
            if self.state != "ramping" and (
                self.state in ("exchanging", "armed") or np.any(self.cmd != 0)
            ):
                self._begin_ramp("the host left with the table displaced", self.k)
            elif self.state != "ramping":
                self.state = "idle"
            self._session, self._peer = 0, None
        # HEARTBEAT: noted by _ours

    def _hello(self, h, n: int, addr) -> None:
        busy = self._session and (addr != self._peer or self.state in ("exchanging", "armed"))
        if self.state == "ramping" or busy:
            why = (
                "ramping to neutral"
                if self.state == "ramping"
                else f"in a session with {self._peer[0]}:{self._peer[1]}"
            )
            self._reply_json(Msg.REFUSE, {"error": f"busy: {why}; try again"}, addr, h.session)
            return
        try:
            hello = parse_json(self._rbuf, n, h, "HELLO")
        except BackendError as exc:
            self._reply_json(Msg.REFUSE, {"error": exc.message}, addr, h.session)
            return
        self._session = h.session
        self._set_peer(addr)
        self._heard_ns = time.perf_counter_ns()
        self._status_bits = 0
        self.counters = dict.fromkeys(CONTROLLER_COUNTERS, 0.0)  # each session's own counts
        self.state = "connected"
        self._event(
            "session",
            f"{hello.get('client', 'a host')} at {addr[0]}:{addr[1]} (session {h.session:08x})",
        )
        self._reply_json(Msg.WELCOME, self.table.to_dict(), addr, h.session)

    def _start(self, k0: int) -> None:
        if self.state == "armed" and k0 == self.k0:
            self._send(self._sbuf)  # the first sample again (the host did not get it)
            return
        if self.state != "connected":
            return
        self._status_bits &= ~(
            Status.WATCHDOG | Status.ABORTED | Status.COMMAND_MISSED | Status.COMMAND_PREDICTED
        )
        self.k0 = self.k = int(k0)
        self._last_cmd_sample = k0 - 1
        self._last_host_ns = 0
        self._predictor.reset()
        self._armed_ns = time.perf_counter_ns()
        self.state = "armed"
        self._event("start", "exchange armed; the clock starts with the first command", k0)
        self._advance(time.perf_counter_ns())

    def _command_while_idle(self, h, n: int) -> None:
        if self.state != "armed" or h.sample != self.k0 or not self._take_command(h, n):
            return
        self.cmd[:] = self._fresh
        self._predictor.received(h.sample, self.cmd)
        self._last_cmd_sample = h.sample
        self._last_cmd_ns = time.perf_counter_ns()
        self._silent_ticks = 0
        self.k = self.k0 + 1
        self._schedule_from(time.perf_counter_ns())
        self.state = "exchanging"

    def _schedule_from(self, t_ns: int) -> None:
        """The next tick at ``t_ns``, the following ones every period after it."""
        self._t_base, self._j, self._t_next = t_ns, 0, t_ns

    def _take_command(self, h, n: int) -> bool:
        n_in = len(self.table.inputs)
        if h.count != n_in or n != HEADER_SIZE + 8 * n_in:
            self.malformed += 1
            return False
        v = np.frombuffer(self._rbuf, "<f8", n_in, HEADER_SIZE)
        if not np.all(np.isfinite(v)):
            self.malformed += 1
            return False
        self._fresh[:] = v
        self._last_host_ns = h.host_ns
        self.counters["commands"] += 1
        return True

    # -- the clock ------------------------------------------------------------------------
    def _tick(self) -> None:
        s = self.settings
        t = self._t_next
        # never spin a whole period: a SCHED_FIFO clock that never sleeps is throttled by
        # the kernel (sched_rt_runtime_us) for tens of milliseconds every second
        spin = round(min(s.spin_s * 1e9, 0.25 * self.dt_ns))
        now = time.perf_counter_ns()
        if t - now > spin:
            time.sleep((t - now - spin) / 1e9)
        while time.perf_counter_ns() < t:
            pass
        start = time.perf_counter_ns()
        late = start - t
        self._lateness[self._n_ticks % self._lateness.shape[0]] = late / 1e3
        self._n_ticks += 1
        if late > self.dt_ns:
            self.counters["ticks_late"] += 1
        self.counters["lateness_max_us"] = max(self.counters["lateness_max_us"], late / 1e3)
        need = self.k - 1
        have = need == self._last_cmd_sample  # the first tick: START's command is in
        grace_end = t + round(
            (s.watchdog_s * 1e9) if s.lockstep else (s.command_grace * self.dt_ns)
        )
        while True:
            if self._fast and self.state == "exchanging":
                have, more = self._fast_commands(need, have, grace_end)
                got = self._recv(0.0) if more else None
                if got is None:
                    if more:
                        continue  # not one of ours: dropped
                    break
            else:
                got = self._recv(
                    0.0
                    if have or self.state != "exchanging"
                    else (grace_end - time.perf_counter_ns()) / 1e9
                )
                if got is None:
                    if have or self.state != "exchanging" or time.perf_counter_ns() >= grace_end:
                        break
                    continue
            h, n, addr = got
            if h.type == Msg.COMMAND and self.state == "exchanging":
                if not self._ours(h, addr):
                    continue
                if h.sample == need and not have:
                    have = self._take_command(h, n)
                elif h.sample == need or h.sample == self._last_cmd_sample:
                    self.counters["commands"] += 1
                    self.counters["commands_duplicate"] += 1
                elif h.sample < need:
                    self.counters["commands"] += 1
                    if h.sample > self._last_cmd_sample:
                        self.counters["commands_late"] += 1
                        self._late_command(h, n)
                    else:
                        self.counters["commands_out_of_order"] += 1
                else:
                    self.counters["commands_out_of_order"] += 1
            else:
                self._handle(h, n, addr)
        if self.state == "exchanging":
            if have:
                self.cmd[:] = self._fresh
                self._predictor.received(need, self.cmd)
                self._last_cmd_sample = need
                self._last_cmd_ns = start
                self._silent_ticks = 0
                self._status_bits &= ~(Status.COMMAND_MISSED | Status.COMMAND_PREDICTED)
            else:
                self.counters["commands_missed"] += 1
                self._status_bits |= Status.COMMAND_MISSED
                if self._predictor.predict(need, self._predicted):
                    self.cmd[:] = self._predicted  # ride through: extrapolated ...
                    self.counters["commands_predicted"] += 1
                    self._status_bits |= Status.COMMAND_PREDICTED
                else:  # ... or, past predict_ticks, held
                    self._status_bits &= ~Status.COMMAND_PREDICTED
                self._silent_ticks += 1
                # the host's silence on the controller's own clock: ticks without a command
                # (a stall of this process is one late tick, and the schedule restarts after
                # it); in lockstep each tick waited for its command on the wall clock
                silent = (
                    (time.perf_counter_ns() - self._last_cmd_ns) / 1e9
                    if s.lockstep
                    else self._silent_ticks / self.table.fs
                )
                if silent > s.watchdog_s:
                    self.counters["watchdog_trips"] += 1
                    self._status_bits |= Status.WATCHDOG
                    self._begin_ramp(
                        f"watchdog: no command for {silent * 1e3:.1f} ms of its clock "
                        f"(limit {s.watchdog_s * 1e3:g} ms)",
                        self.k,
                    )
        if self.state == "ramping":
            i = self._ramp_i
            self.cmd[:] = self._ramp_from * self._ramp_shape[i]
            self._ramp_i = i + 1
        elif self.state not in ("exchanging",):
            return  # STOP or BYE handled above: the clock stops
        self._advance(start)
        self.k += 1
        self._j += 1
        self._t_next = self._t_base + round(self._j * self.dt_ns)
        if s.lockstep and self.state == "exchanging":
            self._schedule_from(time.perf_counter_ns())  # the host sets the pace
        elif late > s.command_grace * self.dt_ns:
            # late beyond the command's grace: the next tick a whole period after this one
            # (the host gets its period to answer the sample just sent), never a burst of
            # ticks that each find their command not yet computed
            if late > 10 * self.dt_ns:
                self._event(
                    "clock_slip", f"tick {late / 1e6:.1f} ms late; schedule restarted", self.k
                )
            self._schedule_from(start + round(self.dt_ns))
        if self.state == "ramping" and self._ramp_i >= self._ramp_shape.shape[0]:
            self.cmd[:] = 0.0
            self._event("neutral", "ramp done: every input at zero, holding", self.k)
            self.state = "connected" if self._session else "idle"

    def _late_command(self, h, n: int) -> None:
        """A command that came after the tick that needed it: kept for the predictor."""
        n_in = len(self.table.inputs)
        if h.count != n_in or n != HEADER_SIZE + 8 * n_in:
            return
        v = np.frombuffer(self._rbuf, "<f8", n_in, HEADER_SIZE)
        if np.all(np.isfinite(v)):
            self._predictor.received(h.sample, v)

    def _advance(self, t_sample: int) -> None:
        """One interval of the rig with ``self.cmd``, and the sample sent."""
        b = self.backend
        try:
            b.write_sample(self.cmd)
            y = b.read_sample()
        except Exception as exc:
            self._status_bits |= Status.RIG_FAULT
            self._event("rig_fault", f"{type(exc).__name__}: {exc}", self.k)
            y = np.full(len(self.table.outputs), np.nan)
            self.state = "connected" if self._session else "idle"
        if not np.all(np.isfinite(y)) and not self._status_bits & Status.RIG_FAULT:
            self._status_bits |= Status.RIG_FAULT
            self._event("rig_fault", "the rig's state went non-finite", self.k)
            if self.state == "exchanging":
                self._begin_ramp("rig fault", self.k)
        self._y = y
        t = self.table
        n_out = len(t.outputs)
        v = self._svals
        v[:n_out] = y
        i = n_out
        if t.truth:
            truth = b.truth()
            for name, m in t.truth:
                val = truth.get(name)
                v[i : i + m] = 0.0 if val is None else val
                i += m
        for j, name in enumerate(CONTROLLER_COUNTERS):
            v[i + j] = self.counters[name]
        HEADER.pack_into(
            self._sbuf,
            0,
            MAGIC,
            VERSION,
            Msg.SAMPLE,
            self._next_seq(),
            self._status_word(),
            self.k,
            self._last_host_ns,
            t_sample,
            t.sample_values,
            self._session,
        )
        self._send(self._sbuf)

    def _begin_ramp(self, reason: str, sample: int) -> None:
        n = max(1, round(self.settings.ramp_s * self.table.fs))
        self._ramp_from = self.cmd.copy()
        self._ramp_shape = 0.5 * (1.0 + np.cos(np.pi * np.arange(1, n + 1) / n))
        self._ramp_i = 0
        if self.state not in ("exchanging", "ramping"):
            self._schedule_from(time.perf_counter_ns())
        self.state = "ramping"
        self._event("ramp", f"ramping to neutral over {self.settings.ramp_s:g} s: {reason}", sample)
