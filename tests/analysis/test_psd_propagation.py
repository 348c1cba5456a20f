"""PSD-matrix propagation against a time-domain Monte-Carlo estimate."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from rths.analysis.substructuring import propagate_psd
from rths.errors import ModelError


def test_matrix_propagation_matches_monte_carlo_and_scalar_form_does_not():
    rng = np.random.default_rng(42)
    fs, n = 256.0, 2**20
    w1, w2 = rng.standard_normal((2, n))
    a, b = -0.9, 0.3  # strongly (negatively) correlated inputs
    x = np.vstack([w1, a * w1 + b * w2])
    # two filters (one output) known exactly in the frequency domain
    b1, a1 = scipy.signal.butter(2, 20.0, fs=fs)
    b2, a2 = scipy.signal.butter(2, 30.0, fs=fs)
    y = scipy.signal.lfilter(b1, a1, x[0]) + scipy.signal.lfilter(b2, a2, x[1])
    nperseg = 1024
    f, Pyy = scipy.signal.welch(y, fs, nperseg=nperseg)
    n_avg = 2 * n // nperseg - 1
    H = np.stack(
        [
            scipy.signal.freqz(b1, a1, worN=f, fs=fs)[1],
            scipy.signal.freqz(b2, a2, worN=f, fs=fs)[1],
        ],
        axis=-1,
    )[:, None, :]
    # exact input CSD matrix of the white inputs (one-sided, scipy convention)
    G0 = 2.0 / fs * np.array([[1.0, a], [a, a * a + b * b]])
    G = np.broadcast_to(G0, (f.size, 2, 2)).astype(complex).copy()
    G[0] /= 2
    G[-1] /= 2
    pred = propagate_psd(H, G)[:, 0, 0]
    assert np.max(np.abs(pred.imag)) < 1e-12 * np.max(pred.real)
    band = (f > 1) & (f < 60)
    ratio = Pyy[band] / pred.real[band]
    sigma = 1.0 / np.sqrt(n_avg / 1.9)  # Hann, 50 % overlap: ≈1.9 segments per independent average
    assert np.abs(np.mean(ratio) - 1) < 4 * sigma / np.sqrt(band.sum())
    assert np.max(np.abs(ratio - 1)) < 5 * sigma
    # the scalar form ignores the cross spectra and is far outside the statistical error
    scalar = np.abs(H[:, 0, 0]) ** 2 * G[:, 0, 0].real + np.abs(H[:, 0, 1]) ** 2 * G[:, 1, 1].real
    assert np.mean(Pyy[band] / scalar[band]) < 0.5
    # both conventions give the same auto spectrum
    herm = propagate_psd(H, np.conj(G), convention="hermitian")[:, 0, 0]
    np.testing.assert_allclose(herm, pred, rtol=1e-12)


def test_shapes_are_checked():
    with pytest.raises(ModelError, match="shapes"):
        propagate_psd(np.ones((3, 1, 2)), np.ones((3, 3, 3)))
    with pytest.raises(ModelError, match="non-finite"):
        propagate_psd(np.full((3, 1, 2), np.nan), np.ones((3, 2, 2)))
