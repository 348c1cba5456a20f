"""``rths compensate``: identify → fit → design → verify → iterate on the configured backend.

Writes to ``--out``: ``compensator.json`` (reloadable with
:meth:`rths.transfer.compensation.Compensator.load`, used by ``rths identify --compensator``,
``rths stability --compensator`` and the RT loop), ``tracking.png`` (magnitude, phase and
coherence of ``x_m/x_d`` per actuator, uncompensated and compensated), ``compensator_gain.png``
(``|C|`` up to Nyquist with the limit) and ``compensation.json`` (per actuator
``max_mag_err_db`` and ``delay_ms`` over 0–20 Hz, ``hf_gain_db``, the uncompensated numbers
beside them, iterations used, ``bound_at_limit``: the best any FIR feedforward could reach at
the gain limit, see :mod:`rths.transfer.bounds`; with ``--compare-flat`` also
``flat_vs_hybrid``, see
:func:`rths.lab.compensation_run.compare_identification_drives`). The table is picked by
:func:`rths.lab.compensation_run.lab_for_test`
(lateral coupling → uniaxial table unless ``[lab] table`` says otherwise).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import typer

from rths.cli._common import emit_json, ensure_out_dir, to_json, user_errors
from rths.errors import ConfigError

__all__ = ["register"]


def _plots(run, out: Path) -> list[Path]:
    from rths.report.plotting import new_figure, save_figure

    names = run.compensator.names
    fig, ax = new_figure(3, 1, width=9, height=9, sharex=True)
    ax = ax[:, 0]
    colors = [f"C{i}" for i in range(len(names))]
    for test, style, label in ((run.uncompensated, ":", "uncomp."), (run.final, "-", "comp.")):
        f = test.freq
        sel = (f > 0) & (f <= 40)
        for i, n in enumerate(names):
            h = test.tracking[sel, i]
            kw = {"color": colors[i], "ls": style, "label": f"{n} {label}"}
            ax[0].plot(f[sel], 20 * np.log10(np.abs(h)), **kw)
            ax[1].plot(f[sel], np.degrees(np.unwrap(np.angle(h))), **kw)
            ax[2].plot(f[sel], test.coherence[sel, i], **kw)
    for a in ax[:2]:
        a.axvspan(0, 20, color="0.9", zorder=0)
    ax[0].set_ylabel("|x_m/x_d| (dB)")
    ax[1].set_ylabel("phase (deg)")
    ax[2].set_ylabel("coherence")
    ax[2].set_ylim(0, 1.05)
    ax[2].set_xlabel("frequency (Hz)")
    ax[0].legend(ncol=2, fontsize=7)
    ax[0].set_title("Tracking x_d → x_m: uncompensated (dotted) and compensated (solid)")
    paths = [save_figure(fig, out / "tracking.png")]
    fig, a = new_figure(width=8, height=4.5)
    c = run.compensator
    f = np.linspace(0.1, c.fs / 2, 2048)
    H = c.frequency_response(f)
    for i, n in enumerate(names):
        a.semilogx(f, 20 * np.log10(np.abs(H[:, i])), label=n)
    a.axhline(c.info["hf_limit_db"], color="k", ls="--", label="limit")
    a.set_xlabel("frequency (Hz)")
    a.set_ylabel("|C| (dB)")
    a.set_title("Feedforward compensator gain up to Nyquist")
    a.legend(fontsize=8)
    paths.append(save_figure(fig, out / "compensator_gain.png"))
    return paths


@user_errors
def compensate_command(
    config: Path = typer.Argument(..., help="Test configuration (TOML) with an optional [lab]."),
    out: Path = typer.Option(..., "--out", help="Output folder."),
    iterations: int = typer.Option(
        None, "--iterations", help="Maximum compensators designed [compensation]."
    ),
    hybrid: bool = typer.Option(
        None, "--hybrid/--flat", help="Drive with the TPHS-predicted spectra or flat BLWN."
    ),
    hf_limit: float = typer.Option(
        None, "--hf-limit", help="Compensator gain limit (dB) [compensation], default 40."
    ),
    cutoff: float = typer.Option(None, "--cutoff", help="Low-pass cutoff f_c (Hz)."),
    order: int = typer.Option(None, "--order", help="Fitted model order (constant numerator)."),
    feedback: float = typer.Option(None, "--feedback", help="Feedback gain K."),
    duration: float = typer.Option(None, "--duration", help="Seconds recorded per test."),
    seed: int = typer.Option(None, "--seed", help="Noise seed (default: lab.seed)."),
    compare_flat: bool = typer.Option(
        False,
        "--compare-flat",
        help="Also build a compensator from flat BLWN identification and judge both at the "
        "test's spectrum.",
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
) -> None:
    """Design and verify the transfer-system compensator (LPIC + feedback)."""
    from rths.io.config import load_config
    from rths.lab.backend import get_backend
    from rths.lab.compensation_run import (
        compare_identification_drives,
        lab_for_test,
        run_compensation,
        tracking_bounds,
    )

    cfg = load_config(config)
    c = cfg.compensation  # command-line values override the config's [compensation]
    iterations = c.iterations if iterations is None else iterations
    hybrid = c.hybrid if hybrid is None else hybrid
    hf_limit = c.hf_limit_db if hf_limit is None else hf_limit
    cutoff = c.cutoff_hz if cutoff is None else cutoff
    order = c.order if order is None else order
    feedback = c.feedback_gain if feedback is None else feedback
    duration = c.duration_s if duration is None else duration
    if iterations < 1:
        raise ConfigError("must be at least 1", where="--iterations")
    if not duration > 4:
        raise ConfigError("must be longer than 4 s", where="--duration")
    lab_cfg, system = lab_for_test(cfg, f"{config}: lab")
    out_dir = ensure_out_dir(out)
    backend = get_backend(lab_cfg.backend, config=lab_cfg, system=system)
    rng = np.random.default_rng(lab_cfg.seed if seed is None else seed)
    from rich.progress import Progress

    with Progress(transient=True, disable=as_json) as bar, backend:
        tasks: dict = {}

        def progress(stage: str, k: int, n: int) -> None:
            if stage not in tasks:
                tasks[stage] = bar.add_task(stage, total=n)
            bar.advance(tasks[stage], k)

        common = {
            "system": system,
            "geometry": backend.geometry,
            "interface_height": lab_cfg.fixture.interface_height,
            "duration": duration,
            "order": order,
            "cutoff_hz": cutoff,
            "feedback_gain": feedback,
            "hf_limit_db": hf_limit,
            "fit_weighting": c.fit_weighting,
            "spectrum_floor": c.spectrum_floor,
            "rng": rng,
            "progress": progress,
        }
        run = run_compensation(
            backend, drive="hybrid" if hybrid else "flat", iterations=iterations, **common
        )
        comparison = None
        if compare_flat:
            comparison = compare_identification_drives(backend, run, **common)
    bound = tracking_bounds(run.uncompensated, run.compensator.fs, hf_limit)
    comp_path = run.compensator.save(out_dir / "compensator.json")
    result = run.summary()
    result["drive"] = "hybrid" if hybrid else "flat"
    result["bound_at_limit"] = bound
    if comparison is not None:
        result["flat_vs_hybrid"] = comparison
    result["files"] = [str(p) for p in _plots(run, out_dir)] + [
        str(comp_path),
        str(out_dir / "compensation.json"),
    ]
    (out_dir / "compensation.json").write_text(to_json(result) + "\n", encoding="utf-8")
    if as_json:
        emit_json(result)
    else:
        for n, m in result["actuators"].items():
            where = ""
            if "test_spectrum_err_pct" in m:
                where = (
                    f"; where the test moves it {m['test_spectrum_err_pct']:.1f} % / "
                    f"{m['test_spectrum_phase_deg']:+.2f}°"
                )
            typer.echo(
                f"{n}: {m['max_mag_err_db']:.2f} dB, {m['delay_ms']:.2f} ms (uncompensated "
                f"{m['uncompensated_max_mag_err_db']:.1f} dB, {m['uncompensated_delay_ms']:.1f} "
                f"ms){where}, |C| up to Nyquist {m['hf_gain_db']:.1f} dB"
            )
        typer.echo(
            f"best any FIR feedforward reaches at {hf_limit:g} dB (from the uncompensated "
            "identification): "
            + ", ".join(f"{n} {b['max_mag_err_db']:.2f} dB" for n, b in bound.items())
        )
        if comparison is not None:
            _echo_comparison(comparison)
        typer.echo(
            f"{run.iterations} iteration(s), targets {'met' if run.met_targets else 'NOT met'};"
            f" wrote {out_dir}"
        )


def _echo_comparison(cmp: dict) -> None:
    typer.echo("at the test's spectrum (flat-built vs hybrid-built):")
    flat, hyb = cmp["flat"], cmp["hybrid"]["actuators"]
    if "refused" in flat:
        typer.echo(f"  flat-built compensator refused: {flat['refused']}")
        return
    for n, h in hyb.items():
        f = flat["actuators"][n]
        typer.echo(
            f"  {n}: flat {f['max_mag_err_db']:.2f} dB {f['delay_ms']:+.2f} ms | hybrid "
            f"{h['max_mag_err_db']:.2f} dB {h['delay_ms']:+.2f} ms"
        )
    typer.echo(f"  flat-built tracks worse on: {', '.join(cmp['worse']) or 'none'}")


def register(app: typer.Typer) -> None:
    app.command("compensate")(compensate_command)
