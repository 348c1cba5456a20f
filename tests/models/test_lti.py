"""LTI core against independent references (scipy.signal, python-control, closed forms)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from rths.errors import ModelError
from rths.models.lti import (
    Port,
    StateSpace,
    TransferFunction,
    append,
    feedback,
    frequency_response,
    series,
)


def random_stable(rng, n, m, p):
    A = rng.standard_normal((n, n))
    A -= (np.max(np.linalg.eigvals(A).real) + 0.5) * np.eye(n)
    return StateSpace(
        A, rng.standard_normal((n, m)), rng.standard_normal((p, n)), rng.standard_normal((p, m))
    )


def test_frequency_response_matches_scipy_freqresp_per_channel():
    rng = np.random.default_rng(1)
    sys = random_stable(rng, 6, 2, 3)
    f = np.linspace(0.0, 5.0, 101)
    H = sys.frequency_response(f)
    assert H.shape == (101, 3, 2)
    for i in range(2):
        num, den = scipy.signal.ss2tf(sys.A, sys.B, sys.C, sys.D, input=i)
        for o in range(3):
            _, h = scipy.signal.freqs(num[o], den, worN=2 * np.pi * f)
            np.testing.assert_allclose(H[:, o, i], h, rtol=1e-8, atol=1e-10)


def test_sdof_closed_form_and_defective_fallback():
    k, m, c = 400.0, 2.0, 3.0
    sdof = StateSpace([[0, 1], [-k / m, -c / m]], [[0], [1 / m]], [[1, 0]], [[0]])
    f = np.array([0.0, 1.0, 2.25, 10.0])
    w = 2 * np.pi * f
    np.testing.assert_allclose(
        sdof.frequency_response(f)[:, 0, 0], 1 / (k - m * w**2 + 1j * c * w), rtol=1e-12
    )
    # a defective (Jordan) matrix takes the stacked-solve path and stays exact
    J = np.array([[-1.0, 1.0], [0.0, -1.0]])
    s = 2j * np.pi * f
    H = frequency_response(J, np.array([[0.0], [1.0]]), np.array([[1.0, 0.0]]), np.zeros((1, 1)), s)
    np.testing.assert_allclose(H[:, 0, 0], 1 / (s + 1) ** 2, rtol=1e-12)


def test_discretize_zoh_matches_scipy_and_discrete_response():
    rng = np.random.default_rng(2)
    sys = random_stable(rng, 4, 1, 1)
    d = sys.discretize(1024.0)
    Ad, Bd, *_ = scipy.signal.cont2discrete((sys.A, sys.B, sys.C, sys.D), 1 / 1024.0, "zoh")
    np.testing.assert_allclose(d.A, Ad, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(d.B, Bd, rtol=1e-10, atol=1e-12)
    f = np.array([0.0, 3.0, 50.0])
    z = np.exp(2j * np.pi * f / 1024.0)
    h = [(d.C @ np.linalg.solve(zk * np.eye(4) - d.A, d.B) + d.D)[0, 0] for zk in z]
    np.testing.assert_allclose(d.frequency_response(f)[:, 0, 0], h, rtol=1e-9)
    # DC gain survives a ZOH discretisation exactly
    np.testing.assert_allclose(d.dcgain(), sys.dcgain(), rtol=1e-9)


def test_series_feedback_append_match_frequency_algebra():
    rng = np.random.default_rng(3)
    G = random_stable(rng, 3, 2, 2)
    K = random_stable(rng, 2, 2, 2)
    f = np.linspace(0.1, 3, 17)
    HG, HK = G.frequency_response(f), K.frequency_response(f)
    np.testing.assert_allclose(series(G, K).frequency_response(f), HK @ HG, rtol=1e-9, atol=1e-12)
    # u = r − K y ⇒ y = (I + G K)⁻¹ G r
    cl = feedback(G, K).frequency_response(f)
    ref = np.linalg.solve(np.eye(2) + HG @ HK, HG)
    np.testing.assert_allclose(cl, ref, rtol=1e-8, atol=1e-10)
    ap = append(G, K).frequency_response(f)
    np.testing.assert_allclose(ap[:, :2, :2], HG, rtol=1e-12)
    np.testing.assert_allclose(ap[:, 2:, 2:], HK, rtol=1e-12)
    assert np.all(ap[:, :2, 2:] == 0)


def test_modal_form_keeps_the_response_and_is_block_diagonal():
    rng = np.random.default_rng(4)
    sys = random_stable(rng, 6, 1, 2)
    modal = sys.modal()
    f = np.linspace(0, 4, 9)
    np.testing.assert_allclose(
        modal.frequency_response(f), sys.frequency_response(f), rtol=1e-8, atol=1e-10
    )
    off = modal.A.copy()
    # zero the 1×1/2×2 diagonal blocks; what is left must vanish
    i = 0
    while i < 6:
        size = 2 if i + 1 < 6 and abs(modal.A[i, i + 1]) > 1e-9 else 1
        off[i : i + size, i : i + size] = 0
        i += size
    assert np.abs(off).max() < 1e-8


def test_ports_select_and_validation():
    sys = StateSpace(
        -np.eye(2),
        np.eye(2),
        np.eye(2),
        np.zeros((2, 2)),
        inputs=[Port("F1", "N"), Port("F2", "N")],
        outputs=["x1", "x2"],
    )
    sub = sys.select(outputs=["x2"], inputs=["F1"])
    assert sub.input_names == ["F1"] and sub.output_names == ["x2"]
    assert sub.inputs[0].unit == "N"
    with pytest.raises(ModelError, match="no input named"):
        sys.select(inputs=["F9"])
    with pytest.raises(ModelError, match="B has shape"):
        StateSpace(np.eye(2), np.ones((3, 1)), np.ones((1, 2)), [[0]])
    with pytest.raises(ModelError, match="non-finite"):
        StateSpace([[np.nan]], [[1]], [[1]], [[0]])
    with pytest.raises(ModelError, match="duplicate"):
        StateSpace(-np.eye(2), np.eye(2), np.eye(2), np.zeros((2, 2)), inputs=["a", "a"])


def test_transfer_function_response_poles_and_state_space():
    tf = TransferFunction([100.0], [1.0, 2.0, 100.0], delay=0.01)
    f = np.array([0.5, 1.6])
    s = 2j * np.pi * f
    ref = 100 / (s**2 + 2 * s + 100) * np.exp(-s * 0.01)
    np.testing.assert_allclose(tf.frequency_response(f), ref, rtol=1e-12)
    np.testing.assert_allclose(sorted(tf.poles().imag), [-np.sqrt(99), np.sqrt(99)], rtol=1e-12)
    ss = TransferFunction([100.0], [1.0, 2.0, 100.0]).to_statespace()
    np.testing.assert_allclose(
        ss.frequency_response(f)[:, 0, 0], ref / np.exp(-s * 0.01), rtol=1e-10
    )
    with pytest.raises(ModelError, match="improper"):
        TransferFunction([1, 0, 0], [1, 1]).to_statespace()


def test_python_control_round_trip():
    control = pytest.importorskip("control")
    rng = np.random.default_rng(5)
    sys = random_stable(rng, 3, 1, 2)
    csys = sys.to_control()
    f = np.array([0.2, 1.0])
    ref = np.moveaxis(csys(2j * np.pi * f), -1, 0)
    np.testing.assert_allclose(sys.frequency_response(f), ref.reshape(2, 2, 1), rtol=1e-10)
    back = StateSpace.from_control(control.ss(csys))
    np.testing.assert_allclose(back.frequency_response(f), sys.frequency_response(f), rtol=1e-10)


def test_badly_scaled_and_near_defective_models_stay_exact():
    """States in wildly different units (Pa beside m) and a near-defective block: the
    response must still match a dense solve per frequency."""
    rng = np.random.default_rng(7)
    base = random_stable(rng, 6, 2, 2)
    S = np.diag(10.0 ** np.array([-6, -3, 0, 3, 6, 9]))
    A = S @ base.A @ np.linalg.inv(S)
    # a near-defective 2×2 block (two equal poles, tiny coupling) appended
    J = np.array([[-2.0, 1.0], [1e-14, -2.0]])
    A = scipy.linalg.block_diag(A, J)
    B = np.vstack([S @ base.B, rng.standard_normal((2, 2))])
    C = np.hstack([base.C @ np.linalg.inv(S), rng.standard_normal((2, 2))])
    sys = StateSpace(A, B, C, np.zeros((2, 2)))
    f = np.array([0.0, 0.05, 0.7, 3.0, 40.0])
    H = sys.frequency_response(f)
    for k, fk in enumerate(f):
        ref = C @ np.linalg.solve(2j * np.pi * fk * np.eye(8) - A, B)
        np.testing.assert_allclose(H[k], ref, rtol=1e-8, atol=1e-10 * np.abs(ref).max())
