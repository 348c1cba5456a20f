"""Shared fixtures: the bundled example systems; the machine shared between xdist workers."""

from __future__ import annotations

import os
from pathlib import Path

if os.environ.get("PYTEST_XDIST_WORKER"):
    # one worker per core already: BLAS threads of their own (OpenBLAS's default is one per
    # core, spinning while they wait) oversubscribe the cores; set before numpy loads BLAS
    for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_name, "1")

import pytest

try:
    import fcntl
except ImportError:  # not POSIX: the workers run side by side
    fcntl = None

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


# -- sharing the machine between pytest-xdist workers --------------------------------------
# The suite runs on ``-n auto`` workers (pyproject's addopts). Tests marked ``exclusive``
# (paced clocks, lab servers on real sockets, controllers with watchdogs, signal timing)
# measure the machine as much as the code: on a 2-core box, a second worker compiling or
# simulating beside them stalls their loops for tens of ms. Every test holds a lock on a
# file the workers of one run share: the others a shared one, an exclusive test an
# exclusive one, so it runs while no other test runs. A turnstile (a second lock, taken
# briefly by everyone, held by an exclusive test while it waits) keeps a stream of shared
# holders from starving it. Without xdist (``-n 0``, ``-p no:xdist``) nothing is locked.
#
# An exclusive test waits for the other worker's current test to end, the core idle: a
# 6-minute test beside it costs 6 minutes. So under xdist the modules are handed out
# exclusive ones first (their tests take turns, seconds each), then those with slow tests
# (long ones started early finish before the queue runs dry), then the rest.


def pytest_collection_modifyitems(config, items) -> None:
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return
    rank: dict[str, int] = {}
    for item in items:
        r = (
            0
            if item.get_closest_marker("exclusive")
            else 1
            if item.get_closest_marker("slow")
            else 2
        )
        key = item.nodeid.split("::", 1)[0]
        rank[key] = min(rank.get(key, 2), r)
    order = {id(item): i for i, item in enumerate(items)}
    items.sort(key=lambda item: (rank[item.nodeid.split("::", 1)[0]], order[id(item)]))


def _lock_paths(tmp_path_factory) -> tuple[Path, Path] | None:
    """The lock files of this run, beside the workers' own base temporary folders (in
    the run's folder, which pytest cleans up with it); None outside an xdist worker."""
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return None
    base = tmp_path_factory.getbasetemp().parent
    return base / "rths-machine.lock", base / "rths-turnstile.lock"


@pytest.fixture(autouse=True)
def _machine_share(request, tmp_path_factory):
    paths = _lock_paths(tmp_path_factory)
    if paths is None or fcntl is None:
        yield
        return
    exclusive = request.node.get_closest_marker("exclusive") is not None
    machine, turnstile = (open(p, "a+b") for p in paths)
    try:
        fcntl.flock(turnstile, fcntl.LOCK_EX)
        try:
            fcntl.flock(machine, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
        finally:
            fcntl.flock(turnstile, fcntl.LOCK_UN)
        yield
    finally:
        fcntl.flock(machine, fcntl.LOCK_UN)
        machine.close()
        turnstile.close()
