"""Write the FE matrices of examples/fe_plate.toml (run once; the files are shipped too).

A 36 × 33 × 1 in steel plate of 24 × 12 × 1 solid (8-node brick) elements, 1950 DOFs,
free-free: its mass and stiffness as scipy.sparse NPZ files, its DOF table (node,
component) and node table (id, x, y, z) as CSV, SI units, the bottom face 4 in above the
ground. The interface nodes lie on the top face under the notional equipment's isolators
(±9 × ±5.5 in), the ground isolators' nodes on the bottom face at ±15 × ±11 in.

Run: ``python examples/fe_plate.py [FOLDER]`` (default: ``fe_plate`` beside this script).
"""

from __future__ import annotations

import sys
from pathlib import Path

from rths.models.fe.matrices import write_fe_files
from rths.models.fe.plate import solid_plate
from rths.units import INCH


def write(folder: Path) -> None:
    mesh = solid_plate(size=(36 * INCH, 33 * INCH, 1 * INCH), divisions=(24, 12, 1), z0=4 * INCH)
    m = mesh.model
    write_fe_files(m, folder)
    top = [mesh.node_at(x * INCH, y * INCH, "top") for x in (9, -9) for y in (5.5, -5.5)]
    bottom = [mesh.node_at(x * INCH, y * INCH, "bottom") for x in (15, -15) for y in (11, -11)]
    print(f"{m.n} DOFs in {folder}; interface nodes {top}, ground nodes {bottom}")


if __name__ == "__main__":
    write(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).with_name("fe_plate"))
