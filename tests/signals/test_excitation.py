"""Generated excitation: levels, spectra, continuity of streams, independence of channels."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from rths.errors import DataError, ModelError
from rths.models.lti import StateSpace, TransferFunction
from rths.signals.excitation import (
    SineSweep,
    band_limited_noise,
    band_limited_noise_stream,
    butterworth_sos,
    lti_noise,
    lti_noise_stream,
    noise_gain,
    psd_noise,
    psd_noise_stream,
    sine_sweep,
)
from rths.signals.spectral import csd_matrix

FS = 1024.0


@pytest.mark.parametrize("cutoff", [0.5, 20.0, 300.0])
def test_noise_gain_equals_impulse_response_energy(cutoff):
    sos = butterworth_sos(cutoff, FS, 8)
    impulse = np.zeros(200_000)
    impulse[0] = 1.0
    h = scipy.signal.sosfilt(sos, impulse)
    assert noise_gain(sos) == pytest.approx(np.sqrt(np.sum(h**2)), rel=1e-9)


def test_band_limited_noise_level_and_spectrum():
    rng = np.random.default_rng(42)
    fc, rms = 20.0, 0.02
    x = band_limited_noise(2**19, FS, fc, rms, rng, n_channels=6)
    assert x.shape == (2**19, 6)
    np.testing.assert_allclose(np.sqrt(np.mean(x**2, axis=0)), rms, rtol=1e-12)
    S = csd_matrix(x, FS, nperseg=512)  # 2 Hz bins, 2047 averages
    P = S.psd
    f = S.freq
    passband = (f >= 4.0) & (f <= 0.7 * fc)  # the lowest bins see the detrended DC
    # flat pass band at the level rms²/B of a Butterworth of noise bandwidth B
    n = 8
    B = fc * (np.pi / (2 * n)) / np.sin(np.pi / (2 * n))
    level_db = 10 * np.log10(P[passband] / (rms**2 / B))
    assert np.max(np.abs(level_db)) < 1.0
    # two octaves past cut-off: ≥ 40 dB down
    k = np.argmin(np.abs(f - 4 * fc))
    assert np.all(10 * np.log10(P[k] / np.mean(P[passband], axis=0)) < -40)
    # channels mutually uncorrelated
    C = S.coherence()
    band = f <= 2 * fc
    off = ~np.eye(6, dtype=bool)
    assert np.max(C[band][:, off]) < 0.05


def test_stream_blocks_equal_one_long_record_and_have_its_statistics():
    sizes = np.random.default_rng(0).integers(1, 3000, size=150)
    s1 = band_limited_noise_stream(FS, 20.0, 0.1, np.random.default_rng(9), n_channels=3)
    blocks = [s1.next(int(n)) for n in sizes]
    y = np.vstack(blocks)
    s2 = band_limited_noise_stream(FS, 20.0, 0.1, np.random.default_rng(9), n_channels=3)
    np.testing.assert_allclose(y, s2.next(y.shape[0]), rtol=0, atol=1e-15)  # no seams
    np.testing.assert_allclose(s1.rms, 0.1, rtol=1e-12)
    # analytic scaling: RMS of the stream within 1 % of target, from the first sample on
    np.testing.assert_allclose(np.sqrt(np.mean(y**2, axis=0)), 0.1, rtol=0.01)
    first = np.vstack(blocks[:40])
    np.testing.assert_allclose(np.sqrt(np.mean(first**2, axis=0)), 0.1, rtol=0.05)
    # no periodic repetition: successive blocks are not copies of each other
    a, b = blocks[10], blocks[11]
    m = min(a.shape[0], b.shape[0])
    assert abs(np.corrcoef(a[:m, 0], b[:m, 0])[0, 1]) < 0.5
    assert s1.samples_generated == y.shape[0]


def test_stream_spectrum_equals_record_spectrum():
    rng = np.random.default_rng(1)
    stream = band_limited_noise_stream(FS, 50.0, 1.0, rng)
    y = np.vstack([stream.next(1000) for _ in range(300)])
    x = band_limited_noise(300_000, FS, 50.0, 1.0, np.random.default_rng(2))
    Py = csd_matrix(y, FS, nperseg=256).psd[:, 0]
    Px = csd_matrix(x, FS, nperseg=256).psd[:, 0]
    f = np.fft.rfftfreq(256, 1 / FS)
    sel = (f > 0) & (f < 40)
    np.testing.assert_allclose(10 * np.log10(Py[sel] / Px[sel]), 0.0, atol=0.6)


def test_psd_shaped_noise_matches_target_level():
    f = np.array([0.0, 5.0, 10.0, 30.0, 40.0, 512.0])
    P = np.array([1e-4, 1e-4, 1e-5, 1e-5, 0.0, 0.0])
    y = psd_noise(2**19, f, P, FS, np.random.default_rng(3), numtaps=1025)
    S = csd_matrix(y, FS, nperseg=1024)
    target = np.interp(S.freq, f, P)
    sel = ((S.freq > 1) & (S.freq < 4)) | ((S.freq > 12) & (S.freq < 28))
    assert np.max(np.abs(10 * np.log10(S.psd[sel, 0] / target[sel]))) < 1.0
    stop = S.freq > 60
    assert np.max(S.psd[stop, 0]) < 1e-3 * 1e-5  # ≥ 30 dB below the lower shelf
    expected_rms = np.sqrt(np.trapezoid(P, f))
    assert np.sqrt(np.mean(y**2)) == pytest.approx(expected_rms, rel=0.03)
    # per-channel PSDs, exact RMS option, block continuity
    P2 = np.column_stack([P, 0.5 * P])
    y2 = psd_noise(50_000, f, P2, FS, np.random.default_rng(4), rms=[1.0, 2.0], numtaps=513)
    np.testing.assert_allclose(np.sqrt(np.mean(y2**2, axis=0)), [1.0, 2.0], rtol=1e-12)
    s1 = psd_noise_stream(f, P2, FS, np.random.default_rng(5), numtaps=257)
    s2 = psd_noise_stream(f, P2, FS, np.random.default_rng(5), numtaps=257)
    blocks = np.vstack([s1.next(n) for n in (1, 7, 300, 2, 5000)])
    np.testing.assert_allclose(blocks, s2.next(blocks.shape[0]), atol=1e-15)


def test_lti_shaped_noise_has_the_model_spectrum_and_correlation():
    # 2 outputs of one input: fully coherent channels with the model's cross spectrum
    wn = 2 * np.pi * 10
    A = [[0, 1], [-(wn**2), -2 * 0.1 * wn]]
    ss = StateSpace(A, [[0], [wn**2]], [[1, 0], [0, 1 / wn]], [[0], [0]])
    y = lti_noise(2**18, ss, FS, np.random.default_rng(6), input_psd=2e-4)
    S = csd_matrix(y, FS, nperseg=1024)
    Hd = ss.discretize(FS).frequency_response(S.freq)  # (nf, 2, 1)
    Gm = 2e-4 * np.conj(Hd[:, :, 0])[:, :, None] * Hd[:, :, 0][:, None, :]
    sel = (S.freq > 2) & (S.freq < 60)
    for i, j in [(0, 0), (1, 1), (0, 1)]:
        ratio = S.G[sel, i, j] / Gm[sel, i, j]
        assert np.max(np.abs(20 * np.log10(np.abs(ratio)) / 2)) < 1.0
        assert np.max(np.abs(np.degrees(np.angle(ratio)))) < 10
    # fully coherent outputs (below 5 Hz leakage from the resonance dominates velocity)
    assert np.min(S.coherence()[sel & (S.freq > 5), 0, 1]) > 0.98
    # analytic RMS scaling of a transfer function: the stream's gain is the exact
    # stationary RMS of the discretised model (impulse-response energy, scipy)
    tf = TransferFunction([wn**2], [1, 2 * 0.3 * wn, wn**2], delay=0.01)
    stream = lti_noise_stream(tf, FS, np.random.default_rng(7), rms=0.5)
    ssd = tf.to_statespace().discretize(FS)
    _, (h,) = scipy.signal.dimpulse((ssd.A, ssd.B, ssd.C, ssd.D, 1 / FS), n=20_000)
    unit = lti_noise_stream(tf, FS, np.random.default_rng(7), input_psd=2 / FS)  # σ = 1
    assert unit.rms[0] == pytest.approx(np.sqrt(np.sum(h**2)), rel=1e-9)
    assert stream.rms[0] == pytest.approx(0.5, rel=1e-12)
    z = np.vstack([stream.next(n) for n in (3, 200_000, 200_000)])
    assert np.sqrt(np.mean(z**2)) == pytest.approx(0.5, rel=0.02)
    exact = lti_noise(5000, tf, FS, np.random.default_rng(7), rms=0.5)
    assert np.sqrt(np.mean(exact**2)) == pytest.approx(0.5, rel=1e-12)


def test_sine_sweep_frequency_and_continuity():
    x = sine_sweep(10.0, FS, 1.0, 100.0, amplitude=2.0, method="linear", taper=0.5)
    assert x.shape == (10240,)
    assert np.max(np.abs(x)) <= 2.0 + 1e-12
    assert x[0] == 0.0 and abs(x[-1]) < 1e-3
    # instantaneous frequency from zero crossings at t ≈ 5 s: f0 + (f1-f0)·t/T = 50.5 Hz
    mid = x[5 * 1024 - 200 : 5 * 1024 + 200]
    crossings = np.sum(np.diff(np.sign(mid)) != 0)
    assert crossings / 2 / (400 / FS) == pytest.approx(50.5, rel=0.05)
    s = SineSweep(10.0, FS, 1.0, 100.0, 2.0, "linear", 0.5)
    pieces = np.concatenate([s.next(n) for n in (1, 1000, 5000, 4239, 100)])
    np.testing.assert_allclose(pieces[:10240], x, atol=1e-12)
    assert np.all(pieces[10240:] == 0.0)


def test_bad_arguments_raise():
    rng = np.random.default_rng(0)
    with pytest.raises(DataError, match="Nyquist"):
        band_limited_noise(100, FS, 600.0, 1.0, rng)
    with pytest.raises(DataError, match="Generator"):
        band_limited_noise(100, FS, 20.0, 1.0, 42)
    with pytest.raises(DataError, match="RMS"):
        band_limited_noise(100, FS, 20.0, -1.0, rng)
    with pytest.raises(DataError, match="non-negative"):
        psd_noise(100, [0, 10], [1.0, -1.0], FS, rng)
    unstable = TransferFunction([1.0], [1.0, -1.0])
    with pytest.raises(ModelError, match="not stable"):
        lti_noise(100, unstable, FS, rng)
    discrete = StateSpace([[0.5]], [[1]], [[1]], [[0]], dt=0.01)
    with pytest.raises(ModelError, match=r"dt=0\.01"):
        lti_noise(100, discrete, FS, rng)
    with pytest.raises(DataError, match="sweep frequencies"):
        sine_sweep(1.0, FS, 0.0, 10.0)
