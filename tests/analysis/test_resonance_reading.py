"""Which reading judges a resonance's frequency, against an assembled 2-DOF system.

Oracle: the eigenvalues of ``(K, M)`` give the undamped natural frequencies; the "run" is the
same system with every stiffness ×1.004², so each mode is exactly +0.4 % above the
reference's; the FRFs are the assembled system solved at each line (not the fit's modal
form), with complex noise 40 dB below the peak. A sharp peak (ζ 1 %) and a flat-topped one
(ζ 5 %, half-power band about ±5 % in the fit's ±10 % window) are read by the fit, within its
stated uncertainty of +0.4 % and of f_n; a peak that does not fall 3 dB within the window
(ζ 10 %: the upper mode's low side rises into the lower mode's) and a run without a peak
there fall back to the peak lines given.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import eigh

from rths.analysis import FrequencyReading, half_power_band, read_resonance_frequency

TWO_PI = 2 * np.pi
DF = 0.05  # Hz, line spacing
SNR_DB = 40.0
SHIFT = 1.004  # run's frequencies over the reference's


def _system(zeta: float, k_scale: float = 1.0):
    """2-DOF chain (2 kg, 1 kg): modes 4.63 and 11.66 Hz, both with damping ``zeta``."""
    m = np.diag([2.0, 1.0])
    k1, k2 = 2 * (TWO_PI * 6) ** 2, (TWO_PI * 9) ** 2
    k = k_scale * np.array([[k1 + k2, -k2], [-k2, k2]])
    lam, phi = eigh(k, m)
    wn = np.sqrt(lam)
    c = m @ phi @ np.diag(2 * zeta * wn) @ phi.T @ m
    return m, k, c, wn / TWO_PI


def _frf(m, k, c, freq):
    """Response of mass 2 per force on mass 1 (m/N), solved per line."""
    return np.array(
        [np.linalg.solve(k - (TWO_PI * f) ** 2 * m + 1j * TWO_PI * f * c, [1.0, 0.0])[1]
         for f in freq]
    )  # fmt: skip


def _noisy(h, seed, f0):
    """``h`` plus complex noise ``SNR_DB`` below its peak near ``f0``."""
    rng = np.random.default_rng(seed)
    rms = np.abs(h[np.abs(FREQ / f0 - 1) <= 0.05]).max() * 10 ** (-SNR_DB / 20)
    return h + rms / np.sqrt(2) * (rng.standard_normal(h.size) + 1j * rng.standard_normal(h.size))


def _highest_line(freq, h, f0):
    near = np.flatnonzero(np.abs(freq / f0 - 1) <= 0.05)
    return float(freq[near[np.argmax(np.abs(h[near]))]])


FREQ = np.arange(1, 400) * DF + 0.013  # the modes fall between lines


@pytest.mark.parametrize(
    ("zeta", "reading"), [(0.01, "fit"), (0.05, "fit"), (0.10, "line")]
)  # fmt: skip
def test_reading_and_frequency_of_the_upper_mode(zeta, reading):
    m, k, c, fn = _system(zeta)
    mr, kr, cr, fn_run = _system(zeta, SHIFT**2)
    assert fn_run[1] / fn[1] == pytest.approx(SHIFT, rel=1e-12)
    for seed in range(4):
        h_ref = _noisy(_frf(m, k, c, FREQ), 2 * seed, fn[1])
        h_run = _noisy(_frf(mr, kr, cr, FREQ), 2 * seed + 1, fn[1])
        f_ref_line = _highest_line(FREQ, h_ref, fn[1])
        f_run_line = _highest_line(FREQ, h_run, f_ref_line)
        rd = read_resonance_frequency(FREQ, h_run, h_ref, f_run_line, f_ref_line)
        assert isinstance(rd, FrequencyReading)
        assert rd.reading == reading, rd.why
        if reading == "fit":
            # within 3σ of the analytic +0.4 % and of the reference's f_n, σ well under a line
            assert 0 < rd.err_std_pct < 100 * 0.3 * DF / fn[1]
            assert abs(rd.err_pct - 100 * (SHIFT - 1)) <= 3 * rd.err_std_pct, rd
            assert abs(100 * (rd.f_ref_hz / fn[1] - 1)) <= 3 * rd.err_std_pct, rd
            assert "half-power band" in rd.why
        else:
            assert rd.err_std_pct is None and "3 dB" in rd.why
            assert (rd.f_ref_hz, rd.f_run_hz) == (f_ref_line, f_run_line)
            assert rd.err_pct == pytest.approx(100 * (f_run_line / f_ref_line - 1))


def test_the_line_cannot_resolve_what_the_fit_does():
    """The reason for the rule: on the flat top (ζ 5 %) the highest line scatters by lines
    (0.43 % each) from seed to seed; the fit stays within a third of that scatter."""
    m, k, c, fn = _system(0.05)
    mr, kr, cr, _ = _system(0.05, SHIFT**2)
    line, fit = [], []
    for seed in range(8):
        h_ref = _noisy(_frf(m, k, c, FREQ), 2 * seed, fn[1])
        h_run = _noisy(_frf(mr, kr, cr, FREQ), 2 * seed + 1, fn[1])
        f_ref_line = _highest_line(FREQ, h_ref, fn[1])
        f_run_line = _highest_line(FREQ, h_run, f_ref_line)
        line.append(100 * (f_run_line / f_ref_line - 1))
        fit.append(read_resonance_frequency(FREQ, h_run, h_ref, f_run_line, f_ref_line).err_pct)
    line_spread = np.max(np.abs(np.array(line) - 100 * (SHIFT - 1)))
    fit_spread = np.max(np.abs(np.array(fit) - 100 * (SHIFT - 1)))
    assert line_spread > 0.5 and fit_spread < line_spread / 3, (line, fit)


def test_half_power_band_matches_the_analytic_one():
    m, k, c, fn = _system(0.02)
    h = _frf(m, k, c, FREQ)
    fine = np.linspace(0.9 * fn[1], 1.1 * fn[1], 20001)
    mag = np.abs(_frf(m, k, c, fine))
    above = fine[mag >= mag.max() / np.sqrt(2)]
    lo, hi = half_power_band(FREQ, h, fn[1])
    # the outermost lines at or above peak/√2: within one line inside the analytic points
    assert above[0] <= lo < above[0] + DF and above[-1] - DF < hi <= above[-1]
    assert half_power_band(FREQ, _frf(*_system(0.10)[:3], FREQ), fn[1]) is None


def test_a_run_without_a_peak_there_falls_back_to_the_line():
    m, k, c, _ = _system(0.02)
    h_ref = _frf(m, k, c, FREQ)
    h_run = 1 / (1 + 1j * FREQ)  # monotonic: highest at the window's lower edge
    rd = read_resonance_frequency(FREQ, h_run, h_ref, 11.5, 11.65)
    assert rd.reading == "line" and rd.why.startswith("the run's highest line"), rd.why
    assert rd.err_pct == pytest.approx(100 * (11.5 / 11.65 - 1))
