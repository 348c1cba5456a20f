"""Shared helpers of the command line: error handling, JSON output, output folders."""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import typer

from rths.errors import RthsError
from rths.io.jsonfile import to_json

__all__ = ["emit_json", "ensure_out_dir", "resonance_line", "to_json", "user_errors"]


def user_errors(func: Callable) -> Callable:
    """Turn :class:`RthsError` (a user's mistake) into one line on stderr and exit code 2."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        try:
            return func(*args, **kwargs)
        except RthsError as exc:
            typer.echo(f"error: {exc.one_line()}", err=True)
            raise typer.Exit(code=2) from None

    return wrapper


def emit_json(obj: Any) -> None:
    """Print ``obj`` as JSON on stdout."""
    sys.stdout.write(to_json(obj) + "\n")


def ensure_out_dir(path: Path) -> Path:
    """Create the output folder (and parents); an existing file there is a user error."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        from rths.errors import ConfigError

        raise ConfigError("exists and is not a folder", where=str(path))
    path.mkdir(parents=True, exist_ok=True)
    return path


def resonance_line(r: dict) -> str:
    """One resonance of a run summary as a line: reference and RTHS frequency, RTHS and
    Darby error; where the test's own coupling moves the mode by more than 1 % (a
    lateral-only test), also the run against that coupling's prediction."""
    line = (
        f"  {r['shape']:>22}: ref {r['f_ref_hz']:.3f} Hz, RTHS {r['f_rths_hz']:.3f} Hz, "
        f"{r['err_db']:+.2f} dB (Darby {r['darby_err_db']:+.1f} dB)"
    )
    f_own = r.get("f_coupling_pred_hz")
    if f_own is not None and abs(f_own - r["f_ref_hz"]) > 0.01 * r["f_ref_hz"]:
        line += (
            f"; its own coupling predicts {f_own:.3f} Hz, RTHS "
            f"{r['err_vs_coupling_pred_db']:+.2f} dB from it"
        )
    return line
