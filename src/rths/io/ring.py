"""A single-producer/single-consumer ring of signal blocks and events in shared memory.

The real-time loop's process (the *producer*) copies blocks of loop signals into the
ring between compiled blocks; a separate writer process (the *consumer*) takes them out
and writes HDF5. One :class:`multiprocessing.shared_memory.SharedMemory` segment holds
everything, laid out as consecutive, 8-byte aligned numpy arrays:

``header`` : int64[16]
    Counters and flags (indices ``H_*`` below). Each counter is written by one side only.
``slot_meta`` : int64[n_blocks, 2]
    Per block slot: first sample index of the block (counted from the start of the run,
    dropped blocks included) and its number of rows.
``data`` : float64[n_blocks, block_len, n_channels]
    The block slots.
``events`` : structured[n_events]
    Event slots: ``time_s`` float64, ``kind`` S32, ``channel`` S64, ``message`` S512
    (UTF-8 bytes, already truncated by the caller).

No locks are taken: the producer only ever writes ``block_write``/``event_write``/
``samples``/``*_dropped``/``closed``, the consumer only ``block_read``/``event_read``/
``writer_state``. The consumer releases a slot (bumps ``block_read``) only after it has
written *and flushed* the block, so ``block_read`` counts durably stored blocks. A full
ring never blocks the producer: the block is dropped and counted (its samples still
advance the sample counter, so later blocks keep their place in time).

Ordering between the slot contents and the counters is provided by the doorbell
semaphore the recorder posts after every put (``sem_post`` / ``sem_wait`` are a
release/acquire pair); on x86-64, where stores are not reordered, the counters alone
already suffice.
"""

from __future__ import annotations

import os
import secrets
from dataclasses import dataclass
from multiprocessing import shared_memory

import numpy as np

__all__ = [
    "CHANNEL_BYTES",
    "EVENT_DTYPE",
    "H_BLOCKS_DROPPED",
    "H_BLOCK_READ",
    "H_BLOCK_WRITE",
    "H_CLOSED",
    "H_EVENTS_DROPPED",
    "H_EVENT_READ",
    "H_EVENT_WRITE",
    "H_SAMPLES",
    "H_WRITER_STATE",
    "KIND_BYTES",
    "MESSAGE_BYTES",
    "RingLayout",
    "ShmRing",
]

_MAGIC = 0x5254_4853_5249_4E47  # "RTHSRING"
_HEADER_LEN = 16

H_MAGIC = 0
H_N_CHANNELS = 1
H_BLOCK_LEN = 2
H_N_BLOCKS = 3
H_N_EVENTS = 4
H_BLOCK_WRITE = 5  # producer: blocks committed (dropped ones excluded)
H_BLOCK_READ = 6  # consumer: blocks written and flushed
H_BLOCKS_DROPPED = 7  # producer: blocks dropped because the ring was full
H_EVENT_WRITE = 8  # producer: events committed
H_EVENT_READ = 9  # consumer: events written and flushed
H_EVENTS_DROPPED = 10  # producer: events dropped because the event slots were full
H_SAMPLES = 11  # producer: samples pushed, dropped blocks included
H_CLOSED = 12  # producer: 0 running, 1 closed cleanly, 2 abandoned
H_WRITER_STATE = 13  # consumer: 0 starting, 1 running, 2 finished, -1 failed

KIND_BYTES = 32
CHANNEL_BYTES = 64
MESSAGE_BYTES = 512

EVENT_DTYPE = np.dtype(
    [
        ("time_s", "<f8"),
        ("kind", f"S{KIND_BYTES}"),
        ("channel", f"S{CHANNEL_BYTES}"),
        ("message", f"S{MESSAGE_BYTES}"),
    ]
)


def _aligned(n: int) -> int:
    return (n + 7) // 8 * 8


@dataclass(frozen=True)
class RingLayout:
    """Sizes of a ring; both sides must agree on them.

    Parameters
    ----------
    n_channels : int
        Columns of every block.
    block_len : int
        Rows (samples) of a full block.
    n_blocks : int
        Block slots (at least 2).
    n_events : int
        Event slots (at least 1).
    """

    n_channels: int
    block_len: int
    n_blocks: int
    n_events: int

    @property
    def offsets(self) -> tuple[int, int, int, int, int]:
        """Byte offsets of header, slot_meta, data and events, and the total size."""
        header = 0
        meta = header + _aligned(8 * _HEADER_LEN)
        data = meta + _aligned(8 * 2 * self.n_blocks)
        events = data + _aligned(8 * self.n_blocks * self.block_len * self.n_channels)
        total = events + _aligned(EVENT_DTYPE.itemsize * self.n_events)
        return header, meta, data, events, total

    @property
    def nbytes(self) -> int:
        """Size of the shared-memory segment (bytes)."""
        return self.offsets[-1]


class ShmRing:
    """The ring in one shared-memory segment; see the module docstring for the layout.

    Make one with :meth:`create` (producer, owns the segment) or :meth:`attach`
    (consumer). Call :meth:`close` on both sides and :meth:`unlink` exactly once.
    """

    def __init__(self, shm: shared_memory.SharedMemory, layout: RingLayout):
        self._shm = shm
        self.layout = layout
        h, m, d, e, _ = layout.offsets
        buf = shm.buf
        self.header = np.ndarray((_HEADER_LEN,), np.int64, buf, h)
        self.slot_meta = np.ndarray((layout.n_blocks, 2), np.int64, buf, m)
        self.data = np.ndarray(
            (layout.n_blocks, layout.block_len, layout.n_channels), np.float64, buf, d
        )
        self.events = np.ndarray((layout.n_events,), EVENT_DTYPE, buf, e)
        self._n_blocks = layout.n_blocks
        self._n_events = layout.n_events
        self._closed = False
        self._unlinked = False

    @classmethod
    def create(cls, layout: RingLayout) -> ShmRing:
        """Create and initialise a new segment (named ``rths_<pid>_<random>``)."""
        name = f"rths_{os.getpid()}_{secrets.token_hex(4)}"
        shm = shared_memory.SharedMemory(name=name, create=True, size=layout.nbytes)
        ring = cls(shm, layout)
        ring.header[:] = 0
        # Touch every page now, so the loop's first pushes take no page faults.
        ring.slot_meta.fill(0)
        ring.data.fill(0.0)
        ring.events.fill(0)
        ring.header[H_MAGIC] = _MAGIC
        ring.header[H_N_CHANNELS] = layout.n_channels
        ring.header[H_BLOCK_LEN] = layout.block_len
        ring.header[H_N_BLOCKS] = layout.n_blocks
        ring.header[H_N_EVENTS] = layout.n_events
        return ring

    @classmethod
    def attach(cls, name: str, layout: RingLayout) -> ShmRing:
        """Attach to an existing segment and check that its header matches ``layout``."""
        shm = shared_memory.SharedMemory(name=name)
        head = np.ndarray((H_N_EVENTS + 1,), np.int64, shm.buf, 0).tolist()
        expected = [_MAGIC, layout.n_channels, layout.block_len, layout.n_blocks, layout.n_events]
        if head != expected or shm.size < layout.nbytes:
            shm.close()
            raise ValueError(f"shared memory {name!r} does not hold a ring of layout {layout}")
        ring = cls(shm, layout)
        return ring

    @property
    def name(self) -> str:
        """Name of the shared-memory segment."""
        return self._shm.name

    # -- producer side -------------------------------------------------------------------

    def put_block(self, block: np.ndarray) -> bool:
        """Copy ``block`` (``rows <= block_len`` × ``n_channels``) into the next slot.

        Returns False (and counts a dropped block) when all slots are in use. The sample
        counter advances either way. The caller checks the shape.
        """
        h = self.header
        w = int(h[H_BLOCK_WRITE])
        rows = block.shape[0]
        start = int(h[H_SAMPLES])
        h[H_SAMPLES] = start + rows
        if w - int(h[H_BLOCK_READ]) >= self._n_blocks:
            h[H_BLOCKS_DROPPED] += 1
            return False
        slot = w % self._n_blocks
        self.data[slot, :rows] = block
        meta = self.slot_meta[slot]
        meta[0] = start
        meta[1] = rows
        h[H_BLOCK_WRITE] = w + 1
        return True

    def put_event(self, time_s: float, kind: bytes, channel: bytes, message: bytes) -> bool:
        """Store one event; False (and a dropped-event count) when the slots are full."""
        h = self.header
        w = int(h[H_EVENT_WRITE])
        if w - int(h[H_EVENT_READ]) >= self._n_events:
            h[H_EVENTS_DROPPED] += 1
            return False
        self.events[w % self._n_events] = (time_s, kind, channel, message)
        h[H_EVENT_WRITE] = w + 1
        return True

    @property
    def free_blocks(self) -> int:
        """Block slots the producer can still fill before a drop."""
        h = self.header
        return self._n_blocks - int(h[H_BLOCK_WRITE] - h[H_BLOCK_READ])

    # -- consumer side -------------------------------------------------------------------

    @property
    def pending_blocks(self) -> int:
        """Blocks committed by the producer and not yet released by the consumer."""
        h = self.header
        return int(h[H_BLOCK_WRITE] - h[H_BLOCK_READ])

    @property
    def pending_events(self) -> int:
        """Events committed by the producer and not yet released by the consumer."""
        h = self.header
        return int(h[H_EVENT_WRITE] - h[H_EVENT_READ])

    def peek_block(self) -> tuple[int, np.ndarray] | None:
        """The oldest unreleased block as ``(start_sample, view)``, or None.

        The view stays valid until :meth:`release_block`.
        """
        h = self.header
        r = int(h[H_BLOCK_READ])
        if r >= int(h[H_BLOCK_WRITE]):
            return None
        slot = r % self._n_blocks
        start, rows = (int(v) for v in self.slot_meta[slot])
        return start, self.data[slot, :rows]

    def release_block(self) -> None:
        """Hand the oldest block's slot back to the producer."""
        self.header[H_BLOCK_READ] += 1

    def peek_event(self) -> np.void | None:
        """The oldest unreleased event record, or None."""
        h = self.header
        r = int(h[H_EVENT_READ])
        if r >= int(h[H_EVENT_WRITE]):
            return None
        return self.events[r % self._n_events].copy()

    def release_event(self) -> None:
        """Hand the oldest event's slot back to the producer."""
        self.header[H_EVENT_READ] += 1

    # -- life cycle ----------------------------------------------------------------------

    def close(self) -> None:
        """Drop the numpy views and unmap the segment (idempotent)."""
        if self._closed:
            return
        self.header = self.slot_meta = self.data = self.events = None
        self._shm.close()
        self._closed = True

    def unlink(self) -> None:
        """Remove the segment's name from the system (idempotent, also after close)."""
        if self._unlinked:
            return
        self._unlinked = True
        try:
            self._shm.unlink()
        except FileNotFoundError:
            pass
