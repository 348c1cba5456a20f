"""Post-processing of an RTHS run: compare with the full-system reference, TPHS and Darby.

The reference is the *full-system test* on the same simulated hardware (equipment on the
physical support structure, :func:`rths.lab.reference.full_system_test`) driven with the
very stage displacement the RTHS run used (its recorded ``stage`` channel, ramps included),
so both estimates share the same random excitation and their difference is the method's
error, not sampling noise. TPHS and Darby are the frequency-domain predictions of the same
models, scaled by the drive's measured PSD.

All PSDs are one-sided Welch estimates (Hann, 50 % overlap) of the *total lateral* ground
force under the support isolators (the sum of the exciter-direction components), in N²/Hz,
over the steady window: from ``settle_s`` after the ramp-up to the start of the ramp-down.
Resonance frequencies and levels are read from the H1 transmissibility (ground force per
stage displacement) times the drive's nominal PSD — the PSD the drive would give, without the Welch
noise that moves the peak of a broad resonance on a raw spectrum; the RMS error over the
band uses the raw PSDs. The levels (dB) are the peak line's (:func:`peak_near`); the
frequency error is judged by the single-mode fit of the complex transmissibility where the
reference's peak has a half-power band inside the fit's ±10 % window, by the peak line
elsewhere (:func:`rths.analysis.resonance_reading.read_resonance_frequency`, Ewins 2000
§4.3–4.4: the line does not resolve 0.5 % on a flat top), with the reading used and the fit's
uncertainty; the line readings are kept beside it.

Above the band (:func:`above_band_measurement`): per actuator the RMS of the command and of
the LVDT above the band the table must track (:func:`rths.transfer.above_band.tracking_band`:
up to the larger of the test band's edge and the exciter's cutoff) over their RMS in it, on
the same steady window
(:func:`rths.transfer.above_band.measured_above_band`), judged against the high-frequency
policy (``[compensation] max_above_band_ratio``) for the actuators the test moves — the
measurement the policy predicted when the compensator was designed (the source's
figure 8.11).

In-run evidence (:func:`in_loop_transfer`, :func:`tracking_prediction`): the tracking the
table actually had during the run, per actuator from the record with the stage drive as
instrument (unbiased by the feedback's correlation of ``x_d`` with the LVDT noise), and the
TPHS prediction of the run's resonance errors with it (``pred_with_measured_ahat_err_db``):
when it matches the run's error, the error came from the tracking; when it does not, from
elsewhere (the loop, the models). The prediction is read like the run: the TPHS loop with
the measured ``Â`` is driven by the recorded stage drive
(:func:`rths.analysis.drive_response.drive_response`) and its ground force goes into the
same H1 estimate as the run and the reference, on the same window. (Read from the FRF at
the Welch lines instead, it is not comparable with an estimate: a mode narrower than the
lines is smeared by the Hann window and scattered by the estimator, +3.5 … +9.5 dB at the
1.6 Hz mode of the example where the run is right.) With ``Â = I`` the same path is the
full-system reference to 0.01 dB. Fixed and adaptive runs alike; an adaptive run adds its
coefficients (:func:`adaptive_summary`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from rths.analysis.modes import plane_modes
from rths.analysis.planning import blwn_psd, lateral_sum
from rths.analysis.resonance_reading import read_resonance_frequency
from rths.analysis.run_window import MIN_WINDOW_SAMPLES, comparison_nperseg, search_half_width
from rths.analysis.substructuring import darby, tphs
from rths.errors import DataError, ModelError
from rths.io.records import RunRecord, read_run
from rths.models.substructures import coupled_ground_force, substructure_frfs
from rths.signals.frf import estimate_frf
from rths.signals.spectral import auto_psd
from rths.transfer.above_band import tracking_band

if TYPE_CHECKING:
    from collections.abc import Callable, Sequence

    from rths.rtloop.session import RTHSSession, RunResult
    from rths.rtloop.setup import LoopSetup

__all__ = [
    "MIN_DRIVE_SHARE",
    "RunComparison",
    "above_band_measurement",
    "actuator_tracking",
    "adaptive_summary",
    "compare_run",
    "frequency_error_text",
    "in_loop_transfer",
    "peak_near",
    "tracking_prediction",
]


def _db(x):
    return 10 * np.log10(np.maximum(np.asarray(x, dtype=float), 1e-300))


def frequency_error_text(r: dict, prefix: str = "f_err") -> str:
    """A resonance's judged frequency error as text: ``"+0.12 ± 0.08 % (fit)"`` or
    ``"-0.40 % (line)"``; ``prefix``: ``"f_err"`` (the run) or ``"f_err_pred_with_measured_
    ahat"`` (the in-run prediction). Empty when the resonance has no such error."""
    err = r.get(f"{prefix}_pct")
    if err is None:
        return ""
    std = r.get(f"{prefix}_std_pct")
    reading = r.get("f_reading" if prefix == "f_err" else
                    prefix.replace("f_err_", "f_") + "_reading")  # fmt: skip
    sigma = "" if std is None else f" ± {std:.2f}"
    return f"{err:+.2f}{sigma} %" + (f" ({reading})" if reading else "")


def peak_near(freq: np.ndarray, psd: np.ndarray, f0: float, rel: float = 0.05):
    """Peak ``(f, value)`` of ``psd`` within ``f0·(1 ± rel)`` (at least ±1.5 lines), refined
    by a parabola in dB."""
    half = search_half_width(f0, freq[1] - freq[0], rel)  # at least the nearest lines
    sel = np.flatnonzero((freq >= f0 - half) & (freq <= f0 + half))
    if sel.size == 0:
        raise DataError(f"no spectral lines near {f0:.3f} Hz (resolution too coarse)")
    i = sel[np.argmax(psd[sel])]
    y = _db(psd)
    if 0 < i < len(psd) - 1:
        den = y[i - 1] - 2 * y[i] + y[i + 1]
        d = 0.5 * (y[i - 1] - y[i + 1]) / den if den != 0 else 0.0
        d = float(np.clip(d, -1, 1))
        f = freq[i] + d * (freq[1] - freq[0])
        peak = y[i] - 0.25 * (y[i - 1] - y[i + 1]) * d
        return float(f), float(10 ** (peak / 10))
    return float(freq[i]), float(psd[i])


@dataclass(frozen=True, eq=False)
class RunComparison:
    """Ground-force spectra of a run and its references, and the errors.

    Attributes
    ----------
    freq : (n,) Hz
    psd_rths, psd_reference, psd_tphs, psd_darby, psd_coupled : (n,) N²/Hz
    psd_test_coupling : (n,) N²/Hz, TPHS restricted to the directions the test couples
        (equal to ``psd_tphs`` for the 6-DOF table, lateral only for the uniaxial one)
    resonances : list of dict ``{"shape", "f_model_hz", "f_ref_hz", "f_rths_hz",
        "f_err_pct", "f_err_std_pct", "f_reading", "f_reading_why", "f_ref_line_hz",
        "f_rths_line_hz", "f_err_line_pct", "err_db", "darby_err_db", "tphs_err_db",
        "f_coupling_pred_hz", "err_vs_coupling_pred_db", "pred_with_measured_ahat_err_db",
        …}``; ``f_ref_hz``, ``f_rths_hz``, ``f_err_pct`` are the judged reading
        (``f_reading``: ``"fit"`` or ``"line"``, :func:`rths.analysis.resonance_reading.
        read_resonance_frequency`; ``f_err_std_pct`` its σ, None for the line), the
        ``*_line_*`` the peak line's (:func:`peak_near`), which also reads every dB; the
        ``coupling_pred`` entries compare the run with what its own
        coupling predicts, which isolates the transfer system's error from the error of
        coupling fewer directions; ``pred_with_measured_ahat_err_db`` (with
        ``f_pred_with_measured_ahat_hz``, ``f_err_pred_with_measured_ahat_pct``, judged
        the same way: ``…_std_pct``, ``f_pred_with_measured_ahat_reading``, ``…_line_…``)
        is the TPHS prediction with the transfer system measured in the run
        (:func:`tracking_prediction`, read with the run's estimator), so when it matches
        ``err_db`` the run's error is the tracking's
    rms_err_db : RMS over the band of ``10 log10(psd_rths / psd_reference)``
    band_hz : the band of ``rms_err_db``
    window_s : (start, end) of the analysed window
    tracking : per-actuator tracking metrics of the run
    above_band : per actuator ``{"command_ratio", "lvdt_ratio", "judged"}``
        (:func:`above_band_measurement`)
    above_band_policy : ``{"max_ratio", "band_hi_hz", "met", "judged"}``
    """

    freq: np.ndarray
    psd_rths: np.ndarray
    psd_reference: np.ndarray
    psd_tphs: np.ndarray
    psd_darby: np.ndarray
    psd_coupled: np.ndarray
    psd_test_coupling: np.ndarray
    resonances: list[dict]
    rms_err_db: float
    band_hz: tuple[float, float]
    window_s: tuple[float, float]
    nperseg: int
    tracking: dict = field(default_factory=dict)
    above_band: dict = field(default_factory=dict)
    above_band_policy: dict = field(default_factory=dict)
    coupling: str = "6dof"
    rms_err_vs_coupling_pred_db: float | None = None

    @property
    def judged_against(self) -> str:
        """What the run is judged against first: the full system for a 6-DOF test; the
        TPHS prediction of its own (lateral-only) coupling for a uniaxial one, whose table
        cannot follow the support's rocking (the full system then shows what it misses)."""
        if self.coupling == "lateral":
            return "TPHS of the test's own (lateral-only) coupling"
        return "full system"

    def summary(self) -> dict:
        return {
            "judged_against": self.judged_against,
            "resonances": self.resonances,
            "rms_err_db": self.rms_err_db,
            "rms_err_vs_coupling_pred_db": self.rms_err_vs_coupling_pred_db,
            "band_hz": list(self.band_hz),
            "window_s": list(self.window_s),
            "nperseg": self.nperseg,
            "resolution_hz": float(self.freq[1] - self.freq[0]),
            "tracking": self.tracking,
            "above_band": self.above_band,
            "above_band_policy": self.above_band_policy,
        }


def _lateral_total(record: RunRecord, prefix: str, n_ground: int, direction) -> np.ndarray:
    axes = "xyz"
    total = np.zeros(record.n_samples)
    for i in range(n_ground):
        for a, w in zip(axes, direction, strict=True):
            if w != 0:
                total += w * record.channel(f"{prefix}G{i + 1}{a}")
    return total


def _tracking(record: RunRecord, actuators, sl: slice, fs: float) -> dict:
    try:
        from rths.analysis.tracking import time_domain_metrics
    except ImportError:  # pragma: no cover - tracking metrics arrive with the compensation
        time_domain_metrics = None
    out = {}
    for a in actuators:
        xt = record.channel(f"xd_{a}")[sl]
        xm = record.channel(f"lvdt_{a}")[sl]
        if np.std(xt) == 0:
            continue
        if time_domain_metrics is not None:
            m = time_domain_metrics(xt, xm, fs)
            out[a] = m if isinstance(m, dict) else m.as_dict()
        else:
            out[a] = {
                "nrmse_pct": float(100 * np.std(xm - xt) / np.std(xt)),
                "peak_err_pct": float(100 * np.max(np.abs(xm - xt)) / np.max(np.abs(xt))),
            }
    return out


def above_band_measurement(
    record: RunRecord, actuators: Sequence[str], sl: slice, band_hi: float, max_ratio: float
) -> tuple[dict, dict]:
    """Measured above-band ratios of a run's commands and LVDTs (module notes).

    Returns ``(per_actuator, policy)``: ``{name: {"command_ratio", "lvdt_ratio", "judged"}}``
    and ``{"max_ratio", "band_hi_hz", "met", "judged"}`` (``met`` over the judged
    actuators: those whose desired in-band RMS is at least 1 % of the largest).
    """
    from rths.transfer.above_band import driven, measured_above_band

    fs = record.fs
    sig = {}
    for a in actuators:
        for kind in ("cmd", "lvdt", "xd"):
            sig[f"{kind}_{a}"] = record.channel(f"{kind}_{a}")[sl]
    m = measured_above_band(sig, fs, band_hi)
    judged = driven([m[f"xd_{a}"]["in_band_rms"] for a in actuators])
    per = {
        a: {
            "command_ratio": m[f"cmd_{a}"]["ratio"],
            "lvdt_ratio": m[f"lvdt_{a}"]["ratio"],
            "judged": bool(j),
        }
        for a, j in zip(actuators, judged, strict=True)
    }
    met = all(
        p["command_ratio"] <= max_ratio and p["lvdt_ratio"] <= max_ratio
        for p in per.values()
        if p["judged"]
    )
    policy = {
        "max_ratio": float(max_ratio),
        "band_hi_hz": float(band_hi),
        "met": bool(met),
        "judged": [a for a, p in per.items() if p["judged"]],
    }
    return per, policy


def actuator_tracking(
    record: RunRecord, setup: LoopSetup, sl: slice, nperseg: int
) -> tuple[np.ndarray, np.ndarray]:
    """The tracking each actuator had during the run, ``(freq, Â_act)`` with ``Â_act``
    ``(n_freq, n_act)``: ``S_{s,x_m,i} / S_{s,x_d,i}`` with the stage drive as instrument
    (:func:`in_loop_transfer`); an actuator the test does not move keeps ``Â_i = 1``."""
    fs = record.fs
    n_act = setup.n_act
    stage = record.channel("stage")[sl]
    xd = np.column_stack([record.channel(f"xd_{a}")[sl] for a in setup.actuators])
    xm = np.column_stack([record.channel(f"lvdt_{a}")[sl] for a in setup.actuators])
    if np.std(stage) == 0:
        raise DataError("the run has no stage drive to estimate its tracking with")
    est = estimate_frf(stage, np.column_stack([xd, xm]), fs, nperseg=nperseg)
    freq = est.freq
    h_d, h_m = est.H[:, :n_act, 0], est.H[:, n_act:, 0]
    diag = np.ones((freq.size, n_act), complex)
    sd = np.std(xd, axis=0)
    moved = sd > 1e-3 * sd.max()  # not driven in this test (e.g. Y1 of an x excitation)
    if not moved.any():
        raise DataError("the run drove no actuator: there is no transfer system to estimate")
    diag[:, moved] = h_m[:, moved] / h_d[:, moved]
    return freq, diag


def _to_pose(setup: LoopSetup, diag: np.ndarray) -> np.ndarray:
    """``M⁻¹ diag(Â_act) M`` (``M = J G_q``) for a stack ``(n_freq, n_act)``."""
    M = setup.J @ setup.Gq  # (n_act, r) pose → actuator lengths
    return np.einsum("ij,fj,jk->fik", np.linalg.pinv(M), diag, M)


def in_loop_transfer(record: RunRecord, setup: LoopSetup, sl: slice, nperseg: int):
    """The transfer system as the run saw it, ``(freq, Â_pose)``.

    Per actuator the ratio of the measured and the desired displacement's cross-spectra
    with the stage drive, ``Â_i = S_{s,x_m,i} / S_{s,x_d,i}`` (the drive as instrument: it is
    known and uncorrelated with the converter noise, so the estimate is unbiased where the
    feedback ``K`` correlates ``x_d`` with the LVDT noise near the coupled modes and a plain
    ``S_{x_d,x_m}/S_{x_d,x_d}`` is not; the desired motions of a test are correlated, so a
    MIMO estimate is ill-posed; the table's actuators are uncoupled, Franco 2016, §2.4.2),
    mapped to the loop's pose coordinates through the kinematics:
    ``Â_pose = M⁻¹ diag(Â_act) M`` with ``M = J G_q``. An actuator the test does not move
    keeps ``Â_i = 1``.
    """
    freq, diag = actuator_tracking(record, setup, sl, nperseg)
    return freq, _to_pose(setup, diag)


#: Lines whose stage-drive PSD is below this share of its in-band median carry no tracking
#: estimate (the measured Â is held from the nearest excited line there).
MIN_DRIVE_SHARE = 1e-3


def tracking_prediction(
    session: RTHSSession,
    record: RunRecord,
    sl: slice,
    nperseg: int,
    *,
    coordinates: str | None = None,
    corrections: Sequence[Callable[[np.ndarray], np.ndarray]] | None = None,
) -> np.ndarray:
    """The total lateral ground force the TPHS loop predicts with the run's own tracking,
    as a record sample for sample with the run's (N).

    Each actuator's tracking of :func:`actuator_tracking` on the window ``sl`` (interpolated
    between the lines the stage drive excites, PSD ≥ :data:`MIN_DRIVE_SHARE` of its in-band
    median, and held beyond them), mapped to the loop's pose (:func:`in_loop_transfer`),
    closes ``F_r = (I + P Â N)⁻¹ P_i F_i`` of the test's coordinates (``coordinates``:
    ``"6dof"`` or ``"lateral"``, default the system's coupling), and the recorded stage
    drive, from the record's first sample, is filtered through the ground force per unit
    stage displacement (:func:`rths.analysis.drive_response.drive_response`, evaluated up to
    twice the band the table tracks). Read with the run's estimator on the run's window, its
    resonances are what the tracking alone makes of the test (module notes); with ``Â = I``
    the same path reproduces the full-system reference.

    ``corrections`` asks what the run would have given with other tracking: each is a
    callable ``c(freq) → (n_freq, n_act)`` multiplying every actuator's measured tracking
    (e.g. an adaptive pre-filter ``Θ`` at other coefficients); the result is then ``(N, k)``,
    one column per correction.
    """
    from rths.analysis.drive_response import drive_response, interpolate_stack

    system = session.system
    fs = record.fs
    coords = coordinates or ("lateral" if system.coupling == "lateral" else "6dof")
    fa, diag = actuator_tracking(record, session.setup, sl, nperseg)
    stage = record.channel("stage")
    _, p_drive = auto_psd(stage[sl], fs, nperseg=nperseg)
    lo, hi = tracking_band(system)
    inside = (fa >= lo) & (fa <= hi)
    valid = (fa > 0) & (p_drive[:, 0] >= MIN_DRIVE_SHARE * np.median(p_drive[inside, 0]))
    S_g = lateral_sum(system, system.support_isolators.n)

    def ground_force(freq: np.ndarray) -> np.ndarray:
        fr = substructure_frfs(system, freq, coords)
        d = interpolate_stack(fa, diag, freq, valid)
        cols = [None] if corrections is None else corrections
        out = [
            (S_g @ tphs(fr.P, fr.N, fr.Pi, fr.O, A_hat=_to_pose(
                session.setup, d if c is None else d * c(freq))).output)[:, 0, 0]
            for c in cols
        ]  # fmt: skip
        return out[0] if corrections is None else np.column_stack(out)

    return drive_response(stage, fs, ground_force, f_max=min(2 * hi, fs / 2))


def adaptive_summary(record: RunRecord, setup: LoopSetup) -> dict:
    """An adaptive run's coefficients (start, final, how far they moved, of the trust
    region) per actuator and its adaptation events (:mod:`rths.rtloop.adaptive`)."""
    from rths.rtloop.adaptive import coefficient_summary

    acts = setup.actuators
    n_c = setup.adaptive.theta0.shape[1]
    th = np.stack(
        [np.column_stack([record.channel(f"theta_{a}_{j}") for j in range(n_c)]) for a in acts],
        axis=1,
    )  # (n_samples, n_act, 3 + 2 n_bands)
    events = [e for e in record.events if e["kind"].startswith("adapt")]
    status = record.channel("adapt_status")
    law = setup.adaptive
    return {
        "coefficients": coefficient_summary(law, th, acts),
        "events": events,
        "reverts": sum(e["kind"] == "adapt_revert" for e in events),
        "adapting_fraction": float(np.mean(status == 1)) if status.size else 0.0,
        "reference_hz": law.reference_hz,
        "mode_hz": list(law.mode_hz),
        "lowpass_hz": law.lowpass_hz,
        # per actuator: the gate narrows the region by actuator group (rths.rtloop.gate)
        "trust_lo": {a: law.lo[i].tolist() for i, a in enumerate(acts)},
        "trust_hi": {a: law.hi[i].tolist() for i, a in enumerate(acts)},
    }


def compare_run(
    session: RTHSSession,
    result: RunResult,
    *,
    nperseg: int | None = None,
    reference_substeps: int | None = None,
) -> RunComparison:
    """Compare a finished, non-aborted run with the full-system test and the predictions.

    Parameters
    ----------
    session : rths.rtloop.session.RTHSSession
    result : rths.rtloop.session.RunResult
    nperseg : int, optional
        Welch segment; default the largest power of two with ≥ 4 segments, at most 2¹⁶
        (:func:`rths.analysis.run_window.comparison_nperseg`).
    reference_substeps : int, optional
        RK4 sub-steps of the full-system simulation (default: the lab's).
    """
    from rths.lab.reference import full_system_test

    if result.outcome.aborted:
        raise DataError(
            f"the run aborted ({result.outcome.abort_reason}); there is no steady window to "
            "compare",
            where=str(result.record),
        )
    system = session.system
    cfg = session.config
    fs = session.setup.fs
    record = read_run(result.record)
    i0 = result.n_up + round(cfg.run.settle_s * fs)
    i1 = min(result.n_end, record.n_samples)
    if i1 - i0 < MIN_WINDOW_SAMPLES:  # rths.rtloop.preflight refuses such a run before it
        raise DataError(
            f"steady window too short ({(i1 - i0) / fs:.1f} s)", hint="run longer or settle less"
        )
    sl = slice(i0, i1)
    n = i1 - i0
    if nperseg is None:
        nperseg = comparison_nperseg(n)
    d = np.asarray(system.exciter.direction)
    ng = system.support_isolators.n
    g_rths = _lateral_total(record, "num_", ng, d)[sl]
    stage = record.channel("stage")
    substeps = reference_substeps or getattr(session.backend, "substeps", 2)
    ref = full_system_test(system, fs=fs, drive=stage, substeps=substeps)
    g_ref = ref.forces[sl] @ lateral_sum(system, ng)[0]
    f, P = auto_psd(np.column_stack([g_rths, g_ref, stage[sl]]), fs, nperseg=nperseg)
    p_rths, p_ref, p_drive = P[:, 0], P[:, 1], P[:, 2]
    # predictions of the same models, scaled by the measured drive spectrum
    fr = substructure_frfs(system, f, "points")
    S_g = lateral_sum(system, ng)
    p_tphs = np.abs((S_g @ tphs(fr.P, fr.N, fr.Pi, fr.O).output)[:, 0, 0]) ** 2 * p_drive
    p_darby = np.abs((S_g @ darby(fr.O, fr.Pi))[:, 0, 0]) ** 2 * p_drive
    p_cpl = np.abs((S_g @ coupled_ground_force(system, f))[:, 0, 0]) ** 2 * p_drive
    # what the test's own coupling (e.g. lateral only) predicts with perfect tracking
    coords = "lateral" if system.coupling == "lateral" else "6dof"
    ft = substructure_frfs(system, f, coords)
    p_test = np.abs((S_g @ tphs(ft.P, ft.N, ft.Pi, ft.O).output)[:, 0, 0]) ** 2 * p_drive
    lo, hi = system.band_hz
    # what the models predict with the transfer system the run actually had (the in-run
    # evidence): the TPHS loop with the measured Â driven by the recorded stage drive, so
    # that it goes through the same estimator as the run and its reference below
    try:
        g_pred = tracking_prediction(session, record, sl, nperseg, coordinates=coords)
    except (DataError, ModelError):  # no stage drive, nothing moved, a singular loop
        g_pred = None
    # resonances from the transmissibility (ground force per stage displacement, H1): the
    # drive is the same for both, so peak ratios equal PSD ratios, without the Welch noise
    # that makes the peak of a broad resonance wander on a raw PSD
    outs = [g_rths, g_ref] + ([] if g_pred is None else [g_pred[sl]])
    est = estimate_frf(stage[sl], np.column_stack(outs), fs, nperseg=nperseg)
    ex = system.exciter
    smooth_drive = blwn_psd(f, ex.rms, ex.cutoff_hz, ex.order)
    t_rths = np.abs(est.H[:, 0, 0]) ** 2 * smooth_drive
    t_ref = np.abs(est.H[:, 1, 0]) ** 2 * smooth_drive
    t_pred = None if g_pred is None else np.abs(est.H[:, 2, 0]) ** 2 * smooth_drive
    resonances = []
    t_test = p_test / p_drive * smooth_drive
    for m in plane_modes(system, hi):
        f_ref, v_ref = peak_near(f, t_ref, m.freq_hz)
        # the run's peak is looked for where its own coupling puts the mode: a test that
        # couples part of the interface (lateral only) can move it well away from the
        # full system's; a 6-DOF test's own coupling is the full system's, and a ±20 %
        # search would take a taller neighbour for a weak mode (cg-low of
        # benchmarks/bench_adaptive.py read its 7.1 Hz rocking at the 5.4 Hz lateral peak)
        f_tc, v_tc = peak_near(f, t_test, m.freq_hz, rel=0.2 if coords == "lateral" else 0.05)
        f_rt, v_rt = peak_near(f, t_rths, f_tc, rel=0.05)
        k = int(np.argmin(np.abs(f - f_ref)))
        # the frequency judged by the fit where the reference's peak has a half-power band
        # in the fit's window, by the line elsewhere (rths.analysis.resonance_reading); the dB
        # errors stay the peak line's
        rd = read_resonance_frequency(f, est.H[:, 0, 0], est.H[:, 1, 0], f_rt, f_ref)
        resonances.append(
            {
                "shape": m.shape,
                "f_model_hz": m.freq_hz,
                "f_ref_hz": rd.f_ref_hz,
                "f_rths_hz": rd.f_run_hz,
                "f_err_pct": rd.err_pct,
                "f_err_std_pct": rd.err_std_pct,
                "f_reading": rd.reading,
                "f_reading_why": rd.why,
                "f_ref_line_hz": f_ref,
                "f_rths_line_hz": f_rt,
                "f_err_line_pct": 100 * (f_rt - f_ref) / f_ref,
                "err_db": float(_db(v_rt) - _db(v_ref)),
                "darby_err_db": float(_db(p_darby[k]) - _db(v_ref)),
                "tphs_err_db": float(_db(p_tphs[k]) - _db(p_ref[k])),
                "f_coupling_pred_hz": f_tc,
                "err_vs_coupling_pred_db": float(_db(v_rt) - _db(v_tc)),
            }
        )
        if t_pred is not None:
            f_pr, v_pr = peak_near(f, t_pred, f_tc, rel=0.05)
            rp = read_resonance_frequency(f, est.H[:, 2, 0], est.H[:, 1, 0], f_pr, f_ref)
            resonances[-1] |= {
                "f_pred_with_measured_ahat_hz": rp.f_run_hz,
                "f_err_pred_with_measured_ahat_pct": rp.err_pct,
                "f_err_pred_with_measured_ahat_std_pct": rp.err_std_pct,
                "f_pred_with_measured_ahat_reading": rp.reading,
                "f_pred_with_measured_ahat_line_hz": f_pr,
                "f_err_pred_with_measured_ahat_line_pct": 100 * (f_pr - f_ref) / f_ref,
                "pred_with_measured_ahat_err_db": float(_db(v_pr) - _db(v_ref)),
            }
    band = (f >= lo) & (f <= hi)
    rms = float(np.sqrt(np.mean((_db(p_rths[band]) - _db(p_ref[band])) ** 2)))
    rms_own = float(np.sqrt(np.mean((_db(p_rths[band]) - _db(p_test[band])) ** 2)))
    tracking = _tracking(record, session.setup.actuators, sl, fs)
    above, above_policy = above_band_measurement(
        record, session.setup.actuators, sl, tracking_band(system)[1],
        cfg.compensation.max_above_band_ratio,
    )  # fmt: skip
    return RunComparison(
        f, p_rths, p_ref, p_tphs, p_darby, p_cpl, p_test, resonances, rms, (lo, hi),
        (i0 / fs, i1 / fs), nperseg, tracking, above, above_policy, coords, rms_own,
    )  # fmt: skip


def _lvdt_floor(session) -> float | None:
    """The LVDT noise floor (m²/Hz) of the session's backend, when it reports converters."""
    from rths.transfer.above_band import NoiseFloors

    try:
        return NoiseFloors.from_converters(session.backend, session.setup.fs).lvdt
    except AttributeError:
        return None


def _verdict_fact(gate) -> str:
    """The gate's verdict in one line for the run report's facts."""
    if gate is None:
        return "—"
    if gate.verdict is None:
        return f"not judged: {gate.cannot_judge}"
    return f"{gate.verdict.line()} ({gate.method})"


def _own_coupling_table(c: RunComparison) -> tuple[str, list[str], list[list[object]]]:
    """A uniaxial run against the TPHS prediction of its own (lateral-only) coupling."""
    return (
        "Resonances against the test's own (lateral-only) coupling",
        ["mode", "f own coupling (Hz)", "f RTHS, peak line (Hz)", "RTHS vs own coupling (dB)"],
        [[r["shape"], r["f_coupling_pred_hz"], r.get("f_rths_line_hz", r["f_rths_hz"]),
          r["err_vs_coupling_pred_db"]]
         for r in c.resonances],
    )  # fmt: skip


def _fmt3(v) -> str:
    return "[" + ", ".join(f"{x:+.4f}" for x in v) + "]"


def write_run_report(session, result, out: str | Path, *, extra: dict | None = None) -> dict:
    """Figures, ``summary.json`` and ``index.html`` of a run in ``out``; returns the summary.

    A finished run is compared with the full-system reference (:func:`compare_run`); a
    uniaxial one first with the TPHS prediction of its own lateral-only coupling (the
    full-system table then labelled as what a uniaxial test misses). An aborted run gets
    its overview and abort details only.
    """
    from rths.io.jsonfile import write_json
    from rths.report.html import write_index
    from rths.report.run_figures import (
        above_band_figure,
        ground_force_figure,
        overview_figure,
        tracking_figure,
    )

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    record = read_run(result.record)
    acts = session.setup.actuators
    summary = {"name": session.config.name, **result.summary()}
    figures = [
        ("Run overview", overview_figure(record, acts, out / "overview.png", record.events).name)
    ]
    tables = []
    if not result.outcome.aborted:
        c = compare_run(session, result)
        summary.update(c.summary())
        figures.insert(
            0,
            (
                "Ground-force PSD: RTHS vs full-system reference vs TPHS vs Darby",
                ground_force_figure(c, out / "ground_force_psd.png", session.config.name).name,
            ),
        )
        figures.append(
            (
                "Tracking (desired vs measured)",
                tracking_figure(record, acts, c.window_s, out / "tracking.png").name,
            )
        )
        figures.append(
            (
                "Above the band: command and LVDT spectra up to Nyquist",
                above_band_figure(
                    record, acts, c, out / "above_band.png", lvdt_floor=_lvdt_floor(session)
                ).name,
            )
        )
        if c.coupling == "lateral":
            tables.append(_own_coupling_table(c))
        tables.append(
            (
                "Resonances"
                if c.coupling != "lateral"
                else "Against the full system: what a uniaxial test misses",
                [
                    "mode",
                    "f ref (Hz)",
                    "f RTHS (Hz)",
                    "f error (reading)",
                    "RTHS error (dB)",
                    "Darby error (dB)",
                    "TPHS with the run's Â (dB)",
                ],
                [
                    [
                        r["shape"],
                        r["f_ref_hz"],
                        r["f_rths_hz"],
                        frequency_error_text(r),
                        r["err_db"],
                        r["darby_err_db"],
                        r.get("pred_with_measured_ahat_err_db", ""),
                    ]
                    for r in c.resonances
                ],
            )
        )
        tables.append(
            (
                f"Above the band (> {c.above_band_policy['band_hi_hz']:g} Hz): RMS over in-band "
                "RMS, policy ≤ "
                f"{100 * c.above_band_policy['max_ratio']:g} % "
                f"({'met' if c.above_band_policy['met'] else 'NOT met'})",
                ["actuator", "command (%)", "LVDT (%)", "judged"],
                [
                    [a, 100 * m["command_ratio"], 100 * m["lvdt_ratio"],
                     "yes" if m["judged"] else "no (not moved by the test)"]
                    for a, m in c.above_band.items()
                ],
            )
        )  # fmt: skip
        if c.tracking:
            keys = sorted({k for m in c.tracking.values() for k in m})
            tables.append(
                (
                    "Tracking metrics",
                    ["actuator", *keys],
                    [[a, *[m.get(k, "") for k in keys]] for a, m in c.tracking.items()],
                )
            )
    if session.setup.adaptive is not None and record.n_samples:
        adapt = adaptive_summary(record, session.setup)
        summary["adaptive"] = adapt
        tables.append(
            (
                f"Adaptive feedforward: coefficients θ = [gain, lead, curvature] "
                f"(reference {adapt['reference_hz']:g} Hz); "
                f"{adapt['reverts']} revert(s)",
                ["actuator", "start", "final", "moved", "largest move", "trust region"],
                [
                    [a, _fmt3(c["initial"]), _fmt3(c["final"]), _fmt3(c["moved"]),
                     _fmt3(c["max_moved"]), f"{_fmt3(c['trust_lo'])} … {_fmt3(c['trust_hi'])}"]
                    for a, c in adapt["coefficients"].items()
                ],
            )
        )  # fmt: skip
    if extra:
        summary.update(extra)
    write_json(summary, out / "summary.json")
    facts = [
        ("config", session.config.source or session.config.name),
        ("clock", result.outcome.clock),
        ("duration recorded (s)", record.n_samples / record.fs),
        ("aborted", result.outcome.aborted),
        ("abort reason", result.outcome.abort_reason or "—"),
        ("stability verdict (gate)", _verdict_fact(result.gate)),
        ("record", str(result.record)),
    ]
    drive_check = getattr(result.gate, "drive_velocity", None)
    if drive_check is not None:
        facts.append(("the drive against the valves (gate)", drive_check.message()))
    if summary.get("judged_against", "full system") != "full system":
        facts.append(("judged against", summary["judged_against"]))
        facts.append(
            ("RMS error vs the own coupling's TPHS (dB)", summary["rms_err_vs_coupling_pred_db"])
        )
    if "rms_err_db" in summary:
        facts.append(("RMS error over the band (dB)", summary["rms_err_db"]))
    if result.outcome.clock == "paced":
        lat = result.outcome.lateness_us
        facts += [
            (
                "lateness p50 / p99 / max (µs)",
                f"{lat['p50']:.1f} / {lat['p99']:.1f} / {lat['max']:.1f}",
            ),
            ("overruns", result.outcome.overruns),
        ]
    verdict = (
        (f"aborted: {result.outcome.abort_reason}", False)
        if result.outcome.aborted
        else ("finished", True)
    )
    write_index(out, f"RTHS run — {session.config.name}", facts, tables, figures, verdict)
    return summary
