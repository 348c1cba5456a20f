"""Table kinematics: exact map, small-angle map [4.2], inverses, singular layouts."""

from __future__ import annotations

import numpy as np
import pytest

from rths.errors import ModelError
from rths.transfer.kinematics import (
    TableGeometry,
    actuator_jacobian,
    actuator_lengths,
    lengths_to_pose,
    linear_map,
    parallel_groups,
    pose_from_lengths_linear,
    shorewestern_geometry,
)
from rths.units import INCH


@pytest.fixture(scope="module")
def geom():
    return shorewestern_geometry()


def test_small_angle_map_is_source_equation_4_2(geom):
    J = linear_map(geom, drop_z_arm=True)
    p = geom.pins
    expected = np.zeros((6, 6))
    for i in (0, 1):  # X1, X2: δl = tx − p_y θz
        expected[i, [0, 5]] = 1.0, -p[i, 1]
    expected[2, [1, 5]] = 1.0, p[2, 0]  # Y1: δl = ty + p_x θz
    for i in (3, 4, 5):  # Z: δl = tz + p_y θx − p_x θy
        expected[i, [2, 3, 4]] = 1.0, p[i, 1], -p[i, 0]
    np.testing.assert_allclose(J, expected, atol=1e-15)


def test_jacobian_matches_finite_differences(geom):
    q = np.array([0.01, -0.005, 0.008, 0.01, -0.02, 0.015])
    J = actuator_jacobian(geom, q)
    h = 1e-7
    Jfd = np.column_stack(
        [
            (actuator_lengths(geom, q + h * e) - actuator_lengths(geom, q - h * e)) / (2 * h)
            for e in np.eye(6)
        ]
    )
    np.testing.assert_allclose(J, Jfd, atol=1e-7)


def test_nonlinear_and_linear_agree_within_one_percent_single_axis(geom):
    # as the source's Fig. 4.5-4.6: one Cartesian DOF at a time, up to 1 in / 1 degree;
    # the difference is measured against the 1 in motion scale of the test
    J = linear_map(geom)
    worst = 0.0
    for dof in range(6):
        top = 1.0 * INCH if dof < 3 else np.radians(1.0)
        for a in np.linspace(-top, top, 21):
            if a == 0:
                continue
            q = np.zeros(6)
            q[dof] = a
            diff = np.abs(actuator_lengths(geom, q) - J @ q).max()
            worst = max(worst, diff / INCH)
    assert worst < 0.01
    assert worst > 0.005  # and it is not trivially zero: the 60 in actuators give 0.83 %


def test_nonlinear_minus_linear_is_second_order_for_combined_poses(geom):
    rng = np.random.default_rng(7)
    J = linear_map(geom)
    worst = 0.0
    for _ in range(300):
        q = np.concatenate([rng.uniform(-1, 1, 3) * INCH, np.radians(rng.uniform(-1, 1, 3))])
        worst = max(worst, np.abs(actuator_lengths(geom, q) - J @ q).max())
    assert worst < 0.05 * INCH  # combined 1 in / 1 degree poses add up: under 5 % of an inch
    q = np.array([1 * INCH, 1 * INCH, 0.5 * INCH, 0.01, 0.01, 0.017])
    d1 = np.abs(actuator_lengths(geom, q) - J @ q).max()
    d2 = np.abs(actuator_lengths(geom, 2 * q) - J @ (2 * q)).max()
    assert 3.5 < d2 / d1 < 4.5


def test_linear_forward_of_inverse_is_identity(geom):
    rng = np.random.default_rng(1)
    dl = rng.uniform(-2, 2, (50, 6)) * INCH
    q = pose_from_lengths_linear(geom, dl)
    np.testing.assert_allclose(q @ linear_map(geom).T, dl, rtol=0, atol=1e-15)


def test_exact_forward_kinematics_inverts_exact_lengths(geom):
    q = np.array([0.8 * INCH, -0.6 * INCH, 0.4 * INCH, 0.012, -0.009, 0.015])
    back = lengths_to_pose(geom, actuator_lengths(geom, q))
    np.testing.assert_allclose(back, q, atol=1e-12)


def test_uniaxial_geometry_lengths():
    g = TableGeometry(("X1",), np.zeros((1, 3)), np.array([[-1.0, 0, 0]]), [0.07], dofs=(0,))
    np.testing.assert_allclose(actuator_lengths(g, np.array([0.01])), [0.01], atol=1e-15)


def test_singular_layout_is_a_model_error():
    g = shorewestern_geometry()
    pins = g.pins.copy()
    bases = g.bases.copy()
    # Z3 moved onto the line through Z1 and Z2 (all three collinear): roll about it is free
    pins[5] = 0.5 * (pins[3] + pins[4])
    bases[5] = pins[5] - np.array([0, 0, 60 * INCH])
    with pytest.raises(ModelError, match="singular") as err:
        TableGeometry(g.names, pins, bases, g.stroke)
    assert err.value.where == "table.actuators"


@pytest.mark.parametrize("stroke", [0.0, -0.01, 2.0])
def test_bad_stroke_limits_are_rejected(stroke):
    g = shorewestern_geometry()
    s = g.stroke.copy()
    s[2] = stroke
    with pytest.raises(ModelError) as err:
        TableGeometry(g.names, g.pins, g.bases, s)
    assert err.value.where == "table.actuators.Y1.stroke"


def test_parallel_groups_are_the_actuators_with_parallel_lines_of_action(geom):
    """Oracle: the ShoreWestern layout by construction (X1/X2 along x, Y1 along y, Z
    vertical); an antiparallel line is parallel, a line 2° off is not (1° tolerance), a
    zero or non-finite direction is its own group."""
    assert parallel_groups(linear_map(geom)[:, :3]) == [(0, 1), (2,), (3, 4, 5)]
    off = np.deg2rad(2.0)
    u = np.array([
        [1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0],
        [-3.0, 0.0, 0.0],  # antiparallel to the first, another length
        [np.cos(off), np.sin(off), 0.0],  # 2° off the first
        [0.0, 0.0, 0.0],  # direction not known
        [np.nan, 0.0, 1.0],
        [0.0, np.sin(0.5 * off), np.cos(0.5 * off)],  # 1° off the second: still parallel
    ])  # fmt: skip
    assert parallel_groups(u) == [(0, 2), (1, 6), (3,), (4,), (5,)]
    assert parallel_groups(u, tolerance_deg=3.0) == [(0, 2, 3), (1, 6), (4,), (5,)]
    assert parallel_groups(np.zeros((2, 3))) == [(0,), (1,)]
