"""Tracking metrics against signals with known delay and gain."""

from __future__ import annotations

import numpy as np
import pytest

from rths.analysis.tracking import (
    fei_from_frf,
    frequency_evaluation_index,
    frf_metrics,
    phase_delay,
    time_tracking,
    xcorr_delay,
)
from rths.errors import DataError
from rths.lab.identification import frf_metrics as lab_frf_metrics

FS = 1024.0


def _noise(n, seed=1):
    rng = np.random.default_rng(seed)
    X = np.fft.rfft(rng.standard_normal(n))
    f = np.fft.rfftfreq(n, 1 / FS)
    X[f > 20] = 0
    return X, f


def _shift(X, f, tau, gain=1.0, n=None):
    return np.fft.irfft(gain * X * np.exp(-2j * np.pi * f * tau), n)


def test_phase_slope_delay_and_magnitude_error_of_a_gain_and_delay():
    f = np.linspace(0.0, 50, 201)
    h = 0.8 * np.exp(-2j * np.pi * f * 0.0123)
    assert phase_delay(f, h, (0, 20)) == pytest.approx(0.0123, rel=1e-10)
    m = frf_metrics(f, h)
    assert m["delay_ms"] == pytest.approx(12.3, rel=1e-9)
    assert m["max_mag_err_db"] == pytest.approx(-20 * np.log10(0.8))
    assert m["mag_drop_db"] == pytest.approx(0.0, abs=1e-12)
    assert lab_frf_metrics is frf_metrics  # one implementation
    with pytest.raises(DataError):
        frf_metrics(f[:3], h[:3])


def test_fei_of_records_and_of_the_frf_agree_and_recover_a_narrowband_delay():
    n = 8192
    X, f = _noise(n)
    tau, g = 0.0031, 0.9
    x_t, x_m = np.fft.irfft(X, n), _shift(X, f, tau, g, n)
    rec = frequency_evaluation_index(x_t, x_m, FS)
    h = g * np.exp(-2j * np.pi * f * tau)
    frf = fei_from_frf(f, h, np.abs(X) ** 2)
    for k in ("fei_real", "fei_imag", "delay_ms", "gain_db"):
        assert rec[k] == pytest.approx(frf[k], rel=1e-9, abs=1e-12)
    # a single line: the index is exactly g e^{-iωτ}
    k0 = 400  # 50 Hz bin
    x = np.cos(2 * np.pi * f[k0] * np.arange(n) / FS)
    y = g * np.cos(2 * np.pi * f[k0] * (np.arange(n) / FS - tau))
    one = frequency_evaluation_index(x, y, FS, (0, 60))
    assert one["delay_ms"] == pytest.approx(tau * 1e3, rel=1e-9)
    assert one["gain_db"] == pytest.approx(20 * np.log10(g), abs=1e-9)


def test_cross_correlation_finds_a_fractional_delay():
    n = 16384
    X, f = _noise(n, 3)
    x_t = np.fft.irfft(X, n)
    for d in (2.3, 17.75, -4.4):
        x_m = _shift(X, f, d / FS, 1.0, n)
        assert xcorr_delay(x_t, x_m, FS) * FS == pytest.approx(d, abs=0.05)


def test_normalised_rms_and_peak_errors_of_a_gain_error():
    n = 4096
    X, _ = _noise(n, 5)
    x_t = np.fft.irfft(X, n)
    t = time_tracking(x_t, 1.1 * x_t, FS)
    assert t.nrmse_pct == pytest.approx(10.0) and t.peak_error_pct == pytest.approx(10.0)
    assert t.delay_ms == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(DataError):
        time_tracking(x_t, x_t[:-1], FS)
