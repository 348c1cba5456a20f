"""Stability analysis against independent checks: closed forms, a delayed time-domain
simulation of the coupled loop, and the assembled system's poles."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from rths.analysis.modes import plane_modes
from rths.analysis.stability import (
    SampledLoopModel,
    compensated_transfer,
    complementary_loop,
    delay_margin,
    refine_frequencies,
    robustness,
    sampled_loop_poles,
)
from rths.errors import ModelError
from rths.models.lti import StateSpace, series
from rths.models.substructures import (
    assembled_system,
    equipment_state_space,
    physical_frfs,
    support_frfs,
    support_state_space,
)


def test_compensated_transfer_closed_form():
    f = np.linspace(0.1, 30, 50)
    s = 2j * np.pi * f
    A = (60.0 / (s + 60.0))[:, None]
    K = 0.3
    C = ((s + 60.0) / 60.0 * 200 / (s + 200))[:, None]
    ref = A[:, 0] * (C[:, 0] + K) / (1 + A[:, 0] * K)
    np.testing.assert_allclose(compensated_transfer(A, C, K)[:, 0, 0], ref, rtol=1e-12)
    # a perfect inverse and no feedback track exactly
    np.testing.assert_allclose(compensated_transfer(A, 1 / A, 0.0)[:, 0, 0], 1.0, rtol=1e-12)
    # MIMO: diagonal and full forms agree
    A2 = np.stack([A[:, 0], 2 * A[:, 0]], axis=1)
    full = compensated_transfer(A2, None, 0.5)
    np.testing.assert_allclose(
        np.diagonal(full, axis1=1, axis2=2), A2 * 1.5 / (1 + 0.5 * A2), rtol=1e-12
    )


def _lateral(system, f):
    P, _ = physical_frfs(system, f, "lateral")
    N, _ = support_frfs(system, f, "lateral")
    return P, N


def test_robustness_of_a_pure_delay_matches_the_scalar_formula(system_uniaxial):
    f = np.linspace(0.1, 20, 2000)
    P, N = _lateral(system_uniaxial, f)
    tau = 0.002
    A = np.exp(-2j * np.pi * f * tau)[:, None]
    res = robustness(f, P, N, A)
    T0 = (P * N / (1 + P * N))[:, 0, 0]
    ref = 20 * np.log10(np.abs((A[:, 0] - 1) * T0))
    np.testing.assert_allclose(res.sigma_db, ref, rtol=1e-9, atol=1e-9)
    assert res.peak_db == pytest.approx(ref.max())
    assert res.robustly_stable == (ref.max() < 0)
    np.testing.assert_allclose(complementary_loop(P, N)[:, 0, 0], T0, rtol=1e-12)
    # the bands partition the grid
    covered = sum(b - a for a, b in res.unstable_bands + res.marginal_bands + res.performance_bands)
    assert covered <= f[-1] - f[0] + 1e-9


def _margin(system, coords):
    f = np.linspace(0.01, 60, 6000)
    modes = plane_modes(system)
    f = refine_frequencies(f, [m.freq_hz for m in modes], [m.damping_ratio for m in modes])
    P, _ = physical_frfs(system, f, coords)
    N, _ = support_frfs(system, f, coords)
    return delay_margin(f, P, N)


def test_siso_delay_margin_puts_the_loop_on_minus_one(system_uniaxial):
    dm = _margin(system_uniaxial, "lateral")
    f = np.array([dm.f_crit_hz])
    P, N = _lateral(system_uniaxial, f)
    L = (P * N)[0, 0, 0] * np.exp(-2j * np.pi * f[0] * dm.tau_s)
    assert abs(L + 1) < 2e-3


@numba.njit(cache=True)
def _simulate(Ae, Be, Ce, De, As, Bs, Cs, delay, n_steps, r):  # pragma: no cover
    """Coupled loop with the interface motion delayed by ``delay`` samples (ZOH models)."""
    xe = np.zeros(Ae.shape[0])
    xs = np.zeros(As.shape[0])
    for i in range(xe.size):  # disturb every equipment DOF: the critical mode may be
        xe[i] = 1e-3 * np.sin(1.0 + 7.0 * i)  # out of the excited plane
    hist = np.zeros((delay + 1, 2 * r))
    env = np.zeros(n_steps)
    u = np.zeros(2 * r + 1)
    for k in range(n_steps):
        base = hist[k % (delay + 1)]
        for i in range(2 * r):
            u[i] = base[i]
        F = Ce @ xe + De @ u
        xs = As @ xs + Bs @ F
        q = Cs @ xs
        hist[k % (delay + 1)] = q  # read back `delay` steps later
        xe = Ae @ xe + Be @ u
        env[k] = np.abs(xs).max()
    return env


def _diverges(eqd, supd, fs, tau, r):
    d = round(tau * fs)
    env = _simulate(eqd.A, eqd.B, eqd.C, eqd.D, supd.A, supd.B, supd.C, d, int(40 * fs), r)
    n = int(5 * fs)
    return env[-n:].max() > 1.02 * env[-4 * n : -3 * n].max()


@pytest.mark.slow
def test_6dof_delay_margin_agrees_with_a_delayed_time_domain_simulation(system_6dof):
    dm = _margin(system_6dof, "6dof")
    fs = 20000.0
    eq = equipment_state_space(system_6dof, "6dof")
    sup = support_state_space(system_6dof, "6dof", velocity=True)
    sup = sup.select(outputs=list(range(6)) + list(range(18, 24)))
    eqd, supd = eq.discretize(fs), sup.discretize(fs)
    eqd, supd = (
        StateSpace(*(np.ascontiguousarray(M) for M in (m.A, m.B, m.C, m.D)), 1 / fs)
        for m in (eqd, supd)
    )
    lo, hi = 0.5 * dm.tau_s, 1.5 * dm.tau_s
    assert not _diverges(eqd, supd, fs, lo, 6) and _diverges(eqd, supd, fs, hi, 6)
    while hi - lo > 0.005 * dm.tau_s:
        mid = (lo + hi) / 2
        lo, hi = (lo, mid) if _diverges(eqd, supd, fs, mid, 6) else (mid, hi)
    # the ZOH loop adds about one sample of its own; compare within 5 %
    assert (lo + hi) / 2 == pytest.approx(dm.tau_s, rel=0.05)


def test_sampled_loop_reproduces_the_assembled_system_poles(system_6dof):
    """A fast, ideal table at a high rate: the sampled loop's structural poles are the
    coupled system's."""
    fs = 8192.0
    wa = 2 * np.pi * 300.0
    # six identical 2nd-order actuators (critically damped, 300 Hz) with velocity output
    act = StateSpace([[0, 1], [-(wa**2), -2 * wa]], [[0], [wa**2]], [[1, 0], [0, 1]], [[0], [0]])
    from rths.models.lti import append

    table = append(*[act] * 6)
    # reorder outputs to [x (6), v (6)] and append the exciter input as zero
    perm = [2 * i for i in range(6)] + [2 * i + 1 for i in range(6)]
    table = table.select(outputs=perm)
    eq = equipment_state_space(system_6dof, "6dof").select(inputs=list(range(12)))
    physical = series(table, eq)
    x_meas = table.select(outputs=list(range(6)))
    plant = StateSpace(
        physical.A,
        physical.B,
        np.vstack([physical.C, np.hstack([np.zeros((6, eq.n_states)), x_meas.C])]),
        np.zeros((12, 6)),
    )
    sup = support_state_space(system_6dof, "6dof")
    loop = sampled_loop_poles(plant, sup, fs, io_delay_samples=0)
    s_loop = np.log(loop.poles.astype(complex)) * fs
    full, _, _ = assembled_system(system_6dof)
    M, C, K = full.M, full.C, full.K
    A_full = np.block(
        [[np.zeros((12, 12)), np.eye(12)], [-np.linalg.solve(M, K), -np.linalg.solve(M, C)]]
    )
    ref = np.linalg.eigvals(A_full)
    for p in ref[ref.imag > 0]:
        nearest = s_loop[np.argmin(np.abs(s_loop - p))]
        assert abs(nearest.imag - p.imag) / p.imag < 0.01
    assert loop.stable


def test_sampled_loop_goes_unstable_with_a_long_io_delay(system_uniaxial):
    fs = 1024.0
    wa = 2 * np.pi * 200.0
    act = StateSpace([[0, 1], [-(wa**2), -2 * wa]], [[0], [wa**2]], [[1, 0], [0, 1]], [[0], [0]])
    eq = equipment_state_space(system_uniaxial, "lateral").select(inputs=[0, 1])
    physical = series(act, eq)
    plant = StateSpace(
        physical.A,
        physical.B,
        np.vstack([physical.C, np.hstack([np.zeros((1, eq.n_states)), act.C[:1]])]),
        np.zeros((2, 1)),
    )
    sup = support_state_space(system_uniaxial, "lateral")
    dm = _margin(system_uniaxial, "lateral")
    short = sampled_loop_poles(plant, sup, fs, io_delay_samples=1)
    long = sampled_loop_poles(plant, sup, fs, io_delay_samples=int(2 * dm.tau_s * fs) + 2)
    assert short.stable and not long.stable
    with pytest.raises(ModelError, match="outputs"):
        sampled_loop_poles(eq.select(inputs=[0]), sup, fs)


# -- the sampled loop at any delay and gain: an integrator table in closed form -------------


def _integrator_loop(K):
    """A table ``ẋ = u`` (one actuator, no force) under feedback ``K`` on ``x_d − x_m`` with
    ``x_d = 0``: with the plant receiving ``u[k−d−1]`` for the first ``θ`` of the interval
    and ``u[k−d]`` for the rest, ``x[k+1] = x[k] − K T ((1−θ) x[k−d] + θ x[k−d−1])``: the
    loop's poles are the roots of ``z^{d+2} − z^{d+1} + K T ((1−θ) z + θ)``."""
    from rths.analysis.stability import SampledLoopModel

    fs = 100.0
    plant = StateSpace(np.zeros((1, 1)), np.ones((1, 1)), np.array([[0.0], [1.0]]),
                       np.zeros((2, 1)))  # fmt: skip
    # a numerical substructure that commands nothing (decaying, decoupled)
    numerical = StateSpace(np.array([[0.5]]), np.zeros((1, 1)), np.zeros((1, 1)),
                           np.zeros((1, 1)), 1 / fs)  # fmt: skip
    return SampledLoopModel(plant, numerical, fs, feedback_gain=K), fs


def _closed_form_roots(K, T, D):
    d = int(np.floor(D))
    th = D - d
    c = np.zeros(d + 3)
    c[0], c[1] = 1.0, -1.0
    c[-2] += K * T * (1 - th)
    c[-1] += K * T * th
    return np.roots(c)


@pytest.mark.parametrize("D", [0.0, 0.5, 1.0, 1.3, 2.75, 4.0])
def test_sampled_loop_model_matches_the_closed_form_at_fractional_delays(D):
    K = 30.0
    model, fs = _integrator_loop(K)
    z = model.poles(D)
    for root in _closed_form_roots(K, 1 / fs, D):
        if abs(root) < 1e-9:
            continue
        assert np.min(np.abs(z - root)) < 1e-9, (D, root)


def test_gain_and_delay_margins_cross_where_the_closed_form_does():
    from rths.analysis.stability import classify, loop_margins, operating_point

    K = 30.0
    model, fs = _integrator_loop(K)
    T = 1 / fs
    # d = 1, θ = 0: z² − z + K T = 0 has |z| = 1 at K T = 1 → +20 log10(1 / (K T)) dB
    _, gains = loop_margins(model, 1.0)
    assert gains["increase"] == pytest.approx(20 * np.log10(1 / (K * T)), abs=0.02)
    assert gains["decrease"] is None  # an integrator loop stays stable down to zero gain
    dm_ms, _ = loop_margins(model, 1.0)
    D_cross = 1.0 + dm_ms * fs / 1e3
    for D, grows in ((D_cross - 0.02, False), (D_cross + 0.02, True)):
        rho = np.max(np.abs(_closed_form_roots(K, T, D)))
        assert (rho > 1) == grows, (D, rho)
    # the verdict's band over ±1 sample straddles zero near the margin, decays well inside it
    assert operating_point(model, 1.0, name="t", source="s").verdict == "stable"
    assert operating_point(model, np.floor(D_cross), name="t", source="s").verdict == "marginal"
    assert operating_point(model, D_cross + 1.5, name="t", source="s").verdict == "unstable"
    assert classify((-0.2, -0.1)) == "stable" and classify((-0.1, 0.1)) == "marginal"
    assert classify((0.1, 0.2)) == "unstable"


def test_the_loop_solves_run_on_one_blas_thread_and_restore_the_count():
    import rths.analysis.stability as stab

    controls = stab._openblas_thread_controls()
    if not controls:
        pytest.skip("no OpenBLAS in this process (another BLAS: nothing to limit)")
    get = controls[0][0]
    before = get()
    seen = []
    with pytest.raises(RuntimeError):
        with stab._one_blas_thread():
            seen.append(get())
            raise RuntimeError("inside")
    assert seen == [1] and get() == before  # restored after an error too
    # the same poles as an unrestricted solve
    plant = StateSpace(
        np.array([[0.0, 1.0], [-400.0, -2.0]]), np.array([[0.0], [400.0]]),
        np.array([[50.0, 0.0], [1.0, 0.0]]), np.zeros((2, 1)),
    )  # fmt: skip
    numerical = StateSpace(-np.eye(1), np.eye(1), np.eye(1), np.zeros((1, 1)))
    model = SampledLoopModel(plant, numerical, 100.0)
    Z = model.matrix(2.0)
    np.testing.assert_allclose(
        np.sort_complex(model.poles(2.0)), np.sort_complex(np.linalg.eigvals(Z)), atol=1e-12
    )
    assert get() == before
