"""The single-mode fit against the analytic poles of an assembled 2-DOF system.

Oracle: the eigenvalues of ``(K, M)`` give the undamped natural frequencies, the modal damping
ratios are set, and the FRF is the assembled system's solution at each line (not the fit's own
modal form). On a coarse grid (the half-power band of the lighter-damped mode is two lines)
with added complex noise at 40 dB below the peak, the fit reads f_n within a tenth of a line
where the highest line is off by nearly half a line, ζ within 5 %, and its stated uncertainty
covers its error.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import eigh

from rths.analysis import MIN_FIT_LINES, ResonanceFit, fit_resonance
from rths.errors import DataError, FitError

TWO_PI = 2 * np.pi
DF = 0.05  # Hz, line spacing
SNR_DB = 40.0  # peak magnitude over the noise's RMS per line


def _two_dof(zeta=(0.01, 0.005)):
    """Two masses, weakly coupled: modes 10.10 and 10.94 Hz (8 % apart)."""
    m = np.diag([2.0, 1.0])
    k1, k2, kc = 2 * (TWO_PI * 10) ** 2, (TWO_PI * 10.5) ** 2, 300.0
    k = np.array([[k1 + kc, -kc], [-kc, k2 + kc]])
    lam, phi = eigh(k, m)  # mass-normalised modes
    wn = np.sqrt(lam)
    c = m @ phi @ np.diag(2 * np.asarray(zeta) * wn) @ phi.T @ m
    return m, k, c, wn / TWO_PI, np.asarray(zeta)


def _frf(m, k, c, freq):
    """Response of mass 2 per force on mass 1 (m/N), the assembled system solved per line."""
    return np.array(
        [
            np.linalg.solve(k - (TWO_PI * f) ** 2 * m + 1j * TWO_PI * f * c, [1.0, 0.0])[1]
            for f in freq
        ]
    )


@pytest.mark.parametrize("mode", [0, 1])
def test_recovers_pole_between_lines(mode):
    m, k, c, fn, zeta = _two_dof()
    # grid placed so the mode sits 0.45 line above a line: the highest line is ~half a line off
    offset = (fn[mode] / DF - np.floor(fn[mode] / DF) - 0.45) * DF
    freq = np.arange(1, 400) * DF + offset
    h0 = _frf(m, k, c, freq)
    near = np.abs(freq / fn[mode] - 1) <= 0.05
    noise_rms = np.abs(h0[near]).max() * 10 ** (-SNR_DB / 20)
    for seed in range(5):
        rng = np.random.default_rng(seed)
        noise = rng.standard_normal(freq.size) + 1j * rng.standard_normal(freq.size)
        h = h0 + noise_rms / np.sqrt(2) * noise
        highest = freq[near][np.argmax(np.abs(h[near]))]
        assert abs(highest - fn[mode]) > 0.4 * DF
        r = fit_resonance(freq, h, fn[mode])
        assert isinstance(r, ResonanceFit) and r.n_lines >= 7
        err = r.freq_hz - fn[mode]
        assert abs(err) < 0.1 * DF
        assert abs(r.damping / zeta[mode] - 1) < 0.05
        assert 0 < r.freq_std_hz < 0.15 * DF
        assert abs(err) <= 3 * r.freq_std_hz
        # the peak: the FRF's own highest magnitude near the pole, within the noise
        fine = np.linspace(fn[mode] * 0.99, fn[mode] * 1.01, 401)
        peak_true = np.abs(_frf(m, k, c, fine)).max()
        assert abs(r.peak / peak_true - 1) < 0.05


def test_exact_for_one_mode_plus_residual():
    """Noise-free single pole pair plus a flat residual: the model holds, the fit is exact."""
    fn, zeta = 7.3, 0.02
    freq = np.arange(1, 300) * 0.0625
    s = 1j * TWO_PI * freq
    wn = TWO_PI * fn
    h = 3.0 / (s**2 + 2 * zeta * wn * s + wn**2) + 1e-3
    r = fit_resonance(freq, h, 7.2)
    assert r.freq_hz == pytest.approx(fn, rel=1e-9)
    assert r.damping == pytest.approx(zeta, rel=1e-7)
    assert r.freq_std_hz < 1e-9
    peak = np.abs(3.0 / (wn**2 * 2 * zeta * np.sqrt(1 - zeta**2)) + 0j)  # |H| at ω√(1−2ζ²)
    assert r.peak == pytest.approx(peak, rel=2e-3)


def test_too_few_lines_is_data_error():
    freq = np.arange(0, 20, 1.0)  # ±1.5 lines around 10 Hz: 3 lines
    h = 1 / ((TWO_PI * 10) ** 2 - (TWO_PI * freq) ** 2 + 0.1j * TWO_PI * freq)
    assert MIN_FIT_LINES > 3
    with pytest.raises(DataError, match="needs at least"):
        fit_resonance(freq, h, 10.0)
    with pytest.raises(DataError, match="one length"):
        fit_resonance(freq, h[:-1], 10.0)


def test_no_peak_in_band_is_fit_error():
    freq = np.arange(1, 400) * DF
    h = 1 / (1 + 1j * freq)  # monotonic: the band's highest line is its lower edge
    with pytest.raises(FitError, match="edge"):
        fit_resonance(freq, h, 10.0)
