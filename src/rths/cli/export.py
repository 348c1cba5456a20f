"""``rths export``: compensators and loops out as files a lab's own controller loads.

::

    rths export FILE --format mat|c --out DIR [--compensator C.json] [--duration S]
                [--name PREFIX] [--force] [--json]

FILE is a ``compensator.json`` (``rths compensate``/``rths design``) or a test config:

- compensator → ``compensator.mat``: per actuator ``sos_<ACT>`` (second-order sections,
  n × 6), ``num_<ACT>``/``den_<ACT>``, ``ss_<ACT>`` (state space), ``K_<ACT>``, with ``fs``,
  ``Ts`` and ``actuators`` (:mod:`rths.transfer.export`); ``--format c``: ``rths_comp.h``,
  ``rths_comp.c`` (``u = C x_d + K (x_d − x_m)`` per sample) and ``rths_comp_replay.c``;
- config (with ``--compensator`` the one ``rths run --compensator`` would load) → the loop
  exactly as ``rths run`` runs it on the config's ``[lab]`` table (:mod:`rths.rtloop.export`):
  ``loop.mat`` with the numerical substructure at the loop rate (mid-interval output), the
  kinematics, the safety limits, the detector, the run schedule (``--duration`` or
  ``[run]``) and the compensator; ``--format c``: ``rths_loop.h``, ``rths_loop.c``
  (``init``, ``step(forces, lvdts) → commands``, ``reset``, ``abort``;
  :mod:`rths.rtloop.ccode`) and ``rths_loop_replay.c``. The loop passes the same pre-run
  stability gate as ``rths run`` first; ``--force`` exports a refused loop (said in the
  README).

``--name`` sets the C symbol and file prefix. Every export writes ``README.md`` (what each
variable is, its unit and sign, the order of operations, the C API and how to check a
build) and ``export.json`` (what was written and from what).
"""

from __future__ import annotations

from pathlib import Path

import typer

from rths.cli._common import OVERWRITE_HELP, emit_json, output_folder, user_errors
from rths.errors import ConfigError, DataError

__all__ = ["register"]

_FORMATS = ("mat", "c")


def _kind(path: Path) -> str:
    """``"compensator"`` or ``"config"`` from the file's content (JSON with the compensator
    schema, or TOML)."""
    if not path.is_file():
        raise DataError("no such file", where=str(path))
    if path.suffix.lower() == ".toml":
        return "config"
    if path.suffix.lower() == ".json":
        return "compensator"
    try:
        head = path.read_text(encoding="utf-8")[:4096].lstrip()
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"cannot read: {exc}", where=str(path)) from None
    if head.startswith("{"):
        return "compensator"
    raise DataError(
        "is neither a compensator (.json) nor a test config (.toml)",
        where=str(path),
        hint="give the compensator.json of rths compensate/design or a test config",
    )


def _origin_line(kind: str, file: Path, compensator: Path | None) -> str:
    from rths import __version__

    text = f"rths {__version__} export of {kind} {file.name}"
    if compensator is not None:
        text += f" with compensator {compensator.name}"
    return text


def _design_facts(comp) -> list[str]:
    """Per actuator one line of what the design said of itself (when it says)."""
    info = comp.info
    hf = info.get("hf_gain_db", {}) or {}
    cut = info.get("cutoff_hz", {}) or {}
    lines = []
    for n in comp.names:
        parts = []
        if isinstance(cut, dict) and n in cut:
            parts.append(f"low-pass cutoff {cut[n]:.4g} Hz")
        if isinstance(hf, dict) and n in hf:
            parts.append(f"gain up to Nyquist {hf[n]:.1f} dB")
        if parts:
            lines.append(f"- {n}: " + ", ".join(parts))
    return lines


_LAW = """\
Per actuator, at every sample of the loop rate:

    u = C(z) x_d + K (x_d - x_m)

- `x_d` desired displacement of the actuator, `x_m` its measured displacement (LVDT), `u` the
  command sent to its servo controller. Positive is the actuator's positive LVDT direction.
- `C(z)` (feedforward) and `K` (feedback gain) are dimensionless (m/m): the compensator
  works in whatever length unit the controller uses, as long as `x_d`, `x_m` and `u` share
  it. rths works in metres.
- `C(z)` is discrete at `fs`; run it at exactly that rate. `K` acts on the error of the same
  sample, so the LVDT reading must be the one sampled with `x_d`.
"""

_LOOP = """\
Per sample `k` at the loop rate `fs` (the rths loop kernel, `rths.rtloop.kernel`):

1. **Guards** on the measurements, in this order: an external abort (watchdog, I/O
   failure, operator), a non-finite force or LVDT, a force channel repeating one value for
   `n_stuck` samples (armed once it has changed), `|F| > fmax`, `|x_m| > stroke`.
2. **Wrench** `W = Tw F` at the interface reference (the force sensors' centroid): `F` the
   interface forces the equipment exerts on the table (N), `W` in N and N·m.
3. **Numerical substructure**: `x[k+1] = num_A x[k] + num_B W[k]`, output at the sample
   instant `y[k] = num_C x[k] + num_D W[k]` (exact zero-order hold at `fs`; the output is
   the mid-interval value, the average of the states at both ends of the hold). Its first
   `r` outputs are the interface pose (m, rad), the rest virtual sensors (ground forces
   under the support in N, support accelerations in m/s²). The loop runs the same model
   as `m` two-state blocks (state `[s1; s2]`, `m` entries each): modal forces
   `p = Binᵀ W`; per block `s1' = a11 s1 + a12 s2 + b1 p`, `s2' = a21 s1 + a22 s2 + b2 p`;
   mid-interval states `sm = (s + s') / 2`; `y = C1 s1m + D W`, then `C2 s2m` added to the
   rows `rows2` (`sub_*` in `loop.mat`, the same arrays in the C source). `D` (static:
   residual flexibility of an FE support's truncated modes, direct terms) is not averaged.
4. **Table**: platen-origin pose `q = Gq y[1:r]`, desired actuator displacements
   `x_d = ramp · J q` (small-angle kinematics). `ramp` rises as `(1 − cos(π k / n_up)) / 2`
   over `n_up` samples, is 1 until `n_end`, then falls as `(1 + cos(π i / n_down)) / 2`.
5. **Compensation**: `u = C(z) x_d + K (x_d − x_m)` per actuator (`comp_*`, `K`; the
   per-actuator forms `sos_<ACT>`, `ss_<ACT>`, `K_<ACT>` are the same filters).
6. **Command checks**: a non-finite `u` aborts; `|u| > stroke` clamps `u` to the stroke
   and aborts; `|u[k] − u[k−1]| · fs > vmax` aborts.
7. **Detector**: `env = det_alpha · env + (1 − det_alpha) · x_d²` per actuator; from
   sample `det_start` on, `env > det_limit²` aborts (instability).

Modes: 0 running, 1 finishing (the ramp-down from `n_end`), 2 aborting (the loop stops
commanding the model's motion; the last command sent ramps to 0 over `n_down` samples;
the model keeps integrating so its virtual sensors stay meaningful), 3 stopped (commands
0; the run is over). An abort keeps the first reason. Commands are sent at the sample they
are computed for; the timing of the lab's I/O (how many samples later a command acts) is
the table's, as rths identified it.

Conventions: SI units; global frame x lateral (the exciter's direction), y transverse,
z up; a pose is `[tx ty tz rx ry rz]` (m, rad, small angles); the translation of a point
at `r` from the reference is `t + θ × r`.
"""

_C_BUILD = """\
Build with IEEE double arithmetic and no floating-point contraction or reordering, e.g.

    cc -std=c99 -O2 -ffp-contract=off -c {p}.c

(no `-ffast-math`; on 32-bit x86 add `-msse2 -mfpmath=sse`). Then `{p}_step` performs the
same floating-point operations in the same order as rths, and its commands equal rths's to
rounding: rths compiles the modal step with fused multiply-adds and reordered sums, which
portable C does not reproduce (measured: a few 1e-15 of the largest command over a 60 s
run; `cos`, in the ramps, comes from the target's C library).

To check a build against a record, compile the replay tool beside it and feed it the
record's inputs as rows of native-byte-order doubles:

    cc -std=c99 -O2 -ffp-contract=off {p}.c {p}_replay.c -lm -o {p}_replay
    ./{p}_replay inputs.bin outputs.bin

`{p}_replay.c` says the layout of both files.
"""


def _readme_compensator(export, fmt: str, files: list[Path], origin: str, p: str, comp) -> str:
    from rths.io.matfile import variables_table

    acts = ", ".join(export.names)
    text = [f"# Compensator for {acts} at {export.fs:g} Hz", "", f"{origin}.", "", _LAW]
    facts = _design_facts(comp)
    if facts:
        text += ["What the design reported:", "", *facts, ""]
    text += ["## Files", "", *[f"- `{f.name}`" for f in files], ""]
    if fmt == "mat":
        text += [
            "## Variables of `compensator.mat`",
            "",
            "MATLAB v5 (`load compensator.mat`); every number is a double, vectors are "
            "columns. In Simulink: a Biquad Filter block with `sos_<ACT>` (scale values 1), "
            "a Discrete Transfer Fcn with `num_<ACT>`/`den_<ACT>` or a Discrete State-Space "
            "block with `ss_<ACT>.A` … `ss_<ACT>.D`, sample time `Ts`; plus a gain `K_<ACT>` "
            "on `x_d − x_m`.",
            "",
            variables_table(export.variables()),
        ]
    else:
        na = len(export.actuators)
        text += [
            f"## C API (`{p}.h`)",
            "",
            f"    {p}_state s;                 /* one per compensator, no heap */",
            f"    {p}_init(&s);",
            f"    {p}_step(&s, desired, lvdts, commands);   /* every sample, {na} each */",
            f"    {p}_reset(&s);               /* before another run */",
            "",
            f"Arrays are in the actuator order {acts}. The filters are the loop's own "
            "realisation of `C(z)` (all actuators together, block diagonal; the same as "
            "`ss_<ACT>` of the MAT export).",
            "",
            _C_BUILD.format(p=p),
        ]
    return "\n".join(text)


def _readme_loop(export, fmt: str, files: list[Path], origin: str, p: str, gate) -> str:
    from rths.io.matfile import variables_table

    s = export.sizes
    sch = export.params.schedule
    lines = [
        f"# RTHS loop at {export.fs:g} Hz: {s['nf']} forces in, {s['na']} actuator commands out",
        "",
        f"{origin}.",
        "",
        f"- force channels (N): {', '.join(export.force_names)}",
        f"- actuators (m): {', '.join(export.actuators)}",
        f"- loop coordinates: {', '.join(export.coordinates)}; numerical model: "
        f"{s['ns']} states, {s['n_out']} outputs ({', '.join(export.output_names)})",
        f"- run: ramp-up {sch.n_up} samples, excitation to sample {sch.n_end}, ramp-down "
        f"{sch.n_down}; a finished run is {sch.n_total} samples ({sch.n_total / sch.fs:.1f} s)",
    ]
    if gate is not None:
        verdict = "passed" if gate.passed else f"REFUSED and overridden (--force): {gate.reason()}"
        lines.append(f"- pre-run stability gate on the configured table's model: {verdict}")
    lines += ["", "## What the loop does", "", _LOOP]
    lines += ["## Files", "", *[f"- `{f.name}`" for f in files], ""]
    if fmt == "mat":
        lines += [
            "## Variables of `loop.mat`",
            "",
            "MATLAB v5; every number is a double, vectors are columns, sizes in samples "
            "are counts. `num_A` … `num_D` make a Discrete State-Space block (sample time "
            "`Ts`) from `W` to `y` (dense: (2m)² numbers); `sub_*` are the same model as the "
            "loop steps it, O(m) per block, for a large finite-element support.",
            "",
            variables_table(export.variables()),
        ]
    else:
        from rths.rtloop.kernel import ABORT_REASONS

        lines += [
            f"## C API (`{p}.h`)",
            "",
            f"    {p}_state s;             /* one per loop, static or on the stack */",
            f"    {p}_init(&s);",
            "    /* every tick: */",
            f"    mode = {p}_step(&s, forces, lvdts, commands);",
            "    /* a watchdog, a failing I/O board or the operator: */",
            f"    {p}_abort(&s, {p.upper()}_ABORT_DEADLINE_WATCHDOG);",
            f"    {p}_reset(&s);           /* before another run */",
            "",
            f"`forces` are the {s['nf']} force channels in the order above (N), `lvdts` the "
            f"{s['na']} measured displacements (m), `commands` receives the {s['na']} "
            "commands (m) to send now. The return value is the mode (0 running, 1 "
            "finishing, 2 aborting, 3 stopped: stop the test when it is 3). Between steps "
            "the state holds the desired displacements (`s.xd`), the numerical outputs "
            "(`s.yn`, virtual sensors included), the ramp and `s.st` (mode, abort code, "
            "abort channel, abort sample, ramp-down start, commands clamped).",
            "",
            "Abort codes (`s.st[1]`, `" + p + "_abort_reason(code)`):",
            "",
            *[f"- {c}: {ABORT_REASONS[c][0]}" for c in sorted(ABORT_REASONS)],
            "",
            "The constants in the source are the MAT export's variables: `TW` = `Tw`; "
            "`SA`, `SB`, `BIN`, `C1`, `C2`, `ROWS2` (0-based here), `DN` = `sub_a`, `sub_b`, "
            "`sub_Bin`, `sub_C1`, `sub_C2`, `sub_rows2` (1-based there), `sub_D`: the modal "
            "step (`p = BINᵀ W`; per block `s_next = SA s + SB p`; mid-interval states "
            "`sm = (s + s_next) / 2`; `y = C1 s1m + DN W`, then `y[ROWS2] += C2 s2m`); "
            "`GQ` = `Gq`; `JK` = `J`; `AC` … `DC`, `KFB` = "
            "`comp_A` … `comp_D`, `K`; `STROKE`, `VMAX`, `FMAX`, `N_STUCK`, `ENV_ALPHA`, "
            "`ENV_LIMIT`, `DET_START`, `N_UP`, `N_END`, `N_DOWN`, `FS` as named.",
            "",
            _C_BUILD.format(p=p),
        ]
    return "\n".join(lines)


def _export_compensator(file: Path, fmt: str, folder, name: str | None):
    from rths.io.atomic import write_text
    from rths.io.matfile import write_mat
    from rths.rtloop.ccode import DEFAULT_PREFIX, compensator_sources, write_sources
    from rths.transfer.compensation import Compensator
    from rths.transfer.export import export_compensator

    comp = Compensator.load(file)
    export = export_compensator(comp)
    out_dir = folder.claim().path  # only once the compensator is known to export
    origin = _origin_line("compensator", file, None)
    p = name or DEFAULT_PREFIX["compensator"]
    if fmt == "mat":
        files = [write_mat(out_dir / "compensator.mat", export.variables())]
    else:
        files = write_sources(compensator_sources(export, p, origin=origin), out_dir)
    readme = out_dir / "README.md"
    write_text(readme, _readme_compensator(export, fmt, files, origin, p, comp))
    summary = {
        "kind": "compensator",
        "fs": export.fs,
        "actuators": list(export.names),
        "sections": {a.name: int(a.sos.shape[0]) for a in export.actuators},
        "states": {a.name: int(a.A.shape[0]) for a in export.actuators},
        "feedback_gain": {a.name: a.K for a in export.actuators},
    }
    return summary, [*files, readme]


def _export_loop(file, fmt, folder, name, compensator, duration, force):
    from rths.cli.run import load_compensator
    from rths.io.atomic import write_text
    from rths.io.matfile import write_mat
    from rths.rtloop.ccode import DEFAULT_PREFIX, loop_sources, write_sources
    from rths.rtloop.export import export_loop
    from rths.rtloop.session import RTHSSession

    comp = None
    if compensator is not None:
        try:
            comp = load_compensator(compensator)
        except DataError as exc:
            raise DataError(exc.message, where=f"--compensator {exc.where}") from None
    session = RTHSSession(file, compensator=comp)
    settings = session.config.run
    if duration is not None:
        if not (duration > 0):
            raise ConfigError(f"must be a positive number of seconds, got {duration}",
                              where="--duration")  # fmt: skip
        settings = settings.model_copy(update={"duration_s": float(duration)})
    gate = session.gate()
    if not gate.passed and not force:
        from rths.errors import StabilityError

        raise StabilityError(gate.reason(), hint=gate.hint("--force to export it"))
    schedule = session.setup.schedule(settings)
    origin = _origin_line("config", file, compensator)
    info = {"config": str(file), "compensator": None if compensator is None else str(compensator)}
    export = export_loop(session.setup, schedule, comp, info=info)
    out_dir = folder.claim().path  # only once the loop is known to export
    p = name or DEFAULT_PREFIX["loop"]
    if fmt == "mat":
        files = [write_mat(out_dir / "loop.mat", export.variables())]
    else:
        files = write_sources(loop_sources(export, p, origin=origin), out_dir)
    readme = out_dir / "README.md"
    write_text(readme, _readme_loop(export, fmt, files, origin, p, gate))
    summary = {
        "kind": "loop",
        "fs": export.fs,
        "force_channels": list(export.force_names),
        "actuators": list(export.actuators),
        "coordinates": list(export.coordinates),
        "sizes": export.sizes,
        "samples": schedule._asdict(),
        "gate": gate.summary(),
        "gate_overridden": not gate.passed,
    }
    return summary, [*files, readme]


@user_errors
def export_command(
    file: Path = typer.Argument(..., help="compensator.json, or a test config (.toml)."),
    fmt: str = typer.Option(..., "--format", help="mat (MATLAB v5) or c (portable C99)."),
    out: Path = typer.Option(..., "--out", help="Output folder."),
    overwrite: bool = typer.Option(False, "--overwrite", help=OVERWRITE_HELP),
    compensator: Path = typer.Option(
        None, "--compensator", help="With a config: the compensator the loop runs."
    ),
    duration: float = typer.Option(
        None, "--duration", help="With a config: excitation time (s) of the run; default [run]."
    ),
    name: str = typer.Option(
        None, "--name", help="C symbol and file prefix (default rths_loop / rths_comp)."
    ),
    force: bool = typer.Option(
        False, "--force", help="Export a loop the stability gate refuses (said in the README)."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
) -> None:
    """Export a compensator or a whole RTHS loop as a MAT file or portable C99.

    A compensator gives per actuator the feedforward as second-order sections, transfer
    function and state space, and the feedback gain. A test config gives the loop exactly
    as rths run runs it: numerical substructure at the loop rate, kinematics, safety limits,
    detector, schedule and compensator; in C, init/step/reset with fixed-size arrays and no
    allocation. README.md in --out says what each variable is, its unit and sign.
    """
    from rths.io.jsonfile import write_json
    from rths.rtloop.ccode import check_prefix

    fmt = fmt.strip().lower()
    if fmt not in _FORMATS:
        raise ConfigError(f"must be mat or c, got {fmt!r}", where="--format")
    if name is not None:
        check_prefix(name)
    kind = _kind(file)
    if kind == "compensator":
        given = (("--compensator", compensator), ("--duration", duration),
                 ("--force", force or None))  # fmt: skip
        for flag, value in given:
            if value is not None:
                raise ConfigError("only with a test config", where=flag)
    folder = output_folder(out, "export", overwrite)
    if kind == "compensator":
        summary, files = _export_compensator(file, fmt, folder, name)
    else:
        summary, files = _export_loop(file, fmt, folder, name, compensator, duration, force)
    out_dir = files[0].parent
    summary = {"source": str(file), "format": fmt, **summary,
               "files": [str(f) for f in [*files, out_dir / "export.json"]]}  # fmt: skip
    write_json(summary, out_dir / "export.json")
    if as_json:
        emit_json(summary)
        return
    what = "compensator" if kind == "compensator" else "loop"
    typer.echo(f"exported the {what} of {file.name} ({fmt}): " + ", ".join(f.name for f in files))
    if summary.get("gate_overridden"):
        typer.echo("  the stability gate refused this loop; exported with --force")
    typer.echo(f"wrote {out_dir}")


def register(app: typer.Typer) -> None:
    app.command("export")(export_command)
