"""Tracking tests on a backend: drive desired displacements through a compensator and the
rig, measure the tracking and the plant behind it.

Tracking tests (:func:`tracking_test`)
--------------------------------------
The desired displacements ``x_d`` are either the *hybrid* drive — the actuator motion TPHS
predicts for one random record of the actual test
(:func:`rths.transfer.iteration.predicted_test_motion`: every actuator moves in the test's
own proportions and phases) plus an independent part, Gaussian noise with each actuator's
predicted auto spectrum (:func:`rths.transfer.iteration.hybrid_drive_psd`) scaled by
``independent_share`` — or *flat*: independent band-limited white noise at a fixed RMS
(the source's 0.02 in). The command is
``u = C x_d + K (x_d − x_m)``; ``C x_d`` is filtered ahead of the run. Through the
:class:`~rths.lab.backend.Backend` interface a sample's LVDT reading arrives with that
sample's ``step``, so the feedback here acts on the previous reading (``K e^{−iω/fs}``,
accounted for when the compensator is divided out); without feedback the whole test runs
as one block. The FRF ``Â = x_m/x_d`` (H1, coherence) is the tracking; dividing the
compensator out gives the plant ``A`` at the test's own amplitudes. The Welch PSD of the
LVDTs is kept: where the drive is silent it is the measured noise floor.

Hybrid drive levels
-------------------
Actuators the test hardly moves (Y1 with the exciter along x) would be identified with
almost no coherence, and a motion pattern seen only in the test's proportions cannot tell
an actuator's own response from its neighbours'. The independent part keeps each
actuator's predicted spectral *shape* (floored at ``floor_db`` below its peak so every
in-band frequency is excited) with its RMS raised to at least ``min_rms_ratio`` times the
largest predicted actuator RMS, before the ``independent_share`` scaling. The RMS of the
whole drive is reported in ``drive_rms_m``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import scipy.signal

from rths.analysis.tracking import frf_metrics
from rths.errors import BackendError, DataError, StabilityError
from rths.lab.backend import Backend
from rths.progress import ProgressCallback
from rths.signals.excitation import band_limited_noise, psd_noise
from rths.signals.frf import FRFEstimate, coherence_matrix, estimate_frf
from rths.signals.spectral import auto_psd
from rths.transfer.compensation import Compensator
from rths.transfer.iteration import hybrid_drive_psd, plant_from_tracking, predicted_test_motion
from rths.units import INCH

if TYPE_CHECKING:
    from collections.abc import Sequence

    from rths.models.notional import NotionalSystem
    from rths.transfer.kinematics import TableGeometry

__all__ = [
    "TrackingTest",
    "drive_records",
    "identify_compensated",
    "pool_plant_estimates",
    "spectrum_tracking",
    "tracking_test",
]


@dataclass(frozen=True, eq=False)
class TrackingTest:
    """One tracking test.

    Attributes
    ----------
    freq : (n_freq,) Hz
    tracking : (n_freq, n_act) ``Â_ii = x_m/x_d`` (H1)
    coherence : (n_freq, n_act) ordinary coherence of ``x_d → x_m``
    plant : (n_freq, n_act) ``A_ii`` with the compensator divided out
    metrics : dict per actuator: ``max_mag_err_db``, ``delay_ms`` (0–20 Hz), ``mag_drop_db``
    drive_rms : (n_act,) m, RMS of ``x_d``
    command_rms : (n_act,) m, RMS of ``u``
    frf : FRFEstimate of ``x_d → x_m``
    lvdt_psd : (n_freq, n_act) m²/Hz, Welch PSD of ``x_m`` on ``freq``
    drive_psd : (n_freq, n_act) m²/Hz, Welch PSD of ``x_d`` on ``freq`` (where the test
        excites the table; figures show the tracking only there)
    """

    freq: np.ndarray
    tracking: np.ndarray
    coherence: np.ndarray
    plant: np.ndarray
    metrics: dict
    drive_rms: np.ndarray
    command_rms: np.ndarray
    frf: FRFEstimate | None = None
    lvdt_psd: np.ndarray | None = None
    drive_psd: np.ndarray | None = None

    def measured_lvdt_floor(self, band_hi: float) -> float:
        """White LVDT floor (m²/Hz) measured by this test: the median over the actuators and
        the lines above ``2 band_hi`` of the output PSD the drive does not explain,
        ``(1 − γ²) G_mm`` (where the drive is silent, all of ``G_mm``)."""
        if self.lvdt_psd is None:
            raise DataError("this tracking test kept no LVDT spectrum")
        sel = self.freq > 2 * band_hi
        if not sel.any():
            raise DataError(f"no lines above {2 * band_hi:g} Hz to measure a noise floor on")
        unexplained = (1 - np.clip(self.coherence[sel], 0, 1)) * self.lvdt_psd[sel]
        return float(np.median(unexplained))


def drive_records(
    backend: Backend,
    n: int,
    rng: np.random.Generator,
    *,
    kind: str = "hybrid",
    system: NotionalSystem | None = None,
    geometry: TableGeometry | None = None,
    interface_height: float = 0.0,
    flat_rms: float = 0.02 * INCH,
    cutoff_hz: float = 60.0,
    band_hz: float = 30.0,
    floor_db: float = 40.0,
    min_rms_ratio: float = 0.3,
    independent_share: float = 0.2,
) -> np.ndarray:
    """Desired actuator displacements ``(n, n_act)`` for a tracking test (module notes)."""
    fs = backend.fs
    na = sum(1 for c in backend.inputs if c.kind == "command")
    if kind == "flat":
        return band_limited_noise(n, fs, cutoff_hz, flat_rms, rng, na, 8)
    if kind != "hybrid":
        raise BackendError(f"unknown drive {kind!r}; use 'hybrid' or 'flat'")
    if system is None or geometry is None:
        raise BackendError("hybrid identification needs the test's system and table geometry")
    f = np.linspace(0.0, band_hz, 1201)[1:]
    psd = hybrid_drive_psd(system, geometry, interface_height, f)
    psd = np.maximum(psd, psd.max(axis=0) * 10 ** (-floor_db / 10))
    rms = np.sqrt(np.trapezoid(psd, f, axis=0))
    rms = np.maximum(rms, min_rms_ratio * rms.max())
    independent = psd_noise(n, f, psd, fs, rng, rms=rms)
    _, motion = predicted_test_motion(system, geometry, interface_height, n, fs, rng)
    if motion.shape[1] != na:
        raise BackendError(f"the predicted motion has {motion.shape[1]} actuators, rig {na}")
    return motion + float(independent_share) * independent


def tracking_test(
    backend: Backend,
    compensator: Compensator,
    x_d: np.ndarray,
    *,
    settle: int = 2048,
    nperseg: int = 4096,
    progress: ProgressCallback | None = None,
    stage: str = "tracking test",
) -> TrackingTest:
    """Drive ``x_d`` (``(n, n_act)``, the first ``settle`` samples discarded) through the
    compensator and the backend; see the module notes for the timing of the feedback.
    ``progress(stage, samples driven, n)`` (:mod:`rths.progress`)."""
    cmds = [c for c in backend.inputs if c.kind == "command"]
    names = tuple(c.name for c in cmds)
    if names != compensator.names:
        raise BackendError(
            f"compensator is for {list(compensator.names)}, the backend has {list(names)}"
        )
    fs = backend.fs
    if abs(compensator.fs - fs) > 1e-9 * fs:
        raise BackendError(f"compensator runs at {compensator.fs} Hz, the backend at {fs} Hz")
    n, na = x_d.shape
    ic = [backend.input_index(c) for c in names]
    il = [i for i, c in enumerate(backend.outputs) if c.kind == "lvdt"]
    ff = np.column_stack(
        [
            scipy.signal.lfilter(c.num, c.den, x_d[:, i])
            for i, c in enumerate(compensator.feedforward)
        ]
    )
    K = compensator.feedback_gain
    inputs = np.zeros((n, len(backend.inputs)))
    if progress is not None:
        progress(stage, 0, n)
    if np.any(K != 0):
        u = np.empty((n, na))
        xm = np.zeros((n, na))
        last = np.zeros(na)
        row = np.zeros(len(backend.inputs))
        chunk = max(1, n // 50)
        for k in range(n):
            u[k] = ff[k] + K * (x_d[k] - last)
            row[ic] = u[k]
            y = backend.step(row)
            last = y[il]
            xm[k] = last
            if progress is not None and ((k + 1) % chunk == 0 or k + 1 == n):
                progress(stage, k + 1, n)
        backend.end_exchange()  # a rig on its own clock (a lab controller) stops here
    else:
        u = ff
        inputs[:, ic] = u
        xm = backend.run_block(inputs).outputs[:, il]
        if progress is not None:
            progress(stage, n, n)
    if not np.all(np.isfinite(xm)):
        raise StabilityError("the table went unstable during the tracking test", where="lab")
    xs, ys = x_d[settle:], xm[settle:]
    est = estimate_frf(xs, ys, fs, nperseg=nperseg)
    f = est.freq
    T = np.stack([est.H[:, i, i] for i in range(na)], axis=1)
    coh = np.stack([est.coherence[:, i, i] for i in range(na)], axis=1)
    C = compensator.frequency_response(f)
    Kf = K[None, :] * np.exp(-2j * np.pi * f / fs)[:, None]
    A = plant_from_tracking(T, C, Kf)
    metrics = {nm: frf_metrics(f, T[:, i]) for i, nm in enumerate(names)}
    f_psd, lvdt_psd = auto_psd(ys, fs, nperseg=nperseg)
    _, drive_psd = auto_psd(xs, fs, nperseg=nperseg)
    same = f_psd.shape == f.shape
    return TrackingTest(
        f,
        T,
        coh,
        A,
        metrics,
        np.sqrt(np.mean(xs**2, axis=0)),
        np.sqrt(np.mean(u[settle:] ** 2, axis=0)),
        est,
        lvdt_psd if same else None,
        drive_psd if same else None,
    )


def spectrum_tracking(test: TrackingTest, weights: np.ndarray) -> dict:
    """Tracking where the test moves the table: per actuator the ``weights``-weighted RMS
    of ``|Â − 1|`` (``test_spectrum_err_pct``, %) and mean phase of ``Â``
    (``test_spectrum_phase_deg``, positive = lead), with ``weights`` ``(n_freq, n_act)`` on
    the test's grid, each column summing to one (e.g. :func:`spectrum_fit_weights` with
    ``floor=0``)."""
    out = {}
    for i, name in enumerate(test.metrics):
        w = weights[:, i]
        T = test.tracking[:, i]
        out[name] = {
            "test_spectrum_err_pct": float(100 * np.sqrt(np.sum(w * np.abs(T - 1) ** 2))),
            "test_spectrum_phase_deg": float(np.sum(w * np.angle(T, deg=True))),
        }
    return out


def pool_plant_estimates(
    estimates: Sequence[tuple[np.ndarray, np.ndarray]],
) -> tuple[np.ndarray, np.ndarray]:
    """Combine plant estimates of several tests, ``[(A_k, γ²_k), …]`` on one grid.

    Each ``A_k`` is weighted by its signal-to-noise ratio ``γ²/(1 − γ²)`` (the inverse of its
    relative variance, up to the common number of averages); the pooled coherence is the
    one of the summed SNR, ``SNR/(1 + SNR)``. Returns ``(A, γ²)``.
    """
    snr_sum = None
    acc = None
    for A, coh in estimates:
        c = np.clip(np.asarray(coh, float), 0.0, 1.0 - 1e-9)
        snr = c / (1.0 - c)
        acc = snr * A if acc is None else acc + snr * A
        snr_sum = snr if snr_sum is None else snr_sum + snr
    if acc is None:
        raise DataError("no plant estimates to pool")
    safe = np.where(snr_sum > 0, snr_sum, 1.0)
    A = np.where(snr_sum > 0, acc / safe, estimates[-1][0])
    return A, snr_sum / (1.0 + snr_sum)


def identify_compensated(
    backend: Backend,
    compensator: Compensator,
    *,
    rms: float = 0.02 * INCH,
    cutoff_hz: float = 60.0,
    order: int = 8,
    duration: float = 64.0,
    settle: float = 2.0,
    nperseg: int = 4096,
    rng: np.random.Generator | None = None,
    progress: ProgressCallback | None = None,
):
    """:func:`rths.lab.identification.identify_transfer_system` with a compensator in the
    loop: uncorrelated BLWN ``x_d`` through ``u = C x_d + K (x_d − x_m)``; the FRF and its
    metrics are of ``x_d → x_m`` (the tracking). Returns an
    :class:`~rths.lab.identification.Identification`; ``progress("identification", samples
    driven, total)``."""
    from rths.lab.identification import Identification

    rng = rng if rng is not None else np.random.default_rng(0)
    fs = backend.fs
    n_set, n_rec = round(settle * fs), round(duration * fs)
    na = compensator.n_act
    x_d = band_limited_noise(n_set + n_rec, fs, cutoff_hz, rms, rng, na, order)
    t = tracking_test(
        backend, compensator, x_d, settle=n_set, nperseg=nperseg, progress=progress,
        stage="identification",
    )  # fmt: skip
    est = t.frf
    cm = coherence_matrix(est, (1.0, 30.0))
    off = cm[~np.eye(na, dtype=bool)]
    return Identification(
        est, compensator.names, cm, t.metrics, float(off.max()) if off.size else 0.0, float(rms)
    )
