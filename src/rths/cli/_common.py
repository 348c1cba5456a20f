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

__all__ = ["emit_json", "ensure_out_dir", "to_json", "user_errors"]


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
