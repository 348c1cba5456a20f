"""Which reading judges a resonance's frequency: the single-mode fit, or the peak line.

A run's resonance frequency is judged against its reference's (e.g. the 0.5 % of the
adaptive comparison, issue 17). The highest spectral line with a 3-point parabola
(:func:`rths.report.run_report.peak_near`) resolves that only on a sharp peak: on a top
that stays within a fraction of a dB over several lines, the line-to-line scatter of the
estimate decides which line is highest (the reference read on its own window's two halves
differed by up to 0.96 % at the rocking modes of the comparison's systems by the line,
≤ 0.49 % by the fit). The single-mode fit of the complex FRF over the half-power band
(:func:`rths.analysis.resonance_fit.fit_resonance`; Ewins, *Modal Testing: Theory,
Practice and Application*, 2nd ed., 2000, §4.3–4.4) reads it from every line of that band
at once. The fit is defined by its band, so the rule is:

- **"fit"** where the reference's ``|H|`` falls at least 3 dB (to ``peak/√2``) on *both*
  sides of its highest line inside the fit's search window ``f0·(1 ± rel)`` around the
  reference's line reading ``f0`` (a half-power band inside the window; Ewins §4.3: the
  half-power points bound the lines a single-mode analysis uses), and both the reference's
  and the run's fits succeed, with their highest line the line reading's peak (within the
  peak line's ``±SEARCH_REL``) and their pole inside their windows;
- **"line"** elsewhere: a peak that does not fall 3 dB inside the window (broader than it,
  or merged with a neighbour: the band would be the window's choice, not the mode's), a
  taller peak elsewhere in the window, or a fit that fails.

The fit's window is :data:`FIT_REL` = ±10 %, twice the peak line's ±5 %
(:data:`rths.analysis.run_window.SEARCH_REL`): a half-power band spans about ``f_n(1 ± ζ)``,
so ±5 % would leave every mode damped more than about 4.5 % — the flat tops the fit is for
— to the line (the out-of-phase rocking modes of the adaptive comparison, ζ 5–6 %, fall
3 dB at −5.7 … −8.5 % and +4.7 … +8.2 % of their peak lines; m20's at 18.44 Hz, ζ 7 %, at
−12.6 %, and two whose low side merges with the in-phase rocking at −68 %, are left to it).

The judged error is ``100 (f_run − f_ref)/f_ref`` of the reading used, with, for the fit,
its standard uncertainty: the run's and the reference's linearised fit uncertainties
combined in quadrature (independent estimates; optimistic on Welch estimates by about 1.5×,
:mod:`rths.analysis.resonance_fit`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rths.analysis.resonance_fit import fit_resonance
from rths.analysis.run_window import SEARCH_REL, search_half_width
from rths.errors import DataError, FitError

__all__ = ["FIT_REL", "FrequencyReading", "half_power_band", "read_resonance_frequency"]

#: half width (fraction of the line reading) of the window the fit and its half-power band
#: are sought in (module notes)
FIT_REL = 2 * SEARCH_REL


@dataclass(frozen=True)
class FrequencyReading:
    """A resonance's frequency, run against reference, by the reading that judges it.

    Attributes
    ----------
    reading : str
        ``"fit"`` (single-mode fit) or ``"line"`` (peak line), module notes.
    f_ref_hz, f_run_hz : float
        The reference's and the run's frequency by that reading (Hz; for the fit the
        undamped natural frequency of the fitted pole pair).
    err_pct : float
        ``100 (f_run − f_ref)/f_ref`` (%).
    err_std_pct : float or None
        Standard uncertainty of ``err_pct`` (%, the two fits' combined); None for the line.
    why : str
        One line: the half-power band that allowed the fit, or why the line is used.
    """

    reading: str
    f_ref_hz: float
    f_run_hz: float
    err_pct: float
    err_std_pct: float | None
    why: str


def _window(freq: np.ndarray, f0: float, rel: float) -> np.ndarray:
    half = search_half_width(f0, freq[1] - freq[0], rel)
    return np.flatnonzero((freq >= f0 - half) & (freq <= f0 + half) & (freq > 0))


def half_power_band(
    freq: np.ndarray, H: np.ndarray, f0: float, rel: float = FIT_REL
) -> tuple[float, float] | None:
    """The half-power band ``(lo, hi)`` (Hz) of the highest line of ``|H|`` within
    ``f0·(1 ± rel)`` (at least the nearest lines), or None when ``|H|`` does not fall to
    ``peak/√2`` on both sides inside that window.

    ``lo``/``hi`` are the outermost lines still at or above ``peak/√2``, contiguous with the
    peak; the lines just beyond them, below it, lie inside the window.
    """
    freq = np.asarray(freq, dtype=float)
    mag = np.abs(np.asarray(H))
    sel = _window(freq, f0, rel)
    if sel.size < 3:
        return None
    i = int(sel[np.argmax(mag[sel])])
    floor = mag[i] / np.sqrt(2.0)
    lo = hi = i
    while lo > sel[0] and mag[lo - 1] >= floor:
        lo -= 1
    while hi < sel[-1] and mag[hi + 1] >= floor:
        hi += 1
    if lo == sel[0] or hi == sel[-1]:
        return None
    return float(freq[lo]), float(freq[hi])


def _inside(f: float, f0: float, freq: np.ndarray, rel: float) -> bool:
    return abs(f - f0) <= search_half_width(f0, freq[1] - freq[0], rel)


def read_resonance_frequency(
    freq: np.ndarray,
    H_run: np.ndarray,
    H_ref: np.ndarray,
    f_run_line: float,
    f_ref_line: float,
    *,
    rel: float = FIT_REL,
) -> FrequencyReading:
    """A run's resonance frequency against its reference's, by the fit where the
    reference's peak has a half-power band in the fit's window, else by the peak line
    (module notes).

    Parameters
    ----------
    freq : (n,) array, Hz
        Lines of the FRFs, ascending and evenly spaced.
    H_run, H_ref : (n,) complex arrays
        The run's and the reference's FRF (same estimator, same units, e.g. ground force per
        stage displacement, N/m).
    f_run_line, f_ref_line : float
        The resonance as the peak line reads it on each (Hz): where each fit looks, and the
        reading used by ``"line"``.
    rel : float
        Half width of the fit's windows around the line readings (fraction).

    Returns
    -------
    FrequencyReading
    """
    freq = np.asarray(freq, dtype=float)
    H_run, H_ref = np.asarray(H_run), np.asarray(H_ref)
    line_err = 100.0 * (f_run_line - f_ref_line) / f_ref_line

    def line(why: str) -> FrequencyReading:
        return FrequencyReading("line", float(f_ref_line), float(f_run_line), line_err, None, why)

    for name, h, f0 in (("reference", H_ref, f_ref_line), ("run", H_run, f_run_line)):
        sel = _window(freq, f0, rel)
        f_pk = float(freq[sel[np.argmax(np.abs(h[sel]))]]) if sel.size else np.nan
        if not _inside(f_pk, f0, freq, SEARCH_REL):
            return line(f"the {name}'s highest line within ±{100 * rel:g} % of {f0:.3f} Hz "
                        f"is another peak ({f_pk:.3f} Hz)")  # fmt: skip
    band = half_power_band(freq, H_ref, f_ref_line, rel)
    if band is None:
        return line(f"the reference does not fall 3 dB within ±{100 * rel:g} % of "
                    f"{f_ref_line:.3f} Hz")  # fmt: skip
    try:
        ref = fit_resonance(freq, H_ref, f_ref_line, rel=rel)
        run = fit_resonance(freq, H_run, f_run_line, rel=rel)
    except (FitError, DataError) as exc:
        return line(f"fit failed: {exc}")
    if not (_inside(ref.freq_hz, f_ref_line, freq, rel) and _inside(run.freq_hz, f_run_line,
                                                                    freq, rel)):  # fmt: skip
        return line(f"a fitted pole ({ref.freq_hz:.3f}, {run.freq_hz:.3f} Hz) lies outside "
                    "its window")  # fmt: skip
    err = 100.0 * (run.freq_hz - ref.freq_hz) / ref.freq_hz
    std = 100.0 * float(np.hypot(run.freq_std_hz, ref.freq_std_hz)) / ref.freq_hz
    width = 100.0 * (band[1] - band[0]) / f_ref_line
    return FrequencyReading(
        "fit", ref.freq_hz, run.freq_hz, float(err), std,
        f"half-power band {band[0]:.3f}-{band[1]:.3f} Hz ({width:.1f} %), "
        f"{ref.n_lines} lines",
    )  # fmt: skip
