"""Identify → fit → design → verify → iterate on a backend (steps 2 of the RTHS procedure).

:func:`run_compensation` is what ``rths compensate`` and ``rths demo`` call.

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
compensator out gives the plant ``A`` at the test's own amplitudes.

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

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.signal

from rths.analysis.tracking import frf_metrics
from rths.errors import BackendError, ConfigError, DataError, RthsError, StabilityError
from rths.lab.backend import Backend
from rths.signals.excitation import band_limited_noise, psd_noise
from rths.signals.frf import FRFEstimate, coherence_matrix, estimate_frf
from rths.transfer.compensation import Compensator, design_compensator
from rths.transfer.iteration import (
    fit_plant,
    hybrid_drive_psd,
    plant_from_tracking,
    predicted_test_motion,
    spectrum_fit_weights,
)

__all__ = [
    "CompensationRun",
    "TrackingTest",
    "compare_identification_drives",
    "drive_records",
    "identify_compensated",
    "lab_for_test",
    "pool_plant_estimates",
    "run_compensation",
    "spectrum_tracking",
    "tracking_bounds",
    "tracking_test",
]

_IN = 0.0254
#: tracking numbers carried into summaries (the last two where the test's spectrum is known)
_REPORTED = ("max_mag_err_db", "delay_ms", "test_spectrum_err_pct", "test_spectrum_phase_deg")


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
    """

    freq: np.ndarray
    tracking: np.ndarray
    coherence: np.ndarray
    plant: np.ndarray
    metrics: dict
    drive_rms: np.ndarray
    command_rms: np.ndarray
    frf: FRFEstimate | None = None


def drive_records(
    backend: Backend,
    n: int,
    rng: np.random.Generator,
    *,
    kind: str = "hybrid",
    system=None,
    geometry=None,
    interface_height: float = 0.0,
    flat_rms: float = 0.02 * _IN,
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
    progress: Callable[[int], None] | None = None,
) -> TrackingTest:
    """Drive ``x_d`` (``(n, n_act)``, the first ``settle`` samples discarded) through the
    compensator and the backend; see the module notes for the timing of the feedback."""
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
            if progress is not None and (k + 1) % chunk == 0:
                progress(chunk)
    else:
        u = ff
        inputs[:, ic] = u
        xm = backend.run_block(inputs).outputs[:, il]
        if progress is not None:
            progress(n)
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
    return TrackingTest(
        f,
        T,
        coh,
        A,
        metrics,
        np.sqrt(np.mean(xs**2, axis=0)),
        np.sqrt(np.mean(u[settle:] ** 2, axis=0)),
        est,
    )


@dataclass(frozen=True, eq=False)
class CompensationRun:
    """Result of :func:`run_compensation`.

    Attributes
    ----------
    compensator : Compensator
        The final design (its ``info`` holds the numbers below too).
    uncompensated, final : TrackingTest
        Tracking with ``C = 1, K = 0`` and with the final compensator, same drive kind.
    history : list of dict
        Per iteration: per-actuator metrics and ``hf_gain_db``.
    iterations : int
        Compensators designed.
    met_targets : bool
    """

    compensator: Compensator
    uncompensated: TrackingTest
    final: TrackingTest
    history: list = field(default_factory=list)
    iterations: int = 0
    met_targets: bool = False

    def summary(self) -> dict:
        """JSON-ready per-actuator numbers, compensated beside uncompensated."""
        out = {}
        for i, n in enumerate(self.compensator.names):
            m, u = self.final.metrics[n], self.uncompensated.metrics[n]
            out[n] = {
                "max_mag_err_db": m["max_mag_err_db"],
                "delay_ms": m["delay_ms"],
                "hf_gain_db": self.compensator.info["hf_gain_db"][n],
                "uncompensated_max_mag_err_db": u["max_mag_err_db"],
                **{k: m[k] for k in _REPORTED[2:] if k in m},
                "uncompensated_delay_ms": u["delay_ms"],
                "uncompensated_mag_drop_db": u["mag_drop_db"],
                "drive_rms_m": float(self.final.drive_rms[i]),
                "command_rms_m": float(self.final.command_rms[i]),
            }
        return {
            "actuators": out,
            "iterations": self.iterations,
            "met_targets": self.met_targets,
            "history": self.history,
        }


def _stable_fit(freq, h, coh, order, band, cutoff_hz, name):
    """The inverse fit of the highest order ``≤ order`` (down to 3) that is stable."""
    from rths.errors import FitError

    err = None
    for n in range(int(order), 2, -1):
        try:
            return fit_plant(freq, h, coh, order=n, band=band, cutoff_hz=cutoff_hz, name=name)
        except FitError as exc:
            err = exc
    raise err


def _design(fits, names, fs, cutoff_hz, feedback_gain, hf_limit_db, drive) -> Compensator:
    return design_compensator(
        [f.model for f in fits],
        names,
        fs,
        method="fixed",
        cutoff_hz=cutoff_hz,
        feedback_gain=feedback_gain,
        hf_limit_db=hf_limit_db,
        info={
            "fit": {
                nm: {
                    "method": f.method,
                    "order": f.model.den.size - 1,
                    "inverse_error": f.inverse_error,
                }
                for nm, f in zip(names, fits, strict=True)
            },
            "drive": drive,
        },
    )


def tracking_bounds(test: TrackingTest, fs: float, hf_limit_db: float) -> dict:
    """Per actuator, the best tracking any feedforward alone could reach at the gain limit,
    from a tracking test (:func:`rths.transfer.bounds.best_tracking` on ``test.tracking``,
    frequencies with coherence ≥ 0.8 over 0–20 Hz): ``error``, ``max_mag_err_db``,
    ``delay_ms``, ``hf_gain_db``."""
    from rths.transfer.bounds import best_tracking

    out = {}
    for i, n in enumerate(test.metrics):
        b = best_tracking(
            test.freq,
            test.tracking[:, i],
            fs,
            hf_limit_db=hf_limit_db,
            weight=(test.coherence[:, i] >= 0.8).astype(float),
        )
        out[n] = {
            "error": b.error,
            "max_mag_err_db": b.max_mag_err_db,
            "delay_ms": b.delay_ms,
            "hf_gain_db": b.hf_gain_db,
        }
    return out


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


def pool_plant_estimates(estimates) -> tuple[np.ndarray, np.ndarray]:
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


def _fit_weighting(choice: str | None, system, geometry) -> str:
    if choice is None:
        return "test-spectrum" if system is not None and geometry is not None else "coherence"
    if choice not in ("test-spectrum", "coherence"):
        raise ConfigError(
            f"unknown fit weighting {choice!r}; use 'test-spectrum' or 'coherence'",
            where="compensation.fit_weighting",
        )
    if choice == "test-spectrum" and (system is None or geometry is None):
        raise ConfigError(
            "test-spectrum fit weights need the test's system and table geometry",
            where="compensation.fit_weighting",
        )
    return choice


def _meets(metrics: dict, mag_db: float, delay_ms: float) -> bool:
    return all(
        m["max_mag_err_db"] <= mag_db and abs(m["delay_ms"]) < delay_ms for m in metrics.values()
    )


def run_compensation(
    backend: Backend,
    *,
    system=None,
    geometry=None,
    interface_height: float = 0.0,
    drive: str = "hybrid",
    iterations: int = 3,
    duration: float = 48.0,
    settle: float = 2.0,
    nperseg: int = 4096,
    order: int = 5,
    cutoff_hz: float = 60.0,
    fit_band: tuple[float, float] = (0.2, 20.0),
    feedback_gain: float = 0.3,
    hf_limit_db: float = 40.0,
    targets: tuple[float, float] = (1.0, 1.0),
    flat_rms: float = 0.02 * _IN,
    fit_weighting: str | None = None,
    spectrum_floor: float = 0.05,
    rng: np.random.Generator | None = None,
    progress: Callable[[str, int, int], None] | None = None,
) -> CompensationRun:
    """Identify, fit, design, verify and iterate until ``targets`` or ``iterations``.

    Parameters
    ----------
    backend : Backend
        Open backend (commands first, LVDT outputs).
    system, geometry, interface_height
        The test's notional system, table layout and the interface reference height above
        the platen origin (m), for the hybrid drive.
    drive : {"hybrid", "flat"}
        Drive of every identification (module notes).
    iterations : int
        Maximum number of compensators designed (each replaces the previous one: the
        compensator is divided out of the measured tracking and the plant refitted). From
        the second design on, the plant is the pooled estimate of all compensated tests so
        far (:func:`pool_plant_estimates`): they drive the table at the same amplitudes, and
        pooling halves the phase noise at the coupled modes after four tests.
    duration, settle : float
        Recorded length and discarded lead-in of each test (s).
    order, cutoff_hz, fit_band
        Inverse fit (:func:`rths.transfer.iteration.fit_plant`) and low-pass.
    feedback_gain, hf_limit_db
        As :func:`rths.transfer.compensation.design_compensator`.
    targets : (dB, ms)
        Stop when every actuator is within ``±dB`` and ``|delay| < ms`` over 0–20 Hz.
    fit_weighting : {"test-spectrum", "coherence"}, optional
        Weight of each fit point: the coherence times the test's predicted spectrum share
        (:func:`rths.transfer.iteration.spectrum_fit_weights`, with ``spectrum_floor``), or
        the coherence alone. Default: ``"test-spectrum"`` when ``system`` and ``geometry`` are
        given, else ``"coherence"``.
    spectrum_floor : float
        Uniform share of the test-spectrum weights (0–1).
    progress : callable(stage, advance, total), optional
        Progress callback for long steps (samples).

    Raises
    ------
    StabilityError
        A design over the gain limit or unstable (nothing is returned or written).
    FitError
        A plant that cannot be fitted.
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    fs = backend.fs
    n_set = round(settle * fs)
    n = n_set + round(duration * fs)
    names = tuple(c.name for c in backend.inputs if c.kind == "command")

    def test(comp: Compensator, stage: str) -> TrackingTest:
        x_d = drive_records(
            backend,
            n,
            rng,
            kind=drive,
            system=system,
            geometry=geometry,
            interface_height=interface_height,
            flat_rms=flat_rms,
        )
        cb = None if progress is None else (lambda k: progress(stage, k, n))
        return tracking_test(backend, comp, x_d, settle=n_set, nperseg=nperseg, progress=cb)

    weighting = _fit_weighting(fit_weighting, system, geometry)
    unc = test(Compensator.identity(names, fs), "uncompensated")
    plant = unc.plant
    coh = unc.coherence
    if weighting == "test-spectrum":
        shape = spectrum_fit_weights(
            system, geometry, interface_height, unc.freq, fit_band, floor=spectrum_floor
        )
    else:
        shape = np.ones_like(coh)
    judged = None  # the test's spectrum shares, to report the tracking where it matters
    if system is not None and geometry is not None:
        judged = spectrum_fit_weights(system, geometry, interface_height, unc.freq, fit_band, 0.0)
    history: list = []
    pooled: list = []  # plant estimates of the compensated tests (same amplitudes)
    comp = None
    final = unc
    for it in range(1, int(iterations) + 1):
        fits = [
            _stable_fit(
                unc.freq, plant[:, i], coh[:, i] * shape[:, i], order, fit_band, cutoff_hz, nm
            )
            for i, nm in enumerate(names)
        ]
        try:
            comp = _design(fits, names, fs, cutoff_hz, feedback_gain, hf_limit_db, drive)
        except StabilityError as exc:
            if "up to Nyquist" not in exc.message:
                raise
            best = tracking_bounds(unc, fs, hf_limit_db)
            reach = ", ".join(f"{n} {b['max_mag_err_db']:.2f} dB" for n, b in best.items())
            bound = "on this identification the best any 160-tap FIR feedforward reaches at "
            bound += f"this limit is {reach}"
            hint = f"{exc.hint}; {bound}" if exc.hint else bound
            raise StabilityError(exc.message, where=exc.where, hint=hint) from exc
        final = test(comp, f"iteration {it}")
        if judged is not None:
            for name, extra in spectrum_tracking(final, judged).items():
                final.metrics[name].update(extra)
        history.append(
            {
                "iteration": it,
                "metrics": final.metrics,
                "hf_gain_db": comp.info["hf_gain_db"],
            }
        )
        if _meets(final.metrics, *targets):
            break
        pooled.append((final.plant, final.coherence))
        plant, coh = pool_plant_estimates(pooled)
    if comp is None:
        raise RthsError("no compensator was designed (iterations must be at least 1)")
    met = _meets(final.metrics, *targets)
    info = {
        **comp.info,
        "iterations": len(history),
        "met_targets": met,
        "targets": {"max_mag_err_db": targets[0], "delay_ms": targets[1]},
        "tracking": {nm: {k: m[k] for k in _REPORTED if k in m} for nm, m in final.metrics.items()},
        "uncompensated": {
            nm: {"max_mag_err_db": m["max_mag_err_db"], "delay_ms": m["delay_ms"]}
            for nm, m in unc.metrics.items()
        },
        "fit_weighting": weighting,
        "identification_rms_m": dict(zip(names, map(float, final.drive_rms), strict=True)),
    }
    comp = Compensator(comp.names, comp.fs, comp.feedforward, comp.feedback_gain, comp.plants, info)
    return CompensationRun(comp, unc, final, history, len(history), met)


def compare_identification_drives(
    backend: Backend,
    hybrid_run: CompensationRun,
    *,
    system,
    geometry,
    interface_height: float = 0.0,
    duration: float = 48.0,
    settle: float = 2.0,
    nperseg: int = 4096,
    flat_rms: float = 0.02 * _IN,
    rng: np.random.Generator | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    **design,
) -> dict:
    """Flat vs hybrid identification, judged at the test's own spectrum (source [5.5.1]).

    Builds a compensator from one flat ``flat_rms`` BLWN identification (one design, no
    iteration), then drives the *same* hybrid record (the displacement spectra TPHS predicts
    for the test) through it and through ``hybrid_run``'s compensator and reports the
    tracking of both. A flat design the gain limit or the fit refuses is reported with the
    reason instead of numbers.

    Returns
    -------
    dict
        ``{"flat": {...}, "hybrid": {...}, "flat_rms_m": ..., "worse": [...]}``: per
        compensator ``{"actuators": {name: {"max_mag_err_db", "delay_ms",
        "test_spectrum_err_pct", "test_spectrum_phase_deg"}}, "hf_gain_db": {...}}`` or
        ``{"refused": reason}``; ``worse`` lists the actuators the flat-built compensator
        tracks worse where the test moves them (:func:`spectrum_tracking`) or with a larger
        ``|delay|``.
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    fs = backend.fs
    n_set = round(settle * fs)
    n = n_set + round(duration * fs)
    out: dict = {"flat_rms_m": float(flat_rms)}
    try:
        flat = run_compensation(
            backend,
            system=system,
            geometry=geometry,
            interface_height=interface_height,
            drive="flat",
            iterations=1,
            duration=duration,
            settle=settle,
            nperseg=nperseg,
            flat_rms=flat_rms,
            rng=rng,
            progress=None if progress is None else (lambda s, k, t: progress(f"flat {s}", k, t)),
            # the source's flat identification: its fit is weighted by the coherence alone
            **{**design, "fit_weighting": "coherence"},
        )
    except RthsError as exc:
        flat = None
        out["flat"] = {"refused": exc.one_line()}
    x_d = drive_records(
        backend,
        n,
        rng,
        kind="hybrid",
        system=system,
        geometry=geometry,
        interface_height=interface_height,
    )

    def judge(comp: Compensator, stage: str) -> dict:
        cb = None if progress is None else (lambda k: progress(stage, k, n))
        t = tracking_test(backend, comp, x_d, settle=n_set, nperseg=nperseg, progress=cb)
        w = spectrum_fit_weights(system, geometry, interface_height, t.freq, (0.2, 20.0), 0.0)
        extra = spectrum_tracking(t, w)
        return {
            "actuators": {
                nm: {"max_mag_err_db": m["max_mag_err_db"], "delay_ms": m["delay_ms"], **extra[nm]}
                for nm, m in t.metrics.items()
            },
            "hf_gain_db": dict(comp.info["hf_gain_db"]),
        }

    out["hybrid"] = judge(hybrid_run.compensator, "hybrid-built at the test spectrum")
    if flat is not None:
        out["flat"] = judge(flat.compensator, "flat-built at the test spectrum")
        h, f = out["hybrid"]["actuators"], out["flat"]["actuators"]
        out["worse"] = [
            nm
            for nm in h
            if f[nm]["test_spectrum_err_pct"] > h[nm]["test_spectrum_err_pct"]
            or abs(f[nm]["delay_ms"]) > abs(h[nm]["delay_ms"])
        ]
    else:
        out["worse"] = list(hybrid_run.compensator.names)
    return out


def lab_for_test(cfg, source: str = "lab"):
    """``(LabConfig, NotionalSystem)`` of a test config for compensation and stability.

    The ``[lab]`` section is validated as usual; when it does not name a ``table`` the test's
    coupling picks it: ``"lateral"`` (the source's uniaxial test) → the uniaxial table,
    otherwise the 6-DOF table.
    """
    from rths.io.config_lab import lab_config_from_dict
    from rths.models.notional import notional_from_config

    raw = dict(cfg.lab or {})
    if "table" not in raw:
        raw["table"] = "uniaxial" if cfg.test.coupling == "lateral" else "6dof"
    return lab_config_from_dict(raw, source=source), notional_from_config(cfg)


def identify_compensated(
    backend: Backend,
    compensator: Compensator,
    *,
    rms: float = 0.02 * _IN,
    cutoff_hz: float = 60.0,
    order: int = 8,
    duration: float = 64.0,
    settle: float = 2.0,
    nperseg: int = 4096,
    rng: np.random.Generator | None = None,
):
    """:func:`rths.lab.identification.identify_transfer_system` with a compensator in the
    loop: uncorrelated BLWN ``x_d`` through ``u = C x_d + K (x_d − x_m)``; the FRF and its
    metrics are of ``x_d → x_m`` (the tracking). Returns an
    :class:`~rths.lab.identification.Identification`."""
    from rths.lab.identification import Identification

    rng = rng if rng is not None else np.random.default_rng(0)
    fs = backend.fs
    n_set, n_rec = round(settle * fs), round(duration * fs)
    na = compensator.n_act
    x_d = band_limited_noise(n_set + n_rec, fs, cutoff_hz, rms, rng, na, order)
    t = tracking_test(backend, compensator, x_d, settle=n_set, nperseg=nperseg)
    est = t.frf
    cm = coherence_matrix(est, (1.0, 30.0))
    off = cm[~np.eye(na, dtype=bool)]
    return Identification(
        est, compensator.names, cm, t.metrics, float(off.max()) if off.size else 0.0, float(rms)
    )
