"""Nested metadata dicts through HDF5 groups and back."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from rths.errors import DataError
from rths.io.h5tree import check_tree, read_tree, write_tree


def round_trip(tree, tmp_path):
    norm = check_tree(tree)
    with h5py.File(tmp_path / "t.h5", "w") as f:
        write_tree(f.create_group("m"), norm)
    with h5py.File(tmp_path / "t.h5", "r") as f:
        return read_tree(f["m"])


def assert_same(a, b):
    assert type(a) is type(b), (a, b)
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            assert_same(a[k], b[k])
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape
        assert a.tobytes() == b.tobytes()
    else:
        assert a == b


def test_round_trip_exact(tmp_path):
    tree = {
        "compensator": {
            "A": np.array([[0.5, -1e-300], [np.pi, 7.0]]),
            "b": np.arange(5, dtype=np.int32),
            "mask": np.array([True, False]),
            "poles": np.array([1 + 2j, -3.5j]),
            "gain": np.array(2.25),  # 0-d array stays an array
            "order": 4,
            "dt": 1e-3,
            "name": "λ-comp",
            "enabled": True,
            "z": 1 - 1j,
            "inputs": ["x", "y"],
            "empty": {},
        },
        "nan": float("nan"),
        "big": 2**62,
        "no_names": [],
    }
    back = round_trip(tree, tmp_path)
    nan = back.pop("nan")
    assert isinstance(nan, float) and np.isnan(nan)
    expected = dict(tree)
    del expected["nan"]
    assert_same(back, expected)


def test_numpy_scalars_come_back_as_python_scalars(tmp_path):
    back = round_trip(
        {"f": np.float32(0.1), "i": np.int16(-3), "b": np.bool_(True), "t": ("a",)}, tmp_path
    )
    assert_same(back, {"f": float(np.float32(0.1)), "i": -3, "b": True, "t": ["a"]})


@pytest.mark.parametrize(
    ("tree", "where"),
    [
        ({"a": None}, "metadata.a"),
        ({"a": {"b": [1.0, 2.0]}}, "metadata.a.b"),
        ({"a": np.array(["x"])}, "metadata.a"),
        ({"a": np.array([object()])}, "metadata.a"),
        ({"a/b": 1}, "metadata"),
        ({"": 1}, "metadata"),
        ({3: 1}, "metadata"),
        ({"n": 2**63}, "metadata.n"),
    ],
)
def test_refused_values_name_their_key(tree, where):
    with pytest.raises(DataError) as info:
        check_tree(tree)
    assert info.value.where == where


def test_tree_must_be_a_dict():
    with pytest.raises(DataError, match="must be a dict"):
        check_tree([1])
