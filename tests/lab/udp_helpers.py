"""A lab server in a child process (``rths lab-server``) for the UDP tests, a UDP proxy
that loses, duplicates, reorders or silences datagrams between host and server, a host that
stalls (:class:`GappyHost`) and the ride-through's error bound (:func:`remainder_bound`)."""

from __future__ import annotations

import json
import math
import os
import random
import re
import select
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from rths.lab.udp.protocol import HEADER_SIZE, json_datagram, pack_header, parse_header

SRC = str(Path(__file__).resolve().parents[2] / "src")


class ServerProcess:
    """``rths lab-server CONFIG --port 0`` in a child process; :attr:`port` once it serves."""

    def __init__(self, config: Path, *extra: str, timeout_s: float = 120.0):
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([SRC, os.environ.get("PYTHONPATH", "")]))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "rths.cli.main", "lab-server", str(config), "--port", "0",
             *extra],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
        )  # fmt: skip
        self.lines: list[str] = []
        end = time.monotonic() + timeout_s
        self.port = None
        while time.monotonic() < end:
            line = self.proc.stdout.readline()
            if not line:
                break
            self.lines.append(line)
            m = re.search(r"on udp://[^ ]+:(\d+) ", line)
            if m:
                self.port = int(m.group(1))
                break
        if self.port is None:
            self.proc.kill()
            raise RuntimeError("lab-server did not start: " + "".join(self.lines))
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line)

    @property
    def url(self) -> str:
        return f"udp://127.0.0.1:{self.port}"

    def log(self) -> str:
        return "".join(self.lines)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


class Proxy:
    """Forwards datagrams between one host and ``server_port``, altering the host → server
    and server → host streams: ``loss`` (probability a datagram is dropped), ``duplicate``
    (probability it is sent twice), ``reorder`` (probability it is held back behind the
    next one) and ``silence`` (``(start_s, length_s)`` after the first SAMPLE: nothing
    passes either way). Counts what it did in :attr:`counts`."""

    def __init__(self, server_port: int, *, loss=0.0, duplicate=0.0, reorder=0.0,
                 silence=None, seed=1):  # fmt: skip
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.up = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.up.connect(("127.0.0.1", server_port))
        self.port = self.sock.getsockname()[1]
        self.loss, self.duplicate, self.reorder, self.silence = loss, duplicate, reorder, silence
        self.rng = random.Random(seed)
        self.counts = {"dropped": 0, "duplicated": 0, "reordered": 0, "silenced": 0}
        self.host = None
        self._held = {0: None, 1: None}
        self._t_first = None
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    @property
    def url(self) -> str:
        return f"udp://127.0.0.1:{self.port}"

    def _silent(self) -> bool:
        if self.silence is None or self._t_first is None:
            return False
        t = time.monotonic() - self._t_first
        return self.silence[0] <= t < self.silence[0] + self.silence[1]

    def _forward(self, data: bytes, way: int) -> None:
        send = (
            (lambda d: self.up.send(d)) if way == 0 else (lambda d: self.sock.sendto(d, self.host))
        )
        exchanging = len(data) > 48 and data[6] in (7, 8)  # SAMPLE, COMMAND
        if way == 1 and data[6] == 7 and self._t_first is None:
            self._t_first = time.monotonic()
        if exchanging and self._silent():
            self.counts["silenced"] += 1
            return
        if exchanging and self.rng.random() < self.loss:
            self.counts["dropped"] += 1
            return
        try:
            if exchanging and self.rng.random() < self.reorder and self._held[way] is None:
                self._held[way] = data
                self.counts["reordered"] += 1
                return
            send(data)
            if exchanging and self.rng.random() < self.duplicate:
                send(data)
                self.counts["duplicated"] += 1
            if self._held[way] is not None:
                send(self._held[way])
                self._held[way] = None
        except OSError:
            pass

    def _run(self) -> None:
        while not self._stop.is_set():
            r, _, _ = select.select([self.sock, self.up], [], [], 0.05)
            for s in r:
                try:
                    if s is self.sock:
                        data, addr = self.sock.recvfrom(65536)
                        self.host = addr
                        self._forward(data, 0)
                    elif self.host is not None:
                        self._forward(self.up.recv(65536), 1)
                except OSError:
                    pass

    def close(self) -> None:
        self._stop.set()
        self.thread.join(2)
        self.sock.close()
        self.up.close()


class GappyHost:
    """A host in a few lines of the protocol (``docs/protocol.md``) that answers each
    ``SAMPLE k`` with ``command(k)`` at once, except the samples in ``silent`` (never
    answered) and ``late`` (answered only together with the next sample answered, oldest
    first: a host that stalled and caught up); ``stall`` ``{k: seconds}`` sleeps before
    answering sample ``k``. :meth:`run` returns, per sample received, its index, status
    word and values."""

    def __init__(self, port: int, command, *, silent=(), late=(), stall=None,
                 session: int = 0x5A17):  # fmt: skip
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.connect(("127.0.0.1", port))
        self.sock.settimeout(2.0)
        self.command, self.session = command, session
        self.silent, self.late, self.stall = set(silent), set(late), dict(stall or {})
        self.table = None

    def _send(self, msg: int, *, sample: int = 0, values=None) -> None:
        if msg == 1:  # HELLO
            self.sock.send(json_datagram(msg, {"client": "gappy test host", "heartbeat_s": 0.2},
                                         session=self.session))  # fmt: skip
            return
        vals = () if values is None else tuple(float(v) for v in values)
        buf = bytearray(HEADER_SIZE + 8 * len(vals))
        pack_header(buf, msg, sample=sample, count=len(vals), session=self.session)
        struct.pack_into(f"<{len(vals)}d", buf, HEADER_SIZE, *vals)
        self.sock.send(buf)

    def _recv(self):
        data = self.sock.recv(65536)
        h, _ = parse_header(data, len(data))
        return h, data

    def run(self, n: int) -> list[tuple[int, int, tuple]]:
        self._send(1)
        h, data = self._recv()
        assert h.type == 2, h  # WELCOME
        self.table = json.loads(data[HEADER_SIZE:].decode())
        self._send(6, sample=0)  # START 0
        got, owed = [], []
        while len(got) < n:
            h, data = self._recv()
            if h.type != 7:  # not a SAMPLE
                continue
            vals = struct.unpack_from(f"<{h.count}d", data, HEADER_SIZE)
            got.append((h.sample, h.status, vals))
            k = h.sample
            if k in self.stall:
                time.sleep(self.stall[k])
            if k in self.late:
                owed.append(k)
            elif k not in self.silent:
                for j in owed:
                    self._send(8, sample=j, values=self.command(j))
                owed = []
                self._send(8, sample=k, values=self.command(k))
        self._send(10)  # STOP
        self._send(12)  # BYE
        return got

    def close(self) -> None:
        self.sock.close()


def remainder_bound(offsets, target, order: int, omega: float, amplitude: float) -> float:
    """The largest error of a degree-``order`` least-squares extrapolation from samples at
    ``offsets`` to ``target`` of ``amplitude · sin(omega · s + φ)`` (``omega`` in rad per
    sample, any phase): ``A ω^(p+1)/(p+1)! Σ |w_i| |s_i − target|^(p+1)``, Taylor's
    remainder at ``target`` carried by the fit's weights ``w`` (here from ``numpy.polyfit``,
    a second implementation of the fit), which reproduce degree ``p`` exactly."""
    x = np.asarray(offsets, float)
    eye = np.eye(len(x))
    w = np.array([np.polyval(np.polyfit(x, eye[i], order), float(target)) for i in range(len(x))])
    rem = np.abs(x - target) ** (order + 1)
    scale = amplitude * omega ** (order + 1) / math.factorial(order + 1)
    return scale * float(np.sum(np.abs(w) * rem))
