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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subset", action="store_true", help="only the CI subset (8 variants)")
    ap.add_argument("--only", default=None, help="only variants whose name contains this")
    ap.add_argument("--skip", default=None, help="leave out variants whose name contains this")
    ap.add_argument("--work", type=Path, default=None, help="folder for the run records")
    ap.add_argument("--json", type=Path, default=None, help="write the results here")
    ap.add_argument("--make-compensators", action="store_true")
    args = ap.parse_args(argv)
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
