"""The held-out draw of ``benchmarks/bench_adaptive.py`` (issue 17: systems nobody tuned the
adaptive law to): the cases lie in the issue's ranges, the seed fixes them, and they are the
documented draw, re-drawn here independently from ``numpy.random.default_rng``."""

from __future__ import annotations

import dataclasses
import re
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
import bench_adaptive as B


def test_the_held_out_ranges_are_the_issues_and_the_case_tables():
    assert B.HELD_OUT_MASS_KG == (20.0, 100.0)
    assert B.HELD_OUT_ISO_SCALE == (0.5, 1.5)
    # what the table spans: cg-low 5 in, cg-high 12 in; its plate combinations
    assert B.HELD_OUT_CG_IN == (5.0, 12.0)
    assert B.HELD_OUT_PLATES == ((1, 2), (1, 3), (2, 2))


def test_the_held_out_cases_are_the_seeded_draw_within_the_ranges():
    cases = B.draw_held_out(40, 2026)
    assert [c.name for c in cases[:6]] == [c.name for c in B.draw_held_out(6, 2026)]
    assert B.draw_held_out(6, 2026) == B.draw_held_out(6, 2026)
    assert B.draw_held_out(6, 2026) != B.draw_held_out(6, 2027)
    # the oracle: the documented order of draws, one case after another
    rng = np.random.default_rng(2026)
    for i, c in enumerate(cases, start=1):
        mass = rng.uniform(20.0, 100.0)
        iso = rng.uniform(0.5, 1.5, size=3)
        cg = rng.uniform(5.0, 12.0)
        plates = [(1, 2), (1, 3), (2, 2)][rng.integers(3)]
        assert c.mass_kg == round(mass, 1) and c.iso_scale == tuple(round(float(v), 2) for v in iso)
        assert c.cg_height_in == round(cg, 1) and c.plates == plates
        assert re.fullmatch(rf"h{i}-m{round(c.mass_kg)}", c.name)
        assert 20.0 <= c.mass_kg <= 100.0 and 5.0 <= c.cg_height_in <= 12.0
        assert all(0.5 <= s <= 1.5 for s in c.iso_scale)
        # the run's drive and band are settled later (the rule, the design); no drift
        assert (c.exciter_rms_in, c.band_hz) == (0.2, (0.5, 20.0))
        assert (c.valve_bw_end, c.bulk_end, c.run_mass_scale) == (1.0, 1.0, 1.0)
    # 40 draws reach every plate combination and most of each range
    assert {c.plates for c in cases} == set(B.HELD_OUT_PLATES)
    masses = [c.mass_kg for c in cases]
    assert min(masses) < 35.0 and max(masses) > 85.0


def _drive_peak_ratio(case: B.Case) -> float:
    """The largest peak/capacity ratio of ``case``'s own run drive at its exciter RMS, the
    check run on a session built at that RMS (the oracle: no scaling from another RMS)."""
    return float(np.max(B.drive_check(case).ratio))


def test_the_drive_rule_is_the_largest_hundredth_of_an_inch_within_the_valves():
    # m20: the valves bind (largest 0.0756 in, module notes of the results file); seed 2028's
    # h2-m86: the ceiling binds (largest 0.62 in)
    for case in (B.CASES["m20"], B.draw_held_out(2, 2028)[1]):
        ruled, largest = B.drive_by_rule(case)
        rms = ruled.exciter_rms_in
        assert rms == round(rms, 2) and 0.0 < rms <= B.DRIVE_CEILING_IN
        assert _drive_peak_ratio(ruled) <= 1.0
        if rms < B.DRIVE_CEILING_IN:  # one hundredth more passes a valve's capacity
            more = dataclasses.replace(case, exciter_rms_in=round(rms + 0.01, 2))
            assert _drive_peak_ratio(more) > 1.0
            assert rms <= largest < rms + 0.01
        else:
            assert largest >= B.DRIVE_CEILING_IN
