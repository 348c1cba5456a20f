"""Shared helpers of the command line: error handling, JSON output, output folders.

How a command ends (:func:`user_errors`): a user's mistake (:class:`~rths.errors.RthsError`)
is one ``error: ...`` line on stderr and exit code 2; Ctrl-C (``KeyboardInterrupt``) is one
``interrupted ...`` line and exit code 130. Warnings raised while the command works (numpy's
``RuntimeWarning`` and the like) are held back: after a refusal or an interrupt they are
dropped — the one line says what happened — and after a command that ends normally each is
printed once as a ``warning: ...`` line.

Output folders (:func:`output_folder`): every command with ``--out`` claims its folder
through :class:`rths.io.outdir.OutputFolder` — refused with one line when it holds another
run's results (unless ``--overwrite``), files rths did not write, or is held by a running
command; locked while the command runs; described by ``rths-output.json``.
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import signal
import sys
import threading
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import typer

from rths.errors import RthsError
from rths.io.jsonfile import to_json
from rths.io.outdir import MANIFEST_NAME

__all__ = [
    "INTERRUPTED_EXIT",
    "OVERWRITE_HELP",
    "emit_json",
    "ensure_out_dir",
    "output_folder",
    "resonance_line",
    "to_json",
    "user_errors",
]

#: Exit code of a command stopped by Ctrl-C (128 + SIGINT).
INTERRUPTED_EXIT = 128 + int(signal.SIGINT)
#: Help of every command's ``--overwrite``.
OVERWRITE_HELP = (
    "Replace the results of an earlier rths command in --out (never a folder holding other files)."
)


def _warning_line(w: warnings.WarningMessage) -> str:
    return f"warning: {' '.join(str(w.message).split())} ({w.category.__name__})"


@contextlib.contextmanager
def _sigint_held():
    """Ctrl-C ignored inside (main thread only): the last words of a command — its folder's
    manifest, the interrupt's line — are not cut short by a second Ctrl-C."""
    previous = None
    if threading.current_thread() is threading.main_thread():
        try:
            previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
        except (ValueError, OSError):
            previous = None
    try:
        yield
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


def _end(folders: list, state: str, code: int | None, error: str | None) -> list:
    """Close the claimed output folders of a command (:func:`output_folder`) with how it
    ended (a folder's own ``set_outcome`` wins); returns those that keep results."""
    kept = []
    with _sigint_held():
        for folder in folders:
            if folder.claimed:
                st, cd = folder.outcome if folder.outcome is not None else (state, code)
                if folder.close(st, cd, error):
                    kept.append(folder)
    return kept


def user_errors(func: Callable) -> Callable:
    """How a command ends (module notes): :class:`RthsError` → one line, exit code 2;
    Ctrl-C → one line, exit code 130; warnings held back until the command ends well.
    Output folders the command claimed are closed with the state that implies."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        folders = _context_folders()
        with warnings.catch_warnings(record=True) as caught:
            try:
                try:
                    result = func(*args, **kwargs)
                except RthsError as exc:
                    _end(folders, "failed", 2, exc.one_line())
                    typer.echo(f"error: {exc.one_line()}", err=True)
                    raise typer.Exit(code=2) from None
                except typer.Exit as exc:
                    code = exc.exit_code
                    _end(folders, "finished" if code == 0 else "failed", code, None)
                    raise
                except KeyboardInterrupt:
                    raise
                except BaseException as exc:  # a bug: the traceback follows, the folder says so
                    _end(folders, "failed", None, f"{type(exc).__name__}: {exc}")
                    raise
                _end(folders, "finished", 0, None)
            except KeyboardInterrupt:
                with _sigint_held():
                    kept = _end(folders, "interrupted", INTERRUPTED_EXIT, "interrupted (Ctrl-C)")
                    where = "".join(
                        f"; {f.given} keeps the files finished before it ({MANIFEST_NAME}: "
                        "interrupted)"
                        for f in kept
                    )
                    typer.echo(f"interrupted (Ctrl-C){where}", err=True)
                raise typer.Exit(code=INTERRUPTED_EXIT) from None
        seen = set()
        for w in caught:
            line = _warning_line(w)
            if line not in seen:
                seen.add(line)
                typer.echo(line, err=True)
        return result

    return wrapper


def emit_json(obj: Any) -> None:
    """Print ``obj`` as JSON on stdout."""
    sys.stdout.write(to_json(obj) + "\n")


def ensure_out_dir(path: Path) -> Path:
    """Create a folder (and parents); an existing file there is a user error. For folders
    inside a claimed output folder (:func:`output_folder`)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        from rths.errors import ConfigError

        raise ConfigError("exists and is not a folder", where=str(path))
    path.mkdir(parents=True, exist_ok=True)
    return path


def _click_context():
    """The running command's click context (typer's own copy of click in newer releases),
    or None outside a command."""
    for cls in typer.Context.__mro__:
        if cls.__name__ == "Context" and cls.__module__.endswith(".core"):
            try:
                module = importlib.import_module(cls.__module__[: -len("core")] + "globals")
                return module.get_current_context(silent=True)
            except (ImportError, AttributeError):
                return None
    return None


def _context_folders() -> list:
    """The list of output folders of the running command (kept in its click context, so
    that :func:`user_errors` closes them however the command ends)."""
    ctx = _click_context()
    if ctx is None:
        return []
    return ctx.meta.setdefault("rths.output_folders", [])


def output_folder(out: Path, command: str, overwrite: bool = False):
    """The command's output folder (:class:`rths.io.outdir.OutputFolder`), checked now: one
    line and exit 2 before any work when it may not be written.

    Call ``folder.claim()`` right before the work (it locks the folder and writes the
    manifest, with the command's options); :func:`user_errors` closes it when the command
    ends, with the state its ending implies (``folder.set_outcome`` says otherwise, e.g. an
    aborted test).
    """
    from rths.io.outdir import OutputFolder

    ctx = _click_context()
    options = dict(ctx.params) if ctx is not None else {}
    folder = OutputFolder(out, command, overwrite=overwrite, options=options)
    folder.check()
    _context_folders().append(folder)
    return folder


def resonance_line(r: dict) -> str:
    """One resonance of a run summary as a line: reference and RTHS frequency and, when
    the summary has it, the judged frequency error with its reading and σ
    (:func:`rths.report.run_report.frequency_error_text`), RTHS and Darby error; where the
    test's own coupling moves the mode by more than 1 % (a lateral-only test), also the run
    against that coupling's prediction."""
    from rths.report.run_report import frequency_error_text

    f_err = frequency_error_text(r)
    line = (
        f"  {r['shape']:>22}: ref {r['f_ref_hz']:.3f} Hz, RTHS {r['f_rths_hz']:.3f} Hz"
        f"{f' ({f_err})' if f_err else ''}, "
        f"{r['err_db']:+.2f} dB (Darby {r['darby_err_db']:+.1f} dB)"
    )
    f_own = r.get("f_coupling_pred_hz")
    f_ref = r.get("f_ref_line_hz", r["f_ref_hz"])  # the coupling's peak is read by the line
    if f_own is not None and abs(f_own - f_ref) > 0.01 * f_ref:
        line += (
            f"; its own coupling predicts {f_own:.3f} Hz, RTHS "
            f"{r['err_vs_coupling_pred_db']:+.2f} dB from it"
        )
    return line
