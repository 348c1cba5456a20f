"""Adaptive feedforward in the loop: the law's arrays, its trust region, its record.

Per actuator the compiled step (:func:`rths.rtloop.kernel.loop_step`, step 5 and 8) sends
``u = Θ(v) + K (x_d − x_m)``, ``Θ(v) = θ₀ v + θ₁ D₁L v + θ₂ D₂L v + Σ_k (a_k B_k v + b_k
Q_k v)`` on the designed compensator's output ``v = C x_d`` — the broadband polynomial and,
per resonance the plan predicts (the full-system reference's in-plane modes, known before
the run), a gain ``a_k`` and a phase lead ``b_k`` of a band ``± band_half_width`` around
it (:mod:`rths.transfer.mode_bands`: three broadband coefficients cannot set a lightly
damped test's tracking right at four resonances at once; ``benchmarks/adaptive_whatif.py``
shows what each structure reaches) (:mod:`rths.transfer.prefilter`: the designed
compensator is ``θ = [1, 0, 0]``; after ``C`` a change of ``θ`` does not meet ``C``'s
high-frequency gain — ahead of it, as first built, every kink of ``θ`` reached the valves
amplified some 10⁴ times and tripped the velocity limit) and estimates ``θ`` on line:

- **Estimate.** Recursive least squares with forgetting (memory ``memory_s``) in the
  Gauss–Newton form of the tracking error: ``θ̂ += P ψ e / (λ + ψᵀ P ψ)`` with
  ``e = (1 + K) L(x_d − x_m)`` and ``ψ = L·[x_d, D₁L x_d, D₂L x_d]`` — the sensitivity of
  ``x_m`` to ``θ`` when the designed compensator leaves the table's residual ``G C`` near 1
  (``L`` the pre-filter's low-pass, ``lowpass_hz``, on both sides; ``(1 + K)`` undoes the
  feedback's share of the error). The regressors are the desired displacement only (no
  noise), and the criterion is the test's own tracking error: the inverse regression of
  the command on the measured displacement (the ATS in its original form) is biased in
  the RTHS loop, where the specimen's reaction on the table reaches ``x_d`` through the
  force sensors and the numerical model (a closed-loop identification; measured here: it
  took the lead out of the vertical actuators and drove the loop into a limit cycle in
  80 s). With mode bands ``ψ`` gains ``L·[B_k L x_d, Q_k L x_d]`` and every sample makes
  ``1 + n_bands`` measurements of the one estimate: the broadband error (weight
  ``broadband_share``) and, per band, the error and the regressors through the band's
  estimation band-pass ``E_k`` (``estimation_width`` × the band's half width, at least
  ``estimation_floor_hz``, :func:`rths.transfer.mode_bands.estimation_half_widths`: the
  error at the resonance itself — one gain and one phase per band settle on the
  ``E_k``-weighted mean of the table across it, and ±4 % had weighed the skirts, where
  the table's phase differs from its value at the mode: m100's 10 Hz band 1° off), weighted
  by 1 / the band's power (an EWMA of ``(E_k L
  x_d)²``, at least :data:`BAND_POWER_MIN`): every resonance counts alike, whatever its
  share of the motion. The error of each measurement is the a-priori one of the
  estimate, ``e − ψᵀ(θ̂ − θ)`` (``e`` is the applied coefficients'). The estimate starts
  at the design with a prior worth ``prior_s`` seconds of data; forgetting pauses while
  the covariance is large; it stays inside the trust region, projected there in the metric
  of ``P⁻¹`` (a bounded coefficient's share goes to the free ones, as the bound-constrained
  least squares gives it; a plain clip left them biased where the gate's halved region
  bounds one: m80-soft-high's lateral band 2.5 % short of its own criterion).
- **Applied.** ``θ`` follows the estimate through a first-order lag (``follow_s``: the
  estimate's sample-to-sample jitter would otherwise reach the command through the
  compensator's high-frequency gain) at most ``rate_per_s`` per second per coefficient,
  clipped to the trust region ``θ_design − trust_below ≤ θ ≤ θ_design + trust_above``,
  each band's gain within ``± band_trust[0]``, its phase from ``−band_trust[1]`` (lag) to
  ``+band_trust[2]`` (lead) (the pre-run gate checks the loop at
  a finite set of its worst-case corners, :func:`rths.transfer.prefilter.
  trust_region_corners`, and narrows a region whose corners it would refuse,
  :func:`rths.rtloop.gate.stability_gate`).
- **Frozen** for an actuator the test hardly moves (predicted RMS under 1 % of the
  largest), during the ramp-up and ``settle_s`` after it, while an actuator's ``x_d`` RMS
  (EWMA, time constant ``memory_s / 10``) is below ``min_excitation`` × its predicted RMS —
  the at-rest table (valve underlap, seal friction) is not learned — and from the
  finishing ramp on.
- **Paused** for an actuator whose table cannot follow its command: while the envelope
  (time constant ``lost_tau_s``) of its filtered tracking error ``e`` passes ``lost_error``
  × its predicted RMS, and after it for ``lost_hold_s`` or :attr:`AdaptiveLaw.lost_hold_s`
  (two decay time constants of the slowest estimation band-pass, whose memory of the
  saturated error has then fallen to e⁻⁴ ≈ 2 % in power), whichever is longer. A
  valve at full opening (velocity saturation) lags its command by far more than any linear
  table (:mod:`rths.lab.capacity`); the least squares above models a linear table, and
  fed the saturated error it ran its estimates to the trust bounds within 0.25 s
  (``benchmarks/results/adaptive_comparison.txt``, plates-2-2). The applied coefficients
  hold; the guard below still watches. One event per episode.
- **Guard.** An envelope of ``x_d²`` (time constant ``guard_tau_s``) per actuator: past
  ``guard_fraction`` × the instability detector's limit, or grown by ``growth`` in RMS since
  the last checkpoint (every ``check_s``, base at least the predicted RMS; growth not on an
  actuator the law does not drive, whose x_d is noise: Y1 of ``benchmarks/bench_adaptive.py``
  at 0.002-0.004 mm reverted 6 of its 16 adaptive runs), adaptation
  freezes for ``hold_s`` and reverts to the last safe set (the candidate of the checkpoint
  before the last, i.e. a set the loop ran with for a whole interval without growth). The
  estimate restarts there at once; the applied coefficients move to it with a time
  constant of :data:`REVERT_S` (a jump of ``θ`` is a step of the command, a kick to the
  mode that is growing); after ``max_reverts`` it stays frozen. Each is an event in the
  run's record. (Reverting to the start instead when the last safe set is the applied one
  was tried and dropped: the guard also fires on a burst of the random drive — every case
  of ``benchmarks/bench_adaptive.py`` at 121 s, same seed — and the drift cases then lost
  their adaptation for the rest of the run, drift-all 1.86 dB at the in-phase rocking in
  ``tests/rtloop/test_adaptive_comparison.py``.)

The coefficients and the status are recorded per sample (``theta_<act>_<j>``, ``j < 3 +
2 n_bands``, ``adapt_status``, :func:`adaptive_channels`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from rths.io.config import AdaptationConfig
from rths.rtloop.kernel import ADAPT_EVENTS, ADAPT_STATUS, Adaptive, AdaptiveState, Schedule
from rths.transfer.mode_bands import (
    band_coefficients,
    estimation_bands,
    estimation_half_widths,
)
from rths.transfer.prefilter import (
    design_coefficients,
    prefilter_lowpass,
    prefilter_state_space,
    trust_region,
    trust_region_corners,
)

if TYPE_CHECKING:
    from collections.abc import Sequence

__all__ = [
    "REVERT_S",
    "AdaptiveLaw",
    "adaptive_channels",
    "adaptive_events",
    "build_adaptive_law",
    "coefficient_names",
    "coefficient_summary",
]


#: time constant (s) of the applied coefficients' move to a reverted set
REVERT_S = 0.1
#: smallest power of a mode band the estimator normalises by (× the predicted mean square:
#: a band under 1 % of the predicted RMS is not amplified further)
BAND_POWER_MIN = 1e-4


@dataclass(frozen=True)
class AdaptiveLaw:
    """The adaptive feedforward of one loop (SI; per actuator rows, coefficients in
    columns ``[θ₀, θ₁, θ₂, a₁, b₁, …, a_n, b_n]``; ``mode_hz`` the bands' centres, Hz)."""

    settings: AdaptationConfig
    fs: float
    reference_hz: float
    lowpass_hz: float
    theta0: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    predicted_rms: np.ndarray
    guard_rms: np.ndarray
    mode_hz: tuple[float, ...] = ()

    @property
    def d1(self) -> float:
        """``fs/ω_r``: the difference scale."""
        return self.fs / (2 * np.pi * self.reference_hz)

    @property
    def n_bands(self) -> int:
        """Mode bands per actuator."""
        return len(self.mode_hz)

    @property
    def design(self) -> np.ndarray:
        """The designed compensator's coefficients, ``(n_act, 3 + 2 n_bands)``."""
        return np.tile(design_coefficients(self.n_bands), (self.theta0.shape[0], 1))

    @property
    def bands(self) -> np.ndarray:
        """The mode bands' filters, ``(n_bands, 5)`` (:func:`rths.transfer.mode_bands.
        band_coefficients`)."""
        return band_coefficients(self.mode_hz, self.fs, self.settings.band_half_width)

    @property
    def estimation_half_widths(self) -> np.ndarray:
        """The estimation band-passes' relative half widths, ``(n_bands,)``
        (:func:`rths.transfer.mode_bands.estimation_half_widths`)."""
        s = self.settings
        return estimation_half_widths(self.mode_hz, s.band_half_width, s.estimation_width,
                                      s.estimation_floor_hz)  # fmt: skip

    @property
    def estimation_decay_s(self) -> np.ndarray:
        """Decay time constant (s) of each estimation band-pass's response, ``(n_bands,)``:
        ``−1 / (fs ln r)``, ``r`` the radius of the biquad's poles (about
        ``1 / (2π f_k w_k)``, ``w_k`` its relative half width)."""
        est = estimation_bands(self.mode_hz, self.fs, self.estimation_half_widths)
        radius = np.sqrt(np.abs(est[:, 4]))  # a2 = r² for complex poles
        return -1.0 / (self.fs * np.log(radius))

    @property
    def lost_hold_s(self) -> float:
        """How long (s) an actuator's adaptation stays paused after its table follows
        again (module notes): ``settings.lost_hold_s``, or two decay time constants of the
        slowest estimation band-pass if that is longer."""
        ring = 2.0 * float(np.max(self.estimation_decay_s)) if self.n_bands else 0.0
        return max(float(self.settings.lost_hold_s), ring)

    @property
    def driven(self) -> np.ndarray:
        """Actuators the law adapts: predicted RMS at least 1 % of the largest."""
        return self.predicted_rms >= 0.01 * self.predicted_rms.max()

    def narrowed(self, factor: float | np.ndarray) -> AdaptiveLaw:
        """The same law with the trust region narrowed about the design by ``factor``
        (0 < factor ≤ 1): one number for every actuator, or one per actuator row,
        ``(n_act,)`` — row ``i``'s bounds become ``design ± factor[i] × (bound − design)``
        (what the gate's narrowing by actuator group needs, :mod:`rths.rtloop.gate`)."""
        na = self.theta0.shape[0]
        f = np.asarray(factor, dtype=float)
        if f.ndim > 1 or (f.ndim == 1 and f.shape != (na,)):
            raise ValueError(f"narrowing factor: one number or {na} (one per actuator), "
                             f"got shape {f.shape}")  # fmt: skip
        if not np.all((f > 0) & (f <= 1)):
            raise ValueError(f"narrowing factors must be in (0, 1], got {f}")
        f = np.broadcast_to(f, (na,))[:, None]
        design = self.design
        lo = design - f * (design - self.lo)
        hi = design + f * (self.hi - design)
        return replace(self, lo=lo, hi=hi, theta0=np.clip(self.theta0, lo, hi))

    def corners(self) -> list[np.ndarray]:
        """The trust region's corners the gate judges
        (:func:`rths.transfer.prefilter.trust_region_corners`)."""
        return trust_region_corners(self.lo, self.hi)

    @property
    def lp(self) -> np.ndarray:
        """The low-pass ``L`` of the differences and the estimation (kernel layout)."""
        return prefilter_lowpass(self.lowpass_hz, self.fs)

    def prefilter(self, theta=None):
        """``Θ(z)`` as a discrete state space (m → m) at ``theta`` (default the start)."""
        th = self.theta0 if theta is None else theta
        return prefilter_state_space(th, self.d1, self.lp, self.fs, self.bands)

    def params(self, schedule: Schedule) -> Adaptive:
        """The kernel's bundle for a run with ``schedule``."""
        s, fs = self.settings, self.fs
        lp = self.lp
        ref = np.maximum(self.predicted_rms, 1e-9)
        n_c = self.theta0.shape[1]
        bands = self.bands
        out_bands = np.zeros((bands.shape[0], 6))  # [b0, b1 = 0, b2, a1, a2, c]
        out_bands[:, [0, 2, 3, 4, 5]] = bands
        est = estimation_bands(self.mode_hz, fs, self.estimation_half_widths)
        rate = np.concatenate([s.rate_per_s, np.tile(s.band_rate_per_s, self.n_bands)])
        return Adaptive(
            on=1,
            theta0=np.ascontiguousarray(self.theta0, dtype=float),
            lo=np.ascontiguousarray(self.lo, dtype=float),
            hi=np.ascontiguousarray(self.hi, dtype=float),
            rate=np.ascontiguousarray(rate, dtype=float) / fs,
            follow=float(1.0 - np.exp(-1.0 / (s.follow_s * fs))),
            lam=float(1.0 - 1.0 / (s.memory_s * fs)),
            p0=float(1.0 / (s.prior_s * fs)),
            p_max=float(n_c / (s.prior_s * fs)),
            d1=float(self.d1),
            lp=np.ascontiguousarray(lp),
            scale=np.ascontiguousarray(1.0 / ref),
            ex_alpha=float(np.exp(-10.0 / (s.memory_s * fs))),
            # an actuator the test hardly moves (under 1 % of the most driven) never adapts
            ex_min=np.ascontiguousarray(np.where(self.driven, s.min_excitation * ref, np.inf)),
            g_alpha=float(np.exp(-1.0 / (s.guard_tau_s * fs))),
            guard=np.ascontiguousarray(self.guard_rms, dtype=float),
            ref=np.ascontiguousarray(ref),
            growth=float(s.growth),
            n_start=int(schedule.n_up + round(s.settle_s * fs)),
            n_check=max(1, round(s.check_s * fs)),
            n_hold=round(s.hold_s * fs),
            max_reverts=int(s.max_reverts),
            revert_follow=float(1.0 - np.exp(-1.0 / (REVERT_S * fs))),
            bands=np.ascontiguousarray(out_bands),
            ebands=np.ascontiguousarray(est),
            w_broad=float(s.broadband_share),
            pw_min=BAND_POWER_MIN,
            s_alpha=float(np.exp(-1.0 / (s.lost_tau_s * fs))),
            s_level=float(s.lost_error),
            s_hold=round(self.lost_hold_s * fs),
        )


def build_adaptive_law(
    settings: AdaptationConfig,
    *,
    fs: float,
    band_hz: tuple[float, float],
    predicted_rms: np.ndarray,
    detector_limit: float | np.ndarray,
    theta0: np.ndarray | None = None,
    mode_hz: Sequence[float] = (),
) -> AdaptiveLaw:
    """The adaptive law of a loop at ``fs`` tracking ``band_hz`` (its top sets the default
    reference and low-pass frequencies), with the actuators' predicted RMS and the
    instability detector's limits (m); ``mode_hz`` the resonances the plan predicts (Hz:
    the mode bands' centres, with ``settings.mode_bands``; those whose band would leave the
    tracking band are left out); ``theta0`` (n_act, 3 + 2 n_bands) a start other than the
    design (for tests of the guard)."""
    pred = np.asarray(predicted_rms, dtype=float).ravel()
    na = pred.size
    top = float(band_hz[1])
    ref_hz = settings.reference_hz or 0.5 * top
    lp_hz = settings.lowpass_hz or 2.0 * top
    prefilter_lowpass(lp_hz, fs)  # refuses a cutoff the loop rate cannot hold
    w = settings.band_half_width
    modes = tuple(sorted(float(f) for f in mode_hz if 0 < f and f * (1 + w) <= top)) \
        if settings.mode_bands else ()  # fmt: skip
    band_coefficients(modes, fs, w)  # refuses bands the loop rate cannot hold
    estimation_bands(modes, fs, estimation_half_widths(
        modes, w, settings.estimation_width, settings.estimation_floor_hz))  # fmt: skip
    n_b = len(modes)
    design = np.tile(design_coefficients(n_b), (na, 1))
    tg, lag, lead = settings.band_trust
    below = np.concatenate([settings.trust_below, np.tile([tg, lag], n_b)])
    above = np.concatenate([settings.trust_above, np.tile([tg, lead], n_b)])
    lo, hi = trust_region(design, below, above)
    th0 = design if theta0 is None else np.array(theta0, dtype=float).reshape(na, 3 + 2 * n_b)
    guard = settings.guard_fraction * np.asarray(detector_limit, dtype=float).ravel()
    return AdaptiveLaw(settings, float(fs), float(ref_hz), float(lp_hz), th0, lo, hi, pred,
                       guard, modes)  # fmt: skip


def coefficient_names(n_bands: int) -> list[str]:
    """What each coefficient of a law with ``n_bands`` mode bands is."""
    names = ["gain", "lead (difference scale fs/ω_r)", "curvature (scale (fs/ω_r)²)"]
    for k in range(n_bands):
        names += [f"mode band {k + 1}: gain", f"mode band {k + 1}: phase lead (rad)"]
    return names


def adaptive_channels(actuators: Sequence[str], n_bands: int = 0) -> list[tuple[str, str, str]]:
    """(name, unit, description) of the adaptive loop's extra record columns, in the
    kernel's order (after the lateness): ``theta_<act>_<j>`` for ``j < 3 + 2 n_bands``."""
    what = coefficient_names(n_bands)
    ch = [
        (f"theta_{a}_{j}", "", f"adaptive coefficient θ{j}: {what[j]}")
        for a in actuators
        for j in range(len(what))
    ]
    status = ", ".join(f"{k} {v}" for k, v in ADAPT_STATUS.items())
    ch.append(("adapt_status", "", status))
    return ch


def adaptive_events(
    ad: AdaptiveState, fs: float, actuators: Sequence[str], start: int = 0
) -> list[tuple]:
    """Events the step left in ``ad`` from number ``start``: ``(time_s, kind, text,
    channel)`` (kinds ``adapt_start``, ``adapt_revert``, ``adapt_frozen``,
    ``adapt_trust``)."""
    kinds = {1: "adapt_start", 2: "adapt_revert", 3: "adapt_frozen", 4: "adapt_trust",
             5: "adapt_lost"}  # fmt: skip
    n = min(int(ad.ast[3]), ad.events.shape[0])
    out = []
    for k, kind, act, value in ad.events[start:n]:
        kind, act = int(kind), int(act)
        channel = f"cmd_{actuators[act]}" if 0 <= act < len(actuators) else ""
        text = ADAPT_EVENTS[kind]
        if kind == 2:
            text += f" (envelope {value:.2f} × its trigger)"
        elif kind == 5:
            text += f" (tracking error {value:.2f} × its limit)"
        elif kind == 3:
            text += f" ({int(value)} reverts)"
        elif kind == 4:
            text += f" (θ{int(value)})"
        out.append((float(k) / fs, kinds[kind], text, channel))
    if int(ad.ast[3]) > ad.events.shape[0] and start <= ad.events.shape[0] < n + 1:
        out.append((float(ad.events[-1, 0]) / fs, "adapt_events_lost",
                    f"{int(ad.ast[3]) - ad.events.shape[0]} further adaptation events not kept",
                    ""))  # fmt: skip
    return out


def coefficient_summary(law: AdaptiveLaw, theta: np.ndarray, actuators: Sequence[str]) -> dict:
    """Final coefficients, how far they moved from the start and the actuator's trust
    region (``trust_lo``, ``trust_hi``), per actuator; ``theta`` the recorded coefficients
    ``(n_samples, n_act, 3 + 2 n_bands)`` of the run."""
    th = np.asarray(theta, dtype=float)
    out = {}
    for i, a in enumerate(actuators):
        final = th[-1, i]
        dev = th[:, i] - law.theta0[i]
        moved = th[-1, i] - law.theta0[i]
        # the share of the trust region on the side it moved to
        width = np.where(moved >= 0, law.hi[i] - law.theta0[i], law.theta0[i] - law.lo[i])
        out[a] = {
            "initial": law.theta0[i].tolist(),
            "final": final.tolist(),
            "moved": (final - law.theta0[i]).tolist(),
            "max_moved": np.max(np.abs(dev), axis=0).tolist(),
            "moved_of_trust": (np.abs(final - law.theta0[i]) / width).tolist(),
            # the actuator's own trust region (the gate may narrow it by actuator group)
            "trust_lo": law.lo[i].tolist(),
            "trust_hi": law.hi[i].tolist(),
        }
    return out
