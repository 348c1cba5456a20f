"""Rational transfer-function fitting to measured FRFs (the role of MATLAB's ``invfreqs``).

Method
------
:func:`fit_transfer_function` fits ``H(s) ≈ B(s)/A(s) · e^{−sτ}`` with real coefficients,
``deg B = num_order``, ``deg A = den_order``, minimising the weighted complex error
``Σ_k w_k |Ĥ(jω_k) − H_k|²`` (``w`` e.g. the coherence):

1. *Frequency scaling*: ``s`` is divided by ``ω0 = 2π·max(f)`` over the weighted points.
2. *Orthogonal bases*: ``B`` and ``A`` are represented in polynomial bases orthonormal on
   the weighted data points (Vandermonde-with-Arnoldi on the conjugate-symmetric point
   set, so the basis polynomials have real coefficients). The least-squares problems stay
   well conditioned over several decades of frequency, where monomial (Vandermonde)
   columns are numerically dependent.
3. *Levy start and Sanathanan–Koerner iterations*: the linearised error
   ``w_k |B(s_k) − H_k A(s_k)|² / |A_prev(s_k)|²`` is minimised repeatedly (``A_prev = 1``
   is Levy's equation-error fit) until the weights stop changing.
4. *Stability*: poles are the eigenvalues of a pencil built from the Arnoldi recurrence;
   any pole in the closed right half-plane is reflected to the left, and the numerator is
   re-solved for the final poles (linear least squares, the exact optimum for fixed poles).
5. *Output-error refinement* (optional, default on): the true weighted error is minimised
   by :func:`scipy.optimize.least_squares` over the denominator, parametrised as real
   quadratic factors ``s² + e^{θ1} s + e^{θ2}`` (and one linear factor ``s + e^{θ}`` for
   an odd order) — stable by construction — with the numerator eliminated by linear
   least squares (variable projection), and the delay as a bounded parameter if fitted.
   The refinement is kept only when it lowers the error.

A known pure delay can be held fixed (``fixed_delay=τ``) or fitted (``fit_delay=True``, a
grid search over ``[0, max_delay]`` followed by the refinement); with both, the fitted delay
is the part on top of the fixed one. A fixed delay is applied to the data
(``H·e^{+jωτ}`` is fitted), so it costs nothing and cannot trade off against the poles.

The hold of a sampled loop
--------------------------
An FRF measured from a digital command (held by the DAC for one sample) to a sampled
response is that of the zero-order-hold equivalent, ``≈ H(jω)·e^{−jωT/2}·sinc(ωT/2)``
(``T = 1/fs``): the hold delays by half a sample. A continuous rational fit without that
delay absorbs the phase lag into the poles (several per cent on a servo-hydraulic
actuator at 1024 Hz, most on the fast real pole); ``fixed_delay=hold_delay(fs)`` fits
``H(jω)`` itself. Use it where the FRF's input is the loop's own command; an FRF between
two sampled measurements has no hold in it.

Orders
------
Numerator and denominator degrees are at most ``MAX_ORDER`` (beyond it the refinement runs
for minutes and a continuous model of a measured FRF fits noise with poles far outside the
band). :func:`check_fit_size` is the stricter rule for user-chosen orders: at least
``POINTS_PER_PARAMETER`` weighted frequency points per fitted parameter.

:func:`fit_actuator` fits the constrained form ``a/(s+a) · ωn²/(s² + 2ζωn s + ωn²)``
(optionally ``· e^{−sτ}``) used for servo-hydraulic actuators.

Frequencies are in Hz, poles in rad/s, ``s = 2πjf``; FRFs are ``(n_freq,)`` complex.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.optimize

from rths.errors import DataError, FitError
from rths.models.lti import Port, TransferFunction
from rths.progress import ProgressCallback, counted, step

__all__ = [
    "MAX_ORDER",
    "POINTS_PER_PARAMETER",
    "ActuatorFit",
    "BandError",
    "RationalFit",
    "band_errors",
    "check_fit_size",
    "fit_actuator",
    "fit_transfer_function",
    "hold_delay",
]

MAX_ORDER = 24  #: largest numerator or denominator degree fitted
POINTS_PER_PARAMETER = 4  #: weighted frequency points :func:`check_fit_size` asks per parameter


@dataclass(frozen=True)
class BandError:
    """Fit error in one frequency band, over the points with non-zero weight.

    Attributes
    ----------
    lo, hi : float
        Band edges, Hz.
    n_points : int
        Weighted points in the band.
    max_mag_db, rms_mag_db : float
        Largest and RMS ``|20 log10(|Ĥ|/|H|)|``, dB.
    max_phase_deg, rms_phase_deg : float
        Largest and RMS ``|∠(Ĥ/H)|``, degrees.
    """

    lo: float
    hi: float
    n_points: int
    max_mag_db: float
    rms_mag_db: float
    max_phase_deg: float
    rms_phase_deg: float


@dataclass(frozen=True, eq=False)
class RationalFit:
    """Result of :func:`fit_transfer_function`.

    Attributes
    ----------
    model : TransferFunction
        The fitted ``B(s)/A(s)·e^{−s·delay}`` (continuous, real coefficients, stable).
    num, den : ndarray
        Coefficients, highest power first, ``den`` monic.
    poles, zeros : ndarray
        Complex, rad/s.
    delay : float
        Pure delay of the model, s: the fixed delay plus any fitted one (0 without).
    weighted_error : float
        ``sqrt(Σ w|Ĥ − H|² / Σ w|H|²)`` over the data.
    band_errors : tuple of BandError
        Magnitude (dB) and phase (deg) errors per band.
    iterations : int
        Sanathanan–Koerner iterations performed.
    converged : bool
        Whether the SK weights converged within the iteration limit.
    reflected : int
        Number of unstable poles reflected into the left half-plane.
    refined : bool
        Whether the output-error refinement was applied and kept.
    freq_scale : float
        Characteristic frequency ``ω0`` (rad/s) used for scaling.
    """

    model: TransferFunction
    num: np.ndarray
    den: np.ndarray
    poles: np.ndarray
    zeros: np.ndarray
    delay: float
    weighted_error: float
    band_errors: tuple[BandError, ...]
    iterations: int
    converged: bool
    reflected: int
    refined: bool
    freq_scale: float
    fixed_delay: float = 0.0

    @property
    def fitted_delay(self) -> float:
        """The fitted part of :attr:`delay` (on top of :attr:`fixed_delay`), s."""
        return self.delay - self.fixed_delay

    @property
    def pole_frequencies(self) -> np.ndarray:
        """Natural frequency ``|p|/2π`` of each pole, Hz."""
        return np.abs(self.poles) / (2 * np.pi)

    @property
    def pole_damping(self) -> np.ndarray:
        """Damping ratio ``−Re p/|p|`` of each pole."""
        mag = np.abs(self.poles)
        return np.where(mag > 0, -self.poles.real / np.where(mag > 0, mag, 1.0), 1.0)

    def frequency_response(self, freq) -> np.ndarray:
        """Fitted response at ``freq`` (Hz), delay included."""
        return self.model.frequency_response(freq)


@dataclass(frozen=True, eq=False)
class ActuatorFit:
    """Result of :func:`fit_actuator`: ``a/(s+a) · ωn²/(s² + 2ζωn s + ωn²) · e^{−sτ}``.

    Attributes
    ----------
    a : float
        Real pole (rad/s).
    wn : float
        Natural frequency of the complex pair (rad/s).
    zeta : float
        Damping ratio of the pair.
    delay : float
        Pure delay τ (s): the fixed delay plus any fitted one.
    model : TransferFunction
    weighted_error : float
        As :attr:`RationalFit.weighted_error`.
    band_errors : tuple of BandError
    """

    a: float
    wn: float
    zeta: float
    delay: float
    model: TransferFunction
    weighted_error: float
    band_errors: tuple[BandError, ...]

    @property
    def a_hz(self) -> float:
        return self.a / (2 * np.pi)

    @property
    def fn_hz(self) -> float:
        return self.wn / (2 * np.pi)


# -- validation ----------------------------------------------------------------------------
def _prepare(freq, H, weight, band):
    f = np.asarray(freq, dtype=float)
    if f.ndim != 1 or f.size == 0:
        raise DataError(f"frequencies must be a non-empty 1-D array, got shape {f.shape}")
    if not np.all(np.isfinite(f)):
        raise DataError("frequency vector has non-finite values", where="freq")
    if np.any(f < 0):
        raise DataError("frequencies must be non-negative (one-sided FRF)", where="freq")
    h = np.asarray(H)
    if h.shape != f.shape:
        raise DataError(f"FRF has shape {h.shape} but there are {f.size} frequencies")
    h = h.astype(complex)
    bad = ~np.isfinite(h)
    if np.any(bad):
        k = int(np.flatnonzero(bad)[0])
        raise DataError(
            f"FRF has {int(bad.sum())} non-finite value(s) (first at {f[k]:g} Hz)",
            where="H",
            hint="drop those frequencies or give them zero weight after replacing them",
        )
    if weight is None:
        w = np.ones(f.size)
    else:
        w = np.asarray(weight, dtype=float)
        if w.shape != f.shape:
            raise DataError(f"weights have shape {w.shape}, expected {f.shape}", where="weight")
        if not np.all(np.isfinite(w)) or np.any(w < 0):
            raise DataError("weights must be finite and non-negative", where="weight")
        w = w.copy()
    if band is not None:
        lo, hi = float(band[0]), float(band[1])
        if not lo < hi:
            raise DataError(f"band must be (lo, hi) with lo < hi, got {band}")
        w[(f < lo) | (f > hi)] = 0.0
    return f, h, w


def _count_equations(f: np.ndarray, w: np.ndarray) -> int:
    fu = np.unique(f[w > 0])
    return int(2 * np.sum(fu > 0) + np.sum(fu == 0))


def _check_orders(num_order, den_order, *, cap: bool = True) -> tuple[int, int]:
    try:
        nb, na = int(num_order), int(den_order)
    except (TypeError, ValueError):
        raise FitError(f"orders must be integers, got {num_order!r}, {den_order!r}") from None
    if nb != num_order or na != den_order or nb < 0 or na < 0:
        raise FitError(
            f"orders must be non-negative integers, got num_order={num_order}, "
            f"den_order={den_order}"
        )
    if cap and max(nb, na) > MAX_ORDER:
        raise FitError(
            f"order {max(nb, na)} is above the largest order fitted ({MAX_ORDER})",
            hint="a measured FRF rarely supports more than a few poles per mode in the band; "
            "fit a narrower band with a lower order",
        )
    return nb, na


def hold_delay(fs: float) -> float:
    """Delay of a zero-order hold at sample rate ``fs``: half a sample, ``1/(2 fs)`` s.

    Raises
    ------
    DataError
        ``fs`` not positive and finite.
    """
    fs = float(fs)
    if not (np.isfinite(fs) and fs > 0):
        raise DataError(f"sample rate must be positive and finite, got {fs}")
    return 0.5 / fs


def _fixed(fixed_delay, delay) -> float:
    if fixed_delay is not None and delay is not None:
        raise FitError("give fixed_delay or its older name delay, not both")
    tau = fixed_delay if fixed_delay is not None else delay
    if tau is None:
        return 0.0
    try:
        tau = float(tau)
    except (TypeError, ValueError):
        raise DataError(f"fixed delay must be a number of seconds, got {tau!r}") from None
    if not (np.isfinite(tau) and tau >= 0):
        raise DataError(f"fixed delay must be finite and non-negative, got {tau}")
    return tau


def check_fit_size(
    freq,
    weight=None,
    *,
    num_order: int,
    den_order: int,
    band: tuple[float, float] | None = None,
    fit_delay: bool = False,
    points_per_parameter: float = POINTS_PER_PARAMETER,
) -> int:
    """Refuse orders the data cannot support: fewer than ``points_per_parameter`` weighted
    frequency points per fitted parameter (``num_order + den_order + 1``, plus a fitted
    delay). Returns the number of weighted points.

    Raises
    ------
    FitError
        With the largest orders the data supports in the message.
    """
    nb, na = _check_orders(num_order, den_order, cap=False)
    f, _, w = _prepare(freq, np.zeros(np.shape(freq), complex), weight, band)
    n = int(np.unique(f[w > 0]).size)
    n_par = nb + na + 1 + (1 if fit_delay else 0)
    if n < points_per_parameter * n_par:
        most = min(int(n // points_per_parameter) - 1 - nb - (1 if fit_delay else 0), MAX_ORDER)
        advice = (
            f"at most den_order={most} with num_order={nb}"
            if most >= 0
            else "widen the band or use lower orders"
        )
        raise FitError(
            f"{n} weighted frequency points cannot support {n_par} parameters "
            f"(num_order={nb}, den_order={na}{', delay' if fit_delay else ''}; "
            f"{points_per_parameter:g} points per parameter needed)",
            hint=advice,
        )
    _check_orders(nb, na)
    return n


# -- orthogonal polynomial bases -------------------------------------------------------------
def _rdot(d: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Real weighted inner products ``Σ d Re(conj(a) b)`` (columns of a with vector b)."""
    return np.real(np.conj(a).T @ (d * b))


def _arnoldi(z: np.ndarray, d: np.ndarray, n: int):
    """Basis ``q_0..q_n`` of real-coefficient polynomials orthonormal on points ``z``.

    Orthonormal under ``<p, q> = Σ d_k Re(conj p(z_k) q(z_k))`` (the inner product on the
    conjugate-symmetric set ``z ∪ conj z``). Returns ``(Q, Hh, q0)``: values ``Q`` of shape
    ``(m, n+1)``, the real Hessenberg recurrence ``z q_j = Σ_i Hh[i, j] q_i``, and the
    constant ``q_0``.
    """
    m = z.size
    Q = np.empty((m, n + 1), dtype=complex)
    Hh = np.zeros((n + 1, n))
    q0 = 1.0 / np.sqrt(np.sum(d))
    Q[:, 0] = q0
    for j in range(n):
        v = z * Q[:, j]
        for _ in range(2):  # classical Gram-Schmidt, twice
            c = _rdot(d, Q[:, : j + 1], v)
            Hh[: j + 1, j] += c
            v = v - Q[:, : j + 1] @ c
        h = np.sqrt(np.sum(d * np.abs(v) ** 2))
        if not h > 1e-13 * max(1.0, np.abs(Hh[: j + 1, j]).max(initial=0.0)):
            raise FitError(
                f"the weighted data cannot support a polynomial of degree {j + 1}",
                hint="use lower orders or more frequency points with non-zero weight",
            )
        Hh[j + 1, j] = h
        Q[:, j + 1] = v / h
    return Q, Hh, q0


def _basis_roots(Hh: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Finite roots of ``Σ c_j q_j(z)`` from the Arnoldi recurrence (pencil eigenvalues)."""
    n = c.size - 1
    if n == 0:
        return np.zeros(0, dtype=complex)
    Aop = Hh[:n, :n].copy()
    Aop[:, n - 1] = c[n] * Hh[:n, n - 1] - Hh[n, n - 1] * c[:n]
    Bop = np.eye(n)
    Bop[n - 1, n - 1] = c[n]
    with np.errstate(all="ignore"):
        ev = scipy.linalg.eigvals(Aop.T, Bop.T)
    ev = ev[np.isfinite(ev)]
    return _conjugate_pairs(ev)


def _conjugate_pairs(r: np.ndarray) -> np.ndarray:
    """Make a root set exactly conjugate-symmetric (real roots real), sorted by |r|."""
    r = np.asarray(r, dtype=complex)
    tol = 1e-10 * max(1.0, np.abs(r).max(initial=0.0))
    real = r[np.abs(r.imag) <= tol].real
    upper = r[r.imag > tol]
    out = np.concatenate([real.astype(complex), upper, np.conj(upper)])
    return out[np.argsort(np.abs(out) + 1e-9 * out.imag)]


def _stack(v: np.ndarray) -> np.ndarray:
    return np.concatenate([v.real, v.imag], axis=0)


# -- core steps ------------------------------------------------------------------------------
def _numerator_for_poles(z, h, w, poles, nb, D):
    """Optimal numerator for fixed poles: returns (zeros, gain, model values, cost)."""
    a = np.prod(z[:, None] - poles[None, :], axis=1) if poles.size else np.ones_like(z)
    abs_a = np.abs(a)
    if np.any(abs_a == 0):
        abs_a = np.maximum(abs_a, np.finfo(float).tiny)
    d = w / abs_a**2
    target = np.sqrt(w) * h * np.conj(D) * a / abs_a
    Q, Hh, _ = _arnoldi(z, d, nb)
    U = _stack(np.sqrt(d)[:, None] * Q)
    c = U.T @ _stack(target)
    zeros = _basis_roots(Hh, c)
    # real gain for the product form (exact LS optimum given zeros and poles)
    R = np.prod(z[:, None] - zeros[None, :], axis=1) * D / a
    num = np.sum(w * np.real(np.conj(R) * h))
    den = np.sum(w * np.abs(R) ** 2)
    k = num / den if den > 0 else 0.0
    model = k * R
    cost = float(np.sum(w * np.abs(model - h) ** 2))
    return zeros, float(k), model, cost


def _sk(z, h, w, nb, na, max_iter, tol):
    """Levy start + Sanathanan–Koerner iterations. Returns (poles, iterations, converged)."""
    a_abs = np.ones(z.size)
    poles = np.zeros(0, dtype=complex)
    converged = False
    it = 0
    habs = np.abs(h)
    for it in range(1, max_iter + 1):
        dB = w / a_abs**2
        dA = w * habs**2 / a_abs**2
        if na > 0 and not np.any(dA > 0):
            raise FitError("the FRF is zero at every weighted frequency; nothing to fit")
        QB, _, _ = _arnoldi(z, dB, nb)
        UB = _stack(np.sqrt(dB)[:, None] * QB)
        if na == 0:
            return poles, it, True
        QA, HA, _ = _arnoldi(z, dA, na)
        UA = _stack((np.sqrt(w) / a_abs * h)[:, None] * QA)
        R = UA - UB @ (UB.T @ UA)
        _, _, Vt = np.linalg.svd(R, full_matrices=False)
        cA = Vt[-1]
        a_new = QA @ cA
        poles = _basis_roots(HA, cA)
        new_abs = np.abs(a_new)
        if not np.all(new_abs > 0):
            new_abs = np.maximum(new_abs, np.finfo(float).tiny)
        change = np.linalg.norm(new_abs / np.linalg.norm(new_abs) - a_abs / np.linalg.norm(a_abs))
        a_abs = new_abs / np.linalg.norm(new_abs) * np.sqrt(new_abs.size)
        if change < tol:
            converged = True
            break
    return poles, it, converged


_MIN_DAMPING = 1e-6  # smallest damping ratio −Re p/|p| a returned pole may have


def _stabilise(poles: np.ndarray, margin: float = _MIN_DAMPING) -> tuple[np.ndarray, int]:
    """Reflect right-half-plane poles; push (near-)marginal ones to damping ``margin``.

    Returns the poles and the number that were unstable (``Re p >= 0``).
    """
    p = poles.copy()
    n_unstable = int(np.sum(p.real >= 0))
    floor = margin * np.maximum(np.abs(p), 1e-6)
    low = p.real > -floor
    if np.any(low):
        p[low] = -np.maximum(np.abs(p[low].real), floor[low]) + 1j * p[low].imag
    return _conjugate_pairs(p), n_unstable


def _factors_from_poles(p: np.ndarray):
    """Real factorisation: list of quadratic (b, c) and an optional linear e (all > 0)."""
    tol = 1e-10 * max(1.0, np.abs(p).max(initial=0.0))
    upper = p[p.imag > tol]
    real = np.sort(p[np.abs(p.imag) <= tol].real)
    quads = [(-2 * q.real, abs(q) ** 2) for q in upper]
    for i in range(0, real.size - 1, 2):
        quads.append((-(real[i] + real[i + 1]), real[i] * real[i + 1]))
    lin = -real[-1] if real.size % 2 else None
    return quads, lin


def _poles_from_theta(theta: np.ndarray, n_quad: int, has_lin: bool) -> np.ndarray:
    roots = []
    for i in range(n_quad):
        b, c = np.exp(theta[2 * i]), np.exp(theta[2 * i + 1])
        disc = b * b - 4 * c
        if disc >= 0:
            sq = np.sqrt(disc)
            # numerically stable real roots
            r1 = -(b + sq) / 2
            roots += [r1, c / r1]
        else:
            sq = np.sqrt(-disc)
            roots += [complex(-b / 2, sq / 2), complex(-b / 2, -sq / 2)]
    if has_lin:
        roots.append(-np.exp(theta[2 * n_quad]))
    return np.asarray(roots, dtype=complex)


_LOG_BOUND = 60.0


def _refine(z, h, w, nb, poles, tau_scaled, fit_delay, tau_max_scaled, wsc):
    """Output-error refinement by variable projection. Returns (poles, tau, cost)."""
    quads, lin = _factors_from_poles(poles)
    theta0 = []
    for b, c in quads:
        theta0 += [np.log(max(b, 1e-300)), np.log(max(c, 1e-300))]
    if lin is not None:
        theta0.append(np.log(max(lin, 1e-300)))
    n_quad, has_lin = len(quads), lin is not None
    n_theta = len(theta0)
    if fit_delay:
        theta0.append(tau_scaled)
    x0 = np.asarray(theta0, dtype=float)
    if x0.size == 0:
        return poles, tau_scaled, None
    sw = np.sqrt(w)

    def residual(x):
        p = _poles_from_theta(x[:n_theta], n_quad, has_lin)
        tau = x[n_theta] if fit_delay else tau_scaled
        D = np.exp(-z * tau)
        try:
            with np.errstate(all="ignore"):
                _, _, model, _ = _numerator_for_poles(z, h, w, p, nb, D)
        except (FitError, np.linalg.LinAlgError):
            return np.full(2 * z.size, 1e10)
        r = _stack(sw * (model - h)) / wsc
        return r if np.all(np.isfinite(r)) else np.full(2 * z.size, 1e10)

    # log-parameters bounded to |θ| ≤ 60: factors e^±60 of the scaled variable are far
    # outside any fitted band and stay finite when squared
    lb = np.full(x0.size, -_LOG_BOUND)
    ub = np.full(x0.size, _LOG_BOUND)
    x0[:n_theta] = np.clip(x0[:n_theta], -_LOG_BOUND + 1e-9, _LOG_BOUND - 1e-9)
    if fit_delay:
        lb[-1], ub[-1] = 0.0, tau_max_scaled
        x0[-1] = np.clip(x0[-1], 0.0, tau_max_scaled)
    try:
        sol = scipy.optimize.least_squares(
            residual,
            x0,
            bounds=(lb, ub),
            method="trf",
            x_scale="jac",
            xtol=1e-12,
            ftol=1e-12,
            gtol=1e-12,
            max_nfev=50 * (x0.size + 1),
        )
    except (ValueError, np.linalg.LinAlgError):  # pragma: no cover - defensive
        return poles, tau_scaled, None
    p = _conjugate_pairs(_poles_from_theta(sol.x[:n_theta], n_quad, has_lin))
    tau = float(sol.x[n_theta]) if fit_delay else tau_scaled
    return p, tau, float(2 * sol.cost) * wsc**2


def band_errors(
    freq: np.ndarray,
    H: np.ndarray,
    H_fit: np.ndarray,
    weight: np.ndarray | None = None,
    bands: Sequence[tuple[float, float]] | None = None,
) -> tuple[BandError, ...]:
    """Magnitude (dB) and phase (deg) errors of ``H_fit`` against ``H`` per band.

    Points with zero weight or ``H == 0`` are ignored. Default bands: octaves from the
    lowest positive weighted frequency up to the highest.
    """
    f = np.asarray(freq, dtype=float)
    h = np.asarray(H, dtype=complex)
    g = np.asarray(H_fit, dtype=complex)
    w = np.ones(f.size) if weight is None else np.asarray(weight, dtype=float)
    use = (w > 0) & (h != 0) & np.isfinite(g) & (g != 0)
    if bands is None:
        fp = f[use & (f > 0)]
        if fp.size == 0:
            return ()
        lo, hi = fp.min(), fp.max()
        n_oct = max(1, int(np.ceil(np.log2(hi / lo) - 1e-9))) if hi > lo else 1
        edges = lo * 2.0 ** np.arange(n_oct + 1)
        edges[-1] = max(edges[-1], hi)
        bands = list(itertools.pairwise(edges))
    out = []
    for k, (lo, hi) in enumerate(bands):
        last = k == len(bands) - 1
        sel = use & (f >= lo) & ((f <= hi) if last else (f < hi))
        if not np.any(sel):
            out.append(BandError(float(lo), float(hi), 0, np.nan, np.nan, np.nan, np.nan))
            continue
        ratio = g[sel] / h[sel]
        mag = np.abs(20 * np.log10(np.abs(ratio)))
        ph = np.abs(np.degrees(np.angle(ratio)))
        out.append(
            BandError(
                float(lo),
                float(hi),
                int(sel.sum()),
                float(mag.max()),
                float(np.sqrt(np.mean(mag**2))),
                float(ph.max()),
                float(np.sqrt(np.mean(ph**2))),
            )
        )
    return tuple(out)


def _weighted_error(h, g, w) -> float:
    den = np.sum(w * np.abs(h) ** 2)
    return float(np.sqrt(np.sum(w * np.abs(g - h) ** 2) / den)) if den > 0 else np.inf


def fit_transfer_function(
    freq: np.ndarray,
    H: np.ndarray,
    num_order: int,
    den_order: int,
    weight: np.ndarray | None = None,
    *,
    band: tuple[float, float] | None = None,
    fixed_delay: float | None = None,
    fit_delay: bool = False,
    max_delay: float | None = None,
    delay: float | None = None,
    refine: bool = True,
    max_iter: int = 50,
    tol: float = 1e-10,
    bands: Sequence[tuple[float, float]] | None = None,
    input: Port | None = None,
    output: Port | None = None,
    progress: ProgressCallback | None = None,
) -> RationalFit:
    """Fit a stable real rational model ``B(s)/A(s)·e^{−sτ}`` to a complex FRF.

    Parameters
    ----------
    freq : array_like, shape (n_freq,)
        Frequencies in Hz (non-negative).
    H : array_like, shape (n_freq,)
        Complex FRF at ``freq``.
    num_order, den_order : int
        Degrees of ``B`` and ``A`` (e.g. 0 and 4 for a constant-numerator actuator model).
        ``num_order > den_order`` gives an improper model.
    weight : array_like, shape (n_freq,), optional
        Non-negative per-frequency weights (e.g. the coherence); zero ignores a point.
    band : (lo, hi), optional
        Fit only ``lo <= f <= hi`` Hz (weights outside are set to zero).
    fixed_delay : float, optional
        Known pure delay in s, held fixed (e.g. :func:`hold_delay` of the loop's rate).
    fit_delay : bool
        Fit a delay as well (on top of ``fixed_delay``): a grid search on
        ``[0, max_delay]`` with SK fits, then the refinement from the three deepest local
        minima of the grid.
    max_delay : float, optional
        Upper bound of a fitted delay, s; default two periods of the highest weighted
        frequency.
    delay : float, optional
        Older name of ``fixed_delay``.
    refine : bool
        Run the output-error refinement after the SK iterations.
    max_iter, tol : int, float
        SK iteration limit and convergence tolerance (change of the normalised weights).
    bands : sequence of (lo, hi), optional
        Bands (Hz) for :attr:`RationalFit.band_errors`; default octaves.
    input, output : Port, optional
        Ports of the returned model.
    progress : rths.progress.ProgressCallback, optional
        ``progress("delay search", grid points done, 65)`` when ``fit_delay``, then
        ``progress("rational fit", 0|1, 1)`` around the final fit.

    Returns
    -------
    RationalFit

    Raises
    ------
    DataError
        Non-finite or mis-shaped FRF, frequencies or weights.
    FitError
        Bad orders (negative, above ``MAX_ORDER``), or fewer real equations from the
        weighted frequency points than the model has parameters.

    Examples
    --------
    >>> f = np.linspace(0.5, 60, 200)
    >>> s = 2j * np.pi * f
    >>> wn = 2 * np.pi * 20
    >>> H = wn**2 / (s**2 + 2 * 0.1 * wn * s + wn**2)
    >>> fit = fit_transfer_function(f, H, 0, 2)
    >>> bool(np.allclose(fit.pole_frequencies, 20.0)), fit.model.is_stable()
    (True, True)
    """
    nb, na = _check_orders(num_order, den_order)
    f, h, w = _prepare(freq, H, weight, band)
    tau_fixed = _fixed(fixed_delay, delay)
    n_unknown = nb + 1 + na + (1 if fit_delay else 0)
    n_eq = _count_equations(f, w)
    if n_eq < n_unknown:
        raise FitError(
            f"{n_eq} real equations from the frequency points with non-zero weight, but the "
            f"model (num_order={nb}, den_order={na}{', delay' if fit_delay else ''}) has "
            f"{n_unknown} parameters",
            hint="lower the orders, widen the band or give more points non-zero weight",
        )
    sel = w > 0
    fw, hw, ww = f[sel], h[sel], w[sel]
    if tau_fixed:
        hw = hw * np.exp(2j * np.pi * fw * tau_fixed)  # fit H·e^{+jωτ}: the delay is known
    w0 = 2 * np.pi * fw.max() if fw.max() > 0 else 1.0
    z = 2j * np.pi * fw / w0
    wsc = np.sqrt(np.sum(ww * np.abs(hw) ** 2)) or 1.0

    def solve(tau_s: float, tau_max_s: float):
        """SK + stabilisation + (optional) refinement for a starting delay (scaled)."""
        D = np.exp(-z * tau_s)
        poles, iterations, converged = _sk(z, hw * np.conj(D), ww, nb, na, max_iter, tol)
        poles, reflected = _stabilise(poles)
        zeros, k, _, cost = _numerator_for_poles(z, hw, ww, poles, nb, D)
        refined = False
        if refine and (na > 0 or fit_delay):
            p2, tau2, cost2 = _refine(z, hw, ww, nb, poles, tau_s, fit_delay, tau_max_s, wsc)
            if cost2 is not None and cost2 < cost:
                p2, _ = _stabilise(p2)
                z2, k2, _, c2 = _numerator_for_poles(z, hw, ww, p2, nb, np.exp(-z * tau2))
                if c2 <= cost:
                    poles, tau_s, zeros, k, cost, refined = p2, tau2, z2, k2, c2, True
        return cost, poles, zeros, k, tau_s, iterations, converged, reflected, refined

    if fit_delay:
        if max_delay is None:
            tmax = 2.0 / fw.max() if fw.max() > 0 else 1.0
        else:
            tmax = float(max_delay)
        if not (np.isfinite(tmax) and tmax > 0):
            raise DataError(f"max_delay must be positive, got {max_delay}")
        grid = np.linspace(0.0, tmax, 65)
        costs = np.full(grid.size, np.inf)
        for n, tau in enumerate(counted(progress, "delay search", grid)):
            D = np.exp(-z * tau * w0)
            try:
                p, _, _ = _sk(z, hw * np.conj(D), ww, nb, na, min(max_iter, 15), tol)
                p, _ = _stabilise(p)
                costs[n] = _numerator_for_poles(z, hw, ww, p, nb, D)[3]
            except FitError:
                continue
        if not np.any(np.isfinite(costs)):  # pragma: no cover - every grid point failed
            raise FitError("no delay in the search range gives a fit")
        # refine from the three deepest local minima of the grid: the delay trades off
        # against fast poles, so the global one is not always the deepest on the grid
        padded = np.concatenate([[np.inf], costs, [np.inf]])
        minima = [n for n in range(grid.size) if padded[n + 1] <= min(padded[n], padded[n + 2])]
        starts = sorted(minima, key=lambda n: costs[n])[:3]
        with step(progress, "rational fit"):
            best = min(
                (solve(grid[n] * w0, tmax * w0) for n in starts if np.isfinite(costs[n])),
                key=lambda r: r[0],
            )
    else:
        with step(progress, "rational fit"):
            best = solve(0.0, 0.0)
    _, poles, zeros, k, tau_s, iterations, converged, reflected, refined = best

    ports = {
        "input": input if input is not None else Port("u"),
        "output": output if output is not None else Port("y"),
    }
    model = _model(poles, zeros, k, w0, tau_s / w0 + tau_fixed, ports)
    margin = _MIN_DAMPING
    while not model.is_stable():
        # the monomial coefficients re-rooted by the model moved a barely damped pole
        # across the axis: add damping and re-solve the numerator
        margin *= 10
        if margin > 1e-2:  # pragma: no cover - not seen in practice
            raise FitError("could not obtain a stable model from the fitted poles")
        poles, _ = _stabilise(poles, margin)
        zeros, k, _, _ = _numerator_for_poles(z, hw, ww, poles, nb, np.exp(-z * tau_s))
        model = _model(poles, zeros, k, w0, tau_s / w0 + tau_fixed, ports)
    poles_s = poles * w0
    zeros_s = zeros * w0
    tau = tau_s / w0 + tau_fixed
    g = model.frequency_response(f)
    return RationalFit(
        model=model,
        num=model.num,
        den=model.den,
        poles=poles_s,
        zeros=zeros_s,
        delay=float(tau),
        weighted_error=_weighted_error(h, g, w),
        band_errors=band_errors(f, h, g, w, bands),
        iterations=iterations,
        converged=converged,
        reflected=reflected,
        refined=refined,
        freq_scale=float(w0),
        fixed_delay=float(tau_fixed),
    )


def _model(poles, zeros, k, w0, delay, ports) -> TransferFunction:
    """Monomial model in ``s = w0·z`` from scaled poles, zeros and gain."""
    num = (
        np.real(k * w0 ** (poles.size - zeros.size) * np.poly(zeros * w0))
        if zeros.size
        else np.array([k * w0**poles.size])
    )
    den = np.real(np.poly(poles * w0)) if poles.size else np.array([1.0])
    return TransferFunction(np.atleast_1d(num), den, delay=float(delay), **ports)


def _actuator_response(x, s):
    a, wn, zeta = np.exp(x[0]), np.exp(x[1]), np.exp(x[2])
    return a / (s + a) * wn**2 / (s**2 + 2 * zeta * wn * s + wn**2)


def fit_actuator(
    freq: np.ndarray,
    H: np.ndarray,
    weight: np.ndarray | None = None,
    *,
    band: tuple[float, float] | None = None,
    fixed_delay: float | None = None,
    fit_delay: bool = False,
    max_delay: float | None = None,
    bands: Sequence[tuple[float, float]] | None = None,
    delay: float | None = None,
) -> ActuatorFit:
    """Fit ``a/(s+a) · ωn²/(s² + 2ζωn s + ωn²) · e^{−sτ}`` by weighted least squares.

    The model has unit static gain, a real pole ``a`` and a complex (or, for ζ > 1, real)
    pair; ``a``, ``ωn`` and ``ζ`` are fitted as logarithms (so they stay positive: the
    model is stable), ``τ`` within ``[0, max_delay]`` when ``fit_delay``. The start is a
    3rd-order constant-numerator :func:`fit_transfer_function`.

    Parameters
    ----------
    freq, H, weight, band, fixed_delay, fit_delay, max_delay, bands, delay
        As :func:`fit_transfer_function` (a fitted delay is on top of the fixed one).

    Returns
    -------
    ActuatorFit
    """
    f, h, w = _prepare(freq, H, weight, band)
    tau_fixed = _fixed(fixed_delay, delay)
    n_unknown = 3 + (1 if fit_delay else 0)
    n_eq = _count_equations(f, w)
    if n_eq < n_unknown:
        raise FitError(
            f"{n_eq} real equations from the weighted frequency points, but the actuator "
            f"model has {n_unknown} parameters",
            hint="widen the band or give more points non-zero weight",
        )
    start = fit_transfer_function(
        f, h, 0, 3, w, fixed_delay=tau_fixed, fit_delay=fit_delay, max_delay=max_delay
    )
    sel = w > 0
    s = 2j * np.pi * f[sel]
    hw, sw = h[sel], np.sqrt(w[sel])
    wsc = np.sqrt(np.sum(w[sel] * np.abs(hw) ** 2)) or 1.0
    tmax = (2.0 / f[sel].max()) if max_delay is None else float(max_delay)

    p = start.poles
    candidates = []
    order = np.argsort(np.abs(p.imag))
    if np.any(np.abs(p.imag) > 1e-9 * np.abs(p).max()):
        real_pole = p[order[0]]
        pair = p[order[1:]]
        candidates.append((-real_pole.real, pair))
    else:
        for k in range(3):
            rest = np.delete(p, k)
            candidates.append((-p[k].real, rest))
    x0s = []
    for a0, pair in candidates:
        wn0 = np.sqrt(np.abs(np.prod(pair)))
        zeta0 = max(-np.sum(pair).real / (2 * wn0), 1e-4) if wn0 > 0 else 0.5
        x0s.append([np.log(max(a0, 1e-9)), np.log(max(wn0, 1e-9)), np.log(zeta0)])

    def residual(x):
        tau = tau_fixed + (x[3] if fit_delay else 0.0)
        g = _actuator_response(x, s) * np.exp(-s * tau)
        return _stack(sw * (g - hw)) / wsc

    best = None
    for x0 in x0s:
        x0 = list(x0) + ([np.clip(start.fitted_delay, 0, tmax)] if fit_delay else [])
        lb = np.full(len(x0), -np.inf)
        ub = np.full(len(x0), np.inf)
        if fit_delay:
            lb[3], ub[3] = 0.0, tmax
        sol = scipy.optimize.least_squares(
            residual,
            np.asarray(x0),
            bounds=(lb, ub),
            method="trf",
            x_scale="jac",
            xtol=1e-12,
            ftol=1e-12,
            gtol=1e-12,
        )
        if best is None or sol.cost < best.cost:
            best = sol
    x = best.x
    a, wn, zeta = float(np.exp(x[0])), float(np.exp(x[1])), float(np.exp(x[2]))
    tau = tau_fixed + (float(x[3]) if fit_delay else 0.0)
    model = TransferFunction(
        [a * wn**2], np.polymul([1.0, a], [1.0, 2 * zeta * wn, wn**2]), delay=tau
    )
    g = model.frequency_response(f)
    return ActuatorFit(
        a=a,
        wn=wn,
        zeta=zeta,
        delay=tau,
        model=model,
        weighted_error=_weighted_error(h, g, w),
        band_errors=band_errors(f, h, g, w, bands),
    )
