"""Ctrl-C at any point of a command: exit code 130, one ``interrupted`` line on stderr (no
traceback), and every file present under its final name complete — checked by reading each
back (PNG chunks to IEND, JSON, HTML, NPZ, UFF) — with no temporary left and a manifest that
says the run was interrupted. The interrupt is injected in-process at every file the
command writes (half-way through its bytes, and just before its rename), and sent as a real
SIGINT to a child process at several points."""

from __future__ import annotations

import builtins
import io
import json
import os
import signal
import struct
import subprocess
import sys
import time
import zlib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import rths.io.atomic as atomic
from lab_files import write_csv
from rths.cli.main import app
from rths.io.atomic import is_part_file
from rths.io.outdir import LOCK_NAME, MANIFEST_NAME, read_manifest

runner = CliRunner()


def _png_complete(data: bytes) -> bool:
    """Every chunk's CRC checks and the last chunk is IEND."""
    if not data.startswith(b"\x89PNG\r\n\x1a\n"):
        return False
    i, kind = 8, b""
    while i < len(data):
        if i + 8 > len(data):
            return False
        (n,) = struct.unpack(">I", data[i : i + 4])
        kind, body = data[i + 4 : i + 8], data[i + 8 : i + 8 + n]
        crc = data[i + 8 + n : i + 12 + n]
        if len(body) != n or len(crc) != 4:
            return False
        if zlib.crc32(kind + body) != struct.unpack(">I", crc)[0]:
            return False
        i += 12 + n
    return kind == b"IEND" and i == len(data)


def check_folder(out: Path) -> list[str]:
    """Every file under its final name is complete; returns their relative names."""
    names = []
    for top, _, files in os.walk(out):
        for name in files:
            path = Path(top) / name
            rel = str(path.relative_to(out))
            assert not is_part_file(name), f"temporary left: {rel}"
            if name == LOCK_NAME:
                continue
            names.append(rel)
            data = path.read_bytes()
            if name.endswith(".png"):
                assert _png_complete(data), rel
            elif name.endswith(".json"):
                json.loads(data)
            elif name.endswith(".html"):
                assert data.rstrip().endswith(b"</html>"), rel
            elif name.endswith(".npz"):
                with np.load(path) as z:
                    [z[k] for k in z.files]
            elif name.endswith(".uff"):
                from rths.io.frffile import read_frf_file

                read_frf_file(path)
    return sorted(names)


def _interrupted(result, out: Path) -> list[str]:
    """The interrupt's one line (after what the command printed before it), no traceback,
    complete files, and a manifest that says so (or, when Ctrl-C cut its own last write,
    the one it had)."""
    assert result.exit_code == 130, (result.exit_code, result.output)
    lines = result.stderr.strip().splitlines()
    said = [ln for ln in lines if ln.startswith("interrupted (Ctrl-C)")]
    assert said == lines[-1:], result.stderr
    assert "Traceback" not in result.output and "error: " not in result.stderr
    written = check_folder(out) if out.exists() else []
    if written:
        m = read_manifest(out)
        if m["state"] != "running":  # not the manifest's own last write that was cut
            assert m["state"] == "interrupted" and m["exit_code"] == 130
            assert sorted(m["files"]) == [w for w in written if w != MANIFEST_NAME]
            assert f"{out} keeps the files finished before it" in said[0]
    return written


class _HalfWriter:
    """A file whose next write puts half its bytes down, then Ctrl-C."""

    def __init__(self, fh):
        self._fh = fh

    def write(self, data):
        self._fh.write(data[: len(data) // 2])
        self._fh.flush()
        raise KeyboardInterrupt

    def __getattr__(self, name):
        return getattr(self._fh, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._fh.close()

    def __iter__(self):
        return iter(self._fh)


class Interrupt:
    """Ctrl-C at the ``k``-th file opened for writing under ``out``: half-way through its
    bytes (``where="write"``: any writer, through ``open``), or once it is complete, just
    before its rename (``"rename"``: the atomic writer's last step)."""

    def __init__(self, monkeypatch, out: Path, k: int, where: str):
        self.k, self.calls, self.out = k, 0, str(out)
        if where == "rename":
            real_fsync = atomic._fsync

            def fsync(path):
                self._count()
                real_fsync(path)

            monkeypatch.setattr(atomic, "_fsync", fsync)
            return
        real_open = builtins.open

        def fake_open(file, mode="r", *args, **kw):
            fh = real_open(file, mode, *args, **kw)
            if any(c in mode for c in "wxa") and str(file).startswith(self.out):
                self.calls += 1
                if self.calls == self.k:
                    return _HalfWriter(fh)
            return fh

        monkeypatch.setattr(builtins, "open", fake_open)
        monkeypatch.setattr(io, "open", fake_open)

    def _count(self):
        self.calls += 1
        if self.calls == self.k:
            raise KeyboardInterrupt


@pytest.mark.parametrize("where", ["write", "rename"])
def test_analyze_interrupted_at_every_file(tmp_path, example_paths, monkeypatch, where):
    seen = []
    k = 1
    while True:
        out = tmp_path / f"{where}{k}"
        with monkeypatch.context() as mp:
            inject = Interrupt(mp, out, k, where)
            result = runner.invoke(app, ["analyze", str(example_paths["uniaxial"]),
                                         "--out", str(out)])  # fmt: skip
        if inject.calls < k:  # fewer files than k: the command finished
            assert result.exit_code == 0, result.output
            break
        written = _interrupted(result, out)
        seen.append(len(written))
        k += 1
    assert k >= 6 and seen == sorted(seen)  # 4 figures + summary.json (+ the manifest)


def _frf_records(tmp_path: Path) -> Path:
    rng = np.random.default_rng(0)
    x = rng.standard_normal(16384)
    y = np.convolve(x, [0.5, 0.3, 0.2])[: x.size]
    return write_csv(tmp_path / "r.csv", {"t": np.arange(x.size) / 256.0, "cmd": x, "lvdt": y})


@pytest.mark.parametrize("where", ["write", "rename"])
def test_frf_and_fit_interrupted_at_every_file(tmp_path, monkeypatch, where):
    records = _frf_records(tmp_path)
    frf_args = ["frf", str(records), "--input", "cmd", "--output", "lvdt"]
    done = runner.invoke(app, [*frf_args, "--out", str(tmp_path / "frf")])
    assert done.exit_code == 0, done.output
    fit_args = ["fit", str(tmp_path / "frf" / "frf.uff"), "--num-order", "0",
                "--den-order", "2"]  # fmt: skip
    for args, name in ((frf_args, "frf"), (fit_args, "fit")):
        k = 1
        while True:
            out = tmp_path / f"{name}-{where}{k}"
            with monkeypatch.context() as mp:
                inject = Interrupt(mp, out, k, where)
                result = runner.invoke(app, [*args, "--out", str(out)])
            if inject.calls < k:
                assert result.exit_code == 0, result.output
                break
            _interrupted(result, out)
            k += 1
        assert k >= 3, name


def test_an_interrupt_before_any_file_leaves_nothing(tmp_path, example_paths, monkeypatch):
    import rths.report.planning as planning

    def plan(*args, **kw):
        raise KeyboardInterrupt

    monkeypatch.setattr(planning, "write_planning_figures", plan)
    out = tmp_path / "new"
    result = runner.invoke(app, ["analyze", str(example_paths["6dof"]), "--out", str(out)])
    assert _interrupted(result, out) == []
    assert not out.exists()  # the folder it made is gone again
    assert result.stderr.strip() == "interrupted (Ctrl-C)"


def test_warnings_never_come_before_the_error_line(tmp_path, example_paths, monkeypatch):
    import warnings

    import rths.report.planning as planning
    from rths.errors import DataError

    def plan(*args, **kw):
        np.log(np.zeros(3))  # a numpy RuntimeWarning …
        warnings.warn("something odd", RuntimeWarning, stacklevel=1)
        raise DataError("then a refusal")

    monkeypatch.setattr(planning, "write_planning_figures", plan)
    result = runner.invoke(app, ["analyze", str(example_paths["6dof"]), "--out",
                                 str(tmp_path / "o")])  # fmt: skip
    assert result.exit_code == 2
    assert result.stderr.splitlines() == ["error: then a refusal"]


def test_warnings_of_a_command_that_ends_well_are_one_line_each(tmp_path, example_paths,
                                                                  monkeypatch):  # fmt: skip
    import rths.report.planning as planning

    real = planning.write_planning_figures

    def plan(*args, **kw):
        for _ in range(3):
            np.log(np.zeros(3))  # the same warning thrice: said once
        return real(*args, **kw)

    monkeypatch.setattr(planning, "write_planning_figures", plan)
    result = runner.invoke(app, ["analyze", str(example_paths["uniaxial"]), "--out",
                                 str(tmp_path / "o")])  # fmt: skip
    assert result.exit_code == 0, result.output
    said = [ln for ln in result.stderr.splitlines() if "divide by zero" in ln]
    assert said == ["warning: divide by zero encountered in log (RuntimeWarning)"]
    assert result.stderr.splitlines()[-1] == said[0]  # after the command's own output


# -- a real Ctrl-C to a child process -------------------------------------------------------
def _as_from_a_terminal() -> None:
    """The child's Ctrl-C as an operator's shell leaves it. A test run started in the
    background of a non-interactive shell (``.ci/run &``) has SIGINT ignored, children
    inherit that, and Python then rightly leaves it ignored: not the case under test."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _child(args: list[str]) -> subprocess.Popen:
    env = dict(os.environ, MPLBACKEND="Agg")
    return subprocess.Popen([sys.executable, "-m", "rths.cli.main", *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_as_from_a_terminal)  # fmt: skip


def _when(out: Path, n_files: int, proc, timeout=120.0):
    """Wait until ``out`` holds ``n_files`` finished files besides the manifest."""
    deadline = time.monotonic() + timeout
    while True:
        names = [n for n in (os.listdir(out) if out.exists() else [])
                 if not is_part_file(n) and n != LOCK_NAME]  # fmt: skip
        if MANIFEST_NAME in names and len(names) - 1 >= n_files:
            return
        if proc.poll() is not None:
            pytest.fail(f"it ended first: {proc.communicate()}")
        assert time.monotonic() < deadline
        time.sleep(0.005)


@pytest.mark.slow
@pytest.mark.parametrize("after", [0, 1, 3])
def test_ctrl_c_to_analyze_in_a_child(tmp_path, example_paths, after):
    out = tmp_path / "plan"
    proc = _child(["analyze", str(example_paths["6dof"]), "--out", str(out)])
    try:
        _when(out, after, proc)
        if proc.poll() is not None:  # it finished between the files appearing and now
            pytest.fail(f"it ended before the Ctrl-C could be sent: {proc.communicate()}")
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()

    class Result:  # what _interrupted reads of a CliRunner result
        exit_code, output = proc.returncode, stdout + stderr

    Result.stderr = stderr
    written = _interrupted(Result, out)
    assert len([w for w in written if w.endswith(".png")]) >= after
