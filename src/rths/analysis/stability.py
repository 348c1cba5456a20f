"""Stability and performance of the RTHS loop, before anything moves.

Loop as implemented (methods.md §6, per transfer-system channel)
----------------------------------------------------------------
The table is commanded ``u = C x_d + K (x_d − x_m)`` (feedforward ``C`` on the desired
displacement ``x_d`` from the numerical substructure plus feedback ``K`` on the tracking
error, ``x_m`` measured) and responds ``x_m = A u``. Hence

    x_m = Â x_d,   Â = (I + A K)⁻¹ A (C + K).

(The source prints ``Â = (I − A K)⁻¹ (A C)``, which corresponds to a positive-feedback sign
convention and omits the feedback's own forward path.) With the interaction loop
``T0 = (I + P N)⁻¹ P N`` and the transfer-system error ``Δ = Â − I`` the RTHS loop is
``I + P Â N = (I + P N)(I + T0' Δ …)``; the sufficient robust-stability condition used here
is ``σ_max(Δ T0) < 1`` (0 dB) at every frequency, and robust performance is taken as
``σ_max(Δ T0) < −20 dB``.

Other checks: the pure-delay margin (smallest common delay ``τ`` with
``det(I + e^{−iωτ} P N) = 0``, from the generalised Nyquist eigenvalues of ``P N``) and the
poles of the complete sampled loop (:func:`sampled_loop_poles`).
"""

from __future__ import annotations

import ctypes
import functools
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from scipy.optimize import linear_sum_assignment

from rths.errors import ModelError
from rths.models.lti import StateSpace

__all__ = [
    "INTEGRATING_PER_S",
    "VERDICTS",
    "DelayMargin",
    "LoopMode",
    "LoopVerdict",
    "ModelUncertainty",
    "OperatingPoint",
    "RobustnessResult",
    "SampledLoop",
    "SampledLoopModel",
    "as_stack",
    "classify",
    "compensated_transfer",
    "complementary_loop",
    "delay_margin",
    "fastest_growth",
    "loop_margins",
    "loop_modes",
    "operating_point",
    "refine_frequencies",
    "robustness",
    "sampled_loop_poles",
]


def as_stack(X: np.ndarray, nf: int, r: int, name: str = "matrix") -> np.ndarray:
    """A scalar, a diagonal ``(nf, r)``, a constant ``(r, r)`` or a stack → ``(nf, r, r)``."""
    X = np.asarray(X)
    if X.ndim == 0:
        return np.broadcast_to(X * np.eye(r), (nf, r, r)).astype(complex)
    if X.shape == (nf, r):
        out = np.zeros((nf, r, r), complex)
        out[:, np.arange(r), np.arange(r)] = X
        return out
    if X.shape == (r, r):
        return np.broadcast_to(X, (nf, r, r)).astype(complex)
    if X.shape == (nf, r, r):
        return X.astype(complex)
    if X.shape == (r,):
        return np.broadcast_to(np.diag(X), (nf, r, r)).astype(complex)
    raise ModelError(
        f"{name} has shape {X.shape}; expected scalar, ({r},), ({nf}, {r}), "
        f"({r}, {r}) or ({nf}, {r}, {r})"
    )


def compensated_transfer(
    A: np.ndarray, C: np.ndarray | None = None, K: np.ndarray = 0.0
) -> np.ndarray:
    """``Â = (I + A K)⁻¹ A (C + K)`` for ``u = C x_d + K (x_d − x_m)``, ``x_m = A u``.

    Parameters
    ----------
    A : (n_freq, r, r) or (n_freq, r)
        Uncompensated transfer system (command → measured displacement); a diagonal may be
        given as ``(n_freq, r)``.
    C : like ``A``, optional
        Feedforward compensator; ``None`` means ``C = I`` (command = desired).
    K : scalar, (r,), (r, r) or like ``A``
        Feedback gain on the tracking error.
    """
    A = np.asarray(A)
    nf, r = A.shape[0], A.shape[1]
    A3 = as_stack(A, nf, r, "A")
    C3 = as_stack(1.0 if C is None else C, nf, r, "C")
    K3 = as_stack(K, nf, r, "K")
    eye = np.eye(r)
    return np.linalg.solve(eye + A3 @ K3, A3 @ (C3 + K3))


def complementary_loop(P: np.ndarray, N: np.ndarray) -> np.ndarray:
    """``T0 = (I + P N)⁻¹ P N`` stacked over frequency."""
    PN = P @ N
    L = PN.copy()
    r = P.shape[1]
    L[:, np.arange(r), np.arange(r)] += 1.0
    return np.linalg.solve(L, PN)


def _bands(freq: np.ndarray, mask: np.ndarray) -> list[tuple[float, float]]:
    bands, start = [], None
    for i, m in enumerate(mask):
        if m and start is None:
            start = i
        if (not m or i == len(mask) - 1) and start is not None:
            end = i if m else i - 1
            bands.append((float(freq[start]), float(freq[end])))
            start = None
    return bands


@dataclass(frozen=True, eq=False)
class RobustnessResult:
    """σ_max(Δ T0) over frequency and its verdicts.

    Attributes
    ----------
    freq : (n,) Hz
    sigma_db : (n,) ``20 log10 σ_max(Δ T0)``
    peak_db, peak_hz : the maximum and where it occurs
    robustly_stable : ``peak_db < 0``
    unstable_bands : bands where ``σ ≥ 0 dB`` (robust stability not shown)
    marginal_bands : bands where ``−20 dB ≤ σ < 0 dB`` (stable, but not robust performance)
    performance_bands : bands where ``σ < −20 dB`` (robust performance)
    """

    freq: np.ndarray
    sigma_db: np.ndarray
    peak_db: float
    peak_hz: float
    robustly_stable: bool
    unstable_bands: list[tuple[float, float]]
    marginal_bands: list[tuple[float, float]]
    performance_bands: list[tuple[float, float]]

    def summary(self) -> dict:
        return {
            "peak_db": self.peak_db,
            "peak_hz": self.peak_hz,
            "robustly_stable": self.robustly_stable,
            "unstable_bands_hz": self.unstable_bands,
            "marginal_bands_hz": self.marginal_bands,
            "performance_bands_hz": self.performance_bands,
        }


def robustness(
    freq: np.ndarray, P: np.ndarray, N: np.ndarray, A_hat: np.ndarray, performance_db: float = -20.0
) -> RobustnessResult:
    """Robust stability / performance of the RTHS loop from model or measured stacks.

    ``A_hat`` is the compensated transfer system in the interface coordinates (see
    :func:`compensated_transfer`), as ``(n_freq, r, r)`` or its diagonal ``(n_freq, r)``.
    """
    freq = np.asarray(freq, dtype=float)
    nf, r = P.shape[0], P.shape[1]
    delta = as_stack(A_hat, nf, r, "A_hat") - np.eye(r)
    M = delta @ complementary_loop(P, N)
    sigma = np.linalg.svd(M, compute_uv=False)[:, 0]
    if not np.all(np.isfinite(sigma)):
        raise ModelError("σ_max(Δ T0) is not finite: check P, N and Â for non-finite entries")
    db = 20 * np.log10(np.maximum(sigma, 1e-300))
    i = int(np.argmax(db))
    return RobustnessResult(
        freq,
        db,
        float(db[i]),
        float(freq[i]),
        bool(db[i] < 0),
        _bands(freq, db >= 0),
        _bands(freq, (db >= performance_db) & (db < 0)),
        _bands(freq, db < performance_db),
    )


def refine_frequencies(
    freq: np.ndarray,
    mode_hz: np.ndarray,
    damping: np.ndarray | float = 0.01,
    points_per_mode: int = 61,
    half_widths: float = 8.0,
) -> np.ndarray:
    """Add points around lightly damped modes: ±``half_widths`` half-power bandwidths each."""
    freq = np.asarray(freq, dtype=float)
    mode_hz = np.atleast_1d(np.asarray(mode_hz, dtype=float))
    zeta = np.broadcast_to(np.asarray(damping, dtype=float), mode_hz.shape)
    extra = [
        fm + np.linspace(-1, 1, points_per_mode) * half_widths * max(z, 1e-4) * fm
        for fm, z in zip(mode_hz, zeta, strict=True)
    ]
    grid = np.concatenate([freq, *extra]) if extra else freq
    lo, hi = freq.min(), freq.max()
    return np.unique(grid[(grid >= lo) & (grid <= hi)])


@dataclass(frozen=True)
class DelayMargin:
    """Smallest common pure delay (s) that destabilises the loop, and its frequency (Hz)."""

    tau_s: float
    f_crit_hz: float

    def summary(self) -> dict:
        return {"delay_margin_ms": self.tau_s * 1e3, "critical_hz": self.f_crit_hz}


def delay_margin(freq: np.ndarray, P: np.ndarray, N: np.ndarray) -> DelayMargin:
    """Pure-delay margin of ``I + e^{−iωτ} P N`` by the generalised Nyquist criterion.

    The eigenvalues ``λ_k(ω)`` of ``P N`` are tracked along the grid (assignment by nearest
    neighbour); where ``|λ_k|`` crosses 1 (located by linear interpolation), the delay that
    rotates ``λ_k`` onto −1 is ``τ = ((arg λ_k − π) mod 2π)/ω``. The smallest such ``τ`` is
    returned (``inf`` if no eigenvalue ever reaches unit magnitude). The loop without delay
    is assumed stable (true for passive substructures). Use a grid refined near the modes
    (:func:`refine_frequencies`).
    """
    freq = np.asarray(freq, dtype=float)
    lam = np.linalg.eigvals(P @ N)  # (nf, r)
    # track eigenvalues: reorder each row to best match the previous one
    for k in range(1, lam.shape[0]):
        cost = np.abs(lam[k - 1][:, None] - lam[k][None, :])
        _, col = linear_sum_assignment(cost)
        lam[k] = lam[k][col]
    mag = np.abs(lam) - 1.0
    best = DelayMargin(float("inf"), float("nan"))
    for j in range(lam.shape[1]):
        s = np.sign(mag[:, j])
        idx = np.flatnonzero(s[:-1] * s[1:] < 0)
        for i in idx:
            t = mag[i, j] / (mag[i, j] - mag[i + 1, j])
            f = freq[i] + t * (freq[i + 1] - freq[i])
            lc = lam[i, j] + t * (lam[i + 1, j] - lam[i, j])
            if f <= 0:
                continue
            tau = np.mod(np.angle(lc) - np.pi, 2 * np.pi) / (2 * np.pi * f)
            if tau < best.tau_s:
                best = DelayMargin(float(tau), float(f))
    return best


#: (get, set) thread-count entry points of the OpenBLAS builds numpy and scipy ship
_OPENBLAS_THREAD_SYMBOLS = (
    ("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
    ("openblas_get_num_threads64_", "openblas_set_num_threads64_"),
    ("openblas_get_num_threads", "openblas_set_num_threads"),
)


@functools.cache
def _openblas_thread_controls() -> tuple:
    """``(get, set)`` of every OpenBLAS loaded in this process (found by file name in
    ``/proc/self/maps``); empty where there is none (another BLAS, another OS)."""
    try:
        with open("/proc/self/maps", encoding="utf-8") as fh:
            paths = {
                line.split()[-1] for line in fh if "openblas" in line.rsplit("/", 1)[-1].lower()
            }
    except OSError:
        return ()
    controls = []
    for path in sorted(paths):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for get_name, set_name in _OPENBLAS_THREAD_SYMBOLS:
            if hasattr(lib, get_name) and hasattr(lib, set_name):
                get, put = getattr(lib, get_name), getattr(lib, set_name)
                get.restype, get.argtypes = ctypes.c_int, []
                put.restype, put.argtypes = None, [ctypes.c_int]
                controls.append((get, put))
                break
    return tuple(controls)


@contextmanager
def _one_blas_thread() -> Iterator[None]:
    """OpenBLAS on one thread inside the block, its own count restored after.

    The loop's eigenvalue solves (a few hundred states, dozens per verdict) are too small to
    share between threads: on a machine whose cores are busy, OpenBLAS's spinning worker
    threads made each solve ~15x slower than one thread (``benchmarks/
    bench_stability_validation.py --eig-threads`` prints the ratio). Only these solves are
    limited; the rest of the process keeps its BLAS threads.
    """
    controls = _openblas_thread_controls()
    saved = [get() for get, _ in controls]
    for _, put in controls:
        put(1)
    try:
        yield
    finally:
        for (_, put), n in zip(controls, saved, strict=True):
            put(n)


@dataclass(frozen=True, eq=False)
class SampledLoop:
    """The complete sampled RTHS loop as one discrete-time system."""

    A: np.ndarray
    poles: np.ndarray
    spectral_radius: float
    stable: bool
    fs: float

    def summary(self) -> dict:
        p = self.poles[np.argmax(np.abs(self.poles))]
        f = abs(np.angle(p)) * self.fs / (2 * np.pi)
        return {
            "stable": self.stable,
            "spectral_radius": self.spectral_radius,
            "margin": 1.0 - self.spectral_radius,
            "critical_pole_hz": float(f),
            "n_states": int(self.A.shape[0]),
        }


class SampledLoopModel:
    """The sampled RTHS loop, ready to be evaluated at several delays and table gains.

    Parameters
    ----------
    plant : StateSpace (continuous)
        Physical side, input: actuator commands ``u`` (n_a); outputs: the interface forces
        fed to the numerical substructure (r) followed by the measured actuator
        displacements ``x_m`` (n_a). Strictly proper; held (ZOH) on ``u``.
    numerical : StateSpace (continuous or discrete at ``fs``)
        Numerical substructure, input: interface forces (r); first n_q outputs: the
        interface pose/displacement commanded (the rest are ignored). Discretised with ZOH.
    fs : float
        Loop rate (Hz).
    kinematics : (n_a, n_q) array, optional
        Linear map from the commanded pose to actuator displacements (identity if omitted).
    feedforward : StateSpace, discrete at ``fs``, optional
        ``C``: desired actuator displacement → command (identity if omitted).
    feedback_gain : scalar or (n_a, n_a)
        ``K`` on the tracking error ``x_d − x_m``.

    Notes
    -----
    Per sample ``k`` (the order the loop kernel runs): read ``F[k]``, ``x_m[k]``; advance the
    numerical substructure with ``F[k]`` held and take its mid-interval output
    ``½ C (x_n[k] + x_n[k+1]) + D F[k]`` as the desired pose (``D`` the static term, e.g. an
    FE support's residual flexibility; :mod:`rths.rtloop.substructure`);
    ``x_d = J q_d``; ``u[k] = C x_d + K (x_d − x_m[k])``. With a command-path delay of
    ``D = d + θ`` samples (``0 ≤ θ < 1``) the plant receives ``g·u[k − d − 1]`` over the first
    ``θ`` of interval ``k`` and ``g·u[k − d]`` over the rest (exact for the held input: the
    two parts of the ZOH integral), ``g`` the table gain (1 nominal).
    """

    def __init__(
        self,
        plant: StateSpace,
        numerical: StateSpace,
        fs: float,
        *,
        kinematics: np.ndarray | None = None,
        feedforward: StateSpace | None = None,
        feedback_gain=0.0,
    ):
        if plant.dt is not None:
            raise ModelError("plant must be continuous (it is discretised with a ZOH here)")
        fs = float(fs)
        Nd = numerical if numerical.dt is not None else numerical.discretize(fs)
        if abs(Nd.dt * fs - 1) > 1e-9:
            raise ModelError("numerical substructure is sampled at another rate")
        n_a = plant.n_inputs
        r = Nd.n_inputs
        if plant.n_outputs != r + n_a:
            raise ModelError(
                f"plant has {plant.n_outputs} outputs; expected {r} forces + {n_a} displacements"
            )
        if np.any(np.abs(plant.D) > 0):
            raise ModelError("plant must be strictly proper (no direct feed-through of u)")
        J = np.eye(n_a) if kinematics is None else np.asarray(kinematics, dtype=float)
        nq = J.shape[1]
        if J.shape[0] != n_a or Nd.n_outputs < nq:
            raise ModelError(
                f"kinematics {J.shape} do not fit {n_a} actuators / the numerical model"
            )
        if feedforward is None:
            feedforward = StateSpace(
                np.zeros((0, 0)), np.zeros((0, n_a)), np.zeros((n_a, 0)), np.eye(n_a), 1.0 / fs
            )
        Kf = np.asarray(feedback_gain, dtype=float)
        Kf = Kf * np.eye(n_a) if Kf.ndim == 0 else Kf
        Cn = Nd.C[:nq]
        Dn = Nd.D[:nq]  # the static term, e.g. an FE support's residual flexibility
        self.fs, self.n_a = fs, n_a
        self._Ac, self._Bc = plant.A, plant.B
        self._ng, self._nn, self._nc = plant.n_states, Nd.n_states, feedforward.n_states
        self._phi, gam = self._hold(1.0)
        self._full = gam
        CF, CX = plant.C[:r], plant.C[r:]
        # desired pose q_d = ½ Cn (xn + An xn + Bn F) + Dn F with F = CF xg (mid-interval
        # output plus the static term)
        Qg, Qn = (0.5 * Cn @ Nd.B + Dn) @ CF, 0.5 * Cn @ (np.eye(self._nn) + Nd.A)
        Xg, Xn = J @ Qg, J @ Qn  # x_d
        Ac, Bc, Cc, Dc = feedforward.A, feedforward.B, feedforward.C, feedforward.D
        # u = Cc xc + (Dc + K) x_d − K CX xg: the command as rows on [xg, xn, xc]
        self._U = np.hstack([(Dc + Kf) @ Xg - Kf @ CX, (Dc + Kf) @ Xn, Cc])
        n0 = self._ng + self._nn + self._nc
        Z = np.zeros((n0, n0))
        ig, in_ = slice(0, self._ng), slice(self._ng, self._ng + self._nn)
        ic = slice(self._ng + self._nn, n0)
        Z[ig, ig] = self._phi
        Z[in_, ig] = Nd.B @ CF
        Z[in_, in_] = Nd.A
        Z[ic, ig] = Bc @ Xg
        Z[ic, in_] = Bc @ Xn
        Z[ic, ic] = Ac
        self._Z0 = Z
        self._parts: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    @property
    def n_core(self) -> int:
        """States of plant, numerical substructure and compensator (no delay line)."""
        return self._Z0.shape[0]

    def _hold(self, frac: float) -> tuple[np.ndarray, np.ndarray]:
        """``(e^{A τ}, ∫₀^τ e^{Aσ} dσ B)`` for ``τ = frac / fs``."""
        n, m = self._ng, self.n_a
        M = np.zeros((n + m, n + m))
        tau = frac / self.fs
        M[:n, :n] = self._Ac * tau
        M[:n, n:] = self._Bc * tau
        E = scipy.linalg.expm(M)
        return E[:n, :n], E[:n, n:]

    def _split(self, theta: float) -> tuple[np.ndarray, np.ndarray]:
        """Input matrices of ``u[k−d−1]`` (first ``θ`` of the interval) and ``u[k−d]``."""
        key = round(float(theta), 12)
        if key not in self._parts:
            phi_b, gam_b = self._hold(1.0 - theta)
            _, gam_a = self._hold(theta)
            self._parts[key] = (phi_b @ gam_a, gam_b)
        return self._parts[key]

    def matrix(self, delay_samples: float = 1.0, gain: float = 1.0) -> np.ndarray:
        """The loop's state-transition matrix at a command-path delay (samples, ≥ 0) and a
        table gain (a factor on the plant's input)."""
        D = float(delay_samples)
        if not (np.isfinite(D) and D >= 0):
            raise ModelError(f"delay must be ≥ 0 samples, got {delay_samples}")
        d = int(np.floor(D + 1e-12))
        theta = D - d if D - d > 1e-12 else 0.0
        if theta > 0:
            gam_a, gam_b = self._split(theta)
            taps = {d: gain * gam_b, d + 1: gain * gam_a}
        else:
            taps = {d: gain * self._full}
        n_a, n0 = self.n_a, self.n_core
        slots = max(taps)  # slot j−1 holds u[k−j]
        n = n0 + slots * n_a
        Z = np.zeros((n, n))
        Z[:n0, :n0] = self._Z0
        ig = slice(0, self._ng)
        for j, gam in taps.items():
            if j == 0:
                Z[ig, :n0] += gam @ self._U
            else:
                Z[ig, n0 + (j - 1) * n_a : n0 + j * n_a] += gam
        if slots:
            Z[n0 : n0 + n_a, :n0] = self._U
            for j in range(1, slots):
                Z[n0 + j * n_a : n0 + (j + 1) * n_a, n0 + (j - 1) * n_a : n0 + j * n_a] = np.eye(
                    n_a
                )
        return Z

    def poles(self, delay_samples: float = 1.0, gain: float = 1.0) -> np.ndarray:
        """Eigenvalues of :meth:`matrix`."""
        Z = self.matrix(delay_samples, gain)
        with _one_blas_thread():  # small dense solves: one BLAS thread is faster
            return np.linalg.eigvals(Z)

    def loop(self, delay_samples: float = 1.0, gain: float = 1.0) -> SampledLoop:
        """The loop at that delay and gain as a :class:`SampledLoop`."""
        Z = self.matrix(delay_samples, gain)
        with _one_blas_thread():  # small dense solves: one BLAS thread is faster
            poles = np.linalg.eigvals(Z)
        rho = float(np.max(np.abs(poles))) if poles.size else 0.0
        return SampledLoop(Z, poles, rho, rho < 1.0, self.fs)


def sampled_loop_poles(
    plant: StateSpace,
    numerical: StateSpace,
    fs: float,
    *,
    kinematics: np.ndarray | None = None,
    feedforward: StateSpace | None = None,
    feedback_gain: np.ndarray = 0.0,
    io_delay_samples: float = 1,
) -> SampledLoop:
    """Poles of the sampled RTHS loop (:class:`SampledLoopModel`, which documents the
    parameters and the order of operations) with ``io_delay_samples`` between computing a
    command and the plant receiving it (≥ 0; a fraction of a sample is exact too)."""
    D = float(io_delay_samples)
    if D < 0:
        raise ModelError("io_delay_samples must be ≥ 0")
    model = SampledLoopModel(
        plant, numerical, fs, kinematics=kinematics, feedforward=feedforward,
        feedback_gain=feedback_gain,
    )  # fmt: skip
    return model.loop(D)


# -- the verdict --------------------------------------------------------------------------
#: names of the verdicts, from best to worst
VERDICTS = ("stable", "marginal", "unstable")

#: a real pole this close to z = 1 (|ln z|·fs, 1/s) is an integrating or inert state
#: (e.g. a controller integrator that no signal reaches), not a mode of the loop
INTEGRATING_PER_S = 1e-3


@dataclass(frozen=True)
class LoopMode:
    """One pole pair of the sampled loop: frequency (Hz) and growth rate ``ln|z|·fs`` (1/s,
    negative: decay)."""

    freq_hz: float
    growth_per_s: float

    def summary(self) -> dict:
        return {"freq_hz": self.freq_hz, "growth_per_s": self.growth_per_s}


def loop_modes(poles: np.ndarray, fs: float) -> tuple[list[LoopMode], list[LoopMode]]:
    """``(modes, integrating)``: the loop's poles as modes (one per conjugate pair, fastest
    growth first) and the real poles at ``z ≈ 1`` (:data:`INTEGRATING_PER_S`) apart.

    Poles at the origin (delay-line and deadbeat states) are dropped.
    """
    z = np.asarray(poles, dtype=complex)
    z = z[(np.abs(z) > 1e-12) & (z.imag >= -1e-12 * np.abs(z))]
    g = np.log(np.abs(z)) * fs
    f = np.abs(np.angle(z)) * fs / (2 * np.pi)
    real = np.abs(z.imag) <= 1e-12 * np.abs(z)
    near_one = real & (z.real > 0) & (np.abs(g) < INTEGRATING_PER_S)
    order = np.argsort(-g)
    modes = [LoopMode(float(f[i]), float(g[i])) for i in order if not near_one[i]]
    integ = [LoopMode(float(f[i]), float(g[i])) for i in order if near_one[i]]
    return modes, integ


def fastest_growth(model: SampledLoopModel, delay_samples: float, gain: float = 1.0) -> LoopMode:
    """The loop's fastest-growing mode (integrating states excluded)."""
    modes, _ = loop_modes(model.poles(delay_samples, gain), model.fs)
    return modes[0] if modes else LoopMode(0.0, -np.inf)


@dataclass(frozen=True)
class ModelUncertainty:
    """What the growth band of a verdict is taken over.

    The loop is evaluated at every combination of the command-path delay ``d − δ, d, d + δ``
    (``delay_samples`` = δ; a delay is never below zero) and the transfer-system gain
    ``−γ, 0, +γ`` dB (``gain_db`` = γ); the band is the range of the fastest growth rate
    over these nine loops. Defaults: ±1 sample and ±0.5 dB, the size of the gap between a
    table's small-signal model and its tracking measured in a run.
    """

    delay_samples: float = 1.0
    gain_db: float = 0.5

    def grid(self, delay: float) -> list[tuple[float, float]]:
        """``(delay samples, gain factor)`` of the perturbed loops, the nominal first."""
        ds = [delay] + [max(delay + s * self.delay_samples, 0.0) for s in (-1, 1)]
        gs = [1.0] + [10 ** (s * self.gain_db / 20) for s in (-1, 1)]
        out = []
        for d in ds:
            for g in gs:
                if (d, g) not in out:
                    out.append((d, g))
        return out

    def summary(self) -> dict:
        return {"delay_samples": self.delay_samples, "gain_db": self.gain_db}


def classify(band: tuple[float, float]) -> str:
    """``stable`` (the whole band decays), ``unstable`` (the whole band grows) or
    ``marginal`` (the band straddles zero growth)."""
    lo, hi = band
    if hi < 0:
        return "stable"
    if lo > 0:
        return "unstable"
    return "marginal"


@dataclass(frozen=True)
class OperatingPoint:
    """The sampled loop at one operating point of the transfer system.

    Attributes
    ----------
    name : what the model describes (``"test amplitude"``, ``"at rest"``, …)
    model : where the transfer-system model comes from
    delay_samples : nominal command-path delay (samples)
    critical : the nominal loop's fastest-growing mode
    band : (lo, hi) 1/s, fastest growth over the :class:`ModelUncertainty`
    verdict : :func:`classify` of ``band``
    modes : the nominal loop's least-damped modes (fastest first, up to six)
    integrating : real poles at ``z ≈ 1`` left out of the growth
    spectral_radius : of the nominal loop
    delay_margin_ms, gain_margin_db : :func:`loop_margins` (``None`` when not computed)
    """

    name: str
    model: str
    fs: float
    delay_samples: float
    critical: LoopMode
    band: tuple[float, float]
    verdict: str
    modes: tuple[LoopMode, ...]
    integrating: tuple[LoopMode, ...]
    spectral_radius: float
    delay_margin_ms: float | None = None
    gain_margin_db: dict | None = None

    @property
    def growth_per_s(self) -> float:
        return self.critical.growth_per_s

    def summary(self) -> dict:
        return {
            "name": self.name,
            "model": self.model,
            "verdict": self.verdict,
            "growth_per_s": self.critical.growth_per_s,
            "critical_hz": self.critical.freq_hz,
            "growth_band_per_s": list(self.band),
            "spectral_radius": self.spectral_radius,
            "io_delay_samples": self.delay_samples,
            "delay_margin_ms": self.delay_margin_ms,
            "gain_margin_db": self.gain_margin_db,
            "modes": [m.summary() for m in self.modes],
            "integrating_states": len(self.integrating),
        }


def _crossing(fun, x0: float, step: float, limit: float, tol: float) -> float | None:
    """Nearest ``x`` from ``x0`` towards ``limit`` (step ``step``, growing ×2) where ``fun``
    changes sign, located by bisection to ``tol``; ``None`` if it keeps its sign."""
    f0 = fun(x0)
    a = x0
    direction = 1.0 if limit > x0 else -1.0
    h = abs(step)
    while True:
        b = x0 + direction * h
        if direction * (b - limit) > 0:
            b = limit
        fb = fun(b)
        if (fb >= 0) != (f0 >= 0):
            break
        if b == limit:
            return None
        a = b
        h *= 2
    while abs(b - a) > tol:
        m = 0.5 * (a + b)
        fm = fun(m)
        if (fm >= 0) == (f0 >= 0):
            a = m
        else:
            b = m
    return 0.5 * (a + b)


def loop_margins(
    model: SampledLoopModel, delay_samples: float, *, max_delay_ms: float = 100.0
) -> tuple[float | None, dict]:
    """Delay and gain margins of the sampled loop at its nominal delay.

    Returns ``(delay_margin_ms, {"increase": dB, "decrease": dB})``: the added pure delay in
    the command path and the changes of the transfer system's gain at which the fastest
    growth rate crosses zero. For a stable loop these are its margins (the delay margin
    positive, the gain margins positive and negative); for an unstable one they are the
    changes that would stabilise it (a negative delay margin: delay to take away). ``None``
    where no change up to ``max_delay_ms`` (all of the delay, when removing it) or ±40 dB
    crosses.
    """
    fs = model.fs

    def by_delay(D):
        return fastest_growth(model, D).growth_per_s

    g0 = by_delay(delay_samples)
    if g0 < 0:
        limit = delay_samples + max_delay_ms * fs / 1e3
        cross = _crossing(by_delay, delay_samples, 1.0, limit, 0.01)
    else:
        cross = _crossing(by_delay, delay_samples, 1.0, 0.0, 0.01) if delay_samples > 0 else None
    delay_ms = None if cross is None else (cross - delay_samples) / fs * 1e3

    def by_gain(db):
        return fastest_growth(model, delay_samples, 10 ** (db / 20)).growth_per_s

    gains = {}
    for key, limit in (("increase", 40.0), ("decrease", -40.0)):
        c = _crossing(by_gain, 0.0, 0.5, limit, 0.01)
        gains[key] = None if c is None else float(c)
    return (None if delay_ms is None else float(delay_ms)), gains


def operating_point(
    model: SampledLoopModel,
    delay_samples: float,
    *,
    name: str,
    source: str,
    uncertainty: ModelUncertainty | None = None,
    margins: bool = False,
) -> OperatingPoint:
    """The verdict of one operating point: the nominal loop, its growth band over the
    model uncertainty and (``margins=True``) its delay and gain margins."""
    unc = uncertainty or ModelUncertainty()
    nominal = model.loop(delay_samples)
    modes, integ = loop_modes(nominal.poles, model.fs)
    critical = modes[0] if modes else LoopMode(0.0, -np.inf)
    growth = [critical.growth_per_s]
    for D, g in unc.grid(delay_samples)[1:]:
        growth.append(fastest_growth(model, D, g).growth_per_s)
    band = (float(min(growth)), float(max(growth)))
    dm, gm = loop_margins(model, delay_samples) if margins else (None, None)
    return OperatingPoint(
        name, source, model.fs, float(delay_samples), critical, band, classify(band),
        tuple(modes[:6]), tuple(integ), nominal.spectral_radius, dm, gm,
    )  # fmt: skip


@dataclass(frozen=True)
class LoopVerdict:
    """One verdict on the loop: decided at the test's operating point, with the loop at
    rest reported beside it.

    ``verdict`` is the deciding point's (``stable`` / ``marginal`` / ``unstable``);
    ``small_amplitude`` says what happens below the test's amplitude: ``"stable"``,
    ``"limit cycle"`` (the loop at rest grows but at the test amplitude it decays: the
    motion settles on a small oscillation at the at-rest critical mode, which the ramp-up
    passes through in seconds), ``"possible limit cycle"`` (the at-rest band straddles
    zero), or ``"not assessed"`` (no model at rest).
    """

    deciding: OperatingPoint
    at_rest: OperatingPoint | None
    decided_by: str

    @property
    def verdict(self) -> str:
        return self.deciding.verdict

    @property
    def growth_per_s(self) -> float:
        return self.deciding.growth_per_s

    @property
    def small_amplitude(self) -> str:
        if self.at_rest is None:
            return "not assessed"
        if self.verdict == "unstable" or self.at_rest.verdict == "stable":
            return "stable" if self.at_rest.verdict == "stable" else "unstable"
        return "limit cycle" if self.at_rest.verdict == "unstable" else "possible limit cycle"

    def limit_cycle_note(self) -> str | None:
        """One line on a small-amplitude limit cycle, or ``None``."""
        if self.small_amplitude not in ("limit cycle", "possible limit cycle"):
            return None
        c = self.at_rest.critical
        return (
            f"{self.small_amplitude} at small amplitude: the loop at rest grows "
            f"{c.growth_per_s:+.3f}/s at {c.freq_hz:.2f} Hz (band "
            f"{self.at_rest.band[0]:+.3f} … {self.at_rest.band[1]:+.3f}/s); at the test "
            f"amplitude it is {self.verdict}"
        )

    def line(self) -> str:
        """The verdict in one line."""
        d = self.deciding
        text = (
            f"{self.verdict}: growth {d.growth_per_s:+.3f}/s at {d.critical.freq_hz:.2f} Hz "
            f"(band {d.band[0]:+.3f} … {d.band[1]:+.3f}/s) at the {d.name}"
        )
        if d.delay_margin_ms is not None:
            text += f"; delay margin {d.delay_margin_ms:+.2f} ms"
        gm = d.gain_margin_db or {}
        if gm.get("increase") is not None or gm.get("decrease") is not None:
            up, down = gm.get("increase"), gm.get("decrease")
            text += "; gain margin " + " / ".join(
                "—" if v is None else f"{v:+.1f} dB" for v in (up, down)
            )
        return text

    def summary(self) -> dict:
        return {
            "verdict": self.verdict,
            "growth_per_s": self.growth_per_s,
            "critical_hz": self.deciding.critical.freq_hz,
            "growth_band_per_s": list(self.deciding.band),
            "delay_margin_ms": self.deciding.delay_margin_ms,
            "gain_margin_db": self.deciding.gain_margin_db,
            "decided_by": self.decided_by,
            "small_amplitude": self.small_amplitude,
            "small_amplitude_note": self.limit_cycle_note(),
            "test_amplitude": self.deciding.summary(),
            "at_rest": None if self.at_rest is None else self.at_rest.summary(),
        }
