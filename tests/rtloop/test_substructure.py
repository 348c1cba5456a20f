"""Modal ZOH step against the dense matrix-exponential discretisation."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from rths.errors import ModelError
from rths.models.lti import StateSpace
from rths.models.substructures import support_state_space
from rths.rtloop.substructure import ModalSubstructure


def _mid_interval(Ad, Bd, Cd, Dd, u: np.ndarray) -> np.ndarray:
    """The loop's output convention on a dense ZOH model: ``½ C (x[k] + x[k+1]) + D u[k]``."""
    x = np.zeros(Ad.shape[0])
    out = []
    for uk in u:
        xn = Ad @ x + Bd @ uk
        out.append(0.5 * Cd @ (x + xn) + Dd @ uk)
        x = xn
    return np.array(out)


def _dense_response(model: StateSpace, fs: float, u: np.ndarray) -> np.ndarray:
    d = model.discretize(fs)
    return _mid_interval(d.A, d.B, d.C, d.D, u)


def test_support_model_steps_exactly_like_the_dense_zoh(system_6dof):
    model = support_state_space(system_6dof, "6dof")
    ms = ModalSubstructure.from_state_space(model, 1024.0)
    assert sorted(set(ms.sizes.tolist())) == [2]  # six lightly damped modes, 2×2 blocks
    rng = np.random.default_rng(0)
    u = rng.standard_normal((400, 6)) * 50.0
    y = ms.simulate(u)
    ref = _dense_response(model, 1024.0, u)
    np.testing.assert_allclose(y, ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())
    H = ms.dense().frequency_response([0.5, 3.0])
    H_ref = model.discretize(1024.0).frequency_response([0.5, 3.0])
    np.testing.assert_allclose(H, H_ref, rtol=1e-9, atol=1e-9 * np.abs(H_ref).max())


def test_real_and_zero_poles_and_scipy_agreement():
    # a real pole, a complex pair and an integrator
    A = np.array([[-3.0, 0, 0, 0], [0, -0.2, 9.0, 0], [0, -9.0, -0.2, 0], [0, 0, 0, 0.0]])
    rng = np.random.default_rng(1)
    T = rng.standard_normal((4, 4))
    model = StateSpace(
        T @ A @ np.linalg.inv(T),
        rng.standard_normal((4, 2)),
        rng.standard_normal((3, 4)),
        rng.standard_normal((3, 2)),
    )
    ms = ModalSubstructure.from_state_space(model, 100.0)
    assert sorted(ms.sizes.tolist()) == [1, 1, 2]
    u = rng.standard_normal((50, 2))
    Ad, Bd, Cd, Dd, _ = scipy.signal.cont2discrete((model.A, model.B, model.C, model.D), 0.01)
    ref = _mid_interval(Ad, Bd, Cd, Dd, u)
    np.testing.assert_allclose(ms.simulate(u), ref, rtol=1e-8, atol=1e-10)
    lo = ms.loop_output()
    y = scipy.signal.dlsim((lo.A, lo.B, lo.C, lo.D, 0.01), u)[1]
    np.testing.assert_allclose(y, ref, rtol=1e-8, atol=1e-10)


def test_mid_interval_output_is_the_response_at_the_sample_instant():
    """A sine force through a damped mode: ``C x[k+1]`` leads the continuous
    response at ``t_k`` by half a sample, the mid-interval output does not."""
    wn, z, fs, f0 = 2 * np.pi * 5.0, 0.1, 1024.0, 3.0
    model = StateSpace([[0.0, 1.0], [-(wn**2), -2 * z * wn]], [[0.0], [1.0]], [[1.0, 0.0]], [[0.0]])
    ms = ModalSubstructure.from_state_space(model, fs)
    k = np.arange(int(20 * fs))
    u = np.sin(2 * np.pi * f0 * k / fs)[:, None]
    y = ms.simulate(u)[:, 0]
    H = model.frequency_response([f0])[0, 0, 0]
    tail = slice(int(10 * fs), None)  # transient gone (decay time 0.3 s)
    truth = np.abs(H) * np.sin(2 * np.pi * f0 * k / fs + np.angle(H))
    d = ms.dense()
    x = np.zeros(2)
    ahead = []
    for uk in u:
        x = d.A @ x + d.B @ uk
        ahead.append((d.C @ x)[0])
    ahead = np.array(ahead)
    err_mid = np.max(np.abs(y[tail] - truth[tail])) / np.abs(H)
    err_ahead = np.max(np.abs(ahead[tail] - truth[tail])) / np.abs(H)
    assert err_mid < 2e-4
    assert err_ahead == pytest.approx(np.pi * f0 / fs, rel=0.05)  # |2 sin(ωh/4)| ≈ ωh/2


def test_defective_and_discrete_models_are_refused():
    with pytest.raises(ModelError, match="defective"):
        ModalSubstructure.from_state_space(
            StateSpace([[-1.0, 1.0], [0.0, -1.0]], [[0], [1]], [[1, 0]], [[0]]), 100.0
        )
    with pytest.raises(ModelError, match="continuous"):
        ModalSubstructure.from_state_space(StateSpace([[0.5]], [[1]], [[1]], [[0]], dt=0.01), 100.0)
