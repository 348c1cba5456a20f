"""The pre-run gate: one stability verdict on the loop as it will run, before anything moves.

What decides
------------
The poles of the complete sampled loop (:class:`rths.analysis.stability.SampledLoopModel`:
the table's small-signal model with its payload — commands → LVDTs and sensor forces,
control–structure interaction included — held by the D/A, the numerical substructure with
its mid-interval output, the compensator, the feedback gain and the I/O delay, in the order
the loop kernel runs), evaluated at two operating points of the table:

- the **test amplitude** (deciding): the backend's ``linear_model(forces=True,
  amplitude=σ_v)`` at the per-actuator RMS velocity the test will have
  (:func:`operating_amplitude`: the TPHS-predicted interface motion through the compensated
  table at rest);
- **at rest** (reported): ``linear_model(forces=True)``. Friction and valve underlap make a
  table at rest lead more than at the test's amplitude, so a loop may grow at rest and
  decay at amplitude: it then settles on a small limit cycle, which the ramp-up passes
  through in seconds (``small_amplitude = "limit cycle"``: a warning in the run's record,
  not a refusal unless ``[run.safety] gate_refuse_small_amplitude``).

A test that asks the actuators for more velocity than their valves deliver at full opening
(:func:`rths.lab.capacity.check_velocity`, on a backend that states its
``velocity_capacity``) saturates them: the table then lags far more than the linear model
says and the loop diverges while the poles decay (generated systems of
``benchmarks/bench_adaptive.py`` aborted 3–20 s after passing). The gate refuses it
(``saturation``), whatever the poles; ``--force`` runs it, logged.

Given the run's own stage drive (``drive``: the record the run will use, known before it
starts), the gate also checks its *peaks* (:func:`rths.lab.capacity.check_drive_velocity`:
each actuator's desired velocity for that record under perfect tracking): where a peak passes
the capacity the valves saturate for those moments. That is a warning (``drive_warning``),
not a refusal: most runs that saturate briefly on the largest peaks of the drive finish
(``benchmarks/results/adaptive_comparison.txt``, issue 17), and no rule on the drive alone
told the one that aborted from them.

A backend without a model (``linear_model`` returns ``None``) is judged on the
compensator's fitted models (:func:`rths.lab.loop_check.fitted_loop_plant`: measured at the
test amplitude; the small-amplitude behaviour is then not assessed). With neither, or with a
numerical substructure above :data:`DENSE_GATE_MAX_STATES` states (a large FE support: its
sampled loop is assessed by :func:`rths.analysis.sparse_loop.sparse_loop_radius`), the gate
cannot judge and refuses; ``--force`` runs the loop ungated, logged.

Verdict
-------
The growth band is the fastest growth rate over the model uncertainty
(:class:`rths.analysis.stability.ModelUncertainty`: I/O delay ±1 sample, table gain
±0.5 dB): ``stable`` when the whole band decays, ``unstable`` when it all grows,
``marginal`` in between. The gate passes a loop whose band at the test amplitude stays
below ``[run.safety] gate_growth_per_s`` (default 0: ``stable`` only); ``--force`` runs any
loop, logged.

Adaptive loops
--------------
An adaptive loop (:mod:`rths.rtloop.adaptive`) is judged at its start and at the corners
of its trust region (the feedforward ``Θ(z) C(z)`` of each: the polynomial's 8, and with
``n`` mode bands ``40 + 4n`` worst cases, each actuator at its own region's bounds,
:func:`rths.transfer.prefilter.trust_region_corners`); the deciding verdict is the worst of
them (``worst_at``). When the start passes and the worst corner does not, the trust region
is narrowed about the design where that corner fails, one step at a time:

1. the actuators are grouped by their lines of action (parallel lines one group,
   :func:`rths.transfer.kinematics.parallel_groups` on the loop's small-angle map
   ``setup.J``: X1/X2, Y1, Z1-Z3 on the ShoreWestern 6-DOF table; an actuator whose
   direction is not known is its own group);
2. the worst corner is judged once more per group with that group's rows put back at the
   design (the other rows at the corner); the group whose return lowers the worst growth
   most is the one narrowed (when no group's return lowers it, every row is: the failure
   needs the actuators together);
3. that group's rows are narrowed by :data:`NARROWING_STEP` about the design (after ``k``
   steps a row's bounds are ``design ± NARROWING_STEP^k × (full − design)``,
   :meth:`rths.rtloop.adaptive.AdaptiveLaw.narrowed` with a factor per row) and every
   corner is judged again;

at most :data:`MAX_NARROWINGS` steps; a region whose worst corner still fails then is
refused as before. The narrowed region replaces ``setup.adaptive`` (the run adapts inside
it) and ``trust_scale`` says per actuator how far it was narrowed (``smallest_trust_scale``
the one number). Halving the whole region, as the gate first did, also bound actuators whose
corners did not fail: on the held-out systems of ``benchmarks/bench_adaptive.py`` (seed
2026) the failing corners were the vertical actuators' (at the in-phase rocking mode) while
the halving pinned the horizontal X actuators, which the law needed, at their halved bounds
(``benchmarks/results/adaptive_comparison.txt``, "why the held-out runs fail"). The step is
finer than a halving so that a group is narrowed no more than its corners need.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from rths.analysis.planning import blwn_psd
from rths.analysis.stability import (
    LoopVerdict,
    ModelUncertainty,
    SampledLoopModel,
    compensated_transfer,
    operating_point,
)
from rths.analysis.substructuring import tphs
from rths.errors import ModelError
from rths.lab.capacity import DriveVelocityCheck, check_drive_velocity, check_velocity
from rths.models.lti import StateSpace, drop_inert_states, series
from rths.models.substructures import substructure_frfs
from rths.rtloop.setup import LoopSetup
from rths.transfer.kinematics import parallel_groups

if TYPE_CHECKING:
    from rths.lab.backend import Backend
    from rths.models.notional import NotionalSystem
    from rths.transfer.compensation import Compensator

__all__ = [
    "DENSE_GATE_MAX_STATES",
    "MAX_NARROWINGS",
    "NARROWING_STEP",
    "GateResult",
    "loop_model",
    "loop_plant",
    "operating_amplitude",
    "stability_gate",
]

#: most narrowing steps (all actuator groups together) the gate takes on an adaptive loop's
#: trust region to make every corner pass (module notes): one group down to
#: ``NARROWING_STEP⁸ ≈ 0.10``; a gate that takes them all judges the corners 9 times (and
#: each group's return 8 times), twice the four halvings it replaces
MAX_NARROWINGS = 8

#: factor of one narrowing step of an actuator group's trust region about the design: on
#: the held-out h1-h3 of ``benchmarks/bench_adaptive.py`` (seed 2026) 0.75 and 0.7 take the
#: same steps (2, 1, 3) and 0.75 leaves the wider region (h3: X ×0.75, Z ×0.5625)
NARROWING_STEP = 0.75

#: largest numerical substructure the verdict's dense loop model takes (a (2m)² matrix and
#: its eigenvalues over the uncertainty grid); above it the gate cannot judge (``--force``)
DENSE_GATE_MAX_STATES = 2000


@dataclass(frozen=True)
class GateResult:
    """Verdict of the pre-run gate.

    Attributes
    ----------
    verdict : LoopVerdict or None
        ``None`` when there is no model to judge the loop with (``cannot_judge`` says why).
    growth_limit : float
        ``gate_growth_per_s``: the band's upper end at the test amplitude must be below it.
    refuse_small_amplitude : bool
        Also refuse a loop that grows at rest (``gate_refuse_small_amplitude``).
    amplitude : {actuator: RMS velocity m/s} the deciding model was linearised at
    saturation : str or None
        Why the linear verdict does not hold for this test: it asks the actuators for more
        velocity than their valves deliver (:mod:`rths.lab.capacity`); the gate then refuses.
    drive_velocity : DriveVelocityCheck or None
        The run's own drive against the valves (module notes); ``None`` when the gate was
        not given the drive or the backend states no capacity.
    worst_at : str
        Where the deciding verdict was found: ``design`` (a fixed loop), ``start``, or the
        trust region's corner (``corner θ=[…]``: the first actuator's row of it).
    trust_scale : {actuator: float}
        How far the gate narrowed each actuator's trust region about the design (module
        notes; 1 not narrowed, ``NARROWING_STEP^k`` after ``k`` steps of its group); empty
        when the loop was not judged.
    """

    verdict: LoopVerdict | None
    growth_limit: float = 0.0
    refuse_small_amplitude: bool = False
    cannot_judge: str | None = None
    amplitude: dict | None = None
    worst_at: str = "design"
    trust_scale: dict[str, float] = field(default_factory=dict)
    saturation: str | None = None
    drive_velocity: DriveVelocityCheck | None = None

    # -- the verdict in short ----------------------------------------------------------------
    @property
    def label(self) -> str:
        """``stable`` / ``marginal`` / ``unstable``, or ``not judged``."""
        return "not judged" if self.verdict is None else self.verdict.verdict

    @property
    def stable(self) -> bool:
        return self.verdict is not None and self.verdict.verdict == "stable"

    @property
    def growth_per_s(self) -> float:
        return float("nan") if self.verdict is None else self.verdict.growth_per_s

    @property
    def critical_hz(self) -> float:
        return float("nan") if self.verdict is None else self.verdict.deciding.critical.freq_hz

    @property
    def spectral_radius(self) -> float:
        return float("nan") if self.verdict is None else self.verdict.deciding.spectral_radius

    @property
    def method(self) -> str:
        return "none" if self.verdict is None else self.verdict.decided_by

    @property
    def smallest_trust_scale(self) -> float:
        """The smallest of :attr:`trust_scale` (1 when nothing was narrowed)."""
        return float(min(self.trust_scale.values(), default=1.0))

    def narrowed_line(self) -> str | None:
        """The narrowed trust region in one line (each narrowed actuator's scale), or
        ``None`` when no actuator's region was narrowed."""
        narrowed = {a: v for a, v in self.trust_scale.items() if v < 1.0}
        if not narrowed:
            return None
        return "trust region narrowed about the design: " + ", ".join(
            f"{a} ×{v:.3g}" for a, v in narrowed.items()
        )

    @property
    def passed(self) -> bool:
        """Whether the gate lets the run start without ``--force``."""
        if self.verdict is None or self.saturation is not None:
            return False
        if not self.verdict.deciding.band[1] < self.growth_limit:
            return False
        return not (self.refuse_small_amplitude and self.verdict.limit_cycle_note())

    def warning(self) -> str | None:
        """What a passed gate still warns about (a small-amplitude limit cycle), or ``None``."""
        return None if self.verdict is None else self.verdict.limit_cycle_note()

    def drive_warning(self) -> str | None:
        """One line when a peak of the run's drive asks an actuator for more velocity than
        its valve delivers (:meth:`rths.lab.capacity.DriveVelocityCheck.warning`), else
        ``None``."""
        return None if self.drive_velocity is None else self.drive_velocity.warning()

    def reason(self) -> str:
        """Why the gate refuses (one line)."""
        if self.saturation is not None:
            return f"the stability verdict (a linear loop) does not hold: {self.saturation}"
        if self.verdict is None:
            return f"the stability gate cannot judge this loop: {self.cannot_judge}"
        v = self.verdict
        if v.deciding.band[1] >= self.growth_limit:
            where = ""
            if self.worst_at not in ("design", "start"):
                where = f" (at the trust region's {self.worst_at})"
            return (
                f"the sampled RTHS loop is {v.line()}{where}; the gate needs the band below "
                f"{self.growth_limit:g}/s"
            )
        return f"the gate refuses a small-amplitude limit cycle: {v.limit_cycle_note()}"

    def hint(self, forced: str = "--force to override") -> str:
        """What the user can do about the refusal (the saturation message carries its own)."""
        if self.saturation is not None:
            return forced
        return f"compensate the table, or {forced}"

    def summary(self) -> dict:
        drive = None if self.drive_velocity is None else self.drive_velocity.summary()
        out = {
            "verdict": self.label,
            "growth_per_s": None if self.verdict is None else self.growth_per_s,
            "passed": self.passed,
            "growth_limit_per_s": self.growth_limit,
            "refuse_small_amplitude": self.refuse_small_amplitude,
            "warning": self.warning(),
            "cannot_judge": self.cannot_judge,
            "saturation": self.saturation,
            "drive_warning": self.drive_warning(),
            "drive_velocity": drive,
            "amplitude_rms_velocity_m_s": self.amplitude,
            # kept for readers of earlier summaries
            "stable": self.stable,
            "spectral_radius": None if self.verdict is None else self.spectral_radius,
            "critical_pole_hz": None if self.verdict is None else self.critical_hz,
            "method": self.method,
            "worst_at": self.worst_at,
            "trust_scale": dict(self.trust_scale),
            "trust_scale_smallest": self.smallest_trust_scale,
        }
        if self.verdict is not None:
            out.update({k: v for k, v in self.verdict.summary().items() if k not in out})
        return out

    def record_summary(self) -> dict:
        """The verdict for a run record's metadata (scalars and the JSON of
        :meth:`summary`)."""
        band = self.verdict.deciding.band if self.verdict is not None else (np.nan, np.nan)
        drive = self.drive_velocity
        peak_ratio = np.nan if drive is None else float(np.max(drive.ratio))
        return {
            "verdict": self.label,
            "passed": self.passed,
            "growth_per_s": float(self.growth_per_s),
            "growth_band_per_s": np.array(band, dtype=float),
            "critical_hz": float(self.critical_hz),
            "decided_by": self.method,
            "worst_at": self.worst_at,
            "trust_scale": {a: float(v) for a, v in self.trust_scale.items()},
            "trust_scale_smallest": self.smallest_trust_scale,
            "drive_peak_ratio": peak_ratio,
            "json": json.dumps(self.summary(), default=float),
        }


def loop_plant(setup: LoopSetup, table: StateSpace) -> StateSpace:
    """Plant for the sampled-loop analysis: commands → [wrench in loop coordinates, LVDTs].

    ``table`` maps the actuator commands to the LVDTs followed by the sensor forces (a
    backend's ``linear_model(forces=True)``).
    """
    na, nf = setup.n_act, len(setup.force_names)
    if table.n_outputs != na + nf or table.n_inputs != na:
        raise ModelError(
            f"table model has {table.n_inputs} inputs / {table.n_outputs} outputs; expected "
            f"{na} / {na + nf} (LVDTs then forces)"
        )
    C = np.vstack([setup.Tw @ table.C[na:], table.C[:na]])
    D = np.vstack([setup.Tw @ table.D[na:], table.D[:na]])
    return drop_inert_states(StateSpace(table.A, table.B, C, D))


def loop_model(
    setup: LoopSetup, plant: StateSpace, feedforward: StateSpace | None = None
) -> SampledLoopModel:
    """The sampled loop of ``setup`` (numerical substructure, kinematics, compensator,
    feedback) around ``plant`` (commands → [wrench, LVDTs], e.g. :func:`loop_plant`);
    ``feedforward`` replaces the compensator's (an adaptive loop's ``Θ(z) C(z)``)."""
    return SampledLoopModel(
        plant,
        setup.numerical.model.select(outputs=list(range(setup.r))),
        setup.fs,
        kinematics=setup.J @ setup.Gq,
        feedforward=setup.compensator_ss if feedforward is None else feedforward,
        feedback_gain=np.diag(setup.feedback_gain),
    )


def _corner_label(corner: np.ndarray, actuators) -> str:
    label = "corner θ=[" + ", ".join(f"{v:+.3g}" for v in corner[0]) + "]"
    if not np.all(corner == corner[0]):
        label += f" ({actuators[0]}'s row; each actuator at its own region's bounds)"
    return label


def _deciding_point(
    setup: LoopSetup, plant: StateSpace, io_delay: int, *, source: str, unc, limit: float
):
    """The deciding operating point of ``setup`` on ``plant`` and, for an adaptive loop, the
    worst over its start and trust-region corners, narrowing the region by actuator group
    while the start passes and the worst corner does not (module notes). Returns ``(point,
    worst_at, trust_scale)``, ``trust_scale`` per actuator ``(n_act,)``; may replace
    ``setup.adaptive`` by the narrowed law."""

    def judge(feedforward=None, margins=False):
        return operating_point(
            loop_model(setup, plant, feedforward), io_delay, name="test amplitude",
            source=source, uncertainty=unc, margins=margins,
        )  # fmt: skip

    def at(law, theta=None):
        return judge(series(setup.compensator_ss, law.prefilter(theta)))

    full = setup.adaptive
    na = setup.n_act
    if full is None:
        return judge(margins=True), "design", np.ones(na)
    groups = parallel_groups(setup.J[:, :3])
    steps = np.zeros(na)
    law = full
    start = judge(series(setup.compensator_ss, law.prefilter()), margins=True)
    for attempt in range(MAX_NARROWINGS + 1):
        worst, corner = start, None
        for c in law.corners():
            point = at(law, c)
            if point.band[1] > worst.band[1]:
                worst, corner = point, c
        if corner is None or worst.band[1] < limit:
            break
        if start.band[1] >= limit or attempt == MAX_NARROWINGS:
            break
        rows = _rows_to_narrow(law, corner, groups, worst.band[1], at)
        steps[rows] += 1  # the run adapts inside the narrowed region
        law = full.narrowed(NARROWING_STEP**steps)
        setup.adaptive = law
    name = "start" if corner is None else _corner_label(corner, setup.actuators)
    return worst, name, NARROWING_STEP**steps


def _rows_to_narrow(law, corner: np.ndarray, groups, growth: float, at) -> list[int]:
    """The rows of the group whose return to the design (the other rows at ``corner``)
    lowers the corner's growth (``growth``, 1/s) most; every row when none lowers it
    (module notes). ``at(law, theta)`` judges the loop at coefficients ``theta``."""
    if len(groups) == 1:
        return list(groups[0])
    design = law.design
    best, best_growth = None, growth
    for g in groups:
        back = corner.copy()
        back[list(g)] = design[list(g)]
        lowered = at(law, back).band[1]
        if lowered < best_growth:
            best, best_growth = g, lowered
    return list(range(corner.shape[0])) if best is None else list(best)


def _per_actuator(setup: LoopSetup, scale: np.ndarray) -> dict[str, float]:
    return {a: float(v) for a, v in zip(setup.actuators, scale, strict=True)}


def operating_amplitude(
    setup: LoopSetup, system: NotionalSystem, table: StateSpace, io_delay: int
) -> dict[str, float]:
    """Per-actuator RMS velocity (m/s) the test will have: the TPHS-predicted desired motion
    (perfect tracking, the exciter's nominal spectrum) through the compensated table
    ``Â = (I + A K)⁻¹ A (C + K)``, ``A`` the LVDT part of ``table`` with the I/O delay and
    the hold's half sample."""
    ex = system.exciter
    f = np.linspace(0.02, min(4 * ex.cutoff_hz, 0.45 * setup.fs), 4000)
    coords = setup.info.get("coordinates", "6dof")
    fr = substructure_frfs(system, f, coords)
    x = tphs(fr.P, fr.N, fr.Pi).displacement[:, :, 0]  # (nf, r) per unit stage displacement
    xd = x @ (setup.J @ setup.Gq).T  # (nf, na)
    na = setup.n_act
    A = table.select(outputs=list(range(na))).frequency_response(f)
    A = A * np.exp(-2j * np.pi * f * (io_delay + 0.5) / setup.fs)[:, None, None]
    C = setup.compensator_ss.frequency_response(f)
    Ahat = compensated_transfer(A, C, np.diag(setup.feedback_gain))
    xm = np.einsum("fij,fj->fi", Ahat, xd)
    psd = (
        np.abs(2 * np.pi * f[:, None] * xm) ** 2
        * blwn_psd(f, ex.rms, ex.cutoff_hz, ex.order)[:, None]
    )
    rms = np.sqrt(np.trapezoid(psd, f, axis=0))
    return {name: float(v) for name, v in zip(setup.actuators, rms, strict=True)}


def _saturation(backend: Backend, system: NotionalSystem) -> str | None:
    """Why the test saturates the backend's valves (:mod:`rths.lab.capacity`), or ``None``."""
    stated = getattr(backend, "velocity_capacity", None)
    if system is None or not callable(stated) or not stated():
        return None
    check = check_velocity(backend, system, backend.geometry, backend.interface_height)
    return None if check is None or check.fits else f"{check.message()}; {check.hint()}"


def stability_gate(
    setup: LoopSetup,
    *,
    backend: Backend,
    system: NotionalSystem,
    compensator: Compensator | None = None,
    growth_limit: float = 0.0,
    refuse_small_amplitude: bool = False,
    uncertainty: ModelUncertainty | None = None,
    drive: np.ndarray | None = None,
) -> GateResult:
    """The verdict on the loop of ``setup`` on ``backend`` (module notes).

    Parameters
    ----------
    setup : LoopSetup
    backend : rths.lab.backend.Backend
        Its ``io_delay`` (samples) and ``linear_model`` are all the gate uses.
    system : NotionalSystem
        The test (its equipment, for the fitted-model loop; its exciter, for the amplitude).
    compensator : Compensator, optional
        The fitted models of a backend without ``linear_model``.
    growth_limit, refuse_small_amplitude : the gate's policy (``[run.safety]``)
    uncertainty : ModelUncertainty, optional
    drive : (n,) array, optional
        The run's stage motion (m, at the backend's rate, ramps applied): its peaks are
        checked against the valves (``drive_velocity``, a warning).
    """
    io_delay = getattr(backend, "io_delay", None)
    drive_check = None
    if drive is not None and system is not None:
        drive_check = check_drive_velocity(backend, system, drive)
    policy = {
        "growth_limit": float(growth_limit),
        "refuse_small_amplitude": refuse_small_amplitude,
        "saturation": _saturation(backend, system),
        "drive_velocity": drive_check,
    }
    if io_delay is None:
        return GateResult(None, cannot_judge="the backend does not state its I/O delay", **policy)
    n_states = setup.numerical.n_states
    if n_states > DENSE_GATE_MAX_STATES:
        return GateResult(
            None,
            cannot_judge=(
                f"the numerical substructure has {n_states} states; the verdict's dense "
                f"loop model stops at {DENSE_GATE_MAX_STATES} (the sampled loop of a large "
                "modal support: rths.analysis.sparse_loop.sparse_loop_radius)"
            ),
            **policy,
        )
    unc = uncertainty or ModelUncertainty()
    rest = backend.linear_model(forces=True)
    if rest is not None:
        amp = operating_amplitude(setup, system, rest, io_delay)
        moving = backend.linear_model(forces=True, amplitude=amp)
        deciding, worst_at, scale = _deciding_point(
            setup, loop_plant(setup, moving), io_delay,
            source="the backend's linear model at the test's RMS velocities", unc=unc,
            limit=float(growth_limit),
        )  # fmt: skip
        at_rest = operating_point(
            loop_model(setup, loop_plant(setup, rest)), io_delay, name="rest",
            source="the backend's linear model at rest", uncertainty=unc,
        )  # fmt: skip
        verdict = LoopVerdict(
            deciding, at_rest, "sampled-loop poles on the backend's linear model at the test "
            "amplitude",
        )  # fmt: skip
        return GateResult(verdict, amplitude=amp, worst_at=worst_at,
                          trust_scale=_per_actuator(setup, scale), **policy)  # fmt: skip
    if compensator is None or not getattr(compensator, "info", {}).get("fit"):
        return GateResult(
            None,
            cannot_judge="the backend has no linear model and there is no compensator with "
            "fitted table models",
            **policy,
        )
    from rths.lab.loop_check import fitted_loop_plant

    coords = setup.info.get("coordinates", "6dof")
    plant = fitted_loop_plant(compensator, setup.J @ setup.Gq, system, coords, io_delay)
    deciding, worst_at, scale = _deciding_point(
        setup, plant, io_delay,
        source="the compensator's fitted table models (measured at the test amplitude)", unc=unc,
        limit=float(growth_limit),
    )  # fmt: skip
    verdict = LoopVerdict(
        deciding, None, "sampled-loop poles on the compensator's fitted models (the backend "
        "has no linear model)",
    )  # fmt: skip
    return GateResult(verdict, worst_at=worst_at, trust_scale=_per_actuator(setup, scale),
                      **policy)  # fmt: skip
