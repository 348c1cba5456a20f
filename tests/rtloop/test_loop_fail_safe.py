"""The loop fails safe on faults from outside the compiled step.

In-process: a backend that raises a non-rths exception (``TimeoutError``, ``OSError``, ...)
on read or write; a recorder whose ``push`` raises ``RecordingOverrun`` (ring full) or
``RecorderLost`` (writer gone; the contract of the run-record engineer: later calls keep
data in memory, ``close()`` salvages) — tested with a fake recorder; an operator's
SIGINT/SIGTERM/SIGHUP sent to this process during the run, and a second SIGINT during
the ramp-down. Each must end with the table ramped to neutral (the record's last command
rows follow the kernel's cosine from the last command sent to exactly 0, mode 3), the
reason logged, the backend closed, the signal handlers restored.

Oracles: the recorded columns themselves (abort sample recomputed from the events and the
push count, ramp recomputed from the last command), and the fault's own bookkeeping (the
number of calls before it struck).
"""

from __future__ import annotations

import os
import signal
import threading
from typing import ClassVar

import numpy as np
import pytest
from rtloop_helpers import RaisingBackend, check_abort, check_ramp, linear_config

import rths.io.records as records_module
import rths.rtloop.session as session_module
from rths.errors import RecordingError
from rths.io.records import RecordingOverrun, read_run
from rths.rtloop.faults import AbortRequest, operator_abort_signals
from rths.rtloop.session import RTHSSession

pytestmark = pytest.mark.exclusive  # paced clocks / sockets / signals: tests/conftest.py

FS = 1024.0
BLOCK = 256
RUN = {"ramp_up_s": 0.5, "ramp_down_s": 0.25, "block_len": BLOCK}
N_DOWN = round(0.25 * FS)
K0 = 600
SAFETY = {"watchdog_missed": 10**6}


def _session(run=None) -> RTHSSession:
    return RTHSSession(linear_config("6dof", run=run or RUN, safety=SAFETY))


# -- a backend that raises anything ---------------------------------------------------------


@pytest.mark.parametrize(
    ("exc", "where"),
    [
        (TimeoutError("timed out"), "read"),
        (OSError(104, "Connection reset by peer"), "read"),
        (ValueError("bad frame"), "write"),
    ],
    ids=["TimeoutError-read", "OSError-read", "ValueError-write"],
)
def test_any_backend_exception_ramps_down_and_closes_the_backend(tmp_path, exc, where):
    s = _session()
    wrapped = {}

    def wrap(b):
        wrapped["p"] = RaisingBackend(b, K0, exc, where)
        return wrapped["p"]

    res = s.run(tmp_path / "b.h5", duration_s=1.0, paced=True, backend_wrapper=wrap)
    rec = read_run(tmp_path / "b.h5")
    names = rec.channel_names
    # no more answers: the measurements are NaN from the first tick without a read
    first_dead = K0 if where == "read" else K0 + 1
    mask = np.zeros_like(rec.data, bool)
    meas = [names.index(n) for n in s.setup.force_names]
    meas += [names.index(f"lvdt_{a}") for a in s.setup.actuators]
    mask[np.ix_(np.arange(first_dead, rec.n_samples), meas)] = True
    k = check_abort(res, rec, s.setup, "backend stopped answering", None, "", mask, n_down=N_DOWN)
    # a failed read aborts at its own tick, a failed write at the next one
    assert k == first_dead
    backend_events = [e for e in rec.events if e["kind"] == "backend"]
    assert len(backend_events) == 1
    assert backend_events[0]["message"] == f"{type(exc).__name__}: {exc}"
    assert res.outcome.abort_kind == "backend"
    assert res.outcome.extra["backend_error"] == f"{type(exc).__name__}: {exc}"
    p = wrapped["p"]
    assert p.closed >= 1 and not s.backend.is_open  # closed on this path too
    # nothing more went to the backend once it failed
    assert len(p.written) == K0


# -- a recorder that fails ------------------------------------------------------------------


# the run-record branch's RecorderLost (its contract: raised once, by the first push or
# event after the writer died; that call's data and all later data are kept); before that
# branch is merged, a stand-in of the same shape
RecorderLost = getattr(records_module, "RecorderLost", None)
HAVE_RECORDER_LOST = RecorderLost is not None
if RecorderLost is None:

    class RecorderLost(RecordingError):
        """Stand-in for ``rths.io.records.RecorderLost``."""


class FakeRecorder:
    """In-memory stand-in for :class:`rths.io.records.RunRecorder` (same calls).

    ``push`` raises ``exc`` on push number ``fail_at`` (0-based): a ``RecorderLost``
    keeps that block and every later one (the writer is gone, the data is kept), a
    ``RecordingOverrun`` drops it and takes the later ones (the ring drained).
    ``close_raises`` makes ``close`` raise like a recorder that cannot salvage its file.
    """

    instances: ClassVar[list[FakeRecorder]] = []
    fail_at = 3
    exc: RecordingError = RecordingOverrun("recording ring full: block dropped")
    close_raises = False

    def __init__(self, path, channels, fs, **kw):
        self.path, self.channels, self.fs = path, channels, fs
        self.blocks: list[np.ndarray] = []
        self.events: list[tuple] = []
        self.pushes = 0
        self.summary = None
        self.closed = False
        FakeRecorder.instances.append(self)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.closed = True

    def push(self, block):
        n = self.pushes
        self.pushes += 1
        if n == self.fail_at:
            lost = isinstance(self.exc, RecorderLost)
            if lost:
                self.blocks.append(np.array(block))
            self.dropped = 0 if lost else block.shape[0]
            raise self.exc
        self.blocks.append(np.array(block))

    def event(self, time_s, kind, message, channel=""):
        self.events.append((time_s, kind, message, channel))

    def close(self, summary=None):
        self.closed = True
        self.summary = summary
        if self.close_raises:
            raise RecordingError("the writer process stopped; file salvaged as far as it got")
        return {}

    def column(self, name: str) -> np.ndarray:
        data = np.vstack(self.blocks)
        return data[:, [c.name for c in self.channels].index(name)]


@pytest.fixture
def fake_recorder(monkeypatch):
    FakeRecorder.instances = []
    monkeypatch.setattr(session_module, "RunRecorder", FakeRecorder)
    return FakeRecorder


@pytest.mark.parametrize("paced", [False, True], ids=["offline", "paced"])
@pytest.mark.parametrize(
    ("exc", "reason"),
    [
        (RecordingOverrun("recording ring full: block dropped (1 so far)"), "recording overrun"),
        (RecorderLost("the writer process died (exit code -9)"), "recorder lost"),
    ],
    ids=["overrun", "lost"],
)
def test_a_failing_recorder_aborts_within_one_block(fake_recorder, monkeypatch, exc, reason, paced):
    monkeypatch.setattr(FakeRecorder, "exc", exc)
    monkeypatch.setattr(FakeRecorder, "fail_at", 3)
    s = _session()
    res = s.run("fake.h5", duration_s=4.0, paced=paced)
    (rec,) = fake_recorder.instances
    out = res.outcome
    assert out.aborted and out.abort_reason == reason and out.abort_kind == "recorder"
    # the push of block 3 failed: the abort starts right after that block
    k = 4 * BLOCK
    assert round(out.abort_time_s * FS) == k
    # an overrun drops the failed block; a lost writer's recorder keeps it; everything
    # else is there, up to the end of the ramp
    lost = isinstance(exc, RecorderLost)
    assert rec.dropped == (0 if lost else BLOCK)
    kept = sum(b.shape[0] for b in rec.blocks)
    assert kept + rec.dropped == out.n_samples == k + N_DOWN + 1
    # the rows from the abort on: the ramp from the last command the loop sent (the last
    # row of the failed block) to exactly 0, along the kernel's cosine, then stopped
    first = k if lost else 3 * BLOCK  # row of sample k among the kept rows
    mode = rec.column("mode")[first:]
    ramp = np.column_stack([rec.column(f"cmd_{a}")[first:] for a in s.setup.actuators])
    assert ramp.shape[0] == N_DOWN + 1
    assert np.all(mode[:-1] == 2) and mode[-1] == 3
    shape = 0.5 * (1 + np.cos(np.pi * np.arange(N_DOWN + 1) / N_DOWN))
    np.testing.assert_allclose(ramp, ramp[0] * shape[:, None], rtol=1e-12, atol=1e-18)
    assert np.all(ramp[-1] == 0.0) and np.abs(ramp[0]).max() > 1e-5
    if lost:  # the kept failed block ends with the command the ramp starts from
        last = np.array([rec.column(f"cmd_{a}")[k - 1] for a in s.setup.actuators])
        np.testing.assert_array_equal(ramp[0], last)
    # and before it, the run as it was: modes 0, commands moving
    assert np.all(rec.column("mode")[: 3 * BLOCK] == 0)
    kinds = [e[1] for e in rec.events]
    assert kinds.count("recorder") == 1 and kinds.count("abort") == 1
    recorder_event = rec.events[kinds.index("recorder")]
    assert recorder_event[0] == pytest.approx(k / FS)
    assert type(exc).__name__ in recorder_event[2] and exc.message in recorder_event[2]
    assert rec.events[kinds.index("abort")][2] == reason
    assert rec.events[-1][1] == "stop" and rec.events[-1][2] == f"aborted: {reason}"
    assert rec.closed and rec.summary["aborted"] and rec.summary["abort_kind"] == "recorder"
    assert rec.summary["recorder_error"].startswith(type(exc).__name__)
    assert not s.backend.is_open


@pytest.mark.skipif(not HAVE_RECORDER_LOST, reason="needs the run-record branch (RecorderLost)")
@pytest.mark.parametrize("paced", [False, True], ids=["offline", "paced"])
def test_killing_the_writer_aborts_within_one_block_and_the_record_is_salvaged(
    tmp_path, monkeypatch, paced
):
    """The real recorder: its writer process is SIGKILLed after block 3 of the run."""
    import time

    import h5py

    started = []

    class SpyRecorder(records_module.RunRecorder):
        def start(self):
            started.append(self)
            return super().start()

    monkeypatch.setattr(session_module, "RunRecorder", SpyRecorder)

    def progress(stage, done, total):
        if done == 3 * BLOCK:
            pid = started[0].writer_pid
            os.kill(pid, signal.SIGKILL)
            time.sleep(0.5)  # dead by now; the next push is the first to see it

    s = _session()
    path = tmp_path / "killed.h5"
    res = s.run(path, duration_s=4.0, paced=paced, progress=progress)
    out = res.outcome
    assert out.aborted and out.abort_reason == "recorder lost"
    k = round(out.abort_time_s * FS)
    assert k == 4 * BLOCK  # the push of block 4 raised; the abort starts with block 5
    with h5py.File(path, "r") as f:  # salvaged: plain h5py opens it
        names = [n.decode() if isinstance(n, bytes) else n for n in f["channels"]["name"]]
        data = f["signals"][()]
        assert not bool(f.attrs["complete"])
    assert data.shape[0] == out.n_samples == k + N_DOWN + 1  # every sample, none lost
    assert np.all(np.isfinite(data))
    cmds = np.column_stack([data[:, names.index(f"cmd_{a}")] for a in s.setup.actuators])
    check_ramp(data[:, names.index("mode")], cmds, k, N_DOWN)
    rec = read_run(path)
    assert "lost" in rec.end_reason
    kinds = [e["kind"] for e in rec.events]
    assert "recorder" in kinds and kinds.count("abort") == 1
    assert not s.backend.is_open


def test_a_record_that_cannot_be_closed_after_losing_its_writer_is_reported(
    fake_recorder, monkeypatch
):
    monkeypatch.setattr(FakeRecorder, "exc", RecorderLost("writer gone"))
    monkeypatch.setattr(FakeRecorder, "close_raises", True)
    s = _session()
    res = s.run("fake.h5", duration_s=2.0)
    assert res.outcome.abort_reason == "recorder lost"
    assert "salvaged" in res.record_error
    assert res.summary()["record_error"] == res.record_error
    assert not s.backend.is_open


def test_a_recorder_failing_for_another_reason_is_not_hidden(fake_recorder, monkeypatch):
    """close() failing on a run the recorder did not abort is an error for the caller."""
    monkeypatch.setattr(FakeRecorder, "fail_at", 10**9)
    monkeypatch.setattr(FakeRecorder, "close_raises", True)
    s = _session()
    with pytest.raises(RecordingError, match="writer process stopped"):
        s.run("fake.h5", duration_s=1.0)
    assert not s.backend.is_open


# -- an operator's signals --------------------------------------------------------------------


def _signal_at_block(sig, block: int, again_at: int | None = None):
    """A progress callback that sends ``sig`` to this process after block ``block`` (and
    SIGINT again after ``again_at``)."""
    seen = {"n": 0, "k": None}

    def progress(stage, done, total):
        seen["n"] += 1
        if seen["n"] == block:
            seen["k"] = done
            os.kill(os.getpid(), sig)
        if again_at is not None and seen["n"] == again_at:
            os.kill(os.getpid(), signal.SIGINT)

    return progress, seen


SIGNALS = [("SIGINT", "operator interrupt"), ("SIGTERM", "terminated")]
if hasattr(signal, "SIGHUP"):
    SIGNALS.append(("SIGHUP", "hang-up"))


@pytest.mark.parametrize("paced", [False, True], ids=["offline", "paced"])
@pytest.mark.parametrize(("name", "reason"), SIGNALS, ids=[s[0] for s in SIGNALS])
def test_an_operator_signal_aborts_the_run_and_the_handlers_come_back(
    tmp_path, name, reason, paced
):
    sig = signal.Signals[name]
    before = signal.getsignal(sig)
    s = _session()
    progress, seen = _signal_at_block(sig, 3)
    res = s.run(tmp_path / "op.h5", duration_s=4.0, paced=paced, progress=progress)
    assert signal.getsignal(sig) is before
    rec = read_run(tmp_path / "op.h5")
    k = check_abort(res, rec, s.setup, reason, None, "", n_down=N_DOWN)
    # the signal came after block 3: the abort starts with the next sample (paced) or
    # block (offline) — here both are sample 3 * BLOCK
    assert seen["k"] == 3 * BLOCK and k == 3 * BLOCK
    assert res.outcome.signal == name and res.outcome.abort_kind == "operator"
    assert res.outcome.summary()["outcome"] == f"aborted: {reason} ({name})"
    ops = [e for e in rec.events if e["kind"] == "operator"]
    assert len(ops) == 1 and ops[0]["message"].startswith(f"{name}: the operator stops")
    assert rec.events[-1]["message"] == f"aborted: {reason} ({name})"
    assert rec.summary["signal"] == name and rec.summary["abort_reason"] == reason
    assert not s.backend.is_open


def test_a_second_interrupt_during_the_ramp_down_does_not_skip_it(tmp_path):
    s = _session(run={"ramp_up_s": 0.5, "ramp_down_s": 1.0, "block_len": BLOCK})
    n_down = round(1.0 * FS)
    progress, _ = _signal_at_block(signal.SIGINT, 3, again_at=5)
    res = s.run(tmp_path / "two.h5", duration_s=4.0, paced=True, progress=progress)
    rec = read_run(tmp_path / "two.h5")
    k = check_abort(res, rec, s.setup, "operator interrupt", None, "", n_down=n_down)
    assert k == 3 * BLOCK
    ops = [e for e in rec.events if e["kind"] == "operator"]
    assert [e["message"][:6] for e in ops] == ["SIGINT", "SIGINT"]
    assert "again" in ops[1]["message"] and ops[1]["time_s"] == pytest.approx(5 * BLOCK / FS)
    assert res.outcome.extra["signals"] == ["SIGINT", "SIGINT"]


def test_the_handlers_are_installed_only_in_the_main_thread():
    before = signal.getsignal(signal.SIGINT)
    seen = {}

    def worker():
        with operator_abort_signals(AbortRequest()) as req:
            seen["handler"] = signal.getsignal(signal.SIGINT)
            seen["req"] = req

    t = threading.Thread(target=worker)
    t.start()
    t.join()
    assert seen["handler"] is before and seen["req"].code == 0
    with operator_abort_signals(AbortRequest()) as req:
        assert signal.getsignal(signal.SIGINT) is not before
        os.kill(os.getpid(), signal.SIGINT)  # handled: no KeyboardInterrupt
        os.kill(os.getpid(), signal.SIGTERM)
    assert signal.getsignal(signal.SIGINT) is before
    assert req.signals == [signal.SIGINT, signal.SIGTERM] and req.code == 13
    assert req.unlogged() == [signal.SIGINT, signal.SIGTERM] and req.unlogged() == []


def test_check_ramp_rejects_a_cut_ramp():
    """The ramp oracle itself: a ramp that jumps to zero early fails it."""
    n_down, k = 8, 5
    cmds = np.ones((k + n_down + 1, 2))
    i = np.arange(n_down + 1)
    cmds[k:] = 0.5 * (1 + np.cos(np.pi * i / n_down))[:, None]
    mode = np.r_[np.zeros(k), np.full(n_down, 2.0), 3.0]
    check_ramp(mode, cmds, k, n_down)
    cut = cmds.copy()
    cut[k + 3 :] = 0.0
    with pytest.raises(AssertionError):
        check_ramp(mode, cut, k, n_down)
