"""The host side of the UDP link: a :class:`~rths.lab.backend.Backend` that talks to a lab
controller (``docs/protocol.md``; the controller may be ``rths lab-server``, the C
reference in ``lab-kit/`` or a real-time target).

The controller keeps the clock (:attr:`UdpBackend.paces_exchange`): after ``START`` it
samples the rig every ``1/fs``, sends each tick's measurements in a ``SAMPLE`` and applies
the ``COMMAND`` the host computed from the previous one. :meth:`UdpBackend.read_sample`
waits for the next sample; :meth:`UdpBackend.write_sample` answers it.

Link faults, as the host sees them (all counted in :meth:`UdpBackend.link_stats`):

- a sample that never comes while a later one does is *lost*: the previous measurements
  stand in for it (the loop keeps its sample count), and the loop aborts when more than
  ``loss_tolerance`` of the last ``loss_window`` samples, or ``max_consecutive_lost`` in a
  row, are lost;
- a sample that comes again is a *duplicate*, one older than a sample already used (or
  given up) is *out of order*; both are dropped; a sample that arrives more than one period
  after its tick is *late* (used: the loop catches up);
- no sample for ``timeout_s`` is a timeout; the controller's port closing (ICMP port
  unreachable), a malformed datagram from it and its own ramp to neutral (watchdog, abort)
  are errors too. Each raises :class:`~rths.errors.BackendError` out of the exchange, which
  a clock turns into an in-loop abort (:mod:`rths.rtloop.clocks`), and
  :meth:`UdpBackend.abort` then tells the controller to ramp to neutral on its own.

While the link is idle (open, not exchanging) a thread sends heartbeats every
``heartbeat_s``; it is parked while the loop exchanges, so the loop's thread is alone.
"""

from __future__ import annotations

import gc
import os
import secrets
import socket
import threading
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from rths.errors import BackendError
from rths.lab.backend import Backend, BlockResult, Channel
from rths.lab.udp import fastio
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
    status_text,
)

if TYPE_CHECKING:
    from rths.io.config_lab import UdpLabConfig
    from rths.models.notional import NotionalSystem

__all__ = ["LinkSettings", "UdpBackend", "backend_factory", "check_table"]

_TAKEN_OVER = Status.RAMPING | Status.WATCHDOG | Status.ABORTED | Status.RIG_FAULT


@dataclass(frozen=True)
class LinkSettings:
    """The host's side of the link (defaults of :class:`rths.io.config_lab.UdpLabConfig`).

    ``timeout_s``: no sample this long while exchanging is an error; ``connect_timeout_s``:
    the handshake and the first sample of an exchange; ``heartbeat_s``: heartbeat period
    while idle; ``loss_tolerance``, ``loss_window``, ``max_consecutive_lost``: lost samples
    the loop survives (module notes). ``realtime``: while the backend drives the exchange
    itself (:meth:`UdpBackend.run_block`, :meth:`UdpBackend.step`: identification and
    tracking tests), its thread runs ``SCHED_FIFO`` on the last core where the system
    allows it (as ``rths run --paced --realtime`` does for the loop), and back as it was
    when the exchange is over; an ordinary thread on a busy machine is preempted for tens
    of ms and the controller holds commands (or its watchdog trips). ``compiled_io``: the
    ordinary sample is received by compiled code (:mod:`rths.lab.udp.fastio`, where the
    platform has it; compiled once per process when a session opens).
    """

    timeout_s: float = 0.05
    connect_timeout_s: float = 2.0
    heartbeat_s: float = 0.2
    loss_tolerance: float = 0.05
    loss_window: int = 1024
    max_consecutive_lost: int = 8
    realtime: bool = True
    compiled_io: bool = True

    @classmethod
    def from_config(cls, cfg) -> LinkSettings:
        """The settings of a :class:`~rths.io.config_lab.UdpLabConfig` (a field it does not
        have keeps its default here)."""
        fields = cls.__dataclass_fields__
        return cls(**{k: getattr(cfg, k) for k in fields if hasattr(cfg, k)})


class _Busy(Exception):
    """The controller is ramping its table to neutral and refuses a session until done."""


class _Gone(Exception):
    """The controller's port is closed (ICMP port unreachable on the connected socket)."""


class UdpBackend(Backend):
    """A lab controller at ``address`` (``(host, port)``) behind the rths UDP protocol.

    The channel table is asked for (``DESCRIBE``) on first use, so the metadata of the
    contract is there before :meth:`open`; ``open`` starts a session (``HELLO``).
    """

    name = "udp"

    def __init__(self, address: tuple[str, int], settings: LinkSettings | None = None):
        super().__init__()
        self.address = (str(address[0]), int(address[1]))
        self.where = f"udp://{self.address[0]}:{self.address[1]}"
        self.settings = settings or LinkSettings()
        self._table: ChannelTable | None = None
        self._sock: socket.socket | None = None
        self._send_lock = threading.Lock()
        self._session = 0
        self._seq = 0
        self._exchanging = False
        self._beat_thread: threading.Thread | None = None
        self._beat_stop = threading.Event()
        self._idle = threading.Event()
        self._gc_held = False
        self._rt_undo: tuple | None = None
        self._rt_refused: str | None = None
        # the receive buffer, shared with the compiled receive (rths.lab.udp.fastio)
        self._rx = fastio.rx_buffers(MAX_DATAGRAM)
        self._rbuf = self._rx[0]
        self._pending_n: int | None = None
        self._fast_values: np.ndarray | None = None
        self._fast_meta = np.zeros(4, np.int64)
        self._k = 0
        self._reset_counters()

    # -- the channel table --------------------------------------------------------------
    @property
    def table(self) -> ChannelTable:
        """The controller's channel table (asked for on first use)."""
        if self._table is None:
            self.describe()
        return self._table

    def describe(self) -> ChannelTable:
        """Ask the controller for its channel table (no session; nothing moves)."""
        self._ensure_socket()
        reply = self._request(json_datagram(Msg.DESCRIBE, {}), (Msg.WELCOME,), session=0)
        self._table = ChannelTable.from_dict(reply, self.where)
        return self._table

    @property
    def inputs(self) -> tuple[Channel, ...]:
        return self.table.inputs

    @property
    def outputs(self) -> tuple[Channel, ...]:
        return self.table.outputs

    @property
    def fs(self) -> float:
        return self.table.fs

    @property
    def io_delay(self) -> int:
        return self.table.io_delay

    @property
    def geometry(self):
        return self.table.geometry

    @property
    def interface_height(self) -> float:
        return self.table.interface_height

    @property
    def payload(self) -> bool:
        return self.table.payload

    @property
    def paces_exchange(self) -> bool:
        return True

    def tick_time_ns(self) -> int | None:
        """When the controller sampled the last sample; ``None`` from a lockstep controller
        (``clock.lockstep``: its ticks wait for the host, so there is no deadline to miss)."""
        if self._table is not None and self._table.clock.get("lockstep"):
            return None
        return self._tick_ns

    def truth(self) -> dict[str, np.ndarray]:
        return self._truth

    # -- socket and requests ------------------------------------------------------------
    def _ensure_socket(self) -> None:
        if self._sock is not None:
            return
        host, port = self.address
        try:
            infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
        except socket.gaierror as exc:
            raise BackendError(
                f"cannot resolve the controller's address ({exc})", where=self.where
            ) from None
        family, _, _, _, sockaddr = infos[0]
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            sock.connect(sockaddr)
        except OSError as exc:
            sock.close()
            raise BackendError(f"cannot reach the controller ({exc})", where=self.where) from None
        self._sock = sock

    def _send(self, data) -> None:
        try:
            self._sock.send(data)
        except ConnectionRefusedError:
            raise _Gone from None

    def _recv(self, deadline_ns: int):
        """The next datagram of this session before ``deadline_ns``: ``(header, nbytes)``
        or ``None`` at the deadline. Other sessions' datagrams are dropped (``stale``)."""
        sock, buf = self._sock, self._rbuf
        while True:
            if self._pending_n is not None:  # left in the buffer by the compiled receive
                n, self._pending_n = self._pending_n, None
            else:
                left = deadline_ns - time.perf_counter_ns()
                if left <= 0:
                    sock.settimeout(0.0)
                else:
                    sock.settimeout(left / 1e9)
                try:
                    n = sock.recv_into(buf)
                except (TimeoutError, BlockingIOError):
                    return None
                except ConnectionRefusedError:
                    raise _Gone from None
            h, why = parse_header(buf, n)
            if h is None:
                self.stats["malformed"] += 1
                continue
            if why is not None:  # a version we do not speak
                raise BackendError(
                    f"protocol version mismatch: the controller sent {why}, rths speaks 1",
                    where=self.where,
                )
            if h.type == Msg.REFUSE:
                reply = parse_json(buf, n, h, self.where)
                text = f"the controller refuses: {reply.get('error', reply)}"
                if str(reply.get("error", "")).startswith("busy: ramping"):
                    raise _Busy(text)
                raise BackendError(text, where=self.where)
            if h.session != self._session and h.type not in (Msg.WELCOME, Msg.STATUS_REPLY):
                self.stats["stale"] += 1
                continue
            return h, n

    def _request(self, datagram: bytes, answers: tuple, *, session: int) -> dict:
        """Send ``datagram`` until a JSON answer of a type in ``answers`` for ``session``
        comes (every 0.2 s, up to ``connect_timeout_s``; a controller still ramping to
        neutral gets its ramp time more)."""
        end = time.perf_counter_ns() + round(self.settings.connect_timeout_s * 1e9)
        ramp_s = self._table.ramp_s if self._table is not None else 0.0
        busy_end = end + round(ramp_s * 1e9)
        saved, self._session = self._session, session
        try:
            while True:
                try:
                    self._send(datagram)
                    while True:
                        got = self._recv(min(end, time.perf_counter_ns() + 200_000_000))
                        if got is None:
                            break
                        h, n = got
                        if h.type in answers and h.session == session:
                            return parse_json(self._rbuf, n, h, self.where)
                except _Busy as busy:
                    if time.perf_counter_ns() >= busy_end:
                        raise BackendError(str(busy), where=self.where) from None
                    time.sleep(0.1)
                    continue
                except _Gone:
                    raise BackendError(
                        "no lab controller answers there (connection refused: nothing "
                        "listens on that port)",
                        where=self.where,
                    ) from None
                if time.perf_counter_ns() >= end:
                    raise BackendError(
                        f"no answer from a lab controller within "
                        f"{self.settings.connect_timeout_s:g} s",
                        where=self.where,
                        hint="is rths lab-server (or the rig's controller) running there?",
                    )
        finally:
            if session == 0:
                self._session = saved

    # -- life cycle -----------------------------------------------------------------------
    def open(self) -> UdpBackend:
        """Open a session: ``HELLO`` (the table must be the one described), the clock
        offset, the idle heartbeat."""
        if self._open:
            self.close()
        self._ensure_socket()
        described = self.table
        self._fast_values = None
        if self.settings.compiled_io and fastio.available():
            # load (or compile) the kernel before the session, not when a sample is due
            self._fast_values = np.zeros(described.sample_values)
            self._fast_receive(-1, 0)
        session = secrets.randbits(32) or 1
        hello = json_datagram(
            Msg.HELLO,
            {"client": _client_name(), "heartbeat_s": self.settings.heartbeat_s},
            session=session,
        )
        self._seq = 0
        reply = self._request(hello, (Msg.WELCOME,), session=session)
        table = ChannelTable.from_dict(reply, self.where)
        if table.to_dict() != described.to_dict():
            raise BackendError(
                "the controller's channel table changed since it was described",
                where=self.where,
                hint="check what the controller serves",
            )
        self._table, self._session, self._seq = table, session, 1
        self._reset_counters()
        n_in = len(table.inputs)
        self._cmd_buffer = bytearray(HEADER_SIZE + 8 * n_in)
        self._cmd_values = np.frombuffer(self._cmd_buffer, "<f8", n_in, HEADER_SIZE)
        self._measure_clock()
        self._exchanging = False
        self._idle.set()
        self._beat_stop.clear()
        self._beat_thread = threading.Thread(
            target=self._beat, name="rths-udp-heartbeat", daemon=True
        )
        self._beat_thread.start()
        super().open()
        return self

    def _reset_counters(self) -> None:
        self.stats = {
            k: 0
            for k in (
                "samples",
                "lost",
                "duplicate",
                "out_of_order",
                "late",
                "stale",
                "malformed",
                "commands_sent",
                "timeouts",
            )
        }
        self.stats["max_consecutive_lost"] = 0
        self._ctrl_counters = dict.fromkeys(CONTROLLER_COUNTERS, 0.0)
        self._first_missed: int | None = None
        self._ahead: dict[int, tuple] = {}
        self._given_up: set[int] = set()
        self._lost_ring = np.zeros(self.settings.loss_window, bool)
        self._lost_in_window = 0
        self._ring_pos = 0
        self._consecutive = 0
        self._last_read_ns = 0
        self._pause_max_ns = 0
        self._tick_ns: int | None = None
        self._last_ctrl_ns = 0
        self._last_values: np.ndarray | None = None
        self._truth: dict[str, np.ndarray] = {}
        self._k_read = -1
        self._status = 0
        self.clock_offset_ns = 0
        self.shared_clock = False
        self.rtt_us: float | None = None

    def _measure_clock(self) -> None:
        """Round trip and clock offset from a few pings; a controller on this machine's
        monotonic clock (same boot id) needs no offset."""
        clock = self._table.clock
        self.shared_clock = (
            clock.get("name") == "monotonic" and clock.get("boot_id") == boot_id() != ""
        )
        best = None
        buf = bytearray(HEADER_SIZE)
        for _i in range(8):
            t0 = time.perf_counter_ns()
            pack_header(buf, Msg.PING, seq=self._next_seq(), host_ns=t0, session=self._session)
            try:
                self._send(buf)
                while True:
                    got = self._recv(t0 + 100_000_000)
                    if got is None:
                        break
                    h, _ = got
                    if h.type == Msg.PONG and h.host_ns == t0:
                        t2 = time.perf_counter_ns()
                        if best is None or t2 - t0 < best[0]:
                            best = (t2 - t0, h.ctrl_ns - (t0 + t2) // 2)
                        break
            except _Gone:
                raise BackendError(
                    "the controller went away during the handshake", where=self.where
                ) from None
        if best is not None:
            self.rtt_us = best[0] / 1e3
            self.clock_offset_ns = 0 if self.shared_clock else int(best[1])

    def _next_seq(self) -> int:
        s = self._seq
        self._seq = (s + 1) & 0xFFFFFFFF
        return s

    def _header_only(self, msg: int, **fields) -> bytes:
        buf = bytearray(HEADER_SIZE)
        with self._send_lock:
            pack_header(buf, msg, seq=self._next_seq(), session=self._session, **fields)
        return bytes(buf)

    def _beat(self) -> None:
        while True:
            self._idle.wait()
            if self._beat_stop.wait(self.settings.heartbeat_s):
                return
            if self._idle.is_set() and self._sock is not None:
                try:
                    with self._send_lock:
                        buf = bytearray(HEADER_SIZE)
                        pack_header(
                            buf,
                            Msg.HEARTBEAT,
                            seq=self._next_seq(),
                            session=self._session,
                            host_ns=time.perf_counter_ns(),
                        )
                        self._sock.send(buf)
                except OSError:
                    pass  # the next exchange finds out

    def _quiet_send(self, data, times: int = 1) -> None:
        for _ in range(times):
            try:
                self._sock.send(data)
            except OSError:
                return

    def abort(self, reason: str = "") -> None:
        """Tell the controller to ramp to neutral on its own (``ABORT``, sent three times:
        datagrams get lost); never raises."""
        super().abort(reason)
        self._exchanging = False
        if self._sock is not None and self._session:
            try:
                with self._send_lock:
                    msg = json_datagram(
                        Msg.ABORT,
                        {"reason": str(reason)[:500]},
                        session=self._session,
                        seq=self._next_seq(),
                    )
            except Exception:
                return
            self._quiet_send(msg, 3)
        self._exchange_over()

    def close(self) -> None:
        """End the exchange, say ``BYE`` (the controller ramps to neutral if it is not
        there), stop the heartbeat, close the socket. Safe twice and after a fault."""
        if self._sock is None:
            super().close()
            return
        if self._open and self._exchanging and self._aborted is None:
            try:
                self.end_exchange()
            except BackendError:
                pass
        if self._session:
            self._quiet_send(self._header_only(Msg.BYE), 2)
        self._beat_stop.set()
        self._exchange_over()
        if self._beat_thread is not None:
            self._beat_thread.join(timeout=2.0)
            self._beat_thread = None
        self._exchanging = False
        self._session = 0
        self._sock.close()
        self._sock = None
        super().close()

    # -- the exchange ---------------------------------------------------------------------
    def _exchange_begins(self) -> None:
        """Park the heartbeat and hold the garbage collector off until the exchange is
        over: a full collection of a loaded interpreter takes 50–100 ms, longer than a
        controller's watchdog (the objects alive now are frozen, so nothing is lost)."""
        self._idle.clear()
        if not self._gc_held and gc.isenabled():
            gc.freeze()
            gc.disable()
            self._gc_held = True

    def _exchange_over(self) -> None:
        """Wake the heartbeat; the garbage collector runs again (if it ran before); the
        thread's scheduling is back as it was (:meth:`_own_loop_realtime`)."""
        self._idle.set()
        if self._gc_held:
            self._gc_held = False
            gc.unfreeze()
            gc.enable()
        if self._rt_undo is not None:
            affinity, policy, param = self._rt_undo
            self._rt_undo = None
            try:
                os.sched_setscheduler(0, policy, param)
                os.sched_setaffinity(0, affinity)
            except (OSError, AttributeError):
                pass

    def _own_loop_realtime(self) -> None:
        """The backend drives the exchange itself: its thread to ``SCHED_FIFO`` on the last
        core for the exchange (``settings.realtime``; a thread already ``SCHED_FIFO``, a
        clock's, is left alone). A refusal is noted once in :meth:`link_stats`."""
        if not self.settings.realtime or self._rt_undo is not None:
            return
        try:
            policy = os.sched_getscheduler(0)
            if policy == os.SCHED_FIFO:
                return
            param = os.sched_getparam(0)
            affinity = os.sched_getaffinity(0)
            prio = min(80, os.sched_get_priority_max(os.SCHED_FIFO))
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        except (OSError, AttributeError) as exc:
            self._rt_refused = f"SCHED_FIFO refused ({exc})"
            return
        self._rt_undo = (affinity, policy, param)
        try:
            os.sched_setaffinity(0, {max(affinity)})
        except OSError:
            pass

    def _start(self) -> None:
        """``START`` at sample ``self._k`` (repeated every 50 ms) until its ``SAMPLE``."""
        self._exchange_begins()
        k = self._k
        self._ahead.clear()
        start = self._header_only(Msg.START, sample=k)
        end = time.perf_counter_ns() + round(self.settings.connect_timeout_s * 1e9)
        try:
            while True:
                self._send(start)
                retry = min(end, time.perf_counter_ns() + 50_000_000)
                while True:
                    got = self._recv(retry)
                    if got is None:
                        break
                    h, n = got
                    if h.type == Msg.SAMPLE and h.sample == k:
                        self._ahead[k] = self._entry(h, n)
                        self._exchanging = True
                        self._last_read_ns = time.perf_counter_ns()
                        return
                if time.perf_counter_ns() >= end:
                    self._exchange_over()
                    raise BackendError(
                        f"the controller did not start the exchange within "
                        f"{self.settings.connect_timeout_s:g} s",
                        where=self.where,
                    )
        except _Gone:
            self._exchange_over()
            raise self._gone() from None

    def _gone(self) -> BackendError:
        return BackendError(
            "the controller is gone (connection refused: its port closed)", where=self.where
        )

    def _entry(self, h, n: int) -> tuple:
        expected = HEADER_SIZE + 8 * self._table.sample_values
        if h.count != self._table.sample_values or n != expected:
            raise BackendError(
                f"protocol error: a SAMPLE of {n} bytes with {h.count} values, expected "
                f"{expected} bytes with {self._table.sample_values}",
                where=self.where,
            )
        values = np.frombuffer(self._rbuf, "<f8", h.count, HEADER_SIZE).copy()
        return values, h.status, h.ctrl_ns, time.perf_counter_ns()

    def _classify_old(self, s: int) -> None:
        if s in self._given_up:
            self._given_up.discard(s)
            self.stats["out_of_order"] += 1
        else:
            self.stats["duplicate"] += 1

    def _collect(self, k: int, deadline_ns: int):
        """Receive until sample ``k`` is in (its entry) or ``deadline_ns`` (None). Once a
        later sample is in, ``k`` gets a quarter period more: it is lost or overtaken."""
        quarter = round(0.25e9 / self._table.fs)
        while True:
            if k in self._ahead:
                return self._ahead.pop(k)
            got = self._recv(deadline_ns)
            if got is None:
                return None
            h, n = got
            if h.type != Msg.SAMPLE:
                if h.type == Msg.HEARTBEAT:
                    self._status = h.status
                continue
            s = h.sample
            if s < k:
                self._classify_old(s)
            elif s in self._ahead:
                self.stats["duplicate"] += 1
            else:
                self._ahead[s] = self._entry(h, n)
                if s == k and len(self._ahead) > 1:
                    self.stats["out_of_order"] += 1  # k came after a later sample
                elif s != k:
                    deadline_ns = min(deadline_ns, time.perf_counter_ns() + quarter)

    def read_sample(self) -> np.ndarray:
        """Wait for the controller's next sample (module notes for lost, late and
        duplicate samples); returns the outputs ``(n_out,)``."""
        self._require_open()
        now = time.perf_counter_ns()
        if self._exchanging and now - self._last_read_ns > self._pause_max_ns:
            self._pause_max_ns = now - self._last_read_ns
        try:
            if not self._exchanging:
                self._start()
            k = self._k
            if self._ahead:  # k, or a later one (then k gets a quarter period)
                wait = 0.25 / self._table.fs
            else:
                wait = self.settings.timeout_s
            deadline = time.perf_counter_ns() + round(wait * 1e9)
            if not self._ahead and self._fast_values is not None:
                entry = self._fast_receive(k, deadline)
                if entry is not None:
                    return self._use(k, entry)
            entry = self._collect(k, deadline)
            if entry is None and not self._ahead:
                self.stats["timeouts"] += 1
                raise BackendError(
                    f"no sample from the controller for {self.settings.timeout_s * 1e3:g} ms "
                    f"(waiting for sample {k}; timeout)",
                    where=self.where,
                )
        except _Gone:
            raise self._gone() from None
        return self._use(k, entry)

    def _fast_receive(self, k: int, deadline_ns: int):
        """The ordinary case compiled (:func:`rths.lab.udp.fastio.host_receive_sample`):
        the entry of sample ``k``, or None with anything else left for :meth:`_collect`."""
        meta, values = self._fast_meta, self._fast_values
        code = fastio.host_receive_sample(
            self._sock.fileno(), self._rx, k, self._session, values.shape[0], deadline_ns,
            values, meta,
        )  # fmt: skip
        if code == fastio.RX_OK:
            return values.copy(), int(meta[0]), int(meta[1]), int(meta[2])
        if code == fastio.RX_GONE:
            raise _Gone
        if code == fastio.RX_DATAGRAM and meta[0] > 0:
            self._pending_n = int(meta[0])
        return None

    def _use(self, k: int, entry) -> np.ndarray:
        t = self._table
        n_out = len(t.outputs)
        dt_ns = 1e9 / t.fs
        if entry is None:
            self._given_up.add(k)
            if len(self._given_up) > 4096:
                self._given_up = {s for s in self._given_up if s > k - 4096}
            self.stats["lost"] += 1
            self._consecutive += 1
            self.stats["max_consecutive_lost"] = max(
                self.stats["max_consecutive_lost"], self._consecutive
            )
            lost = True
            values = self._last_values
            if values is None:
                values = np.zeros(t.sample_values)
            self._tick_ns = (self._tick_ns or time.perf_counter_ns()) + round(dt_ns)
        else:
            values, status, ctrl_ns, t_recv = entry
            lost = False
            self._consecutive = 0
            self.stats["samples"] += 1
            self._status = status
            self._last_ctrl_ns = ctrl_ns
            self._tick_ns = ctrl_ns - self.clock_offset_ns
            if t_recv - self._tick_ns > dt_ns:
                self.stats["late"] += 1
            self._last_values = values
            c = values[n_out + t.n_truth :]
            missed_before = self._ctrl_counters["commands_missed"]
            for i, name in enumerate(t.counters):
                self._ctrl_counters[name] = float(c[i])
            if self._first_missed is None and c[1] > missed_before:  # 1: commands_missed
                self._first_missed = k
            if status & _TAKEN_OVER:
                pause = (
                    f"; the host's longest pause between samples: {self._pause_max_ns / 1e6:.1f} ms"
                    if status & Status.WATCHDOG
                    else ""
                )
                raise BackendError(
                    f"the controller took over and ramps to neutral on its own "
                    f"(status {status_text(status)}{pause})",
                    where=self.where,
                )
        ring = self._lost_ring
        pos = self._ring_pos
        self._lost_in_window += int(lost) - int(ring[pos])
        ring[pos] = lost
        self._ring_pos = (pos + 1) % ring.shape[0]
        self._last_read_ns = time.perf_counter_ns()
        self._k_read = k
        self._k = k + 1
        s = self.settings
        if self._consecutive >= s.max_consecutive_lost:
            raise BackendError(
                f"{self._consecutive} samples lost in a row (at sample {k})", where=self.where
            )
        if self._lost_in_window > s.loss_tolerance * ring.shape[0]:
            raise BackendError(
                f"{self._lost_in_window} of the last {ring.shape[0]} samples lost "
                f"({100 * self._lost_in_window / ring.shape[0]:.2f} % > the tolerance "
                f"{100 * s.loss_tolerance:g} %)",
                where=self.where,
            )
        if t.truth:
            i = n_out
            for name, m in t.truth:
                self._truth[name] = values[i : i + m]
                i += m
        return values[:n_out].copy()

    def write_sample(self, inputs: np.ndarray) -> None:
        """Send the command computed from the sample last read (``COMMAND``)."""
        self._require_open()
        if not self._exchanging or self._k_read < 0:
            raise BackendError("write_sample needs a read_sample first", where=self.where)
        a = np.asarray(inputs, dtype=float)
        n_in = len(self._table.inputs)
        if a.shape != (n_in,) or not np.isfinite(a).all():
            self.validate_inputs(a)  # the precise message
        buf = self._cmd_buffer
        with self._send_lock:
            HEADER.pack_into(
                buf,
                0,
                MAGIC,
                VERSION,
                Msg.COMMAND,
                self._next_seq(),
                0,
                self._k_read,
                time.perf_counter_ns(),
                self._last_ctrl_ns,
                n_in,
                self._session,
            )
        self._cmd_values[:] = a
        try:
            self._send(buf)
        except _Gone:
            raise self._gone() from None
        self.stats["commands_sent"] += 1

    def end_exchange(self) -> None:
        """``STOP``: the controller holds the last command; waits for its acknowledgement
        (a ``HEARTBEAT`` without the exchanging bit, up to three tries)."""
        if not self._exchanging:
            return
        self._exchanging = False
        stop = self._header_only(Msg.STOP, sample=self._k)
        try:
            for _ in range(3):
                self._send(stop)
                end = time.perf_counter_ns() + 50_000_000
                while True:
                    got = self._recv(end)
                    if got is None:
                        break
                    h, _ = got
                    if h.type == Msg.HEARTBEAT and not h.status & Status.EXCHANGING:
                        self._status = h.status
                        return
        except _Gone:
            raise self._gone() from None
        finally:
            self._ahead.clear()
            self._exchange_over()

    def step(self, inputs: np.ndarray) -> np.ndarray:
        """One exchange: the outputs of the next sample, then ``inputs`` as its command
        (the first of an exchange takes real-time scheduling, ``LinkSettings.realtime``)."""
        if not self._exchanging:
            self._own_loop_realtime()
        y = self.read_sample()
        self.write_sample(inputs)
        return y

    def run_block(self, inputs: np.ndarray) -> BlockResult:
        """``len(inputs)`` exchanges, row ``k`` answering sample ``k``, then ``STOP``; a
        failure on the way aborts (the controller ramps to neutral) and is raised."""
        a = self.validate_inputs(inputs)
        if a.ndim == 1:
            a = a[None, :]
        # written through now: a first touch of a page inside the exchange is a page fault,
        # on a virtual machine a trip to the hypervisor
        out = np.full((a.shape[0], len(self.outputs)), np.nan)
        flags = np.full(a.shape[0], 0, np.int64)
        self._own_loop_realtime()
        try:
            for k in range(a.shape[0]):
                out[k] = self.read_sample()
                flags[k] = self._status
                self.write_sample(a[k])
            self.end_exchange()
        except BackendError as exc:
            self.abort(exc.one_line())
            raise
        return BlockResult(out, flags, {"link": self.link_stats()}, {})

    def link_stats(self) -> dict:
        """Host counters (samples, lost, duplicate, out_of_order, late, stale, malformed,
        commands_sent, timeouts, max_consecutive_lost), the controller's
        (:data:`~rths.lab.udp.protocol.CONTROLLER_COUNTERS`, and any other the controller's
        table lists; a counter it does not send stays 0), the first sample whose command
        the controller missed, the round trip and the clock offset."""
        return {
            "address": self.where,
            "controller": self._table.controller if self._table else "",
            **self.stats,
            "controller_counters": {
                k: int(v) if k != "lateness_max_us" else v for k, v in self._ctrl_counters.items()
            },
            "first_missed_command_sample": self._first_missed,
            "rtt_us": self.rtt_us,
            "clock_offset_ns": self.clock_offset_ns,
            "shared_clock": self.shared_clock,
            "host_pause_max_ms": self._pause_max_ns / 1e6,
            **({"realtime_refused": self._rt_refused} if self._rt_refused else {}),
        }


def _client_name() -> str:
    from rths import __version__

    return f"rths {__version__}"


def check_table(
    table: ChannelTable,
    config: UdpLabConfig,
    system: NotionalSystem | None = None,
    payload: bool | None = None,
    where: str = "udp",
) -> None:
    """Refuse a controller whose channel table does not match the test: its rate against
    ``config.fs``, its actuators against ``config.table``, its payload against ``payload``
    (else ``config.payload``), its force channels against the system's interface."""
    if abs(table.fs - config.fs) > 1e-9 * config.fs:
        raise BackendError(
            f"the controller runs at {table.fs:g} Hz, the test at {config.fs:g} Hz",
            where=where,
            hint="the loop runs at [test] loop_rate_hz: serve the same rate",
        )
    expected = config.actuator_names
    if tuple(table.geometry.names) != tuple(expected):
        raise BackendError(
            f"the controller's actuators {list(table.geometry.names)} are not the "
            f"{config.table} table's {list(expected)}",
            where=where,
            hint="check [lab] table against what the controller drives",
        )
    want = config.payload if payload is None else bool(payload)
    if table.payload != want:
        raise BackendError(
            f"the controller {'has' if table.payload else 'has no'} payload (force channels), "
            f"the test expects {'one' if want else 'none'}",
            where=where,
        )
    if want and system is not None:
        forces = [c.name for c in table.outputs if c.kind == "force"]
        if forces != list(system.interface_names):
            raise BackendError(
                f"the controller's force channels {forces} are not the test's interface "
                f"{list(system.interface_names)}",
                where=where,
            )


def backend_factory(config=None, system=None, payload: bool | None = None, **_unused) -> UdpBackend:
    """The registry's factory: the controller of a ``[lab] backend = "udp"`` section
    (:class:`~rths.io.config_lab.UdpLabConfig`, or its mapping), described and checked
    against the test (:func:`check_table`) before anything moves."""
    from rths.io.config_lab import UdpLabConfig, lab_config_from_dict

    cfg = (
        config
        if isinstance(config, UdpLabConfig)
        else lab_config_from_dict(
            {"backend": "udp", **(config or {})}
            if not hasattr(config, "model_dump")
            else {**config.model_dump(), "backend": "udp"}
        )
    )
    backend = UdpBackend(cfg.host_port, LinkSettings.from_config(cfg))
    try:
        check_table(backend.describe(), cfg, system, payload, backend.where)
    except BackendError:
        backend.close()
        raise
    return backend
