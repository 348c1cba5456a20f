"""The one progress display of the long commands: a :class:`rths.progress.ProgressCallback`
drawn with rich on stderr.

One line per stage (a spinner while it runs, description, bar, percentage, time left; an
indivisible step, :func:`rths.progress.step`, is a line whose spinner turns into a tick),
transient (cleared when the command ends), disabled by ``--json`` (stdout is then the result
alone) and when stderr is not a terminal (a log file or a pipe gets no bar). Stopping it
never fails: a terminal that went away (hang-up) leaves nothing to clear, and the command's
own outcome is what is reported.
"""

from __future__ import annotations

__all__ = ["ProgressDisplay"]


class ProgressDisplay:
    """``with ProgressDisplay(enabled=not as_json) as progress: run(..., progress=progress)``.

    ``progress(stage, done, total)`` (absolute ``done``) adds the stage's line the first
    time it is seen and moves it to ``done`` of ``total``.
    """

    def __init__(self, enabled: bool = True):
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            Progress,
            SpinnerColumn,
            TextColumn,
            TimeRemainingColumn,
        )

        console = Console(stderr=True)
        self._bar = Progress(
            SpinnerColumn(finished_text="✓"),
            TextColumn("{task.description:<28}"),
            BarColumn(),
            TextColumn("{task.percentage:>3.0f}%"),
            TimeRemainingColumn(),
            console=console,
            transient=True,
            disable=not (enabled and console.is_terminal),
        )
        self._tasks: dict[str, int] = {}

    def __enter__(self) -> ProgressDisplay:
        self._bar.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def stop(self) -> None:
        """Stop drawing; safe to call twice and after the terminal hung up."""
        try:
            self._bar.stop()
        except (OSError, ValueError):  # the terminal (or its pipe) went away: nothing to clear
            pass

    def __call__(self, stage: str, done: int, total: int) -> None:
        task = self._tasks.get(stage)
        if task is None:
            task = self._tasks[stage] = self._bar.add_task(stage, total=total)
        self._bar.update(task, completed=done, total=total)
