"""The transfer system estimated from a run's record equals the rig's known actuators."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "rtloop"))
from rtloop_helpers import linear_config

from rths.io.records import read_run
from rths.report.run_report import in_loop_transfer
from rths.rtloop.session import RTHSSession


def test_in_loop_transfer_of_a_linear_lab_is_its_actuator_model(tmp_path):
    wn = 2 * np.pi * 300.0
    cfg = linear_config("uniaxial", quiet=True, safety={"stuck_s": 1e4})
    session = RTHSSession(cfg)
    result = session.run(tmp_path / "lin.h5", duration_s=60.0)
    assert not result.outcome.aborted
    rec = read_run(result.record)
    fs = rec.fs
    sl = slice(result.n_up + int(5 * fs), result.n_end)
    f, A_pose = in_loop_transfer(rec, session.setup, sl, nperseg=8192)
    assert A_pose.shape[1:] == (1, 1)
    band = (f > 1.0) & (f < 12.0)
    s = 2j * np.pi * f[band]
    # x_m follows the model behind the command pipeline (io_delay samples) and the D/A's
    # zero-order hold (half a sample, and its sinc droop)
    d = session.backend.io_delay + 0.5
    hold = np.sinc(f[band] / fs)
    expected = wn**2 / (s**2 + 2 * 0.7 * wn * s + wn**2) * np.exp(-s * d / fs) * hold
    got = A_pose[band, 0, 0]
    assert np.max(np.abs(20 * np.log10(np.abs(got / expected)))) < 0.05
    assert np.max(np.abs(np.degrees(np.angle(got / expected)))) < 0.3
