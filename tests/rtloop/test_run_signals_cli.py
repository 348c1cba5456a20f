"""``rths run`` stopped by an operator's signal, in a child process, offline and paced.

SIGINT (Ctrl-C), SIGTERM and SIGHUP are sent to the ``python -m rths.cli.main run``
process once its record holds a few blocks; a second SIGINT is sent during the ramp-down
of a paced run. Each must end ramped to neutral with the reason recorded and exit
128 + the signal number (130, 143, 129), and leave a record plain ``h5py.File(path, "r")``
opens. Oracles: the record's own columns (the commands from the last one sent to 0 along
the kernel's cosine, modes 0 → 2 → 3), the number of samples the parent saw before it
signalled (the abort comes after them; offline at a block boundary), the event log.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from rtloop_helpers import check_ramp, write_linear_toml

from rths.io.records import read_run

pytestmark = pytest.mark.exclusive  # paced clocks / sockets / signals: tests/conftest.py

FS = 1024.0
SAFETY = {"stuck_s": 1e4, "watchdog_missed": 10**6}
CASES = [("SIGINT", "operator interrupt", 130), ("SIGTERM", "terminated", 143)]
if hasattr(signal, "SIGHUP"):
    CASES.append(("SIGHUP", "hang-up", 129))


def _start(tmp_path: Path, *, paced: bool, ramp_down_s: float, block: int):
    cfg = write_linear_toml(
        tmp_path / "linear.toml",
        quiet=True,
        run={"ramp_up_s": 0.5, "ramp_down_s": ramp_down_s, "block_len": block},
        safety=SAFETY,
    )
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "rths.cli.main", "run", str(cfg), "--out", str(out)]
    cmd += ["--duration", "60" if paced else "600"] + (["--paced"] if paced else [])
    env = dict(os.environ, MPLBACKEND="Agg")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    return proc, out / "run.h5"


def _recorded(path: Path) -> int:
    """Samples the writer has flushed so far (0 while the file is not there yet)."""
    if not path.exists():
        return 0
    try:
        with h5py.File(path, "r", libver="latest", swmr=True) as f:
            return int(f["signals"].shape[0])
    except (OSError, KeyError):
        return 0


def _wait_for(proc, path: Path, n: int, timeout: float = 240.0) -> int:
    deadline = time.monotonic() + timeout
    while True:
        got = _recorded(path)
        if got >= n:
            return got
        if proc.poll() is not None:
            pytest.fail(f"the run ended before it was signalled: {proc.communicate()}")
        if time.monotonic() > deadline:
            proc.kill()
            pytest.fail("the run never got going")
        time.sleep(0.01)


def _read(path: Path) -> dict:
    with h5py.File(path, "r") as f:  # plain: the writer closed the file
        names = [n.decode() if isinstance(n, bytes) else n for n in f["channels"]["name"]]
        data = f["signals"][()]
        events = [
            {
                "time_s": float(e["time_s"]),
                "kind": e["kind"].decode(),
                "message": e["message"].decode(),
            }
            for e in f["events"][()]
        ]
        complete = bool(f.attrs["complete"])
    # the summary through the reader (its place in the file is the record format's business)
    summary = read_run(path, load_signals=False).summary
    return {"names": names, "data": data, "events": events, "complete": complete,
            "summary": summary}  # fmt: skip


def _check(rec: dict, *, reason: str, name: str, seen: int, n_down: int, block: int | None):
    names, data, events = rec["names"], rec["data"], rec["events"]
    assert np.all(np.isfinite(data))
    aborts = [e for e in events if e["kind"] == "abort"]
    assert [e["message"] for e in aborts] == [reason]
    k = round(aborts[0]["time_s"] * FS)
    assert k >= seen  # after every sample the parent saw recorded before it signalled
    if block is not None:  # offline: the signal is handled when the block in flight returns
        assert k % block == 0
    acts = [n[4:] for n in names if n.startswith("cmd_")]
    cmds = np.column_stack([data[:, names.index(f"cmd_{a}")] for a in acts])
    # every sample is there, up to the end of the ramp; the ramp goes smoothly to 0
    check_ramp(data[:, names.index("mode")], cmds, k, n_down)
    assert np.abs(cmds[k - 1]).max() > 1e-5  # it stopped a table in motion
    ops = [e for e in events if e["kind"] == "operator"]
    assert ops and ops[0]["message"].startswith(f"{name}: the operator stops the test")
    assert events[-1]["kind"] == "stop"
    assert events[-1]["message"] == f"aborted: {reason} ({name})"
    summary = rec["summary"]
    assert summary["outcome"] == f"aborted: {reason} ({name})"
    assert summary["abort_kind"] == "operator" and summary["signal"] == name
    assert rec["complete"]
    return k, ops


@pytest.mark.slow
@pytest.mark.parametrize("paced", [False, True], ids=["offline", "paced"])
@pytest.mark.parametrize(("name", "reason", "code"), CASES, ids=[c[0] for c in CASES])
def test_a_signal_ramps_the_table_down_and_exits_with_its_code(tmp_path, name, reason, code, paced):
    block = 256 if paced else 1024
    proc, record = _start(tmp_path, paced=paced, ramp_down_s=1.0, block=block)
    try:
        seen = _wait_for(proc, record, 3 * block)
        os.kill(proc.pid, signal.Signals[name])
        stdout, stderr = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == code, stderr
    assert "Traceback" not in stderr
    line = stdout.strip().splitlines()[0]
    assert line.startswith(f"run aborted: {reason} at ") and f"({name})" in line
    assert "ramped to neutral" in line and str(record) in line
    _check(_read(record), reason=reason, name=name, seen=seen, n_down=1024,
           block=None if paced else block)  # fmt: skip
    assert (record.parent / "index.html").is_file()  # the report of an aborted run


@pytest.mark.slow
def test_a_second_ctrl_c_during_the_ramp_does_not_skip_it(tmp_path):
    proc, record = _start(tmp_path, paced=True, ramp_down_s=3.0, block=256)
    try:
        seen = _wait_for(proc, record, 768)
        os.kill(proc.pid, signal.SIGINT)
        time.sleep(1.0)  # well inside the 3 s ramp
        os.kill(proc.pid, signal.SIGINT)
        _, stderr = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    k, ops = _check(_read(record), reason="operator interrupt", name="SIGINT", seen=seen,
                    n_down=3072, block=None)  # fmt: skip
    assert len(ops) == 2 and ops[1]["message"] == "SIGINT again: the ramp to neutral continues"
    assert k / FS < ops[1]["time_s"] < (k + 3072) / FS  # it came during the ramp
