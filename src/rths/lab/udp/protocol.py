"""The rths lab protocol over UDP, version 1: datagram layout, message types, handshake.

The specification is ``docs/protocol.md``; this module is its Python side, shared by the
host backend (:mod:`rths.lab.udp.host`) and the lab server (:mod:`rths.lab.udp.server`);
``lab-kit/`` is its C side.

Every datagram starts with a 48-byte little-endian header (:data:`HEADER`):

====== ====== =========== ==================================================================
offset type   field       meaning
====== ====== =========== ==================================================================
0      u32    magic       :data:`MAGIC` (the bytes ``RTHS``)
4      u16    version     :data:`VERSION`
6      u16    type        :class:`Msg`
8      u32    seq         the sender's datagram counter in this session (from 0)
12     u32    status      status/abort word (:class:`Status`, controller → host)
16     i64    sample      sample index (``SAMPLE``: the tick; ``COMMAND``: the sample it
                          answers; ``START``: the first sample)
24     i64    host_ns     host timestamp (``COMMAND``, ``PING``: sent; echoed back)
32     i64    ctrl_ns     controller timestamp (``SAMPLE``: when it sampled; ``PONG``: when
                          the ping arrived; echoed back in ``COMMAND``)
40     u32    count       float64 values that follow, or bytes of UTF-8 JSON
44     u32    session     the session id the host chose in ``HELLO`` (0 outside a session)
====== ====== =========== ==================================================================

Values follow as little-endian float64. ``SAMPLE`` carries the outputs, then the truth
values (:attr:`ChannelTable.truth`), then the controller's counters
(:attr:`ChannelTable.counters`, by default :data:`CONTROLLER_COUNTERS`); ``COMMAND``
carries one value per input channel. Both sizes are fixed by the handshake's channel table.
"""

from __future__ import annotations

import enum
import json
import math
import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rths.errors import BackendError
from rths.lab.backend import Backend, Channel
from rths.transfer.kinematics import TableGeometry

__all__ = [
    "BASE_COUNTERS",
    "CONTROLLER_COUNTERS",
    "HEADER",
    "HEADER_SIZE",
    "MAGIC",
    "MAX_DATAGRAM",
    "VERSION",
    "ChannelTable",
    "Header",
    "Msg",
    "Status",
    "boot_id",
    "json_datagram",
    "pack_header",
    "parse_header",
    "parse_json",
    "status_text",
]

MAGIC = int.from_bytes(b"RTHS", "little")
VERSION = 1
HEADER = struct.Struct("<IHHIIqqqII")
HEADER_SIZE = HEADER.size  # 48
#: Largest datagram either side sends or accepts (a JSON handshake must fit).
MAX_DATAGRAM = 65000


class Msg(enum.IntEnum):
    """Message types (direction: h = host, c = controller)."""

    HELLO = 1  #: h→c, JSON: open a session (the header's ``session`` is the new id)
    WELCOME = 2  #: c→h, JSON: the channel table (answers ``HELLO`` and ``DESCRIBE``)
    REFUSE = 3  #: c→h, JSON ``{"error": ...}``: version mismatch, busy, bad request
    PING = 4  #: h→c: clock offset and round trip
    PONG = 5  #: c→h: echo of ``host_ns``, ``ctrl_ns`` = arrival time
    START = 6  #: h→c: start the exchange at sample ``sample``
    SAMPLE = 7  #: c→h, values: the measurements of tick ``sample``
    COMMAND = 8  #: h→c, values: the inputs computed from sample ``sample``
    HEARTBEAT = 9  #: h→c while idle: the host is alive; c→h: acknowledges ``STOP``
    STOP = 10  #: h→c: the exchange is over; hold the last command
    ABORT = 11  #: h→c, JSON ``{"reason": ...}``: the host gave up; ramp to neutral now
    BYE = 12  #: h→c: the session ends (ramp to neutral if not there)
    STATUS = 13  #: any→c: ask for the controller's state
    STATUS_REPLY = 14  #: c→any, JSON: state, counters, recent events
    DESCRIBE = 15  #: any→c: ask for the channel table without opening a session


class Status(enum.IntFlag):
    """Bits of the controller's status word."""

    EXCHANGING = 1  #: its clock runs an exchange
    RAMPING = 2  #: it is ramping the table to neutral on its own
    NEUTRAL = 4  #: every input is at zero
    WATCHDOG = 8  #: the last ramp was the watchdog's (the host went silent)
    ABORTED = 16  #: the last ramp was the host's ``ABORT``
    COMMAND_MISSED = 32  #: this tick ran without the host's command (predicted or held)
    RIG_FAULT = 64  #: the rig's state went non-finite or an interlock tripped
    CLAMPED = 128  #: a command was clamped at its stroke
    COMMAND_PREDICTED = 256  #: this tick ran on a command the controller extrapolated


#: The counters a controller of this protocol's first release sends (a table without a
#: ``counters`` entry sends exactly these).
BASE_COUNTERS = (
    "commands",  # COMMAND datagrams received
    "commands_missed",  # ticks that ran without their command (predicted or held)
    "commands_late",  # commands that arrived after the tick that needed them
    "commands_duplicate",  # the same command again
    "commands_out_of_order",  # a command older than one already received
    "ticks_late",  # its own clock: ticks that started more than one period late
    "watchdog_trips",  # ramps to neutral because the host went silent
    "lateness_max_us",  # its own clock: the latest tick start so far (µs)
)
#: The controller's counters at the end of every ``SAMPLE`` (in this order; the channel
#: table's ``counters`` lists what a controller sends).
CONTROLLER_COUNTERS = (
    *BASE_COUNTERS,
    "commands_predicted",  # of the missed ticks, those that ran on a predicted command
)


class Header(tuple):
    """A parsed header: ``(type, seq, status, sample, host_ns, ctrl_ns, count, session)``."""

    __slots__ = ()

    type = property(lambda self: self[0])
    seq = property(lambda self: self[1])
    status = property(lambda self: self[2])
    sample = property(lambda self: self[3])
    host_ns = property(lambda self: self[4])
    ctrl_ns = property(lambda self: self[5])
    count = property(lambda self: self[6])
    session = property(lambda self: self[7])


def pack_header(
    buf: np.ndarray,
    msg: int,
    *,
    seq: int = 0,
    status: int = 0,
    sample: int = 0,
    host_ns: int = 0,
    ctrl_ns: int = 0,
    count: int = 0,
    session: int = 0,
    version: int = VERSION,
) -> None:
    """Write a header at the start of ``buf`` (a writable buffer of ≥ 48 bytes)."""
    HEADER.pack_into(
        buf,
        0,
        MAGIC,
        version,
        int(msg),
        seq & 0xFFFFFFFF,
        int(status),
        int(sample),
        int(host_ns),
        int(ctrl_ns),
        int(count),
        session & 0xFFFFFFFF,
    )


def parse_header(buf: np.ndarray, nbytes: int) -> tuple[Header | None, str | None]:
    """``(header, None)`` of a datagram of ``nbytes``, or ``(None, why)`` when it is not
    one of ours (short, wrong magic); a wrong version gives the header and ``"version N"``
    so that the caller can answer it."""
    if nbytes < HEADER_SIZE:
        return None, f"{nbytes}-byte datagram, shorter than the {HEADER_SIZE}-byte header"
    magic, version, msg, seq, status, sample, host_ns, ctrl_ns, count, session = HEADER.unpack_from(
        buf, 0
    )
    if magic != MAGIC:
        return None, f"bad magic 0x{magic:08x}"
    h = Header((msg, seq, status, sample, host_ns, ctrl_ns, count, session))
    if version != VERSION:
        return h, f"version {version}"
    return h, None


def json_datagram(msg: int, payload: dict, *, session: int = 0, seq: int = 0, **header) -> bytes:
    """A header followed by ``payload`` as UTF-8 JSON (``count`` = its bytes)."""
    body = json.dumps(payload, separators=(",", ":"), allow_nan=False).encode("utf-8")
    if HEADER_SIZE + len(body) > MAX_DATAGRAM:
        raise BackendError(f"a {len(body)}-byte JSON message does not fit one datagram")
    buf = bytearray(HEADER_SIZE + len(body))
    pack_header(buf, msg, session=session, seq=seq, count=len(body), **header)
    buf[HEADER_SIZE:] = body
    return bytes(buf)


def parse_json(buf: np.ndarray, nbytes: int, header: Header, where: str) -> dict:
    """The JSON body of a datagram; malformed → :class:`BackendError` at ``where``."""
    if HEADER_SIZE + header.count != nbytes:
        raise BackendError(
            f"protocol error: {Msg(header.type).name} says {header.count} bytes of JSON, "
            f"the datagram has {nbytes - HEADER_SIZE}",
            where=where,
        )
    try:
        out = json.loads(bytes(buf[HEADER_SIZE:nbytes]).decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise BackendError(f"protocol error: malformed JSON ({exc})", where=where) from None
    if not isinstance(out, dict):
        raise BackendError("protocol error: the JSON body is not an object", where=where)
    return out


def status_text(status: int) -> str:
    """The set bits of a status word by name (``"EXCHANGING|CLAMPED"``), ``"0"`` if none."""
    names = [s.name for s in Status if status & s]
    return "|".join(names) if names else "0"


def boot_id() -> str:
    """This machine's boot id (Linux; ``""`` elsewhere): a controller with the same id
    shares the host's monotonic clock, so their timestamps need no offset."""
    try:
        with open("/proc/sys/kernel/random/boot_id", encoding="ascii") as f:
            return f.read().strip()
    except OSError:
        return ""


def _floats(value, n: int | None, what: str, where: str) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise BackendError(f"malformed {what}", where=where) from None
    if (n is not None and a.shape != (n,)) or not np.all(np.isfinite(a)):
        raise BackendError(f"malformed {what}: {value!r}", where=where)
    return a


@dataclass(frozen=True, eq=False)
class ChannelTable:
    """What a controller tells the host in ``WELCOME``: everything the
    :class:`~rths.lab.backend.Backend` contract asks of a rig.

    Attributes
    ----------
    fs : sample rate (Hz); io_delay : samples (the contract's)
    inputs, outputs : the channel tables (commands first, then drives; LVDTs, forces)
    geometry : the table layout; interface_height : m; payload : bool
    truth : ``(name, length)`` of the noiseless values after the outputs in ``SAMPLE``
    watchdog_s : the controller ramps to neutral after this long without a command
    ramp_s : duration of its own ramp to neutral
    session_timeout_s : an idle session with no datagram this long is dropped
    controller : a description of the controller (name, version, what it drives)
    clock : ``{"name": "monotonic", "boot_id": ...}`` of its timestamps
    counters : the names of the counters at the end of each ``SAMPLE``, in order (a table
        without them: :data:`BASE_COUNTERS`); they must begin with :data:`BASE_COUNTERS`
    ride_through : what a tick without its command applies, e.g. ``{"predict_ticks": 10,
        "order": 2, "window": 16}`` (``{}``: not said; informative, the host checks nothing)
    """

    fs: float
    io_delay: int
    inputs: tuple[Channel, ...]
    outputs: tuple[Channel, ...]
    geometry: TableGeometry
    interface_height: float
    payload: bool
    truth: tuple[tuple[str, int], ...] = ()
    watchdog_s: float = 0.1
    ramp_s: float = 1.0
    session_timeout_s: float = 2.0
    controller: str = ""
    clock: dict = field(default_factory=dict)
    counters: tuple[str, ...] = CONTROLLER_COUNTERS
    ride_through: dict = field(default_factory=dict)

    @property
    def n_truth(self) -> int:
        return sum(n for _, n in self.truth)

    @property
    def sample_values(self) -> int:
        """Values in a ``SAMPLE``: outputs, truth, controller counters."""
        return len(self.outputs) + self.n_truth + len(self.counters)

    @classmethod
    def of_backend(cls, backend: Backend, *, truth=(), **settings) -> ChannelTable:
        """The table of a (described, not necessarily open) backend a server serves."""
        return cls(
            fs=float(backend.fs),
            io_delay=int(backend.io_delay),
            inputs=tuple(backend.inputs),
            outputs=tuple(backend.outputs),
            geometry=backend.geometry,
            interface_height=float(backend.interface_height),
            payload=bool(backend.payload),
            truth=tuple((str(n), int(k)) for n, k in truth),
            **settings,
        )

    def to_dict(self) -> dict[str, Any]:
        g = self.geometry
        return {
            "protocol": VERSION,
            "controller": self.controller,
            "fs": self.fs,
            "io_delay": self.io_delay,
            "inputs": [c.to_dict() for c in self.inputs],
            "outputs": [c.to_dict() for c in self.outputs],
            "truth": [[n, k] for n, k in self.truth],
            "geometry": {
                "names": list(g.names),
                "pins": g.pins.tolist(),
                "bases": g.bases.tolist(),
                "stroke": g.stroke.tolist(),
                "dofs": list(g.dofs),
            },
            "interface_height": self.interface_height,
            "payload": self.payload,
            "watchdog_s": self.watchdog_s,
            "ramp_s": self.ramp_s,
            "session_timeout_s": self.session_timeout_s,
            "clock": dict(self.clock),
            "counters": list(self.counters),
            "ride_through": dict(self.ride_through),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str) -> ChannelTable:
        """Parse and check a ``WELCOME`` body; anything malformed or inconsistent is one
        :class:`BackendError` at ``where`` (the controller's address)."""
        from rths.errors import ModelError

        if d.get("protocol") != VERSION:
            raise BackendError(
                f"protocol version mismatch: the controller speaks {d.get('protocol')!r}, "
                f"rths speaks {VERSION}",
                where=where,
            )
        try:
            inputs = tuple(Channel.from_dict(c, where) for c in d["inputs"])
            outputs = tuple(Channel.from_dict(c, where) for c in d["outputs"])
            fs, io_delay = float(d["fs"]), d["io_delay"]
            g = d["geometry"]
            names = tuple(str(n) for n in g["names"])
            truth = tuple((str(n), int(k)) for n, k in d.get("truth", []))
            height = float(d["interface_height"])
            settings = {k: float(d[k]) for k in ("watchdog_s", "ramp_s", "session_timeout_s")}
            counters = tuple(str(c) for c in d.get("counters", BASE_COUNTERS))
        except (KeyError, TypeError, ValueError) as exc:
            raise BackendError(
                f"malformed channel table ({type(exc).__name__}: {exc})", where=where
            ) from None
        if not (math.isfinite(fs) and fs > 0) or not isinstance(io_delay, int) or io_delay < 0:
            raise BackendError(f"bad rate {fs!r} or I/O delay {io_delay!r}", where=where)
        if not math.isfinite(height) or any(
            not (math.isfinite(v) and v > 0) for v in settings.values()
        ):
            raise BackendError("bad interface height or timing settings", where=where)
        if any(k <= 0 for _, k in truth):
            raise BackendError(f"bad truth layout {truth}", where=where)
        if counters[: len(BASE_COUNTERS)] != BASE_COUNTERS or len(set(counters)) != len(counters):
            raise BackendError(
                f"the counters {list(counters)} must begin with {list(BASE_COUNTERS)}, each once",
                where=where,
            )
        n = len(names)
        try:
            geometry = TableGeometry(
                names,
                _floats(g["pins"], None, "pins", where).reshape(n, 3),
                _floats(g["bases"], None, "bases", where).reshape(n, 3),
                _floats(g["stroke"], n, "strokes", where),
                tuple(int(x) for x in g["dofs"]),
            )
        except (ModelError, ValueError, KeyError, TypeError) as exc:
            text = exc.one_line() if isinstance(exc, ModelError) else f"{exc}"
            raise BackendError(f"bad table geometry ({text})", where=where) from None
        table = cls(
            fs,
            io_delay,
            inputs,
            outputs,
            geometry,
            height,
            bool(d["payload"]),
            truth,
            controller=str(d.get("controller", "")),
            clock=dict(d.get("clock") or {}),
            counters=counters,
            ride_through=dict(d.get("ride_through") or {}),
            **settings,
        )
        table.check(where)
        return table

    def check(self, where: str) -> None:
        """Channel table consistency: unique names, command channels = the geometry's
        actuators in order (with their strokes), one LVDT per actuator, forces ⇔ payload."""
        for kind, chans in (("input", self.inputs), ("output", self.outputs)):
            names = [c.name for c in chans]
            if len(set(names)) != len(names):
                raise BackendError(f"duplicate {kind} channel names {names}", where=where)
        if any(c.kind not in ("command", "drive") for c in self.inputs) or any(
            c.kind not in ("lvdt", "force") for c in self.outputs
        ):
            raise BackendError(
                "inputs must be commands or drives, outputs LVDTs or forces", where=where
            )
        cmds = [c for c in self.inputs if c.kind == "command"]
        lvdts = [c.name for c in self.outputs if c.kind == "lvdt"]
        names = list(self.geometry.names)
        if [c.name for c in cmds] != names or lvdts != names:
            raise BackendError(
                f"the command channels {[c.name for c in cmds]} and LVDTs {lvdts} must be the "
                f"table's actuators {names}, in order",
                where=where,
            )
        if self.inputs[: len(cmds)] != tuple(cmds):
            raise BackendError("the command channels must come first", where=where)
        stroke = np.array([c.limit for c in cmds])
        if not np.allclose(stroke, self.geometry.stroke, rtol=1e-9, atol=0):
            raise BackendError(
                f"command limits {stroke.tolist()} differ from the strokes "
                f"{self.geometry.stroke.tolist()}",
                where=where,
            )
        has_forces = any(c.kind == "force" for c in self.outputs)
        if has_forces != self.payload:
            raise BackendError(
                f"payload is {self.payload} but the outputs {'have' if has_forces else 'lack'}"
                " force channels",
                where=where,
            )
