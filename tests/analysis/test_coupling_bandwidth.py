"""f_E: the source's reference values and closed form vs direct search."""

from __future__ import annotations

import numpy as np
import pytest

from rths.analysis.coupling import (
    coupling_bandwidth,
    coupling_bandwidth_damped,
    transmissibility_ratio,
)
from rths.errors import ModelError


@pytest.mark.parametrize(("f1", "f2", "fe", "ratio"), [(5, 10, 18.65, 1.86), (4, 4, 13.33, 3.33)])
def test_reference_values(f1, f2, fe, ratio):
    r = coupling_bandwidth(f1, f2, 1.0)
    assert r.fe_hz == pytest.approx(fe, abs=0.01)
    assert r.fe_ratio == pytest.approx(ratio, abs=0.01)
    assert r.fe_low_hz < min(f1, f2) < r.fe_hz


@pytest.mark.parametrize(
    ("f1", "f2", "mu", "tol"), [(5, 10, 1, 1), (4, 4, 1, 1), (3, 7, 0.3, 0.5), (6, 2, 2.5, 2.0)]
)
def test_closed_form_equals_search_at_zero_damping(f1, f2, mu, tol):
    closed = coupling_bandwidth(f1, f2, mu, tol)
    search = coupling_bandwidth_damped(f1, f2, mu, tol, damping=0.0)
    assert search.fe_hz == pytest.approx(closed.fe_hz, rel=1e-9)
    assert search.fe_low_hz == pytest.approx(closed.fe_low_hz, rel=1e-9)


def test_ratio_matches_the_definition_and_the_crossing():
    f1, f2, mu = 5.0, 10.0, 1.0
    r = coupling_bandwidth(f1, f2, mu)
    # R at f_E is exactly the tolerance (1 dB) in the undamped model
    R = transmissibility_ratio([r.fe_hz], f1, f2, mu)
    assert 20 * np.log10(R[0]) == pytest.approx(1.0, abs=1e-9)
    # and the direct algebraic form of R agrees with the FRF ratio
    w = 2 * np.pi * np.array([1.0, 7.0, 30.0])
    a, b = (2 * np.pi * f1) ** 2, (2 * np.pi * f2) ** 2
    c = a * mu
    Rd = np.abs((w**4 - (a + b) * w**2 + a * b) / (w**4 - (a + b + c) * w**2 + a * b))
    np.testing.assert_allclose(transmissibility_ratio(w / 2 / np.pi, f1, f2, mu), Rd, rtol=1e-10)


def test_damping_lowers_fe_slightly():
    und = coupling_bandwidth(5, 10, 1.0).fe_hz
    damped = coupling_bandwidth_damped(5, 10, 1.0, damping=0.05).fe_hz
    assert 17.5 < damped < und


def test_bad_input():
    with pytest.raises(ModelError, match="f1"):
        coupling_bandwidth(-1, 10, 1)
    with pytest.raises(ModelError, match="damping"):
        coupling_bandwidth_damped(5, 10, 1, damping=1.5)
