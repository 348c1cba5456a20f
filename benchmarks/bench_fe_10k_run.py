"""Issue 16, last acceptance item: an RTHS run of the notional equipment on a 10 000-state
FE support (:mod:`fe_10k_files`: 5 000 modes of a 5 625-DOF plate), offline, compared with
its full-system reference (the equipment on the unreduced plate): resonances within 1 dB.

A benchmark, not a CI test: about 9 minutes of CPU, which alone took half of CI's 20-minute
budget. It prints the CPU time of each step, the sparse loop radius and the resonance
table, and exits 1 when a resonance is outside 1 dB / 1 % or the run aborts. The FE path at
CI size runs in ``tests/cli/test_fe_demo.py`` and ``tests/test_fe_reference.py``; the
10 000-state modal step's cost and build time in ``benchmarks/bench_loop.py``.

Run: ``python benchmarks/bench_fe_10k_run.py [--keep FOLDER]``.

What runs at scale: the reduction (Sturm count, then the dense symmetric solution, which is
faster than slicing for 5 000 of 5 625 modes — ``benchmarks/bench_fe_scale.py``), the
pre-run gate on the sparse loop matrix (:func:`rths.analysis.sparse_loop.sparse_loop_radius`;
the session's dense gate would build an 800 MB loop matrix and the matrix exponential of its
10 000 × 10 000 substructure, so the session is given the sparse verdict), the loop's
modal step over 10 000 states, the record, and the comparison with the reference. The
support is reduced once (the test hands the session the system it built). The compensator
is designed on the coarse plate of :mod:`fe_files` (the same table, equipment and band: the
compensator is the transfer system's, the support only weights its fit).

Measured (2-core machine shared with other jobs, CPU seconds): reduction 155 s (the dense
symmetric eigensolution of the 5 625-DOF plate and the coupled-mode check of the reduced
assembly), compensation on the coarse plate 25 s, sparse gate 37 s (ρ = 1.000136, a growth
of 0.14/s within the gate's limit, as on the coarse plate), the loop 20 s for 40 s of RTHS
at 10 000 states, the full-system reference and the comparison 280 s (most of it the dense
coupled modes of the 5 006-DOF reduced assembly that name the resonances, and the support
FRFs at the Welch lines): about 8.6 min CPU, 9.8 min wall. Resonance errors: +0.10,
+0.05, −0.66, −0.29 dB (in-phase/out-of-phase lateral, in-phase/out-of-phase rocking).
The run is 40 s of RTHS instead of the example's 300 s, as in ``tests/cli/test_fe_demo.py``:
the run itself is a small part of the time, and the rocking mode (−0.66 dB) is the one
closest to 1 dB.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import rths.models.notional as notional
from rths.analysis.sparse_loop import sparse_loop_radius
from rths.io.config import load_config
from rths.lab import compensation_run
from rths.lab.configured import lab_for_test
from rths.lab.virtual import virtual_lab_from_config
from rths.report.run_report import compare_run
from rths.rtloop.session import RTHSSession

# the coarse plate the compensator is designed on is the tests' (tests/fe_files.py)
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from fe_10k_files import N_MODES, fine_config
from fe_files import small_config

RUN_S = 40.0


def _compensator(tmp_path):
    cfg = load_config(small_config(tmp_path / "coarse", uniaxial=False))
    lab_cfg, system = lab_for_test(cfg, "coarse plate: lab")
    backend = virtual_lab_from_config(lab_cfg, system, payload=True)
    with backend:
        run = compensation_run.run_compensation(
            backend,
            context=compensation_run.TestContext(
                system, backend.geometry, lab_cfg.fixture.interface_height
            ),
            settings=cfg.compensation,
            rng=np.random.default_rng(lab_cfg.seed),
        )
    return run.compensator


def _sparse_radius(session: RTHSSession):
    """The sampled loop's spectral radius from the sparse modal assembly."""
    setup = session.setup
    return sparse_loop_radius(
        session.plant_model(), setup.numerical, setup.fs, n_pose=setup.r,
        kinematics=setup.J @ setup.Gq, feedforward=setup.compensator_ss,
        feedback_gain=np.diag(setup.feedback_gain), io_delay_samples=session.backend.io_delay,
    )  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keep", type=Path, help="Folder for the files and the record (kept).")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as td:
        return _bench(a.keep if a.keep is not None else Path(td))


def _bench(tmp_path: Path) -> int:
    clock = {}
    t = time.process_time()
    cfg = load_config(fine_config(tmp_path / "fine"))
    system = notional.notional_from_config(cfg)
    clock["reduction"] = time.process_time() - t
    red = system.support.reduced
    assert red.n_modes == N_MODES and red.n_dof == 5625
    build = notional.notional_from_config  # reduce the fine support once, not per step
    notional.notional_from_config = lambda c: system if c is cfg else build(c)

    t = time.process_time()
    comp = _compensator(tmp_path)
    clock["compensation (coarse plate)"] = time.process_time() - t

    session = RTHSSession(cfg, compensator=comp)
    assert session.setup.numerical.n_states == 2 * N_MODES == 10_000
    # the verdict's dense loop model stops at DENSE_GATE_MAX_STATES: the gate says it cannot
    # judge (the run needs --force); the sparse assembly judges the loop instead
    dense = session.gate()
    print(f"dense gate: {dense.cannot_judge}")
    t = time.process_time()
    sparse = _sparse_radius(session)
    clock["gate (sparse)"] = time.process_time() - t
    growth = float(np.log(sparse.spectral_radius) * session.setup.fs)

    t = time.process_time()
    result = session.run(
        tmp_path / "run.h5", duration_s=RUN_S, overwrite=True, signals=False, force=True
    )
    clock[f"run ({RUN_S:g} s)"] = time.process_time() - t
    if result.outcome.aborted:
        print(f"FAIL: the run aborted: {result.outcome.abort_reason}")
        return 1

    t = time.process_time()
    c = compare_run(session, result)
    clock["reference and comparison"] = time.process_time() - t
    print(f"10 000-state FE support: {red.n_modes} modes of {red.n_dof} DOFs; sparse loop ρ = "
          f"{sparse.spectral_radius:.6f} ({growth:+.3f}/s, {sparse.method}); CPU " + ", ".join(
              f"{k} {v:.1f} s" for k, v in clock.items()))  # fmt: skip
    ok = growth < 1.0
    for r in c.resonances:
        inside = abs(r["err_db"]) < 1.0 and abs(r["f_err_pct"]) < 1.0
        ok &= inside
        print(f"  {r['shape']:<22} {r['f_ref_hz']:6.2f} Hz  {r['err_db']:+.2f} dB "
              f"({r['f_err_pct']:+.2f} %){'' if inside else '  OUTSIDE 1 dB / 1 %'}")  # fmt: skip
    ok &= len(c.resonances) == 4
    print("resonances within 1 dB / 1 %" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
