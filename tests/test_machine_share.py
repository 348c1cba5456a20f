"""The suite's sharing of the machine between pytest-xdist workers (tests/conftest.py): a
test marked ``exclusive`` runs while no other test runs; the others run side by side.

Oracle: the intervals the tests of an inner two-worker run record (their start and end on
one clock, written to files). Each worker runs every test (``--dist each``), in the same
order: an exclusive test's interval overlaps no other test's on either worker; the two
copies of an ordinary test wait for each other at a barrier, which they pass only if they
run at the same time.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

pytest_plugins = ["pytester"]

CONFTEST = Path(__file__).with_name("conftest.py")

TESTS = """
import json, os, time
from pathlib import Path

import pytest

LOG = Path({log!r})


def _record(name, hold_s, meet=False):
    t0 = time.monotonic()
    me = os.environ["PYTEST_XDIST_WORKER"]
    if meet:  # both workers' copies must be running at once to pass this
        Path(LOG, f"{{name}}-{{me}}.here").touch()
        end = t0 + 20
        while len(list(LOG.glob(f"{{name}}-*.here"))) < 2:
            assert time.monotonic() < end, "the other worker's copy never ran beside this one"
            time.sleep(0.01)
    time.sleep(hold_s)
    Path(LOG, f"{{name}}-{{me}}.json").write_text(json.dumps([t0, time.monotonic()]))


{body}
"""

ORDINARY = """
def test_a():
    _record("a", 0.3, meet=True)


def test_b():
    _record("b", 0.3, meet=True)
"""
EXCLUSIVE = """
pytestmark = pytest.mark.exclusive


def test_x1():
    _record("x1", 0.5)


def test_x2():
    _record("x2", 0.5)
"""


def test_exclusive_tests_run_alone_and_the_others_side_by_side(pytester):
    pytest.importorskip("xdist")
    log = pytester.path / "log"
    log.mkdir()
    pytester.makeconftest(CONFTEST.read_text(encoding="utf-8"))
    pytester.makeini("[pytest]\nmarkers =\n    exclusive: alone\n    slow: long\n")
    for name, body in [("a", ORDINARY), ("x", EXCLUSIVE)]:
        pytester.makepyfile(**{f"test_{name}": TESTS.format(log=str(log), body=body)})
    result = pytester.runpytest_subprocess("-n", "2", "--dist", "each", "-p", "no:cacheprovider")
    result.assert_outcomes(passed=8)
    spans = {p.stem: json.loads(p.read_text()) for p in log.glob("*.json")}
    names = [f"{t}-gw{w}" for t in ("a", "b", "x1", "x2") for w in (0, 1)]
    assert sorted(spans) == sorted(names)
    for x in [n for n in names if n.startswith("x")]:
        for other, (s, e) in spans.items():
            if other != x:
                assert e <= spans[x][0] or s >= spans[x][1], (x, other, spans)
    for t in ("a", "b"):
        (s0, e0), (s1, e1) = spans[f"{t}-gw0"], spans[f"{t}-gw1"]
        assert s0 < e1 and s1 < e0  # the ordinary ones ran side by side
