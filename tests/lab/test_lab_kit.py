"""The C99 reference controller (``lab-kit/``), built with the system compiler, against the
Python host: the handshake, the exchange, the host's abort, the controller's own watchdog
and its ride-through of a late host.

Oracles: the exact zero-order-hold response of the kit's first-order table
(``x_k = u (1 − a^k)``, ``a = e^{−1/(fs τ)}``, which also gives back the command each tick
applied: ``u_k = (x_k − a x_{k−1})/(1 − a)``), the half-cosine ramp's end at zero, and for
the ride-through the analytic sine the host streams with the least-squares fit's remainder
bound (``udp_helpers.remainder_bound``).
"""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from rths.lab.udp import UdpBackend
from rths.lab.udp.protocol import Status

pytestmark = pytest.mark.exclusive  # paced clocks / sockets / signals: tests/conftest.py

KIT = Path(__file__).resolve().parents[2] / "lab-kit" / "rths_lab_controller.c"
FS, TAU = 1024.0, 0.005


@pytest.fixture(scope="module")
def controller_binary(tmp_path_factory):
    cc = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if cc is None:
        if os.environ.get("RTHS_REQUIRE_CC"):
            pytest.fail("no C compiler, and RTHS_REQUIRE_CC says the kit must be built")
        pytest.skip("no C compiler on this machine (.ci/run installs one)")
    exe = tmp_path_factory.mktemp("kit") / "rths_lab_controller"
    subprocess.run([cc, "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-o", str(exe),
                    str(KIT), "-lm"], check=True)  # fmt: skip
    return exe


class Kit:
    def __init__(self, exe, *extra: str):
        self.proc = subprocess.Popen([str(exe), "--port", "0", "--fs", str(FS), "--tau",
                                      str(TAU), "--watchdog", "0.1", "--ramp", "0.25", *extra],
                                     stdout=subprocess.PIPE, text=True)  # fmt: skip
        line = self.proc.stdout.readline()
        self.port = int(re.search(r"127\.0\.0\.1:(\d+)", line).group(1))
        self.lines = [line]
        threading.Thread(target=lambda: self.lines.extend(self.proc.stdout), daemon=True).start()

    def log(self):
        return "".join(self.lines)

    def stop(self):
        self.proc.terminate()
        self.proc.wait(10)


@pytest.fixture
def kit(controller_binary):
    k = Kit(controller_binary)
    yield k
    k.stop()


def test_the_kit_follows_the_exact_response_of_its_table(kit):
    b = UdpBackend(("127.0.0.1", kit.port)).open()
    try:
        assert b.fs == FS and [c.name for c in b.inputs] == ["X1"] and not b.payload
        u = 1e-3
        x = np.empty(512)
        for k in range(512):
            x[k] = b.read_sample()[0]
            b.write_sample(np.array([u]))
        b.end_exchange()
    finally:
        b.close()
    a = math.exp(-1.0 / (FS * TAU))
    np.testing.assert_allclose(x, u * (1 - a ** np.arange(512)), rtol=1e-12, atol=1e-18)


def test_the_hosts_abort_and_ramp_bring_the_kit_to_neutral(kit):
    b = UdpBackend(("127.0.0.1", kit.port)).open()
    try:
        for _ in range(64):
            b.read_sample()
            b.write_sample(np.array([1e-3]))
        r = b.ramp_to_neutral(np.array([1e-3]), duration_s=0.1)
        rest = b.run_block(np.zeros((51, 1))).outputs  # 50 ms = 10 τ at zero
        assert r.outputs.shape == (round(0.1 * FS), 1)
        assert abs(rest[-1, 0]) < 1e-3 * 1e-3  # at neutral (e^{-10} of where it was)
        b.abort("test")
    finally:
        b.close()
    assert "the host aborted" in kit.log()


def test_the_kit_ramps_to_neutral_on_its_own_when_the_host_goes_silent(kit):
    b = UdpBackend(("127.0.0.1", kit.port)).open()
    try:
        for _ in range(64):
            b.read_sample()
            b.write_sample(np.array([1e-3]))
        t0 = time.monotonic()
        while "watchdog" not in kit.log() and time.monotonic() < t0 + 2:
            time.sleep(0.005)  # the host is silent: no commands
        assert "watchdog" in kit.log()
        while "ramp done" not in kit.log() and time.monotonic() < t0 + 3:
            time.sleep(0.01)
        assert "ramp done" in kit.log()  # 0.1 s watchdog + 0.25 s ramp on its own clock
        assert time.monotonic() - t0 < 2.0
    finally:
        b.abort("silent")
        b.close()


def test_the_kit_rides_through_a_late_host_on_the_extrapolated_command(kit):
    from udp_helpers import GappyHost, remainder_bound

    A, om, n = 0.01, 2 * np.pi * 2.0 / FS, 700  # 2 Hz: zero crossings every 256 samples
    silent = set(range(256, 263))  # a 7-sample stall at a zero crossing
    long = set(range(512, 532))  # 20: 10 predicted (10 ms, the default), then held
    host = GappyHost(kit.port, lambda s: [A * np.sin(om * s)], silent=silent | long)
    try:
        got = host.run(n)
    finally:
        host.close()
    assert host.table["ride_through"] == {"predict_ticks": 10, "order": 2, "window": 16}
    assert [k for k, _, _ in got] == list(range(n))
    x = np.array([v[0] for _, _, v in got])
    status = np.array([st for _, st, _ in got])
    a = math.exp(-1.0 / (FS * TAU))
    applied = np.r_[np.nan, (x[1:] - a * x[:-1]) / (1 - a)]  # tick k applied the command of k-1
    missed = {k - 1 for k in range(1, n) if status[k] & Status.COMMAND_MISSED}
    assert silent | long <= missed
    unplanned = missed - silent - long
    assert len(unplanned) <= 35, f"the machine missed {sorted(unplanned)} too"
    counters = got[-1][2][1:]  # commands, missed, late, ..., predicted
    assert counters[8] == sum(1 for k in range(n) if status[k] & Status.COMMAND_PREDICTED)
    checked = 0
    for gap in (silent, long):
        g0 = min(gap)
        if unplanned & {*range(g0 - 16, g0), max(gap) + 1}:
            continue  # another gap in its history or at its end: a different fit
        err, held = [], []
        for s in sorted(gap):
            h = s - (g0 - 1)
            u = A * np.sin(om * s)
            if h <= 10:
                assert status[s + 1] & Status.COMMAND_PREDICTED
                bound = remainder_bound(np.arange(-15, 1), h, 2, om, A)
                assert abs(applied[s + 1] - u) <= bound * (1 + 1e-6) + 1e-12, (s, h)
                err.append(abs(applied[s + 1] - u))
                held.append(abs(u - A * np.sin(om * (g0 - 1))))
            else:  # past predict_ticks: held at the last prediction
                assert not status[s + 1] & Status.COMMAND_PREDICTED
                assert applied[s + 1] == pytest.approx(applied[g0 + 10], abs=1e-12)
            checked += 1
        assert max(err) < 0.1 * max(held)  # the held command's step, the baseline, is gone
        assert applied[max(gap) + 2] == pytest.approx(A * np.sin(om * (max(gap) + 1)), abs=1e-12)
    assert checked >= 7
