"""``rths lab-server``: the lab of a config served behind the UDP protocol, as a controller.

The lab of CONFIG's ``[lab]`` section (the virtual lab, with the table the test's coupling
picks when the section names none, payload aboard) runs in this process on its own paced
clock (:class:`rths.lab.udp.server.LabServer`); hosts reach it with ``--backend
udp://HOST:PORT`` on ``identify``, ``compensate``, ``stability``, ``run`` and ``demo``.
A tick whose command is late rides through on one extrapolated from the last received
(``--predict-ticks``, ``--predict-order``; ``docs/protocol.md``).
It prints one line once it answers (``serving ... on udp://HOST:PORT``; ``--port 0`` picks a
free port), then one line per event (sessions, exchanges, watchdog trips, ramps). Ctrl-C or
SIGTERM ramps a displaced table to neutral, then exits 0; a bad config or an address in use
is one ``error:`` line and exit 2.
"""

from __future__ import annotations

import json
import os
import signal
import sys
from pathlib import Path

import typer

from rths.cli._common import user_errors

__all__ = ["register"]


@user_errors
def lab_server_command(
    config: Path = typer.Argument(..., help="Test configuration (TOML) whose [lab] is served."),
    port: int = typer.Option(..., "--port", min=0, max=65535, help="UDP port (0: any free one)."),
    host: str = typer.Option("127.0.0.1", "--host", help="Address to listen on."),
    watchdog: float = typer.Option(
        0.1, "--watchdog", help="Ramp to neutral after this many seconds without a command."
    ),
    ramp: float = typer.Option(1.0, "--ramp", help="Duration of the ramp to neutral (s)."),
    session_timeout: float = typer.Option(
        2.0, "--session-timeout", help="Drop an idle host silent for this many seconds."
    ),
    realtime: bool = typer.Option(
        False, "--realtime", help="Run the clock on its own core with SCHED_FIFO, memory locked."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print each event as a JSON line."),
    cpu: int = typer.Option(
        None,
        "--cpu",
        min=0,
        help="With --realtime: the core of the clock (default the first; a host's real-time "
        "loop takes the last).",
    ),
    lockstep: bool = typer.Option(
        False, "--lockstep", help="Each tick waits for the host's command (a slow hybrid test)."
    ),
    predict_ticks: int | None = typer.Option(
        None,
        "--predict-ticks",
        min=0,
        max=10_000,
        help="A tick without its command applies one extrapolated from the last received, "
        "for at most this many samples, then holds (default 10 ms of samples; 0: hold).",
    ),
    predict_order: int = typer.Option(
        2, "--predict-order", min=0, max=3, help="Degree of the extrapolating polynomial."
    ),
) -> None:
    """Serve the lab of CONFIG over UDP on its own clock (a lab controller for --backend)."""
    from rths.errors import ConfigError
    from rths.io.config import load_config
    from rths.lab.backend import get_backend
    from rths.lab.configured import lab_for_test
    from rths.lab.udp.server import LabServer, ServerSettings

    cfg = load_config(config)
    lab_cfg, system = lab_for_test(cfg, f"{config}: lab")
    if lab_cfg.backend == "udp":
        raise ConfigError("a lab server serves a rig, not another UDP link", where="lab.backend")
    settings = ServerSettings(
        watchdog_s=watchdog,
        ramp_s=ramp,
        session_timeout_s=session_timeout,
        lockstep=lockstep,
        predict_ticks=predict_ticks,
        predict_order=predict_order,
    )
    backend = get_backend(lab_cfg.backend, config=lab_cfg, system=system)

    def log(event: dict) -> None:
        line = (
            json.dumps(event)
            if as_json
            else (
                f"[{event['time_s']:10.3f} s] {event['kind']}: {event['message']}"
                + (f" (sample {event['sample']})" if event.get("sample") is not None else "")
            )
        )
        try:
            print(line, flush=True)
        except OSError:
            pass

    name = f"rths lab-server ({lab_cfg.backend} lab of {Path(config).name})"
    server = LabServer(backend, host=host, port=port, settings=settings, name=name, log=log)
    h, p = server.address
    t = server.table

    rt = t.ride_through
    ride = (
        "a late command held"
        if not rt.get("predict_ticks")
        else f"a late command predicted for up to {rt['predict_ticks']} samples"
    )

    def ready_line(event: dict) -> None:
        if event["kind"] == "listen":
            print(
                f"serving {name} on udp://{h}:{p} ({t.fs:g} Hz, {len(t.inputs)} inputs, "
                f"{len(t.outputs)} outputs; watchdog {watchdog * 1e3:g} ms, ramp {ramp:g} s, "
                f"{ride})",
                flush=True,
            )
        log(event)

    server.log = ready_line

    def on_signal(signum, frame):
        server.stop()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        if realtime:
            from rths.rtloop.realtime import RealtimeRequest
            from rths.rtloop.realtime import realtime as realtime_scheduling

            if cpu is None:  # the host's --realtime loop takes the last core
                cpu = min(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
            with realtime_scheduling(RealtimeRequest(cpu=cpu)) as grant:
                if grant.message():
                    print(grant.message(), file=sys.stderr, flush=True)
                server.serve()
        else:
            server.serve()
    finally:
        for s, old in previous.items():
            signal.signal(s, old)


def register(app: typer.Typer) -> None:
    app.command("lab-server")(lab_server_command)
