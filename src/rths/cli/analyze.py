"""``rths analyze``: plan a test — coupled vs TPHS vs Darby, f_E, delay sensitivity."""

from __future__ import annotations

from pathlib import Path

import typer

from rths.cli._common import OVERWRITE_HELP, emit_json, output_folder, user_errors
from rths.progress import step

__all__ = ["print_plan_summary", "register"]


def print_plan_summary(summary: dict) -> None:
    """Human-readable table of a planning summary (rich)."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"{summary['name']}: coupled modes (total lateral ground force)")
    table.add_column("mode")
    table.add_column("f (Hz)", justify="right")
    table.add_column("ζ", justify="right")
    table.add_column("Darby error (dB)", justify="right")
    for mode, err in zip(summary["coupled_modes"], summary["darby_error_db_at_modes"], strict=True):
        table.add_row(
            mode["shape"], f"{mode['f_hz']:.3f}", f"{mode['damping_ratio']:.3f}", f"{err:+.1f}"
        )
    console = Console(stderr=True)
    console.print(table)
    fe = summary["fe_sdof"]
    console.print(
        f"TPHS vs assembled: max relative error {summary['tphs_vs_coupled_max_rel_err']:.2e}; "
        f"f_E (SDOF {fe['f1_hz']:.2f}/{fe['f2_hz']:.2f} Hz, μ={fe['mass_ratio']:.2f}) = "
        f"{fe['fe_hz']:.2f} Hz; Darby within {summary['tolerance_db']:g} dB above "
        f"{summary['fe_observed_hz']:.2f} Hz"
    )
    red = summary.get("support_reduction")
    if red is not None:
        line = (
            f"FE support: {red['n_dof']} DOFs → {red['modes_kept']} modes "
            f"({red['lowest_mode_hz']:.2f}–{red['highest_mode_hz']:.1f} Hz, cut-off "
            f"{red['cutoff_hz']:g} Hz, residual flexibility "
            f"{'on' if red['residual_flexibility'] else 'off'})"
        )
        err = red.get("interface_frf_error")
        if err is not None:
            lo, hi = err["band_hz"]
            line += (
                f"; interface FRF error over {lo:g}–{hi:g} Hz {100 * err['with_residual']:.3g} % "
                f"with residual flexibility, {100 * err['without_residual']:.3g} % without"
            )
        console.print(line)


@user_errors
def analyze_command(
    config: Path = typer.Argument(..., help="Test configuration (TOML)."),
    out: Path = typer.Option(..., "--out", help="Folder for figures and summary.json."),
    overwrite: bool = typer.Option(False, "--overwrite", help=OVERWRITE_HELP),
    as_json: bool = typer.Option(False, "--json", help="Print summary.json on stdout."),
) -> None:
    """Plan a test: coupled vs TPHS vs Darby, f_E, delay sensitivity.

    Writes the ground-force PSD of the coupled system vs TPHS vs Darby (modes and f_E
    marked), lateral-only coupling, TPHS with transfer-system delays, the predicted table
    motion, and summary.json.
    """
    from rths.cli._progress import ProgressDisplay
    from rths.io.config import load_config
    from rths.models.notional import notional_from_config
    from rths.report.planning import planning_report

    with ProgressDisplay(enabled=not as_json) as progress:
        with step(progress, "support model"):  # a bad config is refused before any folder
            system = notional_from_config(load_config(config))
        output_folder(out, "analyze", overwrite).claim()
        summary = planning_report(config, out, system=system, progress=progress)
    if as_json:
        emit_json(summary)
    else:
        print_plan_summary(summary)
        typer.echo(f"wrote {out / 'summary.json'} and figures")


def register(app: typer.Typer) -> None:
    app.command("analyze")(analyze_command)
