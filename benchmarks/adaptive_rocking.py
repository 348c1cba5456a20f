"""Which actuator, and which frequencies, carry a run's predicted resonance error.

From a finished run of ``benchmarks/bench_adaptive.py`` and the in-run prediction
(:func:`rths.report.run_report.tracking_prediction`, diagonal per-actuator tracking ``Â_i``
with the stage drive as instrument), per resonance the error (dB and frequency % against
the full-system reference, read with the run's estimator) with the run's tracking made
ideal (``c_i = 1/Â_i``, so ``Â_i c_i = 1``) for one actuator at a time, everywhere, only
within ``±WIDTH`` of the resonance, and only outside it. Then each actuator's ``Â`` at the
reference's resonance and at the centre of the mode band the law used, and the adaptive
run's final band coefficients against their trust bounds. ``--readings`` instead prints how
well the comparison's reading defines each resonance's frequency on the run's and the
reference's transmissibility: the width of the reference's top within 0.25 dB and its
half-power width (% of the frequency), how far the run's highest line stands above its
value at the reference's peak line (dB), and the frequency error as read by the highest
line (:func:`rths.report.run_report.peak_near`) and by a parabola in dB fitted over the
top (the lines within 1 or 2 dB of the highest, least squares, unweighted or weighted by
the height above that threshold), and the reference's own highest-line frequency read on
the window's first half against its second (same segment length): the same linear filter of
the same drive, so what it differs by is the reading's scatter alone.

``--fit`` prints per resonance the run's error against the reference read by the peak line
(dB and %, the comparison's reading) and by the single-mode fit of the complex FRF
(:func:`rths.analysis.resonance_fit.fit_resonance`, ground force per stage drive): the
frequency error, its uncertainty (the run's and the reference's fit uncertainties combined),
the difference of the two readings in those uncertainties (Δ/σ), the reference's fitted ζ and
lines, the peak ratio by the fit (dB), and the reference's two-halves spread by each reading
(the reference's fit, and its halves', sought around the reference's peak-line frequency, the
run's around the reference's fitted one, as the comparison reads the run at the reference's)
(with the fit's uncertainty of that difference); then per case the worst dB (peak line) and
the worst % by each reading, and whether it meets 1 dB / 0.5 % by each.

Run: ``python benchmarks/adaptive_rocking.py CASE [CASE …] --records DIR [DIR …] [--mode
adaptive] [--mode-index K] [--readings | --fit]`` (K: which resonance, 0-based in frequency
order; default each).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from adaptive_whatif import load_case

#: half width (fraction of the resonance frequency) of "inside the mode"
WIDTH = 0.08


def fitted_peak(freq, psd, f0, drop: float, weighted: bool, rel: float = 0.05) -> float:
    """Frequency (Hz) of the vertex of a parabola in dB fitted over the lines within
    ``drop`` dB of the highest line in ``f0·(1 ± rel)`` (contiguous with it, or with
    ``weighted`` every such line of the band, weighted by its height above the threshold);
    the highest line's three-line vertex where that leaves three lines or fewer."""
    from rths.analysis.run_window import search_half_width

    half = search_half_width(f0, freq[1] - freq[0], rel)
    sel = np.flatnonzero((freq >= f0 - half) & (freq <= f0 + half))
    i = sel[np.argmax(psd[sel])]
    y, df = 10 * np.log10(psd), freq[1] - freq[0]
    den = y[i - 1] - 2 * y[i] + y[i + 1]
    f3 = freq[i] + (float(np.clip(0.5 * (y[i - 1] - y[i + 1]) / den, -1, 1)) if den else 0.0) * df
    lo, hi = i - 1, i + 1
    while lo > sel[0] and y[lo - 1] >= y[i] - drop:
        lo -= 1
    while hi < sel[-1] and y[hi + 1] >= y[i] - drop:
        hi += 1
    if weighted:
        top = sel[y[sel] >= y[i] - drop]
        lo, hi = min(lo, top.min()), max(hi, top.max())
    if hi - lo <= 2:
        return f3
    x, yy = (freq[lo : hi + 1] - freq[i]) / df, y[lo : hi + 1]
    w = np.maximum(yy - (y[i] - drop), 0) + 1e-3 if weighted else np.ones_like(x)
    c2, c1, _ = np.polyfit(x, yy, 2, w=np.sqrt(w))
    return f3 if c2 >= 0 else freq[i] + float(np.clip(-c1 / (2 * c2), x[0], x[-1])) * df


def readings(name: str, records: Path, mode: str) -> None:
    """How well the reading defines each resonance's frequency (module notes)."""
    from rths.analysis.modes import plane_modes
    from rths.analysis.planning import blwn_psd
    from rths.report.run_report import _lateral_total, peak_near
    from rths.signals.frf import estimate_frf

    run = load_case(name, records, mode, adaptive=mode == "adaptive")
    record, fs, sl, nperseg = run.record, run.fs, run.sl, run.nperseg
    system, ex, stage, ref = run.system, run.system.exciter, run.stage, run.ref
    g = _lateral_total(record, "num_", system.support_isolators.n, np.asarray(ex.direction))
    est = estimate_frf(stage[sl], np.column_stack([g[sl], ref[sl]]), fs, nperseg=nperseg)
    f = est.freq
    t = np.abs(est.H[:, :, 0]) ** 2 * blwn_psd(f, ex.rms, ex.cutoff_hz, ex.order)[:, None]
    mid = (sl.start + sl.stop) // 2
    halves = [estimate_frf(stage[a:b], ref[a:b, None], fs, nperseg=nperseg)
              for a, b in ((sl.start, mid), (mid, sl.stop))]  # fmt: skip
    th = [np.abs(h.H[:, 0, 0]) ** 2 for h in halves]
    y = 10 * np.log10(t)

    def width(i, drop):
        lo, hi = i, i
        while lo > 0 and y[lo - 1, 1] >= y[i, 1] - drop:
            lo -= 1
        while hi < len(f) - 1 and y[hi + 1, 1] >= y[i, 1] - drop:
            hi += 1
        return 100 * (f[hi] - f[lo]) / f[i]

    readers = {"highest line": lambda p, f0: peak_near(f, p, f0)[0]}
    for drop, wt in ((1.0, False), (1.0, True), (2.0, True)):
        readers[f"{'w' if wt else ''}LS {drop:g} dB"] = (
            lambda p, f0, d=drop, w=wt: fitted_peak(f, p, f0, d, w))  # fmt: skip
    print(f"{name} ({mode} run): frequency readings (reference from the stage drive)")
    print(f"  {'resonance':<22}{'f ref':>7}{'top 0.25 dB %':>14}{'3 dB %':>8}{'run dB':>8}"
          + "".join(f"{k:>14}" for k in readers) + f"{'ref halves':>12}")  # fmt: skip
    for m in plane_modes(system, system.band_hz[1]):
        sel = np.flatnonzero(np.abs(f / m.freq_hz - 1) <= 0.05)
        ir, ip = sel[np.argmax(t[sel, 1])], sel[np.argmax(t[sel, 0])]
        errs = []
        for rd in readers.values():
            fr = rd(t[:, 1], m.freq_hz)
            errs.append(100 * (rd(t[:, 0], fr) - fr) / fr)
        f1, f2 = (peak_near(f, p, m.freq_hz)[0] for p in th)
        errs.append(100 * (f2 - f1) / f1)
        print(f"  {m.shape:<22}{f[ir]:7.2f}{width(ir, 0.25):14.2f}{width(ir, 3.0):8.1f}"
              f"{y[ip, 0] - y[ir, 0]:8.2f}" + "".join(f"{e:+13.2f}%" for e in errs))  # fmt: skip


def fit_readings(name: str, records: Path, mode: str) -> dict:
    """Each resonance's error read by the peak line and by the single-mode fit (module notes);
    returns the case's worst |dB| (peak line) and worst |%| by each reading."""
    from rths.analysis.modes import plane_modes
    from rths.analysis.planning import blwn_psd
    from rths.analysis.resonance_fit import fit_resonance
    from rths.report.run_report import _lateral_total, peak_near
    from rths.signals.frf import estimate_frf

    run = load_case(name, records, mode, adaptive=mode == "adaptive")
    record, fs, sl, nperseg = run.record, run.fs, run.sl, run.nperseg
    system, ex, stage, ref = run.system, run.system.exciter, run.stage, run.ref
    g = _lateral_total(record, "num_", system.support_isolators.n, np.asarray(ex.direction))
    est = estimate_frf(stage[sl], np.column_stack([g[sl], ref[sl]]), fs, nperseg=nperseg)
    f, Hc = est.freq, est.H[:, :, 0]
    t = np.abs(Hc) ** 2 * blwn_psd(f, ex.rms, ex.cutoff_hz, ex.order)[:, None]
    mid = (sl.start + sl.stop) // 2
    halves = [estimate_frf(stage[a:b], ref[a:b, None], fs, nperseg=nperseg)
              for a, b in ((sl.start, mid), (mid, sl.stop))]  # fmt: skip
    print(f"{name} ({mode} run): peak line vs single-mode fit (reference from the stage drive;"
          f" lines {f[1] - f[0]:.4f} Hz)")  # fmt: skip
    print(f"  {'resonance':<22}{'f ref':>7}{'dB':>7}{'line %':>8}{'fit %':>8}{'± fit':>7}"
          f"{'Δ/σ':>6}{'ζ ref %':>8}{'n':>4}{'fit dB':>8}{'halves line':>12}{'halves fit':>11}"
          f"{'± fit':>7}")  # fmt: skip
    worst = {"db": 0.0, "line": 0.0, "fit": 0.0}
    rows_json = records / "rows.json"
    aborted = False
    if rows_json.exists():
        import json

        row = next((r for r in json.loads(rows_json.read_text()) if r["case"] == name), None)
        aborted = bool(row and row[mode].get("aborted"))
    for m in plane_modes(system, system.band_hz[1]):
        fr, vr = peak_near(f, t[:, 1], m.freq_hz)
        fp, vp = peak_near(f, t[:, 0], fr)
        db, e_line = 10 * np.log10(vp / vr), 100 * (fp - fr) / fr
        try:
            r = fit_resonance(f, Hc[:, 1], fr)
            p = fit_resonance(f, Hc[:, 0], r.freq_hz)
            e_fit = 100 * (p.freq_hz - r.freq_hz) / r.freq_hz
            s_fit = 100 * np.hypot(p.freq_std_hz, r.freq_std_hz) / r.freq_hz
            fit_db = 20 * np.log10(p.peak / r.peak)
            cols = (f"{e_fit:+7.2f}%{s_fit:6.2f}%{(e_fit - e_line) / s_fit:+6.1f}"
                    f"{100 * r.damping:8.2f}{r.n_lines:4d}{fit_db:+8.2f}")  # fmt: skip
        except Exception as exc:  # a failed fit is a reading, reported
            e_fit, cols = np.nan, f"  fit failed: {exc}"
        f1, f2 = (peak_near(f, np.abs(h.H[:, 0, 0]) ** 2, m.freq_hz)[0] for h in halves)
        try:
            h1, h2 = (fit_resonance(f, h.H[:, 0, 0], fr) for h in halves)
            s_h = 100 * np.hypot(h1.freq_std_hz, h2.freq_std_hz) / h1.freq_hz
            hf = f"{100 * (h2.freq_hz - h1.freq_hz) / h1.freq_hz:+10.2f}%{s_h:6.2f}%"
        except Exception as exc:
            hf = f"  failed: {exc}"
        print(f"  {m.shape:<22}{fr:7.2f}{db:+7.2f}{e_line:+7.2f}%" + cols
              + f"{100 * (f2 - f1) / f1:+11.2f}%" + hf)  # fmt: skip
        worst["db"] = max(worst["db"], abs(db))
        worst["line"] = max(worst["line"], abs(e_line))
        worst["fit"] = max(worst["fit"], abs(e_fit)) if np.isfinite(e_fit) else np.inf
    ok = {k: not aborted and worst["db"] <= 1.0 and worst[k] <= 0.5 for k in ("line", "fit")}
    verdict = {k: "meets" if ok[k] else "fails" for k in ok}
    if not np.isfinite(worst["fit"]):
        verdict["fit"] = "not read: a resonance the fit cannot read"
    print(f"  {'ABORTED run (the window read is the part recorded); ' if aborted else ''}"
          f"worst {worst['db']:.2f} dB; by the peak line {worst['line']:.2f} % ({verdict['line']}"
          f" 1 dB / 0.5 %), by the fit {worst['fit']:.2f} % ({verdict['fit']})")  # fmt: skip
    return {"case": name, "aborted": aborted, **worst, **{f"ok_{k}": v for k, v in ok.items()}}


def diagnose(name: str, records: Path, mode: str, which: list[int] | None) -> None:
    from rths.analysis.drive_response import interpolate_stack
    from rths.analysis.modes import plane_modes
    from rths.analysis.planning import blwn_psd
    from rths.report.run_report import (
        MIN_DRIVE_SHARE,
        actuator_tracking,
        peak_near,
        tracking_prediction,
    )
    from rths.signals.frf import estimate_frf
    from rths.signals.spectral import auto_psd
    from rths.transfer.above_band import tracking_band

    run = load_case(name, records, mode)
    session, record, fs, sl, nperseg = run.session, run.record, run.fs, run.sl, run.nperseg
    system, law, stage, ref = run.system, run.session.setup.adaptive, run.stage, run.ref
    acts = list(session.setup.actuators)
    na = len(acts)
    modes = plane_modes(system, system.band_hz[1])
    ex = system.exciter
    # the prediction's own interpolation of the tracking (tracking_prediction)
    fa, diag = actuator_tracking(record, session.setup, sl, nperseg)
    _, p_drive = auto_psd(stage[sl], fs, nperseg=nperseg)
    lo, hi = tracking_band(system)
    inside = (fa >= lo) & (fa <= hi)
    valid = (fa > 0) & (p_drive[:, 0] >= MIN_DRIVE_SHARE * np.median(p_drive[inside, 0]))

    def a_hat(f):
        return interpolate_stack(fa, diag, f, valid)

    def errors(corrections):
        y = tracking_prediction(session, record, sl, nperseg, corrections=corrections)
        est = estimate_frf(stage[sl], np.column_stack([y[sl], ref[sl]]), fs, nperseg=nperseg)
        t = np.abs(est.H[:, :, 0]) ** 2 * blwn_psd(est.freq, ex.rms, ex.cutoff_hz,
                                                   ex.order)[:, None]  # fmt: skip
        out, f_refs = np.zeros((len(corrections), len(modes), 2)), []
        for i, m in enumerate(modes):
            f_ref, v_ref = peak_near(est.freq, t[:, -1], m.freq_hz)
            f_refs.append(f_ref)
            for j in range(len(corrections)):
                f_p, v_p = peak_near(est.freq, t[:, j], f_ref)
                out[j, i] = 10 * np.log10(v_p / v_ref), 100 * (f_p - f_ref) / f_ref
        return out, np.array(f_refs)

    def ideal(mask_act, f0=None, where="all"):
        m = np.asarray(mask_act, bool)

        def c(f):
            sel = np.ones(f.size, bool)
            if f0 is not None:
                near = np.abs(f / f0 - 1) <= WIDTH
                sel = near if where == "in" else ~near
            return np.where(m[None, :] & sel[:, None], 1 / a_hat(f), 1.0)

        return c

    one = np.ones(na, bool)
    (_base,), f_refs = errors([ideal(np.zeros(na, bool))])
    print(f"{name} ({mode} run): modes " + ", ".join(
        f"{m.shape} {f:.2f} Hz" for m, f in zip(modes, f_refs, strict=True)))  # fmt: skip
    print(f"  law's band centres {np.round(law.mode_hz, 2)} Hz, ±{law.settings.band_half_width:g};"
          f" driven {dict(zip(acts, law.driven.tolist(), strict=True))}")  # fmt: skip
    sd = np.array([np.std(record.channel(f"xd_{a}")[sl]) for a in acts])
    print("  x_d RMS (mm) " + " ".join(f"{a} {1e3 * s:.3f}" for a, s in zip(acts, sd, strict=True)))
    for k in which if which is not None else range(len(modes)):
        f0 = f_refs[k]
        labels, corr = ["measured", "all ideal"], [ideal(np.zeros(na, bool)), ideal(one)]
        labels += [f"all ideal in ±{100 * WIDTH:g} %", f"all ideal outside ±{100 * WIDTH:g} %"]
        corr += [ideal(one, f0, "in"), ideal(one, f0, "out")]
        for i, a in enumerate(acts):
            m = np.arange(na) == i
            labels += [f"{a} ideal", f"{a} ideal in", f"{a} ideal outside"]
            corr += [ideal(m), ideal(m, f0, "in"), ideal(m, f0, "out")]
        E, _ = errors(corr)
        print(f"  {modes[k].shape} {f0:.2f} Hz: error with the tracking made ideal (dB, %)")
        for lab, e in zip(labels, E[:, k], strict=True):
            print(f"    {lab:<28}{e[0]:+7.2f} dB {e[1]:+7.2f} %")
        # the tracking at the reference's resonance and at the law's band centre
        kb = int(np.argmin(np.abs(np.array(law.mode_hz) - f0))) if law.n_bands else None
        fc = law.mode_hz[kb] if kb is not None else np.nan
        at = a_hat(np.array([f0, fc]))
        print(f"    Â at {f0:.2f} Hz (reference) and {fc:.2f} Hz (band {kb} centre):")
        for i, a in enumerate(acts):
            print(f"      {a}: {20 * np.log10(abs(at[0, i])):+6.2f} dB "
                  f"{np.degrees(np.angle(at[0, i])):+6.2f}°   "
                  f"{20 * np.log10(abs(at[1, i])):+6.2f} dB "
                  f"{np.degrees(np.angle(at[1, i])):+6.2f}°")  # fmt: skip
    if mode == "adaptive" and law.n_bands:
        n_c = law.theta0.shape[1]
        print("  final coefficients [θ0 θ1 θ2 | a_k b_k per band] (lo … hi):")
        for i, a in enumerate(acts):
            th = np.array([record.channel(f"theta_{a}_{j}")[-1] for j in range(n_c)])
            at_bound = (np.isclose(th, law.lo[i], atol=1e-4) | np.isclose(th, law.hi[i],
                        atol=1e-4))  # fmt: skip
            print(f"    {a}: " + " ".join(f"{x:+.3f}{'*' if b else ''}"
                                          for x, b in zip(th, at_bound, strict=True)))  # fmt: skip
        print(f"    lo {np.round(law.lo[0], 3)}\n    hi {np.round(law.hi[0], 3)}  (* at a bound)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cases", nargs="+")
    ap.add_argument(
        "--records",
        type=Path,
        nargs="+",
        default=[Path("bench_adaptive_out")],
        help="record directories (--fit looks for each case in each)",
    )
    ap.add_argument("--mode", default="adaptive", choices=("fixed", "adaptive"))
    ap.add_argument("--mode-index", type=int, action="append")
    ap.add_argument("--readings", action="store_true", help="the frequency readings only")
    ap.add_argument(
        "--fit",
        action="store_true",
        help="peak line vs single-mode fit per resonance, and the verdict by each",
    )
    a = ap.parse_args()
    rows = []
    for name in a.cases:
        if a.fit:
            path = next((d for d in a.records if (d / f"{name}-{a.mode}.h5").exists()), None)
            if path is None:
                print(f"{name}: no record {name}-{a.mode}.h5 in {[str(d) for d in a.records]}")
                continue
            try:
                rows.append(fit_readings(name, path, a.mode))
            except Exception as exc:  # an unreadable case is reported
                print(f"{name}: not read ({type(exc).__name__}: {exc})")
        elif a.readings:
            readings(name, a.records[0], a.mode)
        else:
            diagnose(name, a.records[0], a.mode, a.mode_index)
    if rows:
        unread = [r["case"] for r in rows if not np.isfinite(r["fit"])]
        print(
            f"cases read {len(rows)} (aborted: {[r['case'] for r in rows if r['aborted']]}): "
            f"meet 1 dB / 0.5 % by the peak line {sum(r['ok_line'] for r in rows)}, by the "
            f"single-mode fit {sum(r['ok_fit'] for r in rows)} (not read by it: {unread})"
        )


if __name__ == "__main__":
    main()
