"""Finite-element matrices from files: Matrix Market, NPZ, MAT and NASTRAN bulk data.

An FE model here is what an FE program exports after its constraints are applied: the mass
and stiffness (and optionally damping) matrices of the independent DOFs, the *DOF table*
(row ``i`` of the matrices is component ``c`` of node ``n``; components 1–3 translations
along global x, y, z, 4–6 rotations about them, the NASTRAN convention in the basic
system) and the node coordinates.

Formats (:func:`read_matrix`; a container's entry is picked by ``name``):

- Matrix Market (``.mtx``, ``.mm``), coordinate or array, ``symmetric`` or ``general``;
- NPZ: a ``scipy.sparse.save_npz`` file (one matrix), or an ``numpy.savez`` container of
  dense arrays (``name`` required when it holds several);
- MAT (v5, ``scipy.io.loadmat``): a dense or sparse variable (``name`` required when it
  holds several);
- NASTRAN bulk data (``.bdf``, ``.dat``, ``.nas``, ``.blk``): ``DMIG`` matrices (square,
  ``IFO`` 6 symmetric or 1 square, real), small-field, large-field (``*``) and free-field
  (comma) cards; the DOF table comes from the matrix's own ``(GRID, C)`` pairs and the node
  coordinates from the ``GRID`` cards (basic system). OP2/OP4 files are refused with a
  hint: pyNastran 1.4.1 needs numpy < 2 and cannot be installed beside rths.

DOF tables and node tables (:func:`read_table`): CSV (comma, semicolon or whitespace
separated, ``#`` comments, an optional header line), NPZ or MAT arrays; ``(n, 2)`` integers
``node, component`` and ``(n_nodes, 4)`` ``id, x, y, z``.

Units (:class:`FEUnits`): the matrices and coordinates are in one consistent unit set with
the second as time, stated as a length and a force unit (mass then in force·s²/length:
``in`` and ``lbf`` give lbf·s²/in, ``mm`` and ``N`` give tonnes). :func:`to_si` scales
translational DOFs by the length unit and forces by the force unit, which keeps the
matrices symmetric (``K_SI = S_F K S_u⁻¹``).

Every problem is one :class:`~rths.errors.ModelError` naming the file and what is wrong.
"""

from __future__ import annotations

import csv
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.io
import scipy.sparse as sp

from rths.errors import ModelError

__all__ = [
    "BULK_SUFFIXES",
    "FEModel",
    "FEUnits",
    "read_bulk_data",
    "read_matrix",
    "read_table",
    "to_si",
    "write_fe_files",
]

BULK_SUFFIXES = (".bdf", ".dat", ".nas", ".blk", ".bulk")
_MTX = (".mtx", ".mm")


@dataclass(frozen=True)
class FEUnits:
    """The unit set of an FE model: ``length`` (m per unit) and ``force`` (N per unit);
    time in seconds, mass in force·s²/length."""

    length: float = 1.0
    force: float = 1.0


@dataclass(frozen=True, eq=False)
class FEModel:
    """Mass, stiffness and optional damping matrices with their DOF and node tables.

    Attributes
    ----------
    M, K : (n, n) scipy.sparse.csr_array, symmetric
    C : (n, n) csr_array or None
        A given damping matrix.
    dofs : (n, 2) int64
        ``node, component`` of each matrix row (components 1–6).
    node_ids : (n_nodes,) int64, node_xyz : (n_nodes, 3)
        Node coordinates (in the model's length unit until :func:`to_si`).
    source : str
        Where it came from (for messages).
    """

    M: sp.csr_array
    K: sp.csr_array
    C: sp.csr_array | None
    dofs: np.ndarray
    node_ids: np.ndarray
    node_xyz: np.ndarray
    source: str = "fe model"

    @property
    def n(self) -> int:
        return int(self.M.shape[0])

    def node_index(self) -> dict[int, int]:
        return {int(i): k for k, i in enumerate(self.node_ids)}

    def dof_index(self) -> dict[tuple[int, int], int]:
        """``(node, component) → row``."""
        return {(int(n), int(c)): i for i, (n, c) in enumerate(self.dofs)}

    def xyz(self, node: int, where: str = "") -> np.ndarray:
        """Coordinates of ``node``; refused when the node table has no such node."""
        idx = np.flatnonzero(self.node_ids == node)
        if idx.size == 0:
            raise ModelError(
                f"node {node} is not in the node table of {self.source}", where=where or None
            )
        return self.node_xyz[idx[0]]


# -- matrices -------------------------------------------------------------------------------
#: what the readers raise on a damaged or foreign file (a truncated zip, a bad MAT header)
_UNREADABLE = (
    OSError, ValueError, TypeError, KeyError, IndexError, EOFError, UnicodeDecodeError,
    zipfile.BadZipFile, scipy.io.matlab.MatReadError,
)  # fmt: skip


def _as_csr(value, where: str) -> sp.csr_array:
    if sp.issparse(value):
        A = sp.csr_array(value, dtype=None)
    else:
        arr = np.asarray(value)
        if arr.dtype == object or arr.ndim != 2:
            raise ModelError(f"is not a 2-D numeric matrix (shape {arr.shape})", where=where)
        A = sp.csr_array(arr)
    if np.iscomplexobj(A.data):
        raise ModelError("is complex; mass, stiffness and damping must be real", where=where)
    try:
        A = A.astype(float)
    except (TypeError, ValueError):
        raise ModelError("is not numeric", where=where) from None
    if not np.all(np.isfinite(A.data)):
        raise ModelError("has non-finite entries", where=where)
    return A


def _pick(entries: dict, name: str | None, where: str, kind: str):
    if name is not None:
        if name not in entries:
            raise ModelError(
                f"has no {kind} {name!r} (it holds {sorted(entries) or 'none'})", where=where
            )
        return entries[name]
    if len(entries) != 1:
        raise ModelError(
            f"holds {len(entries)} {kind}s {sorted(entries)}; name the one to use "
            "(file = ..., name = ...)",
            where=where,
        )
    return next(iter(entries.values()))


def read_matrix(path: str | Path, name: str | None = None) -> sp.csr_array:
    """One real matrix from a Matrix Market, NPZ, MAT or NASTRAN bulk-data (DMIG) file.

    Raises
    ------
    ModelError
        A missing or unreadable file, no such entry, several entries and no ``name``, a
        non-numeric, complex, non-finite or non-2-D matrix.
    """
    path = Path(path)
    where = f"{path}" + (f":{name}" if name else "")
    if not path.is_file():
        raise ModelError("file not found", where=str(path))
    suffix = path.suffix.lower()
    try:
        if suffix in _MTX:
            return _as_csr(scipy.io.mmread(path), where)
        if suffix == ".npz":
            return _as_csr(_read_npz(path, name, where), where)
        if suffix == ".mat":
            data = {k: v for k, v in scipy.io.loadmat(path).items() if not k.startswith("__")}
            return _as_csr(_pick(data, name, where, "variable"), where)
        if suffix in BULK_SUFFIXES:
            bulk = read_bulk_data(path)
            mat = _pick(bulk.matrices, name.upper() if name else None, where, "DMIG matrix")
            return mat[0]
        if suffix in (".op2", ".op4"):
            raise ModelError(
                "NASTRAN OP2/OP4 files need pyNastran, whose release 1.4.1 requires numpy < 2 "
                "(rths needs numpy ≥ 2)",
                where=where,
                hint="export the matrices as DMIG bulk data (PARAM,EXTOUT / DMIGPCH), Matrix "
                "Market or MAT",
            )
    except ModelError:
        raise
    except _UNREADABLE as exc:
        raise ModelError(f"cannot be read as a matrix: {exc}", where=where) from None
    raise ModelError(
        f"unknown matrix format {suffix or '(no suffix)'!r}",
        where=where,
        hint="use .mtx, .npz, .mat or NASTRAN bulk data (.bdf, .dat) with DMIG",
    )


def _read_npz(path: Path, name: str | None, where: str):
    with np.load(path, allow_pickle=False) as z:
        keys = set(z.files)
        if {"format", "shape", "data"} <= keys and name is None:
            return sp.load_npz(path)
        entries = {k: z[k] for k in z.files}
    return _pick(entries, name, where, "array")


# -- tables ---------------------------------------------------------------------------------
def read_table(path: str | Path, columns: int, name: str | None = None) -> np.ndarray:
    """A numeric table of ``columns`` columns from CSV, NPZ or MAT (module notes)."""
    path = Path(path)
    where = f"{path}" + (f":{name}" if name else "")
    if not path.is_file():
        raise ModelError("file not found", where=str(path))
    suffix = path.suffix.lower()
    try:
        if suffix == ".npz":
            arr = np.asarray(_read_npz(path, name, where))
        elif suffix == ".mat":
            data = {k: v for k, v in scipy.io.loadmat(path).items() if not k.startswith("__")}
            arr = np.asarray(_pick(data, name, where, "variable"))
        else:
            arr = _read_csv(path, where)
    except ModelError:
        raise
    except _UNREADABLE as exc:
        raise ModelError(f"cannot be read as a table: {exc}", where=where) from None
    if arr.ndim != 2 or arr.shape[1] != columns or arr.shape[0] == 0:
        raise ModelError(
            f"needs {columns} columns and at least one row, got {arr.shape}", where=where
        )
    arr = np.asarray(arr, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ModelError("has non-finite entries", where=where)
    return arr


def _read_csv(path: Path, where: str) -> np.ndarray:
    rows = []
    for lineno, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        if "," in text or ";" in text:
            parts = next(csv.reader([text.replace(";", ",")]))
        else:
            parts = text.split()
        try:
            rows.append([float(p) for p in parts])
        except ValueError:
            if not rows:
                continue  # a header line
            raise ModelError(f"line {lineno} is not numeric: {text!r}", where=where) from None
    if not rows:
        raise ModelError("has no rows", where=where)
    if len({len(r) for r in rows}) != 1:
        raise ModelError("rows have different numbers of columns", where=where)
    return np.array(rows)


# -- NASTRAN bulk data ----------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class BulkData:
    """What :func:`read_bulk_data` takes from a bulk-data file.

    ``matrices``: name → ``(matrix, dofs)`` with the DOF table of its rows; ``grids``:
    ``(n, 4)`` ``id, x, y, z`` (basic system).
    """

    matrices: dict
    grids: np.ndarray


def _cards(text: str, where: str):
    """Bulk-data cards as lists of field strings (small, large and free field, with
    continuations)."""
    cards: list[list[str]] = []
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.split("$", 1)[0].rstrip()
        if not line.strip():
            continue
        upper = line.upper()
        if upper.startswith(("BEGIN", "ENDDATA", "INCLUDE")) or upper.strip().startswith(
            ("SOL", "CEND", "TIME")
        ):
            continue
        if "," in line:
            fields = [f.strip() for f in line.split(",")][:9]
        elif line[:8].rstrip().endswith("*") or line.startswith("*"):
            body = line[8:].ljust(64)
            fields = [line[:8].strip()] + [body[i : i + 16].strip() for i in range(0, 64, 16)]
        else:
            body = line[8:].ljust(64)
            fields = [line[:8].strip()] + [body[i : i + 8].strip() for i in range(0, 64, 8)]
        head = fields[0]
        if head in ("", "+", "*") or head.startswith(("+", "*")):
            if not cards:
                raise ModelError(f"line {lineno}: a continuation without a card", where=where)
            cards[-1].extend(fields[1:])
        else:
            cards.append([head.rstrip("*").upper(), *fields[1:]])
    return cards


_NUM = re.compile(r"^([+-]?\d*\.?\d*)([+-]\d+)$")


def _float(s: str, where: str) -> float:
    s = s.strip().upper().replace("D", "E")
    if not s:
        return 0.0
    try:
        return float(s)
    except ValueError:
        m = _NUM.match(s)  # NASTRAN's "1.5-3" for 1.5e-3
        if m:
            return float(f"{m.group(1)}e{m.group(2)}")
        raise ModelError(f"{s!r} is not a number", where=where) from None


def _int(s: str, where: str) -> int:
    try:
        return int(s.strip())
    except ValueError:
        raise ModelError(f"{s!r} is not an integer", where=where) from None


def read_bulk_data(path: str | Path) -> BulkData:
    """``GRID`` cards and real square ``DMIG`` matrices of a NASTRAN bulk-data file."""
    path = Path(path)
    where = str(path)
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except (OSError, UnicodeDecodeError) as exc:
        raise ModelError(f"cannot be read: {exc}", where=where) from None
    grids, headers, entries = [], {}, {}
    for card in _cards(text, where):
        head = card[0]
        if head == "GRID":
            f = card + [""] * 8
            if f[2].strip() not in ("", "0") or f[6].strip() not in ("", "0"):
                raise ModelError(
                    f"GRID {f[1]} uses coordinate system {f[2] or f[6]}; only the basic "
                    "system is read",
                    where=where,
                )
            grids.append([_int(f[1], where), *(_float(f[i], where) for i in (3, 4, 5))])
        elif head == "DMIG":
            name = card[1].strip().upper()
            if card[2].strip() == "0":  # header
                f = card + [""] * 8
                ifo, tin = _int(f[3], where), _int(f[4], where)
                if ifo not in (1, 6) or tin not in (1, 2):
                    raise ModelError(
                        f"DMIG {name}: form {ifo} / type {tin} is not read (square real "
                        "matrices, IFO 1 or 6, TIN 1 or 2)",
                        where=where,
                    )
                headers[name] = ifo
                entries.setdefault(name, [])
            else:
                gj, cj = _int(card[2], where), _int(card[3] or "0", where)
                rest = card[5:] if len(card) > 4 else []
                for k in range(0, len(rest) - 2, 4):
                    gi, ci, a = rest[k : k + 3]
                    if not gi.strip():
                        continue
                    entries.setdefault(name, []).append(
                        (gj, cj, _int(gi, where), _int(ci or "0", where), _float(a, where))
                    )
    matrices = {}
    for name, items in entries.items():
        if name not in headers:
            raise ModelError(f"DMIG {name} has columns but no header card", where=where)
        if not items:
            raise ModelError(f"DMIG {name} has no entries", where=where)
        dofs = sorted({(g, c) for g, c, *_ in items} | {(gi, ci) for _, _, gi, ci, _ in items})
        index = {d: i for i, d in enumerate(dofs)}
        r = np.array([index[(gi, ci)] for _, _, gi, ci, _ in items])
        c = np.array([index[(gj, cj)] for gj, cj, *_ in items])
        v = np.array([a for *_, a in items])
        n = len(dofs)
        A = sp.coo_array((v, (r, c)), shape=(n, n)).tocsr()
        if headers[name] == 6:  # symmetric: one triangle given
            off = sp.coo_array((v[r != c], (c[r != c], r[r != c])), shape=(n, n)).tocsr()
            A = (A + off).tocsr()
        comps = np.array([[g, max(ci, 1)] for g, ci in dofs], dtype=np.int64)
        matrices[name] = (A, comps)
    g = np.array(grids, dtype=float).reshape(-1, 4)
    return BulkData(matrices, g)


# -- units ----------------------------------------------------------------------------------
def to_si(model: FEModel, units: FEUnits) -> FEModel:
    """``model`` in SI units (module notes): rows and columns of translational DOFs scale
    by the length unit, forces by the force unit; node coordinates by the length unit."""
    L, F = float(units.length), float(units.force)
    if L == 1.0 and F == 1.0:
        return model
    rot = model.dofs[:, 1] >= 4
    s_u = np.where(rot, 1.0, L)  # SI displacement per model displacement
    s_f = np.where(rot, F * L, F)  # SI force per model force
    left, right = sp.diags_array(s_f), sp.diags_array(1.0 / s_u)

    def conv(A):
        return None if A is None else sp.csr_array(left @ A @ right)

    return FEModel(
        conv(model.M), conv(model.K), conv(model.C), model.dofs, model.node_ids,
        model.node_xyz * L, model.source,
    )  # fmt: skip


def write_fe_files(model: FEModel, folder: str | Path) -> dict[str, Path]:
    """Write ``model`` as the files a ``[support] model = "fe"`` config names: ``mass.npz``
    and ``stiffness.npz`` (``scipy.sparse.save_npz``), ``dofs.csv`` (node, component) and
    ``nodes.csv`` (id, x, y, z), in the model's units, each written atomically.

    Returns ``{"mass", "stiffness", "dofs", "nodes": path}``; :func:`read_matrix` and
    :func:`read_table` read them back. The damping matrix, if any, is not written.
    """
    from rths.io.atomic import write_with

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)

    def table(path, rows, fmt, header):
        np.savetxt(path, rows, fmt=fmt, delimiter=",", header=header)

    nodes = np.column_stack([model.node_ids, model.node_xyz])
    return {
        "mass": write_with(sp.save_npz, folder / "mass.npz", sp.csr_array(model.M)),
        "stiffness": write_with(sp.save_npz, folder / "stiffness.npz", sp.csr_array(model.K)),
        "dofs": write_with(table, folder / "dofs.csv", model.dofs, "%d", "node,component"),
        "nodes": write_with(
            table, folder / "nodes.csv", nodes, ["%d", "%.9g", "%.9g", "%.9g"], "id,x,y,z"
        ),
    }
