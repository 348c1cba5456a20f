"""TPHS against direct assembly: 2-DOF chain, the 6-DOF notional system, random M, C, K."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from rths.analysis.substructuring import darby, delay_matrix, tphs
from rths.models.structural import mck_chain
from rths.models.substructures import coupled_ground_force, substructure_frfs


def rel_err(H, ref):
    return np.max(np.linalg.norm(H - ref, axis=(1, 2)) / np.linalg.norm(ref, axis=(1, 2)))


def test_two_dof_chain_equals_assembled():
    m1, m2, k1, k2, c1, c2 = 40.0, 85.0, 4e4, 5e4, 20.0, 30.0
    f = np.linspace(0.05, 20, 2000)
    w = 2 * np.pi * f
    z1, z2 = k1 + 1j * w * c1, k2 + 1j * w * c2
    P = (z1 - z1**2 / (z1 - m1 * w**2))[:, None, None]
    Pi = (z1 / (z1 - m1 * w**2))[:, None, None]  # blocked force per unit force on m1
    N = (1 / (z2 - m2 * w**2))[:, None, None]
    O = (z2 / (z2 - m2 * w**2))[:, None, None]  # ground force = Z2 N F_r
    H = tphs(P, N, Pi, O).output
    chain = mck_chain([m2, m1], [k2, k1], [c2, c1])
    x = chain.receptance(f)[:, 0, 1]  # support displacement per force on the equipment
    ref = (z2 * x)[:, None, None]
    assert rel_err(H, ref) <= 1e-9


def test_notional_6dof_twelve_directions_equals_assembled(system_6dof):
    f = np.linspace(0.05, 30, 3000)
    fr = substructure_frfs(system_6dof, f, "points")
    assert fr.P.shape[1:] == (12, 12) and fr.interface[:3] == ["S1x", "S1y", "S1z"]
    H = tphs(fr.P, fr.N, fr.Pi, fr.O).output
    assert rel_err(H, coupled_ground_force(system_6dof, f)) <= 1e-9
    # six table coordinates give the same coupled answer (rigid support)
    f6 = substructure_frfs(system_6dof, f, "6dof")
    H6 = tphs(f6.P, f6.N, f6.Pi, f6.O).output
    assert rel_err(H6, H) <= 1e-9


def test_darby_is_open_loop_and_delay_changes_the_answer(system_6dof):
    f = np.linspace(0.5, 20, 400)
    fr = substructure_frfs(system_6dof, f, "6dof")
    ol = darby(fr.O, fr.Pi)
    np.testing.assert_allclose(ol, fr.O @ fr.Pi)
    exact = tphs(fr.P, fr.N, fr.Pi, fr.O).output
    assert rel_err(ol, exact) > 0.5  # interaction matters: Darby is far off
    zero = tphs(fr.P, fr.N, fr.Pi, fr.O, A_hat=delay_matrix(f, 0.0, 6)).output
    np.testing.assert_allclose(zero, exact, rtol=1e-12)
    delayed = tphs(fr.P, fr.N, fr.Pi, fr.O, A_hat=delay_matrix(f, 0.01, 6)).output
    assert rel_err(delayed, exact) > 0.05


def _random_spd(rng, n, lo, hi):
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    return Q @ np.diag(rng.uniform(lo, hi, n)) @ Q.T


@settings(max_examples=25, deadline=None)
@given(
    n_int=st.integers(1, 4),
    n_b=st.integers(1, 3),
    n_num=st.integers(1, 4),
    seed=st.integers(0, 2**32 - 1),
)
def test_random_mck_substructures_equal_primal_assembly(n_int, n_b, n_num, seed):
    """Physical [internal, boundary] and numerical [boundary, internal] share the boundary."""
    rng = np.random.default_rng(seed)
    npd, nnd = n_int + n_b, n_b + n_num

    def mck(n):
        M = _random_spd(rng, n, 0.5, 2.0)
        K = _random_spd(rng, n, 50.0, 5000.0)
        C = 0.01 * K + 0.05 * M + _random_spd(rng, n, 0.01, 0.5)
        return M, C, K

    Mp, Cp, Kp = mck(npd)
    Mn, Cn, Kn = mck(nnd)
    f = np.linspace(0.0, 15.0, 301)
    w = 2 * np.pi * f[:, None, None]
    Zp = Kp + 1j * w * Cp - w**2 * Mp
    Zn = Kn + 1j * w * Cn - w**2 * Mn
    i, b = slice(0, n_int), slice(n_int, npd)
    Zii_inv_Zib = np.linalg.solve(Zp[:, i, i], Zp[:, i, b])
    P = Zp[:, b, b] - Zp[:, b, i] @ Zii_inv_Zib
    Pi = -Zp[:, b, i] @ np.linalg.inv(Zp[:, i, i])  # blocked force per internal force
    Hn = np.linalg.inv(Zn)
    N = Hn[:, :n_b, :n_b]
    O = Hn[:, n_b:, :n_b]  # numerical internal displacement per interface force
    res = tphs(P, N, Pi, O)
    # primal assembly: [p-internal, boundary, n-internal]
    n = n_int + n_b + n_num
    Z = np.zeros((f.size, n, n), complex)
    Z[:, :npd, :npd] += Zp
    Z[:, n_int:, n_int:] += Zn
    Hfull = np.linalg.inv(Z)[:, :, :n_int]  # response to internal physical forces
    assert rel_err(res.displacement, Hfull[:, n_int:npd]) <= 1e-9
    assert rel_err(res.output, Hfull[:, npd:]) <= 1e-9
