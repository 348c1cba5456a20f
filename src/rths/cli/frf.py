"""``rths frf``: a lab's time records → the H1 FRF with coherence, as files other steps read.

Reads the named channels of a MAT (v5, v7.3), CSV, HDF5, rths ``run.h5`` or UFF 58 file
(:mod:`rths.io.timeseries`), estimates ``y = H x`` with :func:`rths.signals.frf.estimate_frf`
(H1; a comma-separated list of inputs gives a MIMO estimate), and writes to ``--out``:

``frf.uff``
    UFF 58b: FRF (type 4), coherence (type 6) and, for several inputs, partial coherence
    (type 21) records, ``fs`` in ID line 2 — read by ``rths fit``/``rths design`` and by
    other modal tools.
``frf.npz``
    The same arrays plus multiple and input coherence and the estimator's parameters
    (:func:`rths.io.frffile.write_frf_npz`).
``frf.json``
    The source, sample rate and where it came from, the resolution used and why, the band,
    per element ``mag_drop_db`` (``|H|`` at the band's low edge over its high edge),
    ``delay_ms`` (phase slope over the band), ``max_mag_err_db`` and mean coherence
    (:func:`rths.analysis.tracking.frf_metrics`), and warnings (under-resolved peaks,
    correlated inputs, few averages).
``frf_bode.png``, ``frf_coherence.png``
    Bode + coherence, and the band-mean coherence matrix for more than one element.

Resolution: by default the finest power-of-two segment with at least 32 averages
(:func:`rths.signals.frf.default_nperseg`), so lightly damped modes are not smeared; the
band by default runs from the first line to where the input spectrum first falls 20 dB
below its maximum.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import typer

from rths.cli._common import OVERWRITE_HELP, emit_json, output_folder, user_errors
from rths.errors import DataError
from rths.progress import step

__all__ = ["register"]

_INPUT_DROP = 1e-2  # the default band ends where the input PSD is 20 dB below its maximum


def _names(text: str, option: str) -> list[str]:
    names = [n.strip() for n in text.split(",")]
    if not names or any(not n for n in names):
        raise DataError(f"needs comma-separated channel names, got {text!r}", where=option)
    return names


def _default_band(x: np.ndarray, fs: float, nperseg: int) -> tuple[float, float]:
    """From the first line up to where every input's PSD stays within 20 dB of its maximum."""
    from rths.signals.spectral import auto_psd

    f, P = auto_psd(x, fs, nperseg=nperseg)
    pos = f > 0
    ok = pos & np.all(P >= _INPUT_DROP * P[pos].max(axis=0), axis=1)
    if not ok.any():
        return float(f[1]), float(f[-1])
    first = int(np.argmax(ok))
    last = first
    while last + 1 < f.size and ok[last + 1]:
        last += 1
    if last - first < 4:
        return float(f[1]), float(f[-1])
    return float(f[first]), float(f[last])


def _check_band(band, fs: float, df: float) -> tuple[float, float]:
    lo, hi = float(band[0]), float(band[1])
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 <= lo < hi):
        raise DataError(f"must be 0 <= LO < HI, got {lo:g} {hi:g}", where="--band")
    if hi > fs / 2 * (1 + 1e-12):
        raise DataError(
            f"HI {hi:g} Hz is above the Nyquist frequency {fs / 2:g} Hz", where="--band"
        )
    if hi - lo < 4 * df:
        raise DataError(
            f"{lo:g}–{hi:g} Hz holds fewer than 4 lines of {df:.4g} Hz",
            where="--band",
            hint="widen the band or use a larger --nperseg",
        )
    return lo, hi


def _warnings(est, band, nperseg_given: bool) -> list[str]:
    from rths.signals.frf import MIN_AVERAGES, MIN_PEAK_LINES, under_resolved_peaks

    notes = []
    for p in under_resolved_peaks(est, band=band):
        notes.append(
            f"the peak of {p.output}/{p.input} at {p.freq_hz:.4g} Hz spans {p.lines:.1f} lines "
            f"at half power (< {MIN_PEAK_LINES:g}): its damping ({p.apparent_damping:.3g} "
            "apparent) is overestimated; record longer or raise --nperseg"
        )
    if nperseg_given and est.n_averages < MIN_AVERAGES:
        notes.append(
            f"only {est.n_averages} averages: coherence and FRF are noisy "
            f"(at least {MIN_AVERAGES} recommended)"
        )
    if est.input_coherence is not None and est.n_inputs > 1:
        sel = (est.freq >= band[0]) & (est.freq <= band[1])
        ic = est.input_coherence[sel].mean(axis=0)
        np.fill_diagonal(ic, 0.0)
        a, b = np.unravel_index(int(np.argmax(ic)), ic.shape)
        if ic[a, b] > 0.1:
            notes.append(
                f"inputs {est.inputs[a].name} and {est.inputs[b].name} are correlated "
                f"(mean coherence {ic[a, b]:.2f} in the band): the MIMO estimate is poorly "
                "conditioned; drive the inputs with independent signals"
            )
    return notes


def _estimate(rec, ins: list[str], nperseg: int | None, progress):
    """The H1 estimate of ``rec`` (inputs first): ``(estimate, nperseg, how it was chosen)``."""
    from rths.models.lti import Port
    from rths.signals.frf import MIN_AVERAGES, default_nperseg, estimate_frf

    n_in = len(ins)
    if nperseg is None:
        seg = default_nperseg(rec.n_samples, n_in)
        rule = (
            f"default: the finest power of two with at least {max(MIN_AVERAGES, 8 * n_in)} "
            "averages (50 % overlap), so that lightly damped modes are not smeared"
        )
    else:
        seg = int(nperseg)
        rule = "--nperseg"
        if seg > rec.n_samples:
            raise DataError(
                f"{seg} samples is longer than the record ({rec.n_samples} samples)",
                where="--nperseg",
            )
    ports = [Port(n, u) for n, u in zip(rec.names, rec.units, strict=True)]
    with step(progress, "H1 estimate"):
        est = estimate_frf(
            rec.x[:, :n_in],
            rec.x[:, n_in:],
            rec.fs,
            nperseg=seg,
            input_ports=ports[:n_in],
            output_ports=ports[n_in:],
        )
    return est, seg, rule


def _write_outputs(est, rec, band_hz, n_pairs: int, out_dir: Path, plots: bool, progress):
    """Write frf.uff, frf.npz and (``plots``) the figures; returns ``{kind: path}``."""
    from rths.io.atomic import write_with
    from rths.io.frffile import write_frf_npz
    from rths.io.uff import write_frf
    from rths.signals.frf import coherence_matrix

    n_in = len(est.inputs)
    df = float(est.freq[1] - est.freq[0])
    estimate = f"H1 {est.nperseg} samples/segment, {est.n_averages} averages, hann"
    outs_p = [(p.name, p.unit) for p in est.outputs]
    ins_p = [(p.name, p.unit) for p in est.inputs]
    files = {
        "uff": write_with(
            write_frf,
            out_dir / "frf.uff",
            est.freq,
            est.H,
            inputs=ins_p,
            outputs=outs_p,
            coherence=est.coherence,
            partial_coherence=est.partial_coherence if n_in > 1 else None,
            fs=rec.fs,
            description=f"rths frf from {rec.path.name}"[:80],
            estimate=estimate,
        ),
        "npz": write_with(
            write_frf_npz,
            out_dir / "frf.npz",
            est.freq,
            est.H,
            outputs=outs_p,
            inputs=ins_p,
            coherence=est.coherence,
            partial_coherence=est.partial_coherence,
            fs=rec.fs,
            metadata={
                "multiple_coherence": est.multiple_coherence,
                "input_coherence": est.input_coherence,
                "estimator": est.estimator,
                "nperseg": est.nperseg,
                "noverlap": est.nperseg // 2,
                "n_averages": est.n_averages,
                "window": "hann",
            },
        ),
    }
    if not plots:
        return files
    from rths.report.frf_figures import frf_bode_figure, frf_coherence_figure

    with step(progress, "figures"):
        names_o = [p.name for p in est.outputs]
        names_i = [p.name for p in est.inputs]
        files["bode"] = frf_bode_figure(
            out_dir / "frf_bode.png",
            est.freq,
            est.H,
            est.coherence,
            outputs=names_o,
            inputs=names_i,
            band=band_hz,
            title=f"H1 of {rec.path.name}: {df:.3g} Hz lines, {est.n_averages} averages",
        )
        if n_pairs > 1:
            files["coherence"] = frf_coherence_figure(
                out_dir / "frf_coherence.png",
                coherence_matrix(est, band_hz),
                outputs=names_o,
                inputs=names_i,
                band=band_hz,
            )
    return files


@user_errors
def frf_command(
    file: Path = typer.Argument(
        ..., help="Time records: .mat (v5/v7.3), .csv, .h5 (plain or rths run.h5) or .uff."
    ),
    inputs: str = typer.Option(
        ..., "--input", help="Input (reference) channel(s), comma-separated.", metavar="NAMES"
    ),
    outputs: str = typer.Option(
        ..., "--output", help="Output (response) channel(s), comma-separated.", metavar="NAMES"
    ),
    fs: float | None = typer.Option(
        None, "--fs", help="Sample rate (Hz) for files that do not give one."
    ),
    nperseg: int | None = typer.Option(
        None,
        "--nperseg",
        help="Welch segment length (samples); default: the finest power of two with ≥ 32 averages.",
    ),
    band: tuple[float, float] | None = typer.Option(
        None,
        "--band",
        help="Band (Hz) of the drop/delay metrics; default: where the input is excited.",
        metavar="LO HI",
    ),
    out: Path = typer.Option(..., "--out", help="Folder for frf.uff, frf.npz, frf.json, figures."),
    overwrite: bool = typer.Option(False, "--overwrite", help=OVERWRITE_HELP),
    plots: bool = typer.Option(True, "--plots/--no-plots", help="Write the figures."),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
) -> None:
    """Estimate the H1 FRF (and coherence) of time records from a lab's own files.

    Channels are given by name (MAT variable or struct path, a Simulink signal label, a
    dSPACE channel name, a CSV header, an HDF5 dataset path, a run-record channel);
    several inputs give a MIMO estimate. Writes frf.uff (UFF 58, read by rths fit), frf.npz,
    frf.json and Bode/coherence figures into --out.
    """
    from rths.analysis.tracking import frf_metrics
    from rths.cli._progress import ProgressDisplay
    from rths.io.timeseries import read_time_records

    ins = _names(inputs, "--input")
    outs = _names(outputs, "--output")
    both = sorted(set(ins) & set(outs))
    if both:
        raise DataError(f"channel(s) {both} given as input and as output")
    if fs is not None and not (np.isfinite(fs) and fs > 0):
        raise DataError(f"must be a positive sample rate, got {fs}", where="--fs")
    if nperseg is not None and nperseg < 16:
        raise DataError(f"must be at least 16 samples, got {nperseg}", where="--nperseg")
    folder = output_folder(out, "frf", overwrite)
    n_in = len(ins)
    with ProgressDisplay(enabled=not as_json) as progress:
        with step(progress, "reading records"):
            rec = read_time_records(file, ins + outs, fs=fs)
        est, seg, rule = _estimate(rec, ins, nperseg, progress)
        df = float(est.freq[1] - est.freq[0])
        if band is None:
            band_hz = _default_band(rec.x[:, :n_in], rec.fs, seg)
            band_source = "input spectrum (first line to 20 dB below its maximum)"
        else:
            band_hz = _check_band(band, rec.fs, df)
            band_source = "--band"
        sel = (est.freq >= band_hz[0]) & (est.freq <= band_hz[1])
        pairs = []
        for o, op in enumerate(est.outputs):
            for i, ip in enumerate(est.inputs):
                m = frf_metrics(est.freq, est.H[:, o, i], drop_band=band_hz, delay_band=band_hz)
                entry = {
                    "output": op.name,
                    "input": ip.name,
                    **m,
                    "mean_coherence": float(est.coherence[sel, o, i].mean()),
                }
                if n_in > 1:
                    entry["mean_partial_coherence"] = float(est.partial_coherence[sel, o, i].mean())
                pairs.append(entry)
        warnings = _warnings(est, band_hz, nperseg is not None)
        folder.claim()
        out_dir = out
        files = _write_outputs(est, rec, band_hz, len(pairs), out_dir, plots, progress)
    files["json"] = out_dir / "frf.json"
    outs_p = [(p.name, p.unit) for p in est.outputs]
    ins_p = [(p.name, p.unit) for p in est.inputs]
    result = {
        "file": str(rec.path),
        "format": rec.format,
        "fs_hz": rec.fs,
        "fs_source": rec.fs_source,
        "n_samples": rec.n_samples,
        "duration_s": rec.duration_s,
        "inputs": [{"name": n, "unit": u} for n, u in ins_p],
        "outputs": [{"name": n, "unit": u} for n, u in outs_p],
        "estimator": est.estimator,
        "resolution": {
            "nperseg": est.nperseg,
            "noverlap": est.nperseg // 2,
            "window": "hann",
            "n_averages": est.n_averages,
            "resolution_hz": df,
            "chosen_by": rule,
        },
        "band_hz": list(band_hz),
        "band_source": band_source,
        "pairs": pairs,
        "warnings": warnings,
        "files": {k: str(v) for k, v in files.items()},
    }
    from rths.io.jsonfile import write_json

    write_json(result, files["json"])
    if as_json:
        emit_json(result)
        return
    typer.echo(
        f"{rec.path.name} ({rec.format}): {rec.n_samples} samples at {rec.fs:g} Hz "
        f"({rec.fs_source}); H1 with {df:.4g} Hz lines, {est.n_averages} averages; "
        f"band {band_hz[0]:.4g}–{band_hz[1]:.4g} Hz"
    )
    for p in pairs:
        typer.echo(
            f"  {p['output']} / {p['input']}: drop {p['mag_drop_db']:.2f} dB, delay "
            f"{p['delay_ms']:.3g} ms, mean coherence {p['mean_coherence']:.3f}"
        )
    for w in warnings:
        typer.echo(f"  warning: {w}")
    typer.echo(f"wrote {out_dir}")


def register(app: typer.Typer) -> None:
    app.command("frf")(frf_command)
