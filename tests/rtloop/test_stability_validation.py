"""The stability verdict against runs (slow): the CI subset of the validation set of
``benchmarks/stability_validation.py`` — predicted by the gate, then run with ``--force``
on the virtual lab and measured from free responses (quiet start, kick or ring-down). Every
loop predicted stable runs steady, every loop predicted unstable diverges with its measured
growth within 25 % of the prediction at the amplitude the window measured (the harness's
comparison rule), a marginal verdict only where the band straddles zero. The full set (29
loops) is ``benchmarks/bench_stability_validation.py``."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

import stability_validation as sv


@pytest.mark.slow
@pytest.mark.parametrize("variant", sv.SUBSET, ids=lambda v: v.name)
def test_the_verdict_is_what_the_run_shows(variant, tmp_path):
    r = sv.run_variant(variant, tmp_path)
    detail = "\n".join(sv.table_lines([r]))
    assert r.meets_target(), detail
    if r.verdict == "unstable":
        assert r.observed == "diverges" and r.growth_error <= sv.TOLERANCE, detail
    if r.verdict == "stable":
        assert r.observed == "steady" and r.gate_passed, detail
