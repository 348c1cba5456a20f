"""``rths compensate`` / ``rths stability`` / ``rths identify --compensator`` on the virtual lab:
refusals with their numbers (fast) and the delay margin against the analysis function."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from rths.analysis.stability import delay_margin
from rths.cli.main import app
from rths.lab.loop_check import analysis_grid
from rths.models.substructures import physical_frfs, support_frfs


def test_compensator_over_the_gain_limit_is_refused_and_not_written(tmp_path, example_paths):
    out = tmp_path / "c"
    res = CliRunner().invoke(
        app,
        [
            "compensate",
            str(example_paths["6dof"]),
            "--out",
            str(out),
            "--duration",
            "20",
            "--iterations",
            "1",
            "--hf-limit",
            "40",  # the example config allows more for the virtual lab
        ],
    )
    assert res.exit_code == 2
    line = res.output.strip().splitlines()[-1]
    assert "compensator gain up to Nyquist is" in line and "above the 40 dB limit" in line
    # the refusal says what is reachable at all at this limit (rths.transfer.bounds)
    reach = line.split("reaches at this limit is ")[1].rstrip(")")
    best = {p.split()[0]: float(p.split()[1]) for p in reach.split(", ")}
    assert set(best) == {"X1", "X2", "Y1", "Z1", "Z2", "Z3"}
    assert max(best.values()) > 1.0
    assert not (out / "compensator.json").exists()


def test_missing_or_bad_compensator_files_are_one_line(tmp_path, example_paths):
    runner = CliRunner()
    cfg = str(example_paths["6dof"])
    for cmd in ("identify", "stability"):
        res = runner.invoke(
            app, [cmd, cfg, "--out", str(tmp_path / cmd), "--compensator", "x.json"]
        )
        assert res.exit_code == 2 and "--compensator" in res.output and "not found" in res.output
    bad = tmp_path / "bad.json"
    bad.write_text('{"schema": "rths.compensator", "version": 1}')
    res = runner.invoke(
        app, ["stability", cfg, "--out", str(tmp_path / "s"), "--compensator", str(bad)]
    )
    assert res.exit_code == 2 and "malformed" in res.output


def test_stability_of_the_uncompensated_6dof_table(tmp_path, example_paths, system_6dof):
    out = tmp_path / "st"
    res = CliRunner().invoke(
        app, ["stability", str(example_paths["6dof"]), "--out", str(out), "--json"]
    )
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    unc = data["robustness"]["uncompensated"]
    assert unc["peak_db"] > 0 and not unc["robustly_stable"] and unc["unstable_bands_hz"]
    # the same number as the analysis function on the grid the delayed simulation checks
    f = analysis_grid(system_6dof)
    P, _ = physical_frfs(system_6dof, f, "6dof")
    N, _ = support_frfs(system_6dof, f, "6dof")
    dm = delay_margin(f, P, N)
    assert data["delay_margin"]["delay_margin_ms"] == pytest.approx(dm.tau_s * 1e3, rel=1e-12)
    assert data["delay_margin"]["delay_margin_ms"] == pytest.approx(5.7, abs=0.1)
    assert not data["sampled_loop"]["uncompensated"]["stable"]  # 25–30 ms ≫ 5.7 ms
    assert (out / "stability.png").stat().st_size > 1000
    assert np.isfinite(data["sampled_loop"]["uncompensated"]["spectral_radius"])
