"""Compensator design from measured data with defaults that work: fit order and low-pass
cutoff chosen by the tracking they predict at the test's spectrum, under the high-frequency
policy.

Inputs (per actuator, on one uniform grid ``0 … fs/2``)
-------------------------------------------------------
- the measured plant ``A`` (command → LVDT of a block identification, m/m) and the fit
  weights (coherence, optionally times the test's spectrum shares);
- the design spectrum (:class:`DesignSpectrum`): the PSD of the desired displacement —
  the test's own spectrum plus the noise the loop passes into it — and the noise floors.

Candidates
----------
For every order ``n`` and cutoff ``f_c`` of the search (:data:`ORDERS` × :func:`cutoff_grid`,
or the values the settings fix) the candidate is the inverse fit of
:func:`rths.transfer.iteration.fit_plant` with the low-pass of ``f_c`` and the LPIC designed
with the *same* ``f_c`` (the fit includes the low-pass's dynamics, so its inverse cancels
them only at that cutoff), discretised at ``fs`` (prewarped Tustin). Fits that are not
stable are skipped; with a fixed order the highest stable order up to it is used.

Predictions (the loop of :mod:`rths.rtloop.kernel`: ``K`` acts on the same tick's reading)
------------------------------------------------------------------------------------------
On the measured plant, ``Â = A (C + K) / (1 + A K)``:

- ``tracking_err_pct = 100 sqrt(Σ_band w |Â − 1|²)``, ``w`` the desired PSD's shares of the
  band (white over the band unless a target spectrum is given; uniform for an actuator the
  test does not move): the normalised RMS tracking error where the test moves the table;
- ``weighted_err_pct``: the same with ``w`` mixed with a uniform share ``floor`` (the
  fit's ``spectrum_floor``, 5 %), so the band-wide tracking (the delay near the band edge)
  is not left free where the test hardly moves — the selection criterion;
- ``delay_ms``: equivalent delay of ``Â`` (phase slope over ``0 < f ≤ hi``);
- ``hf_gain_db``: ``max |C|`` up to Nyquist;
- ``j2_pct``: J2 of the RTHS benchmark (Silva et al. 2020, the normalised RMS of the
  measured-minus-desired displacement, ``100 σ(x_m − x_d)/σ(x_d)``) predicted on the whole
  desired spectrum with the noise floors:
  ``J2² = [Σ |Â − 1|² G_d + Σ (G_L + |A|² G_u)/|1 + A K|²] / Σ G_d`` (all bins);
- ``command_ratio``, ``lvdt_ratio``: above-band RMS over in-band RMS of the command and the
  measured displacement (:mod:`rths.transfer.above_band`).

Selection
---------
Admitted are the candidates that meet the policy
(:class:`~rths.transfer.above_band.AboveBandPolicy`; the ratios are judged for the actuators
the test moves above the LVDT's noise: :func:`~rths.transfer.above_band.driven`,
:func:`~rths.transfer.above_band.above_lvdt_noise`). Each is scored by
``sqrt(weighted_err² + noise_err²)``, ``noise_err`` the share of J2 the noise floors alone
add (``100 sqrt(Σ (G_L + |A|² G_u)/|1 + A K|² / Σ G_d)``): the error the test will measure
in the band (for an actuator the test does not move, uniform weights, and the noise
measured against the test's largest motion). Of the candidates within
:data:`SELECTION_TOLERANCE` (5 %) of the best score the one with the least gain up to Nyquist
is chosen: the tracking landscape is flat over many orders and cutoffs whose gains differ
by tens of dB, and designs that track alike, or whose differences drown in the noise floor,
are told apart by what they amplify. When none is admitted the design is refused
(:class:`~rths.errors.StabilityError`) naming the closest candidate and by how much it
breaks the policy, and what would help: where the test's own motion reaches past the band
(a coupled mode just above its edge, which the inverse must track), the band that holds it
(:data:`OWN_MOTION_SHARE`), since no drive level or noise floor changes that ratio.

Defaults
--------
One set: :class:`rths.io.config.CompensationConfig` (policy, feedback gain, optional order,
cutoff and gain cap), read by :meth:`DesignOptions.from_settings`; the search grids are
:data:`ORDERS` and :func:`cutoff_grid`. ``rths design`` and ``rths compensate`` both design
through :func:`design_from_plants`.

Seam: a fit with a known fixed delay (the I/O samples) would be one more candidate family
here (``fit_plant(..., method=...)``); today the inverse fit absorbs the delay.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from rths.analysis.tracking import phase_delay
from rths.errors import DataError, FitError, RthsError, StabilityError
from rths.models.lti import TransferFunction
from rths.progress import ProgressCallback, counted
from rths.transfer.above_band import (
    AboveBandPolicy,
    NoiseFloors,
    above_band_ratio,
    above_lvdt_noise,
    driven,
)
from rths.transfer.compensation import Compensator, design_compensator, discretize, lpic
from rths.transfer.iteration import PlantFit, fit_plant

__all__ = [
    "MIN_COHERENCE",
    "ORDERS",
    "OWN_MOTION_SHARE",
    "SELECTION_TOLERANCE",
    "ActuatorChoice",
    "Candidate",
    "Design",
    "DesignOptions",
    "DesignSpectrum",
    "cutoff_grid",
    "design_from_plants",
    "evaluate_candidate",
    "to_design_grid",
]

#: fit orders searched when the settings leave the order open
ORDERS = (2, 3, 4, 5, 6, 7, 8)
#: candidates whose score (weighted tracking and noise) is within this share of the best are alike
#: (see the module notes)
SELECTION_TOLERANCE = 0.05
#: above the band, a measured plant line with less coherence than this is not trusted
MIN_COHERENCE = 0.5
#: the band a refusal suggests holds the test's motion up to this share of the policy's
#: ratio (the inverse's gain above the band multiplies what is left)
OWN_MOTION_SHARE = 0.1


def cutoff_grid(band_hi: float, fs: float, n: int = 12) -> np.ndarray:
    """Low-pass cutoffs searched (Hz): ``n`` geometric steps from ``1.5 hi`` to ``0.4 fs``."""
    lo, hi = 1.5 * float(band_hi), 0.4 * float(fs)
    if not lo < hi:
        raise DataError(f"no room for a low-pass between 1.5 × {band_hi} Hz and 0.4 × fs")
    return np.geomspace(lo, hi, int(n))


@dataclass(frozen=True)
class DesignOptions:
    """What the design searches and the policy it meets.

    Attributes
    ----------
    band : (lo, hi) Hz
        Tracking band: the weights of the predicted error; ``hi`` is the above-band edge.
    fit_band : (lo, hi) Hz
        Band of the inverse fit.
    feedback_gain : float
        ``K``.
    policy : AboveBandPolicy
    order, cutoff_hz : int or float, optional
        Fixed order (the highest stable order up to it) and cutoff; ``None`` searches.
    discretization : str
        As :func:`rths.transfer.compensation.discretize`.
    """

    band: tuple[float, float]
    fit_band: tuple[float, float]
    feedback_gain: float
    policy: AboveBandPolicy = field(default_factory=AboveBandPolicy)
    order: int | None = None
    cutoff_hz: float | None = None
    discretization: str = "bilinear"

    @classmethod
    def from_settings(
        cls, settings, band: tuple[float, float], fit_band: tuple[float, float] | None = None
    ) -> DesignOptions:
        """Options from a :class:`rths.io.config.CompensationConfig` and the test band;
        the fit band defaults to ``(min(lo, 0.2), 1.25 hi)``: the inverse stays accurate
        across the band edge, where a band-limited test still has content (an 8th-order
        Butterworth roll-off at the edge keeps 4 % of its power above it)."""
        lo, hi = float(band[0]), float(band[1])
        return cls(
            band=(lo, hi),
            fit_band=(min(lo, 0.2), 1.25 * hi) if fit_band is None else tuple(map(float, fit_band)),
            feedback_gain=float(settings.feedback_gain),
            policy=AboveBandPolicy(settings.max_above_band_ratio, settings.hf_limit_db),
            order=settings.order,
            cutoff_hz=settings.cutoff_hz,
        )


@dataclass(frozen=True, eq=False)
class DesignSpectrum:
    """The test as the design sees it, on the plant's grid.

    Attributes
    ----------
    freq : (n_freq,) Hz
        Uniform grid from 0 to ``fs/2``.
    desired : (n_freq, n_act) m²/Hz
        One-sided PSD of the desired displacement of each actuator (bin values): the test's
        own spectrum plus the noise the loop passes into it.
    noise : NoiseFloors
        LVDT and command-converter floors.
    description : str
        Where the spectrum comes from (for reports).
    floor : float
        Share of the selection weights spread uniformly over the band (0–1), as the fit's
        ``spectrum_floor``: the band-wide tracking is not left free where the test hardly
        moves.
    """

    freq: np.ndarray
    desired: np.ndarray
    noise: NoiseFloors
    description: str = ""
    floor: float = 0.0

    def __post_init__(self):
        f = np.asarray(self.freq, float)
        d = np.asarray(self.desired, float)
        if d.ndim == 1:
            d = d[:, None]
        if f.ndim != 1 or d.shape[0] != f.size:
            raise DataError(f"desired spectrum {d.shape} does not match {f.size} frequencies")
        if not (np.all(np.isfinite(d)) and np.all(d >= 0)):
            raise DataError("the desired spectrum must be finite and non-negative")
        if not 0.0 <= self.floor <= 1.0:
            raise DataError(f"the weight floor must be within [0, 1], got {self.floor}")
        object.__setattr__(self, "freq", f)
        object.__setattr__(self, "desired", d)

    @classmethod
    def white(
        cls, freq, band: tuple[float, float], rms, n_act: int, noise: NoiseFloors
    ) -> DesignSpectrum:
        """White over ``lo ≤ f ≤ hi`` with RMS ``rms`` (m; one value or one per actuator)."""
        f = np.asarray(freq, float)
        r = np.broadcast_to(np.asarray(rms, float), (n_act,))
        sel = (f >= band[0]) & (f <= band[1]) & (f > 0)
        if not sel.any() or not np.all(r > 0):
            raise DataError(f"a white target needs lines in {band} Hz and a positive RMS")
        df = float(f[1] - f[0])
        g = np.where(sel[:, None], r[None, :] ** 2 / (sel.sum() * df), 0.0)
        rms_text = f"{r[0]:.3g} m" if np.all(r == r[0]) else f"{r.min():.3g}–{r.max():.3g} m"
        desc = f"white over {band[0]:g}–{band[1]:g} Hz, {rms_text} RMS"
        return cls(f, g, noise, desc)

    @classmethod
    def from_psd(
        cls, freq, psd_freq, psd, n_act: int, noise: NoiseFloors, description: str = ""
    ) -> DesignSpectrum:
        """A target PSD (``(m,)`` or ``(m, n_act)`` on ``psd_freq``) interpolated onto ``freq``
        (zero outside its range)."""
        f = np.asarray(freq, float)
        pf = np.asarray(psd_freq, float)
        p = np.asarray(psd, float)
        p = p[:, None] if p.ndim == 1 else p
        if pf.ndim != 1 or p.shape[0] != pf.size or pf.size < 2 or np.any(np.diff(pf) <= 0):
            raise DataError("a target PSD needs increasing frequencies matching its values")
        if not (np.all(np.isfinite(p)) and np.all(p >= 0)):
            raise DataError("a target PSD must be finite and non-negative")
        if p.shape[1] not in (1, n_act):
            raise DataError(f"the target PSD has {p.shape[1]} columns for {n_act} actuators")
        cols = [np.interp(f, pf, p[:, j], left=0.0, right=0.0) for j in range(p.shape[1])]
        g = np.column_stack(cols)
        if g.shape[1] == 1:
            g = np.repeat(g, n_act, axis=1)
        return cls(f, g, noise, description or "target PSD")

    def with_noise(self, extra: np.ndarray, what: str = "") -> DesignSpectrum:
        """The same spectrum with ``extra`` (same shape) added to the desired PSD."""
        desc = f"{self.description} + {what}" if what else self.description
        return DesignSpectrum(
            self.freq, self.desired + np.asarray(extra, float), self.noise, desc, self.floor
        )

    def with_floor(self, floor: float) -> DesignSpectrum:
        """The same spectrum with another uniform share of the selection weights."""
        return DesignSpectrum(self.freq, self.desired, self.noise, self.description, floor)


@dataclass(frozen=True, eq=False)
class Candidate:
    """One evaluated design of one actuator (module notes for the predicted numbers)."""

    order: int
    cutoff_hz: float
    fit: PlantFit
    feedforward: TransferFunction
    hf_gain_db: float
    hf_gain_at_hz: float
    tracking_err_pct: float
    weighted_err_pct: float
    noise_err_pct: float
    delay_ms: float
    j2_pct: float
    command_ratio: float
    lvdt_ratio: float
    excess: float
    excess_reason: str

    @property
    def admitted(self) -> bool:
        """Whether the candidate meets the policy."""
        return self.excess <= 1.0

    @property
    def score(self) -> float:
        """The selection criterion: ``sqrt(weighted_err² + noise_err²)`` (%)."""
        return float(np.hypot(self.weighted_err_pct, self.noise_err_pct))

    def summary(self) -> dict:
        """JSON-ready predicted numbers."""
        return {
            "order": self.order,
            "cutoff_hz": self.cutoff_hz,
            "tracking_err_pct": self.tracking_err_pct,
            "weighted_err_pct": self.weighted_err_pct,
            "noise_err_pct": self.noise_err_pct,
            "delay_ms": self.delay_ms,
            "hf_gain_db": self.hf_gain_db,
            "hf_gain_at_hz": self.hf_gain_at_hz,
            "j2_pct": self.j2_pct,
            "above_band": {"command_ratio": self.command_ratio, "lvdt_ratio": self.lvdt_ratio},
            "policy_excess": self.excess,
        }


@dataclass(frozen=True, eq=False)
class ActuatorChoice:
    """The candidates of one actuator and the one chosen."""

    name: str
    chosen: Candidate
    candidates: tuple[Candidate, ...]
    judged: bool
    at_lvdt_floor: bool = False

    def summary(self) -> dict:
        return {
            **self.chosen.summary(),
            "judged_by_policy": self.judged,
            "at_lvdt_floor": self.at_lvdt_floor,
            "candidates_evaluated": len(self.candidates),
            "candidates_admitted": sum(c.admitted for c in self.candidates),
        }


@dataclass(frozen=True, eq=False)
class Design:
    """Result of :func:`design_from_plants`: the compensator and what it is predicted to do."""

    compensator: Compensator
    choices: dict
    spectrum: DesignSpectrum
    options: DesignOptions

    def summary(self) -> dict:
        """Per actuator the chosen order, cutoff and predicted numbers, and the policy."""
        return {
            "actuators": {n: c.summary() for n, c in self.choices.items()},
            "policy": self.options.policy.summary(),
            "spectrum": self.spectrum.description,
            "noise_floors": self.spectrum.noise.summary(2 * float(self.spectrum.freq[-1])),
        }


def held_beyond_coherence(freq, plant, coherence, above_hz: float) -> np.ndarray:
    """The plant for the above-band predictions: from the first line above ``above_hz``
    whose coherence is below :data:`MIN_COHERENCE`, the measured response is held at the
    last trusted line's value.

    An identification drive has no content far above the band, so the H1 estimate there is
    noise over noise, often far larger than the plant (and its coherence can come back up
    by chance); holding the last trusted value is a conservative stand-in for a table that
    only rolls off further. ``plant`` and ``coherence`` are ``(n_freq,)`` or
    ``(n_freq, n_act)``.
    """
    f = np.asarray(freq, float)
    A = np.array(plant, complex)
    c = np.asarray(coherence, float)
    A2, c2 = (A[:, None], c[:, None]) if A.ndim == 1 else (A, c)
    first = int(np.searchsorted(f, above_hz, "right"))
    for j in range(A2.shape[1]):
        bad = np.flatnonzero(c2[first:, j] < MIN_COHERENCE)
        if bad.size:
            k = max(first + int(bad[0]) - 1, 0)
            A2[k + 1 :, j] = A2[k, j]
    return A2[:, 0] if A.ndim == 1 else A2


def to_design_grid(freq: np.ndarray, H: np.ndarray, coherence: np.ndarray, fs: float):
    """Put a measured FRF on a uniform grid ``0 … fs/2``: ``(f, H, coherence)``.

    A grid that is already uniform from (near) 0 to Nyquist is kept. Otherwise the step is
    the data's smallest spacing (at least ``fs/16384``); inside the data ``H`` and the
    coherence are interpolated linearly (real and imaginary parts), below the first line
    ``H`` is held and above the last line its magnitude and phase are held (a conservative
    stand-in for a plant that only rolls off further); the coherence is zero outside the
    data, so nothing there is fitted.
    """
    f = np.asarray(freq, float)
    h = np.asarray(H, complex)
    c = np.ones(f.shape) if coherence is None else np.asarray(coherence, float)
    if f.ndim != 1 or h.shape != f.shape or c.shape != f.shape or f.size < 4:
        raise DataError("an FRF needs matching 1-D frequency, response and coherence arrays")
    if np.any(np.diff(f) <= 0) or f[0] < 0:
        raise DataError("FRF frequencies must be non-negative and increasing")
    if f[-1] > fs / 2 * (1 + 1e-9):
        raise DataError(
            f"the FRF reaches {f[-1]:g} Hz, above the Nyquist frequency of {fs:g} Hz",
            hint="give the loop rate the FRF was measured at (--fs)",
        )
    d = np.diff(f)
    if np.allclose(d, d[0], rtol=1e-6) and f[0] <= d[0] and f[-1] >= fs / 2 - d[0]:
        g = f.copy()
        if f[0] > 0:
            g = np.concatenate([[0.0], f])
            h = np.concatenate([[h[0]], h])
            c = np.concatenate([[0.0], c])
        return g, h, c
    step = max(float(d.min()), fs / 16384)
    g = np.linspace(0.0, fs / 2, int(np.ceil(fs / 2 / step)) + 1)
    inside = (g >= f[0]) & (g <= f[-1])
    hr = np.interp(g, f, h.real)
    hi = np.interp(g, f, h.imag)
    out = hr + 1j * hi
    above = g > f[-1]
    out[above] = h[-1]
    coh = np.where(inside, np.interp(g, f, c), 0.0)
    return g, out, coh


def evaluate_candidate(
    freq: np.ndarray, plant: np.ndarray, fit_weight: np.ndarray, fs: float, order: int,
    cutoff_hz: float, desired: np.ndarray, noise: NoiseFloors, options: DesignOptions, *,
    judged: bool = True, floor: float = 0.0, ref_power: float | None = None,
    name: str = "plant",
) -> Candidate:  # fmt: skip
    """Fit, design and predict one candidate of one actuator (module notes).

    ``freq`` is the uniform grid to Nyquist, ``plant`` and ``fit_weight`` ``(n_freq,)``,
    ``desired`` the actuator's desired PSD ``(n_freq,)``; ``ref_power`` (``Σ G_d`` of the
    test's largest motion) normalises J2 and the noise share of an actuator that is not
    ``judged``. Raises :class:`FitError` or :class:`StabilityError` for a fit or design that
    cannot be used.
    """
    fit = fit_plant(
        freq, plant, fit_weight, order=order, band=options.fit_band, cutoff_hz=cutoff_hz, name=name
    )
    c_cont, _ = lpic(fit.model, fs, method="fixed", cutoff_hz=cutoff_hz, name=name)
    c = discretize(c_cont, fs, options.discretization, options.band[1])
    if not c.is_stable():
        raise StabilityError("discretised compensator is unstable", where=name)
    return _predict(
        freq, plant, fs, order, cutoff_hz, fit, c, desired, noise, options, judged, floor,
        ref_power,
    )  # fmt: skip


def _predict(
    freq, A, fs, order, cutoff, fit, c, desired, noise, options, judged, floor=0.0, ref_power=None
):
    lo, hi = options.band
    K = options.feedback_gain
    C = c.frequency_response(freq)
    S = 1.0 / (1.0 + A * K)
    A_hat = A * (C + K) * S
    inband = (freq > 0) & (freq >= lo) & (freq <= hi)
    g_d = np.asarray(desired, float)
    n_in = int(inband.sum())
    share = g_d[inband]
    total = share.sum()
    uniform = np.full(n_in, 1.0 / n_in)
    # an actuator the test does not move has no spectrum of its own: uniform weights
    share = share / total if (total > 0 and judged) else uniform
    e2 = np.abs(A_hat[inband] - 1) ** 2
    err = float(100 * np.sqrt(np.sum(share * e2)))
    weighted = float(100 * np.sqrt(np.sum(((1 - floor) * share + floor * uniform) * e2)))
    delay = phase_delay(freq, A_hat, (0.0, hi)) * 1e3
    mag = np.abs(C)
    i = int(np.argmax(mag))
    hf = float(20 * np.log10(max(mag[i], 1e-300)))
    nu = noise.command * np.abs(A) ** 2
    meas_noise = np.abs(S) ** 2 * (noise.lvdt + nu)
    g_uu = np.abs((C + K) * S) ** 2 * g_d + np.abs(K * S) ** 2 * (noise.lvdt + nu)
    g_mm = np.abs(A_hat) ** 2 * g_d + meas_noise
    ratios = above_band_ratio(freq, np.column_stack([g_uu, g_mm]), hi)
    # an actuator the test does not move is measured against the test's largest motion
    d_total = g_d.sum() if judged or ref_power is None else float(ref_power)
    if d_total > 0:
        j2 = float(
            100 * np.sqrt((np.sum(np.abs(A_hat - 1) ** 2 * g_d) + meas_noise.sum()) / d_total)
        )
        noise_err = float(100 * np.sqrt(meas_noise.sum() / d_total))
    else:
        j2 = noise_err = float("inf")
    excess, reason = options.policy.excess(float(ratios[0]), float(ratios[1]), hf, judged)
    return Candidate(
        int(fit.model.den.size - 1), float(cutoff), fit, c, hf, float(freq[i]), err, weighted,
        noise_err, float(delay), j2, float(ratios[0]), float(ratios[1]), excess, reason,
    )  # fmt: skip


def _candidates(
    freq, A, w, fs, desired, noise, options, judged, floor, ref_power, name
) -> list[Candidate]:
    cutoffs = (
        [float(options.cutoff_hz)]
        if options.cutoff_hz is not None
        else list(cutoff_grid(options.band[1], fs))
    )
    out: list[Candidate] = []
    last_error: RthsError | None = None
    for fc in cutoffs:
        if options.order is not None:
            orders = range(int(options.order), 0, -1)  # the highest stable order up to it
        else:
            orders = ORDERS
        for n in orders:
            try:
                cand = evaluate_candidate(
                    freq, A, w, fs, n, fc, desired, noise, options, judged=judged, floor=floor,
                    ref_power=ref_power, name=name,
                )  # fmt: skip
            except (FitError, StabilityError) as exc:
                last_error = exc
                continue
            out.append(cand)
            if options.order is not None:
                break
    if not out:
        raise FitError(
            "no stable fit of the measured plant for any order and cutoff tried"
            + (f" (last: {last_error.message})" if last_error is not None else ""),
            where=name,
            hint="check the identification's coherence and the fitting band",
        )
    return out


def _own_motion_edge(freq, desired, band_hi: float, max_ratio: float) -> float | None:
    """Where the test's desired motion ends: the lowest line above ``band_hi`` above which
    its own above-band ratio is at most :data:`OWN_MOTION_SHARE` of the policy's limit;
    ``None`` when it already is at ``band_hi``."""
    f = np.asarray(freq, float)
    g = np.asarray(desired, float)
    limit = OWN_MOTION_SHARE * max_ratio
    if not above_band_ratio(f, g, band_hi) > limit:
        return None
    for edge in f[f > band_hi]:
        if above_band_ratio(f, g, float(edge)) <= limit:
            return float(edge)
    return None


def _choose(
    cands: list[Candidate], policy: AboveBandPolicy, name: str, own_ratio: float, band_hi: float,
    own_edge: float | None = None,
) -> Candidate:  # fmt: skip
    admitted = [c for c in cands if c.admitted]
    if not admitted:
        closest = min(cands, key=lambda c: (c.excess, c.j2_pct))
        hint = (
            "raise max_above_band_ratio (--above-band-max) if the test can take it, drive the "
            "test harder, or lower the noise floors"
        )
        if own_ratio > 0 and own_edge is not None:
            # the test's own motion above the edge, tracked through the inverse's gain
            # there, is what fills the command: no noise floor or drive level changes that
            hint = (
                f"the desired motion itself has {100 * own_ratio:.1f} % of its in-band RMS "
                f"above {band_hi:g} Hz (a coupled mode just above the band?), which the "
                "inverse amplifies as it tracks it: widen the band ([test] band_hz, --band) "
                f"to {np.ceil(own_edge):g} Hz, where the test's motion ends"
            )
        if own_ratio > policy.max_ratio:
            hint = (
                f"the desired motion itself has {100 * own_ratio:.1f} % of its in-band RMS "
                f"above {band_hi:g} Hz: widen the band (--band) to where the test moves"
            )
        raise StabilityError(
            f"no design meets the high-frequency policy ({policy.describe()}): the closest, "
            f"order {closest.order} with a {closest.cutoff_hz:.0f} Hz low-pass, predicts "
            f"{closest.excess_reason}",
            where=name,
            hint=hint,
        )
    best = min(c.score for c in admitted)
    alike = [c for c in admitted if c.score <= (1 + SELECTION_TOLERANCE) * best]
    return min(alike, key=lambda c: (c.hf_gain_db, c.score))


def design_from_plants(
    freq: np.ndarray,
    plant: np.ndarray,
    fit_weight: np.ndarray,
    names: Sequence[str],
    fs: float,
    spectrum: DesignSpectrum,
    options: DesignOptions,
    info: dict | None = None,
    coherence: np.ndarray | None = None,
    progress: ProgressCallback | None = None,
    stage: str = "compensator design",
) -> Design:
    """Choose, per actuator, the fit and compensator the test's spectrum asks for (module notes).

    Parameters
    ----------
    freq : (n_freq,) Hz
        Uniform grid ``0 … fs/2`` (:func:`to_design_grid`), the spectrum's grid.
    plant, fit_weight : (n_freq, n_act)
        Measured plants and fit weights.
    names : sequence of str
    fs : float
        Loop rate (Hz).
    spectrum : DesignSpectrum
    options : DesignOptions
    info : dict, optional
        Extra facts for the compensator's ``info``.
    coherence : (n_freq, n_act), optional
        Coherence of the plant estimates; with it the predictions hold the plant beyond
        the last trusted line above the band (:func:`held_beyond_coherence`).
    progress : rths.progress.ProgressCallback, optional
        ``progress(stage, actuators done, actuators)``.
    stage : str
        The stage name progress reports.

    Raises
    ------
    StabilityError
        No candidate meets the policy (the message names the actuator, the closest candidate
        and by how much it misses).
    FitError
        No stable fit at all.
    """
    f = np.asarray(freq, float)
    A = np.asarray(plant, complex)
    W = np.asarray(fit_weight, float)
    names = tuple(names)
    A = A[:, None] if A.ndim == 1 else A
    W = W[:, None] if W.ndim == 1 else W
    if A.shape != (f.size, len(names)) or W.shape != A.shape:
        raise DataError(
            f"plants {A.shape} and weights {W.shape} for {f.size} lines, {len(names)} actuators"
        )
    if spectrum.freq.shape != f.shape or not np.allclose(spectrum.freq, f):
        raise DataError("the design spectrum is not on the plant's frequency grid")
    if spectrum.desired.shape[1] != len(names):
        raise DataError(f"the design spectrum has {spectrum.desired.shape[1]} actuators")
    d = np.diff(f)
    if f[0] != 0 or not np.allclose(d, d[0], rtol=1e-6) or f[-1] < fs / 2 - d[0]:
        raise DataError("the design grid must be uniform from 0 to Nyquist (to_design_grid)")
    lo, hi = options.band
    if coherence is not None:
        coh = np.asarray(coherence, float)
        coh = coh[:, None] if coh.ndim == 1 else coh
        if coh.shape != A.shape:
            raise DataError(f"coherence {coh.shape} does not match the plants {A.shape}")
        A = held_beyond_coherence(f, A, coh, options.fit_band[1])
    inband = (f >= lo) & (f <= hi) & (f > 0)
    df = float(f[1] - f[0])
    in_band_rms = np.sqrt(spectrum.desired[inband].sum(axis=0) * df)
    # an actuator moved less than the LVDT's noise: its ratios are the floor's
    at_floor = ~above_lvdt_noise(in_band_rms, spectrum.noise, fs)
    judged = driven(in_band_rms) & ~at_floor
    totals = spectrum.desired.sum(axis=0)
    ref_power = float(totals[judged].max()) if judged.any() else None
    choices = {}
    for i, name in enumerate(counted(progress, stage, names)):
        cands = _candidates(
            f, A[:, i], W[:, i], fs, spectrum.desired[:, i], spectrum.noise, options,
            bool(judged[i]), spectrum.floor, ref_power, name,
        )  # fmt: skip
        own = float(above_band_ratio(f, spectrum.desired[:, i], hi))
        edge = _own_motion_edge(f, spectrum.desired[:, i], hi, options.policy.max_ratio)
        chosen = _choose(cands, options.policy, name, own if judged[i] else 0.0, hi, edge)
        choices[name] = ActuatorChoice(
            name, chosen, tuple(cands), bool(judged[i]), bool(at_floor[i])
        )
    fits = [choices[n].chosen.fit for n in names]
    meta = {
        "fit": {
            n: {
                "method": c.chosen.fit.method,
                "order": c.chosen.order,
                "inverse_error": c.chosen.fit.inverse_error,
                "band_hz": list(options.fit_band),
            }
            for n, c in choices.items()
        },
        "prediction": {n: c.summary() for n, c in choices.items()},
        "policy": options.policy.summary(),
        "design_spectrum": spectrum.description,
        **(info or {}),
    }
    comp = design_compensator(
        fits, names, fs, method="fixed", feedback_gain=options.feedback_gain,
        hf_limit_db=options.policy.hf_limit_db, discretization=options.discretization,
        band=options.band, info=meta,
    )  # fmt: skip
    return Design(comp, choices, spectrum, options)
