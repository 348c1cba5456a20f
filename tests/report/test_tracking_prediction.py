"""The in-run evidence: the TPHS prediction of a run's resonance errors from the tracking
the table had during the run equals the same prediction with the table's own model.

The oracle is written here from scratch: the rig's linear actuators (their transfer
function behind the command pipeline and the D/A's hold, as
``test_in_loop_transfer.py``) close TPHS of the notional system in pose coordinates, the
assembled system is the reference, both drive the run's recorded stage displacement by
zero-padded FFT, and scipy's Welch spectra over the run's window give the H1 peaks. The
prediction compared an FRF at its lines with a Welch estimate before (+9.5 dB at the
1.6 Hz mode where the run is right to 0.0 dB): the window's smearing and the estimator's
scatter of a mode narrower than the lines were read as tracking error. The judged frequency
(fit or line, :func:`rths.analysis.resonance_reading.read_resonance_frequency`) is the same
reading of the oracle's FRFs; the peak-line readings are kept under ``*_line_*``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import signal

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "rtloop"))
from rtloop_helpers import linear_config

from rths.analysis.planning import blwn_psd, lateral_sum
from rths.analysis.resonance_reading import read_resonance_frequency
from rths.analysis.substructuring import tphs
from rths.models.substructures import coupled_ground_force, substructure_frfs
from rths.report.run_report import compare_run, peak_near
from rths.rtloop.session import RTHSSession

WN = 2 * np.pi * 300.0


def _welch_h1(x, y, fs, nperseg):
    f, sxy = signal.csd(x, y, fs, nperseg=nperseg)
    _, sxx = signal.welch(x, fs, nperseg=nperseg)
    return f, sxy / sxx


def test_in_run_prediction_equals_tphs_with_the_tables_own_model(tmp_path):
    cfg = linear_config("6dof", quiet=True, safety={"stuck_s": 1e4})
    session = RTHSSession(cfg)
    result = session.run(tmp_path / "lin.h5", duration_s=90.0)
    assert not result.outcome.aborted
    c = compare_run(session, result)
    system, fs = session.system, session.setup.fs
    i0, i1 = (round(t * fs) for t in c.window_s)
    from rths.io.records import read_run

    stage = read_run(result.record).channel("stage")
    # the oracle: the actuators' model, the same on every actuator, so Â = a·I in any
    # coordinates; TPHS and the assembled system on the FFT grid of the padded drive
    size = 1 << int(np.ceil(np.log2(2 * stage.size)))
    fg = np.fft.rfftfreq(size, 1 / fs)
    s = 2j * np.pi * fg
    a = WN**2 / (s**2 + 1.4 * WN * s + WN**2) * np.exp(-s * (session.backend.io_delay + 0.5) / fs)
    a = a * np.sinc(fg / fs)
    fr = substructure_frfs(system, fg, "6dof")
    S = lateral_sum(system, system.support_isolators.n)
    h_pred = (S @ tphs(fr.P, fr.N, fr.Pi, fr.O, A_hat=a[:, None] * np.ones(6)).output)[:, 0, 0]
    h_ref = (S @ coupled_ground_force(system, fg))[:, 0, 0]
    X = np.fft.rfft(stage, size)
    ex = system.exciter
    peaks, frf = {}, {}
    for name, h in (("pred", h_pred), ("ref", h_ref)):
        y = np.fft.irfft(X * h, size)[: stage.size]
        f, frf[name] = _welch_h1(stage[i0:i1], y[i0:i1], fs, c.nperseg)
        t = np.abs(frf[name]) ** 2 * blwn_psd(f, ex.rms, ex.cutoff_hz, ex.order)
        peaks[name] = [peak_near(f, t, r["f_coupling_pred_hz"]) for r in c.resonances]
    for r, (f_p, v_p), (f_r, v_r) in zip(c.resonances, peaks["pred"], peaks["ref"], strict=True):
        expected_db = 10 * np.log10(v_p / v_r)
        assert abs(r["pred_with_measured_ahat_err_db"] - expected_db) < 0.1, (r, expected_db)
        assert abs(r["f_pred_with_measured_ahat_line_hz"] - f_p) < 1e-3 * f_p, (r, f_p)
        # the oracle's reference is the run's reference: same drive, same estimator
        assert abs(r["f_ref_line_hz"] - f_r) < 1e-3 * f_r
        # the judged frequency: the same reading of the oracle's FRFs (fit or line)
        rd = read_resonance_frequency(f, frf["pred"], frf["ref"], f_p, f_r)
        assert r["f_pred_with_measured_ahat_reading"] == rd.reading, (r, rd)
        # within twice the fit's σ: the fit reads the whole band, so the time-domain
        # reference and the FFT oracle (the same lines to 0.1 %) differ by 1.1σ (0.16 %) at
        # the 13.9 Hz mode's 30 lines, and the prediction's error with them
        tol = 2 * rd.err_std_pct if rd.reading == "fit" else 0.1
        assert abs(100 * (r["f_ref_hz"] / rd.f_ref_hz - 1)) < tol, (r, rd)
        assert abs(r["f_err_pred_with_measured_ahat_pct"] - rd.err_pct) < tol, (r, rd)
        assert r["f_err_pred_with_measured_ahat_std_pct"] == pytest.approx(rd.err_std_pct,
                                                                           rel=0.2)  # fmt: skip
    assert {r["f_reading"] for r in c.resonances} == {"fit"}  # every mode has its band
    # the run's lowest mode is right and so is its prediction (the old one said +9 dB)
    low = min(c.resonances, key=lambda r: r["f_ref_hz"])
    assert abs(low["err_db"]) < 0.3 and abs(low["pred_with_measured_ahat_err_db"]) < 0.3
