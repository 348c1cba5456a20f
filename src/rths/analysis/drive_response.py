"""The response a frequency-domain model predicts for a *recorded* drive, as a time record.

A prediction read from an FRF evaluated at the Welch lines is not what a run's spectra
are: a run's resonance is a Welch H1 estimate (Hann segments, a finite number of them), and
a lightly damped mode narrower than the lines is both smeared by the window (the peak of
the 1.6 Hz mode of the notional example on 0.0625 Hz lines reads 9 dB lower than the FRF
at its nearest line) and scattered by the estimator's variance (segments shorter than the
mode's decay). Comparing the FRF with an estimate compares two different things. Driving
the model with the run's own recorded drive and estimating its response with the same
Welch call puts the prediction through the same window, the same segments and the same
noise realisation as the run and its reference, so their difference is the model's.

:func:`drive_response` is that filter: the zero-padded FFT of the drive times the FRF, back
to time (a linear convolution: the response from rest at the record's first sample, with
the FRF's impulse response decayed within the padding, at least the record's own length).
:func:`interpolate_stack` carries an FRF measured on coarse lines (a tracking estimate) onto
the fine grid of that FFT.

Conventions: ``freq`` in Hz, stacks ``(n_freq, …)``; a model is a callable
``frf(freq) -> (n_freq,)`` or ``(n_freq, k)`` of the output per unit drive.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from rths.errors import DataError

__all__ = ["drive_response", "interpolate_stack"]

#: frequencies the model is evaluated at per call
CHUNK = 8192


def drive_response(
    drive: np.ndarray,
    fs: float,
    frf: Callable[[np.ndarray], np.ndarray],
    *,
    f_max: float | None = None,
) -> np.ndarray:
    """The response of the linear model ``frf`` to the recorded ``drive`` (module notes).

    Parameters
    ----------
    drive : (n,) the drive record (its unit is the FRF's input unit)
    fs : sample rate (Hz)
    frf : callable, ``frf(freq)`` → ``(n_freq,)`` or ``(n_freq, k)`` complex, output per unit
        drive at ``freq`` (Hz); called on the FFT grid up to ``f_max``, at most
        :data:`CHUNK` lines at a time
    f_max : float, optional
        The model is evaluated up to this frequency (Hz) and taken as zero above it
        (default: Nyquist). A prediction read below ``f_max`` is unaffected (the FFT's
        lines are independent; a Hann window's leakage from the cut is negligible a few
        lines away).

    Returns
    -------
    (n,) or (n, k) float, the predicted output record, sample for sample with ``drive``.
    """
    x = np.asarray(drive, dtype=float)
    if x.ndim != 1 or x.size < 2 or not np.all(np.isfinite(x)):
        raise DataError(f"a drive record must be a finite 1-D array, got shape {x.shape}")
    if not (np.isfinite(fs) and fs > 0):
        raise DataError(f"the sample rate must be positive, got {fs}")
    n = x.size
    size = 1 << int(np.ceil(np.log2(2 * n)))  # at least the record's length of padding
    X = np.fft.rfft(x, size)
    freq = np.fft.rfftfreq(size, 1.0 / fs)
    top = freq.size if f_max is None else int(np.searchsorted(freq, f_max, side="right"))
    Y = None
    for lo in range(0, top, CHUNK):  # bounded memory for a large model (an FE support)
        hi = min(lo + CHUNK, top)
        H = np.asarray(frf(freq[lo:hi]))
        if H.shape[0] != hi - lo:
            raise DataError(f"the model returned {H.shape[0]} lines for {hi - lo} frequencies")
        if Y is None:
            Y = np.zeros((freq.size, *H.shape[1:]), complex)
        Y[lo:hi] = H * (X[lo:hi] if H.ndim == 1 else X[lo:hi, None])
    if Y is None:
        raise DataError(f"no line of the drive's spectrum lies below f_max = {f_max} Hz")
    return np.fft.irfft(Y, size, axis=0)[:n]


def interpolate_stack(
    freq: np.ndarray, H: np.ndarray, new_freq: np.ndarray, valid: np.ndarray | None = None
) -> np.ndarray:
    """``H`` (a stack ``(n_freq, …)`` on increasing lines ``freq``) at ``new_freq``:
    real and imaginary parts linear between the ``valid`` lines (default all), held at the
    first and last valid line outside them."""
    freq = np.asarray(freq, dtype=float)
    H = np.asarray(H)
    keep = np.ones(freq.size, bool) if valid is None else np.asarray(valid, bool)
    if keep.sum() < 2:
        raise DataError("fewer than two valid lines to interpolate a measured FRF between")
    f, h = freq[keep], H[keep].reshape(int(keep.sum()), -1)
    out = np.empty((np.size(new_freq), h.shape[1]), complex)
    for j in range(h.shape[1]):
        out[:, j] = np.interp(new_freq, f, h[:, j].real) + 1j * np.interp(new_freq, f, h[:, j].imag)
    return out.reshape(np.size(new_freq), *H.shape[1:])
