"""``rths study``: design variants and uncertainty, on this machine or on a Dask cluster."""

from __future__ import annotations

import hashlib
import tomllib
from pathlib import Path

import typer

from rths.cli._common import emit_json, ensure_out_dir, user_errors

__all__ = ["register", "run_study"]

#: variants per planning task (a batch planned at once; the unit of progress and restart)
PLAN_CHUNK = 250


def _file_digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def _compensator(cfg, spec_out: Path, given: Path | None, say, shown: bool) -> dict:
    """The study's compensator as a mapping: the given file, the one a previous start of
    this study designed, or a new design for the nominal rig (saved in the folder)."""
    from rths.transfer.compensation import Compensator

    if given is not None:
        return Compensator.load(given).to_dict()
    saved = spec_out / "compensator.json"
    if saved.exists():
        return Compensator.load(saved).to_dict()
    from rths.cli._progress import ProgressDisplay
    from rths.report.study import design_nominal_compensator

    say("designing the compensator of the nominal rig (as rths compensate) ...")
    with ProgressDisplay(enabled=shown) as progress:
        comp = design_nominal_compensator(cfg, progress=progress)
    comp.save(saved)
    return comp.to_dict()


def _check_window(cfg, duration_s: float | None) -> None:
    """A run too short to leave an analysed window after the settling time would give only
    failed rows: say so before anything runs."""
    from rths.errors import ConfigError
    from rths.io.config_lab import lab_config_from_dict

    fs = lab_config_from_dict(cfg.lab or {}, source="lab").fs
    duration = cfg.run.duration_s if duration_s is None else duration_s
    window = duration - cfg.run.settle_s
    if window < 4 * 256 / fs:  # the comparison's shortest window
        raise ConfigError(
            f"{duration:g} s of excitation leave {window:g} s to compare after the "
            f"{cfg.run.settle_s:g} s of settling (run.settle_s)",
            where="--duration" if duration_s is not None else "run.duration_s",
            hint="run longer or settle less",
        )


def run_study(
    config: Path,
    out: Path,
    *,
    what: str = "plan",
    vary: list[str] | None = None,
    uncertain: list[str] | None = None,
    samples: int | None = None,
    sampling: str = "lhs",
    seed: int = 0,
    scheduler: str | None = None,
    workers: int | None = None,
    compensator: Path | None = None,
    duration_s: float | None = None,
    worker_timeout: float = 300.0,
    progress: bool = True,
    say=print,
) -> dict:
    """Run (or resume) a study into ``out``; returns its summary (also ``summary.json``)."""
    from rths.cli._progress import ProgressDisplay
    from rths.errors import ConfigError
    from rths.io.config import load_config
    from rths.report.study import rths_rows, write_study_report
    from rths.study import (
        Counts,
        StudySpec,
        StudyStore,
        StudyTask,
        plan_rows,
        report_counts,
        run_in_process,
        run_on_dask,
    )

    cfg = load_config(config)
    raw = tomllib.loads(Path(config).read_text(encoding="utf-8"))
    if duration_s is not None and not duration_s > 0:
        raise ConfigError(
            f"must be a positive number of seconds, got {duration_s}", where="--duration"
        )
    if workers is not None and workers < 1:
        raise ConfigError(f"must be at least 1, got {workers}", where="--workers")
    if what == "plan" and (compensator is not None or duration_s is not None):
        raise ConfigError("applies to --what rths only", where="--compensator/--duration")
    options: dict = {}
    if what == "rths":
        options = {
            "duration_s": duration_s,
            "compensator": _file_digest(compensator) if compensator else "nominal design",
        }
    spec = StudySpec.build(
        raw,
        str(config),
        what=what,
        vary=vary or [],
        uncertain=uncertain or [],
        samples=samples,
        sampling=sampling,
        seed=seed,
        options=options,
    )
    if what == "rths":
        _check_window(cfg, duration_s)
    if scheduler is not None:
        from rths.study.execution import check_scheduler_address

        check_scheduler_address(scheduler)  # before anything is designed or written
    out = ensure_out_dir(out)
    manifest = {"digest": spec.digest(), "config": str(config), "name": cfg.name, **spec.describe()}
    store = StudyStore(out, manifest)
    done = store.open()
    variants = spec.variants()
    todo = [v for v in variants if v.key not in done]
    counts = Counts(
        total=len(variants), done=len(variants) - len(todo), resumed=len(variants) - len(todo)
    )
    counts.failed = sum(1 for v in variants if v.key in done and done[v.key].get("status") != "ok")
    if counts.resumed:
        say(f"resuming: {counts.resumed} of {len(variants)} rows are already in {out}")
    shared = {"config": raw, "source": str(config)}
    if what == "plan":
        fn = plan_rows
        tasks = [
            StudyTask(
                tuple(v.key for v in chunk),
                tuple(v.index for v in chunk),
                [v.as_json() for v in chunk],
            )
            for chunk in (todo[i : i + PLAN_CHUNK] for i in range(0, len(todo), PLAN_CHUNK))
        ]
    else:
        fn = rths_rows
        if todo:
            shared["compensator"] = _compensator(cfg, out, compensator, say, progress)
        shared["duration_s"] = duration_s
        tasks = [StudyTask((v.key,), (v.index,), v.as_json()) for v in todo]

    def on_rows(task, rows, meta):
        store.append(rows, meta)

    try:
        with ProgressDisplay(enabled=progress) as bar:
            report_counts(bar, counts)
            if what == "plan" and scheduler is None and workers is None:
                run_in_process(fn, shared, tasks, on_rows, counts, bar)
            else:
                run_on_dask(
                    fn,
                    shared,
                    tasks,
                    on_rows,
                    counts,
                    bar,
                    scheduler=scheduler,
                    workers=workers,
                    worker_timeout=worker_timeout,
                )
    finally:
        summary = write_study_report(spec, cfg, store, counts)
    return summary


@user_errors
def study_command(
    config: Path = typer.Argument(..., help="Test configuration (TOML)."),
    vary: list[str] = typer.Option(
        [],
        "--vary",
        help="KEY=VALUES: '30 kg,40 kg', '50..90 lbf/in:9', '-20%..20%:5'. Repeat for a grid.",
    ),
    uncertain: list[str] = typer.Option(
        [], "--uncertain", help="KEY=DIST: '±10%', 'normal ±2 kg', 'uniform 30 kg..50 kg'."
    ),
    samples: int = typer.Option(
        None, "--samples", help="Samples per grid point (default 20 with --uncertain, else 1)."
    ),
    sampling: str = typer.Option("lhs", "--sampling", help="lhs (Latin hypercube) or mc."),
    what: str = typer.Option("plan", "--what", help="plan (batched planning) or rths (runs)."),
    seed: int = typer.Option(0, "--seed", help="Study seed (samples and every task's seed)."),
    scheduler: str = typer.Option(
        None, "--scheduler", help="tcp://HOST:PORT of a Dask scheduler (default: local cluster)."
    ),
    workers: int = typer.Option(
        None,
        "--workers",
        help="Local cluster workers (default: one per core; a plan study "
        "runs in this process unless --workers or --scheduler).",
    ),
    compensator: Path = typer.Option(
        None,
        "--compensator",
        help="Compensator JSON for every sample (default: designed once for the nominal rig).",
    ),
    duration: float = typer.Option(
        None, "--duration", help="Excitation time of each RTHS sample (s); default run.duration_s."
    ),
    worker_timeout: float = typer.Option(
        300.0, "--worker-timeout", help="Stop after this long without a worker (s)."
    ),
    out: Path = typer.Option(
        Path("rths-study"), "--out", help="Study folder (a restarted study resumes)."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print summary.json on stdout."),
) -> None:
    """Studies of design variants and uncertainty, locally or on a Dask cluster.

    --vary keys form a grid, --uncertain keys are sampled. --what plan gives per variant
    the planning numbers of rths analyze (batched); --what rths an offline RTHS run of
    each perturbed rig with one compensator, compared with its own full-system test.
    Rows stream to OUT as they finish; a restarted study skips the rows it has.
    Writes results.parquet, results.csv, summary.json, figures and index.html.
    """
    from rths.report.study import format_values

    say = (lambda _msg: None) if as_json else (lambda msg: typer.echo(msg, err=True))
    try:
        summary = run_study(
            config,
            out,
            what=what,
            vary=vary,
            uncertain=uncertain,
            samples=samples,
            sampling=sampling,
            seed=seed,
            scheduler=scheduler,
            workers=workers,
            compensator=compensator,
            duration_s=duration,
            worker_timeout=worker_timeout,
            progress=not as_json,
            say=say,
        )
    except KeyboardInterrupt:
        typer.echo(f"interrupted: finished rows are kept in {out}; rerun to resume", err=True)
        raise typer.Exit(code=130) from None
    if as_json:
        emit_json(summary)
        return
    c = summary["counts"]
    states = ", ".join(
        f"{c[k]} {k}" for k in ("ok", "failed", "aborted", "refused", "lost") if c.get(k)
    )
    typer.echo(
        f"{len(summary['rows'])} of {summary['study']['n_rows']} rows ({states}"
        f"; {c['resumed']} resumed); report {Path(out) / 'index.html'}"
    )
    if summary["study"]["what"] == "plan" and len(summary["rows"]) <= 20:
        for r in summary["rows"]:
            if r.get("status") != "ok":
                typer.echo(f"  {format_values(r.get('values', {}))}: {r['status']}: {r['reason']}")
                continue
            modes = ", ".join(f"{f:.3f}" for f in r["coupled_modes_hz"])
            errs = ", ".join(f"{e:+.1f}" for e in r["darby_error_db_at_modes"])
            typer.echo(
                f"  {format_values(r['values'])}: modes {modes} Hz; Darby {errs} dB; "
                f"f_E {r['fe_sdof']['fe_hz']:.2f} Hz"
            )
    for g in summary.get("resonance_statistics", []):
        for s in g["resonances"]:
            typer.echo(
                f"  {s['shape']:>22}: mean {s['mean_err_db']:+.2f} dB, worst "
                f"{s['worst_err_db']:+.2f} dB, {100 * s['fraction_within_tolerance']:.0f} % within "
                f"±{g['tolerance_db']:g} dB ({format_values(g['values'])})"
            )


def register(app: typer.Typer) -> None:
    app.command("study")(study_command)
