"""The tracking bound against problems whose optimum is known in closed form."""

import numpy as np
import pytest

from rths.errors import DataError
from rths.transfer.bounds import best_tracking

FS = 1024.0
F = np.linspace(0.5, 20.0, 40)


def test_constant_plant_limited_gain_has_the_closed_form_optimum():
    # |0.5 C − 1| ≥ 1 − 0.5 |C| ≥ 1 − 0.5·1.5 = 0.25, reached by C ≡ 1.5. The polygons
    # cost at most a factor cos(π/n) on the gain and on the error.
    limit = 20 * np.log10(1.5)
    plant = np.full(F.shape, 0.5 + 0j)
    for sides in (16, 64):
        b = best_tracking(F, plant, FS, hf_limit_db=limit, n_taps=8, delays_ms=(0.0,),
                          n_sides=sides)  # fmt: skip
        c = np.cos(np.pi / sides)
        assert 0.25 - 1e-9 <= b.error <= (1 - 0.75 * c) / c + 1e-9
        assert b.hf_gain_db <= limit + 1e-9
    assert b.error == pytest.approx(0.25, abs=0.002)
    assert b.max_mag_err_db == pytest.approx(-20 * np.log10(0.75), abs=0.05)


def test_discrete_lag_is_inverted_exactly_when_the_limit_allows():
    # A(z) = (1 − a) z⁻¹ / (1 − a z⁻¹); C = (1 − a z⁻¹)/(1 − a) gives A C = z⁻¹ exactly,
    # with |C| largest at Nyquist: (1 + a)/(1 − a) = 19 (25.6 dB) for a = 0.9.
    a = 0.9
    z = np.exp(2j * np.pi * F / FS)
    A = (1 - a) / z / (1 - a / z)
    one_sample = 1e3 / FS
    ok = best_tracking(F, A, FS, hf_limit_db=30.0, n_taps=4, delays_ms=(one_sample,))
    assert ok.error < 1e-6
    np.testing.assert_allclose(ok.taps[:2], [1 / (1 - a), -a / (1 - a)], rtol=1e-5)
    assert ok.delay_ms == pytest.approx(one_sample, rel=1e-4)
    tight = best_tracking(F, A, FS, hf_limit_db=20.0, n_taps=4, delays_ms=(one_sample,))
    assert tight.error > 1e-3
    assert tight.hf_gain_db <= 20.0 + 1e-9


def test_feedback_gain_enters_as_the_model_says():
    # Ā (C + K) with Ā = 1, K = 0.4: C ≡ 0.6 tracks exactly.
    b = best_tracking(F, np.ones(F.shape, complex), FS, feedback_gain=0.4, n_taps=4,
                      delays_ms=(0.0,))  # fmt: skip
    assert b.error < 1e-8
    assert b.taps[0] == pytest.approx(0.6, abs=1e-8)


def test_too_few_frequencies_is_refused():
    with pytest.raises(DataError, match="fewer than 3"):
        best_tracking(np.array([30.0, 40.0]), np.ones(2, complex), FS)


@pytest.mark.slow
def test_virtual_lab_needs_more_than_40_db_for_one_db_tracking(system_6dof):
    """The calibrated table (issue-4 lag and delay) cannot be tracked within ±1 dB by any
    160-tap feedforward at 40 dB, and can at 60 dB (linearised X1 with the I/O delay)."""
    from rths.io.config_lab import lab_config_from_dict
    from rths.lab.virtual import virtual_lab_from_config

    cfg = lab_config_from_dict({"table": "6dof"})
    lab = virtual_lab_from_config(cfg, system_6dof, payload=True)
    f = np.linspace(0.25, 20.0, 80)
    H = lab.linearize().frequency_response(f)[:, 0, 0] * np.exp(-2j * np.pi * f * 1.5 / FS)
    at40 = best_tracking(f, H, FS, hf_limit_db=40.0)
    at60 = best_tracking(f, H, FS, hf_limit_db=60.0)
    assert at40.max_mag_err_db > 1.0
    assert at60.max_mag_err_db < 1.0 and abs(at60.delay_ms) < 1.0
    assert at40.hf_gain_db <= 40.0 + 1e-9 and at60.hf_gain_db <= 60.0 + 1e-9
