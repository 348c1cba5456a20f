"""The backend contract, checked the same way on every registered backend: the virtual lab,
the UDP link (against ``rths lab-server``) and a backend written outside the package and
found through an ``rths.backends`` entry point (``thirdparty/acme_rths.py``), which then
also runs ``rths run``.

Oracles: the contract's own statements (channel kinds and units, the command channels are
the geometry's actuators in order, a ramp ends exactly at zero, an aborted backend refuses
to exchange), and the physics every rig shares: an actuator follows a slow command.
"""

from __future__ import annotations

import importlib.metadata
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner
from udp_helpers import ServerProcess

from rths.errors import BackendError
from rths.io.config import load_config
from rths.lab import backend as backend_module
from rths.lab.backend import CHANNEL_KINDS, Backend, Channel, available_backends, get_backend
from rths.lab.configured import build_backend, lab_for_test

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "thirdparty"))
sys.path.insert(0, str(HERE.parent / "rtloop"))
from rtloop_helpers import write_linear_toml  # noqa: E402

pytestmark = pytest.mark.exclusive  # paced clocks / sockets / signals: tests/conftest.py

ACME = importlib.metadata.EntryPoint("acme", "acme_rths:make_backend", "rths.backends")


@pytest.fixture(autouse=True)
def acme_installed(monkeypatch):
    """The Acme package, as if installed: its entry point in the ``rths.backends`` group."""
    real = importlib.metadata.entry_points

    def entry_points(group=None, **kw):
        if group == "rths.backends":
            return [ACME]
        return real(group=group, **kw) if group is not None else real(**kw)

    monkeypatch.setattr(importlib.metadata, "entry_points", entry_points)
    monkeypatch.setattr(backend_module, "entry_points", entry_points)


@pytest.fixture(scope="module")
def quiet_toml(tmp_path_factory):
    return write_linear_toml(tmp_path_factory.mktemp("conf") / "quiet.toml", "6dof", quiet=True)


@pytest.fixture(scope="module")
def server(quiet_toml):
    srv = ServerProcess(quiet_toml)
    yield srv
    srv.stop()


@pytest.fixture(params=["virtual", "udp", "acme"])
def rig(request, quiet_toml) -> Backend:
    cfg = load_config(quiet_toml)
    url = {
        "virtual": None,
        "acme": "acme",
        "udp": request.getfixturevalue("server").url if request.param == "udp" else None,
    }
    lab_cfg, system = lab_for_test(cfg, "lab", url[request.param])  # fmt: skip
    assert lab_cfg.backend == request.param
    b = build_backend(lab_cfg, system, payload=True)
    yield b
    b.close()


def test_every_backend_is_registered():
    assert {"virtual", "udp", "acme"} <= set(available_backends())


def test_channel_table(rig):
    assert rig.fs > 0 and isinstance(rig.io_delay, int) and rig.io_delay >= 0
    chans = rig.inputs + rig.outputs
    assert all(isinstance(c, Channel) and c.kind in CHANNEL_KINDS for c in chans)
    assert len({c.name for c in rig.inputs}) == len(rig.inputs)
    assert len({c.name for c in rig.outputs}) == len(rig.outputs)
    assert [c.name for c in rig.inputs if c.kind == "command"] == list(rig.geometry.names)
    assert [c.name for c in rig.outputs if c.kind == "lvdt"] == list(rig.geometry.names)
    units = {"command": "m", "drive": "m", "lvdt": "m", "force": "N"}
    assert all(c.unit == units[c.kind] and c.limit > 0 for c in chans)
    assert all(c.kind in ("command", "drive") for c in rig.inputs)
    assert rig.payload == any(c.kind == "force" for c in rig.outputs)
    assert math.isfinite(rig.interface_height)
    g = rig.geometry
    assert g.pins.shape == g.bases.shape == (len(g.names), 3) and np.all(g.stroke > 0)
    assert rig.input_index(g.names[0]) == 0
    with pytest.raises(BackendError):
        rig.output_index("no such channel")


def test_open_close_and_reopen(rig):
    assert rig.open() is rig and rig.is_open
    rig.close()
    rig.close()  # safe twice
    assert not rig.is_open
    with rig:
        assert rig.is_open
        rig.run_block(np.zeros((4, len(rig.inputs))))
    assert not rig.is_open


def _slow_sine(rig, n):
    u = np.zeros((n, len(rig.inputs)))
    u[:, 0] = 1e-3 * np.sin(2 * np.pi * 2.0 * np.arange(n) / rig.fs)
    return u


def test_block_exchange_follows_a_slow_command(rig):
    n = int(rig.fs)
    with rig:
        out = rig.run_block(_slow_sine(rig, n)).outputs
    assert out.shape == (n, len(rig.outputs)) and np.all(np.isfinite(out))
    x = out[n // 4 :, rig.output_index(rig.geometry.names[0])]
    c = _slow_sine(rig, n)[n // 4 :, 0]
    assert np.corrcoef(x, c)[0, 1] > 0.99
    assert np.std(x) == pytest.approx(np.std(c), rel=0.1)


def test_per_sample_exchange_follows_a_slow_command(rig):
    n = int(rig.fs)
    u = _slow_sine(rig, n)
    lvdt = rig.output_index(rig.geometry.names[0])
    x = np.empty(n)
    with rig:
        for k in range(n):
            x[k] = rig.read_sample()[lvdt]
            rig.write_sample(u[k])
        rig.end_exchange()
    sl = slice(n // 4, None)
    assert np.corrcoef(x[sl], u[sl, 0])[0, 1] > 0.99


def test_abort_refuses_further_exchange_and_open_starts_afresh(rig):
    with rig:
        for _ in range(8):
            rig.read_sample()
            rig.write_sample(np.full(len(rig.inputs), 1e-4))
        rig.abort("conformance test")  # never raises
        rig.abort("twice")
        assert rig.aborted
        with pytest.raises(BackendError):
            rig.read_sample()
        with pytest.raises(BackendError):
            rig.run_block(np.zeros((2, len(rig.inputs))))
    rig.open()
    assert rig.aborted is None
    rig.run_block(np.zeros((2, len(rig.inputs))))
    rig.close()


def test_ramp_to_neutral_ends_exactly_at_zero(rig):
    start = np.zeros(len(rig.inputs))
    start[: len(rig.geometry.names)] = 1e-3
    with rig:
        rig.run_block(np.tile(start, (int(0.2 * rig.fs), 1)))
        block = rig.ramp_to_neutral(start, duration_s=0.25)
        rest = rig.run_block(np.zeros((int(0.2 * rig.fs), len(rig.inputs)))).outputs
    n = round(0.25 * rig.fs)
    assert block.outputs.shape[0] == n
    lvdt = [rig.output_index(a) for a in rig.geometry.names]
    assert np.all(np.abs(rest[-1, lvdt]) < 0.05e-3)  # back at neutral (within 5 % of 1 mm)


def test_close_after_a_fault(rig):
    rig.open()
    with pytest.raises(BackendError):
        rig.write_sample(np.full(len(rig.inputs), np.nan))
    with pytest.raises(BackendError):
        rig.run_block(np.zeros((2, len(rig.inputs) + 1)))
    rig.close()
    rig.close()
    assert not rig.is_open


def test_the_outside_backend_runs_rths_run(quiet_toml, tmp_path):
    import tomllib

    import tomli_w

    from rths.cli.main import app

    # the shortest run the pre-run checks accept: 0.5 s settle, 5 s (a 4.5 s analysed window
    # has lines fine enough for the in-phase lateral resonance)
    data = tomllib.loads(Path(quiet_toml).read_text(encoding="utf-8"))
    data["run"]["settle_s"] = 0.5
    short = tmp_path / "short.toml"
    short.write_text(tomli_w.dumps(data), encoding="utf-8")
    out = tmp_path / "run"
    r = CliRunner().invoke(app, ["run", str(short), "--backend", "acme", "--paced", "--force",
                                 "--duration", "5", "--out", str(out), "--json"])  # fmt: skip
    assert r.exit_code in (0, 1), r.output
    from rths.io.records import read_run

    rec = read_run(out / "run.h5")
    assert rec.n_samples > int(1.0 * 1024)  # forced: it may abort, after its ramp-up
    assert not get_backend(
        "acme",
        config=lab_for_test(load_config(quiet_toml), "lab", "acme")[0],
        system=lab_for_test(load_config(quiet_toml))[1],
    ).compiled_plant()
