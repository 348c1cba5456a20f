"""The controller rides through a late host: a missed tick applies a command extrapolated
from the last ones received (``docs/protocol.md``, "A session"), not the held one.

Oracles: the analytic sine the host streams (the command answering sample ``s`` is
``A sin(ω s)``), and the extrapolation's error bound computed here from Taylor's remainder
with weights from ``numpy.polyfit`` (a second implementation of the least-squares fit):
``|û − u| ≤ A ω^(p+1)/(p+1)! Σ |w_i| |s_i − s|^(p+1)``. The held command's step
``|u(s) − u(s_newest)|`` is the baseline the ride-through removes.
"""

from __future__ import annotations

import contextlib
import threading
import time

import numpy as np
import pytest
from udp_helpers import GappyHost, remainder_bound

from rths.lab.backend import Backend, Channel
from rths.lab.udp.predictor import CommandPredictor
from rths.lab.udp.protocol import CONTROLLER_COUNTERS, Status
from rths.lab.udp.server import LabServer, ServerSettings
from rths.transfer.kinematics import TableGeometry

pytestmark = pytest.mark.exclusive  # paced clocks / sockets / signals: tests/conftest.py

A, F_HZ = 0.01, 5.0  # m, Hz: the host's command


def _bound(offsets, target, order, omega):
    return remainder_bound(offsets, target, order, omega, A)


@contextlib.contextmanager
def _served(server):
    """The lab-server serving on its own thread while the block runs, stopped after it."""
    thread = threading.Thread(target=server.serve, daemon=True)
    thread.start()
    try:
        assert server.ready.wait(30)
        yield
    finally:
        server.stop()
        thread.join(10)


def _exchange(host, n: int):
    """``host.run(n)``, the host's socket closed whatever happens."""
    try:
        return host.run(n)
    finally:
        host.close()


@pytest.mark.parametrize("order,window", [(2, 16), (3, 16), (1, 8), (2, 3)])
def test_the_prediction_of_a_sine_is_within_its_remainder_bound(order, window):
    fs = 1024.0
    om = 2 * np.pi * F_HZ / fs  # rad per sample
    p = CommandPredictor(1, order=order, window=window, max_ticks=32)
    out = np.zeros(1)
    offsets = np.arange(100 - window, 100) - 99
    for phase in np.linspace(0, 2 * np.pi, 9):  # the newest command (s = 99) at phase
        p.reset()
        for s in range(100):
            p.received(s, np.array([A * np.sin(om * (s - 99) + phase)]))
        err, held = np.zeros(33), np.zeros(33)
        for h in range(1, 33):
            assert p.predict(99 + h, out)
            u = A * np.sin(om * h + phase)
            err[h] = abs(out[0] - u)
            assert err[h] <= _bound(offsets, h, order, om) * (1 + 1e-9) + 1e-15
            held[h] = abs(A * np.sin(phase) - u)
        if phase == 0:  # a zero crossing, where holding steps most: the baseline
            assert err[:11].max() < 0.1 * held[:11].max()
        assert not p.predict(99 + 33, out)  # past max_ticks: hold


def test_gaps_in_the_history_and_late_commands_use_their_own_sample_indices():
    om = 2 * np.pi * 5.0 / 1024.0
    p = CommandPredictor(2, order=2, window=6, max_ticks=8, limits=np.array([np.inf, 5e-3]))
    got = [0, 1, 2, 5, 6, 9]  # 3, 4, 7, 8 never came; 9 came late (after its tick)
    for s in got:
        p.received(s, A * np.array([np.cos(om * s), np.cos(om * s)]))
    p.received(7, np.array([1.0, 1.0]))  # older than the newest: ignored
    out = np.zeros(2)
    assert p.predict(12, out)
    offsets = np.array(got, float) - 9
    bound = _bound(offsets, 3, 2, om)
    assert abs(out[0] - A * np.cos(om * 12)) <= bound
    assert out[0] > 5e-3 and out[1] == 5e-3  # clipped at its limit
    p.reset()
    assert p.newest is None and not p.predict(13, out)
    q = CommandPredictor(1, order=2, window=16, max_ticks=0)  # ride-through off
    q.received(0, np.ones(1))
    assert not q.predict(1, out)


class RecordingTable(Backend):
    """A uniaxial rig whose LVDT reads the command it was given; it keeps every command
    the server applied, in tick order."""

    name = "recording"

    def __init__(self, fs: float, stall: tuple[int, float] | None = None):
        super().__init__()
        self._fs = fs
        self.applied: list[float] = []
        self._u = 0.0
        self._stall = stall  # (write number, seconds): the controller's process stalls

    inputs = property(lambda self: (Channel("X1", "m", "command", 0.0762),))
    outputs = property(lambda self: (Channel("X1", "m", "lvdt", 0.1016),))
    fs = property(lambda self: self._fs)
    io_delay = property(lambda self: 1)
    interface_height = property(lambda self: 0.0)

    @property
    def geometry(self):
        return TableGeometry(("X1",), np.zeros((1, 3)), np.array([[-1.0, 0, 0]]),
                             np.array([0.0762]), (0,))  # fmt: skip

    def step(self, inputs):
        self.write_sample(inputs)
        return self.read_sample()

    def write_sample(self, inputs):
        self._u = float(self.validate_inputs(inputs)[0])
        self.applied.append(self._u)
        if self._stall is not None and len(self.applied) == self._stall[0]:
            time.sleep(self._stall[1])

    def read_sample(self):
        return np.array([self._u])

    def end_exchange(self):
        pass


def test_the_lab_server_applies_the_extrapolated_command_on_missed_ticks():
    fs, n = 500.0, 700
    om = 2 * np.pi * 2.0 / fs  # 2 Hz: zero crossings every 125 samples
    settings = ServerSettings(watchdog_s=0.5, command_grace=0.9, truth=(), predict_ticks=32)
    rig = RecordingTable(fs)
    server = LabServer(rig, settings=settings)
    window = 8  # the default: 16 ms of samples
    assert server.table.ride_through == {"predict_ticks": 32, "order": 2, "window": window}
    silent = set(range(250, 257))  # a 7-sample stall at a zero crossing: never answered
    late = set(range(310, 322))  # 12 samples at a crest answered late, in one burst
    long = set(range(500, 540))  # 40 at a zero crossing: 32 predicted, then held
    with _served(server):
        rig.applied.clear()  # the server's priming exchange
        host = GappyHost(server.address[1], lambda s: [A * np.sin(om * s)],
                         silent=silent | long, late=late)  # fmt: skip
        got = _exchange(host, n)
    assert host.table["counters"] == list(CONTROLLER_COUNTERS)
    samples = [k for k, _, _ in got]
    assert samples == list(range(n))
    applied = np.array(rig.applied[:n])  # tick k applied the command answering k − 1
    status = np.array([st for _, st, _ in got])
    counters = dict(zip(CONTROLLER_COUNTERS, got[-1][2][-len(CONTROLLER_COUNTERS) :],
                        strict=True))  # fmt: skip
    missed = {k - 1 for k in range(1, n) if status[k] & Status.COMMAND_MISSED}
    planned = silent | late | long
    assert planned <= missed
    unplanned = missed - planned
    # a loaded machine misses a few more ticks (17 of 700 once, at load 5.7 on 2 cores)
    assert len(unplanned) <= 0.1 * n, f"the machine missed {sorted(unplanned)} too"
    # every planned gap: within the remainder bound of the fit of the commands before it
    checked = 0
    for gap in (silent, late, long):
        g0 = min(gap)
        if unplanned & {*range(g0 - window, g0), max(gap) + 1}:
            continue  # another gap in its history or at its end: a different fit (covered above)
        err, held = [], []
        for s in sorted(gap):
            h = s - (g0 - 1)
            u = A * np.sin(om * s)
            if h <= 32:
                assert status[s + 1] & Status.COMMAND_PREDICTED
                bound = _bound(np.arange(-window + 1, 1), h, 2, om)
                assert abs(applied[s + 1] - u) <= bound * (1 + 1e-6) + 1e-12, (s, h)
                err.append(abs(applied[s + 1] - u))
                held.append(abs(u - A * np.sin(om * (g0 - 1))))
            else:  # past predict_ticks: the last predicted command is held
                assert not status[s + 1] & Status.COMMAND_PREDICTED
                assert applied[s + 1] == applied[g0 + 32]
            checked += 1
        if g0 % 125 == 0:  # at a zero crossing holding steps most: the baseline
            assert max(err[:10]) < 0.1 * max(held[:10])
        # commands resume: the real one, exactly
        assert applied[max(gap) + 2] == A * np.sin(om * (max(gap) + 1))
    assert checked >= 7  # at least one planned gap undisturbed by the machine
    assert counters["commands_predicted"] == sum(
        1 for k in range(1, n) if status[k] & Status.COMMAND_PREDICTED
    )
    assert counters["commands_predicted"] >= 32 + 7 + 12
    assert counters["commands_missed"] >= counters["commands_predicted"] + 8
    assert counters["commands_late"] >= 12


def test_the_channel_table_says_which_counters_a_sample_carries():
    from rths.errors import BackendError
    from rths.lab.udp.protocol import BASE_COUNTERS, ChannelTable

    rig = RecordingTable(1024.0)
    d = ChannelTable.of_backend(rig).to_dict()
    assert d["counters"] == list(CONTROLLER_COUNTERS) and CONTROLLER_COUNTERS[:8] == BASE_COUNTERS
    assert ChannelTable.from_dict(d, "here").sample_values == 1 + 9
    del d["counters"]  # a controller of the first release: the eight base counters
    t = ChannelTable.from_dict(d, "here")
    assert t.counters == BASE_COUNTERS and t.sample_values == 1 + 8
    d["counters"] = ["commands_predicted", *BASE_COUNTERS]
    with pytest.raises(BackendError, match="must begin with"):
        ChannelTable.from_dict(d, "here")


def test_a_stall_of_the_controller_itself_is_not_the_hosts_silence():
    """The machine stalls both at once: the host answers sample 299 0.36 s late while the
    controller's own process stalls 0.35 s in tick 300. Its watchdog (0.1 s) counts the
    host's silence in its own ticks (a few here), not the 0.35 s of wall time since the
    last command (which tripped it before)."""
    fs, n = 500.0, 500
    rig = RecordingTable(fs, stall=(302, 0.35))  # write 302: tick 300 (priming, START first)
    server = LabServer(rig, settings=ServerSettings(truth=()))
    with _served(server):
        got = _exchange(GappyHost(server.address[1], lambda s: [1e-3], stall={299: 0.36}), n)
    counters = dict(zip(CONTROLLER_COUNTERS, got[-1][2][-len(CONTROLLER_COUNTERS) :],
                        strict=True))  # fmt: skip
    assert [k for k, _, _ in got] == list(range(n))
    assert not any(st & (Status.WATCHDOG | Status.RAMPING) for _, st, _ in got)
    assert counters["watchdog_trips"] == 0 and 2 <= counters["commands_missed"] < 50
    assert counters["lateness_max_us"] > 0.3e6  # the controller's own stall, seen
