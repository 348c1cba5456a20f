"""drive_response filters a record through an FRF as scipy's lfilter does through the
same discrete filter (a linear convolution from rest, no wrap-around)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from rths.analysis.drive_response import drive_response, interpolate_stack
from rths.errors import DataError


def test_drive_response_is_the_linear_convolution_of_the_filter():
    fs = 256.0
    rng = np.random.default_rng(3)
    x = rng.standard_normal(3000)
    b, a = signal.butter(4, 20.0, fs=fs)
    b2, a2 = signal.iirpeak(30.0, 40.0, fs=fs)  # a lightly damped pole pair

    def frf(f):  # Σ b_k z⁻ᵏ / Σ a_k z⁻ᵏ on the unit circle
        zi = np.exp(-2j * np.pi * f / fs)
        return np.column_stack(
            [np.polyval(n[::-1], zi) / np.polyval(d[::-1], zi) for n, d in ((b, a), (b2, a2))]
        )

    y = drive_response(x, fs, frf)
    expected = np.column_stack([signal.lfilter(b, a, x), signal.lfilter(b2, a2, x)])
    assert y.shape == (3000, 2)
    assert np.max(np.abs(y - expected)) < 1e-9 * np.max(np.abs(expected))


def test_model_cut_above_f_max_and_bad_drive():
    fs = 100.0
    t = np.arange(4096) / fs
    low = np.sin(2 * np.pi * 5.0 * t)
    y = drive_response(
        low + np.sin(2 * np.pi * 40.0 * t), fs, lambda f: np.ones(f.size), f_max=20.0
    )
    mid = slice(1000, 3000)  # away from the record's ends (the padding's edges)
    assert np.max(np.abs(y[mid] - low[mid])) < 0.02
    with pytest.raises(DataError, match="1-D"):
        drive_response(np.full(10, np.nan), fs, lambda f: np.ones(f.size))


def test_interpolate_stack_holds_outside_the_valid_lines():
    f = np.array([0.0, 1.0, 2.0, 3.0])
    H = np.array([9.0, 1.0 + 1j, 3.0 - 1j, 9.0])[:, None, None] * np.ones((1, 2, 2))
    out = interpolate_stack(f, H, np.array([0.0, 1.5, 5.0]), valid=[False, True, True, False])
    np.testing.assert_allclose(out[:, 0, 1], [1 + 1j, 2.0, 3 - 1j])
    assert out.shape == (3, 2, 2)


def test_a_long_record_is_filtered_in_chunks_of_the_model():
    fs = 100.0
    x = np.random.default_rng(1).standard_normal(20000)  # 2^15 lines: several chunks
    calls = []

    def delay(f):
        calls.append(f.size)
        return np.exp(-2j * np.pi * f * 3 / fs)  # three samples

    y = drive_response(x, fs, delay)
    assert len(calls) > 1 and max(calls) <= 8192
    np.testing.assert_allclose(y[3:], x[:-3], atol=1e-9)
