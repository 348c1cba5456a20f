"""Shared fixtures: the bundled example systems."""

from __future__ import annotations

from pathlib import Path

import pytest

from rths.models.notional import load_notional

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


@pytest.fixture(scope="session")
def example_paths() -> dict[str, Path]:
    return {
        "6dof": EXAMPLES / "notional_6dof.toml",
        "uniaxial": EXAMPLES / "notional_uniaxial.toml",
    }


@pytest.fixture(scope="session")
def system_6dof(example_paths):
    return load_notional(example_paths["6dof"])


@pytest.fixture(scope="session")
def system_uniaxial(example_paths):
    return load_notional(example_paths["uniaxial"])
