"""Benchmark of the UDP lab link (prints numbers, asserts nothing about timing).

(a) Loopback round trip of one exchange with ``rths lab-server`` in its own process:
    ``PING`` → ``PONG`` (the smallest datagram each way) and one ``COMMAND`` → ``SAMPLE``
    of the 6-DOF table during an exchange (the host's ``write_sample`` to its next
    ``read_sample`` returning, less the controller's sample period): p50 / p99 / p99.9.
(b) Paced RTHS runs of ``--minutes`` (default 10) over UDP against ``rths lab-server`` at
    1024 Hz and 4096 Hz (the 6-DOF linear lab, 300 Hz actuators, stable uncompensated),
    plain and with ``--realtime`` on both sides (the server's clock on core 0, the host's
    loop on the last core, each ``SCHED_FIFO`` with memory locked), each with an unrelated
    CPU-bound process running: the host's lateness percentiles (from the controller's
    sampling to the host's step) and overruns (steps later than one period; the
    controller then rode through on a predicted command, or held one), the controller's
    missed and predicted commands and its own late ticks, printed side by side, with the
    overrun rate as a ratio to the plain run's.

(c) The floor: ``lab-kit/rt_floor.c`` built with the system compiler and run for
    ``--floor-seconds`` per mode at each rate (CPU-bound hogs running): what a C loop
    under ``SCHED_FIFO`` reaches on this machine (wake-up lateness, the UDP exchange between
    two FIFO threads on two cores), printed beside the Python table. Skipped without a C
    compiler or with ``--floor-seconds 0``.

Target (issue 12) at 4096 Hz with ``--realtime`` on a 2-core machine: overruns ≤ 0.01 %,
p99.9 lateness ≤ 100 µs. Other engineers' work shares the machine: the load average before
and after is printed.

Run: ``python benchmarks/bench_udp.py [--minutes 10] [--rates 1024 4096]
[--floor-seconds 30] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import tomli_w

from bench_loop import linear_dict  # the same linear lab as the loop benchmark
from rths.io.config import config_from_dict
from rths.lab.udp.host import LinkSettings, UdpBackend
from rths.lab.udp.protocol import HEADER_SIZE, Msg, pack_header
from rths.rtloop.session import RTHSSession

ROOT = Path(__file__).resolve().parents[1]
# the link's tolerances wide open: measure, do not stop (as watchdog_missed below)
MEASURE = "timeout_s=0.5&loss_tolerance=0.5&max_consecutive_lost=2000"


class Server:
    """``rths lab-server`` in a child process."""

    def __init__(self, config: Path, *extra: str):
        env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "rths.cli.main", "lab-server", str(config), "--port", "0",
             "--watchdog", "0.5", *extra],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
        )  # fmt: skip
        self.head = []
        for line in self.proc.stdout:
            self.head.append(line.rstrip())
            m = re.search(r"on udp://[^ ]+:(\d+) ", line)
            if m:
                self.port = int(m.group(1))
                break
        else:
            raise RuntimeError("lab-server did not start:\n" + "\n".join(self.head))

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def _pct(a) -> dict:
    a = np.asarray(a, float)
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "p999": float(np.percentile(a, 99.9)), "max": float(a.max())}  # fmt: skip


def round_trips(port: int, n: int = 20000) -> dict:
    b = UdpBackend(("127.0.0.1", port), LinkSettings(timeout_s=1.0)).open()
    try:
        buf = bytearray(HEADER_SIZE)
        ping = []
        for _ in range(n):
            t0 = time.perf_counter_ns()
            pack_header(buf, Msg.PING, seq=b._next_seq(), host_ns=t0, session=b._session)
            b._send(buf)
            while True:
                got = b._recv(t0 + 100_000_000)
                if got is None or (got[0].type == Msg.PONG and got[0].host_ns == t0):
                    break
            if got is not None:
                ping.append((time.perf_counter_ns() - t0) / 1e3)
        # COMMAND → SAMPLE during an exchange: the wait beyond the controller's period
        period_us = 1e6 / b.fs
        u = np.zeros(len(b.inputs))
        exch = []
        b.read_sample()
        for _ in range(min(n, int(5 * b.fs))):
            t0 = time.perf_counter_ns()
            b.write_sample(u)
            b.read_sample()
            exch.append((time.perf_counter_ns() - t0) / 1e3)
        b.end_exchange()
    finally:
        b.close()
    e = np.asarray(exch)
    return {"ping_us": _pct(ping), "exchange_us": _pct(e), "period_us": period_us}


def paced_run(fs: float, minutes: float, realtime: bool, tmp: Path) -> dict:
    d = linear_dict(fs)
    cfg_path = tmp / f"lin_{int(fs)}.toml"
    cfg_path.write_text(tomli_w.dumps(d), encoding="utf-8")
    extra = ("--realtime", "--cpu", "0") if realtime else ()
    srv = Server(cfg_path, *extra)
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        cfg = config_from_dict(d, str(cfg_path))
        with RTHSSession(cfg, backend_url=f"udp://127.0.0.1:{srv.port}?{MEASURE}") as s:
            r = s.run(tmp / f"run_{int(fs)}_{realtime}.h5", duration_s=60 * minutes, paced=True,
                      force=True, overwrite=True, signals=False, realtime=realtime)  # fmt: skip
    finally:
        hog.kill()
        hog.wait()
        srv.stop()
    o = r.outcome
    link = o.extra.get("link", {})
    cc = link.get("controller_counters", {})
    return {
        "fs": fs,
        "realtime": realtime,
        "granted": o.extra.get("realtime"),
        "n": o.n_samples,
        "aborted": (o.end + f" — {o.extra.get('backend_error', '')}") if o.aborted else None,
        "lateness_us": o.lateness_us,
        "overruns": o.overruns,
        "overrun_pct": 100 * o.overruns / max(o.n_samples, 1),
        "commands_missed": cc.get("commands_missed"),
        "commands_predicted": cc.get("commands_predicted", 0),
        "ctrl_ticks_late": cc.get("ticks_late"),
        "lost": link.get("lost"),
    }


def c_floor(rates, seconds: float, tmp: Path) -> str | None:
    """The text ``lab-kit/rt_floor`` prints at each rate, or None without a compiler."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None or seconds <= 0:
        return None
    exe = tmp / "rt_floor"
    subprocess.run([cc, "-std=c99", "-O2", "-o", str(exe), str(ROOT / "lab-kit" / "rt_floor.c"),
                    "-lpthread", "-lm"], check=True)  # fmt: skip
    text = []
    for fs in rates:
        p = subprocess.run([str(exe), "--fs", f"{fs:g}", "--seconds", f"{seconds:g}",
                            "--hogs", "2"], capture_output=True, text=True)  # fmt: skip
        text.append(p.stdout.rstrip() + (f"\n{p.stderr.rstrip()}" if p.stderr.strip() else ""))
    return "\n".join(text)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--rates", type=float, nargs="+", default=[1024.0, 4096.0])
    ap.add_argument("--floor-seconds", type=float, default=30.0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    out: dict = {"cpus": len(os.sched_getaffinity(0)), "load_avg": os.getloadavg()}
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        p = tmp / "rtt.toml"
        p.write_text(tomli_w.dumps(linear_dict(1024.0)), encoding="utf-8")
        srv = Server(p)
        try:
            out["round_trip"] = round_trips(srv.port)
        finally:
            srv.stop()
        out["runs"] = [paced_run(fs, a.minutes, rt, tmp) for fs in a.rates for rt in (False, True)]
        out["load_avg_end"] = os.getloadavg()
        out["floor"] = c_floor(a.rates, a.floor_seconds, tmp)
    if a.json:
        print(json.dumps(out, indent=1))
        return 0
    rt = out["round_trip"]
    print(f"machine: {out['cpus']} cores, load average {out['load_avg'][0]:.2f} before, "
          f"{out['load_avg_end'][0]:.2f} after the paced runs")  # fmt: skip
    for k, v in (("PING→PONG", rt["ping_us"]), ("COMMAND→SAMPLE", rt["exchange_us"])):
        print(f"{k:>15}: p50 {v['p50']:8.1f}  p99 {v['p99']:8.1f}  p99.9 {v['p999']:8.1f}  "
              f"max {v['max']:9.1f} µs")  # fmt: skip
    print(f"  (COMMAND→SAMPLE includes the controller's period, {rt['period_us']:.1f} µs)")
    print(f"\npaced runs over UDP, {a.minutes:g} min each, a CPU-bound process running:")
    head = (f"{'fs':>6} {'mode':>9} {'samples':>9} {'p50 µs':>8} {'p99 µs':>8} {'p99.9 µs':>9}"
            f" {'max µs':>9} {'overruns':>9} {'%':>8} {'missed':>7} {'predicted':>9}"
            f" {'ctrl late':>9} {'vs plain':>8}")  # fmt: skip
    print(head)
    plain = {}
    for r in out["runs"]:
        lat = r["lateness_us"]
        if not r["realtime"]:
            plain[r["fs"]] = r["overrun_pct"]
        ratio = r["overrun_pct"] / plain[r["fs"]] if plain.get(r["fs"]) else float("nan")
        print(f"{r['fs']:6.0f} {'realtime' if r['realtime'] else 'plain':>9} {r['n']:9d} "
              f"{lat['p50']:8.1f} {lat['p99']:8.1f} {lat['p999']:9.1f} {lat['max']:9.1f} "
              f"{r['overruns']:9d} {r['overrun_pct']:8.4f} {r['commands_missed']:7.0f} "
              f"{r['commands_predicted']:9.0f} {r['ctrl_ticks_late']:9.0f} "
              f"{ratio:8.3f}")  # fmt: skip
        if r["aborted"]:
            print(f"       ({r['aborted']})")
        if r["realtime"] and r["granted"] and r["granted"]["refused"]:
            print(f"       (refused: {'; '.join(r['granted']['refused'])})")
    if out["floor"]:
        print("\nthe floor: the same machine, C under SCHED_FIFO (lab-kit/rt_floor.c):")
        print(out["floor"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
