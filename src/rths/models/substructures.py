"""Interface models of the notional system: P, N, blocked force, virtual sensors, assembly.

Sign conventions (methods.md §3)
--------------------------------
``F_r`` is the force the equipment exerts on the support at the interface, ``x`` the
interface displacement (both in the interface coordinates). Then

- physical substructure: ``F_r = P_i F_i − P x`` (``P`` dynamic stiffness, N/m; ``P_i F_i``
  the blocked force, i.e. ``F_r`` with ``x = 0``);
- numerical substructure: ``x = N F_r`` (``N`` receptance, m/N);
- virtual sensor: ground force under the support isolators ``F_g = O F_r``.

Interface coordinates are either the ``3n`` point directions of the force sensors
(``coordinates="points"``: S1x, S1y, S1z, S2x, …) or components of the rigid pose of the
interface reference point (the sensors' centroid), e.g. ``("tx",)`` for the source's
lateral-only uniaxial test or all six for the 6-DOF table. In pose coordinates the force is
the resultant wrench about that point.

The exciter input is the stage displacement ``u`` (m); its reaction on the equipment is
``m_s ω² u`` along the stage direction.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rths.errors import ModelError
from rths.models.lti import Port, StateSpace
from rths.models.notional import NotionalSystem
from rths.models.structural import (
    POSE_NAMES,
    POSE_UNITS,
    WRENCH_UNITS,
    SecondOrderSystem,
    rigid_body_on_isolators,
    rigid_transform,
)

__all__ = [
    "SubstructureFRFs",
    "assembled_system",
    "coupled_ground_force",
    "equipment_state_space",
    "interface_coordinates",
    "physical_frfs",
    "pose_shift",
    "substructure_frfs",
    "support_frfs",
    "support_state_space",
]


def pose_shift(ref: np.ndarray, cg: np.ndarray) -> np.ndarray:
    """Γ (6×6): pose of ``ref`` from the pose of ``cg`` of the same rigid body."""
    G = np.eye(6)
    r = ref - cg
    # translation at ref = t + θ × r = t − r × θ
    rx = np.array([[0, -r[2], r[1]], [r[2], 0, -r[0]], [-r[1], r[0], 0]])
    G[:3, 3:] = -rx
    return G


def interface_coordinates(
    system: NotionalSystem, coordinates: str | Sequence[str] = "points"
) -> tuple[np.ndarray | None, list[str], list[str]]:
    """Selection of interface coordinates.

    Returns ``(S, names, units)`` where ``S`` is ``None`` for point coordinates or the 6×r
    selection of pose components at the interface reference.
    """
    if isinstance(coordinates, str) and coordinates == "points":
        return None, system.interface_names, ["m"] * len(system.interface_names)
    comps = [coordinates] if isinstance(coordinates, str) else list(coordinates)
    if coordinates == "6dof":
        comps = list(POSE_NAMES)
    elif coordinates == "lateral":
        comps = ["tx"]
    S = np.zeros((6, len(comps)))
    for j, c in enumerate(comps):
        if c not in POSE_NAMES:
            raise ModelError(f"unknown interface coordinate {c!r}; use {POSE_NAMES}")
        S[POSE_NAMES.index(c), j] = 1.0
    units = [POSE_UNITS[POSE_NAMES.index(c)] for c in comps]
    return S, comps, units


@dataclass(frozen=True, eq=False)
class SubstructureFRFs:
    """Frequency-response stacks of the two substructures, shapes ``(n_freq, ·, ·)``.

    Attributes
    ----------
    freq : (n_freq,) Hz
    P : (n_freq, r, r) physical dynamic stiffness (interface displacement → reaction)
    N : (n_freq, r, r) numerical receptance (interface force → interface displacement)
    Pi : (n_freq, r, 1) blocked interface force per unit stage displacement (N/m)
    O : (n_freq, g, r) ground force under the support isolators per interface force
    interface : list of str, interface coordinate names
    ground : list of str, ground force channel names
    """

    freq: np.ndarray
    P: np.ndarray
    N: np.ndarray
    Pi: np.ndarray
    O: np.ndarray
    interface: list[str]
    ground: list[str]


def physical_frfs(
    system: NotionalSystem, freq: np.ndarray, coordinates: str | Sequence[str] = "points"
) -> tuple[np.ndarray, np.ndarray]:
    """Equipment side: dynamic stiffness ``P`` and blocked force ``P_i`` per stage displacement.

    ``P = Z − Z Tₑ Dₑ⁻¹ Tₑᵀ Z`` and ``P_i = Z Tₑ Dₑ⁻¹ w m_s ω²`` in point coordinates, with
    ``Z = diag(k + iωc)`` of the isolators, ``Dₑ = −ω²Mₑ + Tₑᵀ Z Tₑ`` and ``w`` the exciter's
    wrench per unit force; projected onto pose coordinates as ``Rᵀ P R``, ``Rᵀ P_i``.
    """
    freq = np.asarray(freq, dtype=float)
    w = 2 * np.pi * freq
    S, _, _ = interface_coordinates(system, coordinates)
    eq_sys, Te = rigid_body_on_isolators(system.equipment, system.equipment_isolators)
    iso = system.equipment_isolators
    Zi = iso.k_diag + 1j * w[:, None] * iso.c_diag  # (nf, 3n)
    De_inv = np.linalg.inv(eq_sys.dynamic_stiffness(freq))  # (nf, 6, 6)
    ZTe = Zi[:, :, None] * Te  # (nf, 3n, 6)
    P = -(ZTe @ (De_inv @ Te.T)) * Zi[:, None, :]
    idx = np.arange(Zi.shape[1])
    P[:, idx, idx] += Zi
    w_ex = system.exciter.wrench_per_force(system.equipment.cg)
    Pi = (ZTe @ (De_inv @ w_ex[:, None])) * (system.exciter.mass * w**2)[:, None, None]
    if S is not None:
        R = rigid_transform(system.interface_points, system.interface_reference) @ S
        P, Pi = R.T @ P @ R, R.T @ Pi
    return P, Pi


def support_frfs(
    system: NotionalSystem, freq: np.ndarray, coordinates: str | Sequence[str] = "points"
) -> tuple[np.ndarray, np.ndarray]:
    """Support side: receptance ``N`` and ground-force sensor ``O`` (ground force per F_r).

    ``N = Tₛ Dₛ⁻¹ Tₛᵀ`` and ``O = Z_g T_g Dₛ⁻¹ Tₛᵀ`` with ``Dₛ = −ω²Mₛ + T_gᵀ Z_g T_g``;
    in pose coordinates ``Tₛ`` is replaced by ``Sᵀ Γ`` (the pose of the interface reference).
    """
    freq = np.asarray(freq, dtype=float)
    w = 2 * np.pi * freq
    S, _, _ = interface_coordinates(system, coordinates)
    sup_sys, Tg = rigid_body_on_isolators(system.support, system.support_isolators)
    iso = system.support_isolators
    Zg = iso.k_diag + 1j * w[:, None] * iso.c_diag
    if S is None:
        Ts = rigid_transform(system.interface_points, system.support.cg)  # (3n, 6)
    else:
        Ts = S.T @ pose_shift(system.interface_reference, system.support.cg)  # (r, 6)
    Y = np.linalg.inv(sup_sys.dynamic_stiffness(freq)) @ Ts.T  # Dₛ⁻¹ Tₛᵀ
    return Ts @ Y, (Zg[:, :, None] * Tg) @ Y


def substructure_frfs(
    system: NotionalSystem, freq: np.ndarray, coordinates: str | Sequence[str] = "points"
) -> SubstructureFRFs:
    """P, N, blocked force and ground-force sensor of ``system`` over ``freq`` (Hz)."""
    freq = np.asarray(freq, dtype=float)
    _, names, _ = interface_coordinates(system, coordinates)
    P, Pi = physical_frfs(system, freq, coordinates)
    N, O = support_frfs(system, freq, coordinates)
    return SubstructureFRFs(freq, P, N, Pi, O, names, system.ground_names)


def assembled_system(system: NotionalSystem) -> tuple[SecondOrderSystem, np.ndarray, np.ndarray]:
    """The full coupled system by primal assembly (12 DOF: equipment pose, support pose).

    Returns
    -------
    system : SecondOrderSystem
        ``M q̈ + C q̇ + K q = b f`` with ``q = [q_equipment (6), q_support (6)]``.
    b : (12,) generalised force per unit exciter force.
    Tg : (3n, 12) map from ``q`` to the ground-isolator (upper end) displacements; the ground
        force is ``diag(k_g) Tg q + diag(c_g) Tg q̇``.
    """
    e, s = system.equipment, system.support
    iso_e, iso_g = system.equipment_isolators, system.support_isolators
    Te = rigid_transform(iso_e.points, e.cg)
    Ts = rigid_transform(iso_e.points, s.cg)
    Tg6 = rigid_transform(iso_g.points, s.cg)
    L = np.hstack([Te, -Ts])  # relative displacement across the equipment isolators
    Tg = np.hstack([np.zeros_like(Tg6), Tg6])
    K = L.T @ (iso_e.k_diag[:, None] * L) + Tg.T @ (iso_g.k_diag[:, None] * Tg)
    C = L.T @ (iso_e.c_diag[:, None] * L) + Tg.T @ (iso_g.c_diag[:, None] * Tg)
    M = np.zeros((12, 12))
    M[:6, :6] = e.mass_matrix()
    M[6:, 6:] = s.mass_matrix()
    dofs = tuple(f"E{n}" for n in POSE_NAMES) + tuple(f"F{n}" for n in POSE_NAMES)
    b = np.concatenate([system.exciter.wrench_per_force(e.cg), np.zeros(6)])
    return SecondOrderSystem(M, C, K, dofs), b, Tg


def coupled_ground_force(system: NotionalSystem, freq: np.ndarray) -> np.ndarray:
    """Ground force per unit stage displacement of the assembled system, ``(n_freq, 3n, 1)``."""
    freq = np.asarray(freq, dtype=float)
    w = 2 * np.pi * freq
    full, b, Tg = assembled_system(system)
    Z = full.dynamic_stiffness(freq)
    f = b[None, :, None] * (system.exciter.mass * w**2)[:, None, None]
    q = np.linalg.solve(Z, f)
    Zg = system.support_isolators.k_diag + 1j * w[:, None] * system.support_isolators.c_diag
    return Zg[:, :, None] * (Tg @ q)


def support_state_space(
    system: NotionalSystem,
    coordinates: str | Sequence[str] = "6dof",
    velocity: bool = False,
    acceleration: bool = False,
) -> StateSpace:
    """The numerical substructure as a continuous state-space model.

    Inputs are the interface forces in ``coordinates`` (wrench components about the interface
    reference for pose coordinates, point forces for ``"points"``); outputs are the interface
    displacements in the same coordinates, then the ground forces ``G1x … G4z`` (N), then —
    with ``velocity=True`` — the interface velocities and — with ``acceleration=True`` — the
    interface accelerations (these have a direct feed-through of the force). States:
    support CG pose and rate (12).
    """
    S, names, units = interface_coordinates(system, coordinates)
    sup_sys, Tg = rigid_body_on_isolators(system.support, system.support_isolators)
    if S is None:
        Tin = rigid_transform(system.interface_points, system.support.cg)  # (3n, 6)
        in_units = ["N"] * len(names)
    else:
        # interface displacement = Sᵀ Γ q_cg; the wrench at the reference acts as Γᵀ S F
        Tin = S.T @ pose_shift(system.interface_reference, system.support.cg)
        in_units = [WRENCH_UNITS[POSE_NAMES.index(n)] for n in names]
    out_disp = Tin  # (r, 6): interface displacements from CG pose
    Minv = np.linalg.inv(sup_sys.M)
    A = np.block([[np.zeros((6, 6)), np.eye(6)], [-Minv @ sup_sys.K, -Minv @ sup_sys.C]])
    B = np.vstack([np.zeros((6, out_disp.shape[0])), Minv @ out_disp.T])
    kg, cg = system.support_isolators.k_diag, system.support_isolators.c_diag
    C_ground = np.hstack([kg[:, None] * Tg, cg[:, None] * Tg])
    C = np.vstack([np.hstack([out_disp, np.zeros_like(out_disp)]), C_ground])
    inputs = tuple(Port(f"F_{n}", u) for n, u in zip(names, in_units, strict=True))
    outputs = tuple(Port(n, u) for n, u in zip(names, units, strict=True)) + tuple(
        Port(n, "N") for n in system.ground_names
    )
    D = np.zeros((C.shape[0], B.shape[1]))
    if velocity:
        C = np.vstack([C, np.hstack([np.zeros_like(out_disp), out_disp])])
        D = np.vstack([D, np.zeros((out_disp.shape[0], B.shape[1]))])
        outputs += tuple(Port(f"v_{n}", f"{u}/s") for n, u in zip(names, units, strict=True))
    if acceleration:
        C = np.vstack([C, out_disp @ A[6:]])
        D = np.vstack([D, out_disp @ B[6:]])
        outputs += tuple(Port(f"a_{n}", f"{u}/s^2") for n, u in zip(names, units, strict=True))
    states = tuple(f"F{n}" for n in POSE_NAMES) + tuple(f"dF{n}" for n in POSE_NAMES)
    return StateSpace(A, B, C, D, None, inputs, outputs, states)


def equipment_state_space(
    system: NotionalSystem, coordinates: str | Sequence[str] = "6dof"
) -> StateSpace:
    """The physical substructure as a continuous state-space model (for loop analysis).

    Inputs: interface (base) displacement ``x_b`` and velocity ``v_b`` in ``coordinates``,
    then the exciter's stage acceleration ``a_s`` (m/s²). Output: the interface force
    ``F_r`` the equipment exerts on its base, in the same coordinates (point forces, or the
    resultant wrench about the interface reference). States: equipment CG pose and rate.

    In the frequency domain with ``v_b = iω x_b`` and ``a_s = −ω² u`` it reproduces
    ``F_r = P_i u − P x_b`` of :func:`physical_frfs`.
    """
    S, names, units = interface_coordinates(system, coordinates)
    eq_sys, Te = rigid_body_on_isolators(system.equipment, system.equipment_isolators)
    iso = system.equipment_isolators
    k, c = iso.k_diag, iso.c_diag
    R = (
        np.eye(Te.shape[0])
        if S is None
        else (rigid_transform(system.interface_points, system.interface_reference) @ S)
    )
    r = R.shape[1]
    Minv = np.linalg.inv(eq_sys.M)
    w_ex = system.exciter.wrench_per_force(system.equipment.cg)
    # M q̈ = −Teᵀ[K(Te q − R x_b) + C(Te q̇ − R v_b)] − m_s a_s w
    A = np.block([[np.zeros((6, 6)), np.eye(6)], [-Minv @ eq_sys.K, -Minv @ eq_sys.C]])
    B = np.zeros((12, 2 * r + 1))
    B[6:, :r] = Minv @ Te.T @ (k[:, None] * R)
    B[6:, r : 2 * r] = Minv @ Te.T @ (c[:, None] * R)
    B[6:, 2 * r] = -system.exciter.mass * (Minv @ w_ex)
    # F_r = Rᵀ[K(Te q − R x_b) + C(Te q̇ − R v_b)]
    C = np.hstack([R.T @ (k[:, None] * Te), R.T @ (c[:, None] * Te)])
    D = np.zeros((r, 2 * r + 1))
    D[:, :r] = -R.T @ (k[:, None] * R)
    D[:, r : 2 * r] = -R.T @ (c[:, None] * R)
    force_units = ["N"] * r if S is None else [WRENCH_UNITS[POSE_NAMES.index(n)] for n in names]
    vel_units = [u + "/s" for u in units]
    inputs = (
        tuple(Port(f"x_{n}", u) for n, u in zip(names, units, strict=True))
        + tuple(Port(f"v_{n}", u) for n, u in zip(names, vel_units, strict=True))
        + (Port("a_stage", "m/s^2"),)
    )
    outputs = tuple(Port(f"F_{n}", u) for n, u in zip(names, force_units, strict=True))
    states = tuple(f"E{n}" for n in POSE_NAMES) + tuple(f"dE{n}" for n in POSE_NAMES)
    return StateSpace(A, B, C, D, None, inputs, outputs, states)
