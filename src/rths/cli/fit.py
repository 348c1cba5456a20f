"""``rths fit``: fit a rational transfer function to a measured FRF (invfreqs-like).

Input files
-----------
UFF (``.uff``, ``.unv``): FRF records (dataset 58, function type 4), optional coherence
records (type 6), as written by :func:`rths.io.uff.write_frf`.

CSV (``.csv``): one SISO FRF, comma-separated, ``#`` starts a comment, a header row naming
the columns ``freq`` (Hz), ``real``, ``imag`` and optionally ``coherence``::

    # X1 measured / X1 command
    freq,real,imag,coherence
    0.5,0.998,-0.021,0.97
    ...

NPZ (``.npz``, :func:`numpy.savez`): ``freq`` ``(n_freq,)``; ``H`` complex, ``(n_freq,)`` or
``(n_freq, n_out, n_in)``; optional ``coherence`` of the same shape; optional string
arrays ``output_names``, ``input_names``, ``output_units``, ``input_units``.

Outputs (in ``--out``): ``fit.json`` (coefficients, poles, zeros, delay, errors) and
``fit_bode.png`` (data vs fit, coherence shaded, the fitted band marked).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import typer

from rths.cli._common import emit_json, ensure_out_dir, user_errors
from rths.errors import DataError

__all__ = ["load_frf_file", "register"]

_WEIGHTS = ("auto", "coherence", "none")


def _pick(key: str | None, names: tuple[str, ...], kind: str) -> int:
    if key is None:
        if len(names) == 1:
            return 0
        raise DataError(
            f"the file holds {len(names)} {kind}s {list(names)}",
            hint=f"choose one with --{kind} NAME (or index)",
        )
    if key in names:
        return names.index(key)
    if key.isdigit() and int(key) < len(names):
        return int(key)
    raise DataError(f"no {kind} {key!r}; the file has {list(names)}")


def _load_csv(path: Path):
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"cannot read CSV: {exc}", where=str(path)) from None
    lines = [
        (k + 1, line)
        for k, line in enumerate(text.splitlines())
        if line.strip() and not line.lstrip().startswith("#")
    ]
    if not lines:
        raise DataError("CSV file is empty", where=str(path))
    header = [h.strip().lower() for h in lines[0][1].split(",")]
    missing = [c for c in ("freq", "real", "imag") if c not in header]
    if missing:
        raise DataError(
            f"CSV header lacks column(s) {missing}; has {header}",
            where=str(path),
            hint="first non-comment row must be freq,real,imag[,coherence]",
        )
    rows = []
    for number, line in lines[1:]:
        fields = line.split(",")
        if len(fields) != len(header):
            raise DataError(
                f"line {number} has {len(fields)} fields, the header has {len(header)}",
                where=str(path),
            )
        try:
            rows.append([float(v) for v in fields])
        except ValueError:
            raise DataError(
                f"line {number} is not numeric: {line[:60]!r}", where=str(path)
            ) from None
    if not rows:
        raise DataError("CSV has a header but no data rows", where=str(path))
    table = np.asarray(rows)
    col = {name: table[:, k] for k, name in enumerate(header)}
    freq = col["freq"]
    shape = (freq.size, 1, 1)
    H = (col["real"] + 1j * col["imag"]).reshape(shape)
    coh = col["coherence"].reshape(shape) if "coherence" in col else None
    return freq, H, coh, (("y", ""),), (("x", ""),)


def _load_npz(path: Path):
    try:
        data = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as exc:
        raise DataError(f"cannot read NPZ: {exc}", where=str(path)) from None
    for key in ("freq", "H"):
        if key not in data:
            raise DataError(f"NPZ lacks array {key!r}; has {list(data.keys())}", where=str(path))
    freq = np.asarray(data["freq"], dtype=float)
    H = np.asarray(data["H"])
    if H.ndim == 1:
        H = H[:, None, None]
    if H.ndim != 3 or H.shape[0] != freq.size:
        raise DataError(
            f"NPZ array H must be (n_freq,) or (n_freq, n_out, n_in) with n_freq={freq.size}, "
            f"got {H.shape}",
            where=str(path),
        )
    coh = None
    if "coherence" in data:
        coh = np.asarray(data["coherence"], dtype=float)
        if coh.size != H.size:
            raise DataError("NPZ coherence does not match H in shape", where=str(path))
        coh = coh.reshape(H.shape)

    def names(key, n, prefix):
        if key in data:
            v = [str(s) for s in np.atleast_1d(data[key])]
            if len(v) != n:
                raise DataError(f"NPZ {key} has {len(v)} entries for {n} channels")
            return v
        return [f"{prefix}{k}" for k in range(n)] if prefix else [""] * n

    n_out, n_in = H.shape[1:]
    outs = tuple(
        zip(names("output_names", n_out, "y"), names("output_units", n_out, ""), strict=True)
    )
    ins = tuple(zip(names("input_names", n_in, "x"), names("input_units", n_in, ""), strict=True))
    return freq, H.astype(complex), coh, outs, ins


def load_frf_file(path: Path):
    """Read an FRF file (UFF, CSV or NPZ; see the module docstring).

    Returns ``(freq, H (n_freq, n_out, n_in), coherence or None, outputs, inputs)`` with
    ports as ``(name, unit)`` pairs.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError("no such file", where=str(path))
    suffix = path.suffix.lower()
    if suffix in (".uff", ".unv", ".uf"):
        from rths.io.uff import read_frf

        d = read_frf(path)
        outs = tuple(zip(d.output_names, d.output_units, strict=True))
        ins = tuple(zip(d.input_names, d.input_units, strict=True))
        return d.freq, d.H, d.coherence, outs, ins
    if suffix == ".csv":
        return _load_csv(path)
    if suffix == ".npz":
        return _load_npz(path)
    raise DataError(
        f"unknown FRF file type {suffix!r}", where=str(path), hint="use .uff, .csv or .npz"
    )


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
    fig.savefig(path, dpi=120)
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
        help="Per-frequency weight: coherence, none, or auto (coherence if the file has it).",
    ),
    band: tuple[float, float] | None = typer.Option(
        None, "--band", help="Fit only LO <= f <= HI (Hz).", metavar="LO HI"
    ),
    delay: bool = typer.Option(False, "--delay", help="Fit a pure delay as well."),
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
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
) -> None:
    """Fit B(s)/A(s)·e^(−sτ) of the given orders to a measured FRF (invfreqs-like).

    CSV layout: header row freq,real,imag[,coherence] (freq in Hz), '#' comments.
    NPZ layout: arrays freq, H ((n_freq,) or (n_freq, n_out, n_in)), optional coherence,
    output_names, input_names, output_units, input_units. Writes fit.json and
    fit_bode.png (data vs fit, coherence shaded) into --out.
    """
    from rths.models.lti import Port
    from rths.signals.fitting import fit_transfer_function

    if weight not in _WEIGHTS:
        raise DataError(f"--weight must be one of {', '.join(_WEIGHTS)}, got {weight!r}")
    freq, H, coh, outs, ins = load_frf_file(frf_file)
    o = _pick(output, tuple(p[0] for p in outs), "output")
    i = _pick(input, tuple(p[0] for p in ins), "input")
    h = H[:, o, i]
    c = None if coh is None else coh[:, o, i]
    if weight == "coherence" and c is None:
        raise DataError("the file has no coherence", where=str(frf_file), hint="use --weight none")
    w = c if (weight != "none" and c is not None) else None
    out_dir = ensure_out_dir(out)
    fit = fit_transfer_function(
        freq,
        h,
        num_order,
        den_order,
        w,
        band=band,
        fit_delay=delay,
        max_delay=max_delay,
        input=Port(*ins[i]),
        output=Port(*outs[o]),
    )
    title = f"{outs[o][0]} / {ins[i][0]}: num {num_order}, den {den_order}"
    png = _bode(out_dir / "fit_bode.png", freq, h, c, fit, band, title)
    result = {
        "file": str(frf_file),
        "output": {"name": outs[o][0], "unit": outs[o][1]},
        "input": {"name": ins[i][0], "unit": ins[i][1]},
        "num_order": num_order,
        "den_order": den_order,
        "weight": "none" if w is None else "coherence",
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
        "files": {"json": str(out_dir / "fit.json"), "bode": str(png)},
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
            f"fitted {outs[o][0]}/{ins[i][0]}: poles {poles}; delay {fit.delay * 1e3:.3g} ms; "
            f"weighted error {fit.weighted_error:.3g}; wrote {out_dir / 'fit.json'}, {png}"
        )


def register(app: typer.Typer) -> None:
    app.command("fit")(fit_command)
