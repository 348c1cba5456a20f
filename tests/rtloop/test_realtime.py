"""Real-time scheduling: what the system grants is applied and undone, what it refuses is
reported in one line and the run goes on as a plain paced run.

Oracles: the process's own scheduler state read back through ``os`` before and after, and
calls made to fail on purpose (monkeypatched to raise ``EPERM``)."""

from __future__ import annotations

import errno
import gc
import os

import numpy as np
import pytest
from rtloop_helpers import linear_config

from rths.io.records import read_run
from rths.rtloop import realtime as rt
from rths.rtloop.session import RTHSSession

pytestmark = pytest.mark.exclusive  # paced clocks / sockets / signals: tests/conftest.py

SHORT = {"ramp_up_s": 0.5, "ramp_down_s": 0.25, "block_len": 256}
QUIET_SAFETY = {"stuck_s": 1e4, "watchdog_missed": 10**6}


def _eperm(*_a, **_k):
    raise OSError(errno.EPERM, os.strerror(errno.EPERM))


@pytest.fixture
def refused(monkeypatch):
    """A system that refuses affinity, SCHED_FIFO and memory locking."""
    monkeypatch.setattr(os, "sched_setaffinity", _eperm)
    monkeypatch.setattr(os, "sched_setscheduler", _eperm)
    monkeypatch.setattr(rt, "_mlockall", _eperm)


def test_refusals_are_reported_in_one_line_and_nothing_is_left_changed(refused):
    before = (os.sched_getaffinity(0), os.sched_getscheduler(0), gc.isenabled())
    with rt.realtime(rt.RealtimeRequest()) as grant:
        assert grant.cpu is None and not grant.fifo and not grant.memory_locked
        assert grant.gc_off and not gc.isenabled()
        msg = grant.message()
        assert "\n" not in msg and msg.startswith("realtime: the system refused")
        for what in ("CPU affinity", "SCHED_FIFO", "locking memory"):
            assert what in msg
        assert msg.endswith("running with no gc only")
    assert (os.sched_getaffinity(0), os.sched_getscheduler(0), gc.isenabled()) == before


def test_what_is_granted_is_undone_on_exit():
    before_aff, before_pol = os.sched_getaffinity(0), os.sched_getscheduler(0)
    with rt.realtime(rt.RealtimeRequest(lock_memory=False)) as grant:
        if grant.cpu is not None:
            assert os.sched_getaffinity(0) == {grant.cpu}
        if grant.fifo:
            assert os.sched_getscheduler(0) == os.SCHED_FIFO
    assert os.sched_getaffinity(0) == before_aff and os.sched_getscheduler(0) == before_pol


def test_wait_until_returns_at_or_after_the_deadline_sleeping_or_spinning():
    import time

    for spin in (-1, 100_000):
        t = time.perf_counter_ns() + 2_000_000
        got = rt.wait_until(t, spin)
        assert got >= t


def test_a_refused_realtime_run_is_a_plain_paced_run_with_the_reason_recorded(refused, tmp_path):
    cfg = linear_config("uniaxial", quiet=True, run=SHORT, safety=QUIET_SAFETY)
    with RTHSSession(cfg) as s:
        plain = s.run(tmp_path / "plain.h5", duration_s=1.0, paced=True, signals=False)
    with RTHSSession(cfg) as s:
        rtr = s.run(tmp_path / "rt.h5", duration_s=1.0, paced=True, signals=False,
                    realtime=True)  # fmt: skip
    assert not rtr.outcome.aborted
    info = rtr.outcome.extra["realtime"]
    assert info["sched_fifo_priority"] is None and len(info["refused"]) == 3
    a, b = read_run(plain.record), read_run(rtr.record)
    events = [e for e in b.events if e["kind"] == "realtime"]
    assert len(events) == 1 and "refused" in events[0]["message"]
    for name in a.channel_names:
        if name != "lateness_us":
            np.testing.assert_allclose(b.channel(name), a.channel(name), rtol=1e-9, atol=0)
