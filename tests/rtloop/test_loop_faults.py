"""Faults injected into paced RTHS runs: every one ends in a logged abort and a ramp to zero.

A linear virtual lab with fast actuators (300 Hz, ζ = 0.7) keeps the uncompensated loop
stable, so each run would finish cleanly without its fault. For each fault the record is the
oracle: the abort sample and channel are recomputed from the recorded signals, the
ramp-down is checked against the kernel's cosine from the last command sent, and nothing
may be missing or non-finite except the injected values.
"""

from __future__ import annotations

import numpy as np
import pytest
from rtloop_helpers import DyingBackend, Proxy, SlowBackend, check_abort, linear_config

from rths.io.records import read_run
from rths.rtloop.session import RTHSSession

pytestmark = pytest.mark.exclusive  # paced clocks / sockets / signals: tests/conftest.py

FS = 1024.0
RUN = {"ramp_up_s": 0.5, "ramp_down_s": 0.25, "block_len": 256}
DURATION = 1.0
K0 = 600  # the fault starts here (after the 0.5 s ramp-up)
# watchdog off unless tested: a shared CI box may miss a deadline or two
NO_WATCHDOG = {"watchdog_missed": 10**6}


def _session(**safety) -> RTHSSession:
    return RTHSSession(linear_config("6dof", run=RUN, safety={**NO_WATCHDOG, **safety}))


def _run(session, path, **kw):
    res = session.run(path, duration_s=DURATION, paced=True, **kw)
    return res, read_run(path)


def test_nan_on_a_force_channel(tmp_path):
    s = _session()
    j = s.backend.output_index("S2x")

    def fault(k, y):
        if k >= K0:
            y = y.copy()
            y[j] = np.nan
        return y

    res, rec = _run(s, tmp_path / "nan.h5", fault=fault)
    mask = np.zeros_like(rec.data, bool)
    mask[K0:, rec.channel_names.index("S2x")] = True
    k = check_abort(res, rec, s.setup, "non-finite force", "S2x", "S2x", mask)
    assert k == K0  # caught on the sample it arrives


def test_stuck_force_sensor(tmp_path):
    s = _session()  # default stuck_s = 0.25 s; the lab's converter noise keeps live channels moving
    j = s.backend.output_index("S1x")
    held = {}

    def fault(k, y):
        if k >= K0:
            y = y.copy()
            y[j] = held.setdefault("v", y[j])
        return y

    res, rec = _run(s, tmp_path / "stuck.h5", fault=fault)
    k = check_abort(res, rec, s.setup, "force sensor stuck", "S1x", "S1x")
    n_stuck = s.setup.n_stuck
    assert n_stuck == round(0.25 * FS)
    # independent oracle: first sample ending n_stuck repeats on any force channel
    F = np.column_stack([rec.channel(n) for n in s.setup.force_names])[: k + 1]
    same = F[1:] == F[:-1]
    run = np.zeros(F.shape[1], int)
    first = None
    for t in range(1, F.shape[0]):
        run = np.where(same[t - 1], run + 1, 0)
        if first is None and run.max() >= n_stuck:
            first = (t, s.setup.force_names[int(np.argmax(run >= n_stuck))])
    assert first == (k, "S1x")
    assert K0 < k <= K0 + n_stuck  # within stuck_s + a sample of the fault


def test_command_past_the_stroke_limit(tmp_path):
    s = _session(stroke_fraction=0.02)
    setup = s.setup
    wrapped = {}

    def wrap(b):
        wrapped["p"] = Proxy(b)
        return wrapped["p"]

    res, rec = _run(s, tmp_path / "stroke.h5", backend_wrapper=wrap)
    # oracle: without a compensator u = x_d; the first desired displacement past the limit
    xd = np.column_stack([rec.channel(f"xd_{a}") for a in setup.actuators])
    over = np.abs(xd) > setup.stroke
    k_ref = int(np.argmax(over.any(axis=1)))
    a_ref = setup.actuators[int(np.argmax(over[k_ref]))]
    k = check_abort(res, rec, setup, "command past stroke limit", a_ref, f"cmd_{a_ref}")
    assert k == k_ref
    assert res.outcome.clamped >= 1
    # the command sent never exceeds the (reduced) stroke: in the record and at the backend
    cmd = np.column_stack([rec.channel(f"cmd_{a}") for a in setup.actuators])
    assert np.all(np.abs(cmd) <= setup.stroke)
    sent = np.array(wrapped["p"].written)[:, : setup.n_act]
    assert sent.shape[0] == rec.n_samples
    assert np.all(np.abs(sent) <= setup.stroke)
    np.testing.assert_array_equal(sent, cmd)


def test_backend_stops_answering(tmp_path):
    s = _session()
    wrapped = {}

    def wrap(b):
        wrapped["p"] = DyingBackend(b, K0)
        return wrapped["p"]

    res, rec = _run(s, tmp_path / "dead.h5", backend_wrapper=wrap)
    names = rec.channel_names
    mask = np.zeros_like(rec.data, bool)
    meas = [names.index(n) for n in s.setup.force_names]
    meas += [names.index(f"lvdt_{a}") for a in s.setup.actuators]
    mask[np.ix_(np.arange(K0, rec.n_samples), meas)] = True  # no answer: NaN measurements
    k = check_abort(res, rec, s.setup, "backend stopped answering", None, "", mask)
    assert k == K0
    backend_events = [e for e in rec.events if e["kind"] == "backend"]
    assert len(backend_events) == 1
    assert backend_events[0]["time_s"] == pytest.approx(K0 / FS)
    assert "no answer from the rig" in backend_events[0]["message"]
    assert len(wrapped["p"].written) == K0  # nothing written once the rig stopped answering


def test_deadline_watchdog(tmp_path):
    missed = 3
    s = _session(watchdog_missed=missed)

    res, rec = _run(s, tmp_path / "late.h5", backend_wrapper=lambda b: SlowBackend(b, K0, 6, 3e-3))
    lat = rec.channel("lateness_us")
    miss = lat * 1e3 > round(1e9 / FS)
    # oracle: the outcome counts exactly the recorded misses; the abort is the first sample
    # that completes `missed` consecutive misses
    assert res.outcome.overruns == int(miss.sum()) >= missed
    run = np.convolve(miss.astype(int), np.ones(missed, int))[: miss.size]
    k_ref = int(np.argmax(run >= missed))
    # (a busy machine may trip the watchdog earlier than the injected stalls: the oracle
    # still holds)
    k = check_abort(res, rec, s.setup, "deadline watchdog", None, "", moving=False)
    assert k == k_ref


def test_a_slow_first_exchange_does_not_trip_the_watchdog(tmp_path):
    """The first exchange loads compiled code (and a rig may need time to answer once):
    the schedule starts after it, so it costs no deadlines."""
    s = _session(watchdog_missed=50)
    res, rec = _run(s, tmp_path / "first.h5", backend_wrapper=lambda b: SlowBackend(b, 0, 1, 0.5))
    assert not res.outcome.aborted, res.outcome.abort_reason
    assert rec.complete and rec.n_samples == res.outcome.n_samples
    assert rec.channel("mode")[-1] == 3


def test_a_quiet_channel_below_one_converter_step_is_not_stuck(tmp_path):
    """Noise-free converters: the y forces of an x-only test read exactly 0 all run long;
    they never changed, so the stuck detector must not call them stuck."""
    from rths.io.records import read_run
    from rths.rtloop.session import RTHSSession

    cfg = linear_config("6dof", quiet=True, run={"ramp_up_s": 0.5, "ramp_down_s": 0.2})
    result = RTHSSession(cfg).run(tmp_path / "quiet.h5", duration_s=2.0)
    assert not result.outcome.aborted
    rec = read_run(tmp_path / "quiet.h5")
    assert np.all(rec.channel("S1y") == 0.0)  # the quiet channel really is constant
    assert rec.n_samples / rec.fs > 2 * cfg.run.safety.stuck_s
