"""``rths compensate`` / ``rths stability`` / ``rths identify --compensator`` on the virtual lab:
options checked by the schema, refusals with their numbers (fast) and the delay margin
against the analysis function."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from rths.analysis.stability import delay_margin
from rths.cli.main import app
from rths.lab.loop_check import analysis_grid
from rths.models.substructures import physical_frfs, support_frfs


def test_options_are_validated_by_the_rules_of_their_config_fields(tmp_path, example_paths):
    runner = CliRunner()
    cfg = str(example_paths["6dof"])
    for extra, flag, what in (
        (["--iterations", "1000"], "--iterations", "less than or equal to 10"),
        (["--feedback", "-1"], "--feedback", "greater than or equal to 0"),
        (["--duration", "2"], "--duration", "greater than 4"),
        (["--order", "0"], "--order", "greater than or equal to 1"),
        (["--above-band-max", "0"], "--above-band-max", "greater than 0"),
        (["--hf-limit", "-3"], "--hf-limit", "greater than 0"),
    ):
        res = runner.invoke(app, ["compensate", cfg, "--out", str(tmp_path / "c"), *extra])
        assert res.exit_code == 2, (extra, res.output)
        line = res.output.strip().splitlines()[-1]
        assert line.startswith(f"error: {flag}: ") and what in line, (extra, line)
    assert not (tmp_path / "c").exists()  # refused before anything was made


def test_a_cap_no_design_can_meet_is_refused_with_the_numbers(tmp_path, example_paths):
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
            "10",  # far below any inverse of a table that drops 20 dB over the band
        ],
    )
    assert res.exit_code == 2
    line = res.output.strip().splitlines()[-1]
    assert "no design meets the high-frequency policy" in line and "gain up to Nyquist" in line
    assert "dB over the 10 dB cap" in line
    # the refusal says what is reachable at all at this cap (rths.transfer.bounds)
    reach = line.split("reaches at 10 dB is ")[1].rstrip(")")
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
    assert res.exit_code == 0, res.output  # no compensator: a report, not a refusal
    data = json.loads(res.stdout)
    # one verdict at the top level, the gate's own
    assert data["verdict"] == "unstable" and data["growth_per_s"] > 1.0
    assert data["run_gate"]["verdict"] == "unstable" and not data["passed"]
    assert data["growth_band_per_s"][0] > 0  # unstable over the whole model uncertainty
    assert "test amplitude" in data["decided_by"]
    assert data["run_gate"]["at_rest"]["verdict"] == "unstable"
    ev = data["evidence"]
    unc = ev["robustness"]["uncompensated"]
    assert unc["peak_db"] > 0 and not unc["robustly_stable"] and unc["unstable_bands_hz"]
    # the same number as the analysis function on the grid the delayed simulation checks
    f = analysis_grid(system_6dof)
    P, _ = physical_frfs(system_6dof, f, "6dof")
    N, _ = support_frfs(system_6dof, f, "6dof")
    dm = delay_margin(f, P, N)
    coupling = ev["coupling_delay_margin"]
    assert coupling["delay_margin_ms"] == pytest.approx(dm.tau_s * 1e3, rel=1e-12)
    assert coupling["delay_margin_ms"] == pytest.approx(5.7, abs=0.1)
    assert (out / "stability.png").stat().st_size > 1000
    assert json.loads((out / "stability.json").read_text())["verdict"] == "unstable"


def test_the_design_line_says_why_an_actuator_is_not_judged():
    from rths.cli.compensate import predicted_line

    p = {"order": 6, "cutoff_hz": 40.0, "tracking_err_pct": 1.0, "delay_ms": 0.0, "j2_pct": 0.5,
         "above_band": {"command_ratio": 0.031, "lvdt_ratio": 0.052}}  # fmt: skip
    judged = predicted_line("X1", {**p, "judged_by_policy": True}, 0.1)
    assert "command 3.1 %, displacement 5.2 % (≤ 10 %)" in judged
    idle = predicted_line("X1", {**p, "judged_by_policy": False}, 0.1)
    assert idle.endswith("not judged (the test does not move it)")
    floor = predicted_line("X1", {**p, "judged_by_policy": False, "at_lvdt_floor": True}, 0.1)
    assert floor.endswith("not judged (the test moves it less than its LVDT's noise)")
