"""Interface models: state-space and frequency-domain forms agree; coordinates agree."""

from __future__ import annotations

import numpy as np
import pytest

from rths.models.substructures import (
    equipment_state_space,
    physical_frfs,
    support_frfs,
    support_state_space,
)


@pytest.mark.parametrize("coords", ["points", "6dof", "lateral"])
def test_state_space_forms_match_the_frequency_forms(system_6dof, coords):
    f = np.linspace(0.3, 25, 60)
    w = 2 * np.pi * f
    eq = equipment_state_space(system_6dof, coords)
    H = eq.frequency_response(f)
    r = eq.n_outputs
    P_ss = -(H[:, :, :r] + 1j * w[:, None, None] * H[:, :, r : 2 * r])
    Pi_ss = H[:, :, 2 * r :] * (-(w**2))[:, None, None]  # a_s = −ω² u
    P, Pi = physical_frfs(system_6dof, f, coords)
    np.testing.assert_allclose(P_ss, P, rtol=1e-9, atol=1e-9 * np.abs(P).max())
    np.testing.assert_allclose(Pi_ss, Pi, rtol=1e-9, atol=1e-9 * np.abs(Pi).max())
    sup = support_state_space(system_6dof, coords, velocity=True, acceleration=True)
    Hs = sup.frequency_response(f)
    N, O = support_frfs(system_6dof, f, coords)
    np.testing.assert_allclose(Hs[:, :r], N, rtol=1e-9, atol=1e-9 * np.abs(N).max())
    np.testing.assert_allclose(Hs[:, r : r + 12], O, rtol=1e-9, atol=1e-9 * np.abs(O).max())
    vel = 1j * w[:, None, None] * N
    np.testing.assert_allclose(
        Hs[:, r + 12 : 2 * r + 12], vel, rtol=1e-9, atol=1e-9 * np.abs(vel).max()
    )
    acc = -(w**2)[:, None, None] * N
    np.testing.assert_allclose(Hs[:, 2 * r + 12 :], acc, rtol=1e-8, atol=1e-8 * np.abs(acc).max())


def test_equipment_alone_transmits_nothing_at_dc(system_6dof):
    P, _ = physical_frfs(system_6dof, np.array([1e-6]), "6dof")
    assert np.abs(P).max() < 1e-6  # the body follows a slow base motion: no force
    assert support_state_space(system_6dof).is_stable()
