"""Shared helpers of the command line: error handling, JSON output, output folders."""

from __future__ import annotations

import functools
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import typer

from rths.errors import RthsError

__all__ = ["emit_json", "ensure_out_dir", "user_errors"]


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


def _jsonable(obj: Any):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def to_json(obj: Any) -> str:
    """Serialise results (numpy scalars and arrays included) to indented JSON."""
    return json.dumps(_jsonable(obj), indent=2)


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
