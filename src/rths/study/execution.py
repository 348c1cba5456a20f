"""Running a study's tasks: in this process, on a local Dask cluster, or on a given one.

A task is a module-level function ``fn(shared, payload) -> list of rows``: ``shared`` is
what every task needs (the config mapping, the compensator, options), sent to a cluster
once; ``payload`` is the task's own input (its variants, seeds). Functions and inputs are
plain picklable data, so a task gives the same rows wherever it runs. A task function turns
its own errors into rows (``status`` ``"failed"`` with the reason); an error outside it — a
worker that died, a lost connection — makes its rows ``"lost"`` (run again on restart).
Rows are handed to ``on_rows`` as each task finishes.

Dask
----
Without a scheduler address a local cluster is started: one single-threaded worker
process per core (``workers`` to choose), on loopback, its dashboard on a free port.
Workers may start processes of their own (an RTHS run's recorder does): local workers are
not daemonic, and a task running in a daemonic worker of another cluster lifts that flag
while it runs. With
``scheduler="tcp://HOST:PORT"`` the cluster must be reachable and its workers able to
import this version of rths; every worker count is then the cluster's own. A study with no
worker for ``worker_timeout`` seconds stops, keeping what it finished.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import re
import socket
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

from rths.errors import BackendError, ConfigError
from rths.progress import ProgressCallback

__all__ = [
    "Counts",
    "StudyTask",
    "check_scheduler_address",
    "children_allowed",
    "report_counts",
    "run_in_process",
    "run_on_dask",
]


@dataclass(frozen=True)
class StudyTask:
    """One unit of work: the rows it yields (``keys`` and grid ``indices``) and its input."""

    keys: tuple[str, ...]
    indices: tuple[int, ...]
    payload: object


@dataclass
class Counts:
    """Progress of a study: rows ``done`` (finished, failed included), ``failed`` (failed,
    aborted, refused or lost), tasks ``running`` now, of ``total`` rows."""

    total: int
    done: int = 0
    failed: int = 0
    running: int = 0
    resumed: int = 0


Rows = list[dict]
OnRows = Callable[[StudyTask, Rows, dict], None]


def report_counts(progress: ProgressCallback | None, counts: Counts) -> None:
    """``counts`` through the one progress protocol (:mod:`rths.progress`):
    ``("study rows", done, total)`` and, once a row has failed, ``("failed rows", failed,
    total)``; both only grow. Nothing when ``progress`` is ``None``."""
    if progress is None:
        return
    progress("study rows", counts.done, counts.total)
    if counts.failed:
        progress("failed rows", counts.failed, counts.total)


def _lost(task: StudyTask, reason: str) -> Rows:
    return [
        {"index": i, "key": k, "status": "lost", "reason": reason}
        for k, i in zip(task.keys, task.indices, strict=True)
    ]


def _count(counts: Counts, rows: Rows) -> None:
    counts.done += len(rows)
    counts.failed += sum(r.get("status") != "ok" for r in rows)


def run_in_process(
    fn: Callable[[dict, object], Rows],
    shared: dict,
    tasks: Sequence[StudyTask],
    on_rows: OnRows,
    counts: Counts,
    progress: ProgressCallback | None = None,
) -> None:
    """Run the tasks one after the other in this process."""
    for task in tasks:
        counts.running = 1
        t0 = time.perf_counter()
        try:
            rows = fn(shared, task.payload)
        except Exception as exc:  # a bug in a task function: a row, not a crashed study
            rows = _lost(task, f"{type(exc).__name__}: {exc}")
        counts.running = 0
        _count(counts, rows)
        on_rows(task, rows, {"wall_s": time.perf_counter() - t0, "worker": "local"})
        report_counts(progress, counts)


_ADDRESS = re.compile(r"^(?P<scheme>tcp|tls)://(?P<host>\[[^\]]+\]|[^:/\[\]]+):(?P<port>\d+)/?$")


def check_scheduler_address(address: str, timeout: float = 5.0) -> None:
    """A reachable ``tcp://HOST:PORT`` (or ``tls://``), else one clear :class:`ConfigError`."""
    where = f"--scheduler {address}"
    m = _ADDRESS.match(address.strip())
    if not m:
        raise ConfigError("not a scheduler address", where=where, hint="tcp://HOST:PORT")
    host, port = m.group("host").strip("[]"), int(m.group("port"))
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise ConfigError(
            f"cannot reach the Dask scheduler ({reason})",
            where=where,
            hint="start one with 'dask scheduler', or leave --scheduler out for a local cluster",
        ) from None


def _same(x):
    return x


def _timed(fn, shared, payload) -> tuple[Rows, float, str]:
    """A task on a worker: its rows, how long it took there, and where it ran."""
    t0 = time.perf_counter()
    rows = fn(shared, payload)
    return rows, time.perf_counter() - t0, f"{socket.gethostname()}:{os.getpid()}"


def _rths_version() -> str:
    import rths

    return rths.__version__


@contextlib.contextmanager
def _client(scheduler: str | None, workers: int | None, connect_timeout: float) -> Iterator:
    import logging

    try:
        import dask
        from distributed import Client, LocalCluster
    except ImportError:
        raise ConfigError(
            "running study tasks on Dask needs dask.distributed",
            where="--scheduler" if scheduler else "rths study",
            hint="pip install 'rths[study]'",
        ) from None

    if scheduler is not None:
        check_scheduler_address(scheduler)
        try:
            client = Client(scheduler, timeout=connect_timeout)
        except (OSError, TimeoutError) as exc:
            raise ConfigError(
                f"cannot connect to the Dask scheduler ({exc})", where=f"--scheduler {scheduler}"
            ) from None
        with client:
            yield client
        return
    n = workers or os.cpu_count() or 1
    with dask.config.set({"distributed.worker.daemon": False}):
        cluster = LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=":0",  # its HTTP server on a free port: no clash
            silence_logs=logging.ERROR,
        )
    with cluster, Client(cluster) as client:
        yield client


def _check_workers(client, scheduler: str | None) -> None:
    """Workers that cannot import rths (or run another version) would only lose rows."""
    import rths

    try:
        versions = client.run(_rths_version)
    except Exception as exc:
        raise ConfigError(
            f"the cluster's workers cannot run rths tasks ({type(exc).__name__}: {exc})",
            where=f"--scheduler {scheduler}",
            hint="install this rths on every worker",
        ) from None
    other = sorted({v for v in versions.values() if v != rths.__version__})
    if other:
        raise ConfigError(
            f"workers run rths {', '.join(other)}, this is {rths.__version__}",
            where=f"--scheduler {scheduler}",
            hint="install the same rths on every worker",
        )


def run_on_dask(
    fn: Callable[[dict, object], Rows],
    shared: dict,
    tasks: Sequence[StudyTask],
    on_rows: OnRows,
    counts: Counts,
    progress: ProgressCallback | None = None,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    connect_timeout: float = 10.0,
    worker_timeout: float = 300.0,
    poll_s: float = 0.5,
) -> None:
    """Run the tasks on Dask (module notes); rows go to ``on_rows`` as tasks finish.

    Raises
    ------
    ConfigError
        The scheduler address is malformed or unreachable, or its workers cannot run rths.
    BackendError
        The scheduler was lost, or no worker was there for ``worker_timeout`` seconds.
    """
    if not tasks:
        return
    with _client(scheduler, workers, connect_timeout) as client:
        from distributed import wait
        from distributed.client import FuturesCancelledError

        _check_workers(client, scheduler)
        # the shared inputs as a task of their own (sent once): unlike scattered data, the
        # scheduler can make them again on another worker when the one holding them dies
        shared_f = client.submit(_same, shared, pure=False)
        futures = {client.submit(_timed, fn, shared_f, t.payload, pure=False): t for t in tasks}
        pending = set(futures)
        no_worker_since = None
        try:
            while pending:
                try:
                    done, pending = wait(pending, timeout=poll_s, return_when="FIRST_COMPLETED")
                except TimeoutError:
                    done = set()
                except FuturesCancelledError:  # their rows are lost (and run on restart)
                    done = {f for f in pending if f.status != "pending"}
                    pending = pending - done
                except OSError as exc:
                    raise BackendError(
                        f"lost the Dask scheduler ({exc})", hint="rerun: finished rows are kept"
                    ) from None
                for fut in done:
                    task = futures[fut]
                    meta: dict = {"task": str(fut.key)}
                    try:
                        rows, meta["wall_s"], meta["worker"] = fut.result()
                    except Exception as exc:  # the worker died, or the task was cancelled
                        rows = _lost(task, f"{type(exc).__name__}: {exc}")
                    _count(counts, rows)
                    on_rows(task, rows, meta)
                info = client.scheduler_info()
                n_workers = len(info.get("workers", {}))
                processing = client.processing()
                mine = {f.key for f in pending}
                counts.running = sum(k in mine for keys in processing.values() for k in keys)
                report_counts(progress, counts)
                if n_workers:
                    no_worker_since = None
                elif no_worker_since is None:
                    no_worker_since = time.monotonic()
                elif time.monotonic() - no_worker_since > worker_timeout:
                    raise BackendError(
                        f"no worker on the Dask scheduler for {worker_timeout:g} s; "
                        f"{counts.done} of {counts.total} rows finished",
                        hint="start workers and rerun: finished rows are kept",
                    )
        finally:
            for fut in pending:
                fut.cancel()


@contextlib.contextmanager
def children_allowed() -> Iterator[None]:
    """Let a task start processes of its own inside a daemonic worker process.

    :mod:`multiprocessing` refuses children in daemonic processes, which is what Dask's
    nanny makes of its workers by default; the child processes a task starts (the run
    recorder's writer) end before the task does, so the flag is lifted while the task runs
    and put back afterwards.
    """
    proc = multiprocessing.current_process()
    daemon = proc._config.get("daemon")  # the flag multiprocessing checks
    if daemon:
        proc._config["daemon"] = False
    try:
        yield
    finally:
        if daemon:
            proc._config["daemon"] = daemon
