"""The compiled per-sample exchange of the virtual lab against its block path.

``VirtualLab.read_sample()``/``write_sample()`` (compiled, :mod:`rths.lab.compiled`) and
``VirtualLab.run_block()`` are two independent code paths over the same rig. With the
converter noise set to zero they must produce the same samples: a command written at tick
``k`` acts ``io_delay`` ticks later exactly like row ``k`` of ``run_block``, and the exciter
value written at tick ``k`` is the stage displacement of tick ``k + 1``.
"""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from rths.errors import BackendError
from rths.lab.compiled import lab_arrays
from rths.lab.virtual import virtual_lab_from_config
from rths.signals.excitation import band_limited_noise

pytestmark = pytest.mark.exclusive  # paced clocks / sockets / signals: tests/conftest.py

IN = 0.0254
WN = 2 * np.pi * 300.0
ACTS = {"6dof": ["X1", "X2", "Y1", "Z1", "Z2", "Z3"], "uniaxial": ["X1"]}
QUIET = {
    "lvdt": {"range": 4 * IN, "noise": 0.0},
    "force": {"range": 2224.0, "noise": 0.0},
    "command": {"range": 4 * IN, "noise": 0.0},
}


def _lab_dict(path, model: str, io_delay: int = 1) -> dict:
    d = tomllib.loads(path.read_text(encoding="utf-8"))["lab"]
    d["converters"] = QUIET
    d["io_delay_samples"] = io_delay
    if model == "linear":
        d["actuator_model"] = "linear"
        d["linear"] = {
            n: {"num": [WN**2], "den": [1.0, 2 * 0.7 * WN, WN**2]} for n in ACTS[d["table"]]
        }
    return d


def _inputs(lab, n: int, seed: int) -> np.ndarray:
    """Commands (BLWN 0.02 in per actuator, a few samples past the stroke on the first
    actuator) and the exciter drive (0.2 in BLWN, zero at tick 0)."""
    rng = np.random.default_rng(seed)
    na = lab.geometry.n
    a = np.zeros((n, len(lab.inputs)))
    a[:, :na] = band_limited_noise(n, lab.fs, 30.0, 0.02 * IN, rng, na, 4)
    a[n // 2 : n // 2 + 3, 0] = 1.5 * lab.geometry.stroke[0]  # clamped by both paths
    a[1:, na] = band_limited_noise(n - 1, lab.fs, 20.0, 0.2 * IN, rng, 1, 8)[:, 0]
    return a


def _exchange(lab, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drive ``a`` through read_sample/write_sample: at tick k, command row k and the stage
    displacement of tick k + 1."""
    n, na = a.shape[0], lab.geometry.n
    out = np.zeros((n, len(lab.outputs)))
    pose = np.zeros((n, 6))
    for k in range(n):
        out[k] = lab.read_sample()
        pose[k] = lab.truth()["pose"]
        row = a[k].copy()
        row[na] = a[k + 1, na] if k + 1 < n else 0.0
        lab.write_sample(row)
    return out, pose


def _assert_same(got: np.ndarray, ref: np.ndarray) -> None:
    """Equal to 1e-12 of each channel's full swing (in practice bit for bit)."""
    assert got.shape == ref.shape and np.all(np.isfinite(ref))
    scale = np.abs(ref).max(axis=0)
    err = np.abs(got - ref)
    assert np.all(err <= 1e-12 * scale), f"max relative error {np.max(err / scale):.3g}"


@pytest.mark.parametrize(
    ("table", "model", "io_delay"),
    [
        ("6dof", "hydraulic", 1),
        ("6dof", "linear", 1),
        ("6dof", "linear", 3),
        ("uniaxial", "hydraulic", 2),
        ("uniaxial", "linear", 1),
    ],
)
def test_exchange_equals_run_block(example_paths, table, model, io_delay):
    from rths.models.notional import load_notional

    path = example_paths[table]
    system = load_notional(path)
    cfg = _lab_dict(path, model, io_delay)
    lab_b = virtual_lab_from_config(cfg, system, payload=True).open()
    lab_x = virtual_lab_from_config(cfg, system, payload=True).open()
    assert lab_b.io_delay == io_delay
    a = _inputs(lab_b, 700, seed=11)
    res = lab_b.run_block(a)
    out, pose = _exchange(lab_x, a)
    # something actually moved: forces of tens of N, commands clamped in both paths
    nf = len(lab_b.outputs) - lab_b.geometry.n
    assert nf == 12 and np.abs(res.outputs[:, -nf:]).max() > 1.0
    assert res.events["clamped"]["X1"] == 3
    _assert_same(out, res.outputs)
    _assert_same(pose, res.truth["pose"])
    # the command of tick k reaches the rig io_delay ticks later
    applied = res.truth["applied"]
    assert np.all(applied[:io_delay] == 0.0)
    lsb = lab_b.command.lsb
    np.testing.assert_allclose(
        applied[io_delay:, 1:], a[: 700 - io_delay, 1 : lab_b.geometry.n], rtol=0, atol=lsb
    )
    assert lab_x.time == pytest.approx(lab_b.time, rel=1e-12)


def test_exchange_hands_over_to_run_block(example_paths, system_6dof):
    """Half a sequence through the exchange, the rest through run_block, equals one block:
    the pipeline and exciter history go back to the lab in order."""
    path = example_paths["6dof"]
    cfg = _lab_dict(path, "hydraulic", io_delay=2)
    ref_lab = virtual_lab_from_config(cfg, system_6dof, payload=True).open()
    lab = virtual_lab_from_config(cfg, system_6dof, payload=True).open()
    a = _inputs(ref_lab, 600, seed=5)
    ref = ref_lab.run_block(a).outputs
    m = 257
    out1, _ = _exchange(lab, a[: m + 1])  # last write is tick m's stage; not used by run_block
    out2 = lab.run_block(a[m + 1 :]).outputs
    _assert_same(np.vstack([out1, out2]), ref)


def test_zero_io_delay_refused(example_paths, system_6dof):
    cfg = _lab_dict(example_paths["6dof"], "linear", io_delay=0)
    lab = virtual_lab_from_config(cfg, system_6dof, payload=True).open()
    assert lab.io_delay == 0
    with pytest.raises(BackendError, match="at least one sample") as info:
        lab_arrays(lab)
    assert info.value.where == "lab.io_delay_samples"
    with pytest.raises(BackendError):
        lab.read_sample()
    # the block path still works without a delay: the command acts in its own interval
    a = _inputs(lab, 50, seed=1)
    res = lab.run_block(a)
    np.testing.assert_allclose(res.truth["applied"][:, 1:], a[:, 1:6], atol=lab.command.lsb)
