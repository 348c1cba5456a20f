"""``rths demo``: the RTHS procedure on the built-in virtual lab, end to end."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import typer

from rths.cli._common import ensure_out_dir, user_errors

__all__ = ["bundled_example", "register"]

CASES = {"6dof": "notional_6dof.toml", "uniaxial": "notional_uniaxial.toml"}


def bundled_example(case: str) -> Path:
    """Path of a bundled example config (``"6dof"`` or ``"uniaxial"``)."""
    from rths.errors import ConfigError

    if case not in CASES:
        raise ConfigError(f"unknown case {case!r}", where="--case", hint="use 6dof or uniaxial")
    return Path(str(resources.files("rths") / "examples" / CASES[case]))


@user_errors
def demo_command(
    case: str = typer.Option("6dof", "--case", help="Bundled example: 6dof or uniaxial."),
    out: Path = typer.Option(Path("rths-demo"), "--out", help="Output folder."),
) -> None:
    """Run the procedure on a bundled example: plan (coupled vs TPHS vs Darby, f_E, delay
    sensitivity) and write the figures and summary."""
    from rich.progress import Progress

    from rths.cli.analyze import print_plan_summary
    from rths.report.planning import planning_report

    config = bundled_example(case)
    out = ensure_out_dir(out)
    with Progress(transient=True) as progress:
        task = progress.add_task(f"planning {case}", total=1)
        summary = planning_report(config, out / "plan")
        progress.advance(task)
    print_plan_summary(summary)
    typer.echo(f"demo results in {out}/ (plan/summary.json, plan/*.png)")


def register(app: typer.Typer) -> None:
    app.command("demo")(demo_command)
