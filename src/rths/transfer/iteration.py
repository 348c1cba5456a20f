"""Fitting actuator models for compensation, recovering them from compensated tests, and the
drive spectra of hybrid system identification.

Fits (:func:`fit_plant`)
------------------------
``method="inverse"`` (default): the source's Appendix B form. With the low-pass ``L`` the
compensator will use fixed in advance (``n`` real poles at ``f_c``), the model
``A_fit = 1/Q(s)`` (constant numerator, order ``n``) is fitted so that ``C = A_fit⁻¹ L = L Q``
inverts the measured ``A`` *including* ``L``'s own dynamics ("the curve fits include the known
dynamics of L"): ``Q`` minimises ``Σ w |A L Q − 1|²`` over the band — linear least squares on
a frequency-scaled basis, i.e. the fit is made where it matters, in the inverse (tracking)
domain, and the measured delay (I/O sample, hold, valve lags) is absorbed by the rational
fit rather than modelled as ``e^{−sτ}``. ``A_fit`` therefore approximates ``A·L`` in the band.
``method="rational"``: :func:`rths.signals.fitting.fit_transfer_function` of ``A`` itself
(constant numerator, ``order`` poles, no delay unless ``fit_delay``), coherence-weighted.

Recovering the plant (:func:`plant_from_tracking`)
--------------------------------------------------
A test with ``u = C x_d + K (x_d − x_m)`` measures ``Â = x_m / x_d``; from
``Â = A (C + K) / (1 + A K)`` the plant is ``A = Â / (C + K − Â K)`` (divide the compensator
out, App. B), which is refitted and the compensator *replaced*. :func:`cascade` is the
alternative the source tried first: a second compensator designed on ``Â`` in series with
the first (their gains at high frequency multiply).

Hybrid identification drive (:func:`hybrid_drive_psd`)
------------------------------------------------------
TPHS predicts the interface motion of the actual test, ``x = N (I + P N)⁻¹ P_i u`` per unit
stage displacement (pose of the interface reference: the sensors' centroid). The platen
origin sits ``h = fixture.interface_height`` below it, so the platen pose is ``Γ x`` with
translation ``t − θ × (0, 0, h)``, and the actuator length changes are ``J Γ x``
(:func:`rths.transfer.kinematics.linear_map`). With one exciter the motion is coherent, so
each actuator's auto spectrum is ``|J Γ x|² G_uu`` (exact, not a sum of pose auto spectra).
:func:`predicted_test_motion` is that motion itself as a record: a stage drive like the
test's through ``J Γ x`` (FFT filtering), all actuators moving together in the test's own
proportions and phases. Driving the table with it reproduces the tracking the coupled loop
will see, actuator interaction under the test's motion pattern included; with independent
drives of the same auto spectra the table measured about 1° less phase lead at the 1.6 Hz
mode of the notional 6-DOF test than in the loop.

Fit weights that follow the test (:func:`spectrum_fit_weights`)
----------------------------------------------------------------
A band-uniform least-squares fit spends its accuracy where the frequency grid is dense, i.e.
at the top of the band, while the RTHS result is most sensitive to the tracking at the
coupled modes, where the test moves the table most: a phase error of 1° at a mode with
0.7 % damping changes its peak by several dB. The weight of a fit point is therefore the
share of the predicted drive spectrum (above) in its frequency bin, averaged over the bin
because the modes are narrower than the identification's resolution, plus a uniform floor
so the rest of the band is not left free.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rths.errors import DataError, FitError, StabilityError
from rths.models.lti import TransferFunction
from rths.transfer.compensation import Compensator, low_pass

__all__ = [
    "PlantFit",
    "cascade",
    "fit_plant",
    "hybrid_drive_psd",
    "plant_from_tracking",
    "pose_shift",
    "predicted_test_motion",
    "spectrum_fit_weights",
]


@dataclass(frozen=True, eq=False)
class PlantFit:
    """A fitted actuator model and how well it serves the compensator.

    Attributes
    ----------
    model : TransferFunction
        Continuous ``A_fit(s)``.
    method : str
        ``"inverse"`` or ``"rational"``.
    band : (lo, hi) Hz
    cutoff_hz : float or None
        The low-pass the inverse fit included.
    inverse_error : float
        ``sqrt(Σ w |A L/A_fit − 1|² / Σ w)`` over the band (``L = 1`` for the rational fit):
        the predicted tracking error of the compensator built from this fit.
    """

    model: TransferFunction
    method: str
    band: tuple[float, float]
    cutoff_hz: float | None
    inverse_error: float


def _prepare(freq, H, weight, band):
    f = np.asarray(freq, float)
    h = np.asarray(H, complex)
    if f.ndim != 1 or h.shape != f.shape:
        raise DataError(f"FRF has shape {h.shape} for {f.size} frequencies")
    if not np.all(np.isfinite(h)):
        raise FitError("measured FRF has non-finite values", hint="check the identification")
    w = np.ones(f.size) if weight is None else np.asarray(weight, float)
    if w.shape != f.shape or not np.all(np.isfinite(w)) or np.any(w < 0):
        raise DataError("weights must be finite, non-negative and match the frequencies")
    sel = (f >= band[0]) & (f <= band[1]) & (f > 0) & (w > 0)
    return f[sel], h[sel], w[sel]


def fit_plant(
    freq,
    H,
    weight=None,
    *,
    order: int = 4,
    band: tuple[float, float] = (0.2, 25.0),
    cutoff_hz: float | None = 60.0,
    method: str = "inverse",
    name: str = "plant",
) -> PlantFit:
    """Fit an actuator model for :func:`rths.transfer.compensation.design_compensator`.

    Parameters
    ----------
    freq, H : (n_freq,)
        Measured FRF (command → displacement, m/m), Hz.
    weight : (n_freq,), optional
        Per-frequency weights, normally the coherence.
    order : int
        Denominator order (numerator constant).
    band : (lo, hi)
        Fitting band (Hz).
    cutoff_hz : float
        The fixed low-pass the compensator will use (inverse fit only).
    method : {"inverse", "rational"}

    Raises
    ------
    FitError
        Too few weighted points, non-finite data, or a fit that is not stable.
    """
    f, h, w = _prepare(freq, H, weight, band)
    if f.size < order + 2:
        raise FitError(
            f"{f.size} weighted frequency points in {band} Hz for an order-{order} model",
            where=name,
            hint="widen the band or raise the coherence of the identification",
        )
    s = 2j * np.pi * f
    if method == "inverse":
        if cutoff_hz is None or not cutoff_hz > 0:
            raise FitError("the inverse fit needs the low-pass cutoff", where=name)
        L = low_pass(np.full(order, -2 * np.pi * cutoff_hz)).frequency_response(f)
        w0 = 2 * np.pi * f.max()
        V = (s[:, None] / w0) ** np.arange(order + 1)[None, :]
        sw = np.sqrt(w)
        M = sw[:, None] * (h * L)[:, None] * V
        Mr = np.vstack([M.real, M.imag])
        br = np.concatenate([sw, np.zeros_like(sw)])
        q, *_ = np.linalg.lstsq(Mr, br, rcond=None)
        Q = (q / w0 ** np.arange(order + 1))[::-1]
        if not np.all(np.isfinite(Q)) or Q[0] == 0:
            raise FitError("the inverse fit is degenerate", where=name)
        model = TransferFunction([1.0 / Q[0]], Q / Q[0])
        pred = h * L * np.polyval(Q, s)
    elif method == "rational":
        from rths.signals.fitting import fit_transfer_function

        fit = fit_transfer_function(f, h, 0, order, w)
        model = fit.model
        pred = h / model.frequency_response(f)
        cutoff_hz = None
    else:
        raise FitError(f"unknown fit method {method!r}; use 'inverse' or 'rational'", where=name)
    p = model.poles()
    if not np.all(np.isfinite(p)) or (p.size and np.max(p.real) >= 0):
        i = int(np.nanargmax(p.real))
        raise FitError(
            f"fitted model is unstable: pole at {p[i].real:.4g}{p[i].imag:+.4g}j rad/s",
            where=name,
            hint="lower the order or change the band",
        )
    err = float(np.sqrt(np.sum(w * np.abs(pred - 1) ** 2) / np.sum(w)))
    return PlantFit(model, method, (float(band[0]), float(band[1])), cutoff_hz, err)


def plant_from_tracking(A_hat, C, K) -> np.ndarray:
    """Plant ``A = Â / (C + K − Â K)`` from a compensated test (module notes).

    ``A_hat`` and ``C`` are ``(n_freq,)`` or ``(n_freq, n_act)`` diagonals; ``K`` a scalar,
    ``(n_act,)``, or a frequency response of the same shape as ``A_hat`` (e.g. ``K e^{−iωT}``
    when the feedback acts on the previous sample).
    """
    A_hat = np.asarray(A_hat, complex)
    C = np.asarray(C, complex)
    K = np.asarray(K)
    den = C + K - A_hat * K
    if np.any(np.abs(den) == 0):
        raise DataError("C + K − Â K vanishes: the compensator cannot be divided out")
    return A_hat / den


def cascade(first: Compensator, second: Compensator) -> Compensator:
    """Series compensator ``C₂ C₁`` (same actuators and rate; ``K`` and plants of ``first``)."""
    if first.names != second.names or first.fs != second.fs:
        raise DataError("cascaded compensators must have the same actuators and rate")
    ff = tuple(b * a for a, b in zip(first.feedforward, second.feedforward, strict=True))
    hf = {}
    f = np.linspace(0.0, first.fs / 2, 4097)
    for n, c in zip(first.names, ff, strict=True):
        hf[n] = float(20 * np.log10(np.max(np.abs(c.frequency_response(f)))))
    info = {**first.info, "method": "cascade", "hf_gain_db": hf, "stages": 2}
    return Compensator(first.names, first.fs, ff, first.feedback_gain, first.plants, info)


def pose_shift(height: float) -> np.ndarray:
    """Γ (6×6): platen-origin pose from the pose of a point ``height`` above it (m)."""
    from rths.models.substructures import pose_shift as shift

    return shift(np.zeros(3), np.array([0.0, 0.0, float(height)]))


def hybrid_drive_psd(
    system,
    geometry,
    interface_height: float,
    freq: np.ndarray,
    coupling: str | Sequence[str] | None = None,
) -> np.ndarray:
    """Predicted actuator-length auto spectra of the actual test, ``(n_freq, n_act)`` m²/Hz.

    Parameters
    ----------
    system : NotionalSystem
    geometry : TableGeometry
        The table the test runs on (its driven DOFs select the interface pose components).
    interface_height : float
        Interface reference above the platen origin (m), ``fixture.interface_height``.
    freq : (n_freq,) Hz
    coupling : optional
        Interface coordinates for TPHS; default the geometry's driven DOFs.
    """
    from rths.analysis.planning import blwn_psd

    freq = np.asarray(freq, float)
    dl = _actuator_motion_per_stage(system, geometry, interface_height, freq, coupling)
    ex = system.exciter
    guu = blwn_psd(freq, ex.rms, ex.cutoff_hz, ex.order)
    out = np.abs(dl) ** 2 * guu[:, None]
    if not np.all(np.isfinite(out)):
        raise StabilityError("TPHS prediction is not finite (the coupled loop is singular)")
    return out


def _actuator_motion_per_stage(system, geometry, interface_height, freq, coupling=None):
    """``J Γ x`` (n_freq, n_act): TPHS actuator-length motion per unit stage displacement."""
    from rths.analysis.substructuring import tphs
    from rths.models.structural import POSE_NAMES
    from rths.models.substructures import substructure_frfs
    from rths.transfer.kinematics import linear_map

    dofs = list(geometry.dofs)
    coords = [POSE_NAMES[d] for d in dofs] if coupling is None else coupling
    fr = substructure_frfs(system, freq, coords)
    x = tphs(fr.P, fr.N, fr.Pi).displacement[:, :, 0]  # (nf, r) per unit stage displacement
    S = np.zeros((6, len(fr.interface)))
    for j, name in enumerate(fr.interface):
        S[POSE_NAMES.index(name), j] = 1.0
    J = linear_map(geometry) @ pose_shift(interface_height) @ S  # (n_act, r)
    dl = x @ J.T
    if not np.all(np.isfinite(dl)):
        raise StabilityError("TPHS prediction is not finite (the coupled loop is singular)")
    return dl


def predicted_test_motion(
    system,
    geometry,
    interface_height: float,
    n_samples: int,
    fs: float,
    rng: np.random.Generator,
    f_max: float = 60.0,
) -> tuple[np.ndarray, np.ndarray]:
    """The actuator motion TPHS predicts for one random record of the test (module notes).

    Parameters
    ----------
    system, geometry, interface_height
        As :func:`hybrid_drive_psd`.
    n_samples : int
    fs : float
        Sample rate (Hz).
    rng : numpy.random.Generator
        Source of the stage drive (band-limited white noise of the system's exciter).
    f_max : float
        The prediction is evaluated up to here (Hz) and zero above.

    Returns
    -------
    stage : (n_samples,) m
        The stage displacement the motion belongs to.
    motion : (n_samples, n_act) m
        Actuator-length changes (circular FFT filtering of ``stage``).
    """
    from rths.signals.excitation import band_limited_noise

    n = int(n_samples)
    if n < 16:
        raise DataError(f"a test motion needs at least 16 samples, got {n}")
    ex = system.exciter
    stage = band_limited_noise(n, fs, ex.cutoff_hz, ex.rms, rng, 1, ex.order)[:, 0]
    fr = np.fft.rfftfreq(n, 1.0 / fs)
    keep = (fr > 0) & (fr <= f_max)
    dl = _actuator_motion_per_stage(system, geometry, interface_height, fr[keep])
    spec = np.zeros((fr.size, dl.shape[1]), complex)
    spec[keep] = np.fft.rfft(stage)[keep, None] * dl
    return stage, np.fft.irfft(spec, n, axis=0)


def spectrum_fit_weights(
    system,
    geometry,
    interface_height: float,
    freq: np.ndarray,
    band: tuple[float, float],
    floor: float = 0.05,
    points_per_bin: int = 32,
) -> np.ndarray:
    """Per-actuator fit weights that follow the test's predicted spectrum (module notes).

    Parameters
    ----------
    system, geometry, interface_height
        As :func:`hybrid_drive_psd`.
    freq : (n_freq,) Hz
        The identification's uniform frequency grid (bin centres).
    band : (lo, hi) Hz
        Fitting band; weights are zero outside it.
    floor : float
        Share of the weight spread uniformly over the band, ``0 ≤ floor ≤ 1``.
    points_per_bin : int
        Sub-grid used to average the predicted spectrum over each bin.

    Returns
    -------
    (n_freq, n_act) array
        Non-negative; in the band each column sums to one: ``(1 − floor) p/Σp + floor/n``
        with ``p`` the bin-averaged predicted PSD and ``n`` the number of bins in the band.
    """
    freq = np.asarray(freq, float)
    if freq.ndim != 1 or freq.size < 2:
        raise DataError("spectrum_fit_weights needs a frequency grid of at least two lines")
    if not 0.0 <= floor <= 1.0:
        raise DataError(f"floor must be within [0, 1], got {floor}")
    df = float(freq[1] - freq[0])
    sel = (freq >= band[0]) & (freq <= band[1]) & (freq > 0)
    if not sel.any():
        raise DataError(f"no frequency lines in the fitting band {band} Hz")
    m = int(points_per_bin)
    offsets = (np.arange(m) + 0.5) / m - 0.5
    sub = np.maximum(freq[sel][:, None] + df * offsets[None, :], 1e-6 * df)
    psd = hybrid_drive_psd(system, geometry, interface_height, sub.ravel())
    p = psd.reshape(sub.shape[0], m, -1).mean(axis=1)  # (n_band, n_act)
    total = p.sum(axis=0)
    share = np.where(total > 0, p / np.where(total > 0, total, 1.0), 1.0 / p.shape[0])
    w = np.zeros((freq.size, p.shape[1]))
    w[sel] = (1.0 - floor) * share + floor / p.shape[0]
    return w
