"""A resonance's frequency, damping and peak read by a single-mode fit of the complex FRF.

The highest spectral line (with a 3-point parabola) resolves a resonance's frequency to a
fraction of a line only when the peak is sharp; on a top that stays within a fraction of a
dB over several lines the line-to-line scatter of the estimate decides which line is
highest. This module reads the resonance instead from all the lines of its half-power band
at once: a rational fraction of one pole pair plus residual terms (Ewins, *Modal Testing:
Theory, Practice and Application*, 2nd ed., 2000, §4.3 (SDOF modal analysis, the
rational-fraction / line-fit methods) and §4.4 (residual terms of the out-of-band modes)),

    H(s) ≈ (b0 + b1 s + b2 s²) / (s² + a1 s + a0),   s = j ω / ω_pk,

fitted by linear least squares on the linearised equations ``N(s) − H·D(s) = 0`` (Levy,
1959), then reweighted by ``1/|D(s)|`` of the previous fit (Sanathanan and Koerner, 1963),
so that the residual minimised approaches the FRF error itself. The numerator's three real
coefficients carry the mode's complex residue and a real residual term (the neighbouring
modes' mass and stiffness lines, flat over the band). Conventions: ``f_n = √a0·ω_pk/2π``
(the undamped natural frequency of the pole pair), ``ζ = a1/(2√a0)``.

The frequency's uncertainty is the linearised one: residual variance over the degrees of
freedom times the (a0, a0) element of ``(AᵀA)⁻¹`` of the last weighted system, carried to
``f_n`` by ``∂f_n/∂a0``. It assumes independent errors from line to line; Welch estimates
with overlapping windows correlate neighbouring lines, so on measured records compare it
with the spread over independent record segments.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rths.analysis.run_window import SEARCH_REL, search_half_width
from rths.errors import DataError, FitError

__all__ = ["MIN_FIT_LINES", "ResonanceFit", "fit_resonance"]

#: fewest lines a fit is made from (5 real unknowns, 2 equations per line)
MIN_FIT_LINES = 4
#: the half-power band is widened symmetrically to at least this many lines where it can be
WIDEN_TO_LINES = 7


@dataclass(frozen=True)
class ResonanceFit:
    """One resonance read by a single-mode fit.

    Attributes
    ----------
    freq_hz : float
        Undamped natural frequency of the fitted pole pair (Hz).
    damping : float
        Damping ratio ζ of the pole pair (fraction of critical).
    peak : float
        Highest magnitude of the fitted FRF over the fitted band (units of ``H``).
    freq_std_hz : float
        Linearised standard uncertainty of ``freq_hz`` from the fit's residual (Hz).
    n_lines : int
        Spectral lines the fit used.
    """

    freq_hz: float
    damping: float
    peak: float
    freq_std_hz: float
    n_lines: int


def _band(mag: np.ndarray, sel: np.ndarray) -> tuple[int, int, int]:
    """Peak index and the half-power band [lo, hi] around it inside ``sel`` (contiguous),
    widened symmetrically toward ``WIDEN_TO_LINES`` lines without leaving ``sel``."""
    i = int(sel[np.argmax(mag[sel])])
    lo = hi = i
    floor = mag[i] / np.sqrt(2.0)
    while lo > sel[0] and mag[lo - 1] >= floor:
        lo -= 1
    while hi < sel[-1] and mag[hi + 1] >= floor:
        hi += 1
    while hi - lo + 1 < WIDEN_TO_LINES and (lo > sel[0] or hi < sel[-1]):
        if lo > sel[0]:
            lo -= 1
        if hi - lo + 1 < WIDEN_TO_LINES and hi < sel[-1]:
            hi += 1
    return i, lo, hi


def fit_resonance(
    freq: np.ndarray,
    H: np.ndarray,
    f0: float,
    *,
    rel: float = SEARCH_REL,
    iterations: int = 1,
) -> ResonanceFit:
    """Natural frequency, damping and peak of the resonance near ``f0`` (module notes).

    Parameters
    ----------
    freq : (n,) array, Hz
        Frequencies of the lines, ascending and evenly spaced.
    H : (n,) complex array
        The FRF at ``freq`` (any units; the system real, so only ω ≥ 0 is given).
    f0 : float
        Where to look (Hz): the highest line of ``|H|`` within ``f0·(1 ± rel)`` (at least
        the nearest lines, as the peak reading) is the peak whose half-power band is fitted.
    rel : float
        Half width of the search, fraction of ``f0``; also bounds the fitted band.
    iterations : int
        Reweightings by ``1/|D|`` of the previous fit after the Levy fit (0: Levy alone).

    Returns
    -------
    ResonanceFit

    Raises
    ------
    DataError
        Mismatched or non-finite input, or fewer than ``MIN_FIT_LINES`` lines to fit.
    FitError
        The highest line is at the edge of the search band (no peak inside it), or the
        fitted denominator has no lightly damped pole pair (a0 ≤ 0 or ζ ∉ (0, 1)).
    """
    freq = np.asarray(freq, dtype=float)
    H = np.asarray(H, dtype=complex)
    if freq.ndim != 1 or H.shape != freq.shape:
        raise DataError(f"freq and H must be 1-D of one length, got {freq.shape} and {H.shape}")
    if freq.size < 2 or not (np.all(np.isfinite(freq)) and np.all(np.isfinite(H))):
        raise DataError("freq and H must hold at least two finite lines")
    half = search_half_width(f0, freq[1] - freq[0], rel)
    sel = np.flatnonzero((freq >= f0 - half) & (freq <= f0 + half) & (freq > 0))
    if sel.size < MIN_FIT_LINES:
        raise DataError(
            f"only {sel.size} spectral lines within {f0:.3f} ± {half:.3f} Hz; a single-mode "
            f"fit needs at least {MIN_FIT_LINES} (finer resolution or a wider rel)"
        )
    i, lo, hi = _band(np.abs(H), sel)
    if i in (sel[0], sel[-1]):
        raise FitError(
            f"|H| is highest at the edge of {f0:.3f} ± {half:.3f} Hz ({freq[i]:.3f} Hz): "
            "no resonance peak inside the search band"
        )
    n = hi - lo + 1
    if n < MIN_FIT_LINES:
        raise DataError(f"only {n} lines in the band at {freq[i]:.3f} Hz; need {MIN_FIT_LINES}")
    w_pk = freq[i]
    s = 1j * freq[lo : hi + 1] / w_pk
    h = H[lo : hi + 1]
    weight = np.ones(n)
    # unknowns p = [b0, b1, b2, a0, a1]; equation N(s) − H (a0 + a1 s) = H s²
    for _ in range(max(int(iterations), 0) + 1):
        Ac = np.column_stack([np.ones(n), s, s**2, -h, -h * s]) * weight[:, None]
        yc = h * s**2 * weight
        A = np.vstack([Ac.real, Ac.imag])
        y = np.concatenate([yc.real, yc.imag])
        scale = np.linalg.norm(A, axis=0)
        scale[scale == 0] = 1.0
        q, *_ = np.linalg.lstsq(A / scale, y, rcond=None)
        p = q / scale
        den = s**2 + p[4] * s + p[3]
        weight = 1.0 / np.maximum(np.abs(den), 1e-12 * np.max(np.abs(den)))
    a0, a1 = p[3], p[4]
    if not a0 > 0:
        raise FitError(f"no pole pair fits the band at {freq[i]:.3f} Hz (a0 = {a0:.3g})")
    zeta = a1 / (2 * np.sqrt(a0))
    if not 0 < zeta < 1:
        raise FitError(f"the pole pair fitted at {freq[i]:.3f} Hz has ζ = {zeta:.3g}")
    f_n = w_pk * np.sqrt(a0)
    dof = A.shape[0] - A.shape[1]
    r = A @ p - y
    var = float(r @ r) / dof
    An = A / scale
    cov = np.linalg.pinv(An.T @ An) / np.outer(scale, scale)
    std_a0 = np.sqrt(max(var * cov[3, 3], 0.0))
    x = np.linspace(freq[lo], freq[hi], 20 * n + 1) / w_pk
    sx = 1j * x
    fit = (p[0] + p[1] * sx + p[2] * sx**2) / (sx**2 + a1 * sx + a0)
    return ResonanceFit(
        freq_hz=float(f_n),
        damping=float(zeta),
        peak=float(np.max(np.abs(fit))),
        freq_std_hz=float(w_pk * std_a0 / (2 * np.sqrt(a0))),
        n_lines=int(n),
    )
