"""Crash-safe run records: one self-describing HDF5 file per test.

Writing
-------
:class:`RunRecorder` is used from the real-time loop's process. ``push(block)`` copies a
``(rows, n_channels)`` block of loop signals (``rows <= block_len``) into a shared-memory
ring (:mod:`rths.io.ring`) and returns at once; it never touches HDF5 and never waits.
A separate *writer process* (``spawn`` start method, so it inherits no HDF5, numba or
thread state from the loop) takes the blocks out, appends them to the file and flushes
after every block and every event. The file is in HDF5 SWMR mode (``libver="latest"``)
while the test runs, so it can be read live (``rths inspect``) and stays readable even if
the writer itself is killed.

Overrun policy
    If the ring is full (the writer fell ``ring_blocks`` blocks behind), the block is
    dropped, counted, and ``push`` raises :class:`RecordingOverrun`
    (``on_overrun="raise"``, the default: the loop should abort the test) or returns
    silently (``on_overrun="drop"``). Either way the sample counter advances, so later
    blocks keep their place in time: the dropped samples read back as NaN and the writer
    logs an ``overrun`` event with their time span. Events use the same policy on their
    own ``event_slots`` slots. If the writer process has stopped, ``push`` raises
    :class:`~rths.errors.RecordingError` instead.

Crash policy
    The writer polls its parent pid. If the producer dies (even by SIGKILL), the writer
    writes every block and event still in the ring, closes the file with
    ``complete = False`` and ``end_reason = "producer process died"`` and removes the
    shared-memory segment. Everything ``push`` returned from is in the file; a block
    being copied at the moment of death is not. If the producer exits or drops the
    recorder without ``close()``, the file is closed the same way (``end_reason`` says
    so). If the writer is killed, the file holds every block flushed before (its
    ``end_reason`` stays ``"running"``).

Non-finite samples are recorded as they are: a NaN from a sensor is exactly what an abort
event refers to.

File schema (``schema_version`` 1)
----------------------------------
``/`` attributes
    ``rths_schema = "rths.run"``, ``schema_version``, ``rths_version``, ``fs`` (Hz),
    ``block_len``, ``created_utc``/``closed_utc`` (ISO 8601), ``complete`` (bool, True
    only after a clean :meth:`RunRecorder.close`), ``end_reason``, ``summary`` (JSON
    text), ``blocks_dropped``, ``events_dropped``.
``/channels``
    Compound dataset ``(n_channels,)`` of ``name``, ``unit``, ``description`` (UTF-8).
``/signals``
    float64 ``(n_samples, n_channels)``, one column per channel in ``/channels`` order,
    sample ``i`` at ``t = i / fs``; chunked ``(block_len, n_channels)``, resizable in
    time, fill value NaN. Per-step lateness etc. are ordinary channels.
``/events``
    Compound dataset ``(n_events,)``, growing: ``time_s`` float64, ``kind`` (≤ 32 bytes),
    ``channel`` (≤ 64 bytes, ``""`` for none), ``message`` (≤ 512 bytes, longer messages
    are cut at a character boundary). Kinds written by the recorder itself:
    ``overrun``, ``events_lost``, ``recorder_stop``; the loop uses e.g. ``abort``.
``/config``
    Scalar UTF-8 string: the test configuration (TOML text), if given.
``/metadata``
    Group tree of models/compensators (see :mod:`rths.io.h5tree` for the mapping).
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import signal
import weakref
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from rths import __version__
from rths.errors import DataError, RecordingError
from rths.io.h5tree import check_tree, read_tree, write_tree
from rths.io.jsonfile import to_json
from rths.io.ring import (
    CHANNEL_BYTES,
    H_BLOCKS_DROPPED,
    H_CLOSED,
    H_EVENTS_DROPPED,
    H_SAMPLES,
    H_WRITER_STATE,
    KIND_BYTES,
    MESSAGE_BYTES,
    RingLayout,
    ShmRing,
)

__all__ = [
    "SCHEMA_NAME",
    "SCHEMA_VERSION",
    "Channel",
    "RecordingOverrun",
    "RunRecord",
    "RunRecorder",
    "iter_signal_blocks",
    "read_run",
]

SCHEMA_NAME = "rths.run"
SCHEMA_VERSION = 1

_FILE_EVENT_DTYPE = np.dtype(
    [
        ("time_s", "<f8"),
        ("kind", h5py.string_dtype("utf-8", KIND_BYTES)),
        ("channel", h5py.string_dtype("utf-8", CHANNEL_BYTES)),
        ("message", h5py.string_dtype("utf-8", MESSAGE_BYTES)),
    ]
)
_STR = h5py.string_dtype("utf-8")
_CHANNEL_DTYPE = np.dtype([("name", _STR), ("unit", _STR), ("description", _STR)])
_POLL_S = 0.05  # writer: longest wait between checks of the producer
_CLOSED_CLEAN, _CLOSED_ABANDONED = 1, 2


class RecordingOverrun(RecordingError):
    """The recording ring was full: a block or event was dropped (policy ``"raise"``)."""


@dataclass(frozen=True)
class Channel:
    """One recorded loop signal.

    Parameters
    ----------
    name : str
        Unique name (at most 64 bytes of UTF-8), e.g. ``"lvdt_1"`` or ``"lateness"``.
    unit : str
        SI unit of the stored values, e.g. ``"m"``, ``"N"``, ``"s"``.
    description : str, optional
        Free text.
    """

    name: str
    unit: str
    description: str = ""


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def _cut_utf8(text: str, limit: int) -> bytes:
    """``text`` as UTF-8, cut to at most ``limit`` bytes at a character boundary."""
    raw = text.encode("utf-8")
    if len(raw) <= limit:
        return raw
    return raw[:limit].decode("utf-8", errors="ignore").encode("utf-8")


# -- the writer process ---------------------------------------------------------------------


@dataclass(frozen=True)
class _WriterSpec:
    path: str
    channels: tuple[Channel, ...]
    fs: float
    block_len: int
    metadata: dict
    config_text: str | None
    layout: RingLayout
    shm_name: str
    producer_pid: int
    overwrite: bool


class _RunFile:
    """The HDF5 side of the writer process (runs only there)."""

    def __init__(self, spec: _WriterSpec):
        self.spec = spec
        self.n_samples = 0
        f = h5py.File(spec.path, "w" if spec.overwrite else "w-", libver="latest")
        self.f = f
        a = f.attrs
        a["rths_schema"] = SCHEMA_NAME
        a["schema_version"] = np.int64(SCHEMA_VERSION)
        a["rths_version"] = __version__
        a["fs"] = np.float64(spec.fs)
        a["block_len"] = np.int64(spec.block_len)
        a["created_utc"] = _now()
        a["closed_utc"] = ""
        a["complete"] = np.bool_(False)
        a["end_reason"] = "running"
        a["summary"] = "{}"
        a["blocks_dropped"] = np.int64(0)
        a["events_dropped"] = np.int64(0)
        table = np.array(
            [(c.name, c.unit, c.description) for c in spec.channels], dtype=_CHANNEL_DTYPE
        )
        f.create_dataset("channels", data=table)
        if spec.config_text is not None:
            f.create_dataset("config", data=spec.config_text, dtype=_STR)
        write_tree(f.create_group("metadata", track_order=True), spec.metadata)
        n = len(spec.channels)
        rows = max(1, min(spec.block_len, (1 << 20) // (8 * n)))
        self.signals = f.create_dataset(
            "signals",
            shape=(0, n),
            maxshape=(None, n),
            chunks=(rows, n),
            dtype=np.float64,
            fillvalue=np.nan,
        )
        self.events = f.create_dataset(
            "events", shape=(0,), maxshape=(None,), chunks=(64,), dtype=_FILE_EVENT_DTYPE
        )
        f.swmr_mode = True
        f.flush()

    def write_block(self, start: int, rows: np.ndarray) -> None:
        if start > self.n_samples:
            self._log_gap(self.n_samples, start)
        end = start + rows.shape[0]
        self.signals.resize((end, rows.shape[1]))
        self.signals[start:end] = rows
        self.n_samples = end
        self.f.flush()

    def _log_gap(self, first: int, stop: int) -> None:
        fs = self.spec.fs
        n = stop - first
        self._append_event(
            first / fs,
            "overrun",
            "",
            f"{n} samples ({n / fs:g} s) from t = {first / fs:g} s lost: the recording "
            "ring was full; they read as NaN",
        )

    def _append_event(self, time_s: float, kind: str, channel: str, message: str) -> None:
        rec = np.array(
            [(time_s, kind.encode(), channel.encode(), _cut_utf8(message, MESSAGE_BYTES))],
            dtype=_FILE_EVENT_DTYPE,
        )
        self.write_event(rec[0])

    def write_event(self, rec: np.void) -> None:
        i = self.events.shape[0]
        self.events.resize((i + 1,))
        self.events[i] = rec
        self.f.flush()

    def finish(
        self,
        *,
        complete: bool,
        reason: str,
        summary_json: str,
        samples: int,
        blocks_dropped: int,
        events_dropped: int,
    ) -> None:
        """Log trailing gaps and the end, close, and write the final attributes."""
        if samples > self.n_samples:
            self._log_gap(self.n_samples, samples)
            self.signals.resize((samples, self.signals.shape[1]))
            self.n_samples = samples
        end_t = self.n_samples / self.spec.fs
        if events_dropped:
            self._append_event(
                end_t, "events_lost", "", f"{events_dropped} events lost: event slots full"
            )
        if not complete:
            self._append_event(end_t, "recorder_stop", "", reason)
        self.f.flush()
        self.f.close()
        # Attributes are changed outside SWMR mode, which does not cover them.
        with h5py.File(self.spec.path, "r+", libver="latest") as f:
            a = f.attrs
            a["summary"] = summary_json
            a["end_reason"] = reason
            a["blocks_dropped"] = np.int64(blocks_dropped)
            a["events_dropped"] = np.int64(events_dropped)
            a["closed_utc"] = _now()
            a["complete"] = np.bool_(complete)

    def abort(self) -> None:
        """Best-effort close after a writer error (leaves ``complete`` False)."""
        try:
            self.f.close()
        except Exception:
            pass


def _write_one(ring: ShmRing, run: _RunFile) -> bool:
    """Write and release the oldest event, else the oldest block; False if none."""
    rec = ring.peek_event()
    if rec is not None:
        run.write_event(rec)
        ring.release_event()
        return True
    got = ring.peek_block()
    if got is None:
        return False
    run.write_block(*got)
    ring.release_block()
    return True


def _writer_main(spec: _WriterSpec, bell: Any, conn: Any) -> None:
    """Entry point of the writer process."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the producer's to handle
    terminated: list[bool] = []
    signal.signal(signal.SIGTERM, lambda *_: terminated.append(True))
    ring = ShmRing.attach(spec.shm_name, spec.layout)
    run = None
    try:
        run = _RunFile(spec)
        ring.header[H_WRITER_STATE] = 1
        conn.send(("ready", None))
        credits = 0
        while True:
            if bell.acquire(timeout=_POLL_S):
                credits += 1
            while credits and _write_one(ring, run):
                credits -= 1
            closed = int(ring.header[H_CLOSED])
            if closed == _CLOSED_CLEAN:
                reason = "closed"
                break
            if closed == _CLOSED_ABANDONED:
                reason = "producer exited or dropped the recorder without close()"
                break
            if os.getppid() != spec.producer_pid:
                reason = "producer process died"
                break
            if terminated:
                reason = "writer terminated (SIGTERM)"
                break
        summary_json = "{}"
        if reason == "closed" and conn.poll(10.0):
            summary_json = conn.recv()[1]
        while _write_one(ring, run):
            pass
        h = ring.header
        info = {
            "n_samples": max(run.n_samples, int(h[H_SAMPLES])),
            "blocks_dropped": int(h[H_BLOCKS_DROPPED]),
            "events_dropped": int(h[H_EVENTS_DROPPED]),
            "end_reason": reason,
        }
        run.finish(
            complete=reason == "closed",
            reason=reason,
            summary_json=summary_json,
            samples=int(h[H_SAMPLES]),
            blocks_dropped=info["blocks_dropped"],
            events_dropped=info["events_dropped"],
        )
        h[H_WRITER_STATE] = 2
        if reason == "producer process died":
            ring.unlink()  # nobody else is left to do it
        else:
            conn.send(("done", info))
    except Exception as exc:
        if ring.header is not None:
            ring.header[H_WRITER_STATE] = -1
        if run is not None:
            run.abort()
        try:
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
        except OSError:
            pass
    finally:
        ring.close()


# -- the producer side ----------------------------------------------------------------------


@dataclass
class _Session:
    """What a started recorder holds; also closes things if the recorder is abandoned."""

    ring: ShmRing
    bell: Any
    conn: Any
    proc: Any
    done: bool = False
    info: dict = field(default_factory=dict)

    def abandon(self) -> None:
        if self.done:
            return
        self.done = True
        try:
            if self.proc.is_alive():
                self.ring.header[H_CLOSED] = _CLOSED_ABANDONED
                self.bell.release()
                self.proc.join(30.0)
        finally:
            self.release()

    def release(self) -> None:
        self.ring.close()
        self.ring.unlink()
        self.conn.close()


class RunRecorder:
    """Record the loop signals and events of one test into a crash-safe HDF5 file.

    Parameters
    ----------
    path : str or Path
        The run file to create (``.h5``). Its folder must exist.
    channels : sequence of Channel
        The columns of every block, in order.
    fs : float
        Loop rate (Hz); sample ``i`` of the run is at ``t = i / fs``.
    metadata : dict, optional
        Models, compensators and anything else needed to rebuild and rerun the test: a
        nested dict of numpy arrays, scalars, strings and lists of strings
        (:mod:`rths.io.h5tree`).
    config_text : str, optional
        The test configuration as TOML text.
    block_len : int
        Rows of a full block (``push`` also takes shorter blocks).
    ring_blocks : int
        Block slots of the shared-memory ring (at least 2); the writer may fall this many
        blocks behind before an overrun.
    event_slots : int
        Event slots of the ring.
    on_overrun : {"raise", "drop"}
        What ``push``/``event`` do when the ring is full (see the module docstring).
    overwrite : bool
        Replace an existing file instead of refusing.
    timeout_s : float
        Longest wait for the writer process to start or to finish on close (s).

    Raises
    ------
    DataError
        For bad channels, rates, sizes, metadata or paths.

    Examples
    --------
    >>> with RunRecorder("run.h5", [Channel("x", "m")], fs=1000.0) as rec:  # doctest: +SKIP
    ...     rec.push(block)  # (rows, 1) float64
    ...     rec.event(0.5, "abort", "NaN on x", channel="x")
    """

    def __init__(
        self,
        path: str | Path,
        channels: Sequence[Channel],
        fs: float,
        *,
        metadata: dict | None = None,
        config_text: str | None = None,
        block_len: int = 1024,
        ring_blocks: int = 64,
        event_slots: int = 256,
        on_overrun: str = "raise",
        overwrite: bool = False,
        timeout_s: float = 60.0,
    ):
        self.path = Path(path)
        self.channels = _check_channels(channels)
        self.fs = _positive(fs, "fs")
        self.block_len = _count(block_len, "block_len", 1)
        self.ring_blocks = _count(ring_blocks, "ring_blocks", 2)
        self.event_slots = _count(event_slots, "event_slots", 1)
        if on_overrun not in ("raise", "drop"):
            raise DataError(
                f"unknown overrun policy {on_overrun!r}",
                where="on_overrun",
                hint="'raise' or 'drop'",
            )
        self.on_overrun = on_overrun
        self.timeout_s = _positive(timeout_s, "timeout_s")
        self._metadata = check_tree({} if metadata is None else metadata)
        if config_text is not None and not isinstance(config_text, str):
            raise DataError("must be TOML text (str)", where="config_text")
        self._config_text = config_text
        self._overwrite = bool(overwrite)
        if not self.path.parent.is_dir():
            raise DataError("folder does not exist", where=str(self.path.parent))
        if self.path.exists() and not self._overwrite:
            raise DataError(
                "run file exists", where=str(self.path), hint="pick a new name or overwrite=True"
            )
        self._names = {c.name for c in self.channels}
        self._n_ch = len(self.channels)
        self._session: _Session | None = None
        self._ring: ShmRing | None = None
        self._finalizer: weakref.finalize | None = None
        self._closed = False

    # -- life cycle -----------------------------------------------------------------------

    def start(self) -> RunRecorder:
        """Create the ring, start the writer process and wait until the file exists.

        Raises
        ------
        RecordingError
            If already started, or the writer cannot create the file.
        """
        if self._session is not None or self._closed:
            raise RecordingError("a recorder can be started once", where=str(self.path))
        layout = RingLayout(self._n_ch, self.block_len, self.ring_blocks, self.event_slots)
        ring = ShmRing.create(layout)
        ctx = mp.get_context("spawn")
        bell = ctx.Semaphore(0)
        conn, child_conn = ctx.Pipe(duplex=True)
        spec = _WriterSpec(
            path=str(self.path),
            channels=self.channels,
            fs=self.fs,
            block_len=self.block_len,
            metadata=self._metadata,
            config_text=self._config_text,
            layout=layout,
            shm_name=ring.name,
            producer_pid=os.getpid(),
            overwrite=self._overwrite,
        )
        proc = ctx.Process(
            target=_writer_main,
            args=(spec, bell, child_conn),
            name=f"rths-recorder[{self.path.name}]",
            daemon=True,
        )
        session = _Session(ring, bell, conn, proc)
        try:
            proc.start()
        except BaseException:
            session.release()
            raise
        child_conn.close()
        reply = self._receive(session, "start")
        if reply[0] != "ready":
            proc.join(self.timeout_s)
            session.done = True
            session.release()
            raise RecordingError(
                f"writer could not create the file: {reply[1]}", where=str(self.path)
            )
        self._session = session
        self._ring = ring
        self._finalizer = weakref.finalize(self, session.abandon)
        return self

    def _receive(self, session: _Session, what: str) -> tuple:
        conn, proc = session.conn, session.proc
        waited = 0.0
        while waited < self.timeout_s:
            try:
                if conn.poll(0.1):
                    return conn.recv()
            except (EOFError, OSError):
                break
            if not proc.is_alive() and not conn.poll(0):
                break
            waited += 0.1
        if proc.is_alive():
            proc.terminate()
            proc.join(self.timeout_s)
            return (
                "error",
                f"no answer from the writer process on {what} within {self.timeout_s} s",
            )
        return ("error", f"the writer process stopped (exit code {proc.exitcode})")

    def close(self, summary: dict | None = None) -> dict:
        """Write what is left, store ``summary`` and mark the file ``complete``.

        Parameters
        ----------
        summary : dict, optional
            Final results of the test (JSON-serialisable; numpy values are converted).

        Returns
        -------
        dict
            ``n_samples``, ``blocks_dropped``, ``events_dropped``, ``end_reason``.

        Raises
        ------
        DataError
            If ``summary`` is not a JSON-serialisable dict.
        RecordingError
            If the recorder was not started or the writer process failed.
        """
        if self._closed:
            return dict(self._session.info) if self._session else {}
        session = self._require()
        if summary is not None and not isinstance(summary, dict):
            raise DataError(f"must be a dict, got {type(summary).__name__}", where="summary")
        try:
            summary_json = to_json({} if summary is None else summary)
        except (TypeError, ValueError) as exc:
            raise DataError(f"is not JSON-serialisable: {exc}", where="summary") from None
        self._closed = True
        self._finalizer.detach()
        session.done = True
        try:
            try:
                session.conn.send(("close", summary_json))
            except OSError:
                pass
            session.ring.header[H_CLOSED] = _CLOSED_CLEAN
            session.bell.release()
            reply = self._receive(session, "close")
            session.proc.join(self.timeout_s)
        finally:
            self._ring = None
            session.release()
        if reply[0] != "done":
            raise RecordingError(f"recording failed: {reply[1]}", where=str(self.path))
        session.info = reply[1]
        return dict(reply[1])

    def __enter__(self) -> RunRecorder:
        if self._session is None:
            self.start()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if self._closed:
            return
        if exc is None:
            self.close()
            return
        try:  # record why the test ended, but never hide the original exception
            self.event(self.n_samples / self.fs, "error", f"{exc_type.__name__}: {exc}")
        except Exception:
            pass
        try:
            self.close()
        except Exception:
            pass

    # -- the hot path ---------------------------------------------------------------------

    def push(self, block: np.ndarray) -> None:
        """Copy one block of loop signals into the ring and return at once.

        Parameters
        ----------
        block : ndarray, shape (rows, n_channels)
            ``1 <= rows <= block_len`` samples of every channel, in channel order, in the
            channels' units. Real values of any numeric dtype (stored as float64);
            NaN and inf are recorded as they are. ``rows == 0`` does nothing.

        Raises
        ------
        DataError
            For a wrong shape or a non-real dtype.
        RecordingOverrun
            If the ring is full and the policy is ``"raise"`` (the block is dropped).
        RecordingError
            If the recorder is not running or its writer process stopped.
        """
        ring = self._ring
        if ring is None:
            self._require()
        if type(block) is not np.ndarray:
            block = np.asarray(block)
        shape = block.shape
        if len(shape) != 2 or shape[1] != self._n_ch or shape[0] > self.block_len:
            raise DataError(
                f"block has shape {shape}, expected (rows <= {self.block_len}, {self._n_ch})",
                where="push",
            )
        if block.dtype.kind not in "fiub":
            raise DataError(f"block has dtype {block.dtype}, expected real numbers", where="push")
        if shape[0] == 0:
            return
        if ring.header[H_WRITER_STATE] < 0:
            self._writer_failed()
        if ring.put_block(block):
            self._session.bell.release()
            return
        self._full("block", int(ring.header[H_BLOCKS_DROPPED]))

    def event(self, time_s: float, kind: str, message: str, channel: str = "") -> None:
        """Log an event (e.g. an abort and its reason) in the run file.

        Parameters
        ----------
        time_s : float
            Time of the event from the start of the run (s).
        kind : str
            Short tag, at most 32 bytes, e.g. ``"abort"``, ``"limit"``, ``"info"``.
        message : str
            Free text; cut to 512 bytes of UTF-8.
        channel : str, optional
            The channel it concerns, if any (must be one of the recorder's channels).

        Raises
        ------
        DataError
            For a non-finite time, an empty or too long kind, or an unknown channel.
        RecordingOverrun, RecordingError
            As for :meth:`push`.
        """
        ring = self._ring
        if ring is None:
            self._require()
        try:
            t = float(time_s)
        except (TypeError, ValueError):
            t = float("nan")
        if not np.isfinite(t):
            raise DataError(
                f"event time must be a finite number of s, got {time_s!r}", where="event"
            )
        if not isinstance(kind, str) or not kind or len(kind.encode()) > KIND_BYTES:
            raise DataError(f"kind must be 1 to {KIND_BYTES} bytes, got {kind!r}", where="event")
        if channel and channel not in self._names:
            raise DataError(
                f"unknown channel {channel!r}", where="event", hint=f"one of {sorted(self._names)}"
            )
        if ring.header[H_WRITER_STATE] < 0:
            self._writer_failed()
        if ring.put_event(
            t, kind.encode(), channel.encode(), _cut_utf8(str(message), MESSAGE_BYTES)
        ):
            self._session.bell.release()
            return
        self._full("event", int(ring.header[H_EVENTS_DROPPED]))

    # -- slow paths and state -------------------------------------------------------------

    def _require(self) -> _Session:
        if self._session is None:
            raise RecordingError("recorder not started", where=str(self.path), hint="call start()")
        if self._closed:
            raise RecordingError("recorder already closed", where=str(self.path))
        return self._session

    def _writer_failed(self) -> None:
        session = self._session
        message = "the writer process failed"
        try:
            if session.conn.poll(0):
                message += f": {session.conn.recv()[1]}"
        except (EOFError, OSError):
            pass
        raise RecordingError(message, where=str(self.path))

    def _full(self, what: str, dropped: int) -> None:
        proc = self._session.proc
        if not proc.is_alive():
            raise RecordingError(
                f"the writer process stopped (exit code {proc.exitcode}); {what} not recorded",
                where=str(self.path),
            )
        if self.on_overrun == "raise":
            raise RecordingOverrun(
                f"recording ring full: {what} dropped ({dropped} so far)",
                where=str(self.path),
                hint="the writer cannot keep up; raise ring_blocks/block_len or unload the disk",
            )

    @property
    def n_samples(self) -> int:
        """Samples pushed so far, dropped blocks included."""
        if self._ring is None:
            return int(self._session.info.get("n_samples", 0)) if self._session else 0
        return int(self._ring.header[H_SAMPLES])

    @property
    def blocks_dropped(self) -> int:
        """Blocks dropped because the ring was full."""
        if self._ring is None:
            return int(self._session.info.get("blocks_dropped", 0)) if self._session else 0
        return int(self._ring.header[H_BLOCKS_DROPPED])

    @property
    def free_blocks(self) -> int:
        """Block slots left before an overrun (0 when not running)."""
        return 0 if self._ring is None else self._ring.free_blocks

    @property
    def pending_blocks(self) -> int:
        """Blocks pushed but not yet written and flushed by the writer."""
        return 0 if self._ring is None else self._ring.pending_blocks

    @property
    def writer_pid(self) -> int | None:
        """Process id of the writer (None before start)."""
        return None if self._session is None else self._session.proc.pid

    @property
    def shm_name(self) -> str | None:
        """Name of the shared-memory segment (None before start)."""
        return None if self._session is None else self._session.ring.name


def _check_channels(channels: Sequence[Channel]) -> tuple[Channel, ...]:
    chans = tuple(channels)
    if not chans:
        raise DataError("at least one channel is needed", where="channels")
    seen: set[str] = set()
    for c in chans:
        if not isinstance(c, Channel):
            raise DataError(f"expected Channel, got {type(c).__name__}", where="channels")
        if not isinstance(c.name, str) or not c.name or len(c.name.encode()) > CHANNEL_BYTES:
            raise DataError(f"channel name must be 1 to {CHANNEL_BYTES} bytes", where=repr(c.name))
        if c.name in seen:
            raise DataError("duplicate channel name", where=c.name)
        if not isinstance(c.unit, str) or not isinstance(c.description, str):
            raise DataError("unit and description must be strings", where=c.name)
        seen.add(c.name)
    return chans


def _positive(value: float, where: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = float("nan")
    if not np.isfinite(v) or v <= 0:
        raise DataError(f"must be a positive number, got {value!r}", where=where)
    return v


def _count(value: int, where: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise DataError(f"must be an integer >= {minimum}, got {value!r}", where=where)
    return int(value)


# -- reading --------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class RunRecord:
    """A run file read back (see the module docstring for the meaning of the fields).

    ``data`` is ``(n_samples, n_channels)`` float64 with sample ``i`` at ``t = i / fs``
    (None if read with ``load_signals=False``); ``events`` are dicts with ``time_s``,
    ``kind``, ``channel``, ``message``.
    """

    path: Path
    schema_version: int
    fs: float
    channels: tuple[Channel, ...]
    n_samples: int
    data: np.ndarray | None
    events: list[dict]
    metadata: dict
    config_text: str | None
    summary: dict
    complete: bool
    end_reason: str
    blocks_dropped: int
    events_dropped: int
    created_utc: str
    closed_utc: str

    @property
    def duration_s(self) -> float:
        """Recorded time (s)."""
        return self.n_samples / self.fs

    @property
    def channel_names(self) -> list[str]:
        """Channel names in column order."""
        return [c.name for c in self.channels]

    @property
    def time(self) -> np.ndarray:
        """Sample times ``i / fs`` (s)."""
        return np.arange(self.n_samples) / self.fs

    def channel(self, name: str) -> np.ndarray:
        """The samples of one channel (a 1-D view into ``data``).

        Raises
        ------
        DataError
            If there is no such channel or the signals were not loaded.
        """
        names = self.channel_names
        if name not in names:
            raise DataError(f"no channel {name!r}", where=str(self.path), hint=f"one of {names}")
        if self.data is None:
            raise DataError("signals not loaded", where=str(self.path), hint="load_signals=True")
        return self.data[:, names.index(name)]


def _open(path: str | Path) -> h5py.File:
    p = Path(path)
    if not p.is_file():
        raise DataError("no such run file", where=str(p))
    if not h5py.is_hdf5(p):
        raise DataError("not an HDF5 file", where=str(p))
    try:
        # swmr=True reads files being written and files whose writer was killed.
        f = h5py.File(p, "r", swmr=True)
    except OSError as exc:
        raise DataError(f"cannot open: {exc}", where=str(p)) from None
    if f.attrs.get("rths_schema") != SCHEMA_NAME:
        f.close()
        raise DataError(
            "not an rths run record", where=str(p), hint="run files are written by RunRecorder"
        )
    version = int(f.attrs.get("schema_version", -1))
    if not 1 <= version <= SCHEMA_VERSION:
        f.close()
        raise DataError(
            f"schema version {version} is not supported (this rths reads 1..{SCHEMA_VERSION})",
            where=str(p),
        )
    return f


def _text(v: Any) -> str:
    return v.decode("utf-8") if isinstance(v, bytes) else str(v)


def read_run(path: str | Path, *, load_signals: bool = True) -> RunRecord:
    """Read a run file written by :class:`RunRecorder` (also while it is being written).

    Parameters
    ----------
    path : str or Path
        The run file.
    load_signals : bool
        Load ``/signals`` into memory (else ``data`` is None; see
        :func:`iter_signal_blocks`).

    Raises
    ------
    DataError
        If the file does not exist, is not HDF5, is not an rths run record, has a newer
        schema version or is damaged.
    """
    p = Path(path)
    with _open(p) as f:
        try:
            a = f.attrs
            channels = tuple(
                Channel(_text(r["name"]), _text(r["unit"]), _text(r["description"]))
                for r in f["channels"][()]
            )
            signals = f["signals"]
            data = np.asarray(signals[()], dtype=np.float64) if load_signals else None
            events = [
                {
                    "time_s": float(r["time_s"]),
                    "kind": _text(r["kind"]),
                    "channel": _text(r["channel"]),
                    "message": _text(r["message"]),
                }
                for r in f["events"][()]
            ]
            return RunRecord(
                path=p,
                schema_version=int(a["schema_version"]),
                fs=float(a["fs"]),
                channels=channels,
                n_samples=int(signals.shape[0]),
                data=data,
                events=events,
                metadata=read_tree(f["metadata"]),
                config_text=f["config"].asstr()[()] if "config" in f else None,
                summary=json.loads(_text(a["summary"])),
                complete=bool(a["complete"]),
                end_reason=_text(a["end_reason"]),
                blocks_dropped=int(a["blocks_dropped"]),
                events_dropped=int(a["events_dropped"]),
                created_utc=_text(a["created_utc"]),
                closed_utc=_text(a["closed_utc"]),
            )
        except (KeyError, ValueError, TypeError) as exc:
            raise DataError(f"damaged run file: {exc}", where=str(p)) from None


def iter_signal_blocks(path: str | Path, rows: int = 65536) -> Iterator[np.ndarray]:
    """Yield ``/signals`` in consecutive ``(<= rows, n_channels)`` float64 pieces.

    For statistics over records too large to load at once.

    Raises
    ------
    DataError
        As for :func:`read_run`.
    """
    rows = _count(rows, "rows", 1)
    with _open(path) as f:
        if "signals" not in f:
            raise DataError("damaged run file: no /signals", where=str(path))
        ds = f["signals"]
        for i in range(0, ds.shape[0], rows):
            yield np.asarray(ds[i : i + rows], dtype=np.float64)
