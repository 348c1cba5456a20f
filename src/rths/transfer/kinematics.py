"""Shake-table kinematics: platen pose ↔ actuator length changes.

Conventions
-----------
- The platen frame has its origin at the table centre, ``z`` up; at the home pose it
  coincides with the global frame. A pose is ``q = (t_x, t_y, t_z, θ_x, θ_y, θ_z)`` (m, rad):
  translation of the platen origin and roll–pitch–yaw angles with the rotation
  ``R = R_z(θ_z) R_y(θ_y) R_x(θ_x)`` (the yaw–pitch–roll sequence of Nakata, Spencer &
  Elnashai 2007 used by the source, §4.4).
- Actuator ``i`` joins a base (reaction) point ``b_i`` (global, fixed) to a pin ``p_i``
  (platen frame). Its length change is ``δl_i = ‖R p_i + t − b_i‖ − ‖p_i − b_i‖``
  (positive = extension, i.e. the pin moves away from the base).
- The small-angle map is the Jacobian at the home pose, ``δl = J q`` with rows
  ``[u_i, p_i × u_i]`` (``u_i`` the unit vector from base to pin). For the ShoreWestern layout
  (X actuators along ``x``, Y1 along ``y``, Z vertical) this is the source's [4.2] plus the
  vertical moment arm of the horizontal actuators (``p_z θ_y`` for X, ``−p_z θ_x`` for Y);
  ``drop_z_arm=True`` reproduces [4.2] exactly (the source assumes the horizontal actuators
  act at the platen's CG height).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rths.errors import ModelError
from rths.units import INCH

__all__ = [
    "PARALLEL_TOL_DEG",
    "SHOREWESTERN_PINS_IN",
    "TableGeometry",
    "actuator_jacobian",
    "actuator_lengths",
    "lengths_to_pose",
    "linear_map",
    "parallel_groups",
    "pose_from_lengths_linear",
    "rotation_matrix",
    "shorewestern_geometry",
    "uniaxial_geometry",
]

#: Pin locations of the UConn ShoreWestern 6-DOF table [Table 4.1], inches, platen frame.
SHOREWESTERN_PINS_IN: dict[str, tuple[float, float, float]] = {
    "X1": (-27.0, 21.0, -2.9375),
    "X2": (-27.0, -21.0, -2.9375),
    "Y1": (0.0, -27.0, -2.9375),
    "Z1": (-21.0, 0.0, -8.875),
    "Z2": (21.0, -21.0, -8.875),
    "Z3": (21.0, 21.0, -8.875),
}


def rotation_matrix(theta: np.ndarray) -> np.ndarray:
    """Rotation ``R = R_z(θ_z) R_y(θ_y) R_x(θ_x)`` for angles ``theta = (θx, θy, θz)`` (rad)."""
    cx, sx = np.cos(theta[0]), np.sin(theta[0])
    cy, sy = np.cos(theta[1]), np.sin(theta[1])
    cz, sz = np.cos(theta[2]), np.sin(theta[2])
    return np.array(
        [
            [cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx],
            [sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx],
            [-sy, cy * sx, cy * cx],
        ]
    )


@dataclass(frozen=True, eq=False)
class TableGeometry:
    """Actuator layout of a shake table.

    Parameters
    ----------
    names : tuple of str
        Actuator names, e.g. ``("X1", "X2", "Y1", "Z1", "Z2", "Z3")``.
    pins : ndarray, shape (n, 3)
        Pin points in the platen frame (m).
    bases : ndarray, shape (n, 3)
        Base (reaction) points in the global frame (m).
    stroke : ndarray, shape (n,)
        Stroke limit ``±stroke`` of each actuator (m).
    dofs : tuple of int
        The platen degrees of freedom the actuators drive (indices into the 6-pose); the
        others are guided (locked). A 6-DOF table drives all six, a uniaxial table ``(0,)``.

    Raises
    ------
    ModelError
        Mismatched shapes, coincident pin and base, non-positive stroke, or a layout whose
        Jacobian is singular on the driven DOFs (the field is named in the message).
    """

    names: tuple[str, ...]
    pins: np.ndarray
    bases: np.ndarray
    stroke: np.ndarray
    dofs: tuple[int, ...] = (0, 1, 2, 3, 4, 5)

    def __post_init__(self):
        pins = np.asarray(self.pins, dtype=float)
        bases = np.asarray(self.bases, dtype=float)
        stroke = np.broadcast_to(np.asarray(self.stroke, dtype=float), (len(self.names),)).copy()
        n = len(self.names)
        if pins.shape != (n, 3) or bases.shape != (n, 3):
            raise ModelError(
                f"pins and bases must have shape ({n}, 3), got {pins.shape} and {bases.shape}",
                where="table.actuators",
            )
        if len(set(self.names)) != n:
            raise ModelError(f"duplicate actuator names {self.names}", where="table.actuators")
        if not np.all(np.isfinite(pins)) or not np.all(np.isfinite(bases)):
            raise ModelError("non-finite pin or base coordinates", where="table.actuators")
        lengths = np.linalg.norm(pins - bases, axis=1)
        for name, length in zip(self.names, lengths, strict=True):
            if length < 1e-6:
                raise ModelError(
                    "pin and base points coincide", where=f"table.actuators.{name}.base"
                )
        for name, s in zip(self.names, stroke, strict=True):
            if not np.isfinite(s) or s <= 0:
                raise ModelError(
                    f"stroke limit must be positive, got {s}",
                    where=f"table.actuators.{name}.stroke",
                )
            if s >= 0.9 * lengths[self.names.index(name)]:
                raise ModelError(
                    "stroke limit is not smaller than the actuator length",
                    where=f"table.actuators.{name}.stroke",
                )
        dofs = tuple(int(d) for d in self.dofs)
        if len(dofs) != n or len(set(dofs)) != n or any(d < 0 or d > 5 for d in dofs):
            raise ModelError(
                f"{n} actuators need {n} distinct driven DOFs in 0..5, got {dofs}",
                where="table.dofs",
            )
        object.__setattr__(self, "pins", pins)
        object.__setattr__(self, "bases", bases)
        object.__setattr__(self, "stroke", stroke)
        object.__setattr__(self, "dofs", dofs)
        J = _home_jacobian(pins, bases)[:, list(dofs)]
        sv = np.linalg.svd(J, compute_uv=False)
        scale = max(1.0, float(np.max(np.abs(pins))))
        if sv[-1] < 1e-6 * scale * sv[0] or sv[0] == 0:
            raise ModelError(
                "actuator layout is kinematically singular "
                f"(condition {sv[0] / max(sv[-1], 1e-300):.3g})",
                where="table.actuators",
                hint="check the pin and base points: the actuator lines must constrain every "
                "driven platen DOF",
            )

    @property
    def n(self) -> int:
        """Number of actuators."""
        return len(self.names)

    @property
    def home_lengths(self) -> np.ndarray:
        """Pin-to-base lengths at the home pose (m)."""
        return np.linalg.norm(self.pins - self.bases, axis=1)


def _home_jacobian(pins: np.ndarray, bases: np.ndarray) -> np.ndarray:
    u = pins - bases
    u = u / np.linalg.norm(u, axis=1, keepdims=True)
    return np.hstack([u, np.cross(pins, u)])


def _full_pose(geom: TableGeometry, pose: np.ndarray) -> np.ndarray:
    pose = np.asarray(pose, dtype=float)
    if pose.shape[-1] == 6:
        return pose
    if pose.shape[-1] == len(geom.dofs):
        full = np.zeros((*pose.shape[:-1], 6))
        full[..., list(geom.dofs)] = pose
        return full
    raise ModelError(f"pose must have 6 (or {len(geom.dofs)}) components, got {pose.shape[-1]}")


def actuator_lengths(geom: TableGeometry, pose: np.ndarray) -> np.ndarray:
    """Exact (nonlinear) actuator length changes for one pose or a stack of poses.

    Parameters
    ----------
    geom : TableGeometry
    pose : array_like, shape (6,) or (n_poses, 6)
        Platen pose(s) ``(t_x, t_y, t_z, θ_x, θ_y, θ_z)`` in m and rad.

    Returns
    -------
    ndarray, shape (n_act,) or (n_poses, n_act)
        Length changes ``δl`` (m), positive for extension.
    """
    pose = _full_pose(geom, pose)
    single = pose.ndim == 1
    poses = np.atleast_2d(pose)
    out = np.empty((poses.shape[0], geom.n))
    L0 = geom.home_lengths
    for k, q in enumerate(poses):
        R = rotation_matrix(q[3:])
        d = geom.pins @ R.T + q[:3] - geom.bases
        out[k] = np.linalg.norm(d, axis=1) - L0
    return out[0] if single else out


def actuator_jacobian(geom: TableGeometry, pose: np.ndarray | None = None) -> np.ndarray:
    """Exact Jacobian ``∂δl/∂q`` (n_act × 6) at a pose (the home pose by default)."""
    q = np.zeros(6) if pose is None else _full_pose(geom, pose)
    R = rotation_matrix(q[3:])
    d = geom.pins @ R.T + q[:3] - geom.bases
    u = d / np.linalg.norm(d, axis=1, keepdims=True)
    J = np.empty((geom.n, 6))
    J[:, :3] = u
    h = 1e-7
    for k in range(3):
        tp = q[3:].copy()
        tm = q[3:].copy()
        tp[k] += h
        tm[k] -= h
        dR = (rotation_matrix(tp) - rotation_matrix(tm)) / (2 * h)
        J[:, 3 + k] = np.einsum("ij,ij->i", u, geom.pins @ dR.T)
    return J


def linear_map(geom: TableGeometry, *, drop_z_arm: bool = False) -> np.ndarray:
    """Small-angle map ``δl = J q`` (n_act × 6) at the home pose.

    With ``drop_z_arm=True`` the moment arms of horizontal actuators about horizontal axes
    (``p_z``) are dropped, which is the source's equation [4.2].
    """
    J = _home_jacobian(geom.pins, geom.bases)
    if drop_z_arm:
        u = J[:, :3]
        horizontal = np.abs(u[:, 2]) < 1e-9
        J[horizontal, 3] = 0.0
        J[horizontal, 4] = 0.0
    return J


#: largest angle (degrees) between two actuators' lines of action that :func:`parallel_groups`
#: still takes as parallel (a built table's parallel actuators are parallel to far better)
PARALLEL_TOL_DEG = 1.0


def parallel_groups(
    directions: np.ndarray, tolerance_deg: float = PARALLEL_TOL_DEG
) -> list[tuple[int, ...]]:
    """Actuators with parallel lines of action, as groups of row indices.

    Parameters
    ----------
    directions : ndarray, shape (n, 3)
        Each actuator's line of action (any length, either sense: the translational part
        ``u_i`` of the small-angle map's rows ``[u_i, p_i × u_i]``, :func:`linear_map`).
        A row that is zero or not finite (the direction is not known) is a group of its own.
    tolerance_deg : float
        Largest angle between two lines still taken as parallel.

    Returns
    -------
    list of tuple of int
        The groups in the order of their first actuator, each in row order (the ShoreWestern
        layout: ``[(X1, X2), (Y1,), (Z1, Z2, Z3)]``). Membership is decided against each
        group's first actuator.
    """
    u = np.atleast_2d(np.asarray(directions, dtype=float))
    norm = np.linalg.norm(u, axis=1)
    known = np.isfinite(norm) & (norm > 1e-12)
    cos_tol = np.cos(np.deg2rad(float(tolerance_deg)))
    groups: list[list[int]] = []
    for i in range(u.shape[0]):
        for g in groups:
            j = g[0]
            if known[i] and known[j] and abs(u[i] @ u[j]) >= cos_tol * norm[i] * norm[j]:
                g.append(i)
                break
        else:
            groups.append([i])
    return [tuple(g) for g in groups]


def pose_from_lengths_linear(
    geom: TableGeometry, lengths: np.ndarray, *, drop_z_arm: bool = False
) -> np.ndarray:
    """Inverse of the small-angle map: pose(s) from length changes (m → m, rad).

    ``lengths`` has shape ``(n_act,)`` or ``(n_samples, n_act)``; locked DOFs are zero.
    """
    J = linear_map(geom, drop_z_arm=drop_z_arm)[:, list(geom.dofs)]
    lengths = np.asarray(lengths, dtype=float)
    sub = np.linalg.solve(J, lengths.T).T
    out = np.zeros((*lengths.shape[:-1], 6))
    out[..., list(geom.dofs)] = sub
    return out


def lengths_to_pose(
    geom: TableGeometry, lengths: np.ndarray, *, tol: float = 1e-12, max_iter: int = 30
) -> np.ndarray:
    """Exact forward kinematics: the pose whose exact length changes equal ``lengths``.

    Newton iteration on the driven DOFs, started from the small-angle inverse.

    Raises
    ------
    ModelError
        If Newton does not converge (a pose far outside the workspace).
    """
    lengths = np.asarray(lengths, dtype=float)
    single = lengths.ndim == 1
    target = np.atleast_2d(lengths)
    dofs = list(geom.dofs)
    out = np.empty((target.shape[0], 6))
    for k, l_k in enumerate(target):
        q = pose_from_lengths_linear(geom, l_k)
        for _ in range(max_iter):
            r = actuator_lengths(geom, q) - l_k
            if np.max(np.abs(r)) < tol:
                break
            J = actuator_jacobian(geom, q)[:, dofs]
            q[dofs] -= np.linalg.solve(J, r)
        else:
            raise ModelError(
                f"forward kinematics did not converge for lengths {l_k} m",
                where="table.kinematics",
            )
        out[k] = q
    return out[0] if single else out


def shorewestern_geometry(
    *,
    horizontal_length: float = 60 * INCH,
    vertical_length: float = 60 * INCH,
    stroke_horizontal: float = 3.0 * INCH,
    stroke_vertical: float = 2.5 * INCH,
    pins: dict[str, Sequence[float]] | None = None,
) -> TableGeometry:
    """The UConn ShoreWestern 6-DOF table layout (pins from [Table 4.1]).

    Base points are our choice (the source does not give them): X1/X2 bases lie
    ``horizontal_length`` behind their pins along ``−x`` (the actuators push along ``+x``),
    Y1's base lies ``horizontal_length`` along ``−y``, Z bases ``vertical_length`` straight
    below their pins. All actuator lines are therefore exactly along a global axis at the home
    pose, which makes the Jacobian the source's small-angle map (plus the ``p_z`` arms).

    Parameters
    ----------
    horizontal_length, vertical_length : float
        Pin-to-base lengths at the home pose (m); default 60 in each (long enough that the
        small-angle map stays within 1 % for single-axis poses up to 1 in or 1°).
    stroke_horizontal, stroke_vertical : float
        Stroke limits (m); defaults ±3 in and ±2.5 in [4.4].
    pins : dict, optional
        Override pin points (m, platen frame) by actuator name.
    """
    names = ("X1", "X2", "Y1", "Z1", "Z2", "Z3")
    p = {k: np.asarray(v, float) * INCH for k, v in SHOREWESTERN_PINS_IN.items()}
    if pins:
        for k, v in pins.items():
            p[k] = np.asarray(v, dtype=float)
    P = np.array([p[k] for k in names])
    axis = {"X": np.array([1.0, 0, 0]), "Y": np.array([0, 1.0, 0]), "Z": np.array([0, 0, 1.0])}
    B = np.array(
        [
            P[i] - axis[k[0]] * (vertical_length if k[0] == "Z" else horizontal_length)
            for i, k in enumerate(names)
        ]
    )
    stroke = np.array([stroke_vertical if k[0] == "Z" else stroke_horizontal for k in names])
    return TableGeometry(names=names, pins=P, bases=B, stroke=stroke)


def uniaxial_geometry(
    *, length: float = 40 * INCH, stroke: float = 3.0 * INCH, name: str = "X1"
) -> TableGeometry:
    """A uniaxial table: one actuator along ``x`` at the platen origin, platen guided in x."""
    return TableGeometry(
        names=(name,),
        pins=np.zeros((1, 3)),
        bases=np.array([[-length, 0.0, 0.0]]),
        stroke=np.array([stroke]),
        dofs=(0,),
    )
