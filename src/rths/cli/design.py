"""``rths design``: a compensator from measured data, without a backend.

::

    rths design FRF_FILE --fs HZ [--band LO HI] [--target-psd FILE | --target-rms M]
                [--previous COMPENSATOR --records FILE] [--config TEST.toml]
                [--order N] [--cutoff HZ] [--feedback K] [--above-band-max R]
                [--hf-limit DB] [--lvdt-noise M] [--desired-noise M] [--names X1,X2,...]
                --out DIR [--json]

FRF_FILE is what ``rths fit`` reads (:func:`rths.cli.fit.load_frf_file`: UFF 58, NPZ, CSV):
command → LVDT per actuator, one SISO FRF or a square matrix whose diagonal pairs each
actuator's LVDT with its own command. The design (:mod:`rths.transfer.design`) fits and
designs with one cutoff, choosing order and cutoff by the tracking they predict at the
test's spectrum — white over ``--band`` at ``--target-rms`` unless ``--target-psd`` gives
one, the TPHS-predicted motion with ``--config`` — under the high-frequency policy.
Defaults are those of ``[compensation]`` (:class:`rths.io.config.CompensationConfig`, from
``--config`` when given); every option is validated by the rules of the field it overrides.

Noise floors (white up to Nyquist): the ``[lab]`` converters of ``--config`` or the
default converters, the LVDT's replaced by ``--lvdt-noise`` (RMS, m); ``--desired-noise``
adds a white floor to the desired displacement (with ``--config``, the force-sensor noise
through the numerical substructure is added instead).

``--previous C --records FILE`` is the appendix-B step from a compensated test: the plant
is recovered from the records by dividing ``C`` out
(:func:`rths.transfer.iteration.plant_from_records`) and replaces the FRF file's inside the
fitting band (outside it, where a test drive has no content, the FRF file's plant is kept
for the above-band prediction); the new compensator replaces ``C``. An actuator the test
hardly moves (band-mean coherence of ``x_d → x_m`` below 0.5: Y1 of a test excited along
x) keeps the FRF file's plant; ``design.json`` lists both (``records_plant``,
``records_too_little_motion``). Records: a ``run.h5``
(channels ``xd_<name>`` and ``lvdt_<name>``, the steady part where ``ramp`` is 1) or any
other file ``rths frf`` reads (MAT, CSV, HDF5, UFF 58, through :mod:`rths.io.timeseries`,
with the same checks), or an NPZ file, with channels ``xd_<name>``, ``lvdt_<name>`` and
optionally ``fs``.

Target PSD files: CSV with a header ``freq,psd`` or ``freq,<name>,…`` (one column per
actuator, m²/Hz, ``#`` comments), NPZ with ``freq`` and ``psd`` (``(m,)`` or
``(m, n_act)``), or UFF auto spectra (:func:`rths.io.uff.read_spectra`, matched by name).

Writes ``compensator.json`` (what ``rths run --compensator`` loads), ``design.json`` (per
actuator the chosen order and cutoff, predicted tracking error, equivalent delay, gain up
to Nyquist, J2 and above-band ratios; the candidates evaluated; the inputs) and
``design.png`` (predicted tracking, compensator gain and above-band spectra).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import typer

from rths.cli._common import OVERWRITE_HELP, emit_json, output_folder, user_errors
from rths.errors import ConfigError, DataError

__all__ = ["RECORDS_MIN_COHERENCE", "load_target_psd", "load_tracking_records", "register"]

#: band-mean coherence of x_d → x_m below which an actuator's records give no plant
RECORDS_MIN_COHERENCE = 0.5


def _actuators(H, coh, outs, ins, names_option: str | None, where: str):
    """``(names, A (n, n_act), coherence (n, n_act) or None)`` from an FRF file's matrix."""
    n_out, n_in = H.shape[1:]
    if n_out != n_in:
        raise DataError(
            f"the FRF is {n_out}×{n_in}; a design needs one response per actuator command",
            where=where,
            hint="give a SISO FRF or a square matrix (actuator i's LVDT over its command)",
        )
    idx = np.arange(n_out)
    A = H[:, idx, idx]
    c = None if coh is None else coh[:, idx, idx]
    names = [o[0] for o in outs]
    if names_option is not None:
        names = [s.strip() for s in names_option.split(",") if s.strip()]
        if len(names) != n_out or len(set(names)) != n_out:
            raise ConfigError(
                f"needs {n_out} distinct actuator names, got {names_option!r}", where="--names"
            )
    elif len(set(names)) != n_out or any(not n for n in names):
        raise DataError("the FRF's output names are not distinct", where=where,
                        hint="name the actuators with --names X1,X2,...")  # fmt: skip
    return tuple(names), A, c


def load_target_psd(path: Path, names) -> tuple[np.ndarray, np.ndarray, str]:
    """A target PSD file (module notes) → ``(freq, psd (m, 1 or n_act), description)``."""
    path = Path(path)
    if not path.is_file():
        raise DataError("no such file", where=str(path))
    suffix = path.suffix.lower()
    if suffix == ".npz":
        try:
            d = np.load(path, allow_pickle=False)
            f, p = np.asarray(d["freq"], float), np.asarray(d["psd"], float)
        except (KeyError, ValueError, OSError) as exc:
            raise DataError(f"cannot read freq and psd from NPZ: {exc}", where=str(path)) from None
    elif suffix == ".csv":
        try:
            lines = [
                ln for ln in path.read_text(encoding="utf-8").splitlines()
                if ln.strip() and not ln.lstrip().startswith("#")
            ]  # fmt: skip
            header = [h.strip() for h in lines[0].split(",")]
            rows = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])
        except (OSError, UnicodeDecodeError, ValueError, IndexError) as exc:
            raise DataError(f"cannot read the target PSD CSV: {exc}", where=str(path)) from None
        if header[0].lower() != "freq" or rows.ndim != 2 or rows.shape[1] != len(header):
            raise DataError("the CSV needs a header freq,psd or freq,<name>,... and rows of "
                            "as many numbers", where=str(path))  # fmt: skip
        f, cols = rows[:, 0], header[1:]
        if cols == ["psd"]:
            p = rows[:, 1]
        else:
            missing = [n for n in names if n not in cols]
            if missing:
                raise DataError(f"no column for {missing}; has {cols}", where=str(path))
            p = rows[:, [1 + cols.index(n) for n in names]]
    elif suffix in (".uff", ".unv", ".uf"):
        from rths.io.uff import read_spectra

        s = read_spectra(path)
        missing = [n for n in names if n not in s.names]
        if len(s.names) == 1:
            f, p = s.freq, s.psd[:, 0]
        elif missing:
            raise DataError(f"no spectrum for {missing}; has {list(s.names)}", where=str(path))
        else:
            f, p = s.freq, s.psd[:, [s.names.index(n) for n in names]]
    else:
        raise DataError(f"unknown target PSD file type {suffix!r}", where=str(path),
                        hint="use .csv, .npz or .uff")  # fmt: skip
    return f, p, f"target PSD {path.name}"


def load_tracking_records(path: Path, names, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """``(x_d, x_m)`` ``(n, n_act)`` of a compensated test at ``fs`` (module notes).

    Every format ``rths frf`` reads (:func:`rths.io.timeseries.read_time_records`: MAT,
    CSV, HDF5, run records, UFF 58), channels ``xd_<name>`` and ``lvdt_<name>``; a file
    without a sample rate is taken at ``fs``, one with another rate is refused. Of a run
    record only the steady part (``ramp`` 1) is used. NPZ arrays are read as well.
    """
    from rths.io.timeseries import read_time_records

    path = Path(path)
    if not path.is_file():
        raise DataError("no such file", where=str(path))
    channels = [f"xd_{n}" for n in names] + [f"lvdt_{n}" for n in names]
    n_act = len(names)
    if path.suffix.lower() == ".npz":
        xd, xm = _npz_tracking_records(path, channels, fs)
    else:
        rec = read_time_records(path, channels, fs=fs)
        xd, xm = rec.x[:, :n_act], rec.x[:, n_act:]
        if rec.format == "rths run record":
            keep = read_time_records(path, ["ramp"], fs=fs).x[:, 0] >= 1.0 - 1e-12
            xd, xm = xd[keep], xm[keep]
    if xd.shape[0] == 0:
        raise DataError("the records hold no steady samples", where=str(path))
    return xd, xm


def _npz_tracking_records(path: Path, channels, fs: float) -> tuple[np.ndarray, np.ndarray]:
    try:
        data = dict(np.load(path, allow_pickle=False))
    except (ValueError, OSError) as exc:
        raise DataError(f"cannot read NPZ file: {exc}", where=str(path)) from None
    if "fs" in data and abs(float(np.squeeze(data["fs"])) - fs) > 1e-9 * fs:
        raise DataError(f"the records are at {float(np.squeeze(data['fs'])):g} Hz, the "
                        f"design at {fs:g} Hz", where=str(path))  # fmt: skip
    missing = [c for c in channels if c not in data]
    if missing:
        raise DataError(f"no array {missing[0]!r} in the records", where=str(path),
                        hint="arrays xd_<name> and lvdt_<name> per actuator")  # fmt: skip
    cols = [np.asarray(data[c], float).ravel() for c in channels]
    if len({c.size for c in cols}) != 1:
        raise DataError("the record arrays have different lengths", where=str(path))
    x = np.column_stack(cols)
    if not np.all(np.isfinite(x)):
        raise DataError("the records have non-finite samples", where=str(path))
    n = len(channels) // 2
    return x[:, :n], x[:, n:]


def _tphs_spectrum(lab_cfg, system, freq, acts, floors, where: str):
    """The test's TPHS-predicted motion (bin-averaged) plus the force-sensor noise the
    numerical substructure passes into it, on ``freq``."""
    from rths.lab.virtual import build_geometry
    from rths.transfer.design import DesignSpectrum
    from rths.transfer.iteration import bin_averaged_drive_psd, desired_noise_psd

    geometry = build_geometry(lab_cfg)
    if tuple(geometry.names) != tuple(acts):
        raise DataError(f"the FRF's actuators {list(acts)} are not the config's table "
                        f"{list(geometry.names)}", where=where,
                        hint="name them with --names")  # fmt: skip
    h = lab_cfg.fixture.interface_height
    df = float(freq[1] - freq[0])
    desired = bin_averaged_drive_psd(system, geometry, h, freq)
    desired = desired + desired_noise_psd(system, geometry, h, np.maximum(freq, 1e-6 * df),
                                          floors.force)  # fmt: skip
    return DesignSpectrum(freq, desired, floors, "the test's TPHS-predicted motion + "
                          "force-sensor noise through the numerical substructure")  # fmt: skip


def _white_psd(rms: float, fs: float) -> float:
    return 2.0 * float(rms) ** 2 / fs


def _figure(design, freq, plant, out: Path) -> Path:
    from rths.report.plotting import new_figure, save_figure
    from rths.transfer.above_band import loop_spectra

    spec, opt = design.spectrum, design.options
    lo, hi = opt.band
    fig, ax = new_figure(2, 2, width=11, height=7.5)
    sel = (freq > 0) & (freq <= 2 * hi)
    pos = freq > 0
    for i, (name, choice) in enumerate(design.choices.items()):
        c = choice.chosen
        C = c.feedforward.frequency_response(freq)
        K = opt.feedback_gain
        A = plant[:, i]
        T = A * (C + K) / (1 + A * K)
        col = f"C{i}"
        ax[0, 0].plot(freq[sel], 20 * np.log10(np.abs(T[sel])), col, label=name)
        ax[0, 1].plot(freq[sel], np.degrees(np.angle(T[sel])), col, label=name)
        ax[1, 0].semilogx(freq[pos], 20 * np.log10(np.abs(C[pos])), col,
                          label=f"{name}: n={c.order}, f_c={c.cutoff_hz:.0f} Hz")  # fmt: skip
        g_uu, g_mm = loop_spectra(A, C, K, spec.desired[:, i], spec.noise)
        ax[1, 1].semilogy(freq[pos], g_uu[pos], col, lw=0.9,
                          label=f"{name} command ({100 * c.command_ratio:.1f} %)")  # fmt: skip
        ax[1, 1].semilogy(freq[pos], g_mm[pos], col, ls=":", lw=0.9,
                          label=f"{name} displacement ({100 * c.lvdt_ratio:.1f} %)")  # fmt: skip
    for a in (ax[0, 0], ax[0, 1]):
        a.axvspan(lo, hi, color="0.92", zorder=0)
        a.set_xlabel("frequency (Hz)")
    ax[0, 0].set_ylabel("predicted |x_m/x_d| (dB)")
    ax[0, 1].set_ylabel("predicted phase (deg)")
    ax[0, 0].legend(fontsize=7)
    ax[0, 0].set_title("Predicted tracking on the measured plant")
    ax[1, 0].set(xlabel="frequency (Hz)", ylabel="|C| (dB)", title="Feedforward gain up to Nyquist")
    if opt.policy.hf_limit_db is not None:
        ax[1, 0].axhline(opt.policy.hf_limit_db, color="k", ls="--", label="cap")
    ax[1, 0].legend(fontsize=7)
    ax[1, 1].axvline(hi, color="k", lw=0.8)
    ax[1, 1].set(xlabel="frequency (Hz)", ylabel="PSD (m²/Hz)",
                 title=f"Predicted spectra; above-band RMS ≤ {100 * opt.policy.max_ratio:g} % "
                 "of in-band")  # fmt: skip
    ax[1, 1].legend(fontsize=6, ncol=2)
    return save_figure(fig, out / "design.png")


@user_errors
def design_command(
    frf_file: Path = typer.Argument(
        ..., help="Measured command → LVDT FRF (.uff, .npz or .csv, as rths fit reads)."
    ),
    fs: float = typer.Option(..., "--fs", help="Loop rate the compensator runs at (Hz)."),
    band: tuple[float, float] = typer.Option(
        None,
        "--band",
        metavar="LO HI",
        help="Band to track (Hz); default 0.5 20, with --config where the test moves.",
    ),
    target_psd: Path = typer.Option(
        None, "--target-psd", help="PSD of the desired displacements (.csv, .npz, .uff)."
    ),
    target_rms: float = typer.Option(
        None, "--target-rms", help="RMS (m) of the white target over the band; default 0.02 in."
    ),
    previous: Path = typer.Option(
        None, "--previous", help="Compensator in the loop of the --records test (App. B)."
    ),
    records: Path = typer.Option(
        None,
        "--records",
        help="Records of a compensated test (run.h5, .mat, .csv, .h5, .uff or .npz).",
    ),
    config: Path = typer.Option(
        None,
        "--config",
        help="Test config: its compensation defaults, lab converters and TPHS-predicted motion.",
    ),
    order: int = typer.Option(None, "--order", help="Fit order; default chosen."),
    cutoff: float = typer.Option(None, "--cutoff", help="Low-pass cutoff (Hz); default chosen."),
    feedback: float = typer.Option(None, "--feedback", help="Feedback gain K."),
    above_band_max: float = typer.Option(
        None, "--above-band-max", help="Largest above-band over in-band RMS (0.1 = 10 %)."
    ),
    hf_limit: float = typer.Option(
        None, "--hf-limit", help="Optional cap on the gain up to Nyquist (dB)."
    ),
    lvdt_noise: float = typer.Option(
        None, "--lvdt-noise", help="LVDT noise floor, RMS up to Nyquist (m)."
    ),
    desired_noise: float = typer.Option(
        None, "--desired-noise", help="Noise floor of the desired displacement, RMS (m)."
    ),
    names: str = typer.Option(None, "--names", help="Actuator names, comma-separated."),
    out: Path = typer.Option(..., "--out", help="Output folder."),
    overwrite: bool = typer.Option(False, "--overwrite", help=OVERWRITE_HELP),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
) -> None:
    """Design the compensator (fit → LPIC feedforward + feedback) from a measured FRF.

    Order and low-pass cutoff are chosen per actuator by the tracking they predict at the
    test's spectrum, under the high-frequency policy; prints per actuator the predicted
    tracking error, equivalent delay, gain up to Nyquist, J2 and above-band ratios.
    """
    from rths.cli._progress import ProgressDisplay
    from rths.cli.compensate import predicted_line, settings_with_options
    from rths.cli.fit import load_frf_file
    from rths.io.config import CompensationConfig, TestSettings
    from rths.io.config_lab import ConvertersConfig, IdentificationConfig
    from rths.io.jsonfile import write_json
    from rths.progress import step
    from rths.transfer.above_band import NoiseFloors
    from rths.transfer.compensation import Compensator
    from rths.transfer.design import (
        DesignOptions,
        DesignSpectrum,
        design_from_plants,
        to_design_grid,
    )

    if not (np.isfinite(fs) and fs > 0):
        raise ConfigError(f"must be positive, got {fs}", where="--fs")
    if (previous is None) != (records is None):
        raise ConfigError("--previous and --records go together (the appendix-B step)",
                          where="--previous" if previous is not None else "--records")  # fmt: skip
    for flag, value, strict in (("--target-rms", target_rms, True),
                                ("--lvdt-noise", lvdt_noise, False),
                                ("--desired-noise", desired_noise, False)):  # fmt: skip
        if value is not None and not (np.isfinite(value) and (value > 0 if strict else value >= 0)):
            raise ConfigError(f"must be {'positive' if strict else '≥ 0'}, got {value}", where=flag)
    if target_psd is not None and target_rms is not None:
        raise ConfigError("give --target-psd or --target-rms, not both", where="--target-rms")
    folder = output_folder(out, "design", overwrite)
    cfg = lab_cfg = system = None
    base = CompensationConfig()
    if config is not None:
        from rths.io.config import load_config
        from rths.lab.configured import lab_for_test

        cfg = load_config(config)
        base = cfg.compensation
        lab_cfg, system = lab_for_test(cfg, f"{config}: lab")
    settings = settings_with_options(
        base,
        {
            "order": ("--order", order),
            "cutoff_hz": ("--cutoff", cutoff),
            "feedback_gain": ("--feedback", feedback),
            "max_above_band_ratio": ("--above-band-max", above_band_max),
            "hf_limit_db": ("--hf-limit", hf_limit),
        },
    )
    if band is None:
        if cfg is not None:
            from rths.transfer.above_band import tracking_band

            band = tracking_band(system)
        else:
            band = TestSettings().band_hz
    lo, hi = map(float, band)
    if not (0 <= lo < hi < fs / 2):
        raise ConfigError(f"needs 0 ≤ LO < HI < fs/2 = {fs / 2:g} Hz, got {lo:g} {hi:g}",
                          where="--band")  # fmt: skip

    f0, H, coh, outs, ins = load_frf_file(frf_file)
    acts, A0, c0 = _actuators(H, coh, outs, ins, names, str(frf_file))
    n_act = len(acts)
    cols = [to_design_grid(f0, A0[:, i], None if c0 is None else c0[:, i], fs)
            for i in range(n_act)]  # fmt: skip
    freq = cols[0][0]
    plant = np.column_stack([c[1] for c in cols])
    weight = np.column_stack([c[2] for c in cols])
    facts: dict = {"frf_file": str(frf_file), "actuators": list(acts)}

    options = DesignOptions.from_settings(settings, (lo, hi))
    if previous is not None:
        from rths.transfer.iteration import plant_from_records

        prev = Compensator.load(previous)
        if prev.names != acts:
            raise DataError(f"the compensator is for {list(prev.names)}, the FRF for "
                            f"{list(acts)}", where=str(previous))  # fmt: skip
        if abs(prev.fs - fs) > 1e-9 * fs:
            raise DataError(f"the compensator runs at {prev.fs:g} Hz, --fs is {fs:g}",
                            where=str(previous))  # fmt: skip
        xd, xm = load_tracking_records(records, acts, fs)
        A_rec, c_rec = plant_from_records(xd, xm, fs, prev, freq)
        fit_lo, fit_hi = options.fit_band
        inside = (freq >= fit_lo) & (freq <= fit_hi)
        band = (freq >= lo) & (freq <= hi)
        used, unmoved = [], {}
        for i, n in enumerate(acts):
            mean_coh = float(np.mean(c_rec[band, i]))
            if mean_coh < RECORDS_MIN_COHERENCE:  # the test hardly moves it: keep the FRF's
                unmoved[n] = mean_coh
                continue
            plant[inside, i] = A_rec[inside, i]
            weight[inside, i] = c_rec[inside, i]
            used.append(n)
        facts.update(previous=str(previous), records=str(records),
                     records_samples=int(xd.shape[0]), records_plant=used,
                     records_too_little_motion=unmoved)  # fmt: skip

    converters = lab_cfg.converters if lab_cfg is not None else ConvertersConfig()
    floors = NoiseFloors.from_converters(converters, fs)
    source = "[lab] converters" if lab_cfg is not None else "default converters"
    if lvdt_noise is not None:
        floors = NoiseFloors(_white_psd(lvdt_noise, fs), floors.command, floors.force,
                             "--lvdt-noise")  # fmt: skip
    else:
        floors = NoiseFloors(floors.lvdt, floors.command, floors.force, source)
    if target_psd is not None:
        pf, pp, desc = load_target_psd(target_psd, acts)
        spectrum = DesignSpectrum.from_psd(freq, pf, pp, n_act, floors, desc)
    elif cfg is not None and target_rms is None:
        spectrum = _tphs_spectrum(lab_cfg, system, freq, acts, floors, str(frf_file))
    else:
        rms = IdentificationConfig().rms if target_rms is None else float(target_rms)
        spectrum = DesignSpectrum.white(freq, (lo, hi), rms, n_act, floors)
    if desired_noise is not None and desired_noise > 0:
        extra = np.full(spectrum.desired.shape, _white_psd(desired_noise, fs))
        spectrum = spectrum.with_noise(extra, f"a {desired_noise:.3g} m RMS desired-noise floor")

    spectrum = spectrum.with_floor(settings.spectrum_floor)
    with ProgressDisplay(enabled=not as_json) as progress:
        design = design_from_plants(
            freq, plant, weight, acts, fs, spectrum, options,
            info={"source": "rths design", **facts}, coherence=None if c0 is None else weight,
            progress=progress,
        )  # fmt: skip
        folder.claim()
        out_dir = out
        comp_path = design.compensator.save(out_dir / "compensator.json")
        with step(progress, "figure"):
            png = _figure(design, freq, plant, out_dir)
    result = {
        **design.summary(),
        "fs": fs,
        "band_hz": [lo, hi],
        "inputs": facts,
        "candidates": {n: [c.summary() for c in ch.candidates] for n, ch in design.choices.items()},
        "files": [str(comp_path), str(out_dir / "design.json"), str(png)],
    }
    write_json(result, out_dir / "design.json")
    if as_json:
        emit_json({k: v for k, v in result.items() if k != "candidates"})
        return
    for n, p in result["actuators"].items():
        typer.echo(predicted_line(n, p, settings.max_above_band_ratio)
                   + f", |C| up to Nyquist {p['hf_gain_db']:.1f} dB")  # fmt: skip
    typer.echo(f"design spectrum: {design.spectrum.description}; wrote {out_dir}")


def register(app: typer.Typer) -> None:
    app.command("design")(design_command)
