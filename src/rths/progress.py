"""The one progress protocol of long work: ``progress(stage, done, total)``.

``stage`` names the step (``"identification"``, ``"tracking test 2"``, ``"RTHS run"``);
``done`` is ABSOLUTE (work finished so far, never decreasing within a stage) and
``0 ≤ done ≤ total``; ``total`` is the stage's whole work in its own unit (samples, blocks,
tasks). A caller may report a stage several times with the same numbers; a display shows
one line per stage. The library calls it from its own thread; a callback that raises
stops only the display (the loop's clocks drop it, see :mod:`rths.rtloop.clocks`).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sized
from contextlib import contextmanager
from typing import Protocol, TypeVar

__all__ = ["ProgressCallback", "counted", "step"]

T = TypeVar("T")


class ProgressCallback(Protocol):
    """``progress(stage, done, total)``: see the module notes."""

    def __call__(self, stage: str, done: int, total: int) -> None: ...


@contextmanager
def step(progress: ProgressCallback | None, stage: str) -> Iterator[None]:
    """One indivisible piece of long work as its own stage: ``(stage, 0, 1)`` on entry and
    ``(stage, 1, 1)`` when the block finishes (nothing more when it raises).

    ``with step(progress, "support reduction"): system = reduce(...)``; ``progress=None``
    reports nothing.
    """
    if progress is not None:
        progress(stage, 0, 1)
    yield
    if progress is not None:
        progress(stage, 1, 1)


def counted(progress: ProgressCallback | None, stage: str, items: Iterable[T]) -> Iterator[T]:
    """Iterate over ``items`` (a sized collection) reporting ``(stage, k, n)`` before item
    ``k`` and ``(stage, n, n)`` after the last: ``for name in counted(progress, "design",
    names): ...``; ``progress=None`` only iterates."""
    seq = list(items) if not isinstance(items, Sized) else items
    n = len(seq)
    for k, item in enumerate(seq):
        if progress is not None:
            progress(stage, k, n)
        yield item
    if progress is not None:
        progress(stage, n, n)
