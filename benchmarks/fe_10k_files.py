"""The 10 000-state FE support of ``benchmarks/bench_fe_10k_run.py``: ``examples/fe_plate.toml``
with its plate meshed finely (24 × 24 × 2 bricks, 5 625 DOFs) and the reduction keeping
5 000 modes — 10 000 states in the loop."""

from __future__ import annotations

import tomllib
from pathlib import Path

import tomli_w

from rths.models.fe.matrices import write_fe_files
from rths.models.fe.plate import solid_plate
from rths.units import INCH

__all__ = ["CUTOFF_HZ", "N_MODES", "fine_config"]

ROOT = Path(__file__).resolve().parents[1]
#: modes kept: 5 000 of the 5 625, the cut-off between modes 5 000 and 5 001 of the free
#: plate (Sturm counts: 5 000 below 260 400 and 260 531 Hz, 5 001 below 260 531.24 Hz)
N_MODES = 5000
CUTOFF_HZ = 260_500.0


def fine_config(folder: Path, **run) -> Path:
    """Write the fine plate's files and a config of it in ``folder``; ``run`` overrides
    keys of ``[run]``."""
    mesh = solid_plate(size=(36 * INCH, 33 * INCH, 1 * INCH), divisions=(24, 24, 2), z0=4 * INCH)
    write_fe_files(mesh.model, folder)
    data = tomllib.loads((ROOT / "examples" / "fe_plate.toml").read_text(encoding="utf-8"))
    s = data["support"]
    for key in ("mass", "stiffness", "dofs", "nodes"):
        s[key] = str(folder / Path(s[key]).name)
    s["interface"]["nodes"] = [
        mesh.node_at(x * INCH, y * INCH, "top") for x in (9, -9) for y in (5.5, -5.5)
    ]
    s["isolators"]["nodes"] = [
        mesh.node_at(x * INCH, y * INCH, "bottom") for x in (15, -15) for y in (11, -11)
    ]
    s["reduction"]["cutoff_hz"] = CUTOFF_HZ
    s["reduction"]["check_points"] = 0  # the interface FRF check is its own test
    data["name"] = "fe-plate-10k"
    data["run"].update(run)
    path = folder / "fe_10k.toml"
    path.write_text(tomli_w.dumps(data), encoding="utf-8")
    return path
