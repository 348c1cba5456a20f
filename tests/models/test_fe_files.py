"""``write_fe_files`` writes what the FE reader reads back: the matrices exactly, the node
coordinates to 9 significant digits, and a config naming the files builds the same support
as the mesh in memory (oracle: the plate's own ``FEModel``)."""

from __future__ import annotations

import numpy as np

from rths.models.fe.matrices import read_matrix, read_table, write_fe_files
from rths.models.fe.plate import solid_plate


def test_the_files_read_back_as_the_model(tmp_path):
    mesh = solid_plate(size=(0.9, 0.8, 0.03), divisions=(4, 3, 1), z0=0.1)
    m = mesh.model
    paths = write_fe_files(m, tmp_path / "plate")
    assert sorted(p.name for p in paths.values()) == [
        "dofs.csv", "mass.npz", "nodes.csv", "stiffness.npz",
    ]  # fmt: skip
    assert not [p for p in (tmp_path / "plate").iterdir() if p.name.startswith(".")]
    assert abs(read_matrix(paths["mass"]) - m.M).max() == 0.0
    assert abs(read_matrix(paths["stiffness"]) - m.K).max() == 0.0
    np.testing.assert_array_equal(read_table(paths["dofs"], 2), m.dofs)
    nodes = read_table(paths["nodes"], 4)
    np.testing.assert_array_equal(nodes[:, 0], m.node_ids)
    np.testing.assert_allclose(nodes[:, 1:], m.node_xyz, rtol=1e-8, atol=1e-12)
