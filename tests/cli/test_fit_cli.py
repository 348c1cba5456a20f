"""``rths fit`` end to end on UFF, CSV and NPZ files; user errors are one line + exit 2."""

from __future__ import annotations

import json

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from rths.cli import fit as fit_cli
from rths.io.uff import write_frf
from rths.models.lti import Port

POLES = np.array(
    [-2 * np.pi * 5.0, -2 * np.pi * 80.0, complex(-47.12, 149.84), complex(-47.12, -149.84)]
)
F = np.linspace(0.25, 128.0, 512)


def _H(f):
    s = 2j * np.pi * f
    return np.prod(np.abs(POLES)) / np.prod(s[:, None] - POLES[None, :], axis=1)


@pytest.fixture()
def app():
    app = typer.Typer()

    @app.callback()
    def _root():
        """test app"""

    fit_cli.register(app)
    return app


def _nearest_error(found, true):
    return max(np.min(np.abs(found - p)) / abs(p) for p in true)


def test_fit_uff_with_coherence_writes_json_and_bode(tmp_path, app):
    rng = np.random.default_rng(0)
    H = _H(F) * (1 + 0.01 * rng.standard_normal(F.size))
    coh = np.full(F.size, 0.95)
    H[F > 100] = 1e3  # garbage where the coherence says so
    coh[F > 100] = 0.0
    path = write_frf(
        tmp_path / "x1.uff",
        F,
        H,
        inputs=[Port("X1 cmd", "m")],
        outputs=[Port("X1", "m")],
        coherence=coh,
    )
    out = tmp_path / "out"
    res = CliRunner().invoke(
        app,
        ["fit", str(path), "--num-order", "0", "--den-order", "4", "--out", str(out), "--json"],
    )
    assert res.exit_code == 0, res.output
    result = json.loads(res.stdout)
    poles = np.array([p["re"] + 1j * p["im"] for p in result["poles"]])
    assert _nearest_error(poles, POLES) < 0.02
    assert result["stable"] and result["weight"] == "coherence"
    assert result["output"] == {"name": "X1", "unit": "m"}
    assert len(result["num"]) == 1 and len(result["den"]) == 5
    assert json.loads((out / "fit.json").read_text())["den"] == result["den"]
    assert (out / "fit_bode.png").read_bytes()[:4] == b"\x89PNG"


def test_fit_csv_with_band_and_delay(tmp_path, app):
    H = _H(F) * np.exp(-2j * np.pi * F * 0.02)
    path = tmp_path / "frf.csv"
    rows = "\n".join(f"{f:.17g},{h.real:.17g},{h.imag:.17g}" for f, h in zip(F, H, strict=True))
    path.write_text("# measured X1 / command\nfreq,real,imag\n" + rows + "\n")
    out = tmp_path / "o"
    res = CliRunner().invoke(
        app,
        [
            "fit", str(path), "--num-order", "0", "--den-order", "4", "--band", "0", "40",
            "--delay", "--max-delay", "0.05", "--out", str(out), "--json",
        ],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    result = json.loads(res.stdout)
    assert result["delay_s"] == pytest.approx(0.02, abs=1e-5)
    assert result["weight"] == "none" and result["band_hz"] == [0.0, 40.0]
    poles = np.array([p["re"] + 1j * p["im"] for p in result["poles"]])
    assert _nearest_error(poles, POLES) < 1e-3


def test_fit_npz_mimo_needs_a_pair(tmp_path, app):
    H = np.zeros((F.size, 2, 2), complex)
    H[:, 0, 0] = _H(F)
    H[:, 1, 1] = 2 * _H(F)
    H[:, 0, 1] = H[:, 1, 0] = 1e-3 * _H(F)
    path = tmp_path / "m.npz"
    np.savez(path, freq=F, H=H, output_names=["X1", "X2"], input_names=["c1", "c2"])
    runner = CliRunner()
    args = ["fit", str(path), "--num-order", "0", "--den-order", "4", "--out", str(tmp_path)]
    res = runner.invoke(app, args)
    assert res.exit_code == 2
    assert "choose one with --output" in res.stderr
    res = runner.invoke(app, [*args, "--output", "X2", "--input", "c2"])
    assert res.exit_code == 0, res.output
    assert "fitted X2/c2" in res.stdout
    result = json.loads((tmp_path / "fit.json").read_text())
    assert result["num"][0] == pytest.approx(2 * np.prod(np.abs(POLES)), rel=1e-6)


@pytest.mark.parametrize(
    "case, message",
    [
        ("nan", "non-finite"),
        ("orders", "parameters"),
        ("missing", "no such file"),
        ("weight", "--weight must be one of"),
        ("nocoh", "no coherence"),
        ("suffix", "unknown FRF file type"),
    ],
)
def test_user_errors_are_one_line_and_exit_2(tmp_path, app, case, message):
    path = tmp_path / "frf.csv"
    H = _H(F)
    if case == "nan":
        H[10] = np.nan
    rows = "\n".join(f"{f:.17g},{h.real:.17g},{h.imag:.17g}" for f, h in zip(F, H, strict=True))
    path.write_text("freq,real,imag\n" + rows + "\n")
    extra = []
    if case == "orders":
        extra = ["--band", "1", "1.2"]  # 2 points: 4 equations for 5 parameters
    if case == "missing":
        path = tmp_path / "nope.csv"
    if case == "weight":
        extra = ["--weight", "magic"]
    if case == "nocoh":
        extra = ["--weight", "coherence"]
    if case == "suffix":
        path = path.rename(tmp_path / "frf.txt")
    res = CliRunner().invoke(
        app,
        ["fit", str(path), "--num-order", "0", "--den-order", "4", "--out", str(tmp_path / "o"),
         *extra],
    )  # fmt: skip
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert message in lines[0]
    assert "Traceback" not in res.output
