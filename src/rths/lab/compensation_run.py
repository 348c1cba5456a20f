"""Identify → fit → design → verify → iterate on a backend (step 2 of the RTHS procedure).

:func:`run_compensation` is what ``rths compensate`` and ``rths demo`` call. Each test is a
tracking test (:mod:`rths.lab.tracking`); each design goes through
:func:`rths.transfer.design.design_from_plants` — the fit order and the shared low-pass
cutoff chosen by the tracking they predict at the test's spectrum, under the
high-frequency policy — the same design ``rths design`` makes from measured data.

The design spectrum
-------------------
With the test's system and table known, the desired displacement of each actuator is the
motion TPHS predicts for the test, averaged over each frequency bin
(:func:`rths.transfer.iteration.bin_averaged_drive_psd`), plus the force-sensor noise the
numerical substructure passes into it (:func:`rths.transfer.iteration.desired_noise_psd`);
without them it is white over the band at the identification's RMS. The noise floors are
the ones given (the ``[lab]`` converters, :func:`rths.lab.configured.compensation_context`),
else the converters the backend reports (the virtual lab), else the LVDT floor measured by
the uncompensated test (:meth:`rths.lab.tracking.TrackingTest.measured_lvdt_floor`).

With the test known, the drive is the test's own motion, so a test whose velocity the
backend's valves cannot deliver (:func:`rths.lab.capacity.require_velocity_capacity`) is
refused before the first identification: identified in saturation, the table would look
slower and more delayed than it is, and the design would be wrong everywhere.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from rths.errors import ConfigError, RthsError, StabilityError
from rths.lab.backend import Backend
from rths.lab.capacity import check_velocity, require_velocity_capacity
from rths.lab.tracking import (
    TrackingTest,
    drive_records,
    pool_plant_estimates,
    spectrum_tracking,
    tracking_test,
)
from rths.progress import ProgressCallback
from rths.transfer.above_band import NoiseFloors, tracking_band
from rths.transfer.compensation import Compensator
from rths.transfer.design import Design, DesignOptions, DesignSpectrum, design_from_plants
from rths.transfer.iteration import (
    bin_averaged_drive_psd,
    desired_noise_psd,
    spectrum_fit_weights,
)
from rths.units import INCH

if TYPE_CHECKING:
    from rths.io.config import CompensationConfig
    from rths.models.notional import NotionalSystem
    from rths.transfer.kinematics import TableGeometry

__all__ = [
    "TRACKING_NPERSEG",
    "CompensationRun",
    "TestContext",
    "compare_identification_drives",
    "design_spectrum",
    "run_compensation",
    "tracking_bounds",
]

#: Welch segment (samples) of the tracking tests' FRFs unless a caller gives another
TRACKING_NPERSEG = 4096

#: tracking numbers carried into summaries (the last two where the test's spectrum is known)
_REPORTED = ("max_mag_err_db", "delay_ms", "test_spectrum_err_pct", "test_spectrum_phase_deg")
#: predicted numbers of the chosen design carried into summaries
_PREDICTED = (
    "order",
    "cutoff_hz",
    "tracking_err_pct",
    "delay_ms",
    "j2_pct",
    "above_band",
    "judged_by_policy",
)


@dataclass(frozen=True, eq=False)
class TestContext:
    """What the test tells the compensation about the table's job.

    Attributes
    ----------
    system : NotionalSystem, optional
        The test's notional system (for the hybrid drive and the design spectrum).
    geometry : TableGeometry, optional
        The table layout.
    interface_height : float
        Height of the interface reference above the platen origin (m).
    band : (lo, hi) Hz, optional
        The band the table must track (default :func:`rths.transfer.above_band.tracking_band`
        of the system, else ``(0.2, 20)``): tracking weights and the above-band edge of the
        policy.
    noise : NoiseFloors, optional
        Noise floors for the policy (module notes for the fallbacks).
    """

    system: object = None
    geometry: object = None
    interface_height: float = 0.0
    band: tuple[float, float] | None = None
    noise: NoiseFloors | None = None

    def tracked_band(self) -> tuple[float, float]:
        """``band``, else the system's tracking band, else ``(0.2, 20)`` Hz."""
        if self.band is not None:
            return self.band
        return tracking_band(self.system) if self.system is not None else (0.2, 20.0)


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
    design : Design
        The last design: chosen orders and cutoffs, what they were predicted to do.
    """

    compensator: Compensator
    uncompensated: TrackingTest
    final: TrackingTest
    history: list = field(default_factory=list)
    iterations: int = 0
    met_targets: bool = False
    design: Design | None = None

    def summary(self) -> dict:
        """JSON-ready per-actuator numbers, compensated beside uncompensated, and the
        design's predictions (order, cutoff, tracking, delay, J2, above-band ratios)."""
        out = {}
        pred = {} if self.design is None else self.design.summary()["actuators"]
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
            if n in pred:
                out[n]["predicted"] = {k: pred[n][k] for k in _PREDICTED}
        result = {
            "actuators": out,
            "iterations": self.iterations,
            "met_targets": self.met_targets,
            "history": self.history,
        }
        if self.design is not None:
            s = self.design.summary()
            result.update(policy=s["policy"], noise_floors=s["noise_floors"],
                          design_spectrum=s["spectrum"])  # fmt: skip
        return result


def tracking_bounds(
    test: TrackingTest, fs: float, hf_limit_db: float | dict[str, float] | None
) -> dict:
    """Per actuator, the best tracking any feedforward alone could reach at a gain limit,
    from a tracking test (:func:`rths.transfer.bounds.best_tracking` on ``test.tracking``,
    frequencies with coherence ≥ 0.8 over 0–20 Hz): ``error``, ``max_mag_err_db``,
    ``delay_ms``, ``hf_gain_db``. ``hf_limit_db`` is one limit (dB) or one per actuator
    name (e.g. each chosen design's own gain)."""
    from rths.transfer.bounds import best_tracking

    out = {}
    for i, n in enumerate(test.metrics):
        limit = hf_limit_db[n] if isinstance(hf_limit_db, dict) else hf_limit_db
        b = best_tracking(
            test.freq,
            test.tracking[:, i],
            fs,
            hf_limit_db=float(limit),
            weight=(test.coherence[:, i] >= 0.8).astype(float),
        )
        out[n] = {
            "limit_db": float(limit),
            "error": b.error,
            "max_mag_err_db": b.max_mag_err_db,
            "delay_ms": b.delay_ms,
            "hf_gain_db": b.hf_gain_db,
        }
    return out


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


def _backend_floors(backend: Backend) -> NoiseFloors | None:
    """The floors of the converters a backend reports (the virtual lab's ``lvdt``,
    ``command``, ``force``), or ``None``."""
    parts = [getattr(backend, k, None) for k in ("lvdt", "command", "force")]
    if all(all(hasattr(p, a) for a in ("noise", "range", "bits")) for p in parts):
        floors = NoiseFloors.from_converters(backend, backend.fs)
        return NoiseFloors(floors.lvdt, floors.command, floors.force, "the backend's converters")
    return None


def design_spectrum(
    test: TrackingTest,
    noise: NoiseFloors,
    band: tuple[float, float],
    *,
    system: NotionalSystem | None = None,
    geometry: TableGeometry | None = None,
    interface_height: float = 0.0,
) -> DesignSpectrum:
    """The design spectrum on a test's grid (module notes)."""
    f = test.freq
    n_act = test.tracking.shape[1]
    if system is None or geometry is None:
        return DesignSpectrum.white(f, band, np.maximum(test.drive_rms, 1e-12), n_act, noise)
    desired = bin_averaged_drive_psd(system, geometry, interface_height, f)
    df = float(f[1] - f[0])
    extra = desired_noise_psd(system, geometry, interface_height, np.maximum(f, 1e-6 * df),
                              noise.force)  # fmt: skip
    return DesignSpectrum(
        f, desired + extra, noise,
        "the test's TPHS-predicted motion + force-sensor noise through the numerical substructure",
    )  # fmt: skip


def run_compensation(
    backend: Backend,
    *,
    context: TestContext | None = None,
    settings: CompensationConfig | None = None,
    drive: str | None = None,
    fit_band: tuple[float, float] | None = None,
    targets: tuple[float, float] = (1.0, 1.0),
    settle: float = 2.0,
    nperseg: int = TRACKING_NPERSEG,
    flat_rms: float = 0.02 * INCH,
    rng: np.random.Generator | None = None,
    progress: ProgressCallback | None = None,
    allow_saturation: bool = False,
) -> CompensationRun:
    """Identify, fit, design, verify and iterate until ``targets`` or ``iterations``.

    The compensation settings are one :class:`rths.io.config.CompensationConfig` (the one
    set of defaults ``rths compensate`` and ``rths design`` share; a command's options are
    validated by its rules before they reach here).

    Parameters
    ----------
    backend : Backend
        Open backend (commands first, LVDT outputs).
    context : TestContext, optional
        The test's system, table, interface height, band and noise floors.
    settings : CompensationConfig, optional
        Iterations (maximum number of compensators designed; each replaces the previous one:
        the compensator is divided out of the measured tracking and the plant refitted; from
        the second design on, the plant is the pooled estimate of all compensated tests so
        far, :func:`rths.lab.tracking.pool_plant_estimates` — they drive the table at the
        same amplitudes, and pooling halves the phase noise at the coupled modes after four
        tests), the recorded length of each test, fixed fit order and shared low-pass cutoff
        (``None`` chooses them, :mod:`rths.transfer.design`), ``K``, the optional gain cap,
        the above-band policy, the fit weighting (coherence times the test's predicted
        spectrum share with ``spectrum_floor``, or the coherence alone; the test spectrum
        needs ``context.system`` and ``context.geometry``). Default: the schema's defaults.
    drive : {"hybrid", "flat"}, optional
        Drive of every identification (:func:`rths.lab.tracking.drive_records`); default
        from ``settings.hybrid``.
    fit_band : (lo, hi) Hz, optional
        Band of the inverse fit (default ``(min(lo, 0.2), 1.25 hi)``,
        :meth:`rths.transfer.design.DesignOptions.from_settings`).
    targets : (dB, ms)
        Stop when every actuator is within ``±dB`` and ``|delay| < ms`` over 0–20 Hz.
    settle : float
        Discarded lead-in of each test (s).
    nperseg, flat_rms
        Segment length of the tracking FRFs; RMS of a flat identification drive (m).
    progress : rths.progress.ProgressCallback, optional
        ``progress(stage, samples driven, total)`` of every tracking test.
    allow_saturation : bool
        Identify even when the test asks for more velocity than the valves deliver (the
        operator's override, ``rths compensate --force``): the check is still made and
        recorded in ``info["velocity_capacity"]`` with ``"overridden": True``.

    Raises
    ------
    StabilityError
        No design meets the policy, or a design is unstable (nothing is returned or written).
    FitError
        A plant that cannot be fitted.
    ConfigError
        The test asks for more velocity than the backend's valves deliver (module notes),
        unless ``allow_saturation``.
    """
    from rths.io.config import CompensationConfig

    context = context or TestContext()
    settings = settings if settings is not None else CompensationConfig()
    system, geometry = context.system, context.geometry
    interface_height, noise = context.interface_height, context.noise
    if drive is None:
        drive = "hybrid" if settings.hybrid else "flat"
    has_test = system is not None and geometry is not None
    fit_weighting = settings.fit_weighting if has_test else None
    iterations, duration = settings.iterations, settings.duration_s
    band = context.tracked_band()
    options = DesignOptions.from_settings(settings, band, fit_band)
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
        return tracking_test(
            backend, comp, x_d, settle=n_set, nperseg=nperseg, progress=progress, stage=stage
        )

    weighting = _fit_weighting(fit_weighting, system, geometry)
    # the hybrid drive is the test's own motion: a table that cannot follow it would be
    # identified in saturation (refused before anything moves)
    velocity = None
    if has_test:
        if allow_saturation:
            velocity = check_velocity(backend, system, geometry, interface_height)
        else:
            velocity = require_velocity_capacity(backend, system, geometry, interface_height)
    unc = test(Compensator.identity(names, fs), "uncompensated")
    if noise is None:
        noise = _backend_floors(backend)
    if noise is None:
        noise = NoiseFloors(unc.measured_lvdt_floor(band[1]), source="measured (LVDT)")
    spectrum = design_spectrum(
        unc, noise, options.band, system=system, geometry=geometry,
        interface_height=interface_height,
    ).with_floor(settings.spectrum_floor)  # fmt: skip
    plant = unc.plant
    coh = unc.coherence
    if weighting == "test-spectrum":
        shape = spectrum_fit_weights(
            system, geometry, interface_height, unc.freq, options.fit_band,
            floor=settings.spectrum_floor,
        )  # fmt: skip
    else:
        shape = np.ones_like(coh)
    judged = None  # the test's spectrum shares, to report the tracking where it matters
    if system is not None and geometry is not None:
        judged = spectrum_fit_weights(
            system, geometry, interface_height, unc.freq, (options.fit_band[0], options.band[1]),
            0.0,
        )  # fmt: skip
    history: list = []
    pooled: list = []  # plant estimates of the compensated tests (same amplitudes)
    design = None
    final = unc
    for it in range(1, int(iterations) + 1):
        try:
            design = design_from_plants(
                unc.freq, plant, coh * shape, names, fs, spectrum, options,
                info={"drive": drive, "noise_floors": noise.summary(fs)}, coherence=coh,
                progress=progress, stage=f"compensator design {it}",
            )  # fmt: skip
        except StabilityError as exc:
            cap = settings.hf_limit_db
            if cap is None or "gain up to Nyquist" not in exc.message:
                raise
            best = tracking_bounds(unc, fs, cap)
            reach = ", ".join(f"{n} {b['max_mag_err_db']:.2f} dB" for n, b in best.items())
            bound = "on this identification the best any 160-tap FIR feedforward reaches at "
            bound += f"{cap:g} dB is {reach}"
            raise StabilityError(exc.message, where=exc.where, hint=bound) from exc
        comp = design.compensator
        final = test(comp, f"iteration {it}")
        if judged is not None:
            for name, extra in spectrum_tracking(final, judged).items():
                final.metrics[name].update(extra)
        history.append(
            {
                "iteration": it,
                "metrics": final.metrics,
                "hf_gain_db": comp.info["hf_gain_db"],
                "order": {nm: c.chosen.order for nm, c in design.choices.items()},
                "cutoff_hz": {nm: c.chosen.cutoff_hz for nm, c in design.choices.items()},
            }
        )
        if _meets(final.metrics, *targets):
            break
        pooled.append((final.plant, final.coherence))
        plant, coh = pool_plant_estimates(pooled)
    if design is None:
        raise RthsError("no compensator was designed (iterations must be at least 1)")
    comp = design.compensator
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
    if velocity is not None:
        overridden = allow_saturation and not velocity.fits
        info["velocity_capacity"] = {**velocity.summary(), "overridden": overridden}
    comp = Compensator(comp.names, comp.fs, comp.feedforward, comp.feedback_gain, comp.plants, info)
    design = Design(comp, design.choices, design.spectrum, design.options)
    return CompensationRun(comp, unc, final, history, len(history), met, design)


def compare_identification_drives(
    backend: Backend,
    hybrid_run: CompensationRun,
    *,
    context: TestContext,
    settings: CompensationConfig | None = None,
    settle: float = 2.0,
    nperseg: int = TRACKING_NPERSEG,
    flat_rms: float = 0.02 * INCH,
    rng: np.random.Generator | None = None,
    progress: ProgressCallback | None = None,
) -> dict:
    """Flat vs hybrid identification, judged at the test's own spectrum (source [5.5.1]).

    Builds a compensator from one flat ``flat_rms`` BLWN identification (one design, no
    iteration; designed for the same test spectrum and policy), then drives the *same*
    hybrid record (the displacement spectra TPHS predicts for the test) through it and
    through ``hybrid_run``'s compensator and reports the tracking of both. A flat design
    the policy or the fit refuses is reported with the reason instead of numbers.
    ``settings`` are the :func:`run_compensation` settings (order, cutoff, policy, ...) of both.

    Returns
    -------
    dict
        ``{"flat": {...}, "hybrid": {...}, "flat_rms_m": ..., "worse": [...]}``: per
        compensator ``{"actuators": {name: {"max_mag_err_db", "delay_ms",
        "test_spectrum_err_pct", "test_spectrum_phase_deg"}}, "hf_gain_db": {...}}`` or
        ``{"refused": reason}``; ``worse`` lists the actuators the flat-built compensator
        tracks worse where the test moves them (:func:`rths.lab.tracking.spectrum_tracking`)
        or with a larger ``|delay|``.
    """
    from rths.io.config import CompensationConfig

    settings = settings if settings is not None else CompensationConfig()
    system, geometry = context.system, context.geometry
    interface_height = context.interface_height
    rng = rng if rng is not None else np.random.default_rng(0)
    fs = backend.fs
    n_set = round(settle * fs)
    n = n_set + round(settings.duration_s * fs)
    out: dict = {"flat_rms_m": float(flat_rms)}
    try:
        flat = run_compensation(
            backend,
            context=context,
            # the source's flat identification: one design, its fit weighted by the
            # coherence alone
            settings=settings.model_copy(update={"iterations": 1, "fit_weighting": "coherence"}),
            drive="flat",
            settle=settle,
            nperseg=nperseg,
            flat_rms=flat_rms,
            rng=rng,
            progress=None if progress is None else (lambda s, k, t: progress(f"flat {s}", k, t)),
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
        t = tracking_test(
            backend, comp, x_d, settle=n_set, nperseg=nperseg, progress=progress, stage=stage
        )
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
