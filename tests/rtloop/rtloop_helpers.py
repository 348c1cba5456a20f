"""Configs and backend proxies shared by the RTHS loop tests (and the kill test's child)."""

from __future__ import annotations

import time
import tomllib
from pathlib import Path

import numpy as np

from rths.errors import BackendError
from rths.io.config import TestConfig, config_from_dict

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
PATHS = {"6dof": EXAMPLES / "notional_6dof.toml", "uniaxial": EXAMPLES / "notional_uniaxial.toml"}
ACTS = {"6dof": ["X1", "X2", "Y1", "Z1", "Z2", "Z3"], "uniaxial": ["X1"]}
IN = 0.0254
QUIET = {
    "lvdt": {"range": 4 * IN, "noise": 0.0},
    "force": {"range": 2224.0, "noise": 0.0},
    "command": {"range": 4 * IN, "noise": 0.0},
}


def linear_dict(
    kind: str = "6dof",
    *,
    wn_hz: float = 300.0,
    delay_s: float = 0.0,
    quiet: bool = False,
    run: dict | None = None,
    safety: dict | None = None,
) -> dict:
    """The example config with fast linear actuators (2nd order, ζ = 0.7, ``wn_hz``)."""
    d = tomllib.loads(PATHS[kind].read_text(encoding="utf-8"))
    wn = 2 * np.pi * wn_hz
    model = {"num": [wn**2], "den": [1.0, 2 * 0.7 * wn, wn**2], "delay": delay_s}
    d["lab"].update(actuator_model="linear", linear={n: dict(model) for n in ACTS[kind]})
    if quiet:
        d["lab"]["converters"] = QUIET
    d["run"].update(run or {})
    d["run"]["safety"] = dict(safety or {})
    return d


def linear_config(kind: str = "6dof", **kw) -> TestConfig:
    return config_from_dict(linear_dict(kind, **kw), str(PATHS[kind]))


class Proxy:
    """Forwards everything to the wrapped backend; subclasses alter the exchange."""

    def __init__(self, backend):
        self._b = backend
        self.reads = 0
        self.written: list[np.ndarray] = []

    def __getattr__(self, name):
        return getattr(self._b, name)

    def read_sample(self):
        self.reads += 1
        return self._b.read_sample()

    def write_sample(self, inputs):
        self.written.append(np.array(inputs, dtype=float))
        return self._b.write_sample(inputs)


class DyingBackend(Proxy):
    """``read_sample`` raises :class:`BackendError` from the ``n``-th read on (0-based)."""

    def __init__(self, backend, n: int):
        super().__init__(backend)
        self.n = n

    def read_sample(self):
        if self.reads >= self.n:
            self.reads += 1
            raise BackendError("no answer from the rig", where="test backend")
        return super().read_sample()


class SlowBackend(Proxy):
    """``read_sample`` sleeps ``sleep_s`` at reads ``first … first + count − 1``."""

    def __init__(self, backend, first: int, count: int, sleep_s: float):
        super().__init__(backend)
        self.first, self.count, self.sleep_s = first, count, sleep_s

    def read_sample(self):
        if self.first <= self.reads < self.first + self.count:
            time.sleep(self.sleep_s)
        return super().read_sample()


def kill_child(config_path: str, record: str, pushed, duration_s: float, pause_s: float):
    """Child process of the kill test: run offline, publishing the samples pushed so far
    (``progress`` is called after each block is in the ring) and pausing between blocks so
    that the parent can kill it mid-run."""
    from rths.rtloop.session import RTHSSession

    session = RTHSSession(config_path)

    def progress(done, total):
        pushed.value = done
        time.sleep(pause_s)

    session.run(record, duration_s=duration_s, progress=progress)
