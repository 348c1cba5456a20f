"""The two clocks, the pre-run gate and the instability detector, and a crash mid-run.

Oracles: the offline clock (virtual lab inlined in compiled code) against the paced clock
(per-sample exchange) on the same noiseless lab and drive; the detector's envelope
recomputed from the record; a killed run against a fresh deterministic rerun.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from rtloop_helpers import ACTS, PATHS, kill_child, linear_config

from rths.errors import StabilityError
from rths.io.records import read_run
from rths.rtloop.session import RTHSSession

pytestmark = pytest.mark.exclusive  # paced clocks / sockets / signals: tests/conftest.py

FS = 1024.0
SHORT = {"ramp_up_s": 0.5, "ramp_down_s": 0.25, "block_len": 256}
# the noiseless lab reads exact zeros on the quiet (y) channels: no stuck detector there
QUIET_SAFETY = {"stuck_s": 1e4, "watchdog_missed": 10**6}


@pytest.mark.parametrize("kind", ["uniaxial", "6dof"])
def test_offline_and_paced_clocks_record_the_same_run(tmp_path, kind):
    cfg = linear_config(kind, quiet=True, run=SHORT, safety=QUIET_SAFETY)
    off = RTHSSession(cfg).run(tmp_path / "off.h5", duration_s=1.5)
    pac = RTHSSession(cfg).run(tmp_path / "pac.h5", duration_s=1.5, paced=True)
    a, b = read_run(off.record), read_run(pac.record)
    assert not off.outcome.aborted and not pac.outcome.aborted
    assert a.channel_names == b.channel_names and a.n_samples == b.n_samples
    assert a.n_samples == off.outcome.n_samples == round(2.25 * FS) + 1
    np.testing.assert_array_equal(off.drive, pac.drive)
    for name in a.channel_names:
        if name == "lateness_us":
            continue
        x, y = a.channel(name), b.channel(name)
        scale = max(np.abs(x).max(), 1e-300)
        err = np.abs(x - y).max() / scale
        assert err <= 1e-9, f"{name}: relative difference {err:.3g}"
    assert np.abs(a.channel("num_G1x")).max() > 1.0  # the test did excite the structure
    assert np.all(a.channel("lateness_us") == 0.0)


@pytest.mark.parametrize("kind", ["uniaxial", "6dof"])
def test_uncompensated_hydraulic_table_is_refused_then_aborts_when_forced(tmp_path, kind):
    s = RTHSSession(PATHS[kind])
    assert s.backend.rig.mode == "hydraulic"
    gate = s.gate()
    assert not gate.stable and gate.spectral_radius > 1.0
    path = tmp_path / "hyd.h5"
    with pytest.raises(StabilityError, match="unstable"):
        s.run(path, duration_s=20.0)
    assert not path.exists()  # nothing written, nothing moved

    res = s.run(path, duration_s=20.0, force=True)
    rec = read_run(path)
    out, setup = res.outcome, s.setup
    assert out.aborted and out.abort_reason == "instability detected"
    kinds = [e["kind"] for e in rec.events]
    assert kinds[:2] == ["start", "gate_overridden"] and kinds.count("abort") == 1
    abort = rec.events[kinds.index("abort")]
    assert abort["message"] == "instability detected"
    assert not any(
        e["message"] in ("command past stroke limit", "measured stroke limit") for e in rec.events
    )
    k = round(abort["time_s"] * FS)
    n_down = round(s.config.run.ramp_down_s * FS)
    assert rec.complete and rec.n_samples == out.n_samples == k + n_down + 1
    assert np.all(np.isfinite(rec.data))
    assert rec.channel("mode")[-1] == 3
    cmd = np.column_stack([rec.channel(f"cmd_{a}") for a in setup.actuators])
    assert np.all(cmd[-1] == 0.0)
    assert np.all(np.abs(cmd).max(axis=0) < setup.stroke)  # caught well before the stroke
    # independent check of the detector: EWMA of x_d² against the limit
    xd = np.column_stack([rec.channel(f"xd_{a}") for a in setup.actuators])[: k + 1]
    alpha, env = setup.env_alpha, np.zeros(setup.n_act)
    first = None
    for t in range(xd.shape[0]):
        env = alpha * env + (1 - alpha) * xd[t] ** 2
        if np.any(env > setup.env_limit**2):
            first = t
            break
    assert first is not None
    assert abs(k - first) <= round(0.1 * FS)
    assert k == first  # the detector fires on the first sample over its limit
    assert out.abort_channel == setup.actuators[int(np.argmax(env > setup.env_limit**2))]


def test_gate_agrees_with_the_running_loop(tmp_path):
    fast = RTHSSession(linear_config("6dof", safety={"watchdog_missed": 10**6}))
    assert fast.gate().stable
    res = fast.run(tmp_path / "fast.h5", duration_s=20.0)
    assert not res.outcome.aborted
    assert read_run(res.record).n_samples == round(23 * FS) + 1

    # 30 ms of pure delay in every actuator: the loop the gate sees has a pole outside the
    # unit circle, and the real loop grows until the detector stops it
    slow = RTHSSession(linear_config("6dof", delay_s=0.03))
    assert slow.backend.io_delay == 1 + round(0.03 * FS)
    gate = slow.gate()
    assert not gate.stable and gate.spectral_radius > 1.0
    with pytest.raises(StabilityError):
        slow.run(tmp_path / "slow.h5", duration_s=20.0)
    forced = slow.run(tmp_path / "slow.h5", duration_s=20.0, force=True)
    assert forced.outcome.aborted and forced.outcome.abort_reason == "instability detected"
    assert [e["kind"] for e in read_run(forced.record).events][:2] == ["start", "gate_overridden"]


def _linear_toml(path: Path) -> Path:
    """The 6-DOF example with the fast, noiseless linear lab, as a file for the child."""
    wn = 2 * np.pi * 300.0
    lines = [PATHS["6dof"].read_text(encoding="utf-8"), 'actuator_model = "linear"']
    for a in ACTS["6dof"]:
        lines += [
            f"[lab.linear.{a}]",
            f"num = [{wn**2!r}]",
            f"den = [1.0, {1.4 * wn!r}, {wn**2!r}]",
        ]
    for ch, rng in (("lvdt", 0.1016), ("force", 2224.0), ("command", 0.1016)):
        lines += [f"[lab.converters.{ch}]", f"range = {rng}", "noise = 0.0"]
    lines += ["[run.safety]", "stuck_s = 10000.0", "watchdog_missed = 1000000"]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


@pytest.mark.slow
def test_a_killed_run_keeps_everything_but_the_last_block(tmp_path):
    cfg_path = _linear_toml(tmp_path / "linear.toml")
    record = tmp_path / "killed.h5"
    ctx = mp.get_context("spawn")
    pushed = ctx.Value("q", 0)
    duration = 20.0
    child = ctx.Process(
        target=kill_child, args=(str(cfg_path), str(record), pushed, duration, 0.05)
    )
    child.start()
    try:
        deadline = time.monotonic() + 120
        while pushed.value < 4 * 1024:
            assert child.is_alive() and time.monotonic() < deadline, "child never got going"
            time.sleep(0.005)
        os.kill(child.pid, signal.SIGKILL)
        child.join(30)
        done = pushed.value
    finally:
        if child.is_alive():
            child.kill()
            child.join()
    assert child.exitcode == -signal.SIGKILL
    # the writer notices its producer died, writes what is in the ring and closes the file
    deadline = time.monotonic() + 60
    while True:
        rec = read_run(record)
        if rec.end_reason != "running" or time.monotonic() > deadline:
            break
        time.sleep(0.1)
    assert not rec.complete and rec.end_reason == "producer process died"
    shm = Path("/dev/shm")
    if shm.is_dir():
        deadline = time.monotonic() + 10
        while list(shm.glob(f"rths_{child.pid}_*")) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not list(shm.glob(f"rths_{child.pid}_*")), "ring left behind"
    # every block push returned from is there; at most the one in flight is missing
    block = 1024
    assert done <= rec.n_samples <= done + block
    assert rec.n_samples % block == 0
    assert np.all(np.isfinite(rec.data))
    assert rec.events[0]["kind"] == "start"
    # and it is the same test as a fresh, deterministic rerun
    fresh = RTHSSession(cfg_path).run(tmp_path / "fresh.h5", duration_s=duration)
    ref = read_run(fresh.record)
    n = rec.n_samples
    np.testing.assert_array_equal(rec.data, ref.data[:n])
    assert rec.config_text == ref.config_text
