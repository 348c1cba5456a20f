"""The adaptive feedforward's design-time part: its pre-filter, start and trust region.

The loop's adaptive compensation (:mod:`rths.rtloop.adaptive`) puts, per actuator, a
second-order polynomial in backward differences after the designed compensator ``C(z)``
(on its output ``v = C x_d``; the two commute, actuator by actuator, but a change of ``θ``
after ``C`` does not meet ``C``'s high-frequency gain):

    ``u_ff = θ₀ v + θ₁ D₁L v + θ₂ D₂L v``,
    ``D₁ = (1 − z⁻¹) fs/ω_r``, ``D₂ = (1 − z⁻¹)² (fs/ω_r)²``,

``L(z)`` a second-order low-pass (its cutoff above the band keeps the differences from
amplifying what lies above it), so the feedforward is ``Θ(z) C(z)`` with
``Θ(z) = θ₀ + L(z) (θ₁ D₁ + θ₂ D₂)``. ``ω_r = 2π f_r`` only scales the coefficients
(dimensionless, of the same order): well below the low-pass and ``fs``,
``Θ(e^{jωT}) ≈ θ₀ − θ₂ (ω/ω_r)² + j θ₁ ω/ω_r`` — ``θ₀`` a gain, ``θ₁`` a phase lead (rad at
``f_r``), ``θ₂`` a curvature of the gain. The designed compensator is ``θ = [1, 0, 0]``
(``Θ = 1``: the fixed loop exactly). This is the adaptive time-series compensator's
structure (Chae, Kazemibidokhti and Ricles 2013: the command as displacement, velocity and
acceleration of the target), applied to the residual of the designed low-pass inverse
compensator rather than to the raw actuator.

With mode bands (:mod:`rths.transfer.mode_bands`) ``Θ`` gains a gain and a phase per
resonance band, ``+ Σ_k (a_k B_k(z) + b_k Q_k(z))``: coefficients per actuator
``[θ₀, θ₁, θ₂, a₁, b₁, …]`` (the functions here take ``bands``, ``(n_bands, 5)``, and a
``theta`` of ``3 + 2 n_bands`` columns; no bands: the three of the polynomial).
:func:`fit_correction` is the estimator's criterion in the frequency domain (what the
loop's estimate converges to on a measured tracking).
"""

from __future__ import annotations

import itertools

import numpy as np
import scipy.optimize
import scipy.signal

from rths.models.lti import StateSpace
from rths.transfer.mode_bands import band_response, band_state_space_blocks

__all__ = [
    "DESIGN_COEFFICIENTS",
    "correction_basis",
    "design_coefficients",
    "fit_correction",
    "prefilter_lowpass",
    "prefilter_response",
    "prefilter_state_space",
    "prefilter_tf",
    "trust_region",
    "trust_region_corners",
]

#: θ of the designed compensator (no correction)
DESIGN_COEFFICIENTS = np.array([1.0, 0.0, 0.0])


def design_coefficients(n_bands: int = 0) -> np.ndarray:
    """The designed compensator's coefficients with ``n_bands`` mode bands:
    ``[1, 0, 0, 0, …]`` (``3 + 2 n_bands``)."""
    out = np.zeros(3 + 2 * int(n_bands))
    out[0] = 1.0
    return out


def _no_bands(bands) -> np.ndarray:
    return np.zeros((0, 5)) if bands is None else np.asarray(bands, dtype=float).reshape(-1, 5)


def prefilter_lowpass(cutoff_hz: float, fs: float) -> np.ndarray:
    """The low-pass ``L(z)``: second-order Butterworth at ``cutoff_hz``, as the loop kernel
    takes it, ``[b0, b1, b2, a1, a2]`` (``a0 = 1``)."""
    if not 0 < cutoff_hz < 0.45 * fs:
        raise ValueError(f"low-pass {cutoff_hz} Hz must lie in (0, 0.45 fs) at fs = {fs} Hz")
    b, a = scipy.signal.butter(2, cutoff_hz, fs=fs)
    return np.array([b[0], b[1], b[2], a[1], a[2]]) / a[0]


def prefilter_tf(theta: np.ndarray, d1: float, lp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``Θ(z)`` of one actuator as ``(num, den)`` in powers of ``z⁻¹`` (equal lengths, 5);
    ``theta`` (3,), ``d1 = fs/ω_r``, ``lp`` from :func:`prefilter_lowpass`."""
    t0, t1, t2 = (float(v) for v in np.ravel(theta))
    d2 = d1 * d1
    b = np.asarray(lp[:3], dtype=float)
    a = np.array([1.0, lp[3], lp[4]])
    diff = np.array([t1 * d1 + t2 * d2, -t1 * d1 - 2.0 * t2 * d2, t2 * d2])
    num = np.convolve(b, diff)
    num[:3] += t0 * a
    den = np.concatenate([a, [0.0, 0.0]])
    return num, den


def prefilter_response(
    theta: np.ndarray,
    d1: float,
    lp: np.ndarray,
    freq: np.ndarray,
    fs: float,
    bands: np.ndarray | None = None,
) -> np.ndarray:
    """``Θ(e^{j2πf/fs})`` at ``freq`` (Hz): shape ``(n_freq, n_act)`` for ``theta``
    ``(n_act, 3 + 2 n_bands)``."""
    th = np.atleast_2d(theta)
    Phi = correction_basis(freq, d1=d1, lp=lp, bands=bands, fs=fs)
    if th.shape[1] != Phi.shape[1]:
        raise ValueError(f"{th.shape[1]} coefficients per actuator for {Phi.shape[1]} terms")
    return Phi @ th.T


def correction_basis(
    freq: np.ndarray, *, d1: float, lp: np.ndarray, fs: float, bands: np.ndarray | None = None
) -> np.ndarray:
    """Each coefficient's term of ``Θ`` at ``freq``, ``(n_freq, 3 + 2 n_bands)`` (``Θ`` is
    linear in its coefficients; column 0 is the constant 1)."""
    z1 = np.exp(-2j * np.pi * np.asarray(freq, dtype=float) / fs)
    cols = []
    for row in np.eye(3):
        num, den = prefilter_tf(row, d1, lp)
        cols.append(np.polyval(num[::-1], z1) / np.polyval(den[::-1], z1))
    Bk, Qk = band_response(_no_bands(bands), np.asarray(freq, dtype=float), fs)
    for k in range(Bk.shape[1]):
        cols += [Bk[:, k], Qk[:, k]]
    return np.column_stack(cols)


def prefilter_state_space(
    theta: np.ndarray, d1: float, lp: np.ndarray, fs: float, bands: np.ndarray | None = None
) -> StateSpace:
    """Block-diagonal discrete realisation of ``Θ(z)`` for ``theta`` (n_act, 3 + 2
    n_bands), m → m: per actuator the polynomial's and each band's terms in parallel."""
    th = np.atleast_2d(theta)
    bd = _no_bands(bands)
    if th.shape[1] != 3 + 2 * bd.shape[0]:
        raise ValueError(f"{th.shape[1]} coefficients per actuator for {bd.shape[0]} bands")
    blocks = []
    for row in th:
        num, den = prefilter_tf(row[:3], d1, lp)
        parts = [scipy.signal.tf2ss(num, den)]  # equal lengths: z⁻¹ powers = z powers
        for k in range(bd.shape[0]):
            terms = zip(row[3 + 2 * k : 5 + 2 * k], band_state_space_blocks(bd[k]), strict=True)
            for gain, (A, B, C, D) in terms:
                if gain != 0.0:
                    parts.append((A, B, gain * C, gain * D))
        blocks.append(parts)
    n = sum(p[0].shape[0] for parts in blocks for p in parts)
    na = len(blocks)
    A = np.zeros((n, n))
    B = np.zeros((n, na))
    C = np.zeros((na, n))
    D = np.zeros((na, na))
    o = 0
    for i, parts in enumerate(blocks):
        for a_, b_, c_, d_ in parts:
            m = a_.shape[0]
            A[o : o + m, o : o + m] = a_
            B[o : o + m, i] = b_[:, 0]
            C[i, o : o + m] = c_[0]
            D[i, i] += d_[0, 0]
            o += m
    return StateSpace(A, B, C, D, 1.0 / fs)


def fit_correction(
    freq: np.ndarray,
    tracking: np.ndarray,
    weight: np.ndarray,
    *,
    d1: float,
    lp: np.ndarray,
    fs: float,
    bands: np.ndarray | None = None,
    ridge: float = 1e-6,
    bounds: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """The coefficients ``(n_act, 3 + 2 n_bands)`` that minimise, per actuator,
    ``Σ_f w_i(f) |Â_i(f) Θ_i(f) − 1|²`` (plus ``ridge`` × the squared move from the design,
    relative to the mean weight): the tracking error's power on measured lines; inside
    ``bounds = (lo, hi)`` (each ``(n_act, n_c)``, a trust region) if given.

    Parameters
    ----------
    freq : (n_freq,) Hz, the lines to fit on (the tracking band)
    tracking : (n_freq, n_act) complex, the measured tracking ``Â`` (x_m / x_d)
    weight : (n_freq, n_act) the criterion's weight per line (e.g. the desired
        displacement's PSD); an actuator of zero weight keeps the design
    d1, lp, fs, bands : the pre-filter's difference scale, low-pass, loop rate and bands
    """
    Phi = correction_basis(freq, d1=d1, lp=lp, bands=bands, fs=fs)
    n_c = Phi.shape[1]
    A = np.asarray(tracking)
    W = np.asarray(weight, dtype=float)
    out = np.tile(design_coefficients((n_c - 3) // 2), (A.shape[1], 1))
    for i in range(A.shape[1]):
        if not W[:, i].any():
            continue
        s = np.sqrt(W[:, i] / W[:, i].mean())
        M = (A[:, i, None] * Phi) * s[:, None]
        r = s * (1.0 - A[:, i])  # Â Θ − 1 = Â Φ δ − (1 − Â), δ the move from the design
        lhs = np.vstack([M.real, M.imag, np.sqrt(ridge * freq.size) * np.eye(n_c)])
        rhs = np.concatenate([r.real, r.imag, np.zeros(n_c)])
        if bounds is None:
            out[i] += np.linalg.lstsq(lhs, rhs, rcond=None)[0]
        else:
            lo, hi = (np.atleast_2d(b)[i] - out[i] for b in bounds)
            out[i] += scipy.optimize.lsq_linear(lhs, rhs, bounds=(lo, hi)).x
    return out


def trust_region(
    theta0: np.ndarray, below: float | np.ndarray, above: float | np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Bounds ``(lo, hi)``, each ``(n_act, n_c)``, of the box ``θ₀ − below ≤ θ ≤ θ₀ + above``
    (widths per coefficient, ``(n_c,)``; ``above`` defaults to ``below``: a symmetric box)."""
    th = np.atleast_2d(np.asarray(theta0, dtype=float))
    n_c = th.shape[1]
    lo_w = np.broadcast_to(np.asarray(below, dtype=float), (n_c,)).reshape(1, n_c)
    hi_w = lo_w if above is None else np.broadcast_to(
        np.asarray(above, dtype=float), (n_c,)).reshape(1, n_c)  # fmt: skip
    for w in (lo_w, hi_w):
        if np.any(w <= 0) or not np.all(np.isfinite(w)):
            raise ValueError(f"trust region widths must be positive, got {w.ravel()}")
    return th - lo_w, th + hi_w


def trust_region_corners(lo: np.ndarray, hi: np.ndarray) -> list[np.ndarray]:
    """The corners the gate judges, each ``(n_act, n_c)`` (the same corner for every
    actuator, each at its own row's bounds ``lo[i]``/``hi[i]``: the loop's worst case for a
    table whose actuators drift together).

    Three coefficients: the box's 8 corners. With ``n`` mode bands not the ``2^(3+2n)``
    of the box but a finite set of its worst cases: the polynomial's 8 corners with the
    bands at the design, and each of them with every band at the same one of its four
    (gain, phase) corners (``8 × 5``; the bands' lag adds to the polynomial's, the
    destabilising direction), and each band alone at its four corners (``4 n``) — ``40 +
    4 n`` corners.
    """
    lo = np.atleast_2d(lo)
    hi = np.atleast_2d(hi)
    n_c = lo.shape[1]
    n_b = (n_c - 3) // 2
    design = np.zeros_like(lo)  # the bands' design: no correction
    design[:, 0] = 1.0
    pairs = list(itertools.product((0, 1), repeat=2))
    out = []
    for pick in itertools.product((0, 1), repeat=3):
        poly = np.where(np.array(pick, bool)[None, :], hi[:, :3], lo[:, :3])
        if n_b == 0:
            out.append(poly)
            continue
        for band_pick in [None, *pairs]:
            c = design.copy()
            c[:, :3] = poly
            if band_pick is not None:
                for k in range(n_b):
                    cols = slice(3 + 2 * k, 5 + 2 * k)
                    c[:, cols] = np.where(np.array(band_pick, bool)[None, :], hi[:, cols],
                                          lo[:, cols])  # fmt: skip
            out.append(c)
    for k in range(n_b):
        cols = slice(3 + 2 * k, 5 + 2 * k)
        for band_pick in pairs:
            c = design.copy()
            c[:, cols] = np.where(np.array(band_pick, bool)[None, :], hi[:, cols], lo[:, cols])
            out.append(c)
    return out
