"""Benchmark: the stability verdict against runs on the virtual lab (issue 13 item 3).

Run: ``python benchmarks/bench_stability_validation.py [--subset] [--only TEXT] [--work DIR]``.
For every loop variant of :data:`stability_validation.VARIANTS` (6-DOF and uniaxial table,
uncompensated and compensated with the payload aboard or on the bare table, feedback gain
0 / 0.3 / 1, added pure delay 0–8 ms) it prints the gate's predicted verdict and growth rate
(at the test amplitude, deciding, and at rest), the 60 s forced run, the free response
(quiet start or ring-down) and its measured growth rate, then the confusion matrix
(predicted verdict × observed outcome) and how many variants meet the target; the method is
in ``benchmarks/stability_validation.py``. Results are also written as JSON
(``--json FILE``).

``--eig-threads`` instead measures, in one process, the gate's eigenvalue solves and a
whole gate call with OpenBLAS limited to one thread around them (as the product does) against
its default thread count, and prints the ratios.

``--along-amplitude`` instead prints, for the loops whose growth depends on their amplitude
(:data:`stability_validation.AMPLITUDE_DEPENDENT`), the measured and predicted growth in
consecutive windows of a quiet start as it grows from rest to the valve's flow limit.

``--make-compensators`` first identifies the compensators the variants use (``rths
compensate`` with each example's ``[compensation]`` settings, payload on and off) and
stores them in ``tests/rtloop/data`` (about a minute each).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import stability_validation as sv


def make_compensators() -> None:
    """Identify the four compensators (example × payload) with ``rths compensate``."""
    import shutil
    import subprocess

    for case in ("6dof", "uniaxial"):
        for payload in (True, False):
            path = sv.compensator_path(case, payload)
            if path.exists():
                print(f"{path.name}: exists")
                continue
            text = (sv.EXAMPLES / f"notional_{case}.toml").read_text(encoding="utf-8")
            text = text.replace("payload = true", f"payload = {str(payload).lower()}")
            with tempfile.TemporaryDirectory() as tmp:
                cfg = Path(tmp) / f"notional_{case}.toml"
                cfg.write_text(text, encoding="utf-8")
                t0 = time.perf_counter()
                cmd = [sys.executable, "-m", "rths.cli.main", "compensate", str(cfg),
                       "--out", str(Path(tmp) / "out")]  # fmt: skip
                subprocess.run(cmd, check=True, capture_output=True)
                shutil.copy(Path(tmp) / "out" / "compensator.json", path)
            print(f"{path.name}: {time.perf_counter() - t0:.0f} s")


def eig_threads(repeats: int = 5) -> None:
    """Time the gate's eigenvalue solves and a whole gate call on the 6-DOF loop with 8 ms
    added delay: OpenBLAS limited to one thread around the solves (the product) against the
    process's default thread count (the baseline), alternating, in this one process."""
    import contextlib
    import statistics

    import numpy as np

    import rths.analysis.stability as stab
    from rths.rtloop.gate import loop_model, loop_plant

    v = sv.Variant("6dof", "payload on", 0.3, 8.0)
    cfg = sv.variant_config(v)
    probe = sv.RTHSSession(cfg)
    session = sv.RTHSSession(cfg, compensator=sv.variant_compensator(v, probe.setup.actuators,
                                                                     probe.setup.fs))  # fmt: skip
    model = loop_model(session.setup, loop_plant(session.setup, session.backend.linear_model(
        forces=True)))  # fmt: skip
    d = session.backend.io_delay
    mats = [model.matrix(D, g) for D, g in stab.ModelUncertainty().grid(d)]
    controls = stab._openblas_thread_controls()
    threads = [get() for get, _ in controls]
    print(f"{len(mats)} loop matrices of {mats[0].shape[0]} states; OpenBLAS threads {threads}")
    with stab._one_blas_thread():
        p1 = np.sort_complex(np.linalg.eigvals(mats[0]))
    p0 = np.sort_complex(np.linalg.eigvals(mats[0]))
    print(f"nominal loop's poles, one thread vs default: max |Δ| = {np.max(np.abs(p1 - p0)):.1e}")

    def solves(limit: bool) -> float:
        ctx = stab._one_blas_thread if limit else contextlib.nullcontext
        t0 = time.perf_counter()
        for Z in mats:
            with ctx():
                np.linalg.eigvals(Z)
        return time.perf_counter() - t0

    def gate(limit: bool) -> float:
        saved = stab._one_blas_thread
        if not limit:
            stab._one_blas_thread = contextlib.nullcontext  # the baseline: default threads
        try:
            t0 = time.perf_counter()
            session.gate()
            return time.perf_counter() - t0
        finally:
            stab._one_blas_thread = saved

    cases = (("eig solves", solves, repeats), ("whole gate", gate, max(2, repeats // 2)))
    for name, fun, n in cases:
        times = {True: [], False: []}
        for _ in range(n):
            for limit in (False, True):
                times[limit].append(fun(limit))
        base, one = statistics.median(times[False]), statistics.median(times[True])
        print(f"{name}: default threads {base:.3f} s, one thread {one:.3f} s (medians of {n}); "
              f"ratio default / one thread = {base / one:.1f}")  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subset", action="store_true", help="only the CI subset (8 variants)")
    ap.add_argument("--only", default=None, help="only variants whose name contains this")
    ap.add_argument("--skip", default=None, help="leave out variants whose name contains this")
    ap.add_argument("--work", type=Path, default=None, help="folder for the run records")
    ap.add_argument("--json", type=Path, default=None, help="write the results here")
    ap.add_argument("--make-compensators", action="store_true")
    ap.add_argument(
        "--eig-threads",
        action="store_true",
        help="only time the gate's eigenvalue solves on one BLAS thread vs default",
    )
    ap.add_argument(
        "--along-amplitude",
        action="store_true",
        help="only the amplitude-dependent loops' growth along their quiet start's amplitude",
    )
    args = ap.parse_args(argv)
    if args.eig_threads:
        eig_threads()
        return 0
    if args.along_amplitude:
        work = args.work or Path(tempfile.mkdtemp(prefix="stability_validation_"))
        chosen = [v for v in sv.AMPLITUDE_DEPENDENT if not args.only or args.only in v.name]
        for v in chosen:
            print("\n".join(sv.growth_along_amplitude(v, work)), end="\n\n", flush=True)
        return 0
    if args.make_compensators:
        make_compensators()
    variants = sv.SUBSET if args.subset else sv.VARIANTS
    if args.only:
        variants = [v for v in variants if args.only in v.name]
    if args.skip:
        variants = [v for v in variants if args.skip not in v.name]
    work = args.work or Path(tempfile.mkdtemp(prefix="stability_validation_"))
    results = []
    t_all = time.perf_counter()
    for i, v in enumerate(variants, 1):
        t0 = time.perf_counter()
        r = sv.run_variant(v, work)
        results.append(r)
        print(
            f"[{i}/{len(variants)}] {v.name}: {r.verdict}, observed {r.observed} "
            f"({time.perf_counter() - t0:.0f} s)",
            flush=True,
        )
    print()
    print("\n".join(sv.table_lines(results)))
    print("\n".join(sv.LEGEND))
    print()
    print("\n".join(sv.confusion_lines(results)))
    met = sum(r.meets_target() for r in results)
    print(f"\n{met}/{len(results)} variants meet the target "
          f"({time.perf_counter() - t_all:.0f} s; records in {work})")  # fmt: skip
    if args.json:
        args.json.write_text(
            json.dumps([dataclasses.asdict(r) for r in results], indent=1, default=str),
            encoding="utf-8",
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
