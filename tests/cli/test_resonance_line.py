"""The one-line resonance summary of ``rths run`` and ``rths demo``."""

from __future__ import annotations

from rths.cli._common import resonance_line

BASE = {
    "shape": "in-phase lateral",
    "f_ref_hz": 2.005,
    "f_rths_hz": 2.266,
    "err_db": 2.38,
    "darby_err_db": -26.2,
    "err_vs_coupling_pred_db": 0.5,
}


def test_a_mode_the_test_coupling_moves_is_also_judged_against_that_coupling():
    line = resonance_line({**BASE, "f_coupling_pred_hz": 2.267})
    assert "ref 2.005 Hz, RTHS 2.266 Hz, +2.38 dB (Darby -26.2 dB)" in line
    assert line.endswith("its own coupling predicts 2.267 Hz, RTHS +0.50 dB from it")


def test_a_mode_the_coupling_leaves_in_place_reads_against_the_reference_only():
    line = resonance_line({**BASE, "f_rths_hz": 2.006, "f_coupling_pred_hz": 2.010})
    assert line.endswith("(Darby -26.2 dB)")


def test_the_judged_frequency_error_shows_its_reading_and_sigma():
    fit = resonance_line({**BASE, "f_err_pct": 0.1234, "f_err_std_pct": 0.081, "f_reading": "fit"})
    assert "RTHS 2.266 Hz (+0.12 ± 0.08 % (fit)), +2.38 dB" in fit
    line = resonance_line({**BASE, "f_err_pct": -0.4, "f_err_std_pct": None, "f_reading": "line"})
    assert "RTHS 2.266 Hz (-0.40 % (line)), +2.38 dB" in line


def test_the_own_coupling_is_compared_with_the_reference_peak_line():
    """The fit's f_n can stand above the peak line (the undamped frequency), where the coupling's
    prediction is read: that alone is not the coupling moving the mode."""
    r = {**BASE, "f_ref_hz": 2.060, "f_ref_line_hz": 2.005, "f_coupling_pred_hz": 2.010}
    assert resonance_line(r).endswith("(Darby -26.2 dB)")
    assert "its own coupling" in resonance_line({**r, "f_ref_line_hz": 2.05})
