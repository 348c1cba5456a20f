"""``rths identify`` end to end on the virtual lab (short record)."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from rths.cli.main import app


def _config(tmp_path, example_paths, lab: str) -> str:
    text = example_paths["6dof"].read_text(encoding="utf-8")
    text = text.split("\n[lab]")[0]  # the example's own [lab] table is last; replace it
    path = tmp_path / "test.toml"
    path.write_text(text + "\n" + lab, encoding="utf-8")
    return str(path)


SHORT = "[lab]\nbackend = 'virtual'\n[lab.identification]\nduration = 24.0\nnperseg = 2048\n"


def test_identify_writes_plots_and_json(tmp_path, example_paths):
    cfg = _config(tmp_path, example_paths, SHORT)
    out = tmp_path / "ident"
    res = CliRunner().invoke(app, ["identify", cfg, "--rms", "0.02in", "--out", str(out), "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    for name in ("X1", "X2", "Y1", "Z1", "Z2", "Z3"):
        m = data[name]
        assert 19.0 < m["mag_drop_db"] < 26.0 and 24.0 < m["delay_ms"] < 31.0
        assert m["max_mag_err_db"] > 10.0
    assert data["max_offdiag_coherence"] < 0.15
    assert data["payload"] is True
    assert (out / "bode.png").stat().st_size > 1000
    assert (out / "coherence.png").stat().st_size > 1000
    assert json.loads((out / "identification.json").read_text())["Y1"] == data["Y1"]


def test_identify_user_errors_are_one_line(tmp_path, example_paths):
    runner = CliRunner()
    out = str(tmp_path / "o")
    bad = _config(tmp_path, example_paths, "[lab]\nbackend = 'dspace'\n")
    res = runner.invoke(app, ["identify", bad, "--out", out])
    assert res.exit_code == 2 and "unknown backend 'dspace'" in res.output
    bad = _config(tmp_path, example_paths, "[lab.hydraulics]\nbulk_modulus = -1\n")
    res = runner.invoke(app, ["identify", bad, "--out", out])
    assert res.exit_code == 2 and "lab.hydraulics.bulk_modulus" in res.output
    good = _config(tmp_path, example_paths, SHORT)
    res = runner.invoke(app, ["identify", good, "--out", out, "--compensator", "c.npz"])
    assert res.exit_code == 2 and "--compensator" in res.output
    res = runner.invoke(app, ["identify", good, "--out", out, "--rms", "0.02 kg"])
    assert res.exit_code == 2 and "--rms" in res.output
