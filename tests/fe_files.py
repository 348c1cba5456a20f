"""A small FE support for tests: ``examples/fe_plate.toml`` with its plate meshed coarsely
(12 × 6 × 1 bricks, 546 DOFs: nodes every 3 in along x and 5.5 in along y, so the example's
interface and ground nodes exist), written to a folder as NPZ and CSV files."""

from __future__ import annotations

import tomllib
from pathlib import Path

import tomli_w

from rths.models.fe.matrices import write_fe_files
from rths.models.fe.plate import solid_plate
from rths.units import INCH

__all__ = ["INCH", "small_config", "write_plate"]

ROOT = Path(__file__).resolve().parents[1]


def write_plate(folder: Path) -> dict:
    """The coarse plate's files in ``folder``; returns the matrices and tables."""
    mesh = solid_plate(size=(36 * INCH, 33 * INCH, 1 * INCH), divisions=(12, 6, 1), z0=4 * INCH)
    m = mesh.model
    write_fe_files(m, folder)
    top = [mesh.node_at(x * INCH, y * INCH, "top") for x in (9, -9) for y in (5.5, -5.5)]
    bottom = [mesh.node_at(x * INCH, y * INCH, "bottom") for x in (15, -15) for y in (11, -11)]
    return {"model": m, "top": top, "bottom": bottom}


def small_config(folder: Path, *, uniaxial: bool = True, **support) -> Path:
    """A config of the coarse plate in ``folder`` (written there); ``support`` overrides
    keys of ``[support]``. Uniaxial (lateral coupling, 0.5–10 Hz) unless told."""
    plate = write_plate(folder / "plate")
    data = tomllib.loads((ROOT / "examples" / "fe_plate.toml").read_text(encoding="utf-8"))
    s = data["support"]
    for key in ("mass", "stiffness", "dofs", "nodes"):
        s[key] = str(folder / "plate" / Path(s[key]).name)
    s["interface"]["nodes"] = plate["top"]
    s["isolators"]["nodes"] = plate["bottom"]
    s["reduction"]["check_points"] = 8
    s.update(support)
    data["analysis"]["n_freq"] = 600
    if uniaxial:
        data["name"] = "fe-plate-small-uniaxial"
        data["test"]["coupling"] = "lateral"
        data["test"]["band_hz"] = [0.5, 10.0]
        data["lab"]["table"] = "uniaxial"
        data["support"]["reduction"]["cutoff_hz"] = 30.0
    path = folder / "fe_small.toml"
    path.write_text(tomli_w.dumps(data), encoding="utf-8")
    return path
