"""``rths stability``: will the loop be stable, and how sure is that, before anything moves?

One verdict, the one ``rths run``'s pre-run gate applies (:mod:`rths.rtloop.gate`):
``stable`` / ``marginal`` / ``unstable`` from the poles of the complete sampled loop on the
table's linear model at the test amplitude, with its growth rate (1/s), the growth band
over the model uncertainty (I/O delay ±1 sample, table gain ±0.5 dB), the loop's delay and
gain margins, and the analysis that decided. The loop at rest is reported beside it (a loop
that grows at rest but not at the test amplitude settles on a small limit cycle: a warning).
A backend without a linear model is judged on the compensator's fitted models (the output
says so).

``stability.json`` (and ``--json``) carries ``verdict``, ``growth_per_s``,
``growth_band_per_s``, ``critical_hz``, ``delay_margin_ms``, ``gain_margin_db``,
``decided_by`` and ``small_amplitude`` at the top level, the gate's whole summary
(``run_gate``: both operating points and their least-damped modes) and the other analyses
as ``evidence`` (:mod:`rths.lab.loop_check`: ``σ_max(Δ T0)`` per model, the coupling's
pure-delay margin, the sampled loop on the fitted models). ``stability.png`` plots
``σ_max(Δ T0)`` with the 0 dB robust-stability and −20 dB robust-performance lines. With
``--compensator``, exit code 2 and one line when the gate would refuse the loop.
"""

from __future__ import annotations

from pathlib import Path

import typer

from rths.cli._common import OVERWRITE_HELP, emit_json, output_folder, to_json, user_errors
from rths.progress import ProgressCallback, step

__all__ = ["register", "stability_report", "verdict_line"]

#: the verdict's keys at the top level of the summary
TOP_KEYS = (
    "verdict",
    "growth_per_s",
    "critical_hz",
    "growth_band_per_s",
    "delay_margin_ms",
    "gain_margin_db",
    "decided_by",
    "small_amplitude",
    "small_amplitude_note",
    "passed",
)


def verdict_line(gate) -> str:
    """The gate's verdict in one line, with what decided it."""
    if gate.verdict is None:
        return f"verdict: not judged ({gate.cannot_judge})"
    line = f"verdict: {gate.verdict.line()} [{gate.verdict.decided_by}]"
    narrowed = gate.narrowed_line()
    if narrowed:
        line += f"; {narrowed}"
    if gate.warning():
        line += f"; warning: {gate.warning()}"
    return line


def stability_report(
    session,
    interface_height: float,
    out_dir: Path,
    progress: ProgressCallback | None = None,
    *,
    duration_s: float | None = None,
) -> tuple[dict, object]:
    """Verdict and evidence of ``session``'s loop; writes ``stability.json`` and
    ``stability.png`` to ``out_dir``. Returns ``(summary, gate)``. ``progress`` sees the
    steps ``"stability verdict"``, ``"stability evidence"`` and ``"stability figure"``.

    The verdict is the run's gate for the configured ``[run]`` (``duration_s`` overrides its
    duration, as ``rths run --duration`` does), the run's own drive checked against the
    valves included (:meth:`rths.rtloop.session.RTHSSession.gate`)."""
    from rths.io.atomic import write_text
    from rths.lab.loop_check import loop_check
    from rths.report.stability_figures import robustness_figure

    settings = session.config.run
    if duration_s is not None:
        settings = settings.model_copy(update={"duration_s": float(duration_s)})
    with step(progress, "stability verdict"):
        gate = session.gate(settings=settings)
    with step(progress, "stability evidence"):
        evidence, freq, curves = loop_check(
            session.backend, session.system, interface_height, session.compensator,
            amplitude=gate.amplitude,
        )  # fmt: skip
    run_gate = gate.summary()
    summary = {k: run_gate.get(k) for k in TOP_KEYS}
    summary["run_gate"] = run_gate
    summary["evidence"] = evidence
    files = [str(out_dir / "stability.json")]
    if curves:
        with step(progress, "stability figure"):
            files.insert(0, str(robustness_figure(out_dir / "stability.png", freq, curves)))
    summary["files"] = files
    write_text(out_dir / "stability.json", to_json(summary) + "\n")
    return summary, gate


@user_errors
def stability_command(
    config: Path = typer.Argument(..., help="Test configuration (TOML) with an optional [lab]."),
    compensator: Path = typer.Option(None, "--compensator", help="compensator.json to check."),
    out: Path = typer.Option(..., "--out", help="Output folder."),
    overwrite: bool = typer.Option(False, "--overwrite", help=OVERWRITE_HELP),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
    backend_url: str = typer.Option(
        None, "--backend", help="Backend instead of [lab] backend: a name or udp://HOST:PORT."
    ),
) -> None:
    """One stability verdict before anything moves: stable / marginal / unstable.

    Sampled-loop poles at the test amplitude (deciding) and at rest, growth rate and band,
    delay and gain margins; σ_max(ΔT0) and the coupling's delay margin as evidence. It is
    the verdict `rths run` gates on; exit 2 when a compensator is given and the gate would
    refuse it.
    """
    from rths.cli._progress import ProgressDisplay
    from rths.errors import DataError, StabilityError
    from rths.io.config import load_config
    from rths.rtloop.session import RTHSSession
    from rths.transfer.compensation import Compensator

    comp = None
    if compensator is not None:
        try:
            comp = Compensator.load(compensator)
        except DataError as exc:
            raise DataError(exc.message, where=f"--compensator {exc.where}") from None
    cfg = load_config(config)
    folder = output_folder(out, "stability", overwrite)
    out_dir = out
    session = RTHSSession(cfg, compensator=comp, backend_url=backend_url)
    with session, ProgressDisplay(enabled=not as_json) as progress:
        folder.claim()
        summary, gate = stability_report(
            session, session.backend.interface_height, out_dir, progress
        )
    if as_json:
        emit_json(summary)
    else:
        typer.echo(verdict_line(gate))
        if gate.drive_warning():
            typer.echo(f"warning: {gate.drive_warning()}", err=True)
        rest = summary["run_gate"].get("at_rest")
        if rest:
            typer.echo(
                f"  at rest: {rest['verdict']}, growth {rest['growth_per_s']:+.3f}/s at "
                f"{rest['critical_hz']:.2f} Hz"
            )
        ev = summary["evidence"]
        for name, r in ev["robustness"].items():
            typer.echo(f"  σ_max(ΔT0), {name}: peak {r['peak_db']:.1f} dB at {r['peak_hz']:.2f} Hz")
        dm = ev["coupling_delay_margin"]
        typer.echo(
            f"  coupling P N: pure-delay margin {dm['delay_margin_ms']:.2f} ms at "
            f"{dm['critical_hz']:.2f} Hz"
        )
        if "sampled_loop_fitted" in ev:
            s = ev["sampled_loop_fitted"]
            typer.echo(
                f"  sampled loop on the fitted models: {s['verdict']}, growth "
                f"{s['growth_per_s']:+.3f}/s at {s['critical_hz']:.2f} Hz"
            )
        typer.echo(f"pre-run gate of rths run: {'passes' if gate.passed else 'REFUSES'}")
    if comp is not None and not gate.passed:
        folder.set_outcome("finished", 2)  # the analysis is complete; its verdict refuses
        raise StabilityError(
            gate.reason(),
            where=str(compensator),
            hint="do not run this test; redesign the compensator",
        )


def register(app: typer.Typer) -> None:
    app.command("stability")(stability_command)
