"""Benchmark: CSD matrix of 24 channels × 600 s at 1024 Hz, ours vs scipy.signal.csd per pair.

Run: ``python benchmarks/bench_spectral.py [--channels 24 --seconds 600 --fs 1024
--nperseg 1024]``. In the same run it times

(a) :func:`rths.signals.spectral.csd_matrix` (each segment FFT'd once, pair products
    accumulated in chunks with batched matrix products);
(b) the straightforward alternative, ``scipy.signal.csd(x[:, i], x[:, j])`` for every
    ordered pair (i, j), and the same loop over the upper triangle only (i ≤ j, the rest by
    Hermitian symmetry) for a fairer comparison;

checks that both give the same matrix, and prints both times, the ratios (target ≥ 10×)
and the peak memory of (a) above the input record (tracemalloc, in a separate untimed
run) and the process's peak resident set size.
"""

from __future__ import annotations

import argparse
import resource
import time
import tracemalloc

import numpy as np
import scipy.signal

from rths.signals.spectral import csd_matrix


def pair_loop(x, fs, nperseg, upper_only):
    n = x.shape[1]
    G = None
    for i in range(n):
        for j in range(i if upper_only else 0, n):
            f, p = scipy.signal.csd(x[:, i], x[:, j], fs=fs, nperseg=nperseg)
            if G is None:
                G = np.zeros((f.size, n, n), complex)
            G[:, i, j] = p
            if upper_only and i != j:
                G[:, j, i] = np.conj(p)
    return G


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--channels", type=int, default=24)
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--fs", type=float, default=1024.0)
    ap.add_argument("--nperseg", type=int, default=1024)
    args = ap.parse_args()

    rng = np.random.default_rng(0)
    n = int(args.seconds * args.fs)
    x = rng.standard_normal((n, args.channels))
    x[:, 1:] += 0.3 * x[:, :1]  # some correlation, so cross terms are not noise only
    print(
        f"record: {args.channels} channels × {args.seconds:g} s at {args.fs:g} Hz "
        f"({n} samples, {x.nbytes / 2**20:.0f} MiB), nperseg={args.nperseg}"
    )

    t0 = time.perf_counter()
    S = csd_matrix(x, args.fs, nperseg=args.nperseg)
    t_ours = time.perf_counter() - t0
    print(f"rths csd_matrix:                  {t_ours:8.2f} s  ({S.n_averages} averages)")

    t0 = time.perf_counter()
    G_upper = pair_loop(x, args.fs, args.nperseg, upper_only=True)
    t_upper = time.perf_counter() - t0
    n_up = args.channels * (args.channels + 1) // 2
    print(f"scipy.signal.csd, {n_up:4d} pairs i<=j: {t_upper:8.2f} s")

    t0 = time.perf_counter()
    G_all = pair_loop(x, args.fs, args.nperseg, upper_only=False)
    t_all = time.perf_counter() - t0
    print(f"scipy.signal.csd, {args.channels**2:4d} pairs all:  {t_all:8.2f} s")

    err = np.max(np.abs(S.G - G_all)) / np.max(np.abs(G_all))
    err_up = np.max(np.abs(S.G - G_upper)) / np.max(np.abs(G_upper))
    print(f"max |difference| / max |G|: {err:.2e} (all pairs), {err_up:.2e} (upper)")
    print(f"speed-up: {t_all / t_ours:6.1f}× vs all pairs, {t_upper / t_ours:6.1f}× vs upper")
    del G_all, G_upper

    tracemalloc.start()
    csd_matrix(x, args.fs, nperseg=args.nperseg)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    print(
        f"peak memory of csd_matrix above the input: {peak / 2**20:.0f} MiB "
        f"(result {S.G.nbytes / 2**20:.1f} MiB); process peak RSS {rss:.0f} MiB"
    )
    target = 10.0
    verdict = "meets" if t_all / t_ours >= target else "MISSES"
    print(f"{verdict} the ≥ {target:g}× target")


if __name__ == "__main__":
    main()
