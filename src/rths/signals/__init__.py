"""Signals: excitation, spectral matrices, FRF/coherence estimation, rational fitting.

Conventions (stated in every module): time-domain data ``(n_samples, n_channels)`` at
``fs`` Hz; frequency stacks ``(n_freq, n_out, n_in)`` with ``y = H x``; cross spectra as
:func:`scipy.signal.csd`, ``G[f, i, j] = E[conj(X_i) X_j]``, one-sided, units²/Hz;
randomness only from an explicit :class:`numpy.random.Generator`.
"""

from __future__ import annotations

from rths.signals.excitation import (
    NoiseStream,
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
from rths.signals.fitting import (
    ActuatorFit,
    BandError,
    RationalFit,
    band_errors,
    fit_actuator,
    fit_transfer_function,
)
from rths.signals.frf import (
    FRFEstimate,
    assemble_simo,
    coherence_matrix,
    estimate_frf,
    frf_from_spectra,
)
from rths.signals.spectral import SpectralMatrix, auto_psd, csd_matrix, n_segments

__all__ = [
    "ActuatorFit",
    "BandError",
    "FRFEstimate",
    "NoiseStream",
    "RationalFit",
    "SineSweep",
    "SpectralMatrix",
    "assemble_simo",
    "auto_psd",
    "band_errors",
    "band_limited_noise",
    "band_limited_noise_stream",
    "butterworth_sos",
    "coherence_matrix",
    "csd_matrix",
    "estimate_frf",
    "fit_actuator",
    "fit_transfer_function",
    "frf_from_spectra",
    "lti_noise",
    "lti_noise_stream",
    "n_segments",
    "noise_gain",
    "psd_noise",
    "psd_noise_stream",
    "sine_sweep",
]
