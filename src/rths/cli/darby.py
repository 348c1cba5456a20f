"""``rths darby``: the coupling bandwidth f_E of two SDOF stages (methods.md §2)."""

from __future__ import annotations

import typer

from rths.cli._common import emit_json, user_errors

__all__ = ["register"]


@user_errors
def darby_command(
    f1: float = typer.Option(..., "--f1", help="Equipment natural frequency on a rigid base (Hz)."),
    f2: float = typer.Option(..., "--f2", help="Support natural frequency (Hz)."),
    mass_ratio: float = typer.Option(..., "--mass-ratio", help="Mass ratio M1/M2."),
    tolerance_db: float = typer.Option(
        1.0, "--tolerance-db", help="Accepted Darby/coupled difference (dB)."
    ),
    damping: float = typer.Option(
        0.0,
        "--damping",
        help="Viscous damping ratio of both stages; > 0 uses a direct search on damped FRFs.",
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
) -> None:
    """Coupling bandwidth f_E of two SDOF stages (Darby vs coupled).

    f_E is the frequency above which the Darby estimate is within the tolerance of the
    coupled answer; fe_low the lower crossing; fe_ratio = f_E/f2.
    """
    from rths.analysis.coupling import coupling_bandwidth, coupling_bandwidth_damped

    if damping > 0:
        result = coupling_bandwidth_damped(f1, f2, mass_ratio, tolerance_db, damping)
    else:
        result = coupling_bandwidth(f1, f2, mass_ratio, tolerance_db)
    if as_json:
        emit_json(result.as_dict())
    else:
        typer.echo(
            f"f_E = {result.fe_hz:.3f} Hz (f_E/f2 = {result.fe_ratio:.3f}); "
            f"lower crossing {result.fe_low_hz:.3f} Hz; coupling matters in between "
            f"(tolerance {tolerance_db:g} dB)"
        )


def register(app: typer.Typer) -> None:
    app.command("darby")(darby_command)
