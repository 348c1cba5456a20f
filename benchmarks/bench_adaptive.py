"""Fixed vs adaptive compensation: resonance errors on generated systems and under drift.

Each case is a system made from the example config (equipment mass, isolator rates per
direction, CG height, plates per level) or the example with drift during the run (valve
bandwidth −20 % and oil bulk modulus −30 % ramped linearly over the excitation; payload
mass +10 % over the mass the table was compensated with). Per case: the table is
compensated for the nominal system (:func:`rths.lab.compensation_run.run_compensation`),
then the same RTHS test (same drive seed) is run with the fixed and with the adaptive
feedforward, and each run's resonances are compared with its own full-system reference
(:func:`rths.report.run_report.compare_run`). The acceptance: adaptive within 1 dB and
0.5 % at every resonance, the fixed run's numbers printed beside.

The error budget (issue 17, item 3 of the acceptance's evidence): beside each run's error
the in-run prediction of it (:func:`rths.report.run_report.tracking_prediction`: TPHS with
the tracking the table had during that run, read with the run's estimator on the run's
window). With perfect tracking the same path is the full-system reference to 0.01 dB
(``tests/report/test_tracking_prediction.py``), so a run's error less its prediction is
what the loop, the estimator and the models cost — everything but the tracking. An ideal
table cannot be run instead: the virtual lab's linear table with actuators fast enough to
be ideal (≥ 600 Hz, only the one-sample pipeline and the hold left) is unstable in this
loop at the 1.14 Hz out-of-plane mode — the gate's sampled-loop model says +0.08/s at
600 Hz, +0.14/s at 1 kHz (−0.014/s at 300 Hz), and the runs abort on the detector —, and at
450 Hz its (60 s) run departs from its own prediction by 1.5–1.9 dB, which the hydraulic runs never
do (within 0.25 dB).

Run: ``python benchmarks/bench_adaptive.py [--cases all|generated|drift|NAME,...]
[--duration 200] [--comp-duration 48] [--iterations 4] [--json FILE] [--compensators DIR]
[--fixed-from JSON]`` (long: each case compensates, about 1–4 min, and runs twice;
``--compensators`` keeps the designs for the next call, ``--fixed-from`` keeps an earlier
call's fixed runs and runs only the adaptive ones). ``--reread FOLDER [FOLDER …]`` compares
the records an earlier call left (``NAME-fixed.h5``, ``NAME-adaptive.h5``) again, without
running the loop.

Held out (issue 17: "the run has to be right on a system nobody tuned the procedure to"):
``--held-out N --held-out-seed S`` replaces the case table by N systems drawn from
``numpy.random.default_rng(S)`` within the issue's ranges (:func:`draw_held_out`), each at
the file's drive rule (:func:`drive_by_rule`) and, where the design refuses the (0.5, 20) Hz
band, the smallest whole-hertz band top it accepts; ``--cases NAME,...`` then picks among
the drawn ones (to split them over processes).

The frequency is judged as :func:`rths.report.run_report.compare_run` judges it: by the
single-mode fit where the reference's peak has a half-power band in the fit's window, by the
peak line elsewhere (:func:`rths.analysis.resonance_reading.read_resonance_frequency`); the
table prints the reading used (``f``/``l``), the fit's σ and the peak line's error beside it.
"""

from __future__ import annotations

import argparse
import json
import time
import tomllib
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

EXAMPLE = Path(__file__).resolve().parents[1] / "src" / "rths" / "examples" / "notional_6dof.toml"


@dataclass
class Case:
    """One system (changes to the example config) and its drift during the run."""

    name: str
    mass_kg: float = 40.0
    iso_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)  # equipment isolator x, y, z
    cg_height_in: float = 8.0
    plates: tuple[int, int] = (1, 3)
    valve_bw_end: float = 1.0  # valve bandwidth at the end of the excitation (× nominal)
    bulk_end: float = 1.0  # bulk modulus at the end (× nominal)
    run_mass_scale: float = 1.0  # equipment mass during the run over the compensated one
    exciter_rms_in: float = 0.2  # the drive: stage displacement RMS (in), the example's 0.2
    band_hz: tuple[float, float] = (0.5, 20.0)  # [test] band_hz, the example's
    extra: dict = field(default_factory=dict)


#: 12 generated systems spanning the brief's ranges, and the drift cases.
#:
#: The drive: a lab sets the drive the table can deliver. The 1-gpm valves move a piston at
#: most 0.171 m/s (full opening, no load). One rule for every case: its exciter RMS is the
#: smaller of the example's 0.2 in (or the case's earlier lower drive) and the largest RMS at
#: which every peak of its own run's drive (seed 1, 200 s) stays within that velocity
#: (:attr:`rths.lab.capacity.DriveVelocityCheck.largest_exciter_rms`, which the run's gate
#: reports before the table moves), rounded down to 0.01 in. The drive's largest peak is 4.6 σ
#: at 120.6-120.8 s in every case (the records share the seed); the 3σ check of the RMS
#: (:func:`rths.lab.capacity.check_velocity`) passes them all. Where the rule lowers a drive
#: the comment gives the check's largest RMS (benchmarks/results/adaptive_comparison.txt);
#: m100, m60-soft, x-soft-y-stiff, m80-soft-high keep 0.2 in (largest 0.25-0.82 in).
GENERATED = [
    # largest 0.0756 in (0.1 in asked Z1 for 1.32× the valves' velocity at 120.8 s); 0.1 in
    # was already below the example's: a 20 kg pump's own forces are smaller than the 40 kg
    # one's (the example's drive is a force, stage mass × its acceleration)
    Case("m20", mass_kg=20.0, exciter_rms_in=0.07),
    Case("m100", mass_kg=100.0, cg_height_in=7.0),
    # the example's drive; its transverse Y1 moves less than the LVDT's noise, which the
    # design no longer holds against it (rths.transfer.above_band.above_lvdt_noise)
    Case("m60-soft", mass_kg=60.0, iso_scale=(0.5, 0.5, 0.5)),
    # largest 0.0761 in (stiff isolators pass the rocking to Z)
    Case("m30-stiff", mass_kg=30.0, iso_scale=(1.5, 1.5, 1.5), exciter_rms_in=0.07),
    Case("x-soft-y-stiff", iso_scale=(0.5, 1.5, 1.0)),
    Case("x-stiff-z-soft", iso_scale=(1.5, 1.0, 0.5), exciter_rms_in=0.15),  # largest 0.151
    Case("cg-low", cg_height_in=5.0, exciter_rms_in=0.17),  # largest 0.172 (Z2 at 12.9 s)
    Case("cg-high", cg_height_in=12.0, exciter_rms_in=0.11),  # largest 0.111
    # largest 0.132 in; at 0.2 in (3σ use 0.86) the drive peaked at 1.51× the valves'
    # velocity on Z1 at 120.8 s (11 excursions) and the runs saturated and aborted there
    Case("plates-2-2", plates=(2, 2), exciter_rms_in=0.13),
    Case("plates-1-2", plates=(1, 2), mass_kg=50.0, exciter_rms_in=0.14),  # largest 0.149
    Case("m80-soft-high", mass_kg=80.0, iso_scale=(0.7, 0.7, 1.2), cg_height_in=10.0),
    # largest 0.0725 in; and its out-of-phase rocking mode is at 20.5 Hz, above the example's
    # 20 Hz band edge: a lab tests up to where the system's modes are (the design refused the
    # 20 Hz band: the mode's motion, tracked by the inverse, puts 10.1 % of the command above
    # the band, and says so)
    Case(
        "m25-z-stiff",
        mass_kg=25.0,
        iso_scale=(1.0, 1.0, 1.5),
        plates=(1, 2),
        exciter_rms_in=0.07,
        band_hz=(0.5, 22.0),
    ),
]
#: The example with drift; the check's capacity is the nominal valve's (the bandwidth drift
#: does not change its flow), the payload cases' drive carries the +10 % mass.
DRIFT = [
    Case("drift-valve", valve_bw_end=0.8, exciter_rms_in=0.13),  # largest 0.135
    Case("drift-bulk", bulk_end=0.7, exciter_rms_in=0.13),  # largest 0.135
    Case("drift-payload", run_mass_scale=1.1, exciter_rms_in=0.15),  # largest 0.151
    Case(
        "drift-all", valve_bw_end=0.8, bulk_end=0.7, run_mass_scale=1.1, exciter_rms_in=0.15
    ),  # largest 0.151
]
CASES = {c.name: c for c in GENERATED + DRIFT}

#: The held-out draw's ranges (issue 17, item 4): equipment mass (kg) and the isolator rate
#: scale per direction (x, y, z drawn independently) uniform over the issue's; the CG height
#: (in) uniform over what the case table spans (5-12 in: cg-low, cg-high); plates per level
#: one of the combinations the table uses, each as likely.
HELD_OUT_MASS_KG = (20.0, 100.0)
HELD_OUT_ISO_SCALE = (0.5, 1.5)
HELD_OUT_CG_IN = (min(c.cg_height_in for c in GENERATED), max(c.cg_height_in for c in GENERATED))
HELD_OUT_PLATES = tuple(sorted({c.plates for c in GENERATED}))
#: the drive rule's ceiling (in, the example's) and its run (s; seed 1, the config's)
DRIVE_CEILING_IN = 0.2
DRIVE_RULE_DURATION_S = 200.0
#: how far a held-out case's band top may be raised (Hz) when the design refuses 20 Hz
BAND_TOP_MAX_HZ = 30.0


def draw_held_out(n: int, seed: int) -> list[Case]:
    """``n`` systems nobody tuned the law to, from ``numpy.random.default_rng(seed)``.

    Per case, in this order: mass (kg, rounded to 0.1), the x, y, z isolator rate scales
    (rounded to 0.01), CG height (in, rounded to 0.1), an index into
    :data:`HELD_OUT_PLATES`; named ``h{i}-m{mass}`` (i from 1, mass in whole kg). The drive
    and band are the example's until :func:`drive_by_rule` and the design settle them.
    """
    rng = np.random.default_rng(seed)
    cases = []
    for i in range(1, n + 1):
        mass = round(float(rng.uniform(*HELD_OUT_MASS_KG)), 1)
        iso = tuple(round(float(v), 2) for v in rng.uniform(*HELD_OUT_ISO_SCALE, size=3))
        cg = round(float(rng.uniform(*HELD_OUT_CG_IN)), 1)
        plates = HELD_OUT_PLATES[int(rng.integers(len(HELD_OUT_PLATES)))]
        cases.append(Case(f"h{i}-m{round(mass)}", mass_kg=mass, iso_scale=iso,
                          cg_height_in=cg, plates=plates))  # fmt: skip
    return cases


def drive_check(case: Case):
    """``case``'s own run drive (its config's seed and exciter RMS,
    :data:`DRIVE_RULE_DURATION_S`, the loop's ramps, the run's mass) against the valves'
    no-load velocity (:func:`rths.lab.capacity.check_drive_velocity`, what the gate
    reports)."""
    from rths.lab.capacity import check_drive_velocity
    from rths.rtloop.session import RTHSSession
    from rths.rtloop.setup import stage_ramp

    cfg = _config(case_dict(case, mass_scale=case.run_mass_scale))
    session = RTHSSession(cfg)
    try:
        sched = session.setup.schedule(
            cfg.run.model_copy(update={"duration_s": DRIVE_RULE_DURATION_S})
        )
        drive = session.drive(sched.n_total, sched.n_up) * stage_ramp(sched)
        return check_drive_velocity(session.backend, session.system, drive)
    finally:
        session.close()


def largest_drive_in(case: Case) -> float:
    """The largest exciter RMS (in) at which every peak of ``case``'s own run drive stays
    within the valves' no-load velocity (:func:`drive_check`,
    :attr:`~rths.lab.capacity.DriveVelocityCheck.largest_exciter_rms`)."""
    from rths.units import INCH

    return float(drive_check(case).largest_exciter_rms / INCH)


def drive_by_rule(case: Case) -> tuple[Case, float]:
    """``case`` at the file's drive rule: the smaller of :data:`DRIVE_CEILING_IN` and
    :func:`largest_drive_in`, rounded down to 0.01 in; and that largest RMS (in)."""
    largest = largest_drive_in(case)
    rms = min(DRIVE_CEILING_IN, np.floor(largest * 100.0 + 1e-9) / 100.0)
    return replace(case, exciter_rms_in=round(float(rms), 2)), largest


def describe(case: Case, *, drive: bool = True) -> str:
    """One line of a case's parameters (``drive``: with its drive RMS and band)."""
    iso = ", ".join(f"{v:.2f}" for v in case.iso_scale)
    plates = f"{case.plates[0]}-{case.plates[1]}"
    text = (f"{case.name:>10}: mass {case.mass_kg:5.1f} kg, isolator scale x, y, z ({iso}), "
            f"CG {case.cg_height_in:4.1f} in, plates {plates}")  # fmt: skip
    if drive:
        text += (f", drive {case.exciter_rms_in:.2f} in, band {case.band_hz[0]:g}-"
                 f"{case.band_hz[1]:g} Hz")  # fmt: skip
    return text


def case_dict(case: Case, *, mass_scale: float = 1.0, adaptive: bool = False) -> dict:
    """The example config as a dict, changed for ``case`` (through the config layer)."""
    d = tomllib.loads(EXAMPLE.read_text(encoding="utf-8"))
    eq = d["equipment"]
    eq["mass"] = f"{case.mass_kg * mass_scale} kg"
    eq["cg_height"] = f"{case.cg_height_in} in"
    k = [61.0, 61.0, 192.0]
    eq["isolators"]["stiffness"] = [f"{k[i] * case.iso_scale[i]} lbf/in" for i in range(3)]
    d["support"]["plates_per_level"] = list(case.plates)
    eq["exciter"]["rms"] = f"{case.exciter_rms_in} in"
    d["test"]["band_hz"] = list(case.band_hz)
    d["compensation"]["adaptive"] = adaptive
    # the gate policy this comparison was designed with (1/s, the default before the one
    # verdict made it 0): it compares tracking, fixed vs adaptive, on loops that grow at most
    # slowly under the model uncertainty, which the in-loop detector watches
    d.setdefault("run", {}).setdefault("safety", {})["gate_growth_per_s"] = 1.0
    for key, value in case.extra.items():
        d[key].update(value)
    return d


def _config(d: dict):
    from rths.io.config import config_from_dict

    return config_from_dict(d, str(EXAMPLE))


def compensate(case: Case, duration_s: float, iterations: int):
    """The compensator designed for the case's nominal system."""
    from rths.lab.compensation_run import TestContext, run_compensation
    from rths.lab.configured import lab_for_test
    from rths.lab.virtual import virtual_lab_from_config

    cfg = _config(case_dict(case))
    lab_cfg, system = lab_for_test(cfg, f"{case.name}: lab")
    backend = virtual_lab_from_config(lab_cfg, system, payload=True)
    settings = cfg.compensation.model_copy(
        update={"duration_s": duration_s, "iterations": iterations}
    )
    with backend:
        run = run_compensation(
            backend,
            context=TestContext(system, backend.geometry, lab_cfg.fixture.interface_height),
            settings=settings,
            rng=np.random.default_rng(lab_cfg.seed),
        )
    return run.compensator


def run_case(case: Case, compensator, *, adaptive: bool, duration_s: float, record: Path) -> dict:
    """One RTHS run of ``case`` (drift applied between blocks), compared with its own
    full-system reference; the resonances and, adaptive, the final coefficients."""
    from rths.io.record_reader import read_run
    from rths.rtloop.session import RTHSSession

    cfg = _config(case_dict(case, mass_scale=case.run_mass_scale, adaptive=adaptive))
    session = RTHSSession(cfg, compensator=compensator)
    hyd = session.backend.rig.hyd
    nominal = hyd.copy()
    sched = session.setup.schedule(cfg.run.model_copy(update={"duration_s": duration_s}))

    def drift(stage: str, done: int, total: int) -> None:  # between blocks: the table changes
        frac = min(max((done - sched.n_up) / (sched.n_end - sched.n_up), 0.0), 1.0)
        hyd[:, 4] = nominal[:, 4] * (1.0 + frac * (case.valve_bw_end - 1.0))
        hyd[:, 11] = nominal[:, 11] * (1.0 + frac * (case.bulk_end - 1.0))

    from rths.errors import RthsError

    t0 = time.perf_counter()
    try:
        result = session.run(record, duration_s=duration_s, overwrite=True, progress=drift)
    except RthsError as exc:  # the gate refuses the loop: nothing moved
        return {"aborted": True, "abort_reason": f"gate: {exc.one_line()}", "wall_s": 0.0}
    wall = time.perf_counter() - t0
    hyd[:] = nominal
    out: dict = {"aborted": result.outcome.aborted, "abort_reason": result.outcome.abort_reason,
                 "wall_s": wall}  # fmt: skip
    if result.outcome.aborted:
        return out
    out |= compared(session, result)
    if adaptive:
        from rths.report.run_report import adaptive_summary

        adapt = adaptive_summary(read_run(record), session.setup)
        out["coefficients"] = adapt["coefficients"]
        out["events"] = adapt["events"]
    return out


#: the resonance keys a row keeps of :func:`rths.report.run_report.compare_run`: the judged
#: frequency reading (fit or line, with σ) and the peak line's beside it
RES_KEYS = ("shape", "f_ref_hz", "f_rths_hz", "f_err_pct", "f_err_std_pct", "f_reading",
            "f_reading_why", "f_ref_line_hz", "f_err_line_pct", "err_db")  # fmt: skip
PRED_KEYS = {"pred_err_db": "pred_with_measured_ahat_err_db",
             "pred_f_err_pct": "f_err_pred_with_measured_ahat_pct",
             "pred_f_err_std_pct": "f_err_pred_with_measured_ahat_std_pct",
             "pred_f_reading": "f_pred_with_measured_ahat_reading",
             "pred_f_err_line_pct": "f_err_pred_with_measured_ahat_line_pct"}  # fmt: skip


def compared(session, result) -> dict:
    """A finished run compared with its own full-system reference: the row's
    ``resonances`` and ``rms_err_db``."""
    from rths.report.run_report import compare_run

    cmp = compare_run(session, result)
    res = [{k: r.get(k) for k in RES_KEYS} | {k: r.get(v) for k, v in PRED_KEYS.items()}
           for r in cmp.resonances]  # fmt: skip
    return {"resonances": res, "rms_err_db": cmp.rms_err_db}


def reread_run(case: Case, record: Path, *, adaptive: bool, aborted: str | None) -> dict:
    """A recorded run of ``case`` compared again (no loop run): the session of its config,
    the schedule from the record's length (a finished run records ``n_end + n_down + 1``
    samples, :func:`rths.rtloop.kernel.run_schedule`); ``aborted``: the reason, when the row
    that made the record says it aborted (nothing is compared then)."""
    from types import SimpleNamespace

    from rths.io.records import read_run
    from rths.rtloop.session import RTHSSession

    if aborted is not None:
        return {"aborted": True, "abort_reason": aborted}
    cfg = _config(case_dict(case, mass_scale=case.run_mass_scale, adaptive=adaptive))
    session = RTHSSession(cfg)
    n = read_run(record).n_samples
    fs = session.setup.fs
    n_up = max(1, round(cfg.run.ramp_up_s * fs))
    n_end = n - 1 - max(1, round(cfg.run.ramp_down_s * fs))
    result = SimpleNamespace(outcome=SimpleNamespace(aborted=False, abort_reason=None),
                             record=record, n_up=n_up, n_end=n_end)  # fmt: skip
    return {"aborted": False, "abort_reason": None, **compared(session, result)}


def reread_case(name: str, folders: list[Path], cases: dict[str, Case] | None = None) -> dict:
    """The row of ``name`` (a case of ``cases``, default the table) from its records
    ``NAME-fixed.h5`` / ``NAME-adaptive.h5``, each looked for in ``folders`` in turn; a run
    the folder's ``rows.json`` marks aborted stays aborted, and a band its row records is
    the case's."""
    case = (CASES if cases is None else cases)[name]
    row: dict = {"case": name}
    for mode in ("fixed", "adaptive"):
        path = next((d / f"{name}-{mode}.h5" for d in folders
                     if (d / f"{name}-{mode}.h5").exists()), None)  # fmt: skip
        if path is None:
            row[mode] = {"aborted": True, "abort_reason": "no record"}
            continue
        rows = path.parent / "rows.json"
        old = next((r for r in json.loads(rows.read_text()) if r["case"] == name), {}) \
            if rows.exists() else {}  # fmt: skip
        reason = old.get(mode, {}).get("abort_reason") if old.get(mode, {}).get("aborted") \
            else None  # fmt: skip
        if "system" in old:
            case = replace(case, band_hz=tuple(old["system"]["band_hz"]))
        row[mode] = reread_run(case, path, adaptive=mode == "adaptive", aborted=reason)
    return _judged(row)


def _judged(row: dict) -> dict:
    """``row`` with its worst errors and the acceptance's verdict on the adaptive run."""
    a_db, a_pct = worst(row["adaptive"])
    f_db, f_pct = worst(row["fixed"])
    row["worst"] = {"fixed_db": f_db, "fixed_pct": f_pct, "adaptive_db": a_db,
                    "adaptive_pct": a_pct}  # fmt: skip
    row["adaptive_meets"] = a_db <= 1.0 and a_pct <= 0.5
    return row


def worst(res: dict) -> tuple[float, float]:
    """Largest |resonance error| (dB) and |frequency error| (%) of a run (inf if aborted)."""
    if res.get("aborted") or "resonances" not in res:
        return float("inf"), float("inf")
    db = max(abs(r["err_db"]) for r in res["resonances"])
    pct = max(abs(r["f_err_pct"]) for r in res["resonances"])
    return db, pct


def compare_case(case: Case, *, duration_s: float, comp_duration_s: float, iterations: int,
                 folder: Path, compensators: Path | None = None,
                 previous: dict | None = None, widen_band: bool = False) -> dict:  # fmt: skip
    """Compensate, run fixed and adaptive, compare: the case's row. ``compensators``: a
    folder of designed compensators (``CASE.json``) reused when there and saved when not;
    ``previous``: an earlier row of the same case whose fixed run is kept (only the adaptive
    one is run again); ``widen_band``: where the design refuses the band because the test's
    own motion goes on above it (its hint: "widen the band"), raise the band top 1 Hz at a
    time, up to :data:`BAND_TOP_MAX_HZ`, and run at the first one it accepts (the held-out
    cases; the band is kept beside the design, ``CASE.band.json``)."""
    from rths.errors import RthsError
    from rths.transfer.compensation import Compensator

    t0 = time.perf_counter()
    cached = None if compensators is None else compensators / f"{case.name}.json"
    band_file = None if cached is None else cached.with_suffix(".band.json")
    refused = []
    try:
        if cached is not None and cached.exists():
            comp = Compensator.load(cached)
            if band_file.exists():
                case = replace(case, band_hz=tuple(json.loads(band_file.read_text())))
        else:
            while True:
                try:
                    comp = compensate(case, comp_duration_s, iterations)
                    break
                except RthsError as exc:
                    top = case.band_hz[1] + 1.0
                    if not (widen_band and "widen the band" in (exc.hint or "")
                            and top <= BAND_TOP_MAX_HZ):  # fmt: skip
                        raise
                    refused.append(case.band_hz[1])
                    print(f"{case.name:>16}: the design refuses the band to "
                          f"{case.band_hz[1]:g} Hz ({exc.one_line()}); trying {top:g} Hz",
                          flush=True)  # fmt: skip
                    case = replace(case, band_hz=(case.band_hz[0], top))
            if cached is not None:
                comp.save(cached)
                band_file.write_text(json.dumps(list(case.band_hz)))
    except RthsError as exc:  # no design for this system: nothing to compare
        return {"case": case.name, "compensation_error": exc.one_line(), "adaptive_meets": False,
                "worst": {k: float("inf") for k in ("fixed_db", "fixed_pct", "adaptive_db",
                                                    "adaptive_pct")}}  # fmt: skip
    t_comp = time.perf_counter() - t0
    row: dict = {"case": case.name, "compensation_s": t_comp, "system": asdict(case),
                 "band_refused_hz": refused}  # fmt: skip
    for mode in ("fixed", "adaptive"):
        if mode == "fixed" and previous is not None and "fixed" in previous:
            row[mode] = previous["fixed"]
            continue
        row[mode] = run_case(case, comp, adaptive=mode == "adaptive", duration_s=duration_s,
                             record=folder / f"{case.name}-{mode}.h5")  # fmt: skip
    return _judged(row)


def _cell(r: dict | None) -> str:
    """``err (pred) dB  err ± σ (pred) % reading [line %]`` of one resonance of one run:
    the frequency as judged (``f`` fit, ``l`` peak line; σ of the fit), the in-run
    prediction's judged the same way, and the peak line's reading of the run; or blanks."""
    if r is None:
        return f"{'—':>45}"
    p_db, p_pct = r.get("pred_err_db"), r.get("pred_f_err_pct")
    p_db = "  —  " if p_db is None else f"{p_db:+.2f}"
    p_pct = "  —  " if p_pct is None else f"{p_pct:+.2f}"
    std = r.get("f_err_std_pct")
    sig = f"±{std:.2f}" if std is not None else "     "
    how = {"fit": "f", "line": "l"}.get(r.get("f_reading"), "?")
    line = r.get("f_err_line_pct")
    line = f"[{line:+.2f}]" if line is not None else "[  —  ]"
    return f"{r['err_db']:+.2f} ({p_db}) {r['f_err_pct']:+.2f}{sig} {how} ({p_pct}) {line}"


def _aborted(reason: str | None) -> str:
    return f" (aborted: {reason})" if reason else ""


def print_row(row: dict) -> None:
    """The case's verdict and its error budget: per resonance and run, the run's error
    against its own full-system reference and, in brackets, the in-run prediction of it from
    the tracking the table had (dB, then frequency %); where the two agree the error is the
    tracking's."""
    if "compensation_error" in row:
        print(f"{row['case']:>16}: no compensator: {row['compensation_error']}", flush=True)
        return
    w = row["worst"]
    why = {m: row[m].get("abort_reason") for m in ("fixed", "adaptive")}
    print(f"{row['case']:>16}: fixed ≤ {w['fixed_db']:.2f} dB / {w['fixed_pct']:.2f} %"
          f"{_aborted(why['fixed'])}, "
          f"adaptive ≤ {w['adaptive_db']:.2f} dB / {w['adaptive_pct']:.2f} %"
          f"{_aborted(why['adaptive'])} "
          f"({'meets' if row['adaptive_meets'] else 'DOES NOT meet'} 1 dB / 0.5 %)",
          flush=True)  # fmt: skip
    fx, ad = row["fixed"].get("resonances", []), row["adaptive"].get("resonances", [])
    if not (fx or ad):
        return
    print(f"{'':>18}{'resonance':<22} {'f ref':>7}   "
          f"{'fixed: dB (pred)  % ±σ reading (pred) [line %]':<47}"
          f"{'adaptive: dB (pred)  % ±σ reading (pred) [line %]'}", flush=True)  # fmt: skip
    for i in range(max(len(fx), len(ad))):
        rf = fx[i] if i < len(fx) else None
        ra = ad[i] if i < len(ad) else None
        r = rf or ra
        print(f"{'':>18}{r['shape']:<22} {r['f_ref_hz']:5.2f} Hz  {_cell(rf)}  {_cell(ra)}",
              flush=True)  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="all")
    ap.add_argument("--duration", type=float, default=200.0)
    ap.add_argument("--comp-duration", type=float, default=48.0)
    ap.add_argument("--iterations", type=int, default=4)
    ap.add_argument("--folder", type=Path, default=Path("bench_adaptive_out"))
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument(
        "--compensators",
        type=Path,
        default=None,
        help="folder of designed compensators, reused when there (CASE.json)",
    )
    ap.add_argument(
        "--fixed-from",
        type=Path,
        default=None,
        help="a previous --json whose fixed runs are kept (only adaptive runs)",
    )
    ap.add_argument(
        "--reread",
        type=Path,
        nargs="+",
        default=None,
        metavar="FOLDER",
        help="compare the records NAME-fixed.h5 / NAME-adaptive.h5 found in these "
        "folders again (no loop is run; a folder's rows.json says which "
        "aborted)",
    )
    ap.add_argument(
        "--held-out",
        type=int,
        default=None,
        metavar="N",
        help="run N systems drawn within the issue's ranges instead of the case table "
        "(--cases then picks among them)",
    )
    ap.add_argument("--held-out-seed", type=int, default=2026, metavar="S")
    a = ap.parse_args()
    cases = CASES
    if a.held_out is not None:
        if a.held_out < 1:
            ap.error(f"--held-out: {a.held_out} cases; at least 1")
        drawn = draw_held_out(a.held_out, a.held_out_seed)
        print(f"held out: {a.held_out} systems from numpy default_rng({a.held_out_seed}): mass "
              f"{HELD_OUT_MASS_KG[0]:g}-{HELD_OUT_MASS_KG[1]:g} kg, isolator scale "
              f"{HELD_OUT_ISO_SCALE[0]:g}-{HELD_OUT_ISO_SCALE[1]:g} per direction, CG "
              f"{HELD_OUT_CG_IN[0]:g}-{HELD_OUT_CG_IN[1]:g} in (uniform), plates per level one "
              f"of {', '.join(f'{p}-{q}' for p, q in HELD_OUT_PLATES)}", flush=True)  # fmt: skip
        cases = {c.name: c for c in drawn}
        for c in drawn:
            print(f"  drawn {describe(c, drive=False)}", flush=True)
    all_names = list(cases) if a.held_out is not None else list(CASES)
    names = {"all": all_names, "generated": [c.name for c in GENERATED],
             "drift": [c.name for c in DRIFT]}.get(a.cases, a.cases.split(","))  # fmt: skip
    unknown = [n for n in names if n not in cases]
    if unknown:
        ap.error(f"--cases: no case {', '.join(unknown)} (of {', '.join(cases)})")
    if a.held_out is not None:
        for name in names:  # the drive rule, computed for each case to run
            cases[name], largest = drive_by_rule(cases[name])
            print(f"  to run {describe(cases[name])} (the rule: largest {largest:.4f} in)",
                  flush=True)  # fmt: skip
    a.folder.mkdir(parents=True, exist_ok=True)
    if a.compensators is not None:
        a.compensators.mkdir(parents=True, exist_ok=True)
    before = {} if a.fixed_from is None else {r["case"]: r for r in
                                              json.loads(a.fixed_from.read_text())}  # fmt: skip
    rows = []
    for name in names:
        if a.reread is not None:
            row = reread_case(name, a.reread, cases)
            print_row(row)
            rows.append(row)
            if a.json:
                a.json.write_text(json.dumps(rows, indent=1, default=float))
            continue
        row = compare_case(cases[name], duration_s=a.duration, comp_duration_s=a.comp_duration,
                           iterations=a.iterations, folder=a.folder,
                           compensators=a.compensators, previous=before.get(name),
                           widen_band=a.held_out is not None)  # fmt: skip
        print_row(row)
        rows.append(row)
        if a.json:
            a.json.write_text(json.dumps(rows, indent=1, default=float))
    print(verdict_lines(rows))
    print(budget_line(rows))


def _meets(res: dict, key: str = "f_err_pct") -> bool:
    """A finished run within 1 dB and 0.5 % at every resonance, the frequency by ``key``."""
    if res.get("aborted") or "resonances" not in res:
        return False
    return all(abs(r["err_db"]) <= 1.0 and abs(r[key]) <= 0.5 for r in res["resonances"])


def verdict_lines(rows: list[dict]) -> str:
    """How many cases meet 1 dB / 0.5 %, fixed beside adaptive, by the judged frequency
    reading and by the peak line; then per case that fails, adaptive, which resonance and by
    how much (± σ of the fit, the reading)."""
    n = len(rows)
    count = {(m, k): sum(_meets(r.get(m, {}), k) for r in rows)
             for m in ("fixed", "adaptive") for k in ("f_err_pct", "f_err_line_pct")}  # fmt: skip
    out = [
        f"meets 1 dB / 0.5 % by the judged reading (fit where the reference has a half-power "
        f"band, else line): adaptive {count['adaptive', 'f_err_pct']} of {n}, fixed "
        f"{count['fixed', 'f_err_pct']} of {n}; by the peak line: adaptive "
        f"{count['adaptive', 'f_err_line_pct']}, fixed {count['fixed', 'f_err_line_pct']}"
    ]
    for row in rows:
        res = row.get("adaptive", {})
        if _meets(res):
            continue
        if res.get("aborted") or "resonances" not in res:
            out.append(f"  {row['case']}: adaptive run aborted ({res.get('abort_reason')})")
            continue
        bad = []
        for r in res["resonances"]:
            if abs(r["err_db"]) > 1.0:
                bad.append(f"{r['shape']} {r['err_db']:+.2f} dB")
            if abs(r["f_err_pct"]) > 0.5:
                std = r.get("f_err_std_pct")
                sig = f" ± {std:.2f}" if std is not None else ""
                bad.append(f"{r['shape']} {r['f_err_pct']:+.2f}{sig} % ({r.get('f_reading')}; "
                           f"line {r['f_err_line_pct']:+.2f} %)")  # fmt: skip
        out.append(f"  {row['case']}: " + "; ".join(bad))
    return "\n".join(out)


def budget_line(rows: list[dict]) -> str:
    """How much of the finished runs' resonance errors the in-run prediction from their
    own tracking explains: the largest and the median ``|err − pred|`` (dB, %)."""
    d_db, d_pct = [], []
    for row in rows:
        for mode in ("fixed", "adaptive"):
            for r in row.get(mode, {}).get("resonances", []):
                if r.get("pred_err_db") is not None:
                    d_db.append(abs(r["err_db"] - r["pred_err_db"]))
                    d_pct.append(abs(r["f_err_pct"] - r["pred_f_err_pct"]))
    if not d_db:
        return "no finished run to budget"
    return (f"error budget: over {len(d_db)} resonances of finished runs the in-run "
            f"prediction from the run's own tracking is within {max(d_db):.2f} dB (median "
            f"{np.median(d_db):.2f}) and {max(d_pct):.2f} % (median {np.median(d_pct):.2f}) of "
            "the run's error: what tracking does not explain")  # fmt: skip


if __name__ == "__main__":
    main()
