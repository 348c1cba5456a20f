"""CSD matrix against scipy.signal.csd / welch, pair by pair."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from rths.errors import DataError
from rths.signals.spectral import auto_psd, csd_matrix, n_segments


@pytest.fixture(scope="module")
def record():
    rng = np.random.default_rng(11)
    n = 30_000
    x = rng.standard_normal((n, 5))
    # correlated channels with offsets and a trend, so detrending and cross terms matter
    x[:, 1] += 0.7 * x[:, 0] + 2.0
    x[:, 2] = scipy.signal.lfilter([1, 0.5], [1, -0.9], x[:, 0]) + 0.01 * np.arange(n) / n
    x[:, 4] *= 1e-3
    return x


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(nperseg=512),
        dict(nperseg=500, noverlap=100, window="hamming", detrend="linear", nfft=777),
        dict(nperseg=256, noverlap=0, window=("tukey", 0.3), detrend=False),
        dict(nperseg=1000, noverlap=900, window="boxcar", nfft=1001),
    ],
)
def test_csd_matrix_equals_scipy_csd_for_every_pair(record, kwargs):
    fs = 1024.0
    S = csd_matrix(record, fs, **kwargs)
    n = record.shape[1]
    for i in range(n):
        for j in range(n):
            f, Pij = scipy.signal.csd(record[:, i], record[:, j], fs=fs, **kwargs)
            np.testing.assert_array_equal(S.freq, f)
            scale = np.sqrt(S.psd[:, i] * S.psd[:, j])  # Cauchy–Schwarz bound of |G_ij|
            err = np.abs(S.G[:, i, j] - Pij)
            assert np.max(err) <= 1e-12 * np.max(np.abs(Pij))
            # elementwise too, except round-off of bins that are zero (DC after detrend)
            assert np.all(err <= 1e-12 * np.maximum(scale, 1e-9 * scale.max()))
    assert S.n_averages == n_segments(record.shape[0], S.nperseg, S.noverlap)


def test_diagonal_is_welch_and_matrix_is_hermitian(record):
    S = csd_matrix(record, 200.0, nperseg=1024)
    f, P = scipy.signal.welch(record, fs=200.0, nperseg=1024, axis=0)
    np.testing.assert_allclose(S.psd, P, rtol=1e-12)
    assert np.all(S.G[:, range(5), range(5)].imag == 0)
    np.testing.assert_allclose(S.G, np.conj(np.swapaxes(S.G, 1, 2)), rtol=1e-13, atol=0)
    f2, P2 = auto_psd(record, 200.0, nperseg=1024)
    np.testing.assert_allclose(P2, P, rtol=1e-12)
    np.testing.assert_array_equal(f2, f)


def test_chunk_size_does_not_change_the_result(record):
    a = csd_matrix(record, 1.0, nperseg=256)
    b = csd_matrix(record, 1.0, nperseg=256, max_chunk_bytes=1)  # one segment per chunk
    np.testing.assert_allclose(b.G, a.G, rtol=1e-13, atol=1e-13 * np.abs(a.G).max())
    assert a.n_averages == b.n_averages == (30_000 - 128) // 128


def test_coherence_of_identical_and_independent_channels():
    rng = np.random.default_rng(3)
    x = rng.standard_normal((2**17, 2))
    S = csd_matrix(np.column_stack([x[:, 0], 3 * x[:, 0], x[:, 1]]), 1.0, nperseg=256)
    c = S.coherence()
    np.testing.assert_allclose(c[:, 0, 1], 1.0, rtol=1e-10)
    assert c[:, 0, 2].max() < 0.05  # ~1/n_averages for independent noise
    assert S.n_averages == 1023


def test_bad_input_raises_data_error_naming_the_problem():
    x = np.zeros((1000, 3))
    x[17, 2] = np.nan
    with pytest.raises(DataError, match=r"x\[b\].*NaN at index 17"):
        csd_matrix(x, 100.0, nperseg=64, channels=["a", "c", "b"])
    with pytest.raises(DataError, match="shorter than one segment"):
        csd_matrix(np.ones((100, 2)), 100.0, nperseg=256)
    with pytest.raises(DataError, match="noverlap"):
        csd_matrix(np.ones((1000, 2)), 100.0, nperseg=64, noverlap=64)
    with pytest.raises(DataError, match="complex"):
        csd_matrix(np.ones((1000, 2)) * 1j, 100.0, nperseg=64)
    with pytest.raises(DataError, match="sample rate"):
        csd_matrix(np.ones((1000, 2)), 0.0, nperseg=64)
    with pytest.raises(DataError, match="channel names"):
        csd_matrix(np.ones((1000, 2)), 1.0, nperseg=64, channels=["a"])
