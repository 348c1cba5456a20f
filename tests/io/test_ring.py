"""The shared-memory ring on its own (one process plays both sides)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rths.io.ring import (
    H_BLOCKS_DROPPED,
    H_EVENTS_DROPPED,
    H_SAMPLES,
    RingLayout,
    ShmRing,
)

LAYOUT = RingLayout(n_channels=3, block_len=4, n_blocks=2, n_events=2)


@pytest.fixture
def ring():
    r = ShmRing.create(LAYOUT)
    yield r
    r.close()
    r.unlink()
    assert not Path("/dev/shm", r.name).exists()


def test_layout_is_aligned_and_sized():
    h, m, d, e, total = LAYOUT.offsets
    assert (h, m) == (0, 128)
    assert d == m + 8 * 2 * 2
    assert e == d + 8 * 2 * 4 * 3
    assert total == e + 2 * 616 and total == LAYOUT.nbytes
    assert all(off % 8 == 0 for off in LAYOUT.offsets)


def test_blocks_in_order_then_drop_when_full(ring):
    a = np.arange(12.0).reshape(4, 3)
    b = -np.arange(6.0).reshape(2, 3)
    assert ring.put_block(a) and ring.put_block(b)
    assert ring.free_blocks == 0 and ring.pending_blocks == 2
    assert not ring.put_block(a)  # full: dropped, but time advances
    assert int(ring.header[H_BLOCKS_DROPPED]) == 1
    assert int(ring.header[H_SAMPLES]) == 10
    start, rows = ring.peek_block()
    assert start == 0 and np.array_equal(rows, a)
    ring.release_block()
    start, rows = ring.peek_block()
    assert start == 4 and rows.shape == (2, 3) and np.array_equal(rows, b)
    ring.release_block()
    assert ring.peek_block() is None
    c = np.full((1, 3), np.nan)
    assert ring.put_block(c)  # slot 0 reused; starts after the dropped block
    start, rows = ring.peek_block()
    assert start == 10 and np.isnan(rows).all() and rows.shape == (1, 3)


def test_events_round_trip_and_drop(ring):
    assert ring.put_event(1.5, b"abort", b"x", "NaN auf x – Ω".encode())
    assert ring.put_event(2.0, b"info", b"", b"")
    assert not ring.put_event(3.0, b"info", b"", b"lost")
    assert int(ring.header[H_EVENTS_DROPPED]) == 1
    rec = ring.peek_event()
    assert rec["time_s"] == 1.5 and rec["kind"] == b"abort" and rec["channel"] == b"x"
    assert rec["message"].decode() == "NaN auf x – Ω"
    ring.release_event()
    assert ring.peek_event()["kind"] == b"info"
    ring.release_event()
    assert ring.peek_event() is None and ring.pending_events == 0


def test_attach_sees_the_producer_and_checks_layout(ring):
    other = ShmRing.attach(ring.name, LAYOUT)
    try:
        ring.put_block(np.ones((4, 3)))
        start, rows = other.peek_block()
        assert start == 0 and np.array_equal(rows, np.ones((4, 3)))
    finally:
        other.close()
    with pytest.raises(ValueError, match="layout"):
        ShmRing.attach(ring.name, RingLayout(3, 4, 2, 3))


def test_close_and_unlink_are_idempotent():
    r = ShmRing.create(LAYOUT)
    r.close()
    r.close()
    r.unlink()
    r.unlink()
    assert not Path("/dev/shm", r.name).exists()
