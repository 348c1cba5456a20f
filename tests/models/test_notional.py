"""The bundled notional systems: dimensions, masses and the modes the issue asks for."""

from __future__ import annotations

import numpy as np
import pytest

from rths.analysis.modes import plane_modes
from rths.units import INCH


def test_support_mass_from_steel_dimensions(system_uniaxial, system_6dof):
    plate = 7850 * (24 * INCH) ** 2 * 0.5 * INCH
    rods = 9 * 7850 * np.pi * (0.5 * INCH) ** 2 * 12 * INCH
    assert system_uniaxial.support.mass == pytest.approx(2 * plate + rods, rel=1e-12)
    assert system_6dof.support.mass == pytest.approx(4 * plate + rods, rel=1e-12)
    # interface points at the top surface, at ±9 in × ±5.5 in
    pts = system_6dof.interface_points
    np.testing.assert_allclose(np.abs(pts[:, :2]), [[9 * INCH, 5.5 * INCH]] * 4)
    assert np.all(pts[:, 2] == pts[0, 2])


def test_uniaxial_lateral_modes_at_source_values(system_uniaxial):
    lateral = [m for m in plane_modes(system_uniaxial) if m.shape.endswith("lateral")]
    assert [m.shape for m in lateral] == ["in-phase lateral", "out-of-phase lateral"]
    assert lateral[0].freq_hz == pytest.approx(2.0, rel=0.03)
    assert lateral[1].freq_hz == pytest.approx(5.75, rel=0.03)


def test_6dof_four_named_modes_below_20hz(system_6dof):
    modes = plane_modes(system_6dof, f_max=20.0)
    assert [m.shape for m in modes] == [
        "in-phase lateral",
        "out-of-phase lateral",
        "in-phase rocking",
        "out-of-phase rocking",
    ]
    assert all(m.freq_hz < 20 for m in modes)
