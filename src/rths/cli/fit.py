"""``rths fit``: fit a rational transfer function to a measured FRF (invfreqs-like).

Input files (read by :func:`rths.io.frffile.read_frf_file`, which documents the layouts
and the checks): UFF 58 (``.uff``/``.unv``, e.g. ``frf.uff`` from ``rths frf``), NPZ and
CSV (``freq,real,imag[,coherence]``).

Delay: ``--fixed-delay S`` holds a known delay fixed (seconds, or ``0.5ms``), ``--fixed-delay
hold`` the half-sample hold ``1/(2 fs)`` of a sampled loop (fs from the file, or ``--fs``);
``--delay`` fits a delay on top of it.

Orders are capped by the data: at least 4 weighted frequency points per parameter
(:func:`rths.signals.fitting.check_fit_size`) and degree 24 at most.

Outputs (in ``--out``): ``fit.json`` (schema ``rths.fit`` v1, :mod:`rths.io.fitfile`:
the model, ports, fs, delays, poles, zeros, errors) and ``fit_bode.png`` (data vs fit,
coherence shaded, the fitted band marked).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import typer

from rths.cli._common import OVERWRITE_HELP, emit_json, output_folder, user_errors
from rths.errors import DataError

__all__ = ["load_frf_file", "register"]

_WEIGHTS = ("auto", "coherence", "none")


def load_frf_file(path: Path):
    """Read an FRF file (UFF, CSV or NPZ; :func:`rths.io.frffile.read_frf_file`).

    Returns ``(freq, H (n_freq, n_out, n_in), coherence or None, outputs, inputs)`` with
    ports as ``(name, unit)`` pairs (the FRFFile itself has fs and partial coherence too).
    """
    from rths.io.frffile import read_frf_file

    d = read_frf_file(path)
    return d.freq, d.H, d.coherence, d.outputs, d.inputs


def _fixed_delay(text: str | None, fs: float | None, where: str) -> tuple[float | None, bool]:
    """``--fixed-delay``: seconds (``0.0005``, ``0.5ms``) or ``hold`` (half a sample)."""
    if text is None:
        return None, False
    from rths.signals.fitting import hold_delay

    if text.strip().lower() == "hold":
        if fs is None:
            raise DataError(
                "--fixed-delay hold needs the sample rate, and the file does not give it",
                where=where,
                hint="add --fs HZ",
            )
        return hold_delay(fs), True
    from rths.errors import ConfigError
    from rths.units import parse_quantity

    try:
        tau = parse_quantity(text, "time", "--fixed-delay")
    except ConfigError as exc:
        raise DataError(
            exc.message, where="--fixed-delay", hint="seconds, e.g. 0.5ms, or 'hold'"
        ) from None
    if not (np.isfinite(tau) and tau >= 0):
        raise DataError(f"must be a non-negative time, got {text!r}", where="--fixed-delay")
    return float(tau), False


def _bode(path: Path, freq, H, coh, fit, band, title: str) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    pos = freq > 0
    f = freq[pos]
    g = fit.frequency_response(f)
    fig = Figure(figsize=(8, 8), constrained_layout=True)
    FigureCanvasAgg(fig)
    ax_m, ax_p, ax_c = fig.subplots(3, 1, sharex=True, height_ratios=[3, 2, 1])
    with np.errstate(divide="ignore"):
        ax_m.semilogx(f, 20 * np.log10(np.abs(H[pos])), ".", ms=3, color="0.35", label="data")
        ax_m.semilogx(f, 20 * np.log10(np.abs(g)), "-", color="C3", lw=1.5, label="fit")
    ax_p.semilogx(f, np.degrees(np.angle(H[pos])), ".", ms=3, color="0.35")
    ax_p.semilogx(f, np.degrees(np.angle(g)), "-", color="C3", lw=1.5)
    if coh is not None:
        ax_c.fill_between(f, 0, np.clip(coh[pos], 0, 1), color="C0", alpha=0.35, lw=0)
        for ax in (ax_m, ax_p):
            twin = ax.twinx()
            twin.fill_between(f, 0, np.clip(coh[pos], 0, 1), color="C0", alpha=0.08, lw=0)
            twin.set_ylim(0, 1)
            twin.set_yticks([])
    ax_c.set_ylim(0, 1.05)
    if band is not None:
        for ax in (ax_m, ax_p, ax_c):
            ax.axvspan(f.min(), band[0], color="0.85", alpha=0.6, lw=0)
            ax.axvspan(band[1], f.max(), color="0.85", alpha=0.6, lw=0)
    ax_m.set_ylabel("magnitude (dB)")
    ax_p.set_ylabel("phase (deg)")
    ax_p.set_ylim(-185, 185)
    ax_p.set_yticks([-180, -90, 0, 90, 180])
    ax_c.set_ylabel("coherence")
    ax_c.set_xlabel("frequency (Hz)")
    ax_m.legend(loc="best")
    ax_m.set_title(title)
    for ax in (ax_m, ax_p, ax_c):
        ax.grid(True, which="both", alpha=0.3)
    from rths.io.atomic import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    return path


@user_errors
def fit_command(
    frf_file: Path = typer.Argument(
        ..., help="Measured FRF: .uff (dataset 58), .csv (freq,real,imag[,coherence]) or .npz."
    ),
    num_order: int = typer.Option(..., "--num-order", help="Numerator degree (0: constant)."),
    den_order: int = typer.Option(..., "--den-order", help="Denominator degree (poles)."),
    weight: str = typer.Option(
        "auto",
        "--weight",
        help="Per-frequency weight: coherence, none, or auto (the file's partial coherence "
        "for a MIMO element, else its coherence, else none).",
    ),
    band: tuple[float, float] | None = typer.Option(
        None, "--band", help="Fit only LO <= f <= HI (Hz).", metavar="LO HI"
    ),
    fixed_delay: str | None = typer.Option(
        None,
        "--fixed-delay",
        help="Known delay held fixed: seconds (e.g. 0.5ms) or 'hold' for the half-sample "
        "hold 1/(2 fs) of a sampled loop.",
        metavar="S|hold",
    ),
    fs: float | None = typer.Option(
        None, "--fs", help="Sample rate of the records (Hz), if the file does not give it."
    ),
    delay: bool = typer.Option(False, "--delay", help="Fit a delay (on top of --fixed-delay)."),
    max_delay: float | None = typer.Option(
        None, "--max-delay", help="Upper bound of the fitted delay (s)."
    ),
    output: str | None = typer.Option(
        None, "--output", help="Output (response) channel of a MIMO file, name or index."
    ),
    input: str | None = typer.Option(
        None, "--input", help="Input (reference) channel of a MIMO file, name or index."
    ),
    out: Path = typer.Option(..., "--out", help="Folder for fit.json and fit_bode.png."),
    overwrite: bool = typer.Option(False, "--overwrite", help=OVERWRITE_HELP),
    plots: bool = typer.Option(True, "--plots/--no-plots", help="Write fit_bode.png."),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
) -> None:
    """Fit B(s)/A(s)·e^(−sτ) of the given orders to a measured FRF (invfreqs-like).

    CSV layout: header row freq,real,imag[,coherence] (freq in Hz), '#' comments.
    NPZ layout: arrays freq, H ((n_freq,) or (n_freq, n_out, n_in)), optional coherence,
    partial_coherence, output_names, input_names, output_units, input_units, fs.
    Writes fit.json (schema rths.fit v1) and fit_bode.png into --out.
    """
    from rths.cli._progress import ProgressDisplay
    from rths.io.fitfile import FIT_SCHEMA, FIT_SCHEMA_VERSION
    from rths.io.frffile import read_frf_file
    from rths.models.lti import Port
    from rths.progress import step
    from rths.signals.fitting import check_fit_size, fit_transfer_function

    if weight not in _WEIGHTS:
        raise DataError(f"--weight must be one of {', '.join(_WEIGHTS)}, got {weight!r}")
    if num_order < 0 or den_order < 0:
        raise DataError(
            f"orders must be non-negative, got --num-order {num_order} --den-order {den_order}"
        )
    if fs is not None and not (np.isfinite(fs) and fs > 0):
        raise DataError(f"must be a positive sample rate, got {fs}", where="--fs")
    if band is not None and not (np.all(np.isfinite(band)) and 0 <= band[0] < band[1]):
        raise DataError(f"must be 0 <= LO < HI, got {band[0]:g} {band[1]:g}", where="--band")
    if max_delay is not None and not (np.isfinite(max_delay) and max_delay > 0):
        raise DataError(f"must be a positive time (s), got {max_delay}", where="--max-delay")
    d = read_frf_file(frf_file)
    rate = d.fs
    if fs is not None and rate is not None and abs(fs - rate) > 1e-4 * rate:
        raise DataError(f"--fs {fs:g} disagrees with the file's {rate:g} Hz", where=str(frf_file))
    rate = rate if rate is not None else fs
    tau_fixed, hold = _fixed_delay(fixed_delay, rate, str(frf_file))
    o = d.index(output, "output")
    i = d.index(input, "input")
    outs, ins = d.outputs, d.inputs
    h = d.H[:, o, i]
    c, c_kind = d.weight(o, i)
    if weight == "coherence" and c is None:
        raise DataError("the file has no coherence", where=str(frf_file), hint="use --weight none")
    w = c if (weight != "none" and c is not None) else None
    check_fit_size(d.freq, w, num_order=num_order, den_order=den_order, band=band, fit_delay=delay)
    folder = output_folder(out, "fit", overwrite)
    out_dir = out
    with ProgressDisplay(enabled=not as_json) as progress:
        fit = fit_transfer_function(
            d.freq,
            h,
            num_order,
            den_order,
            w,
            band=band,
            fixed_delay=tau_fixed,
            fit_delay=delay,
            max_delay=max_delay,
            input=Port(*ins[i]),
            output=Port(*outs[o]),
            progress=progress,
        )
        title = f"{outs[o][0]} / {ins[i][0]}: num {num_order}, den {den_order}"
        folder.claim()
        png = None
        if plots:
            with step(progress, "figure"):
                png = _bode(out_dir / "fit_bode.png", d.freq, h, c, fit, band, title)
    result = {
        "schema": FIT_SCHEMA,
        "schema_version": FIT_SCHEMA_VERSION,
        "model": {
            "num": fit.num,
            "den": fit.den,
            "delay_s": fit.delay,
            "fixed_delay_s": fit.fixed_delay,
            "fitted_delay_s": fit.fitted_delay,
        },
        "file": str(frf_file),
        "output": {"name": outs[o][0], "unit": outs[o][1]},
        "input": {"name": ins[i][0], "unit": ins[i][1]},
        "num_order": num_order,
        "den_order": den_order,
        "fs_hz": rate,
        "hold": hold,
        "weight": "none" if w is None else c_kind,
        "band_hz": list(band) if band is not None else None,
        "num": fit.num,
        "den": fit.den,
        "delay_s": fit.delay,
        "poles": [
            {"re": p.real, "im": p.imag, "freq_hz": fn, "damping": z}
            for p, fn, z in zip(fit.poles, fit.pole_frequencies, fit.pole_damping, strict=True)
        ],
        "zeros": [{"re": z.real, "im": z.imag} for z in fit.zeros],
        "stable": fit.model.is_stable(),
        "weighted_error": fit.weighted_error,
        "band_errors": [vars(b) for b in fit.band_errors],
        "iterations": fit.iterations,
        "converged": fit.converged,
        "reflected_poles": fit.reflected,
        "refined": fit.refined,
        "files": {"json": str(out_dir / "fit.json"), "bode": None if png is None else str(png)},
    }
    from rths.io.jsonfile import write_json

    write_json(result, out_dir / "fit.json")
    if as_json:
        emit_json(result)
    else:
        poles = ", ".join(
            f"{fn:.4g} Hz (ζ={z:.3g})"
            for fn, z in zip(fit.pole_frequencies, fit.pole_damping, strict=True)
        )
        typer.echo(
            f"fitted {outs[o][0]}/{ins[i][0]}: poles {poles}; delay {fit.delay * 1e3:.3g} ms"
            f"{' (hold)' if hold else ''}; weighted error {fit.weighted_error:.3g}; wrote "
            f"{out_dir / 'fit.json'}" + (f", {png}" if png is not None else "")
        )


def register(app: typer.Typer) -> None:
    app.command("fit")(fit_command)
