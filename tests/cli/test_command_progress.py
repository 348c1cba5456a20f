"""Every long command shows its work through the one progress protocol (:mod:`rths.progress`)
and the one display (:mod:`rths.cli._progress`), and none with ``--json``.

The display is replaced by a recorder; for each command the stages it reports, their
absolute and monotone ``done ≤ total``, and a last call ``done == total`` (the work
finished) are checked. Oracles: the number of actuators of the FRF file (the design's
stage), the 65-point delay grid of :func:`rths.signals.fitting.fit_transfer_function`, the
steps each command documents.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest
import scipy.io
import scipy.signal
from typer.testing import CliRunner

import rths.cli._progress as progress_module
from rths.cli.main import app
from rths.io.uff import write_frf
from rths.models.lti import Port
from rths.progress import counted, step

FS = 1024.0


class RecordingDisplay:
    """Stands in for :class:`rths.cli._progress.ProgressDisplay`; keeps every call."""

    instances: ClassVar[list[RecordingDisplay]] = []

    def __init__(self, enabled: bool = True):
        self.enabled = enabled
        self.calls: dict[str, list[tuple[int, int]]] = defaultdict(list)
        RecordingDisplay.instances.append(self)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return None

    def __call__(self, stage: str, done: int, total: int) -> None:
        self.calls[stage].append((done, total))


@pytest.fixture()
def shown(monkeypatch):
    """The calls the command's displays received, merged by stage."""
    RecordingDisplay.instances = []
    monkeypatch.setattr(progress_module, "ProgressDisplay", RecordingDisplay)

    def merged():
        assert RecordingDisplay.instances, "the command opened no progress display"
        assert all(d.enabled for d in RecordingDisplay.instances)
        out: dict[str, list[tuple[int, int]]] = defaultdict(list)
        for d in RecordingDisplay.instances:
            for k, v in d.calls.items():
                out[k] += v
        return dict(out)

    return merged


def _finished(calls) -> None:
    done = [d for d, _ in calls]
    assert done == sorted(done), calls
    assert all(0 <= d <= t for d, t in calls), calls
    assert len({t for _, t in calls}) == 1, calls
    assert calls[0][0] == 0 and calls[-1][0] == calls[-1][1], calls


def _invoke(args):
    res = CliRunner().invoke(app, [str(a) for a in args])
    assert res.exit_code == 0, res.output
    return res


def test_the_helpers_report_absolute_monotone_counts():
    seen = []
    rec = lambda *a: seen.append(a)  # noqa: E731
    assert list(counted(rec, "s", "abc")) == ["a", "b", "c"]
    assert seen == [("s", 0, 3), ("s", 1, 3), ("s", 2, 3), ("s", 3, 3)]
    seen.clear()
    with pytest.raises(ValueError), step(rec, "t"):
        raise ValueError
    assert seen == [("t", 0, 1)]  # a step that failed is not reported as done
    assert list(counted(None, "s", range(2))) == [0, 1]


@pytest.fixture(scope="module")
def records(tmp_path_factory):
    """A two-actuator record (MAT): commands and second-order responses, 32 s at 1024 Hz."""
    d = tmp_path_factory.mktemp("progress")
    rng = np.random.default_rng(4)
    n = round(32 * FS)
    b, a = scipy.signal.butter(2, 40.0, fs=FS)
    u = rng.standard_normal((n, 2))
    y = scipy.signal.lfilter(b, a, u, axis=0) + 1e-3 * rng.standard_normal((n, 2))
    mat = d / "records.mat"
    scipy.io.savemat(mat, {"fs": FS, "X1_cmd": u[:, 0], "X2_cmd": u[:, 1],
                           "X1": y[:, 0], "X2": y[:, 1]})  # fmt: skip
    return mat


def test_frf_shows_reading_estimating_and_figures(records, tmp_path, shown):
    _invoke(["frf", records, "--input", "X1_cmd,X2_cmd", "--output", "X1,X2",
             "--out", tmp_path / "frf"])  # fmt: skip
    calls = shown()
    assert set(calls) == {"reading records", "H1 estimate", "figures"}
    for c in calls.values():
        _finished(c)


def test_json_output_turns_the_display_off(records, tmp_path, monkeypatch):
    RecordingDisplay.instances = []
    monkeypatch.setattr(progress_module, "ProgressDisplay", RecordingDisplay)
    _invoke(["frf", records, "--input", "X1_cmd", "--output", "X1", "--out", tmp_path / "f",
             "--no-plots", "--json"])  # fmt: skip
    assert RecordingDisplay.instances and not any(d.enabled for d in RecordingDisplay.instances)


def _uff(tmp_path, names):
    f = np.linspace(0.0, FS / 2, 513)
    s = 2j * np.pi * f
    wn = 2 * np.pi * 40.0
    h = wn**2 / (s**2 + 1.2 * wn * s + wn**2) * np.exp(-s * 0.002)
    H = np.zeros((f.size, len(names), len(names)), complex)
    for i in range(len(names)):
        H[:, i, i] = h
    return write_frf(
        tmp_path / "plant.uff", f, H,
        inputs=[Port(f"{n}_cmd", "m") for n in names], outputs=[Port(n, "m") for n in names],
        coherence=np.full(H.shape, 0.99), fs=FS,
    )  # fmt: skip


def test_fit_with_a_delay_search_shows_the_grid_then_the_fit(tmp_path, shown):
    path = _uff(tmp_path, ["X1"])
    _invoke(["fit", path, "--num-order", "0", "--den-order", "2", "--delay",
             "--band", "1", "100", "--out", tmp_path / "fit"])  # fmt: skip
    calls = shown()
    assert set(calls) == {"delay search", "rational fit", "figure"}
    assert calls["delay search"][-1] == (65, 65)
    for c in calls.values():
        _finished(c)


def test_design_counts_its_actuators(tmp_path, shown):
    names = ["X1", "X2"]
    path = _uff(tmp_path, names)
    _invoke(["design", path, "--fs", FS, "--out", tmp_path / "design"])
    calls = shown()
    assert set(calls) == {"compensator design", "figure"}
    assert calls["compensator design"][-1] == (len(names), len(names))
    for c in calls.values():
        _finished(c)


def test_analyze_shows_the_model_the_plan_and_the_figures(example_paths, tmp_path, shown):
    _invoke(["analyze", example_paths["6dof"], "--out", tmp_path / "plan"])
    calls = shown()
    assert set(calls) == {"support model", "planning", "figures"}
    for c in calls.values():
        _finished(c)


def test_stability_shows_verdict_evidence_and_figure(example_paths, tmp_path, shown):
    comp = Path(__file__).parents[1] / "rtloop" / "data" / "compensator_6dof_payload_on.json"
    _invoke(["stability", example_paths["6dof"], "--compensator", comp,
             "--out", tmp_path / "stab"])  # fmt: skip
    calls = shown()
    assert set(calls) == {"stability verdict", "stability evidence", "stability figure"}
    for c in calls.values():
        _finished(c)


def test_a_study_counts_its_rows(example_paths, tmp_path, shown):
    _invoke(["study", example_paths["6dof"], "--out", tmp_path / "study",
             "--vary", "equipment.mass=30 kg,40 kg,50 kg"])  # fmt: skip
    calls = shown()
    assert set(calls) == {"study rows"}  # no row failed: no failed-rows line
    assert calls["study rows"][-1] == (3, 3)
    _finished(calls["study rows"])
