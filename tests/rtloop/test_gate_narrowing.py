"""The gate narrows an adaptive loop's trust region only where its corners fail
(:mod:`rths.rtloop.gate`, "Adaptive loops"; issue 17).

Oracles: the narrowing's formula ``design ± s_i (full − design)`` row by row; the full
region's bounds themselves (rows left alone are bit-identical); each corner of the
returned region re-judged as the sampled loop of a *fixed* loop whose compensator is that
corner's pre-filter ``Θ(z)`` per actuator (:func:`rths.transfer.prefilter.prefilter_tf`,
built as transfer functions: the compensator's own realisation, not the adaptive law's
state space).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from rtloop_helpers import linear_dict

from rths.analysis.stability import ModelUncertainty, operating_point
from rths.io.config import AdaptationConfig, config_from_dict
from rths.models.lti import TransferFunction
from rths.rtloop.adaptive import build_adaptive_law
from rths.rtloop.gate import MAX_NARROWINGS, NARROWING_STEP, loop_model
from rths.rtloop.session import RTHSSession
from rths.transfer.compensation import Compensator
from rths.transfer.prefilter import prefilter_tf

LIMIT = 1.0  # the gate policy the adaptive gate tests use (test_adaptive.SAFETY)
SAFETY = {"stuck_s": 1e4, "gate_growth_per_s": LIMIT}
WIDTHS = [0.25, 0.2, 0.1]
Z = ("Z1", "Z2", "Z3")


def _slow_z_dict(adaptive: bool) -> dict:
    """The 6-DOF example on linear actuators: X1, X2, Y1 fast (300 Hz), the three vertical
    ones slow (80 Hz, ζ 0.7): only the Z actuators' corners of a wide region lag enough to
    grow."""
    d = linear_dict("6dof", safety=SAFETY, wn_hz=300.0)
    wn = 2 * np.pi * 80.0
    for name in Z:
        d["lab"]["linear"][name] = {"num": [wn**2], "den": [1.0, 1.4 * wn, wn**2], "delay": 0.0}
    if adaptive:
        d.setdefault("compensation", {})["adaptive"] = True
        d["compensation"]["adaptation"] = {
            "trust_below": WIDTHS, "trust_above": WIDTHS, "mode_bands": False,
        }  # fmt: skip
    return d


def _as_fixed_loop(theta: np.ndarray, law, names) -> RTHSSession:
    """A fixed loop on the same lab whose compensator is ``Θ(z)`` at ``theta`` (n_act, 3)."""
    fs = law.fs
    ff = tuple(TransferFunction(*prefilter_tf(row, law.d1, law.lp), 1.0 / fs) for row in theta)
    comp = dataclasses.replace(Compensator.identity(names, fs), feedforward=ff)
    return RTHSSession(config_from_dict(_slow_z_dict(False), "fixed"), compensator=comp)


def _fixed_growths(law, names, amplitude, corners=None) -> list[float]:
    """The growth (1/s, the band's upper end) at each corner of ``law``'s region
    (``corners``: their indices, default all), each the sampled loop of a fixed loop with
    that corner as its compensator, on the table's model at ``amplitude``."""
    every = law.corners()
    picked = range(len(every)) if corners is None else corners
    out = []
    for j in picked:
        fixed = _as_fixed_loop(every[j], law, names)
        plant = fixed.plant_model(amplitude)
        model = loop_model(fixed.setup, plant)
        point = operating_point(
            model,
            fixed.backend.io_delay,
            name="corner",
            source="fixed loop",
            uncertainty=ModelUncertainty(),
        )
        out.append(point.band[1])
    return out


def test_narrowed_takes_one_factor_per_actuator_row():
    law = build_adaptive_law(AdaptationConfig(trust_below=(0.3, 0.2, 0.1),
                                              trust_above=(0.2, 0.4, 0.1), mode_bands=False),
                             fs=1024.0, band_hz=(0.5, 20.0), predicted_rms=np.full(3, 1e-3),
                             detector_limit=5e-3)  # fmt: skip
    f = np.array([1.0, 0.7, 0.49])
    out = law.narrowed(f)
    design = np.array([1.0, 0.0, 0.0])
    for i in range(3):
        np.testing.assert_allclose(out.lo[i], design - f[i] * np.array([0.3, 0.2, 0.1]),
                                   rtol=0, atol=1e-15)  # fmt: skip
        np.testing.assert_allclose(out.hi[i], design + f[i] * np.array([0.2, 0.4, 0.1]),
                                   rtol=0, atol=1e-15)  # fmt: skip
    np.testing.assert_array_equal(out.lo[0], law.lo[0])  # factor 1: the full region itself
    np.testing.assert_array_equal(law.narrowed(0.7).lo, law.narrowed(np.full(3, 0.7)).lo)
    for bad in (np.ones(2), np.array([1.0, 0.0, 1.0]), 1.5, np.ones((3, 1))):
        with pytest.raises(ValueError, match="narrowing factor"):
            law.narrowed(bad)


def test_the_gate_narrows_only_the_group_whose_corners_fail():
    """Only the vertical actuators (one group: parallel lines of action) are narrowed,
    by whole steps; X1/X2 and Y1 keep the full region bit for bit; every corner of the
    returned region, re-judged as a fixed loop, passes, and the worst of them is the
    gate's; with the Z group one step wider a corner fails (narrowed no more than
    needed)."""
    s = RTHSSession(config_from_dict(_slow_z_dict(True), "adaptive"))
    full = s.setup.adaptive
    names = s.setup.actuators
    gate = s.gate()
    law = s.setup.adaptive
    assert gate.passed and gate.worst_at.startswith("corner")
    scale = gate.trust_scale
    assert list(scale) == names
    k = round(np.log(scale["Z1"]) / np.log(NARROWING_STEP))
    assert 1 <= k <= MAX_NARROWINGS
    assert all(scale[a] == pytest.approx(NARROWING_STEP**k, rel=1e-12) for a in Z)
    assert all(scale[a] == 1.0 for a in ("X1", "X2", "Y1"))
    assert gate.smallest_trust_scale == pytest.approx(NARROWING_STEP**k, rel=1e-12)
    design = full.design
    for i, a in enumerate(names):
        if a in Z:
            s_k = NARROWING_STEP**k
            np.testing.assert_allclose(law.lo[i], design[i] - s_k * (design[i] - full.lo[i]),
                                       rtol=1e-12)  # fmt: skip
            np.testing.assert_allclose(law.hi[i], design[i] + s_k * (full.hi[i] - design[i]),
                                       rtol=1e-12)  # fmt: skip
        else:
            np.testing.assert_array_equal(law.lo[i], full.lo[i])
            np.testing.assert_array_equal(law.hi[i], full.hi[i])
    growths = _fixed_growths(law, names, gate.amplitude)
    worst = int(np.argmax(growths))
    assert growths[worst] < LIMIT
    assert growths[worst] == pytest.approx(gate.verdict.deciding.band[1], rel=1e-9, abs=1e-9)
    # the Z group one step wider (X, Y full): that corner grows past the limit
    wider = np.where(np.isin(names, Z), NARROWING_STEP ** (k - 1), 1.0)
    assert _fixed_growths(full.narrowed(wider), names, gate.amplitude, [worst])[0] >= LIMIT
    summary = gate.summary()
    assert summary["trust_scale"] == scale and summary["trust_scale_smallest"] == min(
        scale.values()
    )
    record = gate.record_summary()
    assert record["trust_scale"] == scale
    assert "Z1 ×" in gate.narrowed_line() and "X1" not in gate.narrowed_line()


def test_the_group_narrowed_is_the_one_whose_return_lowers_the_worst_corner_most():
    """Oracle: a made-up growth, a weighted distance of each row from the design: the
    group with the largest weight is picked; a growth no group's return lowers narrows
    every row; one group is that group, judged no more."""
    from types import SimpleNamespace

    from rths.rtloop.gate import _rows_to_narrow

    law = build_adaptive_law(AdaptationConfig(mode_bands=False), fs=1024.0, band_hz=(0.5, 20.0),
                             predicted_rms=np.full(6, 1e-3), detector_limit=5e-3)  # fmt: skip
    corner = law.corners()[0]
    groups = [(0, 1), (2,), (3, 4, 5)]
    calls = []

    def at_weighted(w):
        def at(_law, theta):
            calls.append(theta)
            dist = np.linalg.norm(theta - law.design, axis=1)
            return SimpleNamespace(band=(0.0, float(w @ dist)))

        return at

    def pick(w, groups=groups):
        g0 = float(w @ np.linalg.norm(corner - law.design, axis=1))  # the corner's growth
        return _rows_to_narrow(law, corner, groups, g0, at_weighted(w))

    assert pick(np.array([0.2, 0.2, 0.1, 1.0, 1.0, 1.0])) == [3, 4, 5]
    assert pick(np.array([2.0, 2.0, 0.1, 1.0, 0.0, 0.0])) == [0, 1]
    assert pick(np.zeros(6)) == list(range(6))  # no group's return lowers it
    calls.clear()
    assert pick(np.ones(6), [tuple(range(6))]) == list(range(6))
    assert calls == []
